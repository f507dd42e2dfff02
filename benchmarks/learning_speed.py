"""Learning speed on the navigation `train` map, then greedy evaluation on the unseen `test` map.

For each algorithm x robot count x seed, train for a wall-clock budget (the algorithm rows of
``benchmarks/ablation.py``, in the same results folder: one set of runs serves both tables) and
report the time and env steps until the 100-epoch training success first reaches 80 %, the
time to 90 % and 95 % (each with the number of seeds that got there), the peak and final
success, the decline of the 3-minute means, and the unseen-map evaluation (success %, reward,
steps, collision %), mean ± std over seeds.

    python benchmarks/learning_speed.py --algos gdq iql vdn qmix --robots 2 4 --seeds 0 1 2
    python benchmarks/learning_speed.py --report-only

Cost: algorithms x robot counts x seeds runs of ``--budget`` seconds (default 900) plus about
40 s each, two at a time: the default 4 x 2 x 3 = 24 runs are about 3.1 h on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

from torchrl_gdq.bench.curves import collect, pm

ALGOS = ["gdq", "gdq_paper", "iql", "vdn", "qmix"]  # each is its row of benchmarks/ablation.py
ABLATION = Path(__file__).resolve().parent / "ablation.py"


def _reached(runs: list[dict[str, float]], threshold: int) -> list[str]:
    """The mean ± std time to ``threshold`` % over the seeds that reached it, and how many did."""
    hits = sum(math.isfinite(r[f"t{threshold}_s"]) for r in runs)
    return [pm([r[f"t{threshold}_s"] for r in runs], 0), f"{hits}/{len(runs)}"]


def table(summaries: dict[tuple[str, int], list[dict[str, float]]]) -> str:
    """Markdown, one row per algorithm x robot count, mean ± std over seeds."""
    head = ["algo", "N", "seeds", "t80 (s)", "frames to 80 % (k)", "reached 80 %", "t90 (s)",
            "reached 90 %", "t95 (s)", "reached 95 %", "peak %", "final %",
            "decline of 3-min means", "frames (k)", "unseen success %", "unseen reward",
            "unseen steps", "unseen coll. %"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (algo, n), runs in summaries.items():
        t80, reached80 = _reached(runs, 80)
        cells = [algo, str(n), str(len(runs)), t80, pm([r["frames80"] / 1e3 for r in runs], 0),
                 reached80, *_reached(runs, 90), *_reached(runs, 95),
                 *(pm([r[k] for r in runs]) for k in ("peak", "final", "decline")),
                 pm([r["frames"] / 1e3 for r in runs], 0), pm([r["unseen_success"] for r in runs]),
                 pm([r["unseen_reward"] for r in runs]), pm([r["unseen_steps"] for r in runs], 0),
                 pm([r["unseen_collision"] for r in runs])]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        epilog="Cost: each run trains --budget s plus ~40 s, two at a time.",
    )
    p.add_argument("--algos", nargs="+", default=["gdq", "iql", "vdn", "qmix"], choices=ALGOS)
    p.add_argument("--robots", nargs="+", type=int, default=[2, 4])
    p.add_argument("--seeds", nargs="+", type=int, default=None,
                   help="seeds to train (default 0 1 2) and to report (default: every finished one)")  # fmt: skip
    p.add_argument("--budget", type=float, default=900.0, help="training seconds per run")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--results", default="runs/ablation", help="shared with ablation.py")
    p.add_argument("--set", nargs="*", default=[], help="overrides for every run (key=value)")
    p.add_argument("--report-only", action="store_true", help="no training: the table only")
    args = p.parse_args(argv)
    results = Path(args.results)
    if not args.report_only:
        seeds = ["--seeds", *map(str, args.seeds)] if args.seeds else []
        command = [sys.executable, str(ABLATION), "--rows", *args.algos, "--robots",
                   *map(str, args.robots), *seeds, "--budget", str(args.budget), "--marks",
                   str(args.budget), "--workers", str(args.workers), "--results", str(results)]  # fmt: skip
        command += ["--set", *args.set] if args.set else []
        subprocess.run(command, check=True)
    summaries = collect(results, args.algos, args.robots, marks=[args.budget], seeds=args.seeds)
    if not summaries:
        p.error(f"no finished runs of rows {args.algos} at N = {args.robots} under {results}/")
    md = table(summaries)
    (results / "learning_speed.md").write_text(md + "\n")
    (results / "learning_speed.json").write_text(
        json.dumps({f"{r}-n{n}": v for (r, n), v in summaries.items()}, indent=1)
    )
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
