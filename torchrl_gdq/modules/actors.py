"""Branch-wise action selection: greedy on the advantage, and epsilon-greedy exploration."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data.utils import DEVICE_TYPING
from torchrl.envs.utils import ExplorationType, exploration_type


class BranchGreedyModule(TensorDictModuleBase):
    """Greedy action per agent and branch: ``a_d = argmax_a A^d(s, a)`` (V never influences it).

    Reads ``(group, "advantage")`` ``[*B, N, D, K]`` and writes ``(group, "action")`` int64
    ``[*B, N, D]``.

    Keyword Args:
        group: the agent group's name. Defaults to ``"agents"``.
        advantage_key: overrides the input key ``(group, "advantage")``.
        action_key: overrides the output key ``(group, "action")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("agents", "advantage"): torch.tensor([[[[0., 2., 1.], [3., 0., 0.]]]])}, [1])
        >>> BranchGreedyModule()(td)["agents", "action"]
        tensor([[[1, 0]]])
    """

    def __init__(
        self,
        *,
        group: str = "agents",
        advantage_key: NestedKey | None = None,
        action_key: NestedKey | None = None,
    ):
        self.advantage_key = advantage_key or (group, "advantage")
        self.action_key = action_key or (group, "action")
        self.in_keys = [self.advantage_key]
        self.out_keys = [self.action_key]
        super().__init__()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the per-branch argmax of the advantage ``[*B, N, D]`` (in place)."""
        tensordict.set(self.action_key, tensordict.get(self.advantage_key).argmax(dim=-1))
        return tensordict


class BranchEGreedyModule(TensorDictModuleBase):
    """Epsilon-greedy exploration per agent and branch, with a linearly annealed epsilon.

    Each of the ``N * D`` branch actions in ``(group, "action")`` ``[*B, N, D]`` is replaced,
    with probability ``eps``, by a choice drawn uniformly from ``[0, K)``. Like torchrl's
    ``EGreedyModule`` it only acts when the exploration type is ``RANDOM`` (or unset), and
    ``eps`` falls by ``(eps_init - eps_end) / annealing_num_steps`` per frame down to
    ``eps_end``; but :meth:`step` costs O(1) whatever the number of frames. ``eps`` can be
    read and set, and it is a buffer, so it is saved in the ``state_dict``.

    Args:
        action_choices: choices per branch ``K``.
        eps_init: epsilon at frame 0. Defaults to ``1.0``.
        eps_end: final epsilon. Defaults to ``0.05``.
        annealing_num_steps: frames from ``eps_init`` to ``eps_end``. Defaults to ``1000``.

    Keyword Args:
        group: the agent group's name. Defaults to ``"agents"``.
        action_key: overrides the action key.
        device: where the buffers live (the action's device).

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictSequential
        >>> from torchrl_gdq.modules import DuelingQModule, MultiAgentDuelingNet
        >>> qnet = DuelingQModule(MultiAgentDuelingNet(4, n_agents=2, action_branches=2, action_choices=5))
        >>> explore = BranchEGreedyModule(5, eps_init=1.0, eps_end=0.1, annealing_num_steps=100)
        >>> policy = TensorDictSequential(qnet, BranchGreedyModule(), explore)
        >>> policy(TensorDict({("agents", "observation"): torch.randn(3, 2, 4)}, [3]))["agents", "action"].shape
        torch.Size([3, 2, 2])
        >>> explore.step(50)
        >>> round(float(explore.eps), 3)
        0.55
    """

    def __init__(
        self,
        action_choices: int,
        eps_init: float = 1.0,
        eps_end: float = 0.05,
        annealing_num_steps: int = 1000,
        *,
        group: str = "agents",
        action_key: NestedKey | None = None,
        device: DEVICE_TYPING | None = None,
    ):
        if not isinstance(action_choices, int) or action_choices < 1:
            raise ValueError(f"action_choices must be a positive int, got {action_choices!r}.")
        if not 0.0 <= eps_end <= eps_init <= 1.0:
            raise ValueError(
                f"expected 0 <= eps_end <= eps_init <= 1, got eps_init={eps_init}, eps_end={eps_end}."
            )
        if not isinstance(annealing_num_steps, int) or annealing_num_steps < 1:
            raise ValueError(
                f"annealing_num_steps must be a positive int, got {annealing_num_steps!r}."
            )
        self.action_key = action_key or (group, "action")
        self.in_keys = [self.action_key]
        self.out_keys = [self.action_key]
        super().__init__()
        self.action_choices = action_choices
        self.annealing_num_steps = annealing_num_steps
        self.register_buffer("eps_init", torch.tensor(float(eps_init), device=device))
        self.register_buffer("eps_end", torch.tensor(float(eps_end), device=device))
        self.register_buffer("_eps", torch.tensor(float(eps_init), device=device))

    @property
    def eps(self) -> torch.Tensor:
        """The current epsilon, a 0-d tensor (reading it does not synchronise a GPU)."""
        return self._eps

    @eps.setter
    def eps(self, value: float | torch.Tensor) -> None:
        if not 0.0 <= float(value) <= 1.0:
            raise ValueError(f"eps must be in [0, 1], got {float(value)}.")
        self._eps.copy_(torch.as_tensor(value))

    def step(self, frames: int = 1) -> None:
        """Anneal epsilon by ``frames`` frames in O(1)."""
        decay = (self.eps_init - self.eps_end) * (frames / self.annealing_num_steps)
        self._eps.copy_(torch.maximum(self._eps - decay, self.eps_end))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Replace each branch action by a uniform one with probability ``eps`` (in place)."""
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key)
        explore = torch.rand(action.shape, device=action.device) < self._eps
        random_action = torch.randint_like(action, self.action_choices)
        tensordict.set(self.action_key, torch.where(explore, random_action, action))
        return tensordict

    def extra_repr(self) -> str:
        return (
            f"action_choices={self.action_choices}, eps_init={float(self.eps_init)}, "
            f"eps_end={float(self.eps_end)}, annealing_num_steps={self.annealing_num_steps}"
        )
