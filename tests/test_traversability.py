"""Traversability from the nodding lidar (frontend/nav/traversability.py) and open spaces.

Worlds are built here as meshes: a flat room with a low box "rock", a room with a pit, a ramp,
a room 30 m wide. The grid is fed by rays cast with the nodding mount's geometry from a few
standing poses (range noise as the simulated A2's), then the explorer runs on the simulator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.config import load_config
from muqi_graph.frontend.nav.traversability import (
    DROP,
    FREE,
    OBSTACLE,
    UNKNOWN,
    TraversabilityGrid,
)
from muqi_graph.geometry import tilted_beam_in_motor
from muqi_graph.sim.world import World


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and triangles (12, 3) of an axis-aligned box, outward faces."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array(
        [[x, y, z] for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], float
    )  # index = 4*iz + 2*iy + ix
    f = [
        (0, 2, 1), (1, 2, 3),  # bottom
        (4, 5, 6), (5, 7, 6),  # top
        (0, 1, 4), (1, 5, 4),  # y0
        (2, 6, 3), (3, 6, 7),  # y1
        (0, 4, 2), (2, 4, 6),  # x0
        (1, 3, 5), (3, 7, 5),  # x1
    ]  # fmt: skip
    return v, np.array(f, np.int32)


def _quad(p0, p1, p2, p3) -> tuple[np.ndarray, np.ndarray]:
    return np.array([p0, p1, p2, p3], float), np.array([(0, 1, 2), (0, 2, 3)], np.int32)


def _world(parts, name="test", start=(0.0, 0.0, 0.0)) -> World:
    vs, fs, k = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + k)
        k += len(v)
    return World(name, np.vstack(vs), np.vstack(fs).astype(np.int32), start)


def _room(half: float = 3.0, height: float = 2.0, floor: bool = True, half_y=None) -> list:
    """A closed room of 2*half x 2*half_y m (half_y defaults to half), walls 0.1 m thick, floor
    at z = 0."""
    w = 0.1
    hy = half if half_y is None else half_y
    parts = [
        _box((-half - w, -hy - w, 0.0), (half + w, -hy, height)),
        _box((-half - w, hy, 0.0), (half + w, hy + w, height)),
        _box((-half - w, -hy, 0.0), (-half, hy, height)),
        _box((half, -hy, 0.0), (half + w, hy, height)),
        _box((-half - w, -hy - w, height), (half + w, hy + w, height + w)),
    ]
    if floor:
        parts.append(_box((-half, -hy, -0.1), (half, hy, 0.0)))
    return parts


MOUNT = ((0.0, 0.0, 0.25), 0.04)  # motor offset in base_link, laser offset (the defaults)


def _observe(grid: TraversabilityGrid, world: World, poses, seed: int = 0) -> None:
    """Feed ``grid`` one full nod (tilt -88..88 deg, 2 deg steps) of 360-beam revolutions from each pose
    (x, y, yaw), rays cast in ``world``, range noise 0.5 % of the range (the A2's below 3 m)."""
    rng = np.random.default_rng(seed)
    (mx, my, mz), d = MOUNT
    bearing = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    for x, y, yaw in poses:
        for tilt in np.radians(np.linspace(-88, 88, 89)):
            c, s = np.full(360, math.cos(tilt)), np.full(360, math.sin(tilt))
            ox, oy, oz = tilted_beam_in_motor(np.zeros(360), bearing, c, s, d)
            ex, ey, ez = tilted_beam_in_motor(np.ones(360), bearing, c, s, d)
            o_b = np.column_stack([ox + mx, oy + my, oz + mz])
            d_b = np.column_stack([ex - ox, ey - oy, ez - oz])
            cy, sy = math.cos(yaw), math.sin(yaw)
            R = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
            o = o_b @ R.T + [x, y, 0.0]
            dirs = d_b @ R.T
            dist, _ = world.cast(o, dirs)
            hit = np.isfinite(dist) & (dist <= 6.0)
            r = np.where(hit, dist * (1 + 0.005 * rng.standard_normal(360)), 6.0)
            grid.add(o, o + r[:, None] * dirs, hit, (x, y), 0.0)


def _cls(grid: TraversabilityGrid, x, y) -> np.ndarray:
    return grid.classes_at(np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float)))


POSES = [(0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (-1.0, 0.5, 0.0)]


def test_a_7_cm_rock_is_an_obstacle_and_a_5_mm_bump_is_free():
    rock = _box((1.4, -0.15, 0.0), (1.7, 0.15, 0.07))
    bump = _box((-0.15, 1.3, 0.0), (0.15, 1.6, 0.005))
    world = _world(_room() + [rock, bump])
    grid = TraversabilityGrid(0.10)
    _observe(grid, world, POSES)
    assert (_cls(grid, [1.45, 1.55], [0.0, 0.05]) == OBSTACLE).all()
    xs, ys = np.meshgrid(np.arange(1.45, 1.7, 0.1), np.arange(-0.1, 0.15, 0.1))
    on_rock = _cls(grid, xs.ravel(), ys.ravel())
    assert not (on_rock == FREE).any()  # obstacle, or unknown in its shadow
    assert (_cls(grid, [-0.1, 0.0, 0.1], [1.35, 1.45, 1.55]) == FREE).all()
    # the open floor seen around is free: no false obstacles from the range noise
    xs, ys = np.meshgrid(np.arange(-1.95, 2.0, 0.1), np.arange(-1.95, 2.0, 0.1))
    far = (np.hypot(xs - 1.55, ys) > 0.45) & (np.hypot(xs, ys - 1.45) > 0.45)
    cls = _cls(grid, xs[far], ys[far])
    known = cls[cls != UNKNOWN]
    assert known.size > 0.6 * cls.size
    assert (known == FREE).mean() > 0.99
    # the floor height near the robot is the floor's
    f = grid.floor_near(1.0, -1.0, 0.5)
    assert f is not None and abs(f) < 0.003


def test_only_low_obstacles_are_added_and_walls_are_not_thickened():
    """A wall's foot is tall (the height band maps it), a 7 cm rock is not; the floor beside
    either stays free (only the higher side of a step is an obstacle)."""
    rock = _box((1.4, -0.15, 0.0), (1.7, 0.15, 0.07))
    world = _world(_room(2.5) + [rock])
    grid = TraversabilityGrid(0.10)
    _observe(grid, world, POSES)
    tall = grid.tall()
    cls, x0, y0 = grid.classes()
    r, c = (
        (np.floor((np.array([0.0, 0.0]) - y0) / 0.1)).astype(int),
        (np.floor((np.array([1.55, 1.45]) - x0) / 0.1)).astype(int),
    )
    assert (cls[r, c] == OBSTACLE).all() and not tall[r, c].any()  # the rock: low
    pts, _ = grid.blocked_near(1.5, 0.0, 0.5)
    assert len(pts) >= 2  # ... and handed on
    # the east wall's foot (x = 2.5): obstacle cells there are tall and not handed on
    wall = (cls == OBSTACLE) & (np.abs(x0 + (np.arange(cls.shape[1]) + 0.5) * 0.1 - 2.45) < 0.01)
    assert wall.sum() >= 10 and tall[wall].mean() > 0.9
    pts, _ = grid.blocked_near(2.0, 1.5, 0.8)  # the wall 0.45 m away, the rock 1.4 m
    assert len(pts) <= 1 and len(grid.blocked_near(2.0, 1.5, 0.8, tall=True)[0]) >= 8
    # the floor one cell in from the wall's foot and beside the rock is no obstacle
    ys = np.arange(-1.85, 1.9, 0.1)
    assert not (_cls(grid, np.full(ys.size, 2.35), ys) >= OBSTACLE).any()
    assert (_cls(grid, [1.25, 1.55], [0.0, -0.35]) == FREE).all()  # the rock: x 1.4-1.7, |y| < 0.15


def test_a_pit_is_a_drop_off():
    half = 3.0
    # floor with a 1.0 x 1.2 m hole at x in [1.2, 2.2], y in [-0.6, 0.6], 0.6 m deep
    a, b, c, e = 1.2, 2.2, -0.6, 0.6
    parts = _room(half, floor=False) + [
        _box((-half, -half, -0.1), (a, half, 0.0)),
        _box((b, -half, -0.1), (half, half, 0.0)),
        _box((a, -half, -0.1), (b, c, 0.0)),
        _box((a, e, -0.1), (b, half, 0.0)),
        _box((a, c, -0.7), (b, e, -0.6)),  # the pit's bottom
        _box((a - 0.1, c - 0.1, -0.7), (a, e + 0.1, -0.1)),  # its walls
        _box((b, c - 0.1, -0.7), (b + 0.1, e + 0.1, -0.1)),
        _box((a, c - 0.1, -0.7), (b, c, -0.1)),
        _box((a, e, -0.7), (b, e + 0.1, -0.1)),
    ]
    world = _world(parts)
    grid = TraversabilityGrid(0.10)
    _observe(grid, world, POSES[:2])
    inside = _cls(grid, [1.25, 1.35, 1.25], [0.0, 0.2, -0.3])
    assert np.isin(inside, (DROP, OBSTACLE)).all() and (inside == DROP).any()
    pts, is_drop = grid.blocked_near(1.0, 0.0, 0.5)
    assert is_drop.any()
    # the floor before the rim is free
    assert (_cls(grid, [0.6, 0.8, 0.9], [0.0, 0.3, -0.3]) == FREE).all()


def _ramp_world(deg: float) -> World:
    """Floor z = 0 for x < 1, then a ramp rising at ``deg`` to x = 3.5."""
    t = math.tan(math.radians(deg))
    x1 = 3.5
    parts = _room(4.0, height=3.0, floor=False) + [
        _box((-4.0, -4.0, -0.1), (1.0, 4.0, 0.0)),
        _quad((1.0, -4.0, 0.0), (x1, -4.0, (x1 - 1.0) * t), (x1, 4.0, (x1 - 1.0) * t), (1.0, 4.0, 0.0)),
    ]  # fmt: skip
    return _world(parts)


@pytest.mark.parametrize("deg, ok", [(8.0, True), (25.0, False)])
def test_a_slope_of_8_deg_is_traversable_and_25_deg_not(deg, ok):
    grid = TraversabilityGrid(0.10)
    _observe(grid, _ramp_world(deg), POSES[:2])
    xs, ys = np.meshgrid(np.arange(1.25, 2.3, 0.1), np.arange(-1.05, 1.1, 0.1))
    cls = _cls(grid, xs.ravel(), ys.ravel())
    known = cls != UNKNOWN
    assert known.mean() > 0.8
    free = (cls[known] == FREE).mean()
    if ok:
        assert free > 0.95
    else:
        assert free < 0.05


def _explore(world: World, budget: float, over: dict | None = None):
    """A short exploration of ``world`` on the simulator: (explorer, result, robot)."""
    from muqi_graph.frontend.nav.explorer import Explorer
    from muqi_graph.sim.simulated_robot import SimulatedRobot

    nav = {"time_budget_s": budget, "return_allowance_s": 30.0}
    nav.update((over or {}).get("nav", {}))
    cfg = load_config(None, {**(over or {}), "nav": nav})
    robot = SimulatedRobot(cfg, world)
    ex = Explorer(cfg, budget + 30.0)
    return ex, ex.run(robot), robot


def _rock_room() -> World:
    """A room 14 x 4 m, 2 m high, with rocks 7 cm high on its floor (below the 0.10 m band);
    the robot starts at its west end, facing east: the far end is beyond the lidar's range."""
    rocks = [
        _box((-4.0, -0.3, 0.0), (-3.7, 0.1, 0.07)),
        _box((-2.2, 0.6, 0.0), (-1.8, 0.9, 0.07)),
        _box((-0.5, -0.9, 0.0), (-0.1, -0.5, 0.07)),
        _box((1.0, -0.2, 0.0), (1.3, 0.2, 0.07)),
        _box((2.6, 0.8, 0.0), (3.0, 1.1, 0.07)),
        _box((4.0, -1.0, 0.0), (4.3, -0.6, 0.07)),
    ]
    return _world(_room(7.0, half_y=2.0) + rocks, "rock room", start=(-6.0, 0.0, 0.0))


@pytest.mark.slow
def test_explorer_in_the_rock_room_does_not_collide():
    ex, res, robot = _explore(_rock_room(), 60.0)  # about 1-3 min wall
    assert res.odom_distance_m > 2.0  # it explored
    assert robot.collisions == 0


def test_explorer_in_a_30_m_room_does_not_go_home_at_once():
    """Walls 15 m away are out of the A2's 6 m: the first map holds no wall; the floor does."""
    ex, res, robot = _explore(_world(_room(15.0, height=3.0), "hall"), 40.0)
    assert res.explore_end_s >= 40.0 - 1e-6  # explored until the budget was spent
    assert res.odom_distance_m > 3.0
    assert robot.collisions == 0
