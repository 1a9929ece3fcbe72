"""``slam2d``: a CARMEN log in, trajectory (TUM), map (PGM + YAML + PNG) and summary (JSON) out.

Outputs in the folder ``out``:

- ``trajectory.tum``: a pose for every scan of the log, at its ipc timestamp (z = 0);
- ``map.pgm`` + ``map.yaml`` (ROS map_server format: 0 occupied, 254 free, 205 unknown; origin is
  the lower-left corner) and ``map.png``, the same map with the filter's health over time under it
  (:mod:`.map_sheet`) and, where the run is likely broken, a red mark at the place and time;
- ``summary.json``: counts of scans, skipped lines (with line numbers), updates, resamplings,
  timing, memory, and the resolved configuration.

Every file is written to a temporary sibling and renamed (:func:`muqi_graph.io.atomic.atomic_path`).
"""

from __future__ import annotations

import json
import math
import resource
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from muqi_graph import libm
from muqi_graph.errors import EstimationError, OutputError
from muqi_graph.frontend.graph2d import Graph2D, largest_correction
from muqi_graph.frontend.pf.filter import ParticleFilter, PFResult, scan_beams
from muqi_graph.frontend.pf.grid import TileMaps
from muqi_graph.frontend.pf.map_sheet import map_sheet
from muqi_graph.frontend.pf.settings import PFConfig
from muqi_graph.io.atomic import atomic_path
from muqi_graph.io.bag import is_bag
from muqi_graph.io.carmen import CarmenLog, LaserScans, read_carmen
from muqi_graph.io.laser_bag import read_laser_bag
from muqi_graph.io.trajectory import write_tum

OUTPUT_FILES = ("trajectory.tum", "map.pgm", "map.yaml", "map.png", "summary.json")


class MapSource(Protocol):
    """What :func:`map_image` reads: a :class:`PFResult`, or those two fields of a live filter."""

    @property
    def maps(self) -> TileMaps:
        """The particles' shared tile maps."""

    @property
    def best(self) -> int:
        """Index of the particle whose map is drawn."""


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) as (x, y, z, w) of rotations by ``yaw`` (N,) rad about z."""
    q = np.zeros((len(yaw), 4))
    q[:, 2] = np.sin(np.asarray(yaw) / 2)
    q[:, 3] = np.cos(np.asarray(yaw) / 2)
    return q


def map_image(res: MapSource, cfg: PFConfig) -> tuple[np.ndarray, float, float]:
    """The best particle's map as a map_server image (uint8, row 0 = top = highest y) and the
    (x, y) of its lower-left corner, cropped to the known cells plus ``map_margin``."""
    lo, cnt, x0, y0 = res.maps.dense(res.best)
    known = lo != 0
    if not known.any():
        img: npt.NDArray[np.uint8] = np.full((1, 1), 205, np.uint8)
        return img, x0, y0
    rows, cols = np.nonzero(known)
    m = int(round(cfg.map_margin / cfg.cell))
    r0, r1 = max(rows.min() - m, 0), min(rows.max() + m + 1, lo.shape[0])
    c0, c1 = max(cols.min() - m, 0), min(cols.max() + m + 1, lo.shape[1])
    lo = lo[r0:r1, c0:c1]
    p = 1.0 - 1.0 / (1.0 + libm.exp(lo.astype(np.float64)))
    img = np.full(lo.shape, 205, np.uint8)
    img[(lo != 0) & (p > cfg.occupied_threshold)] = 0
    img[(lo != 0) & (p < cfg.free_threshold)] = 254
    return img[::-1].copy(), x0 + c0 * cfg.cell, y0 + r0 * cfg.cell


def write_pgm(path: Path, img: np.ndarray) -> None:
    """Write a uint8 image (H, W), row 0 = top, as a binary 8-bit PGM (P5)."""
    with open(path, "wb") as f:
        f.write(f"P5\n# muqi slam2d\n{img.shape[1]} {img.shape[0]}\n255\n".encode("ascii"))
        f.write(img.tobytes())


def check_out_dir(out: Path, force: bool) -> None:
    """Raise :class:`OutputError` when ``out`` is a file, or holds an output and not ``force``."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if out.exists() and not force:
        present = [n for n in OUTPUT_FILES if (out / n).exists()]
        if present:
            raise OutputError(f"{out / present[0]}: exists (use --force to overwrite)")


def map_verdict(stats: dict) -> dict:
    """The entry of a run's ``stats`` that judges its map: the graph's (its loops' correction of
    the filter) where the graph ran, else the pf back end's ``loop_check``; {} when neither ran."""
    return stats.get("graph") or stats.get("loop_check") or {}


def _broken_mark(
    res: PFResult, cfg: PFConfig, ox: float, oy: float, rows: int
) -> tuple[tuple[float, float] | None, float | None]:
    """Where (map image column, row) and when (s from the first scan) the run says its map is
    likely broken (:func:`map_verdict`), or (None, None); ``ox``, ``oy``: the image's lower-left
    corner (m), ``rows`` its height."""
    e = map_verdict(res.stats)
    at, i = e.get("largest_correction_at_s"), e.get("largest_correction_at_scan")
    if not e.get("likely_broken") or at is None or i is None:
        return None, None
    x, y = res.poses[i, :2]
    return ((x - ox) / cfg.cell, rows - 1 - (y - oy) / cfg.cell), float(at)


def map_png(
    log: CarmenLog,
    res: PFResult,
    cfg: PFConfig,
    image: tuple[np.ndarray, float, float] | None = None,
) -> np.ndarray:
    """The image of ``map.png`` (RGB uint8): the map (``image``, as :func:`map_image` gives it,
    else computed) with the health strips and the likely-broken mark (:func:`map_sheet`)."""
    img, ox, oy = image if image is not None else map_image(res, cfg)
    mark_px, mark_t = _broken_mark(res, cfg, ox, oy, img.shape[0])
    series = res.stats.get("health", {}).get("series")
    return map_sheet(img, series, log.duration, mark_px, mark_t)


def write_outputs(
    out: Path, log: CarmenLog, res: PFResult, cfg: PFConfig, extra: dict | None = None
) -> dict:
    """Write trajectory, map and summary of ``res`` into ``out`` (see module doc); returns the
    summary (``extra`` merged into it)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        t_ns = np.round(res.t * 1e9).astype(np.int64)
        xyz = np.column_stack([res.poses[:, 0], res.poses[:, 1], np.zeros(len(res.poses))])
        with atomic_path(out / "trajectory.tum") as tmp:
            write_tum(tmp, t_ns, xyz, yaw_to_quat(res.poses[:, 2]))
        img, ox, oy = map_image(res, cfg)
        with atomic_path(out / "map.pgm") as tmp:
            write_pgm(tmp, img)
        with atomic_path(out / "map.yaml") as tmp:
            tmp.write_text(
                f"image: map.pgm\nresolution: {cfg.cell}\n"
                f"origin: [{ox:.6f}, {oy:.6f}, 0.0]\nnegate: 0\n"
                f"occupied_thresh: {cfg.occupied_threshold}\nfree_thresh: {cfg.free_threshold}\n"
                "mode: trinary\n",
                encoding="ascii",
            )
        from PIL import Image

        with atomic_path(out / "map.png") as tmp:
            Image.fromarray(map_png(log, res, cfg, (img, ox, oy))).save(tmp, format="PNG")
        summary = {
            "log": str(log.path),
            "scans": len(log.scans),
            "duration_s": log.duration,
            "lines": log.n_lines,
            "skipped_lines": log.skips.summary(),
            **res.stats,
            "map": {
                "width": int(img.shape[1]),
                "height": int(img.shape[0]),
                "origin": [ox, oy],
                "resolution": cfg.cell,
            },
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            **(extra or {}),
            "config": cfg.model_dump(),
        }
        with atomic_path(out / "summary.json") as tmp:
            tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{out}: cannot write outputs: {exc.strerror or exc}") from None
    return summary


def render_map(scans: LaserScans, poses: np.ndarray, cfg: PFConfig) -> TileMaps:
    """One occupancy map (a single-particle :class:`TileMaps`) of every scan at ``poses`` (N, 3),
    with the filter's insertion rules (hits shorter than ``max_range_used``, free space along the
    hits ``free_beam_spacing_deg`` apart)."""
    maps = TileMaps(1, cfg.cell)
    for i in range(len(scans)):
        lox, loy, lot = scans.laser_offset(i)
        b = scan_beams(scans, i, cfg, (lox, loy, lot))
        maps.integrate(
            poses[i : i + 1],
            lox,
            loy,
            b["bx"],
            b["by"],
            b["hit"],
            b["trace"],
            cfg.l_occ,
            cfg.l_free,
            cfg.l_min,
            cfg.l_max,
        )
    return maps


def _correction(log: CarmenLog, moved: float, at_scan: int, cfg: PFConfig) -> dict:
    """How far loops moved (or would move) the filter's trajectory at most (m, after a rigid fit),
    when (s from the first scan; None: no loop) and whether its map is therefore likely broken."""
    return {
        "largest_correction_m": moved,
        "largest_correction_at_s": (
            float(log.scans.t[at_scan] - log.scans.t[0]) if at_scan >= 0 else None
        ),
        "largest_correction_at_scan": at_scan if at_scan >= 0 else None,
        "likely_broken": moved > cfg.graph.broken_correction_m,
    }


def graph_pass(
    log: CarmenLog,
    res: PFResult,
    cfg: PFConfig,
    progress: Callable[[int, int], None] | None = None,
) -> PFResult:
    """The pose-graph back end (:mod:`muqi_graph.frontend.graph2d`) over the filter's trajectory:
    the optimised per-scan poses with the map rendered from them; its figures in ``stats``."""
    t0 = time.perf_counter()
    g = Graph2D(cfg.graph, log.scans, res.poses).run(progress)
    maps = render_map(log.scans, g.poses, cfg)
    moved, at = largest_correction(res.poses, g.poses)
    stats = {
        **res.stats,
        "graph": {
            "keyframes": len(g.keyframes),
            "loop_candidates": g.candidates,
            "loops": len(g.loops),
            **_correction(log, moved, at, cfg),
            "wall_s": time.perf_counter() - t0,
            **g.stats,
        },
    }
    return PFResult(res.t, g.poses, res.update_scans, 0, maps, stats)


def check_pass(
    log: CarmenLog, res: PFResult, cfg: PFConfig, graph: Graph2D | None = None
) -> PFResult:
    """The filter's result with ``stats["loop_check"]``: :meth:`Graph2D.loop_check` of its
    trajectory (``cfg.graph.check_pairs`` candidates; on ``graph`` where given, a Graph2D of
    ``res.poses``), or the solver's ``error`` where it failed; unchanged with 0 pairs."""
    if cfg.graph.check_pairs == 0 or len(res.poses) < 2:
        return res
    t0 = time.perf_counter()
    try:
        c = (graph or Graph2D(cfg.graph, log.scans, res.poses)).loop_check(cfg.graph.check_pairs)
        check = {
            "candidates": c.candidates,
            "loops": c.loops,
            **_correction(log, c.largest_correction_m, c.at_scan, cfg),
        }
    except EstimationError as exc:  # a check that cannot solve does not cost the run its outputs
        check = {"error": str(exc), "likely_broken": False}
    stats = {**res.stats, "loop_check": {**check, "wall_s": time.perf_counter() - t0}}
    return PFResult(res.t, res.poses, res.update_scans, res.best, res.maps, stats)


def smooth_pass(
    log: CarmenLog,
    res: PFResult,
    cfg: PFConfig,
    progress: Callable[[int, int], None] | None = None,
    graph: Graph2D | None = None,
) -> PFResult:
    """The filter's per-scan trajectory smoothed along the log (:meth:`Graph2D.smoothed`: the
    odometry and each scan's ICP onto its next ``cfg.smooth_scan_span``, each scan held about the
    filter's pose; on ``graph`` where given, a Graph2D of ``res.poses``), the filter's map kept;
    unchanged with a span of 0."""
    if cfg.smooth_scan_span == 0 or len(res.poses) < 2:
        return res
    t0 = time.perf_counter()
    poses, n_edges = (graph or Graph2D(cfg.graph, log.scans, res.poses)).smoothed(
        cfg.smooth_scan_span,
        cfg.smooth_hold_xy,
        cfg.smooth_hold_angle,
        progress,
        cfg.smooth_relative_error_tol,
    )
    stats = {
        **res.stats,
        "smooth": {"scan_edges": n_edges, "wall_s": time.perf_counter() - t0},
    }
    return PFResult(res.t, poses, res.update_scans, res.best, res.maps, stats)


def pf_backend_pass(
    log: CarmenLog,
    res: PFResult,
    cfg: PFConfig,
    progress: Callable[[int, int], None] | None = None,
) -> PFResult:
    """``--backend pf`` after the filter: the loop check of its trajectory (:func:`check_pass`),
    then the smoothing (:func:`smooth_pass`, ``progress``), on one Graph2D of its poses."""
    needed = len(res.poses) >= 2 and (cfg.graph.check_pairs > 0 or cfg.smooth_scan_span > 0)
    graph = Graph2D(cfg.graph, log.scans, res.poses) if needed else None
    return smooth_pass(log, check_pass(log, res, cfg, graph), cfg, progress, graph)


def read_log(
    log_path: str | Path, scan_topic: str = "/scan", odom_topic: str = "/odom"
) -> tuple[CarmenLog, dict]:
    """A CARMEN log, or a bag's LaserScan and odometry as one (:mod:`muqi_graph.io.laser_bag`),
    and what the summary says of its source."""
    if is_bag(log_path):
        log, geometry = read_laser_bag(log_path, scan_topic, odom_topic)
        return log, {"scan": asdict(geometry), "odometry": odom_topic}
    return read_carmen(log_path), {}


def run_slam2d(
    log_path: str | Path,
    out: str | Path,
    cfg: PFConfig | None = None,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    scan_topic: str = "/scan",
    odom_topic: str = "/odom",
    backend: Literal["pf", "graph"] = "pf",
    graph_progress: Callable[[int, int], None] | None = None,
    smooth_progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run the particle filter on a CARMEN log or a bag's LaserScan topic (``scan_topic``, with
    ``odom_topic``: an Odometry topic or ``/tf``), then with ``backend="graph"`` the pose-graph
    pass, else the smoothing of its trajectory (:func:`smooth_pass`), and write the outputs;
    returns the summary.

    Raises:
        InputError: the log is missing, empty or holds no scan (a bag: :class:`BagError`).
        OutputError: an output exists (without ``force``) or cannot be written.
    """
    cfg = cfg or PFConfig()
    out = Path(out)
    check_out_dir(out, force)
    t0 = time.perf_counter()
    log, source = read_log(log_path, scan_topic, odom_topic)
    extra = {"backend": backend, **source}
    pf = ParticleFilter(cfg, log.scans)
    n = len(log.scans)
    res = pf.run(None if progress is None else (lambda i: progress(i + 1, n)))
    res.stats["pf_wall_s"] = time.perf_counter() - t0
    if backend == "graph":
        res = graph_pass(log, res, cfg, graph_progress)
    else:
        res = pf_backend_pass(log, res, cfg, smooth_progress)
    wall = time.perf_counter() - t0
    res.stats["wall_s"] = wall
    res.stats["x_real_time"] = log.duration / wall if wall > 0 else math.inf
    return write_outputs(out, log, res, cfg, extra)
