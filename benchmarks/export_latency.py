"""Latency of one decision of an exported policy against the torch policy, on one CPU core.

For a team of 1 and of 8 robots (the default network: 2 x 128 ReLU core, 64-unit streams), one
decision is one call on one observation ``[1, N, 35]``: the torch greedy policy
(``TensorDictSequential`` of the Q-module and the branch argmax, what training and
``torchrl-gdq eval`` run), the ONNX file in onnxruntime and the TorchScript file. The
backends are timed in turns (A B C A B C ...), each turn ``--calls`` calls, and the median
per call over ``--rounds`` turns is reported.

    python benchmarks/export_latency.py --rounds 15 --calls 200   # 32 s on a 2-core AMD EPYC
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_gdq.deploy import ExportedPolicy, export_policy
from torchrl_gdq.train import builders, load_config
from torchrl_gdq.train.checkpoint import save_checkpoint
from torchrl_gdq.train.config import config_to_dict


def make_run(folder: Path, n_robots: int) -> tuple[Path, object]:
    """A run folder holding an IQL checkpoint of ``n_robots`` robots (the agent network of
    every algorithm); returns it and the torch greedy policy."""
    cfg = load_config(overrides=["algo=iql", f"env.n_robots={n_robots}", "eval.num_envs=1"])
    env = builders.make_env(cfg, train=False)
    qnet = builders.make_qnet(cfg, env)
    loss, _ = builders.make_loss(cfg, qnet, env)
    state = {"format": 1, "config": config_to_dict(cfg), "loss_module": loss.state_dict()}
    save_checkpoint(folder, "ckpt-0000000000", state)
    return folder, builders.make_policy(qnet, None)


def per_call_us(fn, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--calls", type=int, default=200)
    p.add_argument("--robots", type=int, nargs="+", default=[1, 8])
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.robots:
            run, policy = make_run(Path(tmp) / f"n{n}", n)
            obs = torch.rand(1, n, 35)
            td = TensorDict({("agents", "observation"): obs}, [1])
            onnx = ExportedPolicy(export_policy(run, "onnx"), threads=1)
            script = ExportedPolicy(export_policy(run, "torchscript"), threads=1)
            x = obs.numpy()
            assert np.array_equal(onnx(x)[0], policy(td.clone())["agents", "action"].numpy())

            @torch.no_grad()
            def torch_policy(td=td, policy=policy):
                return policy(td.clone())

            backends = {
                "torch policy": torch_policy,
                "onnxruntime": lambda f=onnx, x=x: f(x),
                "torchscript": lambda f=script, x=x: f(x),
            }
            times: dict[str, list[float]] = {k: [] for k in backends}
            for fn in backends.values():
                per_call_us(fn, args.calls)  # warm-up
            for _ in range(args.rounds):
                for name, fn in backends.items():
                    times[name].append(per_call_us(fn, args.calls))
            for name, values in times.items():
                rows.append((n, name, statistics.median(values)))
    print("| robots | backend | median us per decision |")
    print("|---|---|---|")
    for n, name, us in rows:
        print(f"| {n} | {name} | {us:.1f} |")


if __name__ == "__main__":
    main()
