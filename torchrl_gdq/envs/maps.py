"""Maps as data: a walled room with boxes, wall pieces, circles, thin segments and start slots.

A map is a plain, immutable value (:class:`Map`); ``Map.from_dict`` / ``Map.from_file`` read
one from a dict or a JSON / YAML file, ``Map.get("train")`` returns a built-in layout, and
:meth:`Map.validate` refuses a map that a navigation env cannot use, with a message naming the
offending element (``"boxes[2]"``, ``"starts[5]"``, ...).

The module is one concept, the map as a value: its elements, its reading and writing, its
checks and the built-in layouts; its static geometry for ray casts is :mod:`.geometry`.

Dict / file format (lengths in metres, angles in degrees)::

    name: my_room
    bounds: [-2.35, -2.35, 2.35, 2.35]        # room interior xmin, ymin, xmax, ymax (walls on its edges)
    walls:                                     # wall pieces: a thick segment from a to b
      - {a: [0.8, 2.35], b: [0.8, 1.45], thickness: 0.1}
    boxes:                                     # rectangles, rotated by angle about their centre
      - {center: [0, 0], size: [0.6, 0.6], angle: 0}
    circles:
      - {center: [1.0, -0.9], radius: 0.2}
    segments:                                  # zero-thickness line obstacles
      - {a: [-1, 0], b: [-0.5, 0]}
    starts:                                    # start slots: [x, y] (random heading) or [x, y, heading]
      - [-2.0, -2.0]
      - [2.0, 2.0, -135]
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from torchrl_gdq.envs.geometry import StaticScene

__all__ = ["Box", "Circle", "Map", "MapError", "Segment", "Start", "Wall"]

ROBOT_RADIUS = 0.105
_EPS = 1e-9
# Input limits: what a map may hold, and how much work its validation may take.
MAX_ELEMENTS = 1_000  # walls + boxes + circles + segments
MAX_STARTS = 1_000
MAX_GRID_POINTS = 1_000_000  # goal-room grid points, 5 cm apart (a 50 m x 50 m room)
MAX_CHECK_PAIRS = 20_000_000  # grid points x elements distances computed by validate()
_CHUNK_PAIRS = 1 << 20  # point-element distances held in memory at once (float64)


class MapError(ValueError):
    """A map that cannot be used; the message names the offending element.

    Example:
        >>> bad = Map.get("train").to_dict()
        >>> bad["starts"] = bad["starts"][:1]
        >>> try:
        ...     Map.from_dict(bad).validate(n_robots=4)
        ... except MapError as err:
        ...     print("start" in str(err))
        True
    """


@dataclass(frozen=True)
class Wall:
    """A wall piece: a box of ``thickness`` around the segment from ``a`` to ``b``."""

    a: tuple[float, float]
    b: tuple[float, float]
    thickness: float = 0.1

    def as_box(self) -> Box:
        (ax, ay), (bx, by) = self.a, self.b
        length = math.hypot(bx - ax, by - ay)
        angle = math.degrees(math.atan2(by - ay, bx - ax))
        return Box(((ax + bx) / 2, (ay + by) / 2), (length, self.thickness), angle)


@dataclass(frozen=True)
class Box:
    """A rectangle of ``size`` (width along its own x, height) rotated by ``angle`` degrees."""

    center: tuple[float, float]
    size: tuple[float, float]
    angle: float = 0.0

    def corners(self) -> list[tuple[float, float]]:
        c, s = math.cos(math.radians(self.angle)), math.sin(math.radians(self.angle))
        hx, hy = self.size[0] / 2, self.size[1] / 2
        out = []
        for ex, ey in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)):
            out.append((self.center[0] + c * ex - s * ey, self.center[1] + s * ex + c * ey))
        return out


@dataclass(frozen=True)
class Circle:
    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Segment:
    a: tuple[float, float]
    b: tuple[float, float]


@dataclass(frozen=True)
class Start:
    """A start slot; ``heading`` in degrees, ``None`` for a uniformly random heading."""

    x: float
    y: float
    heading: float | None = None


@dataclass(frozen=True)
class Map:
    """A rectangular walled room with static obstacles and robot start slots.

    Use :meth:`from_dict`, :meth:`from_file` or :meth:`get`; :meth:`validate` checks it.

    Example:
        >>> m = Map.get("test")
        >>> m.name, len(m.starts) >= 8
        ('test', True)
        >>> again = Map.from_dict(m.to_dict())  # a map is data: dict / JSON / YAML round trip
        >>> again.to_dict() == m.to_dict()
        True
    """

    name: str
    bounds: tuple[float, float, float, float]
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    circles: tuple[Circle, ...] = ()
    segments: tuple[Segment, ...] = ()
    starts: tuple[Start, ...] = ()
    _checked: dict = field(default_factory=dict, compare=False, repr=False, hash=False)

    # ------------------------------------------------------------------------------ geometry
    @property
    def width(self) -> float:
        return self.bounds[2] - self.bounds[0]

    @property
    def height(self) -> float:
        return self.bounds[3] - self.bounds[1]

    @property
    def diagonal(self) -> float:
        return math.hypot(self.width, self.height)

    def all_boxes(self) -> list[Box]:
        """Wall pieces (as boxes) then boxes, in the order the scene stores them."""
        return [w.as_box() for w in self.walls] + list(self.boxes)

    def element_names(self) -> list[str]:
        """Names of the static elements, in the order :meth:`element_clearances` returns them."""
        names = ["the room walls"]
        names += [f"walls[{i}]" for i in range(len(self.walls))]
        names += [f"boxes[{i}]" for i in range(len(self.boxes))]
        names += [f"circles[{i}]" for i in range(len(self.circles))]
        names += [f"segments[{i}]" for i in range(len(self.segments))]
        return names

    def scene(
        self, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
    ) -> StaticScene:
        """The map's static geometry as tensors (angles converted in float64 first)."""
        f64 = torch.float64
        boxes = self.all_boxes()

        def t(x, shape):
            return torch.tensor(x, dtype=f64).reshape(shape)

        ang = t([math.radians(b.angle) for b in boxes], (-1,))
        scene = StaticScene(
            bounds=t(list(self.bounds), (4,)),
            seg_a=t([s.a for s in self.segments], (-1, 2)),
            seg_b=t([s.b for s in self.segments], (-1, 2)),
            box_center=t([b.center for b in boxes], (-1, 2)),
            box_half=t([(b.size[0] / 2, b.size[1] / 2) for b in boxes], (-1, 2)),
            box_cos=ang.cos(),
            box_sin=ang.sin(),
            circle_center=t([c.center for c in self.circles], (-1, 2)),
            circle_radius=t([c.radius for c in self.circles], (-1,)),
        )
        return scene.to(device=torch.device(device), dtype=dtype)

    def element_clearances(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance ``[P, E]`` from points ``[P, 2]`` to each static element (float64)."""
        from torchrl_gdq.envs.geometry import (
            point_box_signed_distance,
            point_circle_signed_distance,
            point_room_distance,
            point_segment_distance,
        )

        s = self.scene(dtype=torch.float64)
        p = points.to(torch.float64)
        cols = [point_room_distance(p, s.bounds).unsqueeze(-1)]
        pe = p.unsqueeze(-2)
        if s.box_center.shape[0]:
            cols.append(point_box_signed_distance(pe, s.box_center, s.box_half, s.box_angle))
        if s.circle_center.shape[0]:
            cols.append(point_circle_signed_distance(pe, s.circle_center, s.circle_radius))
        if s.seg_a.shape[0]:
            cols.append(point_segment_distance(pe, s.seg_a, s.seg_b))
        return torch.cat(cols, -1)

    # ------------------------------------------------------------------------------ io
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], name: str | None = None) -> Map:
        """Builds (and validates the shapes of) a map from a plain dict; see the module doc."""
        if not isinstance(data, Mapping):
            raise MapError(f"a map must be a mapping, got {type(data).__name__}")
        allowed = {"name", "bounds", "walls", "boxes", "circles", "segments", "starts"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise MapError(f"unknown map key(s) {unknown}; allowed: {sorted(allowed)}")
        if "bounds" not in data:
            raise MapError("a map needs 'bounds': [xmin, ymin, xmax, ymax]")
        name = str(data.get("name", name or "custom"))
        bounds = tuple(_vec(data["bounds"], 4, "bounds"))

        def items(key):
            value = data.get(key, None) or []
            if not isinstance(value, Sequence) or isinstance(value, str | bytes):
                raise MapError(f"'{key}' must be a list, got {type(value).__name__}")
            limit = MAX_STARTS if key == "starts" else MAX_ELEMENTS
            if len(value) > limit:
                raise MapError(f"'{key}' has {len(value)} entries: at most {limit} are allowed")
            return list(enumerate(value))

        walls = tuple(
            Wall(
                _vec(_field(w, "a", f"walls[{i}]"), 2, f"walls[{i}].a"),
                _vec(_field(w, "b", f"walls[{i}]"), 2, f"walls[{i}].b"),
                _num(w.get("thickness", 0.1), f"walls[{i}].thickness"),
            )
            for i, w in items("walls")
            if _keys(w, {"a", "b", "thickness"}, f"walls[{i}]")
        )
        boxes = tuple(
            Box(
                _vec(_field(b, "center", f"boxes[{i}]"), 2, f"boxes[{i}].center"),
                _vec(_field(b, "size", f"boxes[{i}]"), 2, f"boxes[{i}].size"),
                _num(b.get("angle", 0.0), f"boxes[{i}].angle"),
            )
            for i, b in items("boxes")
            if _keys(b, {"center", "size", "angle"}, f"boxes[{i}]")
        )
        circles = tuple(
            Circle(
                _vec(_field(c, "center", f"circles[{i}]"), 2, f"circles[{i}].center"),
                _num(_field(c, "radius", f"circles[{i}]"), f"circles[{i}].radius"),
            )
            for i, c in items("circles")
            if _keys(c, {"center", "radius"}, f"circles[{i}]")
        )
        segments = tuple(
            Segment(
                _vec(_field(s, "a", f"segments[{i}]"), 2, f"segments[{i}].a"),
                _vec(_field(s, "b", f"segments[{i}]"), 2, f"segments[{i}].b"),
            )
            for i, s in items("segments")
            if _keys(s, {"a", "b"}, f"segments[{i}]")
        )
        starts = tuple(_start(s, f"starts[{i}]") for i, s in items("starts"))
        m = cls(name, bounds, walls, boxes, circles, segments, starts)
        m.validate()
        return m

    def to_dict(self) -> dict[str, Any]:
        """The map as a plain dict (the inverse of :meth:`from_dict`)."""
        return {
            "name": self.name,
            "bounds": list(self.bounds),
            "walls": [
                {"a": list(w.a), "b": list(w.b), "thickness": w.thickness} for w in self.walls
            ],
            "boxes": [
                {"center": list(b.center), "size": list(b.size), "angle": b.angle}
                for b in self.boxes
            ],
            "circles": [{"center": list(c.center), "radius": c.radius} for c in self.circles],
            "segments": [{"a": list(s.a), "b": list(s.b)} for s in self.segments],
            "starts": [
                [s.x, s.y] if s.heading is None else [s.x, s.y, s.heading] for s in self.starts
            ],
        }

    @classmethod
    def from_file(cls, path: str | Path) -> Map:
        """Reads a map from a ``.json``, ``.yaml`` or ``.yml`` file (YAML via ``safe_load``)."""
        import yaml

        path = Path(path)
        if path.suffix.lower() not in (".json", ".yaml", ".yml"):
            raise MapError(
                f"{path}: unknown map file type {path.suffix!r} (use .json, .yaml or .yml)"
            )
        try:
            text = path.read_text()
            if path.suffix.lower() == ".json":
                data = json.loads(text)
            else:
                data = yaml.safe_load(text)
        except FileNotFoundError:
            raise MapError(f"map file {path} does not exist") from None
        except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError) as err:
            detail = " ".join(str(err).split())
            raise MapError(
                f"map file {path} cannot be read as {path.suffix[1:].upper()} (python tags are "
                f"refused): {detail}"
            ) from None
        return cls.from_dict(data, name=path.stem)

    @classmethod
    def get(cls, name: str) -> Map:
        """A built-in map: ``"train"`` (boxes and wall stubs) or ``"test"`` (pillars and posts)."""
        if name not in BUILTIN_MAPS:
            raise MapError(f"unknown built-in map {name!r}; built-in maps: {sorted(BUILTIN_MAPS)}")
        if name not in _BUILTIN_CACHE:  # maps are immutable: build (and check) each once
            _BUILTIN_CACHE[name] = cls.from_dict(BUILTIN_MAPS[name])
        return _BUILTIN_CACHE[name]

    @classmethod
    def coerce(cls, value: Map | str | Path | Mapping[str, Any]) -> Map:
        """A :class:`Map` from a map, a built-in name, a file path or a dict."""
        if isinstance(value, Map):
            return value
        if isinstance(value, Mapping):
            return cls.from_dict(value)
        if isinstance(value, str) and value in BUILTIN_MAPS:
            return cls.get(value)
        if isinstance(value, str | Path) and Path(value).suffix.lower() in (
            ".json",
            ".yaml",
            ".yml",
        ):
            return cls.from_file(value)
        raise MapError(
            f"cannot make a map from {value!r}: pass a Map, a dict, a .json/.yaml path or one of {sorted(BUILTIN_MAPS)}"
        )

    # ------------------------------------------------------------------------------ checks
    def validate(
        self,
        n_robots: int | None = None,
        robot_radius: float = ROBOT_RADIUS,
        goal_clearance: float = ROBOT_RADIUS + 0.05,
        goal_spacing: float = 0.5,
        goal_distance: tuple[float, float] = (1.0, 3.0),
    ) -> Map:
        """Refuses (:class:`MapError`) a map a navigation env cannot use; returns ``self``.

        Checks: positive room; every shape non-degenerate (non-zero segment / wall length,
        positive sizes, radii and thickness) and inside the room; every start slot inside the
        room, clear of every obstacle by the robot radius and of the other slots by two radii;
        from every slot an obstacle-free goal position ``goal_distance`` away; room for one
        goal per robot ``goal_spacing`` apart; and, when ``n_robots`` is given, at least that
        many start slots.
        """
        key = (n_robots, robot_radius, goal_clearance, goal_spacing, goal_distance)
        if key in self._checked:
            return self
        x0, y0, x1, y1 = self.bounds
        if not all(math.isfinite(v) for v in self.bounds) or not (x1 > x0 and y1 > y0):
            raise MapError(
                f"map {self.name!r}: bounds {list(self.bounds)} must be finite with xmin < xmax and ymin < ymax"
            )
        self._check_limits()

        def inside(pt, what, margin=0.0):
            x, y = pt
            if not (
                x0 - _EPS + margin <= x <= x1 + _EPS - margin
                and y0 - _EPS + margin <= y <= y1 + _EPS - margin
            ):
                raise MapError(
                    f"map {self.name!r}: {what} at ({x:g}, {y:g}) lies outside the room bounds {list(self.bounds)}"
                )

        for i, w in enumerate(self.walls):
            if math.hypot(w.b[0] - w.a[0], w.b[1] - w.a[1]) <= 0:
                raise MapError(
                    f"map {self.name!r}: walls[{i}] has zero length (a == b == {list(w.a)})"
                )
            if not w.thickness > 0:
                raise MapError(
                    f"map {self.name!r}: walls[{i}] thickness {w.thickness} must be positive"
                )
            for j, pt in enumerate(w.as_box().corners()):
                inside(pt, f"walls[{i}] corner {j}")
        for i, b in enumerate(self.boxes):
            if not (b.size[0] > 0 and b.size[1] > 0):
                raise MapError(
                    f"map {self.name!r}: boxes[{i}] size {list(b.size)} must be positive"
                )
            for j, pt in enumerate(b.corners()):
                inside(pt, f"boxes[{i}] corner {j}")
        for i, c in enumerate(self.circles):
            if not c.radius > 0:
                raise MapError(
                    f"map {self.name!r}: circles[{i}] radius {c.radius} must be positive"
                )
            inside(c.center, f"circles[{i}] (radius {c.radius:g})", margin=c.radius)
        for i, s in enumerate(self.segments):
            if math.hypot(s.b[0] - s.a[0], s.b[1] - s.a[1]) <= 0:
                raise MapError(
                    f"map {self.name!r}: segments[{i}] has zero length (a == b == {list(s.a)})"
                )
            inside(s.a, f"segments[{i}].a")
            inside(s.b, f"segments[{i}].b")
        if not self.starts:
            raise MapError(f"map {self.name!r} has no start slots")
        if n_robots is not None and len(self.starts) < n_robots:
            raise MapError(
                f"map {self.name!r} has {len(self.starts)} start slots but {n_robots} robots were requested"
            )
        names = self.element_names()
        pts = torch.tensor([[s.x, s.y] for s in self.starts], dtype=torch.float64)
        for i, s in enumerate(self.starts):
            inside((s.x, s.y), f"starts[{i}]")
        clear, nearest = _nearest_element(self, pts)  # [P] each
        for i in range(len(self.starts)):
            if clear[i] < robot_radius:
                where = "inside" if clear[i] < 0 else "too close to"
                raise MapError(
                    f"map {self.name!r}: starts[{i}] at ({self.starts[i].x:g}, {self.starts[i].y:g}) is {where} "
                    f"{names[int(nearest[i])]} (clearance {float(clear[i]):.3f} m < robot radius {robot_radius} m)"
                )
        d = torch.cdist(pts, pts) + torch.eye(len(pts), dtype=torch.float64) * 1e9
        i, j = divmod(int(d.argmin()), len(pts))
        if d[i, j] < 2 * robot_radius:
            raise MapError(
                f"map {self.name!r}: starts[{min(i, j)}] and starts[{max(i, j)}] are {float(d[i, j]):.3f} m apart; "
                f"robots there would overlap (need >= {2 * robot_radius} m)"
            )
        # room for goals: a grid of candidate goal positions
        free = self._free_grid(goal_clearance)
        lo, hi = goal_distance
        reach = torch.zeros(len(pts), dtype=torch.bool)
        step = max(1, _CHUNK_PAIRS // len(pts))
        for k in range(0, free.shape[0], step):
            dist = torch.cdist(pts, free[k : k + step])
            reach |= ((dist >= lo) & (dist <= hi)).any(-1)
        for i in range(len(self.starts)):
            if not bool(reach[i]):
                raise MapError(
                    f"map {self.name!r}: no room for goals from starts[{i}] at ({self.starts[i].x:g}, {self.starts[i].y:g}): "
                    f"no obstacle-free point (clearance >= {goal_clearance:g} m) {lo:g}-{hi:g} m away"
                )
        need = max(n_robots or 1, 1)
        if _greedy_packing(free, goal_spacing, need) < need:
            raise MapError(
                f"map {self.name!r}: no room for goals: fewer than {need} obstacle-free goal positions "
                f"fit {goal_spacing:g} m apart"
            )
        self._checked[key] = True
        return self

    def _check_limits(self) -> None:
        """Element counts and validation work within :data:`MAX_ELEMENTS`, :data:`MAX_STARTS`,
        :data:`MAX_GRID_POINTS` and :data:`MAX_CHECK_PAIRS` (a :class:`MapError` otherwise)."""
        elements = len(self.walls) + len(self.boxes) + len(self.circles) + len(self.segments)
        if elements > MAX_ELEMENTS:
            raise MapError(
                f"map {self.name!r} has {elements} walls, boxes, circles and segments: at most "
                f"{MAX_ELEMENTS} are allowed"
            )
        if len(self.starts) > MAX_STARTS:
            raise MapError(
                f"map {self.name!r} has {len(self.starts)} start slots: at most {MAX_STARTS} are allowed"
            )
        points = math.ceil(self.width / 0.05) * math.ceil(self.height / 0.05)
        if points > MAX_GRID_POINTS:
            raise MapError(
                f"map {self.name!r}: a room of {self.width:g} m x {self.height:g} m has {points} "
                f"goal grid points 5 cm apart: at most {MAX_GRID_POINTS} are allowed (e.g. 50 m x 50 m)"
            )
        if points * (elements + 1) > MAX_CHECK_PAIRS:
            raise MapError(
                f"map {self.name!r}: {elements} elements in a {self.width:g} m x {self.height:g} m "
                f"room take {points * (elements + 1)} point-element distances to validate: at most "
                f"{MAX_CHECK_PAIRS} are allowed (fewer elements or a smaller room)"
            )

    def _free_grid(self, clearance: float) -> torch.Tensor:
        """Grid points (5 cm apart) with at least ``clearance`` from every obstacle (cached)."""
        key = ("free", clearance)
        if key not in self._checked:
            self._checked[key] = _free_grid_points(self, clearance)
        return self._checked[key]


def _free_grid_points(m: Map, clearance: float, h: float = 0.05) -> torch.Tensor:
    x0, y0, x1, y1 = m.bounds
    xs = torch.arange(x0 + h / 2, x1, h, dtype=torch.float64)
    ys = torch.arange(y0 + h / 2, y1, h, dtype=torch.float64)
    grid = torch.cartesian_prod(xs, ys)
    return grid[_nearest_element(m, grid)[0] >= clearance]


def _nearest_element(m: Map, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Clearance ``[P]`` of each point to its nearest element, and that element's index in
    :meth:`Map.element_names`: in chunks of points, so memory stays bounded whatever the map."""
    elements = len(m.element_names())
    step = max(1, _CHUNK_PAIRS // elements)
    parts = [
        m.element_clearances(points[k : k + step]).min(-1) for k in range(0, len(points), step)
    ]
    if not parts:
        empty = torch.zeros(0, dtype=torch.float64)
        return empty, empty.long()
    return torch.cat([p.values for p in parts]), torch.cat([p.indices for p in parts])


def _greedy_packing(points: torch.Tensor, spacing: float, need: int) -> int:
    chosen: list[torch.Tensor] = []
    remaining = points
    while remaining.shape[0] and len(chosen) < need:
        p = remaining[0]
        chosen.append(p)
        remaining = remaining[(remaining - p).norm(dim=-1) >= spacing]
    return len(chosen)


# -------------------------------------------------------------------------------- parsing


def _num(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MapError(f"{what} must be a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise MapError(f"{what} must be finite, got {v!r}")
    return float(v)


def _vec(v: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(v, Sequence) or isinstance(v, str | bytes) or len(v) != n:
        raise MapError(f"{what} must be a list of {n} numbers, got {v!r}")
    return tuple(_num(x, f"{what}[{i}]") for i, x in enumerate(v))


def _field(d: Any, key: str, what: str) -> Any:
    if not isinstance(d, Mapping):
        raise MapError(f"{what} must be a mapping, got {d!r}")
    if key not in d:
        raise MapError(f"{what} is missing '{key}'")
    return d[key]


def _keys(d: Any, allowed: set[str], what: str) -> bool:
    if not isinstance(d, Mapping):
        raise MapError(f"{what} must be a mapping, got {d!r}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise MapError(f"{what}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    return True


def _start(v: Any, what: str) -> Start:
    if isinstance(v, Mapping):
        _keys(v, {"x", "y", "heading"}, what)
        h = v.get("heading", None)
        return Start(
            _num(_field(v, "x", what), f"{what}.x"),
            _num(_field(v, "y", what), f"{what}.y"),
            None if h is None else _num(h, f"{what}.heading"),
        )
    if isinstance(v, Sequence) and not isinstance(v, str | bytes) and len(v) in (2, 3):
        vals = [_num(x, f"{what}[{i}]") for i, x in enumerate(v)]
        return Start(vals[0], vals[1], vals[2] if len(vals) == 3 else None)
    raise MapError(f"{what} must be [x, y], [x, y, heading] or {{x, y, heading}}, got {v!r}")


# -------------------------------------------------------------------------------- built-ins

_HALF = 2.35  # 4.7 m x 4.7 m room
_BUILTIN_CACHE: dict[str, Map] = {}

BUILTIN_MAPS: dict[str, dict[str, Any]] = {
    # Training room: a central box, four boxes around it and four wall stubs in a pinwheel.
    "train": {
        "name": "train",
        "bounds": [-_HALF, -_HALF, _HALF, _HALF],
        "walls": [
            {"a": [-_HALF, 0.8], "b": [-1.45, 0.8], "thickness": 0.1},
            {"a": [_HALF, -0.8], "b": [1.45, -0.8], "thickness": 0.1},
            {"a": [-0.8, -_HALF], "b": [-0.8, -1.45], "thickness": 0.1},
            {"a": [0.8, _HALF], "b": [0.8, 1.45], "thickness": 0.1},
        ],
        "boxes": [
            {"center": [0.0, 0.0], "size": [0.6, 0.6], "angle": 0.0},
            {"center": [1.25, 1.2], "size": [0.4, 0.4], "angle": 30.0},
            {"center": [-1.25, -1.2], "size": [0.4, 0.4], "angle": 30.0},
            {"center": [-1.25, 1.3], "size": [0.5, 0.25], "angle": 0.0},
            {"center": [1.25, -1.3], "size": [0.25, 0.5], "angle": 0.0},
        ],
        "starts": [
            [-2.0, -2.0],
            [2.0, -2.0],
            [2.0, 2.0],
            [-2.0, 2.0],
            [0.0, -2.0],
            [2.0, 0.0],
            [0.0, 2.0],
            [-2.0, 0.0],
            [0.8, 0.0],
            [0.0, 0.8],
            [-0.8, 0.0],
            [0.0, -0.8],
        ],
    },
    # Unseen evaluation room: round pillars and small square posts, no wall stubs.
    "test": {
        "name": "test",
        "bounds": [-_HALF, -_HALF, _HALF, _HALF],
        "circles": [
            {"center": [0.0, 0.0], "radius": 0.25},
            {"center": [-1.0, 0.9], "radius": 0.2},
            {"center": [1.0, -0.9], "radius": 0.2},
            {"center": [1.1, 1.2], "radius": 0.15},
            {"center": [-1.1, -1.2], "radius": 0.15},
        ],
        "boxes": [
            {"center": [0.0, 1.45], "size": [0.2, 0.2], "angle": 0.0},
            {"center": [0.0, -1.45], "size": [0.2, 0.2], "angle": 0.0},
            {"center": [1.5, 0.1], "size": [0.2, 0.2], "angle": 45.0},
            {"center": [-1.5, -0.1], "size": [0.2, 0.2], "angle": 45.0},
        ],
        "starts": [
            [-2.0, -2.0],
            [2.0, -2.0],
            [2.0, 2.0],
            [-2.0, 2.0],
            [-1.0, -2.05],
            [1.0, 2.05],
            [2.05, -1.0],
            [-2.05, 1.0],
            [0.7, 0.6],
            [-0.7, -0.6],
            [0.6, -0.6],
            [-0.6, 0.6],
        ],
    },
}
