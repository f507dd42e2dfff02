"""VDN / QMIX over branching dueling agents, with double-Q and per-agent terminal masking."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey, unravel_key

from torchrl_gdq.objectives.common import (
    AGENT_DIAGNOSTICS,
    TEAM_REWARDS,
    BranchingQLossBase,
    _check_choice,
    _require,
    chosen_action_value,
    run_module,
)

MIXER_TERMINATIONS = ("agents", "survival")


class BranchingMixerDQNLoss(BranchingQLossBase):
    """VDN / QMIX baselines on branching dueling agents (torchrl's ``VDNMixer`` / ``QMixer``).

    Each agent's utility is the mean over branches ``u_i(s, a) = mean_d Q_i^d(s, a_d)``
    ``[*B, N, 1]``, mixed into ``Q_tot = mixer(u, state)`` ``[*B, 1]``. The target adds what
    torchrl's ``QMixerLoss`` lacks:

    ``y = R + gamma^n alive * mixer'((1 - term_i) u'_i(s'), state')``

    with ``u'_i(s') = mean_d Q'_i^d(s', a*_d)``: double Q (``a*_d`` the online per-branch
    argmax, ``Q'`` the target agent net when ``delay_value``), the *target* mixer, and
    per-agent terminal masking: a terminated agent contributes a zero utility, and when every
    agent terminated (``alive = max_i (1 - term_i) = 0``) nothing is bootstrapped, so that a
    mixer with a state-dependent bias (QMIX) cannot bootstrap past the end of every robot.
    ``R`` is the team reward, the sum of the ``G_i`` by default (as the VDN/QMIX papers).
    With ``termination="survival"``, ``alive`` is the surviving share ``mean_i (1 - term_i)``
    instead: zeroing a crashed agent's utility does not stop a state-dependent bias (QMIX's
    hypernetwork) from carrying that agent's future (docs page "Design choices and evidence").
    With a root ``("next", "terminated")`` ``[*B, 1]`` (torchrl's VMAS layout) every agent ends
    with the team, and both masks are the team's termination.
    The loss is the PER-weighted mean of ``loss_function(y, Q_tot)``; ``|y - Q_tot|`` is
    written to ``"td_error"`` ``[*B, 1]``. The mixer's other inputs (QMIX's ``"state"``) are
    read from the data, ``("next", ...)`` for the target. Inputs and ``gamma`` as every loss of
    the package (:class:`~torchrl_gdq.objectives.common.BranchingQLossBase`); the diagnostics
    as GDQ's, with ``global_value_mean`` the mean ``Q_tot`` and ``target_mean``/``td_abs_mean``
    of ``y``.

    Args:
        agent_network: the agents' :class:`~torchrl_gdq.modules.DuelingQModule`.
        mixer_network: a TensorDictModule reading ``(group, "chosen_action_value")`` (and e.g.
            ``"state"``) and writing ``"chosen_action_value"`` ``[*B, 1]``, e.g. around
            torchrl's ``VDNMixer`` or ``QMixer``.

    Keyword Args:
        delay_value: target copies of the agent network and of the mixer compute the
            bootstrap (double Q; torchrl's meaning); ``False``: the online networks, detached.
            Defaults to ``True``.
        team_reward: ``"sum"`` (default) or ``"mean"`` of the ``G_i``.
        termination: ``"agents"`` (default: mask the terminated agents' utilities, bootstrap
            while any agent is alive) or ``"survival"`` (also scale the bootstrap by the
            surviving share).
        loss_function: ``"l2"``, ``"smooth_l1"`` (or ``"l1"``). Defaults to ``"l2"``.
        group: the agent group's name. Defaults to ``"agents"``.
        use_prioritized_weights: weight by ``priority_weight`` when present (``"auto"``).

    Examples:
        >>> from torchrl.modules.models.multiagent import VDNMixer
        >>> from torchrl_gdq.modules import DuelingQModule, MultiAgentDuelingNet
        >>> B, N, D, K, F = 4, 2, 2, 3, 5
        >>> vdn = TensorDictModule(VDNMixer(N, device="cpu"), in_keys=[("agents", "chosen_action_value")],
        ...                        out_keys=["chosen_action_value"])
        >>> loss = BranchingMixerDQNLoss(DuelingQModule(MultiAgentDuelingNet(F, N, D, K)), vdn)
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

    @dataclass
    class _AcceptedKeys(BranchingQLossBase._AcceptedKeys):
        """Adds the mixer's keys: ``local_value`` (its input ``u_i`` ``[*B, N, 1]``) and
        ``global_value`` (its output ``[*B, 1]``)."""

        local_value: NestedKey = ("agents", "chosen_action_value")
        global_value: NestedKey = "chosen_action_value"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss", *AGENT_DIAGNOSTICS, "global_value_mean"]

    mixer_network: TensorDictModule
    mixer_network_params: TensorDictParams
    target_mixer_network_params: TensorDictParams

    def __init__(
        self,
        agent_network: TensorDictModule,
        mixer_network: TensorDictModule,
        *,
        delay_value: bool = True,
        team_reward: Literal["mean", "sum"] = "sum",
        termination: Literal["agents", "survival"] = "agents",
        loss_function: str = "l2",
        group: str = "agents",
        use_prioritized_weights: bool | Literal["auto"] = "auto",
    ):
        super().__init__(
            agent_network,
            delay_value=delay_value,
            loss_function=loss_function,
            branch_loss="mean",  # the utility the mixer mixes
            group=group,
            use_prioritized_weights=use_prioritized_weights,
        )
        _check_choice("team_reward", team_reward, TEAM_REWARDS)
        _check_choice("termination", termination, MIXER_TERMINATIONS)
        if not isinstance(mixer_network, TensorDictModule):
            raise TypeError(
                "mixer_network must be a TensorDictModule around a torchrl Mixer, got "
                f"{type(mixer_network).__name__}."
            )
        self.team_reward = team_reward
        self.termination = termination
        self.convert_to_functional(
            mixer_network, "mixer_network", create_target_params=self.delay_value
        )

    @property
    def in_keys(self) -> list[NestedKey]:
        """The base keys plus the mixer's other inputs (QMIX's ``"state"``), at ``s`` and ``s'``."""
        extra = [k for k in self.mixer_network.in_keys if k != self.tensor_keys.local_value]
        return [*super().in_keys, *extra, *[("next", k) for k in extra]]

    def _mix(
        self,
        tensordict: TensorDictBase,
        utility: torch.Tensor,
        params: TensorDictParams,
        *,
        next_step: bool = False,
    ) -> torch.Tensor:
        """``mixer(u, <its other inputs, from ("next", ...) if next_step>)``: ``[*B, N, 1]`` -> ``[*B, 1]``."""
        name, keys = type(self).__name__, self.tensor_keys
        others = [k for k in self.mixer_network.in_keys if k != keys.local_value]
        prefix = ("next",) if next_step else ()
        td = tensordict.empty()
        for key in others:
            key = unravel_key(key)
            full = unravel_key((*prefix, key))
            td.set(key, _require(name, tensordict, full, None, "an input of the mixer network"))
        td.set(keys.local_value, utility)
        td = run_module(self.mixer_network, params, td)
        return _require(name, td, keys.global_value, (*tensordict.batch_size, 1), "[*B, 1]")

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Loss and diagnostics (a TensorDict with no batch size); writes ``"td_error"``."""
        tr, value, _, action_value = self._read(tensordict)
        utility = self._regressed(chosen_action_value(action_value, tr.action))  # [*B, N, 1]
        q_tot = self._mix(tensordict, utility, self.mixer_network_params)  # [*B, 1]
        nxt = self._next_values(tensordict, tr.action)
        with torch.no_grad():
            next_utility = tr.nonterminal * (nxt.state_value + nxt.advantage)  # [*B, N, 1]
            next_tot = self._mix(
                tensordict, next_utility, self.target_mixer_network_params, next_step=True
            )
            if self.termination == "survival":
                alive = tr.nonterminal.mean(dim=-2)  # [*B, 1]
            else:
                alive = tr.nonterminal.amax(dim=-2)
            target = self._team_return(tr, self.team_reward) + tr.discount * alive * next_tot
        td_error = (target - q_tot).detach()
        self._write_priority(tensordict, td_error.abs())
        return TensorDict(
            loss=self._distance(q_tot, target, tr.weight),
            **self._agent_diagnostics(tr, value, target, td_error),
            global_value_mean=q_tot.detach().mean(),
        )
