"""Sim-to-real perturbations of the navigation env as TorchRL transforms.

What a real robot does that the simulator does not, one transform each: Gaussian noise on the
lidar ranges (:class:`LidarNoise`), lost returns that read as max range or as zero
(:class:`RayDropout`), actions executed one or more control steps late (:class:`ControlDelay`)
and velocities off by one step of the action table (:class:`VelocityNoise`). :func:`perturb`
wraps a :class:`~torchrl_gdq.envs.MultiRobotNavEnv` in the ones asked for; the same options
evaluate a policy (``torchrl-gdq eval --ray-dropout 0.1``) and train it (domain randomisation:
``env.ray_dropout=0.1``).

The lidar transforms read the first 33 entries of ``(group, "observation")`` (and of every
frame of ``(group, "observation_history")``), decode them to metres, perturb, clip to the
sensor's range and encode them again with the env's ``lidar_encoding``; each frame of a window
gets its own draw. Robots respawned by a partial reset keep the other robots' observations as
they were.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.envs import Compose, EnvBase, Transform, TransformedEnv

from torchrl_gdq.envs.compat import NestedResetMixin
from torchrl_gdq.envs.lidar import MAX_RANGE, MIN_RANGE, N_RAYS, decode_lidar, encode_lidar

__all__ = [
    "ControlDelay",
    "LidarNoise",
    "PerturbedEnv",
    "RayDropout",
    "VelocityNoise",
    "perturb",
]

DROPOUT_VALUES = ("max", "zero")


class PerturbedEnv(NestedResetMixin, TransformedEnv):
    """A ``TransformedEnv`` that still respawns single robots (see ``NestedResetMixin``)."""

    def __init__(self, env: EnvBase, transform: Transform, *, group: str = "agents"):
        super().__init__(env, transform)
        self._nested_reset_groups = (group,)


class _Draws:
    """A generator on the data's device, seeded with ``seed`` (``None``: from torch's global RNG)."""

    def __init__(self, seed: int | None):
        self.seed = int(torch.randint(2**62, ()).item()) if seed is None else int(seed)
        self._gen: torch.Generator | None = None

    def __call__(self, device: torch.device) -> torch.Generator:
        if self._gen is None or self._gen.device != device:
            self._gen = torch.Generator(device).manual_seed(self.seed)
        return self._gen


def _reset_mask(tensordict: TensorDictBase | None, group: str) -> Tensor | None:
    """``[B, N, 1]`` robots a partial reset respawns, or ``None`` (a full reset)."""
    if tensordict is None:
        return None
    return tensordict.get((group, "_reset"), None)


class _LidarTransform(Transform):
    """Perturbs the lidar entries of the observation keys, at every step and reset."""

    def __init__(
        self,
        encoding: str,
        *,
        seed: int | None = None,
        group: str = "agents",
        history: bool = False,
    ):
        keys: list[NestedKey] = [(group, "observation")]
        if history:
            keys.append((group, "observation_history"))
        super().__init__(in_keys=keys, out_keys=keys)
        self.encoding = encoding
        self.group = group
        self._draws = _Draws(seed)

    def _perturb_ranges(self, ranges: Tensor, gen: torch.Generator) -> Tensor:
        raise NotImplementedError

    def _apply_transform(self, obs: Tensor) -> Tensor:
        ranges = decode_lidar(obs[..., :N_RAYS], self.encoding)
        ranges = self._perturb_ranges(ranges, self._draws(obs.device))
        lidar = encode_lidar(ranges, self.encoding)
        return torch.cat((lidar, obs[..., N_RAYS:]), -1)

    def _reset(
        self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        mask = _reset_mask(tensordict, self.group)
        for key in self.in_keys:
            fresh = self._apply_transform(tensordict_reset.get(key))
            old = None if mask is None else tensordict.get(key, None)
            if old is not None:
                view = mask.reshape(*mask.shape[:2], *([1] * (fresh.ndim - 2)))
                fresh = torch.where(view, fresh, old)
            tensordict_reset.set(key, fresh)
        return tensordict_reset


class LidarNoise(_LidarTransform):
    """Gaussian noise of ``std`` metres on every lidar range, then clipped to 0.12-3.5 m.

    Examples:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> base = MultiRobotNavEnv(num_envs=2, n_robots=2, seed=0)
        >>> env = perturb(base, lidar_noise=0.05, seed=0)
        >>> obs = env.reset()["agents", "observation"]
        >>> clean = base.current()["agents", "observation"]
        >>> bool((obs[..., :33] != clean[..., :33]).any()), bool((obs[..., 33:] == clean[..., 33:]).all())
        (True, True)
    """

    def __init__(self, std: float, encoding: str, **kwargs):
        if not std >= 0:
            raise ValueError(f"lidar noise std={std!r} m is not allowed: expected a float >= 0")
        super().__init__(encoding, **kwargs)
        self.std = float(std)

    def _perturb_ranges(self, ranges: Tensor, gen: torch.Generator) -> Tensor:
        noise = torch.randn(ranges.shape, generator=gen, device=ranges.device)
        return (ranges + self.std * noise).clamp(MIN_RANGE, MAX_RANGE)


class RayDropout(_LidarTransform):
    """Each ray loses its return with probability ``p``: it reads max range or zero.

    A zero reading is clipped to the sensor's minimum range (0.12 m): an obstacle at contact.
    """

    def __init__(self, p: float, encoding: str, value: str = "max", **kwargs):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"ray dropout p={p!r} is not allowed: expected a float in [0, 1]")
        if value not in DROPOUT_VALUES:
            raise ValueError(
                f"ray dropout value={value!r} is not allowed: expected one of {DROPOUT_VALUES}"
            )
        super().__init__(encoding, **kwargs)
        self.p = float(p)
        self.value = value

    def _perturb_ranges(self, ranges: Tensor, gen: torch.Generator) -> Tensor:
        dropped = torch.rand(ranges.shape, generator=gen, device=ranges.device) < self.p
        reading = MAX_RANGE if self.value == "max" else MIN_RANGE
        return ranges.masked_fill(dropped, reading)


class ControlDelay(Transform):
    """The env executes the action chosen ``steps`` control steps earlier (50 ms each).

    Until a robot has chosen ``steps`` actions (after a reset or a respawn), it executes
    ``stop``. The recorded action stays the policy's.

    Args:
        steps: the delay in control steps (>= 1).
        stop: ``[D]`` branch indices that mean standing still (``[2, 0]``: 0 rad/s, 0 m/s).

    Examples:
        >>> from torchrl_gdq.envs import MultiRobotNavEnv
        >>> env = perturb(MultiRobotNavEnv(num_envs=1, n_robots=1, seed=0), control_delay=1)
        >>> td = env.reset()
        >>> pose = td["agents", "pose"].clone()
        >>> td["agents", "action"] = torch.tensor([[[2, 4]]])  # straight ahead at 0.2 m/s
        >>> td = env.step(td)["next"]
        >>> bool(torch.equal(td["agents", "pose"], pose))  # the first step executes stop
        True
        >>> td["agents", "action"] = torch.tensor([[[2, 4]]])
        >>> moved = env.step(td)["next", "agents", "pose"][..., :2] - pose[..., :2]
        >>> round(float(moved.norm()), 4)  # then the action of the step before: 0.2 m/s * 50 ms
        0.01
    """

    def __init__(self, steps: int, stop: Tensor | list[int], *, group: str = "agents"):
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"control delay steps={steps!r} is not allowed: expected an int >= 1")
        key = (group, "action")
        super().__init__(in_keys_inv=[key], out_keys_inv=[key])
        self.steps = steps
        self.group = group
        self.stop = torch.as_tensor(stop, dtype=torch.int64)
        self._queue: Tensor | None = None  # [steps, B, N, D], oldest first

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.in_keys_inv[0])
        if self._queue is None or self._queue.shape[1:] != action.shape:
            stop = self.stop.to(action.device).expand_as(action)
            self._queue = stop.unsqueeze(0).repeat(self.steps, *([1] * action.ndim))
        executed = self._queue[0]
        self._queue = torch.cat((self._queue[1:], action.unsqueeze(0)), 0)
        return _with_action(tensordict, self.in_keys_inv[0], executed)

    def _reset(
        self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        mask = _reset_mask(tensordict, self.group)
        if mask is None or self._queue is None:
            self._queue = None
        else:
            stop = self.stop.to(self._queue.device).expand_as(self._queue)
            self._queue = torch.where(mask.unsqueeze(0), stop, self._queue)
        return tensordict_reset


class VelocityNoise(Transform):
    """Each branch's executed velocity is one step of the table off with probability ``p``.

    With probability ``p`` per robot and branch, the executed index moves one step up or down
    (at random; clipped to the table): 0.05 m/s or 45 deg/s away from the chosen velocity.
    The recorded action stays the policy's.
    """

    def __init__(self, p: float, choices: int, *, seed: int | None = None, group: str = "agents"):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"velocity noise p={p!r} is not allowed: expected a float in [0, 1]")
        key = (group, "action")
        super().__init__(in_keys_inv=[key], out_keys_inv=[key])
        self.p = float(p)
        self.choices = int(choices)
        self._draws = _Draws(seed)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.in_keys_inv[0])
        gen, dev = self._draws(action.device), action.device
        slip = torch.rand(action.shape, generator=gen, device=dev) < self.p
        step = torch.randint(0, 2, action.shape, generator=gen, device=dev) * 2 - 1
        moved = (action + slip * step).clamp(0, self.choices - 1)
        return _with_action(tensordict, self.in_keys_inv[0], moved)


def _with_action(tensordict: TensorDictBase, key: tuple[str, str], action: Tensor):
    """A copy of ``tensordict`` whose ``key`` is ``action`` (the input keeps the policy's)."""
    out = tensordict.clone(False)
    out.set(key[0], out.get(key[0]).clone(False))
    out.set(key, action)
    return out


def perturb(
    env: EnvBase,
    *,
    lidar_noise: float = 0.0,
    ray_dropout: float = 0.0,
    ray_dropout_value: str = "max",
    control_delay: int = 0,
    velocity_noise: float = 0.0,
    seed: int | None = None,
) -> EnvBase:
    """``env`` (a ``MultiRobotNavEnv``) with the perturbations asked for; ``env`` itself if none.

    Args:
        env: the navigation env.
        lidar_noise: std (m) of :class:`LidarNoise`.
        ray_dropout: probability that a ray loses its return (:class:`RayDropout`).
        ray_dropout_value: what a lost return reads: ``"max"`` (3.5 m) or ``"zero"``.
        control_delay: :class:`ControlDelay` in control steps.
        velocity_noise: probability that a branch's velocity is one step off (:class:`VelocityNoise`).
        seed: seeds the perturbations' own generators (``None``: drawn from torch's global RNG).
    """
    base = env
    if not hasattr(base, "lidar_encoding"):
        raise TypeError(
            f"perturb() wraps a MultiRobotNavEnv, got {type(env).__name__}: the perturbations "
            "need its lidar layout and action table"
        )
    group, history = base.group, bool(base.history)
    transforms: list[Transform] = []
    seeds = [None] * 3 if seed is None else [seed, seed + 1, seed + 2]
    lidar = dict(group=group, history=history)
    if lidar_noise:
        transforms.append(LidarNoise(lidar_noise, base.lidar_encoding, seed=seeds[0], **lidar))
    if ray_dropout:
        transforms.append(
            RayDropout(ray_dropout, base.lidar_encoding, ray_dropout_value, seed=seeds[1], **lidar)
        )
    if velocity_noise:
        if base.flat_actions:
            raise ValueError(
                "velocity_noise needs the two action branches: got an env with flat_actions=True"
            )
        transforms.append(VelocityNoise(velocity_noise, 5, seed=seeds[2], group=group))
    if control_delay:
        stop = [10] if base.flat_actions else [2, 0]  # 0 rad/s and 0 m/s
        transforms.append(ControlDelay(int(control_delay), stop, group=group))
    if not transforms:
        return env
    return PerturbedEnv(env, Compose(*transforms), group=group)
