"""Beams + trajectory -> cleaned, fused cloud with normals and counts, and a mesh.

Two entry points, both on arrays (no files), both silent (an optional ``progress(stage, done,
total)`` callback reports the stages):

* :func:`reconstruct` - beams already placed (a :class:`~muqi_graph.backend.beams.BeamCloud` or
  its arrays) plus the trajectory they were placed with (for the robot-body test at each beam's
  time).
* :func:`reconstruct_scans` - raw scans, tilt and a trajectory; beams are placed and fused chunk
  by chunk (``ReconConfig.chunk_beams``), so a 20-minute mission never holds all its beams with
  their per-beam rotation matrices at once.

Steps: drop beams outside [min_range, max_range] and on the robot body -> weighted voxel fusion
-> drop voxels with < ``min_voxel_count`` beams -> local plane fit, projection, normals ->
statistical / radius outliers -> small clusters -> mesh.

Memory: the plane fit, normals and outlier filter run per xy tile (``tile_size``, with a
``tile_margin`` halo; :mod:`muqi_graph.recon.tiles`), each tile's work freed before the next, and
the mesh per ``mesh_tile_size`` tile; what stays whole is the fused grid (120 B per voxel), the
output cloud (80 B per point) and the mesh. ``memory_budget_mb`` caps a tile's voxels (see
:func:`muqi_graph.recon.settings.tile_max_voxels`). With a halo the radius filter and plane fit
give every voxel what they give untiled; the statistical filter (off by default) judges by
each tile's own statistics, and open3d normals (not the default) see the halo's kept points.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from muqi_graph.backend.beams import BeamCloud, place_beams
from muqi_graph.backend.ingest import PoseStream, ScanArrays
from muqi_graph.errors import ConfigError
from muqi_graph.recon.clean import (
    beams_in_base,
    body_mask,
    body_mask_base,
    body_reach,
    cluster_mask,
    fit_surface,
    open3d_normals,
    outlier_mask,
)
from muqi_graph.recon.fusion import VoxelAccumulator, VoxelGrid
from muqi_graph.recon.mesh import build_mesh
from muqi_graph.recon.settings import ReconConfig, tile_max_voxels
from muqi_graph.recon.tiles import xy_tiles

Progress = Callable[[str, int, int], None]


@dataclass
class ReconResult:
    """What the reconstruction produced, in the frame of the trajectory (``frame_id``).

    ``points`` (V, 3) float64 m, ``normals`` (V, 3) unit (toward the sensor), ``counts`` (V,) beams
    fused into each point, ``sensors`` (V, 3) mean sensor origin of each point (m);
    ``mesh_vertices`` (N, 3) float64 m, ``mesh_triangles`` (M, 3) int32 (empty without a mesh);
    ``stats`` counts of what each step kept or dropped and mesh facts; ``timings`` seconds per
    stage (fusion includes beam placement in :func:`reconstruct_scans`).
    """

    points: np.ndarray
    normals: np.ndarray
    counts: np.ndarray
    sensors: np.ndarray
    mesh_vertices: np.ndarray
    mesh_triangles: np.ndarray
    frame_id: str = ""
    stats: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def _noop(stage: str, done: int, total: int) -> None:
    pass


class _Fuser:
    """Range gate, body filter, weights and voxel fusion of successive beam chunks."""

    def __init__(self, poses: PoseStream, cfg: ReconConfig) -> None:
        self.poses, self.cfg = poses, cfg
        self.acc = VoxelAccumulator(cfg.voxel_size)
        self.stats = {"beams_in": 0, "beams_range": 0, "beams_body": 0}

    def add(
        self,
        points: np.ndarray,
        origins: np.ndarray,
        t: np.ndarray,
        base: Callable[[np.ndarray], np.ndarray] | None = None,
        reach: float = np.inf,
    ) -> None:
        """Fuse beams: end ``points`` (P, 3) and laser ``origins`` (P, 3) m in the frame of the
        poses, times ``t`` (P,) s. With ``base``, the body filter takes the end points in
        base_link at each beam's time from ``base(indices into the P beams)`` (else from the
        poses), and only for the beams shorter than ``reach`` m (no beam beyond the body's
        farthest point from the laser can end on it)."""
        cfg = self.cfg
        self.stats["beams_in"] += len(points)
        r = np.linalg.norm(points - origins, axis=1)
        ok = (r >= cfg.min_range) & (r <= cfg.max_range) & np.all(np.isfinite(points), axis=1)
        self.stats["beams_range"] += int((~ok).sum())
        kept = np.nonzero(ok)[0]
        points, origins, t, r = points[ok], origins[ok], t[ok], r[ok]
        if base is not None and cfg.body_filter and len(points):
            body = np.zeros(len(points), dtype=bool)
            near = np.nonzero(r <= reach)[0]
            if len(near):
                body[near] = body_mask_base(base(kept[near]), cfg)
        else:
            body = body_mask(points, t, self.poses, cfg)
        self.stats["beams_body"] += int(body.sum())
        keep = ~body
        sigma = cfg.range_sigma(r[keep])
        self.acc.add(points[keep], origins[keep], 1.0 / (sigma * sigma))
        if cfg.memory_budget_mb > 0 and self.acc.merged:  # one part: its count is the site's so far
            tile_max_voxels(
                cfg, self.acc.voxels
            )  # refuses as soon as the grid alone outgrows the budget

    def grid(self) -> VoxelGrid:
        g = self.acc.take()
        self.stats["beams_fused"] = self.acc.beams
        self.stats["voxels"] = len(g)
        return g


def reconstruct(
    beams: BeamCloud | tuple[np.ndarray, np.ndarray, np.ndarray],
    poses: PoseStream,
    cfg: ReconConfig | None = None,
    progress: Progress | None = None,
) -> ReconResult:
    """Reconstruct from placed beams.

    Args:
        beams: a BeamCloud, or ``(points (P, 3), origins (P, 3), t (P,))``: beam end points and
            the laser position at each beam's time, m, in the frame of ``poses``; times in s on
            the clock of ``poses``.
        poses: the base_link trajectory the beams were placed with (odometry, the back end's
            optimised trajectory in the odom frame, or the simulator's ground truth in the world
            frame); used to express each beam in base_link at its own time (body filter).
        cfg: settings (default :class:`ReconConfig`).
        progress: ``progress(stage, done, total)``; stages fusion, surface, clean, mesh.
    """
    cfg = cfg or ReconConfig()
    progress = progress or _noop
    if isinstance(beams, BeamCloud):
        points, origins, t = beams.points, beams.origins, beams.t
    else:
        points, origins, t = beams
    points = np.asarray(points, dtype=np.float64)
    origins = np.asarray(origins, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    t0 = time.perf_counter()
    fuser = _Fuser(poses, cfg)
    step = cfg.chunk_beams
    for s in range(0, len(points), step):
        fuser.add(points[s : s + step], origins[s : s + step], t[s : s + step])
        progress("fusion", min(s + step, len(points)), len(points))
    return _finish(
        fuser.grid(),
        fuser.stats,
        poses.frame_id,
        cfg,
        progress,
        {"fusion": time.perf_counter() - t0},
    )


def reconstruct_scans(
    scans: ScanArrays,
    poses: PoseStream,
    tilt_t: np.ndarray | None,
    tilt: np.ndarray | None,
    T_base_motor: np.ndarray,
    laser_offset: float,
    cfg: ReconConfig | None = None,
    progress: Progress | None = None,
) -> ReconResult:
    """Place the beams of ``scans`` with ``poses`` (as :func:`place_beams`) in chunks and
    reconstruct.

    The scan and mount arguments are those of :func:`muqi_graph.backend.beams.place_beams`.

    Args:
        scans: the scans (``read_mission``'s ``m.scans``).
        poses: base_link trajectory (odom frame from the back end, or world-frame ground truth).
        tilt_t: (L,) tilt stream times, s (``m.tilt_t``); None for a fixed, level lidar.
        tilt: (L,) tilt angles, rad (``m.tilt``); None for a fixed, level lidar.
        T_base_motor: (4, 4) motor frame in base_link (``m.static_tf[("base_link",
            "tilt_motor")]``).
        laser_offset: laser origin along the motor's Z axis, m (``m.static_tf[("tilt_link",
            "laser")][2, 3]``).
        cfg: settings (default :class:`ReconConfig`), as for :func:`reconstruct`.
        progress: ``progress(stage, done, total)``, as for :func:`reconstruct`.
    """
    cfg = cfg or ReconConfig()
    progress = progress or _noop
    t0 = time.perf_counter()
    fuser = _Fuser(poses, cfg)
    # the laser lies within |motor origin| + laser_offset of base_link's origin; 1 um for rounding
    reach = body_reach(cfg) + float(np.linalg.norm(T_base_motor[:3, 3])) + abs(laser_offset) + 1e-6
    k = len(scans.t)
    per = max(1, cfg.chunk_beams // max(1, scans.ranges.shape[1]))
    for s in range(0, k, per):
        b = place_beams(
            scans, poses, tilt_t, tilt, T_base_motor, laser_offset, np.arange(s, min(k, s + per))
        )

        def base(i: np.ndarray, b: BeamCloud = b) -> np.ndarray:
            return beams_in_base(scans, tilt_t, tilt, T_base_motor, laser_offset, b, i)

        fuser.add(b.points, b.origins, b.t, base, reach)
        del b, base
        progress("fusion", min(k, s + per), k)
    return _finish(
        fuser.grid(),
        fuser.stats,
        poses.frame_id,
        cfg,
        progress,
        {"fusion": time.perf_counter() - t0},
    )


def _finish(
    grid: VoxelGrid,
    stats: dict[str, Any],
    frame_id: str,
    cfg: ReconConfig,
    progress: Progress,
    timings: dict[str, float],
) -> ReconResult:
    t0 = time.perf_counter()
    if len(grid) and cfg.min_voxel_count > 1:
        grid = grid.subset(grid.count >= cfg.min_voxel_count)
    stats["voxels_min_count"] = int(stats.get("voxels", 0) - len(grid))
    if len(grid) == 0:
        z = np.zeros((0, 3))
        return ReconResult(
            z, z, np.zeros(0, np.int64), z, z, np.zeros((0, 3), np.int32), frame_id, stats, timings
        )
    progress("surface", 0, 1)
    points, normals, counts, sensors = _surface_and_outliers(grid, cfg, stats, progress)
    del grid
    progress("clean", 0, 1)
    keep = cluster_mask(points, cfg)
    stats["voxels_cluster"] = int((~keep).sum())
    if not keep.all():
        points, normals, counts, sensors = points[keep], normals[keep], counts[keep], sensors[keep]
    stats["points"] = int(len(points))
    timings["clean"] = time.perf_counter() - t0
    progress("clean", 1, 1)
    mv, mt = np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    if cfg.mesh:
        t1 = time.perf_counter()
        progress("mesh", 0, 1)
        m = build_mesh(points, normals, cfg)
        mv, mt = m.vertices, m.triangles
        stats["mesh"] = m.stats
        timings["mesh"] = time.perf_counter() - t1
        progress("mesh", 1, 1)
    return ReconResult(
        points, normals, counts.astype(np.int64), sensors, mv, mt, frame_id, stats, timings
    )


def _surface_and_outliers(
    grid: VoxelGrid, cfg: ReconConfig, stats: dict[str, Any], progress: Progress
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Surface fit, normals and outlier filter per xy tile (:mod:`muqi_graph.recon.tiles`).

    Each tile's halo (core + ``tile_margin``) is fitted and filtered; only its core's voxels are
    kept, so a tile's working arrays are freed before the next. Returns the kept voxels' points
    (P, 3), normals (P, 3), counts (P,) and mean sensor origins (P, 3), in tile order.
    """
    max_voxels = tile_max_voxels(cfg, len(grid))
    xy = grid.centers[:, :2].copy()  # voxel centres' xy, m (the copy lets the (V, 3) centres go)
    # the outputs are filled in place (no per-tile pieces to concatenate: that would briefly double
    # them)
    V = len(grid)
    points_out, normals_out = np.empty((V, 3)), np.empty((V, 3))
    counts_out, sensors_out = np.empty(V, np.int32), np.empty((V, 3))
    projected = outliers = n_tiles = largest = done = n = 0
    for tile in xy_tiles(xy, cfg.tile_size, cfg.tile_margin, max_voxels, 2 * cfg.tile_margin):
        if cfg.memory_budget_mb > 0 and len(tile.halo) > max_voxels:
            raise ConfigError(
                f"recon.memory_budget_mb {cfg.memory_budget_mb:g}: the densest "
                f"{tile.hi[0] - tile.lo[0]:.1f} m tile holds {len(tile.halo)} voxels, more than "
                f"the {max_voxels} the budget leaves room for; raise the budget or coarsen "
                "recon.voxel_size"
            )
        n_tiles += 1
        largest = max(largest, len(tile.halo))
        sub = grid.subset(tile.halo)
        if cfg.smooth:
            fit = fit_surface(sub, cfg)
            points, normals = fit.points, fit.normals
            projected += int(fit.projected[tile.core].sum())
            del fit
        else:
            points = sub.means
            normals = (
                fit_surface(sub, cfg).normals if cfg.normals == "moments" else np.zeros_like(points)
            )
        keep = outlier_mask(points, cfg)
        outliers += int((~keep & tile.core).sum())
        if (
            cfg.normals == "open3d"
        ):  # k-NN normals over the halo's kept points, so the seams see both sides
            kept = np.nonzero(keep)[0]
            if len(kept) >= 3:
                normals = np.zeros_like(points)
                normals[kept] = open3d_normals(
                    points[kept], sub.sensor_means[kept], cfg.normal_neighbors
                )
        keep &= tile.core
        k = int(keep.sum())
        points_out[n : n + k] = points[keep]
        normals_out[n : n + k] = normals[keep]
        counts_out[n : n + k] = sub.count[keep]
        sensors_out[n : n + k] = sub.sensor_means[keep]
        n += k
        del sub, points, normals, keep
        done += int(tile.core.sum())
        progress("surface", done, V)
    if cfg.smooth:
        stats["voxels_projected"] = projected
    stats["voxels_outlier"] = outliers
    stats["tiles"] = n_tiles
    stats["tile_largest_voxels"] = largest
    return points_out[:n], normals_out[:n], counts_out[:n], sensors_out[:n]
