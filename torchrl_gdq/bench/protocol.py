"""Protocol files: algorithms x robot counts x seeds x maps, from one YAML file.

A protocol (sweep) file names the overrides every run shares (``base``), the axes to cross,
optional overrides for particular axis values, and the greedy evaluation every run ends with::

    name: my_protocol
    cost: "18 runs x 270 s of training; ~50 min on 2 cores with --workers 2"
    base:                       # any TrainConfig key, nested or dotted
      env.name: navigation
      time_budget_s: 270
    axes:
      algo: [gdq, qmix]
      n_robots: [2, 4, 8]
      seed: [0, 1, 2]
      map: [train]              # the training map (default: [train])
    per_value:                  # extra overrides for one value of one axis
      n_robots:
        8: {replay.capacity: 100000}
    evaluation:                 # after training, greedy, same goals for every algorithm
      maps: [test]
      steps: 1000
      num_envs: 8
      seed: 12345
    machines: separate          # several machines' results: separate rows, or pooled
    keep_checkpoints: last      # last | all
    keep_final_buffer: false    # drop the replay buffer of a finished run (disk)

:func:`plan_runs` turns a :class:`SweepSpec` into one :class:`RunSpec` per run, each named
``<algo>-n<N>-s<seed>`` (``-<map>`` appended when the training map is not ``train``).
A protocol's hash (:func:`protocol_sha256`, recorded with every sweep and contribution) covers
what it runs, not its prose: ``description`` and ``cost`` can be corrected, or the cost
measured and stated after the runs, without making the runs another protocol's.
``machines: pooled`` suits a protocol whose budget is in frames (a machine changes only the
time a run takes); ``separate`` (the default) suits a time budget, where a faster machine
trains further.

Example:
    >>> spec = sweep_from_dict({"axes": {"algo": ["gdq", "qmix"], "n_robots": [2], "seed": [0, 1]}})
    >>> [r.name for r in plan_runs(spec, "runs/bench/tiny")]
    ['gdq-n2-s0', 'qmix-n2-s0', 'gdq-n2-s1', 'qmix-n2-s1']
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "AXES",
    "REPO",
    "EvaluationSpec",
    "RunSpec",
    "SweepError",
    "SweepSpec",
    "load_sweep",
    "plan_runs",
    "run_grid",
    "run_name",
    "protocol_sha256",
    "repo_path",
    "sweep_from_dict",
]

AXES = ("algo", "n_robots", "seed", "map")
# the config key each axis sets
_AXIS_KEYS = {"algo": "algo.name", "n_robots": "env.n_robots", "seed": "seed", "map": "env.map"}
DEFAULT_AXES = {"algo": ["gdq"], "n_robots": [4], "seed": [0], "map": ["train"]}
MACHINES = ("separate", "pooled")
_PROVENANCE_KEYS = ("protocol_file", "protocol_sha256", "overrides")


class SweepError(ValueError):
    """A sweep file that cannot be run, or a results folder that does not match it."""


@dataclass
class EvaluationSpec:
    """The greedy evaluation every run ends with (``evaluate_checkpoint`` per map)."""

    maps: tuple[str, ...] = ("test",)
    steps: int = 1000
    num_envs: int = 8
    seed: int = 12345  # the same goal sequence for every algorithm and seed


@dataclass
class SweepSpec:
    """A parsed sweep file (see the module docstring for the layout)."""

    name: str = "sweep"
    description: str = ""
    cost: str = ""
    base: dict[str, Any] = field(default_factory=dict)
    axes: dict[str, list[Any]] = field(default_factory=dict)
    per_value: dict[str, dict[Any, dict[str, Any]]] = field(default_factory=dict)
    evaluation: EvaluationSpec = field(default_factory=EvaluationSpec)
    keep_checkpoints: str = "last"
    keep_final_buffer: bool = False
    machines: str = "separate"  # several machines' results: "separate" rows or "pooled"
    # where the sweep came from (set by load_sweep, kept in the results folder's sweep.yaml)
    protocol_file: str = ""
    protocol_sha256: str = ""
    overrides: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["evaluation"]["maps"] = list(self.evaluation.maps)
        return d


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: what to train, where, and how to evaluate it (picklable)."""

    name: str
    run_dir: str
    algo: str
    n_robots: int
    seed: int
    map: str
    config: dict[str, Any]  # flat dotted keys -> values, for ``config_from_dict``
    evaluation: EvaluationSpec
    keep_checkpoints: str = "last"
    keep_final_buffer: bool = False


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mapping or list of ``key=value`` strings -> ``{dotted.key: value}``."""
    from torchrl_gdq.train.config import _parse_value

    if data is None:
        return {}
    if isinstance(data, (list, tuple)):
        out: dict[str, Any] = {}
        for item in data:
            if not isinstance(item, str) or "=" not in item:
                raise SweepError(f"override {item!r} is not of the form key=value")
            key, text = item.split("=", 1)
            out[prefix + key.strip()] = _parse_value(text.strip())
        return out
    if not isinstance(data, dict):
        raise SweepError(f"expected a mapping of config keys, got {data!r}")
    out = {}
    for key, value in data.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, full + "."))
        else:
            out[full] = value
    return out


def sweep_from_dict(data: dict[str, Any], overrides: Sequence[str] = ()) -> SweepSpec:
    """Build and check a :class:`SweepSpec` from a parsed sweep file and overrides.

    ``overrides`` are ``key=value`` strings: ``axes.seed=[0,1]`` and ``evaluation.steps=200``
    change the sweep, anything else (``total_frames=1000``) is added to ``base``.
    """
    from torchrl_gdq.train.config import _parse_value

    if not isinstance(data, dict):
        raise SweepError(f"a sweep file must be a mapping, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(SweepSpec)}
    unknown = set(data) - known
    if unknown:
        raise SweepError(f"unknown sweep keys {sorted(unknown)}: expected some of {sorted(known)}")
    data = {**data}
    base = _flatten(data.get("base"))
    axes = {
        k: list(v) if isinstance(v, (list, tuple)) else [v]
        for k, v in (data.get("axes") or {}).items()
    }
    evaluation = dict(data.get("evaluation") or {})
    for item in overrides:
        if "=" not in item:
            raise SweepError(f"override {item!r} is not of the form key=value")
        key, text = (s.strip() for s in item.split("=", 1))
        value = _parse_value(text)
        if key.startswith("axes."):
            axes[key[5:]] = list(value) if isinstance(value, (list, tuple)) else [value]
        elif key.startswith("evaluation."):
            evaluation[key[11:]] = value
        elif key in ("keep_checkpoints", "keep_final_buffer", "name"):
            data[key] = value
        else:
            base[key] = value
    bad_axes = set(axes) - set(AXES)
    if bad_axes:
        raise SweepError(f"unknown axes {sorted(bad_axes)}: expected some of {list(AXES)}")
    for key in _AXIS_KEYS.values():
        if key in base:
            raise SweepError(f"base sets {key!r}, which an axis sets: put it under axes instead")
    axes = {**DEFAULT_AXES, **axes}
    for k, values in axes.items():
        if not values:
            raise SweepError(f"axis {k!r} is empty")
        if len(set(map(str, values))) != len(values):
            raise SweepError(f"axis {k!r} repeats a value: {values}")
    for k in ("n_robots", "seed"):
        for v in axes[k]:
            if isinstance(v, bool) or not isinstance(v, int):
                raise SweepError(f"axes.{k} must hold integers, got {v!r}")
    per_value: dict[str, dict[Any, dict[str, Any]]] = {}
    for axis, table in (data.get("per_value") or {}).items():
        if axis not in AXES:
            raise SweepError(f"per_value.{axis}: not an axis (expected one of {list(AXES)})")
        per_value[axis] = {}
        for value, over in (table or {}).items():
            if value not in axes[axis]:
                raise SweepError(f"per_value.{axis}.{value}: {value!r} is not in axes.{axis}")
            per_value[axis][value] = _flatten(over)
    try:
        ev = EvaluationSpec(**evaluation)
    except TypeError as err:
        raise SweepError(f"evaluation: {err}") from err
    ev.maps = tuple([ev.maps] if isinstance(ev.maps, str) else ev.maps)
    if not ev.maps or ev.steps < 1 or ev.num_envs < 1:
        raise SweepError(f"evaluation needs maps, steps >= 1 and num_envs >= 1, got {ev}")
    keep = data.get("keep_checkpoints", "last")
    if keep not in ("last", "all"):
        raise SweepError(f"keep_checkpoints={keep!r}: expected 'last' or 'all'")
    machines = data.get("machines", "separate")
    if machines not in MACHINES:
        raise SweepError(f"machines={machines!r}: expected one of {list(MACHINES)}")
    spec = SweepSpec(
        name=str(data.get("name", "sweep")),
        description=str(data.get("description", "")),
        cost=str(data.get("cost", "")),
        base=base,
        axes=axes,
        per_value=per_value,
        evaluation=ev,
        keep_checkpoints=keep,
        keep_final_buffer=bool(data.get("keep_final_buffer", False)),
        machines=machines,
        protocol_file=str(data.get("protocol_file", "")),
        protocol_sha256=str(data.get("protocol_sha256", "")),
        overrides=[*(data.get("overrides") or ()), *overrides],
    )
    plan_runs(spec, "unused")  # every run's config must be valid before anything starts
    return spec


def load_sweep(path: str | Path, overrides: Sequence[str] = ()) -> SweepSpec:
    """Read a sweep YAML file (``safe_load``) and apply ``key=value`` overrides; the spec
    records the file (:func:`repo_path`), its :func:`protocol_sha256` and the overrides (none
    when they only set what the file says)."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file {str(path)!r} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise SweepError(f"sweep file {str(path)!r} is not a mapping")
    for key in _PROVENANCE_KEYS:
        if key in data:
            raise SweepError(f"sweep file {str(path)!r} sets {key!r}, which load_sweep records")
    spec = sweep_from_dict(data, overrides)
    if overrides and _same_sweep(spec, sweep_from_dict(data)):
        spec.overrides = []  # overrides that set what the file says: the protocol as it is
    spec.protocol_file, spec.protocol_sha256 = repo_path(path), protocol_sha256(path)
    return spec


def _same_sweep(a: SweepSpec, b: SweepSpec) -> bool:
    """Whether two specs run the same sweep (their provenance aside)."""
    da, db = a.to_dict(), b.to_dict()
    for key in _PROVENANCE_KEYS:
        da.pop(key), db.pop(key)
    return da == db


REPO = Path(__file__).resolve().parents[2]  # the repository root of an editable install


def repo_path(path: str | Path) -> str:
    """``path`` in POSIX form relative to the git work tree that holds it, else the package's
    repository or the working directory: how sweeps, manifests and reports name a file, the
    same on every machine and in every clone.

    Example:
        >>> repo_path(REPO / "benchmarks" / "protocols" / "tiny.yaml")
        'benchmarks/protocols/tiny.yaml'
    """
    path = Path(path).resolve()
    git_roots = [p for p in path.parents if (p / ".git").exists()]
    for root in (*git_roots[:1], REPO, Path.cwd().resolve()):
        if path.is_relative_to(root):
            return path.relative_to(root).as_posix()
    return path.as_posix()


_PROSE_KEYS = ("description", "cost")  # what a protocol says of itself: not in its hash


def protocol_sha256(path: str | Path) -> str:
    """The sha256, in hex, of what a protocol file runs: its YAML mapping without the prose keys
    ``description`` and ``cost``, as canonical JSON (comments and layout do not count either)."""
    data = yaml.safe_load(Path(path).read_text())
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if k not in _PROSE_KEYS}
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def run_name(algo: str, n_robots: int, seed: int, map: str = "train") -> str:
    """``<algo>-n<N>-s<seed>``, with ``-<map>`` when the training map is not ``train``.

    Example:
        >>> run_name("gdq", 4, 0), run_name("qmix", 8, 3, "maps/corridor.json")
        ('gdq-n4-s0', 'qmix-n8-s3-corridor')
    """
    name = f"{algo}-n{n_robots}-s{seed}"
    if str(map) != "train":
        name += "-" + "".join(c if c.isalnum() or c in "_." else "_" for c in Path(map).stem)
    return name


def run_grid(axes: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """The axis values of every run, seed-major (missing axes take :data:`DEFAULT_AXES`).

    Example:
        >>> [run_name(**v) for v in run_grid({"algo": ["gdq", "qmix"], "seed": [0, 1]})]
        ['gdq-n4-s0', 'qmix-n4-s0', 'gdq-n4-s1', 'qmix-n4-s1']
    """
    axes = {**DEFAULT_AXES, **axes}
    return [
        {"algo": algo, "n_robots": n, "seed": seed, "map": map_}
        for seed, map_, n, algo in itertools.product(
            axes["seed"], axes["map"], axes["n_robots"], axes["algo"]
        )
    ]


def plan_runs(spec: SweepSpec, results_dir: str | Path) -> list[RunSpec]:
    """Every run of the sweep, in a fixed order (seed-major, so that early results cover all
    algorithms and robot counts), each with a validated config.

    Raises:
        SweepError: a run's config is not valid (the message names the run and the key).
    """
    from torchrl_gdq.train.config import ConfigError, config_from_dict

    results_dir = Path(results_dir)
    runs = []
    for values in run_grid(spec.axes):
        algo, n, seed, map_ = (values[a] for a in AXES)
        name = run_name(algo, n, seed, map_)
        config = dict(spec.base)
        for axis, value in values.items():
            config.update(spec.per_value.get(axis, {}).get(value, {}))
        config.update({_AXIS_KEYS[a]: v for a, v in values.items()})
        config.update(
            {
                "logging.run_dir": str(results_dir),
                "logging.run_name": name,
                "logging.progress": False,
                "checkpoint.keep_last": 1 if spec.keep_checkpoints == "last" else 0,
            }
        )
        try:
            config_from_dict(config)
        except ConfigError as err:
            raise SweepError(f"run {name}: {err}") from err
        runs.append(
            RunSpec(
                name=name,
                run_dir=str(results_dir / name),
                algo=str(algo),
                n_robots=int(n),
                seed=int(seed),
                map=str(map_),
                config=config,
                evaluation=spec.evaluation,
                keep_checkpoints=spec.keep_checkpoints,
                keep_final_buffer=spec.keep_final_buffer,
            )
        )
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise SweepError(f"two runs share a folder name: {names}")
    return runs
