"""The main job: train 4 robots with GDQ on the lidar navigation task, then evaluate.

Runs a few minutes on a laptop CPU with the defaults (a collector process beside the learner
when there are two cores), and prints the greedy success rate on the
training map and on the unseen test map before and after training. Any config key can be
overridden on the command line::

    python examples/navigation_gdq.py                       # GDQ, 4 robots, ~3 minutes
    python examples/navigation_gdq.py algo=qmix env.n_robots=2 time_budget_s=60
    python examples/navigation_gdq.py --quick               # a 20-second smoke run

Outputs go to ``runs/<name>/``: config.yaml, metrics.csv, eval.csv, learning_curve.png,
diagnostics.png, eval.gif and checkpoints (``torchrl-gdq resume runs/<name>`` continues; Ctrl-C
stops training with a checkpoint).
``python docs/_scripts/make_pictures.py --run runs/<name>`` draws the README's animation of the
trained robots on the unseen map and copies the run's learning curve.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("WANDB_MODE", "offline")

from torchrl_gdq.cli import format_table  # noqa: E402
from torchrl_gdq.train import (  # noqa: E402
    Trainer,
    TrainingInterrupted,
    builders,
    evaluate,
    load_config,
)
from torchrl_gdq.train.run_folder import default_run_name  # noqa: E402

DEFAULTS = ["algo=gdq", "env.n_robots=4", "time_budget_s=180", "total_frames=2000000"]
# With two cores or more the envs step in a collector process beside the learner: 1.47x the env
# steps per second at N = 4 (benchmarks/training_throughput.py --collector-ab); the run is then
# not bit-for-bit reproducible (collector_processes=0 is).
DEFAULTS += ["collector_processes=1"] if (os.cpu_count() or 1) >= 2 else []
QUICK = ["time_budget_s=20", "eval.steps=300", "eval.num_envs=4", "replay.warmup_frames=500"]


def greedy_scores(trainer: Trainer) -> dict[str, dict[str, float]]:
    """Greedy success on the training map and on the unseen map, same goals every time."""
    cfg = trainer.cfg
    out = {}
    for label, map_name in (("train map", cfg.env.map), ("unseen map", cfg.eval.map)):
        env = builders.make_env(cfg, train=False, map=map_name)
        out[label] = evaluate(env, trainer.greedy_policy, cfg.eval.steps)
        env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a 20-second smoke run")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = parser.parse_args()
    cfg = load_config(overrides=DEFAULTS + (QUICK if args.quick else []) + args.overrides)
    run_dir = Path(cfg.logging.run_dir) / default_run_name(cfg)
    print(
        f"Training {cfg.algo.name.upper()} with {cfg.env.n_robots} robots for "
        f"{cfg.time_budget_s:.0f} s on {cfg.device}; outputs in {run_dir}"
    )
    trainer = Trainer(cfg, run_dir)
    before = greedy_scores(trainer)
    try:
        trainer.train()
    except TrainingInterrupted as stop:  # Ctrl-C: a checkpoint of where it stopped was written
        print(stop, file=sys.stderr)
        sys.exit(128 + stop.signum)
    after = greedy_scores(trainer)
    rows = {}
    for label in before:
        rows[f"{label}, before"] = before[label]
        rows[f"{label}, after"] = after[label]
    print(
        f"\nGreedy evaluation ({cfg.eval.num_envs} envs x {cfg.eval.steps} steps, "
        f"{trainer.frames} training frames, {trainer.train_time:.0f} s):"
    )
    print(format_table(rows, ["success", "collision", "reward", "steps", "epochs"]))
    print(f"\nLearning curve: {run_dir / 'learning_curve.png'}")


if __name__ == "__main__":
    main()
