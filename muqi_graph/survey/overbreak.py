"""Over- and underbreak of the as-built drive against its design, section by section.

At each station the as-built outline (a :class:`muqi_graph.survey.sections.Section` ring) and the
design outline (:func:`muqi_graph.survey.design.design_rings`) are compared as shapely polygons in
section coordinates (``u`` to the right of the centreline, ``v`` up from the station origin, m):

- overbreak area = ``asbuilt - design`` (rock taken outside the design), m2;
- underbreak area = ``design - asbuilt`` (rock left inside the design), m2;
- deviation = (actual - design) / design, %;
- left / right wall overbreak = the mean horizontal offset of the as-built wall from the design
  wall over the design wall's straight part, m (positive: the wall is outside the design).

Volumes (m3) integrate each section's part in its branch's plan cell (``cell_*`` areas: a
junction counted once) over chainage as the void volume does (:func:`overbreak_totals`).
:func:`signed_distance_cloud` gives every cloud point its signed distance to the design
surface (positive outside the design: overbreak), and :func:`write_signed_cloud_ply` writes the
cloud coloured by it.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import shapely

from muqi_graph.errors import EstimationError, InputError
from muqi_graph.io.atomic import atomic_path
from muqi_graph.survey.design import Design, design_rings

#: Levels sampled over a wall's straight part when measuring the wall offsets.
WALL_LEVELS = 41
#: A design level belongs to the straight wall when its width is within this of the widest, m.
WALL_WIDTH_TOL_M = 0.005


class SectionLike(Protocol):
    """What :func:`overbreak_rows` reads of a section (``muqi_graph.survey.sections.Section``)."""

    @property
    def station(self) -> int: ...
    @property
    def drift(self) -> int: ...
    @property
    def chainage(self) -> float: ...
    @property
    def ring(self) -> np.ndarray: ...
    @property
    def complete(self) -> bool: ...


class StationsLike(Protocol):
    """What :func:`signed_distance_cloud` reads of ``muqi_graph.survey.centreline.Stations``:
    ``drift`` (K,) int, ``chainage`` (K,) m, ``origin``, ``tangent``, ``right``, ``up`` (K, 3)."""

    @property
    def drift(self) -> np.ndarray: ...
    @property
    def chainage(self) -> np.ndarray: ...
    @property
    def origin(self) -> np.ndarray: ...
    @property
    def tangent(self) -> np.ndarray: ...
    @property
    def right(self) -> np.ndarray: ...
    @property
    def up(self) -> np.ndarray: ...


@dataclass(frozen=True)
class OverbreakRow:
    """One station's comparison (areas m2, offsets m, deviation %); NaN where it cannot be had."""

    station: int
    drift: int
    chainage_m: float
    design_area_m2: float
    actual_area_m2: float
    overbreak_area_m2: float
    underbreak_area_m2: float
    deviation_pct: float
    left_overbreak_m: float
    right_overbreak_m: float
    complete: bool
    cell_design_area_m2: float = math.nan
    cell_actual_area_m2: float = math.nan
    cell_overbreak_area_m2: float = math.nan
    cell_underbreak_area_m2: float = math.nan
    # first moments (int u dA, int v dA), m3, of the four cell areas above, for the slab integral
    cell_moments: tuple[tuple[float, float], ...] = field(
        default=(), repr=False, compare=False, metadata={"csv": False}
    )


@dataclass(frozen=True)
class OverbreakTotals:
    """Volumes over the surveyed length (m3), the overall deviation (%), the per-wall mean and
    median offsets (m, over complete sections), the length integrated (m) and the section counts."""

    design_m3: float
    actual_m3: float
    overbreak_m3: float
    underbreak_m3: float
    deviation_pct: float
    left_mean_overbreak_m: float
    right_mean_overbreak_m: float
    left_median_overbreak_m: float
    right_median_overbreak_m: float
    length_m: float
    sections: int
    incomplete_sections: int


def _polygon(ring: np.ndarray, what: str) -> Any:
    """A valid shapely polygon (or multipolygon) from a (P, 2) ring; a self-crossing outline is
    repaired with make_valid (its polygonal part kept)."""
    r = np.asarray(ring, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2 or len(r) < 3 or not np.isfinite(r).all():
        raise InputError(f"{what}: a ring needs (P >= 3, 2) finite coordinates, got {r.shape}")
    poly = shapely.Polygon(r)
    if not poly.is_valid:
        fixed = shapely.make_valid(poly)
        parts = [g for g in getattr(fixed, "geoms", [fixed]) if g.geom_type.endswith("Polygon")]
        poly = shapely.union_all(parts) if parts else shapely.Polygon()
    return poly


def ring_extent_at(ring: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Leftmost and rightmost ``u`` of a closed ring (P, 2) on horizontal lines ``v = levels``
    (L,): (L, 2) float64 m, NaN where a line misses the ring.

    Plain numpy rather than shapely line intersections: one vectorised pass over edges x levels.
    """
    r = np.asarray(ring, dtype=np.float64)
    if not np.array_equal(r[0], r[-1]):
        r = np.vstack([r, r[:1]])
    u0, v0, u1, v1 = r[:-1, 0], r[:-1, 1], r[1:, 0], r[1:, 1]
    lv = np.asarray(levels, dtype=np.float64)[:, None]
    lo, hi = np.minimum(v0, v1), np.maximum(v0, v1)
    hit = (lv >= lo) & (lv <= hi) & (hi > lo)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = u0 + (lv - v0) * (u1 - u0) / (v1 - v0)
    umin = np.where(hit, u, np.inf).min(axis=1)
    umax = np.where(hit, u, -np.inf).max(axis=1)
    out = np.column_stack([umin, umax])
    out[~np.isfinite(out)] = np.nan
    return out


def wall_levels(design_ring: np.ndarray, n: int = WALL_LEVELS) -> np.ndarray:
    """Heights ``v`` (L,) m over the straight part of the design's walls: where the design is
    within :data:`WALL_WIDTH_TOL_M` of its full width, less 5 % at each end of that band (the floor
    corners and the spring line)."""
    r = np.asarray(design_ring, dtype=np.float64)
    vmin, vmax = float(r[:, 1].min()), float(r[:, 1].max())
    probe = np.linspace(vmin, vmax, 8 * n + 1)[1:-1]
    ext = ring_extent_at(r, probe)
    width = ext[:, 1] - ext[:, 0]
    ok = np.isfinite(width)
    if not ok.any():
        return np.empty(0)
    straight = ok & (width >= np.nanmax(width) - WALL_WIDTH_TOL_M)
    lo, hi = float(probe[straight].min()), float(probe[straight].max())
    pad = 0.05 * (hi - lo)
    return np.linspace(lo + pad, hi - pad, n)


def compare_section(actual_ring: np.ndarray, design_ring: np.ndarray) -> dict[str, float]:
    """Areas (m2), deviation (%) and wall offsets (m) of one as-built ring against one design ring,
    both (P, 2) in section coordinates; keys as :class:`OverbreakRow`'s area/offset fields."""
    act = _polygon(actual_ring, "as-built section")
    des = _polygon(design_ring, "design section")
    a_d, a_a = float(des.area), float(act.area)
    over = float(shapely.difference(act, des).area)
    under = float(shapely.difference(des, act).area)
    levels = wall_levels(design_ring)
    left = right = math.nan
    if len(levels):
        de = ring_extent_at(design_ring, levels)
        ae = ring_extent_at(actual_ring, levels)
        with np.errstate(invalid="ignore"):
            dl, dr = de[:, 0] - ae[:, 0], ae[:, 1] - de[:, 1]
        if np.isfinite(dl).any():
            left = float(np.nanmean(dl))
        if np.isfinite(dr).any():
            right = float(np.nanmean(dr))
    return {
        "design_area_m2": a_d,
        "actual_area_m2": a_a,
        "overbreak_area_m2": over,
        "underbreak_area_m2": under,
        "deviation_pct": 100.0 * (a_a - a_d) / a_d if a_d > 0 else math.nan,
        "left_overbreak_m": left,
        "right_overbreak_m": right,
    }


def _cell_values(
    s: SectionLike, design_ring: np.ndarray, cell: tuple[float, float] | None
) -> dict[str, Any]:
    """The four ``cell_*`` areas (m2) and their first moments of one section: its part in its
    branch's plan cell (``cell_ring``, see :class:`muqi_graph.survey.sections.Section`) against
    the design ring cut to the same strip ``u_lo <= u <= u_hi`` (``cell``; None: uncut). A
    section without cell attributes counts whole when complete; NaN where not known."""
    nan = {f"cell_{n}_area_m2": math.nan for n in _CELL}
    ring = getattr(s, "cell_ring", None)
    c_area = float(getattr(s, "cell_area", math.nan))
    if ring is None:  # a plain section: the whole of it
        ring, c_area = (s.ring, 1.0) if s.complete else (np.zeros((0, 2)), math.nan)
    ring = np.asarray(ring, dtype=np.float64)
    if not math.isfinite(c_area):
        return nan
    lo, hi = cell if cell is not None else (-math.inf, math.inf)
    big = 1e6
    strip = shapely.box(max(lo, -big), -big, min(hi, big), big)
    des = shapely.intersection(_polygon(design_ring, "design section"), strip)
    act = _polygon(ring, "as-built section") if len(ring) >= 3 else shapely.Polygon()
    parts = {
        "design": des,
        "actual": act,
        "overbreak": shapely.difference(act, des),
        "underbreak": shapely.difference(des, act),
    }
    out: dict[str, Any] = {}
    moments = []
    for n, g in parts.items():
        a = float(g.area)
        out[f"cell_{n}_area_m2"] = a
        c = g.centroid if a > 0 else None
        moments.append((a * c.x, a * c.y) if c is not None else (0.0, 0.0))
    out["cell_moments"] = tuple(moments)
    return out


def overbreak_rows(
    sections: Sequence[SectionLike],
    rings: Mapping[int, np.ndarray],
    cells: np.ndarray | None = None,
) -> list[OverbreakRow]:
    """One :class:`OverbreakRow` per section whose station has a design ring, in the sections'
    order. ``rings`` maps station index -> (Q, 2) design ring (see :func:`design_rings`). An
    incomplete section (or one with fewer than 3 ring points) is kept as a row with
    ``complete=False`` and NaN for everything measured on the as-built. ``cells`` (K, 2)
    (``Stations.cell``) gives the ``cell_*`` areas, the sections' parts in their branch's cells,
    that :func:`overbreak_totals` integrates as the void volume does (each junction once)."""
    rows = []
    for s in sections:
        k = int(s.station)
        if k not in rings:
            continue
        ring = np.asarray(s.ring, dtype=np.float64)
        vals: dict[str, Any]
        if s.complete and len(ring) >= 3:
            vals = dict(compare_section(ring, np.asarray(rings[k])))
        else:  # an open or missing cut: nothing of the as-built can be measured
            vals = dict.fromkeys(_MEASURED, math.nan)
            vals["design_area_m2"] = float(_polygon(rings[k], "design section").area)
        cell = None if cells is None else (float(cells[k][0]), float(cells[k][1]))
        vals.update(_cell_values(s, np.asarray(rings[k]), cell))
        rows.append(
            OverbreakRow(
                station=k,
                drift=int(s.drift),
                chainage_m=float(s.chainage),
                complete=bool(s.complete),
                **vals,
            )
        )
    return rows


def integrate_along(
    drift: np.ndarray,
    chainage: np.ndarray,
    values: np.ndarray,
    branch_length_m: Mapping[int, float] | None = None,
) -> float:
    """Trapezoid integral of ``values`` (K,) over ``chainage`` (K,) m, drift by drift (``drift``
    (K,) ids); value x m (m2 -> m3): :func:`muqi_graph.survey.volumes.integrate_chainage`, the
    ends carried all the way to the drift's ends given by ``branch_length_m``."""
    from muqi_graph.survey.volumes import integrate_chainage

    return integrate_chainage(drift, chainage, values, branch_length_m)[0]


def branch_lengths(stations: StationsLike) -> dict[int, float] | None:
    """Drift id -> its length, m, from ``stations.branch_length_m`` (None where not known)."""
    bl = getattr(stations, "branch_length_m", None)
    if bl is None:
        return None
    return {int(d): float(x) for d, x in zip(np.asarray(stations.drift), np.asarray(bl))}


def overbreak_totals(
    rows: Sequence[OverbreakRow],
    branch_length_m: Mapping[int, float] | None = None,
    stations: Any = None,
) -> OverbreakTotals:
    """Volumes of the rows' cell areas (``cell_*``: each section's part in its branch's cell, so
    that a junction counts once) integrated over chainage as the void volume is: with
    ``stations`` (the :class:`~muqi_graph.survey.centreline.Stations` the rows were cut at) by
    :func:`muqi_graph.survey.volumes.slab_integral` (the fanning of the planes at bends taken
    in), else by the trapezoid rule (:func:`integrate_along`); rows without a cell area are
    bridged by their neighbours, and the end rows carried to the drift ends (``branch_length_m``,
    see :func:`branch_lengths`; or the stations' own). The wall offsets are the mean and median
    over the complete rows.

    Raises:
        EstimationError: no section with a cell area, so nothing can be integrated.
    """
    from muqi_graph.survey.volumes import slab_integral

    good = [r for r in rows if math.isfinite(r.cell_actual_area_m2)]
    if not good:
        raise EstimationError("overbreak: no complete as-built section matched a design section")
    full = [r for r in rows if r.complete and math.isfinite(r.actual_area_m2)]
    drift = np.array([r.drift for r in good])
    ch = np.array([r.chainage_m for r in good])
    st_idx = np.array([r.station for r in good], dtype=np.int64)

    def vol(i: int, name: str) -> float:
        vals = np.array([getattr(r, f"cell_{name}_area_m2") for r in good], dtype=np.float64)
        if stations is None:
            return integrate_along(drift, ch, vals, branch_length_m)
        m = np.array(
            [r.cell_moments[i] if r.cell_moments else (0.0, 0.0) for r in good], dtype=np.float64
        ).reshape(-1, 2)
        return slab_integral(stations, st_idx, vals, m[:, 0], m[:, 1])[0]

    design, actual = vol(0, "design"), vol(1, "actual")
    left = np.array([r.left_overbreak_m for r in full])
    right = np.array([r.right_overbreak_m for r in full])

    def stat(f: Any, x: np.ndarray) -> float:
        return float(f(x)) if np.isfinite(x).any() else math.nan

    return OverbreakTotals(
        design_m3=design,
        actual_m3=actual,
        overbreak_m3=vol(2, "overbreak"),
        underbreak_m3=vol(3, "underbreak"),
        deviation_pct=100.0 * (actual - design) / design if design > 0 else math.nan,
        left_mean_overbreak_m=stat(np.nanmean, left),
        right_mean_overbreak_m=stat(np.nanmean, right),
        # the median: sections at junctions open into the side drift and inflate the mean
        left_median_overbreak_m=stat(np.nanmedian, left),
        right_median_overbreak_m=stat(np.nanmedian, right),
        length_m=integrate_along(drift, ch, np.ones(len(good)), branch_length_m),
        sections=len(rows),
        incomplete_sections=len(rows) - len(full),
    )


def signed_distance_cloud(
    points: np.ndarray,
    design: Design | Mapping[int, np.ndarray],
    stations: StationsLike,
    max_along_m: float | None = None,
) -> np.ndarray:
    """Signed distance (N,) float64 m of world points (N, 3) to the design surface: positive
    outside the design (overbreak), negative inside (underbreak, or the open drive).

    Each point is measured in the section of its nearest station (the smallest along-tangent
    offset among the four nearest station origins), as the distance from its (u, v) to that
    station's design ring: for a drive that is straight between stations this is the 3D distance
    to the design surface. NaN for a point further than ``max_along_m`` along the tangent from
    every station (default: the largest station spacing) or whose station has no design ring.
    ``design``: a :class:`Design`, or the rings :func:`design_rings` made of it at ``stations``.
    """
    if isinstance(design, Design):
        design = design_rings(design, stations)  # type: ignore[arg-type]
    rings: Mapping[int, np.ndarray] = design
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    origin = np.asarray(stations.origin, dtype=np.float64)
    out = np.full(len(p), np.nan)
    if len(p) == 0 or len(origin) == 0:
        return out
    if max_along_m is None:
        gaps = np.linalg.norm(np.diff(origin, axis=0), axis=1)
        max_along_m = float(gaps.max()) if len(gaps) else 1.0
    kk = min(4, len(origin))
    _, cand = cKDTree(origin).query(p, k=kk)
    cand = np.asarray(cand).reshape(len(p), kk)
    tangent = np.asarray(stations.tangent, dtype=np.float64)
    along = np.einsum("nkj,nkj->nk", p[:, None, :] - origin[cand], tangent[cand])
    best = np.argmin(np.abs(along), axis=1)
    k = cand[np.arange(len(p)), best]
    keep = np.abs(along[np.arange(len(p)), best]) <= max_along_m
    rel = p - origin[k]
    u = np.einsum("nj,nj->n", rel, np.asarray(stations.right, dtype=np.float64)[k])
    v = np.einsum("nj,nj->n", rel, np.asarray(stations.up, dtype=np.float64)[k])
    for st in np.unique(k[keep]):
        ring = rings.get(int(st))
        if ring is None:
            continue
        sel = np.flatnonzero(keep & (k == st))
        poly = _polygon(ring, f"design section at station {st}")
        pts = shapely.points(u[sel], v[sel])
        dist = shapely.distance(poly.boundary, pts)
        inside = shapely.contains_xy(poly, u[sel], v[sel])
        out[sel] = np.where(inside, -dist, dist)
    return out


def distance_colours(sd: np.ndarray, scale_m: float = 0.3) -> np.ndarray:
    """RGB (N, 3) uint8 for signed distances (N,) m: blue at ``-scale_m`` (underbreak) through
    white at 0 to red at ``+scale_m`` (overbreak); grey for NaN."""
    t = np.clip(np.asarray(sd, dtype=np.float64) / scale_m, -1.0, 1.0)
    rgb = np.empty((len(t), 3))
    pos = np.nan_to_num(np.clip(t, 0.0, 1.0))
    neg = np.nan_to_num(np.clip(-t, 0.0, 1.0))
    rgb[:, 0] = 1.0 - neg
    rgb[:, 1] = 1.0 - pos - neg
    rgb[:, 2] = 1.0 - pos
    out = np.round(255.0 * rgb).astype(np.uint8)
    out[np.isnan(t)] = 128
    return out


_SIGNED_CLOUD_DTYPE = np.dtype(
    [
        ("x", "<f8"),
        ("y", "<f8"),
        ("z", "<f8"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("distance", "<f4"),
    ]
)


def write_signed_cloud_ply(
    path: str | Path, points: np.ndarray, sd: np.ndarray, scale_m: float = 0.3
) -> None:
    """Binary little-endian PLY of points (N, 3) float64 m with uchar red/green/blue from
    :func:`distance_colours` and a float32 ``distance`` scalar field (m; NaN where unknown).

    Written here because ``recon.export.write_cloud_ply`` takes no colours and trimesh's PLY
    export stores float32 coordinates (up to 0.18 m error at mine grid coordinates)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    a = np.zeros(len(p), dtype=_SIGNED_CLOUD_DTYPE)
    a["x"], a["y"], a["z"] = p.T
    rgb = distance_colours(sd, scale_m)
    a["red"], a["green"], a["blue"] = rgb.T
    a["distance"] = np.asarray(sd, dtype=np.float32)
    types = {"<f8": "double", "u1": "uchar", "<f4": "float", "|u1": "uchar"}
    head = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment signed distance to the design, m; colour -{scale_m} blue .. +{scale_m} red",
        f"element vertex {len(p)}",
    ]
    head += [
        f"property {types[_SIGNED_CLOUD_DTYPE[n].str]} {n}" for n in _SIGNED_CLOUD_DTYPE.names or ()
    ]
    head.append("end_header")
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(head) + "\n").encode("ascii"))
        f.write(a.tobytes())


def read_signed_cloud_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float64 m and signed distances (N,) float64 m (NaN where unknown) of a cloud
    written by :func:`write_signed_cloud_ply` (that writer's layout only: open3d's reader drops
    the ``distance`` field, and no PLY library with custom fields is a dependency).

    Raises:
        InputError: the file is missing, or not such a PLY (header, properties or size).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the signed cloud: {exc.strerror}") from None
    end = raw.find(b"end_header\n")
    head = raw[: max(end, 0)].decode("ascii", "replace").splitlines()
    props = [ln.split()[-1] for ln in head if ln.startswith("property ")]
    count = [ln.split()[-1] for ln in head if ln.startswith("element vertex ")]
    if (
        end < 0
        or "format binary_little_endian 1.0" not in head
        or props != list(_SIGNED_CLOUD_DTYPE.names or ())
        or len(count) != 1
        or not count[0].isdigit()
    ):
        raise InputError(f"{path}: not a signed-distance cloud of muqi survey overbreak")
    n = int(count[0])
    body = raw[end + len(b"end_header\n") :]
    if len(body) != n * _SIGNED_CLOUD_DTYPE.itemsize:
        raise InputError(f"{path}: {n} points in the header, {len(body)} bytes after it")
    a = np.frombuffer(body, dtype=_SIGNED_CLOUD_DTYPE, count=n)
    pts = np.column_stack([a["x"], a["y"], a["z"]]).astype(np.float64)
    return pts, a["distance"].astype(np.float64)


CSV_FIELDS = tuple(f.name for f in fields(OverbreakRow) if f.metadata.get("csv", True))
_MEASURED = CSV_FIELDS[3 : CSV_FIELDS.index("complete")]
_CELL = ("design", "actual", "overbreak", "underbreak")


def _cell(v: Any) -> Any:
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return f"{v:.4f}" if math.isfinite(v) else ""
    return v


def write_overbreak_csv(path: str | Path, rows: Sequence[OverbreakRow]) -> None:
    """One line per row (:data:`CSV_FIELDS`; areas m2, offsets m, 4 decimals, an empty cell where
    not measured, ``complete`` 1/0), atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for r in rows:
            w.writerow([_cell(v) for v in (getattr(r, n) for n in CSV_FIELDS)])


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_overbreak_json(
    path: str | Path, totals: OverbreakTotals, extra: Mapping[str, Any] | None = None
) -> None:
    """The totals (and ``extra`` keys, e.g. the design's source) as JSON, atomically; NaN is
    written as null."""
    doc = {k: _json_safe(v) for k, v in asdict(totals).items()}
    doc.update(extra or {})
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


__all__ = [
    "CSV_FIELDS",
    "OverbreakRow",
    "OverbreakTotals",
    "compare_section",
    "distance_colours",
    "branch_lengths",
    "integrate_along",
    "overbreak_rows",
    "overbreak_totals",
    "ring_extent_at",
    "signed_distance_cloud",
    "wall_levels",
    "write_overbreak_csv",
    "write_overbreak_json",
    "write_signed_cloud_ply",
]
