"""Robot-steps per second of MultiRobotNavEnv against VMAS's ``navigation`` scenario.

Each measurement runs in its own subprocess (so that its peak RSS, ``ru_maxrss``, is its own),
with random actions, after a warm-up. Implementations:

* ``ours-raw``: ``MultiRobotNavEnv.step_raw`` (the batched step, no TensorDicts), eager lidar
  (``compile_lidar=False``);
* ``ours-torchrl``: ``env.rand_action`` + ``env.step_and_maybe_reset`` (what a Collector does:
  TensorDict in and out, per-robot respawns through ``("agents", "_reset")``), eager lidar;
* ``ours-geodesic``: ``step_raw`` with ``progress="geodesic"`` (the progress reward measured
  around the obstacles), eager lidar: its cost against ``ours-raw``;
* ``ours-compiled``: ``step_raw`` with ``compile_lidar=True`` (what ``compile_lidar=None``, the
  default, picks from 2048 robots on CPU); compiling happens in the first reset, excluded from the
  rate and reported as ``reset_s``;
* ``vmas``: ``vmas.make_env("navigation", continuous_actions=False)`` stepped directly;
* ``idle-ours`` / ``idle-vmas``: imports only (the RSS floor of each kind of worker).

Measurements of one configuration are interleaved (ours, VMAS, ours, VMAS, ...) and the median
of the repeats is reported. Usage::

    python benchmarks/env_throughput.py --quick          # a few minutes
    python benchmarks/env_throughput.py                  # the full grid
    python benchmarks/env_throughput.py --only 1024x8 --repeats 5 --threads 1,2
    python benchmarks/env_throughput.py --only 16x4 --impls ours-raw,ours-geodesic --threads 1 \
        --compiled-for --repeats 5

Cost: about 3 min with ``--quick`` (1, 256 and 1024 envs x 8 robots), about 14 min for the
grid at 2 threads with the compiled lidar at 256-4096 x 8 (compiling adds up to 20 s each).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

IMPLS = ("ours-raw", "ours-torchrl", "ours-geodesic", "ours-compiled", "vmas")


def worker(
    impl: str, num_envs: int, n_robots: int, threads: int, seconds: float, map_name: str
) -> dict:
    import resource

    import torch

    torch.set_num_threads(threads)
    B, N = num_envs, n_robots
    gen = torch.Generator().manual_seed(0)
    info: dict = {}
    if impl.startswith("idle"):  # the RSS floor: imports only
        if impl == "idle-ours":
            import torchrl_gdq.envs  # noqa: F401
        else:
            import vmas  # noqa: F401
        step = None
    elif impl.startswith("ours"):
        from torchrl_gdq.envs import MultiRobotNavEnv

        t0 = time.perf_counter()
        env = MultiRobotNavEnv(
            num_envs=B,
            n_robots=N,
            map=map_name,
            seed=0,
            compile_lidar=impl == "ours-compiled",
            progress="geodesic" if impl == "ours-geodesic" else "euclidean",
        )
        td = env.reset()
        info["reset_s"] = time.perf_counter() - t0  # construction + first reset (+ compiling)
        if impl == "ours-torchrl":
            state = {"td": td}

            def step():
                t = env.rand_action(state["td"])
                _, state["td"] = env.step_and_maybe_reset(t)

        else:

            def step():
                a = torch.randint(0, 5, (B, N, 2), generator=gen)
                env.step_raw(a[..., 0], a[..., 1])

    elif impl == "vmas":
        import vmas

        env = vmas.make_env(
            "navigation", num_envs=B, n_agents=N, continuous_actions=False, device="cpu", seed=0
        )
        env.reset()
        n_act = [s.n for s in env.action_space]

        def step():
            env.step([torch.randint(0, n, (B,), generator=gen) for n in n_act])

    else:
        raise ValueError(impl)
    rates = []
    if step is not None:
        for _ in range(3):  # warm-up
            step()
        # three timed chunks of about seconds / 3 each
        t0 = time.perf_counter()
        step()
        per = max(time.perf_counter() - t0, 1e-6)
        n = max(1, int(seconds / 3 / per))
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(n):
                step()
            dt = time.perf_counter() - t0
            rates.append(B * N * n / dt)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "rate": statistics.median(rates) if rates else None,
        "rates": rates,
        "rss_mb": rss_mb,
        **info,
    }


def run(impl, B, N, threads, seconds, map_name):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        impl,
        "--num-envs",
        str(B),
        "--n-robots",
        str(N),
        "--threads",
        str(threads),
        "--seconds",
        str(seconds),
        "--map",
        map_name,
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(f"{impl} {B}x{N} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def fmt_rate(r):
    if r is None:
        return "-"
    return f"{r / 1e3:,.0f}k" if r >= 1e4 else f"{r / 1e3:.2g}k"


def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--quick", action="store_true", help="a small grid, short timings")
    p.add_argument("--num-envs", type=int, nargs="*", default=None)
    p.add_argument("--n-robots", type=int, nargs="*", default=None)
    p.add_argument("--only", nargs="*", default=None, help="configurations as BxN, e.g. 1024x8")
    p.add_argument("--impls", default="ours-raw,ours-torchrl,vmas", help=f"comma list of {IMPLS}")
    p.add_argument(
        "--compiled-for",
        nargs="*",
        default=["1024x8"],
        help="configs also measured with compile_lidar",
    )
    p.add_argument(
        "--threads", default=None, help="comma list of torch thread counts (default: all cores)"
    )
    p.add_argument(
        "--repeats", type=int, default=None, help="interleaved repeats per configuration"
    )
    p.add_argument("--seconds", type=float, default=None, help="timed seconds per measurement")
    p.add_argument("--map", default="train")
    p.add_argument("--json", default=None, help="write all results here")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker:
        threads = int(a.threads or 1)
        res = worker(a.worker, a.num_envs[0], a.n_robots[0], threads, a.seconds or 2.0, a.map)
        print(json.dumps(res))
        return
    if a.only:
        configs = [tuple(int(x) for x in c.lower().split("x")) for c in a.only]
    else:
        envs = a.num_envs or ([1, 256, 1024] if a.quick else [1, 32, 256, 1024, 4096])
        robots = a.n_robots or ([8] if a.quick else [2, 4, 8])
        configs = [(b, n) for b in envs for n in robots]
    thread_list = [int(t) for t in (a.threads or str(os.cpu_count() or 1)).split(",")]
    repeats = a.repeats or (2 if a.quick else 3)
    seconds = a.seconds or (1.0 if a.quick else 2.0)
    impls = a.impls.split(",")
    compiled_for = {tuple(int(x) for x in c.lower().split("x")) for c in a.compiled_for or []}
    results = []
    idle = {k: run(k, 1, 1, 1, 0.1, a.map)["rss_mb"] for k in ("idle-ours", "idle-vmas")}
    print(
        f"# machine: {os.cpu_count()} CPUs; RSS of a worker that only imports: ours {idle['idle-ours']:.0f} MB, "
        f"vmas {idle['idle-vmas']:.0f} MB"
    )
    header = (
        "| threads | num_envs x robots | "
        + " | ".join(impls + (["ours-compiled"] if compiled_for else []))
        + " | ours-raw / vmas | peak RSS ours-raw / vmas (MB) |"
    )
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for threads in thread_list:
        for B, N in configs:
            names = list(impls) + (["ours-compiled"] if (B, N) in compiled_for else [])
            got = {k: [] for k in names}
            for _ in range(repeats):
                for k in names:  # interleaved: ours, vmas, ours, vmas ...
                    got[k].append(run(k, B, N, threads, seconds, a.map))
            row = {"threads": threads, "num_envs": B, "n_robots": N}
            cells = []
            for k in names:
                rates = [g["rate"] for g in got[k]]
                row[k] = {
                    "median": statistics.median(rates),
                    "all": rates,
                    "rss_mb": max(g["rss_mb"] for g in got[k]),
                    **(
                        {"reset_s": statistics.median(g["reset_s"] for g in got[k])}
                        if k.startswith("ours")
                        else {}
                    ),
                }
                cells.append(fmt_rate(row[k]["median"]))
            if compiled_for and "ours-compiled" not in names:
                cells.append("")
            ratio = (
                row["ours-raw"]["median"] / row["vmas"]["median"]
                if "vmas" in row and "ours-raw" in row
                else float("nan")
            )
            mem = f"{row.get('ours-raw', {}).get('rss_mb', float('nan')):.0f} / {row.get('vmas', {}).get('rss_mb', float('nan')):.0f}"
            print(
                f"| {threads} | {B} x {N} | " + " | ".join(cells) + f" | {ratio:.1f}x | {mem} |",
                flush=True,
            )
            results.append(row)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"idle_rss_mb": idle, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
