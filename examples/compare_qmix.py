"""GDQ against QMIX on the navigation task: the same networks, replay, n-step and budget.

Trains each algorithm for the same wall-clock budget with the Trainer, then evaluates both
greedily on the unseen ``test`` map with the same goal sequence, and prints one table. The
tutorial that walks through it is docs/tutorials/compare-qmix.md.

    python examples/compare_qmix.py                    # 2 robots, 120 s per algorithm and seed
    python examples/compare_qmix.py --budget 600 --robots 4 --seeds 0 1 2
    python examples/compare_qmix.py --quick            # a few seconds per algorithm
"""

import argparse
import math
import os
from pathlib import Path

os.environ.setdefault("WANDB_MODE", "offline")

from torchrl_gdq.cli import format_table  # noqa: E402
from torchrl_gdq.train import Trainer, load_config  # noqa: E402
from torchrl_gdq.train.run_folder import default_run_name  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("--quick", action="store_true", help="a tiny run that only checks the script")
parser.add_argument("--budget", type=float, default=120.0, help="training seconds per run")
parser.add_argument("--robots", type=int, default=2)
parser.add_argument("--seeds", type=int, nargs="+", default=[0])
parser.add_argument("--out", default="runs/compare_qmix")
parser.add_argument("overrides", nargs="*", help="key=value config overrides for both algorithms")
args = parser.parse_args()

COMMON = [
    f"env.n_robots={args.robots}",
    "eval.map=test",  # the unseen map
    "eval.interval_frames=0",  # evaluate once, at the end
    "eval.gif=false",
    "logging.progress=false",
    f"logging.run_dir={args.out}",
]
if args.quick:
    COMMON += [
        "total_frames=512",
        "env.num_envs=4",
        "frames_per_batch=128",
        "replay.warmup_frames=128",
        "replay.batch_size=32",
        "eval.steps=50",
        "eval.num_envs=2",
        "model.num_cells=[32]",
        "model.stream_cells=16",
        "env.epoch_timeout=40",  # so that some epochs end within the few steps
    ]
else:
    COMMON += [f"time_budget_s={args.budget}", "total_frames=100000000", "eval.steps=1000"]

COLUMNS = ["success", "collision", "reward", "steps", "epochs"]
results: dict[str, dict[str, list[float]]] = {}
for algo in ("gdq", "qmix"):
    for seed in args.seeds:
        cfg = load_config(overrides=[*COMMON, f"algo={algo}", f"seed={seed}", *args.overrides])
        run = default_run_name(cfg)  # a new folder each time: the example can be run again
        print(f"training {run} ...", flush=True)
        summary = Trainer(cfg, Path(args.out) / run).train()
        for split in ("train", "eval"):
            row = results.setdefault(f"{algo.upper()} {split}", {c: [] for c in COLUMNS})
            for c in COLUMNS:
                row[c].append(float(summary[split].get(c, math.nan)))


def mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


table = {name: {c: mean(v) for c, v in row.items()} for name, row in results.items()}
print(
    f"\n{args.robots} robots, {len(args.seeds)} seed(s), "
    + ("quick mode" if args.quick else f"{args.budget:.0f} s of training each")
    + "; train = last 100 epochs per robot, eval = greedy on the unseen map:"
)
print(format_table(table, COLUMNS))
