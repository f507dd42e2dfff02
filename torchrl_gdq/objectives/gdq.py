"""Global Dueling Q-learning (GDQ) loss."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from torchrl_gdq.objectives.common import (
    AGENT_DIAGNOSTICS,
    TEAM_REWARDS,
    BranchingQLossBase,
    _check_choice,
    _require,
    centred_advantage,
    chosen_action_value,
    run_module,
    team_reduce,
)

ESTIMATOR_FITS = ("state", "action")
# torchrl's QMixerLoss keys, which name a mixer of chosen action values, not of state values
_QMIXER_KEYS = ("local_value", "global_value")


class GDQLoss(BranchingQLossBase):
    """The GDQ loss: per-agent branching dueling DDQN bootstrapped on a learned global state value.

    Marchesini & Farinelli, "Centralizing State-Values in Dueling Networks for Multi-Robot RL
    Mapless Navigation", section III. For agent ``i`` and branch ``d``:

    - agent target ``y_i = G_i + gamma^n (1 - term_i) (V_part_i + mean_d Ã_i^d(s', a*_d))``
      with ``V_part_i = w V_G' + (1 - w) V_i(s')``, ``V_G' = f_c'([V_1(s') .. V_N(s')])``
      (the estimator's target parameters), ``Ã`` the centred advantage and ``a*_d`` the
      online per-branch argmax; ``loss_agents`` = mean over batch (PER-weighted), agents and
      branches of ``loss_function(y_i, Q_i^d(s, a_d))`` (with ``branch_loss="mean"``, of
      ``loss_function(y_i, mean_d Q_i^d(s, a_d))``);
    - estimator target ``y_c = R + gamma^n M f_c'(v')`` for ``V_G(v)``, ``v = [V_i(s)]``
      detached, ``R`` the mean (or sum) of the ``G_i`` and ``M = mean_i (1 - term_i)`` the
      surviving share; ``loss_global`` = mean (PER-weighted) of ``loss_function(y_c, V_G(v))``;
    - when the estimator writes one value per agent ``V_G,i`` ``[*B, N, 1]`` (e.g.
      :class:`~torchrl_gdq.modules.OthersMeanMixer`), ``V_G,i'`` enters agent ``i``'s target and
      the estimator learns each agent's own return: ``y_c,i = G_i + gamma^n (1 - term_i) V_G,i'``
      (``team_reward`` then plays no part);
    - with ``estimator_fit="action"``, the estimator's prediction and bootstrap carry the
      agents' advantages as the agents' own do: ``V_G,i(v) + mean_d Ã_i^d(s, a_d)`` is fitted
      to ``G_i + gamma^n (1 - term_i) (V_G,i' + mean_d Ã_i^d(s', a*_d))``, the agent target
      at ``w = 1``; the joint ``V_G + R_i[mean_d Ã_i^d(s, a_d)]`` to
      ``R + gamma^n (M V_G' + R_i[(1 - term_i) mean_d Ã_i^d(s', a*_d)])``, ``R_i`` the mean
      (or sum) over agents.

    With a root ``("next", "terminated")`` ``[*B, 1]`` (torchrl's VMAS layout), every agent
    ends with the team: ``M`` is then 0 or 1 and no agent's end is seen on its own.

    ``loss_agents`` sends no gradient into the estimator and ``loss_global`` none into the
    agents; ``"loss"`` is their sum, the one to minimise with one optimiser (``loss_agents``
    and ``loss_global`` come detached, so a trainer that sums every ``loss*`` entry, like
    torchrl's ``Trainer``, still gets the gradient once). The priority
    ``mean_{i,d} |y_i - Q_i^d(s, a_d)|`` (or the max) is written to ``"td_error"`` ``[*B, 1]``.
    ``gamma`` is set by ``make_value_estimator(ValueEstimators.TD0, gamma=...)`` (default 0.99).

    Args:
        agent_network: the agents' dueling network, a TensorDictModule writing the
            ``state_value``, ``advantage`` and ``action_value`` keys:
            :class:`~torchrl_gdq.modules.DuelingQModule`, or torchrl's ``MultiAgentMLP`` in a
            :class:`~torchrl_gdq.modules.DuelingHead` (then torchrl's ``QValueModule`` may follow).
        global_value_network: the estimator ``f_c``, a TensorDictModule reading
            ``(group, "state_value")`` and writing ``"state_value"`` ``[*B, 1]`` (or
            ``[*B, N, 1]``, one per agent), around
            :class:`~torchrl_gdq.modules.GlobalValueMixer` or
            :class:`~torchrl_gdq.modules.OthersMeanMixer`.

    Keyword Args:
        estimator_fit: ``"state"``: ``V_G`` is fitted to ``R + gamma^n M V_G'`` (the paper).
            ``"action"``: the estimator fits the agents' value of their action,
            ``V_G + Ã(s, a)``, to the agents' own kind of target (the formulas above), so that
            ``V_G,i = V_i`` at the agents' fixed point. Defaults to ``"state"``.
        global_value_weight: ``w`` in ``V_part``; ``1.0`` is the paper, ``0.0`` is IQL's
            target. Defaults to ``1.0``.
        team_reward: ``"mean"`` or ``"sum"`` of the ``G_i`` for ``R`` (a joint estimator).
            Defaults to ``"mean"``.
        loss_function: ``"l2"``, ``"smooth_l1"`` (or ``"l1"``). Defaults to ``"l2"``.
        priority_reduction: ``"mean"`` or ``"max"`` of ``|td|`` over agents and branches.
        branch_loss: ``"each"``: every branch's ``Q_i^d(s, a_d)`` is fitted to ``y_i``
            (Tavakoli et al.); ``"mean"``: their mean, the robot's value of its joint action
            ``V_i + mean_d Ã_i^d(s, a_d)`` (the utility VDN and QMIX mix). Defaults to ``"each"``.
        delay_value: target copies of the agent network and of the estimator compute the
            bootstrap (double Q; torchrl's meaning). ``False``: the online networks, detached.
            Defaults to ``True``.
        group: the agent group's name. Defaults to ``"agents"``.
        use_prioritized_weights: weight by ``priority_weight`` when present (``"auto"``).

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.objectives import ValueEstimators
        >>> from torchrl_gdq.modules import DuelingQModule, GlobalValueMixer, MultiAgentDuelingNet
        >>> B, N, D, K, F = 4, 3, 2, 5, 6
        >>> qnet = DuelingQModule(MultiAgentDuelingNet(F, N, D, K))
        >>> mixer = TensorDictModule(GlobalValueMixer(N), in_keys=[("agents", "state_value")],
        ...                          out_keys=["state_value"])
        >>> loss = GDQLoss(qnet, mixer)
        >>> loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)  # doctest: +ELLIPSIS
        GDQLoss(...)
        >>> data = TensorDict({
        ...     ("agents", "observation"): torch.randn(B, N, F),
        ...     ("agents", "action"): torch.randint(K, (B, N, D)),
        ...     ("next", "agents", "observation"): torch.randn(B, N, F),
        ...     ("next", "agents", "reward"): torch.randn(B, N, 1),
        ...     ("next", "agents", "terminated"): torch.zeros(B, N, 1, dtype=torch.bool),
        ...     "steps_to_next_obs": torch.full((B, 1), 3),
        ... }, [B])
        >>> out = loss(data)
        >>> out["loss"].backward()
        >>> data["td_error"].shape
        torch.Size([4, 1])
    """

    @dataclass
    class _AcceptedKeys(BranchingQLossBase._AcceptedKeys):
        """Adds ``global_state_value``: the estimator's ``V_G``, ``[*B, 1]`` or ``[*B, N, 1]``."""

        global_state_value: NestedKey = "state_value"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = [
        "loss",
        "loss_agents",
        "loss_global",
        *AGENT_DIAGNOSTICS,
        "global_value_mean",
        "next_global_value_mean",
        "global_td_abs_mean",
    ]

    global_value_network: TensorDictModule
    global_value_network_params: TensorDictParams
    target_global_value_network_params: TensorDictParams

    def __init__(
        self,
        agent_network: TensorDictModule,
        global_value_network: TensorDictModule,
        *,
        estimator_fit: Literal["state", "action"] = "state",
        global_value_weight: float = 1.0,
        team_reward: Literal["mean", "sum"] = "mean",
        loss_function: str = "l2",
        priority_reduction: Literal["mean", "max"] = "mean",
        branch_loss: Literal["each", "mean"] = "each",
        delay_value: bool = True,
        group: str = "agents",
        use_prioritized_weights: bool | Literal["auto"] = "auto",
    ):
        super().__init__(
            agent_network,
            delay_value=delay_value,
            loss_function=loss_function,
            priority_reduction=priority_reduction,
            branch_loss=branch_loss,
            group=group,
            use_prioritized_weights=use_prioritized_weights,
        )
        _check_choice("team_reward", team_reward, TEAM_REWARDS)
        _check_choice("estimator_fit", estimator_fit, ESTIMATOR_FITS)
        if not 0.0 <= float(global_value_weight) <= 1.0:
            raise ValueError(f"global_value_weight must be in [0, 1], got {global_value_weight}.")
        if not isinstance(global_value_network, TensorDictModule):
            raise TypeError(
                "global_value_network must be a TensorDictModule, e.g. TensorDictModule("
                "GlobalValueMixer(n_agents), in_keys=[('agents', 'state_value')], "
                f"out_keys=['state_value']), got {type(global_value_network).__name__}."
            )
        self.estimator_fit = estimator_fit
        self.global_value_weight = float(global_value_weight)
        self.team_reward = team_reward
        self.convert_to_functional(
            global_value_network,
            "global_value_network",
            create_target_params=self.delay_value,
        )

    def set_keys(self, **kwargs) -> GDQLoss:
        """torchrl's ``set_keys``; QMixerLoss's ``local_value``/``global_value`` are refused."""
        given = sorted(k for k in kwargs if k in _QMIXER_KEYS)
        if given:
            raise ValueError(
                f"GDQLoss.set_keys({', '.join(f'{k}=...' for k in given)}): GDQ mixes the agents' "
                "state values, not their chosen action values, so QMixerLoss's local_value and "
                "global_value have no meaning here. GDQ's keys are state_value (the agent "
                f"network's V_i, the estimator's input; now {self.tensor_keys.state_value!r}) and "
                f"global_state_value (the estimator's output; now "
                f"{self.tensor_keys.global_state_value!r}). Fix: drop them."
            )
        return super().set_keys(**kwargs)

    def _global_value(self, agent_values: torch.Tensor, params: TensorDictParams) -> torch.Tensor:
        """``f_c(v)`` under ``params``: ``[*B, N, 1]`` -> ``[*B, 1]`` (joint) or ``[*B, N, 1]``."""
        batch = agent_values.shape[:-2]
        td = TensorDict({self.tensor_keys.state_value: agent_values}, batch_size=batch)
        td = run_module(self.global_value_network, params, td)
        key = self.tensor_keys.global_state_value
        out = _require(
            type(self).__name__, td, key, None, "[*B, 1] or [*B, N, 1]", "the estimator's output"
        )
        if out.shape not in ((*batch, 1), agent_values.shape):
            raise ValueError(
                f"{type(self).__name__}: {key!r} has shape {tuple(out.shape)}; expected [*B, 1] = "
                f"{(*batch, 1)} (a joint value) or [*B, N, 1] = {tuple(agent_values.shape)} "
                "(one per agent)."
            )
        return out

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Losses and diagnostics (a TensorDict with no batch size); writes ``"td_error"``."""
        tr, value, advantage, action_value = self._read(tensordict)
        chosen = self._regressed(chosen_action_value(action_value, tr.action))  # [*B, N, D or 1]
        nxt = self._next_values(tensordict, tr.action)
        global_value = self._global_value(value.detach(), self.global_value_network_params)
        with torch.no_grad():
            next_value = nxt.state_value
            next_global = self._global_value(next_value, self.target_global_value_network_params)
            per_agent = next_global.dim() == next_value.dim()
            w = self.global_value_weight
            v_g = next_global if per_agent else next_global.unsqueeze(-2)  # [*B, N or 1, 1]
            value_part = w * v_g + (1.0 - w) * next_value
            agent_target = self._agent_target(tr, value_part + nxt.advantage)  # [*B, N, 1]
            action_fit = self.estimator_fit == "action"
            if per_agent:
                bootstrap = next_global + nxt.advantage if action_fit else next_global
                global_target = self._agent_target(tr, bootstrap)
            else:
                bootstrap = tr.nonterminal.mean(dim=-2) * next_global  # M V_G'
                if action_fit:  # each agent's advantage masked by its own termination
                    masked = tr.nonterminal * nxt.advantage
                    bootstrap = bootstrap + team_reduce(masked, self.team_reward)
                global_target = self._team_return(tr, self.team_reward) + tr.discount * bootstrap
        fitted = global_value
        if action_fit:  # the agents' value of the replayed action, through the estimator
            taken = centred_advantage(advantage.detach(), tr.action)  # [*B, N, 1]
            fitted = global_value + (taken if per_agent else team_reduce(taken, self.team_reward))

        agent_td = agent_target - chosen
        global_td = (global_target - fitted).detach()
        self._write_priority(tensordict, agent_td.abs())
        loss_agents = self._distance(chosen, agent_target, tr.weight)
        loss_global = self._distance(fitted, global_target, tr.weight)
        return TensorDict(
            loss=loss_agents + loss_global,
            loss_agents=loss_agents.detach(),
            loss_global=loss_global.detach(),
            **self._agent_diagnostics(tr, value, agent_target, agent_td),
            global_value_mean=global_value.detach().mean(),
            next_global_value_mean=next_global.mean(),
            global_td_abs_mean=global_td.abs().mean(),
        )
