"""GDQ in TorchRL's own multi-agent loop, and the errors a TorchRL user meets first.

``test_qmix_vdn_loop_trains_with_gdq`` is a small, faithful copy of the training loop of
TorchRL's ``sota-implementations/multiagent/qmix_vdn.py`` (VMAS ``navigation`` through
``VmasEnv``, ``MultiAgentMLP`` + ``QValueModule``, ``EGreedyModule``, a ``Collector``, a
``TensorDictReplayBuffer``, ``SoftUpdate``, the loss's ``"loss"``), with only the imports, the
network/mixer construction and the loss construction changed (docs page "Porting TorchRL's
qmix_vdn.py to GDQ"). The other tests pin the layout that loop hands the losses, and that every
wrong input names the key, the shape it got, the shape it wants and the fix.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Categorical, Composite
from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule, SafeSequential
from torchrl.modules.models.multiagent import VDNMixer
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_gdq.modules import (
    DuelingHead,
    DuelingQModule,
    GlobalValueMixer,
    MultiAgentDuelingNet,
    OthersMeanMixer,
)
from torchrl_gdq.objectives import BranchingDQNLoss, BranchingMixerDQNLoss, GDQLoss

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

N, K, F = 3, 5, 6
AGENT_KEYS = [("agents", "state_value"), ("agents", "advantage"), ("agents", "action_value")]


def _torchrl_qnet(n_agents: int = N, n_actions: int = K, n_obs: int = F) -> SafeSequential:
    """The reference script's policy network, with DuelingHead around its MultiAgentMLP."""
    mlp = MultiAgentMLP(n_obs, 1 + n_actions, n_agents, centralized=False, share_params=True)
    net = DuelingHead(mlp)
    module = TensorDictModule(net, in_keys=[("agents", "observation")], out_keys=AGENT_KEYS)
    action = Categorical(n_actions, shape=(n_agents,))
    spec = Composite(agents=Composite(action=action, shape=(n_agents,)))
    value_module = QValueModule(
        action_value_key=("agents", "action_value"),
        out_keys=[
            ("agents", "action"),
            ("agents", "action_value"),
            ("agents", "chosen_action_value"),
        ],
        spec=spec,
        action_space=None,
    )
    return SafeSequential(module, value_module)


def _vmas_batch(B: int = 8, seed: int = 0) -> TensorDict:
    """A replay sample in the layout of the reference loop: categorical actions [B, N], the
    team reward at the root [B, 1] (the per-agent one deleted), root done/terminated [B, 1]."""
    g = torch.Generator().manual_seed(seed)
    term = torch.rand(B, 1, generator=g) < 0.3
    return TensorDict(
        {
            ("agents", "observation"): torch.randn(B, N, F, generator=g),
            ("agents", "action"): torch.randint(K, (B, N), generator=g),
            ("next", "agents", "observation"): torch.randn(B, N, F, generator=g),
            ("next", "reward"): torch.randn(B, 1, generator=g),
            ("next", "done"): term.clone(),
            ("next", "terminated"): term,
        },
        [B],
    )


def _losses() -> dict[str, torch.nn.Module]:
    torch.manual_seed(0)
    qnet = _torchrl_qnet()
    estimator = TensorDictModule(
        GlobalValueMixer(N), in_keys=[("agents", "state_value")], out_keys=["state_value"]
    )
    vdn = TensorDictModule(
        VDNMixer(N, device="cpu"),
        in_keys=[("agents", "chosen_action_value")],
        out_keys=["chosen_action_value"],
    )
    return {
        "gdq": GDQLoss(qnet, estimator),
        "iql": BranchingDQNLoss(qnet),
        "vdn": BranchingMixerDQNLoss(qnet, vdn),
    }


# -- the layout -----------------------------------------------------------------------------
def test_torchrl_layout_equals_the_packages_own():
    """A categorical action [B, N] is one branch; a root team reward and termination [B, 1]
    are every agent's: the losses give what they give on [B, N, 1] / [B, N, 1, ...] data. The
    root reward is the team return as it is: VDN's default sum of the G_i equals it when each
    agent holds a 1/N share."""
    torch.manual_seed(0)
    data = _vmas_batch()
    own = data.clone()
    own["agents", "action"] = data["agents", "action"].unsqueeze(-1)
    own["next", "agents", "terminated"] = data["next", "terminated"].unsqueeze(-2).expand(-1, N, -1)
    del own["next", "reward"], own["next", "terminated"], own["next", "done"]
    team = data["next", "reward"].unsqueeze(-2).expand(-1, N, -1)
    for name, loss in _losses().items():
        own["next", "agents", "reward"] = team / N if name == "vdn" else team
        torchrl_out = loss(data.clone())
        own_out = loss(own.clone())
        torch.testing.assert_close(torchrl_out, own_out, msg=name)
    # a DuelingQModule of one branch reads the same [B, N] data
    qnet = DuelingQModule(MultiAgentDuelingNet(F, N, 1, K))
    out = GDQLoss(qnet, TensorDictModule(OthersMeanMixer(N), [AGENT_KEYS[0]], ["state_value"]))(
        data
    )
    assert torch.isfinite(out["loss"]) and data["td_error"].shape == (8, 1)


def test_a_root_termination_stops_every_agent_together():
    """With the team's termination at the root, a terminated transition bootstraps for no
    agent: its TD target is the reward alone."""
    loss = _losses()["iql"]
    data = _vmas_batch(B=4)
    data["next", "terminated"] = torch.tensor([[True], [False], [True], [False]])
    del data["next", "done"]
    loss(data)
    tr = loss._transition(data)
    assert tr.nonterminal[:, :, 0].tolist() == [[0.0] * N, [1.0] * N, [0.0] * N, [1.0] * N]
    torch.testing.assert_close(tr.reward, data["next", "reward"].unsqueeze(-2).expand(-1, N, -1))


def test_the_three_losses_return_the_same_kinds_of_keys():
    """``loss`` (what to minimise) and the same diagnostics in every loss; GDQ adds its two
    parts (detached) and its estimator's diagnostics, the mixer loss ``global_value_mean``."""
    shared = {
        "loss",
        "agent_value_mean",
        "agent_value_std",
        "target_mean",
        "td_abs_mean",
        "terminal_fraction",
    }
    extra = {
        "gdq": {
            "loss_agents",
            "loss_global",
            "global_value_mean",
            "next_global_value_mean",
            "global_td_abs_mean",
        },
        "iql": set(),
        "vdn": {"global_value_mean"},
    }
    for name, loss in _losses().items():
        out = loss(_vmas_batch())
        assert set(out.keys()) == shared | extra[name] == set(loss.out_keys), name
        assert out["loss"].requires_grad
        assert all(not v.requires_grad for k, v in out.items() if k != "loss"), name
        # torchrl's Trainer sums every "loss*" entry: the gradient is still the loss's alone
        summed = sum(v for k, v in out.items() if k.startswith("loss"))
        grads = torch.autograd.grad(
            summed, list(loss.parameters()), allow_unused=True, retain_graph=True
        )
        ref = torch.autograd.grad(out["loss"], list(loss.parameters()), allow_unused=True)
        for a, b in zip(grads, ref, strict=True):
            assert (a is None) == (b is None)
            if a is not None:
                torch.testing.assert_close(a, b)


# -- errors a TorchRL user meets ------------------------------------------------------------
def test_a_network_without_value_and_advantage_is_refused_at_construction():
    mlp = MultiAgentMLP(F, K, n_agents=N, centralized=False, share_params=True, depth=1)
    plain = TensorDictModule(mlp, in_keys=[("agents", "observation")], out_keys=[AGENT_KEYS[2]])
    for make in (
        lambda: GDQLoss(plain, TensorDictModule(GlobalValueMixer(N), [AGENT_KEYS[0]], ["v"])),
        lambda: BranchingDQNLoss(plain),
    ):
        with pytest.raises(ValueError, match="needs a dueling agent network") as err:
            make()
        text = str(err.value)
        assert "('agents', 'state_value')" in text and "('agents', 'advantage')" in text
        assert "this network writes [('agents', 'action_value')]" in text
        assert "DuelingQModule" in text and "DuelingHead" in text and "1 + K" in text


def test_qmixer_keys_are_refused_with_gdqs_own():
    loss = _losses()["gdq"]
    with pytest.raises(
        ValueError, match=r"set_keys\(global_value=\.\.\., local_value=\.\.\.\)"
    ) as err:
        loss.set_keys(local_value=("agents", "chosen_action_value"), global_value="x")
    assert "state_value" in str(err.value) and "global_state_value" in str(err.value)
    assert len(str(err.value)) < 600  # a message, not a dump of the accepted keys
    loss.set_keys(action_value=("agents", "action_value"), action=("agents", "action"))
    # the mixer loss keeps torchrl's QMixerLoss names
    _losses()["vdn"].set_keys(local_value=("agents", "chosen_action_value"))


def test_torchrls_loss_arguments_work_as_in_torchrl():
    torch.manual_seed(0)
    qnet = _torchrl_qnet()
    estimator = TensorDictModule(GlobalValueMixer(N), [AGENT_KEYS[0]], ["state_value"])
    loss = GDQLoss(qnet, estimator, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    assert loss.gamma.item() == pytest.approx(0.9)
    assert {"target_agent_network_params", "target_global_value_network_params"} <= {
        n for n, _ in loss.named_children()
    }
    SoftUpdate(loss, eps=0.99).step()
    with pytest.raises(TypeError, match="gamma"):
        GDQLoss(qnet, estimator, gamma=0.9)


def _named(err, *fragments):
    text = str(err.value)
    for fragment in fragments:
        assert fragment in text, (fragment, text)


@pytest.mark.parametrize("name", ["gdq", "iql", "vdn"])
def test_every_wrong_input_is_named_with_shape_and_fix(name):
    loss = _losses()[name]

    def run(edit):
        data = _vmas_batch()
        edit(data)
        return loss(data)

    with pytest.raises(ValueError) as err:  # a one-hot action
        run(lambda d: d.set(("agents", "action"), torch.zeros(8, N, K, 2, dtype=torch.long)))
    _named(err, "('agents', 'action')", "(8, 3, 5, 2)", "[*B, N]", "Fix", "Categorical")
    with pytest.raises(ValueError) as err:
        run(lambda d: d.set(("agents", "action"), d["agents", "action"].float()))
    _named(err, "('agents', 'action')", "torch.float32", "int64", "Fix")
    with pytest.raises(ValueError) as err:  # out of range
        run(lambda d: d["agents", "action"].__setitem__((0, 1), K))
    _named(err, "('agents', 'action')", f"[0, {K}]", f"[0, {K})", "Fix")
    with pytest.raises(ValueError) as err:  # a negative index
        run(lambda d: d["agents", "action"].__setitem__((0, 1), -1))
    _named(err, f"[-1, {K - 1}]", f"[0, {K})")
    with pytest.raises(KeyError) as err:  # no termination anywhere: terminated named first
        run(lambda d: (d.del_(("next", "terminated")), d.del_(("next", "done"))))
    _named(err, "no ('next', 'agents', 'terminated')", "('next', 'terminated')", "done", "Fix")
    text = str(err.value)
    assert text.index("terminated") < text.index("done")
    with pytest.raises(ValueError) as err:  # float termination
        run(lambda d: d.set(("next", "terminated"), d["next", "terminated"].float()))
    _named(err, "('next', 'terminated')", "torch.float32", "bool", "Fix")
    with pytest.raises(ValueError) as err:  # a reward of the wrong shape
        run(lambda d: d.set(("next", "reward"), torch.zeros(8, 2)))
    _named(err, "('next', 'reward')", "(8, 2)", "[*B, N, 1] = (8, 3, 1)", "[*B, 1] = (8, 1)")
    with pytest.raises(KeyError) as err:  # no reward
        run(lambda d: d.del_(("next", "reward")))
    _named(err, "('next', 'agents', 'reward')", "('next', 'reward')", "Fix")
    with pytest.raises(ValueError) as err:  # non-finite reward
        run(lambda d: d["next", "reward"].__setitem__((2, 0), float("nan")))
    _named(err, "('next', 'reward') has 1 non-finite", "expected finite rewards", "Fix")
    with pytest.raises(ValueError) as err:
        run(lambda d: d.set("steps_to_next_obs", torch.zeros(8, 1, dtype=torch.long)))
    _named(err, "'steps_to_next_obs'", "down to 0", ">= 1", "Fix")
    with pytest.raises(ValueError) as err:
        run(lambda d: d.set("steps_to_next_obs", torch.ones(8, 1)))
    _named(err, "'steps_to_next_obs'", "torch.float32", "int64")
    with pytest.raises(ValueError) as err:
        run(lambda d: d.set("steps_to_next_obs", torch.ones(8, 2, dtype=torch.long)))
    _named(err, "'steps_to_next_obs'", "(8, 2)", "[*B, 1]")
    with pytest.raises(KeyError) as err:  # the observation the network reads
        run(lambda d: d.del_(("next", "agents", "observation")))
    _named(err, "('agents', 'observation')")
    # a missing steps_to_next_obs is one step: gamma ** 1
    data = _vmas_batch()
    one = data.clone()
    one["steps_to_next_obs"] = torch.ones(8, 1, dtype=torch.long)
    torch.testing.assert_close(loss(data), loss(one))


def test_a_network_output_of_the_wrong_shape_is_named_as_the_networks():
    torch.manual_seed(0)
    qnet = DuelingQModule(MultiAgentDuelingNet(F, N, 2, K))  # two branches
    loss = BranchingDQNLoss(qnet)
    with pytest.raises(ValueError) as err:  # a [B, N] action is one branch
        loss(_vmas_batch())
    _named(
        err, "('agents', 'advantage') in the agent network's output", "(8, 3, 2, 5)", "(8, 3, 1)"
    )


def test_value_checks_run_once_off_the_cpu_and_on_demand():
    """On CPU every batch is checked; elsewhere the first batch only (a check reads the device
    on the host); ``check_batch`` checks on demand and writes nothing."""
    loss = _losses()["iql"]
    bad = _vmas_batch()
    bad["agents", "action"][0, 0] = K
    with pytest.raises(ValueError, match="holds indices"):
        loss.check_batch(bad)
    assert "td_error" not in bad
    loss(_vmas_batch())
    with pytest.raises(ValueError, match="holds indices"):  # on the CPU: every batch
        loss(bad)


# -- the reference loop ---------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")
def test_qmix_vdn_loop_trains_with_gdq():
    """TorchRL's qmix_vdn.py loop, small (2 agents, 16 iterations of 1000 frames, 25-45 s on one
    core; the script's own scale is 60k frames per iteration): the team's return per episode
    rises from the random policy's, about -0.5, to above 0 (about +0.6 at this seed)."""
    pytest.importorskip("vmas")
    from torchrl.collectors import Collector
    from torchrl.data import TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.data.replay_buffers.storages import LazyTensorStorage
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.envs.libs.vmas import VmasEnv

    torch.manual_seed(0)
    max_steps, frames_per_batch, n_iters, minibatch, epochs, lr, tau = (
        50,
        1000,
        16,
        250,
        4,
        1e-3,
        0.02,
    )
    env = VmasEnv(
        scenario="navigation",
        num_envs=frames_per_batch // max_steps,
        continuous_actions=False,
        max_steps=max_steps,
        device="cpu",
        seed=0,
        n_agents=2,
    )
    env = TransformedEnv(
        env, RewardSum(in_keys=[env.reward_key], out_keys=[("agents", "episode_reward")])
    )
    # -- changed: a dueling head on the MLP, so the net writes V and A beside Q ------------
    net = DuelingHead(
        MultiAgentMLP(
            n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
            n_agent_outputs=1 + env.full_action_spec["agents", "action"].space.n,
            n_agents=env.n_agents,
            centralized=False,
            share_params=True,
            depth=2,
            num_cells=64,
            activation_class=nn.Tanh,
        )
    )
    module = TensorDictModule(net, in_keys=[("agents", "observation")], out_keys=AGENT_KEYS)
    # -- unchanged ----------------------------------------------------------------------------
    value_module = QValueModule(
        action_value_key=("agents", "action_value"),
        out_keys=[env.action_key, ("agents", "action_value"), ("agents", "chosen_action_value")],
        spec=env.full_action_spec_unbatched,
        action_space=None,
    )
    qnet = SafeSequential(module, value_module)
    qnet_explore = TensorDictSequential(
        qnet,
        EGreedyModule(
            eps_init=0.3,
            eps_end=0,
            annealing_num_steps=frames_per_batch * n_iters // 2,
            action_key=env.action_key,
            spec=env.full_action_spec_unbatched,
        ),
    )
    # -- changed: GDQ's estimator of the state values in place of QMixer/VDNMixer ------------
    mixer = TensorDictModule(
        GlobalValueMixer(n_agents=env.n_agents),
        in_keys=[("agents", "state_value")],
        out_keys=["state_value"],
    )
    # -- unchanged ----------------------------------------------------------------------------
    collector = Collector(
        env,
        qnet_explore,
        frames_per_batch=frames_per_batch,
        total_frames=frames_per_batch * n_iters,
    )
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=minibatch,
    )
    # -- changed: the loss (QMixerLoss's local_value/global_value keys dropped) -------------
    loss_module = GDQLoss(qnet, mixer, delay_value=True)
    loss_module.set_keys(action_value=("agents", "action_value"), action=env.action_key)
    # -- unchanged ----------------------------------------------------------------------------
    loss_module.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    target_net_updater = SoftUpdate(loss_module, eps=1 - tau)
    optim = torch.optim.Adam(loss_module.parameters(), lr)

    rewards = []
    for tensordict_data in collector:
        tensordict_data.set(
            ("next", "reward"), tensordict_data.get(("next", env.reward_key)).mean(-2)
        )
        del tensordict_data["next", env.reward_key]
        rewards.append(tensordict_data["next", "reward"].mean().item() * max_steps)  # per episode
        replay_buffer.extend(tensordict_data.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames_per_batch // minibatch):
                loss_vals = loss_module(replay_buffer.sample())
                loss_vals["loss"].backward()
                torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 10.0)
                optim.step()
                optim.zero_grad()
                target_net_updater.step()
        qnet_explore[1].step(frames=tensordict_data.numel())
        collector.update_policy_weights_()
    collector.shutdown()
    env.close()
    first, last = rewards[0], sum(rewards[-4:]) / 4  # the team's return per episode
    assert last > first + 0.5, rewards
