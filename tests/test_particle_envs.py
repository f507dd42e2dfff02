"""Cooperative navigation adapters (VMAS / mpe2 ``simple_spread``) and the Fig. 3 metrics."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv, VmasEnv, check_env_specs

from torchrl_gdq.envs.particle import (
    CoopNavMetrics,
    agent_collisions,
    landmark_distance,
    make_coop_nav_env,
    min_landmark_distances,
)

BACKENDS = ["vmas", "pettingzoo"]
B, N = 2, 3


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torchrl warns about the untested pettingzoo version
        yield


def _worlds(env):
    """The simulator world(s) under an adapter: VMAS one batched world, mpe2 one per copy."""
    base = env.base_env
    if isinstance(base, VmasEnv):
        return "vmas", base._env.world
    assert isinstance(base, SerialEnv)
    if base.is_closed:
        base.start()
    return "pettingzoo", [e.base_env._env.unwrapped.world for e in base._envs]


def _place(env, agents, landmarks):
    """Put agents / landmarks (lists of (x, y)) at rest at the same place in every batch row."""
    kind, world = _worlds(env)
    if kind == "vmas":
        nb = world.batch_dim
        for ent, p in zip(world.agents + world.landmarks, agents + landmarks, strict=True):
            ent.set_pos(torch.tensor([p], dtype=torch.float32).expand(nb, 2), batch_index=None)
            ent.set_vel(torch.zeros(nb, 2), batch_index=None)
    else:
        for w in world:
            for ent, p in zip(w.agents + w.landmarks, agents + landmarks, strict=True):
                ent.state.p_pos = np.array(p, dtype=np.float64)
                ent.state.p_vel = np.zeros(2)


def _fixed_policy(actions):
    """A policy playing ``actions[t]`` (``[N]`` ints, same in every row) at step t."""
    state = {"t": 0}

    def policy(td):
        a = torch.as_tensor(actions[min(state["t"], len(actions) - 1)], dtype=torch.int64)
        td.set(("agents", "action"), a.view(1, -1, 1).expand(*td.batch_size, -1, 1).clone())
        state["t"] += 1
        return td

    return policy


def _scripted_rollout(env, agents, landmarks, actions):
    td = env.reset()
    _place(env, agents, landmarks)
    return env.rollout(len(actions), policy=_fixed_policy(actions), auto_reset=False, tensordict=td)


# ------------------------------------------------------------------------------------------
# specs and key layout
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_specs_and_key_layout(backend):
    env = make_coop_nav_env(backend, num_envs=B, n_agents=N, max_steps=25, seed=0)
    check_env_specs(env, seed=None)
    obs_dim = {"vmas": 14, "pettingzoo": 18}[backend]
    assert env.batch_size == torch.Size([B])

    spec = env.full_action_spec["agents", "action"]
    assert spec.shape == (B, N, 1) and spec.dtype == torch.int64 and spec.space.n == 5
    assert set(env.action_keys) == {("agents", "action")}
    assert set(env.reward_keys) == {("agents", "reward")}
    assert set(env.done_keys) == {
        "done",
        "terminated",
        "truncated",
        ("agents", "done"),
        ("agents", "terminated"),
    }

    r = env.rollout(5)
    nxt = r["next"]
    assert nxt["agents", "observation"].shape == (B, 5, N, obs_dim)
    assert nxt["agents", "reward"].shape == (B, 5, N, 1)
    assert nxt["agents", "reward"].dtype == torch.float32
    for k in ("terminated", "done"):
        assert nxt["agents", k].shape == (B, 5, N, 1) and nxt["agents", k].dtype == torch.bool
    assert ("agents", "truncated") not in nxt.keys(True, True)
    for k in ("done", "terminated", "truncated"):
        assert nxt[k].shape == (B, 5, 1) and nxt[k].dtype == torch.bool
    # global state = all observations concatenated in agent order
    assert nxt["state"].shape == (B, 5, N * obs_dim)
    torch.testing.assert_close(nxt["state"], nxt["agents", "observation"].flatten(-2))
    torch.testing.assert_close(r["state"], r["agents", "observation"].flatten(-2))
    # what the metrics need
    assert nxt["agents", "info", "position"].shape == (B, 5, N, 2)
    assert nxt["agents", "info", "collision"].dtype == torch.bool
    assert nxt["info", "landmark_position"].shape == (B, 5, N, 2)
    assert nxt["info", "landmark_distance"].shape == (B, 5, 1)
    assert nxt["info", "collision"].shape == (B, 5, 1)
    assert nxt["agents", "episode_reward"].shape == (B, 5, N, 1)
    torch.testing.assert_close(
        nxt["agents", "episode_reward"][:, -1], nxt["agents", "reward"].sum(1)
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_observation_layout_and_positions(backend):
    """Positions under info come from the simulator; the observation layouts differ (docs)."""
    env = make_coop_nav_env(backend, num_envs=B, seed=1)
    r = env.rollout(3)
    for td in (r, r["next"]):
        obs = td["agents", "observation"]
        pos = td["agents", "info", "position"]
        lm = td["info", "landmark_position"]
        p_slice = (
            slice(0, 2) if backend == "vmas" else slice(2, 4)
        )  # VMAS: pos, vel; mpe2: vel, pos
        torch.testing.assert_close(obs[..., p_slice], pos)
        rel = (lm.unsqueeze(-3) - pos.unsqueeze(-2)).flatten(-2)  # [.., N, 2L]
        torch.testing.assert_close(obs[..., 4 : 4 + 2 * N], rel)
        if backend == "pettingzoo":  # silent agents: the communication slots stay zero
            assert (obs[..., 4 + 2 * N + 2 * (N - 1) :] == 0).all()
    kind, world = _worlds(env)
    last = r["next", "agents", "info", "position"][:, -1]
    if kind == "vmas":
        sim = torch.stack([a.state.pos for a in world.agents], dim=-2)
    else:
        sim = torch.tensor(np.array([[a.state.p_pos for a in w.agents] for w in world]))
    torch.testing.assert_close(last, sim.float())


# ------------------------------------------------------------------------------------------
# time limit
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("max_steps", [25, 7])
def test_time_limit_is_truncation_not_termination(backend, max_steps):
    env = make_coop_nav_env(backend, num_envs=B, max_steps=max_steps, seed=2)
    r = env.rollout(max_steps + 3, break_when_any_done=False)
    nxt = r["next"]
    t_end = max_steps - 1
    assert (nxt["step_count"][:, t_end] == max_steps).all()
    assert nxt["truncated"][:, t_end].all() and nxt["done"][:, t_end].all()
    assert not nxt["terminated"].any()
    assert not nxt["agents", "terminated"].any() and not nxt["agents", "done"].any()
    before = slice(0, t_end)
    assert not nxt["truncated"][:, before].any() and not nxt["done"][:, before].any()
    # the episode then restarts: counter and running return are reset
    assert (r["step_count"][:, max_steps] == 0).all()
    assert (r["agents", "episode_reward"][:, max_steps] == 0).all()
    # break_when_any_done stops right at the limit
    assert env.rollout(100).shape == (B, max_steps)


# ------------------------------------------------------------------------------------------
# actions
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", BACKENDS)
def test_action_shape_accepted_and_bad_actions_rejected(backend):
    env = make_coop_nav_env(backend, num_envs=B, seed=0)
    td = env.reset()
    td["agents", "action"] = torch.full((B, N, 1), 4, dtype=torch.int64)
    out = env.step(td.clone())
    assert out["next", "agents", "observation"].shape[:2] == (B, N)
    bad = {
        "too large": torch.full((B, N, 1), 5, dtype=torch.int64),
        "negative": torch.full((B, N, 1), -1, dtype=torch.int64),
        "no branch dim": torch.zeros((B, N), dtype=torch.int64),
        "two branches": torch.zeros((B, N, 2), dtype=torch.int64),
        "float": torch.zeros((B, N, 1)),
    }
    for name, a in bad.items():
        td = env.reset()
        td["agents", "action"] = a
        with pytest.raises(ValueError):
            env.step(td)
            pytest.fail(f"accepted a bad action ({name})")


@pytest.mark.parametrize("backend", BACKENDS)
def test_action_meanings_and_force_scale(backend):
    """0 stay, 1 -x, 2 +x, 3 -y, 4 +y on both; the speed after one push shows the force.

    From rest, one push gives v = F dt / m: mpe2 F = 5 (v = 0.5), VMAS F = 1 (v = 0.1). mpe2 moves
    the position with the old velocity first (x unchanged after step 1), VMAS with the new one
    (x += v dt after step 1).
    """
    far = [(-3.0, 0.0), (0.0, 3.0), (3.0, 0.0)]
    lms = [(9.0, 9.0), (9.5, 9.0), (9.0, 9.5)]
    native = {"vmas": 0.1, "pettingzoo": 0.5}[backend]
    for force_scale, v1 in ((None, native), (5.0, 0.5), (1.0, 0.1)):
        env = make_coop_nav_env(backend, num_envs=B, seed=0, force_scale=force_scale)
        for acts, direction in (
            ([1, 2, 0], [(-1, 0), (1, 0), (0, 0)]),
            ([3, 4, 0], [(0, -1), (0, 1), (0, 0)]),
        ):
            r = _scripted_rollout(env, far, lms, [acts])
            obs = r["next", "agents", "observation"][:, 0]
            vel = obs[..., 2:4] if backend == "vmas" else obs[..., 0:2]
            expect = v1 * torch.tensor(direction, dtype=torch.float32).expand(B, N, 2)
            torch.testing.assert_close(vel, expect, atol=1e-5, rtol=0)
            moved = r["next", "agents", "info", "position"][:, 0] - torch.tensor(far)
            dt = 0.1
            expect_moved = expect * dt if backend == "vmas" else torch.zeros_like(expect)
            torch.testing.assert_close(moved, expect_moved, atol=1e-5, rtol=0)


def test_vmas_grid_actions_and_bad_arguments():
    env = make_coop_nav_env("vmas", num_envs=B, seed=0, vmas_grid_actions=True)
    assert env.full_action_spec["agents", "action"].space.n == 9
    far = [(-3.0, 0.0), (0.0, 3.0), (3.0, 0.0)]
    # flat index 3 * ix + iy, i = 0 stay, 1 -, 2 +: 8 = (+x, +y), 4 = (-x, -y), 5 = (-x, +y)
    r = _scripted_rollout(env, far, [(9.0, 9.0)] * 3, [[8, 4, 5]])
    vel = r["next", "agents", "observation"][:, 0, :, 2:4]
    expect = 0.1 * torch.tensor([[1.0, 1.0], [-1.0, -1.0], [-1.0, 1.0]]).expand(B, N, 2)
    torch.testing.assert_close(vel, expect, atol=1e-5, rtol=0)
    for kwargs in (
        {"backend": "gym"},
        {"backend": "pettingzoo", "vmas_grid_actions": True},
        {"backend": "vmas", "num_envs": 0},
        {"backend": "vmas", "max_steps": 0},
    ):
        with pytest.raises(ValueError):
            make_coop_nav_env(**kwargs)


# ------------------------------------------------------------------------------------------
# metrics
# ------------------------------------------------------------------------------------------
def test_metric_functions_hand_computed():
    agents = torch.tensor(
        [
            [[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]],
            [[0.0, 0.0], [0.2, 0.0], [0.0, 4.0]],
        ]
    )
    landmarks = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [-1.0, 0.0]]]).expand(2, 3, 2)
    # row 0: landmark 0 -> agent 0 at 0; (3,4) -> agent 2 at 3 (agent 1: 4, agent 0: 5);
    # (-1,0) -> agent 0 at 1. Row 1: (3,4) -> agent 2 at 3 (agent 1: sqrt(2.8^2+4^2)=4.88).
    torch.testing.assert_close(
        min_landmark_distances(agents, landmarks), torch.tensor([[0.0, 3.0, 1.0], [0.0, 3.0, 1.0]])
    )
    torch.testing.assert_close(landmark_distance(agents, landmarks), torch.full((2, 1), 4 / 3))
    coll = agent_collisions(agents, 0.15)  # 0.2 < 0.15 + 0.15 in row 1 only
    assert coll.shape == (2, 3, 1)
    assert coll.squeeze(-1).tolist() == [[False, False, False], [True, True, False]]
    assert not agent_collisions(agents, torch.tensor([0.15, 0.04, 0.15])).any()  # 0.2 > 0.19
    # exactly touching is not a collision (strict <, as both simulators)
    touching = torch.tensor([[[0.0, 0.0], [0.25, 0.0]]])
    assert not agent_collisions(touching, 0.125).any()
    assert agent_collisions(touching, 0.126).all()


def _synthetic(rewards, dists, colls, dones):
    """A [rows, T] batch of transitions with the keys CoopNavMetrics reads (N = 2 agents)."""
    r = torch.tensor(rewards, dtype=torch.float32)  # [rows, T, N]
    rows, t = r.shape[:2]
    return TensorDict(
        {
            "next": {
                "agents": {"reward": r.unsqueeze(-1)},
                "info": {
                    "landmark_distance": torch.tensor(dists).view(rows, t, 1),
                    "collision": torch.tensor(colls).view(rows, t, 1),
                },
                "done": torch.tensor(dones).view(rows, t, 1),
            }
        },
        batch_size=[rows, t],
    )


def test_coop_nav_metrics_streaming_hand_computed():
    m = CoopNavMetrics()
    # row 0: episode A = steps 0-2 (done at 2), episode B starts at 3 and ends in batch 2
    # row 1: one episode over steps 0-3, continued, ends at batch 2 step 0
    b1 = _synthetic(
        rewards=[
            [[1, 3], [0, 0], [-2, 0], [4, 4]],
            [[1, 1], [1, 1], [1, 1], [1, 1]],
        ],
        dists=[[0.5, 0.4, 0.3, 1.0], [2.0, 2.0, 2.0, 2.0]],
        colls=[[True, False, False, True], [False, False, False, False]],
        dones=[[False, False, True, False], [False, False, False, False]],
    )
    b2 = _synthetic(
        rewards=[[[0, 2], [9, 9]], [[3, 3], [0, 0]]],
        dists=[[0.0, 5.0], [1.0, 7.0]],
        colls=[[True, False], [True, False]],
        dones=[[True, False], [True, False]],
    )
    m.update(b1)
    assert m.compute()["episodes"] == 1
    m.update(b2)
    per = m.per_episode()
    # completion order: A (row 0, batch 1), then B (row 0) and C (row 1) at batch 2 step 0
    # A: rewards mean over agents 2, 0, -1 -> 1; dist mean (0.5+0.4+0.3)/3 = 0.4, final 0.3;
    #    collisions 1 of 3 steps.
    # B: rewards 4, 1 -> 5; dist (1.0+0.0)/2 = 0.5, final 0.0; collisions 2 of 2.
    # C: rewards 1,1,1,1,3 -> 7; dist (2*4+1)/5 = 1.8, final 1.0; collisions 1 of 5.
    torch.testing.assert_close(per["episode_reward"], torch.tensor([1.0, 5.0, 7.0]).double())
    torch.testing.assert_close(per["landmark_distance"], torch.tensor([0.4, 0.5, 1.8]).double())
    torch.testing.assert_close(
        per["final_landmark_distance"], torch.tensor([0.3, 0.0, 1.0]).double()
    )
    torch.testing.assert_close(
        per["collision_percentage"], torch.tensor([100 / 3, 100.0, 20.0]).double()
    )
    torch.testing.assert_close(
        per["collision_episode_percentage"], torch.tensor([100.0, 100.0, 100.0]).double()
    )
    out = m.compute()
    assert out["episodes"] == 3
    assert math.isclose(out["episode_reward"], 13 / 3)
    assert math.isclose(out["collision_percentage"], (100 / 3 + 100 + 20) / 3)
    m.reset()
    assert m.compute()["episodes"] == 0 and math.isnan(m.compute()["episode_reward"])


# Scripted episode: agents 0 and 1 overlap (0.2 apart < 0.3) far from the landmarks, agent 2
# sits near all three landmarks, everybody "stays" (action 0) for T = 4 steps.
# Closest agent to each landmark: agent 2, at 0.3, 0.4, 0.1 -> sum 0.8, mean 0.8 / 3.
_AGENTS = [(0.0, 0.0), (0.2, 0.0), (5.0, 5.0)]
_LANDMARKS = [(5.0, 5.3), (5.4, 5.0), (5.0, 4.9)]
_T = 4


@pytest.mark.parametrize("backend", BACKENDS)
def test_scripted_episode_metrics(backend):
    env = make_coop_nav_env(backend, num_envs=B, max_steps=_T, seed=0)
    r = _scripted_rollout(env, _AGENTS, _LANDMARKS, [[0, 0, 0]] * _T)
    nxt = r["next"]
    assert nxt["done"][:, -1].all()
    # agent 2 and the landmarks never move: the landmark distance is 0.8 / 3 at every step
    torch.testing.assert_close(
        nxt["info", "landmark_distance"], torch.full((B, _T, 1), 0.8 / 3), atol=1e-6, rtol=0
    )
    torch.testing.assert_close(
        nxt["info", "landmark_position"][:, 0], torch.tensor(_LANDMARKS).expand(B, 3, 2)
    )
    # the overlap: mpe2 moves positions with the previous velocity, so agents 0 and 1 still
    # overlap after step 1 (then the contact force, 100 * 0.1, has pushed them to 0.4 apart);
    # VMAS applies the same push within step 1, so they are 0.4 apart already after it.
    gap = nxt["agents", "info", "position"][:, :, 1] - nxt["agents", "info", "position"][:, :, 0]
    gap = gap.norm(dim=-1)
    if backend == "pettingzoo":
        torch.testing.assert_close(gap[:, 0], torch.full((B,), 0.2))
        torch.testing.assert_close(gap[:, 1], torch.full((B,), 0.4), atol=1e-4, rtol=0)
        coll_steps = [True, False, False, False]
        # 0.5 * global (-0.8) + 0.5 * local (-1 for each of agents 0, 1 at step 1)
        per_step = torch.tensor([-0.4 - 1 / 3, -0.4, -0.4, -0.4])
    else:
        torch.testing.assert_close(gap[:, 0], torch.full((B,), 0.4), atol=1e-4, rtol=0)
        coll_steps = [False] * _T
        per_step = torch.full((_T,), -3 * 0.8)  # shared: -N * sum of min distances
    assert nxt["info", "collision"].squeeze(-1).tolist() == [coll_steps] * B
    torch.testing.assert_close(
        nxt["agents", "reward"].mean(dim=(-2, -1)), per_step.expand(B, _T), atol=1e-5, rtol=0
    )
    out = CoopNavMetrics().update(r).compute()
    assert out["episodes"] == B
    assert math.isclose(out["episode_reward"], per_step.sum().item(), abs_tol=1e-4)
    assert math.isclose(out["landmark_distance"], 0.8 / 3, abs_tol=1e-6)
    assert math.isclose(out["final_landmark_distance"], 0.8 / 3, abs_tol=1e-6)
    expect_pct = 100.0 * sum(coll_steps) / _T
    assert math.isclose(out["collision_percentage"], expect_pct)
    assert math.isclose(out["collision_episode_percentage"], 100.0 if any(coll_steps) else 0.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_info_and_rewards_against_read_positions(backend):
    """Agents 0 and 1 push into each other: flags, distances and rewards vs loops by hand."""
    env = make_coop_nav_env(backend, num_envs=B, max_steps=12, seed=0)
    r = _scripted_rollout(
        env,
        [(0.0, 0.0), (0.5, 0.0), (2.0, 2.0)],
        [(1.0, 1.0), (-1.0, 0.5), (2.0, 1.0)],
        [[2, 1, 3]] * 12,
    )
    nxt = r["next"]
    pos = nxt["agents", "info", "position"].double()
    lms = nxt["info", "landmark_position"].double()
    n_coll = 0
    for b in range(B):
        for t in range(12):
            p, q = pos[b, t].tolist(), lms[b, t].tolist()
            mins = [min(math.dist(a, lm) for a in p) for lm in q]
            hits = [sum(math.dist(p[i], p[j]) < 0.3 for j in range(N) if j != i) for i in range(N)]
            assert math.isclose(
                nxt["info", "landmark_distance"][b, t].item(), sum(mins) / N, abs_tol=1e-5
            )
            assert nxt["agents", "info", "collision"][b, t].squeeze(-1).tolist() == [
                h > 0 for h in hits
            ]
            assert nxt["info", "collision"][b, t].item() == any(hits)
            n_coll += any(hits)
            rew = nxt["agents", "reward"][b, t].squeeze(-1).tolist()
            if backend == "vmas":  # shared: -N sum_l min_i d - (each colliding pair twice)
                exp = [-N * sum(mins) - sum(hits)] * N
            else:  # per agent: 0.5 * (-sum_l min_i d) + 0.5 * (-own collisions)
                exp = [-0.5 * sum(mins) - 0.5 * h for h in hits]
            assert all(math.isclose(x, y, abs_tol=1e-4) for x, y in zip(rew, exp, strict=True))
    assert n_coll > 0  # the scenario does make them collide


# ------------------------------------------------------------------------------------------
# seeding and collectors
# ------------------------------------------------------------------------------------------
def _obs_trace(backend, seed):
    env = make_coop_nav_env(backend, num_envs=B, max_steps=5, seed=seed)
    acts = [[t % 5, (t + 1) % 5, (t + 3) % 5] for t in range(8)]
    r = env.rollout(8, policy=_fixed_policy(acts), break_when_any_done=False)
    return r["next", "agents", "observation"], r["next", "agents", "reward"]


@pytest.mark.parametrize("backend", BACKENDS)
def test_seeding_reproducible(backend):
    obs_a, rew_a = _obs_trace(backend, 3)
    obs_b, rew_b = _obs_trace(backend, 3)
    obs_c, _ = _obs_trace(backend, 4)
    torch.testing.assert_close(obs_a, obs_b, rtol=0, atol=0)
    torch.testing.assert_close(rew_a, rew_b, rtol=0, atol=0)
    assert not torch.equal(obs_a, obs_c)
    assert not torch.equal(obs_a[0], obs_a[1])  # the batch rows are different worlds


@pytest.mark.parametrize("backend", BACKENDS)
def test_random_collector_rollout_and_metrics(backend):
    from torchrl.collectors import Collector

    env = make_coop_nav_env(backend, num_envs=B, max_steps=25, seed=5)
    collector = Collector(
        env,
        policy=None,
        frames_per_batch=B * 30,
        total_frames=B * 60,
        auto_register_policy_transforms=False,
    )
    m = CoopNavMetrics()
    returns = []
    for batch in collector:
        assert batch.shape == (B, 30)
        assert batch["agents", "action"].shape == (B, 30, N, 1)
        m.update(batch)
        done = batch["next", "done"].squeeze(-1)
        returns.append(batch["next", "agents", "episode_reward"][done].mean(dim=(-2, -1)))
    collector.shutdown()
    out = m.compute()
    assert out["episodes"] == 2 * B  # 60 steps per row: episodes end at steps 25 and 50
    # the metric's episode reward agrees with torchrl's RewardSum
    assert math.isclose(out["episode_reward"], torch.cat(returns).mean().item(), rel_tol=1e-5)
    assert 0 <= out["collision_percentage"] <= 100
    assert out["landmark_distance"] > 0
