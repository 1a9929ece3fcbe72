"""Autonomous exploration accuracy: `muqi explore` in closed loop, measured against the world's truth.

For each run (default: basement, frontier and random strategies; --mine adds the mine), with the
default configuration and default sensor noise:

- coverage: % of the reachable floor observed (known in the PF map). Reachable floor = cells
  (5 cm) of the true floor plan farther than the robot's collision radius from every wall (the
  true grid, inflated) and 8-connected to the start, from horizontal sections of the world mesh
  at 0.05, 0.20 and 0.35 m;
- collisions (simulator), distance home (ground truth final pose to start), simulated time;
- PF pose error against ground truth at every scan the filter used (RMSE and max, position);
- occupied-cell precision / recall at 5 cm tolerance: PF occupied cells (p > 0.65) within 5 cm of
  a true wall point / true wall points (sampled every 1 cm on the section, only those within
  lidar range of where the robot went) within 5 cm of a PF occupied cell centre;
- coverage over simulated time for both strategies (PNG).

Writes bench/results/explore_accuracy.json and explore_coverage.png.

    .venv/bin/python -m bench.explore_accuracy [--worlds basement,mine] [--strategies frontier,random]
        [--seed N] [--budget S] [--over '{"nav": {...}}'] [--name NAME]
"""

from __future__ import annotations

import argparse
import json
import math
import operator
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from bench.common import RESULTS, peak_rss_mb, write_results
from muqi_graph.config import load_config
from muqi_graph.frontend.nav.explorer import ExplorerHooks
from muqi_graph.frontend.nav.grid_plan import logodds_classes
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.mission.explore_sim import run_exploration
from muqi_graph.sim.world import load_world

CELL = 0.05
#: issue 7's acceptance bars for the basement: name -> (figure of run(), comparison, bound)
BASEMENT_BARS: dict[str, tuple[str, str, float]] = {
    "coverage": ("coverage_pct", ">=", 95.0),
    "collisions": ("collisions", "==", 0),
    "home": ("home_error_m", "<=", 0.2),
    "time": ("sim_time_s", "<", 600.0),
    "pf_rmse": ("pf_rmse_m", "<=", 0.05),
    "pf_max": ("pf_max_m", "<=", 0.10),
    "precision": ("occupied_precision", ">=", 0.9),
    "recall": ("occupied_recall", ">=", 0.9),
}
_COMPARE = {">=": operator.ge, "<=": operator.le, "<": operator.lt, "==": operator.eq}


def bars_met(run_figures: dict) -> dict[str, bool]:
    """Which of :data:`BASEMENT_BARS` a run's figures (:func:`run`) meet."""
    return {
        name: bool(_COMPARE[op](run_figures[field], bound))
        for name, (field, op, bound) in BASEMENT_BARS.items()
    }


SECTION_HEIGHTS = (0.05, 0.20, 0.35)


def section_segments(vertices: np.ndarray, triangles: np.ndarray, z: float) -> np.ndarray:
    """Segments (S, 2, 2) where the plane at height z cuts the triangles (x, y), m.

    Written out (rather than trimesh's section, which needs networkx) since it is a few lines."""
    v = vertices[triangles]  # (M, 3, 3)
    d = v[:, :, 2] - z  # signed heights
    above = d > 0
    n_above = above.sum(axis=1)
    cut = (n_above == 1) | (n_above == 2)
    v, d, above = v[cut], d[cut], above[cut]
    segs = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        crosses = above[:, i] != above[:, j]
        u = np.where(crosses, d[:, i] / np.where(crosses, d[:, i] - d[:, j], 1.0), np.nan)
        segs.append(v[:, i, :2] + u[:, None] * (v[:, j, :2] - v[:, i, :2]))
    p = np.stack(segs, axis=1)  # (K, 3, 2), one NaN row per triangle
    ok = ~np.isnan(p[:, :, 0])
    return np.stack([p[k][ok[k]] for k in range(len(p)) if ok[k].sum() == 2])


def wall_points(world, spacing: float = 0.01) -> np.ndarray:
    """Points (N, 2) on the horizontal sections of the world mesh, world frame, m."""
    pts = []
    for h in SECTION_HEIGHTS:
        segs = section_segments(world.vertices, world.triangles, world.floor_z + h)
        for a, b in segs:
            n = max(2, int(math.ceil(np.hypot(*(b - a)) / spacing)) + 1)
            pts.append(np.linspace(a, b, n))
    return np.unique(np.round(np.vstack(pts), 3), axis=0)


def reachable_floor(
    world, walls: np.ndarray, radius: float
) -> tuple[np.ndarray, float, float, np.ndarray]:
    """(reachable mask (H, W), x0, y0, wall mask) on a 5 cm grid of the world frame."""
    lo, hi = walls.min(axis=0) - 0.5, walls.max(axis=0) + 0.5
    W = int(math.ceil((hi[0] - lo[0]) / CELL))
    H = int(math.ceil((hi[1] - lo[1]) / CELL))
    wall = np.zeros((H, W), bool)
    c = ((walls - lo) / CELL).astype(int)
    wall[c[:, 1], c[:, 0]] = True
    clear = ndimage.distance_transform_edt(~wall, sampling=CELL)
    free = clear > radius
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), int))
    sx, sy, _ = world.start_pose
    r0, c0 = int((sy - lo[1]) / CELL), int((sx - lo[0]) / CELL)
    if labels[r0, c0] == 0:
        raise RuntimeError("start pose not in free space of the truth grid")
    return labels == labels[r0, c0], float(lo[0]), float(lo[1]), wall


def world_to_map(start, xy: np.ndarray) -> np.ndarray:
    x0, y0, th = start
    c, s = math.cos(th), math.sin(th)
    d = xy - (x0, y0)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def map_to_world(start, xy: np.ndarray) -> np.ndarray:
    x0, y0, th = start
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([x0 + c * xy[:, 0] - s * xy[:, 1], y0 + s * xy[:, 0] + c * xy[:, 1]])


class Probe(ExplorerHooks):
    """Coverage over time and PF poses, against the truth."""

    def __init__(self, world, reach_xy_map: np.ndarray) -> None:
        self.world = world
        self.reach = reach_xy_map
        self.coverage: list[tuple[float, float]] = []
        self.pf: list[tuple[float, float, float, float]] = []

    def coverage_of(self, slam, reach: np.ndarray | None = None) -> float:
        """Fraction of the reachable floor points (map frame; default the true ones placed by the
        start pose) that are known in the PF map."""
        reach = self.reach if reach is None else reach
        lo, x0, y0 = slam.dense_map()
        cell = slam.cfg.cell
        c = np.floor((reach[:, 0] - x0) / cell).astype(int)
        r = np.floor((reach[:, 1] - y0) / cell).astype(int)
        ok = (r >= 0) & (c >= 0) & (r < lo.shape[0]) & (c < lo.shape[1])
        known = np.zeros(len(reach), bool)
        known[ok] = lo[r[ok], c[ok]] != 0
        return float(known.mean())

    def map_update(self, t, slam) -> None:
        if not self.coverage or t - self.coverage[-1][0] >= 5.0:
            self.coverage.append((t, self.coverage_of(slam)))

    def scan_update(self, t, slam) -> None:
        tod = slam._odom[-1][0]
        x, y, yaw = slam.pose()
        self.pf.append((tod, x, y, yaw))


def run(
    world_name: str,
    strategy: str,
    budget: float | None,
    seed: int,
    out_dir: Path,
    scan_mode: str = "band",
    allowance: float | None = None,
    overrides: dict | None = None,
) -> dict:
    """One exploration and its figures; ``overrides``: further configuration, by section (merged last)."""
    over = {
        "world": {"name": world_name},
        "nav": {"strategy": strategy, "scan_mode": scan_mode},
        "sim": {"seed": seed},
    }
    if budget is not None:
        over["nav"]["time_budget_s"] = budget
    if allowance is not None:
        over["nav"]["return_allowance_s"] = allowance
    for section, values in (overrides or {}).items():
        over.setdefault(section, {}).update(values)
    cfg = load_config(None, over)
    world = load_world(world_name)
    walls = wall_points(world)
    reach, gx0, gy0, wall_mask = reachable_floor(world, walls, cfg.robot.collision_radius)
    rr, cc = np.nonzero(reach)
    reach_world = np.column_stack([gx0 + (cc + 0.5) * CELL, gy0 + (rr + 0.5) * CELL])
    probe = Probe(world, world_to_map(world.start_pose, reach_world))
    t0 = time.perf_counter()
    summary, explorer, tap = run_exploration(
        cfg, world, out_dir / f"{world_name}_{strategy}.mcap", overwrite=True, extra_hooks=probe
    )
    wall_s = time.perf_counter() - t0
    slam = explorer.slam
    coverage = probe.coverage_of(slam)
    probe.coverage.append((summary.duration_s, coverage))
    # PF pose error against ground truth (positions in the map frame)
    gt = np.array([(g.t, g.x, g.y, g.yaw) for g in tap.gt])
    gt_map = world_to_map(world.start_pose, gt[:, 1:3])
    pf = np.array(probe.pf)
    ex = np.interp(pf[:, 0], gt[:, 0], gt_map[:, 0]) - pf[:, 1]
    ey = np.interp(pf[:, 0], gt[:, 0], gt_map[:, 1]) - pf[:, 2]
    err = np.hypot(ex, ey)
    # occupied cells against the true walls
    lo, x0, y0 = slam.dense_map()
    occ, _, _ = logodds_classes(lo, cfg.pf.occupied_threshold, cfg.pf.free_threshold)
    orr, occ_c = np.nonzero(occ)
    occ_map = np.column_stack([x0 + (occ_c + 0.5) * cfg.pf.cell, y0 + (orr + 0.5) * cfg.pf.cell])
    occ_world = map_to_world(world.start_pose, occ_map)
    wall_tree = cKDTree(walls)
    d_occ, _ = wall_tree.query(occ_world)
    precision = float((d_occ <= 0.05).mean()) if len(occ_world) else math.nan
    precision_10 = float((d_occ <= 0.10).mean()) if len(occ_world) else math.nan
    # true wall points the robot could have seen: within lidar range of its path, 2D line of sight ignored
    path = gt[:, 1:3]
    seen_tree = cKDTree(path[:: max(1, len(path) // 3000)])
    d_path, _ = seen_tree.query(walls)
    visible = walls[d_path <= cfg.lidar.range_max * 0.8]
    if len(occ_world):
        d_wall, _ = cKDTree(occ_world).query(visible)
        recall = float((d_wall <= 0.05).mean())
    else:
        recall = 0.0
    # the same after the rigid 2D transform that best fits the PF map's occupied cells to the true
    # walls: a map whose shape is right but that the PF placed a few degrees off (heading drift over
    # a long mission; no sensor gives the absolute heading) loses coverage and precision everywhere
    # as placed; aligned, what remains is the map's own distortion
    walls_map = world_to_map(world.start_pose, walls)
    align = align_2d(occ_map, walls_map) if len(occ_map) >= 10 else np.zeros(3)
    occ_aligned = map_to_world(align, occ_map)  # map_to_world(T, .) applies any planar pose T
    d_al, _ = cKDTree(walls_map).query(occ_aligned) if len(occ_aligned) else (np.zeros(0), None)
    coverage_aligned = probe.coverage_of(slam, world_to_map(align, probe.reach))
    vis_map = world_to_map(align, world_to_map(world.start_pose, visible))
    recall_aligned = (
        float((cKDTree(occ_map).query(vis_map)[0] <= 0.05).mean()) if len(occ_map) else 0.0
    )
    loops = loop_edge_errors(slam, gt, world.start_pose)
    res = {
        "world": world_name,
        "strategy": strategy,
        "scan_mode": scan_mode,
        "seed": seed,
        "loop_edges": loops,
        "aligned": {
            "coverage_pct": 100 * coverage_aligned,
            "occupied_precision": float((d_al <= 0.05).mean()) if len(d_al) else math.nan,
            "occupied_recall": recall_aligned,
            "transform_m_m_deg": [float(align[0]), float(align[1]), float(math.degrees(align[2]))],
        },
        "coverage_pct": 100 * coverage,
        "reachable_floor_m2": float(reach.sum() * CELL**2),
        "collisions": summary.collisions,
        "home_error_m": summary.home_error_m,
        "returned_home": summary.returned_home,
        "end_reason": summary.end_reason,
        "sim_time_s": summary.duration_s,
        "explore_end_s": summary.explore_end_s,
        "distance_m": summary.distance_m,
        "pf_rmse_m": float(np.sqrt(np.mean(err**2))),
        "pf_max_m": float(err.max()),
        "pf_final_m": float(err[-1]),
        "occupied_precision": precision,
        "occupied_precision_10cm": precision_10,
        "occupied_recall": recall,
        "occupied_cells": int(len(occ_world)),
        "goals": summary.goals,
        "goals_blocked": summary.goals_blocked,
        "local_minima": summary.local_minima,
        "watchdog_proximity_stops": summary.watchdog_proximity_stops,
        "watchdog_scan_timeouts": summary.watchdog_scan_timeouts,
        "pf_updates": summary.pf_updates,
        "pf_scans_used": summary.pf_scans_used,
        "pf_scans_skipped": summary.pf_scans_skipped,
        "loop_closures": explorer.loop_closures,
        **(slam.loops.summary() if slam.loops is not None else {}),
        "wall_s": wall_s,
        "coverage_curve": [(round(t, 1), round(100 * c, 2)) for t, c in probe.coverage],
    }
    return res


def loop_edge_errors(slam, gt: np.ndarray, start) -> dict:
    """The online loop closures' edges against the truth: each edge says where the robot was at
    the newer scan relative to the older one; the true relative pose comes from the ground truth
    (``gt`` (K, 4): t, x, y, yaw in the world) at the two scans' times. Returns the count, the
    largest translation (m) and rotation (deg) errors, and how many exceed 0.3 m or 2 deg (false)."""
    closer = slam.loops
    if closer is None or not closer.loops:
        return {"count": 0}
    xy = world_to_map(start, gt[:, 1:3])
    yaw = np.unwrap(gt[:, 3]) - start[2]

    def truth(t):
        return np.array(
            [
                np.interp(t, gt[:, 0], xy[:, 0]),
                np.interp(t, gt[:, 0], xy[:, 1]),
                np.interp(t, gt[:, 0], yaw),
            ]
        )

    et, er = [], []
    for a, b, rel in closer.loops:
        ta, tb = slam.store.t[closer.hist_scans[a]], slam.store.t[closer.hist_scans[b]]
        true_rel = relative(truth(ta), truth(tb))
        et.append(math.hypot(rel[0] - true_rel[0], rel[1] - true_rel[1]))
        er.append(
            abs(
                math.degrees(
                    math.atan2(math.sin(rel[2] - true_rel[2]), math.cos(rel[2] - true_rel[2]))
                )
            )
        )
    et, er = np.array(et), np.array(er)
    return {
        "count": int(len(et)),
        "max_translation_error_m": float(et.max()),
        "max_rotation_error_deg": float(er.max()),
        "median_translation_error_m": float(np.median(et)),
        "median_rotation_error_deg": float(np.median(er)),
        "false_over_0.3m_or_2deg": int(((et > 0.3) | (er > 2.0)).sum()),
    }


def align_2d(src: np.ndarray, dst: np.ndarray, iterations: int = 40) -> np.ndarray:
    """Rigid (tx, ty, yaw) that moves ``src`` (N, 2) onto ``dst`` (M, 2): point-to-point ICP
    (Kabsch on the nearest pairs) from the identity, pairs farther than a shrinking gate
    (1.0 m down to 0.1 m) left out. Written here (a bench metric, 2D, a few lines) rather than via
    open3d's 3D registration."""
    tree = cKDTree(dst)
    T = np.zeros(3)
    for k in range(iterations):
        gate = max(0.1, 1.0 * (1 - k / (0.75 * iterations)))
        moved = map_to_world(T, src)
        d, j = tree.query(moved)
        ok = d < gate
        if ok.sum() < 10:
            break
        a, b = src[ok], dst[j[ok]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        H = (a - ca).T @ (b - cb)
        yaw = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
        c, s = math.cos(yaw), math.sin(yaw)
        t = cb - np.array([c * ca[0] - s * ca[1], s * ca[0] + c * ca[1]])
        T = np.array([t[0], t[1], yaw])
    return T


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--worlds", default="basement")
    ap.add_argument("--strategies", default="frontier,random")
    ap.add_argument(
        "--budget", type=float, default=None, help="time budget, s (default from config)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--return-allowance",
        type=float,
        default=None,
        help="s after the budget to get home (default from config)",
    )
    ap.add_argument(
        "--thesis-mode",
        action="store_true",
        help="also run the frontier strategy with the thesis' PF input (tilt ~0 only)",
    )
    ap.add_argument("--name", default="explore_accuracy")
    ap.add_argument(
        "--over",
        default="{}",
        help="configuration overrides by section, JSON, e.g. "
        '\'{"nav": {"band_max": 1.9}}\' (recorded in the results file)',
    )
    args = ap.parse_args()
    overrides = json.loads(args.over)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.worlds.split(","):
            plan = [(s, "band") for s in args.strategies.split(",")]
            if args.thesis_mode:
                plan.append(("frontier", "thesis"))
            for s, mode in plan:
                r = run(
                    w, s, args.budget, args.seed, Path(tmp), mode, args.return_allowance, overrides
                )
                runs.append(r)
                # the final PF map as the run wrote it (PNG, map frame), to look at what was explored
                RESULTS.mkdir(parents=True, exist_ok=True)
                map_png = RESULTS / f"{args.name}_{w}_{s}_{mode}_map.png"
                shutil.copyfile(Path(tmp) / f"{w}_{s}_map.png", map_png)
                r["map_png"] = map_png.name
                print(
                    f"{w:9s} {s:8s} {mode:6s} coverage {r['coverage_pct']:.1f} % of {r['reachable_floor_m2']:.1f} m2, "
                    f"collisions {r['collisions']}, home {r['home_error_m']:.3f} m ({r['end_reason']}), "
                    f"sim {r['sim_time_s']:.0f} s (explored until {r['explore_end_s']:.0f} s), "
                    f"{r['distance_m']:.1f} m, PF RMSE {100 * r['pf_rmse_m']:.1f} cm max {100 * r['pf_max_m']:.1f} cm, "
                    f"occupied precision {r['occupied_precision']:.3f} (at 10 cm {r['occupied_precision_10cm']:.3f}) "
                    f"recall {r['occupied_recall']:.3f}, loop closures {r.get('loop_closures', 0)}; aligned to the "
                    f"truth ({r['aligned']['transform_m_m_deg'][2]:+.2f} deg): coverage {r['aligned']['coverage_pct']:.1f} %, "
                    f"precision {r['aligned']['occupied_precision']:.3f}, recall {r['aligned']['occupied_recall']:.3f}; "
                    f"loop edges against the truth: {r['loop_edges']}, "
                    f"wall {r['wall_s']:.0f} s",
                    flush=True,
                )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in runs:
        c = np.array(r["coverage_curve"])
        ax.plot(c[:, 0], c[:, 1], label=f"{r['world']} {r['strategy']} ({r['scan_mode']})")
    ax.axhline(95, color="k", ls=":", lw=0.8)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("reachable floor observed (%)")
    ax.grid(alpha=0.3)
    ax.legend()
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / f"{args.name}_coverage.png"
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    path = write_results(
        args.name,
        {
            "runs": runs,
            "peak_rss_mb": peak_rss_mb(),
            "plot": png.name,
            "overrides": overrides,
            "targets": {field: f"{op} {bound:g}" for field, op, bound in BASEMENT_BARS.values()},
        },
    )
    print(f"-> {path}, {png}")


if __name__ == "__main__":
    main()
