"""Overlay the training curves of several run folders (success and collision % vs env steps).

    python benchmarks/plot_runs.py RUN_A RUN_B --labels A B --out compare.png

Cost: seconds (it reads each run folder's metrics.csv; nothing is trained).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from torchrl_gdq.bench.curves import read_metrics  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n")[0], epilog="Cost: seconds (nothing is trained)."
    )
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--labels", nargs="*")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--title", default="")
    args = p.parse_args()
    labels = args.labels or [r.name for r in args.runs]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharex=True)
    for run, label in zip(args.runs, labels, strict=True):
        rows = read_metrics(run)
        x = [r["frames"] for r in rows]
        axes[0].plot(x, [r["train/success"] for r in rows], label=label)
        axes[1].plot(x, [r["train/collision"] for r in rows], label=label)
    for ax, name in zip(axes, ("success %", "collision %"), strict=True):
        ax.set_xlabel("env steps (all envs)")
        ax.set_ylabel(f"{name} (last 100 epochs per robot)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if args.title:
        fig.suptitle(args.title)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(args.out)


if __name__ == "__main__":
    main()
