"""Geodesic distances on a map: the length of the shortest path a robot's body can drive.

The paper's progress reward ``alpha * (d_prev - d)`` measures ``d`` in a straight line, so a
robot whose goal lies behind an obstacle is paid for standing in front of it and charged for
every metre of the detour. :class:`GeodesicField` measures ``d`` around the obstacles instead
(the reward of Habitat's PointNav), for ``MultiRobotNavEnv(progress="geodesic")``.
"""

from __future__ import annotations

import json
import math

import torch
from torch import Tensor

from torchrl_gdq.envs.maps import ROBOT_RADIUS, Map

__all__ = ["PROGRESS_MODES", "GeodesicField"]

PROGRESS_MODES = ("euclidean", "geodesic")
MAX_CELLS = 12_000  # the all-pairs table holds MAX_CELLS**2 float32 (576 MB at the cap)
# king and knight moves: paths within 2.7 % of the straight line in open space
_MOVES = ((1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2))
_CACHE: dict[tuple[str, float, float], GeodesicField] = {}


class GeodesicField:
    """Shortest obstacle-free path lengths between points of a map (static obstacles only).

    Built once per map: the centres of a grid of cells ``spacing`` apart that keep
    ``clearance`` from every obstacle, each joined to its 16 king and knight neighbours where
    the straight segment between them keeps that clearance too, and the shortest paths
    between all pairs of them (scipy's Dijkstra). :meth:`distance` reads the table
    bilinearly around the robot, so it changes smoothly as the robot moves, and never
    returns less than the straight-line distance.

    Example:
        >>> field = GeodesicField.for_map(Map.get("train"))
        >>> p, g = torch.tensor([[-1.5, -1.5]]), torch.tensor([[1.5, 1.5]])
        >>> bool(field.distance(p, g) >= (p - g).norm(dim=-1))
        True
    """

    def __init__(self, map: Map, clearance: float = ROBOT_RADIUS, spacing: float = 0.1):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import shortest_path

        if spacing <= 0:
            raise ValueError(f"spacing must be > 0 m, got {spacing}")
        x0, y0, x1, y1 = map.bounds
        nx, ny = max(int((x1 - x0) / spacing), 2), max(int((y1 - y0) / spacing), 2)
        if nx * ny > MAX_CELLS:
            raise ValueError(
                f"map {map.name!r} needs {nx * ny} cells at spacing {spacing} m, more than "
                f"{MAX_CELLS}: pass a larger spacing (at least "
                f"{spacing * math.sqrt(nx * ny / MAX_CELLS):.2f} m)"
            )
        f64 = torch.float64
        scene = map.scene(dtype=f64)
        origin = torch.tensor(
            [x0 + (x1 - x0 - (nx - 1) * spacing) / 2, y0 + (y1 - y0 - (ny - 1) * spacing) / 2],
            dtype=f64,
        )
        self.spacing, self.shape = float(spacing), (nx, ny)
        self.origin = origin  # centre of grid point (0, 0); cast to the query's dtype
        self.top = torch.tensor([nx - 1, ny - 1], dtype=f64)  # the last grid point
        ix, iy = torch.meshgrid(torch.arange(nx), torch.arange(ny), indexing="ij")
        grid = torch.stack((ix, iy), -1).reshape(-1, 2)  # [nx * ny, 2] grid indices
        points = origin + grid.to(f64) * spacing
        free = scene.clearance(points) >= clearance
        cell = torch.full((nx * ny,), -1, dtype=torch.int64)
        cell[free] = torch.arange(int(free.sum()))
        centres = points[free]
        if centres.shape[0] == 0:
            raise ValueError(f"map {map.name!r} has no free cell with clearance {clearance} m")

        rows, cols, lengths = [], [], []
        for dx, dy in _MOVES:
            to = grid + torch.tensor([dx, dy])
            inside = (to[:, 0] >= 0) & (to[:, 0] < nx) & (to[:, 1] >= 0) & (to[:, 1] < ny)
            a = (grid[:, 0] * ny + grid[:, 1])[inside]
            b = (to[:, 0] * ny + to[:, 1])[inside]
            both = free[a] & free[b]
            a, b = a[both], b[both]
            ok = scene.segment_clearance(points[a], points[b], 9) >= clearance
            rows.append(cell[a[ok]])
            cols.append(cell[b[ok]])
            lengths.append(torch.full((int(ok.sum()),), spacing * math.hypot(dx, dy), dtype=f64))
        c = centres.shape[0]
        graph = coo_matrix(
            (torch.cat(lengths).numpy(), (torch.cat(rows).numpy(), torch.cat(cols).numpy())),
            shape=(c, c),
        ).tocsr()
        table = torch.from_numpy(shortest_path(graph, method="D", directed=False))
        self.table = table.to(torch.float32)  # [C, C], inf between disconnected cells
        # every grid point reads its nearest free cell, plus the distance to it
        near = torch.cdist(points, centres).min(-1)
        self.nearest, self.offset = near.indices, near.values.to(torch.float32)

    @classmethod
    def for_map(
        cls, map: Map, clearance: float = ROBOT_RADIUS, spacing: float = 0.1
    ) -> GeodesicField:
        """The field of ``map``, built once per map, clearance and spacing (under a second for
        the built-in maps)."""
        key = (json.dumps(map.to_dict(), sort_keys=True), float(clearance), float(spacing))
        if key not in _CACHE:
            _CACHE[key] = cls(map, clearance, spacing)
        return _CACHE[key]

    def to(self, device: torch.device | str) -> GeodesicField:
        """This field with its tables on ``device`` (shared, not copied, where already there)."""
        out = object.__new__(GeodesicField)
        out.__dict__.update(self.__dict__)
        for name in ("table", "nearest", "offset", "origin", "top"):
            setattr(out, name, getattr(self, name).to(device))
        return out

    def _corners(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """The four grid points around ``x`` ``[..., 2]`` (flat indices) and their bilinear
        weights, both ``[..., 4]``; points outside the grid read its edge."""
        ny = self.shape[1]
        top = self.top.to(x.dtype)
        u = torch.minimum(((x - self.origin.to(x.dtype)) / self.spacing).clamp(min=0), top)
        lo = u.floor().minimum(top - 1)
        f = u - lo
        lo = lo.long()
        ix = torch.stack((lo[..., 0], lo[..., 0] + 1, lo[..., 0], lo[..., 0] + 1), -1)
        iy = torch.stack((lo[..., 1], lo[..., 1], lo[..., 1] + 1, lo[..., 1] + 1), -1)
        fx, fy = f[..., 0:1], f[..., 1:2]
        w = torch.cat(((1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy), -1)
        return ix * ny + iy, w

    def distance(self, p: Tensor, goal: Tensor) -> Tensor:
        """Path length ``[...]`` from points ``p`` ``[..., 2]`` to goals ``goal`` ``[..., 2]``.

        Bilinear in both ends over their four surrounding grid points, each read as its
        nearest free cell plus its distance to that cell; at least ``|p - goal|``. Points the
        grid does not connect to the goal (a gap narrower than the grid resolves) read
        ``|p - goal|``.
        """
        straight = (p - goal).norm(dim=-1)
        kp, wp = self._corners(p)
        kg, wg = self._corners(goal)
        table = self.table[self.nearest[kg].unsqueeze(-1), self.nearest[kp].unsqueeze(-2)]
        ends = self.offset[kg].unsqueeze(-1) + self.offset[kp].unsqueeze(-2)
        total = ((table + ends) * wg.unsqueeze(-1) * wp.unsqueeze(-2)).sum((-2, -1))
        return torch.where(total.isfinite(), total.maximum(straight), straight)
