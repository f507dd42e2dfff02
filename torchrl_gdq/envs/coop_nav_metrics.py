"""The paper's Fig. 3 metrics of cooperative navigation: landmark distance, collisions, returns.

Pure functions of positions (:func:`min_landmark_distances`, :func:`landmark_distance`,
:func:`agent_collisions`) and the streaming :class:`CoopNavMetrics` over collected episodes of
the envs that :func:`~torchrl_gdq.envs.particle.make_coop_nav_env` builds.
"""

from __future__ import annotations

import functools
import math

import torch
from tensordict import TensorDictBase

__all__ = ["CoopNavMetrics", "agent_collisions", "landmark_distance", "min_landmark_distances"]


def min_landmark_distances(agent_pos: torch.Tensor, landmark_pos: torch.Tensor) -> torch.Tensor:
    """For each landmark, the distance of the closest agent.

    Args:
        agent_pos: ``[*B, N, 2]``.
        landmark_pos: ``[*B, L, 2]``.

    Returns:
        ``[*B, L]``.

    Examples:
        >>> agents = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
        >>> landmarks = torch.tensor([[0.0, 0.5], [3.0, 0.0]])
        >>> min_landmark_distances(agents, landmarks)
        tensor([0.5000, 2.0000])
    """
    dist = torch.linalg.vector_norm(agent_pos.unsqueeze(-3) - landmark_pos.unsqueeze(-2), dim=-1)
    return dist.min(dim=-1).values  # dist: [*B, L, N]


def landmark_distance(agent_pos: torch.Tensor, landmark_pos: torch.Tensor) -> torch.Tensor:
    """Average over landmarks of the closest agent's distance, ``[*B, 1]`` (Fig. 3, middle).

    Args:
        agent_pos: ``[*B, N, 2]``.
        landmark_pos: ``[*B, L, 2]``.

    Examples:
        >>> agents = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])  # [1, 2, 2]
        >>> landmarks = torch.tensor([[[0.0, 0.5], [3.0, 0.0]]])
        >>> landmark_distance(agents, landmarks)
        tensor([[1.2500]])
    """
    return min_landmark_distances(agent_pos, landmark_pos).mean(dim=-1, keepdim=True)


def agent_collisions(agent_pos: torch.Tensor, radius: float | torch.Tensor) -> torch.Tensor:
    """Whether each agent overlaps at least one other agent, bool ``[*B, N, 1]``.

    Two agents ``i != j`` collide when ``|p_i - p_j| < r_i + r_j``: the test of both mpe2
    (``Scenario.is_collision``) and VMAS (``World.is_overlapping`` for two spheres).

    Args:
        agent_pos: ``[*B, N, 2]``.
        radius: a float (all agents) or ``[N]`` per-agent radii.

    Examples:
        >>> pos = torch.tensor([[0.0, 0.0], [0.25, 0.0], [2.0, 0.0]])
        >>> agent_collisions(pos, 0.15).squeeze(-1)  # 0.25 < 0.15 + 0.15
        tensor([ True,  True, False])
    """
    n = agent_pos.shape[-2]
    radius = torch.as_tensor(radius, dtype=agent_pos.dtype, device=agent_pos.device)
    radius = radius.expand(n)
    dist = torch.linalg.vector_norm(agent_pos.unsqueeze(-2) - agent_pos.unsqueeze(-3), dim=-1)
    overlap = dist < (radius.unsqueeze(-1) + radius.unsqueeze(-2))
    overlap = overlap & ~torch.eye(n, dtype=torch.bool, device=agent_pos.device)
    return overlap.any(dim=-1, keepdim=True)


class CoopNavMetrics:
    """The Fig. 3 metrics over complete episodes of collected transitions.

    Feed it tensordicts whose **last batch dimension is time** (``env.rollout(...)`` of a batched
    env: ``[B, T]``; a ``Collector`` batch: ``[B, T]``), consecutive in time per env row; an
    episode that is cut by the end of a batch is continued by the next :meth:`update`.
    Episode ends are read from ``("next","done")``. Per episode (``T`` its steps, the states
    ``s_1..s_T`` reached after each action; ``s_0`` from reset is not counted):

    * ``episode_reward``: ``sum_t mean_i r_i,t`` (each agent's return, averaged over agents);
    * ``landmark_distance``: ``mean_t ("info","landmark_distance")_t`` (average over the episode);
    * ``final_landmark_distance``: the same at the last step ``s_T``;
    * ``collision_percentage``: ``100 * mean_t ("info","collision")_t`` (share of the episode's
      steps with at least one agent-agent collision);
    * ``collision_episode_percentage``: 100 if the episode had any collision step, else 0.

    :meth:`compute` averages them over the finished episodes (and returns ``episodes``).

    Args:
        group: the agent group's name.

    Examples:
        >>> from torchrl_gdq.envs.particle import make_coop_nav_env
        >>> env = make_coop_nav_env("vmas", num_envs=4, max_steps=5, seed=0)
        >>> metrics = CoopNavMetrics()
        >>> rollout = env.rollout(12, break_when_any_done=False)  # [4, 12]: episodes end at 5, 10
        >>> result = metrics.update(rollout).compute()  # the last 2 steps: an episode in progress
        >>> result["episodes"], sorted(result)[:2]
        (8, ['collision_episode_percentage', 'collision_percentage'])
        >>> metrics.per_episode()["landmark_distance"].shape
        torch.Size([8])
    """

    KEYS = (
        "episode_reward",
        "landmark_distance",
        "final_landmark_distance",
        "collision_percentage",
        "collision_episode_percentage",
    )

    def __init__(self, group: str = "agents") -> None:
        self.group = group
        self.reset()

    def reset(self) -> None:
        """Forget finished episodes and any episode in progress."""
        self._running: dict[str, torch.Tensor] | None = None
        self._episodes: dict[str, list[torch.Tensor]] = {k: [] for k in self.KEYS}

    def _zeros(self, shape: torch.Size, device: torch.device) -> dict[str, torch.Tensor]:
        z = functools.partial(torch.zeros, shape, dtype=torch.float64, device=device)
        return {"ret": z(), "dist": z(), "coll": z(), "steps": z()}

    @torch.no_grad()
    def update(self, td: TensorDictBase) -> CoopNavMetrics:
        """Accumulate a ``[..., T]`` batch of transitions; returns ``self``."""
        if td.batch_dims < 1:
            raise ValueError("CoopNavMetrics.update expects a time dimension (the last one)")
        nxt = td.get("next")
        reward = nxt.get((self.group, "reward")).to(torch.float64)  # [*B, T, N, 1]
        reward = reward.mean(dim=(-2, -1))  # [*B, T]
        dist = nxt.get(("info", "landmark_distance")).to(torch.float64).squeeze(-1)
        coll = nxt.get(("info", "collision")).to(torch.float64).squeeze(-1)
        done = nxt.get("done").squeeze(-1)
        rows = td.shape[:-1]
        if self._running is None or self._running["ret"].shape != rows:
            self._running = self._zeros(rows, reward.device)
        run = self._running
        for t in range(td.shape[-1]):
            run["ret"] += reward[..., t]
            run["dist"] += dist[..., t]
            run["coll"] += coll[..., t]
            run["steps"] += 1
            d = done[..., t]
            if d.any():
                steps = run["steps"][d]
                self._episodes["episode_reward"].append(run["ret"][d])
                self._episodes["landmark_distance"].append(run["dist"][d] / steps)
                self._episodes["final_landmark_distance"].append(dist[..., t][d])
                self._episodes["collision_percentage"].append(100.0 * run["coll"][d] / steps)
                self._episodes["collision_episode_percentage"].append(
                    100.0 * (run["coll"][d] > 0).to(torch.float64)
                )
                for v in run.values():
                    v[d] = 0.0
        return self

    def per_episode(self) -> dict[str, torch.Tensor]:
        """Each finished episode's values, ``[E]`` float64 tensors, in order of completion."""
        return {
            k: torch.cat(v) if v else torch.zeros(0, dtype=torch.float64)
            for k, v in self._episodes.items()
        }

    def compute(self) -> dict[str, float]:
        """Means over the finished episodes (NaN when there is none) and ``episodes``."""
        per = self.per_episode()
        n = per["episode_reward"].numel()
        out = {k: (v.mean().item() if n else math.nan) for k, v in per.items()}
        out["episodes"] = n
        return out
