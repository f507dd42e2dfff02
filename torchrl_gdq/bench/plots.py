"""PNG plots of a report: learning curves (mean ± std over seeds) and IQM bars with CIs."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_gdq.bench.marl_eval import interpolate, shortest_grid
from torchrl_gdq.bench.results import (
    LABELS,
    LOWER_IS_BETTER,
    METRICS,
    NAV_METRICS,
    Metric,
    algo_label,
    task_label,
)

__all__ = ["plot_curves", "plot_iqm"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(
    runs: list[dict[str, Any]],
    algos: Sequence[str],
    tasks: Sequence[str],
    path: Path,
    curve_x: str = "frames",
    metrics: Sequence[Metric] = (NAV_METRICS["success"],),
    task_title: Callable[[str], str] = task_label,
    window: str = "last 100 epochs",
    ylim: dict[str, tuple[float, float]] | None = None,
    title: str = "Training success, mean ± std over seeds",
) -> None:
    """Training curves, mean ± std over seeds, one line per algorithm: a row of panels per
    metric, a column per task (a run's ``"task"``); x is ``frames`` or epochs per robot."""
    plt = _plt()
    from matplotlib.ticker import EngFormatter

    ylim = {"success": (0.0, 100.0)} if ylim is None else ylim
    rows, cols = len(metrics), len(tasks)
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.2 * cols, 5.6), 3.4 * rows), squeeze=False)
    xkey = "frames" if curve_x == "frames" else "epochs_per_robot"
    for col, t in enumerate(tasks):
        for i, a in enumerate(algos):
            sel = [r for r in runs if r["algo"] == a and r["task"] == t]
            curves = []
            for r in sel:
                c = dict(r["curve"])
                c["epochs_per_robot"] = c["epochs"] / r["n_robots"]
                curves.append(c)
            grid = shortest_grid([{"curve": c} for c in curves], xkey)
            if grid.size == 0:
                continue
            for row, m in enumerate(metrics):
                ys = np.stack([interpolate(c, m.key, grid, xkey) for c in curves])
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter(
                        "ignore", RuntimeWarning
                    )  # all-NaN columns (no epoch yet)
                    mean = np.nanmean(ys, axis=0)
                    std = np.nanstd(ys, axis=0, ddof=1) if len(ys) > 1 else np.zeros_like(mean)
                ax = axes[row][col]
                color = f"C{i}"
                ax.plot(grid, mean, color=color, label=f"{algo_label(a)} ({len(sel)} seeds)")
                ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
        for row, m in enumerate(metrics):
            ax = axes[row][col]
            ax.set_title(task_title(t))
            ax.set_xlabel("env steps (all envs)" if curve_x == "frames" else "epochs per robot")
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 100k, not 100000
            if m.key in ylim:
                ax.set_ylim(*ylim[m.key])
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(fontsize=8, loc="lower right" if not m.lower_is_better else "upper right")
    for row, m in enumerate(metrics):
        axes[row][0].set_ylabel(f"{m.label.lower()} ({window})")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_iqm(iqms, algos, tasks, path: Path, reps: int) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.6 * len(METRICS), 3.4), squeeze=False)
    groups = [*tasks, *(["all"] if any("all" in v for v in iqms.values()) else [])]
    width = 0.8 / max(1, len(algos))
    for ax, m in zip(axes[0], METRICS, strict=True):
        for i, a in enumerate(algos):
            xs, ys, lo, hi = [], [], [], []
            for g, t in enumerate(groups):
                point, low, high = iqms[(a, m)].get(t, (math.nan,) * 3)
                if math.isfinite(point):
                    xs.append(g + (i - (len(algos) - 1) / 2) * width)
                    ys.append(point)
                    lo.append(point - low)
                    hi.append(high - point)
            if xs:
                ax.bar(xs, ys, width=width, color=f"C{i}", label=algo_label(a),
                       yerr=[lo, hi], capsize=3, error_kw={"linewidth": 1})  # fmt: skip
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([f"N={task_label(t)}" for t in groups], fontsize=8)
        ax.set_title(f"IQM {LABELS[m]}" + (" (lower is better)" if m in LOWER_IS_BETTER else ""),
                     fontsize=9)  # fmt: skip
        ax.grid(alpha=0.3, axis="y")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(f"Unseen-map IQM with 95 % stratified bootstrap CIs ({reps} reps)", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))  # the legend below the panels, off the bars
    fig.savefig(path, dpi=100)
    plt.close(fig)
