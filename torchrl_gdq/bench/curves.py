"""Training curves of finished runs: read ``metrics.csv`` and summarise one run, or many.

A run folder holds ``metrics.csv`` (one row per log interval: ``frames``, ``time_s``,
``train/success``, ``train/collision``, ...) and, once finished, ``result.json`` (frames,
training time, the greedy evaluation per map). A results folder holds one sub-folder per row
(a config), each with runs named ``<algo>-n<N>-s<seed>``, as
:func:`~torchrl_gdq.bench.sweep.run_sweep` writes them.

Example:
    >>> curve = [{"time_s": 60.0, "frames": 6e3, "train/success": 40.0},
    ...          {"time_s": 120.0, "frames": 1.2e4, "train/success": 85.0}]
    >>> value_at(curve, 100.0), mean_between(curve, 0.0, 120.0), first_reach(curve, 80)
    (40.0, 62.5, (120.0, 12000.0))
"""

from __future__ import annotations

import csv
import json
import math
import re
import statistics
from collections.abc import Sequence
from pathlib import Path

__all__ = [
    "REACH",
    "DECLINE_WINDOW_S",
    "read_metrics",
    "value_at",
    "mean_between",
    "first_reach",
    "decline",
    "summarise_run",
    "run_seed",
    "finished_runs",
    "collect",
    "pm",
]

Curve = list[dict[str, float]]
Window = tuple[float, float]
REACH = (80, 90, 95)  # success thresholds whose first passage is timed
DECLINE_WINDOW_S = 180.0  # the span of the success means whose best and last are compared


def read_metrics(run_dir: str | Path) -> Curve:
    """The rows of ``run_dir/metrics.csv`` as floats (an empty cell is nan)."""
    with (Path(run_dir) / "metrics.csv").open() as f:
        return [
            {k: float(v) if v else math.nan for k, v in row.items()} for row in csv.DictReader(f)
        ]


def value_at(curve: Curve, when: float, x: str = "time_s", key: str = "train/success") -> float:
    """The last logged ``key`` at or before ``when`` (seconds of training, or env steps with
    ``x="frames"``); nan if the run ended earlier."""
    if not curve or curve[-1][x] < when * 0.98:
        return math.nan
    before = [r[key] for r in curve if r[x] <= when and math.isfinite(r.get(key, math.nan))]
    return before[-1] if before else math.nan


def mean_between(curve: Curve, start: float, end: float, x: str = "time_s") -> float:
    """The mean training success over ``start``-``end`` (seconds, or env steps with
    ``x="frames"``): a plateau's level with less of one 100-epoch window's noise; nan if the
    run ended before ``end``."""
    if not curve or curve[-1][x] < end * 0.98:
        return math.nan
    key = "train/success"
    inside = [r[key] for r in curve if start <= r[x] <= end and math.isfinite(r[key])]
    return statistics.mean(inside) if inside else math.nan


def first_reach(curve: Curve, threshold: float) -> tuple[float, float]:
    """(seconds, env steps) when the training success first reaches ``threshold`` (nan: never)."""
    for row in curve:
        if row["train/success"] >= threshold:
            return row["time_s"], row["frames"]
    return math.nan, math.nan


def decline(curve: Curve, window: float = DECLINE_WINDOW_S) -> float:
    """How far the mean success over the run's last ``window`` seconds lies below the best mean
    over any ``window`` seconds of it: a sustained decline after the peak, not one noisy
    100-epoch window; nan if the run is shorter than two windows."""
    points = [(r["time_s"], r["train/success"]) for r in curve if math.isfinite(r["train/success"])]
    if not points or points[-1][0] < 2 * window:
        return math.nan
    means = [
        statistics.mean(s for u, s in points if t - window < u <= t)
        for t, _ in points
        if t >= window
    ]
    return max(means) - means[-1]


def summarise_run(
    run_dir: str | Path,
    marks: Sequence[float] = (),
    frame_marks: Sequence[float] = (),
    plateau: Window | None = None,
    plateau_steps: Window | None = None,
) -> dict[str, float]:
    """One finished run: ``success@<m>s`` at the time marks, ``success@<f/1e3>k`` at the env-step
    marks, ``plateau`` / ``plateau_steps`` (the mean success over a window of seconds / env
    steps), ``t80_s`` / ``frames80`` (first passage of each of :data:`REACH`), ``peak``,
    ``final``, ``drop``, ``decline``, final ``collision``, ``frames``, ``train_time_s`` and
    ``unseen_<metric>`` of the greedy evaluation on the `test` map."""
    run_dir = Path(run_dir)
    curve = read_metrics(run_dir)
    result = json.loads((run_dir / "result.json").read_text())
    success = [r["train/success"] for r in curve if math.isfinite(r["train/success"])]
    peak = max(success) if success else math.nan
    final = success[-1] if success else math.nan
    out = {f"success@{m:g}s": value_at(curve, m) for m in marks}
    out.update({f"success@{f / 1e3:g}k": value_at(curve, f, "frames") for f in frame_marks})
    if plateau is not None:
        out["plateau"] = mean_between(curve, *plateau)
    if plateau_steps is not None:
        out["plateau_steps"] = mean_between(curve, *plateau_steps, x="frames")
    for threshold in REACH:
        out[f"t{threshold}_s"], out[f"frames{threshold}"] = first_reach(curve, threshold)
    out.update(
        peak=peak,
        final=final,
        drop=peak - final,
        decline=decline(curve),
        collision=curve[-1]["train/collision"] if curve else math.nan,
        frames=float(result["frames"]),
        train_time_s=float(result["train_time_s"]),
        **{f"unseen_{k}": float(v) for k, v in result["eval"]["test"].items()},
    )
    return out


def run_seed(run_dir: str | Path) -> int:
    """The seed in a run folder's name, ``<algo>-n<N>-s<seed>[-<map>]``."""
    return int(re.search(r"-n\d+-s(\d+)", Path(run_dir).name)[1])


def finished_runs(
    results: str | Path, row: str, n: int, seeds: Sequence[int] | None = None
) -> list[Path]:
    """The finished run folders of ``row`` at ``n`` robots (of ``seeds`` only, if given)."""
    runs = sorted(r.parent for r in (Path(results) / row).glob(f"*-n{n}-s*/result.json"))
    return runs if seeds is None else [r for r in runs if run_seed(r) in seeds]


def collect(
    results: str | Path,
    rows: Sequence[str],
    robots: Sequence[int],
    marks: Sequence[float] = (),
    frame_marks: Sequence[float] = (),
    plateau: Window | None = None,
    plateau_steps: Window | None = None,
    seeds: Sequence[int] | None = None,
) -> dict[tuple[str, int], list[dict[str, float]]]:
    """``{(row, N): [summary per finished seed]}`` from ``results/<row>/`` (every seed's, or
    those of ``seeds``); each :func:`summarise_run` summary also holds its ``"seed"``."""
    summaries = {}
    for row in rows:
        for n in robots:
            runs = finished_runs(results, row, n, seeds)
            if runs:
                summaries[(row, n)] = [
                    {
                        **summarise_run(r, marks, frame_marks, plateau, plateau_steps),
                        "seed": run_seed(r),
                    }
                    for r in runs
                ]
    return summaries


def pm(values: Sequence[float], digits: int = 1) -> str:
    """``mean ± std`` of the finite values (one value alone; ``-`` when none).

    Example:
        >>> pm([80.0, 82.0, float("nan")]), pm([3.0]), pm([])
        ('81.0 ± 1.4', '3.0', '-')
    """
    vals = [v for v in values if math.isfinite(v)]
    if not vals:
        return "-"
    if len(vals) == 1:
        return f"{vals[0]:.{digits}f}"
    return f"{statistics.mean(vals):.{digits}f} ± {statistics.stdev(vals):.{digits}f}"
