"""Change between two surveys of the same workings: M3C2 distances and face advance.

All clouds are (N, 3) float64 points in metres in run A's frame (run B already aligned by
:func:`muqi_graph.survey.registration.align_surveys`).

Sign convention (both functions): a surface of B that moved away from the void, into the rock
(excavation, overbreak, a face advance) is POSITIVE; one that moved into the void (convergence,
a wall squeezing in, a fall of ground lying on the floor) is NEGATIVE. The void is located by a
"void axis", the trajectory of run A ((T, 3), m): the robot drove through the void, so a normal
points into the void when it points towards the nearest trajectory point.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from muqi_graph.errors import EstimationError, InputError, OutputError
from muqi_graph.io.atomic import atomic_path
from muqi_graph.survey.registration import Alignment

MIN_NORMAL_NEIGHBOURS = 6  # fewer points in the normal ball: no plane, no distance
NORMAL_NEIGHBOURS = 64  # at most this many nearest points of the ball give the plane
NORMAL_CHUNK = 20_000  # core points per vectorised block (about 30 MB of neighbours)


@dataclass(frozen=True)
class ChangeResult:
    """M3C2 change at core points of run A.

    Attributes:
        core: (C, 3) float64 core points, m, A's frame.
        distance: (C,) signed change, m (positive into the rock, negative into the void); NaN
            where B has no points in the cylinder within ``max_distance_m`` or A gives no normal.
        uncertainty: (C,) level of detection at 95 % (py4dgeo ``lodetection``), m; NaN as above.
        normals: (C, 3) unit normals of A at the core points, pointing INTO the void; the distance
            is ``-(normal . (mean_B - mean_A))`` along the cylinder.
    """

    core: np.ndarray
    distance: np.ndarray
    uncertainty: np.ndarray
    normals: np.ndarray

    @property
    def significant(self) -> np.ndarray:
        """(C,) bool: a finite change larger than its level of detection."""
        d = np.nan_to_num(self.distance, nan=0.0)
        u = np.nan_to_num(self.uncertainty, nan=np.inf)
        return np.isfinite(self.distance) & (np.abs(d) > u)

    def stats(self) -> dict[str, float | int]:
        """Median, 5th and 95th percentile of the finite distances (m), share significant."""
        d = self.distance[np.isfinite(self.distance)]
        if len(d) == 0:
            return {"core_points": len(self.core), "with_distance": 0}
        p5, med, p95 = np.percentile(d, [5, 50, 95])
        return {
            "core_points": len(self.core),
            "with_distance": len(d),
            "median_m": float(med),
            "p5_m": float(p5),
            "p95_m": float(p95),
            "share_significant": float(self.significant.sum() / len(d)),
        }


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N, 3) -> (K, 3) float64, the mean of the points in each ``voxel_m`` voxel (open3d)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(pcd.voxel_down_sample(voxel_m).points, dtype=np.float64)


def _check(points: np.ndarray, name: str, min_n: int = 10) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name}: expected (N, 3) points, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < min_n:
        raise InputError(f"{name}: {len(p)} finite points, at least {min_n} needed")
    return np.ascontiguousarray(p)


def pca_normals(
    core: np.ndarray, cloud: np.ndarray, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Plane normals of ``cloud`` (N, 3) in a ball of ``radius_m`` about each core point (C, 3).

    Hand-written (vectorised covariance of the ``NORMAL_NEIGHBOURS`` nearest points within the
    ball) rather than open3d's ``estimate_normals`` because the core points are not points of the
    cloud the normals come from.

    Returns:
        (normals (C, 3) unit, arbitrary sign; ok (C,) bool, False where the ball holds fewer than
        ``MIN_NORMAL_NEIGHBOURS`` points).
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud)
    normals = np.empty((len(core), 3))
    counts = np.empty(len(core), dtype=np.int64)
    for lo in range(0, len(core), NORMAL_CHUNK):  # chunks bound the (chunk, K, 3) arrays
        c = core[lo : lo + NORMAL_CHUNK]
        # the nearest NORMAL_NEIGHBOURS within the ball: fixed-shape arrays, fully vectorised
        dist, idx = tree.query(c, k=NORMAL_NEIGHBOURS, distance_upper_bound=radius_m)
        valid = np.isfinite(dist)  # (c, K)
        cnt = valid.sum(axis=1)
        p = cloud[np.where(valid, idx, 0)] - c[:, None, :]  # relative: no cancellation at grid xy
        p[~valid] = 0.0
        n = np.maximum(cnt, 1).astype(np.float64)[:, None, None]
        mean = p.sum(axis=1)[:, :, None] / n
        cov = np.einsum("cki,ckj->cij", p, p) / n - mean @ mean.transpose(0, 2, 1)
        _, vec = np.linalg.eigh(cov)
        normals[lo : lo + NORMAL_CHUNK] = vec[:, :, 0]  # eigenvector of the smallest eigenvalue
        counts[lo : lo + NORMAL_CHUNK] = cnt
    ok = counts >= MIN_NORMAL_NEIGHBOURS
    normals[~ok] = (0.0, 0.0, 1.0)
    return normals, ok


def orient_into_void(
    points: np.ndarray, normals: np.ndarray, void_axis: np.ndarray | None
) -> np.ndarray:
    """Flip ``normals`` (C, 3) at ``points`` (C, 3) to point towards the nearest ``void_axis``
    point ((T, 3), m, e.g. run A's trajectory); with ``None``, towards the centroid of ``points``
    (right only for one convex void, e.g. a single straight drift)."""
    from scipy.spatial import cKDTree

    if void_axis is None:
        target = np.broadcast_to(points.mean(axis=0), points.shape)
    else:
        axis = np.asarray(void_axis, dtype=np.float64).reshape(-1, 3)
        axis = axis[np.isfinite(axis).all(axis=1)]
        if len(axis) == 0:
            raise InputError("void_axis: no finite trajectory points")
        _, j = cKDTree(axis).query(points, k=1)
        target = axis[j]
    flip = np.einsum("ij,ij->i", normals, target - points) < 0
    out = np.array(normals, dtype=np.float64)
    out[flip] *= -1.0
    return out


@contextmanager
def _quiet_py4dgeo() -> Iterator[None]:
    """py4dgeo logs INFO to stdout and into ``./py4dgeo.log``: for the call, hand its records to
    the root logger at WARNING instead (core code never prints, nor writes into the cwd)."""
    log = logging.getLogger("py4dgeo")
    saved = (log.handlers[:], log.level, log.propagate)
    log.handlers, log.propagate = [], True
    log.setLevel(logging.WARNING)
    try:
        yield
    finally:
        log.handlers, log.propagate = saved[0], saved[2]
        log.setLevel(saved[1])


def m3c2_change(
    cloud_a: np.ndarray,
    cloud_b_aligned: np.ndarray,
    *,
    core_points: np.ndarray | None = None,
    core_voxel_m: float = 0.15,
    normal_radius_m: float = 0.5,
    cyl_radius_m: float = 0.25,
    max_distance_m: float = 1.0,
    registration_error_m: float = 0.0,
    void_axis: np.ndarray | None = None,
) -> ChangeResult:
    """M3C2 distance (py4dgeo 1.2) from A to B at core points, with normals into the void.

    Args:
        cloud_a: (N, 3) reference survey, m.
        cloud_b_aligned: (M, 3) resurvey in A's frame, m.
        core_points: (C, 3) where to measure; default ``cloud_a`` voxel-downsampled at
            ``core_voxel_m``.
        core_voxel_m: voxel of the default core points, m.
        normal_radius_m: radius of the ball of A whose plane gives each core normal, m.
        cyl_radius_m: radius of the M3C2 projection cylinder, m.
        max_distance_m: half-length of the cylinder: changes beyond it are not found (NaN), m.
        registration_error_m: alignment error added to the level of detection, m (the
            Alignment's ``rms_m``).
        void_axis: (T, 3) points inside the void (run A's trajectory) that orient the normals;
            None: the centroid of the core points (one straight drift only).

    Returns:
        :class:`ChangeResult` (sign: see the module doc).

    Raises:
        InputError: a cloud is not (N, 3) or nearly empty, or a radius is not positive.
    """
    import py4dgeo

    a = _check(cloud_a, "cloud of run A")
    b = _check(cloud_b_aligned, "cloud of run B")
    for name, v in (
        ("normal_radius_m", normal_radius_m),
        ("cyl_radius_m", cyl_radius_m),
        ("max_distance_m", max_distance_m),
    ):
        if not v > 0:
            raise InputError(f"{name}: must be > 0, got {v}")
    core = (
        voxel_downsample(a, core_voxel_m)
        if core_points is None
        else _check(core_points, "core points", 1)
    )
    normals, ok = pca_normals(core, voxel_downsample(a, normal_radius_m / 5.0), normal_radius_m)
    normals = orient_into_void(core, normals, void_axis)
    # py4dgeo measures along its normal: n . (mean_B - mean_A). Giving it the normal into the
    # rock makes a surface that moved into the void negative (the module's sign convention).
    m = py4dgeo.M3C2(
        epochs=(py4dgeo.Epoch(a), py4dgeo.Epoch(b)),
        corepoints=core,
        cyl_radius=cyl_radius_m,
        normal_radii=(normal_radius_m,),
        max_distance=max_distance_m,
        registration_error=registration_error_m,
        corepoint_normals=np.ascontiguousarray(-normals),
    )
    with _quiet_py4dgeo():
        dist, unc = m.run()
    dist = np.array(dist, dtype=np.float64)
    lod = np.array(unc["lodetection"], dtype=np.float64)
    dist[~ok] = np.nan
    lod[~np.isfinite(dist)] = np.nan
    return ChangeResult(core=core, distance=dist, uncertainty=lod, normals=normals)


@dataclass(frozen=True)
class ExcavatedRegion:
    """One region where B has surface that A had not: an advanced face (or other excavation).

    Attributes:
        advance_m: how far the face moved along ``direction``, m.
        volume_m3: ``section_area_m2 * advance_m``, m3.
        section_area_m2: area of the 2D convex hull of the new points seen along ``direction``
            (the drift's section at the new face), m2.
        direction: (3,) unit drift direction at the face, pointing out of the old workings.
        face_before_m: position of the old face along ``direction`` from ``origin``, m.
        face_after_m: position of the new face along ``direction`` from ``origin``, m.
        origin: (3,) centroid of the new points, m.
        new_points: number of (downsampled) B points in the region.
        old_face_points: number of (downsampled) A points of the old face that B no longer has.
    """

    advance_m: float
    volume_m3: float
    section_area_m2: float
    direction: np.ndarray
    face_before_m: float
    face_after_m: float
    origin: np.ndarray
    new_points: int
    old_face_points: int

    def to_dict(self) -> dict[str, object]:
        """JSON-ready figures of the region."""
        return {
            "advance_m": self.advance_m,
            "volume_m3": self.volume_m3,
            "section_area_m2": self.section_area_m2,
            "direction": self.direction.tolist(),
            "origin": self.origin.tolist(),
            "face_before_m": self.face_before_m,
            "face_after_m": self.face_after_m,
            "new_points": self.new_points,
            "old_face_points": self.old_face_points,
        }


@dataclass(frozen=True)
class FaceAdvance:
    """All excavated regions, largest volume first, and their totals (m, m3)."""

    regions: tuple[ExcavatedRegion, ...] = field(default_factory=tuple)

    @property
    def volume_m3(self) -> float:
        """Sum of the regions' volumes, m3."""
        return float(sum(r.volume_m3 for r in self.regions))

    @property
    def advance_m(self) -> float:
        """The largest advance of a region, m (0 without regions)."""
        return float(max((r.advance_m for r in self.regions), default=0.0))

    def to_dict(self) -> dict[str, object]:
        """JSON-ready totals and per-region figures."""
        return {
            "advance_m": self.advance_m,
            "volume_m3": self.volume_m3,
            "regions": [r.to_dict() for r in self.regions],
        }


def _direction(
    new: np.ndarray, old_near: np.ndarray, void_axis: np.ndarray | None, window_m: float
) -> np.ndarray:
    """Unit drift direction at a new region: the principal axis of run A's trajectory within
    ``window_m`` of its point nearest the region, pointing towards the region; without a usable
    trajectory, from the centroid of the old points near the region to the new points'."""
    c = new.mean(axis=0)
    if void_axis is not None and len(void_axis) >= 2:
        axis = np.asarray(void_axis, dtype=np.float64)
        q = axis[np.argmin(np.linalg.norm(axis - c, axis=1))]
        near = axis[np.linalg.norm(axis - q, axis=1) <= window_m]
        if len(near) >= 2 and np.ptp(near, axis=0).max() > 0.1 * window_m:
            _, _, vt = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)
            d = vt[0]
            return d if d @ (c - q) >= 0 else -d
    if len(old_near) == 0:
        raise EstimationError("face advance: cannot tell the drift direction at a new region")
    d = c - old_near.mean(axis=0)
    norm = float(np.linalg.norm(d))
    if norm == 0.0:
        raise EstimationError("face advance: cannot tell the drift direction at a new region")
    return d / norm


def _cluster(points: np.ndarray, eps_m: float) -> np.ndarray:
    """(N,) int labels of DBSCAN clusters (open3d; -1 noise), deterministic."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pcd.cluster_dbscan(eps=eps_m, min_points=3, print_progress=False))


def face_advance(
    cloud_a: np.ndarray,
    cloud_b_aligned: np.ndarray,
    *,
    void_axis: np.ndarray | None = None,
    threshold_m: float = 0.3,
    voxel_m: float = 0.1,
    min_points: int = 50,
    window_m: float = 5.0,
    quantile: float = 99.0,
    min_old_face_points: int = 20,
) -> FaceAdvance:
    """Regions excavated between the surveys, their advance (m) and volume (m3).

    Method (testable against a drift lengthened by a known amount):

    1. Both clouds are voxel-downsampled at ``voxel_m``. B points with no A point within
       ``threshold_m`` are *new*; A points with no B point within ``threshold_m`` are *gone*
       (the old face, mined away).
    2. New points are clustered (DBSCAN, eps ``3 * voxel_m``); clusters under ``min_points``
       points are dropped (noise, coverage gaps).
    3. Per cluster: the drift direction d is the principal axis of run A's trajectory
       (``void_axis``) near it, pointing towards it. The new face lies at the ``quantile``
       percentile of the new points' positions along d, the old face at the same percentile of
       the gone points within the cluster's footprint (lateral radius, and at most 1 m behind
       it). ``advance = new face - old face``; the same statistic on both faces cancels a
       rounded or uneven face shape when the face keeps its shape.
    4. ``volume = section area * advance``, the section area being the 2D convex hull of the new
       points (the walls of the new length and the new face) projected along d. Exact for a
       straight advance of a convex section (a rectangular or arched drift); an overestimate
       for a concave section, and the hull assumes the advance does not bend.

    A new cluster with fewer than ``min_old_face_points`` gone points of A in its footprint is not
    an advance: B saw further there than A did (on the mine bench: three such regions, 17.7 m3
    in all, beside the true face), or A never saw that face. A new cluster whose advance comes
    out <= 0 (B surface in front of A's: e.g. a fall of ground in the void) is not an excavation
    either. Both are left out.

    Args:
        cloud_a: (N, 3) reference survey, m.
        cloud_b_aligned: (M, 3) resurvey in A's frame, m.
        void_axis: (T, 3) run A's trajectory, m (gives the drift direction); None: from the old
            points near a region to it.
        threshold_m: distance beyond which a point has no counterpart, m.
        voxel_m: downsampling voxel, m.
        min_points: smallest region, downsampled points.
        window_m: length of trajectory about the region used for its direction, m.
        quantile: percentile (0-100) along d that marks a face.
        min_old_face_points: gone points of A (downsampled) that a region needs behind it.

    Returns:
        :class:`FaceAdvance`, regions largest volume first (none when nothing was excavated).
    """
    from scipy.spatial import ConvexHull, QhullError, cKDTree

    if not threshold_m > 0 or not voxel_m > 0:
        raise InputError(f"threshold_m and voxel_m must be > 0, got {threshold_m}, {voxel_m}")
    a = voxel_downsample(_check(cloud_a, "cloud of run A"), voxel_m)
    b = voxel_downsample(_check(cloud_b_aligned, "cloud of run B"), voxel_m)
    da, _ = cKDTree(b).query(a, k=1, distance_upper_bound=threshold_m)
    db, _ = cKDTree(a).query(b, k=1, distance_upper_bound=threshold_m)
    new = b[~np.isfinite(db)]
    gone = a[~np.isfinite(da)]
    axis = None if void_axis is None else np.asarray(void_axis, dtype=np.float64).reshape(-1, 3)
    regions: list[ExcavatedRegion] = []
    if len(new) < min_points:
        return FaceAdvance(())
    labels = _cluster(new, 3.0 * voxel_m)
    tree_a = cKDTree(a)
    for lab in range(int(labels.max()) + 1 if len(labels) else 0):
        pts = new[labels == lab]
        if len(pts) < min_points:
            continue
        near_idx = tree_a.query_ball_point(pts.mean(axis=0), window_m)
        d = _direction(pts, a[near_idx], axis, window_m)
        c = pts.mean(axis=0)
        s_new = (pts - c) @ d
        lat_new = np.linalg.norm((pts - c) - np.outer(s_new, d), axis=1)
        s_gone = (gone - c) @ d
        lat_gone = np.linalg.norm((gone - c) - np.outer(s_gone, d), axis=1)
        mine = (lat_gone <= lat_new.max()) & (s_gone >= s_new.min() - 1.0) & (s_gone <= s_new.max())
        if mine.sum() < min_old_face_points:
            # no face of A gone there: B saw further (coverage), or A never saw that face
            continue
        after = float(np.percentile(s_new, quantile))
        before = float(np.percentile(s_gone[mine], quantile))
        adv = after - before
        if adv <= 0:
            continue
        # 2D coordinates in the plane square to d
        e1 = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        try:
            area = float(ConvexHull(np.c_[(pts - c) @ e1, (pts - c) @ e2]).volume)
        except QhullError:  # all new points on a line: no section
            continue
        regions.append(
            ExcavatedRegion(
                advance_m=adv,
                volume_m3=area * adv,
                section_area_m2=area,
                direction=d,
                face_before_m=before,
                face_after_m=after,
                origin=c,
                new_points=len(pts),
                old_face_points=int(mine.sum()),
            )
        )
    regions.sort(key=lambda r: -r.volume_m3)
    return FaceAdvance(tuple(regions))


CHANGE_FILES = ("change.json", "change.csv", "change_histogram.png", "change_cloud.ply")
COLOUR_RADIUS_M = 0.5  # a point of B takes the change of the nearest core point this near


def values_at_nearest(
    src: np.ndarray, values: np.ndarray, query: np.ndarray, radius_m: float
) -> np.ndarray:
    """At each query point (Q, 3): the value (of ``values`` (S,)) of the nearest ``src`` point
    (S, 3) within ``radius_m`` m, else NaN; (Q,) float64."""
    from scipy.spatial import cKDTree

    out = np.full(len(query), np.nan)
    if len(src) == 0 or len(query) == 0:
        return out
    dist, j = cKDTree(src).query(query, k=1, distance_upper_bound=radius_m)
    hit = np.isfinite(dist)
    out[hit] = np.asarray(values)[j[hit]]
    return out


def _colours(d: np.ndarray, range_m: float) -> np.ndarray:
    """(N,) distances (NaN: grey) -> (N, 3) RGB in 0..1: blue negative, white 0, red positive."""
    from matplotlib import colormaps

    t = np.clip(0.5 + 0.5 * np.nan_to_num(d) / range_m, 0.0, 1.0)
    rgb = np.asarray(colormaps["bwr"](t), dtype=np.float64)[:, :3]
    rgb[~np.isfinite(d)] = 0.6
    return rgb


def write_change_outputs(
    out_dir: str | Path,
    change: ChangeResult,
    alignment: Alignment,
    faces: FaceAdvance,
    cloud_b_aligned: np.ndarray,
    *,
    sources: dict[str, object] | None = None,
    colour_radius_m: float = COLOUR_RADIUS_M,
    tiles: list[dict[str, object]] | None = None,
) -> list[Path]:
    """Write ``CHANGE_FILES`` into ``out_dir`` (each atomically) and return their paths.
    ``tiles``: the per-tile registrations (``TileRegistration.to_dict``), kept in change.json.

    - ``change.json``: alignment (T, rms, inliers, method), distance stats, face advance and
      volume per region, ``sources`` (e.g. the two run folders).
    - ``change.csv``: per core point x, y, z (m, A's frame), distance, uncertainty (m), significant
      (0/1); NaN where M3C2 found nothing.
    - ``change_histogram.png``: histogram of the finite distances (cm).
    - ``change_cloud.ply``: B's points in A's frame coloured by the change of the nearest core
      point within ``colour_radius_m`` (blue into the void, red into the rock, grey none).

    Raises:
        OutputError: a file cannot be written.
    """
    import json

    out = Path(out_dir)
    paths = [out / n for n in CHANGE_FILES]
    sig = change.significant
    try:
        out.mkdir(parents=True, exist_ok=True)
        doc = {
            "sign": "positive = surface moved into the rock (excavation), negative = into the void",
            "alignment": alignment.to_dict(),
            "stats": change.stats(),
            "face_advance": faces.to_dict(),
            "tiles": tiles or [],
            "sources": sources or {},
        }
        with atomic_path(paths[0]) as tmp:
            tmp.write_text(json.dumps(doc, indent=2, default=float) + "\n", encoding="utf-8")
        with atomic_path(paths[1]) as tmp:
            table = np.c_[change.core, change.distance, change.uncertainty, sig.astype(float)]
            np.savetxt(
                tmp,
                table,
                delimiter=",",
                fmt=["%.4f", "%.4f", "%.4f", "%.5f", "%.5f", "%d"],
                header="x,y,z,distance,uncertainty,significant",
                comments="",
            )
        from matplotlib.figure import Figure  # no pyplot: no global backend, Agg for png

        d = change.distance[np.isfinite(change.distance)]
        fig = Figure(figsize=(6, 4), dpi=100)
        ax = fig.add_subplot()
        if len(d):  # the 1-99 % range; the tails (edges of the changed regions) are counted
            lo, hi = np.percentile(d, [1, 99])
            lo, hi = 100 * min(lo, -0.01), 100 * max(hi, 0.01)
            ax.hist(np.clip(100 * d, lo, hi), bins=80, range=(lo, hi), log=True)
        ax.set_xlabel("change, cm (negative: into the void; ends hold the tails)")
        ax.set_ylabel("core points")
        ax.set_title(f"M3C2 change, {len(d)} core points")
        with atomic_path(paths[2]) as tmp:
            fig.savefig(tmp, format="png")
        b = np.asarray(cloud_b_aligned, dtype=np.float64)
        db = values_at_nearest(change.core, change.distance, b, colour_radius_m)
        range_m = max(0.05, float(np.percentile(np.abs(d), 95))) if len(d) else 0.05
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b))
        pcd.colors = o3d.utility.Vector3dVector(_colours(db, range_m))
        with atomic_path(paths[3]) as tmp:
            if not o3d.io.write_point_cloud(tmp, pcd, write_ascii=False):
                raise OSError(f"open3d could not write {tmp}")
    except OSError as exc:
        raise OutputError(f"{out}: cannot write change outputs: {exc}") from None
    return paths
