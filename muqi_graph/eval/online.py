"""Online-side figures of a mission bag: coverage over time, collisions, PF pose error.

Read from what the robot recorded (``muqi explore`` writes ``/map`` and ``/pf/pose``; the
simulator writes ``collision`` and ``mission_end`` events on ``/muqi/events``):

* **coverage over time** (``/map``, nav_msgs/OccupancyGrid in the PF's ``map`` frame = the odom
  frame at the start): known area (cells not -1) in m2 at every map message; with the bag's world
  (a built-in name, or a world file the ``mission_start`` event names that is found from here) and
  ``T_world_odom``, also the fraction of the *reachable floor* that is known:

  - the flat built-in worlds (``World.flat_floor``, one floor at z = 0): 5 cm cells of the
    world's horizontal sections at ``floor_z`` + 0.05 / 0.20 / 0.35 m that are farther than the
    robot's ``collision_radius`` from every section segment and 8-connected to the start
    (:func:`reachable_floor`; their published figures are of this definition);
  - every other world (the ``ramp``, mesh files, compositions of tiles): the *traversable floor*
    (:func:`traversable_floor`): 5 cm cells where :meth:`World.floor_heights` finds a floor (the
    top one where levels overlap) with the robot's ``collision_max_height`` free above it,
    sloping at most :data:`MAX_SLOPE_DEG` (central differences over 10 cm), no step between
    4-neighbours higher than the simulator's ``max_step`` beyond what that slope allows (the
    simulator's own rule, ``sim/terrain.py``), farther than ``collision_radius`` from every cell
    that fails these, and 8-connected to the start (the odometry origin, ``T_world_odom``);
* **collisions**: the simulator's ``collision`` events (time, position in the world) and the
  ``mission_end`` count;
* **PF pose error** (``/pf/pose``, the best particle's pose after each used scan): position and
  yaw error against ``/ground_truth/odom`` taken into the odom frame, no alignment
  (:func:`muqi_graph.eval.pf_replay.pose_error`).

Loop-closure precision and recall come from the run folder's ``loops.csv``
(:func:`muqi_graph.eval.run_eval.loop_figures`). What a bag does not allow is returned in
``not_computed`` with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import BagError

MAP_TOPIC = "/map"
PF_POSE_TOPIC = "/pf/pose"
FLOOR_CELL = 0.05  # m
SECTION_HEIGHTS = (0.05, 0.20, 0.35)  # m above floor_z
MAX_SLOPE_DEG = 15.0  # issue 20: the slopes the base drives (mine declines: about 8 deg)
_SAMPLE_OFFSET = (1.3e-4, 0.7e-4)  # m, see traversable_floor
CURVE_STEP_S = 5.0  # coverage curve: one point per this much time (and the last map)


@dataclass
class OnlineEvaluation:
    """``figures`` (JSON-ready), ``not_computed`` (what -> why) and the coverage curve (t s, known
    m2, fraction of the reachable floor or NaN) for plotting."""

    figures: dict[str, Any]
    not_computed: dict[str, str]
    curve: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def section_segments(vertices: np.ndarray, triangles: np.ndarray, z: float) -> np.ndarray:
    """Segments (S, 2, 2) where the plane at height ``z`` cuts the triangles, (x, y) m."""
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)]  # (M, 3, 3)
    above = v[:, :, 2] > z
    k = above.sum(axis=1)
    v, above = v[(k == 1) | (k == 2)], above[(k == 1) | (k == 2)]
    # the lone vertex (the one on its own side) and the other two: both cut edges start at it
    lone = np.where(above.sum(axis=1) == 1, np.argmax(above, axis=1), np.argmin(above, axis=1))
    a = v[np.arange(len(v)), lone]
    b = v[np.arange(len(v)), (lone + 1) % 3]
    c = v[np.arange(len(v)), (lone + 2) % 3]

    def cut(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        u = (z - p[:, 2]) / (q[:, 2] - p[:, 2])
        return p[:, :2] + u[:, None] * (q[:, :2] - p[:, :2])

    return np.stack([cut(a, b), cut(a, c)], axis=1)


def reachable_floor(
    world: Any, radius: float, cell: float = FLOOR_CELL
) -> tuple[np.ndarray, float, float]:
    """(mask (H, W) of reachable floor cells, x0, y0 of the grid's lower-left corner), world
    frame."""
    from scipy import ndimage

    sections = [
        section_segments(world.vertices, world.triangles, world.floor_z + h)
        for h in SECTION_HEIGHTS
    ]
    segs = np.concatenate([s for s in sections if len(s)])
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    n = np.maximum(2, np.ceil(length / (cell / 3)).astype(int) + 1)
    u = np.concatenate([np.linspace(0, 1, k) for k in n])
    seg_of = np.repeat(np.arange(len(segs)), n)
    pts = segs[seg_of, 0] + u[:, None] * (segs[seg_of, 1] - segs[seg_of, 0])
    lo = pts.min(axis=0) - 0.5
    W, H = np.ceil((pts.max(axis=0) + 0.5 - lo) / cell).astype(int)
    wall = np.zeros((H, W), bool)
    c = ((pts - lo) / cell).astype(int)
    wall[c[:, 1], c[:, 0]] = True
    free = ndimage.distance_transform_edt(~wall, sampling=cell) > radius
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), int))
    sx, sy, _ = world.start_pose
    start = labels[int((sy - lo[1]) / cell), int((sx - lo[0]) / cell)]
    if start == 0:
        return np.zeros_like(free), float(lo[0]), float(lo[1])
    return labels == start, float(lo[0]), float(lo[1])


def _mean_of_sides(d: np.ndarray, axis: int) -> np.ndarray:
    """Per cell, the mean of the differences ``d`` (one fewer along ``axis`` than the cells) on
    its two sides along ``axis``, the one side where the other is NaN (a wall): (H, W)."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (1, 0)
    before = np.pad(d, pad, constant_values=np.nan)
    pad[axis] = (0, 1)
    after = np.pad(d, pad, constant_values=np.nan)
    both = np.stack([before, after])
    n = np.isfinite(both).sum(axis=0)
    total = np.nansum(both, axis=0)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def _floor_with_headroom(
    world: Any, xy: np.ndarray, headroom: float, tries: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """(floor heights (N,) m, NaN: none; free height above them (N,) m) under the points ``xy``
    (N, 2), world frame: the top floor (:meth:`World.floor_heights`), or where that has less
    than ``headroom`` above it (the top of a cable tray under the roof), the next floor below
    its underside, up to ``tries`` times."""
    eps = 1e-3  # m, off a surface (the ray caster works in float32)
    up_dir, down_dir = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])
    z = np.asarray(world.floor_heights(xy), dtype=np.float64)
    free = np.zeros(len(z))
    todo = np.nonzero(np.isfinite(z))[0]
    for attempt in range(tries + 1):
        if not len(todo):
            break
        up, _ = world.cast(
            np.column_stack([xy[todo], z[todo] + eps]), np.tile(up_dir, (len(todo), 1))
        )
        free[todo] = up + eps
        todo = todo[free[todo] < headroom]
        if attempt == tries or not len(todo):
            break
        # below the low floor: through the solid under it to its underside, then down to a floor
        d, _ = world.cast(
            np.column_stack([xy[todo], z[todo] - eps]), np.tile(down_dir, (len(todo), 1))
        )
        under = z[todo] - eps - d - eps
        z[todo] = world.floor_heights(xy[todo], np.where(np.isfinite(under), under, np.nan))
        free[todo] = 0.0
        todo = todo[np.isfinite(z[todo])]
    return z, free


def traversable_floor(
    world: Any,
    radius: float,
    headroom: float,
    max_step: float,
    start_xy: tuple[float, float] | None = None,
    max_slope_deg: float = MAX_SLOPE_DEG,
    cell: float = FLOOR_CELL,
) -> tuple[np.ndarray, float, float]:
    """The floor the robot can drive on, from the world's floor heights (any floor, not only z =
    0): (mask (H, W) bool of traversable ``cell`` cells, x0, y0 of the grid's lower-left corner,
    m), world frame; row r, column c is the cell centred at (x0 + (c + 0.5) cell, y0 + (r + 0.5)
    cell).

    A cell is drivable where :meth:`World.floor_heights` (cast from above: the top floor where
    levels overlap; where that has less than ``headroom`` m free above it, such as the top of a
    cable tray under the roof, the next floor below) finds a floor with ``headroom`` m free above
    it, the floor's slope (central
    differences over two cells; one cell beside a wall) is at most ``max_slope_deg``, and no
    4-neighbour's floor differs
    by more than ``max_step`` m beyond ``cell * tan(max_slope_deg)`` (a step; both cells of it
    fail). Traversable: drivable and farther than ``radius`` m from every cell that is not (from
    its centre: ``radius`` + ``cell`` / 2, as that centre lies 0 to 1 cell beyond the wall), and
    8-connected to ``start_xy`` (x, y m; default the world's start pose; where that cell is not
    traversable, the nearest traversable cell's component).

    Args:
        world: a :class:`muqi_graph.sim.world.World` (``bounds``, ``floor_heights``, ``cast``).
        radius: the robot's collision radius, m.
        headroom: free height above the floor the robot needs, m.
        max_step: the highest step between neighbouring cells the robot drives, m.
        start_xy: where the robot starts, world frame, m.
        max_slope_deg: the steepest slope it drives, deg.
        cell: the grid's cell size, m.
    """
    from scipy import ndimage

    lo, hi = world.bounds()
    x0, y0 = float(lo[0]) - 0.5, float(lo[1]) - 0.5
    W = int(np.ceil((hi[0] + 0.5 - x0) / cell))
    H = int(np.ceil((hi[1] + 0.5 - y0) / cell))
    X, Y = np.meshgrid(x0 + (np.arange(W) + 0.5) * cell, y0 + (np.arange(H) + 0.5) * cell)
    # sampled a hair off the cell centres: a vertical ray exactly in a vertical face (a beam's
    # side on a round coordinate) is counted as a crossing and takes the beam's underside for
    # the floor
    xy = np.column_stack([X.ravel(), Y.ravel()]) + _SAMPLE_OFFSET
    zf, free_above = _floor_with_headroom(world, xy, headroom)
    found = np.isfinite(zf)
    z = zf.reshape(H, W)
    good = found.reshape(H, W) & (free_above.reshape(H, W) >= headroom)
    tan_max = math.tan(math.radians(max_slope_deg))
    dx = (z[:, 1:] - z[:, :-1]) / cell  # (H, W - 1) rise per m between neighbours, NaN: no floor
    dy = (z[1:, :] - z[:-1, :]) / cell
    with np.errstate(invalid="ignore"):
        slope = np.hypot(_mean_of_sides(dx, 1), _mean_of_sides(dy, 0))
        good &= ~(slope > tan_max)  # NaN: no neighbour with a floor on either side of an axis
        allow = max_step / cell + tan_max
        step_x = np.abs(dx) > allow  # NaN (no floor there: that cell failed already) is False
        step_y = np.abs(dy) > allow
    good[:, 1:] &= ~step_x
    good[:, :-1] &= ~step_x
    good[1:, :] &= ~step_y
    good[:-1, :] &= ~step_y
    # a failing cell's centre lies 0 to 1 cell beyond the wall or step it stands for: half a
    # cell more than the radius
    good &= ndimage.distance_transform_edt(good, sampling=cell) > radius + 0.5 * cell
    labels, _ = ndimage.label(good, structure=np.ones((3, 3), int))
    sx, sy = start_xy if start_xy is not None else world.start_pose[:2]
    r, c = int((sy - y0) // cell), int((sx - x0) // cell)
    start = labels[r, c] if 0 <= r < H and 0 <= c < W else 0
    if start == 0:  # the start itself not traversable (too near a wall): the nearest component
        rr, cc = np.nonzero(labels)
        if not len(rr):
            return np.zeros_like(good), x0, y0
        k = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        start = labels[rr[k], cc[k]]
    return labels == start, x0, y0


def _read(bag: str | Path) -> tuple[list[tuple[float, Any]], np.ndarray]:
    """(/map messages as (t s, message), /pf/pose as (K, 4): t s, x, y, yaw), header stamps."""
    from muqi_graph.io import ros_messages as rm
    from muqi_graph.io.bag import open_bag

    maps: list[tuple[float, Any]] = []
    poses: list[tuple[float, float, float, float]] = []
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic in (MAP_TOPIC, PF_POSE_TOPIC)]
        if not conns:  # (an empty list would mean every topic to the reader)
            return maps, np.zeros((0, 4))
        try:
            for conn, _log, raw in reader.messages(connections=conns):
                m = reader.deserialize(raw, conn.msgtype)
                t = rm.stamp_ns(m.header.stamp) / 1e9
                if conn.topic == MAP_TOPIC:
                    maps.append((t, m))
                else:
                    p, q = m.pose.pose.position, m.pose.pose.orientation
                    poses.append(
                        (
                            t,
                            p.x,
                            p.y,
                            math.atan2(
                                2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)
                            ),
                        )
                    )
        except Exception as exc:  # rosbags raises many types on corrupt data
            raise BagError(
                f"{bag}: bag is corrupt or truncated while reading {MAP_TOPIC} / {PF_POSE_TOPIC} "
                f"({type(exc).__name__}: {exc})"
            ) from None
    return maps, np.array(poses, dtype=np.float64).reshape(-1, 4)


def coverage_curve(
    maps: list[tuple[float, Any]],
    t0: float,
    reach: tuple[np.ndarray, float, float] | None,
    T_world_odom: np.ndarray | None,
    step_s: float = CURVE_STEP_S,
) -> np.ndarray:
    """(N, 3): t since ``t0`` s, known area m2, known fraction of the reachable floor (NaN without
    ``reach``), for map messages at least ``step_s`` apart (and the last one)."""
    keep: list[int] = []
    for k, (t, _m) in enumerate(maps):
        if not keep or t - maps[keep[-1]][0] >= step_s or k == len(maps) - 1:
            keep.append(k)
    centres = None
    if reach is not None and T_world_odom is not None:
        mask, x0, y0 = reach
        r, c = np.nonzero(mask)
        xy = np.c_[x0 + (c + 0.5) * FLOOR_CELL, y0 + (r + 0.5) * FLOOR_CELL]
        T = np.linalg.inv(T_world_odom)  # world -> odom = the PF map frame
        centres = xy @ T[:2, :2].T + T[:2, 3]
    out = []
    for k in keep:
        t, m = maps[k]
        info = m.info
        data = np.asarray(m.data, dtype=np.int8).reshape(info.height, info.width)
        res = float(info.resolution)
        known = data != -1
        frac = math.nan
        if centres is not None and len(centres):
            cc = np.floor((centres[:, 0] - info.origin.position.x) / res).astype(int)
            rr = np.floor((centres[:, 1] - info.origin.position.y) / res).astype(int)
            ok = (rr >= 0) & (cc >= 0) & (rr < info.height) & (cc < info.width)
            seen = np.zeros(len(centres), bool)
            seen[ok] = known[rr[ok], cc[ok]]
            frac = float(seen.mean())
        out.append((t - t0, float(known.sum()) * res * res, frac))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def floor_of_world(
    world: Any, flat: bool, config: Any, start_xy: tuple[float, float] | None
) -> tuple[np.ndarray, float, float]:
    """The reachable floor of ``world`` (see the module docstring): the sections' definition
    (:func:`reachable_floor`) when ``flat`` (a flat built-in world), else the traversable floor
    (:func:`traversable_floor`) with the robot's collision radius and height and the simulator's
    step from ``config`` (a MuqiConfig), connected to ``start_xy`` (world frame, m)."""
    r = config.robot
    if flat:
        return reachable_floor(world, r.collision_radius)
    return traversable_floor(
        world, r.collision_radius, r.collision_max_height, config.sim.terrain.max_step, start_xy
    )


def recorded_world_units(truth: Any) -> str:
    """The ``world.units`` of the configuration the bag's ``mission_start`` event records
    (``auto`` where it records none)."""
    start = next((e for e in truth.events if e.get("kind") == "mission_start"), None)
    cfg = (start or {}).get("config")
    if isinstance(cfg, dict) and isinstance(cfg.get("world"), dict):
        return str(cfg["world"].get("units", "auto"))
    return "auto"


def _bag_world(truth: Any) -> tuple[Any, str | None]:
    """(the World the bag's mission_start names, or None; why not, or None), loaded with the
    mission's world seed and (for a mesh file) the units its recorded configuration gives."""
    from muqi_graph.errors import WorldError
    from muqi_graph.sim.world import builtin_world, load_world
    from muqi_graph.sim.worlds import WORLD_NAMES

    name = truth.world if truth is not None else None
    if not name:
        return None, "the bag names no world (no mission_start event with a world)"
    if name in WORLD_NAMES:
        return builtin_world(name, seed=truth.world_seed), None
    if not Path(name).exists():
        return None, (
            f"the bag's world {name!r} is no built-in world and no file found from here "
            "(`muqi evaluate explore --world FILE` gives it)"
        )
    try:
        return load_world(name, units=recorded_world_units(truth)), None
    except WorldError as exc:
        return None, f"the bag's world: {exc}"


def evaluate_online(
    bag: str | Path, truth: Any, config: Any = None, world: Any = None
) -> OnlineEvaluation:
    """Online figures of ``bag`` given its :class:`~muqi_graph.eval.sources.BagTruth` ``truth``
    (``config``: a MuqiConfig for the robot's collision radius and height and the simulator's
    step; default the defaults). ``world``: the :class:`~muqi_graph.sim.world.World` the bag was
    recorded in, for the reachable floor (default: the one its ``mission_start`` event names, a
    built-in world or a file found from the working directory).

    Raises:
        BagError: the bag cannot be read.
    """
    from muqi_graph.eval.pf_replay import pose_error

    missing: dict[str, str] = {}
    fig: dict[str, Any] = {}
    events = truth.events if truth is not None else []
    start = next((e for e in events if e.get("kind") == "mission_start"), None)
    end = next((e for e in events if e.get("kind") == "mission_end"), None)
    if start is None and end is None:
        missing["collisions"] = (
            f"{bag}: no mission_start / mission_end events on /muqi/events (not a muqi mission)"
        )
    else:
        hits = [e for e in events if e.get("kind") == "collision"]
        fig["collisions"] = {
            "count": end.get("collisions", len(hits)) if end else len(hits),
            "events": [{k: e.get(k) for k in ("t", "x", "y")} for e in hits],
        }
        if end is None:
            fig["collisions"]["note"] = (
                "no mission_end event: the count is of the collision events recorded"
            )
    explore = [e for e in events if e.get("kind") in ("explore_goal", "explore_end")]
    if explore:
        ends = [e for e in explore if e["kind"] == "explore_end"]
        fig["exploration"] = {
            "goals": sum(e["kind"] == "explore_goal" for e in explore),
            "explore_end": ends[0].get("reason") if ends else None,
            "explore_end_s": ends[0].get("t") if ends else None,
            "known_area_m2_at_end": end.get("known_area_m2") if end else None,
        }
    maps, pf = _read(bag)
    t0 = (
        truth.trajectory.t[0]
        if truth is not None and truth.trajectory is not None
        else (maps[0][0] if maps else 0.0)
    )
    curve = np.zeros((0, 3))
    if not maps:
        missing["coverage over time"] = (
            f"{bag}: no {MAP_TOPIC} (an exploration bag from `muqi explore` has it)"
        )
    else:
        reach = None
        T = truth.T_world_odom if truth is not None else None
        why = None
        if world is None:
            world, why = _bag_world(truth)
        flat = world is not None and world.flat_floor
        if world is not None and T is not None:
            from muqi_graph.config import load_config

            reach = floor_of_world(world, flat, config or load_config(), (T[0, 3], T[1, 3]))
        else:
            missing["coverage of the reachable floor"] = (
                f"{why or 'the bag has no T_world_odom'}: only the known area is given"
            )
        curve = coverage_curve(maps, t0, reach, T)
        fig["coverage"] = {
            "definition": "known cells of /map; fraction of the reachable floor: "
            + (
                "5 cm cells of the world's sections at floor + "
                f"{', '.join(f'{h:g}' for h in SECTION_HEIGHTS)} m, farther than the collision "
                "radius from them, connected to the start"
                if flat
                else "5 cm cells of the world's floor heights with the robot's height free "
                f"above, slope <= {MAX_SLOPE_DEG:g} deg, no step over the simulator's max_step "
                "beyond that slope, farther than the collision radius from every cell that "
                "fails, connected to the start"
            ),
            "floor": "flat sections" if flat else "traversable floor (floor heights)",
            "final_known_area_m2": float(curve[-1, 1]),
            "final_fraction": float(curve[-1, 2]),
            "reachable_floor_m2": float(reach[0].sum() * FLOOR_CELL**2)
            if reach is not None
            else None,
            "curve": [
                [
                    round(float(a), 2),
                    round(float(b), 3),
                    round(float(c), 4) if np.isfinite(c) else None,
                ]
                for a, b, c in curve
            ],
        }
    if not len(pf):
        missing["PF pose error"] = (
            f"{bag}: no {PF_POSE_TOPIC} (an exploration bag from `muqi explore` has it)"
        )
    elif truth is None or truth.trajectory is None:
        missing["PF pose error"] = f"{bag}: no ground truth (/ground_truth/odom not in the bag)"
    else:
        fig["pf_error"] = pose_error(pf, truth.trajectory, start)
    return OnlineEvaluation(fig, missing, curve)
