"""Learning speed on the navigation `train` map, then greedy evaluation on the unseen `test` map.

For each algorithm x robot count x seed, train for a wall-clock budget and report the time and
env steps until the 100-epoch training success first reaches 80 %, the time to 90 % and 95 %
(each with the number of seeds that got there), the peak and final success, the drop after the
peak (peak - final), the decline of the 3-minute means (the best against the last: a sustained
decline, not the window's noise), and the unseen-map evaluation (success %, reward, steps,
collision %), mean ± std over seeds. The runs are the algorithm rows of
``benchmarks/ablation.py`` in the same results folder, so one sweep serves both tables;
finished runs are skipped, killed ones resumed. ``--protocol`` picks the rows: ``defaults``
(every algorithm with today's defaults), ``paper`` (the paper's reading, the defaults until
session 12: straight-line progress, every branch fitted, the MLP estimator) or
``paper-geodesic`` (that with the progress measured around obstacles).

    python benchmarks/learning_speed.py --algos gdq iql vdn qmix --robots 2 4 --seeds 0 1 2 \\
        --budget 900
    python benchmarks/learning_speed.py --report-only
    python benchmarks/learning_speed.py --protocol paper-geodesic --report-only
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from ablation import DECLINE_HEAD, SEEDS_HELP, collect, pm, run_rows

# protocol -> algorithm -> its ablation row
ROWS_OF = {
    "defaults": {
        "gdq": "defaults",
        "iql": "iql-mean-geodesic",  # the baselines' rows with today's defaults
        "vdn": "vdn-geodesic",
        "qmix": "qmix-geodesic",
    },
    "paper": {"gdq": "paper", "iql": "iql", "vdn": "vdn", "qmix": "qmix"},
    "paper-geodesic": {algo: f"{algo}-geodesic" for algo in ("iql", "vdn", "qmix")}
    | {"gdq": "geodesic"},
}


def _reached(runs: list[dict[str, float]], threshold: int) -> list[str]:
    """The mean ± std time to ``threshold`` % over the seeds that reached it, and how many did."""
    hits = sum(math.isfinite(r[f"t{threshold}_s"]) for r in runs)
    return [pm([r[f"t{threshold}_s"] for r in runs], 0), f"{hits}/{len(runs)}"]


def table(summaries: dict[tuple[str, int], list[dict[str, float]]]) -> str:
    """Markdown, one row per algorithm x robot count, mean ± std over seeds."""
    head = ["algo", "N", "seeds", "t80 (s)", "frames to 80 % (k)", "reached 80 %", "t90 (s)",
            "reached 90 %", "t95 (s)", "reached 95 %", "peak %", "final %", "drop after peak", DECLINE_HEAD, "frames (k)",
            "unseen success %", "unseen reward", "unseen steps", "unseen coll. %"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    algo_of = {row: algo for rows in ROWS_OF.values() for algo, row in rows.items()}
    for (row, n), runs in summaries.items():
        t80, reached80 = _reached(runs, 80)
        cells = [algo_of[row], str(n), str(len(runs)), t80,
                 pm([r["frames80"] / 1e3 for r in runs], 0), reached80, *_reached(runs, 90),
                 *_reached(runs, 95), pm([r["peak"] for r in runs]),
                 pm([r["final"] for r in runs]), pm([r["drop"] for r in runs]),
                 pm([r["decline"] for r in runs]),
                 pm([r["frames"] / 1e3 for r in runs], 0), pm([r["unseen_success"] for r in runs]),
                 pm([r["unseen_reward"] for r in runs]), pm([r["unseen_steps"] for r in runs], 0),
                 pm([r["unseen_collision"] for r in runs])]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algos", nargs="+", default=["gdq", "iql", "vdn", "qmix"],
                   choices=["gdq", "iql", "vdn", "qmix"])  # fmt: skip
    p.add_argument("--robots", nargs="+", type=int, default=[2, 4])
    p.add_argument("--seeds", nargs="+", type=int, default=None, help=SEEDS_HELP)
    p.add_argument("--budget", type=float, default=900.0, help="training seconds per run")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--results", default="runs/ablation", help="shared with ablation.py")
    p.add_argument("--set", nargs="*", default=[], help="extra config overrides (key=value)")
    p.add_argument("--protocol", choices=list(ROWS_OF), default="defaults",
                   help="which ablation rows: today's defaults, or the paper's reading")  # fmt: skip
    p.add_argument("--report-only", action="store_true", help="no training: the table only")
    args = p.parse_args(argv)
    rows = [ROWS_OF[args.protocol][a] for a in args.algos]
    results = Path(args.results)
    if not args.report_only:
        run_rows(rows, args.robots, args.seeds, args.budget, results, args.workers, args.set)
    summaries = collect(results, rows, args.robots, marks=[args.budget], seeds=args.seeds)
    if not summaries:
        p.error(f"no finished runs of rows {rows} at N = {args.robots} under {results}/")
    md = table(summaries)
    stem = "learning_speed" + ("" if args.protocol == "defaults" else f"_{args.protocol}")
    (results / f"{stem}.md").write_text(md + "\n")
    (results / f"{stem}.json").write_text(
        json.dumps({f"{r}-n{n}": v for (r, n), v in summaries.items()}, indent=1)
    )
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
