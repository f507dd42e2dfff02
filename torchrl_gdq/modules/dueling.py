"""Multi-agent, action-branching dueling Q-networks (MLP, stacked-window MLP or recurrent core)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data.utils import DEVICE_TYPING
from torchrl.modules.models.multiagent import MultiAgentNetBase

from torchrl_gdq.modules.lstm import MatmulLSTM


class _GroupedLinear(nn.Module):
    """``G`` independent linear maps, batched: ``[*, G, in]`` (or one shared ``[*, in]``) -> ``[*, G, out]``."""

    def __init__(
        self,
        groups: int,
        in_features: int,
        out_features: int,
        *,
        shared_input: bool,
        device: DEVICE_TYPING | None = None,
    ):
        super().__init__()
        self.shared_input = shared_input
        self.weight = nn.Parameter(torch.empty(groups, in_features, out_features, device=device))
        self.bias = nn.Parameter(torch.empty(groups, out_features, device=device))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Uniform in ``[-1/sqrt(in), 1/sqrt(in)]``, as ``nn.Linear``."""
        bound = 1.0 / math.sqrt(self.weight.shape[1])
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def extra_repr(self) -> str:
        groups, n_in, n_out = self.weight.shape[-3:]  # [N, G, in, out] when stacked per agent
        return f"groups={groups}, in_features={n_in}, out_features={n_out}, shared_input={self.shared_input}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        equation = "...i,gio->...go" if self.shared_input else "...gi,gio->...go"
        return torch.einsum(equation, x, self.weight) + self.bias


def _mlp(
    in_features: int, num_cells: Sequence[int], activation_class: type[nn.Module], device
) -> nn.Sequential:
    layers: list[nn.Module] = []
    for cells in num_cells:
        layers += [nn.Linear(in_features, cells, device=device), activation_class()]
        in_features = cells
    return nn.Sequential(*layers)


class _DuelingAgentNet(nn.Module):
    """One agent: core -> (value stream, D advantage streams), flattened to ``[*, 1 + D*K]``."""

    def __init__(
        self,
        n_inputs: int,
        action_branches: int,
        action_choices: int,
        *,
        num_cells: Sequence[int],
        activation_class: type[nn.Module],
        lstm_hidden_size: int | None,
        head_cells: Sequence[int],
        head_activation_class: type[nn.Module],
        device: DEVICE_TYPING | None,
    ):
        super().__init__()
        self.body = _mlp(n_inputs, num_cells, activation_class, device)
        width = num_cells[-1] if num_cells else n_inputs
        self.lstm = None
        if lstm_hidden_size is not None:
            self.lstm = MatmulLSTM(width, lstm_hidden_size, device=device)
            width = lstm_hidden_size
        if not head_cells:
            # Linear streams: V and the D advantage heads are one layer of 1 + D*K outputs.
            self.streams = None
            self.head = nn.Linear(width, 1 + action_branches * action_choices, device=device)
            return
        # Per-stream hidden layers: stream 0 is the value, streams 1..D the advantages.
        streams: list[nn.Module] = []
        shared = True
        for cells in head_cells:
            streams += [
                _GroupedLinear(
                    1 + action_branches, width, cells, shared_input=shared, device=device
                ),
                head_activation_class(),
            ]
            width, shared = cells, False
        self.streams = nn.Sequential(*streams)
        self.value = nn.Linear(width, 1, device=device)
        self.advantage = _GroupedLinear(
            action_branches, width, action_choices, shared_input=False, device=device
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.body(x)
        if self.lstm is not None:
            h = self.lstm(h)[1][0]  # hidden state after the last (newest) step
        if self.streams is None:
            return self.head(h)
        z = self.streams(h)  # [*, 1 + D, width]
        value, advantage = self.value(z[..., 0, :]), self.advantage(z[..., 1:, :])
        return torch.cat([value, advantage.flatten(-2)], dim=-1)


class MultiAgentDuelingNet(MultiAgentNetBase):
    """Multi-agent, action-branching dueling Q-network, vmapped over agents like ``MultiAgentMLP``.

    Each agent ``i`` has a core (an MLP, optionally over a flattened window of its recent
    observations, or followed by an LSTM read at the newest step) and ``1 + D`` streams: a
    state value ``V_i`` and ``D`` advantage branches of ``K`` choices each, combined as
    ``Q_i^d = V_i + A_i^d - mean_a A_i^d`` (Wang et al., 2016; Tavakoli et al., 2018). Agents
    have independent parameters unless ``share_params=True``.

    Args:
        n_agent_inputs: observation features per agent ``F``.
        n_agents: number of agents ``N``.
        action_branches: action branches ``D`` (2 for navigation, 1 for particle tasks).
        action_choices: choices per branch ``K``.

    Keyword Args:
        share_params: one set of weights for every agent. Defaults to ``False``.
        num_cells: widths of the core's hidden layers. Defaults to ``(64, 64)``.
        activation_class: the core's activation. Defaults to ``nn.Tanh``.
        lstm_hidden_size: if given, an LSTM of that size follows the core and the input is a
            window of observations ``[*B, N, W, F]`` (oldest first). Defaults to ``None``.
        frames: with no LSTM, ``frames > 1`` makes the input a window ``[*B, N, W, F]`` of
            ``W = frames`` observations, flattened to ``W * F`` features before the core (frame
            stacking: a memory as cheap as a wider first layer). Defaults to ``1``.
        head_cells: hidden widths of each stream (its own weights per stream). Defaults to ``()``.
        head_activation_class: the streams' activation. Defaults to ``nn.ReLU``.
        device: where the parameters live.

    The particle tasks' net is the default (2x64 tanh); the paper's recurrent net is
    ``num_cells=(128,), activation_class=nn.ReLU, lstm_hidden_size=64, head_cells=(64,)``.

    Shapes:
        ``forward(observation)`` takes ``[*B, N, F]`` (``[*B, N, W, F]`` with an LSTM or
        ``frames > 1``) and returns ``(state_value [*B, N, 1], advantage [*B, N, D, K],
        action_value [*B, N, D, K])``.

    Examples:
        >>> net = MultiAgentDuelingNet(35, n_agents=3, action_branches=2, action_choices=5)
        >>> v, a, q = net(torch.randn(8, 3, 35))
        >>> v.shape, a.shape, q.shape
        (torch.Size([8, 3, 1]), torch.Size([8, 3, 2, 5]), torch.Size([8, 3, 2, 5]))
        >>> bool(torch.allclose(q.mean(-1, keepdim=True), v.unsqueeze(-1), atol=1e-6))
        True
        >>> rnn = MultiAgentDuelingNet(35, 3, 2, 5, num_cells=(128,), activation_class=nn.ReLU,
        ...                            lstm_hidden_size=64, head_cells=(64,))
        >>> rnn(torch.randn(8, 3, 4, 35))[1].shape
        torch.Size([8, 3, 2, 5])
        >>> stacked = MultiAgentDuelingNet(35, 3, 2, 5, frames=4)
        >>> stacked(torch.randn(8, 3, 4, 35))[1].shape
        torch.Size([8, 3, 2, 5])
    """

    def __init__(
        self,
        n_agent_inputs: int,
        n_agents: int,
        action_branches: int,
        action_choices: int,
        *,
        share_params: bool = False,
        num_cells: Sequence[int] = (64, 64),
        activation_class: type[nn.Module] = nn.Tanh,
        lstm_hidden_size: int | None = None,
        head_cells: Sequence[int] = (),
        head_activation_class: type[nn.Module] = nn.ReLU,
        frames: int = 1,
        device: DEVICE_TYPING | None = None,
    ):
        for name, value in (
            ("n_agent_inputs", n_agent_inputs),
            ("n_agents", n_agents),
            ("action_branches", action_branches),
            ("action_choices", action_choices),
            ("lstm_hidden_size", 1 if lstm_hidden_size is None else lstm_hidden_size),
            ("frames", frames),
            *((f"num_cells[{i}]", c) for i, c in enumerate(num_cells)),
            *((f"head_cells[{i}]", c) for i, c in enumerate(head_cells)),
        ):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        self.n_agent_inputs = n_agent_inputs
        self.action_branches = action_branches
        self.action_choices = action_choices
        self.lstm_hidden_size = lstm_hidden_size
        if frames > 1 and lstm_hidden_size is not None:
            raise ValueError(
                f"frames={frames} stacks a window for an MLP core; an LSTM core "
                f"(lstm_hidden_size={lstm_hidden_size}) reads its window step by step: expected frames=1"
            )
        self.frames = frames
        self._net_kwargs = dict(
            num_cells=tuple(num_cells),
            activation_class=activation_class,
            lstm_hidden_size=lstm_hidden_size,
            head_cells=tuple(head_cells),
            head_activation_class=head_activation_class,
        )
        super().__init__(
            n_agents=n_agents,
            centralized=False,
            share_params=share_params,
            agent_dim=-3 if self.recurrent else -2,
            device=device,
        )

    @property
    def recurrent(self) -> bool:
        """Whether the core has an LSTM (and the input is an observation window)."""
        return self.lstm_hidden_size is not None

    @property
    def windowed(self) -> bool:
        """Whether the input is a window of observations ``[*B, N, W, F]``."""
        return self.recurrent or self.frames > 1

    def _build_single_net(self, *, device, **kwargs) -> nn.Module:
        return _DuelingAgentNet(
            self.n_agent_inputs * self.frames,
            self.action_branches,
            self.action_choices,
            device=device,
            **self._net_kwargs,
        )

    def _pre_forward_check(self, inputs: torch.Tensor) -> torch.Tensor:
        # A stacked window arrives here flattened, as [*B, N, W * F].
        agent_dim = -3 if self.recurrent else -2
        if (
            inputs.ndim < -agent_dim
            or inputs.shape[agent_dim] != self.n_agents
            or inputs.shape[-1] != self.n_agent_inputs * self.frames  # frames is 1 with an LSTM
        ):
            raise ValueError(self._shape_error(inputs))
        return inputs

    def _shape_error(self, inputs: torch.Tensor) -> str:
        expected = "[*B, N, W, F]" if self.windowed else "[*B, N, F]"
        window = f", W={self.frames}" if self.frames > 1 else ""
        return (
            f"{type(self).__name__} expected an observation of shape {expected} with "
            f"N={self.n_agents}{window}, F={self.n_agent_inputs}, got {tuple(inputs.shape)}."
        )

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(V [*B, N, 1], A [*B, N, D, K], Q [*B, N, D, K])`` from ``[*B, N, F]`` (``[*B, N, W, F]``)."""
        if self.frames > 1:
            expected = (self.n_agents, self.frames, self.n_agent_inputs)
            if observation.ndim < 3 or observation.shape[-3:] != expected:
                raise ValueError(self._shape_error(observation))
            observation = observation.flatten(-2)  # [*B, N, W * F], oldest first
        if self.share_params or self.recurrent:
            out = super().forward(observation)
        else:
            out = self._stacked_forward(self._pre_forward_check(observation), self.params)
        return self._dueling(out)

    def forward_with(
        self, params: TensorDictBase, observation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`forward` under ``params`` (a ``TensorDict.from_module(net)`` copy: the target
        network, say), without swapping them into the module: how the losses run their online
        and target passes.

        Examples:
            >>> from tensordict import TensorDict
            >>> net = MultiAgentDuelingNet(4, n_agents=2, action_branches=1, action_choices=3)
            >>> zeros = TensorDict.from_module(net).data.clone().zero_()
            >>> net.forward_with(zeros, torch.randn(5, 2, 4))[2].abs().sum().item()
            0.0
        """
        if self.share_params or self.recurrent or self.frames > 1:
            with params.to_module(self, preserve_module_state=False):
                return self(observation)
        stacked = params.get("params")
        return self._dueling(self._stacked_forward(self._pre_forward_check(observation), stacked))

    def _dueling(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``[*B, N, 1 + D*K]`` -> ``(V [*B, N, 1], A [*B, N, D, K], Q [*B, N, D, K])``."""
        value, advantage = out.split([1, out.shape[-1] - 1], dim=-1)
        advantage = advantage.unflatten(-1, (self.action_branches, self.action_choices))
        action_value = value.unsqueeze(-1) + advantage - advantage.mean(-1, keepdim=True)
        return value, advantage, action_value

    def _stacked_forward(self, x: torch.Tensor, p: TensorDictBase) -> torch.Tensor:
        """What ``MultiAgentNetBase``'s ``vmap`` computes, as batched matmuls over the stacked
        per-agent parameters, feature-major: the activations are ``[N, features, M]`` so every
        layer is ``W @ h`` with ``nn.Linear``'s own ``[out, in]`` weights and the narrow value
        and advantage heads write ``M``-wide rows, which CPU BLAS runs faster than ``M x 5``
        outputs (a step's cost against its arithmetic floor: ``benchmarks/update_cost.py``).

        ``[*B, N, F]`` -> ``[*B, N, 1 + D*K]`` (contiguous), under the stacked parameters ``p``.
        """
        net, n = self._empty_net, self.n_agents
        batch = x.shape[:-2]
        h = x.reshape(-1, n, x.shape[-1]).permute(1, 2, 0)  # [N, F, M]
        for j, layer in enumerate(net.body):
            h = (
                _feature_major_linear(h, p["body", str(j)])
                if isinstance(layer, nn.Linear)
                else layer(h)
            )
        if net.streams is None:
            out = _feature_major_linear(h, p["head"])
        else:
            # the value stream [N, width, M] and the D advantage streams [N, D * width, M] are
            # kept apart, so that no layer's output is sliced (a slice's gradient is a zeroed
            # copy of the whole) and the advantage streams stay contiguous for their heads
            v = a = h
            for j, layer in enumerate(net.streams):
                if isinstance(layer, _GroupedLinear):
                    v, a = _feature_major_streams(v, a, p["streams", str(j)], layer.shared_input)
                else:
                    v, a = layer(v), layer(a)
            value = _feature_major_linear(v, p["value"])  # [N, 1, M]
            advantage = _feature_major_grouped(a, p["advantage"], shared_input=False)
            out = torch.cat([value, advantage], dim=1)  # [N, 1 + D*K, M]
        return out.permute(2, 0, 1).contiguous().reshape(*batch, n, out.shape[1])


def _feature_major_linear(h: torch.Tensor, p) -> torch.Tensor:
    """Per-agent ``nn.Linear`` on ``[N, in, M]`` with weight ``[N, out, in]`` -> ``[N, out, M]``."""
    return torch.baddbmm(p["bias"].unsqueeze(-1), p["weight"], h)


def _feature_major_grouped(h: torch.Tensor, p, shared_input: bool) -> torch.Tensor:
    """Per-agent :class:`_GroupedLinear` (weight ``[N, G, in, out]``) on ``[N, in, M]`` (shared)
    or ``[N, G * in, M]`` -> ``[N, G * out, M]``."""
    weight, bias = p["weight"], p["bias"]
    n, g, n_in, n_out = weight.shape
    m = h.shape[-1]
    weight = weight.transpose(-1, -2)  # [N, G, out, in]
    if shared_input:
        return torch.baddbmm(bias.reshape(n, g * n_out, 1), weight.reshape(n, g * n_out, n_in), h)
    out = torch.baddbmm(
        bias.reshape(n * g, n_out, 1), weight.reshape(n * g, n_out, n_in), h.reshape(n * g, n_in, m)
    )
    return out.reshape(n, g * n_out, m)


def _feature_major_streams(
    v: torch.Tensor, a: torch.Tensor, p, shared_input: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """One stream layer (:class:`_GroupedLinear` of ``1 + D`` groups, weight
    ``[N, 1 + D, in, out]``): group 0 on the value stream ``v`` ``[N, in, M]``, groups ``1..D``
    on the advantage streams ``a`` (``[N, in, M]`` shared or ``[N, D * in, M]``) ->
    ``([N, out, M], [N, D * out, M])``."""
    weight, bias = p["weight"], p["bias"]
    value = torch.baddbmm(bias[:, 0].unsqueeze(-1), weight[:, 0].transpose(-1, -2), v)
    advantage = {"weight": weight[:, 1:], "bias": bias[:, 1:]}
    return value, _feature_major_grouped(a, advantage, shared_input)


class DuelingQModule(TensorDictModule):
    """:class:`MultiAgentDuelingNet` as a TensorDict module with the keys of ``docs/keys.md``.

    Reads ``(group, "observation")`` (``(group, "observation_history")`` for a net that reads a
    window: recurrent or stacked)
    and writes ``(group, "state_value")`` ``[*B, N, 1]``, ``(group, "advantage")`` and
    ``(group, "action_value")`` ``[*B, N, D, K]``. Use it as the first module of a
    ``TensorDictSequential`` policy and as the ``agent_network`` of the losses.

    Args:
        net: the network.

    Keyword Args:
        group: the agent group's name. Defaults to ``"agents"``.
        observation_key: overrides the input key.

    Examples:
        >>> from tensordict import TensorDict
        >>> qnet = DuelingQModule(MultiAgentDuelingNet(4, n_agents=2, action_branches=1, action_choices=3))
        >>> td = qnet(TensorDict({("agents", "observation"): torch.randn(5, 2, 4)}, [5]))
        >>> td["agents", "action_value"].shape
        torch.Size([5, 2, 1, 3])
    """

    def __init__(
        self,
        net: MultiAgentDuelingNet,
        *,
        group: str = "agents",
        observation_key: NestedKey | None = None,
    ):
        if observation_key is None:
            windowed = getattr(net, "windowed", False)
            observation_key = (group, "observation_history" if windowed else "observation")
        super().__init__(
            net,
            in_keys=[observation_key],
            out_keys=[(group, "state_value"), (group, "advantage"), (group, "action_value")],
        )


class DuelingHead(nn.Module):
    """Dueling streams on any network's output: ``[*, 1 + K]`` -> ``(V, A, Q)``.

    The short path from torchrl's ``MultiAgentMLP`` to a network the GDQ loss accepts: give
    the MLP ``n_agent_outputs = 1 + K``; its first output is the state value ``V_i``, the
    other ``K`` the advantages, and ``Q = V + A - mean_K A`` (Wang et al., 2016). With one
    action branch the advantage and action value are ``[*B, N, K]``, which torchrl's
    ``QValueModule`` and ``EGreedyModule`` read as they read ``MultiAgentMLP``'s action values.

    Args:
        net: a module whose output is ``[*B, N, 1 + K]``, e.g. ``MultiAgentMLP``.

    Shapes:
        ``forward(*inputs)`` returns ``(state_value [*B, N, 1], advantage [*B, N, K],
        action_value [*B, N, K])``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.modules import MultiAgentMLP
        >>> K = 5
        >>> mlp = MultiAgentMLP(n_agent_inputs=4, n_agent_outputs=1 + K, n_agents=3,
        ...                     centralized=False, share_params=True, depth=1, num_cells=16)
        >>> qnet = TensorDictModule(
        ...     DuelingHead(mlp), in_keys=[("agents", "observation")],
        ...     out_keys=[("agents", "state_value"), ("agents", "advantage"), ("agents", "action_value")])
        >>> td = qnet(TensorDict({("agents", "observation"): torch.randn(8, 3, 4)}, [8]))
        >>> td["agents", "state_value"].shape, td["agents", "action_value"].shape
        (torch.Size([8, 3, 1]), torch.Size([8, 3, 5]))
    """

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(V [*B, N, 1], A [*B, N, K], Q [*B, N, K])`` from the network's ``[*B, N, 1 + K]``."""
        out = self.net(*inputs)
        if out.shape[-1] < 2:
            raise ValueError(
                f"DuelingHead expected the network's output [*B, N, 1 + K] with K >= 1 choices, "
                f"got {tuple(out.shape)}: build it with n_agent_outputs = 1 + K."
            )
        value, advantage = out.split([1, out.shape[-1] - 1], dim=-1)
        return value, advantage, value + advantage - advantage.mean(-1, keepdim=True)
