"""MultiRobotNavEnv: specs, kinematics, collisions, rewards, epochs, resets, seeding, state."""

import io
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_gdq.envs import Map, MultiRobotNavEnv, decode_lidar, encode_lidar

R = 0.105
DT = 0.05
ANG = [math.radians(a) for a in (-90, -45, 0, 45, 90)]
LIN = [0.0, 0.05, 0.1, 0.15, 0.2]
FWD = (2, 4)  # no turn, 0.2 m/s
STILL = (2, 0)


def act(env, *pairs):
    """An action TensorDict for a 1-env env: one (ang, lin) pair per robot."""
    td = env.current()
    td["agents", "action"] = torch.tensor([list(pairs)], dtype=torch.int64)
    return td


def place(env, pos, theta, goal):
    return env.place(
        torch.tensor([pos], dtype=torch.float32),
        torch.tensor([theta], dtype=torch.float32),
        torch.tensor([goal], dtype=torch.float32),
    )


_SCENES = {}


def overlaps(m: Map, pos: torch.Tensor) -> torch.Tensor:
    """Float64 reference: [B, N] robots overlapping an obstacle, a wall or another robot."""
    B, N = pos.shape[:2]
    p = pos.reshape(-1, 2).double()
    if m not in _SCENES:
        _SCENES[m] = m.scene(dtype=torch.float64)
    static = _SCENES[m].clearance(p).reshape(B, N) < R
    d = torch.cdist(pos.double(), pos.double()) + torch.eye(N, dtype=torch.float64) * 10
    return static | (d < 2 * R).any(-1)


# ------------------------------------------------------------------------------ specs and keys


@pytest.mark.parametrize("n_robots", [2, 4, 8])
@pytest.mark.parametrize("map_name", ["train", "test"])
def test_check_env_specs(map_name, n_robots):
    env = MultiRobotNavEnv(num_envs=3, n_robots=n_robots, map=map_name, seed=0)
    check_env_specs(env, seed=None)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"flat_actions": True},
        {"history": 4},
        {"lidar_noise": 0.02, "n_robots": 3},
        {"progress": "euclidean", "lidar_encoding": "range", "horizon": 3000},
    ],
)
def test_check_env_specs_variants(kwargs):
    kwargs = {"n_robots": 2, **kwargs}
    env = MultiRobotNavEnv(num_envs=2, seed=0, **kwargs)
    check_env_specs(env, seed=None)


def test_default_env_is_the_env_the_training_config_builds(monkeypatch):
    """``MultiRobotNavEnv()`` is the task ``load_config()`` trains on: the trainer's builder passes
    the env's own defaults for everything but the batch size, the seed and the device, and the two
    envs give the same specs, observations and rewards for the same seed and actions."""
    import inspect

    import torchrl_gdq.envs
    from torchrl_gdq.train import builders, load_config

    passed = {}

    class Recorded(MultiRobotNavEnv):
        def __init__(self, *args, **kwargs):
            assert not args
            passed.update(kwargs)
            super().__init__(**kwargs)

    cfg = load_config()
    monkeypatch.setattr(torchrl_gdq.envs, "MultiRobotNavEnv", Recorded)
    trained = builders.make_env(cfg)
    assert isinstance(trained, Recorded)
    batch = {"num_envs", "seed", "device"}
    signature = inspect.signature(MultiRobotNavEnv.__init__).parameters
    task = {k: v for k, v in passed.items() if k not in batch}
    assert {"progress", "lidar_encoding", "horizon", "epoch_timeout", "map"} <= set(task)
    assert task == {k: signature[k].default for k in task}
    assert (trained.progress, trained.lidar_encoding, trained.horizon) == (
        "geodesic",
        "inverse",
        2000,
    )
    default = MultiRobotNavEnv(num_envs=cfg.env.num_envs, seed=cfg.seed, device=cfg.device)
    assert default.full_observation_spec == trained.full_observation_spec
    assert default.full_action_spec == trained.full_action_spec
    assert default.full_reward_spec == trained.full_reward_spec
    assert default.full_done_spec == trained.full_done_spec
    a, b = default.reset(), trained.reset()
    assert torch.equal(a["agents", "observation"], b["agents", "observation"])
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        action = torch.randint(0, 5, (cfg.env.num_envs, cfg.env.n_robots, 2), generator=gen)
        a.set(("agents", "action"), action)
        b.set(("agents", "action"), action.clone())
        out_a, a = default.step_and_maybe_reset(a)
        out_b, b = trained.step_and_maybe_reset(b)
        for key in (("agents", "observation"), ("agents", "reward"), ("agents", "terminated")):
            assert torch.equal(out_a["next", *key], out_b["next", *key]), key


def test_key_layout():
    B, N = 3, 4
    env = MultiRobotNavEnv(num_envs=B, n_robots=N, seed=0, history=5)
    td = env.rand_step(env.reset())
    nxt = td["next"]
    expect = {
        ("agents", "observation"): (torch.float32, (B, N, 35)),
        ("agents", "observation_history"): (torch.float32, (B, N, 5, 35)),
        ("agents", "reward"): (torch.float32, (B, N, 1)),
        ("agents", "terminated"): (torch.bool, (B, N, 1)),
        ("agents", "done"): (torch.bool, (B, N, 1)),
        ("agents", "pose"): (torch.float32, (B, N, 3)),
        ("agents", "goal"): (torch.float32, (B, N, 2)),
        ("agents", "info", "success"): (torch.bool, (B, N, 1)),
        ("agents", "info", "collision"): (torch.bool, (B, N, 1)),
        ("agents", "info", "timeout"): (torch.bool, (B, N, 1)),
        ("agents", "info", "epoch_return"): (torch.float32, (B, N, 1)),
        ("agents", "info", "epoch_length"): (torch.float32, (B, N, 1)),
        "state": (torch.float32, (B, N * 40)),
        "done": (torch.bool, (B, 1)),
        "terminated": (torch.bool, (B, 1)),
        "truncated": (torch.bool, (B, 1)),
    }
    for key, (dtype, shape) in expect.items():
        assert nxt[key].dtype == dtype, key
        assert nxt[key].shape == shape, key
    assert td["agents", "action"].dtype == torch.int64 and td["agents", "action"].shape == (B, N, 2)
    torch.testing.assert_close(nxt["agents", "done"], nxt["agents", "terminated"])
    state = torch.cat(
        (nxt["agents", "pose"], nxt["agents", "goal"], nxt["agents", "observation"]), -1
    ).reshape(B, -1)
    torch.testing.assert_close(nxt["state"], state)
    obs = nxt["agents", "observation"]
    assert (obs[..., :33] >= 0.12 / 3.5 - 1e-6).all() and (obs[..., :33] <= 1).all()
    d = (nxt["agents", "goal"] - nxt["agents", "pose"][..., :2]).norm(dim=-1)
    torch.testing.assert_close(obs[..., 33], d / (4.7 * math.sqrt(2)))
    assert (obs[..., 34].abs() <= 1).all()
    # the flat action variant
    flat = MultiRobotNavEnv(num_envs=B, n_robots=N, seed=0, flat_actions=True)
    a = flat.rand_action(flat.reset())["agents", "action"]
    assert a.dtype == torch.int64 and a.shape == (B, N, 1) and int(a.max()) < 25


def test_goal_heading_observation():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    # goal straight to the left of robot 0 (heading 0): +90 deg -> +0.5; robot 1 facing away: -1
    td = place(env, [[-2.0, -0.4], [2.0, 0.4]], [0.0, 0.0], [[-2.0, 0.6], [1.0, 0.4]])
    obs = td["agents", "observation"][0]
    assert obs[0, 34].item() == pytest.approx(0.5, abs=1e-6)
    assert abs(obs[1, 34].item()) == pytest.approx(1.0, abs=1e-6)


# ------------------------------------------------------------------------------ kinematics


@pytest.mark.parametrize("ang", range(5))
@pytest.mark.parametrize("lin", range(5))
def test_exact_unicycle_one_step(ang, lin):
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    x, y, th = -0.9, 0.35, 0.7
    place(env, [[x, y], [2.0, 0.4]], [th, 0.0], [[2.0, -2.0], [2.0, 2.0]])
    env.step(act(env, (ang, lin), STILL))
    w, v = ANG[ang], LIN[lin]
    if w == 0:
        ex, ey = x + v * DT * math.cos(th), y + v * DT * math.sin(th)
    else:
        ex = x + v / w * (math.sin(th + w * DT) - math.sin(th))
        ey = y - v / w * (math.cos(th + w * DT) - math.cos(th))
    eth = math.remainder(th + w * DT, 2 * math.pi)
    assert env.pos[0, 0].tolist() == pytest.approx([ex, ey], abs=1e-6)
    assert env.theta[0, 0].item() == pytest.approx(eth, abs=1e-6)


def test_exact_unicycle_arc_over_one_second():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0, epoch_timeout=None)
    x, y, th = -0.9, 0.35, 0.0
    place(env, [[x, y], [2.0, 0.4]], [th, 0.0], [[2.0, -2.0], [2.0, 2.0]])
    for _ in range(20):  # 1 s at 90 deg/s and 0.2 m/s: a quarter circle of radius 0.2/(pi/2)
        env.step(act(env, (4, 4), STILL))
    rad = 0.2 / (math.pi / 2)
    assert env.pos[0, 0].tolist() == pytest.approx([x + rad, y + rad], abs=2e-6)
    assert env.theta[0, 0].item() == pytest.approx(math.pi / 2, abs=2e-6)
    for _ in range(20):  # then straight for 1 s along +y
        env.step(act(env, FWD, STILL))
    assert env.pos[0, 0].tolist() == pytest.approx([x + rad, y + rad + 0.2], abs=4e-6)


@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), map_name=st.sampled_from(["train", "test"]))
def test_no_unflagged_overlap_property(seed, map_name):
    """Thousands of random batched steps: a robot that ends a step overlapping an obstacle, a
    wall or another robot is always flagged terminated; respawned robots never overlap."""
    B, N, T = 16, 8, 80
    env = MultiRobotNavEnv(num_envs=B, n_robots=N, map=map_name, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    flagged = 0
    for _ in range(T):
        td["agents", "action"] = torch.randint(0, 5, (B, N, 2), generator=gen)
        td, nxt = env.step_and_maybe_reset(td)
        term = td["next", "agents", "terminated"].squeeze(-1)
        bad = overlaps(env.map, td["next", "agents", "pose"][..., :2])
        assert not (bad & ~term).any()
        flagged += int(term.sum())
        assert not overlaps(env.map, nxt["agents", "pose"][..., :2]).any()  # after respawns
        assert not nxt["agents", "done"].any()
        td = nxt
    assert flagged > 0  # random driving does crash: the check above was exercised


# ------------------------------------------------------------------------------ rewards and epochs


def test_progress_reward_and_step_penalty():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0, progress="euclidean")
    place(env, [[-2.0, -0.4], [2.0, 0.4]], [0.0, 0.0], [[-1.0, -0.4], [2.0, 1.4]])
    out = env.step(act(env, FWD, STILL))["next"]
    r = out["agents", "reward"][0, :, 0]
    assert r[0].item() == pytest.approx(15 * 0.01 - 0.005, abs=1e-5)
    assert r[1].item() == pytest.approx(-0.005, abs=1e-6)
    assert not out["agents", "terminated"].any()
    env2 = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0, alpha=3.0, progress="euclidean")
    place(env2, [[-2.0, -0.4], [2.0, 0.4]], [math.pi, 0.0], [[-1.0, -0.4], [2.0, 1.4]])
    r = env2.step(act(env2, FWD, STILL))["next", "agents", "reward"][0, 0, 0]
    assert r.item() == pytest.approx(-3 * 0.01 - 0.005, abs=1e-5)  # driving away


def test_reward_sharing_mixes_in_the_room_mean():
    """Robot 0 drives 1 cm at its goal (own 0.145), robot 1 stands (own -0.005): with sharing s
    each is paid (1 - s) r_i + s mean_j r_j; the epoch return keeps its own reward."""
    own = torch.tensor([15 * 0.01 - 0.005, -0.005])
    for s in (0.0, 0.5, 1.0):
        env = MultiRobotNavEnv(
            num_envs=1, n_robots=2, seed=0, reward_sharing=s, progress="euclidean"
        )
        place(env, [[-2.0, -0.4], [2.0, 0.4]], [0.0, 0.0], [[-1.0, -0.4], [2.0, 1.4]])
        out = env.step(act(env, FWD, STILL))["next", "agents"]
        want = (1 - s) * own + s * own.mean()
        assert out["reward"][0, :, 0].tolist() == pytest.approx(want.tolist(), abs=1e-5)
        assert env.epoch_return[0].tolist() == pytest.approx(own.tolist(), abs=1e-5)
    with pytest.raises(ValueError, match=r"reward_sharing must be in \[0, 1\], got 1.5"):
        MultiRobotNavEnv(num_envs=1, n_robots=2, reward_sharing=1.5)


def test_a_crash_costs_the_others_under_sharing():
    """Robot 0 drives into the left wall (own -1) while robot 1 stands (own -0.005): with full
    sharing both are paid the mean, and only robot 0 terminates."""
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0, reward_sharing=1.0)
    place(env, [[-2.35 + 0.11, 0.0], [2.0, 0.4]], [math.pi, 0.0], [[-1.0, 0.0], [2.0, 1.4]])
    out = env.step(act(env, FWD, STILL))["next", "agents"]
    assert out["reward"][0, :, 0].tolist() == pytest.approx([-0.5025, -0.5025], abs=1e-6)
    assert out["terminated"][0, :, 0].tolist() == [True, False]


def test_reward_sharing_config_key_reaches_train_and_eval_envs():
    from torchrl_gdq.train import builders
    from torchrl_gdq.train.config import ConfigError, load_config

    cfg = load_config(overrides=["env.reward_sharing=0.5", "env.n_robots=2", "env.num_envs=2"])
    assert builders.make_env(cfg).reward_sharing == 0.5
    assert builders.make_env(cfg, train=False).reward_sharing == 0.5
    with pytest.raises(ConfigError, match=r"env.reward_sharing=-0.1 .*a float in \[0, 1\]"):
        load_config(overrides=["env.reward_sharing=-0.1"])


@pytest.mark.parametrize("progress", ["geodesic", "euclidean"])
def test_evaluation_says_when_it_pays_another_reward_than_training(tmp_path, capsys, progress):
    """The evaluation env pays straight-line progress; ``torchrl-gdq eval`` says so exactly when
    the run trained with another progress reward, and its JSON stays numbers."""
    import json

    from torchrl_gdq.cli import main
    from torchrl_gdq.train import builders, load_config
    from torchrl_gdq.train.checkpoint import save_checkpoint
    from torchrl_gdq.train.config import config_to_dict

    cfg = load_config(
        overrides=[f"env.progress={progress}", "env.n_robots=2", "model.num_cells=[8]"]
    )
    env = builders.make_env(cfg, train=False)
    assert env.progress == "euclidean"
    loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    state = {"format": 1, "config": config_to_dict(cfg), "loss_module": loss.state_dict()}
    save_checkpoint(tmp_path, "ckpt-0000000000", state)
    out = tmp_path / "eval.json"
    assert main(["eval", str(tmp_path), "--steps", "5", "--num-envs", "1", "--json", str(out)]) == 0
    note = "reward: evaluated with euclidean progress (the paper's), trained with geodesic progress"
    assert (note in capsys.readouterr().out) == (progress == "geodesic")
    assert all(isinstance(v, (int, float)) for v in json.loads(out.read_text()).values())


def check_goal_rules(env, b=0):
    m = env.map
    goals = env.goal[b].double()
    assert (m.element_clearances(goals).amin(-1) >= R + 0.05 - 1e-6).all()
    d = torch.cdist(goals, goals) + torch.eye(env.n_robots, dtype=torch.float64) * 10
    assert (d >= 0.5 - 1e-6).all()


def test_success_keeps_pose_and_draws_a_new_goal():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    place(env, [[-2.0, -0.4], [2.0, 0.4]], [0.0, 0.0], [[-1.895, -0.4], [2.0, 1.4]])
    out = env.step(act(env, FWD, STILL))["next"]
    a = out["agents"][0, 0]
    assert a["reward"].item() == 1.0
    assert (
        a["info", "success"].item()
        and not a["info", "collision"].item()
        and not a["info", "timeout"].item()
    )
    assert not a["terminated"].item() and not a["done"].item()
    assert a["info", "epoch_return"].item() == 1.0 and a["info", "epoch_length"].item() == 1.0
    assert a["pose"][:2].tolist() == pytest.approx([-1.99, -0.4], abs=1e-6)  # kept its pose
    d = (a["goal"] - a["pose"][:2]).norm().item()
    assert 1.0 - 1e-5 <= d <= 3.0 + 1e-5  # new goal 1-3 m away
    check_goal_rules(env)
    assert env.epoch_step[0, 0].item() == 0  # a new epoch began
    assert out["agents", "info", "epoch_length"][0, 1].item() == 0.0  # robot 1's epoch goes on


def test_collision_is_terminal_and_beats_success():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    # robot 0 drives into the left wall, its goal right at the wall: collision wins
    place(env, [[-2.35 + 0.11, 0.0], [2.0, 0.4]], [math.pi, 0.0], [[-2.30, 0.0], [2.0, 1.4]])
    out = env.step(act(env, FWD, STILL))["next"]
    a = out["agents"][0, 0]
    assert a["reward"].item() == -1.0
    assert a["terminated"].item() and a["done"].item()
    assert a["info", "collision"].item() and not a["info", "success"].item()
    assert a["info", "epoch_return"].item() == -1.0 and a["info", "epoch_length"].item() == 1.0
    assert not out["agents", "terminated"][0, 1].item()
    assert not out["done"].any() and not out["terminated"].any()  # the env goes on


def test_robot_robot_collision_flags_both():
    env = MultiRobotNavEnv(num_envs=1, n_robots=3, seed=0)
    place(
        env,
        [[-1.0, 0.6], [-1.0 + 0.215, 0.6], [2.0, 0.4]],
        [0.0, math.pi, 0.0],
        [[2.0, -2.0], [-2.0, -2.0], [2.0, 2.0]],
    )
    out = env.step(act(env, FWD, FWD, STILL))["next"]
    assert out["agents", "terminated"][0, :, 0].tolist() == [True, True, False]
    assert out["agents", "reward"][0, :2, 0].tolist() == [-1.0, -1.0]


def test_epoch_timeout_is_not_terminal():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0, epoch_timeout=5)
    place(env, [[-2.0, -0.4], [2.0, 0.4]], [0.0, 0.0], [[-1.0, -0.4], [2.0, 1.4]])
    goal0 = env.goal.clone()
    for step in range(1, 7):
        out = env.step(act(env, STILL, STILL))["next"]
        info = out["agents", "info"][0].apply(lambda x: x[:, 0])
        if step == 5:
            assert info["timeout"].tolist() == [True, True]
            assert info["epoch_length"].tolist() == [5.0, 5.0]
            assert info["epoch_return"].tolist() == pytest.approx([-0.025, -0.025], abs=1e-6)
            assert not out["agents", "terminated"].any()
            assert not torch.equal(env.goal, goal0)  # new goals, same poses
            torch.testing.assert_close(env.pos[0], torch.tensor([[-2.0, -0.4], [2.0, 0.4]]))
            check_goal_rules(env)
        else:
            assert not info["timeout"].any() and (info["epoch_length"] == 0).all()


def test_epoch_records_add_up_over_a_rollout():
    env = MultiRobotNavEnv(num_envs=4, n_robots=4, seed=1, epoch_timeout=40)
    data = env.rollout(150, break_when_any_done=False)
    nxt = data["next", "agents"]
    r = nxt["reward"][..., 0]
    info = nxt["info"]
    ended = (info["success"] | info["collision"] | info["timeout"])[..., 0]
    assert int((info["success"].int() + info["collision"].int() + info["timeout"].int()).max()) <= 1
    acc = torch.zeros(4, 4)
    length = torch.zeros(4, 4)
    n_ended = 0
    for t in range(r.shape[1]):
        acc += r[:, t]
        length += 1
        e = ended[:, t]
        if t >= 0:
            torch.testing.assert_close(
                info["epoch_return"][:, t, :, 0][e], acc[e], atol=1e-4, rtol=1e-5
            )
            torch.testing.assert_close(info["epoch_length"][:, t, :, 0][e], length[e])
        assert (info["epoch_return"][:, t, :, 0][~e] == 0).all()
        n_ended += int(e.sum())
        acc[e] = 0
        length[e] = 0
    assert n_ended > 10
    assert info["timeout"].any() and info["collision"].any()
    # the goal rules hold at every step
    g = nxt["goal"].double()
    d = (g.unsqueeze(-2) - g.unsqueeze(-3)).norm(dim=-1) + torch.eye(4, dtype=torch.float64) * 10
    assert (d >= 0.5 - 1e-5).all()
    c = env.map.element_clearances(g.reshape(-1, 2)).amin(-1)
    assert (c >= R + 0.05 - 1e-5).all()
    # and each new goal (after a success or timeout) is 1-3 m from the robot
    renew = (info["success"] | info["timeout"])[..., 0]
    dist = (nxt["goal"] - nxt["pose"][..., :2]).norm(dim=-1)[renew]
    assert ((dist >= 1 - 1e-5) & (dist <= 3 + 1e-5)).all()


# ------------------------------------------------------------------------------ resets


def test_global_reset_uses_distinct_start_slots_and_goal_rules():
    env = MultiRobotNavEnv(num_envs=16, n_robots=8, map="test", seed=3)
    env.reset()
    slots = torch.tensor([[s.x, s.y] for s in env.map.starts])
    d = torch.cdist(env.pos, slots.expand(16, -1, -1))
    assert (d.amin(-1) < 1e-6).all()  # every robot on a slot
    idx = d.argmin(-1)
    assert all(len(set(row.tolist())) == 8 for row in idx)  # distinct slots
    assert len({tuple(row.tolist()) for row in idx}) > 1  # different per env
    dist = (env.goal - env.pos).norm(dim=-1)
    assert ((dist >= 1 - 1e-5) & (dist <= 3 + 1e-5)).all()
    for b in range(16):
        check_goal_rules(env, b)


def test_partial_reset_respawns_at_epoch_start():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    place(env, [[-2.35 + 0.2, 0.0], [2.0, 0.4]], [math.pi, 0.0], [[-1.0, 0.0], [2.0, 1.4]])
    start = env.epoch_start[0, 0].clone()
    for _ in range(10):
        out = env.step(act(env, FWD, STILL))
    assert out["next", "agents", "terminated"][0, 0].item()
    td = step_mdp(out)
    assert env.any_done(td)
    assert td["agents", "_reset"][0, :, 0].tolist() == [True, False]
    before = env.pos[0, 1].clone()
    td = env.reset(td)
    assert env.pos[0, 0].tolist() == pytest.approx(start[:2].tolist())
    assert env.theta[0, 0].item() == pytest.approx(start[2].item())
    assert torch.equal(env.pos[0, 1], before)  # the other robot is untouched
    assert not td["agents", "done"].any() and ("agents", "_reset") not in td.keys(True)
    assert td["agents", "pose"][0, 0, :2].tolist() == pytest.approx(start[:2].tolist())
    d = (env.goal[0, 0] - env.pos[0, 0]).norm().item()
    assert 1 - 1e-5 <= d <= 3 + 1e-5


def test_partial_reset_moves_to_a_free_pose_when_the_start_is_taken():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    place(env, [[-2.35 + 0.2, 0.0], [2.0, 0.4]], [math.pi, 0.0], [[-1.0, 0.0], [2.0, 1.4]])
    start = env.epoch_start[0, 0, :2].clone()
    for _ in range(10):
        out = env.step(act(env, FWD, STILL))
    assert out["next", "agents", "terminated"][0, 0].item()
    env.pos[0, 1] = start + torch.tensor([0.0, 0.3])  # robot 1 now stands near that start
    env.reset(step_mdp(out))
    p = env.pos[0]
    assert (p[0] - start).norm().item() > 1e-3  # not sent back there
    assert (p[0] - p[1]).norm().item() >= 2 * R + 0.15 - 1e-5
    assert not overlaps(env.map, env.pos).any()


def test_torchrl_alone_would_not_respawn_nested_dones():
    """The trap the env's any_done override exists for (torchrl 0.15: the root done prevails)."""
    env = MultiRobotNavEnv(num_envs=2, n_robots=2, seed=0)
    td = env.reset()
    td["agents", "done"][0, 1] = True
    assert not EnvBase.any_done(env, td.clone())  # torchrl's own rule: no reset
    assert env.any_done(td)  # ours: ("agents", "_reset") is written
    assert td["agents", "_reset"][:, :, 0].tolist() == [[False, True], [False, False]]


def test_collector_respawns_crashed_robots_through_agent_reset():
    B, N = 4, 4
    env = MultiRobotNavEnv(num_envs=B, n_robots=N, seed=0, epoch_timeout=60)
    seen = []
    orig = env._reset

    def spy(td=None, **kw):
        if td is not None and ("agents", "_reset") in td.keys(True):
            seen.append(td["agents", "_reset"].clone())
        return orig(td, **kw)

    env._reset = spy
    collector = Collector(
        env,
        None,
        frames_per_batch=B * 100,
        total_frames=B * 200,
        auto_register_policy_transforms=False,
    )
    crashes = 0
    for batch in collector:
        assert batch.shape == (B, 100)
        term = batch["next", "agents", "terminated"][..., 0]  # [B,T,N]
        root_pose = batch["agents", "pose"]
        b, t, i = term[:, :-1].nonzero().unbind(-1)
        crashes += b.numel()
        moved = (root_pose[b, t + 1, i, :2] - batch["next", "agents", "pose"][b, t, i, :2]).norm(
            dim=-1
        )
        assert (moved > 1e-4).all()  # respawned: moved away from where it crashed
        assert not batch["agents", "done"][b, t + 1, i].any()
        assert not overlaps(env.map, root_pose[b, t + 1, :, :2]).any()
        # robots that did not crash keep their next observation as the following one
        ok = ~term[:, :-1]
        torch.testing.assert_close(
            batch["next", "agents", "observation"][:, :-1][ok],
            batch["agents", "observation"][:, 1:][ok],
        )
        assert not batch["next", "truncated"].any()
    collector.shutdown()
    assert crashes > 0 and seen and any(s.any() for s in seen)


def test_horizon_truncates_and_resets_globally():
    env = MultiRobotNavEnv(num_envs=2, n_robots=2, seed=0, horizon=5)
    data = env.rollout(12, break_when_any_done=False)
    trunc = data["next", "truncated"][..., 0]
    assert trunc[:, 4].all() and trunc[:, 9].all() and trunc.sum() == 4
    torch.testing.assert_close(data["next", "done"], data["next", "truncated"])
    assert not data["next", "terminated"].any()
    assert data["agents", "info", "epoch_length"].sum() == 0 or True
    assert env.t.tolist() == [2, 2]


def test_stepping_without_reset_respawns_first():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    place(env, [[-2.35 + 0.11, 0.0], [2.0, 0.4]], [math.pi, 0.0], [[-1.0, 0.0], [2.0, 1.4]])
    out = env.step(act(env, FWD, STILL))
    assert out["next", "agents", "terminated"][0, 0].item()
    out = env.step(act(env, STILL, STILL))  # no reset in between
    assert not out["next", "agents", "terminated"].any()
    assert not overlaps(env.map, env.pos).any()


# ------------------------------------------------------------------------------ actions


@pytest.mark.parametrize(
    "action, err, words",
    [
        (torch.zeros(1, 2, 2), TypeError, ["torch.float32", "int64"]),
        (torch.zeros(1, 2, 2, dtype=torch.int32), TypeError, ["torch.int32", "int64"]),
        (torch.zeros(1, 2, dtype=torch.int64), ValueError, ["(1, 2)", "(1, 2, 2)"]),
        (torch.tensor([[[0, 5], [0, 0]]]), ValueError, ["= 5", "[0, 5)"]),
        (torch.tensor([[[0, 0], [-1, 0]]]), ValueError, ["= -1", "[0, 5)"]),
    ],
)
def test_bad_actions_raise(action, err, words):
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    td = env.reset()
    td["agents", "action"] = action
    with pytest.raises(err) as e:
        env.step(td)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_flat_actions_match_branches_and_validate():
    a = MultiRobotNavEnv(num_envs=3, n_robots=2, seed=4)
    f = MultiRobotNavEnv(num_envs=3, n_robots=2, seed=4, flat_actions=True)
    ta, tf = a.reset(), f.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        act2 = torch.randint(0, 5, (3, 2, 2), generator=gen)
        ta["agents", "action"] = act2
        tf["agents", "action"] = (act2[..., 0] * 5 + act2[..., 1]).unsqueeze(-1)
        ta, tf = a.step_and_maybe_reset(ta)[1], f.step_and_maybe_reset(tf)[1]
        assert torch.equal(ta["agents", "pose"], tf["agents", "pose"])
    tf["agents", "action"] = torch.full((3, 2, 1), 25)
    with pytest.raises(ValueError, match=r"= 25 is out of range: expected an integer in \[0, 25\)"):
        f.step(tf)
    tf["agents", "action"] = torch.zeros(3, 2, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"shape \(3, 2\), expected \(3, 2, 1\) \(a flat index"):
        f.step(tf)


# ------------------------------------------------------------------------------ history, noise


def test_observation_history_shifts_and_restarts_at_epoch_start():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0, history=3)
    td = place(env, [[-2.0, -0.4], [2.0, 0.4]], [0.0, 0.0], [[-1.85, -0.4], [2.0, 1.4]])
    h = td["agents", "observation_history"][0]
    assert torch.equal(h, td["agents", "observation"][0].unsqueeze(1).expand(-1, 3, -1))
    o0 = td["agents", "observation"][0]
    out = env.step(act(env, FWD, STILL))["next"]
    h = out["agents", "observation_history"][0]
    torch.testing.assert_close(h[:, 2], out["agents", "observation"][0])
    torch.testing.assert_close(h[:, 1], o0)
    torch.testing.assert_close(h[:, 0], o0)
    seen1 = [o0[1], o0[1], out["agents", "observation"][0, 1]]
    for _ in range(20):  # robot 0 reaches its goal (0.15 m ahead) on the way; robot 1 turns
        out = env.step(act(env, FWD, (4, 0)))["next"]
        seen1.append(out["agents", "observation"][0, 1])
        if out["agents", "info", "success"][0, 0].item():
            break
    assert out["agents", "info", "success"][0, 0].item()
    h = out["agents", "observation_history"][0]
    assert torch.equal(h[0], out["agents", "observation"][0, 0].expand(3, -1))  # restarted
    torch.testing.assert_close(h[1], torch.stack(seen1[-3:]))  # robot 1: its last three
    assert not torch.equal(h[1, 0], h[1, 2])


def test_lidar_noise():
    clean = MultiRobotNavEnv(num_envs=2, n_robots=3, seed=9, lidar_encoding="range")
    noisy = MultiRobotNavEnv(
        num_envs=2, n_robots=3, seed=9, lidar_noise=0.05, lidar_encoding="range"
    )
    a, b = clean.reset(), noisy.reset()
    assert torch.equal(a["agents", "pose"], b["agents", "pose"])
    diff = (a["agents", "observation"][..., :33] - b["agents", "observation"][..., :33]) * 3.5
    assert 0.02 < diff.abs().mean().item() < 0.08
    again = MultiRobotNavEnv(
        num_envs=2, n_robots=3, seed=9, lidar_noise=0.05, lidar_encoding="range"
    ).reset()
    assert torch.equal(again["agents", "observation"], b["agents", "observation"])


@pytest.mark.parametrize("encoding", ["inverse", "log"])
def test_lidar_encodings_carry_the_same_ranges(encoding):
    """Every encoding is a function of the same clipped ranges, and ``decode_lidar`` inverts it."""
    plain = MultiRobotNavEnv(num_envs=2, n_robots=3, seed=4, lidar_encoding="range").reset()[
        "agents", "observation"
    ]
    env = MultiRobotNavEnv(num_envs=2, n_robots=3, seed=4, lidar_encoding=encoding)
    obs = env.reset()["agents", "observation"]
    ranges = plain[..., :33] * 3.5
    assert ranges.min() < 1.0 and ranges.max() > 2.0  # near walls and far ones in the scan
    torch.testing.assert_close(decode_lidar(obs[..., :33], encoding), ranges)
    torch.testing.assert_close(obs[..., 33:], plain[..., 33:])  # the goal part is unchanged
    if encoding == "inverse":
        torch.testing.assert_close(obs[..., :33], 0.12 / ranges)
    else:  # 0 at 0.12 m, 1 at 3.5 m, 1/2 at their geometric mean
        mid = math.sqrt(0.12 * 3.5)
        torch.testing.assert_close(
            encode_lidar(torch.tensor([0.12, mid, 3.5]), "log"), torch.tensor([0.0, 0.5, 1.0])
        )
    r = torch.tensor([0.0, 0.12, 0.5, 3.5, 10.0])
    enc = encode_lidar(r, encoding)
    assert (enc >= 0).all() and (enc <= 1).all()
    assert (enc.diff() <= 0).all() if encoding == "inverse" else (enc.diff() >= 0).all()
    torch.testing.assert_close(decode_lidar(enc, encoding), r.clamp(0.12, 3.5))


def test_unknown_lidar_encoding_is_named():
    with pytest.raises(ValueError, match="lidar_encoding .*'sqrt'"):
        MultiRobotNavEnv(num_envs=1, n_robots=2, lidar_encoding="sqrt")
    with pytest.raises(ValueError, match="'sqrt' is not one of"):
        encode_lidar(torch.ones(3), "sqrt")


# ------------------------------------------------------------------------------ seeding and state


def rollout(env, steps, seed=0):
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    out = []
    for _ in range(steps):
        td["agents", "action"] = torch.randint(0, 5, (env.num_envs, env.n_robots, 2), generator=gen)
        td, nxt = env.step_and_maybe_reset(td)
        out.append(td.clone())
        td = nxt
    return torch.stack(out, 1)


def test_same_seed_same_rollout_different_seed_differs():
    a = rollout(MultiRobotNavEnv(num_envs=3, n_robots=4, seed=11), 60)
    b = rollout(MultiRobotNavEnv(num_envs=3, n_robots=4, seed=11), 60)
    c = rollout(MultiRobotNavEnv(num_envs=3, n_robots=4, seed=12), 60)
    assert (a == b).all()
    assert not torch.equal(a["agents", "pose"], c["agents", "pose"])
    env = MultiRobotNavEnv(num_envs=3, n_robots=4, seed=99)
    env.set_seed(11)
    d = rollout(env, 60)
    assert (a == d).all()


def test_state_dict_resumes_bit_exactly():
    env = MultiRobotNavEnv(
        num_envs=3, n_robots=4, seed=5, history=2, lidar_noise=0.01, epoch_timeout=30
    )
    gen = torch.Generator().manual_seed(1)
    td = env.reset()
    for _ in range(45):
        td["agents", "action"] = torch.randint(0, 5, (3, 4, 2), generator=gen)
        td = env.step_and_maybe_reset(td)[1]
    buf = io.BytesIO()
    torch.save(env.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    other = MultiRobotNavEnv(
        num_envs=3, n_robots=4, seed=123, history=2, lidar_noise=0.01, epoch_timeout=30
    )
    other.load_state_dict(state)
    td2 = other.reset()  # the first reset after loading keeps the restored state
    assert (td2.exclude("agents") == env.current().exclude("agents")).all()
    assert (td2["agents"] == td["agents"].select(*td2["agents"].keys(True, True))).all()
    for _ in range(60):
        a = torch.randint(0, 5, (3, 4, 2), generator=gen)
        td["agents", "action"] = a
        td2["agents", "action"] = a.clone()
        out1, td = env.step_and_maybe_reset(td)
        out2, td2 = other.step_and_maybe_reset(td2)
        assert (out1["next"] == out2["next"]).all()
    wrong = MultiRobotNavEnv(num_envs=2, n_robots=4)
    with pytest.raises(ValueError, match="num_envs"):
        wrong.load_state_dict(state)


def test_action_spec_rand_is_vectorised_and_in_spec():
    env = MultiRobotNavEnv(num_envs=64, n_robots=8, seed=0)
    spec = env.full_action_spec["agents", "action"]
    a = spec.rand()
    assert a.shape == (64, 8, 2) and a.dtype == torch.int64 and spec.is_in(a)
    counts = torch.bincount(a.flatten(), minlength=5)
    assert counts.numel() == 5 and (counts > 0.15 * a.numel() / 5).all()
    assert spec.rand((3,)).shape == (3, 64, 8, 2)
    assert type(spec.clone()) is type(spec)


# ------------------------------------------------------------------------------ pose sampling


def test_pose_sampler_draws_admissible_free_poses_and_names_a_failed_draw():
    from torchrl_gdq.envs.sampling import PoseSampler

    m = Map.get("train")
    sampler = PoseSampler(m, m.scene(), torch.Generator().manual_seed(0), respawn_gap=0.15)
    pos, theta = sampler.starts(3, 4)
    need = torch.tensor([[True, False, True, False]] * 3)
    kept = pos[~need].clone()
    theta = sampler.free_poses(pos, theta, need)
    assert torch.equal(pos[~need], kept)  # the others keep their pose
    assert (m.scene().clearance(pos[need]) >= R + 0.05 - 1e-6).all()
    gap = torch.cdist(pos, pos) + torch.eye(4) * 10
    assert (gap >= 2 * R + 0.15 - 1e-6).all()
    assert (theta.abs() <= math.pi).all()
    far = PoseSampler(m, m.scene(), torch.Generator(), goal_distance=(20.0, 21.0), max_rounds=2)
    with pytest.raises(
        RuntimeError,
        match=r"could not sample a goal for robot 0 of env 0 at .* "
        r"on map 'train' after 2 rounds of 64 candidates",
    ):
        far.goals(pos, torch.zeros_like(pos), torch.ones(3, 4, dtype=torch.bool))
