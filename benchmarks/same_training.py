"""Whether this checkout trains exactly as another revision: a refactor's check.

Trains one deterministic run (the envs in the learner's process, ``collector_processes=0``) with
the package at ``--baseline REV`` (a ``git worktree``, removed at the end) and one with this
checkout, each in a fresh process, then compares every tensor of the loss module's state (the
robots' online and target networks, the estimator) and every logged row but the wall-clock
columns. Exit status 0 when the two runs are identical, 1 when they differ. Runs of a sweep made
at one commit describe another commit's code when this says identical for their config.

Cost: about 1 min on 2 cores with the defaults (two runs of 12.8k env steps, 4 robots).

    python benchmarks/same_training.py --baseline 8de6a76
    python benchmarks/same_training.py --baseline main algo=qmix env.n_robots=8
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RUN = ["env.n_robots=4", "total_frames=12800", "replay.warmup_frames=2000",
       "logging.progress=false", "logging.interval_frames=2560", "eval.interval_frames=0",
       "eval.steps=50", "eval.num_envs=1", "eval.gif=false", "checkpoint.interval_frames=0",
       "collector_processes=0"]  # fmt: skip
WALL_CLOCK = ("time_s", "fps")


def worker(root: Path, out: Path, overrides: list[str]) -> None:
    """The child: train with the ``torchrl_gdq`` under ``root``, save its state to ``out``."""
    import torch

    import torchrl_gdq
    from torchrl_gdq.train import Trainer, load_config

    package = Path(torchrl_gdq.__file__).resolve()
    if not package.is_relative_to(root.resolve()):
        raise SystemExit(f"imported torchrl_gdq from {package}, expected it under {root}")
    cfg = load_config(overrides=[*RUN, *overrides])
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "run")
        trainer.train()
    rows = [{k: float(v) for k, v in r.items() if k not in WALL_CLOCK} for r in trainer.history]
    state = {k: v.detach().cpu() for k, v in trainer.loss_module.state_dict().items()}
    torch.save({"state": state, "rows": rows, "updates": trainer.updates}, out)


def train_with(root: Path, out: Path, overrides: list[str]) -> dict[str, Any]:
    """One run in a fresh process with ``PYTHONPATH=root``; what :func:`worker` saved."""
    import torch

    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(root), str(out), "--"]
    env = {**os.environ, "PYTHONPATH": str(root), "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([*cmd, *overrides], env=env, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(
            f"training with {root} failed:\n{proc.stdout[-2000:]}{proc.stderr[-3000:]}"
        )
    return torch.load(out, weights_only=True)


def compare(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What differs between two saved runs (empty: identical)."""
    import torch

    diffs = []
    if a["updates"] != b["updates"]:
        diffs.append(f"updates: {a['updates']} and {b['updates']}")
    if a["state"].keys() != b["state"].keys():
        diffs.append(f"state keys: {sorted(a['state'].keys() ^ b['state'].keys())}")
    for k in sorted(a["state"].keys() & b["state"].keys()):
        x, y = a["state"][k], b["state"][k]
        if x.shape != y.shape:
            diffs.append(f"{k}: shape {tuple(x.shape)} and {tuple(y.shape)}")
        elif not torch.equal(x, y):
            diffs.append(f"{k}: max |difference| {(x.float() - y.float()).abs().max().item():.3g}")
    if json.dumps(a["rows"]) != json.dumps(b["rows"]):  # NaN (no epoch ended yet) equals NaN
        diffs.append(f"logged rows: {len(a['rows'])} and {len(b['rows'])}, values differ")
    return diffs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="Cost: about 1 min on 2 cores with the defaults.",
    )
    p.add_argument("--baseline", default="main", help="git revision to compare this checkout with")
    p.add_argument(
        "overrides", nargs="*", help="config key=value of both runs (after the defaults)"
    )
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker(Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[5:])
        return 0
    a = p.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from training_throughput import worktree

    with contextlib.ExitStack() as stack:
        baseline_root, commit = stack.enter_context(worktree(a.baseline))
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory()))
        print(f"# baseline {a.baseline} = {commit}; this checkout: {ROOT}", flush=True)
        base = train_with(baseline_root, tmp / "baseline.pt", a.overrides)
        here = train_with(ROOT, tmp / "checkout.pt", a.overrides)
    diffs = compare(base, here)
    what = (
        f"{len(here['state'])} tensors, {here['updates']} updates, {len(here['rows'])} logged rows"
    )
    if not diffs:
        print(f"identical: {what} (the script's run{''.join(' ' + o for o in a.overrides)})")
        return 0
    print(f"different ({what}):\n" + "\n".join(f"- {d}" for d in diffs))
    return 1


if __name__ == "__main__":
    sys.exit(main())
