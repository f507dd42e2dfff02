"""Inputs that must be refused, before anything is built or written, with one named line."""

from __future__ import annotations

import json
import time

import pytest
import torch

from torchrl_gdq.cli import main as cli_main
from torchrl_gdq.envs import MultiRobotNavEnv
from torchrl_gdq.envs import maps as maps_module
from torchrl_gdq.envs.maps import Map, MapError, Segment, Start, Wall
from torchrl_gdq.train import Trainer, load_config
from torchrl_gdq.train.config import ConfigError, check_runnable


def _cli_fails(args: list[str], capsys, *fragments: str) -> None:
    """``torchrl-gdq ARGS`` exits 2 with one line ``torchrl-gdq: error: ...`` and no traceback."""
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("torchrl-gdq: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err


# --------------------------------------------------------------------- 8. typed overrides
@pytest.mark.parametrize("name", ["run #1", "0123", "12:30", "yes", "1e3", "[a]", "null"])
def test_a_string_override_is_taken_as_written(name):
    assert load_config(overrides=[f"logging.run_name={name}"]).logging.run_name == name


@pytest.mark.parametrize(
    "override, value",
    [
        ("env.n_robots=0123", 123),  # decimal, never YAML 1.1's octal 83
        ("replay.capacity=200_000", 200_000),
        ("optim.lr=3e-4", 3e-4),
        ("optim.lr=1", 1.0),
        ("logging.progress=False", False),
        ("model.num_cells=[64, 32]", (64, 32)),
        ("model.num_cells=64,32", (64, 32)),
        ("logging.backends=[]", ()),
        ("logging.backends=[csv, 'tensorboard']", ("csv", "tensorboard")),
    ],
)
def test_typed_overrides_are_read_by_their_field(override, value):
    key, _ = override.split("=", 1)
    section, field = key.split(".")
    assert getattr(getattr(load_config(overrides=[override]), section), field) == value


@pytest.mark.parametrize(
    "override",
    ["env.n_robots=12:30", "env.n_robots=0x10", "env.n_robots=1.0", "logging.progress=yes",
     "logging.progress=1", "model.num_cells=[64, x]", "optim.lr=fast"],
)  # fmt: skip
def test_typed_overrides_are_strict(override):
    with pytest.raises(ConfigError, match="has the wrong type"):
        load_config(overrides=[override])


# -------------------------------------------------------------- 7. non-finite values refused
@pytest.mark.parametrize("value", [".inf", "inf", "-inf", "nan", ".nan", "1e999"])
def test_a_non_finite_number_is_refused(value, tmp_path):
    with pytest.raises(ConfigError, match="optim.lr=.* is not allowed: expected a finite number"):
        load_config(overrides=[f"optim.lr={value}"])
    path = tmp_path / "c.yaml"
    path.write_text(f"optim:\n  lr: {value}\nalgo:\n  tau: {value}\n")
    if value in (".inf", ".nan"):  # what YAML reads as a float
        with pytest.raises(ConfigError, match="is not allowed: expected a finite number"):
            load_config(path)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_place_refuses_non_finite_poses_and_goals(bad):
    env = MultiRobotNavEnv(num_envs=1, n_robots=2, seed=0)
    pos = torch.tensor([[[-2.0, -2.0], [2.0, bad]]])
    for kwargs in ({"pos": pos}, {"theta": torch.tensor([[0.0, bad]])}, {"goal": pos.flip(1)}):
        before = env.pos.clone()
        with pytest.raises(ValueError, match=r"place\(\): \w+\[0, \d(, \d)?\] is (nan|inf)"):
            env.place(**kwargs)
        assert torch.equal(env.pos, before)


# -------------------------------------------------------- 9. named errors, one line, exit 2
def test_a_config_file_with_a_python_tag_or_bad_yaml_is_a_config_error(tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.yaml"
    evil.write_text(f'algo: !!python/object/apply:os.system ["touch {marker}"]\n')
    _cli_fails(["train", "--config", str(evil)], capsys, "evil.yaml", "python tags are refused")
    assert not marker.exists()
    broken = tmp_path / "broken.yaml"
    broken.write_text("algo: [gdq\nenv: {")
    _cli_fails(["train", "--config", str(broken)], capsys, "broken.yaml' is not valid YAML")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "name, text, fragment",
    [
        ("evil.yaml", "bounds: !!python/object/apply:os.system ['true']\n", "python tags"),
        ("broken.json", '{"bounds": [0, 0, 3, 3],', "cannot be read as JSON"),
        ("broken.yaml", "bounds: [0, 0\n", "cannot be read as YAML"),
        ("missing.json", None, "does not exist"),
    ],
)
def test_a_bad_map_file_is_a_map_error(tmp_path, capsys, name, text, fragment):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    with pytest.raises(MapError, match=fragment):
        Map.from_file(path)
    _cli_fails(["train", f"env.map={path}", f"logging.run_dir={tmp_path}"], capsys, fragment, name)
    assert [p.name for p in tmp_path.iterdir()] == ([name] if text is not None else [])


@pytest.mark.parametrize("flag, value", [("--steps", "0"), ("--num-envs", "0"), ("--seed", "-1")])
def test_eval_flags_out_of_range_are_refused(tmp_path, capsys, flag, value):
    _cli_fails(["eval", str(tmp_path), flag, value], capsys, f"eval {flag} {value} is not allowed")


def test_an_unknown_or_absent_device_is_refused(capsys, tmp_path):
    _cli_fails(["train", "device=banana", f"logging.run_dir={tmp_path}"], capsys, "device='banana'")
    with pytest.raises(ConfigError, match=r"device='cuda:99' is not available on this machine"):
        check_runnable(load_config(overrides=["device=cuda:99"]))
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------- 6. checked before training
def test_a_wrong_eval_map_is_refused_before_training(tmp_path):
    cfg = load_config(overrides=["env.n_robots=2", "eval.map=nowhere.json"])
    start = time.perf_counter()
    with pytest.raises(ConfigError, match="eval.map='nowhere.json' cannot be used: map file"):
        Trainer(cfg, tmp_path / "run")
    assert time.perf_counter() - start < 5 and not (tmp_path / "run").exists()
    small = {"bounds": [0, 0, 3, 3], "starts": [[0.5, 0.5]]}  # one start slot for two robots
    (tmp_path / "small.json").write_text(json.dumps(small))
    cfg = load_config(overrides=["env.n_robots=2", f"eval.map={tmp_path / 'small.json'}"])
    with pytest.raises(ConfigError, match="has 1 start slots but 2 robots"):
        Trainer(cfg, tmp_path / "run")


# ------------------------------------------------------------------------- 5. map limits
def _circles(n: int, side: float) -> dict:
    step = (side - 1) / 50
    circles = [
        {"center": [0.5 + (i % 50) * step, 0.5 + (i // 50 % 50) * step], "radius": 0.01}
        for i in range(n)
    ]
    return {"bounds": [0, 0, side, side], "circles": circles, "starts": [[0.2, 0.2], [side - 0.2, side - 0.2]]}  # fmt: skip


def test_map_element_counts_and_room_size_are_bounded():
    spent = 0.0
    for data, fragment in (
        (_circles(100_000, 4.7), "'circles' has 100000 entries: at most 1000"),
        ({**_circles(0, 4.7), "starts": [[1, 1]] * 1001}, "'starts' has 1001 entries"),
        (_circles(10, 140.0), "7840000 goal grid points 5 cm apart: at most 1000000"),
        (_circles(1000, 15.0), "point-element distances to validate: at most 20000000"),
    ):
        start = time.perf_counter()
        with pytest.raises(MapError, match=fragment):
            Map.from_dict(data)
        spent += time.perf_counter() - start
    assert spent < 1.0  # refused before any geometry (14 GB and minutes before the limits)
    many = Map("many", (0, 0, 4.7, 4.7), walls=(Wall((1, 1), (1.5, 1)),) * 600,
               segments=(Segment((2, 2), (2.5, 2)),) * 600, starts=(Start(0.5, 0.5),))  # fmt: skip
    with pytest.raises(MapError, match="has 1200 walls, boxes, circles and segments"):
        many.validate()


def test_map_validation_memory_is_bounded_whatever_the_elements(monkeypatch):
    """Validation computes point-element distances in chunks of at most ``_CHUNK_PAIRS``: no
    grid x elements tensor (1,000 circles in a 6.3 m room: 16e6 distances)."""
    largest = []
    original = Map.element_clearances

    def recording(self, points):
        out = original(self, points)
        largest.append(out.numel())
        return out

    monkeypatch.setattr(Map, "element_clearances", recording)
    m = Map.from_dict(_circles(1000, 6.3))
    assert m.validate(n_robots=2) is m
    assert max(largest) <= maps_module._CHUNK_PAIRS + 1001
    assert sum(largest) > 15_000_000  # every grid point against every element, in chunks
