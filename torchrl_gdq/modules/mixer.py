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

    Args:
        n_agents: number of agents ``N``.

    Keyword Args:
        num_cells: hidden widths. Defaults to ``(64, 64)``.
        activation_class: hidden activation. Defaults to ``nn.ReLU``.
        device: where the parameters live.

    Shapes:
        ``[*B, N, 1]`` -> ``[*B, 1]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> estimator = TensorDictModule(GlobalValueMixer(3), in_keys=[("agents", "state_value")],
        ...                              out_keys=["state_value"])
        >>> td = TensorDict({("agents", "state_value"): torch.zeros(8, 3, 1)}, [8])
        >>> estimator(td)["state_value"].shape
        torch.Size([8, 1])
    """

    def __init__(
        self,
        n_agents: int,
        *,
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
        layers.append(nn.Linear(in_features, 1, device=device))
        self.net = nn.Sequential(*layers)

    def mix(self, chosen_action_value: torch.Tensor, state: torch.Tensor | None) -> torch.Tensor:
        """``f_c``: the agents' state values ``[*B, N, 1]`` -> ``[*B, 1]`` (``state`` is unused).

        The argument keeps torchrl's ``Mixer.mix`` name; here it holds the ``V_i``.
        """
        return self.net(chosen_action_value.squeeze(-1))
