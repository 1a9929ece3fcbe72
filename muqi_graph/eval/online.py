"""Online-side figures of a mission bag: coverage over time, collisions, PF pose error.

Read from what the robot recorded (``muqi explore`` writes ``/map`` and ``/pf/pose``; the
simulator writes ``collision`` and ``mission_end`` events on ``/muqi/events``):

* **coverage over time** (``/map``, nav_msgs/OccupancyGrid in the PF's ``map`` frame = the odom
  frame at the start): known area (cells not -1) in m2 at every map message; with a built-in
  world and ``T_world_odom``, also the fraction of the *reachable floor* that is known. Reachable
  floor = 5 cm cells of the world's horizontal sections at ``floor_z`` + 0.05 / 0.20 / 0.35 m
  that are farther than the robot's ``collision_radius`` from every section segment and
  8-connected to the start pose (a single-level floor; on a floor with steps or slopes the
  sections cut it where it leaves that band);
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


def evaluate_online(bag: str | Path, truth: Any, config: Any = None) -> OnlineEvaluation:
    """Online figures of ``bag`` given its :class:`~muqi_graph.eval.sources.BagTruth` ``truth``
    (``config``: a MuqiConfig for the robot's collision radius; default the defaults).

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
        world_name = truth.world if truth is not None else None
        T = truth.T_world_odom if truth is not None else None
        from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES

        if world_name in BUILTIN_WORLD_NAMES and T is not None:
            from muqi_graph.config import load_config
            from muqi_graph.sim.world import builtin_world

            radius = (config or load_config()).robot.collision_radius
            reach = reachable_floor(builtin_world(world_name, seed=truth.world_seed), radius)
        else:
            missing["coverage of the reachable floor"] = (
                f"the bag names no built-in world (mission_start world: {world_name!r}) or no "
                "T_world_odom: only the known area is given"
            )
        curve = coverage_curve(maps, t0, reach, T)
        fig["coverage"] = {
            "definition": "known cells of /map; fraction of the reachable floor (5 cm cells of "
            "the world's sections at floor + "
            f"{', '.join(f'{h:g}' for h in SECTION_HEIGHTS)} m, farther than the collision "
            "radius from them, connected to the start)",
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
