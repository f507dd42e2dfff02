"""benchmarks/failure_modes.py: epoch ends sorted against scripted crashes whose steps are known."""

import math
import sys
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from failure_modes import bearing, count_failures, goal_in_sight  # noqa: E402

from torchrl_gdq.envs import MultiRobotNavEnv  # noqa: E402

ROOM = {"name": "empty", "bounds": [0, 0, 3, 3], "starts": [[0.3, 1.5], [1.5, 1.0], [1.5, 2.0]]}


def full_speed_ahead(obs: torch.Tensor) -> torch.Tensor:
    return torch.tensor([2, 4]).expand(*obs.shape[:-1], 2)


def test_wall_and_robot_crashes_are_told_apart():
    """Robot 0 drives into the wall 0.195 m away (1 cm a step): it crashes at steps 20 and 40;
    robots 1 and 2 drive at each other, 0.79 m apart: they crash at step 40."""
    env = MultiRobotNavEnv(num_envs=1, n_robots=3, map=ROOM, seed=0, lidar_encoding="inverse")
    env.place(
        torch.tensor([[[0.3, 1.5], [1.5, 1.0], [1.5, 2.0]]]),
        torch.tensor([[math.pi, math.pi / 2, -math.pi / 2]]),
        torch.tensor([[[2.7, 2.7], [2.7, 0.3], [0.3, 2.7]]]),
    )
    policy = TensorDictModule(full_speed_ahead, [("agents", "observation")], [("agents", "action")])
    out = count_failures(env, policy, steps=45)
    assert out["epochs"] == 4 and out["success"] == out["timeout"] == 0
    assert (out["static"], out["robot"]) == (50.0, 50.0)
    assert out["collisions"] == {"ahead, fast": 4}


def test_bearing_of_a_ray():
    assert [bearing(k) for k in (0, 9, 10, 16, 22, 23, 32)] == [
        "left",
        "left",
        "ahead",
        "ahead",
        "ahead",
        "right",
        "right",
    ]


def test_a_robot_that_stops_times_out_stalled():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, map=ROOM, seed=0, epoch_timeout=120)
    env.place(
        torch.tensor([[[0.5, 0.5], [2.5, 2.5]]]),
        torch.tensor([[0.0, 0.0]]),
        torch.tensor([[[2.5, 0.5], [0.5, 2.5]]]),
    )
    stop = TensorDictModule(
        lambda obs: torch.tensor([0, 0]).expand(*obs.shape[:-1], 2),  # turn right, stand still
        [("agents", "observation")],
        [("agents", "action")],
    )
    out = count_failures(env, stop, steps=120)
    assert out["epochs"] == 2 and out["timeout"] == 100.0
    assert out["stalled"] == out["stopped"] == 100.0


BOXED = {**ROOM, "name": "boxed", "boxes": [{"center": [1.5, 1.5], "size": [0.4, 0.4]}]}


def test_goal_in_sight_is_the_straight_path_of_the_robots_body():
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, map=BOXED, seed=0)
    y = torch.tensor([1.5, 0.5, 1.81, 1.8]).unsqueeze(-1)
    start, goal = (
        torch.cat((torch.full_like(y, 0.5), y), -1),
        torch.cat((torch.full_like(y, 2.5), y), -1),
    )
    # through the box; 0.8 m below it; 0.11 m above its top face (y = 1.7), more than the
    # robot's radius of 0.105 m; 0.10 m above it, less
    assert goal_in_sight(env, start, goal).tolist() == [False, True, True, False]
    assert goal_in_sight(env, start[:1], torch.tensor([[0.5, 2.5]])).tolist() == [True]


def test_epochs_are_split_by_goal_in_sight():
    """Robot 0 drives at the box that hides its goal and crashes (step ~70); robot 1 drives
    straight to its goal 1 m ahead, in sight, and reaches it at step 90."""
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, map=BOXED, seed=0)
    env.place(
        torch.tensor([[[0.5, 1.5], [0.5, 0.5]]]),
        torch.tensor([[0.0, 0.0]]),
        torch.tensor([[[2.5, 1.5], [1.5, 0.5]]]),
    )
    policy = TensorDictModule(full_speed_ahead, [("agents", "observation")], [("agents", "action")])
    out = count_failures(env, policy, steps=120)
    assert out["epochs"] == 2 and (out["success"], out["static"]) == (50.0, 50.0)
    assert out["in_sight"] == {
        "epochs": 1,
        "success": 100.0,
        "timeout": 0.0,
        "static": 0.0,
        "robot": 0.0,
    }
    assert out["behind"] == {
        "epochs": 1,
        "success": 0.0,
        "timeout": 0.0,
        "static": 100.0,
        "robot": 0.0,
    }
