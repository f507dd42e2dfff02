"""``torchrl-gdq train | eval | resume | export | bench | report``: the command line of torchrl_gdq.

Examples::

    torchrl-gdq train algo=gdq env.n_robots=4 time_budget_s=600
    torchrl-gdq train --config my.yaml optim.lr=3e-4
    torchrl-gdq eval runs/gdq-n4-s0/latest --map test --steps 2000
    torchrl-gdq resume runs/gdq-n4-s0
    torchrl-gdq export runs/gdq-n4-s0 --format onnx --robot 0
    torchrl-gdq bench benchmarks/protocols/paper_defaults.yaml --workers 2 --report
    torchrl-gdq report runs/bench/paper_defaults --reps 2000
    torchrl-gdq bench benchmarks/protocols/tiny.yaml --publish docs/results
    torchrl-gdq report --check docs/results/tiny-2core
    torchrl-gdq report docs/results/paper_defaults-<machine-a> docs/results/paper_defaults-<machine-b> --out merged
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main", "format_table"]


def format_table(rows: dict[str, dict[str, float]], columns: Sequence[str]) -> str:
    """A small markdown table: one row per entry of ``rows``."""
    head = "| | " + " | ".join(columns) + " |"
    sep = "|---|" + "---|" * len(columns)
    lines = [head, sep]
    for name, values in rows.items():
        cells = []
        for c in columns:
            v = values.get(c, float("nan"))
            cells.append(f"{v:.1f}" if isinstance(v, float) else str(v))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _cmd_train(args: argparse.Namespace) -> int:
    from torchrl_gdq.train import Trainer, load_config
    from torchrl_gdq.train.run_folder import default_run_name

    cfg = load_config(args.config, args.overrides)
    run_dir = Path(cfg.logging.run_dir) / default_run_name(cfg)
    print(f"run folder: {run_dir}")
    summary = Trainer(cfg, run_dir).train()
    _print_summary(summary)
    return 0


def _cmd_resume(args: argparse.Namespace) -> int:
    from torchrl_gdq.train import Trainer

    trainer = Trainer.resume(args.run_dir)
    print(f"resuming {args.run_dir} at frame {trainer.frames}")
    _print_summary(trainer.train())
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from torchrl_gdq.train import evaluate_checkpoint, load_checkpoint
    from torchrl_gdq.train.config import ConfigError, config_from_dict
    from torchrl_gdq.train.evaluate import reward_note

    for flag, value, least in (("--steps", args.steps, 1), ("--num-envs", args.num_envs, 1),
                               ("--seed", args.seed, 0)):  # fmt: skip
        if value < least:
            raise ConfigError(f"eval {flag} {value} is not allowed: expected an integer >= {least}")
    state, _ = load_checkpoint(args.checkpoint, require=("config", "loss_module"))  # named errors

    result = evaluate_checkpoint(
        args.checkpoint,
        map=args.map,
        steps=args.steps,
        num_envs=args.num_envs,
        seed=args.seed,
        lidar_noise=args.lidar_noise,
        ray_dropout=args.ray_dropout,
        ray_dropout_value=args.ray_dropout_value,
        control_delay=args.control_delay,
        velocity_noise=args.velocity_noise,
    )
    print(format_table({args.map: result}, ["success", "reward", "steps", "collision"]))
    if note := reward_note(config_from_dict(state["config"])):
        print(note)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from torchrl_gdq.deploy import ExportError, export_policy

    try:
        path = export_policy(args.run_dir, args.format, out=args.out, robot=args.robot)
    except ExportError as err:
        print(f"torchrl-gdq: error: {err}", file=sys.stderr)
        return 2
    print(f"exported {args.format}: {path} (actions checked against the torch policy)")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from torchrl_gdq.bench.sweep import (
        STOP_GRACE_S,
        SweepError,
        describe_plan,
        load_sweep,
        plan_runs,
        run_sweep,
    )

    try:
        sweep = load_sweep(args.sweep, args.overrides)
        results = Path(args.results) if args.results else Path("runs") / "bench" / sweep.name
        runs = plan_runs(sweep, results)
        if args.dry_run:
            print(describe_plan(sweep, runs, results))
            return 0
        print(f"sweep {sweep.name}: {len(runs)} runs into {results}")
        summary = run_sweep(
            sweep,
            results,
            workers=args.workers,
            ray_address=args.ray_address,
            progress=not args.no_progress,
        )
    except SweepError as err:
        print(f"torchrl-gdq: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "torchrl-gdq: sweep stopped; runs in training were given "
            f"{STOP_GRACE_S:.0f} s to write a checkpoint, and the same command continues the "
            "sweep from each run's latest one",
            file=sys.stderr,
        )
        return 130
    print(
        f"{len(summary.runs)} runs: {len(summary.skipped)} already finished, "
        f"{len(summary.started)} started, {len(summary.resumed)} resumed, "
        f"{len(summary.evaluated)} only evaluated, {len(summary.failed)} failed"
    )
    for name, err in summary.failed.items():
        print(f"  failed: {name}: {err} (see {results / name / 'error.json'})", file=sys.stderr)
    if not (args.report or args.publish):
        return 0 if summary.ok else 1
    if not any((Path(r.run_dir) / "result.json").is_file() for r in runs):
        return 1
    try:
        from torchrl_gdq.bench.publish import publish_and_check
        from torchrl_gdq.bench.report import write_report
    except ImportError as err:
        print(f"torchrl-gdq: error: no report: {err}", file=sys.stderr)
        return 1
    if args.report:
        files = write_report(results, reps=args.reps)
        print(f"report: {files['report.md']}")
    if args.publish and publish_and_check(results, args.publish, args.machine, args.reps):
        return 1
    return 0 if summary.ok else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from torchrl_gdq.bench.contribution import (
        ContributionError,
        check_contribution,
        is_contribution,
        write_index,
    )

    if args.check:
        bad = 0
        for folder in args.results_dirs:
            problems = check_contribution(folder)
            print(f"{folder}: " + ("ok" if not problems else f"{len(problems)} problem(s)"))
            for problem in problems:
                print(f"  {problem}")
            bad += bool(problems)
        return 1 if bad else 0
    from torchrl_gdq.bench.report import write_report

    try:
        files = write_report(
            args.results_dirs,
            out_dir=args.out,
            reps=args.reps,
            seed=args.seed,
            eval_map=args.map,
            reference=args.reference,
            curve_x=args.x,
        )
    except (FileNotFoundError, ImportError, ContributionError) as err:
        print(f"torchrl-gdq: error: {err}", file=sys.stderr)
        return 2
    folder = Path(args.results_dirs[0])
    if args.out is None and is_contribution(folder):
        print(f"index: {write_index(folder.parent)}")
    text = files["report.md"].read_text()
    table = text.split("## ", 2)[1] if "## " in text else text
    print("## " + table.strip())
    print(f"\nreport: {files['report.md']} ({', '.join(sorted(files))})")
    return 0


def _print_summary(summary: dict) -> None:
    train, ev = summary["train"], summary["eval"]
    print(
        format_table(
            {"train (last 100 epochs)": train, "eval (greedy)": ev},
            ["success", "reward", "steps", "collision"],
        )
    )


def _parser() -> argparse.ArgumentParser:
    examples = textwrap.dedent(__doc__.split("Examples::", 1)[1]).strip("\n")
    p = argparse.ArgumentParser(
        prog="torchrl-gdq",
        description="Train, evaluate, export and benchmark GDQ and its baselines (IQL, VDN,\n"
        "QMIX). Ctrl-C during training writes a checkpoint that `resume` continues.",
        epilog="examples:\n" + textwrap.indent(examples, "  "),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train an algorithm (gdq, qmix, vdn, iql)")
    t.add_argument("--config", help="YAML config file")
    t.add_argument(
        "overrides", nargs="*", help="key=value overrides, e.g. algo=qmix env.n_robots=8"
    )
    t.set_defaults(func=_cmd_train)
    r = sub.add_parser("resume", help="continue a run from its latest checkpoint")
    r.add_argument("run_dir", help="the run folder (it holds `latest` and the checkpoints)")
    r.set_defaults(func=_cmd_resume)
    e = sub.add_parser("eval", help="evaluate a checkpoint greedily")
    e.add_argument("checkpoint", help="a checkpoint folder, or a run folder (its latest)")
    e.add_argument("--map", default="test")
    e.add_argument("--steps", type=int, default=1000)
    e.add_argument("--num-envs", type=int, default=8)
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--json", help="also write the result to this JSON file")
    e.add_argument("--lidar-noise", type=float, default=0.0, help="range noise std (m)")
    e.add_argument("--ray-dropout", type=float, default=0.0, help="P(a ray loses its return)")
    e.add_argument("--ray-dropout-value", choices=["max", "zero"], default="max")
    e.add_argument("--control-delay", type=int, default=0, help="actions this many steps late")
    e.add_argument(
        "--velocity-noise", type=float, default=0.0, help="P(a velocity is one table step off)"
    )
    e.set_defaults(func=_cmd_eval)
    x = sub.add_parser("export", help="write a run's greedy policy as ONNX or TorchScript")
    x.add_argument("run_dir", help="a run folder (its latest checkpoint) or a checkpoint folder")
    x.add_argument("--format", choices=["onnx", "torchscript"], default="onnx")
    x.add_argument("--out", help="the file to write (default: RUN_DIR/policy.onnx or .pt)")
    x.add_argument("--robot", type=int, help="one robot's network (default: the team's)")
    x.set_defaults(func=_cmd_export)
    b = sub.add_parser("bench", help="run a sweep file (algorithms x N x seeds x maps)")
    b.add_argument("sweep", help="sweep YAML file, e.g. benchmarks/protocols/paper_defaults.yaml")
    b.add_argument(
        "overrides",
        nargs="*",
        help="key=value: axes.seed=[0,1], evaluation.steps=500, or any config key (all runs)",
    )
    b.add_argument("--results", help="results folder (default: runs/bench/<sweep name>)")
    b.add_argument("--workers", type=int, default=2, help="runs at once (0: in this process)")
    b.add_argument("--ray-address", help="run on this Ray cluster ('auto', 'local', ray://...)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--dry-run", action="store_true", help="list the runs and the cost, run nothing")
    b.add_argument("--report", action="store_true", help="write the report when done")
    b.add_argument("--reps", type=int, default=2000, help="bootstrap replications (reports)")
    b.add_argument(
        "--publish",
        metavar="ROOT",
        help="copy the runs' data into ROOT/<protocol>-<machine> with its report",
    )
    b.add_argument("--machine", help="machine label of --publish (default: <cores>core)")
    b.set_defaults(func=_cmd_bench)
    rp = sub.add_parser("report", help="tables, marl-eval JSON, CSV and plots of results folders")
    rp.add_argument(
        "results_dirs",
        nargs="+",
        metavar="DIR",
        help="sweep results folders or contribution folders (several: one report)",
    )
    rp.add_argument(
        "--check",
        action="store_true",
        help="check contribution folders (clean commit, every seed and file)",
    )
    rp.add_argument("--out", help="output folder (default: the contribution folder, or DIR/report)")
    rp.add_argument("--reps", type=int, default=2000, help="bootstrap replications")
    rp.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    rp.add_argument("--map", help="evaluation map of the tables (default: the sweep's first)")
    rp.add_argument("--reference", default="gdq", help="algorithm of the improvement table")
    rp.add_argument("--x", choices=["frames", "epochs"], default="frames", help="curve x axis")
    rp.set_defaults(func=_cmd_report)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchrl-gdq`` command; returns the exit status."""
    os.environ.setdefault("WANDB_MODE", "offline")
    args = _parser().parse_args(argv)
    from torchrl_gdq.envs.maps import MapError
    from torchrl_gdq.train import TrainingInterrupted
    from torchrl_gdq.train.checkpoint import CheckpointError
    from torchrl_gdq.train.config import ConfigError
    from torchrl_gdq.train.run_folder import RunFolderError

    try:
        return args.func(args)
    except (ConfigError, CheckpointError, MapError, RunFolderError) as err:
        message = " ".join(str(err).split())  # one line, whatever the message holds
        print(f"torchrl-gdq: error: {message}", file=sys.stderr)
        return 2
    except TrainingInterrupted as stop:
        print(f"torchrl-gdq: {stop}", file=sys.stderr)
        return 128 + stop.signum  # the shell's status of a process ended by that signal
    except KeyboardInterrupt:  # outside training (an evaluation): nothing half-written stays
        print("torchrl-gdq: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
