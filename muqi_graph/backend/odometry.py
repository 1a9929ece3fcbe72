"""Lidar odometry: KISS-ICP over the sweeps, with an optional wheel-odometry prior.

A thin adapter around ``kiss_icp`` (the only module of the package that imports it). Each sweep is
registered against KISS-ICP's local voxel map, in order; the result is one pose per sweep.

Frames and units:
    * KISS frame: ``base_link`` at the first sweep's ``t_ref`` (so ``poses[0]`` is the identity).
    * ``poses[k]`` = ``T_kiss_base`` at ``sweeps[k].t_ref``, (4, 4), metres.
    * Sweep points are (N, 3) in ``base_link`` at the sweep's ``t_ref``, m; sweep times are (N,) s
      relative to ``t_ref``.

Deskew modes (``deskew=``):
    ``"ours"``  the points were already placed beam by beam (``SweepConfig(deskew="per_beam")``);
                KISS-ICP's deskew is off and it receives *no* timestamps (an empty array), so its
                deskew code can never run.
    ``"kiss"``  KISS-ICP's constant-velocity deskew: the points must not be motion-compensated
                already (each point in ``base_link`` at its own beam time); the per-point times are
                normalised here to [0, 1] per sweep.

What KISS-ICP 1.3.0 does with timestamps (measured on the installed binary, see
``tests/test_odometry.py``):
    * with ``deskew=False`` or an empty timestamp array it does not deskew at all;
    * otherwise it normalises the stamps itself, ``s = (t - min) / (max - min)``, and moves every
      point by ``exp((s - 1) * log(last_delta))``, i.e. into the frame at the *last* stamp (not the
      middle). ``run_kiss_icp`` converts those end-of-sweep poses back to ``t_ref``;
    * all-equal stamps give ``0 / 0`` -> NaN -> ``SOPHUS_ENSURE failed: SO3::exp`` -> ``abort()``:
      the whole Python process dies, nothing is raised. Non-finite stamps do the same;
    * fewer stamps than points: ``IndexError`` from the C++ vector's range check.
    This module therefore never hands KISS-ICP a degenerate stamp array: such a sweep is registered
    without deskew (noted in ``IcpOdometryResult.deskewed``).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np

from muqi_graph.backend.settings import KissConfig
from muqi_graph.backend.sweeps import Sweep
from muqi_graph.errors import InputError
from muqi_graph.geometry import invert, se3_power

MIN_POINTS = 100
"""Sweeps with fewer valid points (finite, inside the range window) are not registered."""

KISS_CONVERGENCE = 3.0e-4
"""KISS-ICP's convergence criterion (the norm of its last Gauss-Newton step, m and rad mixed).
KISS-ICP's default, 1e-4, took 24 steps per basement sweep and 56 per mine sweep (point-to-point
ICP creeps towards its fixed point, each step ~0.8x the last); 3e-4 stops 1/3 to 2/5 of those
steps earlier with the per-scan ATE, loops and basement maps unchanged on four 300 s missions
(docs/speed.md), for 30-45 % less KISS-ICP CPU."""

_EPOCH_SCALE_S = 1.0e5
"""Per-point times larger than this (s, about a day) cannot be relative to the sweep's t_ref."""


@dataclass
class IcpOdometryResult:
    """KISS-ICP poses of a list of sweeps.

    Attributes:
        poses: (4, 4) ``T_kiss_base`` at each sweep's ``t_ref``; ``poses[0]`` is the identity (the
            KISS frame is base_link at the first sweep's t_ref).
        used: False where the sweep was not registered (too few valid points); its pose is then
            predicted (wheel odometry with the prior, else KISS-ICP's constant velocity).
        fitness: fraction (0..1) of the registered (downsampled) sweep points that lie within
            ``cfg.voxel_size`` of a point of the local map as it was before this sweep was added:
            an overlap / inlier ratio. NaN for the first registered sweep (empty map) and skipped
            ones.
        seconds: wall time of the whole loop (KISS-ICP plus the fitness queries), s.
        kiss_seconds: the part of ``seconds`` spent inside ``KissICP.register_frame``, s.
        sigma: KISS-ICP's adaptive threshold used for each registration, m (correspondences were
            accepted up to 3 sigma); NaN for skipped sweeps.
        correction: translation of the model deviation ``inv(initial_guess) @ pose``, m: how far ICP
            moved the sweep from the prediction; NaN for skipped sweeps.
        points: valid points handed to KISS-ICP per sweep (0 when skipped below the minimum, the
            count otherwise).
        deskewed: whether KISS-ICP deskewed the sweep (only in ``deskew="kiss"`` mode, and only
            with usable timestamps and a non-identity motion).
    """

    poses: list[np.ndarray]
    used: list[bool]
    fitness: list[float]
    seconds: float
    kiss_seconds: float = 0.0
    sigma: list[float] = field(default_factory=list)
    correction: list[float] = field(default_factory=list)
    points: list[int] = field(default_factory=list)
    deskewed: list[bool] = field(default_factory=list)


def relative_poses(poses: list[np.ndarray]) -> list[np.ndarray]:
    """Between-pose motions ``T_{k,k+1} = inv(T_k) @ T_{k+1}`` (K - 1 of them for K poses)."""
    return [invert(a) @ b for a, b in zip(poses[:-1], poses[1:])]


def kiss_config(cfg: KissConfig, *, deskew: bool):  # noqa: ANN201 - kiss_icp.config.KISSConfig
    """``kiss_icp.config.KISSConfig`` with our settings (voxel, ranges, threshold, deskew)."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.config.config import (
        AdaptiveThresholdConfig,
        DataConfig,
        MappingConfig,
        RegistrationConfig,
    )

    return KISSConfig(
        # one thread: KISS-ICP's TBB reductions sum in a run-dependent order, which made the same
        # bag give poses differing in the last bit from run to run (tests/test_determinism.py)
        registration=RegistrationConfig(max_num_threads=1, convergence_criterion=KISS_CONVERGENCE),
        data=DataConfig(max_range=cfg.max_range, min_range=cfg.min_range, deskew=deskew),
        mapping=MappingConfig(
            voxel_size=cfg.voxel_size, max_points_per_voxel=cfg.max_points_per_voxel
        ),
        adaptive_threshold=AdaptiveThresholdConfig(
            initial_threshold=cfg.initial_threshold, min_motion_th=cfg.min_motion_th
        ),
    )


def run_kiss_icp(
    sweeps: list[Sweep],
    cfg: KissConfig,
    *,
    odometry_prior: bool | None = None,
    deskew: Literal["ours", "kiss"] = "ours",
    min_points: int = MIN_POINTS,
) -> IcpOdometryResult:
    """Register the sweeps in order with KISS-ICP.

    Args:
        sweeps: in time order. ``deskew="ours"``: built with per-beam deskew. ``deskew="kiss"``:
            points not motion-compensated (each in base_link at its beam time), ``times`` per point.
        cfg: voxel size, range window (m, from the sweep origin), points per voxel, initial
            threshold and minimum motion of KISS-ICP's adaptive threshold.
        odometry_prior: the initial guess of sweep k is the last pose times the wheel-odometry
            motion ``inv(T_odom_ref[k-1]) @ T_odom_ref[k]`` (written into KISS-ICP's ``last_delta``,
            so in
            ``"kiss"`` mode it also drives the deskew); False: KISS-ICP's own constant-velocity
            model. Default ``cfg.use_odometry_prior``.
        deskew: see the module docstring.
        min_points: sweeps with fewer valid points are skipped and their pose predicted.

    Raises:
        InputError: no sweeps, a sweep whose points are not (N, 3), or times that do not match the
            points in ``"kiss"`` mode.
    """
    if deskew not in ("ours", "kiss"):
        raise InputError(f"run_kiss_icp: deskew must be 'ours' or 'kiss', not {deskew!r}")
    if not sweeps:
        raise InputError(
            "run_kiss_icp: no sweeps to register (the mission produced none, or all were skipped)"
        )
    prior = cfg.use_odometry_prior if odometry_prior is None else bool(odometry_prior)
    from kiss_icp.kiss_icp import KissICP

    kiss_deskew = deskew == "kiss"
    kiss = KissICP(kiss_config(cfg, deskew=kiss_deskew))
    empty = np.zeros(0)
    raw_poses: list[np.ndarray] = []  # T_kissinternal_base(t_ref), before re-anchoring
    out = IcpOdometryResult([], [], [], 0.0)
    start = time.perf_counter()
    for k, sweep in enumerate(sweeps):
        points, stamps, s_ref = _prepare(sweep, cfg, kiss_deskew)
        if prior:
            if k > 0:
                kiss.last_delta = invert(sweeps[k - 1].T_odom_ref) @ sweep.T_odom_ref
            elif kiss_deskew and len(sweeps) > 1:
                # the first sweep has no predecessor: deskew it with the motion towards the next
                # one, scaled to its own duration (the first half-nod is often shorter); the map is
                # empty, so this delta only shapes the deskew, and the output is re-anchored anyway
                gap = sweeps[1].t_ref - sweep.t_ref
                frac = (sweep.t_end - sweep.t_start) / gap if gap > 0 else 1.0
                kiss.last_delta = se3_power(invert(sweep.T_odom_ref) @ sweeps[1].T_odom_ref, frac)
        delta = np.array(kiss.last_delta, dtype=float)
        moving = not np.allclose(delta, np.eye(4), atol=1e-12)
        use_stamps = kiss_deskew and stamps is not None and moving
        # KISS-ICP poses refer to the frame of the last stamp when it deskews, else to the points'
        # frame
        to_ref = se3_power(delta, s_ref - 1.0) if use_stamps else np.eye(4)
        if len(points) < min_points:
            predicted = kiss.last_pose @ delta
            kiss.last_pose = predicted
            # in "kiss" mode the neighbours' KISS poses are end-of-sweep poses: keep that convention
            raw_poses.append(
                predicted @ (se3_power(delta, s_ref - 1.0) if kiss_deskew and moving else to_ref)
            )
            out.used.append(False)
            out.fitness.append(float("nan"))
            out.sigma.append(float("nan"))
            out.correction.append(float("nan"))
            out.points.append(len(points))
            out.deskewed.append(False)
            continue
        guess = kiss.last_pose @ delta
        sigma = float(kiss.adaptive_threshold.get_threshold())
        map_points = _map_points(kiss)
        tic = time.perf_counter()
        _frame, source = kiss.register_frame(points, stamps if use_stamps else empty)
        out.kiss_seconds += time.perf_counter() - tic
        pose = np.array(kiss.last_pose, dtype=float)
        raw_poses.append(pose @ to_ref)
        out.used.append(True)
        out.fitness.append(_fitness(map_points, source, pose, cfg.voxel_size))
        out.sigma.append(sigma)
        out.correction.append(float(np.linalg.norm((invert(guess) @ pose)[:3, 3])))
        out.points.append(len(points))
        out.deskewed.append(use_stamps)
    out.seconds = time.perf_counter() - start
    anchor = invert(raw_poses[0])
    out.poses = [anchor @ T for T in raw_poses]
    out.poses[0] = np.eye(4)
    return out


def _prepare(
    sweep: Sweep, cfg: KissConfig, with_times: bool
) -> tuple[np.ndarray, np.ndarray | None, float]:
    """Valid points (finite, inside the range window), their normalised stamps and s(t_ref).

    Returns (points (M, 3) float64, stamps (M,) in [0, 1] or None when unusable, s_ref in [0, 1]).
    """
    pts = np.asarray(sweep.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(
            f"run_kiss_icp: sweep {sweep.index}: points must be (N, 3), not {pts.shape}"
        )
    keep = np.all(np.isfinite(pts), axis=1)
    times = None
    if with_times:
        times = np.asarray(sweep.times)
        if times.shape != (len(pts),):
            raise InputError(
                f"run_kiss_icp: sweep {sweep.index}: {times.shape} times for {len(pts)} points"
            )
        if times.dtype.kind == "f":
            keep &= np.isfinite(times)
    r = np.linalg.norm(np.where(keep[:, None], pts, 0.0), axis=1)
    keep &= (r > cfg.min_range) & (r < cfg.max_range)  # KISS-ICP's own (strict) window
    pts = pts[keep]
    span = sweep.t_end - sweep.t_start
    s_ref = float(np.clip((sweep.t_ref - sweep.t_start) / span, 0.0, 1.0)) if span > 0 else 0.5
    if times is None or len(pts) == 0:
        return pts, None, s_ref
    t = times[keep]
    t0 = t.min()
    rel = (t - t0).astype(
        np.float64
    )  # subtract first in the native dtype (int64 epoch ns stay exact)
    width = float(rel.max())
    if not np.isfinite(width) or width <= 0.0:
        return pts, None, s_ref  # all-equal stamps would abort the process inside KISS-ICP
    absolute = float(np.max(np.abs(np.asarray([t0, t.max()], dtype=np.float64)))) > _EPOCH_SCALE_S
    if absolute:
        warnings.warn(
            f"sweep {sweep.index}: point times look absolute (epoch-scale), not relative to t_ref; "
            "normalising them per sweep",
            stacklevel=3,
        )
    else:
        s_ref = float(np.clip(-float(t0) / width, 0.0, 1.0))  # where t = 0 (t_ref) falls
    return pts, rel / width, s_ref


GRID_MAX_CELLS = 1 << 24
"""The most cells (16.8 M, 134 MB of cell starts) of the dense grid :func:`near_fraction` bins the
map in; a wider map (a much longer ``max_range``) is searched with a k-d tree instead."""

_CELL_MARGIN = 1.0 + 1e-6
"""Grid cells are this much wider than the radius, so that a point closer than the radius on an
axis is never two cells away there after rounding (the division's error is ~1e-16 relative)."""


def _map_points(kiss) -> np.ndarray | None:  # noqa: ANN001 - KISS-ICP's local map, (M, 3) m
    """The local map's points (KISS frame, m) before the next sweep is added, None when empty."""
    if kiss.local_map.empty():
        return None
    return np.ascontiguousarray(kiss.local_map.point_cloud(), dtype=np.float64)


def near_fraction(reference: np.ndarray, query: np.ndarray, radius: float) -> float:
    """Fraction (0..1) of the ``query`` points with a ``reference`` point closer than ``radius``.

    The same figure as a k-d tree's ``query(query, k=1, distance_upper_bound=radius)`` counted
    finite (strictly closer, the squared distance summed x, y, z and compared with
    ``radius**2``), found on a dense grid of cells a little wider than ``radius``: the reference
    points are bucketed by cell (a counting sort), and each query point looks at the 27 cells
    around its own and stops at the first point close enough. About ten times cheaper than
    building a k-d tree of KISS-ICP's whole local map for every sweep (which cost 14 % of the
    KISS-ICP stage); a map too wide for the grid (:data:`GRID_MAX_CELLS`) uses the k-d tree.

    Args:
        reference: (M, 3) float64, m.
        query: (N, 3) float64, the same frame, m.
        radius: m, > 0.

    Returns:
        The fraction, NaN when ``query`` or ``reference`` is empty.
    """
    ref = np.ascontiguousarray(reference, dtype=np.float64)
    q = np.ascontiguousarray(query, dtype=np.float64)
    if len(ref) == 0 or len(q) == 0:
        return float("nan")
    cell = float(radius) * _CELL_MARGIN
    lo, hi = _bounds(ref, q)
    # +1 on each side for the neighbours of the first and last cells, +1 for rounding
    dims = np.floor((hi - lo) / cell).astype(np.int64) + 3
    if float(np.prod(dims.astype(np.float64))) > GRID_MAX_CELLS:
        from scipy.spatial import cKDTree

        dist, _ = cKDTree(ref).query(q, k=1, distance_upper_bound=radius, workers=-1)
        return float(np.mean(np.isfinite(dist)))
    hits = _near_count(ref, q, lo, cell, int(dims[0]), int(dims[1]), int(dims[2]), radius**2)
    return hits / len(q)


_ORDER = np.array(
    sorted(
        ((i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)),
        key=lambda o: (abs(o[0]) + abs(o[1]) + abs(o[2]), o),
    ),
    dtype=np.int64,
)
"""The 27 cells around a query's, its own first, then faces, edges, corners."""

_GAP2 = (1.0 / _CELL_MARGIN) ** 2 * (1.0 + 1e-9)
"""Squared gap (cell units) beyond which a neighbour cell holds no point within the radius; the
1e-9 keeps a point at the radius up to rounding (the gap is a lower bound of its distance)."""


@numba.njit(cache=True)
def _bounds(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """Per-axis minimum and maximum (3,) over the rows of two (N, 3) arrays, in one pass each."""
    lo = a[0].copy()
    hi = a[0].copy()
    for arr in (a, b):
        for i in range(arr.shape[0]):
            for d in range(3):
                v = arr[i, d]
                if v < lo[d]:
                    lo[d] = v
                if v > hi[d]:
                    hi[d] = v
    return lo, hi


@numba.njit(cache=True)
def _near_count(
    ref: np.ndarray,
    q: np.ndarray,
    lo: np.ndarray,
    cell: float,
    nx: int,
    ny: int,
    nz: int,
    r2: float,
) -> int:  # pragma: no cover - numba
    """How many rows of ``q`` have a row of ``ref`` at squared distance < ``r2`` (see
    :func:`near_fraction`; cells of ``cell`` m from ``lo``, indices shifted by one)."""
    m = ref.shape[0]
    start = np.zeros(nx * ny * nz + 1, dtype=np.int64)
    key = np.empty(m, dtype=np.int64)
    for i in range(m):
        ix = int(np.floor((ref[i, 0] - lo[0]) / cell)) + 1
        iy = int(np.floor((ref[i, 1] - lo[1]) / cell)) + 1
        iz = int(np.floor((ref[i, 2] - lo[2]) / cell)) + 1
        k = (ix * ny + iy) * nz + iz
        key[i] = k
        start[k + 1] += 1
    for k in range(nx * ny * nz):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    pts = np.empty((m, 3), dtype=np.float64)
    for i in range(m):
        j = fill[key[i]]
        fill[key[i]] = j + 1
        pts[j, 0], pts[j, 1], pts[j, 2] = ref[i, 0], ref[i, 1], ref[i, 2]
    hits = 0
    for n in range(q.shape[0]):
        x, y, z = q[n, 0], q[n, 1], q[n, 2]
        fx, fy, fz = (x - lo[0]) / cell, (y - lo[1]) / cell, (z - lo[2]) / cell
        cx, cy, cz = int(np.floor(fx)), int(np.floor(fy)), int(np.floor(fz))
        # the query's own cell first (where a hit is likeliest), then the other 26, skipping a
        # cell whose nearest face is already farther than the radius (in cell units, with margin)
        ux, uy, uz = fx - cx, fy - cy, fz - cz
        found = False
        for o in range(27):
            ox, oy, oz = _ORDER[o, 0], _ORDER[o, 1], _ORDER[o, 2]
            gx = 0.0 if ox == 0 else (ux if ox < 0 else 1.0 - ux)
            gy = 0.0 if oy == 0 else (uy if oy < 0 else 1.0 - uy)
            gz = 0.0 if oz == 0 else (uz if oz < 0 else 1.0 - uz)
            if gx * gx + gy * gy + gz * gz > _GAP2:
                continue
            k = ((cx + 1 + ox) * ny + (cy + 1 + oy)) * nz + (cz + 1 + oz)
            for j in range(start[k], start[k + 1]):
                dx = x - pts[j, 0]
                dy = y - pts[j, 1]
                dz = z - pts[j, 2]
                if dx * dx + dy * dy + dz * dz < r2:
                    found = True
                    break
            if found:
                break
        if found:
            hits += 1
    return hits


def _fitness(
    map_points: np.ndarray | None, source: np.ndarray, pose: np.ndarray, radius: float
) -> float:
    """:func:`near_fraction` of the registered ``source`` (KISS frame via ``pose``) in the map."""
    if map_points is None or len(source) == 0:
        return float("nan")
    world = np.asarray(source) @ pose[:3, :3].T + pose[:3, 3]
    return near_fraction(map_points, world, radius)
