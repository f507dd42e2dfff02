"""Ablation runner: each row is one config (any ``key=value`` flips), trained over seeds.

Every row x robot count x seed is a resumable sweep run (``torchrl_gdq.bench.sweep``), trained
for a wall-clock budget on the `train` map and evaluated greedily on the unseen `test` map
(8 envs x 1000 steps). The table gives, mean ± std over seeds, the 100-epoch training success
at the time marks (``--marks``) and env-step marks (``--frame-marks``), the mean over a window
(``--plateau`` seconds, ``--plateau-steps`` env steps), peak, final, the decline of the
3-minute means, final collisions, env steps and the unseen-map success. ``--compare`` adds
each row's difference to reference rows with bootstrap CIs over seeds, and the paired
difference over the seeds both rows ran (``compare.md``, ``compare.png``).

    python benchmarks/ablation.py --list                       # the built-in rows
    python benchmarks/ablation.py --rows gdq iql --robots 4 --seeds 0 1 2 --budget 900 \\
        --plateau 300 900 --compare iql
    python benchmarks/ablation.py --row tau0.01 algo.tau=0.01 --rows gdq --compare gdq
    python benchmarks/ablation.py --report-only --rows gdq fit-state --compare gdq \\
        --plateau-steps 150000 600000                          # tables from finished runs

Cost: each run trains ``--budget`` seconds (default 900) plus about 40 s of set-up and
evaluation, ``--workers`` runs at a time (default 2, one torch thread each): one row at 2 robot
counts x 3 seeds is about 48 min on 2 cores; the command prints its estimate before it starts.
Rerunning a command skips finished runs and continues killed ones from their last checkpoint.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import textwrap
from pathlib import Path

from torchrl_gdq.bench.curves import DECLINE_WINDOW_S, collect, finished_runs, pm, read_metrics

# name -> (label, overrides of the training config's defaults); ``algo=NAME`` picks the preset
ROWS: dict[str, tuple[str, list[str]]] = {
    "gdq": ("GDQ, navigation defaults", ["algo=gdq"]),
    "gdq_paper": ("GDQ, the paper's reading (MLP over all V_j, state fit)", ["algo=gdq_paper"]),
    "iql": ("IQL", ["algo=iql"]),
    "vdn": ("VDN", ["algo=vdn"]),
    "qmix": ("QMIX", ["algo=qmix"]),
    "fit-state": (
        "GDQ, estimator fits R + gamma^n V_G' (the paper's state fit)",
        ["algo=gdq", "algo.gdq.fit=state"],
    ),
    "w0": (
        "GDQ, global_value_weight 0 (IQL's target at GDQ's cost)",
        ["algo=gdq", "algo.gdq.global_value_weight=0"],
    ),
    "w0.5": ("GDQ, global_value_weight 0.5", ["algo=gdq", "algo.gdq.global_value_weight=0.5"]),
    "branch-each": ("GDQ, every branch fitted", ["algo=gdq", "algo.branch_loss=each"]),
    "iql-branch-each": ("IQL, every branch fitted", ["algo=iql", "algo.branch_loss=each"]),
    "nstep3": ("GDQ, 3-step returns", ["algo=gdq", "algo.n_step=3"]),
    "l2": ("GDQ, L2 loss (not Huber)", ["algo=gdq", "algo.loss_function=l2"]),
    "euclidean": ("GDQ, straight-line progress", ["algo=gdq", "env.progress=euclidean"]),
    "iql-euclidean": ("IQL, straight-line progress", ["algo=iql", "env.progress=euclidean"]),
    "lidar-range": ("GDQ, lidar as range / 3.5", ["algo=gdq", "env.lidar_encoding=range"]),
    "eps0.05": ("GDQ, eps_end 0.05", ["algo=gdq", "exploration.eps_end=0.05"]),
    "qmix-agents": (
        "QMIX, bootstrap while any robot is alive",
        ["algo=qmix", "algo.mixer_termination=agents"],
    ),
    "shared": ("GDQ, half of each reward shared", ["algo=gdq", "env.reward_sharing=0.5"]),
    "iql-shared": ("IQL, half of each reward shared", ["algo=iql", "env.reward_sharing=0.5"]),
}

BASE = {
    "env.name": "navigation",
    "total_frames": 100_000_000,  # the time budget ends every run
    "logging.interval_frames": 2_000,
    "checkpoint.interval_frames": 50_000,
    "eval.interval_frames": 0,
    "eval.steps": 100,
    "eval.num_envs": 2,
    "eval.gif": False,
}
TRAIN_SEEDS = [0, 1, 2]  # trained when --seeds is not given (a report then reads every seed)
SEEDS_HELP = "seeds to train (default 0 1 2) and to report (default: every finished one)"
DECLINE_HEAD = f"decline of {DECLINE_WINDOW_S / 60:g}-min means"
RUN_OVERHEAD_S = 40.0  # set-up and the final evaluation of one run, on 2 cores


def split_algo(overrides: list[str]) -> tuple[str, list[str]]:
    """(the algorithm, the other overrides) of a row: ``algo=NAME`` or ``algo.name=NAME``.

    Example:
        >>> split_algo(["algo=qmix", "algo.n_step=3"])
        ('qmix', ['algo.n_step=3'])
    """
    algo, rest = "gdq", []
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() in ("algo", "algo.name"):
            algo = value.strip()
        else:
            rest.append(item)
    return algo, rest


def row_sweep(row: str, overrides: list[str], robots: list[int], seeds: list[int],
              budget: float, extra: list[str]):  # fmt: skip
    """The sweep of one row: its algorithm, robot counts and seeds, with its overrides."""
    from torchrl_gdq.bench.sweep import sweep_from_dict

    algo, rest = split_algo(overrides)
    data = {
        "name": f"ablation-{row}",
        "description": " ".join(overrides),
        "base": {**BASE, "time_budget_s": budget},
        "axes": {"algo": [algo], "n_robots": robots, "seed": seeds},
        "evaluation": {"maps": ["test"], "steps": 1000, "num_envs": 8, "seed": 12345},
    }
    return sweep_from_dict(data, [*rest, *extra])


def run_rows(rows: dict[str, list[str]], robots: list[int], seeds: list[int] | None,
             budget: float, results: Path, workers: int, extra: list[str]) -> None:  # fmt: skip
    """Train (or resume, or skip) every run of ``rows`` into ``results/<row>/``."""
    from torchrl_gdq.bench.sweep import run_sweep

    seeds = TRAIN_SEEDS if seeds is None else seeds
    sweeps = {row: row_sweep(row, over, robots, seeds, budget, extra) for row, over in rows.items()}
    n_runs = len(rows) * len(robots) * len(seeds)
    hours = n_runs * (budget + RUN_OVERHEAD_S) / max(workers, 1) / 3600
    print(f"{n_runs} runs x {budget:g} s of training on {workers} workers: ~{hours:.1f} h")
    for row, sweep in sweeps.items():
        summary = run_sweep(sweep, results / row, workers)
        if not summary.ok:
            print(f"row {row}: failed runs {summary.failed}", file=sys.stderr)


def _window_label(window: tuple[float, float], unit: str = "min") -> str:
    """``"mean success % over 5-15 min"`` (a window in s) or ``"... over 150k-600k steps"``."""
    if unit == "min":
        return f"mean success % over {window[0] / 60:g}-{window[1] / 60:g} min"
    return f"mean success % over {window[0] / 1e3:g}k-{window[1] / 1e3:g}k steps"


def table(summaries: dict[tuple[str, int], list[dict[str, float]]], labels: dict[str, str],
          marks: list[float], frame_marks=(), plateau=None, plateau_steps=None) -> str:  # fmt: skip
    """Markdown, one row per (row, N): mean ± std over seeds."""
    cols = [f"success@{m:g}s" for m in marks] + [f"success@{f / 1e3:g}k" for f in frame_marks]
    head = ["row", "N", "seeds", *[f"success % at {m / 60:g} min" for m in marks],
            *[f"success % at {f / 1e3:g}k steps" for f in frame_marks]]  # fmt: skip
    for key, window, unit in (("plateau", plateau, "min"), ("plateau_steps", plateau_steps, "")):
        if window is not None:
            cols.append(key)
            head.append(_window_label(window, unit))
    head += ["peak %", "final %", DECLINE_HEAD, "final coll. %", "frames (k)",
             "unseen success %", "unseen coll. %"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (row, n), runs in summaries.items():
        cells = [labels[row], str(n), str(len(runs))]
        cells += [pm([r[c] for r in runs]) for c in cols]
        cells += [pm([r[k] for r in runs]) for k in ("peak", "final", "decline", "collision")]
        cells += [pm([r["frames"] / 1e3 for r in runs], 0)]
        cells += [pm([r[k] for r in runs]) for k in ("unseen_success", "unseen_collision")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def compare(summaries: dict[tuple[str, int], list[dict[str, float]]], labels: dict[str, str],
            references: list[str], metric: str) -> str:  # fmt: skip
    """Markdown, each row against each reference row at the same N on ``metric``: both means
    over seeds, their difference with its 95 % bootstrap CI, the probability that a seed of
    the row beats a seed of the reference (rliable's probability of improvement) with its CI
    (both need 2 seeds a side), and the paired difference over the seeds both rows ran."""
    from torchrl_gdq.bench import stats

    head = ["row", "reference", "N", "seeds", "row %", "reference %", "difference [95 % CI]",
            "P(row > reference) [95 % CI]", "paired difference [95 % CI] (pairs)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for ref in references:
        for (row, n), runs in summaries.items():
            if row == ref or (ref, n) not in summaries:
                continue
            x = [r[metric] for r in runs if math.isfinite(r[metric])]
            y = [r[metric] for r in summaries[(ref, n)] if math.isfinite(r[metric])]
            if not x or not y:
                continue
            diff, poi = "-", "-"
            if len(x) > 1 and len(y) > 1:
                d, lo, hi = stats.mean_difference(x, y)
                diff = f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]"
                p, p_lo, p_hi = stats.probability_of_improvement(x, y)
                poi = f"{p:.2f} [{p_lo:.2f}, {p_hi:.2f}]"
            cells = [labels[row], labels[ref], str(n), f"{len(x)} / {len(y)}", pm(x), pm(y),
                     diff, poi, _paired(runs, summaries[(ref, n)], metric)]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _paired(runs: list[dict[str, float]], refs: list[dict[str, float]], metric: str) -> str:
    """``"+d [lo, hi] (pairs)"`` of ``metric`` over the seeds both lists hold; ``-`` below 2."""
    from torchrl_gdq.bench import stats

    ref_by_seed = {r["seed"]: r[metric] for r in refs if "seed" in r and math.isfinite(r[metric])}
    pairs = [(r[metric], ref_by_seed[r["seed"]]) for r in runs
             if r.get("seed") in ref_by_seed and math.isfinite(r[metric])]  # fmt: skip
    if len(pairs) < 2:
        return "-"
    d, lo, hi = stats.paired_difference(*zip(*pairs, strict=True))
    return f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}] ({len(pairs)})"


def plot(results: Path, rows: list[str], labels: dict[str, str], robots: list[int], path: Path,
         seeds: list[int] | None = None) -> None:  # fmt: skip
    """Training success (mean over seeds) against training time (top) and env steps (bottom),
    one column per robot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, len(robots), figsize=(5.5 * len(robots), 7.5), squeeze=False)
    for col, n in enumerate(robots):
        for i, row in enumerate(rows):
            curves = [read_metrics(r) for r in finished_runs(results, row, n, seeds)]
            if not curves:
                continue
            for ax, x, scale in ((axes[0][col], "time_s", 60), (axes[1][col], "frames", 1e3)):
                grid = np.linspace(0, min(c[-1][x] for c in curves), 100)
                ys = [np.interp(grid, [r[x] for r in c], [r["train/success"] for r in c])
                      for c in curves]  # fmt: skip
                label = textwrap.fill(f"{labels[row]} ({len(curves)} seeds)", 55)
                ax.plot(grid / scale, np.mean(ys, axis=0), color=f"C{i % 10}", label=label)
        for ax, xlabel in ((axes[0][col], "training time (min)"), (axes[1][col], "env steps (k)")):
            ax.set(title=f"N = {n}", xlabel=xlabel, ylabel="success % (last 100 epochs)")
            ax.grid(alpha=0.3)
    for ax in axes[0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_rows(p: argparse.ArgumentParser, names: list[str] | None,
               custom: list[list[str]]) -> dict[str, list[str]]:  # fmt: skip
    """The rows to run: the built-in ``names`` and the ``--row NAME key=value ...`` ones."""
    rows = {}
    for name in names or []:
        if name not in ROWS:
            p.error(f"unknown row {name!r}: expected one of {list(ROWS)}, or --row NAME key=value")
        rows[name] = ROWS[name][1]
    for name, *overrides in custom:
        bad = [item for item in overrides if "=" not in item]
        if bad or not overrides:
            p.error(f"--row {name}: expected NAME key=value ..., got {overrides}")
        rows[name] = overrides
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        epilog="Cost: each run trains --budget s plus ~40 s; --workers runs at a time.",
    )
    p.add_argument("--rows", nargs="+", metavar="ROW", help="built-in rows (--list)")
    p.add_argument("--row", nargs="+", action="append", default=[], metavar="NAME_OR_KEY=VALUE",
                   help="a row of your own: NAME key=value ... (repeatable)")  # fmt: skip
    p.add_argument("--robots", nargs="+", type=int, default=[2, 4])
    p.add_argument("--seeds", nargs="+", type=int, default=None, help=SEEDS_HELP)
    p.add_argument("--budget", type=float, default=900.0, help="training seconds per run")
    p.add_argument("--marks", nargs="+", type=float, default=[300.0, 900.0], help="seconds")
    p.add_argument("--frame-marks", nargs="*", type=float, default=[], help="env steps")
    p.add_argument("--plateau", nargs=2, type=float, metavar=("START", "END"),
                   help="also the mean success over START-END seconds of training")  # fmt: skip
    p.add_argument("--plateau-steps", nargs=2, type=float, metavar=("START", "END"),
                   help="also the mean success over START-END env steps (equal experience)")  # fmt: skip
    p.add_argument("--compare", nargs="+", default=[], metavar="ROW",
                   help="each row against these rows, on the --plateau-steps mean if given, "
                   "else the --plateau mean, else the success at the last mark")  # fmt: skip
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--results", default="runs/ablation", help="one sub-folder per row")
    p.add_argument("--set", nargs="*", default=[], help="overrides for every row (key=value)")
    p.add_argument("--list", action="store_true", help="print the built-in rows and exit")
    p.add_argument("--report-only", action="store_true", help="no training: tables and plot")
    args = p.parse_args(argv)
    if args.list:
        for name, (label, overrides) in ROWS.items():
            print(f"{name:16s} {' '.join(overrides):44s} {label}")
        return 0
    for flag, window in (("--plateau", args.plateau), ("--plateau-steps", args.plateau_steps)):
        if window is not None and not 0 <= window[0] < window[1]:
            p.error(f"{flag} {window[0]:g} {window[1]:g}: expected 0 <= START < END")
    rows = parse_rows(p, args.rows, args.row)
    if not rows:
        p.error("no rows: name built-in ones with --rows (see --list) or add --row NAME key=value")
    references = parse_rows(p, [r for r in args.compare if r not in rows], [])
    labels = {name: ROWS[name][0] if name in ROWS else " ".join(rows[name]) for name in rows}
    labels.update({name: ROWS[name][0] for name in references})
    results = Path(args.results)
    if not args.report_only:
        run_rows(rows, args.robots, args.seeds, args.budget, results, args.workers, args.set)
    plateau = tuple(args.plateau) if args.plateau else None
    plateau_steps = tuple(args.plateau_steps) if args.plateau_steps else None
    shown = list(dict.fromkeys([*rows, *args.compare]))  # the references in the table too
    summaries = collect(results, shown, args.robots, args.marks, args.frame_marks, plateau,
                        plateau_steps, args.seeds)  # fmt: skip
    if not summaries:
        p.error(f"no finished runs of rows {shown} at N = {args.robots} under {results}/")
    md = table(summaries, labels, args.marks, args.frame_marks, plateau, plateau_steps)
    (results / "table.md").write_text(md + "\n")
    (results / "summary.json").write_text(
        json.dumps({f"{s}-n{n}": v for (s, n), v in summaries.items()}, indent=1)
    )
    plot(results, shown, labels, args.robots, results / "ablation.png", args.seeds)
    print(md)
    if args.compare:
        if plateau_steps:
            metric, label = "plateau_steps", _window_label(plateau_steps, "steps")
        elif plateau:
            metric, label = "plateau", _window_label(plateau)
        else:
            metric = f"success@{args.marks[-1]:g}s"
            label = f"success % at {args.marks[-1] / 60:g} min"
        versus = compare(summaries, labels, args.compare, metric)
        (results / "compare.md").write_text(f"On the {label}:\n\n{versus}\n")
        plot_seeds(summaries, labels, metric, label, results / "compare.png")
        print(f"\n{label}:\n{versus}")
    return 0


def plot_seeds(summaries: dict[tuple[str, int], list[dict[str, float]]], labels: dict[str, str],
               metric: str, label: str, path: Path) -> None:  # fmt: skip
    """``metric`` per seed (dots) and its mean (a bar), one panel per robot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = sorted({n for _, n in summaries})
    rows = list(dict.fromkeys(row for row, _ in summaries))
    fig, axes = plt.subplots(1, len(robots), figsize=(1.0 + 1.3 * len(rows) * len(robots), 4.2),
                             squeeze=False)  # fmt: skip
    for ax, n in zip(axes[0], robots, strict=True):
        for x, row in enumerate(rows):
            vals = [r[metric] for r in summaries.get((row, n), []) if math.isfinite(r[metric])]
            if vals:
                ax.scatter([x] * len(vals), vals, color=f"C{x % 10}", alpha=0.7, zorder=3)
                ax.hlines(statistics.mean(vals), x - 0.3, x + 0.3, color=f"C{x % 10}", lw=2.5)
        ax.set_xticks(range(len(rows)), rows, rotation=30, ha="right", fontsize=8)
        ax.set(title=f"N = {n}", ylabel=f"{label}, one dot per seed")
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
