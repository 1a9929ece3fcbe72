"""Cross sections of a void mesh square to the drift, at the stations of a centreline.

Each station's plane passes through its origin (floor level on the centreline) with normal = the
along-drift tangent; only triangles within ``window_m`` of the origin are cut, so a plane through
a curved or branching network does not pick up other drifts. The cut segments are chained into
loops by the mesh edges they cross (exact topology, no coordinate snapping), gaps up to
``max_gap_m`` are closed, and the loop around a point 0.5 m above the origin (inside the void) is
the section ring.

Section coordinates: ``u`` along the station's ``right``, ``v`` along its ``up``, metres from the
station origin (see :class:`muqi_graph.survey.centreline.Stations`).

The plane-triangle cut is hand-written (vectorised numpy) rather than ``trimesh.section``: we need
the crossed edge of every point to chain loops topologically per station, and ``Path3D.to_2D``
picks its own axes (``/work/shared/docs/survey.md`` §3).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.atomic import atomic_path

if TYPE_CHECKING:
    from muqi_graph.survey.centreline import Stations

ON_PLANE_M = 1e-9  # a vertex this close to a cutting plane is on it, m
INSIDE_V_M = 0.5  # the point that must lie inside a ring: 0.5 m above the station origin
FACE_COS = 0.9  # a triangle whose normal is within ~26 deg of the drift direction is a face
FACE_FRACTION = 0.1  # a ring with more than this share of its length on a face is no section


@dataclass(frozen=True)
class Section:
    """One cross section.

    Attributes:
        station: index into the :class:`Stations` it was cut at.
        drift: branch id; chainage: m along the branch.
        ring: (P, 2) float64 closed outline (first point not repeated), section coordinates
            (u right, v up) m from the station origin; (0, 2) when not complete.
        area: m^2 (shoelace, absolute); NaN when not complete.
        width: max u - min u (wall to wall), m; height: floor to back on the centreline (the
            ring's chord along v at u = 0, as a drive's height is given), m (NaN when not
            complete).
        floor_rl, back_rl: world z of the floor and the back on the centreline, m (NaN when not
            complete). On the centreline rather than the ring's lowest / highest point: those
            extremes pick up the noise of a floor seen at grazing angles (2 cm on the mine).
        complete: the cut gave one closed loop around the point 0.5 m above the origin.
        cell_ring: (Q, 2) float64 section coordinates, the part of the section inside the
            station's branch cell (``Stations.cell``: u in ``[u_lo, u_hi]``), closed along the
            cell's bounds where it is cut there; the ring itself where the cell holds all of it.
            At a junction the full section runs into the side drift (incomplete) while its part
            in the cell still closes. (0, 2) when it cannot be had.
        cell_area: m^2 of ``cell_ring`` (0 for a cell of no width, a branch starting on another
            branch's centreline); NaN when it cannot be had. Volumes and over/underbreak totals
            integrate this, so that every cubic metre of a junction is counted once.
    """

    station: int
    drift: int
    chainage: float
    ring: np.ndarray
    area: float
    width: float
    height: float
    floor_rl: float
    back_rl: float
    complete: bool
    cell_ring: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cell_area: float = float("nan")

    def ring_world(self, stations: Stations) -> np.ndarray:
        """(P, 3) float64 world m of the ring (for DXF 3D polylines)."""
        k = self.station
        return (
            stations.origin[k]
            + self.ring[:, :1] * stations.right[k]
            + self.ring[:, 1:2] * stations.up[k]
        )


def plane_segments(
    V: np.ndarray, F: np.ndarray, tri: np.ndarray, origin: np.ndarray, normal: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection of triangles ``F[tri]`` with the plane (origin, normal).

    A vertex exactly on the plane counts as on the positive side, so every crossing triangle has
    exactly two crossed edges; each point is interpolated along its edge in a fixed orientation
    (lower vertex id first), so two triangles sharing an edge give the identical point.

    Returns:
        (pts (S, 2, 3) float64 m, keys (S, 2) int64, tri (S,) int64): the segments, per end the
        id of the mesh edge it lies on (``min_vertex * N + max_vertex``), and the triangle (index
        into F) each segment comes from.
    """
    f = F[tri]
    vf = V[f]  # (c, 3, 3)
    n0, n1, n2 = (float(x) for x in normal)
    # elementwise (not matmul), so a vertex gets the same distance in every triangle
    d = vf[..., 0] * n0 + vf[..., 1] * n1 + vf[..., 2] * n2 - float(origin @ normal)
    d[np.abs(d) < ON_PLANE_M] = 0.0  # rounding noise of geometry in the plane (an end cap)
    pos = d >= 0.0
    npos = pos.sum(axis=1)
    x = (npos == 1) | (npos == 2)
    f, pos, d, tri_x = f[x], pos[x], d[x], np.asarray(tri)[x]
    ea, eb = f, np.roll(f, -1, axis=1)  # edges (0,1), (1,2), (2,0)
    da, db = d, np.roll(d, -1, axis=1)
    cross = pos != np.roll(pos, -1, axis=1)  # (s, 3), two True per row
    swap = ea > eb  # orient every edge lower vertex id first
    i0 = np.where(swap, eb, ea)[cross].reshape(-1, 2)
    i1 = np.where(swap, ea, eb)[cross].reshape(-1, 2)
    d0 = np.where(swap, db, da)[cross].reshape(-1, 2)
    d1 = np.where(swap, da, db)[cross].reshape(-1, 2)
    t = d0 / (d0 - d1)
    pts = V[i0] + (V[i1] - V[i0]) * t[..., None]
    keys = i0.astype(np.int64) * len(V) + i1
    return pts, keys, tri_x.astype(np.int64)


def chain_segments(
    pts: np.ndarray, keys: np.ndarray, max_gap_m: float = 0.0
) -> list[tuple[np.ndarray, bool]]:
    """Chain segments (from :func:`plane_segments`) into polylines by their shared edge keys.

    Open chains whose ends are within ``max_gap_m`` (nearest pair first) are joined; a chain whose
    two ends are that close is closed.

    Returns:
        list of (points (n, 3) float64, closed bool); a closed loop does not repeat its first
        point.
    """
    if len(keys) == 0:
        return []
    uk, inv = np.unique(keys.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    n = len(uk)
    coord = np.empty((n, 3))
    coord[inv[:, 0]] = pts[:, 0]
    coord[inv[:, 1]] = pts[:, 1]
    inv = inv[inv[:, 0] != inv[:, 1]]
    # adjacency: each node's first two neighbours (a non-manifold node keeps two of them)
    src = np.concatenate([inv[:, 0], inv[:, 1]])
    dst = np.concatenate([inv[:, 1], inv[:, 0]])
    order_s = np.argsort(src, kind="stable")
    src, dst = src[order_s], dst[order_s]
    first = np.searchsorted(src, np.arange(n))
    rank = np.arange(len(src)) - first[src]
    cnt = np.minimum(np.bincount(src, minlength=n), 2)
    nbr = np.full((n, 2), -1, dtype=np.int64)
    k2 = rank < 2
    nbr[src[k2], rank[k2]] = dst[k2]
    seen = [False] * n
    chains: list[list[int]] = []
    closed: list[bool] = []
    nb = nbr.tolist()
    order = np.concatenate([np.nonzero(cnt == 1)[0], np.nonzero(cnt == 2)[0]]).tolist()
    cnt_l = cnt.tolist()
    for s in order:
        if seen[s]:
            continue
        path = [int(s)]
        seen[s] = True
        prev, cur = -1, int(s)
        is_closed = False
        while True:
            nxt = [q for q in nb[cur] if q >= 0 and q != prev]
            if cnt_l[cur] == 2 and nb[cur][0] == nb[cur][1]:
                nxt = []  # a two-segment sliver
            step = next((q for q in nxt if not seen[q]), None)
            if step is None:
                is_closed = cnt_l[cur] == 2 and path[0] in nxt and len(path) > 2
                break
            prev, cur = cur, step
            seen[cur] = True
            path.append(cur)
        chains.append(path)
        closed.append(is_closed)
    polys = [coord[np.asarray(ch, dtype=np.int64)] for ch in chains]
    if max_gap_m > 0:
        polys, closed = _close_gaps(polys, closed, max_gap_m)
    return [(p, c) for p, c in zip(polys, closed)]


def _close_gaps(
    polys: list[np.ndarray], closed: list[bool], gap: float
) -> tuple[list[np.ndarray], list[bool]]:
    """Join open chains end to end (or close one on itself), nearest ends first, within ``gap``."""
    polys, closed = list(polys), list(closed)
    while True:
        open_ids = [i for i, c in enumerate(closed) if not c and len(polys[i]) >= 1]
        if not open_ids:
            break
        ends = np.array([polys[i][e] for i in open_ids for e in (0, -1)])
        owner = np.repeat(open_ids, 2)
        side = np.tile([0, 1], len(open_ids))
        dist = np.linalg.norm(ends[:, None] - ends[None], axis=2)
        np.fill_diagonal(dist, np.inf)
        for i in range(len(ends)):  # a chain's two ends: only if it is long enough to be a ring
            for j in range(len(ends)):
                if owner[i] == owner[j] and len(polys[owner[i]]) < 3:
                    dist[i, j] = np.inf
        a, b = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if not dist[a, b] <= gap:
            break
        ia, ib = int(owner[a]), int(owner[b])
        if ia == ib:
            closed[ia] = True
            continue
        pa = polys[ia] if side[a] == 1 else polys[ia][::-1]
        pb = polys[ib] if side[b] == 0 else polys[ib][::-1]
        polys[ia] = np.concatenate([pa, pb])
        del polys[ib], closed[ib]
    return polys, closed


class _CellIndex:
    """Points (M, 3) bucketed in cubic cells of side ``cell``: :meth:`near` gives the indices of
    the points in the 27 cells around a query (a superset of those within ``cell`` of it) as one
    array, without the per-index Python objects of a KD-tree ball query."""

    def __init__(self, pts: np.ndarray, cell: float) -> None:
        self.cell = cell
        self.lo = pts.min(axis=0)
        ijk = np.floor((pts - self.lo) / cell).astype(np.int64)
        self.dims = ijk.max(axis=0) + 3
        key = self._key(ijk + 1)
        self.order = np.argsort(key, kind="stable")
        self.sorted_keys = key[self.order]

    def _key(self, ijk: np.ndarray) -> np.ndarray:
        return (ijk[..., 0] * self.dims[1] + ijk[..., 1]) * self.dims[2] + ijk[..., 2]

    def near(self, p: np.ndarray) -> np.ndarray:
        c = np.floor((p - self.lo) / self.cell).astype(np.int64) + 1
        off = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1)
        cells = c + off.reshape(-1, 3)
        inside = ((cells >= 0) & (cells < self.dims)).all(axis=1)
        keys = np.unique(self._key(cells[inside]))
        lo = np.searchsorted(self.sorted_keys, keys, side="left")
        hi = np.searchsorted(self.sorted_keys, keys, side="right")
        if not (hi > lo).any():
            return np.zeros(0, dtype=np.int64)
        return self.order[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi) if b > a])]


def _shoelace(r: np.ndarray) -> float:
    x, y = r[:, 0], r[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _contains(r: np.ndarray, px: float, py: float) -> bool:
    """Even-odd point-in-polygon test of a closed ring (P, 2)."""
    x, y = r[:, 0], r[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    cond = (y > py) != (y2 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x + (py - y) * (x2 - x) / (y2 - y)
    return bool((cond & (px < xi)).sum() % 2 == 1)


def _mesh_arrays(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise InputError(f"mesh: expected V (N, 3), F (M, 3) non-empty, got {V.shape}, {F.shape}")
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(f"mesh: triangle index out of range 0..{len(V) - 1}")
    return V, F


def _incomplete(
    k: int, stations: Stations, cell: tuple[np.ndarray, float] | None = None
) -> Section:
    nan = float("nan")
    c_ring, c_area = cell if cell is not None else (np.zeros((0, 2)), nan)
    return Section(
        k,
        int(stations.drift[k]),
        float(stations.chainage[k]),
        np.zeros((0, 2)),
        nan,
        nan,
        nan,
        nan,
        nan,
        False,
        c_ring,
        c_area,
    )


def _centre_chord(ring: np.ndarray) -> tuple[float, float]:
    """(v of the floor, v of the back), m: the lowest and highest crossings of the closed ring
    (P, 2) with the centreline u = 0 (its extremes in v where it never crosses)."""
    u, v = ring[:, 0], ring[:, 1]
    u2, v2 = np.roll(u, -1), np.roll(v, -1)
    cross = (u <= 0.0) != (u2 <= 0.0)
    if cross.sum() < 2:
        return float(v.min()), float(v.max())
    t = -u[cross] / (u2[cross] - u[cross])
    vc = v[cross] + t * (v2[cross] - v[cross])
    return float(vc.min()), float(vc.max())


def _on_face(ring: np.ndarray, g_uv: np.ndarray, g_len: np.ndarray) -> bool:
    """Whether more than :data:`FACE_FRACTION` of the ring's (P, 2) perimeter lies on face
    triangles: ``g_uv`` (G, 2) midpoints and ``g_len`` (G,) m lengths of the cut's segments on
    triangles square to the drift, counted within the ring's bounding box."""
    if len(g_len) == 0:
        return False
    lo, hi = ring.min(axis=0) - 0.01, ring.max(axis=0) + 0.01
    inb = (g_uv >= lo).all(axis=1) & (g_uv <= hi).all(axis=1)
    perim = np.linalg.norm(ring - np.roll(ring, -1, axis=0), axis=1).sum()
    return bool(g_len[inb].sum() > FACE_FRACTION * perim)


def _cell_part(
    chains: list[tuple[np.ndarray, bool]],
    ring: np.ndarray | None,
    ring_area: float,
    lo: float,
    hi: float,
    g_uv: np.ndarray,
    g_len: np.ndarray,
) -> tuple[np.ndarray, float]:
    """(ring (Q, 2), area m2) of the section's part with u in [lo, hi] (its branch cell).

    Where the cell holds the whole (complete) ``ring``, that ring. Otherwise the cut's chains
    (section coordinates, (n, 2), closed or not) are clipped to the cell's strip, the strip's
    bounds added as lines, and the face of their planar arrangement around the point
    (0, :data:`INSIDE_V_M`) is the part: closed along the bounds where the full section runs
    on into another drift. ((0, 2), NaN) where no such face is found or it lies on a face.
    """
    import shapely

    none = (np.zeros((0, 2)), float("nan"))
    if hi - lo < 1e-6:
        return np.zeros((0, 2)), 0.0  # a cell of no width: a branch starting on another's line
    if ring is not None and ring[:, 0].min() >= lo and ring[:, 0].max() <= hi:
        return ring, float(ring_area)
    if not (np.isfinite(lo) or np.isfinite(hi)) or not chains:
        return none
    allp = np.concatenate([q for q, _ in chains])
    vlo, vhi = float(allp[:, 1].min()) - 1.0, float(allp[:, 1].max()) + 1.0
    ulo = max(lo, float(allp[:, 0].min()) - 1.0)
    uhi = min(hi, float(allp[:, 0].max()) + 1.0)
    if not ulo <= 0.0 <= uhi:
        return none
    strip = shapely.box(ulo, vlo, uhi, vhi)
    lines = []
    for q, is_closed in chains:
        if len(q) < 2:
            continue
        line = shapely.LineString(np.vstack([q, q[:1]]) if is_closed else q)
        lines.append(shapely.intersection(line, strip))
    for b in (lo, hi):
        if np.isfinite(b):
            lines.append(shapely.LineString([(b, vlo), (b, vhi)]))
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.union_all(lines))))
    px = min(max(0.0, lo + 1e-4), hi - 1e-4)
    probe = shapely.Point(px, INSIDE_V_M)
    for face in faces:
        if face.contains(probe):
            q = np.asarray(face.exterior.coords)[:-1]
            if _on_face(q, g_uv, g_len):
                return none
            return q, abs(_shoelace(q))  # holes (a pillar's outline) not taken out
    return none


def cut_sections(
    V: np.ndarray,
    F: np.ndarray,
    stations: Stations,
    *,
    window_m: float = 6.0,
    max_gap_m: float = 0.3,
) -> list[Section]:
    """Sections square to the drift at every station (one :class:`Section` per station).

    Args:
        V: (N, 3) float64 vertices, world m.
        F: (M, 3) int triangles (indices into V).
        stations: where to cut (origin, tangent = plane normal, right/up = section axes).
        window_m: only mesh within this distance of the origin is cut (segments with both ends
            further are dropped), m.
        max_gap_m: holes in the cut up to this size are bridged, m.

    Raises:
        InputError: V or F malformed.
    """
    V, F = _mesh_arrays(V, F)
    if len(stations) == 0:
        return []
    tri = V[F]
    cen = tri.mean(axis=1)
    rad_t = np.max(np.linalg.norm(tri - cen[:, None], axis=2), axis=1)  # (M,) circumradius-ish
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    grid = _CellIndex(cen, window_m + float(rad_t.max()))
    out: list[Section] = []
    for k in range(len(stations)):
        o, t = stations.origin[k], stations.tangent[k]
        r, u = stations.right[k], stations.up[k]
        cand = grid.near(o)
        rel = cen[cand] - o
        # within reach of the window, and close enough to the plane to cross it
        keep = (np.einsum("ij,ij->i", rel, rel) <= (window_m + rad_t[cand]) ** 2) & (
            np.abs(rel @ t) <= rad_t[cand] + ON_PLANE_M
        )
        cand = cand[keep]
        if len(cand) == 0:
            out.append(_incomplete(k, stations))
            continue
        pts, keys, seg_tri = plane_segments(V, F, cand, o, t)
        if len(pts):
            near = (np.linalg.norm(pts - o, axis=2) <= window_m).any(axis=1)
            pts, keys, seg_tri = pts[near], keys[near], seg_tri[near]
            # segments on triangles nearly square to the drift: a face or an end wall
            graze = pts[np.abs(normals[seg_tri] @ t) > FACE_COS]
        else:
            graze = pts
        chains = [
            (np.column_stack([(loop - o) @ r, (loop - o) @ u]), is_closed)
            for loop, is_closed in chain_segments(pts, keys, max_gap_m)
        ]
        if len(graze):
            mid = 0.5 * (graze[:, 0] + graze[:, 1]) - o
            g_uv = np.column_stack([mid @ r, mid @ u])
            g_len = np.linalg.norm(graze[:, 1] - graze[:, 0], axis=1)
        else:
            g_uv, g_len = np.zeros((0, 2)), np.zeros(0)
        best: np.ndarray | None = None
        best_area = np.inf
        for q, is_closed in chains:
            if not is_closed or len(q) < 3:
                continue
            if not _contains(q, 0.0, INSIDE_V_M):
                continue
            a = abs(_shoelace(q))
            if a < best_area:
                best, best_area = q, a
        if best is not None and _on_face(best, g_uv, g_len):
            # the plane runs along a face (a dead end or an end cap): no section of the drift
            best = None
        lo_c, hi_c = stations.cell[k] if stations.cell is not None else (-np.inf, np.inf)
        cell = _cell_part(chains, best, best_area, float(lo_c), float(hi_c), g_uv, g_len)
        if best is None:
            out.append(_incomplete(k, stations, cell))
            continue
        v_floor, v_back = _centre_chord(best)
        out.append(
            Section(
                station=k,
                drift=int(stations.drift[k]),
                chainage=float(stations.chainage[k]),
                ring=best,
                area=float(best_area),
                width=float(np.ptp(best[:, 0])),
                height=v_back - v_floor,
                floor_rl=float(o[2] + v_floor * u[2]),
                back_rl=float(o[2] + v_back * u[2]),
                complete=True,
                cell_ring=cell[0],
                cell_area=cell[1],
            )
        )
    return out


COLUMNS = (
    "drift",
    "chainage_m",
    "x",
    "y",
    "z",
    "area_m2",
    "width_m",
    "height_m",
    "floor_rl_m",
    "back_rl_m",
    "complete",
)


def sections_table(
    sections: list[Section], stations: Stations | None = None
) -> list[dict[str, Any]]:
    """One row per section (the :data:`COLUMNS`; x, y, z = station origin, world m, only with
    ``stations``)."""
    rows = []
    for s in sections:
        o = stations.origin[s.station] if stations is not None else (np.nan,) * 3
        rows.append(
            {
                "drift": s.drift,
                "chainage_m": s.chainage,
                "x": float(o[0]),
                "y": float(o[1]),
                "z": float(o[2]),
                "area_m2": s.area,
                "width_m": s.width,
                "height_m": s.height,
                "floor_rl_m": s.floor_rl,
                "back_rl_m": s.back_rl,
                "complete": s.complete,
            }
        )
    return rows


def write_sections_csv(path: str | Path, sections: list[Section], stations: Stations) -> None:
    """Write the sections table as CSV (atomic): header :data:`COLUMNS`, mm precision for
    coordinates and lengths, empty cells for the NaN of incomplete sections.

    Raises:
        OutputError: the file cannot be written.
    """

    def fmt(v: Any, nd: int) -> str:
        if isinstance(v, bool):
            return "1" if v else "0"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        return "" if not np.isfinite(v) else f"{v:.{nd}f}"

    digits = {"area_m2": 3, "chainage_m": 3}
    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(COLUMNS)
            for row in sections_table(sections, stations):
                w.writerow([fmt(row[c], digits.get(c, 3)) for c in COLUMNS])
    except OSError as exc:
        raise OutputError(f"{path}: cannot write sections CSV: {exc}") from None
