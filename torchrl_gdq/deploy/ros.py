"""ROS 2 messages to the policy's observation and back, in pure Python (no rclpy needed).

* :class:`ScanAdapter`: a ``sensor_msgs/LaserScan`` of any layout -> the 33 ranges (m) the
  policy was trained on. A ``LaserScan`` runs counter-clockwise from ``angle_min`` by
  ``angle_increment`` (REP 103: x forward, y left, angles counter-clockwise); env ray ``k``
  points at ``+120 - 7.5 k`` degrees from the heading (left to right). Each ray is read at its
  own angle in the scanner's frame, so the order reversal is built in.
* :func:`goal_in_robot_frame`: a ``nav_msgs/Odometry`` and a goal ``(x, y)`` in the odometry
  frame -> the goal's distance (m) and heading (rad, counter-clockwise).
* :class:`RobotController`: both, the observation window of a windowed core, the exported
  policy, and the chosen velocities clamped to the robot's limits, for one robot per
  controller. Anything wrong with a message (wrong lengths, NaN everywhere, no odometry or
  goal yet) gives a safe stop (zero velocities) and one log line, never an exception.

Readings follow REP 117: ``+inf`` is no return (max range), ``-inf`` too close (min range),
``NaN`` and readings below ``range_min`` (drivers such as Turtlebot3's LDS write ``0`` for a
lost return) are invalid and filled from the valid beams next to them.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from torchrl_gdq.deploy.contract import PolicyContract
from torchrl_gdq.deploy.window import ObservationWindow

__all__ = [
    "RESAMPLING",
    "RobotController",
    "ScanAdapter",
    "ScanError",
    "fill_twist",
    "goal_in_robot_frame",
    "yaw_of",
]

RESAMPLING = ("linear", "nearest")
# Turtlebot3 Burger's limits (its teleop's); the action table stays below them
TURTLEBOT3_MAX_LINEAR = 0.22
TURTLEBOT3_MAX_ANGULAR = 2.84


class ScanError(ValueError):
    """A ``LaserScan`` that cannot be turned into the policy's rays; the message says why."""


class ScanAdapter:
    """A ``LaserScan`` -> the contract's ``[33]`` ranges (m), clipped to 0.12-3.5 m.

    Args:
        contract: the exported policy's contract (its ray angles and range).
        resampling: ``"linear"`` (interpolate the two beams around each ray's angle) or
            ``"nearest"`` (the closest beam). Linear changed the fewest of a trained policy's
            actions against the env's own rays (``benchmarks/scan_resampling.py``).
        yaw_offset: the scanner's yaw on the robot (rad, counter-clockwise; 0: x forward).
        max_missing: the largest share of rays with no valid beam within half a ray spacing,
            or outside the scan (filled with max range); more is a :class:`ScanError`.

    Examples:
        >>> from types import SimpleNamespace
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> contract = PolicyContract.from_env(MultiRobotNavEnv(n_robots=1))
        >>> ranges = np.full(360, 2.0, dtype=np.float32)
        >>> ranges[120] = 0.5  # the beam at +120 degrees: the policy's first ray
        >>> scan = SimpleNamespace(angle_min=0.0, angle_max=math.radians(359),
        ...     angle_increment=math.radians(1), range_min=0.12, range_max=3.5, ranges=ranges)
        >>> rays = ScanAdapter(contract).rays(scan)
        >>> rays.shape, float(rays[0]), float(rays[1])
        ((33,), 0.5, 2.0)
    """

    def __init__(
        self,
        contract: PolicyContract,
        resampling: str = "linear",
        *,
        yaw_offset: float = 0.0,
        max_missing: float = 0.5,
    ):
        if resampling not in RESAMPLING:
            raise ValueError(f"resampling={resampling!r} is not one of {RESAMPLING}")
        self.contract = contract
        self.resampling = resampling
        self.yaw_offset = float(yaw_offset)
        self.max_missing = float(max_missing)
        self.angles = np.radians(np.asarray(contract.ray_angles_deg, dtype=np.float64))
        self.spacing = abs(float(self.angles[0] - self.angles[1])) if self.angles.size > 1 else 0.0

    def rays(self, scan: Any) -> np.ndarray:
        """``[33]`` float32 ranges (m) in the policy's ray order; :class:`ScanError` if unusable."""
        c = self.contract
        r, a0, inc = _checked_scan(scan)
        n = r.size
        rmin, rmax = float(scan.range_min), float(scan.range_max)
        valid = ~np.isnan(r) & (r >= rmin)
        r = np.where(np.isposinf(r) | (valid & (r > rmax)), c.max_range, r)
        r = np.where(np.isneginf(r), c.min_range, r)
        valid |= np.isinf(np.asarray(scan.ranges, dtype=np.float64))
        if not valid.any():
            raise ScanError(f"LaserScan has no valid reading among its {n} ranges")
        full = n * abs(inc) >= 2 * math.pi - abs(inc) / 2
        # fractional beam index of each ray, in the scanner's frame
        d = self.angles - self.yaw_offset - a0
        d = np.remainder(d, 2 * math.pi) if inc > 0 else -np.remainder(-d, 2 * math.pi)
        idx = d / inc
        turn = 2 * math.pi / abs(inc)
        idx = np.where(idx - turn >= -0.5, idx - turn, idx)  # just before angle_min
        covered = np.full(idx.shape, True) if full else (idx >= -0.5) & (idx <= n - 0.5)
        reach = max(1, math.ceil(self.spacing / 2 / abs(inc)))
        out = np.full(idx.shape, c.max_range, dtype=np.float64)
        missing = ~covered
        for k in np.flatnonzero(covered):
            value = self._read(r, valid, float(idx[k]), full, reach)
            if value is None:
                missing[k] = True
            else:
                out[k] = value
        share = float(missing.mean())
        if share > self.max_missing:
            raise ScanError(
                f"{int(missing.sum())} of {idx.size} rays have no valid beam within "
                f"{math.degrees(self.spacing / 2):.2f} degrees (or lie outside the scan's "
                f"{math.degrees(a0):.1f}..{math.degrees(a0 + (n - 1) * inc):.1f} degrees): "
                f"more than max_missing={self.max_missing}"
            )
        return np.clip(out, c.min_range, c.max_range).astype(np.float32)

    def _read(self, r: np.ndarray, valid: np.ndarray, x: float, full: bool, reach: int):
        n = r.size

        def at(j: int) -> int | None:
            if full:
                return j % n
            return j if 0 <= j < n else None

        if self.resampling == "linear":
            j0 = math.floor(x)
            t = x - j0
            lo, hi = at(j0), at(j0 + 1)
            ok_lo = lo is not None and valid[lo]
            ok_hi = hi is not None and valid[hi]
            if ok_lo and ok_hi:
                return (1 - t) * r[lo] + t * r[hi]
            if ok_lo or ok_hi:
                return r[lo] if ok_lo else r[hi]
        j = round(x)
        for step in range(reach + 1):  # the nearest valid beam within half a ray spacing
            for cand in (j - step, j + step) if step else (j,):
                i = at(cand)
                if i is not None and valid[i]:
                    return r[i]
        return None


def _checked_scan(scan: Any) -> tuple[np.ndarray, float, float]:
    """The ranges (float64), ``angle_min`` and ``angle_increment`` of a consistent scan."""
    try:
        r = np.asarray(scan.ranges, dtype=np.float64).reshape(-1)
        a0, a1, inc = float(scan.angle_min), float(scan.angle_max), float(scan.angle_increment)
        rmin, rmax = float(scan.range_min), float(scan.range_max)
    except (AttributeError, TypeError, ValueError) as err:
        raise ScanError(f"not a LaserScan: {err}") from err
    if not all(map(math.isfinite, (a0, a1, inc, rmin, rmax))) or inc == 0:
        raise ScanError(
            f"LaserScan angles or limits are not usable: angle_min={a0}, angle_max={a1}, "
            f"angle_increment={inc}, range_min={rmin}, range_max={rmax} (expected finite, "
            "increment != 0)"
        )
    if not 0 <= rmin < rmax:
        raise ScanError(f"LaserScan range_min={rmin}, range_max={rmax}: expected 0 <= min < max")
    expected = round((a1 - a0) / inc) + 1
    if r.size < 2 or abs(r.size - expected) > 1:
        raise ScanError(
            f"LaserScan has {r.size} ranges but angle_min={a0:.4f}, angle_max={a1:.4f}, "
            f"angle_increment={inc:.6f} mean {expected}: expected {expected} (+-1)"
        )
    return r, a0, inc


def yaw_of(orientation: Any) -> float:
    """The yaw (rad) of a ``geometry_msgs/Quaternion``."""
    x, y, z, w = (
        float(orientation.x),
        float(orientation.y),
        float(orientation.z),
        float(orientation.w),
    )
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def goal_in_robot_frame(odometry: Any, goal: tuple[float, float]) -> tuple[float, float]:
    """``(distance m, heading rad in [-pi, pi))`` of ``goal`` (odometry frame) from the robot.

    Examples:
        >>> from types import SimpleNamespace as NS
        >>> q = NS(x=0.0, y=0.0, z=math.sin(math.pi / 4), w=math.cos(math.pi / 4))  # facing +y
        >>> odom = NS(pose=NS(pose=NS(position=NS(x=1.0, y=1.0, z=0.0), orientation=q)))
        >>> d, h = goal_in_robot_frame(odom, (2.0, 1.0))  # 1 m along +x: to the robot's right
        >>> round(d, 6), round(math.degrees(h), 6)
        (1.0, -90.0)
    """
    pose = odometry.pose.pose
    x, y = float(pose.position.x), float(pose.position.y)
    yaw = yaw_of(pose.orientation)
    dx, dy = float(goal[0]) - x, float(goal[1]) - y
    values = (x, y, yaw, dx, dy)
    if not all(map(math.isfinite, values)):
        raise ValueError(f"odometry or goal is not finite: x={x}, y={y}, yaw={yaw}, goal={goal}")
    heading = math.atan2(dy, dx) - yaw
    heading = (heading + math.pi) % (2 * math.pi) - math.pi
    return math.hypot(dx, dy), heading


def fill_twist(twist: Any, linear: float, angular: float) -> Any:
    """Set a ``geometry_msgs/Twist``'s ``linear.x`` (m/s) and ``angular.z`` (rad/s), the rest 0."""
    twist.linear.x, twist.linear.y, twist.linear.z = float(linear), 0.0, 0.0
    twist.angular.x, twist.angular.y, twist.angular.z = 0.0, 0.0, float(angular)
    return twist


class RobotController:
    """One robot's decisions: latest odometry and goal, then one ``(v, w)`` per scan.

    Args:
        policy: an :class:`~torchrl_gdq.deploy.ExportedPolicy` of one robot
            (``torchrl-gdq export RUN --robot I``), or any callable with a ``contract`` that maps
            ``[1, (W,) 35]`` to ``(action, velocity [1, 2])``.
        resampling, yaw_offset, max_missing: of the :class:`ScanAdapter`.
        max_linear, max_angular: the robot's limits (m/s, rad/s); the command is clamped to them.
        logger: where safe stops are reported (a ``logging.Logger`` or an rclpy node's logger:
            anything with ``info`` and ``warning``); one line each time the reason changes.

    Examples:
        See ``tests/test_ros_adapter.py`` and ``examples/ros2/gdq_navigation_node.py``.
    """

    def __init__(
        self,
        policy: Any,
        *,
        resampling: str = "linear",
        yaw_offset: float = 0.0,
        max_missing: float = 0.5,
        max_linear: float = TURTLEBOT3_MAX_LINEAR,
        max_angular: float = TURTLEBOT3_MAX_ANGULAR,
        logger: Any = None,
    ):
        contract: PolicyContract = policy.contract
        if contract.robot is None and contract.n_robots != 1:
            raise ValueError(
                f"the policy file decides for a team of {contract.n_robots} robots: a robot "
                "runs its own network, exported with torchrl-gdq export RUN --robot I"
            )
        self.policy = policy
        self.contract = contract
        self.scan_adapter = ScanAdapter(
            contract, resampling, yaw_offset=yaw_offset, max_missing=max_missing
        )
        self.max_linear, self.max_angular = float(max_linear), float(max_angular)
        self.log = logger or logging.getLogger(__name__)
        windowed = contract.core != "mlp"
        self.window = (
            ObservationWindow(contract.window, contract.observation_dim) if windowed else None
        )
        self.goal: tuple[float, float] | None = None
        self.odometry: Any = None
        self.reached = False
        self._last_reason: str | None = None

    def set_goal(self, x: float, y: float) -> None:
        """A new goal (odometry frame, m): the observation window restarts."""
        try:
            goal = (float(x), float(y))
        except (TypeError, ValueError):
            goal = (math.nan, math.nan)
        if not (math.isfinite(goal[0]) and math.isfinite(goal[1])):
            self._stop(f"goal ({x!r}, {y!r}) is not a finite position: ignored")
            return
        self.goal = goal
        self.reached = False
        if self.window is not None:
            self.window.clear()
        self.log.info(f"new goal ({self.goal[0]:.2f}, {self.goal[1]:.2f})")

    def update_odometry(self, odometry: Any) -> None:
        """Keep the latest ``nav_msgs/Odometry``."""
        self.odometry = odometry

    def decide(self, scan: Any) -> tuple[float, float]:
        """``(linear m/s, angular rad/s)`` for this ``LaserScan``; ``(0, 0)`` on any problem."""
        try:
            if self.goal is None:
                return self._stop("no goal yet")
            if self.odometry is None:
                return self._stop("no odometry yet")
            distance, heading = goal_in_robot_frame(self.odometry, self.goal)
            if distance < self.contract.goal_tolerance:
                if not self.reached:
                    self.log.info(f"goal reached ({distance:.3f} m)")
                self.reached = True
                return 0.0, 0.0
            ranges = self.scan_adapter.rays(scan)
            obs = self.contract.observation(ranges, distance, heading)
            if self.window is not None:
                self.window.push(obs)
                obs = self.window.frames()
            _, velocity = self.policy(obs[None])
            v, w = (float(x) for x in np.asarray(velocity).reshape(-1)[:2])
            if not (math.isfinite(v) and math.isfinite(w)):
                return self._stop(f"the policy returned non-finite velocities ({v}, {w})")
        except Exception as err:  # a robot must stop, not crash, whatever a message holds
            return self._stop(f"{type(err).__name__}: {err}")
        self._last_reason = None
        v = min(max(v, -self.max_linear), self.max_linear)
        w = min(max(w, -self.max_angular), self.max_angular)
        return v, w

    def _stop(self, reason: str) -> tuple[float, float]:
        if reason != self._last_reason:
            self.log.warning(f"safe stop: {reason}")
            self._last_reason = reason
        return 0.0, 0.0
