"""GeodesicField and ``MultiRobotNavEnv(progress="geodesic")`` against hand-computed paths."""

import math

import pytest
import torch

from torchrl_gdq.envs import MultiRobotNavEnv
from torchrl_gdq.envs.geodesic import GeodesicField
from torchrl_gdq.envs.maps import ROBOT_RADIUS, Map

EMPTY = {"name": "empty", "bounds": [0, 0, 4, 3], "starts": [[1, 1], [3, 1]]}
# a wall from the floor up to y = 2.2 splits the room; the way round is over its top
WALLED = {**EMPTY, "name": "walled", "walls": [{"a": [2, 0], "b": [2, 2.2], "thickness": 0.1}]}


def _field(room: dict) -> GeodesicField:
    return GeodesicField.for_map(Map.from_dict(room))


def test_open_room_reads_the_straight_line():
    """In an empty room the path is the straight line: never shorter, within the grid's 3 %."""
    torch.manual_seed(0)
    p = torch.rand(500, 2) * torch.tensor([3.4, 2.4]) + 0.3
    g = torch.rand(500, 2) * torch.tensor([3.4, 2.4]) + 0.3
    straight = (p - g).norm(dim=-1)
    d = _field(EMPTY).distance(p, g)
    assert (d >= straight).all()
    assert (d <= 1.03 * straight + 0.02).all()


def test_the_path_goes_over_the_wall_top():
    """From (1, 1) to (3, 1) the robot must pass the wall's top at y = 2.2: the path is at
    least the one through the wall's corners (3.16 m) and at most the one through the corners
    of the wall grown by the robot's radius (3.42 m), against 2 m in a straight line."""
    r = ROBOT_RADIUS
    lower = 2 * math.hypot(0.95, 1.2) + 0.1
    upper = 2 * math.hypot(0.95 - r, 1.2 + r) + 0.1 + 2 * r
    d = float(_field(WALLED).distance(torch.tensor([1.0, 1.0]), torch.tensor([3.0, 1.0])))
    assert lower <= d <= 1.03 * upper, (lower, d, upper)


def test_distance_changes_smoothly_as_the_robot_moves():
    """Steps of 1 cm along a line past the wall change the distance by about 1 cm at most."""
    field = _field(WALLED)
    ys = torch.linspace(0.3, 2.7, 241)
    p = torch.stack((torch.full_like(ys, 1.5), ys), -1)
    d = field.distance(p, torch.tensor([3.0, 1.0]).expand_as(p))
    assert d.diff().abs().max() <= 0.015
    assert d.argmin() > 150  # the nearest point is up by the wall's top, not level with the goal


def _one_step_reward(progress: str, theta: float, goal: tuple[float, float]) -> float:
    env = MultiRobotNavEnv(num_envs=1, n_robots=1, map=WALLED, seed=0, progress=progress)
    env.place(torch.tensor([[[1.5, 1.0]]]), torch.tensor([[theta]]), torch.tensor([[goal]]))
    out = env.step_raw(torch.tensor([[2]]), torch.tensor([[4]]))  # straight on, 0.2 m/s
    return float(out["reward"])


def test_geodesic_progress_pays_for_the_detour():
    """Driving 1 cm up along the wall, towards its top, with the goal behind the wall: the
    straight line grows (reward -0.005), the path shrinks by ~0.97 cm (reward ~0.14)."""
    behind = (2.6, 1.0)
    assert _one_step_reward("euclidean", math.pi / 2, behind) == pytest.approx(-0.005, abs=1e-3)
    assert 0.1 < _one_step_reward("geodesic", math.pi / 2, behind) < 0.16


def test_geodesic_progress_matches_euclidean_in_sight():
    """Driving 1 cm straight at a goal in sight pays ~0.145 either way."""
    ahead = (1.5, 2.0)
    e = _one_step_reward("euclidean", math.pi / 2, ahead)
    g = _one_step_reward("geodesic", math.pi / 2, ahead)
    assert e == pytest.approx(15 * 0.01 - 0.005, abs=1e-3)
    assert g == pytest.approx(e, abs=0.01)


def test_bad_progress_and_spacing_are_named():
    with pytest.raises(ValueError, match="progress must be one of .*'manhattan'"):
        MultiRobotNavEnv(num_envs=1, n_robots=1, map=EMPTY, progress="manhattan")
    with pytest.raises(ValueError, match="spacing must be > 0 m, got -0.1"):
        GeodesicField(Map.from_dict(EMPTY), spacing=-0.1)
    with pytest.raises(ValueError, match="more than 12000: pass a larger spacing"):
        GeodesicField(Map.from_dict(EMPTY), spacing=0.01)


def test_config_key_reaches_the_training_env_and_evaluation_pays_the_paper_reward():
    from torchrl_gdq.train import builders
    from torchrl_gdq.train.config import ConfigError, load_config

    cfg = load_config(overrides=["env.n_robots=2", "env.num_envs=2"])  # geodesic by default
    assert builders.make_env(cfg).progress == "geodesic"
    # evaluated returns stay comparable with the paper's: the straight line
    assert builders.make_env(cfg, train=False).progress == "euclidean"
    paper = load_config(overrides=["env.progress=euclidean", "env.n_robots=2"])
    assert builders.make_env(paper).progress == "euclidean"
    with pytest.raises(ConfigError, match="env.progress='straight' is not allowed"):
        load_config(overrides=["env.progress=straight"])


def test_random_steps_pay_about_what_the_straight_line_would():
    """Random robots on the train map: a 1 cm step pays at most 15 * 0.01 - 0.005 = 0.145 with
    the straight line. The grid's 16 directions and its cells next to obstacles let a few steps
    pay more: more than 0.16 in under 0.5 % of the steps, and more than 0.2 only within 0.2 m of
    an obstacle (measured: 0.08 %, and within 0.18 m)."""
    env = MultiRobotNavEnv(num_envs=16, n_robots=4, seed=0, progress="geodesic")
    torch.manual_seed(0)
    ro = env.rollout(1000, break_when_any_done=False)
    r = ro["next", "agents", "reward"][..., 0]
    moving = r.abs() < 0.99  # neither a success (+1) nor a collision (-1)
    assert 0 < (moving & (r > 0.16)).sum() < 0.005 * moving.sum()
    far = env.scene.clearance(ro["next", "agents", "pose"][..., :2]) >= 0.2
    assert r[moving & far].max() <= 0.2
