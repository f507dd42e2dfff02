"""Sim-to-real perturbations (``torchrl_gdq.envs.perturb``): what each does, in eval and training."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_gdq.cli import main
from torchrl_gdq.envs import MultiRobotNavEnv, decode_lidar
from torchrl_gdq.envs.perturb import PerturbedEnv, VelocityNoise, perturb
from torchrl_gdq.train import Trainer, load_config
from torchrl_gdq.train.config import ConfigError


def _env(**kwargs):
    return MultiRobotNavEnv(num_envs=4, n_robots=3, seed=0, lidar_encoding="inverse", **kwargs)


def test_no_perturbation_is_the_env_itself():
    env = _env()
    assert perturb(env) is env


def test_specs_and_respawns_of_the_wrapped_env():
    env = perturb(_env(history=3), lidar_noise=0.02, ray_dropout=0.1, control_delay=2,
                  velocity_noise=0.2, seed=0)  # fmt: skip
    assert isinstance(env, PerturbedEnv)
    check_env_specs(env)
    td, crashed = env.reset(), 0
    for _ in range(200):
        td["agents", "action"] = torch.randint(0, 5, (4, 3, 2))
        out, td = env.step_and_maybe_reset(td)
        crashed += int(out["next", "agents", "terminated"].sum())
        assert not bool(env.base_env.collisions(env.base_env.pos).any())  # crashed ones respawned
    assert crashed > 0


def test_lidar_noise_and_dropout_change_only_the_rays():
    base = _env()
    noisy = perturb(base, lidar_noise=0.05, seed=0).reset()["agents", "observation"]
    clean = base.current()["agents", "observation"]
    err = decode_lidar(noisy[..., :33], "inverse") - decode_lidar(clean[..., :33], "inverse")
    inside = (decode_lidar(clean[..., :33], "inverse") < 3.3) & (
        decode_lidar(clean[..., :33], "inverse") > 0.3
    )
    assert 0.04 < float(err[inside].std()) < 0.06
    assert torch.equal(noisy[..., 33:], clean[..., 33:])
    for value, reading in (("max", 3.5), ("zero", 0.12)):
        env = perturb(_env(), ray_dropout=0.3, ray_dropout_value=value, seed=1)
        ranges = decode_lidar(env.reset()["agents", "observation"][..., :33], "inverse")
        share = float(((ranges - reading).abs() < 1e-4).float().mean())
        assert 0.25 < share < 0.5  # 30 % dropped (and a few true readings at that value)


def test_control_delay_executes_the_action_of_two_steps_before():
    env = perturb(MultiRobotNavEnv(num_envs=1, n_robots=1, seed=0), control_delay=2)
    td = env.reset()
    start = td["agents", "pose"].clone()
    plan = [[2, 4], [2, 0], [2, 0], [2, 0]]  # forward once, then stand still
    poses = []
    for action in plan:
        td["agents", "action"] = torch.tensor([[action]])
        step = env.step(td)
        assert step["agents", "action"].tolist() == [[action]]  # the recorded action stays
        td = step["next"]
        poses.append(td["agents", "pose"][0, 0, :2] - start[0, 0, :2])
    moved = [round(float(p.norm()), 4) for p in poses]
    assert moved == [0.0, 0.0, 0.01, 0.01]  # stop, stop, then the forward step of t = 0


def test_velocity_noise_moves_actions_one_step():
    t = VelocityNoise(0.5, 5, seed=0)
    action = torch.full((2000, 3, 2), 2)
    out = t._inv_call(TensorDict({("agents", "action"): action.clone()}, [2000]))
    moved = out["agents", "action"] - action
    assert set(moved.unique().tolist()) == {-1, 0, 1}
    assert 0.45 < float((moved != 0).float().mean()) < 0.55
    zeros = torch.zeros(2000, 3, 2, dtype=torch.long)
    edge = t._inv_call(TensorDict({("agents", "action"): zeros}, [2000]))
    assert int(edge["agents", "action"].min()) == 0  # clipped to the table


def test_config_keys_and_eval_options(tmp_path):
    with pytest.raises(ConfigError, match="env.ray_dropout=1.5 is not allowed"):
        load_config(overrides=["env.ray_dropout=1.5"])
    with pytest.raises(ConfigError, match="env.control_delay=-1 is not allowed"):
        load_config(overrides=["env.control_delay=-1"])
    cfg = load_config(
        overrides=[
            "env.n_robots=2", "env.num_envs=2", "model.num_cells=[16]", "frames_per_batch=32",
            "total_frames=64", "replay.warmup_frames=32", "replay.batch_size=16",
            "eval.num_envs=1", "eval.steps=10", "eval.gif=false", "logging.progress=false",
            "env.ray_dropout=0.1", "env.control_delay=1", "env.velocity_noise=0.1",
        ]
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run")
    assert isinstance(trainer.env, PerturbedEnv)
    trainer.train()
    out = tmp_path / "eval.json"
    args = ["eval", str(tmp_path / "run"), "--steps", "30", "--num-envs", "1", "--json", str(out)]
    assert main([*args, "--ray-dropout", "0.2", "--control-delay", "2"]) == 0
    assert json.loads(out.read_text())["epochs"] >= 0
