"""Reports of a sweep's results folder: marl-eval JSON, CSV, markdown tables, PNG plots.

:func:`write_report` reads every ``RESULTS_DIR/*/result.json`` (finished runs only) with the
run's ``metrics.csv`` and writes, into ``RESULTS_DIR/report/`` by default:

- ``marl_eval.json``: the layout BenchMARL's ``JsonWriter`` writes and marl-eval reads,
  ``{env: {task: {algo: {"seed_<s>": {"step_<k>": {"step_count": frames, metric: [value]},
  "absolute_metrics": {metric: [value]}}}}}}``. Tasks are robot counts (``n4``; ``<map>-n4``
  for another training map). The ``step_<k>`` entries are the training curves (each robot's
  last 100 epochs) on one frame grid per task, the logged frames of the shortest run of the
  task (the others interpolated onto it), as marl-eval needs equal step counts; the
  ``absolute_metrics`` are the greedy evaluation on the unseen map. Metrics: ``return``
  (mean epoch reward), ``success`` %, ``collision`` %, ``steps`` (mean epoch length), and
  ``timeout`` % in the absolute metrics. A value with no ended epoch is NaN.
- ``results.csv`` (one row per run), ``summary.csv`` (mean, std, IQM and CI per algorithm,
  N and metric), ``poi.csv`` (probability of improvement of the reference algorithm).
- ``report.md``: the paper's Table I layout (rows algorithm x N; reward, steps, collisions %)
  with the paper's numbers beside ours, IQM with 95 % stratified bootstrap CIs, probability of
  improvement, and the end-of-training table; the command, machine and budget that made it.
- ``learning_curves.png`` (success mean ± std over seeds per algorithm, one panel per N) and
  ``iqm.png`` (IQM bars with their CIs).

:func:`write_coop_nav_report` writes the same files for cooperative navigation sweeps (one
results folder per backend; the paper's Fig. 3 metrics: episode reward, distance from the
landmarks, collision %); :func:`write_report` hands a folder of ``coop_nav`` runs to it. Which
metrics a report reads, and what marl-eval calls them, is a :class:`ReportMetrics`
(:data:`NAVIGATION` or :data:`COOP_NAV`).

All statistics come from :mod:`torchrl_gdq.bench.stats` (rliable).
"""

from __future__ import annotations

import csv
import json
import math
import time
import warnings
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_gdq.bench import stats

__all__ = [
    "COOP_NAV",
    "Metric",
    "NAVIGATION",
    "PAPER_COOP_NAV",
    "PAPER_TABLE_I",
    "PAPER_TRAINING",
    "ReportMetrics",
    "load_results",
    "marl_eval_json",
    "publish",
    "write_coop_nav_report",
    "write_report",
]

# The paper's Table I: unseen map, mean ± std over ten runs.
PAPER_TABLE_I: dict[tuple[str, int], dict[str, tuple[float, float]]] = {
    ("qmix", 4): {"reward": (26.3, 3.1), "steps": (295.0, 23.0), "collision": (1.4, 2.6)},
    ("gdq", 4): {"reward": (30.1, 2.7), "steps": (242.0, 18.0), "collision": (0.8, 1.8)},
    ("qmix", 8): {"reward": (18.2, 3.9), "steps": (361.0, 29.0), "collision": (34.2, 4.1)},
    ("gdq", 8): {"reward": (24.3, 2.8), "steps": (285.0, 22.0), "collision": (17.3, 2.3)},
}
PAPER_TRAINING = (
    "N = 4: GDQ stabilises above ~90 % success in ~1700 epochs (150 min of training), "
    "QMIX reaches ~80 % in the same epochs (190 min); N = 2 comparable; N = 8 GDQ better."
)

PAPER_COOP_NAV = (
    "Fig. 3 (5 runs, ~100 min of training per method; curves only, no numbers): GDQ > QMIX > "
    "VDN, IQL on average reward and on distance from the landmarks, GDQ lowest on collisions."
)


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


_NAV = {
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
LABELS = {k: m.label for k, m in _NAV.items()}
DECIMALS = {k: m.decimals for k, m in _NAV.items()}
LOWER_IS_BETTER = {k for k, m in _NAV.items() if m.lower_is_better}
POI_METRICS = ("reward", "steps", "collision")
_ALGO_ORDER = ("gdq", "qmix", "vdn", "iql")


def _task(result: dict[str, Any]) -> str:
    n = result["n_robots"]
    return f"n{n}" if result["map"] == "train" else f"{result['map']}-n{n}"


def _backend(result: dict[str, Any]) -> str:
    return str(result.get("config", {}).get("env", {}).get("backend", "vmas"))


#: Navigation: tasks are robot counts (``n4``); curves over each robot's last 100 epochs.
NAVIGATION = ReportMetrics(
    curves=tuple(_NAV[k] for k in ("success", "collision", "reward", "steps")),
    absolute=tuple(_NAV[k] for k in ("reward", "success", "collision", "steps", "timeout")),
    group=lambda r: (r["env"], _task(r)),
    count="epochs",
)
_COOP = {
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
    curves=tuple(_COOP.values()),
    absolute=tuple(_COOP.values()),
    group=lambda r: (_backend(r), "simple_spread"),
    count="episodes",
)
COOP_NAV_TABLE = ("episode_reward", "landmark_distance", "collision_percentage")  # Fig. 3


# ---------------------------------------------------------------------------------------------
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
    runs.sort(key=lambda r: (_algo_key(r["algo"]), r["map"], r["n_robots"], r["seed"]))
    return runs


def _algo_key(algo: str) -> tuple[int, str]:
    return (_ALGO_ORDER.index(algo) if algo in _ALGO_ORDER else len(_ALGO_ORDER), algo)


def _eval_map(runs: list[dict[str, Any]], eval_map: str | None) -> str:
    if eval_map is not None:
        return eval_map
    for r in runs:
        maps = r.get("evaluation", {}).get("maps") or list(r.get("eval", {}))
        if maps:
            return maps[0]
    return "test"


def _score(result: dict[str, Any], eval_map: str, metric: str) -> float:
    return float(result.get("eval", {}).get(eval_map, {}).get(metric, math.nan))


# ---------------------------------------------------------------------------------------------
def _interp(curve: dict[str, np.ndarray], key: str, grid: np.ndarray, x: str = "frames"):
    xs = curve[x]
    ys = curve.get(key, np.full(xs.shape, np.nan))  # a metric this run did not log: NaN
    ok = np.isfinite(xs) & np.isfinite(ys)
    if not ok.any() or grid.size == 0:
        return np.full(grid.shape, np.nan)
    xs, ys = xs[ok], ys[ok]
    out = np.interp(grid, xs, ys)
    out[(grid < xs[0]) | (grid > xs[-1])] = np.nan  # no extrapolation
    return out


def _shortest_grid(runs: list[dict[str, Any]], x: str = "frames") -> np.ndarray:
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
        >>> run = {"algo": "gdq", "seed": 0, "config": {"env": {"backend": "vmas"}},
        ...        "curve": {"frames": np.array([256.0, 512.0]),
        ...                  "episode_reward": np.array([-140.0, -120.0])},
        ...        "eval": {"train": {"episode_reward": -110.0}}}
        >>> data = marl_eval_json([run], "train", COOP_NAV)
        >>> seed = data["vmas"]["simple_spread"]["gdq"]["seed_0"]
        >>> seed["step_1"]["step_count"], seed["step_1"]["return"], seed["absolute_metrics"]["return"]
        (512, [-120.0], [-110.0])
    """
    eval_map = _eval_map(runs, eval_map)
    by_task: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by_task[metrics.group(r)].append(r)
    data: dict[str, Any] = {}
    for (env, task), task_runs in by_task.items():
        grid = _shortest_grid(task_runs)
        for r in task_runs:
            run: dict[str, Any] = {}
            curves = {m.json_name: _interp(r["curve"], m.key, grid) for m in metrics.curves}
            for i, frames in enumerate(grid):
                step = {"step_count": int(frames)}
                step.update({name: [float(c[i])] for name, c in curves.items()})
                run[f"step_{i}"] = step
            absolute = {m.json_name: [_score(r, eval_map, m.key)] for m in metrics.absolute}
            for other, values in r.get("eval", {}).items():  # further evaluation maps
                if other != eval_map:
                    for m in metrics.absolute:
                        absolute[f"{other}_{m.json_name}"] = [float(values.get(m.key, math.nan))]
            run["absolute_metrics"] = absolute
            algos = data.setdefault(env, {}).setdefault(task, {}).setdefault(r["algo"], {})
            algos[f"seed_{r['seed']}"] = run
    return data


# ---------------------------------------------------------------------------------------------
def _fmt(value: float, decimals: int) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{decimals}f}"


def _pm(mean: float, std: float, decimals: int) -> str:
    if not math.isfinite(mean):
        return "n/a"
    if not math.isfinite(std):
        return _fmt(mean, decimals)
    return f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def _ci(point: float, lo: float, hi: float, decimals: int) -> str:
    if not math.isfinite(point):
        return "n/a"
    return f"{point:.{decimals}f} [{lo:.{decimals}f}, {hi:.{decimals}f}]"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def _results_rows(
    runs: list[dict[str, Any]], metrics: ReportMetrics = NAVIGATION
) -> list[dict[str, Any]]:
    """One row per run: what it is, its budget and time, its last training window and its
    evaluation on every map."""
    rows = []
    for r in runs:
        env, task = metrics.group(r)
        row = {k: r.get(k) for k in ("name", "env", "map", "algo", "n_robots", "seed")}
        row.update({"group": env, "task": task})
        row.update({k: r.get(k) for k in ("frames", "updates", "train_time_s", "wall_time_s",
                                          "epochs_per_robot")})  # fmt: skip
        row.update({f"train_{m.key}": r.get("train", {}).get(m.key) for m in metrics.curves})
        for map_, values in r.get("eval", {}).items():
            # coop_nav evaluates on its training task, "train": not the training window's columns
            prefix = f"eval_{map_}_" if map_ == "train" else f"{map_}_"
            for k in (*(m.key for m in metrics.absolute), metrics.count):
                row[prefix + k] = values.get(k)
        row["status"] = r.get("status")
        row["host"] = r.get("machine", {}).get("host")
        rows.append(row)
    return rows


def _planned(results_dir: Path) -> list[str] | None:
    path = results_dir / "sweep.yaml"
    if not path.is_file():
        return None
    import yaml

    from torchrl_gdq.bench.sweep import plan_runs, sweep_from_dict

    try:
        return [
            r.name
            for r in plan_runs(sweep_from_dict(yaml.safe_load(path.read_text())), results_dir)
        ]
    except Exception:  # noqa: BLE001 - a report never fails on a stale sweep file
        return None


def _sweep_info(results_dir: Path) -> dict[str, Any]:
    path = results_dir / "sweep.yaml"
    if not path.is_file():
        return {}
    import yaml

    return yaml.safe_load(path.read_text()) or {}


# ---------------------------------------------------------------------------------------------
def _scores(
    runs: list[dict[str, Any]],
    algos: Sequence[str],
    tasks: Sequence[str],
    task_of: Callable[[dict[str, Any]], str],
    keys: Sequence[str],
    value: Callable[[dict[str, Any], str], float],
) -> dict[str, dict[str, dict[str, list[float]]]]:
    """``scores[algo][task][key]``: ``value(run, key)`` of each of the task's runs (seeds)."""
    scores: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(lambda: defaultdict(dict))
    for a in algos:
        for t in tasks:
            sel = [r for r in runs if r["algo"] == a and task_of(r) == t]
            if sel:
                for k in keys:
                    scores[a][t][k] = [value(r, k) for r in sel]
    return scores


def _iqm_summary(
    scores: dict[str, dict[str, dict[str, list[float]]]],
    algos: Sequence[str],
    tasks: Sequence[str],
    keys: Sequence[str],
    reps: int,
    seed: int,
    extra: Callable[[str], dict[str, Any]],
    overall: bool = True,
) -> tuple[dict[tuple[str, str], dict[str, tuple[float, float, float]]], list[dict[str, Any]]]:
    """IQM with its stratified-bootstrap CI per (algorithm, key) and task (and, with
    ``overall``, ``all``: every task a stratum), and the ``summary.csv`` rows (``extra(task)``
    adds columns) with the mean, std and run count."""
    iqms, rows = {}, []
    for a in algos:
        for k in keys:
            columns = {t: scores[a][t][k] for t in tasks if t in scores[a]}
            if overall:
                iqms[(a, k)] = stats.iqm_by_task(columns, reps=reps, seed=seed)
            else:
                iqms[(a, k)] = {t: stats.iqm_by_task({t: c}, reps=reps, seed=seed)[t]
                                for t, c in columns.items()}  # fmt: skip
            for t, (point, lo, hi) in iqms[(a, k)].items():
                values = [v for c in columns.values() for v in c] if t == "all" else columns[t]
                mean, std, count = stats.mean_std(values)
                rows.append({"algo": a, "task": t, **extra(t), "metric": k, "runs": count,
                             "mean": mean, "std": std, "iqm": point, "iqm_ci_low": lo,
                             "iqm_ci_high": hi})  # fmt: skip
    return iqms, rows


def _poi_summary(
    scores: dict[str, dict[str, dict[str, list[float]]]],
    ref: str,
    algos: Sequence[str],
    tasks: Sequence[str],
    metrics: Sequence[Metric],
    reps: int,
    seed: int,
) -> tuple[dict[tuple[str, str], dict[str, tuple[float, float, float]]], list[dict[str, Any]]]:
    """P(``ref`` better than each other algorithm) with its CI per metric and task (a
    lower-is-better metric is negated first), and the ``poi.csv`` rows."""
    pois, rows = {}, []
    for other in (a for a in algos if a != ref):
        for m in metrics:
            sign = -1.0 if m.lower_is_better else 1.0
            x = {t: [sign * v for v in scores[ref][t][m.key]] for t in tasks if t in scores[ref]}
            y = {t: [sign * v for v in scores[other][t][m.key]] for t in tasks
                 if t in scores[other]}  # fmt: skip
            pois[(other, m.key)] = stats.poi_by_task(x, y, reps=reps, seed=seed)
            for t, (p, lo, hi) in pois[(other, m.key)].items():
                rows.append({"reference": ref, "other": other, "task": t, "metric": m.key,
                             "better_is": "lower" if sign < 0 else "higher",
                             "probability": p, "ci_low": lo, "ci_high": hi})  # fmt: skip
    return pois, rows


def write_report(
    results_dir: str | Path,
    out_dir: str | Path | None = None,
    reps: int = 2000,
    seed: int = 0,
    eval_map: str | None = None,
    reference: str = "gdq",
    curve_x: str = "frames",
    command: str | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """Write the report of ``results_dir`` into ``out_dir`` (default ``results_dir/report``).

    A folder of cooperative-navigation runs (``env`` ``coop_nav``) gets
    :func:`write_coop_nav_report` (``eval_map`` and ``curve_x`` do not apply there).

    Args:
        reps: bootstrap replications for every CI (rliable).
        seed: the bootstrap seed (the same results give the same intervals).
        eval_map: which evaluation map the tables use (default: the sweep's first).
        reference: the algorithm whose probability of improvement over the others is reported.
        curve_x: ``"frames"`` (env steps of all envs) or ``"epochs"`` (epochs per robot, the
            paper's axis) for the learning curves.
        command: the command line recorded in ``report.md``.

    Returns:
        name -> path of every file written.
    """
    t0 = time.perf_counter()
    results_dir = Path(results_dir)
    out = Path(out_dir) if out_dir is not None else results_dir / "report"
    runs = load_results(results_dir)
    if not runs:
        raise FileNotFoundError(f"{results_dir} holds no finished run (no */result.json)")
    if all(r.get("env") == "coop_nav" for r in runs):
        return write_coop_nav_report([results_dir], out, reps, seed, reference, command, plots)
    if curve_x not in ("frames", "epochs"):
        raise ValueError(f"curve_x={curve_x!r}: expected 'frames' or 'epochs'")
    out.mkdir(parents=True, exist_ok=True)
    eval_map = _eval_map(runs, eval_map)
    files: dict[str, Path] = {}

    files["marl_eval.json"] = out / "marl_eval.json"
    files["marl_eval.json"].write_text(json.dumps(marl_eval_json(runs, eval_map), indent=2))
    files["results.csv"] = out / "results.csv"
    _write_csv(files["results.csv"], _results_rows(runs))

    algos = sorted({r["algo"] for r in runs}, key=_algo_key)
    ordered = sorted(runs, key=lambda r: (r["map"] != "train", r["map"], r["n_robots"]))
    tasks = list(dict.fromkeys(_task(r) for r in ordered))
    n_of = {_task(r): r["n_robots"] for r in runs}
    scores = _scores(runs, algos, tasks, _task, (*METRICS, "timeout"),
                     lambda r, k: _score(r, eval_map, k))  # fmt: skip
    iqms, summary_rows = _iqm_summary(
        scores, algos, tasks, METRICS, reps, seed,
        lambda t: {"n_robots": n_of.get(t, "all"), "eval_map": eval_map},
    )  # fmt: skip
    files["summary.csv"] = out / "summary.csv"
    _write_csv(files["summary.csv"], summary_rows)

    ref = reference if reference in algos else algos[0]
    poi_metrics = [_NAV[k] for k in POI_METRICS]
    pois, poi_rows = _poi_summary(scores, ref, algos, tasks, poi_metrics, reps, seed)
    if poi_rows:
        files["poi.csv"] = out / "poi.csv"
        _write_csv(files["poi.csv"], poi_rows)

    if plots:
        files["learning_curves.png"] = out / "learning_curves.png"
        _plot_curves(runs, algos, tasks, files["learning_curves.png"], curve_x)
        files["iqm.png"] = out / "iqm.png"
        _plot_iqm(iqms, algos, tasks, files["iqm.png"], reps)

    files["report.md"] = out / "report.md"
    md = _markdown(
        results_dir,
        runs,
        algos,
        tasks,
        n_of,
        scores,
        iqms,
        pois,
        ref,
        eval_map,
        reps,
        seed,
        command or f"torchrl-gdq report {results_dir}",
        files,
        out,
    )
    md += f"\n\n_Report written in {time.perf_counter() - t0:.0f} s._\n"
    files["report.md"].write_text(md)
    return files


def _provenance(
    results_dirs: Sequence[Path], runs: list[dict[str, Any]], command: str
) -> list[str]:
    """The report's opening: title, description, command, finished vs planned runs, the stated
    cost, the machines, the code commit and the budget reached per run."""
    infos = [(d, _sweep_info(d)) for d in results_dirs]
    names = [str(info.get("name", d.name)) for d, info in infos]
    lines = [f"# {' + '.join(names)}: results", ""]
    for _, info in infos:
        if info.get("description"):
            lines += [str(info["description"]).strip(), ""]
    lines += [f"- Made with `{command}` on {time.strftime('%Y-%m-%d')}."]
    for d, info in infos:
        done = {r["name"] for r in runs if Path(r["results_dir"]) == d}
        where = f" in `{info.get('name', d.name)}`" if len(infos) > 1 else ""
        planned = _planned(d)
        if planned is not None:
            missing = [n for n in planned if n not in done]
            lines += [f"- Finished runs{where}: {len(done)} of the {len(planned)} the sweep plans"
                      + (f" (not finished: {', '.join(missing)})." if missing else ".")]  # fmt: skip
        else:
            lines += [f"- Finished runs{where}: {len(done)}."]
        if info.get("cost"):
            lines += [f"- Stated cost of the sweep{where}: {str(info['cost']).strip()}"]
    machines = {}
    for r in runs:
        m = r.get("machine", {})
        machines[m.get("host")] = m
    for host, m in machines.items():
        lines += [f"- Machine `{host}`: {m.get('cpu')}, {m.get('cores')} cores, "
                  f"{m.get('platform')}; Python {m.get('python')}, torch {m.get('torch')}, "
                  f"torchrl {m.get('torchrl')}, torchrl_gdq {m.get('torchrl_gdq')}."]  # fmt: skip
    commits = sorted({str(r.get("machine", {}).get("git", "unknown")) for r in runs})
    lines += [f"- Code: commit {', '.join(f'`{c}`' for c in commits)}."]
    cfgs = [r["config"] for r in runs]
    frames = [r["frames"] for r in runs]
    times = [r["train_time_s"] for r in runs]
    budget = {
        "total_frames": sorted({c["total_frames"] for c in cfgs}),
        "time_budget_s": sorted({c["time_budget_s"] for c in cfgs}),
    }
    lines += [
        f"- Budget per run: total_frames {budget['total_frames']}, time_budget_s "
        f"{budget['time_budget_s']} (0: none); reached {min(frames)}–{max(frames)} frames in "
        f"{min(times):.0f}–{max(times):.0f} s of training per run.",
    ]
    return lines


def _markdown(results_dir, runs, algos, tasks, n_of, scores, iqms, pois, ref, eval_map, reps,
              seed, command, files, out) -> str:  # fmt: skip
    lines = _provenance([results_dir], runs, command)
    ev = runs[0].get("evaluation", {})
    lines += [
        f"- Evaluation: greedy, map `{eval_map}`, {ev.get('steps')} steps x {ev.get('num_envs')} "
        f"envs, seed {ev.get('seed')} (the same goal sequence for every algorithm and seed); "
        "metrics per robot epoch, averaged over the N robots.",
        "",
        f"## Unseen map `{eval_map}` (the layout of the paper's Table I)",
        "",
        "Mean ± std (sample std over seeds); the paper's value beside ours where it has one. "
        "Runs whose evaluation ended no epoch count as n/a.",
        "",
    ]
    head = ["Algorithm", "N"]
    for m in ("reward", "steps", "collision"):
        head += [LABELS[m], f"{LABELS[m]} (paper)"]
    head += [LABELS["success"], "seeds"]
    rows = []
    for a in algos:
        for t in tasks:
            if t not in scores[a]:
                continue
            row = [a.upper(), t if not t.startswith("n") else str(n_of[t])]
            count = 0
            for m in ("reward", "steps", "collision"):
                mean, std, count = stats.mean_std(scores[a][t][m])
                paper = PAPER_TABLE_I.get((a, n_of[t]), {}).get(m) if t.startswith("n") else None
                row += [_pm(mean, std, DECIMALS[m]),
                        _pm(*paper, DECIMALS[m]) if paper else "—"]  # fmt: skip
            mean, std, _ = stats.mean_std(scores[a][t]["success"])
            row += [_pm(mean, std, 1), f"{count}/{len(scores[a][t]['reward'])}"]
            rows.append(row)
    lines += [_table(head, rows), ""]

    lines += [
        f"## IQM with 95 % stratified bootstrap CIs (rliable, {reps} replications, seed {seed})",
        "",
        "`all`: the IQM over every seed and N (each N a stratum), where every N has as many "
        "finished seeds.",
        "",
    ]
    head = ["Algorithm", "N", *(LABELS[m] for m in METRICS)]
    rows = []
    for a in algos:
        for t in [*tasks, "all"]:
            if t not in iqms[(a, METRICS[0])]:
                continue
            cells = [_ci(*iqms[(a, m)].get(t, (math.nan,) * 3), DECIMALS[m]) for m in METRICS]
            rows.append([a.upper(), str(n_of.get(t, t)) if t.startswith("n") else t, *cells])
    lines += [_table(head, rows), ""]

    if pois:
        lines += [
            f"## Probability of improvement of {ref.upper()} (rliable, 95 % CI)",
            "",
            f"P({ref.upper()} better than the other) on one seed drawn from each: higher reward, "
            "fewer steps, fewer collisions. 0.5 is a tie.",
            "",
        ]
        head = ["vs", "N", *(LABELS[m] + (" (fewer)" if m in LOWER_IS_BETTER else "")
                              for m in POI_METRICS)]  # fmt: skip
        rows = []
        for other in (a for a in algos if a != ref):
            for t in tasks:
                if t not in pois[(other, POI_METRICS[0])]:
                    continue
                cells = [_ci(*pois[(other, m)].get(t, (math.nan,) * 3), 2) for m in POI_METRICS]
                rows.append(
                    [other.upper(), str(n_of.get(t, t)) if t.startswith("n") else t, *cells]
                )
        lines += [_table(head, rows), ""]

    lines += [
        "## Training (each robot's last 100 epochs, at the end of training)",
        "",
        f"Paper: {PAPER_TRAINING}",
        "",
    ]
    head = ["Algorithm", "N", "Success %", "Collisions %", "Reward", "frames", "epochs / robot",
            "train time (s)"]  # fmt: skip
    rows = []
    for a in algos:
        for t in tasks:
            sel = [r for r in runs if r["algo"] == a and _task(r) == t]
            if not sel:
                continue
            cell = []
            for k, d in (("success", 1), ("collision", 1), ("reward", 1)):
                cell.append(_pm(*stats.mean_std([r["train"].get(k, math.nan) for r in sel])[:2], d))
            for k, d in (("frames", 0), ("epochs_per_robot", 0), ("train_time_s", 0)):
                cell.append(_pm(*stats.mean_std([r.get(k, math.nan) for r in sel])[:2], d))
            rows.append([a.upper(), str(n_of.get(t, t)) if t.startswith("n") else t, *cell])
    lines += [_table(head, rows), ""]

    names = [n for n in ("learning_curves.png", "iqm.png") if n in files]
    for n in names:
        lines += [f"![{n[:-4]}]({files[n].relative_to(out)})", ""]
    lines += ["Files: " + ", ".join(f"`{p.name}`" for p in files.values() if p.name != "report.md")
              + ", `report.md`."]  # fmt: skip
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
_BACKEND_LABELS = {"vmas": "VMAS", "pettingzoo": "mpe2 (PettingZoo)"}
_SPLITS = ("eval", "train")


def write_coop_nav_report(
    results_dirs: Sequence[str | Path],
    out_dir: str | Path,
    reps: int = 2000,
    seed: int = 0,
    reference: str = "gdq",
    command: str | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """The cooperative-navigation report of one sweep folder per backend, written to ``out_dir``.

    Every finished run of each folder is read (its backend from its config). Two splits are
    reported: ``eval``, the sweep's greedy evaluation (the same episodes for every run), and
    ``train``, the last 100 training episodes (with exploration at its final epsilon: what the
    paper's Fig. 3 curves show). Files:

    - ``marl_eval.json`` (:data:`COOP_NAV`: environment = backend, task ``simple_spread``);
    - ``results.csv`` (one row per run, wall times included);
    - ``summary.csv``: mean, std, IQM and its 95 % stratified-bootstrap CI per algorithm,
      backend, split and Fig. 3 metric (reward, distance, collision %); no IQM across
      backends, whose rewards differ in scale;
    - ``poi.csv``: P(``reference`` better than each other algorithm) per backend and metric,
      greedy evaluation;
    - ``learning_curves.png``: the three metrics against env steps, mean ± std over seeds, a
      line per algorithm, a column per backend;
    - ``report.md``: the tables, the measured ordering of the algorithms beside the paper's,
      the ``reference`` vs QMIX reward check, the cost per run, the command and the machine.

    Args:
        results_dirs: sweep folders (e.g. ``runs/bench/coop_nav/vmas``); missing ones are skipped.
        out_dir: where the files go.
        reps: bootstrap replications for every CI (rliable).
        seed: the bootstrap seed (the same results give the same intervals).
        reference: the algorithm whose probability of improvement is reported.
        command: the command line recorded in ``report.md``.
        plots: write ``learning_curves.png``.

    Returns:
        name -> path of every file written.
    """
    t0 = time.perf_counter()
    asked = [Path(d) for d in results_dirs]
    dirs = [d for d in asked if d.is_dir()]
    runs = [r for d in dirs for r in load_results(d)]
    if not runs:
        where = ", ".join(str(d) for d in asked)
        raise FileNotFoundError(f"{where}: no finished run (no */result.json)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    eval_map = _eval_map(runs, None)
    algos = sorted({r["algo"] for r in runs}, key=_algo_key)
    seen = {_backend(r) for r in runs}
    backends = [b for b in (*_BACKEND_LABELS, *sorted(seen)) if b in seen]
    backends = list(dict.fromkeys(backends))
    table = [_COOP[k] for k in COOP_NAV_TABLE]
    keys = [m.key for m in table]
    files: dict[str, Path] = {}

    files["marl_eval.json"] = out / "marl_eval.json"
    files["marl_eval.json"].write_text(
        json.dumps(marl_eval_json(runs, eval_map, COOP_NAV), indent=2)
    )
    files["results.csv"] = out / "results.csv"
    _write_csv(files["results.csv"], _results_rows(runs, COOP_NAV))

    value = {
        "eval": lambda r, k: _score(r, eval_map, k),
        "train": lambda r, k: float(r.get("train", {}).get(k, math.nan)),
    }
    scores, iqms, summary_rows = {}, {}, []
    for split in _SPLITS:
        scores[split] = _scores(runs, algos, backends, _backend, keys, value[split])
        iqms[split], rows = _iqm_summary(
            scores[split], algos, backends, keys, reps, seed,
            lambda t, split=split: {"backend": t, "split": split}, overall=False,
        )  # fmt: skip
        summary_rows += rows
    files["summary.csv"] = out / "summary.csv"
    _write_csv(files["summary.csv"], summary_rows)

    ref = reference if reference in algos else algos[0]
    pois, poi_rows = _poi_summary(scores["eval"], ref, algos, backends, table, reps, seed)
    if poi_rows:
        files["poi.csv"] = out / "poi.csv"
        _write_csv(files["poi.csv"], poi_rows)

    if plots:
        files["learning_curves.png"] = out / "learning_curves.png"
        _plot_curves(
            runs, algos, backends, files["learning_curves.png"], "frames", metrics=table,
            task_of=_backend, task_title=lambda b: _BACKEND_LABELS.get(b, b),
            window="last 100 episodes", ylim={},
            title="Training (last 100 episodes), mean ± std over seeds",
        )  # fmt: skip

    lines = _provenance(dirs, runs, command or "write_coop_nav_report(...)")
    lines += _coop_nav_method(runs, backends, eval_map)
    for split, heading in (
        (
            "eval",
            "## Greedy evaluation (the sweep's `evaluation`: the same episodes for every run)",
        ),
        ("train", "## Training: the last 100 episodes (with exploration at its final epsilon)"),
    ):
        lines += [heading, "", f"Mean ± std (sample std over seeds) and IQM with its 95 % "
                  f"stratified bootstrap CI (rliable, {reps} replications, seed {seed}).", ""]  # fmt: skip
        lines += [_coop_nav_table(scores[split], iqms[split], algos, backends, table), ""]
    lines += _coop_nav_ordering(scores, algos, backends, table, ref)
    if pois:
        lines += [
            f"## Probability of improvement of {ref.upper()} (greedy evaluation, rliable, 95 % CI)",
            "",
            f"P({ref.upper()} better than the other) on one seed drawn from each: higher reward, "
            "smaller distance, fewer collisions. 0.5 is a tie.",
            "",
        ]
        head = ["vs", "Backend", *(m.label + (" (fewer)" if m.lower_is_better else "")
                                   for m in table)]  # fmt: skip
        rows = []
        for b in backends:
            for other in (a for a in algos if a != ref):
                if b not in pois[(other, table[0].key)]:
                    continue
                cells = [_ci(*pois[(other, m.key)].get(b, (math.nan,) * 3), 2) for m in table]
                rows.append([other.upper(), _BACKEND_LABELS.get(b, b), *cells])
        lines += [_table(head, rows), ""]
    lines += _coop_nav_cost(runs, algos, backends)
    if "learning_curves.png" in files:
        lines += ["![learning_curves](learning_curves.png)", ""]
    files["report.md"] = out / "report.md"
    lines += ["Files: " + ", ".join(f"`{p.name}`" for p in files.values() if p.name != "report.md")
              + ", `report.md`."]  # fmt: skip
    md = "\n".join(lines) + f"\n\n_Report written in {time.perf_counter() - t0:.0f} s._\n"
    files["report.md"].write_text(md)
    return files


def _coop_nav_method(
    runs: list[dict[str, Any]], backends: Sequence[str], eval_map: str
) -> list[str]:
    """How the numbers were measured: the evaluation per backend and the metrics' definitions."""
    lines = []
    for b in backends:
        ev = next(r for r in runs if _backend(r) == b).get("evaluation", {})
        lines += [f"- Greedy evaluation, {_BACKEND_LABELS.get(b, b)}: {ev.get('steps')} steps x "
                  f"{ev.get('num_envs')} envs, seed {ev.get('seed')} (`{eval_map}`: the training "
                  "task; the same episodes for every algorithm and seed)."]  # fmt: skip
    lines += [
        "- Metrics of the paper's Fig. 3, per episode and then averaged over the episodes: "
        "**reward** = the sum over the episode's steps of the agents' mean reward (the two "
        "backends' rewards differ in scale: compare algorithms within a backend); **distance** = "
        "at each step the mean over landmarks of the closest agent's distance, averaged over the "
        "episode; **collisions %** = the share of the episode's steps with at least one "
        "agent-agent overlap.",
        "",
    ]
    return lines


def _coop_nav_table(scores, iqms, algos, backends, table: Sequence[Metric]) -> str:
    head = ["Algorithm", "Backend"]
    for m in table:
        head += [f"{m.label} (mean ± std)", f"{m.label} (IQM [95 % CI])"]
    head += ["seeds"]
    rows = []
    for b in backends:
        for a in algos:
            if b not in scores[a]:
                continue
            row = [a.upper(), _BACKEND_LABELS.get(b, b)]
            count = 0
            for m in table:
                mean, std, count = stats.mean_std(scores[a][b][m.key])
                point = iqms[(a, m.key)].get(b, (math.nan,) * 3)
                row += [_pm(mean, std, m.decimals), _ci(*point, m.decimals)]
            rows.append([*row, f"{count}/{len(scores[a][b][table[0].key])}"])
    return _table(head, rows)


def _coop_nav_ordering(scores, algos, backends, table: Sequence[Metric], ref: str) -> list[str]:
    """The measured order of the algorithms (by mean, best first) per backend, split and
    metric, the paper's, and whether ``ref``'s mean reward is at least QMIX's."""
    lines = ["## Ordering (by the mean over seeds, best first)", "", f"Paper: {PAPER_COOP_NAV}", ""]
    for b in backends:
        for split, name in (("train", "training, last 100 episodes"), ("eval", "greedy")):
            for m in table:
                means = [(a, stats.mean_std(scores[split][a][b][m.key])[0]) for a in algos
                         if b in scores[split][a]]  # fmt: skip
                means = sorted((x for x in means if math.isfinite(x[1])), key=lambda x: x[1],
                               reverse=not m.lower_is_better)  # fmt: skip
                order = ", ".join(f"{a.upper()} {v:.{m.decimals}f}" for a, v in means) or "n/a"
                lines += [f"- {_BACKEND_LABELS.get(b, b)}, {name}, {m.label.lower()}: {order}"]
    reward = table[0].key
    lines += [""]
    for b in backends:
        checks = []
        for split, name in (("train", "training"), ("eval", "greedy")):
            got = {a: stats.mean_std(scores[split][a][b][reward])[0] for a in (ref, "qmix")
                   if b in scores[split].get(a, {})}  # fmt: skip
            if len(got) == 2 and all(math.isfinite(v) for v in got.values()):
                verdict = "yes" if got[ref] >= got["qmix"] else "no"
                checks.append(f"{name} {verdict} ({got[ref]:.1f} vs {got['qmix']:.1f})")
        if checks and ref != "qmix":
            lines += [f"- {_BACKEND_LABELS.get(b, b)}: {ref.upper()}'s mean reward >= QMIX's: "
                      + "; ".join(checks) + "."]  # fmt: skip
    return [*lines, ""]


def _coop_nav_cost(runs, algos, backends) -> list[str]:
    """Frames, updates and times per algorithm and backend; the 10-minute goal per run."""
    lines = ["## Cost per run", "",
             "Wall time: training, checkpoints and the greedy evaluation of the run's last "
             "attempt, at 1 torch thread per run.", ""]  # fmt: skip
    head = ["Algorithm", "Backend", "frames", "updates", "train time (s)", "wall time (s)",
            "max wall (s)"]  # fmt: skip
    rows, walls = [], []
    for b in backends:
        for a in algos:
            sel = [r for r in runs if r["algo"] == a and _backend(r) == b]
            if not sel:
                continue
            cell = [_pm(*stats.mean_std([r.get(k, math.nan) for r in sel])[:2], 0)
                    for k in ("frames", "updates", "train_time_s", "wall_time_s")]  # fmt: skip
            wall = max(float(r.get("wall_time_s", math.nan)) for r in sel)
            walls.append(wall)
            rows.append([a.upper(), _BACKEND_LABELS.get(b, b), *cell, _fmt(wall, 0)])
    lines += [_table(head, rows), ""]
    if walls and all(math.isfinite(w) for w in walls):
        verdict = "met" if max(walls) <= 600 else "not met"
        lines += [f"Longest run: {max(walls):.0f} s (goal: at most 600 s per run): {verdict}.", ""]
    return lines


# ---------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_curves(
    runs: list[dict[str, Any]],
    algos: Sequence[str],
    tasks: Sequence[str],
    path: Path,
    curve_x: str = "frames",
    metrics: Sequence[Metric] = (_NAV["success"],),
    task_of: Callable[[dict[str, Any]], str] = _task,
    task_title: Callable[[str], str] = lambda t: f"N = {t[1:]}" if t.startswith("n") else t,
    window: str = "last 100 epochs",
    ylim: dict[str, tuple[float, float]] | None = None,
    title: str = "Training success, mean ± std over seeds",
) -> None:
    """Training curves, mean ± std over seeds, one line per algorithm: a row of panels per
    metric, a column per task (``task_of``); x is ``frames`` or epochs per robot."""
    plt = _plt()
    ylim = {"success": (0.0, 100.0)} if ylim is None else ylim
    rows, cols = len(metrics), len(tasks)
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.2 * cols, 5.6), 3.4 * rows), squeeze=False)
    xkey = "frames" if curve_x == "frames" else "epochs_per_robot"
    for col, t in enumerate(tasks):
        for i, a in enumerate(algos):
            sel = [r for r in runs if r["algo"] == a and task_of(r) == t]
            curves = []
            for r in sel:
                c = dict(r["curve"])
                c["epochs_per_robot"] = c["epochs"] / r["n_robots"]
                curves.append(c)
            grid = _shortest_grid([{"curve": c} for c in curves], xkey)
            if grid.size == 0:
                continue
            for row, m in enumerate(metrics):
                ys = np.stack([_interp(c, m.key, grid, xkey) for c in curves])
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter(
                        "ignore", RuntimeWarning
                    )  # all-NaN columns (no epoch yet)
                    mean = np.nanmean(ys, axis=0)
                    std = np.nanstd(ys, axis=0, ddof=1) if len(ys) > 1 else np.zeros_like(mean)
                ax = axes[row][col]
                color = f"C{i}"
                ax.plot(grid, mean, color=color, label=f"{a.upper()} ({len(sel)} seeds)")
                ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
        for row, m in enumerate(metrics):
            ax = axes[row][col]
            ax.set_title(task_title(t))
            ax.set_xlabel("env steps (all envs)" if curve_x == "frames" else "epochs per robot")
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


def _plot_iqm(iqms, algos, tasks, path: Path, reps: int) -> None:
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
                ax.bar(xs, ys, width=width, color=f"C{i}", label=a.upper(),
                       yerr=[lo, hi], capsize=3, error_kw={"linewidth": 1})  # fmt: skip
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([f"N={t[1:]}" if t.startswith("n") else t for t in groups], fontsize=8)
        ax.set_title(f"IQM {LABELS[m]}" + (" (lower is better)" if m in LOWER_IS_BETTER else ""),
                     fontsize=9)  # fmt: skip
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Unseen-map IQM with 95 % stratified bootstrap CIs ({reps} reps)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


PUBLISHED = ("report.md", "marl_eval.json", "results.csv", "summary.csv", "poi.csv",
             "learning_curves.png", "iqm.png")  # fmt: skip


def _machine_md(command: str, results: Path) -> str:
    import os
    import platform

    from torchrl_gdq.bench.sweep import cpu_model

    load = ""
    if hasattr(os, "getloadavg"):
        one, five, fifteen = os.getloadavg()
        load = f", load average at publication {one:.1f} / {five:.1f} / {fifteen:.1f}"
    return (
        "# Where these results were made\n\n"
        f"- command: `{command}`\n"
        f"- machine: {platform.node()}, {cpu_model()}, {os.cpu_count()} cores{load}\n"
        f"- system: {platform.platform()}, Python {platform.python_version()}\n"
        f"- results folder (not committed): `{results}`\n"
        "- per-run details (host, versions, frames, time): `results.csv` and `report.md`\n"
    )


def publish(files: dict[str, Path], dest: str | Path, command: str, results: str | Path) -> Path:
    """Copy a report's shareable files (``PUBLISHED``; never checkpoints) to ``dest``, with a
    ``machine.md`` naming the command and the machine. Returns ``dest``."""
    import shutil

    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in PUBLISHED:
        if name in files:
            shutil.copy2(files[name], dest / name)
    (dest / "machine.md").write_text(_machine_md(command, Path(results)))
    return dest
