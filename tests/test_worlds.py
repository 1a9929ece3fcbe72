"""Tests for the procedurally generated built-in worlds (muqi_graph.sim.worlds).

Heights are above the floor under the point (``floor_z``: World.floor_heights), so the ramp's
upper level is tested as the flat worlds are."""

from __future__ import annotations

import functools
import time

import numpy as np
import pytest

from muqi_graph.errors import WorldError
from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES, WORLD_NAMES, BuiltinWorld, build_world

o3d = pytest.importorskip("open3d")

# required horizontal clearance (m) of every route segment from walls/obstacles
ROUTE_CLEARANCE = {"corridor": 0.45, "basement": 0.40, "mine": 0.80, "ramp": 1.5}
MAX_TRIANGLES = {
    "box": 20_000,
    "corridor": 20_000,
    "basement": 20_000,
    "mine": 250_000,
    "ramp": 20_000,
}
MAX_SECONDS = {"box": 1.0, "corridor": 1.0, "basement": 1.0, "mine": 2.0, "ramp": 1.0}


@functools.cache
def world(name: str) -> BuiltinWorld:
    return build_world(name, seed=0)


@functools.cache
def scene(name: str):
    w = world(name)
    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(
        o3d.core.Tensor(w.vertices.astype(np.float32)),
        o3d.core.Tensor(w.triangles.astype(np.uint32)),
    )
    return s


@functools.cache
def sim_world(name: str):  # noqa: ANN201 (muqi_graph.sim.world.World)
    from muqi_graph.sim.world import builtin_world

    return builtin_world(name)


def floor_z(name: str, pts_xy: np.ndarray) -> np.ndarray:
    """(N,) height of the floor under each (x, y), m (0 on the flat worlds)."""
    z = sim_world(name).floor_heights(np.asarray(pts_xy, dtype=np.float64).reshape(-1, 2))
    assert np.isfinite(z).all(), "a test point without a floor under it"
    return z


def cast(name: str, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    ans = scene(name).cast_rays(o3d.core.Tensor(rays))
    return ans["t_hit"].numpy().astype(np.float64)


def horizontal_clearance(name: str, pts_xy: np.ndarray, z: float = 0.3, n_rays: int = 72):
    """Min hit distance (m) of n horizontal rays from each point (x, y) at ``z`` m above the
    floor under it."""
    ang = 2 * np.pi * np.arange(n_rays) / n_rays
    d = np.stack([np.cos(ang), np.sin(ang), np.zeros(n_rays)], axis=1)
    o = np.column_stack([pts_xy, floor_z(name, pts_xy) + z])
    origins = np.repeat(o, n_rays, axis=0)
    dirs = np.tile(d, (len(o), 1))
    return cast(name, origins, dirs).reshape(len(o), n_rays).min(axis=1)


def random_dirs(n: int, seed: int = 1) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def ceiling_above(name: str, x: float, y: float) -> float:
    """Height of the ceiling above the floor at (x, y), m."""
    z0 = float(floor_z(name, np.array([[x, y]]))[0]) + 0.05
    return float(cast(name, np.array([[x, y, z0]]), np.array([[0.0, 0.0, 1.0]]))[0]) + 0.05


# ---------------------------------------------------------------------------
# generic properties
# ---------------------------------------------------------------------------


def test_names_and_unknown():
    assert BUILTIN_WORLD_NAMES == ("box", "corridor", "basement", "mine")  # the flat ones
    assert WORLD_NAMES == (*BUILTIN_WORLD_NAMES, "ramp")
    with pytest.raises(
        WorldError,
        match="unknown world 'nope'; built-in worlds: box, corridor, basement, mine, ramp$",
    ):
        build_world("nope")


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_deterministic_shapes_and_budget(name):
    t0 = time.perf_counter()
    w2 = build_world(name, seed=0)
    dt = time.perf_counter() - t0
    w = world(name)
    assert w.name == name
    assert np.array_equal(w.vertices, w2.vertices)
    assert np.array_equal(w.triangles, w2.triangles)
    assert w.route == w2.route and w.start_pose == w2.start_pose
    assert w.vertices.dtype == np.float64 and w.vertices.ndim == 2 and w.vertices.shape[1] == 3
    assert w.triangles.dtype == np.int32 and w.triangles.ndim == 2 and w.triangles.shape[1] == 3
    assert np.isfinite(w.vertices).all()
    assert w.triangles.min() >= 0 and w.triangles.max() < len(w.vertices)
    assert len(w.triangles) < MAX_TRIANGLES[name]
    assert dt < MAX_SECONDS[name]
    assert isinstance(w.description, str) and len(w.description) > 50
    assert all(isinstance(v, float) for v in w.dimensions.values())
    assert len(w.start_pose) == 3
    # floor at z = 0 (the ramp: its lower level): nothing below it
    assert w.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_non_degenerate_closed_and_oriented(name):
    w = world(name)
    v, t = w.vertices, w.triangles
    cr = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    assert (0.5 * np.linalg.norm(cr, axis=1)).min() > 1e-10
    # every edge is shared by exactly two triangles, with opposite directions
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]).astype(np.int64)
    n = len(v)
    fwd = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    assert fwd[1].max() == 1, "an edge is used twice in the same direction"
    rev = np.sort(e[:, 1] * n + e[:, 0])
    assert np.array_equal(np.sort(fwd[0]), rev), "open (boundary) edges"
    # normals point into the free space: signed volume is negative
    vol = np.einsum("ij,ij->", v[t[:, 0]], cr) / 6.0
    assert vol < 0


def test_seed_changes_only_mine():
    for name in ("box", "corridor", "basement", "ramp"):
        assert np.array_equal(build_world(name, seed=3).vertices, world(name).vertices)
    m3 = build_world("mine", seed=3)
    assert m3.triangles.shape == world("mine").triangles.shape
    assert not np.array_equal(m3.vertices, world("mine").vertices)


# ---------------------------------------------------------------------------
# ray casting: closed worlds, start pose, route clearance
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", WORLD_NAMES)
@pytest.mark.parametrize("height", [0.3, 1.0])
def test_rays_from_start_all_hit(name, height):
    w = world(name)
    x, y, _ = w.start_pose
    if height >= ceiling_above(name, x, y):
        pytest.skip("ceiling lower than the test height")
    d = random_dirs(2000)
    z = float(floor_z(name, np.array([[x, y]]))[0]) + height
    t = cast(name, np.tile([x, y, z], (len(d), 1)), d)
    assert np.isfinite(t).all()
    assert (t > 0).all()
    if name == "basement":
        assert t.max() <= 12.0


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_rays_from_route_points_all_hit(name):
    w = world(name)
    pts = np.array([w.start_pose[:2], *w.route])
    d = random_dirs(500, seed=2)
    for (x, y), z in zip(pts, floor_z(name, pts) + 0.3):
        rays = np.concatenate([np.tile([x, y, z], (len(d), 1)), d], axis=1)
        ans = scene(name).cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        assert np.isfinite(ans["t_hit"].numpy()).all()
        # the first surface hit faces the free space (no folds, consistent orientation)
        normals = ans["primitive_normals"].numpy()
        assert ((normals * d).sum(axis=1) < 0).all()


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_start_pose_free(name):
    w = world(name)
    c = horizontal_clearance(name, np.array([w.start_pose[:2]]))[0]
    # the box experiment's box is only 0.51 m wide: 0.255 m to its side walls
    assert c >= (0.25 if name == "box" else 0.3) - 1e-6
    assert w.start_pose[0:2] == tuple(float(a) for a in w.start_pose[0:2])


@pytest.mark.parametrize("name", ["corridor", "basement", "mine", "ramp"])
def test_route_endpoints_and_clearance(name):
    w = world(name)
    sx, sy, _ = w.start_pose
    route = np.asarray(w.route, dtype=np.float64)
    assert route.ndim == 2 and route.shape[1] == 2 and len(route) >= 2
    assert np.hypot(*(route[0] - (sx, sy))) <= 0.5
    assert np.hypot(*(route[-1] - (sx, sy))) <= 0.3
    pts = np.vstack([(sx, sy), route])
    samples = []
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(2, int(np.ceil(np.hypot(*(b - a)) / 0.1)) + 1)
        samples.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    samples = np.concatenate(samples)
    clear = horizontal_clearance(name, samples)
    assert clear.min() >= ROUTE_CLEARANCE[name], (
        f"min clearance {clear.min():.3f} at {samples[np.argmin(clear)]}"
    )


def test_box_route_empty():
    assert world("box").route == ()
    assert world("box").start_pose == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------------------
# per-world geometry
# ---------------------------------------------------------------------------


def test_box_walls_exact():
    w = world("box")
    # exact in the float64 geometry
    assert np.array_equal(np.unique(np.abs(w.vertices[:, 0]))[-1:], [0.44])
    xs, ys, zs = (np.unique(w.vertices[:, a]) for a in range(3))
    assert xs[0] == -0.44 and xs[-1] == 0.44
    assert ys[0] == -0.255 and ys[-1] == 0.255
    assert zs[0] == 0.0 and zs[-1] == 0.60
    # ray casting (open3d works in float32, so 1e-6 there)
    o = np.tile([0.0, 0.0, 0.3], (6, 1))
    d = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    t = cast("box", o, d)
    np.testing.assert_allclose(t, [0.44, 0.44, 0.255, 0.255, 0.30, 0.30], atol=1e-6)
    assert w.dimensions["length"] == 0.88 and w.dimensions["width"] == 0.51
    assert w.dimensions["height"] == 0.60


def test_corridor_dimensions():
    w = world("corridor")
    dims = w.dimensions
    assert dims["corridor_length"] == pytest.approx(20.0)
    v = w.vertices
    assert v[:, 0].max() - v[:, 0].min() == pytest.approx(dims["corridor_length"])
    assert v[:, 1].max() - v[:, 1].min() == pytest.approx(dims["corridor_width"])
    assert v[:, 2].max() == pytest.approx(dims["ceiling_height"])
    # along the axis at mid-height: end walls at x = -1 and 19
    t = cast("corridor", np.array([[0.0, 0.0, 1.0]] * 2), np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    np.testing.assert_allclose(t, [19.0, 1.0], atol=1e-5)
    # columns: horizontal rays across the corridor at several x
    xs = np.arange(-0.5, 18.6, 0.5)
    o = np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, 1.0)])
    up = cast("corridor", o, np.tile([0.0, 1.0, 0.0], (len(xs), 1)))
    dn = cast("corridor", o, np.tile([0.0, -1.0, 0.0], (len(xs), 1)))
    assert up.min() >= 1.0 - dims["column_protrusion_max"] - 1e-5
    assert (up < 0.9).sum() >= 4 and (dn < 0.9).sum() >= 4  # protruding columns on both sides
    assert up.max() == pytest.approx(1.0, abs=1e-5)


def test_basement_dimensions_and_extent():
    w = world("basement")
    dims = w.dimensions
    for k in (
        "room_a_length",
        "room_a_width",
        "room_b_length",
        "room_b_width",
        "corridor_length",
        "corridor_width",
        "ceiling_height",
        "door_a_width",
        "door_b_width",
    ):
        assert k in dims
    area_a = dims["room_a_length"] * dims["room_a_width"]
    assert area_a > dims["room_b_length"] * dims["room_b_width"]
    v = w.vertices
    c = 0.5 * (v[:, :2].min(axis=0) + v[:, :2].max(axis=0))
    r = np.hypot(*(v[:, :2] - c).T).max()
    assert 2 * r <= dims["enclosing_diameter"] <= 12.0
    assert v[:, 2].max() == pytest.approx(dims["ceiling_height"])
    # start in room A
    sx, sy, _ = w.start_pose
    assert 0.0 < sx < dims["room_a_length"] and abs(sy) < dims["room_a_width"] / 2
    # room A interior: walls at x = 0 and y = +-2 seen from the start at 0.3 m
    t = cast(
        "basement",
        np.array([[sx, sy, 0.3]] * 3),
        np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 1.0, 0]]),
    )
    np.testing.assert_allclose(t, [sx, sy + 2.0, 2.0 - sy], atol=1e-5)
    # door widths: horizontal rays across each doorway at 1 m height
    xa = dims["room_a_length"] + dims["wall_thickness"] / 2
    xb = xa + dims["wall_thickness"] / 2 + dims["corridor_length"] + dims["wall_thickness"] / 2
    for x, width in ((xa, dims["door_a_width"]), (xb, dims["door_b_width"])):
        t = cast("basement", np.array([[x, 0.0, 1.0]] * 2), np.array([[0, 1.0, 0], [0, -1.0, 0]]))
        assert t.sum() == pytest.approx(width, abs=1e-5)
    # corridor width, and its ceiling
    xc = dims["room_a_length"] + dims["wall_thickness"] + dims["corridor_length"] / 2
    t = cast("basement", np.array([[xc, 0.0, 1.0]] * 2), np.array([[0, 1.0, 0], [0, -1.0, 0]]))
    assert t.sum() == pytest.approx(dims["corridor_width"], abs=1e-5)
    # beams: the ceiling above room A is lower under a beam
    assert ceiling_above("basement", 1.0, -1.0) == pytest.approx(
        dims["ceiling_height"] - dims["beam_depth"], abs=1e-5
    )
    assert ceiling_above("basement", 1.75, -1.0) == pytest.approx(dims["ceiling_height"], abs=1e-5)
    # pipe below the ceiling in the corridor
    assert ceiling_above("basement", xc, -0.45) < dims["ceiling_height"] - 0.1
    assert 50.0 <= dims["route_length"] <= 70.0


def test_mine_network():
    w = world("mine")
    dims = w.dimensions
    assert dims["drift_length"] >= 150.0
    assert dims["loop_length"] >= 50.0
    assert dims["drift_width"] == 4.0
    v = w.vertices
    assert v[:, 2].max() < dims["drift_height"] + 0.5
    floor = np.abs(v[:, 2]) < 1e-12
    assert floor.sum() > 1000  # flat floor vertices
    # width across a straight drift, at several heights (nominal 4 m +- roughness)
    j1, j4 = np.array([19.0, -2.0]), np.array([27.0, 26.5])  # through cross-cut
    u = (j4 - j1) / np.linalg.norm(j4 - j1)
    mid = 0.5 * (j1 + j4)
    for z in (0.05, 1.5, 3.0):
        o = np.array([[mid[0], mid[1], z]])
        d = np.array([[u[1], -u[0], 0.0]])
        a = cast("mine", o, d)[0]
        b = cast("mine", o, -d)[0]
        assert a + b == pytest.approx(dims["drift_width"], abs=0.4)
    # roof: higher on the centre line than near the wall
    assert ceiling_above("mine", 19.0, 0.0) > 3.6
    # the route visits the whole loop: all loop corners are route waypoints
    loop = {(0.0, 0.0), (38.0, -4.0), (50.0, 8.0), (44.0, 26.0), (10.0, 27.0), (-3.0, 13.0)}
    assert loop <= set(w.route)


def test_mine_loop_connectivity():
    """Two distinct drift paths connect loop corners (0, 0) and (44, 26): a loop."""
    # sample straight paths along the two halves of the loop: all points free
    halves = [
        [(0.0, 0.0), (38.0, -4.0), (50.0, 8.0), (44.0, 26.0)],
        [(0.0, 0.0), (-3.0, 13.0), (10.0, 27.0), (44.0, 26.0)],
    ]
    for poly in halves:
        p = np.asarray(poly)
        s = np.concatenate(
            [a + np.linspace(0, 1, 50)[:, None] * (b - a) for a, b in zip(p[:-1], p[1:])]
        )
        assert horizontal_clearance("mine", s, n_rays=36).min() > 1.0
    # and the two halves are separated by rock (the loop's pillar)
    up = cast("mine", np.array([[8.0, -8.0 * 4.0 / 38.0, 1.0]]), np.array([[0.0, 1.0, 0.0]]))[0]
    assert up < 2.5


def test_mine_change_moves_one_wall_and_the_south_face_only() -> None:
    import trimesh

    from muqi_graph.sim.worlds import MineChange, build_mine, mine_wall_shift

    before = build_world("mine", seed=0)
    wall = build_mine(0, MineChange(wall_shift_m=0.05))
    moved = np.linalg.norm(wall.vertices - before.vertices, axis=1)
    assert np.array_equal(wall.triangles, before.triangles)
    assert moved.max() == pytest.approx(0.05, abs=1e-9)
    w = mine_wall_shift(before.vertices[moved > 0, :2], MineChange(wall_shift_m=0.05))
    assert np.all(w > 0)  # nothing moved outside the wall's stretch
    advanced = build_mine(0, MineChange(face_advance_m=2.0))
    vol = [
        abs(trimesh.Trimesh(m.vertices, m.triangles, process=False).volume)
        for m in (before, advanced)
    ]
    # 2 m of a 4 m wide drift: 4 x 3.5 m of walls and a half ellipse 0.7 m high, 16.2 m2
    assert 2.0 * 15.5 < vol[1] - vol[0] < 2.0 * 17.0
    assert np.array_equal(build_mine(0).vertices, before.vertices)
