"""Independent branching dueling double DQN per agent (IQL)."""

from __future__ import annotations

from typing import Literal

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule

from torchrl_gdq.objectives.common import (
    AGENT_DIAGNOSTICS,
    BranchingQLossBase,
    chosen_action_value,
)


class BranchingDQNLoss(BranchingQLossBase):
    """IQL baseline: every agent learns its own branching dueling double DQN.

    ``y_i = G_i + gamma^n (1 - term_i) mean_d Q'_i^d(s', a*_d)`` with ``a*_d`` the online
    per-branch argmax and ``Q'`` the target net (``delay_value=True``) or the online net,
    detached (the mean-over-branches target of Tavakoli et al., 2018). The loss is the mean
    over batch (PER-weighted), agents and branches of ``loss_function(y_i, Q_i^d(s, a_d))``
    (or of ``loss_function(y_i, mean_d Q_i^d(s, a_d))``, ``branch_loss="mean"``):
    the same target as :class:`~torchrl_gdq.objectives.GDQLoss` with
    ``global_value_weight=0``. Priorities as GDQ's; inputs and ``gamma`` as every loss of the
    package (:class:`~torchrl_gdq.objectives.common.BranchingQLossBase`).

    Args:
        agent_network: the agents' :class:`~torchrl_gdq.modules.DuelingQModule`.

    Keyword Args:
        delay_value: a target copy of the agent network evaluates ``Q'`` (double Q;
            torchrl's meaning); ``False`` uses the online net, detached. Defaults to ``True``.
        loss_function: ``"l2"``, ``"smooth_l1"`` (or ``"l1"``). Defaults to ``"l2"``.
        priority_reduction: ``"mean"`` or ``"max"`` of ``|td|`` over agents and branches.
        branch_loss: ``"each"``: every branch's ``Q_i^d(s, a_d)`` is fitted to ``y_i``
            (Tavakoli et al.); ``"mean"``: their mean, the robot's value of its joint action
            ``V_i + mean_d Ã_i^d(s, a_d)`` (the utility VDN and QMIX mix). Defaults to ``"each"``.
        group: the agent group's name. Defaults to ``"agents"``.
        use_prioritized_weights: weight by ``priority_weight`` when present (``"auto"``).

    Examples:
        >>> import torch
        >>> from torchrl_gdq.modules import DuelingQModule, MultiAgentDuelingNet
        >>> B, N, D, K, F = 4, 2, 2, 3, 5
        >>> loss = BranchingDQNLoss(DuelingQModule(MultiAgentDuelingNet(F, N, D, K)))
        >>> data = TensorDict({
        ...     ("agents", "observation"): torch.randn(B, N, F),
        ...     ("agents", "action"): torch.randint(K, (B, N, D)),
        ...     ("next", "agents", "observation"): torch.randn(B, N, F),
        ...     ("next", "agents", "reward"): torch.randn(B, N, 1),
        ...     ("next", "agents", "terminated"): torch.zeros(B, N, 1, dtype=torch.bool),
        ... }, [B])
        >>> loss(data)["loss"].backward()
        >>> data["td_error"].shape
        torch.Size([4, 1])
    """

    out_keys = ["loss", *AGENT_DIAGNOSTICS]

    def __init__(
        self,
        agent_network: TensorDictModule,
        *,
        delay_value: bool = True,
        loss_function: str = "l2",
        priority_reduction: Literal["mean", "max"] = "mean",
        branch_loss: Literal["each", "mean"] = "each",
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

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Loss and diagnostics (a TensorDict with no batch size); writes ``"td_error"``."""
        tr, value, _, action_value = self._read(tensordict)
        chosen = self._regressed(chosen_action_value(action_value, tr.action))  # [*B, N, D or 1]
        nxt = self._next_values(tensordict, tr.action)
        target = self._agent_target(tr, nxt.state_value + nxt.advantage)  # [*B, N, 1]
        td_error = (target - chosen).detach()
        self._write_priority(tensordict, td_error.abs())
        return TensorDict(
            loss=self._distance(chosen, target, tr.weight),
            **self._agent_diagnostics(tr, value, target, td_error),
        )
