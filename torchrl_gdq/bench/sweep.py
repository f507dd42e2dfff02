"""Multi-seed sweeps: algorithms x robot counts x seeds x maps, from one YAML file.

A sweep file names the overrides every run shares (``base``), the axes to cross, optional
overrides for particular axis values, and the greedy evaluation every run ends with::

    name: paper_quick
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
    keep_checkpoints: last      # last | all
    keep_final_buffer: false    # drop the replay buffer of a finished run (disk)

Each run is a :class:`~torchrl_gdq.train.Trainer` in ``RESULTS_DIR/<algo>-n<N>-s<seed>/``
(``-<map>`` is appended when the training map is not ``train``). A run is finished when its
``result.json`` exists; :func:`run_sweep` skips finished runs, continues a run that has a
checkpoint with :meth:`Trainer.resume <torchrl_gdq.train.Trainer.resume>` (bit-exact), and
starts the others. Runs go to local processes (``spawn``, one torch thread each) or, given an
address, to a Ray cluster (``pip install ray``; the results folder must then be on a file
system every node sees).

Example:
    >>> sweep = load_sweep("benchmarks/protocols/paper_quick.yaml")  # doctest: +SKIP
    >>> summary = run_sweep(sweep, "runs/bench/paper_quick", workers=2)  # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import os
import platform
import shutil
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "SweepError",
    "EvaluationSpec",
    "SweepSpec",
    "RunSpec",
    "SweepSummary",
    "load_sweep",
    "sweep_from_dict",
    "plan_runs",
    "run_sweep",
    "execute_run",
    "run_name",
    "RESULT_FILE",
    "ERROR_FILE",
]

RESULT_FILE = "result.json"  # the marker of a finished run
ERROR_FILE = "error.json"  # the traceback of the last failed attempt
RESULT_FORMAT = 1
AXES = ("algo", "n_robots", "seed", "map")
# the config key each axis sets
_AXIS_KEYS = {"algo": "algo.name", "n_robots": "env.n_robots", "seed": "seed", "map": "env.map"}
# config entries that may differ between the sweep and a run it continues (paths, display)
_IGNORED_IN_COMPARISON = ("logging", "threads", "device")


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


@dataclass
class SweepSummary:
    """What :func:`run_sweep` did, run names per outcome."""

    results_dir: Path
    runs: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # finished before this call
    started: list[str] = field(default_factory=list)  # trained from scratch
    resumed: list[str] = field(default_factory=list)  # continued from a checkpoint
    evaluated: list[str] = field(default_factory=list)  # training was done, only evaluated
    failed: dict[str, str] = field(default_factory=dict)  # name -> error message

    @property
    def ok(self) -> bool:
        return not self.failed


# ---------------------------------------------------------------------------------------------
# The sweep file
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
    axes.setdefault("algo", ["gdq"])
    axes.setdefault("n_robots", [4])
    axes.setdefault("seed", [0])
    axes.setdefault("map", ["train"])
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
    )
    plan_runs(spec, "unused")  # every run's config must be valid before anything starts
    return spec


def load_sweep(path: str | Path, overrides: Sequence[str] = ()) -> SweepSpec:
    """Read a sweep YAML file (``safe_load``) and apply ``key=value`` overrides."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file {str(path)!r} does not exist")
    return sweep_from_dict(yaml.safe_load(path.read_text()) or {}, overrides)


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


def plan_runs(spec: SweepSpec, results_dir: str | Path) -> list[RunSpec]:
    """Every run of the sweep, in a fixed order (seed-major, so that early results cover all
    algorithms and robot counts), each with a validated config.

    Raises:
        SweepError: a run's config is not valid (the message names the run and the key).
    """
    from torchrl_gdq.train.config import ConfigError, config_from_dict

    results_dir = Path(results_dir)
    axes = spec.axes
    runs = []
    for seed, map_, n, algo in itertools.product(
        axes["seed"], axes["map"], axes["n_robots"], axes["algo"]
    ):
        values = {"algo": algo, "n_robots": n, "seed": seed, "map": map_}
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


# ---------------------------------------------------------------------------------------------
# One run (executed in a worker process, a Ray task, or in-process)
def _comparable(cfg_dict: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cfg_dict.items() if k not in _IGNORED_IN_COMPARISON}


def _config_diff(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}: {vb!r} in the folder, {va!r} in the sweep")
    return out


def _check_same_config(spec: RunSpec, stored: dict[str, Any], what: str) -> None:
    from torchrl_gdq.train.config import config_from_dict, config_to_dict

    expected = _comparable(config_to_dict(config_from_dict(spec.config)))
    diff = _config_diff(expected, _comparable(config_to_dict(config_from_dict(stored))))
    if diff:
        raise SweepError(
            f"run {spec.name}: its {what} was made with another config ("
            + "; ".join(diff[:5])
            + (" ..." if len(diff) > 5 else "")
            + "). Use a new results folder, or delete that run folder to redo it."
        )


def _read_state(run_dir: Path) -> dict[str, Any] | None:
    """The latest checkpoint's state, or None when the run has no usable checkpoint."""
    from torchrl_gdq.train.checkpoint import CheckpointError, load_checkpoint

    if not (run_dir / "latest").is_file():
        return None
    try:
        state, _ = load_checkpoint(run_dir)
    except CheckpointError:
        return None
    return state


def _training_done(cfg, counters: dict[str, Any]) -> bool:
    return counters["frames"] >= cfg.total_frames or (
        cfg.time_budget_s > 0 and counters["train_time"] >= cfg.time_budget_s
    )


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float))
    os.replace(tmp, path)


def _git_commit() -> str:
    """The commit of the torchrl_gdq checkout (``+dirty`` with local changes), or ``unknown``."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _machine() -> dict[str, Any]:
    import torch
    import torchrl

    cpu = cpu_model()
    from importlib.metadata import PackageNotFoundError, version

    try:
        ours = version("torchrl-gdq")
    except PackageNotFoundError:  # pragma: no cover
        ours = "unknown"
    return {
        "git": _git_commit(),
        "host": socket.gethostname(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "torchrl_gdq": ours,
    }


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Train (or continue, or skip) one run, evaluate it greedily, write ``result.json``.

    Returns:
        ``{"name", "status", "resumed_from"}`` with ``status`` one of ``skipped`` (it was
        finished), ``started``, ``resumed`` (continued from a checkpoint at ``resumed_from``
        frames) or ``evaluated`` (its training was complete; only the evaluation was missing).

    On an exception, ``error.json`` (message and traceback) is written in the run folder and
    the exception is raised again; the checkpoints stay, so the next sweep continues the run.
    """
    run_dir = Path(spec.run_dir)
    if (run_dir / RESULT_FILE).is_file():
        return {"name": spec.name, "status": "skipped", "resumed_from": None}
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        return _execute(spec, run_dir)
    except BaseException as err:
        with contextlib.suppress(OSError):
            _write_json(
                run_dir / ERROR_FILE,
                {
                    "name": spec.name,
                    "error": f"{type(err).__name__}: {err}",
                    "traceback": traceback.format_exc(),
                    "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                },
            )
        raise


def _execute(spec: RunSpec, run_dir: Path) -> dict[str, Any]:
    import torch

    from torchrl_gdq.train import evaluate_checkpoint
    from torchrl_gdq.train.config import config_from_dict, config_to_dict

    torch.set_num_threads(1)
    cfg = config_from_dict(spec.config)
    wall_start = time.perf_counter()
    state = _read_state(run_dir)
    resumed_from = None
    from torchrl_gdq.train import Trainer

    if state is not None:
        _check_same_config(spec, state["config"], "checkpoint")
        if _training_done(cfg, state["counters"]):
            status = "evaluated"
        else:
            status, resumed_from = "resumed", int(state["counters"]["frames"])
            trainer = Trainer.resume(run_dir)
            trainer.train()
            del trainer
    else:
        # nothing usable in the folder (killed before its first checkpoint): start afresh
        for path in run_dir.iterdir():
            if path.name != ERROR_FILE:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        status = "started"
        trainer = Trainer(cfg, run_dir)
        trainer.train()
        del trainer
    state = _read_state(run_dir)
    if state is None:  # pragma: no cover - train() always ends with a checkpoint
        raise SweepError(f"run {spec.name} finished training without a readable checkpoint")
    ckpt_name = (run_dir / "latest").read_text().strip()

    ev = spec.evaluation
    evals = {}
    for map_ in ev.maps:
        evals[map_] = evaluate_checkpoint(
            run_dir, map=map_, steps=ev.steps, num_envs=ev.num_envs, seed=ev.seed
        )
    history = state["history"]
    last = history[-1] if history else {}
    c = state["counters"]
    result = {
        "format": RESULT_FORMAT,
        "name": spec.name,
        "env": cfg.env.name,
        "algo": spec.algo,
        "n_robots": spec.n_robots,
        "seed": spec.seed,
        "map": spec.map,
        "frames": int(c["frames"]),
        "updates": int(c["updates"]),
        "train_time_s": float(c["train_time"]),
        "epochs_per_robot": float(last.get("train/epochs", float("nan"))) / spec.n_robots,
        "train": {k[6:]: float(v) for k, v in last.items() if k.startswith("train/")},
        "eval": {m: {k: float(v) for k, v in r.items()} for m, r in evals.items()},
        "evaluation": {**dataclasses.asdict(ev), "maps": list(ev.maps)},
        "status": status,
        "resumed_from": resumed_from,
        "checkpoint": ckpt_name,
        "wall_time_s": time.perf_counter() - wall_start,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": _machine(),
        "config": config_to_dict(cfg),
    }
    _write_json(run_dir / RESULT_FILE, result)
    (run_dir / ERROR_FILE).unlink(missing_ok=True)
    if not spec.keep_final_buffer:
        buffer = run_dir / ckpt_name / "buffer"
        if buffer.is_dir():
            doomed = buffer.with_name(".buffer-deleting")
            os.replace(buffer, doomed)
            shutil.rmtree(doomed, ignore_errors=True)
    return {"name": spec.name, "status": status, "resumed_from": resumed_from}


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """End this process within ``poll_s`` of its parent's death (``kill``, out of memory).

    Otherwise a worker of a killed sweep trains on to the end of its run, on a core that the
    next sweep counts as free, into a run folder that the next sweep takes over.
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker() -> None:
    """Each worker process: one torch thread, wandb offline, gone with the sweep."""
    _exit_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    os.environ.setdefault("WANDB_MODE", "offline")
    import torch

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)


def _ray_execute(spec: RunSpec) -> dict[str, Any]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("WANDB_MODE", "offline")
    import torch

    torch.set_num_threads(1)
    return execute_run(spec)


# ---------------------------------------------------------------------------------------------
# The sweep
class _Progress:
    """tqdm bar over runs: done / running / left (and failed)."""

    def __init__(self, total: int, done: int, enabled: bool) -> None:
        self.total, self.done, self.running, self.failed = total, done, 0, 0
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done, unit="run", dynamic_ncols=True)
            self._post()

    def _post(self) -> None:
        if self.bar is not None:
            left = self.total - self.done - self.running - self.failed
            post = {"done": self.done, "running": self.running, "left": left}
            if self.failed:
                post["failed"] = self.failed
            self.bar.set_postfix(post)

    def start(self) -> None:
        self.running += 1
        self._post()

    def finish(self, ok: bool) -> None:
        self.running -= 1
        if ok:
            self.done += 1
            if self.bar is not None:
                self.bar.update(1)
        else:
            self.failed += 1
        self._post()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _lock(results_dir: Path) -> Path:
    """One sweep at a time per results folder (a stale lock of a dead process is taken over)."""
    lock = results_dir / ".sweep.lock"
    me = f"{socket.gethostname()}:{os.getpid()}"
    if lock.is_file():
        owner = lock.read_text().strip()
        host, _, pid = owner.partition(":")
        alive = False
        if host == socket.gethostname() and pid.isdigit():
            try:
                os.kill(int(pid), 0)
                alive = int(pid) != os.getpid()
            except OSError:
                alive = False
        if alive:
            raise SweepError(f"another sweep ({owner}) is running in {results_dir}")
    lock.write_text(me + "\n")
    return lock


def _record(summary: SweepSummary, out: dict[str, Any]) -> None:
    getattr(summary, out["status"]).append(out["name"])


def run_sweep(
    sweep: SweepSpec | str | Path,
    results_dir: str | Path,
    workers: int = 2,
    ray_address: str | None = None,
    progress: bool = True,
    overrides: Sequence[str] = (),
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> SweepSummary:
    """Run every unfinished run of ``sweep`` into ``results_dir``; resumable.

    Args:
        sweep: a :class:`SweepSpec` or the path of a sweep YAML file.
        results_dir: one folder per run is made in it, plus ``sweep.yaml`` (the resolved sweep).
        workers: runs at once. Local: processes (``spawn``, 1 torch thread each); ``0`` runs
            them one after the other in this process (debugging, tests). With Ray: tasks in
            flight at once.
        ray_address: a Ray cluster address (``"auto"``, ``"ray://host:10001"``; ``"local"``
            starts one here). Needs ``pip install ray``.
        progress: show a tqdm bar of runs done / running / left.
        overrides: ``key=value`` overrides (as in :func:`sweep_from_dict`) when ``sweep`` is a path.
        on_result: called in this process with each run's outcome dict.

    Returns:
        a :class:`SweepSummary`; failed runs are listed with their error (their folders hold
        ``error.json``) and are retried, from their last checkpoint, by the next call.
    """
    spec = sweep if isinstance(sweep, SweepSpec) else load_sweep(sweep, overrides)
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    runs = plan_runs(spec, results_dir)
    lock = _lock(results_dir)
    try:
        (results_dir / "sweep.yaml").write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False))
        summary = SweepSummary(results_dir=results_dir, runs=[r.name for r in runs])
        pending = []
        for r in runs:
            result = Path(r.run_dir) / RESULT_FILE
            if result.is_file():
                _check_same_config(r, json.loads(result.read_text())["config"], "result.json")
                summary.skipped.append(r.name)
            else:
                pending.append(r)
        bar = _Progress(len(runs), len(summary.skipped), progress)
        try:
            if ray_address:
                _run_ray(pending, ray_address, workers, bar, summary, on_result)
            elif workers <= 0:
                _run_inline(pending, bar, summary, on_result)
            else:
                _run_local(pending, workers, bar, summary, on_result)
        finally:
            bar.close()
    finally:
        lock.unlink(missing_ok=True)
    return summary


def _done(summary, bar, on_result, spec: RunSpec, out=None, err=None) -> None:
    if err is None:
        _record(summary, out)
        bar.finish(True)
        if on_result is not None:
            on_result(out)
    else:
        summary.failed[spec.name] = f"{type(err).__name__}: {err}"
        bar.finish(False)
        print(f"run {spec.name} failed: {type(err).__name__}: {err}", file=sys.stderr)


def _run_inline(pending: Iterable[RunSpec], bar, summary, on_result) -> None:
    for spec in pending:
        bar.start()
        try:
            out = execute_run(spec)
        except (KeyboardInterrupt, SweepError):
            raise
        except Exception as err:  # noqa: BLE001 - reported, the sweep goes on
            _done(summary, bar, on_result, spec, err=err)
        else:
            _done(summary, bar, on_result, spec, out)


def _run_local(pending: list[RunSpec], workers: int, bar, summary, on_result) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(pending)
    ctx = multiprocessing.get_context("spawn")
    while queue:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker)
        in_flight: dict[Any, RunSpec] = {}
        broken = False
        try:
            while queue or in_flight:
                while queue and len(in_flight) < workers and not broken:
                    spec = queue.pop(0)
                    in_flight[pool.submit(execute_run, spec)] = spec
                    bar.start()
                if not in_flight:
                    break
                finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                for fut in finished:
                    spec = in_flight.pop(fut)
                    try:
                        out = fut.result()
                    except BrokenProcessPool as err:  # a worker died (killed, out of memory)
                        broken = True
                        _done(summary, bar, on_result, spec, err=err)
                    except SweepError:
                        raise
                    except Exception as err:  # noqa: BLE001
                        _done(summary, bar, on_result, spec, err=err)
                    else:
                        _done(summary, bar, on_result, spec, out)
                if broken and not in_flight:
                    break  # a fresh pool for what is left
        except BaseException:  # Ctrl-C, SweepError: cancelling a future does not stop its run
            running = list((getattr(pool, "_processes", None) or {}).values())  # private
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in running:
                proc.terminate()
            raise
        pool.shutdown(wait=True)


def _run_ray(pending: list[RunSpec], address: str, workers: int, bar, summary, on_result) -> None:
    try:
        import ray
    except ImportError as err:
        raise SweepError(
            f"--ray-address {address!r} needs Ray, which is not installed: "
            "pip install 'ray>=2.9' (an optional dependency; local runs need nothing more)"
        ) from err
    started_here = not ray.is_initialized()
    if started_here:
        if address == "local":
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
        queue = list(pending)
        limit = workers if workers > 0 else len(queue)
        in_flight: dict[Any, RunSpec] = {}
        while queue or in_flight:
            while queue and len(in_flight) < limit:
                spec = queue.pop(0)
                in_flight[remote.remote(spec)] = spec
                bar.start()
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in ready:
                spec = in_flight.pop(ref)
                try:
                    out = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - RayTaskError wraps the cause
                    _done(summary, bar, on_result, spec, err=err)
                else:
                    _done(summary, bar, on_result, spec, out)
    finally:
        if started_here:
            ray.shutdown()
