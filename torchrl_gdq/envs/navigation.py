"""Multi-robot Turtlebot3 lidar navigation as a batched TorchRL env.

``MultiRobotNavEnv`` simulates ``num_envs`` rooms at once, each with ``n_robots`` circular robots
that drive with unicycle kinematics, see with a 33-ray lidar and chase their own goals.
Everything of one step (kinematics, collisions, lidar, rewards, epoch bookkeeping, goal
sampling) is batched over envs and robots; the docs page "Multi-robot lidar navigation" gives
the full contract and ``docs/keys.md`` the key layout.

Epochs are per robot. A robot's epoch ends on success (it keeps its pose and gets a new goal
in the same step), on a collision (terminal for that robot: ``(group, "terminated")``; the
Collector then calls ``_reset`` with ``(group, "_reset")`` and the robot is respawned at the
start pose of that epoch, or at a free pose when another robot is too close to it) or on the
per-epoch timeout (not terminal: it keeps its pose and gets a new goal). The env itself only
ends at its horizon (root ``truncated``).

The module is the env class alone (specs, state, step, resets, output); its parts live beside it.
Starts, goals and free poses are drawn by :class:`~torchrl_gdq.envs.sampling.PoseSampler`, the
lidar and its observation codec live in :mod:`torchrl_gdq.envs.lidar`, and the per-robot
respawns go through torchrl with :class:`~torchrl_gdq.envs.compat.NestedResetMixin`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_gdq.envs.compat import BranchActionSpec, NestedResetMixin
from torchrl_gdq.envs.geodesic import PROGRESS_MODES, GeodesicField
from torchrl_gdq.envs.geometry import wrap_angle
from torchrl_gdq.envs.lidar import (
    FOV_DEG,
    LIDAR_ENCODINGS,
    MAX_RANGE,
    N_RAYS,
    Lidar,
    decode_lidar,  # noqa: F401  (importable from here as before)
    encode_lidar,
    lidar_angles,
)
from torchrl_gdq.envs.maps import ROBOT_RADIUS, Map
from torchrl_gdq.envs.render import render_env
from torchrl_gdq.envs.sampling import PoseSampler

__all__ = ["MultiRobotNavEnv"]

DT = 0.05
ANGULAR_DEG = (-90.0, -45.0, 0.0, 45.0, 90.0)
LINEAR = (0.0, 0.05, 0.1, 0.15, 0.2)
OBS_DIM = N_RAYS + 2
STATE_PER_ROBOT = 3 + 2 + OBS_DIM
COMPILE_MIN_ROBOTS = 2048  # compile_lidar=None compiles the lidar from this many robots (CPU)
COLLISION_TOLERANCE = 1e-5  # contact within 10 µm counts as a collision (float32 safety)


class MultiRobotNavEnv(NestedResetMixin, EnvBase):
    """Batched multi-robot lidar navigation (Turtlebot3-like robots in a walled room).

    The defaults are the task that ``torchrl-gdq train`` trains on (the training config's
    ``env`` section), because that is the task the package's navigation results were measured
    on: progress paid along the shortest path around obstacles, the inverse-range lidar
    encoding and a horizon of 2000 steps. ``progress="euclidean"`` pays the paper's
    straight-line progress reward.

    Example:
        >>> env = MultiRobotNavEnv(num_envs=2, n_robots=4, map="train", seed=0)
        >>> td = env.rollout(5)
        >>> td["next", "agents", "observation"].shape  # [B, T, N, 35]
        torch.Size([2, 5, 4, 35])
        >>> td["agents", "action"].shape, td["next", "agents", "reward"].shape
        (torch.Size([2, 5, 4, 2]), torch.Size([2, 5, 4, 1]))

    Args:
        num_envs: number of independent rooms simulated at once (the batch size).
        n_robots: robots per room (at most the map's number of start slots).
        map: a :class:`~torchrl_gdq.envs.Map`, a built-in name (``"train"``, ``"test"``), a dict
            or a ``.json`` / ``.yaml`` path.
        device: where everything runs.
        seed: seed of the env's own ``torch.Generator`` (``None``: drawn from torch's global RNG).
        alpha: weight of the progress reward ``alpha * (d_prev - d)``.
        progress: how that ``d`` to the goal is measured: ``"geodesic"`` (the default: the
            shortest path the robot's body can drive around the map's static obstacles,
            :class:`~.geodesic.GeodesicField`; a detour around an obstacle is then paid as
            progress; the field is built once per map and cached) or ``"euclidean"`` (the paper's
            straight line). Success and the observation's goal distance stay Euclidean either way.
        step_penalty: subtracted from the progress reward every step.
        reward_sharing: ``s`` in ``[0, 1]``: each robot is paid ``(1 - s) r_i + s mean_j r_j``,
            its own reward mixed with the room's mean reward of the step (0: its own, the
            paper; 1: one team reward). A robot's return then depends on the others' steps.
            The ``epoch_return`` info stays the robot's own reward.
        goal_tolerance: a robot within this distance of its goal succeeds.
        epoch_timeout: steps after which a robot's epoch times out (new goal, same pose).
        horizon: env steps after which the root ``truncated`` / ``done`` is set (``None``:
            never); the Collector then resets the env globally.
        lidar_noise: standard deviation (m) of Gaussian noise added to the ranges before clipping.
        lidar_encoding: how the observation's 33 lidar entries encode the clipped ranges
            (:func:`~torchrl_gdq.envs.lidar.encode_lidar`): ``"inverse"`` (``0.12 / r``, the
            default), ``"range"`` (``r / 3.5``) or ``"log"``; a policy trained on one encoding
            must be run on the same.
        history: if set, also output ``(group, "observation_history")`` ``[B, N, W, 35]`` with the
            robot's last ``W`` observations (oldest first), restarted at each epoch start.
        flat_actions: take ``(group, "action")`` as one branch of 25 joint choices, the flat
            index ``ang * 5 + lin`` ``[B, N, 1]``, instead of two branches ``[B, N, 2]``.
        group: name of the agent group.
        goal_distance: goals are drawn ``goal_distance[0]``-``goal_distance[1]`` m from the robot.
        goal_spacing: minimum distance between the goals of one room.
        goal_margin: goals keep ``robot radius + goal_margin`` from every obstacle.
        respawn_gap: a crashed robot goes back to its epoch's start pose unless another robot is
            closer than ``2 * radius + respawn_gap`` to it; it then gets a free pose.
        goal_candidates: candidate positions drawn per robot per sampling round.
        validate_actions: check every action's range (a cheap check; off for benchmarks only).
        lidar_chunk: work-set size (floats) of the lidar's chunks; ``None`` picks one.
        compile_lidar: scan the full batch through ``torch.compile`` (one fused kernel: 1.6-2.3x
            faster steps on CPU at 256-4096 envs x 8 robots; the first reset compiles, 10-30 s
            cold, a few seconds with inductor's cache warm; needs a C++ compiler, and falls back
            to eager with a warning if compiling fails). ``None`` (default): on for CPU envs of
            at least ``COMPILE_MIN_ROBOTS`` (2048) robots in all, off otherwise (small batches,
            tests, CUDA). Eager and compiled scans agree to ~1e-6 m, not bit for bit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / DT)}
    dt = DT
    robot_radius = ROBOT_RADIUS
    angular_velocities = tuple(math.radians(a) for a in ANGULAR_DEG)
    linear_velocities = LINEAR

    def __init__(
        self,
        num_envs: int = 1,
        n_robots: int = 4,
        map: Map | str | Path | Mapping[str, Any] = "train",
        *,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        alpha: float = 15.0,
        progress: str = "geodesic",
        step_penalty: float = 0.005,
        reward_sharing: float = 0.0,
        goal_tolerance: float = 0.10,
        epoch_timeout: int = 500,
        horizon: int | None = 2000,
        lidar_noise: float = 0.0,
        lidar_encoding: str = "inverse",
        history: int | None = None,
        flat_actions: bool = False,
        group: str = "agents",
        goal_distance: tuple[float, float] = (1.0, 3.0),
        goal_spacing: float = 0.5,
        goal_margin: float = 0.05,
        respawn_gap: float = 0.15,
        goal_candidates: int = 64,
        validate_actions: bool = True,
        lidar_chunk: int | None = None,
        compile_lidar: bool | None = None,
    ):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if int(n_robots) < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots}")
        if history is not None and int(history) < 1:
            raise ValueError(f"history must be None or >= 1, got {history}")
        if epoch_timeout is not None and int(epoch_timeout) < 1:
            raise ValueError(f"epoch_timeout must be >= 1, got {epoch_timeout}")
        if horizon is not None and int(horizon) < 1:
            raise ValueError(f"horizon must be None or >= 1, got {horizon}")
        lo, hi = goal_distance
        if not 0 <= lo < hi:
            raise ValueError(
                f"goal_distance must be (lo, hi) with 0 <= lo < hi, got {goal_distance}"
            )
        if progress not in PROGRESS_MODES:
            raise ValueError(f"progress must be one of {PROGRESS_MODES}, got {progress!r}")
        if lidar_noise < 0:
            raise ValueError(f"lidar_noise must be >= 0, got {lidar_noise}")
        if not 0.0 <= reward_sharing <= 1.0:
            raise ValueError(f"reward_sharing must be in [0, 1], got {reward_sharing}")
        if lidar_encoding not in LIDAR_ENCODINGS:
            raise ValueError(
                f"lidar_encoding must be one of {LIDAR_ENCODINGS}, got {lidar_encoding!r}"
            )
        device = torch.device(device)
        B, N = int(num_envs), int(n_robots)
        super().__init__(device=device, batch_size=torch.Size([B]))
        self.map = Map.coerce(map)
        self.map.validate(
            n_robots=N,
            robot_radius=ROBOT_RADIUS,
            goal_clearance=ROBOT_RADIUS + float(goal_margin),
            goal_spacing=float(goal_spacing),
            goal_distance=(float(lo), float(hi)),
        )
        self.num_envs, self.n_robots = B, N
        self._bn = torch.Size([B, N])
        self.group = group
        self._nested_reset_groups = (group,)
        self.alpha = float(alpha)
        self.progress = progress
        self._geodesic = (
            GeodesicField.for_map(self.map).to(device) if progress == "geodesic" else None
        )
        self.step_penalty = float(step_penalty)
        self.reward_sharing = float(reward_sharing)
        self.goal_tolerance = float(goal_tolerance)
        self.epoch_timeout = None if epoch_timeout is None else int(epoch_timeout)
        self.horizon = None if horizon is None else int(horizon)
        self.lidar_noise = float(lidar_noise)
        self.lidar_encoding = lidar_encoding
        self.history = None if history is None else int(history)
        self.flat_actions = bool(flat_actions)
        self.validate_actions = bool(validate_actions)

        f32 = torch.float32
        self.scene = self.map.scene(device, f32)
        self.lidar = Lidar(
            self.scene,
            lidar_angles(N_RAYS, FOV_DEG),
            ROBOT_RADIUS,
            MAX_RANGE,
            lidar_chunk,
            compile=self._want_compile(compile_lidar, device, B * N),
        )
        self.diagonal = float(self.map.diagonal)
        self._ang = torch.tensor(self.angular_velocities, dtype=torch.float64)
        half = self._ang * DT / 2
        sinc = torch.where(
            half == 0, torch.ones_like(half), torch.sin(half) / torch.where(half == 0, 1.0, half)
        )
        self._ang_dt = (self._ang * DT).to(device, f32)
        self._half_turn = half.to(device, f32)
        self._sinc = sinc.to(device, f32)
        self._lin_dt = (torch.tensor(LINEAR, dtype=torch.float64) * DT).to(device, f32)
        self._eye = torch.eye(N, dtype=torch.bool, device=device)
        self._gen = torch.Generator(device=device)
        self.sampler = PoseSampler(
            self.map,
            self.scene,
            self._gen,
            goal_distance=(lo, hi),
            goal_spacing=goal_spacing,
            goal_margin=goal_margin,
            respawn_gap=respawn_gap,
            candidates=goal_candidates,
        )
        self._make_specs()
        self._alloc_state()
        if seed is None:
            seed = int(torch.randint(0, 2**62, (1,)).item())
        self.set_seed(seed)
        self._resume_pending = False

    @staticmethod
    def _want_compile(flag: bool | None, device: torch.device, robots: int) -> bool:
        if flag is not None:
            return bool(flag)
        return device.type == "cpu" and robots >= COMPILE_MIN_ROBOTS

    # ------------------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        B, N, g, dev = self.num_envs, self.n_robots, self.group, self.device

        def boolean(*shape):
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        def real(*shape):
            return Unbounded(shape=shape, dtype=torch.float32, device=dev)

        info = Composite(
            success=boolean(B, N, 1),
            collision=boolean(B, N, 1),
            timeout=boolean(B, N, 1),
            epoch_return=real(B, N, 1),
            epoch_length=real(B, N, 1),
            shape=(B, N),
            device=dev,
        )
        agent_obs = {
            "observation": real(B, N, OBS_DIM),
            "pose": real(B, N, 3),
            "goal": real(B, N, 2),
            "info": info,
        }
        if self.history:
            agent_obs["observation_history"] = real(B, N, self.history, OBS_DIM)
        self.observation_spec = Composite(
            {
                g: Composite(agent_obs, shape=(B, N), device=dev),
                "state": real(B, N * STATE_PER_ROBOT),
            },
            shape=(B,),
            device=dev,
        )
        if self.flat_actions:
            action = BranchActionSpec([25], shape=(B, N, 1), dtype=torch.int64, device=dev)
        else:
            action = BranchActionSpec([5, 5], shape=(B, N, 2), dtype=torch.int64, device=dev)
        self.action_spec = Composite(
            {g: Composite(action=action, shape=(B, N), device=dev)}, shape=(B,), device=dev
        )
        self.reward_spec = Composite(
            {g: Composite(reward=real(B, N, 1), shape=(B, N), device=dev)}, shape=(B,), device=dev
        )
        self.done_spec = Composite(
            {
                "done": boolean(B, 1),
                "terminated": boolean(B, 1),
                "truncated": boolean(B, 1),
                g: Composite(
                    done=boolean(B, N, 1), terminated=boolean(B, N, 1), shape=(B, N), device=dev
                ),
            },
            shape=(B,),
            device=dev,
        )

    # ------------------------------------------------------------------------------ state
    def _alloc_state(self) -> None:
        B, N, dev = self.num_envs, self.n_robots, self.device
        z = torch.zeros
        self.pos = z(B, N, 2, device=dev)
        self.theta = z(B, N, device=dev)
        self.goal = z(B, N, 2, device=dev)
        self.dist = z(B, N, device=dev)
        self.epoch_start = z(B, N, 3, device=dev)
        self.epoch_step = z(B, N, dtype=torch.int64, device=dev)
        self.epoch_return = z(B, N, device=dev)
        self.t = z(B, dtype=torch.int64, device=dev)
        self.obs = z(B, N, OBS_DIM, device=dev)
        self.hist = z(B, N, self.history, OBS_DIM, device=dev) if self.history else None
        self.pending_respawn = z(B, N, dtype=torch.bool, device=dev)

    _STATE_KEYS = (
        "pos",
        "theta",
        "goal",
        "dist",
        "epoch_start",
        "epoch_step",
        "epoch_return",
        "t",
        "obs",
        "pending_respawn",
    )

    def get_extra_state(self) -> dict[str, Any]:
        """The env's full dynamic state (poses, goals, counters, RNG): part of ``state_dict()``."""
        state = {k: getattr(self, k).clone() for k in self._STATE_KEYS}
        if self.hist is not None:
            state["hist"] = self.hist.clone()
        state["rng"] = self._gen.get_state()
        state["config"] = {
            "num_envs": self.num_envs,
            "n_robots": self.n_robots,
            "map": self.map.name,
            "history": self.history or 0,
        }
        return state

    def set_extra_state(self, state: dict[str, Any]) -> None:
        """Restores :meth:`get_extra_state`; the next global ``reset()`` then returns the
        restored state instead of drawing new starts, so a Collector resumes bit-exactly."""
        cfg = state.get("config", {})
        mine = {
            "num_envs": self.num_envs,
            "n_robots": self.n_robots,
            "map": self.map.name,
            "history": self.history or 0,
        }
        for k, v in mine.items():
            if k in cfg and cfg[k] != v:
                raise ValueError(f"env state was saved with {k}={cfg[k]!r}, this env has {k}={v!r}")
        for k in self._STATE_KEYS:
            cur = getattr(self, k)
            new = state[k]
            if new.shape != cur.shape or new.dtype != cur.dtype:
                raise ValueError(
                    f"env state {k!r}: got {tuple(new.shape)} {new.dtype}, expected {tuple(cur.shape)} {cur.dtype}"
                )
            setattr(self, k, new.to(self.device).clone())
        if self.hist is not None:
            self.hist = state["hist"].to(self.device).clone()
        self._gen.set_state(state["rng"])
        self._resume_pending = True
        self._never_observed = False

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.randint(0, 2**62, (1,)).item())
        self._gen.manual_seed(int(seed))

    # ------------------------------------------------------------------------------ resets
    def _global_reset(self, envs: Tensor) -> None:
        """Start slots (distinct per robot, random order), new goals, zero counters for ``envs`` ``[B]``."""
        N = self.n_robots
        idx = envs.nonzero().squeeze(-1)
        E = idx.shape[0]
        if E == 0:
            return
        pos, heading = self.sampler.starts(E, N)
        self.pos[idx] = pos
        self.theta[idx] = heading
        self.t[idx] = 0
        need = envs.unsqueeze(-1).expand(-1, N)
        self._start_epochs(need)

    def _respawn(self, robots: Tensor) -> None:
        """Crashed robots back to their epoch's start pose, or to a free pose if another robot
        (not respawning, or respawning with a lower index) is within ``2 r + respawn_gap`` of it
        or an obstacle within ``r + goal_margin`` (the epoch began hugging a wall)."""
        gap2 = (2 * ROBOT_RADIUS + self.sampler.respawn_gap) ** 2
        target = self.epoch_start[..., :2]
        # compare with where every robot is (or will be): others keep their pose, respawning
        # robots go to their own epoch start
        where = torch.where(robots.unsqueeze(-1), target, self.pos)
        d2 = (target.unsqueeze(2) - where.unsqueeze(1)).square().sum(-1)  # [B,N,N]
        lower = torch.ones_like(self._eye).tril(-1)  # [i, j]: j < i
        blocking = ~robots.unsqueeze(1) | lower  # j keeps its pose, or respawns with a lower index
        blocked = robots & ((d2 < gap2) & blocking & ~self._eye).any(-1)
        # an epoch that began where the last one ended hugging a wall would crash again at once
        blocked |= robots & (self.scene.clearance(target) < ROBOT_RADIUS + self.sampler.goal_margin)
        back = robots & ~blocked
        self.pos = torch.where(back.unsqueeze(-1), target, self.pos)
        self.theta = torch.where(back, self.epoch_start[..., 2], self.theta)
        if bool(blocked.any()):
            self.theta = self.sampler.free_poses(self.pos, self.theta, blocked)
        self.pending_respawn = self.pending_respawn & ~robots
        self._start_epochs(robots)

    def _start_epochs(self, robots: Tensor) -> None:
        """New goal and zeroed epoch counters for ``robots`` ``[B, N]`` at their current pose
        (history restarts with the next observation)."""
        self.sampler.goals(self.pos, self.goal, robots)
        self.epoch_start = torch.where(
            robots.unsqueeze(-1),
            torch.cat((self.pos, self.theta.unsqueeze(-1)), -1),
            self.epoch_start,
        )
        self.epoch_step = self.epoch_step.masked_fill(robots, 0)
        self.epoch_return = self.epoch_return.masked_fill(robots, 0.0)
        self.dist = torch.where(robots, self._progress_distance(self.pos), self.dist)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B, N, g = self.num_envs, self.n_robots, self.group
        root = agent = None
        if tensordict is not None:
            root = tensordict.get("_reset", None)
            agent = tensordict.get((g, "_reset"), None)
        if root is None and agent is None:
            envs = torch.ones(B, dtype=torch.bool, device=self.device)
            if self._resume_pending:  # first reset after load_state_dict: keep the state
                envs = torch.zeros_like(envs)
        else:
            envs = (
                torch.zeros(B, dtype=torch.bool, device=self.device)
                if root is None
                else root.reshape(B).clone()
            )
        self._resume_pending = False
        restart = envs.unsqueeze(-1).expand(B, N).clone()
        if bool(envs.any()):
            self._global_reset(envs)
            self.pending_respawn = self.pending_respawn & ~restart
        respawn = self.pending_respawn.clone()
        if agent is not None:
            respawn |= agent.reshape(B, N)
        respawn &= ~restart
        if bool(respawn.any()):
            self._respawn(respawn)
            restart |= respawn
        if self._never_observed:
            restart = torch.ones_like(restart)
            self._never_observed = False
        if bool(restart.any()):
            self._refresh(restart)
        return self._output(reward=None, terminated=None, info=None, truncated=None)

    def _refresh(self, robots: Tensor) -> None:
        """Recomputes the observation (and restarts the history) of ``robots`` ``[B, N]`` only;
        the other robots keep the observation of the last step, so that a transition's next
        observation stays the robot's observation at the following step."""
        b, i = robots.nonzero(as_tuple=True)
        if b.numel() == self.num_envs * self.n_robots:
            self.obs = self._observe()
        else:
            self.obs = self.obs.index_put((b, i), self._observe_robots(b, i))
        if self.hist is not None:
            self._restart_history(robots)

    _never_observed = True

    def place(
        self, pos: Tensor | None = None, theta: Tensor | None = None, goal: Tensor | None = None
    ) -> TensorDictBase:
        """Puts robots at given poses / goals (``[B, N, 2]``, ``[B, N]``, ``[B, N, 2]``; ``None``
        keeps the current one) and starts a new epoch for every robot there (no collision
        check: for tests and scripted evaluations). Returns the observation TensorDict."""
        B, N = self.num_envs, self.n_robots
        for name, v, shape in (
            ("pos", pos, (B, N, 2)),
            ("theta", theta, (B, N)),
            ("goal", goal, (B, N, 2)),
        ):
            if v is not None:
                v = torch.as_tensor(v, dtype=torch.float32, device=self.device)
                if tuple(v.shape) != shape:
                    raise ValueError(
                        f"place(): {name} has shape {tuple(v.shape)}, expected {shape}"
                    )
                if not bool(torch.isfinite(v).all()):
                    bad = (~torch.isfinite(v)).nonzero()[0].tolist()
                    raise ValueError(
                        f"place(): {name}{bad} is {v[tuple(bad)].item()}: expected finite values"
                    )
                setattr(self, name, v.clone())
        if theta is not None:
            self.theta = wrap_angle(self.theta)
        everyone = torch.ones(B, N, dtype=torch.bool, device=self.device)
        self.epoch_start = torch.cat((self.pos, self.theta.unsqueeze(-1)), -1)
        self.epoch_step = torch.zeros_like(self.epoch_step)
        self.epoch_return = torch.zeros_like(self.epoch_return)
        self.dist = self._progress_distance(self.pos)
        self.pending_respawn = torch.zeros_like(self.pending_respawn)
        self._never_observed = False
        self._resume_pending = False
        self._refresh(everyone)
        return self._output(reward=None, terminated=None, info=None, truncated=None)

    def current(self) -> TensorDictBase:
        """The observation TensorDict of the current state (what the last reset / step showed)."""
        return self._output(reward=None, terminated=None, info=None, truncated=None)

    # ------------------------------------------------------------------------------ step
    def _decode(self, action: Tensor) -> tuple[Tensor, Tensor]:
        key = (self.group, "action")
        B, N = self.num_envs, self.n_robots
        if not isinstance(action, Tensor):
            raise TypeError(f"{key} must be a torch.Tensor, got {type(action).__name__}")
        if action.dtype != torch.int64:
            raise TypeError(
                f"{key} must be int64 branch indices, got dtype {action.dtype} (expected torch.int64; "
                "nothing is rounded or clipped)"
            )
        expected = (B, N, 1) if self.flat_actions else (B, N, 2)
        if tuple(action.shape) != expected:
            what = (
                "a flat index a = ang * 5 + lin"
                if self.flat_actions
                else "[angular, linear] indices"
            )
            raise ValueError(f"{key} has shape {tuple(action.shape)}, expected {expected} ({what})")
        high = 25 if self.flat_actions else 5
        if self.validate_actions:
            bad = (action < 0) | (action >= high)
            if bool(bad.any()):
                where = tuple(int(x) for x in bad.nonzero()[0])
                raise ValueError(
                    f"{key}{list(where)} = {int(action[where])} is out of range: expected an integer in [0, {high})"
                )
        if self.flat_actions:
            flat = action[..., 0]
            return torch.div(flat, 5, rounding_mode="floor"), flat % 5
        return action[..., 0], action[..., 1]

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        ang, lin = self._decode(tensordict.get((self.group, "action")))
        out = self.step_raw(ang, lin)
        return self._output(**out)

    def step_raw(self, ang: Tensor, lin: Tensor) -> dict[str, Tensor]:
        """One batched step from branch indices ``ang``, ``lin`` (``[B, N]`` int64, unchecked).

        Advances the state and returns the tensors the TensorDict output is built from
        (``reward``, ``terminated``, ``truncated`` and the ``info`` dict). This is the env's
        whole per-step work without torchrl's bookkeeping. Robots that crashed in the previous
        step and were not reset (no ``step_and_maybe_reset``) are respawned first, as
        ``_reset`` would have done.
        """
        if bool(self.pending_respawn.any()):
            robots = self.pending_respawn.clone()
            self._respawn(robots)
            self._refresh(robots)
        # exact unicycle: chord of the arc of angle w*dt, along the mid-heading
        half = self._half_turn[ang]
        step = self._lin_dt[lin] * self._sinc[ang]
        mid = self.theta + half
        self.pos = self.pos + step.unsqueeze(-1) * torch.stack((torch.cos(mid), torch.sin(mid)), -1)
        self.theta = wrap_angle(self.theta + self._ang_dt[ang])
        collision = self.collisions(self.pos)
        d = (self.goal - self.pos).norm(dim=-1)
        success = (d < self.goal_tolerance) & ~collision
        progress = d if self._geodesic is None else self._geodesic.distance(self.pos, self.goal)
        reward = self.alpha * (self.dist - progress) - self.step_penalty
        reward = torch.where(success, 1.0, reward)
        reward = torch.where(collision, -1.0, reward)
        self.epoch_step = self.epoch_step + 1
        self.epoch_return = self.epoch_return + reward
        if self.epoch_timeout is not None:
            timeout = (self.epoch_step >= self.epoch_timeout) & ~collision & ~success
        else:
            timeout = torch.zeros_like(success)
        ended = collision | success | timeout
        info = {
            "success": success.unsqueeze(-1),
            "collision": collision.unsqueeze(-1),
            "timeout": timeout.unsqueeze(-1),
            "epoch_return": torch.where(ended, self.epoch_return, 0.0).unsqueeze(-1),
            "epoch_length": torch.where(ended, self.epoch_step.to(torch.float32), 0.0).unsqueeze(
                -1
            ),
        }
        renew = success | timeout
        self.dist = progress
        if bool(renew.any()):
            self._start_epochs(renew)
        self.pending_respawn = self.pending_respawn | collision
        self.obs = self._observe()
        if self.hist is not None:
            rolled = torch.cat((self.hist[:, :, 1:], self.obs.unsqueeze(2)), 2)
            self.hist = rolled
            if bool(renew.any()):
                self._restart_history(renew)
        self.t = self.t + 1
        truncated = (
            (self.t >= self.horizon)
            if self.horizon is not None
            else torch.zeros_like(self.t, dtype=torch.bool)
        )
        if self.reward_sharing:
            team = reward.mean(-1, keepdim=True)
            reward = torch.lerp(reward, team.expand_as(reward), self.reward_sharing)
        return {"reward": reward, "terminated": collision, "truncated": truncated, "info": info}

    # ------------------------------------------------------------------------------ physics, sensing
    def _progress_distance(self, pos: Tensor) -> Tensor:
        """``[B, N]``: the distance from ``pos`` to the goals that the progress reward measures."""
        if self._geodesic is None:
            return (self.goal - pos).norm(dim=-1)
        return self._geodesic.distance(pos, self.goal)

    def collisions(self, pos: Tensor) -> Tensor:
        """``[B, N]``: robots at ``pos`` overlapping (or touching) an obstacle, a wall or another robot."""
        r = ROBOT_RADIUS + COLLISION_TOLERANCE
        hit = self.scene.clearance(pos) < r
        d2 = (pos.unsqueeze(2) - pos.unsqueeze(1)).square().sum(-1)
        d2 = d2.masked_fill(self._eye, math.inf)
        return hit | (d2 < (2 * r) ** 2).any(-1)

    def _observe(self) -> Tensor:
        """Observations ``[B, N, 35]`` of all robots."""
        c, s = torch.cos(self.theta), torch.sin(self.theta)
        ranges = self.lidar.scan(self.pos, c, s)
        return self._assemble(ranges, self.pos, self.theta, self.goal)

    def _observe_robots(self, b: Tensor, i: Tensor) -> Tensor:
        """Observations ``[P, 35]`` of the robots ``(b[p], i[p])`` only."""
        c, s = torch.cos(self.theta), torch.sin(self.theta)
        ranges = self.lidar.scan_robots(self.pos, c, s, b, i)
        return self._assemble(ranges, self.pos[b, i], self.theta[b, i], self.goal[b, i])

    def _assemble(self, ranges: Tensor, pos: Tensor, theta: Tensor, goal: Tensor) -> Tensor:
        if self.lidar_noise > 0:
            noise = torch.randn(ranges.shape, generator=self._gen, device=self.device)
            ranges = ranges + self.lidar_noise * noise
        lidar = encode_lidar(ranges, self.lidar_encoding)
        delta = goal - pos
        dist = delta.norm(dim=-1, keepdim=True) / self.diagonal
        heading = (
            wrap_angle(torch.atan2(delta[..., 1], delta[..., 0]) - theta).unsqueeze(-1) / math.pi
        )
        return torch.cat((lidar, dist, heading), -1)

    def _restart_history(self, robots: Tensor) -> None:
        fresh = self.obs.unsqueeze(2).expand_as(self.hist)
        self.hist = torch.where(robots.unsqueeze(-1).unsqueeze(-1), fresh, self.hist)

    # ------------------------------------------------------------------------------ output
    def _output(self, reward, terminated, truncated, info) -> TensorDictBase:
        B, N, dev = self.num_envs, self.n_robots, self.device
        if terminated is None:
            terminated = torch.zeros(B, N, dtype=torch.bool, device=dev)
        if truncated is None:
            truncated = torch.zeros(B, dtype=torch.bool, device=dev)
        if info is None:
            zb = torch.zeros(B, N, 1, dtype=torch.bool, device=dev)
            zf = torch.zeros(B, N, 1, device=dev)
            info = {
                "success": zb,
                "collision": zb.clone(),
                "timeout": zb.clone(),
                "epoch_return": zf,
                "epoch_length": zf.clone(),
            }
        pose = torch.cat((self.pos, self.theta.unsqueeze(-1)), -1)
        agents = {
            "observation": self.obs,
            "pose": pose,
            "goal": self.goal.clone(),
            "done": terminated.unsqueeze(-1),
            "terminated": terminated.unsqueeze(-1).clone(),
            "info": TensorDict._new_unsafe(info, batch_size=self._bn, device=dev, nested=False),
        }
        if reward is not None:
            agents["reward"] = reward.unsqueeze(-1)
        if self.hist is not None:
            agents["observation_history"] = self.hist
        state = torch.cat((pose, self.goal, self.obs), -1).reshape(B, N * STATE_PER_ROBOT)
        trunc = truncated.reshape(B, 1)
        root = {
            self.group: TensorDict._new_unsafe(
                agents, batch_size=self._bn, device=dev, nested=False
            ),
            "state": state,
            "done": trunc.clone(),
            "terminated": torch.zeros(B, 1, dtype=torch.bool, device=dev),
            "truncated": trunc,
        }
        return TensorDict._new_unsafe(root, batch_size=self.batch_size, device=dev, nested=False)

    # ------------------------------------------------------------------------------ rendering
    def render(self, env_index: int = 0, **kwargs) -> Any:
        """An RGB ``uint8`` ``[H, W, 3]`` picture of room ``env_index`` (see :mod:`.render`)."""
        return render_env(self, env_index=env_index, **kwargs)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, n_robots={self.n_robots}, map={self.map.name!r}, "
            f"device={self.device}, horizon={self.horizon}, epoch_timeout={self.epoch_timeout}, history={self.history})"
        )
