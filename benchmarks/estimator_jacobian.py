"""How GDQ's trained estimator weighs each robot's value: the Jacobian of V_G,i' in the V_j.

Runs each saved run's greedy policy on its training map, collects the robots' state values
``v = [V_1(s) .. V_N(s)]`` of the visited states, and differentiates the estimator's target copy
(the one that enters the robot targets) at every ``v``: ``J_ij = dV_G,i / dV_j``, ``[P, N, N]``.
An estimator that only passes each robot its own value has ``J = I``; weights on the other
robots that average to zero add noise to every robot target. Usage::

    python benchmarks/estimator_jacobian.py runs/ablation15/geodesic/gdq-n4-s0 ...
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from torchrl_gdq.train import builders
from torchrl_gdq.train.evaluate import load_trained


@torch.no_grad()
def visited_values(cfg, qnet, steps: int, num_envs: int) -> torch.Tensor:
    """The online robots' ``V_i(s)`` along a greedy rollout on the training map: ``[P, N, 1]``."""
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, num_envs=num_envs))
    env = builders.make_env(cfg, train=True, seed=2024)
    td = env.rollout(steps, builders.make_policy(qnet, None), break_when_any_done=False)
    return td["agents", "state_value"].reshape(-1, cfg.env.n_robots, 1)


def estimator_jacobian(loss, values: torch.Tensor) -> torch.Tensor:
    """``[P, N, N]`` ``dV_G,i / dV_j`` of the estimator's target copy (online if it has none)."""
    net = loss.global_value_network
    params = loss.target_global_value_network_params
    n = values.shape[-2]

    def v_g(v: torch.Tensor) -> torch.Tensor:
        with params.to_module(net):
            return net.module(v.view(1, n, 1)).reshape(-1)

    return torch.func.vmap(torch.func.jacrev(v_g))(values.squeeze(-1))


def summary(jac: torch.Tensor) -> dict[str, float]:
    """Own weight, the others' weights (absolute and signed) and the row norm, over states."""
    n = jac.shape[-1]
    own = jac.diagonal(dim1=-2, dim2=-1)
    others = jac.masked_select(~torch.eye(n, dtype=torch.bool).expand_as(jac))
    return {
        "own": own.mean().item(),
        "own_std": own.std().item(),
        "others_abs": others.abs().mean().item(),
        "others_signed": others.mean().item(),
        "others_abs_sum": (jac.abs().sum(-1) - own.abs()).mean().item(),
        "row_norm_median": jac.abs().sum(-1).median().item(),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", nargs="+", help="GDQ run folders (or ckpt-* folders)")
    p.add_argument("--steps", type=int, default=200, help="greedy env steps per env")
    p.add_argument("--num-envs", type=int, default=16)
    args = p.parse_args()
    torch.set_num_threads(1)
    print(
        "| run | N | equivariant | states | own weight dV_G,i/dV_i | mean abs weight on another "
        "robot | mean signed weight on another robot | sum of abs weights on the others | "
        "median row norm |\n|---|---|---|---|---|---|---|---|---|"
    )
    for run in args.runs:
        cfg, qnet, loss = load_trained(run)
        if cfg.algo.name != "gdq":
            raise SystemExit(f"{run}: a {cfg.algo.name} run has no estimator; give GDQ runs.")
        values = visited_values(cfg, qnet, args.steps, args.num_envs)
        s = summary(estimator_jacobian(loss, values))
        name = f"{Path(run).parent.name}/{Path(run).name}"
        print(
            f"| {name} | {cfg.env.n_robots} | {cfg.algo.estimator_equivariant} | "
            f"{values.shape[0]} | {s['own']:.3f} ± {s['own_std']:.3f} | {s['others_abs']:.3f} | "
            f"{s['others_signed']:+.3f} | {s['others_abs_sum']:.3f} | {s['row_norm_median']:.3f} |"
        )


if __name__ == "__main__":
    main()
