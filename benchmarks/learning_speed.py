"""Learning speed on the navigation `train` map, then greedy evaluation on the unseen `test` map.

For each algorithm x robot count x seed, train for a wall-clock budget and report the time and
env steps until the 100-epoch success rate first reaches 80 % and 90 %, the peak and final
success, and the unseen-map evaluation (success %, reward, steps, collision %). Runs go two at a
time by default (one torch thread each, one per core).

    python benchmarks/learning_speed.py --algos gdq iql vdn qmix --robots 2 4 --seeds 0 1 2 \
        --budget 900 --out docs/results/learning_speed

Any config override can follow ``--set`` (e.g. ``--set optim.lr=1e-3``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path


def _first_reach(history: list[dict], threshold: float) -> tuple[float, float]:
    """(seconds, frames) when ``train/success`` first reaches ``threshold`` (nan: never)."""
    for row in history:
        if row.get("train/success", -1.0) >= threshold:
            return row["time_s"], row["frames"]
    return math.nan, math.nan


def run_one(algo: str, n_robots: int, seed: int, budget: float, out: str, extra: list[str]):
    """Train one configuration in its own process and summarise it."""
    os.environ.setdefault("WANDB_MODE", "offline")
    import torch

    from torchrl_gdq.train import Trainer, evaluate_checkpoint, load_config

    torch.set_num_threads(1)
    name = f"{algo}-n{n_robots}-s{seed}"
    run_dir = Path(out) / name
    overrides = [
        f"algo={algo}",
        f"env.n_robots={n_robots}",
        f"seed={seed}",
        f"time_budget_s={budget}",
        "total_frames=100000000",
        "logging.progress=false",
        "eval.interval_frames=0",
        "eval.gif=false",
        "checkpoint.interval_frames=0",
        *extra,
    ]
    cfg = load_config(overrides=overrides)
    trainer = Trainer(cfg, run_dir)
    trainer.train()
    hist = trainer.history
    success = [r["train/success"] for r in hist if math.isfinite(r.get("train/success", math.nan))]
    t80, f80 = _first_reach(hist, 80.0)
    t90, f90 = _first_reach(hist, 90.0)
    peak = max(success) if success else math.nan
    final = success[-1] if success else math.nan
    unseen = evaluate_checkpoint(run_dir, map="test", steps=1000, num_envs=8, seed=12345)
    result = {
        "algo": algo,
        "n_robots": n_robots,
        "seed": seed,
        "budget_s": budget,
        "frames": trainer.frames,
        "fps": trainer.frames / max(trainer.train_time, 1e-9),
        "t80_s": t80,
        "frames80": f80,
        "t90_s": t90,
        "frames90": f90,
        "peak_success": peak,
        "final_success": final,
        "drop_after_peak": peak - final,
        "unseen": unseen,
        "overrides": overrides,
    }
    (run_dir / "result.json").write_text(json.dumps(result, indent=2))
    return result


def _fmt(values: list[float], digits: int = 1) -> str:
    vals = [v for v in values if math.isfinite(v)]
    if not vals:
        return "-"
    if len(vals) == 1:
        return f"{vals[0]:.{digits}f}"
    return f"{statistics.mean(vals):.{digits}f} ± {statistics.stdev(vals):.{digits}f}"


def table(results: list[dict]) -> str:
    """Markdown: one row per algorithm x robot count, mean ± std over seeds."""
    lines = [
        "| algo | N | seeds | t80 (s) | t90 (s) | reached 90 % | peak % | final % | "
        "unseen success % | unseen reward | unseen steps | unseen coll. % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["algo"], r["n_robots"]) for r in results})
    for algo, n in keys:
        rs = [r for r in results if r["algo"] == algo and r["n_robots"] == n]
        reached = sum(math.isfinite(r["t90_s"]) for r in rs)
        u = [r["unseen"] for r in rs]
        lines.append(
            f"| {algo} | {n} | {len(rs)} | {_fmt([r['t80_s'] for r in rs], 0)} | "
            f"{_fmt([r['t90_s'] for r in rs], 0)} | {reached}/{len(rs)} | "
            f"{_fmt([r['peak_success'] for r in rs])} | {_fmt([r['final_success'] for r in rs])} | "
            f"{_fmt([x['success'] for x in u])} | {_fmt([x['reward'] for x in u])} | "
            f"{_fmt([x['steps'] for x in u], 0)} | {_fmt([x['collision'] for x in u])} |"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algos", nargs="+", default=["gdq", "iql", "vdn", "qmix"])
    p.add_argument("--robots", nargs="+", type=int, default=[2, 4])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--budget", type=float, default=900.0, help="seconds of training per run")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="runs/learning_speed")
    p.add_argument("--set", nargs="*", default=[], help="extra config overrides")
    args = p.parse_args()
    jobs = [(a, n, s) for n in args.robots for s in args.seeds for a in args.algos]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        futures = [
            pool.submit(run_one, a, n, s, args.budget, args.out, args.set) for a, n, s in jobs
        ]
        results = [f.result() for f in futures]
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "results.json").write_text(json.dumps(results, indent=2))
    md = table(results)
    (Path(args.out) / "table.md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    main()
