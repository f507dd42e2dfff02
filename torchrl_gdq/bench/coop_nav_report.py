"""The cooperative-navigation report (the paper's Fig. 3 metrics), one sweep folder per backend."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchrl_gdq.bench import stats, tables
from torchrl_gdq.bench.marl_eval import marl_eval_json
from torchrl_gdq.bench.plots import plot_curves
from torchrl_gdq.bench.results import (
    BACKEND_LABELS,
    COOP_METRICS,
    COOP_NAV,
    COOP_NAV_TABLE,
    Metric,
    ReportOptions,
    algo_key,
    algo_label,
    eval_map_of,
    eval_score,
    task_label,
)

__all__ = ["PAPER_COOP_NAV", "write_coop_nav_report"]

PAPER_COOP_NAV = (
    "Fig. 3 (5 runs, ~100 min of training per method; curves only, no numbers): GDQ > QMIX > "
    "VDN, IQL on average reward and on distance from the landmarks, GDQ lowest on collisions."
)
_SPLITS = ("eval", "train")


def write_coop_nav_report(
    runs: list[dict[str, Any]],
    dirs: Sequence[Path],
    out: Path,
    options: ReportOptions,
    command: str,
) -> dict[str, Path]:
    """Write the cooperative-navigation report of finished ``runs`` into ``out``.

    A run's task (``"task"``) is its backend (``vmas``, ``pettingzoo``), with the machine after
    ``@`` when machines are kept apart. Two splits are reported: ``eval``, the sweep's greedy
    evaluation (the same episodes for every run), and ``train``, the last 100 training episodes
    (with exploration at its final epsilon: what the paper's Fig. 3 curves show). Files:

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

    Returns:
        name -> path of every file written.
    """
    reps, seed, plots = options.reps, options.seed, options.plots
    out.mkdir(parents=True, exist_ok=True)
    eval_map = eval_map_of(runs, None)
    algos = sorted({r["algo"] for r in runs}, key=algo_key)
    order = list(BACKEND_LABELS)
    backends = sorted({r["task"] for r in runs}, key=lambda t: (
        order.index(t.split("@")[0]) if t.split("@")[0] in order else len(order), t))  # fmt: skip
    table = [COOP_METRICS[k] for k in COOP_NAV_TABLE]
    keys = [m.key for m in table]
    files: dict[str, Path] = {}

    files["marl_eval.json"] = out / "marl_eval.json"
    files["marl_eval.json"].write_text(
        json.dumps(marl_eval_json(runs, eval_map, COOP_NAV), indent=2)
    )
    files["results.csv"] = out / "results.csv"
    tables.write_csv(files["results.csv"], tables.results_rows(runs, COOP_NAV))

    value = {
        "eval": lambda r, k: eval_score(r, eval_map, k),
        "train": lambda r, k: float(r.get("train", {}).get(k, math.nan)),
    }
    scores, iqms, summary_rows = {}, {}, []
    for split in _SPLITS:
        scores[split] = tables.scores_by(
            runs, algos, backends, lambda r: r["task"], keys, value[split]
        )
        iqms[split], rows = tables.iqm_summary(
            scores[split], algos, backends, keys, reps, seed,
            lambda t, split=split: {"backend": t, "split": split}, overall=False,
        )  # fmt: skip
        summary_rows += rows
    files["summary.csv"] = out / "summary.csv"
    tables.write_csv(files["summary.csv"], summary_rows)

    ref = options.reference if options.reference in algos else algos[0]
    pois, poi_rows = tables.poi_summary(scores["eval"], ref, algos, backends, table, reps, seed)
    if poi_rows:
        files["poi.csv"] = out / "poi.csv"
        tables.write_csv(files["poi.csv"], poi_rows)

    if plots:
        files["learning_curves.png"] = out / "learning_curves.png"
        plot_curves(
            runs, algos, backends, files["learning_curves.png"], "frames", metrics=table,
            task_title=task_label,
            window="last 100 episodes", ylim={},
            title="Training (last 100 episodes), mean ± std over seeds",
        )  # fmt: skip

    lines = tables.provenance(dirs, runs, command)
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
            f"## Probability of improvement of {algo_label(ref)} (greedy evaluation, rliable, 95 % CI)",
            "",
            f"P({algo_label(ref)} better than the other) on one seed drawn from each: higher reward, "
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
                cells = [tables.ci(*pois[(other, m.key)].get(b, (math.nan,) * 3), 2) for m in table]
                rows.append([algo_label(other), task_label(b), *cells])
        lines += [tables.md_table(head, rows), ""]
    lines += _coop_nav_cost(runs, algos, backends)
    if "learning_curves.png" in files:
        lines += ["![learning_curves](learning_curves.png)", ""]
    files["report.md"] = out / "report.md"
    lines += ["Files: " + ", ".join(f"`{p.name}`" for p in files.values() if p.name != "report.md")
              + ", `report.md`."]  # fmt: skip
    md = "\n".join(lines) + "\n"
    files["report.md"].write_text(md)
    return files


def _coop_nav_method(
    runs: list[dict[str, Any]], backends: Sequence[str], eval_map: str
) -> list[str]:
    """How the numbers were measured: the evaluation per backend and the metrics' definitions."""
    lines = []
    for b in backends:
        ev = next(r for r in runs if r["task"] == b).get("evaluation", {})
        lines += [f"- Greedy evaluation, {task_label(b)}: {ev.get('steps')} steps x "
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
            row = [algo_label(a), task_label(b)]
            count = 0
            for m in table:
                mean, std, count = stats.mean_std(scores[a][b][m.key])
                point = iqms[(a, m.key)].get(b, (math.nan,) * 3)
                row += [tables.pm(mean, std, m.decimals), tables.ci(*point, m.decimals)]
            rows.append([*row, f"{count}/{len(scores[a][b][table[0].key])}"])
    return tables.md_table(head, rows)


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
                order = ", ".join(f"{algo_label(a)} {v:.{m.decimals}f}" for a, v in means) or "n/a"
                lines += [f"- {task_label(b)}, {name}, {m.label.lower()}: {order}"]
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
            lines += [f"- {task_label(b)}: {algo_label(ref)}'s mean reward >= QMIX's: "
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
            sel = [r for r in runs if r["algo"] == a and r["task"] == b]
            if not sel:
                continue
            cell = [tables.pm(*stats.mean_std([r.get(k, math.nan) for r in sel])[:2], 0)
                    for k in ("frames", "updates", "train_time_s", "wall_time_s")]  # fmt: skip
            wall = max(float(r.get("wall_time_s", math.nan)) for r in sel)
            walls.append(wall)
            rows.append([algo_label(a), task_label(b), *cell, tables.fmt(wall, 0)])
    lines += [tables.md_table(head, rows), ""]
    if walls and all(math.isfinite(w) for w in walls):
        lines += [f"Longest run: {max(walls):.0f} s.", ""]
    return lines
