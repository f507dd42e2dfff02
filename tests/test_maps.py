"""Maps as data: built-in layouts, dict / JSON / YAML round trips, refusal of bad maps."""

import copy
import json

import pytest
import torch

from torchrl_gdq.envs import Map, MapError, MultiRobotNavEnv
from torchrl_gdq.envs.maps import BUILTIN_MAPS


@pytest.mark.parametrize("name", ["train", "test"])
def test_builtin_maps(name):
    m = Map.get(name)
    assert m.name == name
    assert (m.width, m.height) == pytest.approx((4.7, 4.7))
    assert len(m.starts) >= 8
    m.validate(n_robots=8)
    scene = m.scene()
    assert scene.bounds.dtype == torch.float32
    assert scene.box_center.shape[0] == len(m.walls) + len(m.boxes)
    pts = torch.tensor([[s.x, s.y] for s in m.starts])
    assert (scene.clearance(pts) > 0.105).all()


def test_train_and_test_layouts_differ():
    train, test = Map.get("train"), Map.get("test")
    assert train.boxes and train.walls and not train.circles  # boxes and wall stubs
    assert test.circles and test.boxes and not test.walls  # pillars and posts
    assert {b.center for b in train.boxes}.isdisjoint({b.center for b in test.boxes})


def test_dict_round_trip_and_files(tmp_path):
    m = Map.get("train")
    d = m.to_dict()
    assert Map.from_dict(d) == m
    (tmp_path / "room.json").write_text(json.dumps(d))
    assert Map.from_file(tmp_path / "room.json") == m
    yaml = pytest.importorskip("yaml")
    (tmp_path / "room.yaml").write_text(yaml.safe_dump(d))
    assert Map.from_file(tmp_path / "room.yaml") == m
    assert Map.coerce(str(tmp_path / "room.yaml")) == m
    assert Map.coerce(d) == m and Map.coerce("train") is Map.get("train")


def test_user_map_in_env():
    room = {
        "name": "tiny",
        "bounds": [0, 0, 3.5, 3.5],
        "segments": [{"a": [1.0, 1.75], "b": [2.5, 1.75]}],
        "circles": [{"center": [1.75, 2.6], "radius": 0.2}],
        "starts": [[0.4, 0.4, 45], [3.1, 0.4], [3.1, 3.1], [0.4, 3.1, -45]],
    }
    env = MultiRobotNavEnv(num_envs=3, n_robots=4, map=room, seed=0)
    td = env.reset()
    assert td["agents", "observation"].shape == (3, 4, 35)
    heading = torch.tensor(45.0).deg2rad()
    at_slot0 = (env.pos - torch.tensor([0.4, 0.4])).norm(dim=-1) < 1e-6
    assert torch.allclose(env.theta[at_slot0], heading)


def bad(**changes):
    d = copy.deepcopy(BUILTIN_MAPS["train"])
    for k, v in changes.items():
        d[k] = v
    return d


@pytest.mark.parametrize(
    "data, words",
    [
        (
            bad(starts=[[0.0, 0.0]] + BUILTIN_MAPS["train"]["starts"][1:]),
            ["starts[0]", "inside", "boxes[0]"],
        ),
        (
            bad(starts=[[0.0, 0.35]] + BUILTIN_MAPS["train"]["starts"][1:]),
            ["starts[0]", "too close", "boxes[0]"],
        ),
        (
            bad(starts=[[-2.0, 0.72]] + BUILTIN_MAPS["train"]["starts"][1:]),
            ["starts[0]", "walls[0]"],
        ),
        (bad(starts=[[-2.0, -2.0], [-1.9, -2.0]]), ["starts[0]", "starts[1]", "apart"]),
        (bad(starts=[[5.0, 0.0]]), ["starts[0]", "outside"]),
        (bad(starts=[]), ["no start slots"]),
        (bad(segments=[{"a": [1, 1], "b": [1, 1]}]), ["segments[0]", "zero length"]),
        (bad(segments=[{"a": [1, 1], "b": [3, 1]}]), ["segments[0]", "outside"]),
        (
            bad(
                boxes=[
                    {"center": [0, 0], "size": [0.5, 0.5]},
                    {"center": [1, 0], "size": [0.0, 0.5]},
                ]
            ),
            ["boxes[1]", "size"],
        ),
        (bad(boxes=[{"center": [2.3, 0], "size": [0.5, 0.5]}]), ["boxes[0]", "outside"]),
        (bad(circles=[{"center": [0, 1], "radius": -0.1}]), ["circles[0]", "radius"]),
        (bad(circles=[{"center": [2.3, 1], "radius": 0.2}]), ["circles[0]", "outside"]),
        (bad(walls=[{"a": [1, 1], "b": [1, 1]}]), ["walls[0]", "zero length"]),
        (bad(walls=[{"a": [1, 1], "b": [1, 2], "thickness": 0}]), ["walls[0]", "thickness"]),
        (bad(bounds=[1, 1, 0, 0]), ["bounds"]),
        (bad(colour="red"), ["unknown map key", "colour"]),
        (bad(boxes=[{"center": [0, 0], "size": [0.5, 0.5], "spin": 3}]), ["boxes[0]", "spin"]),
        (bad(boxes=[{"center": [0, 0], "size": "big"}]), ["boxes[0].size"]),
        (
            {"bounds": [0, 0, 1.0, 1.0], "starts": [[0.3, 0.3], [0.7, 0.7]]},
            ["no room for goals", "starts[0]"],
        ),
        (
            {
                "bounds": [0, 0, 1.0, 2.0],
                "segments": [{"a": [0.2, 1.5], "b": [0.8, 1.5]}],
                "starts": [[0.5, 1.0]],
            },
            ["no room for goals", "starts[0]"],
        ),
    ],
)
def test_bad_maps_are_refused_naming_the_element(data, words):
    with pytest.raises(MapError) as err:
        Map.from_dict(data)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def test_too_few_start_slots_for_the_robots():
    with pytest.raises(MapError, match="12 start slots but 13 robots"):
        MultiRobotNavEnv(num_envs=1, n_robots=13, map="train")
    small = bad(starts=BUILTIN_MAPS["train"]["starts"][:3])
    with pytest.raises(MapError, match="3 start slots but 4 robots"):
        MultiRobotNavEnv(num_envs=1, n_robots=4, map=small)


def test_no_room_for_goals_of_all_robots():
    # two slots fit, but not two goals 0.5 m apart at 1-3 m from them with clearance
    room = {"bounds": [0, 0, 1.6, 0.6], "starts": [[0.2, 0.3], [1.4, 0.3]]}
    with pytest.raises(MapError, match="no room for goals"):
        Map.from_dict(room).validate(n_robots=2, goal_spacing=1.5)


def test_unknown_builtin_and_file_type(tmp_path):
    with pytest.raises(MapError, match="unknown built-in map 'nope'"):
        Map.get("nope")
    p = tmp_path / "room.txt"
    p.write_text("{}")
    with pytest.raises(MapError, match="unknown map file type"):
        Map.from_file(p)
    with pytest.raises(MapError, match="cannot make a map"):
        Map.coerce(42)
