"""The robots' 2-D lidar: a fast batched scan, and the codec that turns ranges into observations.

The sensor is a Turtlebot3's LDS as the navigation env uses it (``N_RAYS`` rays over ``FOV_DEG``,
ranges clipped to ``[MIN_RANGE, MAX_RANGE]``); :func:`encode_lidar` / :func:`decode_lidar` map
clipped ranges to the observation's lidar entries and back (``LIDAR_ENCODINGS``).

:class:`Lidar` casts all rays of all robots of all envs in one pass.

The scan is computed in each robot's own frame, in *inverse distance* form, with float
arithmetic only (no boolean masks, no ``torch.where``: on CPU both cost 10-30x an arithmetic
op), over chunks of environments small enough to stay in cache.

For a ray of unit direction ``d`` from the robot centre (the origin of its frame):

* a segment with end points ``p, q`` (robot frame) is hit at ``1/t = cross(d, q - p) / cross(p, q)``
  when ``d`` lies in the cone spanned by ``p`` and ``q`` (``cross(p, d) >= 0`` and
  ``cross(d, q) >= 0`` once ``p, q`` are ordered counter-clockwise). All three quantities are
  linear in ``(cos phi, sin phi)`` of the ray angle, so one small matmul gives them for every ray.
  A hit scores ``1/t``, a miss a negative number (``BIG * min(cone tests)``), and the nearest hit
  is the largest score.
* boxes contribute only their two faces that look at the robot (the other two can never be hit
  first from outside), so a box costs two segments;
* a circle of centre ``c`` and radius ``R`` is hit at ``1/t = (b + sqrt(R^2 - h^2)) / c2`` with
  ``b = d . c``, ``h = cross(d, c)`` and ``c2 = |c|^2 - R^2`` when ``h^2 <= R^2``; a robot sees
  the other robots of its room, not itself, and not a circle it overlaps (``c2 < 0`` gives a
  negative score);
* the room walls are hit at ``1/t = (d . n) / h`` (outward normal ``n``, distance ``h``).

The answers equal :mod:`torchrl_gdq.envs.geometry`'s exact ray functions for a robot centre in
free space; in a collision state (centre inside an obstacle or another robot) the scan is
still finite but not meaningful. ``tests/test_geometry.py`` checks the scan against a loop-based
float64 reference.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from torchrl_gdq.envs.geometry import StaticScene

__all__ = [
    "FOV_DEG",
    "LIDAR_ENCODINGS",
    "MAX_RANGE",
    "MIN_RANGE",
    "N_RAYS",
    "Lidar",
    "decode_lidar",
    "encode_lidar",
    "lidar_angles",
]

N_RAYS = 33
FOV_DEG = 240.0
MIN_RANGE = 0.12
MAX_RANGE = 3.5
# name -> (clipped ranges -> observation, observation -> ranges); see encode_lidar
_LIDAR_CODECS = {
    "range": (lambda r: r.mul_(1.0 / MAX_RANGE), lambda v: v * MAX_RANGE),
    "inverse": (lambda r: MIN_RANGE / r, lambda v: MIN_RANGE / v),
    "log": (
        lambda r: r.div_(MIN_RANGE).log_().div_(math.log(MAX_RANGE / MIN_RANGE)),
        lambda v: MIN_RANGE * torch.exp(v * math.log(MAX_RANGE / MIN_RANGE)),
    ),
}
LIDAR_ENCODINGS = tuple(_LIDAR_CODECS)


def _lidar_codec(encoding: str):
    if encoding not in _LIDAR_CODECS:
        raise ValueError(f"lidar encoding {encoding!r} is not one of {LIDAR_ENCODINGS}")
    return _LIDAR_CODECS[encoding]


def encode_lidar(ranges: Tensor, encoding: str = "inverse") -> Tensor:
    """The lidar part of an observation from ranges in metres (any shape), clipped to the sensor.

    ``"inverse"`` (the navigation env's default): ``0.12 / r`` in ``[0.034, 1]``, 1 at the
    sensor's minimum range, so the centimetres next to an obstacle span most of the input;
    ``"range"``: ``r / 3.5`` in ``[0.034, 1]``; ``"log"``: ``log(r / 0.12) / log(3.5 / 0.12)``
    in ``[0, 1]``.

    Examples:
        >>> r = torch.tensor([0.05, 0.24, 3.5, 9.0])
        >>> encode_lidar(r, "inverse")
        tensor([1.0000, 0.5000, 0.0343, 0.0343])
    """
    return _lidar_codec(encoding)[0](ranges.clamp(MIN_RANGE, MAX_RANGE))


def decode_lidar(values: Tensor, encoding: str = "inverse") -> Tensor:
    """The clipped ranges (m) that :func:`encode_lidar` turned into ``values``.

    Examples:
        >>> r = torch.tensor([0.12, 1.0, 3.5])
        >>> torch.allclose(decode_lidar(encode_lidar(r, "log"), "log"), r)
        True
    """
    return _lidar_codec(encoding)[1](values)


_BIG = 1e15
_SQRT_BIG = math.sqrt(_BIG)
_TINY = 1e-12


def lidar_angles(n_rays: int = 33, fov_deg: float = 240.0) -> Tensor:
    """Ray angles in radians relative to the heading, from ``+fov/2`` (left) to ``-fov/2``.

    Example:
        >>> a = lidar_angles()  # 33 rays, 7.5 degrees apart
        >>> a.shape, round(float(a[0].rad2deg()), 1), round(float((a[0] - a[1]).rad2deg()), 1)
        (torch.Size([33]), 120.0, 7.5)
    """
    half = math.radians(fov_deg) / 2
    if n_rays == 1:
        return torch.zeros(1, dtype=torch.float64)
    return torch.linspace(half, -half, n_rays, dtype=torch.float64)


def _signed_clamp(x: Tensor, tiny: float) -> Tensor:
    """``x`` moved away from zero to at least ``tiny`` in magnitude, keeping its sign."""
    return torch.copysign(x.abs().clamp_(min=tiny), x)


class Lidar:
    """Casts ``len(angles)`` rays per robot against a static scene and the other robots.

    Args:
        scene: the map's static geometry (on the device the scans run on).
        angles: ``[K]`` ray angles (radians, relative to the heading).
        robot_radius: radius of the robots as seen by the others' lidars.
        max_range: rays that hit nothing (or hit beyond it) return ``max_range``.
        chunk_elems: work-set size per chunk of robots (floats); ``None`` picks a
            cache-sized chunk on CPU and no chunking on CUDA.
        compile: run full-batch scans through ``torch.compile`` (one fused kernel instead of
            about 30 torch ops per chunk: 2-3x faster on CPU; the first scan of each batch shape
            compiles for 10-30 s and needs a C++ compiler). Scans of other shapes stay eager.
    """

    def __init__(
        self,
        scene: StaticScene,
        angles: Tensor,
        robot_radius: float,
        max_range: float,
        chunk_elems: int | None = None,
        compile: bool = False,
    ):
        self.scene = scene
        dev = scene.device
        dtype = scene.bounds.dtype
        self.angles = angles.to(device=dev, dtype=dtype)
        a64 = angles.to(torch.float64)
        self.basis = torch.stack((a64.cos(), a64.sin())).to(device=dev, dtype=dtype)  # [2,K]
        self.robot_radius = float(robot_radius)
        self.max_range = float(max_range)
        self.n_rays = int(angles.numel())
        if chunk_elems is None:
            chunk_elems = 2**20 if dev.type == "cpu" else 2**28
        self.chunk_elems = int(chunk_elems)
        # robots whose per-segment set-up (robot-frame geometry) is computed at once: enough to
        # amortise torch's per-op cost, small enough to stay in cache on CPU
        self.setup_rows = 8192 if dev.type == "cpu" else 2**22
        self._buffers: dict[str, Tensor] = {}
        self._other_idx: dict[tuple[int, str], Tensor] = {}
        s = scene
        self._n_seg = int(s.seg_a.shape[0]) + 2 * int(s.box_center.shape[0])
        self._n_circ = int(s.circle_center.shape[0])
        self._circ_r2 = s.circle_radius * s.circle_radius
        f = dict(device=dev, dtype=dtype)
        self._big = torch.tensor(_BIG, **f)
        # room walls xmax, xmin, ymax, ymin: distance h = offset + p @ gain; signs of R^T n
        x0, y0, x1, y1 = s.bounds.unbind()
        self._wall_offset = torch.stack((x1, -x0, y1, -y0)).unsqueeze(0)
        self._wall_gain = torch.tensor([[-1.0, 1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.0]], **f)
        self._wall_sign = torch.tensor([1.0, -1.0], **f).view(1, 1, 2, 1)
        # thin segments as [S, 2 ends, 2]; boxes: centres, axes, half-axis vectors
        self._seg_ab = torch.stack((s.seg_a, s.seg_b), 1) if s.seg_a.shape[0] else None
        if s.box_center.shape[0]:
            xa = torch.stack((s.box_cos, s.box_sin), -1)
            ya = torch.stack((-s.box_sin, s.box_cos), -1)
            u = xa * s.box_half[:, :1]
            v = ya * s.box_half[:, 1:]
            self._box_c = s.box_center
            self._box_axes = torch.stack((xa, ya), 1)  # [Q,2,2]
            self._box_uv = torch.stack((u, v), 1)  # offset of the x-face / y-face centre
            self._box_vu = torch.stack((v, u), 1)  # half extent along that face
        else:
            self._box_c = None
        self.compile = bool(compile)
        self._compiled = None
        self._compiled_shapes: set[tuple[int, int]] = set()
        self.max_compiled_shapes = 1

    def rows_per_chunk(self, n_robots: int) -> int:
        """Robots per chunk of the ray-expanded work (about ``chunk_elems`` floats each)."""
        per_robot = self.n_rays * (3 * self._n_seg + 3 * (self._n_circ + n_robots - 1))
        return max(1, self.chunk_elems // max(per_robot, 1))

    def scan(self, pos: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        """Ranges ``[B, N, K]`` for robots at ``pos`` ``[B, N, 2]`` with heading cos/sin ``[B, N]``."""
        B, N = pos.shape[:2]
        M = B * N
        others = pos[:, self._others(N, pos.device)].reshape(M, N - 1, 2)  # the other robots
        if self.compile and self._use_compiled(B, N):
            try:
                return self._compiled(pos, cos, sin, others)
            except Exception as err:  # no C++ compiler, an inductor failure: stay eager
                warnings.warn(
                    f"Lidar: torch.compile failed ({type(err).__name__}: {err}); using the eager scan",
                    stacklevel=2,
                )
                self.compile = False
        return self.scan_rows(pos.reshape(M, 2), cos.reshape(M), sin.reshape(M), others).view(
            B, N, self.n_rays
        )

    def scan_robots(
        self, pos: Tensor, cos: Tensor, sin: Tensor, env: Tensor, robot: Tensor
    ) -> Tensor:
        """Ranges ``[P, K]`` of the robots ``(env[p], robot[p])`` only (the other robots of
        their rooms are still seen); ``pos`` ``[B, N, 2]``, ``cos`` / ``sin`` ``[B, N]``."""
        N = pos.shape[1]
        others = pos[env.unsqueeze(-1), self._others(N, pos.device)[robot]]  # [P,N-1,2]
        return self.scan_rows(pos[env, robot], cos[env, robot], sin[env, robot], others)

    def scan_rows(self, p: Tensor, cos: Tensor, sin: Tensor, others: Tensor) -> Tensor:
        """Ranges ``[M, K]`` for ``M`` robots at ``p`` ``[M, 2]`` (heading cos/sin ``[M]``) that
        also see the robots at ``others`` ``[M, R, 2]``; eager, in cache-sized chunks."""
        M = p.shape[0]
        step = max(1, self.setup_rows)
        if step >= M:
            return self._scan(p, cos, sin, others)
        out = torch.empty(M, self.n_rays, dtype=p.dtype, device=p.device)
        for m0 in range(0, M, step):
            m1 = min(M, m0 + step)
            out[m0:m1] = self._scan(p[m0:m1], cos[m0:m1], sin[m0:m1], others[m0:m1])
        return out

    def _use_compiled(self, B: int, N: int) -> bool:
        """Compiles for the first batch shape seen (the env's full batch, observed at its
        first reset); other shapes (partial refreshes) run eagerly instead of recompiling."""
        if (B, N) not in self._compiled_shapes:
            if len(self._compiled_shapes) >= self.max_compiled_shapes:
                return False
            self._compiled_shapes.add((B, N))
        if self._compiled is None:
            self._compiled = torch.compile(self.dense_scan, dynamic=False)
        return True

    def dense_scan(
        self, pos: Tensor, cos: Tensor, sin: Tensor, others: Tensor | None = None
    ) -> Tensor:
        """The scan as one expression graph without chunks or scratch buffers (what
        ``compile=True`` compiles; eager, it materialises every intermediate at once).
        ``others`` ``[B*N, N-1, 2]``: each robot's other robots (computed when ``None``)."""
        B, N = pos.shape[:2]
        M = B * N
        D = self.basis
        c = cos.reshape(M, 1)
        sn = sin.reshape(M, 1)
        p = pos.reshape(M, 1, 2)
        best = self._room(p, c, sn)
        if self._n_seg:
            w = self._segment_weights(p, c, sn)  # [M,3,S,2]
            o = w[..., 0:1] * D[0] + w[..., 1:2] * D[1]  # [M,3,S,K]
            score = torch.minimum(o[:, 0], torch.minimum(o[:, 1], o[:, 2])).amax(1)
            best = torch.maximum(best, score)
        if others is None:
            others = pos[:, self._others(N, pos.device)].reshape(M, N - 1, 2)
        w, inv_c2, r2 = self._circle_weights(others, p, c, sn)
        if w.shape[2]:
            o = w[..., 0:1] * D[0] + w[..., 1:2] * D[1]  # [M,2,C,K], scaled by sqrt(BIG)
            b, h = o[:, 0], o[:, 1]
            pen = r2 - h * h
            inv = (pen.clamp(min=1e-30).sqrt() + b) * inv_c2
            best = torch.maximum(best, torch.minimum(inv, pen).amax(1))
        return best.reciprocal().view(B, N, self.n_rays)

    def _scan(self, p: Tensor, cos: Tensor, sin: Tensor, others: Tensor) -> Tensor:
        M = p.shape[0]
        N = others.shape[1] + 1
        D = self.basis
        c = cos.reshape(M, 1)
        sn = sin.reshape(M, 1)
        p = p.reshape(M, 1, 2)
        best = self._room(p, c, sn)  # [M,K] inverse distances
        w_seg = self._segment_weights(p, c, sn) if self._n_seg else None  # [M,3,S,2]
        w_circ, inv_c2, r2 = self._circle_weights(others, p, c, sn)  # [M,2,C,2], [M,C,1], [C,1]
        step = self.rows_per_chunk(N)
        S = w_seg.shape[2] if w_seg is not None else 0
        C = w_circ.shape[2]
        K = self.n_rays
        seg_buf = self._buffer("seg", min(step, M) * 3 * S * K, p)
        circ_buf = self._buffer("circ", min(step, M) * 2 * C * K, p)
        pen_buf = self._buffer("pen", min(step, M) * C * K, p)
        for m0 in range(0, M, step):
            m1 = min(M, m0 + step)
            rows = m1 - m0
            view = best[m0:m1]
            if S:
                o = seg_buf[: rows * 3 * S * K].view(rows * 3 * S, K)
                torch.mm(w_seg[m0:m1].view(-1, 2), D, out=o)
                o = o.view(rows, 3, S, K)
                cone = torch.minimum(o[:, 1], o[:, 2], out=o[:, 1])
                score = torch.minimum(o[:, 0], cone, out=o[:, 0])
                torch.maximum(view, score.amax(1), out=view)
            if not C:
                continue
            o = circ_buf[: rows * 2 * C * K].view(rows * 2 * C, K)
            torch.mm(w_circ[m0:m1].view(-1, 2), D, out=o)
            o = o.view(rows, 2, C, K)
            b, h = o[:, 0], o[:, 1]  # both scaled by sqrt(BIG)
            pen = torch.addcmul(r2, h, h, value=-1.0, out=pen_buf[: rows * C * K].view(rows, C, K))
            # pen = BIG (R^2 - h^2): negative (a miss) or >= 1/t; sqrt(0) takes a slow path on
            # CPU, so clamp to a tiny positive value; h's memory is free again
            inv = torch.clamp(pen, min=1e-30, out=h).sqrt_().add_(b).mul_(inv_c2[m0:m1])
            score = torch.minimum(inv, pen, out=inv)
            torch.maximum(view, score.amax(1), out=view)
        return best.reciprocal_()

    def _buffer(self, name: str, numel: int, like: Tensor) -> Tensor:
        """A scratch buffer kept between calls (fresh large allocations page-fault on CPU)."""
        buf = self._buffers.get(name)
        if (
            buf is None
            or buf.numel() < numel
            or buf.dtype != like.dtype
            or buf.device != like.device
        ):
            buf = torch.empty(numel, dtype=like.dtype, device=like.device)
            self._buffers[name] = buf
        return buf

    # ----------------------------------------------------------------------------------------
    def _room(self, p: Tensor, c: Tensor, sn: Tensor) -> Tensor:
        """Inverse distance to the room walls ``[M, K]``, floored at ``1 / max_range``.

        Wall ``j`` with outward normal ``n_j`` at distance ``h_j`` is hit at
        ``1/t = (d . n_j) / h_j``: linear in the robot-frame ray ``(cos phi, sin phi)`` with
        coefficients ``R^T n_j / h_j``; the nearest wall has the largest value.
        """
        M = p.shape[0]
        # distances to the walls xmax, xmin, ymax, ymin (clamped: a robot is never on a wall)
        h = (
            torch.addmm(self._wall_offset, p.view(M, 2), self._wall_gain)
            .clamp_(min=_TINY)
            .reciprocal_()
        )
        cs = torch.cat((c, -sn, sn, c), 1).view(M, 2, 1, 2)  # R^T (1, 0) and R^T (0, 1)
        w = (cs * self._wall_sign).mul_(h.view(M, 2, 2, 1))  # [M, axis, +/-, 2]
        best = torch.mm(w.view(M * 4, 2), self.basis).view(M, 4, -1).amax(1)
        return best.clamp_(min=1.0 / self.max_range)

    def _segment_weights(self, p: Tensor, c: Tensor, sn: Tensor) -> Tensor:
        """Per robot and segment, the coefficients on ``(cos phi, sin phi)`` of the inverse
        distance and of the two cone tests: ``[M, 3, S, 2]``."""
        M = p.shape[0]
        parts = []
        if self._seg_ab is not None:
            parts.append(self._seg_ab - p.unsqueeze(1))  # [M,S,2,2] end points, robot-relative
        if self._box_c is not None:
            rel = self._box_c - p  # [M,Q,2] box centres, robot-relative
            # keep the two faces that look at the robot: side = -sign(rel . axis)
            side = -torch.sign((rel.unsqueeze(2) * self._box_axes).sum(-1))  # [M,Q,2]
            mid = rel.unsqueeze(2) + side.unsqueeze(-1) * self._box_uv  # face centres [M,Q,2,2]
            parts.append(torch.stack((mid - self._box_vu, mid + self._box_vu), 3).view(M, -1, 2, 2))
        ends = torch.cat(parts, 1) if len(parts) > 1 else parts[0]  # [M,S,2,2] world axes
        # into the robot frame: x' = c x + s y, y' = c y - s x
        cc, ss = c.view(M, 1, 1), sn.view(M, 1, 1)
        ex, ey = ends[..., 0], ends[..., 1]
        fx = ex * cc + ey * ss
        fy = ey * cc - ex * ss
        ax, qx = fx[..., 0], fx[..., 1]
        ay, qy = fy[..., 0], fy[..., 1]
        crs = ax * qy - ay * qx
        sg = torch.copysign(self._big, crs)
        inv_crs = _signed_clamp(crs, _TINY).reciprocal_()
        # 1/t = cross(d, q - p) / cross(p, q); cone: cross(p, d) >= 0 and cross(d, q) >= 0
        w = torch.stack(
            ((qy - ay) * inv_crs, (ax - qx) * inv_crs, -sg * ay, sg * ax, sg * qy, -sg * qx), dim=-1
        )  # [M,S,6]
        return w.view(M, -1, 3, 2).transpose(1, 2).contiguous()  # [M,3,S,2]

    def _circle_weights(self, others: Tensor, p: Tensor, c: Tensor, sn: Tensor):
        """Coefficients of ``b = d . c`` and ``h = cross(d, c)`` per robot and circle
        (static circles, then the other robots ``others`` ``[M, R, 2]``), both scaled by
        ``sqrt(BIG)``: ``[M, 2, C, 2]``; ``1 / (c2 sqrt(BIG))`` ``[M, C, 1]``; ``BIG R^2``
        ``[C, 1]``. Then ``BIG (R^2 - h^2) = BIG R^2 - h'^2`` is the hit test scaled for the
        miss penalty, and ``(sqrt(that) + b') / (c2 sqrt(BIG))`` the inverse distance."""
        s = self.scene
        M, R = others.shape[:2]
        centers = (
            torch.cat((s.circle_center.expand(M, -1, 2), others), 1) if self._n_circ else others
        )
        rel = self._to_frame(centers - p, c, sn)  # [M,C,2]
        r2 = self._circ_r2.new_full((R,), self.robot_radius**2)
        if self._n_circ:
            r2 = torch.cat((self._circ_r2, r2))
        c2 = (rel * rel).sum(-1) - r2
        inv_c2 = _signed_clamp(c2, _TINY).reciprocal_().mul_(1 / _SQRT_BIG).unsqueeze(-1)
        rel = rel * _SQRT_BIG
        rx, ry = rel[..., 0], rel[..., 1]
        w = torch.stack((torch.stack((rx, ry), -1), torch.stack((ry, -rx), -1)), 1)  # [M,2,C,2]
        return w, inv_c2, (r2 * _BIG).unsqueeze(-1)

    def _others(self, N: int, device) -> Tensor:
        """``[N, N-1]``: for each robot, the indices of the other robots."""
        key = (N, str(device))
        if key not in self._other_idx:
            idx = torch.arange(N, device=device)
            self._other_idx[key] = idx.expand(N, N)[
                ~torch.eye(N, dtype=torch.bool, device=device)
            ].view(N, N - 1)
        return self._other_idx[key]

    @staticmethod
    def _to_frame(rel: Tensor, c: Tensor, s: Tensor) -> Tensor:
        """World-frame offsets ``[M, X, 2]`` into the robot frames (cos/sin ``[M, 1]``)."""
        x, y = rel[..., 0], rel[..., 1]
        return torch.stack((c * x + s * y, c * y - s * x), dim=-1)
