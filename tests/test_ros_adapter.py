"""The ROS 2 adapter on ``rosbags``' message types (no ROS): scans, odometry, twists, faults."""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_gdq.deploy import ExportedPolicy, PolicyContract, export_policy
from torchrl_gdq.deploy.ros import (
    RobotController,
    ScanAdapter,
    ScanError,
    fill_twist,
    goal_in_robot_frame,
)
from torchrl_gdq.deploy.scanner import TURTLEBOT3_LDS, ScannerLayout, cast_scan
from torchrl_gdq.envs import MultiRobotNavEnv

try:
    from rosbags.typesys import Stores, get_typestore
except ImportError:  # pragma: no cover - dev installs rosbags; CI must not skip
    if os.environ.get("CI") == "true":
        raise
    pytest.skip("rosbags is not installed: pip install -e '.[dev]'", allow_module_level=True)

TYPES = get_typestore(Stores.ROS2_HUMBLE).types
ROOT = Path(__file__).resolve().parents[1]


def laser_scan(ranges, layout: ScannerLayout = TURTLEBOT3_LDS, **changes):
    """A ``sensor_msgs/msg/LaserScan`` of ``layout`` holding ``ranges``."""
    stamp = TYPES["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    fields = dict(
        header=TYPES["std_msgs/msg/Header"](stamp=stamp, frame_id="base_scan"),
        angle_min=layout.angle_min,
        angle_max=layout.angle_max,
        angle_increment=layout.angle_increment,
        time_increment=0.0,
        scan_time=0.2,
        range_min=layout.range_min,
        range_max=layout.range_max,
        ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )
    fields.update(changes)
    return TYPES["sensor_msgs/msg/LaserScan"](**fields)


def odometry(x: float, y: float, yaw: float):
    """A ``nav_msgs/msg/Odometry`` at ``(x, y)`` facing ``yaw``."""
    t = TYPES
    point = t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    q = t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](position=point, orientation=q),
        covariance=np.zeros(36),
    )
    zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
    )
    header = laser_scan([1.0, 1.0]).header
    return t["nav_msgs/msg/Odometry"](
        header=header, child_frame_id="base_footprint", pose=pose, twist=twist
    )


def twist():
    v = TYPES["geometry_msgs/msg/Vector3"]
    return TYPES["geometry_msgs/msg/Twist"](
        linear=v(x=9.0, y=9.0, z=9.0), angular=v(x=9.0, y=9.0, z=9.0)
    )


@pytest.fixture(scope="module")
def env():
    return MultiRobotNavEnv(num_envs=4, n_robots=4, map="train", seed=0, lidar_encoding="inverse")


@pytest.fixture(scope="module")
def contract(env):
    return PolicyContract.from_env(env, robot=0)


@pytest.fixture(scope="module")
def rollout_scans(env):
    """Poses of a real rollout on both maps, with the env's 33 rays and a cast LDS scan."""
    out = []
    for name in ("train", "test"):
        e = MultiRobotNavEnv(num_envs=4, n_robots=4, map=name, seed=1, lidar_encoding="inverse")
        pose = e.rollout(40, break_when_any_done=False)["next", "agents", "pose"].flatten(0, 1)
        theta = pose[..., 2]
        rays = e.lidar.scan(pose[..., :2].contiguous(), torch.cos(theta), torch.sin(theta))
        out.append((rays.clamp(0.12, 3.5), cast_scan(e, pose)))
    return torch.cat([o[0] for o in out]).flatten(0, 1), torch.cat([o[1] for o in out]).flatten(
        0, 1
    )


def test_turtlebot3_lds_scan_matches_the_env_lidar(contract, rollout_scans):
    rays, lds = rollout_scans
    assert lds.shape[-1] == 360 and rays.shape[0] >= 1000
    adapter = ScanAdapter(contract, "linear")
    got = np.stack([adapter.rays(laser_scan(s.numpy())) for s in lds])
    err = np.abs(got - rays.numpy())
    # rays at whole degrees (k even) fall on an LDS beam: equal but at an obstacle's edge
    assert np.mean(err[:, ::2] < 1e-3) > 0.999
    assert np.mean(err < 0.01) > 0.97  # half-degree rays: interpolated between two beams
    nearest = np.stack([ScanAdapter(contract, "nearest").rays(laser_scan(s.numpy())) for s in lds])
    assert np.mean(np.abs(nearest - rays.numpy()) < 0.01) < np.mean(err < 0.01)


def test_ray_order_and_a_clockwise_scanner(contract):
    ranges = np.full(360, 3.0)
    ranges[90] = 0.4  # +90 degrees: the robot's left, env ray (120 - 90) / 7.5 = 4
    rays = ScanAdapter(contract).rays(laser_scan(ranges))
    assert int(np.argmin(rays)) == 4 and rays[4] == pytest.approx(0.4)
    assert rays[28] == pytest.approx(3.0)  # the right side (-90 degrees) sees nothing there
    # the same world, scanned clockwise from +180 degrees: beam i at 180 - i degrees
    cw = ScannerLayout(360, math.pi, -2 * math.pi / 360, 0.12, 3.5)
    flipped = np.roll(ranges[::-1], 181)  # beam i reads the +-(180 - i) degree direction
    assert np.allclose(ScanAdapter(contract).rays(laser_scan(flipped, cw)), rays)
    # a scanner mounted backwards (yaw pi): the obstacle at its -90 degrees is the robot's left
    back = np.roll(ranges, 180)
    assert np.allclose(ScanAdapter(contract, yaw_offset=math.pi).rays(laser_scan(back)), rays)


def test_nan_inf_zero_and_partial_coverage(contract):
    ranges = np.full(360, 2.0)
    ranges[120] = np.nan  # ray 0's beam lost: its neighbours stand in
    ranges[105] = np.inf  # no return: max range
    ranges[90] = 0.0  # LDS's lost return (below range_min): invalid, neighbours stand in
    ranges[89] = 1.0
    ranges[91] = 1.0
    ranges[60] = -np.inf  # too close
    rays = ScanAdapter(contract).rays(laser_scan(ranges))
    assert rays[0] == pytest.approx(2.0) and rays[2] == pytest.approx(3.5)
    assert rays[4] == pytest.approx(1.0) and rays[8] == pytest.approx(0.12)
    assert np.all(np.isfinite(rays)) and rays.min() >= 0.12 and rays.max() <= 3.5
    # a 180-degree scanner (-90..+90): the rays outside it read max range
    front = ScannerLayout(181, -math.pi / 2, math.pi / 180, 0.12, 3.5)
    rays = ScanAdapter(contract).rays(laser_scan(np.full(181, 1.0), front))
    assert np.all(rays[4:29] == pytest.approx(1.0)) and np.all(rays[:4] == 3.5)
    with pytest.raises(ScanError, match="8 of 33 rays have no valid beam"):
        ScanAdapter(contract, max_missing=0.2).rays(laser_scan(np.full(181, 1.0), front))


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"ranges": np.full(100, 1.0, dtype=np.float32)}, "has 100 ranges but"),
        ({"ranges": np.full(360, np.nan, dtype=np.float32)}, "no valid reading among its 360"),
        ({"angle_increment": 0.0}, "angle_increment=0.0"),
        ({"range_min": 4.0}, "range_min=4.0, range_max=3.5"),
        ({"ranges": np.zeros(0, dtype=np.float32)}, "has 0 ranges"),
    ],
    ids=["wrong-length", "all-nan", "zero-increment", "bad-limits", "empty"],
)
def test_malformed_scans_stop_safely_with_a_log(contract, caplog, changes, message):
    bad = laser_scan(changes.pop("ranges", np.full(360, 1.0)), **changes)
    with pytest.raises(ScanError, match=message):
        ScanAdapter(contract).rays(bad)
    controller = RobotController(_ConstantPolicy(contract), logger=logging.getLogger("robot"))
    controller.set_goal(2.0, 0.0)
    controller.update_odometry(odometry(0.0, 0.0, 0.0))
    assert controller.decide(laser_scan(np.full(360, 1.0))) == pytest.approx((0.2, 0.0))
    with caplog.at_level(logging.WARNING, logger="robot"):
        assert controller.decide(bad) == (0.0, 0.0)
    assert "safe stop: ScanError: LaserScan" in caplog.text and message in caplog.text


def test_no_goal_no_odometry_and_goal_reached_stop(contract, caplog):
    controller = RobotController(_ConstantPolicy(contract), logger=logging.getLogger("robot"))
    scan = laser_scan(np.full(360, 1.0))
    with caplog.at_level(logging.INFO, logger="robot"):
        assert controller.decide(scan) == (0.0, 0.0)
        controller.set_goal(1.0, 1.0)
        assert controller.decide(scan) == (0.0, 0.0)
        controller.update_odometry(odometry(1.0, 1.05, 0.0))
        assert controller.decide(scan) == (0.0, 0.0) and controller.reached
    assert "no goal yet" in caplog.text and "no odometry yet" in caplog.text
    assert "goal reached" in caplog.text
    controller.update_odometry(odometry(float("nan"), 0.0, 0.0))
    assert controller.decide(scan) == (0.0, 0.0)
    controller.update_odometry(odometry(0.0, 0.0, 0.0))
    for x, y in ((float("inf"), 0.0), ("a", None)):
        controller.set_goal(x, y)  # ignored: the last goal stays
        assert controller.goal == (1.0, 1.0)
    assert "is not a finite position: ignored" in caplog.text


def test_odometry_and_goal_give_the_env_observation(env, contract):
    td = env.reset()
    pose, goal = td["agents", "pose"][0], td["agents", "goal"][0]
    obs = td["agents", "observation"][0]
    for i in range(env.n_robots):
        x, y, yaw = (float(v) for v in pose[i])
        d, h = goal_in_robot_frame(odometry(x, y, yaw), tuple(float(g) for g in goal[i]))
        built = contract.observation(np.ones(33), d, h)
        np.testing.assert_allclose(built[33:], obs[i, 33:].numpy(), atol=1e-5)


def test_twist_clamped_to_the_robot(contract):
    msg = fill_twist(twist(), 0.1, -1.5)
    assert (msg.linear.x, msg.linear.y, msg.angular.z, msg.angular.x) == (0.1, 0.0, -1.5, 0.0)
    controller = RobotController(
        _ConstantPolicy(contract, (0.2, 1.5708)), max_linear=0.15, max_angular=1.0
    )
    controller.set_goal(2.0, 0.0)
    controller.update_odometry(odometry(0.0, 0.0, 0.0))
    assert controller.decide(laser_scan(np.full(360, 1.0))) == pytest.approx((0.15, 1.0))


def test_controller_with_an_exported_policy_decides_as_the_env_policy(tmp_path, env):
    """End to end: a scan whose beams are the env's rays -> the torch policy's velocities."""
    from test_export import _hand_made_run  # tests/ is on sys.path (pytest prepend mode)

    for overrides in ([], ["model.core=stack", "env.history=3"]):
        run = _hand_made_run(tmp_path / str(len(overrides)), overrides)
        policy = ExportedPolicy(export_policy(run, "torchscript", robot=0))
        c = policy.contract
        e = MultiRobotNavEnv(
            n_robots=3, seed=3, lidar_encoding="inverse", history=c.window if c.window > 1 else None
        )
        controller = RobotController(policy)
        layout = ScannerLayout(33, -math.radians(120), math.radians(7.5), 0.12, 3.5)
        td = e.reset()
        controller.set_goal(*(float(g) for g in td["agents", "goal"][0, 0]))
        key = "observation_history" if c.window > 1 else "observation"
        for _ in range(20):
            x, y, yaw = (float(v) for v in td["agents", "pose"][0, 0])
            theta = td["agents", "pose"][..., 2]
            ranges = e.lidar.scan(
                td["agents", "pose"][..., :2].contiguous(), torch.cos(theta), torch.sin(theta)
            )
            controller.update_odometry(odometry(x, y, yaw))
            v, w = controller.decide(laser_scan(ranges[0, 0].numpy()[::-1].copy(), layout))
            _, expected = policy(td["agents", key][:, 0].numpy())
            assert (v, w) == pytest.approx(tuple(expected[0]), abs=1e-6)
            td["agents", "action"] = torch.randint(0, 5, (1, 3, 2))
            td = e.step(td)["next"]
            if bool(td["agents", "info", "success"][0, 0]) or bool(td["agents", "done"][0, 0]):
                break


class _ConstantPolicy:
    """A policy that always drives at ``velocity`` (the adapter's tests need no network)."""

    def __init__(self, contract, velocity=(0.2, 0.0)):
        self.contract = contract
        self.velocity = np.asarray([velocity], dtype=np.float32)

    def __call__(self, observation):
        assert observation.shape == (1, 35) and np.all(np.isfinite(observation))
        return np.zeros((1, 2), dtype=np.int64), self.velocity


def test_ros2_example_compiles_without_rclpy():
    node = ROOT / "examples" / "ros2" / "gdq_navigation_node.py"
    subprocess.run([sys.executable, "-m", "py_compile", str(node)], check=True)
    assert "import rclpy" in node.read_text()
