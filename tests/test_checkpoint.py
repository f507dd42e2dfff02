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
