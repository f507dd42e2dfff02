"""``torchrl-gdq train | eval | resume``: the command line of torchrl_gdq.

Examples::

    torchrl-gdq train algo=gdq env.n_robots=4 time_budget_s=600
    torchrl-gdq train --config my.yaml optim.lr=3e-4
    torchrl-gdq eval runs/gdq-n4-s0/latest --map test --steps 2000
    torchrl-gdq resume runs/gdq-n4-s0
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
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


def _run_name(cfg) -> str:
    if cfg.logging.run_name:
        return cfg.logging.run_name
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return f"{cfg.algo.name}-{cfg.env.name}-n{cfg.env.n_robots}-s{cfg.seed}-{stamp}"


def _cmd_train(args: argparse.Namespace) -> int:
    from torchrl_gdq.train import Trainer, load_config

    cfg = load_config(args.config, args.overrides)
    run_dir = Path(cfg.logging.run_dir) / _run_name(cfg)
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
    from torchrl_gdq.train import evaluate_checkpoint

    result = evaluate_checkpoint(
        args.checkpoint, map=args.map, steps=args.steps, num_envs=args.num_envs, seed=args.seed
    )
    print(format_table({args.map: result}, ["success", "reward", "steps", "collision"]))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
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
    p = argparse.ArgumentParser(prog="torchrl-gdq", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train an algorithm (gdq, qmix, vdn, iql)")
    t.add_argument("--config", help="YAML config file")
    t.add_argument(
        "overrides", nargs="*", help="key=value overrides, e.g. algo=qmix env.n_robots=8"
    )
    t.set_defaults(func=_cmd_train)
    r = sub.add_parser("resume", help="continue a run from its latest checkpoint")
    r.add_argument("run_dir")
    r.set_defaults(func=_cmd_resume)
    e = sub.add_parser("eval", help="evaluate a checkpoint greedily")
    e.add_argument("checkpoint", help="a checkpoint folder, or a run folder (its latest)")
    e.add_argument("--map", default="test")
    e.add_argument("--steps", type=int, default=1000)
    e.add_argument("--num-envs", type=int, default=8)
    e.add_argument("--seed", type=int, default=12345)
    e.add_argument("--json", help="also write the result to this JSON file")
    e.set_defaults(func=_cmd_eval)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchrl-gdq`` command; returns the exit status."""
    os.environ.setdefault("WANDB_MODE", "offline")
    args = _parser().parse_args(argv)
    from torchrl_gdq.train.checkpoint import CheckpointError
    from torchrl_gdq.train.config import ConfigError

    try:
        return args.func(args)
    except (ConfigError, CheckpointError) as err:
        print(f"torchrl-gdq: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
