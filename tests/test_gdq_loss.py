"""GDQLoss against numbers computed by hand from the equations (the paper, section III)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.objectives import HardUpdate, SoftUpdate, ValueEstimators

from torchrl_gdq import (
    BranchingDQNLoss,
    DuelingQModule,
    GDQLoss,
    GlobalValueMixer,
    MultiAgentDuelingNet,
    OthersMeanMixer,
)

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

B, N, K, GAMMA = 3, 2, 3, 0.9
TARGET_A_SCALE = [[-1.0, 0.5, 2.0], [1.5, -0.5, 1.0]]  # flips some argmaxes: double Q matters
EST_ONLINE = ([1.0, -0.5], 0.3)
EST_TARGET = ([0.7, 0.2], -0.1)


def reference(data: TensorDict, D: int, case: dict, hand) -> dict:
    """GDQ's losses and priorities, scalar by scalar, from the equations."""
    target = (2.0, TARGET_A_SCALE[:D]) if case["delay_value"] else None
    agents = hand.agents(data, D, K, target)
    G, alive, disc, weight = hand.transition(data, GAMMA)
    w, lf = case["w"], case["loss_function"]
    v_key = "v_next" if case["delay_value"] else "v_next_online"
    est_next = EST_TARGET if case["delay_value"] else EST_ONLINE

    agent_losses, global_losses, priorities, targets = [], [], [], []
    for b, row in enumerate(agents):
        vg_next = sum(c * a[v_key] for c, a in zip(est_next[0], row, strict=True)) + est_next[1]
        vg = sum(c * a["v"] for c, a in zip(EST_ONLINE[0], row, strict=True)) + EST_ONLINE[1]
        y = [
            G[b][i] + disc[b] * alive[b][i] * (w * vg_next + (1 - w) * a[v_key] + a["adv_next"])
            for i, a in enumerate(row)
        ]
        fitted = (lambda a: a["q"]) if case["branch"] == "each" else (lambda a: [sum(a["q"]) / D])
        tds = [y[i] - q for i, a in enumerate(row) for q in fitted(a)]
        agent_losses.append(sum(hand.elementwise(t, lf) for t in tds) / len(tds))
        abs_tds = [abs(t) for t in tds]
        priorities.append(
            max(abs_tds) if case["priority"] == "max" else sum(abs_tds) / len(abs_tds)
        )
        targets += y
        mask = sum(alive[b]) / N  # the surviving share
        team = (lambda x: sum(x) / N) if case["team"] == "mean" else sum
        y_c = team(G[b]) + disc[b] * mask * vg_next
        if case["fit"] == "action":  # the agents' advantages, masked by their own termination
            y_c += disc[b] * team([alive[b][i] * a["adv_next"] for i, a in enumerate(row)])
            vg += team([sum(a["q"]) / D - a["v"] for a in row])  # mean_d Ã_i^d(s, a_d)
        global_losses.append(hand.elementwise(y_c - vg, lf))
    wsum = sum(weight)
    return {
        "loss_agents": sum(wb * lb for wb, lb in zip(weight, agent_losses, strict=True)) / wsum,
        "loss_global": sum(wb * lb for wb, lb in zip(weight, global_losses, strict=True)) / wsum,
        "td_error": [[p] for p in priorities],
        "target_mean": sum(targets) / len(targets),
    }


def _gdq(stub_qnet, linear_mixer, D: int, case: dict) -> GDQLoss:
    loss = GDQLoss(
        stub_qnet(D, K),
        linear_mixer(N, ("agents", "state_value"), "state_value"),
        delay_value=case["delay_value"],
        estimator_fit=case["fit"],
        global_value_weight=case["w"],
        team_reward=case["team"],
        loss_function=case["loss_function"],
        priority_reduction=case["priority"],
        branch_loss=case["branch"],
    ).make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    est = loss.global_value_network_params["module"]
    est["coef"].data.copy_(torch.tensor(EST_ONLINE[0]))
    est["bias"].data.fill_(EST_ONLINE[1])
    if case["delay_value"]:
        est_t = loss.target_global_value_network_params["module"]
        est_t["coef"].data.copy_(torch.tensor(EST_TARGET[0]))
        est_t["bias"].data.fill_(EST_TARGET[1])
        tgt = loss.target_agent_network_params["module"]
        tgt["v_scale"].data.fill_(2.0)
        tgt["a_scale"].data.copy_(torch.tensor(TARGET_A_SCALE[:D]))
    return loss


SOME_TERMINAL = torch.tensor([[[False], [True]], [[False], [False]], [[True], [False]]])
ALL_TERMINAL = torch.tensor([[[True], [True]], [[False], [True]], [[False], [False]]])
BASE = dict(
    delay_value=True,
    w=1.0,
    team="mean",
    loss_function="l2",
    priority="mean",
    branch="each",
    fit="state",
    terminated=None,
    steps=None,
    weight=None,
)
CASES = {
    "D1-paper-defaults": dict(D=1),
    "D2-paper-defaults": dict(D=2),
    "D2-terminal-n3": dict(D=2, terminated=SOME_TERMINAL, steps=[[3], [1], [3]]),
    "D2-no-delay-all-terminal": dict(
        D=2, terminated=ALL_TERMINAL, steps=[[3], [3], [2]], delay_value=False
    ),
    "D1-no-delay-sum": dict(
        D=1, terminated=SOME_TERMINAL, steps=[[3], [3], [3]], delay_value=False, team="sum"
    ),
    "D2-half-online-huber-PER-max": dict(
        D=2,
        terminated=SOME_TERMINAL,
        w=0.5,
        delay_value=False,
        loss_function="smooth_l1",
        weight=[0.2, 1.0, 0.5],
        priority="max",
    ),
    "D2-half-target-V-PER": dict(
        D=2, terminated=ALL_TERMINAL, steps=[[3], [1], [3]], w=0.5, weight=[1.0, 0.3, 0.6]
    ),
    "D2-branch-mean-terminal-huber-PER-max": dict(
        D=2,
        terminated=SOME_TERMINAL,
        steps=[[3], [1], [3]],
        branch="mean",
        loss_function="smooth_l1",
        weight=[0.2, 1.0, 0.5],
        priority="max",
    ),
    "D1-all-n3": dict(D=1, terminated=ALL_TERMINAL, steps=[[3], [3], [3]]),
    "D2-fit-action-terminal-n3": dict(
        D=2, terminated=SOME_TERMINAL, steps=[[3], [1], [3]], fit="action"
    ),
    "D2-fit-action-sum-all-huber-PER": dict(
        D=2,
        terminated=ALL_TERMINAL,
        fit="action",
        team="sum",
        loss_function="smooth_l1",
        weight=[1.0, 0.3, 0.6],
    ),
    "D2-half-fit-action-all-PER": dict(
        D=2, terminated=ALL_TERMINAL, w=0.5, fit="action", weight=[0.2, 1.0, 0.5]
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_gdq_matches_hand_computation(name, stub_qnet, linear_mixer, make_batch, hand):
    case = {**BASE, **CASES[name]}
    D = case.pop("D")
    steps = None if case["steps"] is None else torch.tensor(case["steps"])
    weight = None if case["weight"] is None else torch.tensor(case["weight"])
    data = make_batch(B, N, D, K, terminated=case["terminated"], steps=steps, weight=weight, seed=3)
    loss = _gdq(stub_qnet, linear_mixer, D, case)
    out = loss(data)
    ref = reference(data, D, case, hand)
    for key in ("loss_agents", "loss_global", "target_mean"):
        assert out[key].item() == pytest.approx(ref[key], rel=1e-5, abs=1e-6), key
    assert out["loss"].item() == pytest.approx(ref["loss_agents"] + ref["loss_global"], rel=1e-5)
    torch.testing.assert_close(data["td_error"], torch.tensor(ref["td_error"]))


def test_double_q_target_differs_from_online(stub_qnet, linear_mixer, make_batch):
    """The hand-set target copy must matter: otherwise the reference tests above prove little."""
    data = make_batch(B, N, 2, K, seed=3)
    with_target = _gdq(stub_qnet, linear_mixer, 2, BASE)(data.clone())["loss_agents"]
    case = {**BASE, "delay_value": False}
    without = _gdq(stub_qnet, linear_mixer, 2, case)(data.clone())["loss_agents"]
    assert not torch.isclose(with_target, without)


PER_AGENT_ONLINE = ([[1.0, -0.5], [0.25, 2.0]], [0.3, -0.2])  # V_G,i = sum_j W_ij v_j + b_i
PER_AGENT_TARGET = ([[0.7, 0.2], [-0.4, 0.9]], [-0.1, 0.05])


@pytest.mark.parametrize("w, fit", [(1.0, "state"), (0.5, "state"), (0.5, "action")])
def test_per_agent_estimator_matches_hand_computation(w, fit, stub_qnet, make_batch, hand):
    """One V_G,i per agent: y_i = G_i + g^n (1-t_i)(w V_G,i' + (1-w) V_i' + Ã_i');
    y_c,i = G_i + g^n (1-t_i) V_G,i' fitted by V_G,i (``fit="state"``), or
    y_c,i = G_i + g^n (1-t_i)(V_G,i' + Ã_i') by V_G,i + Ã_i(s, a) (``"action"``);
    team_reward plays no part."""
    D = 2
    steps, weight = torch.tensor([[3], [1], [2]]), torch.tensor([0.2, 1.0, 0.5])
    data = make_batch(B, N, D, K, terminated=SOME_TERMINAL, steps=steps, weight=weight, seed=4)
    estimator = GlobalValueMixer(N, per_agent=True, num_cells=())
    loss = GDQLoss(
        stub_qnet(D, K),
        TensorDictModule(estimator, [("agents", "state_value")], ["state_value"]),
        global_value_weight=w,
        team_reward="sum",  # ignored with one value per agent
        estimator_fit=fit,
    ).make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    for params, (W, bias) in (
        (loss.global_value_network_params, PER_AGENT_ONLINE),
        (loss.target_global_value_network_params, PER_AGENT_TARGET),
    ):
        params["module", "net", "0", "weight"].data.copy_(torch.tensor(W))
        params["module", "net", "0", "bias"].data.copy_(torch.tensor(bias))
    tgt = loss.target_agent_network_params["module"]
    tgt["v_scale"].data.fill_(2.0)
    tgt["a_scale"].data.copy_(torch.tensor(TARGET_A_SCALE))
    out = loss(data)

    agents = hand.agents(data, D, K, (2.0, TARGET_A_SCALE))
    G, alive, disc, pw = hand.transition(data, GAMMA)

    def lin(W, bias, v, i):
        return sum(W[i][j] * v[j] for j in range(N)) + bias[i]

    agent_losses, global_losses = [], []
    for b, row in enumerate(agents):
        v_next = [a["v_next"] for a in row]
        v_now = [a["v"] for a in row]
        per_agent, per_est = [], []
        for i, a in enumerate(row):
            vg_next = lin(*PER_AGENT_TARGET, v_next, i)
            y = G[b][i] + disc[b] * alive[b][i] * (
                w * vg_next + (1 - w) * a["v_next"] + a["adv_next"]
            )
            fitted = lin(*PER_AGENT_ONLINE, v_now, i)
            per_agent += [(y - q) ** 2 for q in a["q"]]
            y_c = G[b][i] + disc[b] * alive[b][i] * vg_next
            if fit == "action":
                fitted += sum(a["q"]) / D - a["v"]
                y_c += disc[b] * alive[b][i] * a["adv_next"]
            per_est.append((y_c - fitted) ** 2)
        agent_losses.append(sum(per_agent) / (N * D))
        global_losses.append(sum(per_est) / N)
    wsum = sum(pw)
    expected_agents = sum(x * y for x, y in zip(pw, agent_losses, strict=True)) / wsum
    expected_global = sum(x * y for x, y in zip(pw, global_losses, strict=True)) / wsum
    assert out["loss_agents"].item() == pytest.approx(expected_agents, rel=1e-5)
    assert out["loss_global"].item() == pytest.approx(expected_global, rel=1e-5)


def test_estimator_output_of_another_shape_is_named(stub_qnet, linear_mixer, make_batch):
    class Broken(torch.nn.Module):
        def forward(self, v):
            return v.squeeze(-1)  # [*B, N]: neither [*B, 1] nor [*B, N, 1]

    loss = GDQLoss(
        stub_qnet(2, K), TensorDictModule(Broken(), [("agents", "state_value")], ["state_value"])
    )
    with pytest.raises(ValueError, match=r"'state_value' has shape \(3, 2\); expected \[\*B, 1\]"):
        loss(make_batch(B, N, 2, K))
    with pytest.raises(ValueError, match=r"\[\*B, 3, 1\], got \(4, 2, 1\)"):
        GlobalValueMixer(3, per_agent=True)(torch.zeros(4, 2, 1))


def _real_loss(n_agents=3, D=2, F=6, estimator="paper", **kwargs) -> GDQLoss:
    """GDQ on real networks: the paper's joint estimator, one per agent, or OthersMeanMixer."""
    torch.manual_seed(0)
    qnet = DuelingQModule(MultiAgentDuelingNet(F, n_agents, D, K))
    module = {
        "paper": lambda: GlobalValueMixer(n_agents),
        "paper_per_agent": lambda: GlobalValueMixer(n_agents, per_agent=True),
        "others_mean": lambda: OthersMeanMixer(n_agents),
    }[estimator]()
    mixer = TensorDictModule(module, in_keys=[("agents", "state_value")], out_keys=["state_value"])
    return GDQLoss(qnet, mixer, **kwargs).make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)


def _grads(loss_value, params):
    return torch.autograd.grad(loss_value, list(params), retain_graph=True, allow_unused=True)


def _nonzero(grads) -> bool:
    return any(g is not None and g.abs().sum() > 0 for g in grads)


@pytest.mark.parametrize("estimator", ["paper", "paper_per_agent", "others_mean"])
def test_loss_is_the_sum_and_its_parts_do_not_cross(estimator, make_batch):
    """``loss`` = ``loss_agents + loss_global`` (the parts detached); the estimator's part sends
    no gradient into the agents (at w = 0 the agents' gradient is IQL's) and the agents' part
    none into the estimator (the estimator's gradient does not depend on w, even bootstrapping
    on its online weights)."""
    data = make_batch(8, 3, 2, K, obs_features=6, terminated=torch.rand(8, 3, 1) < 0.3)
    grads = {}
    for w in (0.0, 1.0):
        loss = _real_loss(estimator=estimator, global_value_weight=w, delay_value=False)
        if estimator == "others_mean":  # away from w = b = 0, where V_G,i = V_i
            with torch.no_grad():
                loss.global_value_network_params["module", "weight"].fill_(0.7)
        out = loss(data.clone())
        torch.testing.assert_close(out["loss"], out["loss_agents"] + out["loss_global"])
        assert not out["loss_agents"].requires_grad and not out["loss_global"].requires_grad
        agent = list(loss.agent_network_params.values(True, True))
        est = list(loss.global_value_network_params.values(True, True))
        grads[w] = (_grads(out["loss"], agent), _grads(out["loss"], est))
        assert _nonzero(grads[w][0]) and _nonzero(grads[w][1])
    torch.manual_seed(0)
    iql = BranchingDQNLoss(DuelingQModule(MultiAgentDuelingNet(6, 3, 2, K)), delay_value=False)
    iql.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    iql_grads = _grads(iql(data.clone())["loss"], list(iql.agent_network_params.values(True, True)))
    for a, b in zip(grads[0.0][0], iql_grads, strict=True):
        torch.testing.assert_close(a, b)
    for a, b in zip(grads[0.0][1], grads[1.0][1], strict=True):
        torch.testing.assert_close(a, b)


def test_others_mean_estimator_starts_with_the_independent_target(make_batch):
    """OthersMeanMixer starts at V_G,i = V_i: the robot loss equals IQL's (w = 0) before any
    update, and the paper's estimator does not."""
    data = make_batch(8, 3, 2, K, obs_features=6, terminated=torch.rand(8, 3, 1) < 0.3)
    gdq = _real_loss(estimator="others_mean")(data.clone())
    iql = _real_loss(estimator="paper_per_agent", global_value_weight=0.0)(data.clone())
    torch.testing.assert_close(gdq["loss_agents"], iql["loss_agents"])
    plain = _real_loss(estimator="paper_per_agent")(data.clone())
    assert not torch.allclose(plain["loss_agents"], iql["loss_agents"])


def test_action_fit_starts_with_the_agents_own_loss(make_batch):
    """With ``estimator_fit="action"`` the estimator fits the agents' own target: an estimator
    at V_G,i = V_i (OthersMeanMixer before any update) has the agents' loss (branches' mean)
    and their TD errors. The paper's fit bootstraps without the advantage and differs."""
    data = make_batch(8, 3, 2, K, obs_features=6, terminated=torch.rand(8, 3, 1) < 0.3)
    kwargs = dict(estimator="others_mean", branch_loss="mean")
    out = _real_loss(estimator_fit="action", **kwargs)(data)
    torch.testing.assert_close(out["loss_global"], out["loss_agents"])
    torch.testing.assert_close(out["global_td_abs_mean"], out["td_abs_mean"])
    paper = _real_loss(estimator_fit="state", **kwargs)(data)
    assert not torch.isclose(paper["loss_global"], paper["loss_agents"])
    with pytest.raises(
        ValueError, match=r"estimator_fit must be one of \('state', 'action'\), got 'q'"
    ):
        _real_loss(estimator_fit="q")


@pytest.mark.parametrize("updater", ["hard", "soft"])
def test_next_global_value_comes_from_target_estimator(updater, make_batch):
    loss = _real_loss()
    if updater == "hard":
        update = HardUpdate(loss, value_network_update_interval=1)
    else:
        update = SoftUpdate(loss, tau=0.5)
    data = make_batch(8, 3, 2, K, obs_features=6)
    before = loss(data.clone())
    with torch.no_grad():  # move the online estimator only
        for p in loss.global_value_network_params.values(True, True):
            p.add_(torch.randn_like(p))
    after = loss(data.clone())
    assert after["loss_agents"] == before["loss_agents"]
    assert after["next_global_value_mean"] == before["next_global_value_mean"]
    assert after["loss_global"] != before["loss_global"]
    online = loss.global_value_network_params.clone()
    old_target = loss.target_global_value_network_params.clone()
    update.step()
    moved = loss(data.clone())
    assert moved["next_global_value_mean"] != before["next_global_value_mean"]
    expected = (
        online if updater == "hard" else online.apply(lambda o, t: 0.5 * o + 0.5 * t, old_target)
    )
    for key, value in loss.target_global_value_network_params.items(True, True):
        torch.testing.assert_close(value.data, expected[key].data)


def test_without_delay_value_the_online_estimator_bootstraps(make_batch):
    loss = _real_loss(delay_value=False)
    names = dict(loss.named_children())
    assert "target_global_value_network_params" not in names
    assert "target_agent_network_params" not in names
    data = make_batch(8, 3, 2, K, obs_features=6)
    before = loss(data.clone())
    with torch.no_grad():  # move the online estimator: V_G' follows it at once
        for p in loss.global_value_network_params.values(True, True):
            p.add_(torch.randn_like(p))
    after = loss(data.clone())
    assert after["next_global_value_mean"] != before["next_global_value_mean"]
    assert after["loss_agents"] != before["loss_agents"]


def test_agent_target_network_is_used_and_updated(make_batch):
    loss = _real_loss()
    update = HardUpdate(loss, value_network_update_interval=1)
    data = make_batch(8, 3, 2, K, obs_features=6)
    before = loss(data.clone())["target_mean"]
    with torch.no_grad():
        for p in loss.target_agent_network_params.values(True, True):
            p.mul_(0.0)
    zeroed = loss(data.clone())["target_mean"]
    assert zeroed != before
    update.step()  # copies the online agents back into the target
    torch.testing.assert_close(loss(data.clone())["target_mean"], before)


@pytest.mark.parametrize("batch", [(7,), (2, 5)])
def test_td_error_one_priority_per_transition(batch, make_batch):
    loss = _real_loss()
    data = make_batch(10, 3, 2, K, obs_features=6)[: batch[0] * (batch[1] if len(batch) > 1 else 1)]
    data = data.reshape(*batch)
    out = loss(data)
    assert data["td_error"].shape == (*batch, 1)
    assert out.batch_size == torch.Size([])
    assert set(loss.out_keys) == set(out.keys())
    assert all(v.shape == () and not v.requires_grad for k, v in out.items() if k != "loss")


def test_prioritized_replay_buffer_roundtrip(stub_qnet, linear_mixer, make_batch):
    torch.manual_seed(0)
    size = 16
    data = make_batch(size, N, 2, K, seed=1)
    data["next", "agents", "reward"][: size // 2] += 100.0  # large td for the first half
    rb = TensorDictPrioritizedReplayBuffer(
        alpha=1.0,
        beta=1.0,
        storage=LazyTensorStorage(size),
        batch_size=size,
        priority_key="td_error",
    )
    rb.extend(data)
    loss = _gdq(stub_qnet, linear_mixer, 2, BASE)

    def high_fraction(draws=40):
        return (
            sum((rb.sample()["index"] < size // 2).float().mean().item() for _ in range(draws))
            / draws
        )

    before = high_fraction()
    for _ in range(20):
        sample = rb.sample()
        assert "priority_weight" in sample.keys()  # noqa: SIM118 (TensorDict)
        loss(sample)
        assert sample["td_error"].shape == (size, 1)
        rb.update_tensordict_priority(sample)
    after = high_fraction()
    assert before < 0.7 and after > 0.9, (before, after)


@pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
def test_prioritized_replay_buffer_2d_storage(make_batch):
    """A [envs, time] storage: one priority per transition, as the sampler's index is 2-D."""
    loss = _real_loss()
    data = make_batch(12, 3, 2, K, obs_features=6).reshape(3, 4)
    rb = TensorDictPrioritizedReplayBuffer(
        alpha=0.6, beta=0.4, storage=LazyTensorStorage(12, ndim=2), batch_size=6
    )
    rb.extend(data)
    sample = rb.sample()
    loss(sample)
    rb.update_tensordict_priority(sample)


def test_missing_and_misshaped_inputs_are_named(make_batch):
    loss = _real_loss()
    data = make_batch(4, 3, 2, K, obs_features=6)
    with pytest.raises(KeyError, match=r"'next', 'agents', 'reward'.*\[\*B, N, 1\]"):
        loss(data.exclude(("next", "agents", "reward")))
    bad = data.clone()
    bad["next", "agents", "terminated"] = torch.zeros(4, 3, 1, dtype=torch.bool)
    bad["steps_to_next_obs"] = torch.ones(4, 2, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"steps_to_next_obs.*\[\*B, 1\]"):
        loss(bad)
    bad = data.clone()
    bad["agents", "action"] = bad["agents", "action"].float()
    with pytest.raises(ValueError, match="int64"):
        loss(bad)
    with pytest.raises(KeyError, match=r"'agents', 'observation'"):
        loss(data.exclude(("next", "agents", "observation")))
    bad = data.clone()
    bad["priority_weight"] = torch.ones(4, 3)
    with pytest.raises(ValueError, match="priority_weight"):
        loss(bad)


def test_terminated_falls_back_to_done(make_batch):
    loss = _real_loss()
    term = torch.rand(6, 3, 1) < 0.5
    data = make_batch(6, 3, 2, K, obs_features=6, terminated=term)
    ref = loss(data.clone())
    torch.testing.assert_close(loss(data.exclude(("next", "agents", "terminated"))), ref)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(global_value_weight=1.5), "global_value_weight"),
        (dict(team_reward="max"), "team_reward"),
        (dict(loss_function="huber"), "loss_function"),
        (dict(priority_reduction="sum"), "priority_reduction"),
    ],
)
def test_bad_switches_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _real_loss(**kwargs)
    with pytest.raises(ValueError, match="gamma must be in"):
        _real_loss().make_value_estimator(ValueEstimators.TD0, gamma=1.5)
    with pytest.raises(TypeError, match="gamma"):  # torchrl's losses take gamma only there
        _real_loss(gamma=0.9)


def test_value_estimator_is_td0_only(make_batch):
    loss = _real_loss()
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5)
    assert loss.gamma.item() == 0.5
    loss.gamma = 0.7  # schedulable buffer
    assert loss.gamma.item() == pytest.approx(0.7)
    for other in (ValueEstimators.TD1, ValueEstimators.TDLambda, ValueEstimators.GAE):
        with pytest.raises(NotImplementedError, match="TD0"):
            loss.make_value_estimator(other)
    with pytest.raises(TypeError, match="lmbda"):
        loss.make_value_estimator(ValueEstimators.TD0, lmbda=0.9)


def test_group_name_and_set_keys(make_batch):
    torch.manual_seed(0)
    qnet = DuelingQModule(MultiAgentDuelingNet(6, 3, 2, K), group="robots")
    mixer = TensorDictModule(
        GlobalValueMixer(3), in_keys=[("robots", "state_value")], out_keys=["V"]
    )
    loss = GDQLoss(qnet, mixer, group="robots")
    loss.set_keys(global_state_value="V", priority="prio")
    data = make_batch(5, 3, 2, K, obs_features=6, group="robots")
    loss(data)
    assert data["prio"].shape == (5, 1)
    assert ("robots", "action") in loss.in_keys


def test_state_dict_roundtrip(make_batch):
    loss = _real_loss()
    data = make_batch(5, 3, 2, K, obs_features=6)
    ref = loss(data.clone())
    other = _real_loss()
    with torch.no_grad():
        for p in other.parameters():
            p.add_(1.0)
    other.load_state_dict(loss.state_dict())
    torch.testing.assert_close(other(data.clone()), ref)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gdq_on_cuda(make_batch):
    loss = _real_loss().to("cuda")
    data = make_batch(8, 3, 2, K, obs_features=6, steps=torch.full((8, 1), 3)).to("cuda")
    out = loss(data)
    out["loss"].backward()
    assert data["td_error"].device.type == "cuda"
