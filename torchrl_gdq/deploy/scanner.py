"""A real scanner's beams cast by the env's own lidar, as ``LaserScan`` range arrays."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchrl_gdq.envs import Lidar

__all__ = ["ScannerLayout", "TURTLEBOT3_LDS", "cast_scan"]


@dataclass(frozen=True)
class ScannerLayout:
    """A ``LaserScan``'s beam layout: ``samples`` beams from ``angle_min`` by ``angle_increment``
    (rad, counter-clockwise in the scanner's frame) and its ``range_min``/``range_max`` (m)."""

    samples: int
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float

    @property
    def angle_max(self) -> float:
        """The last beam's angle (rad)."""
        return self.angle_min + (self.samples - 1) * self.angle_increment

    def angles(self) -> Tensor:
        """``[samples]`` float64 beam angles (rad)."""
        i = torch.arange(self.samples, dtype=torch.float64)
        return self.angle_min + i * self.angle_increment


# Turtlebot3's LDS-01: 360 samples over 0..2 pi (one a degree), 0.12-3.5 m
TURTLEBOT3_LDS = ScannerLayout(360, 0.0, 2 * math.pi / 360, 0.12, 3.5)


def cast_scan(env, pose: Tensor, layout: ScannerLayout = TURTLEBOT3_LDS) -> Tensor:
    """Ranges ``[B, N, samples]`` (m) of ``layout``'s beams from the robots at ``pose``.

    Args:
        env: a ``MultiRobotNavEnv`` (its map, robot radius and lidar range).
        pose: ``[B, N, 3]`` ``(x, y, heading)`` of every robot of each room (the env's
            ``("agents", "pose")``; the robots see each other).

    Returns:
        the ranges from each robot's centre, at most ``layout.range_max``, as the env's lidar
        casts its 33 rays.
    """
    lidar = Lidar(env.scene, layout.angles(), env.robot_radius, layout.range_max)
    theta = pose[..., 2]
    return lidar.scan(pose[..., :2].contiguous(), torch.cos(theta), torch.sin(theta))
