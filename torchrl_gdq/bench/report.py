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

All statistics come from :mod:`torchrl_gdq.bench.stats` (rliable).
"""

from __future__ import annotations

import csv
import json
import math
import time
import warnings
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_gdq.bench import stats

__all__ = [
    "PAPER_TABLE_I",
    "PAPER_TRAINING",
    "load_results",
    "marl_eval_json",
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

METRICS = ("reward", "steps", "collision", "success")  # evaluation metrics in the tables
LABELS = {"reward": "Reward", "steps": "Steps", "collision": "Collisions %", "success": "Success %",
          "timeout": "Timeouts %"}  # fmt: skip
DECIMALS = {"reward": 1, "steps": 0, "collision": 1, "success": 1, "timeout": 1}
LOWER_IS_BETTER = {"steps", "collision", "timeout"}
POI_METRICS = ("reward", "steps", "collision")
_ALGO_ORDER = ("gdq", "qmix", "vdn", "iql")
_JSON_NAMES = {"reward": "return", "success": "success", "collision": "collision",
               "steps": "steps", "timeout": "timeout"}  # fmt: skip
_CURVE_KEYS = ("success", "collision", "reward", "steps")


# ---------------------------------------------------------------------------------------------
def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _read_curve(path: Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` -> frames, epochs and the ``train/*`` curves as arrays."""
    cols: dict[str, list[float]] = defaultdict(list)
    if path.is_file():
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                cols["frames"].append(_float(row.get("frames")))
                cols["epochs"].append(_float(row.get("train/epochs")))
                for k in _CURVE_KEYS:
                    cols[k].append(_float(row.get(f"train/{k}")))
    return {k: np.asarray(cols.get(k, []), dtype=float) for k in ("frames", "epochs", *_CURVE_KEYS)}


def load_results(results_dir: str | Path) -> list[dict[str, Any]]:
    """Every finished run in ``results_dir`` (its ``result.json``), with its training curve
    under ``"curve"``; ordered by algorithm, N, seed."""
    results_dir = Path(results_dir)
    runs = []
    for path in sorted(results_dir.glob("*/result.json")):
        result = json.loads(path.read_text())
        result["curve"] = _read_curve(path.parent / "metrics.csv")
        runs.append(result)
    runs.sort(key=lambda r: (_algo_key(r["algo"]), r["map"], r["n_robots"], r["seed"]))
    return runs


def _algo_key(algo: str) -> tuple[int, str]:
    return (_ALGO_ORDER.index(algo) if algo in _ALGO_ORDER else len(_ALGO_ORDER), algo)


def _task(result: dict[str, Any]) -> str:
    n = result["n_robots"]
    return f"n{n}" if result["map"] == "train" else f"{result['map']}-n{n}"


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
    xs, ys = curve[x], curve[key]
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


def marl_eval_json(runs: list[dict[str, Any]], eval_map: str | None = None) -> dict[str, Any]:
    """The marl-eval / BenchMARL JSON of finished ``runs`` (see the module docstring)."""
    eval_map = _eval_map(runs, eval_map)
    by_task: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in runs:
        by_task[(r["env"], _task(r))].append(r)
    data: dict[str, Any] = {}
    for (env, task), task_runs in by_task.items():
        grid = _shortest_grid(task_runs)
        for r in task_runs:
            run: dict[str, Any] = {}
            curves = {k: _interp(r["curve"], k, grid) for k in _CURVE_KEYS}
            for i, frames in enumerate(grid):
                step = {"step_count": int(frames)}
                step.update({_JSON_NAMES[k]: [float(curves[k][i])] for k in _CURVE_KEYS})
                run[f"step_{i}"] = step
            absolute = {
                _JSON_NAMES[k]: [_score(r, eval_map, k)]
                for k in ("reward", "success", "collision", "steps", "timeout")
            }
            for other, values in r.get("eval", {}).items():  # further evaluation maps
                if other != eval_map:
                    for k in ("reward", "success", "collision", "steps", "timeout"):
                        absolute[f"{other}_{_JSON_NAMES[k]}"] = [float(values.get(k, math.nan))]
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


def _results_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for r in runs:
        row = {k: r.get(k) for k in ("name", "env", "map", "algo", "n_robots", "seed", "frames",
                                     "updates", "train_time_s", "epochs_per_robot")}  # fmt: skip
        row.update({f"train_{k}": r.get("train", {}).get(k) for k in _CURVE_KEYS})
        for m, values in r.get("eval", {}).items():
            for k in ("success", "collision", "timeout", "reward", "steps", "epochs"):
                row[f"{m}_{k}"] = values.get(k)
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
    out.mkdir(parents=True, exist_ok=True)
    runs = load_results(results_dir)
    if not runs:
        raise FileNotFoundError(f"{results_dir} holds no finished run (no */result.json)")
    if curve_x not in ("frames", "epochs"):
        raise ValueError(f"curve_x={curve_x!r}: expected 'frames' or 'epochs'")
    eval_map = _eval_map(runs, eval_map)
    files: dict[str, Path] = {}

    files["marl_eval.json"] = out / "marl_eval.json"
    files["marl_eval.json"].write_text(json.dumps(marl_eval_json(runs, eval_map), indent=2))
    files["results.csv"] = out / "results.csv"
    _write_csv(files["results.csv"], _results_rows(runs))

    # scores[algo][task][metric] -> values over seeds
    algos = sorted({r["algo"] for r in runs}, key=_algo_key)
    ordered = sorted(runs, key=lambda r: (r["map"] != "train", r["map"], r["n_robots"]))
    tasks = list(dict.fromkeys(_task(r) for r in ordered))
    n_of = {_task(r): r["n_robots"] for r in runs}
    scores: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(lambda: defaultdict(dict))
    for a in algos:
        for t in tasks:
            sel = [r for r in runs if r["algo"] == a and _task(r) == t]
            if sel:
                for m in (*METRICS, "timeout"):
                    scores[a][t][m] = [_score(r, eval_map, m) for r in sel]

    summary_rows, iqms = [], {}
    for a in algos:
        for m in METRICS:
            columns = {t: scores[a][t][m] for t in tasks if t in scores[a]}
            iqms[(a, m)] = stats.iqm_by_task(columns, reps=reps, seed=seed)
            for t, (point, lo, hi) in iqms[(a, m)].items():
                values = [v for c in columns.values() for v in c] if t == "all" else columns[t]
                mean, std, count = stats.mean_std(values)
                summary_rows.append({"algo": a, "task": t, "n_robots": n_of.get(t, "all"),
                                     "eval_map": eval_map, "metric": m, "runs": count,
                                     "mean": mean, "std": std, "iqm": point,
                                     "iqm_ci_low": lo, "iqm_ci_high": hi})  # fmt: skip
    files["summary.csv"] = out / "summary.csv"
    _write_csv(files["summary.csv"], summary_rows)

    poi_rows, pois = [], {}
    ref = reference if reference in algos else algos[0]
    for other in (a for a in algos if a != ref):
        for m in POI_METRICS:
            sign = -1.0 if m in LOWER_IS_BETTER else 1.0
            x = {t: [sign * v for v in scores[ref][t][m]] for t in tasks if t in scores[ref]}
            y = {t: [sign * v for v in scores[other][t][m]] for t in tasks if t in scores[other]}
            pois[(other, m)] = stats.poi_by_task(x, y, reps=reps, seed=seed)
            for t, (p, lo, hi) in pois[(other, m)].items():
                poi_rows.append({"reference": ref, "other": other, "task": t, "metric": m,
                                 "better_is": "lower" if sign < 0 else "higher",
                                 "probability": p, "ci_low": lo, "ci_high": hi})  # fmt: skip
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


def _markdown(results_dir, runs, algos, tasks, n_of, scores, iqms, pois, ref, eval_map, reps,
              seed, command, files, out) -> str:  # fmt: skip
    info = _sweep_info(results_dir)
    planned = _planned(results_dir)
    done = {r["name"] for r in runs}
    lines = [f"# {info.get('name', results_dir.name)}: results", ""]
    if info.get("description"):
        lines += [str(info["description"]).strip(), ""]
    lines += [f"- Made with `{command}` on {time.strftime('%Y-%m-%d')}."]
    if planned is not None:
        missing = [n for n in planned if n not in done]
        lines += [f"- Finished runs: {len(done)} of the {len(planned)} the sweep plans"
                  + (f" (not finished: {', '.join(missing)})." if missing else ".")]  # fmt: skip
    else:
        lines += [f"- Finished runs: {len(done)}."]
    if info.get("cost"):
        lines += [f"- Stated cost of the sweep: {str(info['cost']).strip()}"]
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
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_curves(runs, algos, tasks, path: Path, curve_x: str) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        for i, a in enumerate(algos):
            sel = [r for r in runs if r["algo"] == a and _task(r) == t]
            if not sel:
                continue
            curves = []
            for r in sel:
                c = dict(r["curve"])
                c["epochs_per_robot"] = c["epochs"] / r["n_robots"]
                curves.append(c)
            xkey = "frames" if curve_x == "frames" else "epochs_per_robot"
            grid = _shortest_grid([{"curve": c} for c in curves], xkey)
            if grid.size == 0:
                continue
            ys = np.stack([_interp(c, "success", grid, xkey) for c in curves])
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (no epoch yet)
                mean = np.nanmean(ys, axis=0)
                std = np.nanstd(ys, axis=0, ddof=1) if len(ys) > 1 else np.zeros_like(mean)
            color = f"C{i}"
            ax.plot(grid, mean, color=color, label=f"{a.upper()} ({len(sel)} seeds)")
            ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
        ax.set_title(f"N = {t[1:]}" if t.startswith("n") else t)
        ax.set_xlabel("env steps (all envs)" if curve_x == "frames" else "epochs per robot")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8, loc="lower right")
    axes[0][0].set_ylabel("success % (last 100 epochs)")
    fig.suptitle("Training success, mean ± std over seeds", fontsize=10)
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
