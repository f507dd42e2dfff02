"""Where a training run's time goes, and what a collector process buys.

1. **Profile** (in-process collection): one ``Trainer`` run of ``--seconds`` with a timer
   around each stage of the loop: the env's step and reset (physics, lidar, respawns), the
   policy's forward pass (acting), the n-step windows, replay extend and sample, the loss
   forward, backward with clipping, Adam, the priority update, the target update and the
   metrics. What no timer covers is the collector's own TensorDict plumbing and logging.
2. **Collector process**: ``collector_processes=0`` and ``=1`` (the envs and the acting policy
   in a second process that reads the learner's weights from shared memory) trained back to
   back, A B A B, each for ``--seconds``; env steps and updates per second, medians and ratio.
   The update-to-data ratio is the same in both (``optim.updates_per_batch`` per batch), so
   env steps per second is learning speed per wall-clock second.

Each run uses ``threads`` torch threads per process (1 by default). Usage::

    python benchmarks/pipeline_profile.py                       # N=4, 60 s runs, 2 repeats
    python benchmarks/pipeline_profile.py --seconds 20 --repeats 1 algo=iql env.n_robots=2

Cost: ``(1 + 2 x --repeats)`` runs of ``--seconds`` plus about 10 s of set-up each: about 6 min
with the defaults (60 s, 2 repeats).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torchrl_gdq.bench.sweep import cpu_model
from torchrl_gdq.train import Trainer, load_config

QUIET = [
    "eval.interval_frames=0",
    "eval.steps=10",
    "eval.num_envs=1",
    "eval.gif=false",
    "checkpoint.interval_frames=0",
    "logging.progress=false",
    "total_frames=100000000",
]


class Timers:
    """Seconds spent in each wrapped callable, by stage name."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, name: str, fn: Callable) -> Callable:
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - t0

        return timed

    def patch(self, obj: Any, attr: str, name: str) -> None:
        setattr(obj, attr, self.wrap(name, getattr(obj, attr)))


class _TimedCall:
    """A callable object (the n-step builder) whose ``__call__`` is timed."""

    def __init__(self, inner: Any, timed: Callable) -> None:
        self._inner, self._timed = inner, timed

    def __call__(self, *args, **kwargs):
        return self._timed(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def profile(overrides: list[str], seconds: float) -> dict[str, Any]:
    """Time each stage of one in-process run; shares of ``train_time``."""
    cfg = load_config(
        overrides=[*QUIET, *overrides, "collector_processes=0", f"time_budget_s={seconds}"]
    )
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(cfg, run_dir)
        t = Timers()
        t.patch(tr.env, "_step", "env step (physics, lidar)")
        t.patch(tr.env, "_reset", "env reset (respawns)")
        t.patch(tr.policy, "forward", "acting (policy forward)")
        t.patch(tr.metrics, "add", "metrics")
        t.patch(tr.buffer, "extend", "replay extend")
        t.patch(tr.buffer, "sample", "replay sample")
        t.patch(tr.loss_module, "forward", "loss forward")
        t.patch(tr.optimizer, "step", "Adam step")
        t.patch(tr.buffer, "update_tensordict_priority", "priority update")
        t.patch(tr.target_updater, "step", "target update")
        t.patch(tr, "_update", "_update")
        tr.nstep = _TimedCall(tr.nstep, t.wrap("n-step windows", tr.nstep.__call__))
        tr.train()
        total, frames, updates = tr.train_time, tr.frames, tr.updates
    s = dict(t.seconds)
    update_parts = (
        "replay sample",
        "loss forward",
        "Adam step",
        "priority update",
        "target update",
    )
    s["backward + clipping"] = s.pop("_update") - sum(s.get(k, 0.0) for k in update_parts)
    s["collector plumbing, logging"] = total - sum(s.values())
    return {"train_time_s": total, "frames": frames, "updates": updates, "stages_s": s}


def throughput(overrides: list[str], seconds: float, processes: int) -> dict[str, float]:
    """One run of ``seconds``: env steps and updates per second."""
    cfg = load_config(
        overrides=[
            *QUIET,
            *overrides,
            f"collector_processes={processes}",
            f"time_budget_s={seconds}",
        ]
    )
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(cfg, run_dir)
        tr.train()
        return {
            "frames_per_s": tr.frames / tr.train_time,
            "updates_per_s": tr.updates / tr.train_time,
            "train_time_s": tr.train_time,
        }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("overrides", nargs="*", help="key=value config overrides for every run")
    p.add_argument("--seconds", type=float, default=60.0, help="training seconds per run")
    p.add_argument(
        "--repeats", type=int, default=2, help="A B pairs of the process comparison (0: none)"
    )
    p.add_argument("--skip-profile", action="store_true")
    p.add_argument("--json", default="runs/bench/pipeline_profile.json")
    a = p.parse_args(argv)
    if a.repeats < 0:
        p.error(f"--repeats must be >= 0 (0 skips the process comparison), got {a.repeats}")
    os.environ.setdefault("WANDB_MODE", "offline")
    threads = load_config(overrides=a.overrides).threads
    out: dict[str, Any] = {
        "overrides": a.overrides,
        "seconds": a.seconds,
        "threads_per_process": threads,
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
    }
    print(f"# {out['machine']}; {threads} torch thread(s) per process; overrides {a.overrides}")
    if not a.skip_profile:
        prof = profile(a.overrides, a.seconds)
        out["profile"] = prof
        total = prof["train_time_s"]
        print(
            f"\n## Where the time goes: {total:.0f} s, {prof['frames']} env steps, "
            f"{prof['updates']} updates\n\n| stage | s | share | us per env step |\n|---|---|---|---|"
        )
        for name, sec in sorted(prof["stages_s"].items(), key=lambda kv: -kv[1]):
            print(f"| {name} | {sec:.1f} | {sec / total:.0%} | {1e6 * sec / prof['frames']:.0f} |")
    if a.repeats:
        out["collector_process"] = compare_processes(a.overrides, a.seconds, a.repeats)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2))
    return out


def compare_processes(overrides: list[str], seconds: float, repeats: int) -> dict[str, Any]:
    """``collector_processes`` 0 and 1 trained A B A B: the runs, medians and ratio (printed)."""
    runs: dict[int, list[dict[str, float]]] = {0: [], 1: []}
    for _ in range(repeats):
        for processes in (0, 1):  # A B A B
            runs[processes].append(throughput(overrides, seconds, processes))
    med = {
        k: {m: statistics.median(r[m] for r in v) for m in ("frames_per_s", "updates_per_s")}
        for k, v in runs.items()
    }
    ratio = med[1]["frames_per_s"] / med[0]["frames_per_s"]
    print(
        f"\n## A collector process ({repeats} x A B, {seconds:.0f} s each)\n\n"
        "| collector_processes | env steps/s (median) | updates/s | all runs (env steps/s) |\n"
        "|---|---|---|---|"
    )
    for k, v in runs.items():
        rates = ", ".join(f"{r['frames_per_s']:.0f}" for r in v)
        print(f"| {k} | {med[k]['frames_per_s']:.0f} | {med[k]['updates_per_s']:.1f} | {rates} |")
    print(f"\nratio (1 / 0): {ratio:.2f}x")
    return {"runs": runs, "median": med, "ratio": ratio}


if __name__ == "__main__":
    main()
