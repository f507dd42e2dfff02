"""The robots' state values, GDQ's estimator offset ``V_G,i - V_i`` and the robots' |TD|, per row.

Reads the run folders of ``benchmarks/ablation.py`` (no training): the replayed states' mean
``V_i`` (``loss/agent_value_mean``), for GDQ ``V_G,i - V_i`` on the same states
(``loss/global_value_mean`` minus it), and the robots' mean |TD| (``loss/agent_td_abs_mean``)
at fixed env steps, mean ± std over seeds, and plots the three against env steps. A negative
offset lowers every robot target that bootstraps on ``V_G'`` (``docs/gdq-stability.md``
section 20); a larger |TD| than IQL's at the same env steps is a noisier target (section 21).

    python benchmarks/value_offset.py --results runs/ablation15-epyc --robots 4 \\
        --rows others-only-linear-mean-geodesic fit-action iql-mean-geodesic \\
        --frame-marks 50000 100000 200000 300000 450000 --out docs/images/value-offset.png
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from ablation import ROWS, _at, _curve, finished_runs, pm  # noqa: E402

VALUE, GLOBAL, TD = "loss/agent_value_mean", "loss/global_value_mean", "loss/agent_td_abs_mean"


def offset_curve(run: Path, slug: str) -> list[dict[str, float]]:
    """The run's logged rows with ``"offset"`` = ``V_G - V_i`` (nan but for GDQ's rows: VDN and
    QMIX log their mixed ``Q_tot`` under the same column)."""
    gdq = ROWS[slug][1] == "gdq"
    return [
        {**r, "offset": r.get(GLOBAL, math.nan) - r.get(VALUE, math.nan) if gdq else math.nan}
        for r in _curve(run)
    ]


def row_values(runs: list[Path], slug: str, frame_marks: list[float]) -> dict[str, list[float]]:
    """``{"V@m", "offset@m", "td@m": [per seed]}`` at each env-step mark ``m``."""
    curves = [offset_curve(r, slug) for r in runs]
    out: dict[str, list[float]] = {}
    for m in frame_marks:
        out[f"V@{m:g}"] = [_at(c, m, "frames", VALUE) for c in curves]
        out[f"offset@{m:g}"] = [_at(c, m, "frames", "offset") for c in curves]
        out[f"td@{m:g}"] = [_at(c, m, "frames", TD) for c in curves]
    return out


def table(results: Path, slugs: list[str], n: int, frame_marks: list[float], seeds) -> str:
    """One markdown row per row slug: seeds, then ``V_i``, ``V_G - V_i`` and |TD| at each mark."""
    marks = [f"{m / 1000:g}k" for m in frame_marks]
    head = ["row", "seeds", *[f"V_i at {m}" for m in marks], *[f"V_G - V_i at {m}" for m in marks]]
    head += [f"robots' mean abs TD at {m}" for m in marks]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for slug in slugs:
        runs = finished_runs(results, slug, n, seeds)
        if not runs:
            continue
        values = row_values(runs, slug, frame_marks)
        cells = [ROWS[slug][0], str(len(runs))]
        cells += [pm(values[f"V@{m:g}"], 2) for m in frame_marks]
        cells += [pm(values[f"offset@{m:g}"], 3) for m in frame_marks]
        cells += [pm(values[f"td@{m:g}"], 3) for m in frame_marks]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(results: Path, slugs: list[str], n: int, seeds, path: Path) -> None:
    """``V_i``, ``V_G - V_i`` and |TD| against env steps, each row's mean over seeds (± std)."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8), sharex=True)
    for slug in slugs:
        curves = [offset_curve(r, slug) for r in finished_runs(results, slug, n, seeds)]
        if not curves:
            continue
        end = min(c[-1]["frames"] for c in curves)
        grid = np.linspace(0.0, end, 200)
        label = textwrap.fill(f"{ROWS[slug][0]} ({len(curves)} seeds)", 50)
        for ax, key in zip(axes, (VALUE, "offset", TD), strict=True):
            ys = np.array(
                [
                    np.interp(grid, [r["frames"] for r in c], [r.get(key, np.nan) for r in c])
                    for c in curves
                ]
            )
            if not np.isfinite(ys).any():
                continue
            line = ax.plot(grid, ys.mean(0), label=label)[0]
            ax.fill_between(grid, ys.mean(0) - ys.std(0), ys.mean(0) + ys.std(0), alpha=0.2, color=line.get_color())  # fmt: skip
    axes[0].set_ylabel("mean V_i of the replayed states")
    axes[1].set_ylabel("V_G,i - V_i on the same states")
    axes[1].axhline(0.0, color="k", lw=0.8)
    axes[2].set_ylabel("robots' mean |TD| on the same states")
    for ax in axes:
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1e3:g}k")
        ax.set_xlabel("env steps (all envs)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"N = {n}: the robots' values, the estimator's offset and the robots' |TD|")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--results", type=Path, default=Path("runs/ablation"))
    p.add_argument("--rows", nargs="+", required=True, metavar="ROW")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument(
        "--seeds", type=int, nargs="+", help="seeds to read (default: every finished one)"
    )
    p.add_argument("--frame-marks", type=float, nargs="+", default=[5e4, 1e5, 2e5, 3e5, 4.5e5])
    p.add_argument("--out", type=Path, help="the plot (default: <results>/value-offset-n<N>.png)")
    args = p.parse_args(argv)
    unknown = [r for r in args.rows if r not in ROWS]
    if unknown:
        p.error(f"unknown rows {unknown}: expected some of {list(ROWS)}")
    if not any(finished_runs(args.results, r, args.robots, args.seeds) for r in args.rows):
        print(f"no finished runs of {args.rows} at N={args.robots} under {args.results}", file=sys.stderr)  # fmt: skip
        return 1
    print(table(args.results, args.rows, args.robots, args.frame_marks, args.seeds))
    out = args.out or args.results / f"value-offset-n{args.robots}.png"
    plot(args.results, args.rows, args.robots, args.seeds, out)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
