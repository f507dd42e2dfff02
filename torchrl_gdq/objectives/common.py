"""Machinery shared by the branching multi-agent Q losses (GDQ, IQL, VDN/QMIX).

One place for: the TensorDict key contract (``docs/keys.md``), input checks that name the
bad key and the expected shape, the agent network's online/target passes, the n-step TD(0)
bootstrap ``G + gamma ** n * (1 - terminated) * ...``, PER importance weights and the
one-per-transition priority written to ``"td_error"``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, NamedTuple

import torch
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key
from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators, distance_loss

LOSS_FUNCTIONS = ("l2", "smooth_l1", "l1")
PRIORITY_REDUCTIONS = ("mean", "max")
BRANCH_LOSSES = ("each", "mean")
TEAM_REWARDS = ("mean", "sum")


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}.")


def _require(
    owner: str,
    tensordict: TensorDictBase,
    key: NestedKey,
    shape: tuple[int, ...] | None,
    expected: str,
) -> torch.Tensor:
    """``tensordict[key]``, or an error naming ``key`` and the expected shape ``expected``."""
    key = unravel_key(key)
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{owner}: the input has no {key!r} (expected: {expected}).")
    if shape is not None and tuple(value.shape) != tuple(shape):
        raise ValueError(
            f"{owner}: {key!r} has shape {tuple(value.shape)}; expected {expected} = {tuple(shape)}."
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
    per-branch argmax and the evaluation by the target net (``agent_target=True``) or the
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

    The data are n-step transitions (``docs/keys.md``): ``("next", group, "reward")`` is the
    return ``G_i`` ``[*B, N, 1]``, ``("next", group, "terminated")`` ``[*B, N, 1]`` stops the
    bootstrap of that agent (``("next", group, "done")`` is read when it is absent), and
    ``"steps_to_next_obs"`` ``[*B, 1]`` (optional, else 1) is ``n`` in ``gamma ** n``. Only
    this TD(0)-on-n-step-data form is offered: :meth:`make_value_estimator` accepts
    ``ValueEstimators.TD0`` (and ``gamma``) and refuses any other estimator.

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
            advantage: agent network output ``A_i^d`` ``[*B, N, D, K]``.
            action_value: agent network output ``Q_i^d`` ``[*B, N, D, K]``.
            action: branch actions, int64 ``[*B, N, D]``.
            reward: per-agent n-step return under ``"next"``, ``[*B, N, 1]``.
            terminated: per-agent termination under ``"next"``, ``[*B, N, 1]``.
            done: fallback for ``terminated``.
            steps_to_next_obs: window length ``n``, int64 ``[*B, 1]`` (optional).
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
        gamma: float = 0.99,
        agent_target: bool = True,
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
        self.agent_target = bool(agent_target)
        self.group = group
        self.register_buffer("gamma", torch.tensor(self._checked_gamma(gamma)))
        for field in dataclasses.fields(self.tensor_keys):
            key = getattr(self.tensor_keys, field.name)
            if isinstance(key, tuple) and key[0] == "agents":
                setattr(self.tensor_keys, field.name, (group, *key[1:]))
        self.convert_to_functional(
            agent_network, "agent_network", create_target_params=self.agent_target
        )

    # -- torchrl plumbing --------------------------------------------------------------
    @staticmethod
    def _checked_gamma(gamma) -> float:
        gamma = float(gamma)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}.")
        return gamma

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator object: the TD(0) target is computed in forward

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
    def _transition(self, tensordict: TensorDictBase) -> Transition:
        name, keys = type(self).__name__, self.tensor_keys
        batch = tuple(tensordict.batch_size)
        action = _require(name, tensordict, keys.action, None, "int64 [*B, N, D]")
        if action.ndim != len(batch) + 2 or tuple(action.shape[: len(batch)]) != batch:
            raise ValueError(
                f"{name}: {keys.action!r} has shape {tuple(action.shape)}; expected int64 "
                f"[*B, N, D] with *B = {batch}."
            )
        if action.dtype != torch.int64:
            raise ValueError(f"{name}: {keys.action!r} has dtype {action.dtype}; expected int64.")
        agent_shape = (*batch, action.shape[-2], 1)
        reward = _require(name, tensordict, ("next", keys.reward), agent_shape, "[*B, N, 1]")
        term_key = ("next", keys.terminated)
        if tensordict.get(term_key, None) is None:
            term_key = ("next", keys.done)
        terminated = _require(name, tensordict, term_key, agent_shape, "bool [*B, N, 1]")
        steps = tensordict.get(keys.steps_to_next_obs, None)
        if steps is None:
            discount = self.gamma.expand(*batch, 1)
        else:
            steps = _require(name, tensordict, keys.steps_to_next_obs, (*batch, 1), "[*B, 1]")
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

    # -- agent network passes ---------------------------------------------------------
    def _agent_outputs(
        self, tensordict: TensorDictBase, params: TensorDictParams, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(V [*B, N, 1], A [*B, N, D, K], Q [*B, N, D, K])`` of the agent net under ``params``."""
        name, keys, net = type(self).__name__, self.tensor_keys, self.agent_network
        for key in net.in_keys:
            _require(name, tensordict, key, None, "an input of the agent network")
        td = run_module(net, params, tensordict.select(*net.in_keys))
        agent_shape = action.shape[:-1]
        value = _require(name, td, keys.state_value, (*agent_shape, 1), "[*B, N, 1]")
        advantage = _require(name, td, keys.advantage, None, "[*B, N, D, K]")
        if tuple(advantage.shape[:-1]) != tuple(action.shape):
            raise ValueError(
                f"{name}: {keys.advantage!r} has shape {tuple(advantage.shape)}; expected "
                f"[*B, N, D, K] with [*B, N, D] = {tuple(action.shape)} (the action's shape)."
            )
        action_value = _require(name, td, keys.action_value, advantage.shape, "[*B, N, D, K]")
        return value, advantage, action_value

    @torch.no_grad()
    def _next_values(self, tensordict: TensorDictBase, action: torch.Tensor) -> NextValues:
        """Bootstrap terms at ``s'``: online argmax ``a*_d``, evaluated by the target (or online) net."""
        next_td = tensordict.get("next")
        value_online, advantage_online, _ = self._agent_outputs(
            next_td, self.agent_network_params, action
        )
        if self.agent_target:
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
    def _agent_diagnostics(transition: Transition, value: torch.Tensor) -> dict[str, torch.Tensor]:
        value = value.detach()
        return {
            "agent_value_mean": value.mean(),
            "agent_value_std": value.std(correction=0),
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
