"""Exported policies (ONNX through onnxruntime, TorchScript) decide as the torch policy does."""

from __future__ import annotations

import importlib.util
import json
import os

import numpy as np
import pytest
import torch

from torchrl_gdq.cli import main
from torchrl_gdq.deploy import ExportedPolicy, ExportError, PolicyContract, export_policy
from torchrl_gdq.deploy.export import rollout_observations
from torchrl_gdq.train import Trainer, builders, load_config
from torchrl_gdq.train.checkpoint import save_checkpoint
from torchrl_gdq.train.config import config_to_dict
from torchrl_gdq.train.evaluate import load_trained

_MISSING = [m for m in ("onnx", "onnxscript", "onnxruntime") if importlib.util.find_spec(m) is None]
# CI installs the export extra (through dev): there a missing package fails instead
needs_onnx = pytest.mark.skipif(
    bool(_MISSING) and os.environ.get("CI") != "true",
    reason=f"the export extra is not installed (missing {_MISSING}): pip install -e '.[export]'",
)
# ONNX exports take 10-30 s each: CI runs the team parity export, RUN_SLOW=1 all of them
slow = [
    pytest.mark.slow,
    pytest.mark.skipif(not os.environ.get("RUN_SLOW"), reason="more ONNX exports; RUN_SLOW=1"),
]
SMALL = ["model.num_cells=[32]", "model.stream_cells=16", "eval.num_envs=1", "eval.gif=false"]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A 4-robot GDQ policy trained for a few seconds (its weights moved from the init)."""
    run = tmp_path_factory.mktemp("trained")
    cfg = load_config(
        overrides=[
            *SMALL,
            "env.num_envs=4",
            "frames_per_batch=64",
            "replay.warmup_frames=128",
            "replay.batch_size=64",
            "total_frames=512",
            "eval.steps=10",
            "logging.progress=false",
        ]
    )
    Trainer(cfg, run).train()
    return run


def _hand_made_run(tmp_path, overrides: list[str]):
    """A checkpoint of an untrained (randomly initialised) run of ``overrides``."""
    cfg = load_config(overrides=[*SMALL, "env.n_robots=3", *overrides])
    env = builders.make_env(cfg, train=False)
    loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    state = {"format": 1, "config": config_to_dict(cfg), "loss_module": loss.state_dict()}
    save_checkpoint(tmp_path, "ckpt-0000000000", state)
    return tmp_path


def _rollouts(run, maps=("train", "test"), steps=320, num_envs=8):
    """Observations and greedy torch actions of real rollouts on ``maps``, concatenated."""
    cfg, qnet, _ = load_trained(run, device="cpu")
    policy = builders.make_policy(qnet, None)
    parts = []
    for i, name in enumerate(maps):
        env = builders.make_env(cfg, train=False, map=name, num_envs=num_envs, seed=100 + i)
        parts.append(rollout_observations(env, policy, steps))
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


def test_trained_weights_moved(trained_run):
    _, qnet, _ = load_trained(trained_run, device="cpu")
    fresh = builders.make_qnet(*_cfg_env(trained_run))
    moved = [
        float((a - b).detach().abs().max())
        for a, b in zip(qnet.parameters(), fresh.parameters(), strict=True)
    ]
    assert all(float(p.detach().abs().max()) > 0 for p in qnet.parameters())
    assert max(moved) > 0.01  # not the initialisation (nor all-zero weights)


def _cfg_env(run):
    cfg, _, _ = load_trained(run, device="cpu")
    return cfg, builders.make_env(cfg, train=False)


@pytest.fixture(scope="module")
def trained_rollouts(trained_run):
    return _rollouts(trained_run)


@pytest.mark.parametrize("fmt", ["torchscript", pytest.param("onnx", marks=needs_onnx)])
def test_parity_on_10k_observations_of_both_maps(trained_run, trained_rollouts, tmp_path, fmt):
    obs, actions = trained_rollouts
    assert obs.shape[0] * obs.shape[1] >= 2 * 10_000  # robot observations, both maps
    team = ExportedPolicy(export_policy(trained_run, fmt, out=tmp_path / f"team.{fmt}"))
    got, velocity = team(obs.numpy())
    assert got.dtype == np.int64 and got.shape == tuple(actions.shape)
    np.testing.assert_array_equal(got, actions.numpy())
    np.testing.assert_allclose(velocity, team.contract.velocities(got))
    assert len({a.tobytes() for a in got.reshape(-1, 2)}) > 1  # not one constant action


@pytest.mark.parametrize("fmt", ["torchscript", pytest.param("onnx", marks=[needs_onnx, *slow])])
def test_one_robot_file_parity(trained_run, trained_rollouts, tmp_path, fmt):
    obs, actions = trained_rollouts
    robot = ExportedPolicy(export_policy(trained_run, fmt, out=tmp_path / f"r2.{fmt}", robot=2))
    np.testing.assert_array_equal(robot(obs[:, 2].numpy())[0], actions[:, 2].numpy())
    assert robot.contract.robot == 2 and robot.contract.input_shape == ("B", 35)


def test_file_records_contract_and_config(trained_run, tmp_path):
    policy = ExportedPolicy(export_policy(trained_run, "torchscript", out=tmp_path / "p.pt"))
    c = policy.contract
    assert c.ray_angles_deg[0] == 120.0 and c.ray_angles_deg[1] == 112.5
    assert c.lidar_encoding == "inverse" and c.n_robots == 4 and c.input_shape == ("B", 4, 35)
    assert c.linear_velocities == (0.0, 0.05, 0.1, 0.15, 0.2)
    assert c.angular_velocities[0] == pytest.approx(-np.pi / 2)
    cfg, env = _cfg_env(trained_run)
    assert c.goal_distance_scale == pytest.approx(builders.make_env(cfg).diagonal)
    assert policy.config["algo"]["name"] == "gdq" and policy.config["env"]["n_robots"] == 4
    assert PolicyContract.from_json(c.to_json()) == c
    assert len(json.loads(c.to_json())["action_table"]) == 25


@pytest.mark.parametrize(
    "overrides",
    [
        ["algo=qmix"],
        ["algo=vdn"],
        ["algo=iql"],
        ["model.share_params=true"],
        ["model.core=stack", "env.history=3"],
        ["model.core=lstm", "env.history=3"],
        ["env.flat_actions=true"],
    ],
    ids=["qmix", "vdn", "iql", "shared", "stack", "lstm", "flat"],
)
def test_every_algorithm_and_core_exports_torchscript(tmp_path, overrides):
    run = _hand_made_run(tmp_path, overrides)
    obs, actions = _rollouts(run, steps=40, num_envs=4)
    policy = ExportedPolicy(export_policy(run, "torchscript"))
    np.testing.assert_array_equal(policy(obs.numpy())[0], actions.numpy())
    assert policy.contract.window == (3 if "env.history=3" in overrides else 1)


@needs_onnx
@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param(["model.core=lstm", "env.history=3"], marks=slow),
        pytest.param(["algo=qmix"], marks=slow),
        pytest.param(["model.core=stack", "env.history=3"], marks=slow),
        pytest.param(["env.flat_actions=true"], marks=slow),
    ],
    ids=["lstm", "qmix", "stack", "flat"],
)
def test_windowed_and_other_cores_export_onnx(tmp_path, overrides):
    run = _hand_made_run(tmp_path, overrides)
    obs, actions = _rollouts(run, steps=40, num_envs=4)
    policy = ExportedPolicy(export_policy(run, "onnx", robot=1))
    np.testing.assert_array_equal(policy(obs[:, 1].numpy())[0], actions[:, 1].numpy())


def test_a_file_that_disagrees_is_refused_and_removed(tmp_path, monkeypatch):
    run = _hand_made_run(tmp_path, [])

    def wrong(self, observation):
        action, velocity = original(self, observation)
        action[0, 0, 0] = (action[0, 0, 0] + 1) % 5
        return action, velocity

    original = ExportedPolicy.__call__
    monkeypatch.setattr(ExportedPolicy, "__call__", wrong)
    with pytest.raises(ExportError, match="other actions than the torch policy for 1 of"):
        export_policy(run, "torchscript", out=tmp_path / "bad.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt-0000000000", "latest"]


def test_cli_export(tmp_path, capsys):
    run = _hand_made_run(tmp_path, [])
    assert main(["export", str(run), "--format", "torchscript", "--robot", "1"]) == 0
    assert (run / "policy-robot1.pt").is_file()
    assert "actions checked" in capsys.readouterr().out
    assert main(["export", str(run), "--format", "torchscript", "--robot", "7"]) == 2
    assert "robot=7 does not exist: the policy has 3 robots" in capsys.readouterr().err
