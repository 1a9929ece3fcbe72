"""Sub-cell scan matching for the 2D graph back end: point-to-line ICP against a local point map.

The particle filter's poses come from a grid-resolution match (5 cm cells); the relations a 2D log
is scored on are mostly between nearby poses, so their error is that local imprecision. A scan's
end points matched against the neighbouring keyframes' end points by point-to-line ICP (Censi's
PL-ICP without its closed form: Gauss-Newton on the point-to-line distances, a Huber weight) fix
the pose to a few mm, with no grid. The reference's line directions come from the principal axis
of each reference point's nearest neighbours.

Why hand-written: the pinned libraries have no 2D point-to-line ICP with a Hessian out (Open3D's
registration is 3D point-to-plane, not installed here). It is compiled (numba): a scan's match
against one or a few scans is a few hundred points, where numpy's and cKDTree's per-call overhead
was most of the cost (docs/speed.md); the nearest neighbours, of the ICP and of the normals, come
from a grid of ``GRID_CELL`` m cells over the reference points (exact: every cell within reach is
searched).

Poses are (x, y, theta) in m, m, rad; points (M, 2) in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

Array = npt.NDArray[np.float64]

GRID_CELL = 0.1  # m: the nearest-neighbour grid's cell (the ICP's final gate)
MAX_GATE = 0.3  # m: the widest ICP gate the grid's margin allows
_REACH = int(math.ceil(MAX_GATE / GRID_CELL))  # cells: the widest search each way
_MARGIN = 2 * _REACH  # cells round the points (LineMap.of, _nearest)


Grid = tuple[Array, int, npt.NDArray[np.int64], npt.NDArray[np.int64]]  # origin, rows, start, order


def _grid(pts: Array) -> Grid:
    """The grid of ``GRID_CELL`` m cells over points (K, 2), ``_MARGIN`` cells round them:
    (origin (2,), rows, start, order), column-major with ``rows`` cells a column, the points of
    cell ``c`` being ``order[start[c]:start[c + 1]]``."""
    if len(pts) == 0:
        return np.zeros(2), 1, np.zeros(2, np.int64), np.zeros(0, np.int64)
    origin = pts.min(axis=0) - _MARGIN * GRID_CELL
    cells = np.floor((pts - origin) / GRID_CELL).astype(np.int64)
    cols, rows = cells.max(axis=0) + _MARGIN + 1
    keys = cells[:, 0] * rows + cells[:, 1]
    start = np.zeros(cols * rows + 1, np.int64)
    np.cumsum(np.bincount(keys, minlength=cols * rows), out=start[1:])
    return origin.astype(np.float64), int(rows), start, np.argsort(keys, kind="stable")


@njit(cache=True)
def _normals_kernel(
    pts: Array,
    ox: float,
    oy: float,
    rows: int,
    start: npt.NDArray[np.int64],
    order: npt.NDArray[np.int64],
    k: int,
    max_spread: float,
    max_gap: float,
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """:func:`line_normals` on the points' grid: each point's ``k`` nearest (itself included) by
    rings of cells until the k-th is nearer than the rings searched, or ``max_gap`` is reached."""
    n = pts.shape[0]
    cols = (len(start) - 1) // rows
    normals = np.zeros((n, 2))
    good = np.zeros(n, np.bool_)
    bd = np.empty(k)
    bi = np.empty(k, np.int64)
    rings = int(math.ceil(max_gap / GRID_CELL))
    for q in range(n):
        qx, qy = pts[q, 0], pts[q, 1]
        cx = int(math.floor((qx - ox) / GRID_CELL))
        cy = int(math.floor((qy - oy) / GRID_CELL))
        found = 0
        for r in range(rings + 1):
            for dx in range(-r, r + 1):
                x = cx + dx
                if x < 0 or x >= cols:
                    continue
                step = 1 if abs(dx) == r else 2 * r  # inside the ring only its two end cells
                for dy in range(-r, r + 1, max(step, 1)):
                    y = cy + dy
                    if y < 0 or y >= rows:
                        continue
                    c = x * rows + y
                    for j in range(start[c], start[c + 1]):
                        i = order[j]
                        ex, ey = pts[i, 0] - qx, pts[i, 1] - qy
                        d2 = ex * ex + ey * ey
                        if found == k and d2 >= bd[k - 1]:
                            continue
                        m = found if found < k else k - 1
                        while m > 0 and bd[m - 1] > d2:  # insertion into the sorted best k
                            bd[m] = bd[m - 1]
                            bi[m] = bi[m - 1]
                            m -= 1
                        bd[m] = d2
                        bi[m] = i
                        if found < k:
                            found += 1
            # every point within r cells' distance lies in the rings searched
            if found == k and bd[k - 1] <= (r * GRID_CELL) ** 2:
                break
        if found < k or math.sqrt(bd[k - 1]) >= max_gap:
            continue
        mx, my = 0.0, 0.0
        for m in range(k):
            mx += pts[bi[m], 0]
            my += pts[bi[m], 1]
        mx /= k
        my /= k
        sxx, syy, sxy = 0.0, 0.0, 0.0
        for m in range(k):
            ex, ey = pts[bi[m], 0] - mx, pts[bi[m], 1] - my
            sxx += ex * ex
            syy += ey * ey
            sxy += ex * ey
        sxx /= k
        syy /= k
        sxy /= k
        # closed-form eigen-decomposition of the 2 x 2 covariance: the major axis' angle
        phi = 0.5 * math.atan2(2 * sxy, sxx - syy)
        tr, det = sxx + syy, sxx * syy - sxy * sxy
        root = math.sqrt(max(0.25 * tr * tr - det, 0.0))
        major, minor = 0.5 * tr + root, max(0.5 * tr - root, 0.0)
        normals[q, 0] = -math.sin(phi)
        normals[q, 1] = math.cos(phi)
        good[q] = math.sqrt(minor) < max_spread * math.sqrt(major)
    return normals, good


def line_normals(
    pts: Array,
    neighbours: int = 5,
    max_spread: float = 0.3,
    max_gap: float = 1.0,
    grid: Grid | None = None,
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Unit normals (K, 2) of one scan's end points (K, 2) and which of them lie on a line (K,):
    the normal is the minor axis of the point's ``neighbours`` nearest points in the same scan (in
    another scan's points of the same wall they would be a blob, not a line); a point is on a line
    when the minor axis' std is below ``max_spread`` times the major one's and its neighbours lie
    within ``max_gap`` m. A point not on a line has a zero normal. ``grid``: ``_grid(pts)``,
    when the caller has it already."""
    k = min(neighbours, len(pts))
    if k < 3:
        return np.zeros((len(pts), 2)), np.zeros(len(pts), bool)
    pts = np.ascontiguousarray(pts, np.float64)
    origin, rows, start, order = _grid(pts) if grid is None else grid
    return _normals_kernel(pts, origin[0], origin[1], rows, start, order, k, max_spread, max_gap)


@dataclass
class LineMap:
    """Reference points (K, 2), their unit normals (K, 2) and a grid over them, in one frame;
    ``good`` (K,) marks the points whose scan neighbours lie on a line (corners and clutter have
    none). The grid has ``GRID_CELL`` m cells counted from ``origin`` (2,), m, column-major with
    ``rows`` cells a column: the points of cell ``c`` are ``order[start[c]:start[c + 1]]``."""

    points: Array
    normals: Array
    good: npt.NDArray[np.bool_]
    origin: Array
    rows: int
    start: npt.NDArray[np.int64]
    order: npt.NDArray[np.int64]

    @classmethod
    def of(
        cls, scans: list[Array], parts: list[tuple[Array, npt.NDArray[np.bool_]]] | None = None
    ) -> LineMap:
        """The map of reference scans' end points (each (K_i, 2), all in the map's frame), each
        scan's normals from its own points (:func:`line_normals`; ``parts``: those normals and
        flags, already computed and in the map's frame)."""
        pts = np.ascontiguousarray(np.concatenate(scans) if scans else np.zeros((0, 2)), np.float64)
        grid = _grid(pts)
        if parts is None:
            # a one-scan map's grid is its scan's: its normals' neighbours come from it
            parts = (
                [line_normals(pts, grid=grid)]
                if len(scans) == 1
                else list(map(line_normals, scans))
            )
        normals = np.concatenate([n for n, _ in parts]) if parts else np.zeros((0, 2))
        good = np.concatenate([g for _, g in parts]) if parts else np.zeros(0, bool)
        origin, rows, start, order = grid
        return cls(
            pts,
            np.ascontiguousarray(normals, np.float64),
            np.ascontiguousarray(good, np.bool_),
            origin,
            rows,
            start,
            order,
        )


@dataclass
class Match:
    """An ICP result: the pose (3,) of the query frame in the map's frame, the Gauss-Newton
    information (3, 3) of (x, y, theta) at it (J^T W J / sigma^2, in the map's frame), the share of
    the query points that found a line within the final gate, and their RMS distance (m)."""

    pose: Array
    information: Array
    inliers: float
    rms: float


@njit(cache=True)
def _nearest(
    qx: float,
    qy: float,
    pts: Array,
    ox: float,
    oy: float,
    rows: int,
    start: npt.NDArray[np.int64],
    order: npt.NDArray[np.int64],
    gate: float,
) -> int:
    """Index of the reference point nearest to (qx, qy) within ``gate`` m (<= ``MAX_GATE``), -1
    when none: the cells within ``gate`` of the query's, each column of them one run of
    ``order``."""
    cx = int(math.floor((qx - ox) / GRID_CELL))
    cy = int(math.floor((qy - oy) / GRID_CELL))
    cols = (len(start) - 1) // rows
    if cx < _REACH or cy < _REACH or cx >= cols - _REACH or cy >= rows - _REACH:
        return -1  # the outer half of the grid's margin: no point within MAX_GATE
    reach = int(math.ceil(gate / GRID_CELL))
    best, best_d2 = -1, gate * gate
    for dx in range(-reach, reach + 1):
        col = (cx + dx) * rows
        for j in range(start[col + cy - reach], start[col + cy + reach + 1]):
            k = order[j]
            ex, ey = pts[k, 0] - qx, pts[k, 1] - qy
            d2 = ex * ex + ey * ey
            # below the gate, not at it (cKDTree's distance_upper_bound); the lower index on a tie
            if d2 < best_d2 or (d2 == best_d2 and best >= 0 and k < best):
                best, best_d2 = k, d2
    return best


@njit(cache=True)
def _icp_loop(
    pts: Array,
    normals: Array,
    good: npt.NDArray[np.bool_],
    ox: float,
    oy: float,
    rows: int,
    start: npt.NDArray[np.int64],
    order: npt.NDArray[np.int64],
    query: Array,
    guess: Array,
    iterations: int,
    gate: float,
    final_gate: float,
    huber: float,
    sigma: float,
    prior_xy: float,
    prior_angle: float,
) -> tuple[Array, Array, float, float, bool]:
    """:func:`icp`'s iterations: (pose (3,), information (3, 3), inlier share, RMS, ok)."""
    p_inv = np.array([prior_xy**-2, prior_xy**-2, prior_angle**-2])
    pose = guess.copy()
    info = np.zeros((3, 3))
    inl, rms = 0.0, math.inf
    m = query.shape[0]
    s2 = sigma * sigma
    for it in range(iterations):
        g = gate + (final_gate - gate) * min(1.0, it / max(1, iterations // 2))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        h = np.zeros((3, 3))
        b = np.zeros(3)
        n_ok, sq = 0, 0.0
        for q in range(m):
            px = c * query[q, 0] - s * query[q, 1]
            py = s * query[q, 0] + c * query[q, 1]
            wx, wy = px + pose[0], py + pose[1]
            j = _nearest(wx, wy, pts, ox, oy, rows, start, order, g)
            if j < 0 or not good[j]:
                continue
            nx, ny = normals[j, 0], normals[j, 1]
            r = nx * (wx - pts[j, 0]) + ny * (wy - pts[j, 1])
            # d(R p)/d theta = (-py, px) for the rotated point (px, py)
            jac0, jac1, jac2 = nx, ny, -nx * py + ny * px
            a = abs(r)
            w = 1.0 if a <= huber else huber / max(a, 1e-12)
            h[0, 0] += w * jac0 * jac0
            h[0, 1] += w * jac0 * jac1
            h[0, 2] += w * jac0 * jac2
            h[1, 1] += w * jac1 * jac1
            h[1, 2] += w * jac1 * jac2
            h[2, 2] += w * jac2 * jac2
            b[0] += w * jac0 * r
            b[1] += w * jac1 * r
            b[2] += w * jac2 * r
            n_ok += 1
            sq += r * r
        if n_ok < 10:
            return pose, np.zeros((3, 3)), 0.0, math.inf, False
        h[1, 0], h[2, 0], h[2, 1] = h[0, 1], h[0, 2], h[1, 2]
        h /= s2
        b /= s2
        a_mat = h.copy()
        for d in range(3):
            b[d] += p_inv[d] * (pose[d] - guess[d])
            a_mat[d, d] += p_inv[d]
        step = -np.linalg.solve(a_mat, b)
        pose += step
        info = h
        inl = n_ok / m
        rms = math.sqrt(sq / n_ok)
        if it >= iterations // 2 and abs(step[0]) + abs(step[1]) < 1e-5 and abs(step[2]) < 1e-6:
            break
    return pose, info, inl, rms, True


def icp(
    lines: LineMap,
    query: Array,
    guess: Array,
    iterations: int = 12,
    gate: float = 0.3,
    final_gate: float = 0.1,
    huber: float = 0.02,
    sigma: float = 0.02,
    prior: tuple[float, float] = (0.1, 0.05),
) -> Match:
    """Point-to-line ICP of query points (M, 2) onto ``lines`` from ``guess`` (3,): each iteration
    pairs every query point with its nearest ``good`` reference point within the gate (shrinking
    linearly from ``gate`` to ``final_gate``, m), and takes one Gauss-Newton step on the distances
    along the reference normals, Huber-weighted at ``huber`` m, with a prior on the move from the
    guess (std ``prior``: m, rad) so that a direction the lines do not fix (a corridor's axis)
    stays at the guess. The information is the last step's J^T W J / ``sigma``^2, without the
    prior."""
    if max(gate, final_gate) > MAX_GATE:
        raise ValueError(f"icp: gate {max(gate, final_gate)} m is wider than MAX_GATE {MAX_GATE} m")
    if len(lines.points) == 0:
        return Match(np.asarray(guess, np.float64).copy(), np.zeros((3, 3)), 0.0, math.inf)
    pose, info, inl, rms, ok = _icp_loop(
        lines.points,
        lines.normals,
        lines.good,
        float(lines.origin[0]),
        float(lines.origin[1]),
        lines.rows,
        lines.start,
        lines.order,
        np.ascontiguousarray(query, np.float64),
        np.array(guess, np.float64),
        iterations,
        gate,
        final_gate,
        huber,
        sigma,
        prior[0],
        prior[1],
    )
    if not ok:
        return Match(pose, np.zeros((3, 3)), 0.0, math.inf)
    return Match(pose, info, float(inl), float(rms))
