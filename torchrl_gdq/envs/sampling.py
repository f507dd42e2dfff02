"""Start slots, goals and free poses for the robots of a batch of rooms.

Everything is drawn from one ``torch.Generator`` (the env's), in vectorised rounds: each round
draws a batch of candidate positions per pending robot, keeps the admissible ones (clear of the
map's static obstacles and far enough from the positions already fixed in the room) and takes the
first; of two pending robots of one room whose picks are too close, the lower index keeps its pick.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from torchrl_gdq.envs.geometry import StaticScene
from torchrl_gdq.envs.maps import ROBOT_RADIUS, Map

__all__ = ["PoseSampler"]


class PoseSampler:
    """Draws start poses, goals and free poses on one map.

    Args:
        map: the room (its start slots and bounds).
        scene: the map's static geometry, on the device the draws happen on.
        generator: the random source (shared with the env, so that its seed fixes every draw).
        goal_distance: goals are drawn ``goal_distance[0]``-``goal_distance[1]`` m from the robot.
        goal_spacing: minimum distance between the goals of one room.
        goal_margin: goals and free poses keep ``robot radius + goal_margin`` from every obstacle.
        respawn_gap: free poses keep ``2 * radius + respawn_gap`` from the other robots.
        candidates: candidate positions drawn per robot per round.
        max_rounds: rounds before a draw gives up with an error naming the robot.

    Example:
        >>> m = Map.get("train")
        >>> sampler = PoseSampler(m, m.scene(), torch.Generator().manual_seed(0))
        >>> pos, heading = sampler.starts(2, 4)  # 2 rooms, 4 robots each
        >>> goal = torch.zeros(2, 4, 2)
        >>> sampler.goals(pos, goal, torch.ones(2, 4, dtype=torch.bool))
        >>> d = (goal - pos).norm(dim=-1)
        >>> bool(((d >= 1.0) & (d <= 3.0)).all())
        True
    """

    def __init__(
        self,
        map: Map,
        scene: StaticScene,
        generator: torch.Generator,
        *,
        goal_distance: tuple[float, float] = (1.0, 3.0),
        goal_spacing: float = 0.5,
        goal_margin: float = 0.05,
        respawn_gap: float = 0.15,
        candidates: int = 64,
        max_rounds: int = 64,
    ):
        self.map = map
        self.scene = scene
        self.generator = generator
        self.device = scene.device
        self.goal_distance = (float(goal_distance[0]), float(goal_distance[1]))
        self.goal_spacing = float(goal_spacing)
        self.goal_margin = float(goal_margin)
        self.respawn_gap = float(respawn_gap)
        self.candidates = int(candidates)
        self.max_rounds = int(max_rounds)
        f32 = torch.float32
        self._slot_xy = torch.tensor(
            [[s.x, s.y] for s in map.starts], dtype=f32, device=self.device
        )
        self._slot_heading = torch.tensor(
            [math.radians(s.heading) if s.heading is not None else math.nan for s in map.starts],
            dtype=f32,
            device=self.device,
        )

    def rand(self, *shape: int) -> Tensor:
        """Uniform ``[0, 1)`` draws of ``shape`` from the generator."""
        return torch.rand(shape, generator=self.generator, device=self.device)

    def starts(self, n_envs: int, n_robots: int) -> tuple[Tensor, Tensor]:
        """Distinct start slots in random order for ``n_envs`` rooms: positions
        ``[E, N, 2]`` and headings ``[E, N]`` (random where the slot fixes none)."""
        slots = self.rand(n_envs, self._slot_xy.shape[0]).argsort(-1)[:, :n_robots]
        heading = self._slot_heading[slots]
        rnd = (self.rand(n_envs, n_robots) * 2 - 1) * math.pi
        return self._slot_xy[slots], torch.where(torch.isnan(heading), rnd, heading)

    def goals(self, pos: Tensor, goal: Tensor, need: Tensor) -> None:
        """Writes new goals into ``goal`` ``[B, N, 2]`` for the robots in ``need`` ``[B, N]``
        (robots at ``pos`` ``[B, N, 2]``): uniform over the annulus ``goal_distance`` around the
        robot, with obstacle clearance and ``goal_spacing`` from the room's other goals."""
        lo, hi = self.goal_distance

        def around(b: Tensor, i: Tensor) -> Tensor:
            u = self.rand(b.shape[0], self.candidates, 2)
            r = torch.sqrt(lo * lo + u[..., 0] * (hi * hi - lo * lo))
            a = u[..., 1] * (2 * math.pi)
            return pos[b, i].unsqueeze(1) + torch.stack((r * torch.cos(a), r * torch.sin(a)), -1)

        clear = ROBOT_RADIUS + self.goal_margin
        self._draw(need.clone(), around, clear, goal, self.goal_spacing**2, pos, "goal")

    def free_poses(self, pos: Tensor, theta: Tensor, need: Tensor) -> Tensor:
        """Writes positions anywhere in the room into ``pos`` ``[B, N, 2]`` for the robots in
        ``need`` ``[B, N]``, clear of obstacles and ``2 r + respawn_gap`` from the robots not in
        ``need`` and from each other; returns ``theta`` ``[B, N]`` with random headings there."""
        x0, y0, x1, y1 = self.map.bounds
        m = ROBOT_RADIUS + self.goal_margin

        def anywhere(b: Tensor, i: Tensor) -> Tensor:
            u = self.rand(b.shape[0], self.candidates, 2)
            return torch.stack(
                (x0 + m + u[..., 0] * (x1 - x0 - 2 * m), y0 + m + u[..., 1] * (y1 - y0 - 2 * m)), -1
            )

        gap2 = (2 * ROBOT_RADIUS + self.respawn_gap) ** 2
        self._draw(need.clone(), anywhere, m, pos, gap2, pos, "free pose")
        heading = (self.rand(*need.shape) * 2 - 1) * math.pi
        return torch.where(need, heading, theta)

    def _draw(
        self,
        pending: Tensor,
        candidates: Callable[[Tensor, Tensor], Tensor],
        clearance: float,
        target: Tensor,
        min_d2: float,
        pos: Tensor,
        what: str,
    ) -> None:
        """Rounds of draws for the robots still ``pending`` ``[B, N]``: ``candidates(b, i)``
        gives ``[P, G, 2]`` positions for the robots ``(b[p], i[p])``; the first admissible one
        (``clearance`` from the obstacles, ``sqrt(min_d2)`` from the rows of ``target``
        ``[B, N, 2]`` already fixed) is written into ``target``. Raises once the rounds run out
        (the robots at ``pos`` ``[B, N, 2]`` named)."""
        for _ in range(self.max_rounds):
            idx = pending.nonzero()
            if idx.shape[0] == 0:
                return
            b, i = idx[:, 0], idx[:, 1]
            cand = candidates(b, i)
            ok = self._admissible(cand, clearance, target[b], ~pending[b], min_d2)
            has = ok.any(1)
            first = ok.to(torch.uint8).argmax(1)
            pick = cand[torch.arange(b.shape[0], device=self.device), first]
            self._commit(pending, b[has], i[has], pick[has], target, min_d2)
        self._failed(pending, pos, what)

    def _admissible(
        self, cand: Tensor, clearance: float, others: Tensor, fixed: Tensor, min_d2: float
    ) -> Tensor:
        """``[P, G]``: candidates ``[P, G, 2]`` with ``clearance`` from every obstacle and at
        least ``sqrt(min_d2)`` from the ``others`` ``[P, N, 2]`` marked ``fixed`` ``[P, N]``;
        in slices of rows, so that a global reset of thousands of rooms stays small in memory."""
        out = torch.empty(cand.shape[:2], dtype=torch.bool, device=cand.device)
        rows = max(
            1,
            2**20 // max(1, cand.shape[1] * (self.scene.box_center.shape[0] + others.shape[1] + 1)),
        )
        for r0 in range(0, cand.shape[0], rows):
            c = cand[r0 : r0 + rows]
            ok = self.scene.clearance(c) >= clearance
            d2 = (c.unsqueeze(2) - others[r0 : r0 + rows].unsqueeze(1)).square().sum(-1)  # [p,G,N]
            d2 = d2.masked_fill(~fixed[r0 : r0 + rows].unsqueeze(1), math.inf)
            out[r0 : r0 + rows] = ok & (d2.amin(-1) >= min_d2)
        return out

    def _commit(
        self, pending: Tensor, b: Tensor, i: Tensor, pick: Tensor, target: Tensor, min_d2: float
    ) -> None:
        """Writes ``pick`` into ``target[b, i]`` unless it is within ``sqrt(min_d2)`` of the pick
        of a lower-indexed robot of the same room this round; clears ``pending`` where written."""
        if b.numel() == 0:
            return
        B, N = pending.shape
        scratch = torch.full((B, N, 2), math.inf, device=self.device)
        scratch[b, i] = pick
        picked = torch.zeros(B, N, dtype=torch.bool, device=self.device)
        picked[b, i] = True
        rows = scratch[b]  # [P,N,2] picks of the same room
        d2 = (rows - pick.unsqueeze(1)).square().sum(-1)  # [P,N]
        lower = torch.arange(N, device=self.device).unsqueeze(0) < i.unsqueeze(1)
        conflict = (picked[b] & lower & (d2 < min_d2)).any(1)
        keep = ~conflict
        target[b[keep], i[keep]] = pick[keep]
        pending[b[keep], i[keep]] = False

    def _failed(self, pending: Tensor, pos: Tensor, what: str) -> None:
        if bool(pending.any()):
            b, i = (int(x) for x in pending.nonzero()[0])
            x, y = pos[b, i].tolist()
            raise RuntimeError(
                f"could not sample a {what} for robot {i} of env {b} at ({x:.2f}, {y:.2f}) on map "
                f"{self.map.name!r} after {self.max_rounds} rounds of {self.candidates} "
                "candidates: the map leaves too little free room"
            )
