"""The replay buffer as plain tensors: written and read without pickle.

A buffer folder holds three files, each read with ``torch.load(weights_only=True)``:

- ``storage.pt``: the filled rows only (``len(buffer)`` of them, in storage order), as a nested
  dict of tensors;
- ``sampler.pt``: the prioritized sampler's sum- and min-tree leaves of those rows and its
  running maximum priority (an empty dict for uniform sampling);
- ``writer.pt``: the writer's cursor and write count.

:func:`read_replay` reads and checks them (before anything is built); :func:`restore_replay` puts
them into a fresh buffer of the same config, so sampling continues exactly as it would have in
the saved process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data.replay_buffers.samplers import PrioritizedSampler

from torchrl_gdq.train.checkpoint import CheckpointError, load_error

__all__ = ["save_replay", "read_replay", "restore_replay", "REPLAY_FILES"]

REPLAY_FILES = ("storage.pt", "sampler.pt", "writer.pt")


def save_replay(buffer: Any, folder: str | Path) -> None:
    """Write the filled rows, the sampler's trees and the writer's cursor of ``buffer``.

    Args:
        buffer: a torchrl replay buffer on a ``LazyTensorStorage`` (prioritized or uniform).
        folder: the folder to create and fill (``storage.pt``, ``sampler.pt``, ``writer.pt``).

    Examples:
        >>> import tempfile
        >>> from torchrl_gdq.train import builders, load_config
        >>> cfg = load_config(overrides=["replay.capacity=100", "replay.batch_size=4"])
        >>> buffer = builders.make_replay(cfg, torch.Generator())
        >>> _ = buffer.extend(TensorDict({"x": torch.arange(10.0)}, [10]))
        >>> folder = Path(tempfile.mkdtemp()) / "buffer"
        >>> save_replay(buffer, folder)
        >>> again = builders.make_replay(cfg, torch.Generator())
        >>> restore_replay(again, read_replay(folder))
        >>> len(again), again[3]["x"].item()
        (10, 3.0)
    """
    folder = Path(folder)
    folder.mkdir(parents=True)
    n = len(buffer)
    rows = buffer._storage._storage[:n]
    torch.save(rows.to("cpu").clone().to_dict(), folder / "storage.pt")  # no view of the rest
    sampler = buffer._sampler
    trees: dict[str, Any] = {}
    if isinstance(sampler, PrioritizedSampler):
        index = torch.arange(n, device=sampler.device)  # CUDA trees take CUDA indices
        value, at = sampler._max_priority
        trees = {
            "sum": torch.as_tensor(sampler._sum_tree[index]).to("cpu").clone(),
            "min": torch.as_tensor(sampler._min_tree[index]).to("cpu").clone(),
            "max_priority": _cpu(value),
            "max_priority_index": _cpu(at),
        }
    torch.save(trees, folder / "sampler.pt")
    writer = buffer._writer
    torch.save(
        {"cursor": int(writer._cursor), "write_count": int(writer._write_count), "rows": n},
        folder / "writer.pt",
    )


def read_replay(folder: str | Path) -> dict[str, Any]:
    """Read :func:`save_replay`'s ``folder`` (``weights_only``: no code is run) and check that
    its files agree with each other.

    Returns:
        ``{"rows": TensorDict [n], "trees": dict, "writer": dict}`` for :func:`restore_replay`.

    Raises:
        CheckpointError: a file is missing, is not plain tensors, or disagrees with the others.
    """
    folder = Path(folder)
    rows, trees, writer = (_load(folder / name) for name in REPLAY_FILES)
    if not all(isinstance(x, dict) for x in (rows, trees, writer)):
        raise CheckpointError(f"replay buffer {folder} is not a torchrl_gdq buffer")
    n = writer.get("rows")
    if not isinstance(n, int) or n < 0:
        raise CheckpointError(
            f"replay buffer {folder / 'writer.pt'}: rows={n!r}, expected an integer >= 0"
        )
    try:
        data = TensorDict.from_dict(rows, batch_size=[n])
    except Exception as err:
        raise CheckpointError(
            f"replay buffer {folder / 'storage.pt'} does not hold {n} rows: {err}"
        ) from err
    if trees and not (trees["sum"].shape == trees["min"].shape == (n,)):
        raise CheckpointError(
            f"replay buffer {folder / 'sampler.pt'}: trees of shape {tuple(trees['sum'].shape)} "
            f"and {tuple(trees['min'].shape)}, expected ({n},) each"
        )
    return {"rows": data, "trees": trees, "writer": writer, "folder": str(folder)}


def restore_replay(buffer: Any, saved: dict[str, Any]) -> None:
    """Fill the empty ``buffer`` with :func:`read_replay`'s ``saved``.

    Raises:
        CheckpointError: the saved buffer does not fit ``buffer`` (more rows than its
            capacity; prioritized or not).
    """
    data, trees, writer, folder = saved["rows"], saved["trees"], saved["writer"], saved["folder"]
    n, capacity = data.shape[0], buffer._storage.max_size
    if n > capacity:
        raise CheckpointError(
            f"replay buffer {folder} holds {n} rows, more than replay.capacity={capacity}"
        )
    sampler = buffer._sampler
    prioritized = isinstance(sampler, PrioritizedSampler)
    if prioritized != bool(trees):
        raise CheckpointError(
            f"replay buffer {folder}: saved {'with' if trees else 'without'} priorities, but "
            f"replay.prioritized={str(prioritized).lower()}"
        )
    if n:
        buffer._storage.set(torch.arange(n), data.to(buffer._storage.device))
    buffer._storage._len = n
    buffer._writer._cursor = writer["cursor"]
    buffer._writer._write_count = writer["write_count"]
    if prioritized and n:
        index = torch.arange(n, device=sampler.device)
        sampler._sum_tree[index] = trees["sum"].to(sampler.device)
        sampler._min_tree[index] = trees["min"].to(sampler.device)
    if prioritized:
        value, at = (_on(trees[k], sampler.device) for k in ("max_priority", "max_priority_index"))
        sampler._max_priority = None if value is None else (value, at)


def _on(x: Any, device: torch.device) -> Any:
    return x.to(device) if isinstance(x, torch.Tensor) else x


def _cpu(x: Any) -> Any:
    return x.detach().to("cpu").clone() if isinstance(x, torch.Tensor) else x


def _load(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"replay buffer file {path} is missing")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated, not a torch file, or a pickle of anything but tensors
        raise CheckpointError(
            f"replay buffer file {path} is truncated or corrupted: {load_error(err)}"
        ) from err
