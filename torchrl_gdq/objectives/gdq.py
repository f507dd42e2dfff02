"""Global Dueling Q-learning (GDQ) loss."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from torchrl_gdq.objectives.common import (
    TEAM_REWARDS,
    BranchingQLossBase,
    _check_choice,
    _require,
    centred_advantage,
    chosen_action_value,
    run_module,
    team_reduce,
)

GLOBAL_TERMINATIONS = ("survival", "all", "none")
ESTIMATOR_FITS = ("state", "action")


class GDQLoss(BranchingQLossBase):
    """The GDQ loss: per-agent branching dueling DDQN bootstrapped on a learned joint state value.

    For agent ``i`` and branch ``d`` (``DESIGN.md`` section 4; paper section III):

    - agent target ``y_i = G_i + gamma^n (1 - term_i) (V_part_i + mean_d Ã_i^d(s', a*_d))``
      with ``V_part_i = w V_G' + (1 - w) V_i(s')``, ``V_G' = f_c'([V_1(s') .. V_N(s')])``
      (the estimator's *target* parameters), ``Ã`` the centred advantage and ``a*_d`` the
      online per-branch argmax; ``loss_agents`` = mean over batch (PER-weighted), agents and
      branches of ``loss_function(y_i, Q_i^d(s, a_d))`` (with ``branch_loss="mean"``, of
      ``loss_function(y_i, mean_d Q_i^d(s, a_d))``);
    - estimator target ``y_c = R + gamma^n M f_c'(v')`` for ``V_G(v)``, ``v = [V_i(s)]``
      detached, ``R`` the mean (or sum) of the ``G_i`` and ``M`` the termination mask;
      ``loss_global`` = mean (PER-weighted) of ``loss_function(y_c, V_G(v))``;
    - or, when the estimator writes one value per agent ``V_G,i`` ``[*B, N, 1]`` (e.g.
      ``GlobalValueMixer(N, per_agent=True)``), ``V_G,i'`` enters agent ``i``'s target and the
      estimator learns each agent's own return: ``y_c,i = G_i + gamma^n (1 - term_i) V_G,i'``
      (``team_reward`` and ``global_termination`` then play no part);
    - with ``estimator_fit="action"``, the estimator's prediction and bootstrap carry the
      agents' advantages as the agents' own do: ``V_G,i(v) + mean_d Ã_i^d(s, a_d)`` is fitted
      to ``G_i + gamma^n (1 - term_i) (V_G,i' + mean_d Ã_i^d(s', a*_d))``, the agent target
      at ``w = 1``; the joint ``V_G + R_i[mean_d Ã_i^d(s, a_d)]`` to
      ``R + gamma^n (M V_G' + R_i[(1 - term_i) mean_d Ã_i^d(s', a*_d)])``, ``R_i`` the mean
      (or sum) over agents;
    - with ``estimator_baseline=True``, ``y_i - w (V_G,i(v) - V_i(s))`` replaces ``y_i``
      (``V_G(v)`` for a joint estimator; online, no gradient): the agent then regresses its own
      ``V_i(s)`` plus the estimator's TD error, so the part of its return that the other agents'
      state at ``s`` predicts is taken out of the target instead of being bootstrapped on.

    ``loss_agents`` sends no gradient into the estimator and ``loss_global`` none into the
    agents, so their sum can be minimised with one optimiser. The priority
    ``mean_{i,d} |y_i - Q_i^d(s, a_d)|`` (or the max) is written to ``"td_error"`` ``[*B, 1]``.

    Args:
        agent_network: the agents' :class:`~torchrl_gdq.modules.DuelingQModule` (or any
            TensorDictModule writing the ``state_value``/``advantage``/``action_value`` keys).
        global_value_network: the estimator ``f_c``, a TensorDictModule reading
            ``(group, "state_value")`` and writing ``"state_value"`` ``[*B, 1]`` (or
            ``[*B, N, 1]``, one per agent), e.g. around
            :class:`~torchrl_gdq.modules.GlobalValueMixer`.

    Keyword Args:
        gamma: discount. Defaults to ``0.99``.
        agent_target: a target copy of the agent network evaluates ``Ã(s', a*)`` (double Q).
            ``False`` is the paper's simplification: everything from the online net,
            detached. Defaults to ``True``.
        next_value_from: ``"target"`` or ``"online"``: the agent network whose ``V_i(s')``
            feeds ``f_c'`` and ``V_part``. Defaults to ``"target"`` when ``agent_target``.
        estimator_target: the estimator's own target copy computes ``f_c'`` (the paper).
            ``False``: the online estimator, detached (torchrl's ``delay_value=False``).
            Defaults to ``True``.
        estimator_fit: ``"state"``: ``V_G`` is fitted to ``R + gamma^n M V_G'`` (the paper).
            With mean-centred advantages ``V_i`` is the value of the *average* action, so this
            ``V_G`` learns the replayed actions' n steps and then the average action, while the
            agents bootstrap on the greedy one; ``V_G' - V_i'`` then carries the advantage of
            the replayed actions and pulls the agent targets down while those are exploratory
            (``docs/gdq-stability.md`` section 20). ``"action"``: the estimator fits the
            agents' value of their action, ``V_G + Ã(s, a)``, to the agents' own kind of target
            (``V_G' + Ã(s', a*)`` bootstrapped; the formulas above), so that ``V_G,i = V_i`` at
            the agents' fixed point. Defaults to ``"state"``.
        estimator_baseline: subtract the estimator's offset at ``s``, ``w (V_G(v) - V_i(s))``,
            from every agent target. A decentralised ``Q_i(s_i, a)`` cannot predict the other
            agents' part of ``V_G'``; bootstrapping on it adds their noise to the target
            (``docs/gdq-stability.md`` section 21). The offset at ``s`` cancels the part that
            the others' state at ``s`` already determined. Defaults to ``False`` (the paper).
        global_value_weight: ``w`` in ``V_part``; ``1.0`` is the paper. Defaults to ``1.0``.
        team_reward: ``"mean"`` or ``"sum"`` of the ``G_i`` for ``R``. Defaults to ``"mean"``.
        global_termination: ``M`` in the estimator target: ``"survival"`` =
            ``mean_i (1 - term_i)``, ``"all"`` = 0 only when every agent terminated,
            ``"none"`` = 1 (ablation). Defaults to ``"survival"``.
        loss_function: ``"l2"``, ``"smooth_l1"`` (or ``"l1"``). Defaults to ``"l2"``.
        priority_reduction: ``"mean"`` or ``"max"`` of ``|td|`` over agents and branches.
        branch_loss: ``"each"``: every branch's ``Q_i^d(s, a_d)`` is fitted to ``y_i``
            (Tavakoli et al.); ``"mean"``: their mean, the robot's value of its joint action
            ``V_i + mean_d Ã_i^d(s, a_d)`` (the utility VDN and QMIX mix). Defaults to ``"each"``.
        group: the agent group's name. Defaults to ``"agents"``.
        use_prioritized_weights: weight by ``priority_weight`` when present (``"auto"``).

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_gdq.modules import DuelingQModule, GlobalValueMixer, MultiAgentDuelingNet
        >>> B, N, D, K, F = 4, 3, 2, 5, 6
        >>> qnet = DuelingQModule(MultiAgentDuelingNet(F, N, D, K))
        >>> mixer = TensorDictModule(GlobalValueMixer(N), in_keys=[("agents", "state_value")],
        ...                          out_keys=["state_value"])
        >>> loss = GDQLoss(qnet, mixer, gamma=0.9)
        >>> data = TensorDict({
        ...     ("agents", "observation"): torch.randn(B, N, F),
        ...     ("agents", "action"): torch.randint(K, (B, N, D)),
        ...     ("next", "agents", "observation"): torch.randn(B, N, F),
        ...     ("next", "agents", "reward"): torch.randn(B, N, 1),
        ...     ("next", "agents", "terminated"): torch.zeros(B, N, 1, dtype=torch.bool),
        ...     "steps_to_next_obs": torch.full((B, 1), 3),
        ... }, [B])
        >>> out = loss(data)
        >>> (out["loss_agents"] + out["loss_global"]).backward()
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
        "loss_agents",
        "loss_global",
        "agent_value_mean",
        "agent_value_std",
        "global_value_mean",
        "next_global_value_mean",
        "agent_target_mean",
        "agent_td_abs_mean",
        "global_td_abs_mean",
        "terminal_fraction",
    ]

    global_value_network: TensorDictModule
    global_value_network_params: TensorDictParams
    target_global_value_network_params: TensorDictParams

    def __init__(
        self,
        agent_network: TensorDictModule,
        global_value_network: TensorDictModule,
        *,
        gamma: float = 0.99,
        agent_target: bool = True,
        next_value_from: Literal["target", "online"] | None = None,
        estimator_target: bool = True,
        estimator_fit: Literal["state", "action"] = "state",
        estimator_baseline: bool = False,
        global_value_weight: float = 1.0,
        team_reward: Literal["mean", "sum"] = "mean",
        global_termination: Literal["survival", "all", "none"] = "survival",
        loss_function: str = "l2",
        priority_reduction: Literal["mean", "max"] = "mean",
        branch_loss: Literal["each", "mean"] = "each",
        group: str = "agents",
        use_prioritized_weights: bool | Literal["auto"] = "auto",
    ):
        super().__init__(
            agent_network,
            gamma=gamma,
            agent_target=agent_target,
            loss_function=loss_function,
            priority_reduction=priority_reduction,
            branch_loss=branch_loss,
            group=group,
            use_prioritized_weights=use_prioritized_weights,
        )
        if next_value_from is None:
            next_value_from = "target" if agent_target else "online"
        _check_choice("next_value_from", next_value_from, ("target", "online"))
        if next_value_from == "target" and not agent_target:
            raise ValueError("next_value_from='target' needs agent_target=True.")
        _check_choice("team_reward", team_reward, TEAM_REWARDS)
        _check_choice("global_termination", global_termination, GLOBAL_TERMINATIONS)
        _check_choice("estimator_fit", estimator_fit, ESTIMATOR_FITS)
        if not 0.0 <= float(global_value_weight) <= 1.0:
            raise ValueError(f"global_value_weight must be in [0, 1], got {global_value_weight}.")
        if not isinstance(global_value_network, TensorDictModule):
            raise TypeError(
                "global_value_network must be a TensorDictModule, e.g. TensorDictModule("
                "GlobalValueMixer(n_agents), in_keys=[('agents', 'state_value')], "
                f"out_keys=['state_value']), got {type(global_value_network).__name__}."
            )
        self.next_value_from = next_value_from
        self.estimator_target = bool(estimator_target)
        self.estimator_fit = estimator_fit
        self.estimator_baseline = bool(estimator_baseline)
        self.global_value_weight = float(global_value_weight)
        self.team_reward = team_reward
        self.global_termination = global_termination
        self.convert_to_functional(
            global_value_network,
            "global_value_network",
            create_target_params=self.estimator_target,
        )

    def _global_value(self, agent_values: torch.Tensor, params: TensorDictParams) -> torch.Tensor:
        """``f_c(v)`` under ``params``: ``[*B, N, 1]`` -> ``[*B, 1]`` (joint) or ``[*B, N, 1]``."""
        batch = agent_values.shape[:-2]
        td = TensorDict({self.tensor_keys.state_value: agent_values}, batch_size=batch)
        td = run_module(self.global_value_network, params, td)
        key = self.tensor_keys.global_state_value
        out = _require(type(self).__name__, td, key, None, "[*B, 1] or [*B, N, 1]")
        if out.shape not in ((*batch, 1), agent_values.shape):
            raise ValueError(
                f"{type(self).__name__}: {key!r} has shape {tuple(out.shape)}; expected [*B, 1] = "
                f"{(*batch, 1)} (a joint value) or [*B, N, 1] = {tuple(agent_values.shape)} "
                "(one per agent)."
            )
        return out

    def _survival(self, nonterminal: torch.Tensor) -> torch.Tensor:
        """The estimator's bootstrap mask ``M`` ``[*B, 1]``."""
        if self.global_termination == "survival":
            return nonterminal.mean(dim=-2)
        if self.global_termination == "all":
            return nonterminal.amax(dim=-2)
        return torch.ones_like(nonterminal[..., 0, :])

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Losses and diagnostics (a TensorDict with no batch size); writes ``"td_error"``."""
        tr = self._transition(tensordict)
        value, advantage, action_value = self._agent_outputs(
            tensordict, self.agent_network_params, tr.action
        )
        chosen = self._regressed(chosen_action_value(action_value, tr.action))  # [*B, N, D or 1]
        nxt = self._next_values(tensordict, tr.action)
        global_value = self._global_value(value.detach(), self.global_value_network_params)
        with torch.no_grad():
            next_value = (
                nxt.state_value if self.next_value_from == "target" else nxt.state_value_online
            )
            next_global = self._global_value(next_value, self.target_global_value_network_params)
            per_agent = next_global.dim() == next_value.dim()
            w = self.global_value_weight
            v_g = next_global if per_agent else next_global.unsqueeze(-2)  # [*B, N or 1, 1]
            value_part = w * v_g + (1.0 - w) * next_value
            agent_target = self._agent_target(tr, value_part + nxt.advantage)  # [*B, N, 1]
            if self.estimator_baseline:  # the estimator's offset at s, V_G,i(v) - V_i(s)
                offset = (global_value if per_agent else global_value.unsqueeze(-2)) - value
                agent_target = agent_target - w * offset
            action_fit = self.estimator_fit == "action"
            if per_agent:
                bootstrap = next_global + nxt.advantage if action_fit else next_global
                global_target = self._agent_target(tr, bootstrap)
            else:
                bootstrap = self._survival(tr.nonterminal) * next_global
                if action_fit:  # each agent's advantage masked by its own termination
                    masked = tr.nonterminal * nxt.advantage
                    bootstrap = bootstrap + team_reduce(masked, self.team_reward)
                global_target = team_reduce(tr.reward, self.team_reward) + tr.discount * bootstrap
        fitted = global_value
        if action_fit:  # the agents' value of the replayed action, through the estimator
            taken = centred_advantage(advantage.detach(), tr.action)  # [*B, N, 1]
            fitted = global_value + (taken if per_agent else team_reduce(taken, self.team_reward))

        agent_td = agent_target - chosen
        global_td = (global_target - fitted).detach()
        self._write_priority(tensordict, agent_td.abs())
        return TensorDict(
            loss_agents=self._distance(chosen, agent_target, tr.weight),
            loss_global=self._distance(fitted, global_target, tr.weight),
            **self._agent_diagnostics(tr, value),
            global_value_mean=global_value.detach().mean(),
            next_global_value_mean=next_global.mean(),
            agent_target_mean=agent_target.mean(),
            agent_td_abs_mean=agent_td.detach().abs().mean(),
            global_td_abs_mean=global_td.abs().mean(),
        )
