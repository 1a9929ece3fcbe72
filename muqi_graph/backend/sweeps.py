"""Sweeps: the 3D frames of the offline pipeline, assembled beam by beam.

A sweep is one half-nod of the mount (between two reversals of the tilt) or, without nodding, a
fixed duration. Its points are placed per beam with the odometry pose and the tilt at that beam's
time (our motion compensation from measured odometry), then expressed in ``base_link`` at the
sweep's reference time ``t_ref`` (the middle of the sweep), with per-point times relative to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.backend.beams import interpolate_poses, place_beams
from muqi_graph.backend.ingest import MissionData, PoseStream
from muqi_graph.config import SweepConfig
from muqi_graph.geometry import invert


@dataclass
class Sweep:
    """One 3D sweep.

    Attributes:
        index: position in the mission's list of sweeps.
        t_ref: reference time, s from the bag start (the sweep's frame is base_link at t_ref).
        t_start, t_end: first and last beam times, s.
        scans: (first, last + 1) indices of the scans it is made of.
        points: (N, 3) float64, base_link at t_ref, m.
        origins: (N, 3) float64, laser position of each beam, same frame, m.
        times: (N,) float64, beam time - t_ref, s.
        T_odom_ref: (4, 4) odometry pose of base_link at t_ref.
    """

    index: int
    t_ref: float
    t_start: float
    t_end: float
    scans: tuple[int, int]
    points: np.ndarray
    origins: np.ndarray
    times: np.ndarray
    T_odom_ref: np.ndarray


@dataclass
class SweepReport:
    """What assembly did: mode, count, skipped sweeps (too few points) and their time spans."""

    mode: str
    sweeps: int
    skipped: list[tuple[float, float, int]]  # (t_start, t_end, points)


def tilt_reversals(tilt_t: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Times (s) where the tilt changes direction (the ends of half-nods)."""
    if len(tilt) < 3:
        return np.zeros(0)
    d = np.diff(tilt)
    moving = np.nonzero(np.abs(d) > 1e-9)[0]
    if len(moving) < 2:
        return np.zeros(0)
    sign = np.sign(d[moving])
    flips = np.nonzero(sign[1:] != sign[:-1])[0]
    # the reversal is at the sample where the last step of the old direction landed
    return tilt_t[moving[flips] + 1]


def split_scans(scan_t: np.ndarray, scan_time: float, tilt_t: np.ndarray, tilt: np.ndarray,
                cfg: SweepConfig) -> tuple[str, list[tuple[int, int]]]:
    """Group consecutive scans into sweeps; returns (mode, [(first, last + 1), ...])."""
    reversals = tilt_reversals(tilt_t, tilt) if len(tilt) else np.zeros(0)
    moving = len(tilt) > 1 and float(np.ptp(tilt)) > np.deg2rad(5.0)
    mode = cfg.mode if cfg.mode != "auto" else ("nodding" if moving else "fixed")
    mid = scan_t + 0.5 * scan_time
    if mode == "nodding":
        label = np.searchsorted(reversals, mid)
    else:
        label = np.floor((scan_t - scan_t[0]) / cfg.fixed_duration_s + 1e-6).astype(np.int64)
    bounds = np.nonzero(np.diff(label))[0] + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(scan_t)]])
    return mode, [(int(a), int(b)) for a, b in zip(starts, ends)]


def pose_at(stream: PoseStream, t: float) -> np.ndarray:
    """(4, 4) pose of the stream at time ``t`` (s)."""
    R, p = interpolate_poses(stream, np.array([t]))
    T = np.eye(4)
    T[:3, :3] = R[0]
    T[:3, 3] = p[0]
    return T


def assemble_sweeps(mission: MissionData, T_base_motor: np.ndarray, laser_offset: float, cfg: SweepConfig,
                    poses: PoseStream | None = None) -> tuple[list[Sweep], SweepReport]:
    """Cut the mission into sweeps and place every valid beam (per-beam deskew by ``poses``,
    default the wheel odometry).

    With ``cfg.deskew == "none"`` every beam of a scan gets the pose and tilt of the scan's first
    beam (what the thesis did), for comparison.
    """
    poses = mission.odom if poses is None else poses
    scans = mission.scans
    scan_time = float(np.median(np.diff(scans.t))) if len(scans.t) > 1 else scans.time_increment * scans.ranges.shape[1]
    mode, groups = split_scans(scans.t, scan_time, mission.tilt_t, mission.tilt, cfg)
    tilt_t = mission.tilt_t if len(mission.tilt_t) else None
    tilt = mission.tilt if len(mission.tilt) else None
    time_increment = scans.time_increment
    if cfg.deskew == "none":
        scans = _single_pose_scans(scans)
    beams = place_beams(scans, poses, tilt_t, tilt, T_base_motor, laser_offset)
    # beams come out sorted by scan, so each sweep is a contiguous slice
    first_of_scan = np.searchsorted(beams.scan_index, np.arange(len(scans.t) + 1))
    sweeps: list[Sweep] = []
    skipped: list[tuple[float, float, int]] = []
    for a, b in groups:
        lo, hi = first_of_scan[a], first_of_scan[b]
        t0 = float(scans.t[a])
        t1 = float(scans.t[b - 1] + time_increment * scans.ranges.shape[1])
        if hi - lo < cfg.min_points:
            skipped.append((t0, t1, int(hi - lo)))
            continue
        t_ref = 0.5 * (t0 + t1)
        T_ref = pose_at(poses, t_ref)
        T_inv = invert(T_ref)
        pts = beams.points[lo:hi] @ T_inv[:3, :3].T + T_inv[:3, 3]
        org = beams.origins[lo:hi] @ T_inv[:3, :3].T + T_inv[:3, 3]
        sweeps.append(Sweep(len(sweeps), t_ref, t0, t1, (a, b), pts, org, beams.t[lo:hi] - t_ref, T_ref))
    return sweeps, SweepReport(mode, len(sweeps), skipped)


def _single_pose_scans(scans):  # noqa: ANN001, ANN202 - a ScanArrays copy
    from dataclasses import replace

    return replace(scans, time_increment=0.0)
