"""Drift centrelines and the survey stations along them.

A :class:`Centreline` is a set of branches, each a floor-level polyline (N_i, 3) float64 in the
run's world frame (m, z up), running between junctions and dead ends. It comes either from known
polylines (:func:`centreline_from_polylines`, e.g. the simulator's drifts or a design) or from a
void mesh (:func:`centreline_from_mesh`): a plan slice of the mesh 1.5 m above the floor, its
free-space polygon rasterised, thinned to a one-cell skeleton, split into branches at junctions,
spurs pruned, smoothed and resampled at 0.1 m.

:meth:`Centreline.stations` gives :class:`Stations`: every ``step_m`` along each branch, an origin
on the centreline at floor level and an orthonormal frame (right, up, tangent) in which
:mod:`muqi_graph.survey.sections` cuts the mesh square to the drift.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from muqi_graph.errors import EstimationError, InputError

RESAMPLE_M = 0.1  # spacing of the points of a branch from a mesh, m
CELL_REACH_M = 8.0  # how far along a station's line its branch's plan cell is looked for, m
END_REFINE_M = 3.0  # with ``end_step_m``, stations are that dense within this of a branch end, m
CELL_STEP_M = 0.02  # spacing of the samples along that line (and of the branch points), m
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Stations:
    """Survey stations along a centreline (K stations).

    Attributes:
        drift: (K,) int, the branch id of each station (index into ``Centreline.branches``).
        chainage: (K,) float64 m along its branch from the branch start.
        origin: (K, 3) float64 world m, on the centreline at floor level.
        tangent: (K, 3) unit along-drift direction (may have a z component on ramps).
        right: (K, 3) unit, ``unit(cross(tangent, up_world))`` (horizontal).
        up: (K, 3) unit, world z made orthogonal to ``tangent``.
        branch_length_m: (K,) float64 m, the length of each station's branch, or None (unknown);
            :func:`muqi_graph.survey.volumes.volume_by_sections` uses it to carry the end
            sections out to the ends of the branch.
        at_junction: (K, 2) bool, whether the start / the end of each station's branch meets
            another branch (a junction) rather than being a dead end, or None (unknown).
        cell: (K, 2) float64 m, the interval ``[u_lo, u_hi]`` of the station's line (origin +
            u right) that lies in its branch's plan cell: the plan points nearer (2D) to that
            branch than to any other, a Voronoi partition of the plan by branch, so that sections
            clipped to their cells count every cubic metre of a junction once; -inf / +inf where
            no other branch bounds it within :data:`CELL_REACH_M`; None (unbounded) when unknown.
    """

    drift: np.ndarray
    chainage: np.ndarray
    origin: np.ndarray
    tangent: np.ndarray
    right: np.ndarray
    up: np.ndarray
    branch_length_m: np.ndarray | None = None
    at_junction: np.ndarray | None = None
    cell: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.chainage)

    def frame(self, k: int) -> np.ndarray:
        """(4, 4) float64 homogeneous frame of station ``k``: columns right, up, tangent, origin
        (section coordinates u, v, w to world)."""
        m = np.eye(4)
        m[:3, 0] = self.right[k]
        m[:3, 1] = self.up[k]
        m[:3, 2] = self.tangent[k]
        m[:3, 3] = self.origin[k]
        return m


def _cumlen(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _interp(p: np.ndarray, s: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``c`` along polyline ``p`` with cumulative lengths ``s``."""
    return np.column_stack([np.interp(c, s, p[:, i]) for i in range(p.shape[1])])


@dataclass
class Centreline:
    """Drift centreline: branches between junctions and ends.

    Attributes:
        branches: list of (N_i, 3) float64 polylines, world m, floor level, N_i >= 2.
        names: one name per branch (e.g. "drift_0" or the known drift's name).
    """

    branches: list[np.ndarray]
    names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.names:
            self.names = [f"drift_{i}" for i in range(len(self.branches))]

    @property
    def ids(self) -> list[int]:
        """Branch ids (the ``Stations.drift`` values)."""
        return list(range(len(self.branches)))

    @property
    def lengths_m(self) -> list[float]:
        """Length of each branch, m (3D)."""
        return [float(_cumlen(b)[-1]) for b in self.branches]

    @property
    def length_m(self) -> float:
        """Total length of all branches, m."""
        return float(sum(self.lengths_m))

    def junction_ends(self, tol_m: float = 0.5) -> np.ndarray:
        """(B, 2) bool: whether the start / end of each branch lies within ``tol_m`` of an end of
        a branch (another one, or the other end of the same: a closed loop)."""
        if not self.branches:
            return np.zeros((0, 2), dtype=bool)
        ends = np.array([[b[0], b[-1]] for b in self.branches])  # (B, 2, 3)
        flat = ends.reshape(-1, 3)
        d = np.linalg.norm(flat[:, None] - flat[None], axis=2) <= tol_m
        np.fill_diagonal(d, False)
        return d.any(axis=1).reshape(-1, 2)

    def stations(
        self, step_m: float = 1.0, *, ends: bool = True, end_step_m: float | None = None
    ) -> Stations:
        """Stations every ``step_m`` along each branch, chainage 0 at each branch start, and (with
        ``ends``) one more at each branch's end where that is not on the step, so that the
        integrals over chainage (volumes, over/underbreak totals) reach every branch's end.
        With ``end_step_m`` (< ``step_m``), stations are that dense within :data:`END_REFINE_M`
        of each branch end, where a branch's share of a junction grows from nothing at the node
        (its plan cell is a wedge there) and the trapezoid on 1 m steps falls short.

        The tangent at a station is the chord of the branch over +-0.5 m (so a corner of a known
        polyline gets the bisecting direction). Stations near junctions are emitted too: the
        section there is flagged incomplete by :func:`~muqi_graph.survey.sections.cut_sections`
        when it runs into the other drift (its part in the branch's plan cell, ``cell``, is
        still had).

        Raises:
            InputError: ``step_m`` is not positive.
        """
        if not step_m > 0:
            raise InputError(f"station step: must be positive, got {step_m}")
        drift, chain, org, tan, blen, junc = [], [], [], [], [], []
        jends = self.junction_ends()
        for i, b in enumerate(self.branches):
            s = _cumlen(b)
            length = s[-1]
            if length <= 0:
                continue
            c = np.arange(0.0, length + 1e-9, step_m)
            if ends and length - c[-1] > 1e-3:
                c = np.append(c, length)
            if end_step_m is not None and end_step_m < step_m:
                near = np.concatenate(
                    [
                        np.arange(end_step_m, END_REFINE_M, end_step_m),
                        length - np.arange(end_step_m, END_REFINE_M, end_step_m),
                    ]
                )
                near = near[(near > 0) & (near < length)]
                far = np.min(np.abs(near[:, None] - c[None]), axis=1) > 1e-3
                c = np.unique(np.concatenate([c, near[far]]))
            h = min(0.5, 0.5 * length)
            a = _interp(b, s, np.clip(c - h, 0.0, length))
            e = _interp(b, s, np.clip(c + h, 0.0, length))
            t = e - a
            drift.append(np.full(len(c), i))
            chain.append(c)
            org.append(_interp(b, s, c))
            tan.append(t / np.linalg.norm(t, axis=1, keepdims=True))
            blen.append(np.full(len(c), length))
            junc.append(np.tile(jends[i], (len(c), 1)))
        if not drift:
            z = np.zeros((0, 3))
            return Stations(
                np.zeros(0, int),
                np.zeros(0),
                z,
                z,
                z,
                z,
                np.zeros(0),
                np.zeros((0, 2), bool),
                np.zeros((0, 2)),
            )
        t = np.concatenate(tan)
        r = np.cross(t, _UP)
        rn = np.linalg.norm(r, axis=1, keepdims=True)
        # a vertical tangent (a shaft) has no horizontal right: take world x
        r = np.where(rn > 1e-9, r / np.maximum(rn, 1e-12), np.array([1.0, 0.0, 0.0]))
        u = np.cross(r, t)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        d_all, o_all = np.concatenate(drift), np.concatenate(org)
        return Stations(
            drift=d_all,
            chainage=np.concatenate(chain),
            origin=o_all,
            tangent=t,
            right=r,
            up=u,
            branch_length_m=np.concatenate(blen),
            at_junction=np.concatenate(junc),
            cell=branch_cells(self.branches, d_all, o_all, r),
        )


def branch_cells(
    branches: list[np.ndarray],
    drift: np.ndarray,
    origin: np.ndarray,
    right: np.ndarray,
    reach_m: float = CELL_REACH_M,
    step_m: float = CELL_STEP_M,
) -> np.ndarray:
    """Each station's interval of its line in its branch's plan cell (see ``Stations.cell``).

    Args:
        branches: (N_i, 2|3) polylines, world m (only x, y are used).
        drift: (K,) branch id of each station.
        origin: (K, 3) world m, the stations' origins.
        right: (K, 3) unit, the stations' right axes (the lines run along them).
        reach_m: the line is searched out to +-this, m.
        step_m: the sample spacing along the line and along the branches, m.

    Returns:
        (K, 2) float64 ``[u_lo, u_hi]`` m (u along ``right`` from the origin): the connected
        run of the line around u = 0 where the plan distance to the own branch is at most that
        to every other branch (ties to the own branch), its ends interpolated between samples;
        -inf / +inf where it reaches ``reach_m``.
    """
    from scipy.spatial import cKDTree

    k = len(drift)
    out = np.tile([-np.inf, np.inf], (k, 1))
    if len(branches) < 2 or k == 0:
        return out
    trees = []
    for b in branches:
        p = np.asarray(b, dtype=np.float64)[:, :2]
        s = _cumlen(p)
        n = max(int(np.ceil(s[-1] / step_m)), 1)
        trees.append(cKDTree(_interp(p, s, np.linspace(0.0, s[-1], n + 1))))
    m = int(np.ceil(reach_m / step_m))
    us = step_m * np.arange(-m, m + 1)
    pts = origin[:, None, :2] + us[None, :, None] * right[:, None, :2]  # (K, L, 2)
    flat = pts.reshape(-1, 2)
    dist = np.stack([t.query(flat)[0] for t in trees]).reshape(len(trees), k, len(us))
    own = dist[np.asarray(drift, dtype=np.int64), np.arange(k)]  # (K, L)
    dist[np.asarray(drift, dtype=np.int64), np.arange(k)] = np.inf
    f = own - dist.min(axis=0)  # <= 0 inside the own cell
    inside = f <= 1e-9
    for i in range(k):
        fi, ins = f[i], inside[i]
        for side, rng in ((0, range(m, -1, -1)), (1, range(m, len(us)))):
            last = None
            for j in rng:
                if not ins[j]:
                    if last is None:  # u = 0 itself outside (a sampling tie): a point cell
                        out[i, side] = 0.0
                    else:  # f crosses 0 between samples last (<= 0) and j (> 0)
                        w = fi[last] / (fi[last] - fi[j]) if fi[j] != fi[last] else 0.0
                        out[i, side] = us[last] + min(max(w, 0.0), 1.0) * (us[j] - us[last])
                    break
                last = j
    return out


def centreline_from_polylines(
    polylines: list[np.ndarray] | dict[str, np.ndarray], floor_z: float = 0.0
) -> Centreline:
    """A centreline from known polylines, each (N, 2) (placed at ``floor_z``) or (N, 3), world m.

    A dict gives the branch names. Points are used as given (no smoothing).

    Raises:
        InputError: a polyline with fewer than 2 points or the wrong shape.
    """
    items = list(polylines.items()) if isinstance(polylines, dict) else list(enumerate(polylines))
    branches, names = [], []
    for name, p in items:
        a = np.asarray(p, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] not in (2, 3) or len(a) < 2:
            raise InputError(f"centreline {name}: expected (N, 2|3) with N >= 2, got {a.shape}")
        if a.shape[1] == 2:
            a = np.column_stack([a, np.full(len(a), float(floor_z))])
        branches.append(a)
        names.append(str(name) if isinstance(name, str) else f"drift_{name}")
    return Centreline(branches, names)


# --- centreline from a mesh -------------------------------------------------------------------


def _zhang_suen(img: np.ndarray) -> np.ndarray:
    """One-pixel skeleton of a boolean raster (Zhang & Suen 1984 thinning), vectorised.

    Hand-written because scikit-image (``skeletonize``) is not a dependency of this project.
    """
    im = np.pad(img.astype(bool), 1)
    while True:
        changed = False
        for step in (0, 1):
            p = im
            n = [
                p[:-2, 1:-1],  # P2 north
                p[:-2, 2:],  # P3
                p[1:-1, 2:],  # P4 east
                p[2:, 2:],  # P5
                p[2:, 1:-1],  # P6 south
                p[2:, :-2],  # P7
                p[1:-1, :-2],  # P8 west
                p[:-2, :-2],  # P9
            ]
            c = p[1:-1, 1:-1]
            b = sum(x.astype(np.int8) for x in n)
            seq = n + [n[0]]
            a = sum(((~seq[i]) & seq[i + 1]).astype(np.int8) for i in range(8))
            if step == 0:
                c1 = ~(n[0] & n[2] & n[4])
                c2 = ~(n[2] & n[4] & n[6])
            else:
                c1 = ~(n[0] & n[2] & n[6])
                c2 = ~(n[0] & n[4] & n[6])
            rm = c & (b >= 2) & (b <= 6) & (a == 1) & c1 & c2
            if rm.any():
                im[1:-1, 1:-1] = c & ~rm
                changed = True
        if not changed:
            return im[1:-1, 1:-1]


_OFFS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _thin8(sk: np.ndarray) -> np.ndarray:
    """Remove the 4-connected corner pixels Zhang-Suen leaves, so that every pixel inside a line
    has exactly two neighbours: a pixel is removed when it is 8-simple (Yokoi connectivity number
    1) and not an end. Done in four parity classes (pixels of one class are never neighbours)."""
    im = np.pad(sk.astype(bool), 1)
    ii, jj = np.meshgrid(np.arange(im.shape[0]), np.arange(im.shape[1]), indexing="ij")
    while True:
        changed = False
        for pi in (0, 1):
            for pj in (0, 1):
                p = im
                # x1..x8 = E, NE, N, NW, W, SW, S, SE (i is the row, "north" is i - 1)
                x = [
                    p[1:-1, 2:],
                    p[:-2, 2:],
                    p[:-2, 1:-1],
                    p[:-2, :-2],
                    p[1:-1, :-2],
                    p[2:, :-2],
                    p[2:, 1:-1],
                    p[2:, 2:],
                ]
                xb = [~a for a in x] + [~x[0], ~x[1]]
                n8 = sum(
                    (xb[k].astype(np.int8) - (xb[k] & xb[k + 1] & xb[k + 2]).astype(np.int8))
                    for k in (0, 2, 4, 6)
                )
                deg = sum(a.astype(np.int8) for a in x)
                c = p[1:-1, 1:-1]
                cls = ((ii[1:-1, 1:-1] % 2) == pi) & ((jj[1:-1, 1:-1] % 2) == pj)
                rm = c & cls & (n8 == 1) & (deg >= 2)
                if rm.any():
                    im[1:-1, 1:-1] = c & ~rm
                    changed = True
        if not changed:
            return im[1:-1, 1:-1]


@dataclass
class _Path:
    pts: np.ndarray  # (n, 2) m
    a: int  # node cluster label at the start (-1: a closed cycle without nodes)
    b: int  # at the end


def _skeleton_paths(sk: np.ndarray, x0: float, y0: float, cell: float) -> list[_Path]:
    """Branches of a thin skeleton raster between node clusters (ends, junctions), in metres.

    A node is a skeleton pixel with other than two neighbours; 8-connected node pixels form one
    cluster (one junction), whose centroid every branch meeting there ends at.
    """
    from scipy import ndimage

    k = np.ones((3, 3), dtype=int)
    k[1, 1] = 0
    deg = ndimage.convolve(sk.astype(int), k, mode="constant") * sk
    node = sk & (deg != 2)
    lab, n_lab = ndimage.label(node, structure=np.ones((3, 3)))
    cen = np.zeros((n_lab + 1, 2))
    if n_lab:
        idx = np.arange(1, n_lab + 1)
        cen[1:, 0] = ndimage.mean(np.indices(sk.shape)[0], lab, idx)
        cen[1:, 1] = ndimage.mean(np.indices(sk.shape)[1], lab, idx)
    shape = sk.shape

    def nbrs(p: tuple[int, int]) -> list[tuple[int, int]]:
        out = []
        for di, dj in _OFFS:
            q = (p[0] + di, p[1] + dj)
            if 0 <= q[0] < shape[0] and 0 <= q[1] < shape[1] and sk[q]:
                out.append(q)
        return out

    def to_m(path: list[tuple[int, int]], ends: tuple[int, int] | None) -> np.ndarray:
        a = np.array(path, dtype=np.float64)
        if ends is not None:
            a[0], a[-1] = cen[ends[0]], cen[ends[1]]
        return np.column_stack([x0 + cell * a[:, 0], y0 + cell * a[:, 1]])

    seen = np.zeros(shape, dtype=bool)
    out: list[_Path] = []
    for n0 in zip(*np.nonzero(node)):
        n0 = (int(n0[0]), int(n0[1]))
        for q in nbrs(n0):
            if node[q] or seen[q]:
                continue
            path = [n0, q]
            prev, cur = n0, q
            while not node[cur]:
                seen[cur] = True
                nxt = [r for r in nbrs(cur) if r != prev and not seen[r]]
                if not nxt:
                    break
                prev, cur = cur, nxt[0]
                path.append(cur)
            if node[cur]:
                a, b = int(lab[n0]), int(lab[cur])
                out.append(_Path(to_m(path, (a, b)), a, b))
    for p0 in zip(*np.nonzero(sk & ~node & ~seen)):  # cycles without nodes
        p0 = (int(p0[0]), int(p0[1]))
        if seen[p0]:
            continue
        path, prev, cur = [p0], p0, p0
        seen[p0] = True
        while True:
            nxt = [r for r in nbrs(cur) if r != prev and not seen[r]]
            if not nxt:
                break
            prev, cur = cur, nxt[0]
            seen[cur] = True
            path.append(cur)
        if len(path) > 2:
            out.append(_Path(to_m(path + [p0], None), -1, -1))
    return out


def _degrees(paths: list[_Path]) -> dict[int, int]:
    d: dict[int, int] = {}
    for p in paths:
        for e in (p.a, p.b):
            if e >= 0:
                d[e] = d.get(e, 0) + 1
    return d


def _merge(paths: list[_Path]) -> list[_Path]:
    """Join the two branches at every node cluster that has exactly two branch ends."""
    while True:
        deg = _degrees(paths)
        node = next(
            (n for n, c in sorted(deg.items()) if c == 2 and not _self_loop(paths, n)), None
        )
        if node is None:
            return paths
        i, j = [k for k, p in enumerate(paths) if node in (p.a, p.b)][:2]
        pi, pj = paths[i], paths[j]
        a_pts, a_end = (pi.pts, pi.a) if pi.b == node else (pi.pts[::-1], pi.b)
        b_pts, b_end = (pj.pts, pj.b) if pj.a == node else (pj.pts[::-1], pj.a)
        merged = _Path(np.concatenate([a_pts, b_pts[1:]]), a_end, b_end)
        paths = [p for k, p in enumerate(paths) if k not in (i, j)] + [merged]


def _self_loop(paths: list[_Path], node: int) -> bool:
    return any(p.a == node and p.b == node for p in paths)


def _prune(paths: list[_Path], min_len: float, radius: dict[int, float]) -> list[_Path]:
    """Drop spurs (a branch from a junction to a free end) shorter than ``min_len`` or than 1.5
    times the free-space radius at their junction (the medial axis forks into the corners of a
    face: such a fork is at most sqrt(2) radii long), shortest first, merging at nodes left with
    two branches; then drop short pieces within a junction."""
    paths = [p for p in paths if not (p.a == p.b >= 0 and _cumlen(p.pts)[-1] < 1.0)]
    paths = _merge(paths)
    while True:
        deg = _degrees(paths)
        spurs = {
            k
            for k, p in enumerate(paths)
            if p.a >= 0
            and (deg[p.a] == 1) != (deg[p.b] == 1)
            and _cumlen(p.pts)[-1]
            < max(min_len, 1.5 * radius.get(p.b if deg[p.a] == 1 else p.a, 0.0))
        }
        if not spurs:
            break
        # all at once: the two corner forks of a face go together (pruning one first would
        # merge the other into the drift)
        paths = _merge([p for k, p in enumerate(paths) if k not in spurs])
    keep = [p for p in paths if _cumlen(p.pts)[-1] >= min_len]
    return keep


def _smooth(p: np.ndarray, window_m: float, closed: bool) -> np.ndarray:
    """Resample a polyline at RESAMPLE_M and smooth by a moving average over ``window_m``; the
    end points stay where they are (junctions keep their place)."""
    s = _cumlen(p)
    n = max(int(np.ceil(s[-1] / RESAMPLE_M)), 1)
    q = _interp(p, s, np.linspace(0.0, s[-1], n + 1))
    w = int(round(window_m / RESAMPLE_M)) // 2
    if w >= 1 and len(q) > 2:
        k = np.ones(2 * w + 1) / (2 * w + 1)
        if closed:
            ext = np.concatenate([q[-w - 1 : -1], q, q[1 : w + 1]])
            sm = np.column_stack([np.convolve(ext[:, i], k, mode="valid") for i in range(2)])
            q = sm
        else:
            # shrink the window towards the ends (symmetric, so the ends stay fixed)
            out = q.copy()
            cs = np.concatenate([np.zeros((1, 2)), np.cumsum(q, axis=0)])
            idx = np.arange(len(q))
            half = np.minimum(np.minimum(idx, len(q) - 1 - idx), w)
            out = (cs[idx + half + 1] - cs[idx - half]) / (2 * half + 1)[:, None]
            q = out
    s2 = _cumlen(q)
    n2 = max(int(np.ceil(s2[-1] / RESAMPLE_M)), 1)
    return _interp(q, s2, np.linspace(0.0, s2[-1], n2 + 1))


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _centre(q: np.ndarray, seg: np.ndarray, max_shift: float) -> np.ndarray:
    """Move each plan point (P, 2) to the middle of the free-space chord through it square to the
    line, between the nearest wall segments (``seg`` (S, 2, 2), the plan slice) each side. This
    corrects the half-cell bias of the raster skeleton; shifts over ``max_shift`` (near a
    junction, where the chord runs into the other drift) are not made."""
    t = np.gradient(q, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n = np.column_stack([-t[:, 1], t[:, 0]])
    a, e = seg[:, 0], seg[:, 1] - seg[:, 0]
    out = q.copy()
    for i0 in range(0, len(q), 256):
        p, nn = q[i0 : i0 + 256, None, :], n[i0 : i0 + 256, None, :]
        den = _cross2(nn, e[None])
        ok = np.abs(den) > 1e-12
        den = np.where(ok, den, 1.0)
        tt = _cross2(a[None] - p, e[None]) / den
        ss = _cross2(a[None] - p, nn) / den
        hit = ok & (ss >= 0.0) & (ss <= 1.0)
        tp = np.where(hit & (tt > 0), tt, np.inf).min(axis=1)
        tm = np.where(hit & (tt < 0), tt, -np.inf).max(axis=1)
        with np.errstate(invalid="ignore"):
            shift = 0.5 * (tp + tm)  # NaN (inf - inf) where no wall either side
        good = np.isfinite(shift) & (np.abs(shift) <= max_shift)
        blk = out[i0 : i0 + 256]
        blk[good] += shift[good, None] * n[i0 : i0 + 256][good]
    return out


def _to_face(p: _Path, deg: dict[int, int], free: object, dt_at: object) -> None:
    """Straighten a dead end of branch ``p`` (in place): the thinned line bends into a corner over
    the last ~1.5 drift half-widths before a face, so that stretch is cut off and the branch is
    carried straight on, along its direction before the cut, to the face (the free-space
    boundary)."""
    import shapely

    for end in (0, -1):
        node = p.a if end == 0 else p.b
        if node < 0 or deg.get(node, 0) != 1:
            continue
        pts = p.pts if end == -1 else p.pts[::-1]
        s = _cumlen(pts)
        ref = float(np.median([dt_at(q) for q in pts]))  # type: ignore[operator]
        cut = s[-1] - 1.5 * ref
        if cut < max(1.5 * ref, 1.0):
            continue
        keep = pts[s <= cut]
        back = keep[s[: len(keep)] >= cut - 1.0]
        t = keep[-1] - back[0]
        if len(back) < 2 or np.linalg.norm(t) == 0:
            continue
        t /= np.linalg.norm(t)
        ray = shapely.LineString([keep[-1], keep[-1] + 50.0 * t])
        hit = shapely.intersection(ray, free)
        start = shapely.Point(keep[-1])
        far = None
        for part in getattr(hit, "geoms", [hit]):
            if part.geom_type == "LineString" and part.distance(start) < 1e-6:
                far = np.asarray(part.coords)[-1]
        if far is None:
            continue
        line = np.vstack([keep, far])
        p.pts = line if end == -1 else line[::-1]


def _floor_z(
    V: np.ndarray, F: np.ndarray, xy: np.ndarray, below: float, default: float
) -> np.ndarray:
    """World z of the mesh floor under each plan point ``xy`` (P, 2): the lowest surface below
    height ``below`` that a vertical line through the point meets (interpolated along the
    points where none); ``default`` where none at all."""
    from scipy.spatial import cKDTree

    tri = V[F]
    keep = tri[:, :, 2].max(axis=1) < below
    a, b, c = tri[keep, 0], tri[keep, 1], tri[keep, 2]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    nz = np.cross(tri[keep, 1] - tri[keep, 0], tri[keep, 2] - tri[keep, 0])
    slope_ok = np.abs(nz[:, 2]) >= 0.5 * np.linalg.norm(nz, axis=1)  # floor, not wall (< 60 deg)
    flat = (np.abs(den) > 1e-12) & slope_ok
    a, b, c, den = a[flat], b[flat], c[flat], den[flat]
    out = np.full(len(xy), np.nan)
    if len(a) == 0:
        return np.full(len(xy), default)
    cen = (a + b + c)[:, :2] / 3.0
    rad = float(np.max(np.linalg.norm(a[:, :2] - cen, axis=1))) + 1e-6
    lists = cKDTree(cen).query_ball_point(xy, rad)
    cnt = np.array([len(x) for x in lists])
    if cnt.sum():
        i = np.repeat(np.arange(len(xy)), cnt)
        j = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists if x])
        px, py = xy[i, 0], xy[i, 1]
        l1 = ((b[j, 1] - c[j, 1]) * (px - c[j, 0]) + (c[j, 0] - b[j, 0]) * (py - c[j, 1])) / den[j]
        l2 = ((c[j, 1] - a[j, 1]) * (px - c[j, 0]) + (a[j, 0] - c[j, 0]) * (py - c[j, 1])) / den[j]
        l3 = 1.0 - l1 - l2
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        z = l1 * a[j, 2] + l2 * b[j, 2] + l3 * c[j, 2]
        low = np.full(len(xy), np.inf)
        np.minimum.at(low, i[inside], z[inside])
        out = np.where(np.isfinite(low), low, np.nan)
    bad = np.isnan(out)
    if bad.all():
        return np.full(len(xy), default)
    if bad.any():  # holes in the floor: interpolate along the branch
        idx = np.arange(len(xy))
        out[bad] = np.interp(idx[bad], idx[~bad], out[~bad])
    return out


def _free_raster(
    seg: np.ndarray,
    traj_xy: np.ndarray | None,
    cell: float,
    max_gap: float,
    max_reach: float,
) -> tuple[np.ndarray, float, float]:
    """Free space of a plan slice as a boolean raster (nx, ny) with its lower-left corner (m).

    ``seg`` (S, 2, 2) wall segments (m). Walls are dilated by half ``max_gap`` so that gaps up to
    it close; the free space is grown from the cells the trajectory (T, 2) crossed, around the
    walls, up to ``max_reach`` along the way (a larger hole or an open dead end lets it out
    only that far; without a trajectory: the regions not touching the raster's border), then
    grown back to the walls and into the corners that
    the dilation rounded (a leak through a gap stops ``max_gap`` beyond it).
    """
    from scipy import ndimage

    ends = seg.reshape(-1, 2)
    lo = ends.min(axis=0) - 3 * cell
    hi = ends.max(axis=0) + 3 * cell
    nx, ny = (np.ceil((hi - lo) / cell).astype(int) + 1).tolist()
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    n = np.maximum(1, np.ceil(length / (0.5 * cell)).astype(int)) + 1
    k = np.repeat(np.arange(len(seg)), n)
    t = np.concatenate([np.linspace(0.0, 1.0, m) for m in n])
    p = seg[k, 0] + t[:, None] * (seg[k, 1] - seg[k, 0])
    ij = np.rint((p - lo) / cell).astype(int)  # cell (i, j) is centred on lo + (i, j) cell
    wall = np.zeros((nx, ny), dtype=bool)
    wall[ij[:, 0], ij[:, 1]] = True
    r = max(1, int(np.ceil(0.5 * max_gap / cell)))
    disk = np.hypot(*np.mgrid[-r : r + 1, -r : r + 1]) <= r
    closed = ndimage.binary_dilation(wall, structure=disk)
    if traj_xy is not None:
        tij = np.rint((traj_xy - lo) / cell).astype(int)
        inside = (tij >= 0).all(axis=1) & (tij[:, 0] < nx) & (tij[:, 1] < ny)
        tij = tij[inside]
        driven = np.zeros((nx, ny), dtype=bool)
        driven[tij[:, 0], tij[:, 1]] = True
        # grown from the path around the walls, not through them: a hole or an open end lets it
        # out only as far as max_reach along the way
        step = np.hypot(*np.mgrid[-2:3, -2:3]) <= 2.0
        n_grow = int(np.ceil(max_reach / (2.0 * cell)))
        free = ndimage.binary_dilation(
            driven & ~closed, structure=step, iterations=n_grow, mask=~closed
        )
    else:
        labels, _ = ndimage.label(~closed)
        border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
        keep = np.setdiff1d(np.unique(labels), border)
        free = np.isin(labels, keep[keep > 0])
    # back to the walls and into the corners, in 4-connected steps (which cannot slip through
    # the 8-connected line of a wall's cells)
    free = ndimage.binary_dilation(free, iterations=2 * r, mask=~wall)
    return free, float(lo[0]), float(lo[1])


def _raster_polygon(img: np.ndarray, x0: float, y0: float, cell: float) -> object:
    """The union of the raster's True cells (centred on x0 + i cell, y0 + j cell) as a shapely
    geometry: one box per run of cells along y, merged."""
    import shapely

    pad = np.zeros((img.shape[0], img.shape[1] + 2), dtype=np.int8)
    pad[:, 1:-1] = img
    d = np.diff(pad, axis=1)
    si, sj = np.nonzero(d == 1)
    ei, ej = np.nonzero(d == -1)  # row-major order: starts and ends pair up
    # cell edges computed once, so that neighbouring boxes share them bit for bit (no slivers)
    ex = x0 + (np.arange(img.shape[0] + 1) - 0.5) * cell
    ey = y0 + (np.arange(img.shape[1] + 1) - 0.5) * cell
    return shapely.unary_union(shapely.box(ex[si], ey[sj], ex[ei + 1], ey[ej]))


def centreline_from_mesh(
    V: np.ndarray,
    F: np.ndarray,
    trajectory_xyz: np.ndarray | None = None,
    *,
    slice_height_m: float = 1.5,
    cell_m: float = 0.1,
    smooth_m: float = 2.0,
    min_branch_m: float = 3.0,
    max_gap_m: float = 0.5,
    max_reach_m: float = 4.0,
    min_driven_share: float = 0.9,
) -> Centreline:
    """The centreline of a void mesh (world m, z up).

    Steps: floor = 1st percentile of vertex z; plan slice at floor + ``slice_height_m``; the slice
    chained into rings (gaps up to ``max_gap_m`` closed) and made a free-space polygon (shapely
    ``build_area``: nested rings become holes, e.g. the pillar inside a loop); where
    ``trajectory_xyz`` (T, 3) is given, only the polygons the robot drove through are kept; the
    polygon rasterised at ``cell_m`` and thinned to a skeleton. A reconstructed mesh has holes,
    so its slice seldom chains into closed rings: where the polygons hold less than
    ``min_driven_share`` of the trajectory, the free space is found on a raster instead (walls
    dilated to close gaps up to ``max_gap_m``, the regions the robot drove through, within
    ``max_reach_m`` of its path around the walls: :func:`_free_raster`); branches between
    junctions and
    ends; spurs shorter than ``min_branch_m`` pruned; each branch smoothed over ``smooth_m`` and
    resampled at 0.1 m; z set to the mesh floor under each point.

    The single slice plane assumes a level network (one slice height for all of it); ramps that
    climb more than ~1 m leave the slice.

    Raises:
        InputError: V or F malformed.
        EstimationError: the slice holds no closed drift outline, or no branch is left.
    """
    import shapely
    from scipy import ndimage

    from muqi_graph.survey.sections import chain_segments, plane_segments

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise InputError(f"mesh: expected V (N, 3), F (M, 3) non-empty, got {V.shape}, {F.shape}")
    floor = float(np.percentile(V[:, 2], 1.0))
    z_cut = floor + slice_height_m
    pts, keys, _ = plane_segments(V, F, np.arange(len(F)), np.array([0, 0, z_cut]), _UP)
    loops = [lp for lp in chain_segments(pts, keys, max_gap_m) if lp[1]]
    rings = [shapely.LinearRing(lp[0][:, :2]) for lp in loops if len(lp[0]) >= 3]
    traj_xy = None
    if trajectory_xyz is not None and len(trajectory_xyz):
        traj_xy = np.asarray(trajectory_xyz, dtype=np.float64)[:, :2]
    free = None
    if rings:
        area = shapely.build_area(shapely.GeometryCollection([shapely.Polygon(r) for r in rings]))
        polys = list(getattr(area, "geoms", [area]))
        if traj_xy is not None:
            tr = shapely.points(traj_xy)
            driven = [p for p in polys if shapely.intersects(p, tr).any()]
            polys = driven or polys
        free = shapely.unary_union(polys)
        if traj_xy is not None and shapely.contains_xy(free, *traj_xy.T).mean() < min_driven_share:
            free = None  # open outlines (holes in the walls): the raster below
    if free is None and len(pts) and traj_xy is not None:
        img_r, rx, ry = _free_raster(pts[:, :, :2], traj_xy, cell_m, max_gap_m, max_reach_m)
        free = _raster_polygon(img_r, rx, ry, cell_m) if img_r.any() else None
    if free is None:
        raise EstimationError(
            f"mesh: no closed drift outline in the plan slice at z = {z_cut:.2f} m "
            f"(floor {floor:.2f} m + {slice_height_m} m); is this a drift mesh?"
        )
    if free.is_empty or free.area <= 0:
        raise EstimationError("mesh: the plan slice encloses no free space")
    x0, y0, x1, y1 = free.bounds
    x0, y0 = x0 - 2 * cell_m, y0 - 2 * cell_m
    nx = int(np.ceil((x1 - x0) / cell_m)) + 3
    ny = int(np.ceil((y1 - y0) / cell_m)) + 3
    gx, gy = np.meshgrid(x0 + cell_m * np.arange(nx), y0 + cell_m * np.arange(ny), indexing="ij")
    shapely.prepare(free)
    img = shapely.contains_xy(free, gx, gy)
    sk = _thin8(_zhang_suen(img))
    raw = _skeleton_paths(sk, float(x0), float(y0), cell_m)
    dt = ndimage.distance_transform_edt(img) * cell_m

    def dt_at(p: np.ndarray) -> float:
        i = int(np.clip(round((p[0] - x0) / cell_m), 0, nx - 1))
        j = int(np.clip(round((p[1] - y0) / cell_m), 0, ny - 1))
        return float(dt[i, j])

    radius = {}
    for p in raw:
        radius[p.a], radius[p.b] = dt_at(p.pts[0]), dt_at(p.pts[-1])
    paths = _prune(raw, min_branch_m, radius)
    deg = _degrees(paths)
    for p in paths:
        _to_face(p, deg, free, dt_at)
    if not paths:
        raise EstimationError(
            f"mesh: no drift centreline branch of at least {min_branch_m} m in the plan slice"
        )
    branches = []
    for p in sorted(paths, key=lambda q: (-_cumlen(q.pts)[-1], tuple(q.pts[0]))):
        closed = p.a == p.b
        q = _smooth(p.pts, smooth_m, closed)
        q = _centre(q, pts[:, :, :2], 2.0 * cell_m)
        z = _floor_z(V, F, q, z_cut, floor)
        branches.append(np.column_stack([q, z]))
    return Centreline(branches)
