"""What both reports share: number formats, markdown tables, CSV files, the IQM and
probability-of-improvement summaries (rliable, via :mod:`torchrl_gdq.bench.stats`) and the
opening that says where the results come from."""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from torchrl_gdq.bench import stats
from torchrl_gdq.bench.results import NAVIGATION, Metric, ReportMetrics
from torchrl_gdq.bench.run import run_wall_time_s

__all__ = [
    "ci",
    "fmt",
    "iqm_summary",
    "md_table",
    "planned_runs",
    "pm",
    "poi_summary",
    "provenance",
    "results_rows",
    "scores_by",
    "sweep_info",
    "write_csv",
]


def fmt(value: float, decimals: int) -> str:
    """``value`` to ``decimals`` digits; ``n/a`` when it is not finite."""
    return "n/a" if not math.isfinite(value) else f"{value:.{decimals}f}"


def pm(mean: float, std: float, decimals: int) -> str:
    """``mean ± std`` (``mean`` alone without a std; ``n/a`` without a mean)."""
    if not math.isfinite(mean):
        return "n/a"
    if not math.isfinite(std):
        return fmt(mean, decimals)
    return f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def ci(point: float, lo: float, hi: float, decimals: int) -> str:
    """``point [lo, hi]``: an estimate with its confidence interval."""
    if not math.isfinite(point):
        return "n/a"
    return f"{point:.{decimals}f} [{lo:.{decimals}f}, {hi:.{decimals}f}]"


def md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A markdown table of ``head`` and ``rows`` (cells already formatted)."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write dict ``rows`` as CSV, the columns in the order they first appear."""
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def results_rows(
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
        row["machine"] = r.get("machine_label")
        rows.append(row)
    return rows


def planned_runs(results_dir: Path) -> list[str] | None:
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


def sweep_info(results_dir: Path) -> dict[str, Any]:
    path = results_dir / "sweep.yaml"
    if not path.is_file():
        return {}
    import yaml

    return yaml.safe_load(path.read_text()) or {}


# ---------------------------------------------------------------------------------------------
def scores_by(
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


def iqm_summary(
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


def poi_summary(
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


def _seconds_hours(seconds: float) -> str:
    return f"{seconds:.0f} s ({seconds / 3600:.1f} h)"


def provenance(results_dirs: Sequence[Path], runs: list[dict[str, Any]], command: str) -> list[str]:
    """The report's opening: title, description, command, finished vs planned runs, the stated
    cost, the machines, the code commit, the budget reached per run and the measured cost."""
    infos = [(d, sweep_info(d)) for d in results_dirs]
    names = [str(info.get("name", d.name)) for d, info in infos]
    lines = [f"# {' + '.join(names)}: results", ""]
    for _, info in infos:
        if info.get("description"):
            lines += [str(info["description"]).strip(), ""]
    lines += [f"- Made with `{command}`."]
    for d, info in infos:
        done = {r["name"] for r in runs if Path(r["results_dir"]) == d}
        where = f" in `{info.get('name', d.name)}`" if len(infos) > 1 else ""
        planned = planned_runs(d)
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
        lines += [f"- Machine `{host}`: {m.get('cpu')}, {m.get('cores')} cores, GPU "
                  f"{m.get('gpu', 'none')}, "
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
        f"- Measured cost: {len(runs)} runs, {_seconds_hours(sum(times))} of training and "
        f"{_seconds_hours(sum(map(run_wall_time_s, runs)))} of wall time in all (start-up, "
        "checkpoints and evaluation included; divide by the workers for the sweep's duration).",
    ]
    return lines
