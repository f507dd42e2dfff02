"""Atomic, code-free checkpoints.

A checkpoint is a folder ``ckpt-<frames>/`` holding ``state.pt`` (tensors, numbers, strings and
containers of them only, loaded with ``torch.load(weights_only=True)``) and, optionally,
``buffer/`` (the replay buffer with its priorities, in torchrl's memmap format). The folder is
written under a temporary name and renamed when complete, then ``latest`` is replaced
atomically: a run killed mid-write leaves the previous checkpoint intact. Loading never runs
code from the file.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "latest_checkpoint",
    "prune_checkpoints",
]


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, truncated or corrupted.

    Examples:
        >>> import tempfile
        >>> load_checkpoint(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_gdq.train.checkpoint.CheckpointError: ... is not a checkpoint: it has no state.pt, ...
    """


def save_checkpoint(
    run_dir: str | Path,
    name: str,
    state: dict[str, Any],
    write_buffer: Callable[[Path], None] | None = None,
) -> Path:
    """Write ``run_dir/name`` atomically and point ``run_dir/latest`` at it.

    Args:
        run_dir: the run folder.
        name: checkpoint folder name, e.g. ``"ckpt-000100000"``.
        state: plain state (``weights_only``-loadable).
        write_buffer: called with the folder where the replay buffer must be dumped.

    Returns:
        the checkpoint folder ``run_dir/name``.

    Examples:
        >>> import tempfile
        >>> run = tempfile.mkdtemp()
        >>> path = save_checkpoint(run, "ckpt-0000000128", {"format": 1, "w": torch.ones(2)})
        >>> sorted(p.name for p in path.iterdir())
        ['COMPLETE', 'state.pt']
        >>> latest_checkpoint(run).name
        'ckpt-0000000128'
    """
    run_dir = Path(run_dir)
    final = run_dir / name
    tmp = run_dir / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    torch.save(state, tmp / "state.pt")
    if write_buffer is not None:
        write_buffer(tmp / "buffer")
    (tmp / "COMPLETE").write_text("ok\n")
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    pointer = run_dir / ".latest.tmp"
    pointer.write_text(name + "\n")
    os.replace(pointer, run_dir / "latest")
    return final


def prune_checkpoints(run_dir: str | Path, keep_last: int) -> None:
    """Delete all but the ``keep_last`` newest ``ckpt-<frames>`` folders (0: delete none).

    Other folders (e.g. ``ckpt-before-nonfinite``) are never touched, nor is ``latest``'s.
    """
    if keep_last <= 0:
        return
    run_dir = Path(run_dir)
    latest = (run_dir / "latest").read_text().strip() if (run_dir / "latest").is_file() else ""
    numbered = sorted(p for p in run_dir.glob("ckpt-*") if p.is_dir() and p.name[5:].isdigit())
    for path in numbered[:-keep_last]:
        if path.name != latest:
            shutil.rmtree(path, ignore_errors=True)


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The folder named by ``run_dir/latest``.

    Raises:
        CheckpointError: ``run_dir`` has no ``latest`` file.

    Examples:
        >>> import tempfile
        >>> run = tempfile.mkdtemp()
        >>> _ = save_checkpoint(run, "ckpt-1", {"format": 1})
        >>> _ = save_checkpoint(run, "ckpt-2", {"format": 1})
        >>> latest_checkpoint(run).name
        'ckpt-2'
    """
    run_dir = Path(run_dir)
    pointer = run_dir / "latest"
    if not pointer.is_file():
        raise CheckpointError(f"{run_dir} has no checkpoint (no 'latest' file)")
    return run_dir / pointer.read_text().strip()


def load_checkpoint(path: str | Path) -> tuple[dict[str, Any], Path | None]:
    """Read a checkpoint folder (or a run folder, meaning its latest checkpoint).

    Returns:
        ``(state, buffer_dir)``; ``buffer_dir`` is None when the buffer was not saved.

    Raises:
        CheckpointError: the folder is incomplete, or ``state.pt`` is truncated or corrupted.

    Examples:
        >>> import tempfile
        >>> run = tempfile.mkdtemp()
        >>> _ = save_checkpoint(run, "ckpt-0000000128", {"format": 1, "w": torch.ones(2)})
        >>> state, buffer_dir = load_checkpoint(run)  # the run folder: its latest checkpoint
        >>> state["w"], buffer_dir
        (tensor([1., 1.]), None)
    """
    path = Path(path)
    if (path / "latest").is_file():
        path = latest_checkpoint(path)
    if not (path / "state.pt").is_file():
        raise CheckpointError(
            f"{path} is not a checkpoint: it has no state.pt, and no 'latest' file that a run "
            "folder has (expected a run folder such as runs/<run>/ or one of its ckpt-* folders)"
        )
    if not (path / "COMPLETE").is_file():
        raise CheckpointError(f"checkpoint {path} is incomplete (no COMPLETE marker)")
    try:
        state = torch.load(path / "state.pt", map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, bad pickle, non-weights content
        raise CheckpointError(
            f"checkpoint {path / 'state.pt'} is truncated or corrupted: {err}"
        ) from err
    if not isinstance(state, dict) or "format" not in state:
        raise CheckpointError(f"checkpoint {path / 'state.pt'} is not a torchrl_gdq checkpoint")
    buffer_dir = path / "buffer"
    return state, buffer_dir if buffer_dir.is_dir() else None
