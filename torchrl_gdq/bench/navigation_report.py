"""The navigation report: the paper's Table I layout from a sweep's finished runs."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrl_gdq.bench import stats, tables
from torchrl_gdq.bench.marl_eval import marl_eval_json
from torchrl_gdq.bench.plots import plot_curves, plot_iqm
from torchrl_gdq.bench.results import (
    DECIMALS,
    LABELS,
    LOWER_IS_BETTER,
    METRICS,
    NAV_METRICS,
    NAVIGATION,
    POI_METRICS,
    ReportOptions,
    algo_key,
    algo_label,
    eval_map_of,
    eval_score,
    task_label,
)

__all__ = ["PAPER_TABLE_I", "PAPER_TRAINING", "write_navigation_report"]

# The paper's Table I: unseen map, mean ± std over ten runs.
PAPER_TABLE_I: dict[tuple[str, int], dict[str, tuple[float, float]]] = {
    ("qmix", 4): {"reward": (26.3, 3.1), "steps": (295.0, 23.0), "collision": (1.4, 2.6)},
    ("gdq", 4): {"reward": (30.1, 2.7), "steps": (242.0, 18.0), "collision": (0.8, 1.8)},
    ("qmix", 8): {"reward": (18.2, 3.9), "steps": (361.0, 29.0), "collision": (34.2, 4.1)},
    ("gdq", 8): {"reward": (24.3, 2.8), "steps": (285.0, 22.0), "collision": (17.3, 2.3)},
}
# the paper's GDQ, beside both of ours (the navigation estimator and the paper's)
PAPER_ALGO = {"gdq_paper": "gdq"}
PAPER_TRAINING = (
    "N = 4: GDQ stabilises above ~90 % success in ~1700 epochs (150 min of training), "
    "QMIX reaches ~80 % in the same epochs (190 min); N = 2 comparable; N = 8 GDQ better."
)


def write_navigation_report(
    runs: list[dict[str, Any]],
    dirs: Sequence[Path],
    out: Path,
    options: ReportOptions,
    command: str,
) -> dict[str, Path]:
    """Write the navigation report of finished ``runs`` (each with its ``"task"``) into ``out``.

    Files: ``marl_eval.json``, ``results.csv`` (one row per run), ``summary.csv`` (mean, std,
    IQM and CI per algorithm, task and metric), ``poi.csv`` (probability of improvement of the
    reference algorithm), ``report.md`` (the paper's Table I layout with the paper's numbers
    beside ours, IQM with 95 % stratified bootstrap CIs, probability of improvement, the
    end-of-training table, and where the runs were made), and with ``options.plots``
    ``learning_curves.png`` and ``iqm.png``.

    Returns:
        name -> path of every file written.
    """
    if options.curve_x not in ("frames", "epochs"):
        raise ValueError(f"curve_x={options.curve_x!r}: expected 'frames' or 'epochs'")
    out.mkdir(parents=True, exist_ok=True)
    eval_map = eval_map_of(runs, options.eval_map)
    files: dict[str, Path] = {}
    files["marl_eval.json"] = out / "marl_eval.json"
    files["marl_eval.json"].write_text(json.dumps(marl_eval_json(runs, eval_map), indent=2) + "\n")
    files["results.csv"] = out / "results.csv"
    tables.write_csv(files["results.csv"], tables.results_rows(runs, NAVIGATION))

    t = _Tables(runs, eval_map, options)
    files["summary.csv"] = out / "summary.csv"
    tables.write_csv(files["summary.csv"], t.summary_rows)
    if t.poi_rows:
        files["poi.csv"] = out / "poi.csv"
        tables.write_csv(files["poi.csv"], t.poi_rows)
    if options.plots:
        files["learning_curves.png"] = out / "learning_curves.png"
        plot_curves(runs, t.algos, t.tasks, files["learning_curves.png"], options.curve_x,
                    task_title=lambda task: f"N = {task_label(task)}")  # fmt: skip
        files["iqm.png"] = out / "iqm.png"
        plot_iqm(t.iqms, t.algos, t.tasks, files["iqm.png"], options.reps)

    lines = tables.provenance(dirs, runs, command)
    lines += t.evaluation() + t.table_i() + t.iqm_table() + t.poi_table() + t.training_table()
    lines += [f"![{n[:-4]}]({n})\n" for n in ("learning_curves.png", "iqm.png") if n in files]
    files["report.md"] = out / "report.md"
    names = [f"`{p.name}`" for p in files.values()]
    files["report.md"].write_text("\n".join([*lines, "Files: " + ", ".join(names) + "."]) + "\n")
    return files


@dataclass
class _Tables:
    """The statistics of a navigation report, computed once, and its markdown sections."""

    runs: list[dict[str, Any]]
    eval_map: str
    options: ReportOptions
    algos: list[str] = field(init=False)
    tasks: list[str] = field(init=False)
    n_of: dict[str, int] = field(init=False)

    def __post_init__(self) -> None:
        runs, o = self.runs, self.options
        self.algos = sorted({r["algo"] for r in runs}, key=algo_key)
        ordered = sorted(
            runs, key=lambda r: (r["map"] != "train", r["map"], r["n_robots"], r["task"])
        )
        self.tasks = list(dict.fromkeys(r["task"] for r in ordered))
        self.n_of = {r["task"]: r["n_robots"] for r in runs}
        self.paper_tasks = {r["task"] for r in runs if r["map"] == "train"}
        self.scores = tables.scores_by(runs, self.algos, self.tasks, lambda r: r["task"],
                                (*METRICS, "timeout"), lambda r, k: eval_score(r, self.eval_map, k))  # fmt: skip
        self.iqms, self.summary_rows = tables.iqm_summary(
            self.scores, self.algos, self.tasks, METRICS, o.reps, o.seed,
            lambda t: {"n_robots": self.n_of.get(t, "all"), "eval_map": self.eval_map},
        )  # fmt: skip
        self.ref = o.reference if o.reference in self.algos else self.algos[0]
        poi_metrics = [NAV_METRICS[k] for k in POI_METRICS]
        self.pois, self.poi_rows = tables.poi_summary(self.scores, self.ref, self.algos, self.tasks,
                                               poi_metrics, o.reps, o.seed)  # fmt: skip

    def evaluation(self) -> list[str]:
        ev = self.runs[0].get("evaluation", {})
        return [
            f"- Evaluation: greedy, map `{self.eval_map}`, {ev.get('steps')} steps x "
            f"{ev.get('num_envs')} envs, seed {ev.get('seed')} (the same goal sequence for every "
            "algorithm and seed); metrics per robot epoch, averaged over the N robots.",
            "",
        ]

    def table_i(self) -> list[str]:
        lines = [
            f"## Unseen map `{self.eval_map}` (the layout of the paper's Table I)",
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
        for a in self.algos:
            for t in self.tasks:
                if t not in self.scores[a]:
                    continue
                row, count = [algo_label(a), task_label(t)], 0
                for m in ("reward", "steps", "collision"):
                    mean, std, count = stats.mean_std(self.scores[a][t][m])
                    paper = (PAPER_TABLE_I.get((PAPER_ALGO.get(a, a), self.n_of[t]), {}).get(m)
                             if t in self.paper_tasks else None)  # fmt: skip
                    row += [
                        tables.pm(mean, std, DECIMALS[m]),
                        tables.pm(*paper, DECIMALS[m]) if paper else "—",
                    ]
                mean, std, _ = stats.mean_std(self.scores[a][t]["success"])
                row += [tables.pm(mean, std, 1), f"{count}/{len(self.scores[a][t]['reward'])}"]
                rows.append(row)
        return [*lines, tables.md_table(head, rows), ""]

    def iqm_table(self) -> list[str]:
        o = self.options
        lines = [
            f"## IQM with 95 % stratified bootstrap CIs (rliable, {o.reps} replications, "
            f"seed {o.seed})",
            "",
            "`all`: the IQM over every seed and N (each N a stratum), where every N has as many "
            "finished seeds.",
            "",
        ]
        head = ["Algorithm", "N", *(LABELS[m] for m in METRICS)]
        rows = []
        for a in self.algos:
            for t in [*self.tasks, "all"]:
                if t not in self.iqms[(a, METRICS[0])]:
                    continue
                cells = [tables.ci(*self.iqms[(a, m)].get(t, (math.nan,) * 3), DECIMALS[m])
                         for m in METRICS]  # fmt: skip
                rows.append([algo_label(a), task_label(t), *cells])
        return [*lines, tables.md_table(head, rows), ""]

    def poi_table(self) -> list[str]:
        if not self.pois:
            return []
        ref = algo_label(self.ref)
        lines = [
            f"## Probability of improvement of {ref} (rliable, 95 % CI)",
            "",
            f"P({ref} better than the other) on one seed drawn from each: higher reward, "
            "fewer steps, fewer collisions. 0.5 is a tie.",
            "",
        ]
        head = ["vs", "N", *(LABELS[m] + (" (fewer)" if m in LOWER_IS_BETTER else "")
                              for m in POI_METRICS)]  # fmt: skip
        rows = []
        for other in (a for a in self.algos if a != self.ref):
            for t in self.tasks:
                if t not in self.pois[(other, POI_METRICS[0])]:
                    continue
                cells = [tables.ci(*self.pois[(other, m)].get(t, (math.nan,) * 3), 2)
                         for m in POI_METRICS]  # fmt: skip
                rows.append([algo_label(other), task_label(t), *cells])
        return [*lines, tables.md_table(head, rows), ""]

    def training_table(self) -> list[str]:
        lines = [
            "## Training (each robot's last 100 epochs, at the end of training)",
            "",
            f"Paper: {PAPER_TRAINING}",
            "",
        ]
        head = ["Algorithm", "N", "Success %", "Collisions %", "Reward", "frames",
                "epochs / robot", "train time (s)"]  # fmt: skip
        rows = []
        for a in self.algos:
            for t in self.tasks:
                sel = [r for r in self.runs if r["algo"] == a and r["task"] == t]
                if not sel:
                    continue
                cell = [tables.pm(*stats.mean_std([r["train"].get(k, math.nan) for r in sel])[:2], 1)
                        for k in ("success", "collision", "reward")]  # fmt: skip
                cell += [tables.pm(*stats.mean_std([r.get(k, math.nan) for r in sel])[:2], 0)
                         for k in ("frames", "epochs_per_robot", "train_time_s")]  # fmt: skip
                rows.append([algo_label(a), task_label(t), *cell])
        return [*lines, tables.md_table(head, rows), ""]
