"""The marl-eval / BenchMARL JSON of finished runs.

The layout BenchMARL's ``JsonWriter`` writes and marl-eval reads,
``{env: {task: {algo: {"seed_<s>": {"step_<k>": {"step_count": frames, metric: [value]},
"absolute_metrics": {metric: [value]}}}}}}``. The ``step_<k>`` entries are the training curves
on one frame grid per task, the logged frames of the shortest run of the task (the others
interpolated onto it), as marl-eval needs equal step counts; the ``absolute_metrics`` are the
greedy evaluation. A value with no ended epoch is NaN.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np

from torchrl_gdq.bench.results import NAVIGATION, ReportMetrics, eval_map_of, eval_score

__all__ = ["interpolate", "marl_eval_json", "shortest_grid"]


def interpolate(curve: dict[str, np.ndarray], key: str, grid: np.ndarray, x: str = "frames"):
    xs = curve[x]
    ys = curve.get(key, np.full(xs.shape, np.nan))  # a metric this run did not log: NaN
    ok = np.isfinite(xs) & np.isfinite(ys)
    if not ok.any() or grid.size == 0:
        return np.full(grid.shape, np.nan)
    xs, ys = xs[ok], ys[ok]
    out = np.interp(grid, xs, ys)
    out[(grid < xs[0]) | (grid > xs[-1])] = np.nan  # no extrapolation
    return out


def shortest_grid(runs: list[dict[str, Any]], x: str = "frames") -> np.ndarray:
    """The logged x values of the run that ends earliest (in x) among ``runs``."""
    grids = [r["curve"][x][np.isfinite(r["curve"][x])] for r in runs]
    grids = [g for g in grids if g.size]
    if not grids:
        return np.zeros(0)
    return min(grids, key=lambda g: g[-1])


def marl_eval_json(
    runs: list[dict[str, Any]], eval_map: str | None = None, metrics: ReportMetrics = NAVIGATION
) -> dict[str, Any]:
    """The marl-eval / BenchMARL JSON of finished ``runs`` (see the module docstring).

    ``{env: {task: {algo: {"seed_<s>": {"step_<k>": {"step_count": frames, <curve>: [v]},
    "absolute_metrics": {<metric>: [v]}}}}}}``, with ``(env, task) = metrics.group(run)``, the
    curves of ``metrics.curves`` on the frame grid of the task's shortest run and the evaluation
    on ``eval_map`` (other maps as ``<map>_<metric>``) of ``metrics.absolute``.

    Examples:
        >>> from torchrl_gdq.bench.results import COOP_NAV
        >>> run = {"algo": "gdq", "seed": 0, "config": {"env": {"backend": "vmas"}},
        ...        "curve": {"frames": np.array([256.0, 512.0]),
        ...                  "episode_reward": np.array([-140.0, -120.0])},
        ...        "eval": {"train": {"episode_reward": -110.0}}}
        >>> data = marl_eval_json([run], "train", COOP_NAV)
        >>> seed = data["vmas"]["simple_spread"]["gdq"]["seed_0"]
        >>> seed["step_1"]["step_count"], seed["step_1"]["return"], seed["absolute_metrics"]["return"]
        (512, [-120.0], [-110.0])
    """
    eval_map = eval_map_of(runs, eval_map)
    by_task: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by_task[metrics.group(r)].append(r)
    data: dict[str, Any] = {}
    for (env, task), task_runs in by_task.items():
        grid = shortest_grid(task_runs)
        for r in task_runs:
            run: dict[str, Any] = {}
            curves = {m.json_name: interpolate(r["curve"], m.key, grid) for m in metrics.curves}
            for i, frames in enumerate(grid):
                step = {"step_count": int(frames)}
                step.update({name: [float(c[i])] for name, c in curves.items()})
                run[f"step_{i}"] = step
            absolute = {m.json_name: [eval_score(r, eval_map, m.key)] for m in metrics.absolute}
            for other, values in r.get("eval", {}).items():  # further evaluation maps
                if other != eval_map:
                    for m in metrics.absolute:
                        absolute[f"{other}_{m.json_name}"] = [float(values.get(m.key, math.nan))]
            run["absolute_metrics"] = absolute
            algos = data.setdefault(env, {}).setdefault(task, {}).setdefault(r["algo"], {})
            key = f"seed_{r['seed']}"
            if key in algos:  # the same seed from two machines' folders, pooled
                key += f"_{r.get('machine_label', len(algos))}"
            algos[key] = run
    return data
