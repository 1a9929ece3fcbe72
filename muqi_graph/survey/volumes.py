"""Void volumes: integrated from the sections along the centreline, and of the closed mesh.

The sections give the void branch by branch: each section's part in its branch's plan cell (the
plan split between branches by nearest centreline, so that a junction is counted once) swept
along the branch with the planes' fanning at bends taken into account (:func:`slab_integral`);
the mesh volume is that of the closed void. Their difference is reported so a surveyor sees when
the mesh is not a clean closed void (mXrap treats > 5 % as suspect;
``/work/shared/docs/survey.md`` §4).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from muqi_graph.survey.centreline import Stations
    from muqi_graph.survey.sections import Section


@dataclass
class VolumeBySections:
    """Volume integrated from sections.

    Attributes:
        volume_m3: sum over branches of the slab integral of the sections' parts in their branch
            cells (see :func:`volume_by_sections`), m^3.
        length_m: centreline length the volume covers, m (with the carried end stubs).
        n_sections: sections used (their cell part known).
        n_skipped: sections whose cell part could not be had, bridged by their neighbours.
    """

    volume_m3: float
    length_m: float
    n_sections: int
    n_skipped: int


def integrate_chainage(
    drift: np.ndarray,
    chainage: np.ndarray,
    values: np.ndarray,
    branch_length_m: Mapping[int, float] | None = None,
    end_share: Mapping[int, tuple[float, float]] | None = None,
) -> tuple[float, float]:
    """(integral of ``values`` (K,) over ``chainage`` (K,) m, length integrated m), branch by
    branch (``drift`` (K,) ids), by the trapezoid rule: value x m (m2 -> m3).

    NaN values are skipped and the trapezoid spans their finite neighbours. Where
    ``branch_length_m`` gives a branch's length, its first and last finite values are carried
    (constant) towards chainage 0 and the branch's end, over ``end_share`` (start, end) of the way
    (default all of it).
    """
    d = np.asarray(drift)
    c = np.asarray(chainage, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    lengths = branch_length_m or {}
    shares = end_share or {}
    total = span = 0.0
    for did in np.unique(d):
        idx = np.flatnonzero((d == did) & np.isfinite(v))
        if len(idx) == 0:
            continue
        idx = idx[np.argsort(c[idx], kind="stable")]
        ci, vi = c[idx], v[idx]
        total += float(np.sum(0.5 * (vi[1:] + vi[:-1]) * np.diff(ci)))
        span += float(ci[-1] - ci[0])
        end = lengths.get(int(did))
        if end is not None:
            s0, s1 = shares.get(int(did), (1.0, 1.0))
            g0, g1 = s0 * max(ci[0], 0.0), s1 * max(end - ci[-1], 0.0)
            total += float(vi[0] * g0 + vi[-1] * g1)
            span += g0 + g1
    return float(total), float(span)


def ring_moments(ring: np.ndarray) -> tuple[float, float, float]:
    """(area m2, first moments about u = 0 and v = 0, m3) of a closed ring (P, 2) in section
    coordinates (``int u dA``, ``int v dA``; orientation-free); zeros for fewer than 3 points."""
    r = np.asarray(ring, dtype=np.float64)
    if len(r) < 3:
        return 0.0, 0.0, 0.0
    x, y = r[:, 0], r[:, 1]
    x2, y2 = np.roll(x, -1), np.roll(y, -1)
    c = x * y2 - x2 * y
    a = 0.5 * float(c.sum())
    sign = 1.0 if a >= 0 else -1.0
    return (
        abs(a),
        sign * float(((x + x2) * c).sum()) / 6.0,
        sign * float(((y + y2) * c).sum()) / 6.0,
    )


def slab_integral(
    stations: Stations,
    station: np.ndarray,
    area: np.ndarray,
    moment_u: np.ndarray | None = None,
    moment_v: np.ndarray | None = None,
) -> tuple[float, float]:
    """(volume m3, length m) swept by sections along their branches, ends carried to the ends.

    Between two consecutive sections of a branch (stations i < j; others with NaN area are
    skipped and bridged) the slab is the mean over the two sections of each area element times
    its distance, square to the plane, to the other plane: for an element at (u, v) on plane i
    that is ``(o_j - o_i - u r_i - v up_i) . t_j``, times ``a / sin(a)`` for the angle ``a``
    between the planes (exact for a sweep of constant curvature). Integrated over the section
    this takes the area and its first moments (:func:`ring_moments`): on a straight drift it is
    the trapezoid rule; where the drift bends, the planes fan out and the outer side of the
    section sweeps more than the inner (Pappus; on the built-in mine's true mesh the trapezoid
    rule on the same cell parts came out +2.25 %, mostly at the bends and the junctions' curved
    centrelines). Without moments, the trapezoid rule. Where
    ``stations.branch_length_m`` is known, the first and last sections are carried (constant
    area) to the branch's start and end (with ``Centreline.stations(ends=True)`` there is a
    section at each end, so only a missing one leaves a stub).

    Args:
        stations: the stations the sections were cut at.
        station: (K,) int indices into ``stations``.
        area: (K,) m2 (NaN: skipped).
        moment_u: (K,) m3, ``int u dA`` of each section, or None (zeros).
        moment_v: (K,) m3, ``int v dA``, or None (zeros).
    """
    k = np.asarray(station, dtype=np.int64)
    a = np.asarray(area, dtype=np.float64)
    mu = np.zeros(len(k)) if moment_u is None else np.asarray(moment_u, dtype=np.float64)
    mv = np.zeros(len(k)) if moment_v is None else np.asarray(moment_v, dtype=np.float64)
    ok = np.isfinite(a)
    k, a, mu, mv = k[ok], a[ok], mu[ok], mv[ok]
    drift, chain = stations.drift[k], stations.chainage[k]
    total = span = 0.0
    for did in np.unique(drift):
        idx = np.flatnonzero(drift == did)
        idx = idx[np.argsort(chain[idx], kind="stable")]
        for p, q in zip(idx[:-1], idx[1:]):
            i, j = k[p], k[q]
            do = stations.origin[j] - stations.origin[i]
            ti, tj = stations.tangent[i], stations.tangent[j]
            fwd = (
                a[p] * (do @ tj) - mu[p] * (stations.right[i] @ tj) - mv[p] * (stations.up[i] @ tj)
            )
            back = (
                a[q] * (do @ ti) + mu[q] * (stations.right[j] @ ti) + mv[q] * (stations.up[j] @ ti)
            )
            # exact for a sweep of constant curvature: the two planes' angle over its sine
            ang = float(np.arccos(np.clip(ti @ tj, -1.0, 1.0)))
            total += 0.5 * float(fwd + back) * (ang / np.sin(ang) if ang > 1e-6 else 1.0)
        span += float(chain[idx[-1]] - chain[idx[0]])
        if stations.branch_length_m is not None:
            end = float(stations.branch_length_m[k[idx[0]]])
            g0, g1 = max(float(chain[idx[0]]), 0.0), max(end - float(chain[idx[-1]]), 0.0)
            total += float(a[idx[0]] * g0 + a[idx[-1]] * g1)
            span += g0 + g1
    return float(total), float(span)


def volume_by_sections(sections: list[Section], stations: Stations) -> VolumeBySections:
    """The void volume from sections: each section's part in its branch's plan cell
    (``Section.cell_ring``, ``cell_area``: the plan split between branches by nearest
    centreline, so that a junction's void is counted once, by the branches meeting there, each
    its own share) integrated over its branch by :func:`slab_integral` (sections whose cell part
    is unknown are bridged by their neighbours; the end sections carried to the branch ends).

    On the built-in mine's true (closed) mesh, with the mesh's own centreline, against its closed
    volume: +0.05 % with stations every 1 m (+0.27 % with 0.25 m within 3 m of each branch end,
    ``end_step_m``: the 4 rounded dead ends, whose last section is carried to the face, count
    about +0.2 %). The trapezoid rule on the whole sections
    with a junction's stub carried half way gave -0.06 % there and +0.93 % on a reconstructed
    mesh's centreline (docs/survey.md).
    """
    ok = [s for s in sections if np.isfinite(s.cell_area)]
    mom = np.array([ring_moments(s.cell_ring) for s in ok]).reshape(-1, 3)
    vol, length = slab_integral(
        stations,
        np.array([s.station for s in ok], dtype=np.int64),
        np.array([s.cell_area for s in ok], dtype=np.float64),
        mom[:, 1],
        mom[:, 2],
    )
    return VolumeBySections(
        volume_m3=float(vol),
        length_m=length,
        n_sections=len(ok),
        n_skipped=len(sections) - len(ok),
    )


def closed_mesh_volume(V: np.ndarray, F: np.ndarray) -> float | None:
    """Enclosed volume of a closed triangle mesh, m^3, or None when it is not closed.

    trimesh's ``volume`` returns a number for an open mesh too (``/work/shared/docs/survey.md``
    §3), so the mesh must first be watertight (every edge shared by exactly two triangles, after
    merging coincident vertices) and consistently wound. The sign (normals in or out) is dropped.
    """
    import trimesh

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) == 0:
        return None
    m = trimesh.Trimesh(V, F, process=True)
    if not (m.is_watertight and m.is_winding_consistent):
        return None
    return abs(float(m.volume))


def void_volumes(
    V: np.ndarray, F: np.ndarray, sections: list[Section], stations: Stations
) -> dict[str, Any]:
    """Both volumes side by side.

    Returns:
        dict: ``sections_m3``, ``mesh_m3`` (None when the mesh is not closed), ``difference_m3``
        and ``difference_pct`` (sections minus mesh, % of the mesh; None without a mesh volume),
        ``length_m``, ``n_sections``, ``n_skipped``.
    """
    vs = volume_by_sections(sections, stations)
    mv = closed_mesh_volume(V, F)
    diff = None if mv is None else vs.volume_m3 - mv
    pct = None if (mv is None or mv == 0 or diff is None) else 100.0 * diff / mv
    return {
        "sections_m3": vs.volume_m3,
        "mesh_m3": mv,
        "difference_m3": diff,
        "difference_pct": pct,
        "length_m": vs.length_m,
        "n_sections": vs.n_sections,
        "n_skipped": vs.n_skipped,
    }
