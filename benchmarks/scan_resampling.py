"""How a real scan's resampling changes a trained policy's actions.

On greedy rollouts of a trained run on the ``train`` and ``test`` maps, every robot's state is
also scanned with Turtlebot3's LDS layout (360 beams, one a degree, cast by the env's own
lidar); :class:`~torchrl_gdq.deploy.ros.ScanAdapter` turns that scan into the 33 rays, and the
policy decides on the result instead of the env's own rays. Reported: the share of robot
decisions whose action differs, and the median and 99th percentile ray error, for each
resampling, a forgotten order reversal, the scanner turned by 0.5 degrees and 1 cm of range
noise.

    python benchmarks/scan_resampling.py RUN_DIR --steps 200 --num-envs 8   # 23 s, 2-core AMD EPYC
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_gdq.deploy import PolicyContract
from torchrl_gdq.deploy.ros import ScanAdapter
from torchrl_gdq.deploy.scanner import TURTLEBOT3_LDS, cast_scan
from torchrl_gdq.envs import decode_lidar
from torchrl_gdq.train import builders
from torchrl_gdq.train.evaluate import load_policy


class _Scan:
    """The fields of a ``LaserScan`` that the adapter reads."""

    def __init__(self, ranges: np.ndarray):
        layout = TURTLEBOT3_LDS
        self.angle_min, self.angle_max = layout.angle_min, layout.angle_max
        self.angle_increment = layout.angle_increment
        self.range_min, self.range_max = layout.range_min, layout.range_max
        self.ranges = ranges


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--num-envs", type=int, default=8)
    args = p.parse_args()
    torch.set_num_threads(1)
    cfg, policy = load_policy(args.run_dir, device="cpu")
    contract = PolicyContract.from_env(builders.make_env(cfg, num_envs=1), robot=0)
    variants = {
        "linear": dict(resampling="linear"),
        "nearest": dict(resampling="nearest"),
        "linear, order reversed": dict(resampling="linear", reverse=True),
        "linear, scanner turned 0.5 deg": dict(resampling="linear", yaw=math.radians(0.5)),
        "linear, 1 cm range noise": dict(resampling="linear", noise=0.01),
    }
    changed = {k: [0, 0] for k in variants}
    errors: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    gen = np.random.default_rng(0)
    for i, name in enumerate(("train", "test")):
        env = builders.make_env(cfg, train=False, map=name, num_envs=args.num_envs, seed=7 + i)
        td = env.rollout(args.steps, policy, break_when_any_done=False)["next"].flatten(0, 1)
        obs = td["agents", "observation"]
        pose = td["agents", "pose"]
        lds = cast_scan(env, pose).reshape(-1, TURTLEBOT3_LDS.samples).numpy()
        reference = policy(TensorDict({("agents", "observation"): obs}, obs.shape[:1]))
        actions = reference["agents", "action"]
        truth = decode_lidar(obs[..., :33], contract.lidar_encoding).reshape(-1, 33).numpy()
        for key, v in variants.items():
            adapter = ScanAdapter(contract, v["resampling"], yaw_offset=v.get("yaw", 0.0))
            rays = []
            for scan in lds:
                ranges = scan + v.get("noise", 0.0) * gen.standard_normal(scan.shape)
                r = adapter.rays(_Scan(ranges.astype(np.float32)))
                rays.append(r[::-1] if v.get("reverse") else r)
            rays = np.stack(rays)
            errors[key].append(np.abs(rays - truth))
            built = obs.clone()
            built[..., :33] = torch.from_numpy(
                contract.observation(rays, 1.0, 0.0)[:, :33].reshape(*obs.shape[:2], 33)
            )
            got = policy(TensorDict({("agents", "observation"): built}, obs.shape[:1]))
            diff = (got["agents", "action"] != actions).any(-1)
            changed[key][0] += int(diff.sum())
            changed[key][1] += diff.numel()
    print(f"{changed['linear'][1]} robot decisions on train and test")
    print("| scan -> rays | actions changed | median ray error (m) | 99th pct (m) |")
    print("|---|---|---|---|")
    for key in variants:
        e = np.concatenate(errors[key])
        share = 100 * changed[key][0] / changed[key][1]
        print(f"| {key} | {share:.1f} % | {np.median(e):.4f} | {np.percentile(e, 99):.3f} |")


if __name__ == "__main__":
    main()
