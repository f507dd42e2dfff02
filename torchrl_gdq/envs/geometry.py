"""Batched 2-D geometry: ray casting, point distances and a static scene container.

Every function here is a pure, broadcasting torch function: points and directions are tensors
whose last dimension is ``2`` (x, y); all other dimensions broadcast against each other, so one
call casts any number of rays against any number of shapes. Nothing loops in Python.

Ray semantics (shared by every ``ray_*`` function): a ray ``origin + t * direction`` with
``t >= 0`` returns the smallest ``t`` at which it touches the shape's *boundary*, or ``inf``
when it never does. With a unit ``direction``, ``t`` is a distance in metres.

* A grazing ray (tangent to a circle, through a corner or an end point, or running along an
  edge) touches the boundary, so it hits.
* A ray that starts on a boundary returns ``0``.
* A ray that starts inside a closed shape (circle, box) returns the distance to the boundary
  where it leaves the shape.
* A ray parallel to a segment never hits it, unless it runs along the segment's line, in which
  case it hits the segment's nearest point at or ahead of the origin.

The fast lidar (:mod:`torchrl_gdq.envs.lidar`) reproduces these answers for origins in free
space (outside every shape), which is where a robot's centre always is unless it has crashed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "StaticScene",
    "cross2",
    "point_box_signed_distance",
    "point_circle_signed_distance",
    "point_room_distance",
    "point_segment_distance",
    "ray_box_distance",
    "ray_circle_distance",
    "ray_room_distance",
    "ray_segment_distance",
    "rotate",
    "wrap_angle",
]

_INF = float("inf")


def cross2(a: Tensor, b: Tensor) -> Tensor:
    """z-component of the cross product of 2-D vectors (``a.x * b.y - a.y * b.x``)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def rotate(v: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotates vectors ``v`` (``[..., 2]``) by the angle whose cosine/sine are given."""
    x, y = v[..., 0], v[..., 1]
    return torch.stack((cos * x - sin * y, sin * x + cos * y), dim=-1)


def wrap_angle(a: Tensor) -> Tensor:
    """Wraps angles to ``[-pi, pi)``."""
    return torch.remainder(a + torch.pi, 2 * torch.pi) - torch.pi


def _inf_like(t: Tensor) -> Tensor:
    return torch.full_like(t, _INF)


# --------------------------------------------------------------------------------------------
# rays


def ray_segment_distance(origin: Tensor, direction: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Distance along rays to segments ``[a, b]`` (``inf`` on a miss).

    Args:
        origin, direction: ``[..., 2]`` ray origins and directions (unit directions give metres).
        a, b: ``[..., 2]`` segment end points (broadcast against the rays).
    """
    origin, direction, a, b = torch.broadcast_tensors(origin, direction, a, b)
    e = b - a
    w = a - origin
    denom = cross2(direction, e)
    parallel = denom == 0
    safe = torch.where(parallel, torch.ones_like(denom), denom)
    t = cross2(w, e) / safe
    u = cross2(w, direction) / safe
    hit = (~parallel) & (t >= 0) & (u >= 0) & (u <= 1)
    out = torch.where(hit, t, _inf_like(t))
    # collinear: the ray runs along the segment's line
    collinear = parallel & (cross2(w, direction) == 0)
    dd = _dot(direction, direction)
    dd = torch.where(dd == 0, torch.ones_like(dd), dd)
    ta = _dot(w, direction) / dd
    tb = _dot(b - origin, direction) / dd
    near, far = torch.minimum(ta, tb), torch.maximum(ta, tb)
    t_col = torch.where(far >= 0, near.clamp(min=0), _inf_like(near))
    return torch.where(collinear, t_col, out)


def ray_circle_distance(
    origin: Tensor, direction: Tensor, center: Tensor, radius: Tensor | float
) -> Tensor:
    """Distance along rays to circle boundaries (``inf`` on a miss; exit distance from inside)."""
    radius = torch.as_tensor(radius, dtype=origin.dtype, device=origin.device)
    w = center - origin
    aa = _dot(direction, direction)
    bb = _dot(w, direction)
    cc = _dot(w, w) - radius * radius
    disc = bb * bb - aa * cc
    root = disc.clamp(min=0).sqrt()
    aa_safe = torch.where(aa == 0, torch.ones_like(aa), aa)
    t1 = (bb - root) / aa_safe
    t2 = (bb + root) / aa_safe
    t = torch.where(t1 >= 0, t1, torch.where(t2 >= 0, t2, _inf_like(t1)))
    return torch.where((disc >= 0) & (aa > 0), t, _inf_like(t))


def ray_box_distance(
    origin: Tensor,
    direction: Tensor,
    center: Tensor,
    half_size: Tensor,
    angle: Tensor | float = 0.0,
) -> Tensor:
    """Distance along rays to the boundary of (rotated) boxes; ``angle`` in radians.

    Slab method in the box frame; a direction component that is exactly zero is handled
    without dividing by it (the ray is then inside that slab for all ``t`` or never).
    """
    angle = torch.as_tensor(angle, dtype=origin.dtype, device=origin.device)
    c, s = torch.cos(angle), torch.sin(angle)
    lo = rotate(origin - center, c, -s)
    ld = rotate(direction, c, -s)
    lo, ld, half_size = torch.broadcast_tensors(lo, ld, half_size)
    zero = ld == 0
    safe = torch.where(zero, torch.ones_like(ld), ld)
    t1 = (-half_size - lo) / safe
    t2 = (half_size - lo) / safe
    inside = lo.abs() <= half_size
    tmin = torch.where(zero, torch.where(inside, -_INF, _INF), torch.minimum(t1, t2))
    tmax = torch.where(zero, torch.where(inside, _INF, -_INF), torch.maximum(t1, t2))
    t_near = tmin.amax(-1)
    t_far = tmax.amin(-1)
    hit = (t_near <= t_far) & (t_far >= 0)
    t = torch.where(t_near >= 0, t_near, t_far)
    return torch.where(hit, t, _inf_like(t))


def ray_room_distance(origin: Tensor, direction: Tensor, bounds: Tensor) -> Tensor:
    """Distance along rays from inside an axis-aligned room to its walls.

    ``bounds`` is ``[xmin, ymin, xmax, ymax]``; the origin is assumed inside (or on) the room.
    """
    lo, hi = bounds[..., :2], bounds[..., 2:]
    zero = direction == 0
    safe = torch.where(zero, torch.ones_like(direction), direction)
    wall = torch.where(direction > 0, hi, lo)
    t = torch.where(zero, _INF, (wall - origin) / safe)
    return t.clamp(min=0).amin(-1)


# --------------------------------------------------------------------------------------------
# point distances (collision and clearance)


def point_segment_distance(p: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Euclidean distance from points to segments."""
    e = b - a
    ee = _dot(e, e)
    u = _dot(p - a, e) / torch.where(ee == 0, torch.ones_like(ee), ee)
    u = u.clamp(0, 1)
    q = a + u.unsqueeze(-1) * e
    return torch.linalg.vector_norm(p - q, dim=-1)


def point_circle_signed_distance(p: Tensor, center: Tensor, radius: Tensor | float) -> Tensor:
    """Signed distance from points to circles (negative inside)."""
    return torch.linalg.vector_norm(p - center, dim=-1) - radius


def point_box_signed_distance(
    p: Tensor, center: Tensor, half_size: Tensor, angle: Tensor | float = 0.0
) -> Tensor:
    """Signed distance from points to (rotated) boxes (negative inside)."""
    angle = torch.as_tensor(angle, dtype=p.dtype, device=p.device)
    c, s = torch.cos(angle), torch.sin(angle)
    q = rotate(p - center, c, -s).abs() - half_size
    outside = torch.linalg.vector_norm(q.clamp(min=0), dim=-1)
    inside = q.amax(-1).clamp(max=0)
    return outside + inside


def point_room_distance(p: Tensor, bounds: Tensor) -> Tensor:
    """Distance from points to the walls of an axis-aligned room (negative outside)."""
    lo, hi = bounds[..., :2], bounds[..., 2:]
    return torch.minimum(p - lo, hi - p).amin(-1)


# --------------------------------------------------------------------------------------------
# static scene


@dataclass
class StaticScene:
    """The static geometry of a map as tensors, ready for batched queries.

    Attributes:
        bounds: ``[4]`` room interior ``xmin, ymin, xmax, ymax`` (walls on its edges).
        seg_a, seg_b: ``[S, 2]`` thin segment end points.
        box_center, box_half: ``[Q, 2]`` boxes (wall pieces included); ``box_cos``,
            ``box_sin``: ``[Q]`` their rotation.
        circle_center: ``[C, 2]``, circle_radius: ``[C]``.
    """

    bounds: Tensor
    seg_a: Tensor
    seg_b: Tensor
    box_center: Tensor
    box_half: Tensor
    box_cos: Tensor
    box_sin: Tensor
    circle_center: Tensor
    circle_radius: Tensor

    @property
    def device(self) -> torch.device:
        return self.bounds.device

    @property
    def box_angle(self) -> Tensor:
        return torch.atan2(self.box_sin, self.box_cos)

    def to(self, device=None, dtype=None) -> StaticScene:
        return StaticScene(
            **{k: v.to(device=device, dtype=dtype) for k, v in self.__dict__.items()}
        )

    def clearance(self, points: Tensor) -> Tensor:
        """Signed distance from ``points`` (``[..., 2]``) to the nearest static geometry.

        Includes the room walls; negative inside an obstacle or outside the room.
        """
        d = point_room_distance(points, self.bounds)
        p = points.unsqueeze(-2)
        if self.seg_a.shape[0]:
            d = torch.minimum(d, point_segment_distance(p, self.seg_a, self.seg_b).amin(-1))
        if self.box_center.shape[0]:
            q = rotate(p - self.box_center, self.box_cos, -self.box_sin).abs() - self.box_half
            sd = torch.linalg.vector_norm(q.clamp(min=0), dim=-1) + q.amax(-1).clamp(max=0)
            d = torch.minimum(d, sd.amin(-1))
        if self.circle_center.shape[0]:
            sd = point_circle_signed_distance(p, self.circle_center, self.circle_radius)
            d = torch.minimum(d, sd.amin(-1))
        return d

    def segment_clearance(self, a: Tensor, b: Tensor, samples: int) -> Tensor:
        """``[...]``: the least :meth:`clearance` at ``samples`` evenly spaced points of the
        segments from ``a`` to ``b`` (``[..., 2]``), both ends included."""
        t = torch.linspace(0, 1, samples, dtype=a.dtype, device=a.device).unsqueeze(-1)
        points = a.unsqueeze(-2) + t * (b - a).unsqueeze(-2)  # [..., samples, 2]
        return self.clearance(points).amin(-1)

    def ray_distance(self, origin: Tensor, direction: Tensor) -> Tensor:
        """Reference (not optimised) distance along rays to the nearest static boundary."""
        t = ray_room_distance(origin, direction, self.bounds)
        o, d = origin.unsqueeze(-2), direction.unsqueeze(-2)
        if self.seg_a.shape[0]:
            t = torch.minimum(t, ray_segment_distance(o, d, self.seg_a, self.seg_b).amin(-1))
        if self.box_center.shape[0]:
            tb = ray_box_distance(o, d, self.box_center, self.box_half, self.box_angle)
            t = torch.minimum(t, tb.amin(-1))
        if self.circle_center.shape[0]:
            tc = ray_circle_distance(o, d, self.circle_center, self.circle_radius)
            t = torch.minimum(t, tc.amin(-1))
        return t
