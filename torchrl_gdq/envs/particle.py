"""Cooperative navigation (particle ``simple_spread``) adapters and the paper's Fig. 3 metrics.

Two implementations of the same task are presented with the key layout of ``docs/keys.md``
(``D = 1`` action branch of ``K = 5`` choices):

* ``backend="vmas"``: VMAS's ``simple_spread`` through :class:`torchrl.envs.VmasEnv` (batched,
  ``num_envs`` worlds simulated together, CPU or CUDA);
* ``backend="pettingzoo"`` (alias ``"mpe2"``): ``mpe2.simple_spread_v3.parallel_env`` through
  :class:`torchrl.envs.PettingZooWrapper`, ``num_envs`` copies in a :class:`torchrl.envs.SerialEnv`.

Both are a :class:`torchrl.envs.TransformedEnv` built by :func:`make_coop_nav_env`. Keys
(``*B = [num_envs]``, ``N`` agents, ``L = N`` landmarks):

| key | dtype / shape | meaning |
|---|---|---|
| ``("agents","observation")`` | float32 ``[*B,N,O]`` | native observation (O=18 mpe2, O=14 VMAS for N=3) |
| ``("agents","action")`` | int64 ``[*B,N,1]`` | 0 stay, 1 -x, 2 +x, 3 -y, 4 +y |
| ``("agents","reward")`` | float32 ``[*B,N,1]`` | native reward (see docs) |
| ``("agents","terminated"/"done")`` | bool ``[*B,N,1]`` | always False |
| ``("agents","episode_reward")`` | float32 ``[*B,N,1]`` | running return (``RewardSum``) |
| ``("agents","info","position")`` | float32 ``[*B,N,2]`` | agent positions (simulator) |
| ``("agents","info","collision")`` | bool ``[*B,N,1]`` | overlaps another agent |
| ``("info","landmark_position")`` | float32 ``[*B,L,2]`` | landmark positions |
| ``("info","landmark_distance")`` | float32 ``[*B,1]`` | ``mean_l min_i |p_i - q_l|`` |
| ``("info","collision")`` | bool ``[*B,1]`` | any agent-agent overlap |
| ``"state"`` | float32 ``[*B,N*O]`` | all observations, agent order |
| ``"step_count"`` | int64 ``[*B,1]`` | steps since reset |
| ``"done"/"terminated"/"truncated"`` | bool ``[*B,1]`` | time limit = truncated (done); terminated is never set |

The metrics of Fig. 3 (average episode reward, distance from the landmarks, collision
percentage) are in :mod:`torchrl_gdq.envs.coop_nav_metrics` (also importable from here); see
``docs/particle-envs.md``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import (
    Compose,
    EnvBase,
    RewardSum,
    SerialEnv,
    StepCounter,
    Transform,
    TransformedEnv,
)

from torchrl_gdq.envs.coop_nav_metrics import (
    CoopNavMetrics,
    agent_collisions,
    landmark_distance,
    min_landmark_distances,
)

__all__ = [
    "BACKENDS",
    "N_ACTIONS",
    "VMAS_CARDINAL_TO_FLAT",
    "AgentTerminal",
    "BranchActionAdapter",
    "CoopNavMetrics",
    "GlobalState",
    "ParticleWorldInfo",
    "agent_collisions",
    "landmark_distance",
    "make_coop_nav_env",
    "min_landmark_distances",
]

BACKENDS = ("vmas", "pettingzoo")
_BACKEND_ALIASES = {"vmas": "vmas", "pettingzoo": "pettingzoo", "mpe2": "pettingzoo"}

#: One branch of 5 choices, in mpe2's order: stay, -x, +x, -y, +y.
N_ACTIONS = 5
#: VMAS's discrete ``simple_spread`` takes one flat index over a 3x3 grid, ``a = 3 * ix + iy``
#: with ``i = 0`` stay, ``1`` decrement (-u), ``2`` increment (+u) per axis
#: (``vmas.simulator.environment.Environment._set_action``). Our 5 choices map onto it so.
VMAS_CARDINAL_TO_FLAT = (0, 3, 6, 1, 2)

_GROUP = "agents"


# --------------------------------------------------------------------------------------------
# transforms
# --------------------------------------------------------------------------------------------
def _bool_spec(shape: torch.Size, device) -> Categorical:
    return Categorical(2, shape=shape, dtype=torch.bool, device=device)


class BranchActionAdapter(Transform):
    """Present a wrapper's one-agent-one-index action as ``[*B, N, D=1]`` int64 in ``[0, K)``.

    The inverse pass checks the action (integer dtype, trailing shape ``(N, 1)``, values in
    ``[0, K)``; a :class:`ValueError` otherwise, before the simulator sees it), drops the branch
    dim and maps each choice through ``lookup`` (``None``: identity) to the wrapped env's index.

    Args:
        n_agents: agents ``N``.
        n_choices: choices ``K`` of the single branch.
        lookup: the wrapped env's index of each of our ``K`` choices (VMAS:
            ``VMAS_CARDINAL_TO_FLAT``), or ``None`` for the identity.
        group: the agent group's name.

    Examples:
        >>> adapter = BranchActionAdapter(n_agents=2, lookup=VMAS_CARDINAL_TO_FLAT)
        >>> adapter._inv_apply_transform(torch.tensor([[[1], [4]]]))  # -x, +y -> VMAS 3, 2
        tensor([[3, 2]])
        >>> adapter._inv_apply_transform(torch.tensor([[[5], [0]]]))
        Traceback (most recent call last):
        ...
        ValueError: ('agents', 'action') out of range: choices are in [0, 5), got min 0, max 5
    """

    def __init__(
        self,
        n_agents: int,
        n_choices: int = N_ACTIONS,
        lookup: tuple[int, ...] | None = None,
        group: str = _GROUP,
    ) -> None:
        key = (group, "action")
        super().__init__(in_keys_inv=[key], out_keys_inv=[key])
        if lookup is not None and len(lookup) != n_choices:
            raise ValueError(f"lookup has {len(lookup)} entries for {n_choices} choices")
        self.n_agents = n_agents
        self.n_choices = n_choices
        self.group = group
        self.register_buffer(
            "lookup",
            torch.as_tensor(lookup if lookup is not None else range(n_choices), dtype=torch.long),
        )

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        if action.dtype.is_floating_point or action.dtype.is_complex or action.dtype == torch.bool:
            raise ValueError(f"{self.in_keys_inv[0]} must be an integer tensor, got {action.dtype}")
        if action.ndim < 2 or tuple(action.shape[-2:]) != (self.n_agents, 1):
            raise ValueError(
                f"{self.in_keys_inv[0]} must have shape [*B, {self.n_agents}, 1] "
                f"(N agents, one branch), got {list(action.shape)}"
            )
        if ((action < 0) | (action >= self.n_choices)).any():
            raise ValueError(
                f"{self.in_keys_inv[0]} out of range: choices are in [0, {self.n_choices}), "
                f"got min {int(action.min())}, max {int(action.max())}"
            )
        lookup = self.lookup.to(action.device)
        return lookup[action.squeeze(-1).long()]

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        key = self.in_keys_inv[0]
        inner = action_spec[key]
        shape = (*inner.shape[:-1], self.n_agents, 1)
        if inner.shape[-1] != self.n_agents:
            raise ValueError(f"expected an action spec [*B, {self.n_agents}], got {inner.shape}")
        action_spec[key] = Categorical(
            self.n_choices, shape=shape, dtype=torch.int64, device=inner.device
        )
        return action_spec


class AgentTerminal(Transform):
    """Per-agent ``terminated`` / ``done`` as in ``docs/keys.md`` (``done == terminated``).

    Creates them (False) where the wrapper has none (VMAS), keeps the wrapper's per-agent
    ``terminated`` where it has one (mpe2: never set without ``terminate_on_success``), overwrites
    ``done`` with it and removes the per-agent ``truncated``: the time limit is only the root
    ``truncated`` (bootstrap), and a robot is never reset on its own here.
    Place it after :class:`~torchrl.envs.StepCounter`, which propagates truncation to nested
    done keys.

    Args:
        n_agents: agents ``N``.
        group: the agent group's name.

    Examples:
        >>> env = make_coop_nav_env("vmas", num_envs=2, max_steps=3, seed=0)
        >>> td = env.rollout(3, break_when_any_done=False)
        >>> td["next", "done"][:, -1].all().item(), td["next", "agents", "done"].any().item()
        (True, False)
    """

    def __init__(self, n_agents: int, group: str = _GROUP) -> None:
        super().__init__()
        self.n_agents = n_agents
        self.group = group

    def transform_done_spec(self, done_spec: Composite) -> Composite:
        shape = (*done_spec.shape, self.n_agents, 1)
        if self.group in done_spec:
            grp = done_spec[self.group]
            if "truncated" in grp:
                del grp["truncated"]
        else:
            done_spec[self.group] = Composite(
                shape=(*done_spec.shape, self.n_agents), device=done_spec.device
            )
        done_spec[self.group, "terminated"] = _bool_spec(shape, done_spec.device)
        done_spec[self.group, "done"] = _bool_spec(shape, done_spec.device)
        return done_spec

    def _fix(self, td: TensorDictBase) -> TensorDictBase:
        term = td.get((self.group, "terminated"), None)
        if term is None:
            term = torch.zeros(
                (*td.batch_size, self.n_agents, 1), dtype=torch.bool, device=td.device
            )
        td.set((self.group, "terminated"), term)
        td.set((self.group, "done"), term.clone())
        if (self.group, "truncated") in td.keys(True, True):
            del td[self.group, "truncated"]
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._fix(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._fix(tensordict_reset)


class GlobalState(Transform):
    """``"state"`` ``[*B, N*O]``: all agents' observations, concatenated in agent order.

    Args:
        in_key: the per-agent observation ``[*B, N, O]``.
        out_key: where the global state goes.

    Examples:
        >>> GlobalState()._apply_transform(torch.arange(6.0).reshape(1, 3, 2))  # [1, 3, 2] -> [1, 6]
        tensor([[0., 1., 2., 3., 4., 5.]])
    """

    def __init__(self, in_key=(_GROUP, "observation"), out_key: str = "state") -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.flatten(-2, -1)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[self.in_keys[0]]
        shape = (*obs.shape[:-2], obs.shape[-2] * obs.shape[-1])
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=shape, dtype=obs.dtype, device=obs.device
        )
        return observation_spec


class ParticleWorldInfo(Transform):
    """Positions read from the simulator after every reset/step, and the per-step metrics.

    Args:
        read_positions: returns ``(agent_pos [*B, N, 2], landmark_pos [*B, L, 2])`` of the world's
            current state, with the parent env's batch shape.
        agent_radius: collision radius per agent (float or ``[N]``).
        n_agents: agents ``N``, for the specs.
        n_landmarks: landmarks ``L``, for the specs.

    Examples:
        >>> env = make_coop_nav_env("vmas", num_envs=2, n_agents=3, seed=0)
        >>> td = env.reset()
        >>> td["agents", "info", "position"].shape, td["info", "landmark_distance"].shape
        (torch.Size([2, 3, 2]), torch.Size([2, 1]))
    """

    def __init__(
        self,
        read_positions: Callable[[], tuple[torch.Tensor, torch.Tensor]],
        agent_radius: float | torch.Tensor,
        n_agents: int,
        n_landmarks: int,
        group: str = _GROUP,
    ) -> None:
        super().__init__()
        self.read_positions = read_positions
        self.agent_radius = agent_radius
        self.n_agents = n_agents
        self.n_landmarks = n_landmarks
        self.group = group

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        agent_pos, landmark_pos = self.read_positions()
        agent_pos = agent_pos.to(device=td.device, dtype=torch.float32)
        landmark_pos = landmark_pos.to(device=td.device, dtype=torch.float32)
        coll = agent_collisions(agent_pos, self.agent_radius)
        td.set((self.group, "info", "position"), agent_pos)
        td.set((self.group, "info", "collision"), coll)
        td.set(("info", "landmark_position"), landmark_pos)
        td.set(("info", "landmark_distance"), landmark_distance(agent_pos, landmark_pos))
        td.set(("info", "collision"), coll.any(dim=-2))
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._write(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        b, dev = observation_spec.shape, observation_spec.device
        n, nl = self.n_agents, self.n_landmarks
        grp = observation_spec[self.group]
        if "info" not in grp:
            grp["info"] = Composite(shape=(*b, n), device=dev)
        grp["info", "position"] = Unbounded(shape=(*b, n, 2), device=dev)
        grp["info", "collision"] = _bool_spec((*b, n, 1), dev)
        observation_spec["info"] = Composite(
            landmark_position=Unbounded(shape=(*b, nl, 2), device=dev),
            landmark_distance=Unbounded(shape=(*b, 1), device=dev),
            collision=_bool_spec((*b, 1), dev),
            shape=b,
            device=dev,
        )
        return observation_spec


# --------------------------------------------------------------------------------------------
# backends
# --------------------------------------------------------------------------------------------
def _make_vmas(
    num_envs: int, n_agents: int, seed: int | None, device, force_scale: float | None, grid: bool
) -> tuple[EnvBase, list[Transform]]:
    from torchrl.envs import VmasEnv

    # max_steps=None: VMAS would report its horizon as terminated; StepCounter truncates instead.
    base = VmasEnv(
        "simple_spread",
        num_envs=num_envs,
        continuous_actions=False,
        categorical_actions=True,
        max_steps=None,
        seed=seed,
        device=device,
        n_agents=n_agents,
    )
    world = base._env.world
    if force_scale is not None:
        for agent in world.agents:  # force = u * u_multiplier (Environment._set_action)
            agent.action._u_multiplier = float(force_scale)
            agent.action._u_multiplier_tensor = None

    def read_positions():
        agents = torch.stack([a.state.pos for a in world.agents], dim=-2)
        landmarks = torch.stack([lm.state.pos for lm in world.landmarks], dim=-2)
        return agents, landmarks

    radius = torch.tensor([a.shape.radius for a in world.agents])
    info = ParticleWorldInfo(read_positions, radius, n_agents, len(world.landmarks))
    lookup = None if grid else VMAS_CARDINAL_TO_FLAT
    n_choices = 9 if grid else N_ACTIONS
    return base, [info, BranchActionAdapter(n_agents, n_choices, lookup)]


def _make_mpe2_single(
    n_agents: int,
    max_steps: int,
    seed: int | None,
    device,
    force_scale: float | None,
    local_ratio: float,
) -> TransformedEnv:
    from mpe2 import simple_spread_v3
    from torchrl.envs import PettingZooWrapper

    pz = simple_spread_v3.parallel_env(
        N=n_agents,
        local_ratio=local_ratio,
        max_cycles=max_steps,
        continuous_actions=False,
    )
    world = pz.unwrapped.world
    if force_scale is not None:
        for agent in world.agents:  # SimpleEnv._set_action: u *= accel (5.0 when None)
            agent.accel = float(force_scale)
    env = PettingZooWrapper(
        pz,
        group_map={_GROUP: list(pz.possible_agents)},
        categorical_actions=True,
        return_state=False,
        seed=seed,
        device=device,
    )

    def read_positions():
        agents = torch.as_tensor(
            [a.state.p_pos for a in world.agents], dtype=torch.float32, device=device
        )
        landmarks = torch.as_tensor(
            [lm.state.p_pos for lm in world.landmarks], dtype=torch.float32, device=device
        )
        return agents, landmarks

    radius = torch.tensor([a.size for a in world.agents])
    info = ParticleWorldInfo(read_positions, radius, n_agents, len(world.landmarks))
    return TransformedEnv(env, info)


def make_coop_nav_env(
    backend: str = "vmas",
    num_envs: int = 1,
    n_agents: int = 3,
    max_steps: int = 25,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    *,
    force_scale: float | None = None,
    local_ratio: float = 0.5,
    vmas_grid_actions: bool = False,
) -> TransformedEnv:
    """Cooperative navigation (``simple_spread``) with the ``docs/keys.md`` layout.

    Args:
        backend: ``"vmas"`` or ``"pettingzoo"`` (alias ``"mpe2"``).
        num_envs: batch size ``[num_envs]`` (VMAS: vectorised worlds; mpe2: a ``SerialEnv``).
        n_agents: agents (= landmarks).
        max_steps: episode length; reached, it is root ``truncated`` (and ``done``), never
            ``terminated``.
        seed: seeds the env (mpe2 copy ``i`` gets ``seed + i``). VMAS draws from one RNG shared
            by every VMAS env of the process (``Environment.vmas_random_state``).
        device: where tensors live (VMAS also simulates there).
        force_scale: the force of a move action. ``None`` keeps each backend's own (mpe2 5.0,
            VMAS 1.0); ``5.0`` on VMAS matches mpe2's force.
        local_ratio: mpe2's weight of the local (collision) reward; unused by VMAS.
        vmas_grid_actions: VMAS only: expose its native 9 choices (3x3 grid, diagonals included,
            flat index ``3 * ix + iy``) instead of the 5 mpe2-ordered ones.

    Returns:
        a ``TransformedEnv`` of batch size ``[num_envs]`` with the keys of the module docstring.

    Examples:
        >>> env = make_coop_nav_env("vmas", num_envs=8, n_agents=3, max_steps=25, seed=0)
        >>> td = env.rand_step(env.reset())
        >>> td["agents", "observation"].shape, td["agents", "action"].shape
        (torch.Size([8, 3, 14]), torch.Size([8, 3, 1]))
        >>> td["next", "agents", "reward"].shape, td["next", "state"].shape
        (torch.Size([8, 3, 1]), torch.Size([8, 42]))
        >>> make_coop_nav_env("mpe2", num_envs=2, seed=0).reset()["agents", "observation"].shape
        torch.Size([2, 3, 18])
    """
    if backend not in _BACKEND_ALIASES:
        raise ValueError(f"backend must be one of {sorted(_BACKEND_ALIASES)}, got {backend!r}")
    backend = _BACKEND_ALIASES[backend]
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    if not (isinstance(n_agents, int) and n_agents >= 1):
        raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
    if not (isinstance(max_steps, int) and max_steps >= 1):
        raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
    if vmas_grid_actions and backend != "vmas":
        raise ValueError("vmas_grid_actions is only available with backend='vmas'")
    device = torch.device(device)

    inner: list[Transform] = []
    if backend == "vmas":
        base, inner = _make_vmas(num_envs, n_agents, seed, device, force_scale, vmas_grid_actions)
    else:
        fns = [
            functools.partial(
                _make_mpe2_single,
                n_agents,
                max_steps,
                None if seed is None else seed + i,
                device,
                force_scale,
                local_ratio,
            )
            for i in range(num_envs)
        ]
        base = SerialEnv(num_envs, fns, device=device)
        inner = [BranchActionAdapter(n_agents, N_ACTIONS, None)]

    transforms = Compose(
        *inner,
        StepCounter(max_steps=max_steps),
        AgentTerminal(n_agents),
        GlobalState(),
        RewardSum(
            in_keys=[(_GROUP, "reward")],
            out_keys=[(_GROUP, "episode_reward")],
            reset_keys=["_reset"],
        ),
    )
    return TransformedEnv(base, transforms)
