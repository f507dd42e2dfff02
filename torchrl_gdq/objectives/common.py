"""Machinery shared by the branching multi-agent Q losses (GDQ, IQL, VDN/QMIX).

One place for: the TensorDict key contract (``docs/keys.md``), input checks that name the
bad key and the expected shape, the agent network's online/target passes, the n-step TD(0)
bootstrap ``G + gamma ** n * (1 - terminated) * ...``, PER importance weights and the
one-per-transition priority written to ``"td_error"``. The module is one concept: what the
three losses share, so that they differ only in their targets.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, distance_loss

from torchrl_gdq.modules.dueling import DuelingQModule, MultiAgentDuelingNet

LOSS_FUNCTIONS = ("l2", "smooth_l1", "l1")
PRIORITY_REDUCTIONS = ("mean", "max")
BRANCH_LOSSES = ("each", "mean")
TEAM_REWARDS = ("mean", "sum")
# What every loss returns besides "loss" (see BranchingQLossBase._agent_diagnostics)
AGENT_DIAGNOSTICS = [
    "agent_value_mean",
    "agent_value_std",
    "target_mean",
    "td_abs_mean",
    "terminal_fraction",
]


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}.")


def _require(
    owner: str,
    tensordict: TensorDictBase,
    key: NestedKey,
    shape: tuple[int, ...] | None,
    expected: str,
    where: str = "the input",
) -> torch.Tensor:
    """``tensordict[key]``, or an error naming ``key``, ``where`` it was looked for and the
    expected shape ``expected``."""
    key = unravel_key(key)
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{owner}: {where} has no {key!r} (expected: {expected}).")
    if shape is not None and tuple(value.shape) != tuple(shape):
        raise ValueError(
            f"{owner}: {key!r} in {where} has shape {tuple(value.shape)}; expected {expected} = "
            f"{tuple(shape)}."
        )
    return value


def team_reduce(x: torch.Tensor, how: str) -> torch.Tensor:
    """Mean or sum over the agent dimension: ``[*B, N, 1]`` -> ``[*B, 1]``.

    Examples:
        >>> r = torch.tensor([[[1.0], [-1.0], [3.0]]])  # [1, 3, 1]
        >>> team_reduce(r, "mean"), team_reduce(r, "sum")
        (tensor([[1.]]), tensor([[3.]]))
    """
    return x.mean(dim=-2) if how == "mean" else x.sum(dim=-2)


def chosen_action_value(action_value: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``Q^d(s, a_d)``: ``[*B, N, D, K]`` at ``[*B, N, D]`` -> ``[*B, N, D]``.

    Examples:
        >>> q = torch.arange(10.0).reshape(1, 1, 2, 5)  # one agent, D=2 branches of K=5
        >>> chosen_action_value(q, torch.tensor([[[4, 0]]]))
        tensor([[[4., 5.]]])
    """
    return action_value.gather(-1, action.unsqueeze(-1)).squeeze(-1)


def centred_advantage(advantage: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``mean_d Ã^d(s, a_d)``, ``Ã = A - mean_K A``: ``[*B, N, D, K]`` at ``[*B, N, D]`` -> ``[*B, N, 1]``.

    Examples:
        >>> a = torch.tensor([[[[0.0, 2.0], [1.0, 1.0]]]])  # one agent, D=2 branches of K=2
        >>> centred_advantage(a, torch.tensor([[[1, 0]]]))
        tensor([[[0.5000]]])
    """
    centred = advantage - advantage.mean(dim=-1, keepdim=True)
    return centred.gather(-1, index.unsqueeze(-1)).mean(dim=-2)


class Transition(NamedTuple):
    """The parts of a replayed transition every loss needs (``N`` agents, ``D`` branches).

    Built by the losses from a replay sample; ``discount`` is ``gamma ** steps_to_next_obs``.

    Examples:
        >>> B, N, D = 4, 2, 2
        >>> tr = Transition(torch.zeros(B, N, D, dtype=torch.long), torch.zeros(B, N, 1),
        ...                 torch.ones(B, N, 1), torch.full((B, 1), 0.99**3), None)
        >>> tr.nonterminal.shape, tr.discount.shape
        (torch.Size([4, 2, 1]), torch.Size([4, 1]))
    """

    action: torch.Tensor  # int64 [*B, N, D]
    reward: torch.Tensor  # [*B, N, 1]  n-step return G_i
    nonterminal: torch.Tensor  # [*B, N, 1]  1 - terminated_i
    discount: torch.Tensor  # [*B, 1]  gamma ** steps_to_next_obs
    weight: torch.Tensor | None  # [*B] or [*B, 1]  PER importance weights


class NextValues(NamedTuple):
    """The agents' bootstrap terms at ``s'`` (no gradient), each ``[*B, N, 1]``.

    ``mean_d Q_i^d(s', a*_d) = state_value + advantage``, with ``a*_d`` the online
    per-branch argmax and the evaluation by the target net (``delay_value=True``) or the
    online net.

    Examples:
        >>> z = torch.zeros(4, 2, 1)
        >>> NextValues(state_value=z, state_value_online=z, advantage=z).advantage.shape
        torch.Size([4, 2, 1])
    """

    state_value: torch.Tensor  # V_i(s') from the evaluating net
    state_value_online: torch.Tensor  # V_i(s') from the online net
    advantage: torch.Tensor  # mean_d Ã_i^d(s', a*_d), Ã the centred advantage


class BranchingQLossBase(LossModule):
    """Base of the losses over a :class:`~torchrl_gdq.modules.DuelingQModule`-like agent network.

    Not used directly: see :class:`~torchrl_gdq.objectives.GDQLoss`,
    :class:`~torchrl_gdq.objectives.BranchingDQNLoss` and
    :class:`~torchrl_gdq.objectives.BranchingMixerDQNLoss`.

    The data are n-step transitions (docs page "TensorDict keys"), in this package's layout or
    in torchrl's multi-agent layout as ``VmasEnv`` and ``PettingZooWrapper`` give it:

    - ``(group, "action")``: int64 ``[*B, N, D]`` (``D`` branches), or ``[*B, N]``, one
      categorical choice per agent, read as ``D = 1`` (the agent network may then write its
      advantage and action value as ``[*B, N, K]``);
    - ``("next", group, "reward")`` ``[*B, N, 1]``, the return ``G_i`` of each agent; when it
      is absent, the root team reward ``("next", "reward")`` ``[*B, 1]`` is given to every agent
      (and is the team return ``R`` of a joint value as it is, whatever ``team_reward``);
    - ``("next", group, "terminated")`` ``[*B, N, 1]`` stops that agent's bootstrap; when it is
      absent, the root ``("next", "terminated")`` ``[*B, 1]`` (the whole team terminated) is
      given to every agent, then ``done`` in the same order. A root termination stops every
      agent's bootstrap together: the losses cannot tell one agent's end from the team's;
    - ``"steps_to_next_obs"`` int64 ``[*B, 1]`` (absent: 1, one-step data) is ``n`` in
      ``gamma ** n``.

    Shapes and dtypes are checked on every batch. Values (action indices in ``[0, K)``, finite
    rewards, ``steps_to_next_obs >= 1``) are checked on every batch whose action is on the CPU
    (one small reduction), and on the first batch otherwise: on a GPU the check would wait for
    the device on every update. :meth:`check_batch` runs every check on demand, e.g. where data
    enter a replay buffer.

    Only TD(0) on n-step data is offered: :meth:`make_value_estimator` accepts
    ``ValueEstimators.TD0`` (and ``gamma``, by default 0.99) and refuses any other estimator.

    Examples:
        Every subclass shares the key contract and the value-estimator rule:

        >>> from torchrl.objectives.utils import ValueEstimators
        >>> from torchrl_gdq.modules import DuelingQModule, MultiAgentDuelingNet
        >>> from torchrl_gdq.objectives import BranchingDQNLoss
        >>> loss = BranchingDQNLoss(DuelingQModule(MultiAgentDuelingNet(5, 2, 2, 3)))
        >>> loss.in_keys[0], loss.tensor_keys.terminated
        (('agents', 'action'), ('agents', 'terminated'))
        >>> loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9).gamma
        tensor(0.9000)
        >>> loss.make_value_estimator(ValueEstimators.GAE)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        NotImplementedError: BranchingDQNLoss computes its own TD(0) target ...
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``set_keys(name=key)``); group-prefixed keys follow ``group``.

        The observation keys are the agent network's own ``in_keys`` (read at the root and
        under ``"next"``), as in torchrl's ``DQNLoss``.

        Attributes:
            state_value: agent network output ``V_i`` ``[*B, N, 1]``.
            advantage: agent network output ``A_i^d`` ``[*B, N, D, K]`` (or ``[*B, N, K]``).
            action_value: agent network output ``Q_i^d`` ``[*B, N, D, K]`` (or ``[*B, N, K]``).
            action: branch actions, int64 ``[*B, N, D]`` (or ``[*B, N]``).
            reward: per-agent n-step return under ``"next"``, ``[*B, N, 1]`` (root fallback).
            terminated: per-agent termination under ``"next"``, bool ``[*B, N, 1]`` (root
                fallback).
            done: fallback for ``terminated``.
            steps_to_next_obs: window length ``n``, int64 ``[*B, 1]`` (optional: 1).
            priority: where the priority ``[*B, 1]`` is written. ``"td_error"``.
            priority_weight: PER importance weights ``[*B]`` (``"_weight"`` is also read).
        """

        state_value: NestedKey = ("agents", "state_value")
        advantage: NestedKey = ("agents", "advantage")
        action_value: NestedKey = ("agents", "action_value")
        action: NestedKey = ("agents", "action")
        reward: NestedKey = ("agents", "reward")
        terminated: NestedKey = ("agents", "terminated")
        done: NestedKey = ("agents", "done")
        steps_to_next_obs: NestedKey = "steps_to_next_obs"
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)
    _schedulable_buffers = frozenset({"gamma"})
    out_keys: list[str]

    agent_network: TensorDictModule
    agent_network_params: TensorDictParams
    target_agent_network_params: TensorDictParams

    def __init__(
        self,
        agent_network: TensorDictModule,
        *,
        delay_value: bool = True,
        loss_function: str = "l2",
        priority_reduction: str = "mean",
        branch_loss: Literal["each", "mean"] = "each",
        group: str = "agents",
        use_prioritized_weights: bool | Literal["auto"] = "auto",
    ):
        super().__init__()
        _check_choice("loss_function", loss_function, LOSS_FUNCTIONS)
        _check_choice("priority_reduction", priority_reduction, PRIORITY_REDUCTIONS)
        _check_choice("branch_loss", branch_loss, BRANCH_LOSSES)
        _check_choice("use_prioritized_weights", use_prioritized_weights, (True, False, "auto"))
        if not isinstance(agent_network, TensorDictModule):
            raise TypeError(
                f"agent_network must be a TensorDictModule (e.g. DuelingQModule), got "
                f"{type(agent_network).__name__}."
            )
        self.loss_function = loss_function
        self.priority_reduction = priority_reduction
        self.branch_loss = branch_loss
        self.use_prioritized_weights = use_prioritized_weights
        self.delay_value = bool(delay_value)
        self.group = group
        self._values_checked = False
        self._reward_key: NestedKey = ("next", self.tensor_keys.reward)
        self._reward_is_team = False
        self.register_buffer("gamma", torch.tensor(0.99))
        for field in dataclasses.fields(self.tensor_keys):
            key = getattr(self.tensor_keys, field.name)
            if isinstance(key, tuple) and key[0] == "agents":
                setattr(self.tensor_keys, field.name, (group, *key[1:]))
        self._check_agent_network(agent_network)
        self.convert_to_functional(
            agent_network, "agent_network", create_target_params=self.delay_value
        )
        self._own_network = self._runs_own_network()

    def _check_agent_network(self, agent_network: TensorDictModule) -> None:
        """A dueling network: its ``out_keys`` hold the state value and the advantage."""
        keys = self.tensor_keys
        out_keys = [unravel_key(k) for k in agent_network.out_keys]
        missing = [
            unravel_key(k)
            for k in (keys.state_value, keys.advantage, keys.action_value)
            if unravel_key(k) not in out_keys
        ]
        if missing:
            raise ValueError(
                f"{type(self).__name__} needs a dueling agent network that writes the state value "
                f"{unravel_key(keys.state_value)!r}, the advantage {unravel_key(keys.advantage)!r} "
                f"and the action value {unravel_key(keys.action_value)!r}; this network writes "
                f"{out_keys} (missing {missing}). Fix: DuelingQModule(MultiAgentDuelingNet(...)), "
                "or wrap torchrl's MultiAgentMLP(n_agent_outputs=1 + K) in DuelingHead, with "
                "out_keys=[(group, 'state_value'), (group, 'advantage'), (group, 'action_value')] "
                "(torchrl_gdq.modules)."
            )

    # -- torchrl plumbing --------------------------------------------------------------
    @staticmethod
    def _checked_gamma(gamma) -> float:
        gamma = float(gamma)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}.")
        return gamma

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # no value estimator object (the TD(0) target is computed in forward); set_keys may
        # have moved the network's keys away from its outputs: check the fast path again
        self._own_network = self._runs_own_network()

    def _runs_own_network(self) -> bool:
        """Whether the agent network is ``DuelingQModule(MultiAgentDuelingNet)`` writing the keys
        the loss reads: then it runs through ``forward_with``, without TensorDict plumbing."""
        net, keys = self.__dict__.get("agent_network"), self.tensor_keys  # None while building
        return (
            isinstance(net, DuelingQModule)
            and isinstance(net.module, MultiAgentDuelingNet)
            and [unravel_key(k) for k in net.out_keys]
            == [unravel_key(k) for k in (keys.state_value, keys.advantage, keys.action_value)]
        )

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Only ``ValueEstimators.TD0`` (the n-step data already hold the returns); sets ``gamma``."""
        if value_type is None:
            value_type = self.default_value_estimator
        if value_type != ValueEstimators.TD0:
            raise NotImplementedError(
                f"{type(self).__name__} computes its own TD(0) target on n-step transitions "
                f"(gamma ** steps_to_next_obs, per-agent termination); value_type={value_type!r} "
                "is not supported, only ValueEstimators.TD0. Build multi-step returns in the "
                "replay pipeline instead."
            )
        hyperparams.pop("device", None)
        gamma = hyperparams.pop("gamma", None)
        if hyperparams:
            raise TypeError(
                f"{type(self).__name__}.make_value_estimator accepts only gamma, got {sorted(hyperparams)}."
            )
        if gamma is not None:
            self.gamma.fill_(self._checked_gamma(gamma))
        self.value_type = value_type
        return self

    def _default_value_estimator(self) -> None:
        self.make_value_estimator(ValueEstimators.TD0)

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys the loss reads: action, next reward and termination, window length, and the
        agent network's inputs at ``s`` and under ``"next"``."""
        keys = self.tensor_keys
        net_keys = list(self.agent_network.in_keys)
        return [
            keys.action,
            ("next", keys.reward),
            ("next", keys.terminated),
            keys.steps_to_next_obs,
            *net_keys,
            *[("next", key) for key in net_keys],
        ]

    # -- reading the batch ------------------------------------------------------------
    def _per_agent(
        self,
        tensordict: TensorDictBase,
        keys: Sequence[NestedKey],
        agent_shape: tuple[int, ...],
        what: str,
    ) -> tuple[NestedKey, torch.Tensor]:
        """The first of ``("next", key)`` (then its root ``("next", key[-1])``) for ``keys``,
        ``[*B, N, 1]`` or a team value ``[*B, 1]`` given to every agent -> ``[*B, N, 1]``."""
        name = type(self).__name__
        candidates: list[NestedKey] = []
        for key in keys:
            key = unravel_key(key)
            candidates.append(unravel_key(("next", key)))
            if isinstance(key, tuple) and len(key) > 1:
                candidates.append(("next", key[-1]))
        team_shape = (*agent_shape[:-2], 1)
        expected = (
            f"{what} [*B, N, 1] = {agent_shape} (per agent) or [*B, 1] = {team_shape} "
            "(one for the team, given to every agent)"
        )
        for key in candidates:
            value = tensordict.get(key, None)
            if value is None:
                continue
            if tuple(value.shape) == team_shape:
                value = value.unsqueeze(-2).expand(agent_shape)
            elif tuple(value.shape) != agent_shape:
                raise ValueError(
                    f"{name}: {key!r} has shape {tuple(value.shape)}; expected {expected}."
                )
            return key, value
        raise KeyError(
            f"{name}: the input has no {candidates[0]!r} (nor {', '.join(map(repr, candidates[1:]))}); "
            f"expected {expected}. Fix: write it in the data, or set_keys() to where it is."
        )

    def _transition(self, tensordict: TensorDictBase) -> Transition:
        name, keys = type(self).__name__, self.tensor_keys
        batch = tuple(tensordict.batch_size)
        layouts = "int64 [*B, N, D] (D branches) or [*B, N] (a categorical action, D = 1)"
        action = _require(name, tensordict, keys.action, None, layouts)
        if action.ndim not in (len(batch) + 1, len(batch) + 2) or (
            tuple(action.shape[: len(batch)]) != batch
        ):
            raise ValueError(
                f"{name}: {keys.action!r} has shape {tuple(action.shape)}; expected {layouts} "
                f"with *B = {batch}. Fix: one-hot actions -> a Categorical action spec "
                "(e.g. VmasEnv(categorical_actions=True)), or action.argmax(-1)."
            )
        if action.dtype != torch.int64:
            raise ValueError(
                f"{name}: {keys.action!r} has dtype {action.dtype}; expected int64 action "
                "indices. Fix: store action.long()."
            )
        if action.ndim == len(batch) + 1:
            action = action.unsqueeze(-1)
        agent_shape = (*batch, action.shape[-2], 1)
        self._reward_key, reward = self._per_agent(tensordict, [keys.reward], agent_shape, "float")
        self._reward_is_team = tensordict.get(self._reward_key).ndim == len(batch) + 1
        term_key, terminated = self._per_agent(
            tensordict, [keys.terminated, keys.done], agent_shape, "bool"
        )
        if terminated.dtype != torch.bool:
            raise ValueError(
                f"{name}: {term_key!r} has dtype {terminated.dtype}; expected bool (True where "
                "the episode ended for that agent). Fix: store terminated.bool()."
            )
        steps = tensordict.get(keys.steps_to_next_obs, None)
        if steps is None:
            discount = self.gamma.expand(*batch, 1)
        else:
            steps = _require(name, tensordict, keys.steps_to_next_obs, (*batch, 1), "[*B, 1]")
            if steps.is_floating_point():
                raise ValueError(
                    f"{name}: {keys.steps_to_next_obs!r} has dtype {steps.dtype}; expected an "
                    "integer count of env steps >= 1. Fix: store it as int64."
                )
            discount = self.gamma ** steps.to(self.gamma.dtype)
        weight = None
        if self.use_prioritized_weights in (True, "auto"):
            weight = tensordict.get(keys.priority_weight, None)
            if weight is None:
                weight = tensordict.get("_weight", None)
            if weight is not None and tuple(weight.shape) not in (batch, (*batch, 1)):
                raise ValueError(
                    f"{name}: {keys.priority_weight!r} has shape {tuple(weight.shape)}; "
                    f"expected [*B] or [*B, 1] with *B = {batch}."
                )
        return Transition(action, reward, 1.0 - terminated.to(reward.dtype), discount, weight)

    def _check_values(
        self, tensordict: TensorDictBase, transition: Transition, choices: int
    ) -> None:
        """Action indices in ``[0, K)``, finite rewards, ``steps_to_next_obs >= 1``: one
        reduction, read on the host (see the class docstring for when)."""
        name, keys = type(self).__name__, self.tensor_keys
        action, reward = transition.action, transition.reward
        steps = tensordict.get(keys.steps_to_next_obs, None)
        bad = torch.stack(
            [
                ((action < 0) | (action >= choices)).any(),
                ~torch.isfinite(reward).all(),
                (steps < 1).any() if steps is not None else action.new_zeros((), dtype=torch.bool),
            ]
        ).tolist()
        self._values_checked = True
        if bad[0]:
            low, high = int(action.min()), int(action.max())
            raise ValueError(
                f"{name}: {keys.action!r} holds indices in [{low}, {high}]; expected indices in "
                f"[0, {choices}) (K = {choices}, the agent network's advantage has "
                f"{choices} choices per branch). Fix: the env's action spec and the network's K "
                "must agree."
            )
        if bad[1]:
            key = self._reward_key
            count = int((~torch.isfinite(tensordict.get(key))).sum())
            raise ValueError(
                f"{name}: {key!r} has {count} non-finite entries (nan or inf); expected finite "
                "rewards. Fix: find where the env or a transform writes them, or drop those "
                "transitions before replay."
            )
        if bad[2]:
            raise ValueError(
                f"{name}: {keys.steps_to_next_obs!r} has values down to {int(steps.min())}; "
                "expected counts of env steps >= 1 (gamma ** n discounts the bootstrap). Fix: "
                "the n-step transform writes n >= 1; leave the key out for one-step data."
            )

    def check_batch(self, tensordict: TensorDictBase) -> None:
        """Every check of the input, values included, on ``tensordict`` (raises on the first
        problem; nothing is written). For data about to enter a replay buffer.

        Examples:
            >>> from tensordict import TensorDict
            >>> from torchrl_gdq.modules import DuelingQModule, MultiAgentDuelingNet
            >>> from torchrl_gdq.objectives import BranchingDQNLoss
            >>> loss = BranchingDQNLoss(DuelingQModule(MultiAgentDuelingNet(5, 2, 1, 3)))
            >>> data = TensorDict({
            ...     ("agents", "observation"): torch.randn(4, 2, 5),
            ...     ("agents", "action"): torch.full((4, 2), 3),
            ...     ("next", "agents", "observation"): torch.randn(4, 2, 5),
            ...     ("next", "reward"): torch.zeros(4, 1),
            ...     ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool),
            ... }, [4])
            >>> loss.check_batch(data)  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            ValueError: BranchingDQNLoss: ('agents', 'action') holds indices in [3, 3]; expected indices in [0, 3) ...
        """
        with torch.no_grad():
            self._read(tensordict.copy(), check_values=True)

    def _read(
        self, tensordict: TensorDictBase, *, check_values: bool | None = None
    ) -> tuple[Transition, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The transition and the online agent outputs at ``s`` (``V``, ``A``, ``Q``)."""
        tr = self._transition(tensordict)
        value, advantage, action_value = self._agent_outputs(
            tensordict, self.agent_network_params, tr.action
        )
        if check_values is None:
            check_values = tr.action.device.type == "cpu" or not self._values_checked
        if check_values:
            self._check_values(tensordict, tr, advantage.shape[-1])
        return tr, value, advantage, action_value

    # -- agent network passes ---------------------------------------------------------
    def _agent_outputs(
        self, tensordict: TensorDictBase, params: TensorDictParams, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(V [*B, N, 1], A [*B, N, D, K], Q [*B, N, D, K])`` of the agent net under ``params``."""
        name, keys, net = type(self).__name__, self.tensor_keys, self.agent_network
        inputs = [
            _require(name, tensordict, key, None, "an input of the agent network")
            for key in net.in_keys
        ]
        out = "the agent network's output"
        agent_shape = action.shape[:-1]
        if self._own_network:  # the package's network: one call, no parameter swap
            value, advantage, action_value = net.module.forward_with(params["module"], *inputs)
        else:
            td = run_module(net, params, tensordict.select(*net.in_keys))
            value = _require(name, td, keys.state_value, None, "[*B, N, 1]", out)
            advantage = _require(name, td, keys.advantage, None, "[*B, N, D, K]", out)
            action_value = _require(name, td, keys.action_value, None, "[*B, N, D, K]", out)
        if tuple(value.shape) != (*agent_shape, 1):
            raise ValueError(
                f"{name}: {keys.state_value!r} in {out} has shape {tuple(value.shape)}; expected "
                f"[*B, N, 1] = {(*agent_shape, 1)}."
            )
        if action.shape[-1] == 1 and advantage.ndim == action.ndim:  # categorical: [*B, N, K]
            advantage, action_value = advantage.unsqueeze(-2), action_value.unsqueeze(-2)
        for key, tensor in ((keys.advantage, advantage), (keys.action_value, action_value)):
            if tuple(tensor.shape[:-1]) != tuple(action.shape):
                raise ValueError(
                    f"{name}: {key!r} in {out} has shape {tuple(tensor.shape)}; expected "
                    f"[*B, N, D, K] with [*B, N, D] = {tuple(action.shape)} (the action's shape; "
                    "[*B, N, K] for a categorical action [*B, N])."
                )
        return value, advantage, action_value

    @torch.no_grad()
    def _next_values(self, tensordict: TensorDictBase, action: torch.Tensor) -> NextValues:
        """Bootstrap terms at ``s'``: online argmax ``a*_d``, evaluated by the target (or online) net."""
        next_td = tensordict.get("next")
        value_online, advantage_online, _ = self._agent_outputs(
            next_td, self.agent_network_params, action
        )
        if self.delay_value:
            value, advantage, _ = self._agent_outputs(
                next_td, self.target_agent_network_params, action
            )
        else:
            value, advantage = value_online, advantage_online
        best = advantage_online.argmax(dim=-1)  # a*_d  [*B, N, D]
        return NextValues(value, value_online, centred_advantage(advantage, best))

    # -- targets, losses, priorities --------------------------------------------------
    def _regressed(self, chosen: torch.Tensor) -> torch.Tensor:
        """What is fitted to ``y_i``: every branch's ``Q_i^d(s, a_d)`` ``[*B, N, D]``
        (``branch_loss="each"``, Tavakoli et al.) or their mean ``[*B, N, 1]`` (``"mean"``:
        the robot's value of its joint action, ``V_i + mean_d Ã_i^d(s, a_d)``, as its target's
        bootstrap is built and as VDN and QMIX mix it)."""
        return chosen if self.branch_loss == "each" else chosen.mean(dim=-1, keepdim=True)

    def _team_return(self, transition: Transition, how: str) -> torch.Tensor:
        """``R`` ``[*B, 1]``: the mean or sum of the ``G_i``, or the team reward as it came
        (a root ``[*B, 1]`` reward is already the team's)."""
        if self._reward_is_team:
            return transition.reward[..., 0, :]
        return team_reduce(transition.reward, how)

    @staticmethod
    def _agent_target(transition: Transition, bootstrap: torch.Tensor) -> torch.Tensor:
        """``y_i = G_i + gamma^n (1 - term_i) * bootstrap_i``, all ``[*B, N, 1]``."""
        return (
            transition.reward
            + transition.discount.unsqueeze(-2) * transition.nonterminal * bootstrap
        )

    def _distance(
        self, prediction: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None
    ) -> torch.Tensor:
        """Mean of ``loss_function(target, prediction)`` over every dim, PER-weighted by batch."""
        loss = distance_loss(prediction, target.expand_as(prediction), self.loss_function)
        return self._reduce_loss(loss, reduction="mean", weights=weight)

    def _write_priority(self, tensordict: TensorDictBase, abs_td: torch.Tensor) -> torch.Tensor:
        """Reduce ``|td|`` ``[*B, ...]`` to one priority per transition ``[*B, 1]`` and write it."""
        flat = abs_td.detach().flatten(start_dim=tensordict.ndim)
        if self.priority_reduction == "mean":
            priority = flat.mean(dim=-1, keepdim=True)
        else:
            priority = flat.amax(dim=-1, keepdim=True)
        tensordict.set(self.tensor_keys.priority, priority, inplace=True)
        return priority

    @staticmethod
    def _agent_diagnostics(
        transition: Transition, value: torch.Tensor, target: torch.Tensor, td: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The diagnostics every loss returns: ``agent_value_mean``/``_std`` (``V_i(s)``),
        ``target_mean`` and ``td_abs_mean`` (of the TD error the priority is made of) and
        ``terminal_fraction``."""
        value = value.detach()
        return {
            "agent_value_mean": value.mean(),
            "agent_value_std": value.std(correction=0),
            "target_mean": target.detach().mean(),
            "td_abs_mean": td.detach().abs().mean(),
            "terminal_fraction": 1.0 - transition.nonterminal.mean(),
        }


def run_module(
    module: TensorDictModule, params: TensorDictParams, tensordict: TensorDictBase
) -> TensorDictBase:
    """Run a functional ``module`` with ``params`` on ``tensordict`` (in place).

    How the losses run one network under its online or its target parameters.

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> module = TensorDictModule(torch.nn.Linear(2, 1), in_keys=["x"], out_keys=["y"])
        >>> params = TensorDictParams(TensorDict.from_module(module).data.clone().zero_())
        >>> run_module(module, params, TensorDict({"x": torch.ones(3, 2)}, [3]))["y"].abs().sum().item()
        0.0
        >>> module(TensorDict({"x": torch.ones(3, 2)}, [3]))["y"].abs().sum().item() > 0  # own weights again
        True
    """
    with params.to_module(module, preserve_module_state=False):
        return module(tensordict)


__all__ = [
    "BranchingQLossBase",
    "NextValues",
    "Transition",
    "centred_advantage",
    "chosen_action_value",
    "run_module",
    "team_reduce",
]
