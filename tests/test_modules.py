"""Agent networks, the LSTM core, action selection and the global value mixer."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule
from torchrl.modules.models.multiagent import Mixer

from torchrl_gdq import (
    BranchEGreedyModule,
    BranchGreedyModule,
    DuelingHead,
    DuelingQModule,
    GlobalValueMixer,
    MatmulLSTM,
    MultiAgentDuelingNet,
    OthersMeanMixer,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def paper_net(n_agents=3, share_params=False, device=None) -> MultiAgentDuelingNet:
    return MultiAgentDuelingNet(
        35,
        n_agents,
        2,
        5,
        num_cells=(128,),
        activation_class=nn.ReLU,
        lstm_hidden_size=64,
        head_cells=(64,),
        share_params=share_params,
        device=device,
    )


# -- LSTM ----------------------------------------------------------------------------
def _copied_lstm(F=4, H=6):
    torch.manual_seed(0)
    ref = nn.LSTM(F, H, batch_first=True)
    ours = MatmulLSTM(F, H)
    with torch.no_grad():
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(ours, name).copy_(getattr(ref, name + "_l0"))
    return ref, ours


def test_lstm_matches_torch_lstm():
    ref, ours = _copied_lstm()
    x, h0, c0 = torch.randn(5, 7, 4), torch.randn(5, 6), torch.randn(5, 6)
    out_ref, (h_ref, c_ref) = ref(x, (h0[None], c0[None]))
    out, (h, c) = ours(x, (h0, c0))
    torch.testing.assert_close(out, out_ref)
    torch.testing.assert_close(h, h_ref[0])
    torch.testing.assert_close(c, c_ref[0])
    out_ref, _ = ref(x)  # zero initial state
    torch.testing.assert_close(ours(x)[0], out_ref)


def test_lstm_step_by_step_equals_sequence():
    _, ours = _copied_lstm()
    x = torch.randn(2, 3, 7, 4)  # extra batch dims
    seq, (h_seq, c_seq) = ours(x)
    state, steps = None, []
    for t in range(x.shape[-2]):
        out, state = ours(x[..., t : t + 1, :], state)
        steps.append(out)
    torch.testing.assert_close(torch.cat(steps, dim=-2), seq)
    torch.testing.assert_close(state[0], h_seq)
    torch.testing.assert_close(state[1], c_seq)


def test_lstm_matches_torch_under_vmap():
    """The reason MatmulLSTM exists: per-agent LSTMs with stacked parameters under vmap."""
    refs = [_copied_lstm()[0] for _ in range(3)]
    for i, r in enumerate(refs):
        with torch.no_grad():
            for p in r.parameters():
                p.add_(0.1 * i)
    stacked = {
        name: torch.stack([getattr(r, name + "_l0").detach() for r in refs])
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
    }
    ours = MatmulLSTM(4, 6)
    x = torch.randn(5, 3, 7, 4)  # [B, N, T, F]
    out = torch.vmap(lambda p, xi: torch.func.functional_call(ours, p, (xi,))[0], (0, 1), 1)(
        stacked, x
    )
    for i, r in enumerate(refs):
        torch.testing.assert_close(out[:, i], r(x[:, i])[0])


# -- dueling network ------------------------------------------------------------------
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("recurrent", [False, True])
def test_dueling_shapes_and_aggregation(recurrent, device):
    net = (
        paper_net(device=device) if recurrent else MultiAgentDuelingNet(35, 3, 2, 5, device=device)
    )
    obs = torch.randn(2, 4, 3, *((6,) if recurrent else ()), 35, device=device)
    v, a, q = net(obs)
    assert v.shape == (2, 4, 3, 1) and a.shape == q.shape == (2, 4, 3, 2, 5)
    assert v.device.type == device
    torch.testing.assert_close(q, v[..., None] + a - a.mean(-1, keepdim=True))


def test_recurrent_core_math():
    """FC ReLU -> nn.LSTM (read at the newest step) -> per-stream FC ReLU -> V, A, by hand."""
    torch.manual_seed(0)
    net = paper_net(2, share_params=True)
    p = net.params
    obs = torch.randn(4, 2, 5, 35)
    h = torch.relu(obs @ p["body", "0", "weight"].T + p["body", "0", "bias"])
    lstm = nn.LSTM(128, 64, batch_first=True)
    with torch.no_grad():
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(lstm, name + "_l0").copy_(p["lstm", name])
    h = lstm(h.flatten(0, 1))[0][:, -1].unflatten(0, (4, 2))  # [B, N, 64]
    z = torch.relu(
        torch.einsum("bni,sio->bnso", h, p["streams", "0", "weight"]) + p["streams", "0", "bias"]
    )
    v = z[..., 0, :] @ p["value", "weight"].T + p["value", "bias"]
    a = (
        torch.einsum("bndi,dik->bndk", z[..., 1:, :], p["advantage", "weight"])
        + p["advantage", "bias"]
    )
    v_net, a_net, _ = net(obs)
    torch.testing.assert_close(v_net, v)
    torch.testing.assert_close(a_net, a)


def test_paper_architecture_parameter_count():
    """FC128 ReLU -> LSTM 64 -> per-stream FC64 ReLU (V, A_ang, A_lin) -> 1 / 5 / 5."""
    net = paper_net(n_agents=1)
    expected = (
        (35 * 128 + 128)
        + (4 * 64 * (128 + 64) + 2 * 4 * 64)
        + 3 * (64 * 64 + 64)
        + (64 + 1)
        + 2 * (64 * 5 + 5)
    )
    assert sum(p.numel() for p in net.parameters()) == expected


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("recurrent", [False, True])
def test_share_params(recurrent, device):
    make = (
        (lambda s: paper_net(4, s, device))
        if recurrent
        else (lambda s: MultiAgentDuelingNet(35, 4, 2, 5, share_params=s, device=device))
    )
    one = torch.randn(6, 1, *((3,) if recurrent else ()), 35, device=device)
    obs = one.expand(6, 4, *one.shape[2:])  # the same input for every agent
    torch.manual_seed(0)
    shared, independent = make(True), make(False)
    for out in shared(obs):
        torch.testing.assert_close(out, out[:, :1].expand_as(out))
    for out in independent(obs)[:2]:
        assert not torch.allclose(out[:, 0], out[:, 1])
    n_shared = sum(p.numel() for p in shared.parameters())
    assert sum(p.numel() for p in independent.parameters()) == 4 * n_shared


@pytest.mark.parametrize("recurrent", [False, True])
def test_vmapped_agents_match_their_own_parameters(recurrent):
    net = paper_net(3) if recurrent else MultiAgentDuelingNet(35, 3, 2, 5)
    obs = torch.randn(5, 3, *((4,) if recurrent else ()), 35)
    flat = torch.cat([t.flatten(-2) if t.ndim == 4 else t for t in net(obs)[:2]], -1)
    for i in range(3):
        with net.params[i].to_module(net._empty_net):
            torch.testing.assert_close(flat[:, i], net._empty_net(obs[:, i]))


@pytest.mark.parametrize("num_cells,head_cells", [((128, 64), (32,)), ((16,), (8, 4)), ((), ())])
@pytest.mark.parametrize("batch", [(), (7,), (3, 5)])
def test_stacked_forward_equals_torchrls_vmap(num_cells, head_cells, batch):
    """The batched-matmul forward computes what ``MultiAgentNetBase``'s vmap does: values and
    the gradients of every parameter."""
    from torchrl.modules.models.multiagent import MultiAgentNetBase

    net = MultiAgentDuelingNet(
        9, 3, 2, 5, num_cells=num_cells, activation_class=nn.ReLU, head_cells=head_cells
    )
    obs = torch.randn(*batch, 3, 9)
    fast = net(obs)
    fast = torch.cat([fast[0], fast[1].flatten(-2)], -1)
    reference = MultiAgentNetBase.forward(net, obs)
    torch.testing.assert_close(fast, reference)
    params = list(net.parameters())
    weight = torch.randn_like(fast)
    g_fast = torch.autograd.grad((fast * weight).sum(), params)
    g_ref = torch.autograd.grad((reference * weight).sum(), params)
    for a, b in zip(g_fast, g_ref, strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("share_params", [False, True])
def test_stacked_window_is_an_mlp_over_the_flattened_frames(share_params):
    """``frames=W`` reads ``[*B, N, W, F]`` as one ``W * F`` input: the same numbers as a
    ``frames=1`` net of ``W * F`` inputs with the same parameters, and every frame (the oldest
    too) reaches the output and the first layer's gradient."""
    torch.manual_seed(0)
    kwargs = dict(num_cells=(16,), activation_class=nn.ReLU, head_cells=(8,))
    stacked = MultiAgentDuelingNet(5, 3, 2, 4, frames=3, share_params=share_params, **kwargs)
    flat = MultiAgentDuelingNet(15, 3, 2, 4, share_params=share_params, **kwargs)
    flat.params.update_(stacked.params)
    window = torch.randn(7, 3, 3, 5, requires_grad=True)
    for a, b in zip(stacked(window), flat(window.flatten(-2)), strict=True):
        torch.testing.assert_close(a, b)
    grad = torch.autograd.grad(stacked(window)[2].sum(), window)[0]
    assert (grad[:, :, 0].abs().sum(-1) > 0).all()  # the oldest frame matters for every agent
    first = stacked.params["body", "0", "weight"]
    (g,) = torch.autograd.grad(stacked(window)[0].sum(), first)
    assert g.shape[-1] == 15 and (g[..., :5].abs().sum() > 0)
    assert DuelingQModule(stacked).in_keys == [("agents", "observation_history")]


def test_stacked_window_shape_and_arguments_are_checked():
    net = MultiAgentDuelingNet(5, 3, 2, 4, frames=3)
    with pytest.raises(ValueError, match=r"\[\*B, N, W, F\] with N=3, W=3, F=5.*\(7, 3, 5\)"):
        net(torch.randn(7, 3, 5))
    with pytest.raises(ValueError, match=r"W=3.*\(7, 3, 2, 5\)"):
        net(torch.randn(7, 3, 2, 5))
    with pytest.raises(ValueError, match=r"N=3.*\(7, 2, 3, 5\)"):
        net(torch.randn(7, 2, 3, 5))
    with pytest.raises(ValueError, match="frames=2 stacks a window for an MLP core"):
        MultiAgentDuelingNet(5, 3, 2, 4, frames=2, lstm_hidden_size=8)
    with pytest.raises(ValueError, match="frames must be a positive int, got 0"):
        MultiAgentDuelingNet(5, 3, 2, 4, frames=0)


def test_bad_observation_shape_is_named():
    with pytest.raises(ValueError, match=r"\[\*B, N, F\] with N=3, F=35.*\(5, 2, 35\)"):
        MultiAgentDuelingNet(35, 3, 2, 5)(torch.randn(5, 2, 35))
    with pytest.raises(ValueError, match=r"\[\*B, N, W, F\]"):
        paper_net(3)(torch.randn(5, 3, 35))
    with pytest.raises(ValueError, match="action_choices"):
        MultiAgentDuelingNet(35, 3, 2, 0)
    with pytest.raises(ValueError, match=r"num_cells\[1\]"):
        MultiAgentDuelingNet(35, 3, 2, 5, num_cells=(64, -1))


def test_reset_parameters_changes_every_tensor():
    net = paper_net(2)
    before = net.params.clone()
    net.reset_parameters()
    for key, value in net.params.items(True, True):
        assert not torch.equal(value, before[key]), key


def test_dueling_module_keys():
    qnet = DuelingQModule(MultiAgentDuelingNet(4, 2, 1, 3), group="robots")
    assert qnet.in_keys == [("robots", "observation")]
    assert qnet.out_keys == [
        ("robots", "state_value"),
        ("robots", "advantage"),
        ("robots", "action_value"),
    ]
    rnn = DuelingQModule(paper_net(2))
    assert rnn.in_keys == [("agents", "observation_history")]
    td = rnn(TensorDict({("agents", "observation_history"): torch.randn(3, 2, 4, 35)}, [3]))
    assert td["agents", "advantage"].shape == (3, 2, 2, 5)


# -- action selection ------------------------------------------------------------------
def _policy_td(B=4, N=3, D=2, K=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    adv = torch.randn(B, N, D, K, generator=g)
    return TensorDict(
        {
            ("agents", "advantage"): adv,
            ("agents", "state_value"): torch.full((B, N, 1), 1e6),
            ("agents", "action_value"): -adv,  # contrary on purpose: greedy must read A only
        },
        [B],
    )


def test_greedy_is_argmax_of_advantage_per_branch():
    td = _policy_td()
    action = BranchGreedyModule()(td)["agents", "action"]
    assert action.dtype == torch.int64 and action.shape == (4, 3, 2)
    adv = td["agents", "advantage"]
    for b in range(4):
        for i in range(3):
            for d in range(2):
                assert action[b, i, d] == max(range(5), key=lambda k: adv[b, i, d, k])
    assert BranchGreedyModule().in_keys == [("agents", "advantage")]


def test_egreedy_eps_one_is_uniform_in_range():
    torch.manual_seed(0)
    explore = BranchEGreedyModule(5, eps_init=1.0, eps_end=1.0)
    td = BranchGreedyModule()(_policy_td(B=2000))
    greedy = td["agents", "action"].clone()
    action = explore(td)["agents", "action"]
    assert action.dtype == torch.int64 and action.shape == greedy.shape
    assert action.min() >= 0 and action.max() < 5
    counts = torch.bincount(action.flatten(), minlength=5).float()
    assert (counts / counts.sum() - 0.2).abs().max() < 0.02
    # independent per agent and branch: the branches of one agent are not tied together
    assert (action[..., 0] != action[..., 1]).float().mean() > 0.7


def test_egreedy_eps_zero_is_greedy_and_deterministic_mode_never_explores():
    td = BranchGreedyModule()(_policy_td(B=500))
    greedy = td["agents", "action"].clone()
    assert torch.equal(BranchEGreedyModule(5, 0.0, 0.0)(td.clone())["agents", "action"], greedy)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = BranchEGreedyModule(5, 1.0, 1.0)(td.clone())
    assert torch.equal(out["agents", "action"], greedy)


def test_egreedy_partial_eps_rate():
    torch.manual_seed(1)
    td = BranchGreedyModule()(_policy_td(B=4000))
    greedy = td["agents", "action"].clone()
    explore = BranchEGreedyModule(5, eps_init=0.5, eps_end=0.5)
    changed = explore(td)["agents", "action"] != greedy
    assert changed.float().mean().item() == pytest.approx(0.5 * 4 / 5, abs=0.02)
    # one coin per branch: both branches of an agent change with probability 0.4 ** 2
    assert changed.all(-1).float().mean().item() == pytest.approx(0.4**2, abs=0.02)


def test_epsilon_schedule():
    explore = BranchEGreedyModule(5, eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
    assert explore.eps.item() == pytest.approx(1.0)
    explore.step()
    assert explore.eps.item() == pytest.approx(0.991)
    explore.step(49)
    assert explore.eps.item() == pytest.approx(0.55)
    explore.step(10**12)  # O(1): a per-frame loop would never return
    assert explore.eps.item() == pytest.approx(0.1)
    torchrl_explore = EGreedyModule(None, eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
    ours = BranchEGreedyModule(5, eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
    for frames in (3, 17, 40):
        torchrl_explore.step(frames)
        ours.step(frames)
        assert ours.eps.item() == pytest.approx(torchrl_explore.eps.item(), abs=1e-5)


def test_epsilon_read_set_and_checkpoint():
    explore = BranchEGreedyModule(5, eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
    explore.step(30)
    state = explore.state_dict()
    other = BranchEGreedyModule(5, eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
    other.load_state_dict(state)
    assert other.eps.item() == pytest.approx(0.73)
    other.eps = 0.25
    assert other.eps.item() == pytest.approx(0.25)
    other.step(10)
    assert other.eps.item() == pytest.approx(0.16)
    with pytest.raises(ValueError, match="eps must be in"):
        other.eps = 1.5
    with pytest.raises(ValueError, match="eps_end"):
        BranchEGreedyModule(5, eps_init=0.1, eps_end=0.5)


@pytest.mark.parametrize("device", DEVICES)
def test_policy_sequence(device):
    qnet = DuelingQModule(MultiAgentDuelingNet(6, 3, 2, 5, device=device))
    explore = BranchEGreedyModule(5, 0.5, 0.1, 10, device=device)
    policy = TensorDictSequential(qnet, BranchGreedyModule(), explore)
    td = TensorDict({("agents", "observation"): torch.randn(8, 3, 6, device=device)}, [8])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.clone())
    torch.testing.assert_close(out["agents", "action"], out["agents", "advantage"].argmax(-1))
    assert policy(td)["agents", "action"].device.type == device


def test_policy_in_a_collector():
    from torchrl.collectors import Collector
    from torchrl.data import Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class TinyMultiAgentEnv(EnvBase):
        """N agents, observation = a random vector; reward 1 when branch 0 picks choice 0."""

        def __init__(self, n=3, f=6, d=2, k=5):
            super().__init__(batch_size=[])
            self.n, self.f = n, f
            agents = lambda **specs: Composite(specs, shape=(n,))  # noqa: E731
            self.observation_spec = Composite(agents=agents(observation=Unbounded((n, f))))
            self.action_spec = Composite(agents=agents(action=Categorical(k, (n, d))))
            self.reward_spec = Composite(agents=agents(reward=Unbounded((n, 1))))

        def _agents(self, **entries):
            return TensorDict(
                observation=torch.randn(self.n, self.f), **entries, batch_size=[self.n]
            )

        def _reset(self, td=None):
            return TensorDict(agents=self._agents())

        def _step(self, td):
            reward = (td["agents", "action"][:, :1] == 0).float()
            done = torch.zeros(1, dtype=torch.bool)
            return TensorDict(agents=self._agents(reward=reward), done=done, terminated=done)

        def _set_seed(self, seed):
            return seed

    explore = BranchEGreedyModule(5, 1.0, 0.1, 100)
    policy = TensorDictSequential(
        DuelingQModule(MultiAgentDuelingNet(6, 3, 2, 5)), BranchGreedyModule(), explore
    )
    collector = Collector(
        TinyMultiAgentEnv(),
        policy,
        frames_per_batch=8,
        total_frames=16,
        auto_register_policy_transforms=False,
    )
    for batch in collector:
        assert batch["agents", "action"].shape == (8, 3, 2)
        assert batch["next", "agents", "reward"].shape == (8, 3, 1)
        explore.step(batch.numel())
    collector.shutdown()
    assert explore.eps.item() == pytest.approx(1.0 - 0.9 * 16 / 100)


# -- global value mixer -----------------------------------------------------------------
@pytest.mark.parametrize("device", DEVICES)
def test_global_value_mixer(device):
    mixer = GlobalValueMixer(4, device=device)
    assert isinstance(mixer, Mixer)
    linears = [m for m in mixer.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(4, 64), (64, 64), (64, 1)]
    v = torch.randn(2, 5, 4, 1, device=device)
    x = v.squeeze(-1)
    for j, m in enumerate(linears):
        x = x @ m.weight.T + m.bias
        if j < 2:
            x = x.clamp_min(0)
    torch.testing.assert_close(mixer(v), x)
    assert mixer(v).shape == (2, 5, 1)
    with pytest.raises(ValueError, match=r"\(4, 1\)"):
        mixer(torch.randn(5, 3, 1, device=device))
    module = TensorDictModule(mixer, in_keys=[("agents", "state_value")], out_keys=["state_value"])
    td = TensorDict({("agents", "state_value"): v[0]}, [5], device=device)
    assert module(td)["state_value"].shape == (5, 1)


def test_per_agent_global_value_mixer_by_hand():
    """``per_agent=True``: the same MLP over all V_j, one output per agent."""
    torch.manual_seed(0)
    mixer = GlobalValueMixer(3, per_agent=True, num_cells=(8,))
    linears = [m for m in mixer.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(3, 8), (8, 3)]
    v = torch.randn(4, 3, 1)
    hidden = (v.squeeze(-1) @ linears[0].weight.T + linears[0].bias).clamp_min(0)
    torch.testing.assert_close(
        mixer(v), (hidden @ linears[1].weight.T + linears[1].bias)[..., None]
    )
    with pytest.raises(ValueError, match=r"\[\*B, 3, 1\], got \(4, 2, 1\)"):
        mixer(torch.zeros(4, 2, 1))


@pytest.mark.parametrize("device", DEVICES)
def test_others_mean_mixer_by_hand(device):
    """V_G,i = V_i + w mean_{j != i} V_j + b: V_i at w = b = 0; by hand after; permuting the
    agents permutes the outputs; dV_G,i / dV_i = 1 and dV_G,i / dV_j = w / (N - 1)."""
    mixer = OthersMeanMixer(3, device=device)
    assert isinstance(mixer, Mixer)
    assert sum(p.numel() for p in mixer.parameters()) == 2
    v = torch.tensor([[[1.0], [-2.0], [4.0]], [[0.5], [0.5], [3.5]]], device=device)
    assert torch.equal(mixer(v), v)
    with torch.no_grad():
        mixer.weight.fill_(0.6)
        mixer.bias.fill_(-0.25)
    by_hand = [
        [row[i] + 0.6 * (sum(row) - row[i]) / 2 - 0.25 for i in range(3)]
        for row in v[..., 0].tolist()
    ]
    torch.testing.assert_close(mixer(v), torch.tensor(by_hand, device=device)[..., None])
    perm = torch.tensor([2, 0, 1], device=device)
    torch.testing.assert_close(mixer(v[:, perm]), mixer(v)[:, perm])
    jac = torch.autograd.functional.jacobian(lambda x: mixer(x.view(1, 3, 1)).view(3), v[0, :, 0])
    expected = torch.full((3, 3), 0.3, device=device).fill_diagonal_(1.0)
    torch.testing.assert_close(jac, expected)
    with pytest.raises(ValueError, match=r"\[\*B, 3, 1\], got \(5, 2, 1\)"):
        mixer(torch.zeros(5, 2, 1, device=device))
    with pytest.raises(ValueError, match="n_agents >= 2, got 1"):
        OthersMeanMixer(1)


def test_others_mean_mixer_is_the_former_navigation_estimator():
    """The navigation estimator was GlobalValueMixer(per_agent, residual, equivariant,
    others_only, num_cells=()): ``nn.Linear(1, 1)`` (zero at the start) of the others' mean,
    plus V_i. OthersMeanMixer computes the same numbers, bit for bit, on the same weights."""
    torch.manual_seed(0)
    former = nn.Linear(1, 1)
    nn.init.zeros_(former.weight)
    nn.init.zeros_(former.bias)
    mixer = OthersMeanMixer(4)
    for w, b in ((0.0, 0.0), (0.37, -1.3), (-2.1, 0.05)):
        with torch.no_grad():
            former.weight.fill_(w), former.bias.fill_(b)
            mixer.weight.fill_(w), mixer.bias.fill_(b)
        v = torch.randn(64, 4, 1) * 30
        others = (v.sum(-2, keepdim=True) - v) / 3
        assert torch.equal(mixer(v), former(others) + v)


def test_dueling_head_on_torchrls_multi_agent_mlp():
    """DuelingHead(MultiAgentMLP(n_agent_outputs=1 + K)): V is the first output, Q = V + A -
    mean A, and torchrl's QValueModule reads the [*B, N, K] action values as it reads the
    MLP's own."""
    from torchrl.data import Categorical
    from torchrl.modules import MultiAgentMLP, QValueModule

    torch.manual_seed(0)
    mlp = MultiAgentMLP(4, 1 + 5, n_agents=3, centralized=False, share_params=False, depth=1)
    head = DuelingHead(mlp)
    obs = torch.randn(6, 3, 4)
    v, a, q = head(obs)
    raw = mlp(obs)
    torch.testing.assert_close(v, raw[..., :1])
    torch.testing.assert_close(q, raw[..., :1] + raw[..., 1:] - raw[..., 1:].mean(-1, keepdim=True))
    keys = [("agents", "state_value"), ("agents", "advantage"), ("agents", "action_value")]
    qnet = TensorDictSequential(
        TensorDictModule(head, in_keys=[("agents", "observation")], out_keys=keys),
        QValueModule(
            action_value_key=("agents", "action_value"),
            out_keys=[
                ("agents", "action"),
                ("agents", "action_value"),
                ("agents", "chosen_action_value"),
            ],
            spec=Categorical(5),
        ),
    )
    td = qnet(TensorDict({("agents", "observation"): obs}, [6]))
    assert td["agents", "action"].shape == (6, 3)
    assert torch.equal(td["agents", "action"], q.argmax(-1))
    with pytest.raises(ValueError, match=r"n_agent_outputs = 1 \+ K"):
        DuelingHead(nn.Identity())(torch.zeros(2, 3, 1))
