"""Void volumes: integrated from the sections along the centreline, and of the closed mesh.

The two differ by design: the sections integrate area over chainage per branch (junction
overlaps counted in each branch, face stubs beyond the last complete section carried at that
section's area), the mesh volume is that of the closed void. Their difference is reported so a
surveyor sees when the mesh is not a clean closed void (mXrap treats > 5 % as suspect;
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


JUNCTION_SHARE = 0.5  # share of the stub to a junction that a branch's end section carries


@dataclass
class VolumeBySections:
    """Volume integrated from sections.

    Attributes:
        volume_m3: sum over branches of the trapezoid integral of area over chainage, m^3.
        length_m: centreline length the volume covers, m (with the carried end stubs).
        n_sections: complete sections used.
        n_skipped: incomplete sections, bridged by their complete neighbours.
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
    return total, span


def volume_by_sections(sections: list[Section], stations: Stations) -> VolumeBySections:
    """Integrate section area over chainage per branch (:func:`integrate_chainage`).

    Incomplete sections are skipped; the trapezoid then spans their complete neighbours. Where
    ``stations.branch_length_m`` is known, the first and last complete sections of a branch are
    carried (constant area) out to the ends of the branch: all the way at a dead end (so a
    prismatic drift comes out exact), half way at a junction (``stations.at_junction``), where
    the other drifts meeting there carry the rest. The half is a heuristic: on the built-in mine
    (4 junctions) full carrying gave +8.9 % against the closed mesh, none -9.0 %, half -0.1 %.
    """
    ok = [s for s in sections if s.complete and np.isfinite(s.area)]
    blen: dict[int, float] = {}
    share: dict[int, tuple[float, float]] = {}
    if stations.branch_length_m is not None:
        for d, length in zip(stations.drift.tolist(), stations.branch_length_m.tolist()):
            blen[int(d)] = float(length)
    if stations.at_junction is not None:
        for d, (j0, j1) in zip(stations.drift.tolist(), stations.at_junction.tolist()):
            share[int(d)] = (JUNCTION_SHARE if j0 else 1.0, JUNCTION_SHARE if j1 else 1.0)
    vol, length = integrate_chainage(
        np.array([s.drift for s in ok], dtype=np.int64),
        np.array([s.chainage for s in ok], dtype=np.float64),
        np.array([s.area for s in ok], dtype=np.float64),
        blen,
        share,
    )
    return VolumeBySections(
        volume_m3=vol,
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
