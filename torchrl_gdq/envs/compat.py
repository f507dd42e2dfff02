"""torchrl 0.15 compatibility: the two places where the navigation env works around torchrl.

* :class:`NestedResetMixin`: torchrl 0.15 only resets nested done entries when the root ``done``
  is absent. With a root ``done`` (the navigation env's horizon) ``EnvBase.any_done`` and
  ``_terminated_or_truncated`` let the root prevail, and a crashed robot would never be
  respawned. The mixin writes ``(group, "_reset")`` too, and a reset's output, which is the
  env's full current state, replaces the input everywhere.
* :class:`BranchActionSpec`: ``MultiCategorical.rand`` calls ``torch.randint`` once per element
  of the batch; this spec draws every entry in one call.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import MultiCategorical

__all__ = ["BranchActionSpec", "NestedResetMixin"]


class BranchActionSpec(MultiCategorical):
    """``MultiCategorical`` whose ``rand()`` draws every entry in one call.

    torchrl 0.15's ``MultiCategorical.rand`` calls ``torch.randint`` once per element of the
    batch (16k calls per step for 1024 envs x 8 robots, 5x the cost of the env's step), which
    also slows ``rand_step`` and a Collector's default random policy down.
    """

    def rand(self, shape: torch.Size | None = None) -> Tensor:
        if self.mask is not None:
            return super().rand(shape)
        shape = torch.Size(()) if shape is None else torch.Size(shape)
        n = self.nvec.to(device=self.device, dtype=torch.float32)
        u = torch.rand((*shape, *self.shape), device=self.device)
        return torch.minimum((u * n).floor_(), n - 1).to(self.dtype)


class NestedResetMixin:
    """Makes torchrl respawn single agents whose ``(group, "done")`` is set.

    ``any_done`` writes ``(group, "_reset")`` next to the root ``"_reset"``, and
    ``_reset_proc_data`` replaces the input with the reset output, which must hold the
    env's full current state (all envs, all agents). Use it in front of ``EnvBase`` (or of
    ``TransformedEnv`` when wrapping this env: a plain ``TransformedEnv`` applies torchrl's
    root-prevails rule again).
    """

    _nested_reset_groups: tuple[str, ...] = ("agents",)

    def any_done(self, tensordict: TensorDictBase) -> bool:
        found = False
        root = tensordict.get("done", None)
        if root is not None and bool(root.any()):
            tensordict.set("_reset", root.clone())
            found = True
        for group in self._nested_reset_groups:
            done = tensordict.get((group, "done"), None)
            if done is not None and bool(done.any()):
                tensordict.set((group, "_reset"), done.clone())
                found = True
        return found

    def _reset_proc_data(self, tensordict, tensordict_reset):
        self._complete_done(self.full_done_spec, tensordict_reset)
        if tensordict is None:
            return tensordict_reset
        for key in self.reset_keys:
            tensordict.pop(key, None)
        return tensordict.update(tensordict_reset)
