"""2D pose-graph back end for ``muqi slam2d --backend graph``: keyframes, loops, GTSAM.

The particle filter's trajectory is locally accurate but, once its particles share one ancestry,
it cannot close a loop it drifted away from (a corridor mapped twice, side by side). This pass
post-processes it as graph SLAM does:

1. keyframes where the trajectory moved ``keyframe_distance`` or turned ``keyframe_angle``;
   consecutive keyframes are tied by the trajectory's relative pose (sigmas growing with the step);
2. loop candidates: keyframe pairs further apart along the path than ``loop_min_path`` and closer
   than ``loop_radius`` by the current estimate; each is verified by a correlative scan match
   (exhaustive over ``search_xy`` x ``search_angle``, then finer around the best, as in Olson's
   real-time correlative matching) of the later keyframe's local scans against a likelihood field
   of the earlier one's; accepted when the score is high,
   with an information from the shape of the scores around the peak (a corridor's axis is a
   ridge: it constrains only across it); with ``refine``, the loop's pose (on the window's 2 cm
   grid) is then refined by ICP of the later keyframe's scan onto the earlier keyframe and its
   ``loop_icp_span`` neighbours (:mod:`.scan_refine`), its information kept;
3. Levenberg-Marquardt on the SE(2) graph with a Cauchy kernel on the loops (``solver/``), then a
   second search from the optimised poses;
4. every scan's pose: its keyframe's optimised pose composed with the trajectory's motion since.

With ``refine`` (the default) the filter's grid-resolution precision is replaced by sub-cell
matching (:mod:`.scan_refine`, point-to-line ICP) after the graph: a local bundle of the keyframes
(ICP edges to the next ``bundle_span`` keyframes, the raw odometry between consecutive ones, each
keyframe held about its graph pose; :meth:`Graph2D.local_bundle`), then every other scan matched
against the four keyframes around it from its keyframe's pose composed with the raw odometry since
(kept where the match fails); finally, with ``scan_chain``, all scans in one solve: the raw
odometry between consecutive scans and each scan's ICP onto the next few (Cauchy kernel), each
matched scan held at its match with its ICP information and each keyframe at its bundled pose
(:meth:`Graph2D.scan_chain`), so that neighbouring scans do not carry separate match noise.
Along a corridor no scan match fixes the axis; over a few metres the wheel odometry does
(docs/decisions/slam2d-graph-backend.md).

Poses are (x, y, theta) in m, m, rad, in the odometry frame of the log.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from numba import njit
from scipy import ndimage

from muqi_graph import libm
from muqi_graph.frontend.pf.settings import Graph2DConfig
from muqi_graph.frontend.scan_refine import LineMap, icp, line_normals
from muqi_graph.geometry import compose_planar as compose
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.geometry import transform_planar as transform_points
from muqi_graph.geometry import umeyama_rigid
from muqi_graph.io.carmen import LaserScans
from muqi_graph.io.g2o import Edge, PoseGraph
from muqi_graph.solver.pose_graph import optimize_graph

Array = npt.NDArray[np.float64]


def scan_points(scans: LaserScans, i: int, max_range: float) -> Array:
    """End points (M, 2) of scan ``i``'s returns shorter than ``max_range``, in the robot frame."""
    r = scans.ranges[i].astype(np.float64)
    ok = np.isfinite(r) & (r < min(max_range, float(scans.max_range[i]))) & (r > 0.05)
    lox, loy, lot = scans.laser_offset(i)
    a = scans.angles(i)[ok] + lot
    return np.column_stack([lox + r[ok] * np.cos(a), loy + r[ok] * np.sin(a)])


def thin(pts: Array, cell: float) -> Array:
    """One point per ``cell`` square (the first), so that dense walls do not outvote the rest."""
    if len(pts) == 0:
        return pts
    keys = np.floor(pts / cell).astype(np.int64)
    _, first = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True)
    return pts[np.sort(first)]


@njit(cache=True)
def _correlate(
    field, known, inv_cell, pts, cx, cy, cth, n_xy, step_xy, n_th, step_th, min_overlap
):  # pragma: no cover
    """Two score volumes (2 n_th + 1, 2 n_xy + 1, 2 n_xy + 1) of ``pts`` placed at
    (cx + i step_xy, cy + j step_xy, cth + k step_th): the mean field value over all points (0 off
    what the reference saw), and over the points on what it saw (free of the reference's edge); both
    0 where fewer than ``min_overlap`` of them land on cells the reference saw (``known``)."""
    nt, nx = 2 * n_th + 1, 2 * n_xy + 1
    out = np.zeros((nt, nx, nx))
    seen = np.zeros((nt, nx, nx))
    h, w = field.shape
    m = pts.shape[0]
    need = min_overlap * m
    rx = np.empty(m)
    ry = np.empty(m)
    for k in range(nt):
        th = cth + (k - n_th) * step_th
        c, s = math.cos(th), math.sin(th)
        for q in range(m):
            rx[q] = c * pts[q, 0] - s * pts[q, 1]
            ry[q] = s * pts[q, 0] + c * pts[q, 1]
        for j in range(nx):
            ty = cy + (j - n_xy) * step_xy
            for i in range(nx):
                tx = cx + (i - n_xy) * step_xy
                acc = 0.0
                cnt = 0
                for q in range(m):
                    col = int(math.floor((rx[q] + tx) * inv_cell))
                    row = int(math.floor((ry[q] + ty) * inv_cell))
                    if 0 <= row < h and 0 <= col < w and known[row, col]:
                        acc += field[row, col]
                        cnt += 1
                if cnt >= need and cnt > 0:
                    out[k, j, i] = acc / m
                    seen[k, j, i] = acc / cnt
    return out, seen


@njit(cache=True)
def _correlate_cells(
    masked, known, width, inv_cell, pts, cx, cy, cth, n_xy, shift, n_th, step_th, min_overlap
):  # pragma: no cover
    """:func:`_correlate` for a window whose xy step is ``shift`` whole cells: a point's cell at
    each offset is its cell at the window's centre moved by whole cells, so each point and row of
    the window reads one contiguous run of the field (no rounding and no bounds check per pose).
    ``masked`` (shift, H, W / shift): the field (``width`` W columns) where the reference saw, 0
    elsewhere, its columns split by their remainder modulo ``shift`` (``masked[p, r, c]`` is cell
    (r, c shift + p)); ``known`` likewise, 1 where the reference saw. The sums run over the
    points in the same order as :func:`_correlate`'s: the same volumes."""
    nt, nx = 2 * n_th + 1, 2 * n_xy + 1
    out = np.zeros((nt, nx, nx))
    seen = np.zeros((nt, nx, nx))
    h = masked.shape[1]
    m = pts.shape[0]
    need = min_overlap * m
    col0 = np.empty(m, np.int64)
    row0 = np.empty(m, np.int64)
    acc = np.empty(nx)
    cnt = np.empty(nx, np.int64)
    for k in range(nt):
        th = cth + (k - n_th) * step_th
        c, s = math.cos(th), math.sin(th)
        for q in range(m):
            col0[q] = int(math.floor((c * pts[q, 0] - s * pts[q, 1] + cx) * inv_cell))
            row0[q] = int(math.floor((s * pts[q, 0] + c * pts[q, 1] + cy) * inv_cell))
        for j in range(nx):
            acc[:] = 0.0
            cnt[:] = 0
            for q in range(m):
                row = row0[q] + (j - n_xy) * shift
                if row < 0 or row >= h:
                    continue
                base = col0[q] - n_xy * shift  # the point's column at i = 0
                p, b0 = base % shift, base // shift
                lo = max(0, -b0)
                hi = min(nx - 1, (width - 1 - base) // shift)
                if hi < lo:
                    continue
                mr = masked[p, row, b0 + lo : b0 + hi + 1]
                kr = known[p, row, b0 + lo : b0 + hi + 1]
                for t in range(hi + 1 - lo):
                    acc[lo + t] += mr[t]
                    cnt[lo + t] += kr[t]
            for i in range(nx):
                if cnt[i] >= need and cnt[i] > 0:
                    out[k, j, i] = acc[i] / m
                    seen[k, j, i] = acc[i] / cnt[i]
    return out, seen


@dataclass
class LikelihoodField:
    """exp(-d^2 / 2 sigma^2) of the distance d to the nearest reference point, and which cells the
    reference scans saw (their polygons, grown by ``sigma``), on a grid whose cell (0, 0) has its
    corner at ``origin`` (m) in the reference keyframe's frame."""

    values: npt.NDArray[np.float32]
    known: npt.NDArray[np.bool_]
    origin: Array
    cell: float
    _splits: dict = field(default_factory=dict, repr=False)

    def _split(self, shift: int) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
        """The field where the reference saw (0 elsewhere) and the seen mask (1 where it saw),
        each (shift, H, ceil(W / shift)): columns split by their remainder modulo ``shift``,
        zero-padded (for :func:`_correlate_cells`)."""
        if shift not in self._splits:
            h, w = self.values.shape
            wide = -(-w // shift) * shift
            masked = np.zeros((h, wide), np.float32)
            known = np.zeros((h, wide), np.uint8)
            masked[:, :w] = np.where(self.known, self.values, np.float32(0.0))
            known[:, :w] = self.known
            self._splits[shift] = (
                np.ascontiguousarray(masked.reshape(h, -1, shift).transpose(2, 0, 1)),
                np.ascontiguousarray(known.reshape(h, -1, shift).transpose(2, 0, 1)),
            )
        return self._splits[shift]

    @classmethod
    def of(
        cls, pts: Array, views: list[tuple[Array, Array]], cell: float, sigma: float, margin: float
    ) -> LikelihoodField:
        """The field of reference points (M, 2), ``margin`` m around their bounding box; ``views``:
        each reference scan's origin (2,) and end points (K, 2), whose polygon it saw."""
        from PIL import Image, ImageDraw

        lo = pts.min(axis=0) - margin
        shape = np.ceil((pts.max(axis=0) + margin - lo) / cell).astype(int) + 1
        occ = np.ones((shape[1], shape[0]), bool)
        idx = np.floor((pts - lo) / cell).astype(int)
        occ[idx[:, 1], idx[:, 0]] = False
        d = ndimage.distance_transform_edt(occ) * cell
        seen = Image.new("1", (int(shape[0]), int(shape[1])), 0)
        draw = ImageDraw.Draw(seen)
        for origin, ends in views:
            if len(ends) >= 2:
                poly = (np.vstack([origin, ends]) - lo) / cell
                draw.polygon([tuple(v) for v in poly.tolist()], fill=1, outline=1)
        known = ndimage.binary_dilation(np.array(seen, bool), iterations=int(sigma / cell) + 1)
        return cls(libm.exp(-0.5 * (d / sigma) ** 2).astype(np.float32), known, lo, cell)

    def match(
        self,
        pts: Array,
        guess: Array,
        half_xy: float,
        step_xy: float,
        half_th: float,
        step_th: float,
        min_overlap: float,
    ) -> tuple[Array, Array, Array]:
        """The two score volumes of query points (M, 2) over the window around ``guess`` (pose of
        the query frame in the reference frame; see :func:`_correlate`) and its axes (theta, y, x
        offsets)."""
        n_xy = int(round(half_xy / step_xy))
        n_th = int(round(half_th / step_th))
        cells = step_xy / self.cell
        shift = int(round(cells))
        # the query frame in the field's grid: scale, points, and the window's centre
        at = (
            1.0 / self.cell,
            np.ascontiguousarray(pts),
            guess[0] - self.origin[0],
            guess[1] - self.origin[1],
            guess[2],
            n_xy,
        )
        if abs(cells - shift) < 1e-9 and shift >= 1:
            vol, seen = _correlate_cells(
                *self._split(shift), self.values.shape[1], *at, shift, n_th, step_th, min_overlap
            )
        else:
            vol, seen = _correlate(
                self.values, self.known, *at, step_xy, n_th, step_th, min_overlap
            )
        return vol, seen, np.array([n_th, n_xy, step_th, step_xy])


def _peak(vol: Array, axes: Array, guess: Array) -> tuple[Array, float]:
    """The best pose of a score volume around ``guess`` and its score."""
    n_th, n_xy, step_th, step_xy = axes
    k, j, i = np.unravel_index(int(np.argmax(vol)), vol.shape)
    pose = guess + np.array([(i - n_xy) * step_xy, (j - n_xy) * step_xy, (k - n_th) * step_th])
    return pose, float(vol[k, j, i])


def _moments(vol: Array, axes: Array, score: float, tau: float) -> tuple[Array, Array]:
    """Mean offset (3,) and covariance (3, 3) of (x, y, theta) over the window, weighted by
    exp((score - best) / tau): a corridor's ridge spreads along its axis and constrains only
    across it; its mean stays where the guess put it along the axis (Olson 2009)."""
    n_th, n_xy, step_th, step_xy = axes
    w = libm.exp((vol - score) / tau)
    th = (np.arange(vol.shape[0]) - n_th) * step_th
    off = (np.arange(vol.shape[1]) - n_xy) * step_xy
    gt, gy, gx = np.meshgrid(th, off, off, indexing="ij")
    g = np.stack([gx.ravel(), gy.ravel(), gt.ravel()])
    wr = w.ravel() / w.sum()
    mean = g @ wr
    d = g - mean[:, None]
    return mean, (d * wr) @ d.T


@dataclass
class LoopClosure:
    """An accepted loop: keyframe ``j``'s pose in keyframe ``i``'s frame, its score and its
    information (3, 3) from the shape of the score around the peak."""

    i: int
    j: int
    measurement: Array
    score: float
    information: Array


@dataclass
class LoopCheck:
    """A sample of the loops that a trajectory's own poses imply, verified and solved without
    changing it: ``candidates`` verified, ``loops`` accepted, and how far they would move its
    keyframes (m, after the best rigid fit) at most, at scan ``at_scan`` (-1: no loop)."""

    candidates: int
    loops: int
    largest_correction_m: float
    at_scan: int


@dataclass
class GraphResult:
    """Per-scan poses (N, 3) after the graph, the keyframes and the loops."""

    poses: Array
    keyframes: npt.NDArray[np.int64]
    loops: list[LoopClosure]
    candidates: int
    stats: dict = field(default_factory=dict)


def step_information(
    rel: Array, xy: float, xy_per_m: float, angle: float, angle_per_rad: float
) -> Array:
    """Information (3, 3) of a relative pose ``rel`` (x m, y m, theta rad) measured by odometry:
    std ``xy`` m plus ``xy_per_m`` per m of its length, ``angle`` rad plus ``angle_per_rad`` per
    rad of its turn."""
    s_xy = xy + xy_per_m * math.hypot(rel[0], rel[1])
    s_th = angle + angle_per_rad * abs(rel[2])
    return np.diag([s_xy**-2, s_xy**-2, s_th**-2])


def solve_held(
    poses: Array,
    edges: list[Edge],
    held: dict[int, Array],
    kernel: Literal["none", "huber", "cauchy"],
    robust_k: float = 1.0,
    relative_error_tol: float = 1e-5,
) -> Array:
    """Poses (N, 3) of vertices 0 .. N-1 after optimising ``edges`` from ``poses`` (N, 3), each
    vertex k in ``held`` held about its start pose with that information (3, 3): a prior;
    ``kernel`` / ``robust_k`` on the robust edges; Levenberg-Marquardt stops when an iteration
    lowers the error by less than ``relative_error_tol`` of it."""
    n = len(poses)
    res = optimize_graph(
        PoseGraph("SE2", {k: poses[k].copy() for k in range(n)}, edges, set()),
        robust_kernel=kernel,
        robust_k=robust_k,
        pose_priors={k: (poses[k].copy(), info) for k, info in held.items()},
        relative_error_tol=relative_error_tol,
    )
    return np.array([res.poses[k] for k in range(n)])


def largest_correction(before: Array, after: Array) -> tuple[float, int]:
    """How far ``after`` (N, 3) moved the positions of ``before`` (N, 3) at most, m, after the
    best rigid fit of one onto the other (a turn of the whole map about its start is no
    correction of its shape), and at which pose."""
    a = np.column_stack([before[:, :2], np.zeros(len(before))])
    b = np.column_stack([after[:, :2], np.zeros(len(after))])
    R, t = umeyama_rigid(a, b)
    moved = np.hypot(*((a @ R.T + t)[:, :2] - b[:, :2]).T)
    k = int(np.argmax(moved))
    return float(moved[k]), k


def select_keyframes(poses: Array, distance: float, angle: float) -> npt.NDArray[np.int64]:
    """Scan indices of keyframes: the first, then each scan that moved ``distance`` m or turned
    ``angle`` rad from the last keyframe."""
    keys = [0]
    for k in range(1, len(poses)):
        d = relative(poses[keys[-1]], poses[k])
        if math.hypot(d[0], d[1]) >= distance or abs(d[2]) >= angle:
            keys.append(k)
    return np.array(keys, np.int64)


class Graph2D:
    """The graph over a log's scans and an initial per-scan trajectory (see module doc)."""

    def __init__(self, cfg: Graph2DConfig, scans: LaserScans, poses: Array) -> None:
        self.cfg = cfg
        self.scans = scans
        self.init = np.asarray(poses, np.float64)
        self.keys = select_keyframes(self.init, cfg.keyframe_distance, cfg.keyframe_angle)
        self.points = [
            thin(scan_points(scans, int(k), cfg.max_range), cfg.thin_cell) for k in self.keys
        ]
        steps = np.diff(self.init[self.keys, :2], axis=0)
        self.path = np.concatenate([[0.0], np.cumsum(np.hypot(steps[:, 0], steps[:, 1]))])
        self.estimate = self.init[self.keys].copy()
        self._fields: OrderedDict[int, LikelihoodField | None] = OrderedDict()
        self._icp_edges: list[Edge] = []
        self._full: list[Array] = [
            scan_points(scans, k, cfg.icp_max_range) for k in range(len(self.init))
        ]
        self._normals: dict[int, tuple[Array, npt.NDArray[np.bool_]]] = {}

    def _lines(self, ids: list[int], poses: Array | None = None) -> LineMap:
        """The line map of scans ``ids``, at ``poses`` (len(ids), 3) or in their own frame (one
        scan); each scan's normals are computed once, in its own frame, and turned with it."""
        scans, parts = [], []
        for n, k in enumerate(ids):
            if k not in self._normals:
                self._normals[k] = line_normals(self._full[k])
            normals, good = self._normals[k]
            if poses is None:
                scans.append(self._full[k])
                parts.append((normals, good))
                continue
            c, s_ = math.cos(poses[n][2]), math.sin(poses[n][2])
            scans.append(transform_points(poses[n], self._full[k]))
            parts.append((normals @ np.array([[c, s_], [-s_, c]]), good))
        return LineMap.of(scans, parts)

    def _local(self, f: int, half: int) -> tuple[Array, list[tuple[Array, Array]]]:
        """Points (M, 2) of keyframes f - half .. f + half in keyframe f's frame (by the initial
        trajectory: locally it is accurate), and each one's (origin, end points) there."""
        out = []
        views = []
        for g in range(max(0, f - half), min(len(self.keys), f + half + 1)):
            rel = relative(self.init[self.keys[f]], self.init[self.keys[g]])
            ends = transform_points(rel, self.points[g])
            out.append(ends)
            views.append((rel[:2], ends))
        pts = thin(np.concatenate(out), self.cfg.thin_cell) if out else np.zeros((0, 2))
        return pts, views

    def _field(self, f: int) -> LikelihoodField | None:
        """Keyframe f's likelihood field (None: too few points); the last few are kept."""
        if f in self._fields:
            self._fields.move_to_end(f)
            return self._fields[f]
        cfg = self.cfg
        pts, views = self._local(f, cfg.submap_keyframes)
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < cfg.submap_radius]
        lf = (
            LikelihoodField.of(pts, views, cfg.field_cell, cfg.field_sigma, cfg.search_xy)
            if len(pts) >= cfg.min_points
            else None
        )
        self._fields[f] = lf
        if len(self._fields) > 64:
            self._fields.popitem(last=False)
        return lf

    def candidates(self, done: set[tuple[int, int]]) -> list[tuple[int, int]]:
        """Keyframe pairs (i, j), i < j, to verify: for every j the nearest earlier keyframe (by
        the current estimate) within ``loop_radius`` that lies ``loop_min_path`` back along the
        path; pairs in ``done`` are left out."""
        cfg = self.cfg
        xy = self.estimate[:, :2]
        out = []
        for j in range(len(self.keys)):
            far_back = np.nonzero(self.path <= self.path[j] - cfg.loop_min_path)[0]
            if far_back.size == 0:
                continue
            d = np.hypot(*(xy[far_back] - xy[j]).T)
            k = int(np.argmin(d))
            if d[k] >= cfg.loop_radius:
                continue
            i = int(far_back[k])
            if (i, j) not in done:
                out.append((i, j))
        return out[:: cfg.candidate_stride] if cfg.candidate_stride > 1 else out

    def verify(self, i: int, j: int) -> LoopClosure | None:
        """Correlative match of keyframe j's local scans against keyframe i's field (see module
        doc); the loop when the match is good and unique."""
        cfg = self.cfg
        ref = self._field(i)
        query, _ = self._local(j, cfg.query_keyframes)
        query = query[np.hypot(query[:, 0], query[:, 1]) < cfg.query_radius]
        if ref is None or len(query) < cfg.min_points:
            return None
        guess = relative(self.estimate[i], self.estimate[j])
        vol, seen, axes = ref.match(
            query,
            guess,
            cfg.search_xy,
            cfg.coarse_step_xy,
            cfg.search_angle,
            cfg.coarse_step_angle,
            cfg.min_overlap,
        )
        # the scores free of the reference's edge give the match's mean and shape: along a
        # corridor's axis the edge alone would make a peak
        mean, cov = _moments(seen, axes, float(seen.max()), cfg.spread_tau)
        coarse = guess + mean
        fine_vol, _, fine_axes = ref.match(
            query,
            coarse,
            cfg.coarse_step_xy,
            cfg.coarse_step_xy / 5,
            cfg.coarse_step_angle,
            cfg.coarse_step_angle / 5,
            cfg.min_overlap,
        )
        best, score = _peak(fine_vol, fine_axes, coarse)
        # the narrowest direction must be narrow: a match that fixes nothing is no loop
        if score < cfg.min_score or np.sqrt(np.linalg.eigvalsh(cov[:2, :2]).min()) > cfg.max_spread:
            return None
        if cfg.refine and cfg.loop_icp_span >= 0:
            # sub-cell: keyframe j's scan by ICP onto keyframes i - span .. i + span from the
            # correlative pose (kept where the ICP fails)
            ids = range(
                max(0, i - cfg.loop_icp_span), min(len(self.keys), i + cfg.loop_icp_span + 1)
            )
            ref_i = self.init[self.keys[i]]
            lines = self._lines(
                [int(self.keys[h]) for h in ids],
                np.array([relative(ref_i, self.init[self.keys[h]]) for h in ids]),
            )
            match = self._icp(lines, int(self.keys[j]), best)
            if match is not None:
                best = match[0]
        # a direction the window cannot bound (a ridge across it) is left free, not capped
        vals, vecs = np.linalg.eigh(cov[:2, :2])
        vals = np.where(np.sqrt(vals) > cfg.free_spread, 1e6, vals)
        cov[:2, :2] = vecs @ np.diag(vals) @ vecs.T
        cov[:2, :2] += cfg.loop_sigma_xy**2 * np.eye(2)
        cov[2, 2] += cfg.loop_sigma_angle**2
        # GTSAM's between error is in the measured pose's frame: rotate the window's xy into it
        c, s_ = math.cos(best[2]), math.sin(best[2])
        rot = np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])
        information = np.linalg.inv(rot @ cov @ rot.T)
        return LoopClosure(i, j, best, score, information)

    def loop_check(self, max_pairs: int) -> LoopCheck:
        """The first round's loop candidates from the initial trajectory, at most ``max_pairs`` of
        them evenly along the log, verified and optimised on the keyframes alone; the estimate is
        left as it was. A trajectory whose map is consistent barely moves; one that came back to
        a place beside where it had mapped it moves by that offset."""
        pairs = self.candidates(set())
        if len(pairs) > max_pairs:
            pairs = [pairs[int(k)] for k in np.linspace(0, len(pairs) - 1, max_pairs).round()]
        loops = [lc for lc in (self.verify(i, j) for i, j in pairs) if lc is not None]
        self._fields.clear()  # the check's reference fields are not needed after it
        if not loops:
            return LoopCheck(len(pairs), 0, 0.0, -1)
        res = optimize_graph(self._graph(loops), robust_kernel="cauchy", robust_k=self.cfg.robust_k)
        after = np.array([res.poses[f] for f in range(len(self.keys))])
        moved, f = largest_correction(self.estimate, after)
        return LoopCheck(len(pairs), len(loops), moved, int(self.keys[f]))

    def _graph(self, loops: list[LoopClosure]) -> PoseGraph:
        cfg = self.cfg
        poses = {f: self.estimate[f].copy() for f in range(len(self.keys))}
        noise = (
            cfg.odom_sigma_xy,
            cfg.odom_sigma_xy_per_m,
            cfg.odom_sigma_angle,
            cfg.odom_sigma_angle_per_rad,
        )
        edges = []
        for f in range(len(self.keys) - 1):
            rel = relative(self.init[self.keys[f]], self.init[self.keys[f + 1]])
            edges.append(Edge(f, f + 1, rel, step_information(rel, *noise)))
        edges += self._icp_edges
        edges += [Edge(lc.i, lc.j, lc.measurement, lc.information, robust=True) for lc in loops]
        return PoseGraph("SE2", poses, edges, {0})

    def run(self, progress: Callable[[int, int], None] | None = None) -> GraphResult:
        """Search, verify and optimise, round after round until one finds no new loop (at most
        ``cfg.rounds``: each round's solve moves the estimate, and candidates it brought within
        reach are verified by the next); per-scan poses."""
        cfg = self.cfg
        loops: list[LoopClosure] = []
        done: set[tuple[int, int]] = set()
        n_candidates = 0
        iterations = 0
        if cfg.refine and cfg.icp_span > 0:
            self._icp_edges = self.keyframe_edges()
        for rounds in range(1, cfg.rounds + 1):
            pairs = self.candidates(done)
            n_candidates += len(pairs)
            before = len(loops)
            for n, (i, j) in enumerate(pairs):
                done.add((i, j))
                lc = self.verify(i, j)
                if lc is not None:
                    loops.append(lc)
                if progress is not None:
                    progress(n + 1, len(pairs))
            if (not loops and not self._icp_edges) or (rounds > 1 and len(loops) == before):
                break  # nothing to solve, or the same graph as the last round's
            res = optimize_graph(self._graph(loops), robust_kernel="cauchy", robust_k=cfg.robust_k)
            iterations += res.iterations
            self.estimate = np.array([res.poses[f] for f in range(len(self.keys))])
        poses, refined = self.refined_scans() if cfg.refine else (self.per_scan(), 0)
        stats = {"iterations": iterations, "icp_edges": len(self._icp_edges), "rounds": rounds}
        if cfg.refine:
            stats["refined_scans"] = refined
        return GraphResult(poses, self.keys, loops, n_candidates, stats)

    def _icp(
        self, lines: LineMap, k: int, guess: Array, prior: tuple[float, float] = (0.1, 0.05)
    ) -> tuple[Array, Array] | None:
        """Scan k's pose (3,) in ``lines``' frame by ICP from ``guess`` (prior std about it: m,
        rad) and its information (3, 3) in the measured pose's frame (GTSAM's between error); None
        when the match fails (too few points on a line, or it moved too far)."""
        cfg = self.cfg
        if len(self._full[k]) < cfg.min_points or len(lines.points) < cfg.min_points:
            return None
        m = icp(lines, self._full[k], guess, prior=prior)
        if (
            m.inliers < cfg.icp_min_inliers
            or math.hypot(*(m.pose[:2] - guess[:2])) > cfg.icp_max_shift
        ):
            return None
        cov = np.linalg.inv(m.information + 1e-6 * np.eye(3)) * cfg.icp_cov_scale
        cov += np.diag([cfg.icp_floor_xy**2, cfg.icp_floor_xy**2, cfg.icp_floor_angle**2])
        c, s_ = math.cos(m.pose[2]), math.sin(m.pose[2])
        rot = np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])
        return m.pose, np.linalg.inv(rot @ cov @ rot.T)

    def keyframe_edges(self) -> list[Edge]:
        """Edges from each keyframe to the next ``icp_span`` ones: ICP of the later keyframe's
        scan onto the earlier one's, from the filter's relative pose."""
        edges = []
        n = len(self.keys)
        for f in range(n - 1):
            lines = self._lines([int(self.keys[f])])
            for g in range(f + 1, min(n, f + 1 + self.cfg.icp_span)):
                guess = relative(self.init[self.keys[f]], self.init[self.keys[g]])
                match = self._icp(lines, int(self.keys[g]), guess)
                if match is not None:
                    edges.append(Edge(f, g, *match))
        return edges

    def local_bundle(self) -> tuple[Array, int]:
        """The keyframes (K, 3) optimised locally, from their graph poses, and how many ICP edges
        held. The bundle: ICP edges from each keyframe to the next ``cfg.bundle_span`` (at the
        graph's relative pose, with their Gauss-Newton information); the raw odometry between
        consecutive keyframes (``cfg.bundle_odom_*``: along a corridor, where a scan match is
        free, odometry is the better measure over a few metres); a prior holding each keyframe
        about its graph pose (``cfg.bundle_prior_*``: the loops' global shape stays)."""
        n, od, est = len(self.keys), self.scans.odom_pose, self.estimate
        edges = []
        for f in range(n - 1):
            lines = self._lines([int(self.keys[f])])
            for h in range(f + 1, min(n, f + 1 + self.cfg.bundle_span)):
                match = self._icp(lines, int(self.keys[h]), relative(est[f], est[h]))
                if match is not None:
                    edges.append(Edge(f, h, *match))
        n_icp = len(edges)
        c = self.cfg
        noise = (
            c.bundle_odom_xy,
            c.bundle_odom_xy_per_m,
            c.bundle_odom_angle,
            c.bundle_odom_angle_per_rad,
        )
        for f in range(n - 1):
            rel = relative(od[self.keys[f]], od[self.keys[f + 1]])
            edges.append(Edge(f, f + 1, rel, step_information(rel, *noise)))
        info = np.diag([c.bundle_prior_xy**-2, c.bundle_prior_xy**-2, c.bundle_prior_angle**-2])
        return solve_held(est, edges, {f: info for f in range(n)}, "none"), n_icp

    def refined_scans(self) -> tuple[Array, int]:
        """Every scan's pose (N, 3): keyframes from the local bundle (:meth:`local_bundle`, with
        ``refine_keyframes``) else at their estimate; each other scan matched by ICP against
        keyframes f - 1 .. f + 2 around it (f: the last keyframe before the scan) from its
        keyframe's pose composed with the raw odometry since (kept where the match fails); and
        how many scans were matched."""
        n, refined = len(self.keys), 0
        if self.cfg.refine_keyframes and n > 1:
            self.estimate, _ = self.local_bundle()
            refined = n
        od = self.scans.odom_pose
        owner = np.searchsorted(self.keys, np.arange(len(self.init)), side="right") - 1
        out = np.array(
            [
                compose(self.estimate[f], relative(od[self.keys[f]], od[k]))
                for k, f in enumerate(owner)
            ]
        ).reshape(-1, 3)
        ends = np.append(self.keys[1:], len(self.init))
        infos: dict[int, Array] = {}
        for f in range(n):
            if ends[f] - self.keys[f] <= 1:
                continue
            ids = list(range(max(0, f - 1), min(n, f + 3)))
            lines = self._lines([int(self.keys[h]) for h in ids], self.estimate[ids])
            for k in range(int(self.keys[f]) + 1, int(ends[f])):
                match = self._icp(
                    lines, k, out[k], (self.cfg.scan_prior_xy, self.cfg.scan_prior_angle)
                )
                if match is not None:
                    out[k] = match[0]
                    infos[k] = match[1]
                    refined += 1
        if self.cfg.scan_chain and len(out) > 1:
            out = self.scan_chain(out, infos)
        return out, refined

    def scan_chain(self, poses: Array, infos: dict[int, Array]) -> Array:
        """Every scan's pose (N, 3) smoothed along the log: the raw odometry between consecutive
        scans (``cfg.chain_odom_*``, under a Cauchy kernel of ``cfg.chain_robust_k`` sigmas: a
        log's odometry may slip or lag), each matched scan held about its ICP pose with the
        match's information (``infos``, scan -> (3, 3) in its frame, times
        ``cfg.chain_match_gain``), each keyframe about its
        bundle pose (``cfg.chain_keyframe_*``), each scan tied to its next neighbours by their
        own ICP (:meth:`scan_to_scan_edges`, robust); scans whose match failed follow the odometry
        and their neighbours.
        Between scans a few tenths of a second apart the odometry is the better measure where a
        scan match is weak (ACES' corridors) and the kernel lets the matches win where it is not."""
        c = self.cfg
        edges = self.odometry_chain() + self.scan_to_scan_edges(poses, c.chain_scan_span)
        key_info = np.diag([c.chain_keyframe_xy**-2] * 2 + [c.chain_keyframe_angle**-2])
        held = {int(k): key_info for k in self.keys} | {
            k: c.chain_match_gain * info for k, info in infos.items()
        }
        return solve_held(poses, edges, held, "cauchy", c.chain_robust_k)

    def smoothed(
        self,
        span: int,
        hold_xy: float,
        hold_angle: float,
        progress: Callable[[int, int], None] | None = None,
        relative_error_tol: float = 1e-5,
    ) -> tuple[Array, int]:
        """The initial trajectory (N, 3) smoothed along the log, without loops or keyframes (the
        particle filter's, for ``muqi slam2d --backend pf``): the chain's odometry and each scan's
        ICP onto its next ``span`` scans (as in :meth:`scan_chain`), every scan held about its
        initial pose (std ``hold_xy`` m, ``hold_angle`` rad), solved to ``relative_error_tol``
        (:func:`solve_held`); and how many ICP edges held."""
        scan_edges = self.scan_to_scan_edges(self.init, span, progress)
        info = np.diag([hold_xy**-2, hold_xy**-2, hold_angle**-2])
        held = {k: info for k in range(len(self.init))}
        edges = self.odometry_chain() + scan_edges
        poses = solve_held(
            self.init, edges, held, "cauchy", self.cfg.chain_robust_k, relative_error_tol
        )
        return poses, len(scan_edges)

    def odometry_chain(self) -> list[Edge]:
        """Robust edges between consecutive scans from the raw odometry (``cfg.chain_odom_*``)."""
        c, od = self.cfg, self.scans.odom_pose
        noise = (
            c.chain_odom_xy,
            c.chain_odom_xy_per_m,
            c.chain_odom_angle,
            c.chain_odom_angle_per_rad,
        )
        edges = []
        for k in range(len(od) - 1):
            rel = relative(od[k], od[k + 1])
            edges.append(Edge(k, k + 1, rel, step_information(rel, *noise), robust=True))
        return edges

    def scan_to_scan_edges(
        self, poses: Array, span: int, progress: Callable[[int, int], None] | None = None
    ) -> list[Edge]:
        """Robust edges from each scan to the next ``span``: ICP of the later scan onto the
        earlier one's lines, from their relative pose in ``poses`` (N, 3), its information times
        ``cfg.chain_scan_gain``. Unlike a match onto the keyframes' map, a scan's match onto its
        neighbours does not jump with the map, and unlike a log's odometry it does not lag where
        several scans share one stamp."""
        c, n = self.cfg, len(poses)
        edges: list[Edge] = []
        if span == 0:
            return edges
        for k in range(n - 1):
            # each scan is a reference once: its normals are not kept (``_lines`` keeps the
            # keyframes', which are reused here; every scan's would grow with the log)
            lines = LineMap.of([self._full[k]], [self._normals[k]] if k in self._normals else None)
            for h in range(k + 1, min(n, k + 1 + span)):
                match = self._icp(lines, h, relative(poses[k], poses[h]))
                if match is not None:
                    edges.append(Edge(k, h, match[0], c.chain_scan_gain * match[1], robust=True))
            if progress is not None and (k % 100 == 99 or k == n - 2):
                progress(k + 1, n - 1)
        return edges

    def per_scan(self) -> Array:
        """Every scan's pose: its keyframe's estimate composed with the initial motion since."""
        owner = np.searchsorted(self.keys, np.arange(len(self.init)), side="right") - 1
        out = np.empty_like(self.init)
        for k, f in enumerate(owner):
            kf = self.keys[f]
            out[k] = compose(self.estimate[f], relative(self.init[kf], self.init[k]))
        return out
