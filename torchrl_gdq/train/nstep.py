"""n-step transitions that never bootstrap across a robot's terminal step.

torchrl's ``MultiStep`` / ``MultiStepTransform`` do not mark a window done when it crosses a
terminal step, and its value estimators cannot discount per-agent rewards by a per-transition
horizon. This builder does both, vectorised over envs, time
and robots, with a Python loop over the ``n`` offsets only.

For a window starting at step ``t`` of robot ``i``::

    G_i  = sum_{k < m} gamma^k r_{t+k,i} * alive_{k,i}     alive: no terminal of robot i and no
    term = robot i hit a terminal step inside the window          env done before offset k
    s'   = the observation after step t + m - 1,   m = steps_to_next_obs <= n

``m`` is shorter than ``n`` only when the env itself is done (horizon truncation) inside the
window: then every robot bootstraps from the last observation before the reset. Windows are
emitted only once complete; the last ``n - 1`` steps of a batch wait for the next one.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["NStepBuilder"]


class NStepBuilder:
    """Turn collector batches ``[B, T]`` into flat n-step transitions ``[M]``.

    Args:
        n: window length (1 = plain one-step transitions).
        gamma: discount used inside the window.
        obs_keys: keys needed at ``s`` and ``s'`` (observations, history, global state).
        action_key: the action taken at ``s``.
        group: the agent group holding ``reward`` and ``terminated``.

    Shapes:
        A batch ``[B, T]`` gives ``B * (T - (n - 1))`` transitions on the first call and
        ``B * T`` on the next ones (the last ``n - 1`` steps of each env wait for the next batch).
        Output keys: the ``obs_keys`` and ``action_key`` at the window start,
        ``("next", *obs_key)`` at its end, ``("next", group, "reward")`` the return ``G_i``
        ``[M, N, 1]``, ``("next", group, "terminated")`` and ``("next", group, "done")`` bool
        ``[M, N, 1]``, ``"steps_to_next_obs"`` int64 ``[M, 1]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> B, T, N = 1, 4, 2
        >>> batch = TensorDict({
        ...     ("agents", "observation"): torch.zeros(B, T, N, 3),
        ...     ("agents", "action"): torch.zeros(B, T, N, 1, dtype=torch.long),
        ...     ("next", "agents", "observation"): torch.zeros(B, T, N, 3),
        ...     ("next", "agents", "reward"): torch.ones(B, T, N, 1),
        ...     ("next", "agents", "terminated"): torch.zeros(B, T, N, 1, dtype=torch.bool),
        ...     ("next", "done"): torch.zeros(B, T, 1, dtype=torch.bool),
        ... }, batch_size=[B, T])
        >>> out = NStepBuilder(n=3, gamma=0.5, obs_keys=[("agents", "observation")])(batch)
        >>> out.batch_size, out["next", "agents", "reward"][0, 0, 0].item()
        (torch.Size([2]), 1.75)

        A terminal step ends the window for that robot only (robot 0 crashes at step 1):

        >>> batch["next", "agents", "terminated"][0, 1, 0] = True
        >>> out = NStepBuilder(n=3, gamma=0.5, obs_keys=[("agents", "observation")])(batch)
        >>> out["next", "agents", "reward"][0, :, 0], out["next", "agents", "terminated"][0, :, 0]
        (tensor([1.5000, 1.7500]), tensor([ True, False]))
    """

    def __init__(
        self,
        n: int,
        gamma: float,
        obs_keys: Sequence[NestedKey],
        action_key: NestedKey = ("agents", "action"),
        group: str = "agents",
    ) -> None:
        if n < 1:
            raise ValueError(f"n={n} must be >= 1")
        self.n, self.gamma = int(n), float(gamma)
        self.obs_keys = list(obs_keys)
        self.action_key = action_key
        self.reward_key = (group, "reward")
        self.terminated_key = (group, "terminated")
        self.done_key = (group, "done")
        self._pending: TensorDictBase | None = None

    def reset(self) -> None:
        """Forget the steps waiting for their window to complete."""
        self._pending = None

    def state_dict(self) -> dict:
        """The steps still waiting for their window (part of a checkpoint)."""
        return {"pending": None if self._pending is None else self._pending.to_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        pending = state["pending"]
        self._pending = None if pending is None else TensorDict.from_dict(pending, batch_dims=2)

    def _select(self, batch: TensorDictBase) -> TensorDictBase:
        keys = [*self.obs_keys, self.action_key]
        nxt = [("next", k) for k in self.obs_keys]
        nxt += [("next", self.reward_key), ("next", self.terminated_key), ("next", "done")]
        missing = [k for k in keys + nxt if k not in batch.keys(True)]
        if missing:
            raise KeyError(f"NStepBuilder: the batch lacks {missing}")
        return batch.select(*keys, *nxt)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """Append a collector batch ``[B, T]``; return the transitions whose window is complete."""
        if batch.ndim != 2:
            raise ValueError(
                f"expected a collector batch [B, T], got batch_size {batch.batch_size}"
            )
        data = self._select(batch)
        if self._pending is not None:
            data = torch.cat([self._pending, data], dim=1)
        n, length = self.n, data.shape[1]
        starts = length - (n - 1)
        if starts <= 0:  # a window longer than what has arrived: keep it all for the next batch
            self._pending = data.clone()
            return data[:, :0].reshape(-1)
        self._pending = data[:, starts:].clone() if n > 1 else None

        reward = data["next", self.reward_key]  # [B, L, N, 1]
        term = data["next", self.terminated_key]
        env_done = data["next", "done"]  # [B, L, 1]
        window = slice(0, starts)

        ret = reward[:, window].clone()
        hit = term[:, window].clone()
        alive = ~hit  # robot still in its window after offset 0
        running = ~env_done[:, window]  # env not done before the next offset
        steps = torch.ones_like(env_done[:, window], dtype=torch.long)
        for k in range(1, n):
            sl = slice(k, k + starts)
            alive_k = alive & running.unsqueeze(-1)
            ret = ret + (self.gamma**k) * reward[:, sl] * alive_k
            hit = hit | (alive_k & term[:, sl])
            alive = alive_k & ~term[:, sl]
            steps = steps + running
            running = running & ~env_done[:, sl]

        b = torch.arange(data.shape[0], device=steps.device).unsqueeze(1)
        end = torch.arange(starts, device=steps.device).unsqueeze(0) + steps.squeeze(-1) - 1
        nxt = data["next"].select(*self.obs_keys)[b, end]
        out = data[:, window].exclude("next")
        out.set("next", nxt)
        out.set(("next", *self.reward_key), ret)
        out.set(("next", *self.terminated_key), hit)
        out.set(("next", *self.done_key), hit.clone())
        out.set("steps_to_next_obs", steps)
        return out.reshape(-1)
