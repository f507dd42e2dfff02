"""GDQ's joint state-value estimator, a torchrl :class:`~torchrl.modules.models.multiagent.Mixer`."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchrl.data.utils import DEVICE_TYPING
from torchrl.modules.models.multiagent import Mixer


class GlobalValueMixer(Mixer):
    """Joint state-value estimator ``V_G = f_c([V_1 .. V_N])`` of GDQ.

    Where :class:`~torchrl.modules.models.multiagent.VDNMixer` (a sum) and
    :class:`~torchrl.modules.models.multiagent.QMixer` (a monotonic hyper-network of the
    global state) mix the agents' *chosen action values* into a joint Q, this mixer maps the
    agents' *state values* to a joint state value: an MLP (two ReLU layers of 64 by default)
    with a linear output, and no global state. GDQ feeds it detached ``V_i``, so it never
    trains the agents.

    ``per_agent=True`` reads the paper's estimator target ``y = r + gamma V(v')`` with a bold,
    vector ``r``: the same centralized input, one output per agent, ``V_G,i`` learned from agent
    ``i``'s own return (for tasks whose rewards are individual, like the navigation task).

    ``residual=True`` adds a skip connection: ``V_G,i = V_i + f_c(v)_i`` (per agent) or
    ``V_G = mean_i V_i + f_c(v)`` (joint), with ``f_c``'s output layer starting at zero. The
    estimator then starts as the robots' own values (IQL's target) and learns what the
    others' values add to them.

    ``equivariant=True`` shares one MLP between the robots: ``V_G,i = f_c(V_i, mean_{j != i} V_j)``
    (the joint value is the mean of the ``V_G,i``). The estimator then cannot weigh each other
    robot on its own, and permuting the robots permutes its outputs. With one input per robot,
    the free MLP learned small weights of either sign on the others' values that averaged
    to nothing (``docs/gdq-stability.md`` section 12).

    ``others_only=True`` (with ``residual`` and ``equivariant``) keeps the robot's own value out
    of the MLP: ``V_G,i = V_i + f_c(mean_{j != i} V_j)``. ``V_i`` then passes with weight 1, and
    the estimator can only add what the others' values say. A free own weight, fitted to the
    robots' noisy values, came out at 0.93-0.97 (section 12): it shrinks the differences between
    next states' values in every robot target (``docs/gdq-stability.md`` section 15).

    Args:
        n_agents: number of agents ``N``.

    Keyword Args:
        per_agent: one output per agent instead of one joint value. Defaults to ``False``.
        residual: ``V_i`` (or their mean) plus the MLP's output. Defaults to ``False``.
        equivariant: one MLP for every robot, over its own value and the mean of the others'
            (needs ``n_agents >= 2``). Defaults to ``False``.
        others_only: the MLP reads only the mean of the others' values (needs ``residual`` and
            ``equivariant``). Defaults to ``False``.
        num_cells: hidden widths. Defaults to ``(64, 64)``.
        activation_class: hidden activation. Defaults to ``nn.ReLU``.
        device: where the parameters live.

    Shapes:
        ``[*B, N, 1]`` -> ``[*B, 1]``, or ``[*B, N, 1]`` with ``per_agent``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> estimator = TensorDictModule(GlobalValueMixer(3), in_keys=[("agents", "state_value")],
        ...                              out_keys=["state_value"])
        >>> td = TensorDict({("agents", "state_value"): torch.zeros(8, 3, 1)}, [8])
        >>> estimator(td)["state_value"].shape
        torch.Size([8, 1])
        >>> GlobalValueMixer(3, per_agent=True)(torch.zeros(8, 3, 1)).shape
        torch.Size([8, 3, 1])
    """

    def __init__(
        self,
        n_agents: int,
        *,
        per_agent: bool = False,
        residual: bool = False,
        equivariant: bool = False,
        others_only: bool = False,
        num_cells: Sequence[int] = (64, 64),
        activation_class: type[nn.Module] = nn.ReLU,
        device: DEVICE_TYPING | None = None,
    ):
        super().__init__(
            n_agents=n_agents, needs_state=False, state_shape=torch.Size([]), device=device
        )
        if equivariant and n_agents < 2:
            raise ValueError(
                f"GlobalValueMixer(equivariant=True) reads the other robots' mean value and needs "
                f"n_agents >= 2, got {n_agents}."
            )
        if others_only and not (residual and equivariant):
            raise ValueError(
                "GlobalValueMixer(others_only=True) adds the MLP of the others' mean to V_i and "
                f"needs residual=True and equivariant=True, got residual={residual}, "
                f"equivariant={equivariant}."
            )
        layers: list[nn.Module] = []
        in_features = (1 if others_only else 2) if equivariant else n_agents
        for cells in num_cells:
            layers += [nn.Linear(in_features, cells, device=device), activation_class()]
            in_features = cells
        out_features = 1 if equivariant or not per_agent else n_agents
        layers.append(nn.Linear(in_features, out_features, device=device))
        if residual:
            nn.init.zeros_(layers[-1].weight)
            nn.init.zeros_(layers[-1].bias)
        self.net = nn.Sequential(*layers)
        self.per_agent = per_agent
        self.residual = residual
        self.equivariant = equivariant
        self.others_only = others_only

    def forward(self, state_value: torch.Tensor) -> torch.Tensor:
        """``[*B, N, 1]`` -> ``[*B, 1]`` (torchrl's checks), or ``[*B, N, 1]`` with ``per_agent``."""
        if not self.per_agent:
            return super().forward(state_value)
        if state_value.shape[-2:] != (self.n_agents, 1):
            raise ValueError(
                f"GlobalValueMixer expected state values of shape [*B, {self.n_agents}, 1], "
                f"got {tuple(state_value.shape)}."
            )
        return self.mix(state_value, None)

    def mix(self, chosen_action_value: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """``f_c``: the agents' state values ``[*B, N, 1]`` -> ``[*B, 1]`` or ``[*B, N, 1]``.

        The argument keeps torchrl's ``Mixer.mix`` name; here it holds the ``V_i`` (``state`` is
        unused).
        """
        v = chosen_action_value  # [*B, N, 1]
        if self.equivariant:  # one MLP over each robot's features [*B, N, 1 or 2]
            others = (v.sum(-2, keepdim=True) - v) / (self.n_agents - 1)
            out = self.net(others if self.others_only else torch.cat((v, others), dim=-1))
            if not self.per_agent:
                out = out.mean(-2)  # [*B, 1]
        else:
            out = self.net(v.squeeze(-1))  # [*B, N or 1]
            if self.per_agent:
                out = out.unsqueeze(-1)
        if self.residual:
            out = out + (v if self.per_agent else v.mean(-2))
        return out
