"""Kill a training process at every step of a checkpoint save, then resume the run.

A tiny run trains to its first checkpoint. Then, for each file-system step ``k`` of the next
save (every ``mkdir``, ``torch.save``, ``fsync``, ``rename``/``replace``, ``unlink`` and
``rmtree`` that the save and the pruning after it make), a forked copy of the process saves
into a fresh copy of the run folder and is killed (``os._exit``, no clean-up) just before
step ``k``; for each ``torch.save`` it is also killed halfway through writing the file (a torn
write). Two saves are measured: a periodic one (a new name, then pruning), and one under the
name that ``latest`` already holds (the final checkpoint of a run whose last periodic one has
the same frame count). After each kill the run folder counts as resumable when ``latest``
names a checkpoint whose every file matches its manifest, and ``Trainer.resume`` followed by
``train()`` runs the run to its end. Usage::

    python benchmarks/kill_during_save.py            # the whole matrix, every case resumed (~4.5 min on 2 cores)
    python benchmarks/kill_during_save.py --quick    # resumes one case in five (the rest checked)
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

from torchrl_gdq.train import Trainer, load_config
from torchrl_gdq.train.checkpoint import CheckpointError, load_checkpoint, verify_checkpoint
from torchrl_gdq.train.replay_state import read_replay
from torchrl_gdq.train.trainer import STATE_KEYS

TINY = [
    "env.n_robots=2",
    "env.num_envs=4",
    "env.horizon=200",
    "frames_per_batch=64",
    "total_frames=512",
    "replay.warmup_frames=128",
    "replay.batch_size=32",
    "replay.capacity=4096",
    "optim.updates_per_batch=1",
    "algo.n_step=3",
    "logging.progress=false",
    "logging.interval_frames=128",
    "eval.interval_frames=0",
    "eval.num_envs=1",
    "eval.steps=20",
    "eval.gif=false",
    "checkpoint.interval_frames=128",
    "checkpoint.keep_last=2",
    "model.num_cells=[16]",
    "model.stream_cells=8",
]
KILLED = 137
# the file-system calls a save makes, by module: each is one step where a kill can land
STEPS = {os: ("mkdir", "fsync", "rename", "replace", "unlink", "rmdir"), shutil: ("rmtree",)}


class _Killer:
    """Counts the file-system steps of this process; dies before step ``at`` (never if 0), or
    halfway through the ``torch.save`` that is step ``at`` when ``torn``."""

    def __init__(self, at: int, torn: bool = False) -> None:
        self.at, self.torn, self.count = at, torn, 0

    def step(self, name: str, fn: Callable, *args, **kwargs):
        self.count += 1
        if self.count == self.at:
            if self.torn and name == "save":
                data = _serialised(*args, **kwargs)
                with open(args[1], "wb") as f:
                    f.write(data[: len(data) // 2])
            os._exit(KILLED)
        return fn(*args, **kwargs)

    @contextlib.contextmanager
    def patched(self) -> Iterator[None]:
        saved = []
        targets = [(m, n) for m, names in STEPS.items() for n in names] + [(torch, "save")]
        for module, name in targets:
            fn = getattr(module, name)
            saved.append((module, name, fn))
            setattr(module, name, lambda *a, _n=name, _f=fn, **k: self.step(_n, _f, *a, **k))
        try:
            yield
        finally:
            for module, name, fn in saved:
                setattr(module, name, fn)


def _serialised(obj, path, *args, **kwargs) -> bytes:
    import io

    buf = io.BytesIO()
    _ORIGINAL_SAVE(obj, buf)
    return buf.getvalue()


_ORIGINAL_SAVE = torch.save


def count_steps(save: Callable[[], object]) -> tuple[int, list[int]]:
    """``(steps, torch_save_steps)``: how many file-system steps ``save`` makes (in a fork, so
    nothing of it stays in this process), and which of them are ``torch.save`` calls."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.close(read)
        killer = _Killer(0)
        saves = []
        original = killer.step

        def step(name, fn, *a, **k):
            if name == "save":
                saves.append(killer.count + 1)
            return original(name, fn, *a, **k)

        killer.step = step
        with killer.patched():
            save()
        os.write(write, (" ".join(map(str, [killer.count, *saves]))).encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as f:
        numbers = [int(x) for x in f.read().split()]
    os.waitpid(pid, 0)
    return numbers[0], numbers[1:]


def kill_at(save: Callable[[], object], at: int, torn: bool = False) -> int:
    """Run ``save`` in a fork killed at step ``at``; return the child's exit status."""
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        with _Killer(at, torn).patched():
            save()
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def check_folder(run_dir: Path) -> int:
    """The frame count of the checkpoint ``latest`` names, after checking that it loads (every
    file against its manifest, the replay buffer included) and that every ``ckpt-*`` folder
    left is complete (a killed save or deletion leaves only hidden ``.*`` folders behind).

    Raises:
        CheckpointError: what is wrong.
    """
    state, buffer_dir = load_checkpoint(run_dir, require=STATE_KEYS, need_buffer=True)
    if buffer_dir is None:
        raise CheckpointError(f"{run_dir}: the latest checkpoint has no replay buffer")
    read_replay(buffer_dir)
    for folder in run_dir.glob("ckpt-*"):
        verify_checkpoint(folder)
    return int(state["counters"]["frames"])


def prepare(root: Path) -> tuple[Trainer, Path]:
    """A tiny run (512 frames, a checkpoint every 128), and a copy of it at its checkpoint of
    384 frames beside an older one (a copy named ``ckpt-0000000100``, for pruning to remove):
    that copy's folder, and its trainer resumed there (the folder released again)."""
    Trainer(load_config(overrides=TINY), root / "full").train()
    base = root / "base"
    base.mkdir()
    shutil.copy(root / "full" / "config.yaml", base)
    for name in ("ckpt-0000000384", "ckpt-0000000100"):
        shutil.copytree(root / "full" / "ckpt-0000000384", base / name)
    (base / "latest").write_text("ckpt-0000000384\n")
    trainer = Trainer.resume(base)
    trainer.close()
    return trainer, base


def matrix(
    trainer: Trainer, base: Path, root: Path, resume_every: int = 1, step_every: int = 1
) -> list[dict[str, object]]:
    """Kills of both saves; one row per case: ``save``, ``step``, ``torn``, ``killed``,
    ``latest`` (the checkpoint it names after the kill), ``resumable`` and ``error``.

    Args:
        resume_every: run ``Trainer.resume`` and ``train()`` on one case in this many (0:
            none; the folder is still checked with :func:`check_folder`).
        step_every: kill at one step in this many (1: every step).
    """
    rows = []
    # a periodic save (a new name, then pruning), and a save under the name latest holds
    for label, name in (("periodic", "ckpt-0000000512"), ("same name", "ckpt-0000000384")):

        def save(name=name):
            return trainer.save(name)

        trainer.run_dir = root / f"probe-{label.replace(' ', '-')}"
        shutil.copytree(base, trainer.run_dir)
        steps, torch_saves = count_steps(save)
        kills = range(1, steps + 2, step_every)
        cases = [(k, False) for k in kills] + [(k, True) for k in torch_saves]
        for i, (k, torn) in enumerate(cases):
            run = root / f"{label.replace(' ', '-')}-{k}{'-torn' if torn else ''}"
            shutil.copytree(base, run)
            trainer.run_dir = run
            status = kill_at(save, k, torn)
            row = {"save": label, "step": k, "torn": torn, "killed": status == KILLED}
            try:
                check_folder(run)
                row["latest"] = (run / "latest").read_text().strip()
                if resume_every and i % resume_every == 0:
                    resumed = Trainer.resume(run)
                    resumed.train()
                    row["frames_at_end"] = resumed.frames
                row["resumable"], row["error"] = True, ""
            except Exception as err:  # noqa: BLE001 - every failure is a row of the table
                row["resumable"], row["error"] = False, f"{type(err).__name__}: {err}"
            rows.append(row)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="resume one case in five")
    args = p.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("WANDB_MODE", "offline")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        trainer, base = prepare(root)
        rows = matrix(trainer, base, root, resume_every=5 if args.quick else 1)
    print("| save | kill before step | torn write | killed | latest names | resumable |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['save']} | {r['step']} | {'yes' if r['torn'] else ''} | "
            f"{'yes' if r['killed'] else 'no (save ended)'} | {r.get('latest', '-')} | "
            f"{'yes' if r['resumable'] else 'NO: ' + str(r['error'])} |"
        )
    ok = sum(bool(r["resumable"]) for r in rows)
    print(f"\n{ok} of {len(rows)} resumable")


if __name__ == "__main__":
    main()
