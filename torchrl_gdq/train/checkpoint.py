"""Crash-safe, code-free checkpoints with a manifest of their files.

A checkpoint is a folder ``ckpt-<frames>/`` holding ``state.pt`` (tensors, numbers, strings and
containers of them only, loaded with ``torch.load(weights_only=True)``), optionally ``buffer/``
(the replay buffer as plain tensors, ``torchrl_gdq.train.replay_state``), and
``MANIFEST.json``: the size and SHA-256 of every other file, written last. Saving follows
SQLite's rules for a durable commit: everything is written under a temporary name, each file
and folder is fsynced, the folder is renamed into place, and only then is ``latest`` replaced
(a temporary file, fsynced, renamed). The last good checkpoint is never removed before the new
one is durable, so ``latest`` names a complete checkpoint at every instant. Loading checks the
manifest (a missing, extra, truncated or altered file is refused, named), never writes to the
checkpoint, and never runs code from it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "latest_checkpoint",
    "prune_checkpoints",
    "verify_checkpoint",
    "fsync_dir",
    "write_durably",
    "load_error",
]

MANIFEST = "MANIFEST.json"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, truncated, altered or not a torchrl_gdq checkpoint.

    Examples:
        >>> import tempfile
        >>> load_checkpoint(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_gdq.train.checkpoint.CheckpointError: ... is not a checkpoint: it has no state.pt, ...
    """


def fsync_dir(path: str | Path) -> None:
    """Make the entries of folder ``path`` (new, renamed or deleted files) durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def write_durably(path: str | Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically and durably: a temporary file, fsynced, renamed,
    then the folder fsynced. A crash leaves the old content or the new one, never a mix; a file
    that already holds ``data`` is left alone."""
    path = Path(path)
    if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
        return  # already there: nothing to write
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def load_error(err: Exception) -> str:
    """A one-line reason why ``torch.load(weights_only=True)`` refused a file (the global it
    would have had to import, when that is the reason)."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    for line in lines:
        if "Unsupported global" in line or "Unsupported operand" in line:
            return f"it is not plain tensors ({line.rstrip('.')}): a checkpoint never holds code"
    return lines[0] if lines else type(err).__name__


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _files(folder: Path) -> list[str]:
    """Every file under ``folder`` but the manifest, as sorted relative POSIX paths."""
    out = [p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir()]
    return sorted(f for f in out if f != MANIFEST)


def _remove(path: Path) -> None:
    """Delete folder ``path``: renamed aside first, so it vanishes at once and a crash never
    leaves a half-deleted folder under a checkpoint's name."""
    if not path.exists():
        return
    trash = path.with_name(f".{path.name}.trash")
    shutil.rmtree(trash, ignore_errors=True)
    os.rename(path, trash)
    fsync_dir(path.parent)
    shutil.rmtree(trash, ignore_errors=True)


def save_checkpoint(
    run_dir: str | Path,
    name: str,
    state: dict[str, Any],
    write_buffer: Callable[[Path], None] | None = None,
) -> Path:
    """Write the checkpoint ``run_dir/name`` durably and point ``run_dir/latest`` at it.

    When ``name`` exists already (e.g. ``latest`` itself), the new checkpoint goes to the first
    free ``name.<k>`` and the old one is removed once ``latest`` names the new one.

    Args:
        run_dir: the run folder.
        name: checkpoint folder name, e.g. ``"ckpt-000100000"``.
        state: plain state (``weights_only``-loadable).
        write_buffer: called with the folder where the replay buffer must be written.

    Returns:
        the checkpoint folder.

    Examples:
        >>> import tempfile
        >>> run = tempfile.mkdtemp()
        >>> path = save_checkpoint(run, "ckpt-0000000128", {"format": 1, "w": torch.ones(2)})
        >>> sorted(p.name for p in path.iterdir())
        ['MANIFEST.json', 'state.pt']
        >>> latest_checkpoint(run).name
        'ckpt-0000000128'
        >>> save_checkpoint(run, "ckpt-0000000128", {"format": 1}).name
        'ckpt-0000000128.1'
    """
    run_dir = Path(run_dir)
    for left in [*run_dir.glob(".*.tmp"), *run_dir.glob(".*.trash")]:  # of a killed save
        if left.is_dir():
            shutil.rmtree(left, ignore_errors=True)
    tmp = run_dir / f".{name}.tmp"
    tmp.mkdir(parents=True)
    torch.save(state, tmp / "state.pt")
    if write_buffer is not None:
        write_buffer(tmp / "buffer")
    manifest = {}
    for rel in _files(tmp):
        _fsync_file(tmp / rel)
        manifest[rel] = {"size": (tmp / rel).stat().st_size, "sha256": _sha256(tmp / rel)}
    for folder in sorted({(tmp / rel).parent for rel in manifest}, reverse=True):
        fsync_dir(folder)
    write_durably(tmp / MANIFEST, json.dumps({"format": 1, "files": manifest}, indent=1).encode())
    final, k = run_dir / name, 0
    while final.exists():
        k += 1
        final = run_dir / f"{name}.{k}"
    os.rename(tmp, final)
    fsync_dir(run_dir)
    write_durably(run_dir / "latest", (final.name + "\n").encode())
    if final.name != name:
        _remove(run_dir / name)  # superseded by the new one, which ``latest`` names
    return final


def _frames_order(name: str) -> tuple[int, int] | None:
    """``(frames, k)`` of ``ckpt-<frames>`` / ``ckpt-<frames>.<k>``; None for other names."""
    stem, _, k = name[5:].partition(".")
    if name.startswith("ckpt-") and stem.isdigit() and (k == "" or k.isdigit()):
        return int(stem), int(k or 0)
    return None


def prune_checkpoints(run_dir: str | Path, keep_last: int) -> None:
    """Delete all but the ``keep_last`` newest ``ckpt-<frames>`` folders (0: delete none).

    Other folders (e.g. ``ckpt-before-nonfinite``) are never touched, nor is ``latest``'s.
    """
    if keep_last <= 0:
        return
    run_dir = Path(run_dir)
    latest = (run_dir / "latest").read_text().strip() if (run_dir / "latest").is_file() else ""
    numbered = [p for p in run_dir.glob("ckpt-*") if p.is_dir() and _frames_order(p.name)]
    numbered.sort(key=lambda p: _frames_order(p.name))
    for path in numbered[:-keep_last]:
        if path.name != latest:
            _remove(path)


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The folder named by ``run_dir/latest``.

    Raises:
        CheckpointError: ``run_dir`` has no ``latest`` file, or it does not name a folder of
            ``run_dir``.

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
    raw = pointer.read_bytes()[:256]
    try:
        name = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        name = ""
    if not name or name != Path(name).name or name.startswith(".") or not name.isprintable():
        raise CheckpointError(
            f"{pointer} holds {raw[:60]!r}: expected the name of a checkpoint folder of "
            f"{run_dir} (e.g. ckpt-0000100000)"
        )
    return run_dir / name


def verify_checkpoint(path: str | Path, need_buffer: bool = True) -> bool:
    """Check ``path`` against its ``MANIFEST.json``: the same files, sizes and SHA-256.

    Args:
        path: a checkpoint folder.
        need_buffer: refuse a checkpoint whose whole ``buffer/`` folder was removed (as a
            finished sweep does to save space); with ``False`` it is allowed (evaluation).
            One missing buffer file is always refused.

    Returns:
        whether the buffer is there.

    Raises:
        CheckpointError: naming the missing, extra, resized or altered file.
    """
    path = Path(path)
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        files = manifest["files"]
        expected = {str(k): (int(v["size"]), str(v["sha256"])) for k, v in files.items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {path / MANIFEST} is unreadable: {err}") from err
    present = set(_files(path))
    buffered = {rel for rel in expected if rel.startswith("buffer/")}
    has_buffer = (path / "buffer").is_dir()
    if not has_buffer and buffered:
        if need_buffer:
            raise CheckpointError(
                f"checkpoint {path}: its replay buffer (buffer/, listed in {MANIFEST}) was "
                "removed, and resuming needs it: resume from an earlier checkpoint (point "
                "'latest' at it) or start a new run"
            )
        expected = {rel: v for rel, v in expected.items() if rel not in buffered}
    for rel in sorted(set(expected) - present):
        raise CheckpointError(f"checkpoint {path}: {rel} is missing (listed in {MANIFEST})")
    for rel in sorted(present - set(expected)):
        raise CheckpointError(f"checkpoint {path}: {rel} is not in {MANIFEST} (an extra file)")
    for rel, (size, digest) in sorted(expected.items()):
        actual = (path / rel).stat().st_size
        if actual != size:
            raise CheckpointError(
                f"checkpoint {path}: {rel} is truncated or corrupted: it has {actual} bytes, "
                f"{MANIFEST} says {size}"
            )
        if _sha256(path / rel) != digest:
            raise CheckpointError(
                f"checkpoint {path}: {rel} is corrupted or altered: its SHA-256 is not the one "
                f"in {MANIFEST}"
            )
    return has_buffer and bool(buffered)


def load_checkpoint(
    path: str | Path, require: Sequence[str] = (), need_buffer: bool = False
) -> tuple[dict[str, Any], Path | None]:
    """Read a checkpoint folder (or a run folder, meaning its latest checkpoint).

    The files are checked against the manifest first; nothing is written, no code is run.

    Args:
        path: a checkpoint folder, or a run folder (its ``latest``).
        require: keys ``state.pt`` must hold (e.g. ``("config", "loss_module")``).
        need_buffer: refuse a checkpoint whose saved buffer was removed (resume does).

    Returns:
        ``(state, buffer_dir)``; ``buffer_dir`` is None when the buffer was not saved.

    Raises:
        CheckpointError: the folder is not a complete checkpoint, a file does not match the
            manifest, ``state.pt`` is not plain tensors, or a required key is missing.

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
    if not (path / MANIFEST).is_file():
        if (path / "COMPLETE").is_file():
            reason = (
                f"it has no {MANIFEST}: an older torchrl_gdq wrote it (with pickled buffer files)"
            )
        elif (path / "state.pt").is_file():
            reason = f"it has no {MANIFEST}: its save was cut short"
        else:
            reason = "it has no state.pt"
        where = "" if path.is_dir() else "the folder does not exist; "
        raise CheckpointError(
            f"{path} is not a checkpoint: {reason}, and no 'latest' file that a run folder has "
            f"({where}expected a run folder such as runs/<run>/ or one of its ckpt-* folders)"
        )
    has_buffer = verify_checkpoint(path, need_buffer)
    try:
        state = torch.load(path / "state.pt", map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, bad pickle, non-weights content
        raise CheckpointError(
            f"checkpoint {path / 'state.pt'} is truncated or corrupted: {load_error(err)}"
        ) from err
    if not isinstance(state, dict) or "format" not in state:
        raise CheckpointError(f"checkpoint {path / 'state.pt'} is not a torchrl_gdq checkpoint")
    missing = [key for key in require if key not in state]
    if missing:
        raise CheckpointError(
            f"checkpoint {path / 'state.pt'} has no {missing} (expected the keys {list(require)} "
            "of a training checkpoint)"
        )
    return state, path / "buffer" if has_buffer else None
