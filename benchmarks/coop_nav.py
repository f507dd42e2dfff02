"""Cooperative navigation (the paper's Fig. 3): IQL, VDN, QMIX and GDQ, 5 seeds, both backends.

    python benchmarks/coop_nav.py                                # VMAS then mpe2, 5 seeds each
    python benchmarks/coop_nav.py --backend vmas --seeds 0 1 2   # one backend, fewer seeds
    python benchmarks/coop_nav.py --dry-run                      # the runs and what they cost
    python benchmarks/coop_nav.py --quick                        # seconds: does it all run?
    python benchmarks/coop_nav.py --report-only --publish docs/results

Each backend is one sweep of ``torchrl_gdq.bench.sweep`` (``benchmarks/protocols/
coop_nav_vmas.yaml`` and ``coop_nav_pettingzoo.yaml``: frame budgets, so that runs compare on a
loaded machine) into ``RESULTS/<backend>/`` (one folder per run, resumable: rerun the same
command after an interruption; finished runs are skipped, killed ones continue from their last
checkpoint). Every run ends with a greedy evaluation. The report
(:func:`torchrl_gdq.bench.report.write_report`) goes to ``RESULTS/report/``: reward,
distance from the landmarks and collision % as mean ± std and IQM with 95 % bootstrap CIs, for
the greedy evaluation and for the last 100 training episodes; the ordering of the algorithms;
marl-eval JSON, CSV, learning curves; the command, machine and wall time per run. ``--publish
ROOT`` makes a contribution folder per backend, ``ROOT/coop_nav_<backend>-<machine>`` (see
``docs/contributing-results.md``; with ``--report-only`` it trains nothing, but first checks
the finished runs against the protocol files and records them as they say today). Extra
``key=value`` arguments change every run (``algo.n_step=5``) or the sweep
(``evaluation.steps=200``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torchrl_gdq.bench.sweep import EvaluationSpec, RunSpec

HERE = Path(__file__).resolve().parent
BACKENDS = ("vmas", "pettingzoo")
ALGOS = ("gdq_paper", "qmix", "vdn", "iql")  # the paper's estimator: the task's reward is shared
CHOICES = ("gdq_paper", "gdq", "qmix", "vdn", "iql")
PROTOCOLS = {b: HERE / "protocols" / f"coop_nav_{b}.yaml" for b in BACKENDS}
# --quick: a few seconds per run, for both backends (frames_per_batch a multiple of num_envs)
QUICK = ["total_frames=512", "env.num_envs=2", "frames_per_batch=64", "replay.warmup_frames=128",
         "replay.batch_size=32", "replay.capacity=4096", "optim.updates_per_batch=2",
         "exploration.anneal_frames=256", "logging.interval_frames=128",
         "checkpoint.interval_frames=0", "evaluation.steps=50", "evaluation.num_envs=2"]  # fmt: skip


@dataclass(frozen=True)
class CostModel:
    """Seconds of one run at 1 torch thread: ``frame_s`` per env step collected (env + policy +
    n-step + replay insert), ``update_s`` per optimisation step (batch 256), ``eval_step_s``
    per step of one evaluation env, ``overhead_s`` for start-up, checkpoints and the report of
    a run. Measured for GDQ on the 2-core AMD EPYC this was written on, under a load of 2-3
    (another job on the cores): 8192 frames with 112 and 448 updates (3.9 s, 8.5 s); 140k
    frames, 4.3k updates: 100 s (VMAS); 12.9k frames, 744 updates: 55 s (mpe2). Other
    algorithms are assumed to cost the same per update."""

    frame_s: float
    update_s: float
    eval_step_s: float
    overhead_s: float


COST = {
    "vmas": CostModel(frame_s=2.9e-4, update_s=0.0138, eval_step_s=1e-4, overhead_s=12.0),
    "pettingzoo": CostModel(frame_s=3.5e-3, update_s=0.0138, eval_step_s=6e-3, overhead_s=12.0),
}


def estimate_seconds(backend: str, config: dict, evaluation: EvaluationSpec) -> tuple[float, int]:
    """``(seconds, updates)`` of one run of the resolved ``config`` (a ``TrainConfig`` dict).

    Example:
        >>> from torchrl_gdq.bench.sweep import EvaluationSpec
        >>> cfg = {"total_frames": 2560, "frames_per_batch": 256, "replay": {"warmup_frames": 0},
        ...        "optim": {"updates_per_batch": 8}}
        >>> s, updates = estimate_seconds("vmas", cfg, EvaluationSpec(steps=100, num_envs=16))
        >>> updates, round(s, 1)  # 2560 x 2.9e-4 + 80 x 0.0138 + 1600 x 1e-4 + 12
        (80, 14.0)
    """
    c = COST[backend]
    fpb = config["frames_per_batch"]
    batches = math.ceil(config["total_frames"] / fpb)
    warm = math.ceil(config["replay"]["warmup_frames"] / fpb)  # batches before the first update
    updates = max(0, batches - max(0, warm - 1)) * config["optim"]["updates_per_batch"]
    eval_s = evaluation.steps * evaluation.num_envs * c.eval_step_s
    seconds = batches * fpb * c.frame_s + updates * c.update_s + eval_s + c.overhead_s
    return seconds, updates


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        epilog="Cost: about 4 min per VMAS run and 4 min per mpe2 run on 2 cores, two at a time: "
        "about 80 min for both backends x 4 algorithms x 5 seeds (--dry-run prints the "
        "estimate).",
    )
    p.add_argument("overrides", nargs="*", help="key=value overrides of every run / the sweep")
    p.add_argument("--backend", nargs="+", default=list(BACKENDS), metavar="BACKEND",
                   help="vmas, pettingzoo (alias mpe2) or both (default: vmas pettingzoo)")  # fmt: skip
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=CHOICES, metavar="ALGO",
                   help=f"any of {', '.join(CHOICES)} (default: {' '.join(ALGOS)})")  # fmt: skip
    p.add_argument("--seeds", nargs="+", type=int, default=None,
                   help="seeds (default 0 1 2 3 4; --quick: 0)")  # fmt: skip
    p.add_argument(
        "--frames",
        type=int,
        help="env steps per run (default: the protocol's: "
        "VMAS 300000, mpe2 40000); epsilon anneals over the protocol's share of it",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="runs at once, one process each (0: in this process; default 2)",
    )
    p.add_argument("--results", help="results folder (default runs/bench/coop_nav, --quick: "
                   "runs/bench/coop_nav_quick)")  # fmt: skip
    p.add_argument("--publish", metavar="ROOT", help="publish each backend's runs into ROOT "
                   "(docs/results/coop_nav_<backend>-<machine>)")  # fmt: skip
    p.add_argument("--machine", help="machine label of --publish (default: <cores>core)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default 2000)")
    p.add_argument("--report-only", action="store_true", help="no training: the report only")
    p.add_argument("--dry-run", action="store_true", help="list the runs and their cost")
    p.add_argument("--quick", action="store_true", help="a seconds-long smoke form (1 seed)")
    p.add_argument("--no-progress", action="store_true")
    return p


def _backends(names: list[str]) -> list[str]:
    """``--backend`` values -> the backends, in order, without repeats; a bad one is an error."""
    out = []
    for name in names:
        if name == "both":
            out += BACKENDS
        elif name == "mpe2":
            out.append("pettingzoo")
        elif name in BACKENDS:
            out.append(name)
        else:
            raise ValueError(
                f"--backend {name!r} is not a backend: expected vmas, pettingzoo (or mpe2) or both"
            )
    return list(dict.fromkeys(out))


def _anneal_share(backend: str) -> float:
    """The protocol's ``exploration.anneal_frames / total_frames`` (its resolved config)."""
    from torchrl_gdq.bench.sweep import load_sweep, plan_runs

    (run,) = plan_runs(
        load_sweep(PROTOCOLS[backend], ["axes.algo=[gdq_paper]", "axes.seed=[0]"]), "."
    )
    cfg = _resolved(run)
    return cfg["exploration"]["anneal_frames"] / cfg["total_frames"]


def _sweep_overrides(args: argparse.Namespace, backend: str, seeds: list[int]) -> list[str]:
    """The ``key=value`` overrides of one backend's sweep file."""
    out = [f"axes.algo=[{','.join(args.algos)}]", f"axes.seed=[{','.join(map(str, seeds))}]"]
    if args.quick:
        out += [*QUICK, f"name=coop_nav_{backend}-quick"]
    if args.frames is not None:
        share = _anneal_share(backend)
        out += [f"total_frames={args.frames}",
                f"exploration.anneal_frames={max(1, round(share * args.frames))}"]  # fmt: skip
    return out + list(args.overrides)


def _command(args: argparse.Namespace, backends: list[str], seeds: list[int]) -> str:
    parts = ["python benchmarks/coop_nav.py", "--backend", *backends, "--algos", *args.algos,
             "--seeds", *map(str, seeds)]  # fmt: skip
    if args.frames is not None:
        parts += ["--frames", str(args.frames)]
    if args.quick:
        parts.append("--quick")
    if args.results:
        parts += ["--results", args.results]
    if args.reps != 2000:
        parts += ["--reps", str(args.reps)]
    return " ".join([*parts, *args.overrides])


def _dry_run(sweeps: dict, results: Path, workers: int) -> None:
    from torchrl_gdq.bench.run import run_progress
    from torchrl_gdq.bench.sweep import plan_runs

    total = 0.0
    for backend, sweep in sweeps.items():
        runs = plan_runs(sweep, results / backend)
        progress = [run_progress(r.run_dir) for r in runs]
        todo = [r for r, p in zip(runs, progress, strict=True) if p != "finished"]
        seconds, updates = estimate_seconds(backend, _resolved(runs[0]), sweep.evaluation)
        total += seconds * len(todo)
        frames = runs[0].config["total_frames"]
        print(f"{backend}: {len(runs)} runs into {results / backend} ({len(todo)} to do); "
              f"{frames} frames and ~{updates} updates per run, estimated ~{seconds / 60:.1f} "
              "min each at 1 torch thread on a loaded 2-core CPU")  # fmt: skip
        print(f"  protocol's stated cost: {sweep.cost}")
        for r, p in zip(runs, progress, strict=True):
            print(f"  {r.name}" + ("" if p == "new" else f" ({p})"))
    w = max(1, workers)
    print(f"estimated total: ~{total / 60:.0f} min of runs, ~{total / 60 / w:.0f} min of wall "
          f"time with {w} worker(s) (plus ~1 min for the report); the cost model is "
          "benchmarks/coop_nav.py's COST")  # fmt: skip


def _resolved(run: RunSpec) -> dict:
    """The full config dict of a planned run (its preset and defaults filled in)."""
    from torchrl_gdq.train.config import config_from_dict, config_to_dict

    return config_to_dict(config_from_dict(run.config))


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    os.environ.setdefault("WANDB_MODE", "offline")
    try:
        backends = _backends(args.backend)
    except ValueError as err:
        parser.error(str(err))  # exits with status 2
    seeds = args.seeds if args.seeds is not None else ([0] if args.quick else list(range(5)))
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        parser.error(f"--seeds {seeds}: expected distinct integers >= 0")
    if args.frames is not None and args.frames < 1:
        parser.error(f"--frames {args.frames}: expected an integer >= 1")
    if args.workers < 0:
        parser.error(f"--workers {args.workers}: expected an integer >= 0")

    from torchrl_gdq.bench.sweep import SweepError, load_sweep, run_sweep

    default = "coop_nav_quick" if args.quick else "coop_nav"
    results = Path(args.results or Path("runs") / "bench" / default)
    try:
        sweeps = {b: load_sweep(PROTOCOLS[b], _sweep_overrides(args, b, seeds)) for b in backends}
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        _dry_run(sweeps, results, args.workers)
        return 0

    status = 0
    if not args.report_only or args.publish:  # publishing records the protocol as it is today
        for backend, sweep in sweeps.items():
            if args.report_only and not (results / backend).is_dir():
                continue
            print(f"{sweep.name}: {backend} into {results / backend}", flush=True)
            try:
                summary = run_sweep(sweep, results / backend, workers=args.workers,
                                    progress=not args.no_progress,
                                    train=not args.report_only)  # fmt: skip
            except SweepError as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
            for name, err in summary.failed.items():
                print(f"failed: {backend}/{name}: {err}", file=sys.stderr)
                status = 1

    from torchrl_gdq.bench.publish import publish_and_check
    from torchrl_gdq.bench.report import write_report

    done = [results / b for b in backends if list((results / b).glob("*/result.json"))]
    if not done:
        print(f"error: no report: no finished run in {results}", file=sys.stderr)
        return 1
    files = write_report(done, results / "report", reps=args.reps,
                         command=_command(args, backends, seeds))  # fmt: skip
    print(f"report: {files['report.md']}")
    for folder in done if args.publish else ():
        status = publish_and_check(folder, args.publish, args.machine, args.reps) or status
    return status


if __name__ == "__main__":
    sys.exit(main())
