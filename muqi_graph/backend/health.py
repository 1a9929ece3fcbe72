"""Degraded segments of a mission, found from the data alone (no ground truth, no fault log).

Written to ``metrics.json`` as ``health``: each segment has a kind, its time span (s from the
bag's start, as every time of the offline side) and what was seen.

* ``scan_gap``: consecutive scans further apart than ``SCAN_GAP_PERIODS`` median periods (and
  ``SCAN_GAP_MIN_S``): the lidar was silent.
* ``tilt_stall``: the published tilt held still for longer than ``STALL_STEP_INTERVALS`` median
  step intervals (and ``STALL_MIN_S``) on a mount that otherwise nods: the motor did not step.
  A motor that misses steps while its driver publishes the commanded angle cannot be seen here.
* ``odometry_disagreement``: between two consecutive sweeps, wheel odometry and KISS-ICP differ
  by more than ``DISAGREE_M`` + ``DISAGREE_PER_M`` x distance, or ``DISAGREE_DEG``: wheel slip,
  a kidnapped robot, or a registration that went wrong. Given the pair's registration normal
  matrix, only the translation directions the two sweeps constrain well count: along a
  featureless drift KISS-ICP slides and cannot tell slipping wheels from its own slide (the
  disagreements measured with and without slip: docs/hardening.md, "Figures behind the code").
* ``tilt_rereferenced``: the tilt driver found missed steps when the mount passed its home switch
  (a ``tilt_rereferenced`` event): the published tilt was wrong since the previous pass of 0 deg.
* ``kiss_unused``: a sweep KISS-ICP could not register (too few points); wheel odometry bridges.

:func:`doubtful_sweeps`: the sweeps of a disagreeing pair or under a tilt fault; loops touching
them are refused (their points are deskewed by slipping wheels or placed with a wrong tilt).

:func:`distrusted_odometry` uses the disagreements for the graph: in a disagreeing sweep pair one
of the two sources is wrong, and the graph loosens that one's factor (``graph.distrust_factor``):
the KISS-ICP increment when a tilt fault overlaps the pair (its sweeps are distorted); the
wheels when the registration is well constrained along the direction of the disagreement (slip,
a kidnap: the scan matcher saw the motion the wheels did not); neither when the registration is
weak along it (a featureless drift: the KISS-ICP factor is already loose there, and its heading
and lateral position are still good).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from muqi_graph.geometry import invert

SCAN_GAP_PERIODS = 3.0
SCAN_GAP_MIN_S = 0.3
STALL_STEP_INTERVALS = 10.0
STALL_MIN_S = 1.0
DISAGREE_M = 0.05
DISAGREE_PER_M = 0.02
DISAGREE_DEG = 3.0


@dataclass
class Segment:
    """A degraded stretch of the mission: ``t0``..``t1`` s from the bag's start."""

    kind: str
    t0: float
    t1: float
    detail: str


def scan_gaps(t: np.ndarray) -> list[Segment]:
    """Gaps in the scan stamps ``t`` (K,) s."""
    if len(t) < 3:
        return []
    d = np.diff(t)
    limit = max(SCAN_GAP_PERIODS * float(np.median(d)), SCAN_GAP_MIN_S)
    return [
        Segment("scan_gap", float(t[i]), float(t[i + 1]), f"no scan for {d[i]:.2f} s")
        for i in np.flatnonzero(d > limit)
    ]


def tilt_stalls(t: np.ndarray, angle: np.ndarray) -> list[Segment]:
    """Holds of the published tilt (``t`` (L,) s, ``angle`` (L,) rad) far longer than a step."""
    if len(t) < 3:
        return []
    change = np.flatnonzero(np.diff(angle) != 0) + 1  # indices where a new angle starts
    if len(change) < 3:  # the mount does not nod: nothing to stall
        return []
    starts = np.r_[0, change]
    ends = np.r_[change, len(t) - 1]
    hold = t[ends] - t[starts]
    step = float(np.median(np.diff(t[change])))
    limit = max(STALL_STEP_INTERVALS * step, STALL_MIN_S)
    return [
        Segment(
            "tilt_stall",
            float(t[s]),
            float(t[e]),
            f"tilt held at {np.degrees(angle[s]):.1f} deg for {h:.2f} s (steps every {step:.3f} s)",
        )
        for s, e, h in zip(starts, ends, hold)
        if h > limit
    ]


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def disagreeing_pairs(
    wheel: list[np.ndarray],
    kiss: list[np.ndarray],
    kiss_used: list[bool],
    hessians: list[np.ndarray] | None = None,
) -> list[tuple[int, np.ndarray, float, float]]:
    """Consecutive sweep pairs ``k`` whose wheel and KISS-ICP motions disagree: (k, translation
    difference (3,) m in sweep k's frame, distance driven m, yaw difference deg).

    ``hessians``: the pairs' point-to-plane normal matrices (6, 6, :mod:`constraint`); with them
    only the part of the difference along well-constrained translation directions is tested
    (module docstring)."""
    from muqi_graph.backend.constraint import WELL_CONSTRAINED, marginal_eigen

    out = []
    for k in range(len(wheel) - 1):
        if not (kiss_used[k] and kiss_used[k + 1]):
            continue
        Tw = invert(wheel[k]) @ wheel[k + 1]
        Tk = invert(kiss[k]) @ kiss[k + 1]
        dist = float(np.linalg.norm(Tk[:3, 3]))
        diff = Tw[:3, 3] - Tk[:3, 3]
        tested = diff
        if hessians is not None and np.any(hessians[k]):
            wt, vt, _wr, _vr = marginal_eigen(hessians[k])
            known = vt[:, wt >= WELL_CONSTRAINED]
            tested = known @ (known.T @ diff)
        dt = float(np.linalg.norm(tested))
        dyaw = abs(float(np.degrees(np.angle(np.exp(1j * (_yaw(Tw) - _yaw(Tk)))))))
        if dt > DISAGREE_M + DISAGREE_PER_M * dist or dyaw > DISAGREE_DEG:
            out.append((k, diff, dist, dyaw))
    return out


def odometry_disagreement(
    t_ref: np.ndarray,
    wheel: list[np.ndarray],
    kiss: list[np.ndarray],
    kiss_used: list[bool],
    hessians: list[np.ndarray] | None = None,
) -> list[Segment]:
    """Sweep-to-sweep motions (``(4, 4)`` ``T_odom_base`` at ``t_ref`` (S,) s) that disagree
    (:func:`disagreeing_pairs`)."""
    return [
        Segment(
            "odometry_disagreement",
            float(t_ref[k]),
            float(t_ref[k + 1]),
            f"wheels and KISS-ICP differ by {np.linalg.norm(diff):.2f} m, {dyaw:.1f} deg over "
            f"{dist:.2f} m",
        )
        for k, diff, dist, dyaw in disagreeing_pairs(wheel, kiss, kiss_used, hessians)
    ]


def tilt_rereferences(mission: Any) -> list[Segment]:
    """The driver's ``tilt_rereferenced`` events, each back to the previous pass of 0 deg."""
    out: list[Segment] = []
    t, a = np.asarray(mission.tilt_t, dtype=np.float64), np.asarray(mission.tilt, dtype=np.float64)
    for ev in mission.events:
        if ev.get("kind") != "tilt_rereferenced" or not isinstance(ev.get("t"), (int, float)):
            continue
        te = float(ev["t"])
        before = (t < te - 1e-6) & (np.abs(a) < 1e-6)  # published 0 deg before the event
        zeros = t[before]
        passes = zeros[np.r_[True, np.diff(zeros) > 1.0]] if len(zeros) else zeros  # one per pass
        t0 = float(passes[-1]) if len(passes) else 0.0
        out.append(
            Segment(
                "tilt_rereferenced", t0, te, f"{ev.get('steps')} steps corrected at the home switch"
            )
        )
    return out


TILT_FAULTS = ("tilt_stall", "tilt_rereferenced")  # segment kinds whose sweeps are distorted


def distrusted_odometry(
    mission: Any,
    sweeps: list[Any],
    wheel: list[np.ndarray],
    kiss: list[np.ndarray],
    kiss_used: list[bool],
    hessians: list[np.ndarray] | None,
    segments: list[Segment] | None = None,
) -> tuple[set[int], set[int]]:
    """(wheel pairs, KISS-ICP pairs) whose factors the graph should loosen (module docstring).

    ``segments``: the mission's :func:`degraded_segments` when already found (else its tilt
    faults are found here).
    """
    from muqi_graph.backend.constraint import WELL_CONSTRAINED, marginal_eigen

    t_ref = np.array([s.t_ref for s in sweeps])
    if segments is None:
        segments = tilt_stalls(mission.tilt_t, mission.tilt) + tilt_rereferences(mission)
    tilt_faults = [s for s in segments if s.kind in TILT_FAULTS]
    bad_wheel, bad_kiss = set(), set()
    for k, diff, _dist, _dyaw in disagreeing_pairs(wheel, kiss, kiss_used, hessians):
        t0, t1 = float(t_ref[k]) - 0.5 * float(t_ref[k + 1] - t_ref[k]), float(t_ref[k + 1])
        if any(s.t0 <= t1 and t0 <= s.t1 for s in tilt_faults):
            bad_kiss.add(k)
            continue
        weak = False
        if hessians is not None and np.linalg.norm(diff) > 0:
            wt, vt, _wr, _vr = marginal_eigen(hessians[k])
            u = diff / np.linalg.norm(diff)
            weak = float(u @ vt @ np.diag(wt) @ vt.T @ u) < WELL_CONSTRAINED
        if not weak:
            bad_wheel.add(k)
    return bad_wheel, bad_kiss


DOUBTFUL_KINDS = (
    "odometry_disagreement",
    "tilt_stall",
    "tilt_rereferenced",
)  # their sweeps' points are in doubt


def doubtful_sweeps(sweeps: list[Any], segments: list[Segment]) -> set[int]:
    """Indices of the sweeps whose time span ``[t_start, t_end]`` overlaps a segment of
    ``DOUBTFUL_KINDS``: deskewed by wheels that disagree with the scan matcher (slip, a kidnap) or
    placed with a tilt
    that stalled, lagged or was re-referenced. Loops touching them are refused
    (``loops.judge_loops``): a distorted sweep registers to a wrong loop with a good fit."""
    bad = [s for s in segments if s.kind in DOUBTFUL_KINDS]
    return {
        k
        for k, sw in enumerate(sweeps)
        if any(s.t0 <= sw.t_end and sw.t_start <= s.t1 for s in bad)
    }


def degraded_segments(
    mission: Any,
    sweeps: list[Any],
    wheel: list[np.ndarray],
    kiss: list[np.ndarray],
    kiss_used: list[bool],
    hessians: list[np.ndarray] | None = None,
) -> list[Segment]:
    """Every degraded segment the data shows, in time order (``hessians``: see
    :func:`disagreeing_pairs`)."""
    t_ref = np.array([s.t_ref for s in sweeps])
    segs = (
        scan_gaps(mission.scans.t)
        + tilt_stalls(mission.tilt_t, mission.tilt)
        + tilt_rereferences(mission)
    )
    segs += odometry_disagreement(t_ref, wheel, kiss, kiss_used, hessians)
    segs += [
        Segment("kiss_unused", float(t_ref[k]), float(t_ref[k]), "sweep not registered by KISS-ICP")
        for k, used in enumerate(kiss_used)
        if not used
    ]
    segs.sort(key=lambda s: (s.t0, s.kind))
    return segs


def health_report(segs: list[Segment]) -> dict[str, Any]:
    """The ``health`` section of metrics.json from :func:`degraded_segments`: the segments and
    counts."""
    counts: dict[str, int] = {}
    for s in segs:
        counts[s.kind] = counts.get(s.kind, 0) + 1
    return {"degraded": bool(segs), "counts": counts, "segments": [asdict(s) for s in segs]}


def assess_health(
    mission: Any,
    sweeps: list[Any],
    wheel: list[np.ndarray],
    kiss: list[np.ndarray],
    kiss_used: list[bool],
) -> dict[str, Any]:
    """The ``health`` section of metrics.json: degraded segments in time order, and counts."""
    return health_report(degraded_segments(mission, sweeps, wheel, kiss, kiss_used))
