"""Procedurally generated built-in worlds: ground-truth triangle meshes.

Every world is a single closed triangle mesh that bounds the free space the
robot moves in (floor, walls and ceiling/roof are all present), so any ray
cast from a free point hits a surface.  All coordinates are in the world
frame, in metres, z up, with the floor the robot drives on flat at z = 0
(except the ramp's, which rises from z = 0 to a second level).  Triangle
normals (right-hand rule on the vertex order) point into the free space.
Closed obstacles that stand inside the free space (pipes, drums) are
separate closed components whose normals point into the free space too.

The numbers below are the ground truth that accuracy benchmarks compare
against; ``BuiltinWorld.dimensions`` holds exactly these values, and the
generated geometry is built from them (only the mine adds seeded roughness on
top of its nominal dimensions).

``box``
    The thesis' box experiment: one closed box whose interior faces are the
    walls x = -0.44 and x = +0.44 (``length`` 0.88 m), y = -0.255 and
    y = +0.255 (``width`` 0.51 m), the floor z = 0 and the ceiling z = 0.60
    (``height``).  The thesis gives no height: 0.60 m is chosen so that a lidar
    at ~0.3 m sits at mid-height.  Start pose (0, 0, 0); no route.

``corridor``
    A straight, closed building corridor: interior x from -1.0 to 19.0
    (``corridor_length`` 20.0 m, end walls at x = -1 and x = 19), y from -1.0
    to +1.0 (``corridor_width`` 2.0 m), floor z = 0, ceiling z = 2.6
    (``ceiling_height``).  Rectangular full-height columns, 0.30 m along the
    corridor (``column_size``), protrude from the walls every 4.0 m on each
    side (``column_spacing``), alternating: on the +y wall centred at
    x = 1.5, 5.5, 9.5, 13.5, 17.5 with protrusions 0.20, 0.25, 0.15, 0.30,
    0.20 m; on the -y wall centred at x = 3.5, 7.5, 11.5, 15.5 with
    protrusions 0.25, 0.15, 0.30, 0.20 m (``column_protrusion_min`` 0.15,
    ``column_protrusion_max`` 0.30).  Start (0, 0, 0); route out to
    x = 17.5 along y = 0 and back (min clearance 0.70 m).

``basement``
    Modelled on the thesis' UTEC basement; all walls are 0.15 m thick
    (``wall_thickness``), floor z = 0, ceiling z = 2.5 (``ceiling_height``)
    everywhere.  Room A: interior x in [0, 5.0], y in [-2.0, 2.0]
    (``room_a_length`` 5.0, ``room_a_width`` 4.0), with a 0.40 x 0.40 m
    full-height pillar at x in [2.3, 2.7], y in [-0.2, 0.2] (``pillar_size``)
    and three transverse ceiling beams (``beam_width`` 0.25, ``beam_depth``
    0.30, i.e. their underside at z = 2.2) centred at x = 1.0, 2.5, 4.0
    (``beam_spacing`` 1.5).  Door A: an opening through the wall x in
    [5.0, 5.15], y in [-0.55, 0.55] (``door_a_width`` 1.1), z in [0, 2.1]
    (``door_height``).  Corridor: x in [5.15, 7.15], y in [-0.7, 0.7]
    (``corridor_length`` 2.0 between the two door walls, ``corridor_width``
    1.4), carrying a cable tray (solid box x in [5.15, 7.15], y in [0.3, 0.7],
    z in [2.10, 2.18]) and a pipe (cylinder, ``pipe_diameter`` 0.10, axis along
    x at y = -0.45, z = 2.30, 32-sided).  Door B: x in [7.15, 7.30],
    y in [-0.5, 0.5] (``door_b_width`` 1.0), z in [0, 2.1].  Room B: x in
    [7.30, 10.80], y in [-1.5, 1.5] (``room_b_length`` 3.5, ``room_b_width``
    3.0), one transverse beam centred at x = 9.05, and a drum (closed
    cylinder, radius 0.25, height 0.90, 32-sided) standing at (10.4, 1.0).
    The whole interior spans x in [0, 10.8] (``total_length``) and fits in a
    circle of diameter 11.6 m about (5.4, 0) (``enclosing_diameter``).
    Start (0.7, -1.3, 0) in room A; the route loops room A twice (outer loop
    and around the pillar), drives through the corridor, loops room B twice
    and returns (length in ``route_length``, clearance >= 0.50 m).

``mine``
    A cut-and-fill drift network: drifts of nominal width 4.0 m
    (``drift_width``; walls 2.0 m either side of the centre lines), walls
    3.5 m high (``wall_height``) under an elliptical arched back (roof) rising
    to 4.2 m on the centre line (``drift_height``), flat floor z = 0.  Centre
    lines (metres): the main loop through (0, 0), (38, -4), (50, 8), (44, 26),
    (10, 27), (-3, 13) (``loop_length``); an access drift from (-3, 13) to the
    dead end (-20, 15) where the robot starts; a through cross-cut from
    J1 = (19, -2) to J4 = (27, 26.5) splitting the loop into two loops; three
    dead-end cross-cuts J1 -> (21, -18), (50, 8) -> (64, 10) and
    J4 -> (25, 40).  ``drift_length`` is the sum of all centre-line lengths,
    each measured from the junction point on its parent drift's centre line.
    Dead ends are rounded (radius 2 m about the centre-line end) and junction
    corners are filleted (smooth minimum, radius of order 1 m).  Walls and back
    carry smooth seeded roughness (``roughness_rms`` 0.06 m, correlation length
    ~0.5-3 m): horizontal on the walls (fading to zero at the floor, so the
    wall foot is exactly on the nominal outline) and vertical on the back.
    The route starts at the access dead end, drives the whole main loop once,
    into and out of the south dead-end cross-cut, and back to the start.

``ramp``
    Two flat levels of a straight drift joined by an 8 deg ramp (a mine decline runs about
    1:7): drift 4.0 m wide (``drift_width``; walls y = -2.0 and y = +2.0), 3.0 m from floor to
    the flat roof everywhere (``drift_height``; walls and roof follow the floor). Lower level:
    floor z = 0 (``lower_floor_z``) for x in [0, 10.0] (``lower_length``); ramp: x in
    [10.0, 24.2330] (``ramp_x0``, ``ramp_x1``; ``ramp_length`` 14.2330 m horizontally, 14.3711 m
    along the slope, ``ramp_slope_length``) rising 2.0 m (``ramp_rise``) at 8 deg
    (``ramp_angle_deg``): floor z = (x - 10) tan 8 deg; upper level: floor z = 2.0
    (``upper_floor_z``) for x in [24.2330, 34.2330] (``upper_length`` 10.0, ``total_length``
    34.2330). End walls at x = 0 and x = 34.2330. Start (2.0, 0, 0) on the lower level facing
    +x (``start_floor_z`` 0); the route drives up to (31.0, 0) on the upper level and back to
    the start. The only built-in world whose floor is not flat.

``WORLD_NAMES`` is every built-in world (what ``muqi world list/export``, ``muqi simulate
--world``, ``muqi record --world`` and ``muqi evaluate map`` take); ``BUILTIN_WORLD_NAMES`` holds
only the flat ones (one floor at z = 0, the ramp left out: ``TERRAIN_WORLD_NAMES``), for the code
that relies on that floor (a start pose's floor, the plan-slice dimension checks, the reachable
floor cut in horizontal sections).

``seed`` only affects the mine's roughness; box, corridor, basement and ramp are
identical for every seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from muqi_graph.errors import WorldError

__all__ = [
    "BuiltinWorld",
    "BUILTIN_WORLD_NAMES",
    "TERRAIN_WORLD_NAMES",
    "WORLD_NAMES",
    "build_world",
]


@dataclass(frozen=True)
class BuiltinWorld:
    """A built-in ground-truth world.

    Attributes:
        name: world name (one of ``WORLD_NAMES``).
        vertices: (N, 3) float64 vertex positions, world frame, metres, z up,
            floor at z = 0 (the ramp: its lower level; nothing lies below z = 0).
        triangles: (M, 3) int32 vertex indices; normals (right-hand rule) point
            into the free space.
        start_pose: (x m, y m, yaw rad) of the robot's base on the floor.
        route: default survey route, waypoints (x m, y m) in the world frame,
            to be driven in order from ``start_pose`` (the first waypoint lies
            0.25 m ahead of the start, the last one is the start position);
            empty for static experiments.
        dimensions: documented true dimensions in metres (see module docstring).
        description: one paragraph describing the world and its dimensions.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    start_pose: tuple[float, float, float]
    route: tuple[tuple[float, float], ...]
    dimensions: dict[str, float] = field(default_factory=dict)
    description: str = ""


#: the built-in worlds with one flat floor at z = 0
BUILTIN_WORLD_NAMES: tuple[str, ...] = ("box", "corridor", "basement", "mine")
#: built-in worlds whose floor is not flat at z = 0
TERRAIN_WORLD_NAMES: tuple[str, ...] = ("ramp",)
#: every built-in world
WORLD_NAMES: tuple[str, ...] = BUILTIN_WORLD_NAMES + TERRAIN_WORLD_NAMES


def build_world(name: str, seed: int = 0) -> BuiltinWorld:
    """Generate the built-in world ``name`` (deterministic for a given ``seed``).

    Raises:
        WorldError: for an unknown name.
    """
    builders = {
        "box": _build_box,
        "corridor": _build_corridor,
        "basement": _build_basement,
        "mine": _build_mine,
        "ramp": _build_ramp,
    }
    if name not in builders:
        raise WorldError(f"unknown world {name!r}; built-in worlds: {', '.join(WORLD_NAMES)}")
    return builders[name](int(seed))


# ---------------------------------------------------------------------------
# helpers: union of axis-aligned boxes -> interior shell
# ---------------------------------------------------------------------------

Box3 = tuple[float, float, float, float, float, float]  # x0, x1, y0, y1, z0, z1


def _box_shell(
    free: list[Box3],
    solid: list[Box3],
    extra_lines: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]] = ((), (), ()),
) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface bounding (union of ``free`` boxes) minus (union of ``solid`` boxes).

    The space is cut into the rectilinear lattice of all box coordinates (plus
    ``extra_lines``); a lattice cell is free when its centre lies in a free box
    and in no solid box.  Every lattice face between a free and a non-free cell
    becomes two triangles whose normal points into the free cell.  Vertices are
    lattice points, so the result is closed and shares all vertices.

    Returns:
        (vertices (N, 3) float64 m, triangles (M, 3) int32).
    """
    boxes = list(free) + list(solid)
    coords: list[np.ndarray] = []
    for a in range(3):
        lines = [b[2 * a] for b in boxes] + [b[2 * a + 1] for b in boxes] + list(extra_lines[a])
        coords.append(np.unique(np.round(np.asarray(lines, dtype=np.float64), 9)))
    cent = [0.5 * (c[:-1] + c[1:]) for c in coords]
    cx, cy, cz = np.meshgrid(*cent, indexing="ij")

    def inside(b: Box3) -> np.ndarray:
        return (cx > b[0]) & (cx < b[1]) & (cy > b[2]) & (cy < b[3]) & (cz > b[4]) & (cz < b[5])

    mask = np.zeros(cx.shape, dtype=bool)
    for b in free:
        mask |= inside(b)
    for b in solid:
        mask &= ~inside(b)
    pad = np.pad(mask, 1, constant_values=False)
    shape = tuple(len(c) for c in coords)

    quads = []
    for a in range(3):
        b_ax, c_ax = (a + 1) % 3, (a + 2) % 3
        lo = pad.take(np.arange(0, pad.shape[a] - 1), axis=a)
        hi = pad.take(np.arange(1, pad.shape[a]), axis=a)
        sl = [slice(1, -1)] * 3
        sl[a] = slice(None)
        lo, hi = lo[tuple(sl)], hi[tuple(sl)]
        face = lo != hi
        idx = np.argwhere(face)  # (q, j, k) in axis order x, y, z with q along a
        if len(idx) == 0:
            continue
        plus = hi[face]  # free cell on the +a side -> normal +a
        corners = []
        for db, dc in ((0, 0), (1, 0), (1, 1), (0, 1)):
            p = idx.copy()
            p[:, b_ax] += db
            p[:, c_ax] += dc
            corners.append(np.ravel_multi_index(p.T, shape))
        q = np.stack(corners, axis=1)
        q[~plus] = q[~plus][:, ::-1]
        quads.append(q)
    q = np.concatenate(quads)
    tri = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    used, inv = np.unique(tri, return_inverse=True)
    tri = inv.reshape(tri.shape)
    ii, jj, kk = np.unravel_index(used, shape)
    verts = np.stack([coords[0][ii], coords[1][jj], coords[2][kk]], axis=1)
    return verts, tri.astype(np.int32)


def _cylinder(
    center: tuple[float, float, float],
    axis: str,
    radius: float,
    length: float,
    segments: int = 32,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinder (outward normals), axis 'x' or 'z', centred at ``center`` (m)."""
    ang = 2.0 * np.pi * np.arange(segments) / segments
    u, v = radius * np.cos(ang), radius * np.sin(ang)
    h = 0.5 * length
    if axis == "z":
        ring = lambda s: np.stack([u, v, np.full_like(u, s)], axis=1)  # noqa: E731
    elif axis == "x":
        ring = lambda s: np.stack([np.full_like(u, s), u, v], axis=1)  # noqa: E731
    else:
        raise ValueError(axis)
    a0 = {"z": np.array([0.0, 0.0, -h]), "x": np.array([-h, 0.0, 0.0])}[axis]
    verts = np.concatenate([ring(-h), ring(h), [a0, -a0]]) + np.asarray(center)
    n = segments
    i = np.arange(n)
    j = (i + 1) % n
    # ring parameterisation (u, v) is right-handed about the +axis direction
    side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    cap0 = np.stack([np.full(n, 2 * n), j, i], 1)
    cap1 = np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)
    return verts, np.concatenate([side, cap0, cap1]).astype(np.int32)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, tris, off = [], [], 0
    for v, t in parts:
        verts.append(v)
        tris.append(t + off)
        off += len(v)
    return (
        np.ascontiguousarray(np.concatenate(verts), dtype=np.float64),
        np.ascontiguousarray(np.concatenate(tris), dtype=np.int32),
    )


def _ahead(pose: tuple[float, float, float], d: float = 0.25) -> tuple[float, float]:
    return (
        round(pose[0] + d * np.cos(pose[2]), 6),
        round(pose[1] + d * np.sin(pose[2]), 6),
    )


def _route_length(start: tuple[float, float, float], route) -> float:
    pts = np.array([start[:2], *route], dtype=np.float64)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


# ---------------------------------------------------------------------------
# box
# ---------------------------------------------------------------------------


def _build_box(seed: int) -> BuiltinWorld:
    hx, hy, hz = 0.44, 0.255, 0.60
    # Extra lattice lines keep triangle diagonals away from the axis rays
    # through (0, 0, 0.3); they do not change the geometry.
    v, t = _box_shell(
        [(-hx, hx, -hy, hy, 0.0, hz)],
        [],
        extra_lines=((-0.17, 0.21), (-0.09, 0.12), (0.17, 0.41)),
    )
    dims = {"length": 2 * hx, "width": 2 * hy, "height": hz, "wall_x": hx, "wall_y": hy}
    desc = (
        "The thesis' box experiment: a closed box whose interior walls are at "
        "x = +-0.44 m and y = +-0.255 m (0.88 m x 0.51 m), floor z = 0 and ceiling "
        "z = 0.60 m (the thesis gives no height; 0.60 m puts a lidar at ~0.3 m at "
        "mid-height). The robot stands at the origin facing +x; static, no route."
    )
    return BuiltinWorld("box", v, t, (0.0, 0.0, 0.0), (), dims, desc)


# ---------------------------------------------------------------------------
# corridor
# ---------------------------------------------------------------------------

_CORRIDOR_COLUMNS = (
    # (x centre, side +1/-1, protrusion)
    (1.5, +1, 0.20),
    (5.5, +1, 0.25),
    (9.5, +1, 0.15),
    (13.5, +1, 0.30),
    (17.5, +1, 0.20),
    (3.5, -1, 0.25),
    (7.5, -1, 0.15),
    (11.5, -1, 0.30),
    (15.5, -1, 0.20),
)


def _build_corridor(seed: int) -> BuiltinWorld:
    x0, x1, hw, h, cs = -1.0, 19.0, 1.0, 2.6, 0.30
    solid = []
    for xc, side, p in _CORRIDOR_COLUMNS:
        ys = sorted((side * (hw - p), side * (hw + 0.5)))
        solid.append((xc - cs / 2, xc + cs / 2, ys[0], ys[1], -0.5, h + 0.5))
    v, t = _box_shell([(x0, x1, -hw, hw, 0.0, h)], solid)
    start = (0.0, 0.0, 0.0)
    route = (_ahead(start), (17.5, 0.0), (0.0, 0.0))
    prot = [c[2] for c in _CORRIDOR_COLUMNS]
    dims = {
        "corridor_length": x1 - x0,
        "corridor_width": 2 * hw,
        "ceiling_height": h,
        "x_min": x0,
        "x_max": x1,
        "column_size": cs,
        "column_spacing": 4.0,
        "column_protrusion_min": min(prot),
        "column_protrusion_max": max(prot),
        "route_length": _route_length(start, route),
    }
    desc = (
        "A straight closed building corridor, 20.0 m long (interior x from -1 to 19 m), "
        "2.0 m wide (walls at y = +-1.0 m), ceiling 2.6 m, with 0.30 m wide rectangular "
        "columns protruding 0.15-0.30 m from the walls every 4 m on each side, "
        "alternating (+y wall at x = 1.5, 5.5, ... 17.5; -y wall at x = 3.5, ... 15.5). "
        "The robot starts at the origin facing +x and drives to x = 17.5 along y = 0 "
        "and back."
    )
    return BuiltinWorld("corridor", v, t, start, route, dims, desc)


# ---------------------------------------------------------------------------
# basement
# ---------------------------------------------------------------------------


def _build_basement(seed: int) -> BuiltinWorld:
    H, wt, door_h = 2.5, 0.15, 2.1
    a_len, a_wid = 5.0, 4.0
    c_len, c_wid = 2.0, 1.4
    b_len, b_wid = 3.5, 3.0
    da, db = 1.1, 1.0
    xa1 = a_len  # room A: [0, 5]
    xc0, xc1 = xa1 + wt, xa1 + wt + c_len  # corridor: [5.15, 7.15]
    xb0 = xc1 + wt  # room B: [7.30, 10.80]
    xb1 = xb0 + b_len
    free = [
        (0.0, xa1, -a_wid / 2, a_wid / 2, 0.0, H),
        (xa1, xc0, -da / 2, da / 2, 0.0, door_h),
        (xc0, xc1, -c_wid / 2, c_wid / 2, 0.0, H),
        (xc1, xb0, -db / 2, db / 2, 0.0, door_h),
        (xb0, xb1, -b_wid / 2, b_wid / 2, 0.0, H),
    ]
    bw, bd = 0.25, 0.30
    beams_a = (1.0, 2.5, 4.0)
    beam_b = 0.5 * (xb0 + xb1)
    solid = [(2.3, 2.7, -0.2, 0.2, -0.5, H + 0.5)]  # pillar
    for xc in beams_a:
        solid.append((xc - bw / 2, xc + bw / 2, -a_wid / 2 - 0.5, a_wid / 2 + 0.5, H - bd, H + 0.5))
    solid.append(
        (beam_b - bw / 2, beam_b + bw / 2, -b_wid / 2 - 0.5, b_wid / 2 + 0.5, H - bd, H + 0.5)
    )
    solid.append((xc0, xc1, 0.3, c_wid / 2 + 0.5, 2.10, 2.18))  # cable tray
    shell = _box_shell(free, solid)
    pipe_r, pipe_y, pipe_z = 0.05, -0.45, 2.30
    # the pipe's ends are buried 0.05 m inside the door walls (above the lintels)
    pipe = _cylinder((0.5 * (xc0 + xc1), pipe_y, pipe_z), "x", pipe_r, c_len + 0.1)
    drum = _cylinder((10.4, 1.0, 0.45), "z", 0.25, 0.90)
    v, t = _merge([shell, pipe, drum])

    start = (0.7, -1.3, 0.0)
    loop_a = [(4.3, -1.3), (4.3, 1.3), (0.7, 1.3), (0.7, -1.3)]
    loop_pillar = [(1.4, -0.8), (3.6, -0.8), (3.6, 0.8), (1.4, 0.8), (1.4, -0.8), (3.6, -0.8)]
    loop_b = [(7.9, -0.8), (9.6, -0.8), (9.6, 0.8), (7.9, 0.8)]
    route = tuple(
        [_ahead(start)]
        + loop_a
        + loop_pillar
        + [(4.4, 0.0), (7.9, 0.0)]
        + loop_b
        + loop_b
        + [(7.9, 0.0), (4.4, 0.0)]
        + [(4.3, 1.3), (0.7, 1.3), (start[0], start[1])]
    )
    dims = {
        "room_a_length": a_len,
        "room_a_width": a_wid,
        "room_b_length": b_len,
        "room_b_width": b_wid,
        "corridor_length": c_len,
        "corridor_width": c_wid,
        "ceiling_height": H,
        "door_a_width": da,
        "door_b_width": db,
        "door_height": door_h,
        "wall_thickness": wt,
        "beam_width": bw,
        "beam_depth": bd,
        "beam_spacing": 1.5,
        "pillar_size": 0.4,
        "pipe_diameter": 2 * pipe_r,
        "drum_diameter": 0.5,
        "drum_height": 0.9,
        "total_length": xb1,
        "enclosing_diameter": 11.6,
        "route_length": _route_length(start, route),
    }
    desc = (
        "A basement modelled on the thesis' UTEC basement: room A (5.0 x 4.0 m, interior "
        "x 0..5, y -2..2, with a 0.4 m pillar at its centre and three transverse ceiling "
        "beams 0.25 m wide, 0.30 m deep every 1.5 m) joined through a 1.1 m door in a "
        "0.15 m wall to a 2.0 m long, 1.4 m wide corridor (cable tray and a 0.10 m pipe "
        "below the ceiling) that opens through a 1.0 m door into room B (3.5 x 3.0 m, "
        "x 7.3..10.8, y -1.5..1.5, one beam, a drum of 0.5 m diameter). Doors are 2.1 m "
        "high, the ceiling is at 2.5 m, the floor at z = 0; the interior spans 10.8 m and "
        "fits in an 11.6 m circle. The robot starts in room A at (0.7, -1.3) facing +x; "
        f"the {dims['route_length']:.1f} m route loops room A twice, crosses to room B, "
        "loops it twice and returns."
    )
    return BuiltinWorld("basement", v, t, start, route, dims, desc)


# ---------------------------------------------------------------------------
# mine
# ---------------------------------------------------------------------------

_MINE_LOOP = ((0.0, 0.0), (38.0, -4.0), (50.0, 8.0), (44.0, 26.0), (10.0, 27.0), (-3.0, 13.0))
_MINE_J1 = (19.0, -2.0)  # midpoint of loop edge (0,0)-(38,-4)
_MINE_J4 = (27.0, 26.5)  # midpoint of loop edge (44,26)-(10,27)
_MINE_DRIFTS = {
    "loop": _MINE_LOOP + (_MINE_LOOP[0],),
    "access": ((-3.0, 13.0), (-20.0, 15.0)),
    "through_crosscut": (_MINE_J1, _MINE_J4),
    "south_crosscut": (_MINE_J1, (21.0, -18.0)),
    "east_crosscut": ((50.0, 8.0), (64.0, 10.0)),
    "north_crosscut": (_MINE_J4, (25.0, 40.0)),
}


def _polyline_length(p) -> float:
    p = np.asarray(p, dtype=np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _dist_to_polyline(px: np.ndarray, py: np.ndarray, poly) -> np.ndarray:
    """Euclidean distance (m) from points to a 2D polyline."""
    poly = np.asarray(poly, dtype=np.float64)
    d = np.full(px.shape, np.inf)
    for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:]):
        ex, ey = bx - ax, by - ay
        t = np.clip(((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey), 0.0, 1.0)
        d = np.minimum(d, np.hypot(px - ax - t * ex, py - ay - t * ey))
    return d


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(k - np.abs(a - b), 0.0, None) / k
    return np.minimum(a, b) - h * h * k * 0.25


def _fill_contour(f: np.ndarray, x0: float, y0: float, h: float, tclamp: float = 0.02):
    """Triangulate the region f < 0 of a grid field (marching squares, filled).

    ``f[i, j]`` is sampled at (x0 + i h, y0 + j h).  Vertices are the inside grid
    nodes and the zero crossings on grid edges (linear interpolation, clamped to
    [tclamp, 1 - tclamp] to avoid slivers).  Each cell's inside part is a convex
    polygon (or two triangles for a split saddle) fanned into triangles that
    are counter-clockwise seen from +z.  Edge points are shared between cells,
    so the triangulation is conforming.

    Returns:
        xy (N, 2) float64, tri (M, 3) int64, node_of_vertex (N,) int64 (flat grid
        node index, -1 for edge points).
    """
    nx, ny = f.shape
    ins = f < 0
    n_node = int(ins.sum())
    node_id = np.full((nx, ny), -1, dtype=np.int64)
    node_id[ins] = np.arange(n_node)
    ii, jj = np.nonzero(ins)
    xy = [np.stack([x0 + ii * h, y0 + jj * h], axis=1)]
    node_of_vertex = [np.ravel_multi_index((ii, jj), (nx, ny))]
    off = n_node

    def edge_points(fa, fb, ia, ja, axis):
        nonlocal off
        ch = (fa < 0) != (fb < 0)
        ids = np.full(fa.shape, -1, dtype=np.int64)
        cnt = int(ch.sum())
        ids[ch] = np.arange(off, off + cnt)
        off += cnt
        a, b = fa[ch], fb[ch]
        t = np.clip(a / (a - b), tclamp, 1.0 - tclamp)
        ei, ej = ia[ch].astype(np.float64), ja[ch].astype(np.float64)
        if axis == 0:
            ei = ei + t
        else:
            ej = ej + t
        xy.append(np.stack([x0 + ei * h, y0 + ej * h], axis=1))
        node_of_vertex.append(np.full(cnt, -1, dtype=np.int64))
        return ids

    gi, gj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    hid = edge_points(f[:-1, :], f[1:, :], gi[:-1, :], gj[:-1, :], 0)  # (nx-1, ny)
    vid = edge_points(f[:, :-1], f[:, 1:], gi[:, :-1], gj[:, :-1], 1)  # (nx, ny-1)
    seq = np.stack(
        [
            node_id[:-1, :-1],
            hid[:, :-1],
            node_id[1:, :-1],
            vid[1:, :],
            node_id[1:, 1:],
            hid[:, 1:],
            node_id[:-1, 1:],
            vid[:-1, :],
        ],
        axis=-1,
    ).reshape(-1, 8)
    valid = seq >= 0
    code = (valid * (1 << np.arange(8))).sum(axis=1)
    centre = 0.25 * (f[:-1, :-1] + f[1:, :-1] + f[1:, 1:] + f[:-1, 1:]).ravel()
    tris = []
    saddle02 = 0b10111011  # c0, c2 inside
    saddle13 = 0b11101110  # c1, c3 inside
    for c in np.unique(code):
        sel = np.nonzero(code == c)[0]
        if c in (saddle02, saddle13):
            split = sel[centre[sel] >= 0]
            sel = sel[centre[sel] < 0]
            if len(split):
                pairs = ((7, 0, 1), (3, 4, 5)) if c == saddle02 else ((1, 2, 3), (5, 6, 7))
                for p in pairs:
                    tris.append(seq[split][:, list(p)])
            if not len(sel):
                continue
        pos = [k for k in range(8) if (c >> k) & 1]
        if len(pos) < 3:
            continue
        poly = seq[sel][:, pos]
        for k in range(1, len(pos) - 1):
            tris.append(poly[:, [0, k, k + 1]])
    return (
        np.concatenate(xy),
        np.concatenate(tris).astype(np.int64),
        np.concatenate(node_of_vertex),
    )


def _noise_field(
    rng: np.random.Generator, rms: float, lam_min: float, lam_max: float, n_modes: int = 48
):
    """Smooth random 3D field (sum of random plane waves), RMS ``rms`` (m)."""
    dirs = rng.normal(size=(n_modes, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lam = np.exp(rng.uniform(np.log(lam_min), np.log(lam_max), n_modes))
    k = dirs * (2.0 * np.pi / lam)[:, None]
    phase = rng.uniform(0.0, 2.0 * np.pi, n_modes)
    amp = lam**0.5  # more energy at longer wavelengths
    amp *= rms / np.sqrt(0.5 * np.sum(amp**2))

    def f(p: np.ndarray) -> np.ndarray:
        return np.cos(p @ k.T + phase) @ amp

    return f


@dataclass(frozen=True)
class MineChange:
    """Excavation and convergence between two surveys of the built-in mine (for change tests).

    Attributes:
        face_advance_m: the south cross-cut's dead-end face moved this far along the drift, m.
        wall_shift_m: one wall moved this far into the void (convergence), m.
        wall_span_m: length of wall moved by the full ``wall_shift_m`` (cosine ramps of 1 m on
            either side), centred on the loop edge (38, -4) -> (50, 8), on its outer (south-east)
            side.
    """

    face_advance_m: float = 0.0
    wall_shift_m: float = 0.0
    wall_span_m: float = 10.0


MINE_MOVED_WALL = ((38.0, -4.0), (50.0, 8.0))  # the loop edge whose outer wall MineChange moves


def mine_wall_shift(xy: np.ndarray, change: MineChange) -> np.ndarray:
    """Convergence of MineChange at (N, 2) points, m (0 away from the moved wall), as a weight.

    Returns (N,) the shift into the void in metres: ``wall_shift_m`` on the outer side of
    ``MINE_MOVED_WALL`` within ``wall_span_m`` about its midpoint, ramping to 0 over 1 m.
    """
    a, b = (np.asarray(p, dtype=float) for p in MINE_MOVED_WALL)
    length = float(np.linalg.norm(b - a))
    u = (b - a) / length
    n_left = np.array([-u[1], u[0]])
    rel = np.asarray(xy, dtype=float) - a
    along = rel @ u - 0.5 * length
    side = rel @ n_left
    half = 0.5 * change.wall_span_m
    over = np.clip((np.abs(along) - half) / 1.0, 0.0, 1.0)
    w = 0.5 * (1.0 + np.cos(np.pi * over))
    w[(side > -0.5) | (side < -3.0)] = 0.0
    return change.wall_shift_m * w


def build_mine(seed: int = 0, change: MineChange | None = None) -> BuiltinWorld:
    """The built-in mine, optionally as resurveyed after ``change`` (same rock roughness)."""
    return _build_mine(int(seed), change)


def _build_mine(seed: int, change: MineChange | None = None) -> BuiltinWorld:
    rng = np.random.default_rng(seed)
    width, wall_h, crown = 4.0, 3.5, 4.2
    half = 0.5 * width
    cell = 0.25
    rough_rms = 0.06
    n_levels = 12

    pts = np.concatenate([np.asarray(p) for p in _MINE_DRIFTS.values()])
    lo = pts.min(axis=0) - half - 3.0  # of the unchanged drifts: a change keeps the same grid
    hi = pts.max(axis=0) + half + 3.0
    drifts = dict(_MINE_DRIFTS)
    if change is not None and change.face_advance_m:
        j1, end = (np.asarray(p, dtype=float) for p in _MINE_DRIFTS["south_crosscut"])
        new_end = end + change.face_advance_m * (end - j1) / np.linalg.norm(end - j1)
        drifts["south_crosscut"] = (_MINE_J1, (float(new_end[0]), float(new_end[1])))
    nx = int(np.ceil((hi[0] - lo[0]) / cell)) + 1
    ny = int(np.ceil((hi[1] - lo[1]) / cell)) + 1
    gx, gy = np.meshgrid(lo[0] + cell * np.arange(nx), lo[1] + cell * np.arange(ny), indexing="ij")
    # signed distance to the drift outline (negative inside): exact per drift,
    # smooth minimum across drifts (fillets at junctions), light Gaussian blur
    f = None
    for poly in drifts.values():
        d = _dist_to_polyline(gx, gy, poly) - half
        f = d if f is None else _smin(f, d, 1.5)
    from scipy import ndimage  # only the mine needs it; importing scipy costs 0.3 s of start-up

    f = ndimage.gaussian_filter(f, sigma=0.4 / cell, mode="nearest")

    xy, ftri, node_of = _fill_contour(f, float(lo[0]), float(lo[1]), cell)
    n_f = len(xy)

    # boundary edges of the floor (used once), directed with the inside on the left
    e = np.concatenate([ftri[:, [0, 1]], ftri[:, [1, 2]], ftri[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n_f + np.maximum(e[:, 0], e[:, 1])
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    bedge = e[cnt[inv] == 1]
    bverts = np.unique(bedge)
    bpos = np.full(n_f, -1, dtype=np.int64)
    bpos[bverts] = np.arange(len(bverts))
    n_b = len(bverts)

    # outward (into rock) 2D normals at boundary vertices
    dvec = xy[bedge[:, 1]] - xy[bedge[:, 0]]
    en = np.stack([dvec[:, 1], -dvec[:, 0]], axis=1)
    en /= np.linalg.norm(en, axis=1, keepdims=True)
    vn = np.zeros((n_b, 2))
    np.add.at(vn, bpos[bedge[:, 0]], en)
    np.add.at(vn, bpos[bedge[:, 1]], en)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)

    noise_h = _noise_field(rng, rough_rms, 0.5, 3.0)
    noise_v = _noise_field(rng, rough_rms, 0.5, 3.0)

    # roof: arched over the distance to the wall, interior vertices
    flat = f.ravel()
    depth = np.zeros(n_f)
    is_node = node_of >= 0
    depth[is_node] = -flat[node_of[is_node]]
    s = np.clip(depth / half, 0.0, 1.0)
    roof_z = wall_h + (crown - wall_h) * np.sqrt(1.0 - (1.0 - s) ** 2)
    gfx, gfy = np.gradient(f, cell)
    g = np.zeros((n_f, 2))
    g[is_node, 0] = gfx.ravel()[node_of[is_node]]
    g[is_node, 1] = gfy.ravel()[node_of[is_node]]
    gn = np.linalg.norm(g, axis=1, keepdims=True)
    g = np.where(gn > 1e-9, g / np.maximum(gn, 1e-12), 0.0)
    roof_xyz = np.column_stack([xy, roof_z])
    fade = np.clip(1.0 - depth / 1.0, 0.0, 1.0)
    dh = noise_h(roof_xyz) * fade
    dv = noise_v(roof_xyz)
    roof = roof_xyz.copy()
    roof[:, :2] += g * dh[:, None]
    roof[:, 2] += dv
    # boundary roof vertices are the wall tops
    bxy = xy[bverts]
    ztop = wall_h + noise_v(np.column_stack([bxy, np.full(n_b, wall_h)]))

    levels = []
    for k in range(1, n_levels + 1):
        z = ztop * (k / n_levels)
        p = np.column_stack([bxy, z])
        ramp = np.clip(z / 0.6, 0.0, 1.0)
        ramp = ramp * ramp * (3.0 - 2.0 * ramp)
        p[:, :2] += vn * (noise_h(p) * ramp)[:, None]
        levels.append(p)
    if change is not None and change.wall_shift_m:  # after the roughness: the same rock, moved
        move = vn * mine_wall_shift(bxy, change)[:, None]
        for p in levels:
            p[:, :2] -= move
        xy = xy.copy()
        xy[bverts] -= move  # the wall foot on the floor moves with the wall
    roof[bverts] = levels[-1]

    floor = np.column_stack([xy, np.zeros(n_f)])
    wall_off = 2 * n_f
    verts = np.concatenate([floor, roof] + levels[:-1])

    def level_id(b_ids: np.ndarray, k: int) -> np.ndarray:
        if k == 0:
            return b_ids
        if k == n_levels:
            return n_f + b_ids
        return wall_off + (k - 1) * n_b + bpos[b_ids]

    wall_tris = []
    a_ids, b_ids = bedge[:, 0], bedge[:, 1]
    for k in range(n_levels):
        a0, a1 = level_id(a_ids, k), level_id(a_ids, k + 1)
        b0, b1 = level_id(b_ids, k), level_id(b_ids, k + 1)
        wall_tris.append(np.stack([a0, a1, b1], axis=1))
        wall_tris.append(np.stack([a0, b1, b0], axis=1))
    tris = np.concatenate([ftri, ftri[:, ::-1] + n_f] + wall_tris).astype(np.int32)

    drift_length = sum(_polyline_length(p) for p in drifts.values())
    loop_length = _polyline_length(_MINE_DRIFTS["loop"])

    # route: access dead end -> whole loop (with the south dead end) -> back
    access = np.asarray(_MINE_DRIFTS["access"])
    u = access[1] - access[0]
    u /= np.linalg.norm(u)
    start_xy = access[1] - 4.0 * u
    yaw = float(np.arctan2(-u[1], -u[0]))
    start = (round(float(start_xy[0]), 6), round(float(start_xy[1]), 6), yaw)
    south = np.asarray(_MINE_DRIFTS["south_crosscut"])
    sv = south[1] - south[0]
    south_end = south[1] - 3.0 * sv / np.linalg.norm(sv)
    L = _MINE_LOOP
    route = (
        _ahead(start),
        L[5],
        L[0],
        _MINE_J1,
        (round(float(south_end[0]), 6), round(float(south_end[1]), 6)),
        _MINE_J1,
        L[1],
        L[2],
        L[3],
        _MINE_J4,
        L[4],
        L[5],
        (start[0], start[1]),
    )
    dims = {
        "drift_width": width,
        "drift_height": crown,
        "wall_height": wall_h,
        "drift_length": drift_length,
        "loop_length": loop_length,
        "roughness_rms": rough_rms,
        "grid_cell": cell,
        "route_length": _route_length(start, route),
    }
    desc = (
        "A cut-and-fill underground mine drift network: 4.0 m wide drifts with 3.5 m "
        "rough rock walls under an arched back rising to 4.2 m on the centre line, flat "
        f"floor z = 0. A {loop_length:.1f} m main loop (split in two by a through "
        "cross-cut), an access drift and three dead-end cross-cuts give "
        f"{drift_length:.1f} m of drift centre line within about 90 x 65 m. Walls and back "
        "carry smooth seeded roughness (0.06 m RMS). The robot starts near the access "
        f"dead end facing into the mine; the {dims['route_length']:.1f} m route drives "
        "the whole main loop once, into the south dead-end cross-cut and back to the start."
    )
    return BuiltinWorld(
        "mine",
        np.ascontiguousarray(verts, dtype=np.float64),
        np.ascontiguousarray(tris),
        start,
        route,
        dims,
        desc,
    )


# ---------------------------------------------------------------------------
# ramp
# ---------------------------------------------------------------------------

RAMP_ANGLE_DEG = 8.0


def _build_ramp(seed: int) -> BuiltinWorld:
    """Two flat levels joined by an 8 deg ramp (see the module docstring)."""
    width, height, rise = 4.0, 3.0, 2.0
    lower_len, upper_len = 10.0, 10.0
    tan_a = float(np.tan(np.radians(RAMP_ANGLE_DEG)))
    ramp_len = rise / tan_a
    x0, x1 = lower_len, lower_len + ramp_len
    x_end = x1 + upper_len
    hw = 0.5 * width

    def floor_z(x: np.ndarray) -> np.ndarray:
        return np.clip((x - x0) * tan_a, 0.0, rise)

    step = 0.5  # m between mesh lines (the kinks x0, x1 are lines)
    xs = np.unique(np.round(np.concatenate([np.arange(0.0, x_end, step), [x0, x1, x_end]]), 9))
    ys = np.linspace(-hw, hw, int(round(width / step)) + 1)
    fs = np.linspace(0.0, 1.0, int(round(height / step)) + 1)  # fraction of the height, walls
    verts: dict[tuple[float, float, float], int] = {}
    tris: list[tuple[int, int, int]] = []

    def vid(p: tuple[float, float, float]) -> int:
        key = (round(p[0], 9), round(p[1], 9), round(p[2], 9))
        if key not in verts:
            verts[key] = len(verts)
        return verts[key]

    def quad(a, b, c, d) -> None:  # corners in order, right-hand normal into the free space
        ia, ib, ic, id_ = vid(a), vid(b), vid(c), vid(d)
        tris.append((ia, ib, ic))
        tris.append((ia, ic, id_))

    fz = floor_z(xs)
    for i in range(len(xs) - 1):
        xa, xb, za, zb = xs[i], xs[i + 1], fz[i], fz[i + 1]
        for j in range(len(ys) - 1):
            ya, yb = ys[j], ys[j + 1]
            quad((xa, ya, za), (xb, ya, zb), (xb, yb, zb), (xa, yb, za))  # floor, normal up
            ha, hb = za + height, zb + height
            quad((xa, ya, ha), (xa, yb, ha), (xb, yb, hb), (xb, ya, hb))  # roof, normal down
        for k in range(len(fs) - 1):
            fa, fb = fs[k], fs[k + 1]
            # wall y = -hw, normal +y; wall y = +hw, normal -y
            quad(
                (xa, -hw, za + fa * height),
                (xa, -hw, za + fb * height),
                (xb, -hw, zb + fb * height),
                (xb, -hw, zb + fa * height),
            )
            quad(
                (xa, hw, za + fa * height),
                (xb, hw, zb + fa * height),
                (xb, hw, zb + fb * height),
                (xa, hw, za + fb * height),
            )
    for j in range(len(ys) - 1):
        ya, yb = ys[j], ys[j + 1]
        for k in range(len(fs) - 1):
            za, zb = fs[k] * height, fs[k + 1] * height
            quad((0.0, ya, za), (0.0, yb, za), (0.0, yb, zb), (0.0, ya, zb))  # x = 0, normal +x
            quad(  # x = x_end, normal -x
                (x_end, ya, rise + za),
                (x_end, ya, rise + zb),
                (x_end, yb, rise + zb),
                (x_end, yb, rise + za),
            )
    v = np.array(list(verts), dtype=np.float64)
    t = np.array(tris, dtype=np.int32)
    start = (2.0, 0.0, 0.0)
    route = (_ahead(start), (31.0, 0.0), (start[0], start[1]))
    dims = {
        "drift_width": width,
        "drift_height": height,
        "lower_floor_z": 0.0,
        "upper_floor_z": rise,
        "ramp_rise": rise,
        "ramp_angle_deg": RAMP_ANGLE_DEG,
        "lower_length": lower_len,
        "ramp_x0": x0,
        "ramp_x1": x1,
        "ramp_length": ramp_len,
        "ramp_slope_length": float(np.hypot(ramp_len, rise)),
        "upper_length": upper_len,
        "total_length": x_end,
        "start_floor_z": 0.0,
        "route_length": _route_length(start, route),
    }
    desc = (
        "A straight 4.0 m wide drift on two levels joined by an 8 deg ramp: the lower level "
        f"(floor z = 0) for x in [0, {x0:.1f}], the ramp rising 2.0 m over {ramp_len:.2f} m "
        f"(x {x0:.1f}..{x1:.2f}, floor z = (x - {x0:.0f}) tan 8 deg), the upper level (floor "
        f"z = 2.0) for x in [{x1:.2f}, {x_end:.2f}]; walls y = +-2.0, flat roof 3.0 m above the "
        "floor everywhere, end walls at both ends. The robot starts on the lower level at "
        f"(2, 0) facing +x; the {dims['route_length']:.1f} m route drives up to (31, 0) on the "
        "upper level and back."
    )
    return BuiltinWorld("ramp", v, t, start, route, dims, desc)
