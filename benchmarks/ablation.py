"""GDQ stability ablation: each row flips one switch of GDQ's defaults (or is a baseline).

The row ``defaults`` is GDQ with today's defaults; ``others-only-linear-mean-geodesic`` is the
same config with the paper's estimator fit (the defaults from session 12 to 17), ``fit-action``
is the same config as ``defaults``, and ``iql-mean-geodesic``, ``vdn-geodesic`` and
``qmix-geodesic`` are the baselines with the same defaults. Every other row was made, before
session 12, as a flip of the paper's reading (the row ``paper``: an MLP estimator over all V_j,
progress in a straight line, every branch fitted), so it starts from ``PAPER`` and keeps its
meaning and its runs' configs.

Every row x robot count x seed is a resumable sweep run (``torchrl_gdq.bench.sweep``) trained for
a wall-clock budget on the `train` map and evaluated greedily on the unseen `test` map. The table
gives, mean ± std over seeds, the 100-epoch training success at fixed times (``--marks``), the
peak and final success, the drop after the peak, the decline of the 3-minute means, final
collisions, frames, and the unseen-map success; a plot shows the success curves (mean over
seeds) per robot count. ``--compare`` adds each row's difference to reference rows, with
bootstrap CIs over the seeds, and the paired difference over the seeds both rows ran
(``compare.md``, and ``compare.png`` with every seed's value).

    python benchmarks/ablation.py --robots 2 4 --seeds 0 1 2 --budget 900 --marks 300 900
    python benchmarks/ablation.py --rows defaults iql-mean-geodesic --budget 300 --marks 300
    python benchmarks/ablation.py --list            # the rows and their overrides
    python benchmarks/ablation.py --report-only     # tables and plot from finished runs
    python benchmarks/ablation.py --report-only --seeds 0 1 2 3 4   # of these seeds only
    python benchmarks/ablation.py --report-only --rows geodesic --compare iql-geodesic \
        vdn-geodesic --plateau 300 900             # GDQ against IQL and VDN, 5-15 min means
    python benchmarks/ablation.py --report-only --rows fit-action --compare iql-mean-geodesic \
        --plateau-steps 150000 600000              # ... at equal experience: 150k-600k steps

Runs go two at a time (one torch thread each); rerunning the same command skips finished runs
and continues killed ones from their last checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import statistics
import sys
import textwrap
from pathlib import Path

from torchrl_gdq.train.config import PAPER_ESTIMATOR

# slug -> (label, algo, overrides of the chosen defaults)
JOINT = "algo.estimator_output=joint"
GEODESIC = "env.progress=geodesic"  # the progress reward measured around the obstacles
SHARED = "env.reward_sharing=0.5"  # each robot paid half its own reward, half the room's mean
# V_G,i = V_i + one MLP, shared by the robots, of the others' mean value
OTHERS_ONLY = [
    "algo.estimator_residual=true",
    "algo.estimator_equivariant=true",
    "algo.estimator_others_only=true",
]
BRANCH_MEAN = "algo.branch_loss=mean"  # fit mean_d Q_i^d(s, a_d), not every branch, to y_i
# GDQ's defaults until session 12, the paper's reading: an MLP estimator over all V_j, the
# progress reward in a straight line, every branch fitted to y_i, V_G,i fitted to G_i + V_G,i'
PAPER = [
    "env.progress=euclidean",
    "algo.branch_loss=each",
    "algo.estimator_fit=state",
    *(f"{key}={json.dumps(value)}" for key, value in PAPER_ESTIMATOR.items()),
]
REACH = (80, 90, 95)  # success thresholds whose first passage is timed (the goals)
DECLINE_WINDOW_S = 180.0  # the span of the success means whose best and last are compared
_FLIPS_OF_PAPER: dict[str, tuple[str, str, list[str]]] = {
    "paper": ("GDQ, the paper's reading (the defaults until session 12)", "gdq", []),
    "iql": ("IQL (independent dueling DDQN)", "iql", []),
    "vdn": ("VDN", "vdn", []),
    "qmix": ("QMIX", "qmix", []),
    "qmix-agents": (
        "QMIX, bootstrap while any robot is alive (the previous default)",
        "qmix",
        ["algo.mixer_termination=agents"],
    ),
    "vdn-survival": (
        "VDN, bootstrap scaled by the surviving share",
        "vdn",
        ["algo.mixer_termination=survival"],
    ),
    "lidar-range": (
        "GDQ, lidar as range / 3.5 (the previous default)",
        "gdq",
        ["env.lidar_encoding=range"],
    ),
    "iql-lidar-range": ("IQL, lidar as range / 3.5", "iql", ["env.lidar_encoding=range"]),
    "lidar-log": ("GDQ, lidar as log range", "gdq", ["env.lidar_encoding=log"]),
    "eps0.05": (
        "GDQ, eps_end 0.05 (the previous default)",
        "gdq",
        ["exploration.eps_end=0.05"],
    ),
    "stack3": (
        "GDQ, MLP over the last 3 observations",
        "gdq",
        ["model.core=stack", "env.history=3"],
    ),
    "stack8": (
        "GDQ, MLP over the last 8 observations",
        "gdq",
        ["model.core=stack", "env.history=8"],
    ),
    "flat-actions": ("GDQ, one head of 25 joint actions", "gdq", ["env.flat_actions=true"]),
    "gamma0.995": ("GDQ, gamma 0.995", "gdq", ["algo.gamma=0.995"]),
    "geodesic": ("GDQ, progress measured around obstacles", "gdq", [GEODESIC]),
    "residual-geodesic": (
        "GDQ, progress around obstacles, V_G,i = V_i + the estimator's MLP",
        "gdq",
        [GEODESIC, "algo.estimator_residual=true"],
    ),
    "residual": ("GDQ, V_G,i = V_i + the estimator's MLP", "gdq", ["algo.estimator_residual=true"]),
    "equivariant-geodesic": (
        "GDQ, progress around obstacles, one estimator MLP shared by the robots over "
        "(V_i, mean of the others' V_j)",
        "gdq",
        [GEODESIC, "algo.estimator_equivariant=true"],
    ),
    "equivariant": (
        "GDQ, one estimator MLP shared by the robots over (V_i, mean of the others' V_j)",
        "gdq",
        ["algo.estimator_equivariant=true"],
    ),
    "others-only-geodesic": (
        "GDQ, progress around obstacles, V_G,i = V_i + one shared MLP of the others' mean V_j",
        "gdq",
        [GEODESIC, *OTHERS_ONLY],
    ),
    "others-only-shared-geodesic": (
        "GDQ, progress around obstacles, half of each reward shared, V_G,i = V_i + one shared "
        "MLP of the others' mean V_j",
        "gdq",
        [GEODESIC, SHARED, *OTHERS_ONLY],
    ),
    "others-only-mean-geodesic": (
        "GDQ, progress around obstacles, V_G,i = V_i + one shared MLP of the others' mean V_j, "
        "the mean of the branches' Q fitted",
        "gdq",
        [GEODESIC, *OTHERS_ONLY, BRANCH_MEAN],
    ),
    "others-only-linear-mean-geodesic": (
        "GDQ, progress around obstacles, V_G,i = V_i + a linear map of the others' mean V_j, "
        "the mean of the branches' Q fitted",
        "gdq",
        [GEODESIC, *OTHERS_ONLY, "algo.estimator_num_cells=[]", BRANCH_MEAN],
    ),
    "iql-mean-geodesic": (
        "IQL, progress around obstacles, the mean of the branches' Q fitted",
        "iql",
        [GEODESIC, BRANCH_MEAN],
    ),
    "iql-mean-shared-geodesic": (
        "IQL, progress around obstacles, half of each reward shared, the mean of the branches' Q "
        "fitted",
        "iql",
        [GEODESIC, SHARED, BRANCH_MEAN],
    ),
    "w0.5-geodesic": (
        "GDQ, progress around obstacles, half V_G,i' half V_i' (w=0.5)",
        "gdq",
        [GEODESIC, "algo.global_value_weight=0.5"],
    ),
    "no-estimator-target-geodesic": (
        "GDQ, progress around obstacles, V_G' from the online estimator (no estimator target)",
        "gdq",
        [GEODESIC, "algo.estimator_target=false"],
    ),
    "vg-online-geodesic": (
        "GDQ, progress around obstacles, V_G' fed by online V_i",
        "gdq",
        [GEODESIC, "algo.next_value_from=online"],
    ),
    **{
        f"{algo}-geodesic": (
            f"{algo.upper()}, progress measured around obstacles",
            algo,
            [GEODESIC],
        )
        for algo in ("iql", "vdn", "qmix")
    },
    # half of each robot's reward is the room's mean: its return depends on the other robots
    **{
        f"{algo}-shared-geodesic": (
            f"{algo.upper()}, progress around obstacles, half of each reward shared",
            algo,
            [GEODESIC, SHARED],
        )
        for algo in ("gdq", "iql", "vdn", "qmix")
    },
    "joint": ("GDQ, one joint V_G of the team reward (w=1)", "gdq", [JOINT]),
    "joint-w0.5": (
        "GDQ, one joint V_G, half V_G' half V_i' (w=0.5, the previous default)",
        "gdq",
        [JOINT, "algo.global_value_weight=0.5"],
    ),
    "w0.5": ("GDQ, half V_G,i' half V_i' (w=0.5)", "gdq", ["algo.global_value_weight=0.5"]),
    "no-agent-target": ("GDQ, no robot target network", "gdq", ["algo.agent_target=false"]),
    "vg-online": ("GDQ, V_G' fed by online V_i", "gdq", ["algo.next_value_from=online"]),
    "joint-term-none": (
        "GDQ, joint V_G, estimator bootstrap unmasked",
        "gdq",
        [JOINT, "algo.global_termination=none"],
    ),
    "joint-term-all": (
        "GDQ, joint V_G, estimator stops when any robot crashes",
        "gdq",
        [JOINT, "algo.global_termination=all"],
    ),
    "joint-team-sum": (
        "GDQ, joint V_G of the team reward sum",
        "gdq",
        [JOINT, "algo.team_reward=sum"],
    ),
    "uniform": ("GDQ, uniform replay", "gdq", ["replay.prioritized=false"]),
    "nstep1": ("GDQ, 1-step returns", "gdq", ["algo.n_step=1"]),
    "nstep3": ("GDQ, 3-step returns (the first default)", "gdq", ["algo.n_step=3"]),
    "lr5e-4": ("GDQ, learning rate 5e-4 (the first default)", "gdq", ["optim.lr=5e-4"]),
    "nstep20": ("GDQ, 20-step returns", "gdq", ["algo.n_step=20"]),
    "l2": ("GDQ, L2 loss (not Huber)", "gdq", ["algo.loss_function=l2"]),
    "hard-target": ("GDQ, hard target updates", "gdq", ["algo.target_update=hard"]),
    "no-clip": ("GDQ, no gradient clipping", "gdq", ["optim.grad_clip=0"]),
    "cosine-lr": ("GDQ, cosine learning-rate decay", "gdq", ["optim.lr_schedule=cosine"]),
}
# rows whose switch has since become a default, kept for their runs and the commands that cite
# them: each is the same config as ``defaults`` (``fit-action``: session 18)
FORMER_FLIPS = {"fit-action"}
ROWS: dict[str, tuple[str, str, list[str]]] = {
    "defaults": (
        "GDQ, chosen defaults (V_G,i = V_i + a linear map of the others' mean V_j; V_G,i + "
        "Ã_i(s, a) fitted to the robots' kind of target)",
        "gdq",
        [],
    ),
    "fit-action": (
        "GDQ, chosen defaults, V_G,i + Ã_i(s, a) fitted to the robots' kind of target",
        "gdq",
        ["algo.estimator_fit=action"],
    ),
    "w0": (
        "GDQ, chosen defaults, w = 0: the robots bootstrap on V_i' alone (IQL's target, GDQ's "
        "code and compute)",
        "gdq",
        ["algo.global_value_weight=0"],
    ),
    "shared": (
        "GDQ, chosen defaults of sessions 12-17 (the paper's estimator fit), half of each reward "
        "shared",
        "gdq",
        [SHARED, "algo.estimator_fit=state"],
    ),
    "fit-action-shared": (
        "GDQ, chosen defaults, half of each reward shared, V_G,i + Ã_i(s, a) fitted to the "
        "robots' kind of target",
        "gdq",
        [SHARED],
    ),
    "baseline": (
        "GDQ, chosen defaults, the action fit, the estimator's offset at s subtracted from each "
        "robot target",
        "gdq",
        ["algo.estimator_baseline=true"],
    ),
    "baseline-shared": (
        "GDQ, chosen defaults, half of each reward shared, the action fit, the estimator's "
        "offset at s subtracted from each robot target",
        "gdq",
        [SHARED, "algo.estimator_baseline=true"],
    ),
    **{
        slug: (label, algo, [*PAPER, *overrides])
        for slug, (label, algo, overrides) in _FLIPS_OF_PAPER.items()
    },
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


def row_sweep(slug: str, robots: list[int], seeds: list[int], budget: float, extra: list[str]):
    """The sweep of one row: its algorithm, robot counts and seeds, with its overrides."""
    from torchrl_gdq.bench.sweep import sweep_from_dict

    label, algo, overrides = ROWS[slug]
    data = {
        "name": f"ablation-{slug}",
        "description": label,
        "base": {**BASE, "time_budget_s": budget},
        "axes": {"algo": [algo], "n_robots": robots, "seed": seeds},
        "evaluation": {"maps": ["test"], "steps": 1000, "num_envs": 8, "seed": 12345},
    }
    return sweep_from_dict(data, [*overrides, *extra])


def _curve(run_dir: Path) -> list[dict[str, float]]:
    with (run_dir / "metrics.csv").open() as f:
        return [
            {k: float(v) if v else math.nan for k, v in row.items()} for row in csv.DictReader(f)
        ]


def _at(
    curve: list[dict[str, float]], when: float, x: str = "time_s", key: str = "train/success"
) -> float:
    """The last logged training success (or column ``key``) at or before ``when`` (seconds of
    training, or env steps with ``x="frames"``); nan if the run ended earlier."""
    if not curve or curve[-1][x] < when * 0.98:
        return math.nan
    before = [r[key] for r in curve if r[x] <= when and math.isfinite(r.get(key, math.nan))]
    return before[-1] if before else math.nan


def _mean_between(
    curve: list[dict[str, float]], start: float, end: float, x: str = "time_s"
) -> float:
    """The mean logged training success over ``start``-``end`` s of training (env steps with
    ``x="frames"``): a plateau's level with less of one 100-epoch window's noise; nan if the
    run ended before ``end``."""
    if not curve or curve[-1][x] < end * 0.98:
        return math.nan
    key = "train/success"
    inside = [r[key] for r in curve if start <= r[x] <= end and math.isfinite(r[key])]
    return statistics.mean(inside) if inside else math.nan


def _first_reach(curve: list[dict[str, float]], threshold: float) -> tuple[float, float]:
    """(seconds, frames) when the training success first reaches ``threshold`` (nan: never)."""
    for row in curve:
        if row["train/success"] >= threshold:
            return row["time_s"], row["frames"]
    return math.nan, math.nan


def _decline(curve: list[dict[str, float]], window: float) -> float:
    """How far the mean success over the run's last ``window`` s lies below the best mean over
    any ``window`` s of it: a sustained decline after the peak. ``peak - final`` compares the
    extreme and the last of a few hundred noisy 100-epoch windows, and is mostly their noise on
    a flat plateau; nan if the run is shorter than two windows, where its best and last windows
    would overlap."""
    points = [(r["time_s"], r["train/success"]) for r in curve if math.isfinite(r["train/success"])]
    if not points or points[-1][0] < 2 * window:
        return math.nan
    means = [
        statistics.mean(s for u, s in points if t - window < u <= t)
        for t, _ in points
        if t >= window
    ]
    return max(means) - means[-1]


def summarise_run(run_dir: Path, marks: list[float], frame_marks=(),
                  plateau: tuple[float, float] | None = None,
                  plateau_steps: tuple[float, float] | None = None) -> dict[str, float]:  # fmt: skip
    """One finished run: success at the time marks (s) and the frame marks (env steps: fair
    when the machine's load varied), the mean success over the ``plateau`` window (s) and
    over the ``plateau_steps`` window (env steps: equal experience, less noise), first
    time at 80 / 90 / 95 %, peak, final, drop (peak - final), decline (of the
    ``DECLINE_WINDOW_S`` means), final collisions, frames, and the unseen-map evaluation."""
    curve = _curve(run_dir)
    result = json.loads((run_dir / "result.json").read_text())
    success = [r["train/success"] for r in curve if math.isfinite(r["train/success"])]
    peak = max(success) if success else math.nan
    final = success[-1] if success else math.nan
    out = {f"success@{m:g}s": _at(curve, m) for m in marks}
    out.update({f"success@{f / 1e3:g}k": _at(curve, f, "frames") for f in frame_marks})
    if plateau is not None:
        out["plateau"] = _mean_between(curve, *plateau)
    if plateau_steps is not None:
        out["plateau_steps"] = _mean_between(curve, *plateau_steps, x="frames")
    for threshold in REACH:
        out[f"t{threshold}_s"], out[f"frames{threshold}"] = _first_reach(curve, threshold)
    out.update(
        peak=peak,
        final=final,
        drop=peak - final,
        decline=_decline(curve, DECLINE_WINDOW_S),
        collision=curve[-1]["train/collision"] if curve else math.nan,
        frames=float(result["frames"]),
        train_time_s=float(result["train_time_s"]),
        **{f"unseen_{k}": float(v) for k, v in result["eval"]["test"].items()},
    )
    return out


def run_seed(run_dir: Path) -> int:
    """The seed in a run folder's name, ``<algo>-n<N>-s<seed>[-<map>]``."""
    return int(re.search(r"-n\d+-s(\d+)", run_dir.name)[1])


def finished_runs(results: Path, slug: str, n: int, seeds: list[int] | None = None) -> list[Path]:
    """The finished run folders of row ``slug`` at ``n`` robots (of ``seeds`` only, if given)."""
    runs = sorted(r.parent for r in (results / slug).glob(f"*-n{n}-s*/result.json"))
    if seeds is None:
        return runs
    return [r for r in runs if run_seed(r) in seeds]


def collect(results: Path, slugs: list[str], robots: list[int], marks: list[float],
            frame_marks=(), plateau: tuple[float, float] | None = None,
            seeds: list[int] | None = None,
            plateau_steps: tuple[float, float] | None = None):  # fmt: skip
    """``{(row, N): [summary per finished seed]}`` from the run folders under ``results``
    (every seed's, or those of ``seeds``); each summary holds its ``"seed"``."""
    summaries: dict[tuple[str, int], list[dict[str, float]]] = {}
    for slug in slugs:
        for n in robots:
            runs = finished_runs(results, slug, n, seeds)
            if runs:
                summaries[(slug, n)] = [
                    {
                        **summarise_run(r, marks, frame_marks, plateau, plateau_steps),
                        "seed": run_seed(r),
                    }
                    for r in runs
                ]
    return summaries


TRAIN_SEEDS = [0, 1, 2]  # trained when --seeds is not given (a report then reads every seed)
SEEDS_HELP = "seeds to train (default 0 1 2) and to report (default: every finished one)"


def run_rows(slugs: list[str], robots: list[int], seeds: list[int] | None, budget: float,
             results: Path, workers: int, extra: list[str]) -> None:  # fmt: skip
    """Train (or resume, or skip) every run of ``slugs`` into ``results/<row>/`` (the seeds
    ``TRAIN_SEEDS`` when ``seeds`` is None)."""
    from torchrl_gdq.bench.sweep import run_sweep

    seeds = TRAIN_SEEDS if seeds is None else seeds

    n_runs = len(slugs) * len(robots) * len(seeds)
    hours = n_runs * (budget + 40) / max(workers, 1) / 3600
    print(f"{n_runs} runs x {budget:g} s of training on {workers} workers: ~{hours:.1f} h")
    for slug in slugs:
        summary = run_sweep(row_sweep(slug, robots, seeds, budget, extra), results / slug, workers)
        if not summary.ok:
            print(f"row {slug}: failed runs {summary.failed}", file=sys.stderr)


def pm(values: list[float], digits: int = 1) -> str:
    """``mean ± std`` of the finite values (one value alone; ``-`` when none)."""
    vals = [v for v in values if math.isfinite(v)]
    if not vals:
        return "-"
    if len(vals) == 1:
        return f"{vals[0]:.{digits}f}"
    return f"{statistics.mean(vals):.{digits}f} ± {statistics.stdev(vals):.{digits}f}"


DECLINE_HEAD = f"decline of {DECLINE_WINDOW_S / 60:g}-min means"


def table(summaries: dict[tuple[str, int], list[dict[str, float]]], marks: list[float],
          frame_marks=(), plateau: tuple[float, float] | None = None,
          plateau_steps: tuple[float, float] | None = None) -> str:  # fmt: skip
    """Markdown, one row per (row, N): mean ± std over seeds."""
    cols = [f"success@{m:g}s" for m in marks] + [f"success@{f / 1e3:g}k" for f in frame_marks]
    window = []
    if plateau is not None:
        cols.append("plateau")
        window.append(_plateau_label(plateau))
    if plateau_steps is not None:
        cols.append("plateau_steps")
        window.append(_plateau_label(plateau_steps, "steps"))
    head = ["row", "N", "seeds", *[f"success % at {m / 60:g} min" for m in marks],
            *[f"success % at {f / 1e3:g}k steps" for f in frame_marks], *window, "peak %",
            "final %", "drop after peak", DECLINE_HEAD, "final coll. %", "frames (k)", "unseen success %",
            "unseen coll. %"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (slug, n), runs in summaries.items():
        cells = [ROWS[slug][0], str(n), str(len(runs))]
        cells += [pm([r[c] for r in runs]) for c in cols]
        cells += [pm([r[k] for r in runs]) for k in ("peak", "final", "drop", "decline")]
        cells += [pm([r["collision"] for r in runs])]
        cells += [pm([r["frames"] / 1e3 for r in runs], 0)]
        cells += [pm([r[k] for r in runs]) for k in ("unseen_success", "unseen_collision")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _plateau_label(window: tuple[float, float], unit: str = "min") -> str:
    """``"mean success % over 5-15 min"`` (a window in s) or ``"... over 300k-600k steps"``."""
    if unit == "min":
        return f"mean success % over {window[0] / 60:g}-{window[1] / 60:g} min"
    return f"mean success % over {window[0] / 1e3:g}k-{window[1] / 1e3:g}k steps"


def compare(summaries: dict[tuple[str, int], list[dict[str, float]]], references: list[str],
            metric: str) -> str:  # fmt: skip
    """Markdown, each row against each reference row at the same N on ``metric`` (a summary
    key): both means over seeds, their difference with its 95 % bootstrap CI, and the
    probability that a seed of the row beats a seed of the reference (rliable's probability
    of improvement) with its CI; the seeds of each row are resampled independently. The CIs
    need 2 seeds on each side. Last, over the seeds that both rows ran (their summaries'
    ``"seed"``), the paired difference, its CI from resampling the pairs, and the pairs'
    count. It is tighter only when a pair's two runs score alike: on navigation, runs side by
    side shared the machine's speed but not their scores (docs/gdq-stability.md, section 19)."""
    from torchrl_gdq.bench import stats

    head = ["row", "reference", "N", "seeds", "row %", "reference %", "difference [95 % CI]",
            "P(row > reference) [95 % CI]", "paired difference [95 % CI] (pairs)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for ref in references:
        for (slug, n), runs in summaries.items():
            if slug == ref or (ref, n) not in summaries:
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
            cells = [ROWS[slug][0], ROWS[ref][0], str(n), f"{len(x)} / {len(y)}", pm(x), pm(y),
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


def plot_seeds(summaries: dict[tuple[str, int], list[dict[str, float]]], metric: str,
               label: str, path: Path) -> None:  # fmt: skip
    """``metric`` per seed (dots) and its mean (a bar), one panel per robot count, one column
    per row: what the comparison's means and intervals are made of."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = sorted({n for _, n in summaries})
    slugs = list(dict.fromkeys(slug for slug, _ in summaries))
    fig, axes = plt.subplots(1, len(robots), figsize=(1.0 + 1.3 * len(slugs) * len(robots), 4.2),
                             squeeze=False)  # fmt: skip
    for ax, n in zip(axes[0], robots, strict=True):
        for x, slug in enumerate(slugs):
            vals = [r[metric] for r in summaries.get((slug, n), []) if math.isfinite(r[metric])]
            if not vals:
                continue
            ax.scatter([x] * len(vals), vals, color=f"C{x % 10}", alpha=0.7, zorder=3)
            ax.hlines(statistics.mean(vals), x - 0.3, x + 0.3, color=f"C{x % 10}", lw=2.5)
        ax.set_xticks(range(len(slugs)), slugs, rotation=30, ha="right", fontsize=8)
        ax.set(title=f"N = {n}", ylabel=f"{label}, one dot per seed")
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot(results: Path, slugs: list[str], robots: list[int], path: Path,
         seeds: list[int] | None = None) -> None:  # fmt: skip
    """Training success (mean over seeds) against training time (top) and env steps (bottom),
    one column per robot count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, len(robots), figsize=(5.5 * len(robots), 7.5), squeeze=False)
    for col, n in enumerate(robots):
        for slug in slugs:
            curves = [_curve(r) for r in finished_runs(results, slug, n, seeds)]
            if not curves:
                continue
            for ax, x, scale in ((axes[0][col], "time_s", 60), (axes[1][col], "frames", 1e3)):
                grid = np.linspace(0, min(c[-1][x] for c in curves), 100)
                ys = [np.interp(grid, [r[x] for r in c], [r["train/success"] for r in c])
                      for c in curves]  # fmt: skip
                ax.plot(grid / scale, np.mean(ys, axis=0), color=f"C{slugs.index(slug) % 10}",
                        label=textwrap.fill(f"{ROWS[slug][0]} ({len(curves)} seeds)", 55))  # fmt: skip
        for ax, xlabel in ((axes[0][col], "training time (min)"), (axes[1][col], "env steps (k)")):
            ax.set(title=f"N = {n}", xlabel=xlabel, ylabel="success % (last 100 epochs)")
            ax.grid(alpha=0.3)
    for ax in axes[0]:  # one colour per row in every panel; the curves rise early, above it
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rows", nargs="+", default=list(ROWS), metavar="ROW")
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
                   help="also each row against these rows (compare.md), on the --plateau-steps "
                   "mean if given, else the --plateau mean, else the success at the last mark")  # fmt: skip
    p.add_argument("--compare-at", type=float, metavar="STEPS",
                   help="compare on the success at this many env steps instead (one of "
                   "--frame-marks): equal experience, whatever the machine's speed")  # fmt: skip
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--results", default="runs/ablation")
    p.add_argument("--set", nargs="*", default=[], help="overrides for every row (key=value)")
    p.add_argument("--list", action="store_true", help="print the rows and exit")
    p.add_argument("--report-only", action="store_true", help="no training: tables and plot")
    args = p.parse_args(argv)
    unknown = [r for r in [*args.rows, *args.compare] if r not in ROWS]
    if unknown:
        p.error(f"unknown rows {unknown}: expected some of {list(ROWS)}")
    if args.compare_at is not None and args.compare_at not in args.frame_marks:
        p.error(f"--compare-at {args.compare_at:g} is not one of --frame-marks {args.frame_marks}")
    for flag, window in (("--plateau", args.plateau), ("--plateau-steps", args.plateau_steps)):
        if window is not None and not 0 <= window[0] < window[1]:
            p.error(f"{flag} {window[0]:g} {window[1]:g}: expected 0 <= START < END")
    if args.list:
        for slug, (label, algo, overrides) in ROWS.items():
            print(f"{slug:16s} {algo:5s} {' '.join(overrides) or '(defaults)':48s} {label}")
        return 0
    results = Path(args.results)
    if not args.report_only:
        run_rows(args.rows, args.robots, args.seeds, args.budget, results, args.workers, args.set)
    plateau = tuple(args.plateau) if args.plateau else None
    plateau_steps = tuple(args.plateau_steps) if args.plateau_steps else None
    shown = list(dict.fromkeys([*args.rows, *args.compare]))  # the references in the table too
    summaries = collect(
        results,
        shown,
        args.robots,
        args.marks,
        args.frame_marks,
        plateau,
        args.seeds,
        plateau_steps,
    )
    if not summaries:
        p.error(f"no finished runs of rows {shown} at N = {args.robots} under {results}/")
    md = table(summaries, args.marks, args.frame_marks, plateau, plateau_steps)
    (results / "table.md").write_text(md + "\n")
    (results / "summary.json").write_text(
        json.dumps({f"{s}-n{n}": v for (s, n), v in summaries.items()}, indent=1)
    )
    plot(results, shown, args.robots, results / "ablation.png", args.seeds)
    print(md)
    if args.compare:
        if args.compare_at is not None:
            metric = f"success@{args.compare_at / 1e3:g}k"
            label = f"success % at {args.compare_at / 1e3:g}k env steps"
        elif plateau_steps:
            metric, label = "plateau_steps", _plateau_label(plateau_steps, "steps")
        elif plateau:
            metric, label = "plateau", _plateau_label(plateau)
        else:
            metric, label = (
                f"success@{args.marks[-1]:g}s",
                f"success % at {args.marks[-1] / 60:g} min",
            )
        versus = compare(summaries, args.compare, metric)
        (results / "compare.md").write_text(f"On the {label}:\n\n{versus}\n")
        plot_seeds(summaries, metric, label, results / "compare.png")
        print(f"\n{label}:\n{versus}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
