"""GDQ's state-value estimators, torchrl :class:`~torchrl.modules.models.multiagent.Mixer` s.

Where :class:`~torchrl.modules.models.multiagent.VDNMixer` (a sum) and
:class:`~torchrl.modules.models.multiagent.QMixer` (a monotonic hyper-network of the global
state) mix the agents' *chosen action values* into a joint Q, these estimators map the agents'
*state values* ``V_j`` ``[*B, N, 1]`` to a global state value. GDQ feeds them detached ``V_j``,
so they never train the agents.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchrl.data.utils import DEVICE_TYPING
from torchrl.modules.models.multiagent import Mixer


def _check_state_values(owner: str, state_value: torch.Tensor, n_agents: int) -> None:
    if state_value.shape[-2:] != (n_agents, 1):
        raise ValueError(
            f"{owner} expected state values of shape [*B, {n_agents}, 1], got "
            f"{tuple(state_value.shape)}: pass the agents' V_i, e.g. ('agents', 'state_value')."
        )


class GlobalValueMixer(Mixer):
    """The paper's joint state-value estimator ``V_G = f_c([V_1 .. V_N])``.

    An MLP (two ReLU layers of 64 by default) with a linear output over all the agents' state
    values, and no global state (Marchesini & Farinelli, section III). ``per_agent=True`` reads
    the paper's estimator target ``y = r + gamma V(v')`` with a bold, vector ``r``: the same
    centralized input, one output ``V_G,i`` per agent, each learned from agent ``i``'s own
    return (for tasks whose rewards are individual).

    Args:
        n_agents: number of agents ``N``.

    Keyword Args:
        per_agent: one output per agent instead of one joint value. Defaults to ``False``.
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
        num_cells: Sequence[int] = (64, 64),
        activation_class: type[nn.Module] = nn.ReLU,
        device: DEVICE_TYPING | None = None,
    ):
        super().__init__(
            n_agents=n_agents, needs_state=False, state_shape=torch.Size([]), device=device
        )
        layers: list[nn.Module] = []
        in_features = n_agents
        for cells in num_cells:
            layers += [nn.Linear(in_features, cells, device=device), activation_class()]
            in_features = cells
        layers.append(nn.Linear(in_features, n_agents if per_agent else 1, device=device))
        self.net = nn.Sequential(*layers)
        self.per_agent = per_agent

    def forward(self, state_value: torch.Tensor) -> torch.Tensor:
        """``[*B, N, 1]`` -> ``[*B, 1]`` (torchrl's checks), or ``[*B, N, 1]`` with ``per_agent``."""
        if not self.per_agent:
            return super().forward(state_value)
        _check_state_values(type(self).__name__, state_value, self.n_agents)
        return self.mix(state_value, None)

    def mix(self, chosen_action_value: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """``f_c``: the agents' state values ``[*B, N, 1]`` -> ``[*B, 1]`` or ``[*B, N, 1]``.

        The argument keeps torchrl's ``Mixer.mix`` name; here it holds the ``V_i`` (``state`` is
        unused).
        """
        out = self.net(chosen_action_value.squeeze(-1))  # [*B, N or 1]
        return out.unsqueeze(-1) if self.per_agent else out


class OthersMeanMixer(Mixer):
    """Per-agent estimator ``V_G,i = V_i + w * mean_{j != i} V_j + b`` (GDQ on navigation).

    Two scalars, shared by the agents: permuting the agents permutes the outputs, and agent
    ``i``'s own value passes with weight 1, so the estimator can only add what the others'
    values say about its return. ``w`` and ``b`` start at 0: GDQ then starts from IQL's target
    and learns how much the others' values move it. Why navigation trains with it rather than
    :class:`GlobalValueMixer`: the docs page "Design choices and evidence".

    Args:
        n_agents: number of agents ``N`` (at least 2).

    Keyword Args:
        device: where the parameters live.

    Shapes:
        ``[*B, N, 1]`` -> ``[*B, N, 1]``.

    Examples:
        >>> mixer = OthersMeanMixer(3)
        >>> v = torch.tensor([[[1.0], [2.0], [6.0]]])
        >>> torch.equal(mixer(v), v)  # w = b = 0: the agents' own values
        True
        >>> with torch.no_grad():
        ...     _ = mixer.weight.fill_(0.5), mixer.bias.fill_(1.0)
        >>> mixer(v).squeeze(-1)  # V_i + 0.5 * mean of the two others + 1
        tensor([[4.0000, 4.7500, 7.7500]], grad_fn=<SqueezeBackward1>)
    """

    def __init__(self, n_agents: int, *, device: DEVICE_TYPING | None = None):
        if not isinstance(n_agents, int) or n_agents < 2:
            raise ValueError(
                f"OthersMeanMixer reads the other agents' mean value and needs n_agents >= 2, got "
                f"{n_agents!r}; for one agent use GlobalValueMixer(1, per_agent=True)."
            )
        super().__init__(
            n_agents=n_agents, needs_state=False, state_shape=torch.Size([]), device=device
        )
        self.weight = nn.Parameter(torch.zeros(1, 1, device=device))
        self.bias = nn.Parameter(torch.zeros(1, device=device))

    def forward(self, state_value: torch.Tensor) -> torch.Tensor:
        """``[*B, N, 1]`` -> ``[*B, N, 1]``."""
        _check_state_values(type(self).__name__, state_value, self.n_agents)
        return self.mix(state_value, None)

    def mix(self, chosen_action_value: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """``V_i + w * mean_{j != i} V_j + b``, ``[*B, N, 1]`` (``state`` is unused)."""
        v = chosen_action_value
        others = (v.sum(-2, keepdim=True) - v) / (self.n_agents - 1)
        return nn.functional.linear(others, self.weight, self.bias) + v
