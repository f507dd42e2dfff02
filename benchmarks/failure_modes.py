"""How a trained policy's epochs end, and where its collisions come from.

Runs a saved run's greedy policy (or, with ``--eps``, the epsilon-greedy one it trained with) on
a map and sorts every epoch end: success, timeout, a collision with a wall or obstacle, or a
collision with another robot. It also splits the epochs by whether the goal was in sight:
whether the robot's body could drive straight from the epoch's start to its goal without
touching an obstacle (other robots aside), or had to go around one. For each collision it also
records the linear-velocity action of the crashing step and the bearing of the shortest lidar
ray just before it (left, ahead, right), which tells head-on crashes from side swipes. Usage::

    python benchmarks/failure_modes.py runs/gdq-n4-s0-... --map train
    python benchmarks/failure_modes.py RUN --map test --eps 0.05 --steps 2000 --json out.json
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_gdq.envs.navigation import (
    LIDAR_ENCODINGS,
    N_RAYS,
    ROBOT_RADIUS,
    MultiRobotNavEnv,
    decode_lidar,
)
from torchrl_gdq.train import builders
from torchrl_gdq.train.evaluate import load_policy

# a robot within radius + 1 cm of an obstacle (or 2 radii + 1 cm of a robot) touched it
TOUCH = 0.01
STALL_STEPS = 100  # a timed-out robot that moved < 5 cm in its last 100 steps stalled
PATH_SAMPLES = 64  # points along a start-goal line checked for the goal being in sight


def goal_in_sight(env: MultiRobotNavEnv, start: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """``[P]`` bool: a robot's body fits all along the straight line from ``start`` to ``goal``
    (``[P, 2]``): the walls and obstacles (not the robots) keep ``ROBOT_RADIUS`` from it."""
    return env.scene.segment_clearance(start, goal, PATH_SAMPLES) >= ROBOT_RADIUS


def bearing(ray: int) -> str:
    """``"left"`` (+120..+45 deg), ``"ahead"`` (+37.5..-37.5 deg) or ``"right"``."""
    return "left" if ray < 10 else ("ahead" if ray <= 22 else "right")


@torch.no_grad()
def count_failures(
    env: MultiRobotNavEnv, policy, steps: int, eps: float = 0.0, seed: int = 0
) -> dict:
    """Epoch ends of ``policy`` on ``env`` (from its current state) over ``steps`` env steps.

    Args:
        env: a navigation env (already reset or placed).
        policy: reads ``("agents", "observation")`` ``[B, N, 35]`` (or the env's
            ``("agents", "observation_history")``), writes ``("agents", "action")`` ``[B, N, 2]``.
        eps: probability of a uniformly random action per branch (per joint action with the
            env's ``flat_actions``).

    Returns:
        ``epochs`` and the percentages of ``success``, ``timeout``, ``static`` and ``robot``
        collisions; ``in_sight`` and ``behind``: the same for the epochs whose goal was (not)
        in sight from their start (:func:`goal_in_sight`); ``collisions``: counts by
        ``"<bearing>, fast|slow"`` (fast: linear action 0.15 or 0.2 m/s) of the shortest lidar
        ray before the crash; ``stalled``: the % of timeouts whose robot moved less than 5 cm
        in its last 100 steps; ``stopped``: the % of the timed-out epochs' steps with linear
        action 0.
    """
    gen = torch.Generator().manual_seed(seed)
    choices = 25 if env.flat_actions else 5
    by_sight = {True: collections.Counter(), False: collections.Counter()}
    crashes = collections.Counter()
    past = collections.deque([env.pos.clone()], maxlen=STALL_STEPS + 1)
    stops = torch.zeros(env.num_envs, env.n_robots, device=env.device)
    stalled, stopped = [], []
    for _ in range(steps):
        obs = env.obs.clone()
        start, goal = env.epoch_start[..., :2].clone(), env.goal.clone()
        td = TensorDict({("agents", "observation"): obs}, [env.num_envs])
        if env.hist is not None:  # a windowed (stacked or recurrent) policy reads the history
            td["agents", "observation_history"] = env.hist.clone()
        action = policy(td)["agents", "action"]
        if eps > 0:
            explore = (torch.rand(action.shape, generator=gen) < eps).to(action.device)
            random = torch.randint(0, choices, action.shape, generator=gen).to(action.device)
            action = torch.where(explore, random, action)
        ang, lin = env._decode(action)
        info = env.step_raw(ang, lin)["info"]
        stops += lin == 0
        ended = (info["success"] | info["collision"] | info["timeout"]).squeeze(-1)
        outcome = {}
        for name in ("success", "timeout"):
            for b, i in info[name].squeeze(-1).nonzero().tolist():
                outcome[b, i] = name
        for b, i in info["timeout"].squeeze(-1).nonzero().tolist():
            stalled.append(float((env.pos[b, i] - past[0][b, i]).norm()) < 0.05)
            stopped.append(float(stops[b, i]) / env.epoch_timeout)
        for b, i in info["collision"].squeeze(-1).nonzero().tolist():
            pos = env.pos[b, i]
            others = (env.pos[b] - pos).norm(dim=-1)
            others[i] = float("inf")
            by_robot = float(others.min()) < 2 * ROBOT_RADIUS + TOUCH
            by_static = float(env.scene.clearance(pos.view(1, 1, 2))) < ROBOT_RADIUS + TOUCH
            outcome[b, i] = "static" if by_static or not by_robot else "robot"
            ranges = decode_lidar(obs[b, i, :N_RAYS], env.lidar_encoding)
            speed = "fast" if int(lin[b, i]) >= 3 else "slow"
            crashes[f"{bearing(int(ranges.argmin()))}, {speed}"] += 1
        if outcome:
            b, i = torch.tensor(list(outcome), device=env.device).unbind(-1)
            sight = goal_in_sight(env, start[b, i], goal[b, i]).tolist()
            for key, seen in zip(outcome, sight, strict=True):
                by_sight[seen][outcome[key]] += 1
        stops[ended] = 0
        past.append(env.pos.clone())
    out = _shares(by_sight[True] + by_sight[False])
    out["in_sight"], out["behind"] = _shares(by_sight[True]), _shares(by_sight[False])
    out["collisions"] = dict(crashes.most_common())
    out["stalled"] = 100.0 * sum(stalled) / max(len(stalled), 1)
    out["stopped"] = 100.0 * sum(stopped) / max(len(stopped), 1)
    return out


def _shares(ends: collections.Counter) -> dict:
    """``epochs`` and the % of each way an epoch ends."""
    total = sum(ends.values())
    return {
        "epochs": total,
        **{k: 100.0 * ends[k] / max(total, 1) for k in ("success", "timeout", "static", "robot")},
    }


def failure_modes(
    run: str | Path,
    map: str = "train",
    steps: int = 1500,
    num_envs: int = 32,
    eps: float = 0.0,
    lidar_encoding: str | None = None,
) -> dict:
    """:func:`count_failures` of a saved run's greedy policy on ``map`` (``num_envs`` rooms,
    seed 2024); ``lidar_encoding`` overrides the run's (for runs saved without the key)."""
    cfg, policy = load_policy(run)
    cfg.env.map, cfg.env.num_envs = map, num_envs
    cfg.env.lidar_encoding = lidar_encoding or cfg.env.lidar_encoding
    env = builders.make_env(cfg, train=True, seed=2024)
    env.reset()
    return {"run": str(run), "map": map, "eps": eps, **count_failures(env, policy, steps, eps)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (or ckpt-* folders)")
    p.add_argument("--map", default="train")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--eps", type=float, default=0.0, help="random action per branch (0: greedy)")
    p.add_argument("--lidar-encoding", choices=LIDAR_ENCODINGS, help="default: the run's")
    p.add_argument("--json", type=Path, help="also write the results here")
    args = p.parse_args()
    torch.set_num_threads(1)
    results = []
    print(
        "| run | epochs | success % | timeout % | stalled timeouts % | lin=0 in timeouts % "
        "| wall/obstacle coll. % | robot coll. % | goal in sight: epochs, success % "
        "| goal behind an obstacle: epochs, success %, timeout % | collisions by bearing, speed |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        r = failure_modes(run, args.map, args.steps, args.num_envs, args.eps, args.lidar_encoding)
        results.append(r)
        where = ", ".join(f"{k}: {v}" for k, v in r["collisions"].items())
        print(
            f"| {Path(run).name} | {r['epochs']} | {r['success']:.1f} | {r['timeout']:.1f} | "
            f"{r['stalled']:.0f} | {r['stopped']:.0f} | {r['static']:.1f} | {r['robot']:.1f} | "
            f"{r['in_sight']['epochs']}, {r['in_sight']['success']:.1f} | "
            f"{r['behind']['epochs']}, {r['behind']['success']:.1f}, {r['behind']['timeout']:.1f} | "
            f"{where} |"
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
