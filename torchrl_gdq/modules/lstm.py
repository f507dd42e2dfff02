"""A single-layer LSTM written with matmuls, so that it runs under :func:`torch.vmap`."""

from __future__ import annotations

import math

import torch
from torch import nn
from torchrl.data.utils import DEVICE_TYPING


class MatmulLSTM(nn.Module):
    """Single-layer LSTM with the math (and parameter layout) of :class:`torch.nn.LSTM`.

    ``nn.LSTM`` calls a fused kernel that :func:`torch.vmap` cannot batch over stacked
    parameters, so the per-agent networks of
    :class:`~torchrl_gdq.modules.MultiAgentDuelingNet` use this one instead. Gates are in
    PyTorch's order ``i, f, g, o``; ``weight_ih``/``weight_hh``/``bias_ih``/``bias_hh``
    correspond to ``nn.LSTM``'s ``*_l0`` parameters, with the same initialisation.

    Args:
        input_size: features per step ``F``.
        hidden_size: hidden units ``H``.
        device: where the parameters live.

    Shapes:
        ``forward(x, state=None)`` takes ``x`` ``[*B, T, F]`` (time before features, oldest
        first, like ``batch_first=True``) and an optional ``(h, c)``, each ``[*B, H]``;
        it returns the outputs ``[*B, T, H]`` and the final ``(h, c)``.

    Examples:
        >>> lstm = MatmulLSTM(3, 4)
        >>> out, (h, c) = lstm(torch.randn(2, 5, 3))
        >>> out.shape, h.shape
        (torch.Size([2, 5, 4]), torch.Size([2, 4]))
        >>> bool(torch.allclose(out[..., -1, :], h))
        True
    """

    def __init__(self, input_size: int, hidden_size: int, *, device: DEVICE_TYPING | None = None):
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.weight_ih = nn.Parameter(torch.empty(4 * hidden_size, input_size, device=device))
        self.weight_hh = nn.Parameter(torch.empty(4 * hidden_size, hidden_size, device=device))
        self.bias_ih = nn.Parameter(torch.empty(4 * hidden_size, device=device))
        self.bias_hh = nn.Parameter(torch.empty(4 * hidden_size, device=device))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Uniform in ``[-1/sqrt(H), 1/sqrt(H)]``, as ``nn.LSTM``."""
        bound = 1.0 / math.sqrt(self.hidden_size)
        for p in (self.weight_ih, self.weight_hh, self.bias_ih, self.bias_hh):
            nn.init.uniform_(p, -bound, bound)

    def extra_repr(self) -> str:
        return f"input_size={self.input_size}, hidden_size={self.hidden_size}"

    def forward(
        self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Outputs ``[*B, T, H]`` and the final ``(h, c)`` from ``x`` ``[*B, T, F]`` and ``state``."""
        if state is None:
            h = c = x.new_zeros(*x.shape[:-2], self.hidden_size)
        else:
            h, c = state
        # The input projection of every step at once; only the recurrence is sequential.
        x_gates = x @ self.weight_ih.T + (self.bias_ih + self.bias_hh)
        outputs = []
        for t in range(x.shape[-2]):
            gates = x_gates[..., t, :] + h @ self.weight_hh.T
            i, f, g, o = gates.chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            outputs.append(h)
        return torch.stack(outputs, dim=-2), (h, c)
