"""Finished runs of a results folder and the metrics a report reads from them.

:func:`load_results` reads every ``RESULTS_DIR/*/result.json`` with the run's ``metrics.csv``.
A :class:`ReportMetrics` says which metrics a task's report reads and what marl-eval calls
them: :data:`NAVIGATION` (tasks are robot counts, ``n4``) or :data:`COOP_NAV` (tasks are
backends).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BACKEND_LABELS",
    "COOP_METRICS",
    "COOP_NAV",
    "COOP_NAV_TABLE",
    "DECIMALS",
    "LABELS",
    "LOWER_IS_BETTER",
    "METRICS",
    "NAVIGATION",
    "NAV_METRICS",
    "POI_METRICS",
    "Metric",
    "ReportMetrics",
    "ReportOptions",
    "algo_key",
    "algo_label",
    "backend_of",
    "eval_map_of",
    "eval_score",
    "load_results",
    "task_label",
    "task_of",
]


@dataclass(frozen=True)
class Metric:
    """One metric of a report.

    Args:
        key: its name in ``result.json`` (``train`` and ``eval[<map>]``) and, as
            ``train/<key>``, in ``metrics.csv``.
        label: its column heading.
        json_name: its name in the marl-eval JSON (``return`` for the episode reward).
        decimals: digits shown in the tables.
        lower_is_better: fewer is better (steps, collisions, distance).
    """

    key: str
    label: str
    json_name: str
    decimals: int = 1
    lower_is_better: bool = False


@dataclass(frozen=True)
class ReportMetrics:
    """What a task's report reads and how marl-eval names it.

    Args:
        curves: the training curves of ``metrics.csv`` in the marl-eval ``step_<k>`` entries.
        absolute: the greedy evaluation's metrics in ``absolute_metrics``.
        group: a run's ``result.json`` -> its marl-eval ``(environment, task)``.
        count: the evaluation's count of finished epochs / episodes.

    Examples:
        >>> COOP_NAV.group({"config": {"env": {"backend": "vmas"}}})
        ('vmas', 'simple_spread')
        >>> [m.json_name for m in NAVIGATION.curves]
        ['success', 'collision', 'return', 'steps']
    """

    curves: tuple[Metric, ...]
    absolute: tuple[Metric, ...]
    group: Callable[[dict[str, Any]], tuple[str, str]]
    count: str


NAV_METRICS = {
    m.key: m
    for m in (
        Metric("reward", "Reward", "return", 1),
        Metric("steps", "Steps", "steps", 0, lower_is_better=True),
        Metric("collision", "Collisions %", "collision", 1, lower_is_better=True),
        Metric("success", "Success %", "success", 1),
        Metric("timeout", "Timeouts %", "timeout", 1, lower_is_better=True),
    )
}
METRICS = ("reward", "steps", "collision", "success")  # evaluation metrics in the tables
LABELS = {k: m.label for k, m in NAV_METRICS.items()}
DECIMALS = {k: m.decimals for k, m in NAV_METRICS.items()}
LOWER_IS_BETTER = {k for k, m in NAV_METRICS.items() if m.lower_is_better}
POI_METRICS = ("reward", "steps", "collision")
_ALGO_ORDER = ("gdq", "gdq_paper", "qmix", "vdn", "iql")
_ALGO_LABELS = {"gdq_paper": "GDQ-paper"}  # GDQ with the paper's estimator


def task_of(result: dict[str, Any]) -> str:
    """A navigation run's task: ``n<N>``, or ``<map>-n<N>`` for another training map."""
    n = result["n_robots"]
    return f"n{n}" if result["map"] == "train" else f"{result['map']}-n{n}"


def backend_of(result: dict[str, Any]) -> str:
    """A cooperative-navigation run's backend (``vmas`` or ``pettingzoo``)."""
    return str(result.get("config", {}).get("env", {}).get("backend", "vmas"))


#: Navigation: tasks are robot counts (``n4``); curves over each robot's last 100 epochs.
NAVIGATION = ReportMetrics(
    curves=tuple(NAV_METRICS[k] for k in ("success", "collision", "reward", "steps")),
    absolute=tuple(NAV_METRICS[k] for k in ("reward", "success", "collision", "steps", "timeout")),
    group=lambda r: (r["env"], task_of(r)),
    count="epochs",
)
COOP_METRICS = {
    m.key: m
    for m in (
        Metric("episode_reward", "Reward", "return", 1),
        Metric("landmark_distance", "Distance", "landmark_distance", 3, lower_is_better=True),
        Metric("collision_percentage", "Collisions %", "collision_percentage", 2,
               lower_is_better=True),
        Metric("final_landmark_distance", "Final distance", "final_landmark_distance", 3,
               lower_is_better=True),
        Metric("collision_episode_percentage", "Episodes with a collision %",
               "collision_episode_percentage", 1, lower_is_better=True),
    )
}  # fmt: skip
#: Cooperative navigation (the keys of :class:`~torchrl_gdq.envs.particle.CoopNavMetrics`):
#: marl-eval environment = the backend, task ``simple_spread``; curves over the last 100 episodes.
COOP_NAV = ReportMetrics(
    curves=tuple(COOP_METRICS.values()),
    absolute=tuple(COOP_METRICS.values()),
    group=lambda r: (backend_of(r), "simple_spread"),
    count="episodes",
)
COOP_NAV_TABLE = ("episode_reward", "landmark_distance", "collision_percentage")  # Fig. 3


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _read_curve(path: Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` -> ``frames``, ``epochs`` and every ``train/<key>`` column as ``<key>``,
    float arrays of one value per logged row (NaN where a row has none)."""
    cols: dict[str, list[float]] = defaultdict(list)
    if path.is_file():
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            keys = [k[6:] for k in reader.fieldnames or () if k.startswith("train/")]
            keys = [k for k in keys if k != "epochs"]
            for row in reader:
                cols["frames"].append(_float(row.get("frames")))
                cols["epochs"].append(_float(row.get("train/epochs")))
                for k in keys:
                    cols[k].append(_float(row.get(f"train/{k}")))
    cols.setdefault("frames", [])
    cols.setdefault("epochs", [])
    return {k: np.asarray(v, dtype=float) for k, v in cols.items()}


def load_results(results_dir: str | Path) -> list[dict[str, Any]]:
    """Every finished run in ``results_dir`` (its ``result.json``), with its training curve
    under ``"curve"`` and the folder under ``"results_dir"``; ordered by algorithm, N, seed."""
    results_dir = Path(results_dir)
    runs = []
    for path in sorted(results_dir.glob("*/result.json")):
        result = json.loads(path.read_text())
        result["curve"] = _read_curve(path.parent / "metrics.csv")
        result["results_dir"] = str(results_dir)
        runs.append(result)
    runs.sort(key=lambda r: (algo_key(r["algo"]), r["map"], r["n_robots"], r["seed"]))
    return runs


def algo_label(algo: str) -> str:
    """An algorithm's name in tables and plots: ``GDQ``, ``GDQ-paper``, ``QMIX``, ..."""
    return _ALGO_LABELS.get(algo, algo.upper())


def algo_key(algo: str) -> tuple[int, str]:
    """Sort key of algorithms: GDQ, GDQ-paper, QMIX, VDN, IQL, then the others by name."""
    return (_ALGO_ORDER.index(algo) if algo in _ALGO_ORDER else len(_ALGO_ORDER), algo)


def eval_map_of(runs: list[dict[str, Any]], eval_map: str | None) -> str:
    """``eval_map``, else the first evaluation map of the runs (``test`` without one)."""
    if eval_map is not None:
        return eval_map
    for r in runs:
        maps = r.get("evaluation", {}).get("maps") or list(r.get("eval", {}))
        if maps:
            return maps[0]
    return "test"


def eval_score(result: dict[str, Any], eval_map: str, metric: str) -> float:
    """A run's greedy evaluation ``metric`` on ``eval_map`` (NaN when it has none)."""
    return float(result.get("eval", {}).get(eval_map, {}).get(metric, math.nan))


BACKEND_LABELS = {"vmas": "VMAS", "pettingzoo": "mpe2 (PettingZoo)"}


def task_label(task: str) -> str:
    """A task as the tables show it: ``n4`` -> ``4``, ``vmas`` -> ``VMAS``, and a machine after
    ``@`` in brackets (``n4@2core`` -> ``4 (2core)``), for results kept apart per machine."""
    base, _, machine = task.partition("@")
    base = base[1:] if base[:1] == "n" and base[1:].isdigit() else BACKEND_LABELS.get(base, base)
    return f"{base} ({machine})" if machine else base


@dataclass(frozen=True)
class ReportOptions:
    """How a report computes and shows its statistics.

    Args:
        reps: bootstrap replications for every CI (rliable).
        seed: the bootstrap seed (the same results give the same intervals).
        eval_map: the evaluation map of the tables (default: the sweep's first).
        reference: the algorithm whose probability of improvement over the others is reported.
        curve_x: ``"frames"`` (env steps of all envs) or ``"epochs"`` (epochs per robot, the
            paper's axis) for the navigation learning curves.
        plots: write the PNG plots.
    """

    reps: int = 2000
    seed: int = 0
    eval_map: str | None = None
    reference: str = "gdq"
    curve_x: str = "frames"
    plots: bool = True
