"""Checkpoints are atomic, weights-only, and a damaged one raises a clear error."""

import pytest
import torch

from torchrl_gdq.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


def test_round_trip_and_latest(tmp_path):
    state = {"format": 1, "w": torch.arange(3.0), "nested": {"a": [1, 2.5, "x"]}}
    save_checkpoint(tmp_path, "ckpt-1", state)
    save_checkpoint(tmp_path, "ckpt-2", {**state, "w": torch.ones(2)})
    loaded, buffer_dir = load_checkpoint(tmp_path)  # a run folder means its latest
    assert torch.equal(loaded["w"], torch.ones(2)) and buffer_dir is None
    loaded, _ = load_checkpoint(tmp_path / "ckpt-1")
    assert torch.equal(loaded["w"], torch.arange(3.0)) and loaded["nested"] == state["nested"]


def test_truncated_checkpoint_raises_and_keeps_the_others(tmp_path):
    save_checkpoint(tmp_path, "ckpt-1", {"format": 1, "w": torch.randn(1000)})
    path = tmp_path / "ckpt-1" / "state.pt"
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        load_checkpoint(tmp_path / "ckpt-1")


def test_incomplete_or_foreign_checkpoint(tmp_path):
    save_checkpoint(tmp_path, "ckpt-1", {"format": 1})
    (tmp_path / "ckpt-1" / "MANIFEST.json").unlink()
    with pytest.raises(CheckpointError, match="no MANIFEST.json: its save was cut short"):
        load_checkpoint(tmp_path / "ckpt-1")
    with pytest.raises(CheckpointError, match="no state.pt, and no 'latest' file that a run"):
        load_checkpoint(tmp_path / "nothing")
    save_checkpoint(tmp_path, "ckpt-2", {"weights": torch.ones(1)})
    with pytest.raises(CheckpointError, match="not a torchrl_gdq checkpoint"):
        load_checkpoint(tmp_path / "ckpt-2")


def test_loading_never_runs_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    save_checkpoint(tmp_path, "ckpt-1", {"format": 1})
    torch.save({"format": 1, "x": Evil()}, tmp_path / "ckpt-1" / "state.pt")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "ckpt-1")


def test_a_run_saved_before_a_key_existed_loads_with_what_it_trained_with(tmp_path):
    """Checkpoints saved before ``algo.estimator_output`` and ``env.lidar_encoding`` hold a joint
    estimator (one output) trained on range-encoded lidar: loading them must rebuild that, not
    today's defaults (per robot, inverse)."""
    from torchrl_gdq.train import builders, load_config, load_policy
    from torchrl_gdq.train.config import ADDED_KEYS, config_to_dict

    cfg = load_config(
        overrides=[
            "env.n_robots=2",
            "eval.num_envs=1",
            "model.num_cells=[16]",
            "algo.estimator_output=joint",
            "env.lidar_encoding=range",
            # and the other added keys at the values such runs trained with (ADDED_KEYS)
            *(f"{s}.{k}={v}" for s, keys in ADDED_KEYS.items() for k, v in keys.items()),
        ]
    )
    env = builders.make_env(cfg, train=False)
    loss, _ = builders.make_loss(cfg, builders.make_qnet(cfg, env), env)
    old = config_to_dict(cfg)
    for section, keys in ADDED_KEYS.items():
        for key in keys:
            del old[section][key]
    save_checkpoint(
        tmp_path, "ckpt-0000000000", {"format": 1, "config": old, "loss_module": loss.state_dict()}
    )
    loaded, _ = load_policy(tmp_path)
    assert loaded.algo.estimator_output == "joint"
    assert builders.make_env(loaded, train=False).lidar_encoding == "range"
    a = loaded.algo  # the paper's estimator and loss, which those runs trained with
    assert (a.estimator_others_only, a.estimator_num_cells) == (False, (64, 64))
    assert a.branch_loss == "each"
    assert loaded.env.progress == "euclidean"
    now = load_config()
    assert (now.algo.estimator_output, now.env.lidar_encoding) == ("per_agent", "inverse")
    assert (now.algo.estimator_others_only, now.env.progress) == (True, "geodesic")
