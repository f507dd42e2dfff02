"""Validated training configuration: dataclasses, YAML files and ``key=value`` overrides.

Every field has a type and, where it matters, a range or a set of choices. Unknown keys, wrong
types and impossible values are refused with a :class:`ConfigError` naming the key, the value
and what is allowed. The module is one concept, the config as validated data: its sections,
presets, ranges, the reading of files and overrides, and the checks made before a run starts.

Example:
    >>> cfg = load_config(overrides=["algo=qmix", "env.n_robots=2", "replay.batch_size=64"])
    >>> cfg.algo.name, cfg.env.n_robots, cfg.replay.batch_size
    ('qmix', 2, 64)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

__all__ = [
    "ConfigError",
    "TrainConfig",
    "load_config",
    "config_to_dict",
    "config_from_dict",
    "save_config",
    "ALGO_PRESETS",
    "check_runnable",
    "check_same_config",
    "config_changes",
    "ENV_PRESETS",
]


class ConfigError(ValueError):
    """A configuration key, type or value that cannot be used; the message names it.

    Examples:
        >>> try:
        ...     load_config(overrides=["algo=ppo"])
        ... except ConfigError as err:
        ...     print(err)
        algo.name='ppo' is not allowed: expected one of ['gdq', 'gdq_paper', 'qmix', 'vdn', 'iql']
    """


@dataclass
class EnvConfig:
    """Which task, and how many copies of it run side by side."""

    name: Literal["navigation", "coop_nav"] = "navigation"
    map: str = "train"  # built-in map name or a JSON/YAML file (navigation)
    n_robots: int = 4
    num_envs: int = 16
    epoch_timeout: int = 500  # steps per robot epoch (navigation)
    horizon: int = 2000  # env steps before a global truncation
    history: int = 0  # observation window for the recurrent core (0: none)
    lidar_noise: float = 0.0
    # 0.12 / range: GDQ N=4 72-73 % at 150k env steps (2 seeds) against 59 % with range / 3.5
    lidar_encoding: Literal["range", "inverse", "log"] = "inverse"
    # navigation: one head of 25 joint actions instead of two branches of 5
    flat_actions: bool = False
    # navigation: the progress reward's distance to the goal, straight (the paper) or around
    # obstacles (reached the learning-speed goals where the straight line did not, stability notes)
    progress: Literal["euclidean", "geodesic"] = "geodesic"
    # navigation: each robot paid (1 - s) * its own reward + s * the room's mean (0: the paper)
    reward_sharing: float = 0.0
    # navigation, domain randomisation of the training env (torchrl_gdq.envs.perturb; the lidar
    # noise above is the env's own): rays that lose their return, read as max range or zero
    ray_dropout: float = 0.0
    ray_dropout_value: Literal["max", "zero"] = "max"
    control_delay: int = 0  # actions executed this many control steps late
    velocity_noise: float = 0.0  # probability that a branch's velocity is one table step off
    backend: Literal["vmas", "pettingzoo"] = "vmas"  # coop_nav only
    max_steps: int = 25  # coop_nav episode length


@dataclass
class ModelConfig:
    """The robots' dueling, action-branching Q-network."""

    core: Literal["mlp", "stack", "lstm"] = "mlp"  # stack: an MLP over the last env.history obs
    num_cells: tuple[int, ...] = (128, 128)  # MLP core hidden layers
    activation: Literal["relu", "tanh", "elu"] = "relu"
    stream_cells: int = 64  # hidden layer of each V / A stream (0: linear heads)
    share_params: bool = False


@dataclass
class GDQConfig:
    """GDQ's own keys, ``algo.gdq.*``: the presets ``algo=gdq`` and ``algo=gdq_paper`` set them.

    See the docs page "Global Dueling Q-learning" for the equations these keys choose between.
    """

    # what the estimator fits: V_G + Ã(s, a) to the robots' kind of target (action), or V_G to
    # R + gamma^n V_G' (state, the paper)
    fit: Literal["action", "state"] = "action"
    global_value_weight: float = 1.0  # share w of V_G' in each robot's target (1: the paper)
    team_reward: Literal["mean", "sum"] = "mean"  # R of a joint estimator: mean or sum of G_i
    # algo=gdq_paper: one V_G,i per robot from its own return (the paper's bold r), or one
    # joint V_G of the team reward (algo=gdq is per robot by construction)
    output: Literal["per_agent", "joint"] = "per_agent"


@dataclass
class AlgoConfig:
    """The learning rule. Only ``loss`` and the mixer differ between algorithms.

    ``gdq``: GDQ with the navigation estimator ``V_G,i = V_i + w mean_{j != i} V_j + b``;
    ``gdq_paper``: GDQ with the paper's estimator, an MLP of two 64-unit layers over all V_j;
    ``qmix``, ``vdn``, ``iql``: the baselines on the same networks.
    """

    name: Literal["gdq", "gdq_paper", "qmix", "vdn", "iql"] = "gdq"
    gamma: float = 0.99
    n_step: int = 10  # env steps per n-step return (stopped at the robot's collision)
    loss_function: Literal["l2", "smooth_l1"] = "smooth_l1"
    # target copies of the networks compute the bootstrap, with double-Q selection (the
    # losses' delay_value)
    agent_target: bool = True
    # GDQ and IQL: fit the mean of the branches' Q_i^d(s, a_d) to y_i (the utility VDN and QMIX
    # mix), or every branch (Tavakoli et al.)
    branch_loss: Literal["each", "mean"] = "mean"
    target_update: Literal["soft", "hard"] = "soft"
    tau: float = 0.005  # soft update rate
    hard_update_interval: int = 500  # optimisation steps between hard updates
    # QMIX / VDN bootstrap mask: agents (bootstrap while any robot is alive) or survival
    # (scaled by the surviving share); auto: survival for QMIX, agents for VDN
    mixer_termination: Literal["auto", "agents", "survival"] = "auto"
    mixing_embed_dim: int = 32  # QMIX
    gdq: GDQConfig = field(default_factory=GDQConfig)


@dataclass
class ReplayConfig:
    """Prioritized replay of n-step transitions."""

    capacity: int = 200_000
    batch_size: int = 256
    prioritized: bool = True
    alpha: float = 0.6
    beta_start: float = 0.4
    beta_end: float = 1.0  # reached at total_frames (a run that its time budget ends stops short)
    warmup_frames: int = 2_000  # transitions collected before the first update


@dataclass
class OptimConfig:
    """Adam with gradient clipping and an optional schedule."""

    lr: float = 1e-3
    grad_clip: float = 10.0  # max gradient norm (0: off)
    lr_schedule: Literal["constant", "linear", "cosine"] = "constant"
    lr_end_factor: float = 0.1
    updates_per_batch: int = 4  # optimisation steps per collected batch


@dataclass
class ExplorationConfig:
    """Linear epsilon schedule, per robot and per branch."""

    eps_start: float = 1.0
    eps_end: float = 0.01  # GDQ N=4, 100-180k env steps: 73.3 % against 68.9 % with 0.05 (2 seeds)
    anneal_frames: int = 60_000


@dataclass
class EvalConfig:
    """Periodic greedy evaluation (on the unseen map for navigation)."""

    map: str = "test"
    interval_frames: int = 50_000  # 0: only at the end
    num_envs: int = 8
    steps: int = 1000
    seed: int = 12345  # the same goals for every algorithm
    gif: bool = True


@dataclass
class LoggingConfig:
    """Where metrics go."""

    run_dir: str = "runs"
    run_name: str = ""  # default: <algo>-n<robots>-s<seed>-<time>
    backends: tuple[str, ...] = ("csv",)  # any of csv, wandb, tensorboard
    wandb_mode: Literal["offline", "online", "disabled"] = "offline"
    wandb_project: str = "torchrl_gdq"
    interval_frames: int = 5_000
    progress: bool = True


@dataclass
class CheckpointConfig:
    """Periodic, atomic checkpoints that resume bit-for-bit."""

    interval_frames: int = 100_000  # 0: only the final one
    keep_buffer: bool = True  # include the replay buffer with its priorities
    keep_last: int = 2  # periodic checkpoints kept on disk, newest first (0: keep all)


@dataclass
class TrainConfig:
    """The whole run. ``total_frames`` counts env steps of all robots' teams (one per env).

    Sections (each a dataclass): ``env``, ``model``, ``algo``, ``replay``, ``optim``,
    ``exploration``, ``eval``, ``logging``, ``checkpoint``; and the top-level ``seed``,
    ``device``, ``total_frames``, ``time_budget_s``, ``frames_per_batch``, ``threads``. Ranges
    are checked on construction and after every override.

    Examples:
        >>> cfg = TrainConfig()
        >>> cfg.algo.name, cfg.env.n_robots, cfg.replay.batch_size
        ('gdq', 4, 256)
        >>> TrainConfig(frames_per_batch=100)
        Traceback (most recent call last):
        ...
        torchrl_gdq.train.config.ConfigError: frames_per_batch=100 is not a multiple of env.num_envs=16: expected a multiple
    """

    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    seed: int = 0
    device: str = "cpu"
    total_frames: int = 300_000
    time_budget_s: float = 0.0  # stop after this many seconds of training (0: no limit)
    frames_per_batch: int = 128  # transitions per collector batch (a multiple of num_envs)
    threads: int = 1  # torch threads of the training process
    # 0: collect in the training process (bit-exact resume); 1: a collector process runs the
    # envs and the policy beside the learner (both cores busy; resume restarts the episodes)
    collector_processes: int = 0

    def __post_init__(self) -> None:
        _check_ranges(self)


# What each GDQ preset sets, over the task's defaults (the user's keys win over both).
ALGO_PRESETS: dict[str, dict[str, Any]] = {
    "gdq": {"algo.gdq.fit": "action", "algo.gdq.output": "per_agent"},
    "gdq_paper": {"algo.gdq.fit": "state"},
}
# The defaults of each task, where they differ from the dataclasses' (navigation) ones: applied
# before a config file and the overrides, which win. coop_nav: the paper's section III-C (3
# agents; every network 2 hidden layers of 64 tanh units; Adam's default learning rate; GDQ with
# the paper's estimator and one team value, the task's reward being shared), then ours for
# 25-step episodes on batched VMAS worlds (benchmarks/protocols/coop_nav_vmas.yaml):
# 150k env steps and ~4.7k updates. The returns are large (VMAS: about -5.7 per step for a
# random policy): gamma 0.95 (the particle envs' own, MADDPG) keeps |V| near 100 instead of
# 500, and an L2 TD loss (PyMARL's, whose VDN/QMIX the paper ran) keeps the values' state
# dependence learning while their mean still moves, where smooth L1 only passes the sign of
# every TD error. The coop_nav protocols and examples/coop_nav.py train with relu.
ENV_PRESETS: dict[str, dict[str, Any]] = {
    "navigation": {},
    "coop_nav": {
        "env.n_robots": 3,
        "model.num_cells": [64, 64],
        "model.activation": "tanh",
        "model.stream_cells": 0,
        "optim.lr": 1e-3,
        "algo.gamma": 0.95,
        "algo.loss_function": "l2",
        "algo.n_step": 3,  # 25-step episodes; the navigation default (10) is tuned for 500-step epochs
        "algo.name": "gdq_paper",
        "algo.gdq.output": "joint",  # the shared reward of the task: one team value
        "env.num_envs": 32,
        "frames_per_batch": 256,  # 8 steps of the 32 envs
        "optim.updates_per_batch": 8,  # 1 update per 32 env steps, ~8 replays per transition
        "replay.capacity": 100_000,
        "exploration.eps_end": 0.05,  # the protocol's calibration
        "exploration.anneal_frames": 60_000,  # epsilon 1 -> 0.05 over the first 40 %
        "total_frames": 150_000,  # 6000 episodes
        "logging.interval_frames": 5_120,
        "eval.steps": 100,  # 4 episodes per env
        "eval.num_envs": 16,
    },
}


# ---------------------------------------------------------------------------------------------
# Ranges checked after every change. Each entry: key -> (predicate, what is allowed).
_RANGES: dict[str, tuple[typing.Callable[[Any], bool], str]] = {
    "env.n_robots": (lambda v: v >= 1, "an integer >= 1"),
    "env.num_envs": (lambda v: v >= 1, "an integer >= 1"),
    "env.epoch_timeout": (lambda v: v >= 1, "an integer >= 1"),
    "env.horizon": (lambda v: v >= 1, "an integer >= 1"),
    "env.history": (lambda v: v >= 0, "an integer >= 0"),
    "env.lidar_noise": (lambda v: v >= 0, "a float >= 0"),
    "env.reward_sharing": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "env.ray_dropout": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "env.control_delay": (lambda v: 0 <= v <= 10, "an integer in [0, 10]"),
    "env.velocity_noise": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "env.max_steps": (lambda v: v >= 1, "an integer >= 1"),
    "model.num_cells": (lambda v: len(v) >= 1 and all(c >= 1 for c in v), "positive layer widths"),
    "model.stream_cells": (lambda v: v >= 0, "an integer >= 0"),
    "algo.gamma": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "algo.n_step": (lambda v: v >= 1, "an integer >= 1"),
    "algo.tau": (lambda v: 0.0 < v <= 1.0, "a float in (0, 1]"),
    "algo.hard_update_interval": (lambda v: v >= 1, "an integer >= 1"),
    "algo.gdq.global_value_weight": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "algo.mixing_embed_dim": (lambda v: v >= 1, "an integer >= 1"),
    "replay.capacity": (lambda v: v >= 1, "an integer >= 1"),
    "replay.batch_size": (lambda v: v >= 1, "an integer >= 1"),
    "replay.alpha": (lambda v: v >= 0.0, "a float >= 0"),
    "replay.beta_start": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "replay.beta_end": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "replay.warmup_frames": (lambda v: v >= 0, "an integer >= 0"),
    "optim.lr": (lambda v: v > 0.0, "a float > 0"),
    "optim.grad_clip": (lambda v: v >= 0.0, "a float >= 0 (0 disables clipping)"),
    "optim.lr_end_factor": (lambda v: 0.0 < v <= 1.0, "a float in (0, 1]"),
    "optim.updates_per_batch": (lambda v: v >= 1, "an integer >= 1"),
    "exploration.eps_start": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "exploration.eps_end": (lambda v: 0.0 <= v <= 1.0, "a float in [0, 1]"),
    "exploration.anneal_frames": (lambda v: v >= 1, "an integer >= 1"),
    "eval.interval_frames": (lambda v: v >= 0, "an integer >= 0"),
    "eval.num_envs": (lambda v: v >= 1, "an integer >= 1"),
    "eval.steps": (lambda v: v >= 1, "an integer >= 1"),
    "logging.interval_frames": (lambda v: v >= 1, "an integer >= 1"),
    "logging.backends": (
        lambda v: set(v) <= {"csv", "wandb", "tensorboard"},
        "a list drawn from csv, wandb, tensorboard",
    ),
    "checkpoint.interval_frames": (lambda v: v >= 0, "an integer >= 0"),
    "checkpoint.keep_last": (lambda v: v >= 0, "an integer >= 0 (0 keeps all)"),
    "total_frames": (lambda v: v >= 1, "an integer >= 1"),
    "time_budget_s": (lambda v: v >= 0.0, "a float >= 0 (0: no limit)"),
    "frames_per_batch": (lambda v: v >= 1, "an integer >= 1"),
    "threads": (lambda v: v >= 1, "an integer >= 1"),
    "collector_processes": (lambda v: v in (0, 1), "0 (in-process) or 1 (a collector process)"),
    "device": (lambda v: _is_device(v), "a torch device such as cpu, cuda or cuda:1"),
}


def _is_device(value: str) -> bool:
    import torch

    try:
        torch.device(value)
    except (RuntimeError, ValueError, TypeError):
        return False
    return True


def _get(cfg: TrainConfig, key: str) -> Any:
    obj: Any = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _check_ranges(cfg: TrainConfig) -> None:
    for key, (ok, allowed) in _RANGES.items():
        value = _get(cfg, key)
        if not ok(value):
            raise ConfigError(f"{key}={value!r} is not allowed: expected {allowed}")
    if cfg.replay.batch_size > cfg.replay.capacity:
        raise ConfigError(
            f"replay.batch_size={cfg.replay.batch_size} is larger than "
            f"replay.capacity={cfg.replay.capacity}: expected batch_size <= capacity"
        )
    if cfg.frames_per_batch % cfg.env.num_envs:
        raise ConfigError(
            f"frames_per_batch={cfg.frames_per_batch} is not a multiple of "
            f"env.num_envs={cfg.env.num_envs}: expected a multiple"
        )
    if cfg.model.core == "lstm" and cfg.env.history < 1:
        raise ConfigError(
            f"model.core='lstm' needs env.history >= 1 (got {cfg.env.history}): "
            "the recurrent core reads a window of recent observations"
        )
    if cfg.model.core == "stack" and cfg.env.history < 2:
        raise ConfigError(
            f"model.core='stack' needs env.history >= 2 (got {cfg.env.history}): "
            "the stacked core reads the last env.history observations side by side"
        )
    _check_estimator(cfg)


def _check_estimator(cfg: TrainConfig) -> None:
    """``algo=gdq``'s estimator: one value per robot, from the others' mean value."""
    if cfg.algo.name != "gdq":
        return
    if cfg.algo.gdq.output != "per_agent":
        raise ConfigError(
            f"algo.gdq.output={cfg.algo.gdq.output!r} is not allowed with algo=gdq: its "
            "estimator V_G,i = V_i + w mean_{j != i} V_j + b writes one value per robot "
            "(expected per_agent); for one joint value use algo=gdq_paper"
        )
    if cfg.env.n_robots < 2:
        raise ConfigError(
            f"algo=gdq needs env.n_robots >= 2 (got {cfg.env.n_robots}): its estimator reads "
            "the other robots' mean value; for one robot use algo=gdq_paper or algo=iql"
        )


# Keys that are gone -> what to write instead.
_NAVIGATION_ESTIMATOR = (
    "the estimator is chosen by algo=gdq (V_G,i = V_i + w mean_{j != i} V_j + b) or "
    "algo=gdq_paper (the paper's MLP of two 64-unit layers over all V_j)"
)
REMOVED_KEYS: dict[str, str] = {
    "algo.estimator_residual": _NAVIGATION_ESTIMATOR,
    "algo.estimator_equivariant": _NAVIGATION_ESTIMATOR,
    "algo.estimator_others_only": _NAVIGATION_ESTIMATOR,
    "algo.estimator_num_cells": _NAVIGATION_ESTIMATOR,
    "algo.estimator_fit": "use algo.gdq.fit",
    "algo.estimator_output": "use algo.gdq.output (algo=gdq_paper)",
    "algo.global_value_weight": "use algo.gdq.global_value_weight",
    "algo.team_reward": "use algo.gdq.team_reward",
    "algo.estimator_target": (
        "algo.agent_target switches every target network, the estimator's included"
    ),
    "algo.next_value_from": "the next V_i come from the target networks when algo.agent_target",
    "algo.estimator_baseline": "the estimator's offset is no longer subtracted; drop the key",
    "algo.global_termination": (
        "the joint estimator's bootstrap mask is the robots' surviving share; drop the key"
    ),
}


# ---------------------------------------------------------------------------------------------
def _coerce(key: str, value: Any, hint: Any) -> Any:
    """Check ``value`` against the annotation ``hint`` (after YAML parsing); return it typed."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        choices = typing.get_args(hint)
        if value not in choices:
            raise ConfigError(f"{key}={value!r} is not allowed: expected one of {list(choices)}")
        return value
    if origin is tuple:
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        if isinstance(value, (str, int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={value!r} has the wrong type: expected a list of {item}")
        return tuple(_coerce(key, v, item) for v in value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} has the wrong type: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}={value!r} has the wrong type: expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}={value!r} has the wrong type: expected a number")
        if not math.isfinite(value):
            raise ConfigError(f"{key}={value!r} is not allowed: expected a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise ConfigError(f"{key}={value!r} has the wrong type: expected a string")
        return str(value)
    raise ConfigError(f"{key}: unsupported annotation {hint}")  # pragma: no cover


@dataclass(frozen=True)
class _Text:
    """The raw text of a ``key=value`` override, read by the type of the field it sets."""

    text: str


_INT = re.compile(r"[+-]?[0-9][0-9_]*")
_NONFINITE = {".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf, ".nan": math.nan}


def _shown(text: str) -> str:
    """An override's text in a message, as YAML would read it (``2.5``, ``True``, ``'x'``)."""
    return repr(_parse_value(text))


def _from_text(key: str, text: str, hint: Any) -> Any:
    """Parse an override's ``text`` strictly as the field type ``hint`` wants.

    Strings are taken as they are (``run #1``, ``0123``, ``12:30``); integers are decimal;
    booleans are ``true`` or ``false``; lists are ``[a, b]`` or ``a,b``.
    """
    origin = typing.get_origin(hint)
    if hint is str or origin is Literal:
        return text
    if origin is tuple:
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        body = text[1:-1] if text.startswith("[") and text.endswith("]") else text
        parts = [p.strip() for p in body.split(",")] if body.strip() else []
        return [_from_text(key, p.strip("'\""), item) for p in parts]
    if hint is bool:
        if text.lower() not in ("true", "false"):
            raise ConfigError(f"{key}={_shown(text)} has the wrong type: expected true or false")
        return text.lower() == "true"
    if hint is int:
        if not _INT.fullmatch(text):
            raise ConfigError(f"{key}={_shown(text)} has the wrong type: expected an integer")
        return int(text)
    if hint is float:
        if text.lower() in _NONFINITE:
            return _NONFINITE[text.lower()]
        try:
            return float(text)
        except ValueError:
            raise ConfigError(
                f"{key}={_shown(text)} has the wrong type: expected a number"
            ) from None
    return text  # pragma: no cover


def _hints(obj: Any) -> dict[str, Any]:
    return _type_hints(type(obj))


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:  # get_type_hints evaluates every annotation
    return typing.get_type_hints(cls)


def _is_section(hint: Any) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _apply(cfg: TrainConfig, key: str, value: Any) -> None:
    parts = key.split(".")
    obj: Any = cfg
    for i, part in enumerate(parts):
        hints = _hints(obj)
        if part not in hints and key in REMOVED_KEYS:
            raise ConfigError(f"config key {key!r} is gone: {REMOVED_KEYS[key]}")
        if part not in hints:
            where = ".".join(parts[:i]) or "the top level"
            raise ConfigError(
                f"unknown config key {key!r}: {part!r} is not in {where} "
                f"(expected one of {sorted(hints)})"
            )
        hint = hints[part]
        last = i == len(parts) - 1
        if _is_section(hint):
            if last:
                if isinstance(value, _Text) and value.text.startswith("{"):
                    value = _yaml(value.text, f"override {key}")
                if isinstance(value, dict):
                    for k, v in value.items():
                        _apply(cfg, f"{key}.{k}", v)
                    return
                if "name" in _hints(getattr(obj, part)):  # `algo=qmix` sets algo.name
                    _apply(cfg, f"{key}.name", value)
                    return
                raise ConfigError(f"{key}={value!r}: expected a mapping of {key}.* keys")
            obj = getattr(obj, part)
            continue
        if not last:
            raise ConfigError(f"unknown config key {key!r}: {part!r} has no sub-keys")
        if isinstance(value, _Text):
            value = _from_text(key, value.text, hint)
        setattr(obj, part, _coerce(key, value, hint))


def _parse_value(text: str) -> Any:
    """YAML scalar or list; numbers YAML 1.1 reads as strings (``3e-4``) become floats (the
    sweep files' axes; config overrides are read by their field's type, :func:`_from_text`)."""
    try:
        value = yaml.safe_load(text) if text != "" else ""
    except yaml.YAMLError:
        return text
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _yaml(text: str, what: str) -> Any:
    """``yaml.safe_load`` (never code); a syntax error or a python tag is a ConfigError."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        detail = " ".join(str(err).split())
        raise ConfigError(f"{what} is not valid YAML (python tags are refused): {detail}") from None


def config_from_dict(data: dict[str, Any], overrides: typing.Sequence[str] = ()) -> TrainConfig:
    """Build a config from nested ``data`` (e.g. a YAML file) and ``key=value`` overrides.

    ``algo: qmix`` (a section set to a string) sets that section's ``name``. Override values
    are read by the type of their field: strings as written (``logging.run_name=run #1``),
    numbers, booleans (``true``/``false``) and lists (``model.num_cells=[64,64]``) strictly. The
    task's preset (``ENV_PRESETS``) is applied first, then the algorithm's (``ALGO_PRESETS``), then
    ``data`` and ``overrides``. Keys that are gone (``REMOVED_KEYS``) are refused with their new
    spelling.

    Examples:
        >>> cfg = config_from_dict({"algo": "vdn", "env": {"n_robots": 8}}, ["optim.lr=3e-4"])
        >>> cfg.algo.name, cfg.env.n_robots, cfg.optim.lr
        ('vdn', 8, 0.0003)

        ``env.name`` brings its task's defaults (``ENV_PRESETS``); explicit keys win:

        >>> cfg = config_from_dict({"env": "coop_nav"}, ["optim.lr=3e-4"])
        >>> cfg.env.n_robots, cfg.model.num_cells, cfg.model.activation, cfg.optim.lr
        (3, (64, 64), 'tanh', 0.0003)

        then ``algo.name`` its preset (``ALGO_PRESETS``), explicit keys winning again:

        >>> paper = config_from_dict({"algo": "gdq_paper"})
        >>> paper.algo.gdq.fit, config_from_dict({"algo": "gdq_paper"}, ["algo.gdq.fit=action"]).algo.gdq.fit
        ('state', 'action')
        >>> cfg.algo.name, cfg.algo.gdq.output  # coop_nav: the paper's estimator, one team value
        ('gdq_paper', 'joint')
    """
    if not isinstance(data, dict):
        raise ConfigError(f"a config must be a mapping of keys, got {type(data).__name__}")
    pairs = [(str(key), value) for key, value in data.items()]
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, text = item.split("=", 1)
        pairs.append((key.strip(), _Text(text.strip())))
    probe = TrainConfig()  # which env? its preset goes first, the user's keys win
    for key, value in pairs:
        _apply(probe, key, value)
    env_preset = list(ENV_PRESETS[probe.env.name].items())
    probe = TrainConfig()  # which algorithm, after the env's preset?
    for key, value in [*env_preset, *pairs]:
        _apply(probe, key, value)
    algo_preset = list(ALGO_PRESETS.get(probe.algo.name, {}).items())
    cfg = TrainConfig()
    for key, value in [*env_preset, *algo_preset, *pairs]:
        _apply(cfg, key, value)
    _check_ranges(cfg)
    return cfg


def load_config(
    path: str | Path | None = None, overrides: typing.Sequence[str] = ()
) -> TrainConfig:
    """Load a YAML config (``safe_load``, never code) and apply ``key=value`` overrides.

    Args:
        path: a YAML file of nested sections, or ``None`` for the defaults.
        overrides: ``"section.key=value"`` strings, applied in order after the file.

    Examples:
        >>> cfg = load_config(overrides=["env.n_robots=2", "model.num_cells=[64, 64]"])
        >>> cfg.env.n_robots, cfg.model.num_cells
        (2, (64, 64))
        >>> load_config(overrides=["env.robots=2"])
        Traceback (most recent call last):
        ...
        torchrl_gdq.train.config.ConfigError: unknown config key 'env.robots': 'robots' is not in env (expected one of ['backend', ...])
    """
    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        data = _yaml(_read(path), f"config file {str(path)!r}") or {}
    return config_from_dict(data, overrides)


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"config file {str(path)!r} cannot be read: {err}") from None


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """Plain nested dict (tuples as lists), the inverse of :func:`config_from_dict`.

    Examples:
        >>> d = config_to_dict(TrainConfig())
        >>> d["algo"]["name"], d["model"]["num_cells"]
        ('gdq', [128, 128])
        >>> config_from_dict(d) == TrainConfig()
        True
    """

    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return list(v)
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(dataclasses.asdict(cfg))


def save_config(cfg: TrainConfig, path: str | Path) -> None:
    """Write the resolved config as YAML (what a run folder's ``config.yaml`` holds).

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "config.yaml"
        >>> save_config(load_config(overrides=["algo=iql"]), path)
        >>> load_config(path).algo.name
        'iql'
    """
    from torchrl_gdq.train.checkpoint import write_durably

    write_durably(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False).encode())


def check_runnable(cfg: TrainConfig) -> None:
    """What a run needs beyond valid values, checked before anything is built or written:
    the device exists here, and (navigation) both maps load and fit ``env.n_robots``.

    Raises:
        ConfigError: naming the key, the value and the fix.

    Examples:
        >>> check_runnable(load_config(overrides=["eval.map=nowhere"]))
        Traceback (most recent call last):
        ...
        torchrl_gdq.train.config.ConfigError: eval.map='nowhere' cannot be used: cannot make a map from 'nowhere': pass a Map, a dict, a .json/.yaml path or one of ['test', 'train']
    """
    import torch

    device = torch.device(cfg.device)
    available = {
        "cuda": torch.cuda.is_available,
        "mps": lambda: torch.backends.mps.is_available(),
    }.get(device.type, lambda: device.type in ("cpu", "meta"))
    if device.type == "cuda" and available() and device.index is not None:
        available = lambda: device.index < torch.cuda.device_count()  # noqa: E731
    if not available():
        raise ConfigError(
            f"device={cfg.device!r} is not available on this machine: use device=cpu"
            + (" (torch.cuda.is_available() is False)" if device.type == "cuda" else "")
        )
    if cfg.env.name != "navigation":
        return
    from torchrl_gdq.envs.maps import Map, MapError

    for key in ("env.map", "eval.map"):
        value = _get(cfg, key)
        try:
            Map.coerce(value).validate(n_robots=cfg.env.n_robots)
        except MapError as err:
            raise ConfigError(f"{key}={value!r} cannot be used: {err}") from None


def check_same_config(cfg: TrainConfig, path: str | Path) -> None:
    """Refuse to resume when the run folder's ``config.yaml`` no longer matches ``cfg``, the
    config the checkpoint trained with (a missing file is fine: resume writes it again).

    ``resume`` continues the saved run exactly; an edit would be ignored silently, so it is
    refused, naming each changed key.

    Examples:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "config.yaml"
        >>> save_config(load_config(overrides=["algo.gamma=0.9"]), path)
        >>> check_same_config(load_config(), path)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_gdq.train.config.ConfigError: ...config.yaml was edited after the run was saved: algo.gamma is 0.9 there, 0.99 in the checkpoint. ...
    """
    path = Path(path)
    if not path.is_file():
        return
    data = _yaml(_read(path), f"{path}")
    try:
        if not isinstance(data, dict):
            raise ConfigError(f"a config must be a mapping of keys, got {type(data).__name__}")
        edited = config_from_dict(data)
    except ConfigError as err:
        raise ConfigError(f"{path} was edited and is no longer valid: {err}") from None
    changed = config_changes(cfg, edited)
    if changed:
        diff = "; ".join(
            f"{k} is {new!r} there, {old!r} in the checkpoint" for k, (old, new) in changed.items()
        )
        raise ConfigError(
            f"{path} was edited after the run was saved: {diff}. resume continues the saved run "
            "as it was: undo the edit (or delete the file, resume writes it again), or start a "
            f"new run with `torchrl-gdq train --config {path} logging.run_name=<another name>`"
        )


def config_changes(a: TrainConfig, b: TrainConfig) -> dict[str, tuple[Any, Any]]:
    """The dotted keys whose values differ between two configs: ``{key: (a's, b's)}``, sorted.

    Examples:
        >>> config_changes(load_config(), load_config(overrides=["algo.gamma=0.9"]))
        {'algo.gamma': (0.99, 0.9)}
    """
    fa, fb = _flat(config_to_dict(a)), _flat(config_to_dict(b))
    keys = sorted(set(fa) | set(fb))
    return {k: (fa.get(k), fb.get(k)) for k in keys if fa.get(k) != fb.get(k)}


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
