"""The observation/action contract of a trained navigation policy on a robot.

Input, per robot and control step (50 ms): the 35-d observation

* ``[0:33]``: lidar ray ``k`` (``k = 0..32``) at ``+120 - 7.5 k`` degrees from the robot's
  heading (counter-clockwise positive: left to right, sweeping clockwise), the range in metres
  from the robot's centre clipped to 0.12-3.5 m and encoded as in training (``inverse``:
  ``0.12 / r``);
* ``[33]``: the goal's distance (m) divided by the training room's diagonal;
* ``[34]``: the goal's bearing in the robot's frame (rad, counter-clockwise positive, in
  ``[-pi, pi)``) divided by pi.

A windowed core (``model.core=stack`` or ``lstm``) reads the last ``W`` observations, oldest
first, restarted (every frame the first observation) at each new goal:
:class:`~torchrl_gdq.deploy.window.ObservationWindow`.

Output: two branch indices, angular then linear, and the velocities they mean, linear (m/s)
then angular (rad/s, counter-clockwise positive). :class:`PolicyContract` holds the numbers
and travels inside every exported file.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from torchrl_gdq.envs import encode_lidar

__all__ = ["PolicyContract", "CONTROL_PERIOD_S"]

CONTROL_PERIOD_S = 0.05


@dataclass(frozen=True)
class PolicyContract:
    """What an exported policy reads and what its outputs mean.

    Attributes:
        n_robots: robots of the exported file (1 for a single robot's policy).
        robot: the training robot whose weights a single-robot file holds (``None``: the team).
        ray_angles_deg: ``[33]`` ray directions, degrees from the heading, counter-clockwise.
        min_range, max_range: the lidar's clipping range (m).
        lidar_encoding: ``"range"``, ``"inverse"`` or ``"log"`` (:func:`~torchrl_gdq.envs.encode_lidar`).
        goal_distance_scale: the room diagonal (m) the goal distance is divided by.
        angular_velocities: rad/s of each angular branch index.
        linear_velocities: m/s of each linear branch index.
        flat_actions: one branch of ``ang * 5 + lin`` instead of two.
        window: observations per decision (1; ``W`` for a windowed core).
        core: ``"mlp"``, ``"stack"`` or ``"lstm"``.
        control_period_s: seconds per decision.
        goal_tolerance: a goal this close (m) is reached.

    Examples:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> c = PolicyContract.from_env(MultiRobotNavEnv(n_robots=2, lidar_encoding="inverse"))
        >>> c.ray_angles_deg[0], c.ray_angles_deg[-1], c.observation_dim
        (120.0, -120.0, 35)
        >>> obs = c.observation(np.full(33, 0.24), goal_distance=1.0, goal_heading=math.pi / 2)
        >>> obs.shape, float(obs[0]), round(float(obs[34]), 3)
        ((35,), 0.5, 0.5)
        >>> c.velocities(np.array([4, 2])).round(4)  # 90 deg/s to the left at 0.1 m/s
        array([0.1   , 1.5708], dtype=float32)
        >>> PolicyContract.from_json(c.to_json()) == c
        True
    """

    n_robots: int
    ray_angles_deg: tuple[float, ...]
    min_range: float
    max_range: float
    lidar_encoding: str
    goal_distance_scale: float
    angular_velocities: tuple[float, ...]
    linear_velocities: tuple[float, ...]
    flat_actions: bool = False
    window: int = 1
    core: str = "mlp"
    robot: int | None = None
    control_period_s: float = CONTROL_PERIOD_S
    goal_tolerance: float = 0.10

    @classmethod
    def from_env(cls, env: Any, *, core: str = "mlp", window: int = 1, robot: int | None = None):
        """The contract of a policy trained on ``env`` (a ``MultiRobotNavEnv``)."""
        from torchrl_gdq.envs.lidar import MAX_RANGE, MIN_RANGE

        angles = env.lidar.angles
        return cls(
            n_robots=1 if robot is not None else env.n_robots,
            ray_angles_deg=tuple(round(math.degrees(float(a)), 4) for a in angles),
            min_range=MIN_RANGE,
            max_range=MAX_RANGE,
            lidar_encoding=env.lidar_encoding,
            goal_distance_scale=float(env.diagonal),
            angular_velocities=tuple(float(w) for w in env.angular_velocities),
            linear_velocities=tuple(float(v) for v in env.linear_velocities),
            flat_actions=bool(env.flat_actions),
            window=int(window),
            core=core,
            robot=robot,
            goal_tolerance=float(env.goal_tolerance),
        )

    @property
    def n_rays(self) -> int:
        """Lidar rays per observation (33)."""
        return len(self.ray_angles_deg)

    @property
    def observation_dim(self) -> int:
        """Features per observation (35): the rays, the goal distance and its heading."""
        return self.n_rays + 2

    @property
    def input_shape(self) -> tuple[str | int, ...]:
        """The exported file's input: ``[B, (N,) (W,) 35]``, ``N`` for a team file."""
        shape: list[str | int] = ["B"]
        if self.robot is None:
            shape.append(self.n_robots)
        if self.core != "mlp":
            shape.append(self.window)
        return (*shape, self.observation_dim)

    def observation(self, ranges: Any, goal_distance: Any, goal_heading: Any) -> np.ndarray:
        """The observation ``[..., 35]`` float32 from ranges ``[..., 33]`` (m, in ray order),
        the goal distance (m) and its heading (rad, counter-clockwise from the robot's heading)."""
        r = torch.as_tensor(np.asarray(ranges, dtype=np.float32))
        if r.shape[-1] != self.n_rays:
            raise ValueError(
                f"ranges have {r.shape[-1]} entries in the last dimension: expected "
                f"{self.n_rays}, one per ray at {self.ray_angles_deg[0]}..{self.ray_angles_deg[-1]} degrees"
            )
        lidar = encode_lidar(r.clone(), self.lidar_encoding).numpy()
        dist = np.asarray(goal_distance, dtype=np.float32) / self.goal_distance_scale
        heading = np.asarray(goal_heading, dtype=np.float64)
        heading = (np.remainder(heading + math.pi, 2 * math.pi) - math.pi) / math.pi
        tail = np.stack(np.broadcast_arrays(dist, heading.astype(np.float32)), -1)
        tail = np.broadcast_to(tail, (*lidar.shape[:-1], 2))
        return np.concatenate((lidar, tail), -1).astype(np.float32)

    def velocities(self, action: Any) -> np.ndarray:
        """``[..., 2]`` float32 (linear m/s, angular rad/s) of branch indices ``[..., D]``."""
        a = np.asarray(action, dtype=np.int64)
        if self.flat_actions:
            ang, lin = (
                a[..., 0] // len(self.linear_velocities),
                a[..., 0] % len(self.linear_velocities),
            )
        else:
            ang, lin = a[..., 0], a[..., 1]
        v = np.asarray(self.linear_velocities, dtype=np.float32)[lin]
        w = np.asarray(self.angular_velocities, dtype=np.float32)[ang]
        return np.stack((v, w), -1)

    def action_table(self) -> list[dict[str, float | int]]:
        """Every action: its branch indices and velocities (m/s, rad/s)."""
        rows = []
        for i, w in enumerate(self.angular_velocities):
            for j, v in enumerate(self.linear_velocities):
                rows.append({"angular_index": i, "linear_index": j, "linear": v, "angular": w})
        return rows

    def to_json(self) -> str:
        """The contract as JSON, with the action table and the observation layout spelled out."""
        data = dataclasses.asdict(self)
        data["action_table"] = self.action_table()
        data["observation_layout"] = {
            "lidar": [0, self.n_rays],
            "goal_distance": self.n_rays,
            "goal_heading": self.n_rays + 1,
        }
        data["input_shape"] = list(self.input_shape)
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> PolicyContract:
        """The contract written by :meth:`to_json`."""
        data = json.loads(text)
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in data.items() if k in names}
        for key in ("ray_angles_deg", "angular_velocities", "linear_velocities"):
            kwargs[key] = tuple(kwargs[key])
        return cls(**kwargs)
