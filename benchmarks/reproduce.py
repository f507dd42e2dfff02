"""Reproduce the paper's navigation results: the sweep, then the report (Table I and curves).

    python benchmarks/reproduce.py defaults --dry-run     # the runs, what is done, the stated cost
    python benchmarks/reproduce.py defaults               # 75 runs of 300k-600k frames (~8 h on 2 cores)
    python benchmarks/reproduce.py defaults --publish docs/results  # docs/results/paper_defaults-<machine>
    python benchmarks/reproduce.py full                   # 120 runs of 500k frames (days on 2 cores)
    python benchmarks/reproduce.py full --ray-address auto --workers 64

The protocols are ``benchmarks/protocols/paper_defaults.yaml`` (the package's training defaults,
5 algorithms, 5 seeds) and ``paper_full.yaml`` (the paper's LSTM network, 10 seeds); results go
to ``runs/bench/paper_<protocol>/`` (one folder per run, resumable: rerun the same command after
an interruption) and the report to its ``report/`` folder. ``--publish ROOT`` copies the runs'
data (no checkpoints) with a manifest and the report into the contribution folder
``ROOT/<protocol>-<machine>`` and says whether it is fit to commit (``torchrl-gdq report
--check``); with ``--report-only`` it trains nothing, but first checks the finished runs
against the protocol file and records the protocol as the file says today. Extra
``key=value`` arguments change the sweep, e.g. ``axes.seed=[0,1]`` or ``total_frames=100000``
(a sweep with overrides is not publishable).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTOCOLS = {"defaults": HERE / "protocols" / "paper_defaults.yaml",
             "full": HERE / "protocols" / "paper_full.yaml"}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("protocol", choices=sorted(PROTOCOLS), help="defaults or full")
    parser.add_argument("overrides", nargs="*", help="key=value sweep overrides")
    parser.add_argument("--results", help="results folder (default runs/bench/paper_<protocol>)")
    parser.add_argument("--workers", type=int, default=2, help="runs at once (default 2)")
    parser.add_argument("--ray-address", help="a Ray cluster ('auto', 'ray://host:10001')")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications")
    parser.add_argument("--publish", metavar="ROOT", help="publish into ROOT (e.g. docs/results)")
    parser.add_argument("--machine", help="machine label of --publish (default: <cores>core)")
    parser.add_argument("--report-only", action="store_true", help="no training: report only")
    parser.add_argument("--dry-run", action="store_true", help="list the runs, run nothing")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    os.environ.setdefault("WANDB_MODE", "offline")

    from torchrl_gdq.bench.publish import publish_and_check
    from torchrl_gdq.bench.report import write_report
    from torchrl_gdq.bench.sweep import SweepError, describe_plan, load_sweep, plan_runs, run_sweep

    try:
        sweep = load_sweep(PROTOCOLS[args.protocol], args.overrides)
    except SweepError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    results = Path(args.results or Path("runs") / "bench" / sweep.name)
    runs = plan_runs(sweep, results)
    if args.dry_run:
        print(describe_plan(sweep, runs, results))
        return 0
    print(f"{sweep.name}: {len(runs)} runs into {results}\ncost: {sweep.cost}")
    status = 0
    if not args.report_only or args.publish:  # publishing records the protocol as it is today
        try:
            summary = run_sweep(
                sweep,
                results,
                workers=args.workers,
                ray_address=args.ray_address,
                progress=not args.no_progress,
                train=not args.report_only,
            )
        except SweepError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        for name, err in summary.failed.items():
            print(f"failed: {name}: {err}", file=sys.stderr)
        status = 0 if summary.ok else 1
    command = " ".join(["python benchmarks/reproduce.py", args.protocol, *args.overrides]
                       + ([f"--results {args.results}"] if args.results else [])
                       + ([f"--reps {args.reps}"] if args.reps != 2000 else []))  # fmt: skip
    files = write_report(results, reps=args.reps, command=command)
    print(f"report: {files['report.md']}")
    if args.publish:
        status = publish_and_check(results, args.publish, args.machine, args.reps) or status
    return status


if __name__ == "__main__":
    sys.exit(main())
