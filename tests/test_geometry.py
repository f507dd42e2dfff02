"""Ray casting, point distances and the fast lidar against closed forms and a loop reference."""

import math

import pytest
import torch

from torchrl_gdq.envs.geometry import (
    StaticScene,
    point_box_signed_distance,
    point_circle_signed_distance,
    point_room_distance,
    point_segment_distance,
    ray_box_distance,
    ray_circle_distance,
    ray_room_distance,
    ray_segment_distance,
    wrap_angle,
)
from torchrl_gdq.envs.lidar import Lidar, lidar_angles
from torchrl_gdq.envs.maps import Map

INF = math.inf
F64 = torch.float64


def t(*xs):
    return torch.tensor(xs, dtype=F64)


def unit(deg):
    a = math.radians(deg)
    return t(math.cos(a), math.sin(a))


# ------------------------------------------------------------------------------ segments


@pytest.mark.parametrize(
    "origin, deg, a, b, expected",
    [
        ((0, 0), 0, (2, -1), (2, 1), 2.0),  # head-on
        ((0, 0), 0, (2, 1), (2, 3), INF),  # passes below the segment
        ((0, 0), 0, (2, 0), (2, 1), 2.0),  # grazes an end point
        ((0, 0), 0, (2, -1), (2, 0), 2.0),  # grazes the other end point
        ((2, 0.5), 0, (2, 0), (2, 1), 0.0),  # starts on the segment
        ((2, 0.5), 180, (2, 0), (2, 1), 0.0),  # starts on it, pointing the other way
        ((0, 0), 0, (1, 1), (3, 1), INF),  # parallel, off the line
        ((0, 0), 0, (2, 0), (3, 0), 2.0),  # along the line, ahead: nearest end
        ((0, 0), 0, (3, 0), (2, 0), 2.0),  # same, end points swapped
        ((0, 0), 0, (-1, 0), (1, 0), 0.0),  # along the line, origin inside the segment
        ((0, 0), 0, (-3, 0), (-2, 0), INF),  # along the line, behind
        ((0, 0), 0, (-2, -1), (-2, 1), INF),  # behind
        ((0, 0), 45, (1, -5), (1, 5), math.sqrt(2)),  # oblique
        ((0, 0), 90, (-1, 2), (1, 2), 2.0),
        ((0.5, 0.5), 30, (3, -4), (3, 4), 2.5 / math.cos(math.radians(30))),
    ],
)
def test_ray_segment_closed_forms(origin, deg, a, b, expected):
    d = ray_segment_distance(t(*origin), unit(deg), t(*a), t(*b))
    if math.isinf(expected):
        assert math.isinf(d.item())
    else:
        assert d.item() == pytest.approx(expected, abs=1e-12)


def test_ray_segment_broadcasts():
    origins = torch.zeros(5, 1, 2, dtype=F64)
    dirs = torch.stack([unit(0)] * 5).unsqueeze(1)
    xs = torch.arange(1, 4, dtype=F64)
    a = torch.stack((xs, -torch.ones(3, dtype=F64)), -1)
    b = torch.stack((xs, torch.ones(3, dtype=F64)), -1)
    d = ray_segment_distance(origins, dirs, a, b)
    assert d.shape == (5, 3)
    torch.testing.assert_close(d, xs.expand(5, 3))


# ------------------------------------------------------------------------------ circles


@pytest.mark.parametrize(
    "origin, deg, center, r, expected",
    [
        ((0, 0), 0, (3, 0), 1.0, 2.0),
        ((0, 0), 0, (3, 1), 1.0, 3.0),  # tangent (grazing)
        ((0, 0), 0, (3, 1.5), 1.0, INF),  # misses
        ((0, 0), 0, (-3, 0), 1.0, INF),  # behind
        ((0, 0), 0, (0, 0), 1.0, 1.0),  # from inside: exit distance
        ((1, 0), 0, (0, 0), 1.0, 0.0),  # starts on the boundary, pointing out
        ((1, 0), 180, (0, 0), 1.0, 0.0),  # starts on the boundary, pointing in
        ((0, 0), 45, (2, 2), 0.5, math.sqrt(8) - 0.5),
    ],
)
def test_ray_circle_closed_forms(origin, deg, center, r, expected):
    d = ray_circle_distance(t(*origin), unit(deg), t(*center), r)
    if math.isinf(expected):
        assert math.isinf(d.item())
    else:
        assert d.item() == pytest.approx(expected, abs=1e-12)


# ------------------------------------------------------------------------------ boxes


@pytest.mark.parametrize(
    "origin, direction, center, half, angle_deg, expected",
    [
        ((0, 0), (1, 0), (3, 0), (1, 1), 0, 2.0),
        ((0, 1), (1, 0), (3, 0), (1, 1), 0, 2.0),  # runs along the top edge: touches it at x=2
        ((0, 1.0001), (1, 0), (3, 0), (1, 1), 0, INF),  # just above: parallel miss
        ((0, 0), (2, 1), (3, 0), (1, 1), 0, math.sqrt(5)),  # grazes the corner (2, 1)
        ((3, 0), (1, 0), (3, 0), (1, 1), 0, 1.0),  # from inside: exit
        ((2, 0), (-1, 0), (3, 0), (1, 1), 0, 0.0),  # starts on a face, pointing out
        ((2, 0), (1, 0), (3, 0), (1, 1), 0, 0.0),  # starts on a face, pointing in
        ((0, 0), (-1, 0), (3, 0), (1, 1), 0, INF),  # behind
        ((0, 0), (0, 1), (0, 3), (1, 1), 0, 2.0),  # vertical ray (a zero direction component)
        ((-5, 0), (1, 0), (0, 0), (1, 1), 45, 5 - math.sqrt(2)),  # rotated: hits a vertex
        ((-5, 0.5), (1, 0), (0, 0), (1, 1), 45, 5 - (math.sqrt(2) - 0.5)),  # rotated: a face
    ],
)
def test_ray_box_closed_forms(origin, direction, center, half, angle_deg, expected):
    d = t(*direction)
    d = d / d.norm()
    got = ray_box_distance(t(*origin), d, t(*center), t(*half), math.radians(angle_deg))
    if math.isinf(expected):
        assert math.isinf(got.item())
    else:
        assert got.item() == pytest.approx(expected, abs=1e-9)


def test_ray_room():
    bounds = t(-1, -2, 3, 4)
    o = t(0, 0)
    assert ray_room_distance(o, unit(0), bounds).item() == pytest.approx(3)
    assert ray_room_distance(o, unit(180), bounds).item() == pytest.approx(1)
    assert ray_room_distance(o, unit(-90), bounds).item() == pytest.approx(2)
    assert ray_room_distance(o, unit(90), bounds).item() == pytest.approx(4)
    assert ray_room_distance(o, unit(45), bounds).item() == pytest.approx(3 * math.sqrt(2))


# ------------------------------------------------------------------------------ point distances


def test_point_distances():
    assert point_segment_distance(t(0, 1), t(-1, 0), t(1, 0)).item() == pytest.approx(1)
    assert point_segment_distance(t(3, 4), t(-1, 0), t(0, 0)).item() == pytest.approx(5)
    assert point_segment_distance(t(0, 0), t(0, 0), t(0, 0)).item() == 0  # degenerate segment
    assert point_circle_signed_distance(t(3, 4), t(0, 0), 1.0).item() == pytest.approx(4)
    assert point_circle_signed_distance(t(0.5, 0), t(0, 0), 1.0).item() == pytest.approx(-0.5)
    half = t(1, 0.5)
    assert point_box_signed_distance(t(3, 0), t(0, 0), half).item() == pytest.approx(2)
    assert point_box_signed_distance(t(2, 1.5), t(0, 0), half).item() == pytest.approx(math.sqrt(2))
    assert point_box_signed_distance(t(0, 0.25), t(0, 0), half).item() == pytest.approx(-0.25)
    # rotated 90 degrees: the long side is now vertical
    rot = point_box_signed_distance(t(0, 2), t(0, 0), half, math.pi / 2).item()
    assert rot == pytest.approx(1)
    assert point_room_distance(t(0, 0), t(-1, -2, 3, 4)).item() == pytest.approx(1)
    assert point_room_distance(t(-2, 0), t(-1, -2, 3, 4)).item() == pytest.approx(-1)


def test_wrap_angle():
    a = torch.tensor([0.0, math.pi, -math.pi, 3 * math.pi, 2 * math.pi + 0.1, -0.1], dtype=F64)
    w = wrap_angle(a)
    assert ((w >= -math.pi) & (w < math.pi)).all()
    torch.testing.assert_close(torch.cos(w), torch.cos(a))
    torch.testing.assert_close(torch.sin(w), torch.sin(a))


# ------------------------------------------------------------------------------ lidar vs a loop reference


def _ref_segment(ox, oy, dx, dy, ax, ay, bx, by):
    ex, ey = bx - ax, by - ay
    den = dx * ey - dy * ex
    wx, wy = ax - ox, ay - oy
    if den == 0:
        return INF
    tt = (wx * ey - wy * ex) / den
    u = (wx * dy - wy * dx) / den
    return tt if tt >= 0 and 0 <= u <= 1 else INF


def _ref_circle(ox, oy, dx, dy, cx, cy, r):
    wx, wy = cx - ox, cy - oy
    b = wx * dx + wy * dy
    c = wx * wx + wy * wy - r * r
    disc = b * b - c
    if disc < 0:
        return INF
    for tt in (b - math.sqrt(disc), b + math.sqrt(disc)):
        if tt >= 0:
            return tt
    return INF


def _box_edges(cx, cy, hx, hy, ang):
    c, s = math.cos(ang), math.sin(ang)
    pts = [
        (cx + c * ex - s * ey, cy + s * ex + c * ey)
        for ex, ey in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
    ]
    return [(*pts[i], *pts[(i + 1) % 4]) for i in range(4)]


def reference_scan(scene: StaticScene, pos, theta, angles, robot_radius, max_range):
    """Plain-Python float64 lidar: every ray against every wall, edge, circle and robot."""
    x0, y0, x1, y1 = scene.bounds.tolist()
    segs = [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]
    segs += [tuple(a + b) for a, b in zip(scene.seg_a.tolist(), scene.seg_b.tolist(), strict=True)]
    for (cx, cy), (hx, hy), ang in zip(
        scene.box_center.tolist(), scene.box_half.tolist(), scene.box_angle.tolist(), strict=True
    ):
        segs += _box_edges(cx, cy, hx, hy, ang)
    circles = [
        (cx, cy, r)
        for (cx, cy), r in zip(
            scene.circle_center.tolist(), scene.circle_radius.tolist(), strict=True
        )
    ]
    B, N = len(pos), len(pos[0])
    out = [[[0.0] * len(angles) for _ in range(N)] for _ in range(B)]
    for b in range(B):
        for i in range(N):
            ox, oy = pos[b][i]
            others = [(*pos[b][j], robot_radius) for j in range(N) if j != i]
            for k, phi in enumerate(angles):
                dx, dy = math.cos(theta[b][i] + phi), math.sin(theta[b][i] + phi)
                best = max_range
                for sg in segs:
                    best = min(best, _ref_segment(ox, oy, dx, dy, *sg))
                for cc in circles + others:
                    best = min(best, _ref_circle(ox, oy, dx, dy, *cc))
                out[b][i][k] = best
    return torch.tensor(out, dtype=F64)


def random_scene(gen, n_box=4, n_seg=2, n_circ=2):
    def r(*shape, lo=-1.8, hi=1.8):
        return torch.rand(shape, generator=gen, dtype=F64) * (hi - lo) + lo

    ang = r(n_box, lo=-math.pi, hi=math.pi)
    a = r(n_seg, 2)
    return StaticScene(
        bounds=torch.tensor([-2.35, -2.35, 2.35, 2.35], dtype=F64),
        seg_a=a,
        seg_b=a + r(n_seg, 2, lo=-0.6, hi=0.6),
        box_center=r(n_box, 2),
        box_half=r(n_box, 2, lo=0.05, hi=0.35),
        box_cos=ang.cos(),
        box_sin=ang.sin(),
        circle_center=r(n_circ, 2),
        circle_radius=r(n_circ, lo=0.05, hi=0.3),
    )


def free_robots(gen, scene, B, N, radius=0.105):
    """Robot poses whose discs overlap neither an obstacle nor each other (rejection sampling)."""
    pos = torch.empty(B, N, 2, dtype=F64)
    for b in range(B):
        placed = []
        while len(placed) < N:
            p = torch.rand(2, generator=gen, dtype=F64) * 4.4 - 2.2
            if scene.clearance(p).item() <= radius:
                continue
            if any((p - q).norm() <= 2 * radius for q in placed):
                continue
            placed.append(p)
        pos[b] = torch.stack(placed)
    theta = (torch.rand(B, N, generator=gen, dtype=F64) * 2 - 1) * math.pi
    return pos, theta


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lidar_matches_loop_reference_float64(seed):
    gen = torch.Generator().manual_seed(seed)
    scene = random_scene(gen)
    B, N = 3, 4
    pos, theta = free_robots(gen, scene, B, N)
    angles = lidar_angles()
    ref = reference_scan(scene, pos.tolist(), theta.tolist(), angles.tolist(), 0.105, 3.5)
    # a small chunk size exercises the chunked path, the default the single-chunk one
    for chunk in (None, 700):
        lidar = Lidar(scene, angles, 0.105, 3.5, chunk_elems=chunk)
        lidar.setup_rows = 5  # several set-up chunks too
        got = lidar.scan(pos, theta.cos(), theta.sin())
        assert got.shape == (B, N, 33)
        assert (got - ref).abs().max().item() <= 1e-5
    dense = Lidar(scene, angles, 0.105, 3.5).dense_scan(pos, theta.cos(), theta.sin())
    assert (dense - ref).abs().max().item() <= 1e-5


def test_lidar_float32_matches_reference_up_to_heading_rounding():
    """In float32 the ray direction carries ~1e-7 rad of rounding, which a ray grazing a
    surface turns into a large range change; the float32 scan must equal the exact scan for a
    heading within 3e-6 rad of the robot's, to 1e-5 m, and be within 1e-5 m on 99 % of rays."""
    gen = torch.Generator().manual_seed(7)
    scene64 = random_scene(gen, n_box=5, n_seg=3, n_circ=3)
    pos, theta = free_robots(gen, scene64, 4, 6)
    pos32, theta32 = pos.float(), theta.float()
    angles = lidar_angles()
    lidar = Lidar(scene64.to(dtype=torch.float32), angles, 0.105, 3.5, chunk_elems=5000)
    got = lidar.scan(pos32, theta32.cos(), theta32.sin()).double()
    p, th = pos32.double().tolist(), theta32.double()
    refs = torch.stack(
        [
            reference_scan(scene64, p, (th + dt).tolist(), angles.tolist(), 0.105, 3.5)
            for dt in (-3e-6, 0.0, 3e-6)
        ]
    )
    lo, hi = refs.amin(0) - 1e-5, refs.amax(0) + 1e-5
    assert ((got >= lo) & (got <= hi)).all()
    assert ((got - refs[1]).abs() <= 1e-5).double().mean().item() >= 0.99


def test_lidar_ignores_self_and_sees_other_robots():
    empty = torch.zeros(0, 2, dtype=F64)
    scene = StaticScene(
        bounds=torch.tensor([-2.0, -2.0, 2.0, 2.0], dtype=F64),
        seg_a=empty,
        seg_b=empty,
        box_center=empty,
        box_half=empty,
        box_cos=torch.zeros(0, dtype=F64),
        box_sin=torch.zeros(0, dtype=F64),
        circle_center=empty,
        circle_radius=torch.zeros(0, dtype=F64),
    )
    angles = lidar_angles()
    lidar = Lidar(scene, angles, 0.105, 3.5)
    pos = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]], dtype=F64)
    theta = torch.zeros(1, 2, dtype=F64)
    r = lidar.scan(pos, theta.cos(), theta.sin())
    k0 = int((angles.abs() < 1e-12).nonzero())  # the forward ray (ray 16)
    assert k0 == 16
    assert r[0, 0, k0].item() == pytest.approx(1.0 - 0.105)  # robot 0 sees robot 1 ahead
    assert r[0, 1, k0].item() == pytest.approx(1.0)  # robot 1 sees the wall, not itself
    assert r[0, 0, 0].item() == pytest.approx(
        2.0 / math.sin(math.radians(120))
    )  # ray 0: +120 deg, the left
    assert angles[0].item() == pytest.approx(math.radians(120))
    assert angles[-1].item() == pytest.approx(math.radians(-120))
    assert torch.diff(angles).allclose(torch.full((32,), -math.radians(7.5), dtype=F64))


def test_scene_clearance_matches_elements():
    gen = torch.Generator().manual_seed(3)
    scene = random_scene(gen)
    pts = torch.rand(200, 2, generator=gen, dtype=F64) * 4.6 - 2.3
    c = scene.clearance(pts)
    d = [point_room_distance(pts, scene.bounds)]
    p = pts.unsqueeze(1)
    d.append(point_segment_distance(p, scene.seg_a, scene.seg_b).amin(1))
    d.append(
        point_box_signed_distance(p, scene.box_center, scene.box_half, scene.box_angle).amin(1)
    )
    d.append(point_circle_signed_distance(p, scene.circle_center, scene.circle_radius).amin(1))
    torch.testing.assert_close(c, torch.stack(d).amin(0))
    # static ray_distance against the reference (no robots), from a point in free space
    free = pts[c > 0.05][0]
    o = torch.zeros(33, 2, dtype=F64) + free
    a = lidar_angles()
    dirs = torch.stack((a.cos(), a.sin()), -1)
    ref = reference_scan(scene, [[free.tolist()]], [[0.0]], a.tolist(), 0.105, math.inf)[0, 0]
    torch.testing.assert_close(scene.ray_distance(o, dirs), ref)


@pytest.mark.skipif(
    not __import__("os").environ.get("RUN_SLOW"), reason="torch.compile takes ~10 s; RUN_SLOW=1"
)
def test_compiled_lidar_matches_eager():
    gen = torch.Generator().manual_seed(5)
    scene = random_scene(gen).to(dtype=torch.float32)
    pos, theta = free_robots(gen, scene.to(dtype=F64), 4, 3)
    pos, theta = pos.float(), theta.float()
    eager = Lidar(scene, lidar_angles(), 0.105, 3.5).scan(pos, theta.cos(), theta.sin())
    comp = Lidar(scene, lidar_angles(), 0.105, 3.5, compile=True).scan(
        pos, theta.cos(), theta.sin()
    )
    assert (comp - eager).abs().max().item() < 1e-4


def test_compile_falls_back_to_eager_with_a_warning(monkeypatch):
    gen = torch.Generator().manual_seed(6)
    scene = random_scene(gen).to(dtype=torch.float32)
    pos, theta = free_robots(gen, scene.to(dtype=F64), 2, 3)
    pos, theta = pos.float(), theta.float()

    def broken(fn, **kw):
        def run(*a, **k):
            raise RuntimeError("no C++ compiler")

        return run

    monkeypatch.setattr(torch, "compile", broken)
    lidar = Lidar(scene, lidar_angles(), 0.105, 3.5, compile=True)
    with pytest.warns(UserWarning, match="torch.compile failed"):
        got = lidar.scan(pos, theta.cos(), theta.sin())
    eager = Lidar(scene, lidar_angles(), 0.105, 3.5).scan(pos, theta.cos(), theta.sin())
    assert torch.equal(got, eager) and not lidar.compile


def test_compile_default_rule():
    from torchrl_gdq.envs.navigation import COMPILE_MIN_ROBOTS, MultiRobotNavEnv

    want = MultiRobotNavEnv._want_compile
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert want(None, cpu, COMPILE_MIN_ROBOTS) and not want(None, cpu, COMPILE_MIN_ROBOTS - 1)
    assert not want(None, cuda, 10**6)
    assert want(True, cpu, 1) and not want(False, cpu, 10**6)
    assert not MultiRobotNavEnv(num_envs=2, n_robots=2).lidar.compile


def test_segment_clearance_is_the_least_along_the_segment():
    """A room [0, 4] x [0, 3] with a unit box at (2, 1.5): a segment passing 0.3 m above the
    box reads 0.3, one through it reads the box's depth at its centre (-0.5), one whose end is
    0.2 m from the right wall reads 0.2."""
    scene = Map.from_dict(
        {
            "name": "box",
            "bounds": [0, 0, 4, 3],
            "boxes": [{"center": [2, 1.5], "size": [1, 1]}],
            "starts": [[0.5, 0.5]],
        }  # fmt: skip
    ).scene(dtype=F64)
    a = torch.tensor([[0.5, 2.3], [0.5, 1.5], [3.0, 0.5]], dtype=F64)
    b = torch.tensor([[3.5, 2.3], [3.5, 1.5], [3.8, 0.5]], dtype=F64)
    torch.testing.assert_close(scene.segment_clearance(a, b, 61), t(0.3, -0.5, 0.2))
