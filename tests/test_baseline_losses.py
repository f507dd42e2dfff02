"""IQL / VDN / QMIX losses against numbers computed by hand, with terminal masking."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.modules.models.multiagent import QMixer, VDNMixer
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_gdq import (
    BranchingDQNLoss,
    BranchingMixerDQNLoss,
    DuelingQModule,
    GDQLoss,
    GlobalValueMixer,
    MultiAgentDuelingNet,
)

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

B, N, K, GAMMA, S = 3, 2, 3, 0.9, 4
TARGET_A_SCALE = [[-1.0, 0.5, 2.0], [1.5, -0.5, 1.0]]
TERMINAL = torch.tensor([[[False], [True]], [[True], [True]], [[False], [False]]])
LOCAL = ("agents", "chosen_action_value")


def _set_stub_target(loss, D):
    tgt = loss.target_agent_network_params["module"]
    tgt["v_scale"].data.fill_(2.0)
    tgt["a_scale"].data.copy_(torch.tensor(TARGET_A_SCALE[:D]))
    return (2.0, TARGET_A_SCALE[:D])


@pytest.mark.parametrize(
    "D, delay_value, steps, weight, loss_function, branch_loss",
    [
        (1, True, None, None, "l2", "each"),
        (2, True, [[3], [1], [2]], [0.5, 1.0, 0.25], "l2", "each"),
        (2, False, [[3], [3], [3]], None, "smooth_l1", "each"),
        (2, True, [[3], [1], [2]], [0.5, 1.0, 0.25], "smooth_l1", "mean"),
    ],
)
def test_iql_matches_hand_computation(
    D, delay_value, steps, weight, loss_function, branch_loss, stub_qnet, make_batch, hand
):
    data = make_batch(
        B,
        N,
        D,
        K,
        terminated=TERMINAL,
        steps=None if steps is None else torch.tensor(steps),
        weight=None if weight is None else torch.tensor(weight),
        seed=5,
    )
    loss = BranchingDQNLoss(
        stub_qnet(D, K),
        delay_value=delay_value,
        loss_function=loss_function,
        branch_loss=branch_loss,
    ).make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    target = _set_stub_target(loss, D) if delay_value else None
    agents = hand.agents(data, D, K, target)
    G, alive, disc, w = hand.transition(data, GAMMA)
    losses, prio = [], []
    for b, row in enumerate(agents):
        tds = [
            G[b][i] + disc[b] * alive[b][i] * (a["v_next"] + a["adv_next"]) - q
            for i, a in enumerate(row)
            for q in (a["q"] if branch_loss == "each" else [sum(a["q"]) / D])
        ]
        losses.append(sum(hand.elementwise(t, loss_function) for t in tds) / len(tds))
        prio.append([sum(abs(t) for t in tds) / len(tds)])
    expected = sum(wb * lb for wb, lb in zip(w, losses, strict=True)) / sum(w)
    assert loss(data)["loss"].item() == pytest.approx(expected, rel=1e-5)
    torch.testing.assert_close(data["td_error"], torch.tensor(prio))


def _qmix_by_hand(params, u: list[float], state: list[float]) -> float:
    """QMIX (Rashid et al., 2018): y = elu(u W1(s) + b1(s)) . w2(s) + V(s), |.| on W1, w2."""
    p = {k: v.detach() for k, v in params["module"].items(True, True)}
    s = torch.tensor(state)
    E = p["hyper_b_1", "bias"].numel()
    w1 = (p["hyper_w_1", "weight"] @ s + p["hyper_w_1", "bias"]).abs().view(N, E)
    b1 = p["hyper_b_1", "weight"] @ s + p["hyper_b_1", "bias"]
    hidden = torch.nn.functional.elu(torch.tensor(u) @ w1 + b1)
    w2 = (p["hyper_w_final", "weight"] @ s + p["hyper_w_final", "bias"]).abs()
    v = p["V", "2", "weight"] @ torch.relu(p["V", "0", "weight"] @ s + p["V", "0", "bias"])
    return float(hidden @ w2 + v[0] + p["V", "2", "bias"][0])


@pytest.mark.parametrize("mixer", ["vdn", "qmix"])
@pytest.mark.parametrize("D, team_reward, steps", [(1, "sum", None), (2, "mean", [[3], [2], [1]])])
@pytest.mark.parametrize("termination", ["agents", "survival"])
def test_mixer_losses_match_hand_computation(
    mixer, D, team_reward, steps, termination, stub_qnet, make_batch, hand
):
    torch.manual_seed(0)
    data = make_batch(
        B,
        N,
        D,
        K,
        terminated=TERMINAL,
        steps=None if steps is None else torch.tensor(steps),
        seed=7,
    )
    data["state"] = torch.randn(B, S)
    data["next", "state"] = torch.randn(B, S)
    if mixer == "vdn":
        net = TensorDictModule(
            VDNMixer(N, device="cpu"), in_keys=[LOCAL], out_keys=["chosen_action_value"]
        )
    else:
        net = TensorDictModule(
            QMixer(state_shape=(S,), mixing_embed_dim=5, n_agents=N, device="cpu"),
            in_keys=[LOCAL, "state"],
            out_keys=["chosen_action_value"],
        )
    loss = BranchingMixerDQNLoss(
        stub_qnet(D, K), net, team_reward=team_reward, termination=termination
    ).make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    target = _set_stub_target(loss, D)
    with torch.no_grad():  # a target mixer different from the online one
        for p in loss.target_mixer_network_params.values(True, True):
            p.mul_(-0.5)

    def mix(params, u, state):
        return sum(u) if mixer == "vdn" else _qmix_by_hand(params, u, state)

    agents = hand.agents(data, D, K, target)
    G, alive, disc, _ = hand.transition(data, GAMMA)
    states, next_states = data["state"].tolist(), data["next", "state"].tolist()
    losses, prio = [], []
    for b, row in enumerate(agents):
        q_tot = mix(loss.mixer_network_params, [sum(a["q"]) / D for a in row], states[b])
        u_next = [alive[b][i] * (a["v_next"] + a["adv_next"]) for i, a in enumerate(row)]
        next_tot = mix(loss.target_mixer_network_params, u_next, next_states[b])
        R = sum(G[b]) if team_reward == "sum" else sum(G[b]) / N
        # "agents": no bootstrap once every agent terminated; "survival": the surviving share
        scale = max(alive[b]) if termination == "agents" else sum(alive[b]) / N
        y = R + disc[b] * scale * next_tot
        losses.append((y - q_tot) ** 2)
        prio.append([abs(y - q_tot)])
    out = loss(data)
    assert out["loss"].item() == pytest.approx(sum(losses) / B, rel=1e-5)
    torch.testing.assert_close(data["td_error"], torch.tensor(prio))


def test_qmix_needs_the_global_state(stub_qnet, make_batch):
    net = TensorDictModule(
        QMixer(state_shape=(S,), mixing_embed_dim=5, n_agents=N, device="cpu"),
        in_keys=[LOCAL, "state"],
        out_keys=["chosen_action_value"],
    )
    loss = BranchingMixerDQNLoss(stub_qnet(2, K), net)
    assert "state" in loss.in_keys and ("next", "state") in loss.in_keys
    data = make_batch(B, N, 2, K)
    data["state"] = torch.randn(B, S)
    with pytest.raises(KeyError, match=r"'next', 'state'"):
        loss(data)


def _real_net(n_agents=3, F=6, D=2):
    torch.manual_seed(0)
    return DuelingQModule(MultiAgentDuelingNet(F, n_agents, D, K))


def test_iql_equals_gdq_without_global_value(make_batch):
    """GDQ with w=0 bootstraps on V_i'(s') + mean_d Ã: exactly IQL's mean_d Q'(s', a*)."""
    data = make_batch(8, 3, 2, K, obs_features=6, terminated=torch.rand(8, 3, 1) < 0.3)
    data["steps_to_next_obs"] = torch.randint(1, 4, (8, 1))
    mixer = TensorDictModule(
        GlobalValueMixer(3), in_keys=[("agents", "state_value")], out_keys=["state_value"]
    )
    gdq = GDQLoss(_real_net(), mixer, global_value_weight=0.0)
    iql = BranchingDQNLoss(_real_net())
    gdq_data, iql_data = data.clone(), data.clone()
    torch.testing.assert_close(gdq(gdq_data)["loss_agents"], iql(iql_data)["loss"])
    gdq = GDQLoss(_real_net(), mixer, global_value_weight=0.0)
    iql = BranchingDQNLoss(_real_net())
    gdq_out, iql_out = gdq(data.clone()), iql(data.clone())
    for key in ("target_mean", "td_abs_mean", "agent_value_mean", "terminal_fraction"):
        torch.testing.assert_close(gdq_out[key], iql_out[key])
    torch.testing.assert_close(gdq_data["td_error"], iql_data["td_error"])


@pytest.mark.parametrize("loss_cls", ["iql", "vdn"])
def test_baselines_grad_td_error_and_updaters(loss_cls, make_batch):
    net = _real_net()
    if loss_cls == "iql":
        loss = BranchingDQNLoss(net)
    else:
        vdn = TensorDictModule(
            VDNMixer(3, device="cpu"), in_keys=[LOCAL], out_keys=["chosen_action_value"]
        )
        loss = BranchingMixerDQNLoss(net, vdn)
    update = SoftUpdate(loss, tau=0.5)
    data = make_batch(6, 3, 2, K, obs_features=6).reshape(2, 3)
    out = loss(data)
    out["loss"].backward()
    assert data["td_error"].shape == (2, 3, 1)
    assert all(p.grad is not None for p in loss.agent_network_params.values(True, True))
    assert set(loss.out_keys) == set(out.keys())
    update.step()


def test_baseline_switches_are_checked():
    vdn = TensorDictModule(
        VDNMixer(3, device="cpu"), in_keys=[LOCAL], out_keys=["chosen_action_value"]
    )
    with pytest.raises(ValueError, match="team_reward"):
        BranchingMixerDQNLoss(_real_net(), vdn, team_reward="max")
    with pytest.raises(ValueError, match="termination"):
        BranchingMixerDQNLoss(_real_net(), vdn, termination="all")
    with pytest.raises(TypeError, match="mixer_network"):
        BranchingMixerDQNLoss(_real_net(), VDNMixer(3, device="cpu"))
    with pytest.raises(TypeError, match="agent_network"):
        BranchingDQNLoss(MultiAgentDuelingNet(6, 3, 2, K))
    with pytest.raises(
        ValueError, match=r"branch_loss must be one of \('each', 'mean'\), got 'sum'"
    ):
        BranchingDQNLoss(_real_net(), branch_loss="sum")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_baselines_on_cuda(make_batch):
    qmix = TensorDictModule(
        QMixer(state_shape=(S,), mixing_embed_dim=8, n_agents=3, device="cuda"),
        in_keys=[LOCAL, "state"],
        out_keys=["chosen_action_value"],
    )
    data = make_batch(8, 3, 2, K, obs_features=6, steps=torch.full((8, 1), 3))
    data["state"], data["next", "state"] = torch.randn(8, S), torch.randn(8, S)
    data = data.to("cuda")
    for loss in (BranchingDQNLoss(_real_net()), BranchingMixerDQNLoss(_real_net(), qmix)):
        loss = loss.to("cuda")
        loss(data)["loss"].backward()
        assert data["td_error"].device.type == "cuda"
