"""The online 2D PF SLAM replayed on a mission bag: time per update and pose error.

The bag's odometry, tilt and scans (decoded by :func:`muqi_graph.backend.ingest.read_mission`)
are fed, in time order, to :class:`muqi_graph.frontend.pf.online.OnlineSlam`, the filter
``muqi explore`` runs on the robot: every lidar revolution becomes a virtual horizontal scan and
may trigger a filter update. A revolution is fed once the odometry and tilt up to its last beam
(``t + scan_time``) have been, as on the robot.

Measured around each ``OnlineSlam.feed`` of a revolution, in this process: wall time
(``time.perf_counter``) and CPU time of the process (``time.process_time``; on a machine shared
with other work the CPU time is the fairer figure). Run it on one core with one BLAS thread for
the per-core figure. The filter's kernels are compiled by numba on first use (cached on disk), so
``warmup_s`` of the bag are replayed once beforehand and not counted.

* ``update_ms`` / ``update_cpu_ms``: revolutions that ran a filter update (motion model, scan
  matching, weights, resampling, map insertion, plus the revolution's virtual scan): median,
  p95, max, mean, count;
* ``scan_ms`` / ``scan_cpu_ms``: every revolution, with or without an update.

With ground truth, the PF pose (best particle, ``map`` frame = the odom frame at the first scan,
which is where odometry starts) at every revolution the filter used is compared with the ground
truth taken into the odom frame by ``T_world_odom``: position error RMSE / max (m) and yaw error
RMSE (deg), without alignment.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from muqi_graph.errors import BagError


@dataclass
class PFReplay:
    """Per-revolution timings (s) and the PF poses (t s, x, y, yaw; map frame) after each used
    revolution."""

    scan_s: np.ndarray
    update_s: np.ndarray
    poses: np.ndarray  # (K, 4)
    revolutions: int
    updates: int
    mission_s: float
    figures: dict[str, Any] = field(default_factory=dict)


def _yaw(quat: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(quat).as_euler("zyx")[:, 0]


def _ms(s: np.ndarray) -> dict[str, float | int]:
    if len(s) == 0:
        return {"median": math.nan, "p95": math.nan, "max": math.nan, "mean": math.nan, "count": 0}
    ms = 1000.0 * np.asarray(s)
    return {
        "median": float(np.median(ms)),
        "p95": float(np.percentile(ms, 95)),
        "max": float(ms.max()),
        "mean": float(ms.mean()),
        "count": int(len(ms)),
    }


def replay_pf(
    bag: str | Path, config: Any = None, max_s: float | None = None, warmup_s: float = 0.0
) -> PFReplay:
    """Run the online PF on ``bag`` (``config``: a MuqiConfig, default the defaults; ``max_s``: stop
    after that much mission time; ``warmup_s``: replay that much once first, uncounted, so that
    compilation is not timed). Figures in ``.figures`` (see the module docstring).

    Raises:
        BagError: the bag cannot be read or lacks scans or odometry.
    """
    from muqi_graph.backend.ingest import read_mission
    from muqi_graph.config import load_config
    from muqi_graph.frontend.pf.online import OnlineSlam

    cfg = config or load_config()
    m = read_mission(bag, cfg.ingest)
    sc = m.scans
    if len(sc.t) == 0:
        raise BagError(f"{bag}: no scans on {cfg.ingest.scan_topic}")
    n_beams = sc.ranges.shape[1]
    scan_time = n_beams * sc.time_increment
    od_yaw = _yaw(m.odom.quat)
    # (time fed, order within a time, kind, index): odometry and tilt before a revolution ending
    # then
    events = [(float(t), 0, 0, i) for i, t in enumerate(m.odom.t)]
    events += [(float(t), 0, 1, i) for i, t in enumerate(m.tilt_t)]
    events += [(float(t) + scan_time, 1, 2, i) for i, t in enumerate(sc.t)]
    events.sort()
    zeros = np.zeros(n_beams, np.float32)
    if warmup_s > 0:
        _feed(OnlineSlam(cfg), events, m, sc, od_yaw, zeros, scan_time, warmup_s)
    slam = OnlineSlam(cfg)
    scan_s, update_s, poses, scan_c, update_c = _feed(
        slam, events, m, sc, od_yaw, zeros, scan_time, max_s
    )
    fed = sc.t[: len(scan_s)]
    rep = PFReplay(
        np.array(scan_s),
        np.array(update_s),
        np.array(poses).reshape(-1, 4),
        len(scan_s),
        slam.updates,
        float(fed[-1] + scan_time - sc.t[0]) if len(fed) else 0.0,
    )
    rep.figures = {
        "bag": str(bag),
        "particles": slam.cfg.particles,  # the online filter's (nav.pf_particles)
        "scan_mode": cfg.nav.scan_mode,
        "revolutions": rep.revolutions,
        "updates": rep.updates,
        "warmup_s": warmup_s,
        "update_ms": _ms(rep.update_s),
        "update_cpu_ms": _ms(np.array(update_c)),
        "scan_ms": _ms(rep.scan_s),
        "scan_cpu_ms": _ms(np.array(scan_c)),
        "pf_s_total": float(np.sum(rep.scan_s)),
        "pf_cpu_s_total": float(np.sum(scan_c)),
        "mission_s": rep.mission_s,
    }
    if m.ground_truth is not None and len(rep.poses):
        rep.figures["pose_error"] = pose_error(rep.poses, m.ground_truth, m.start_event())
    return rep


def _feed(
    slam: Any,
    events: list,
    m: Any,
    sc: Any,
    od_yaw: np.ndarray,
    zeros: np.ndarray,
    scan_time: float,
    max_s: float | None,
) -> tuple[list, list, list, list, list]:
    """Feed ``events`` (time, order, kind 0 odom / 1 tilt / 2 scan, index) up to ``max_s``: (wall
    s per revolution, wall s per update, poses (t, x, y, yaw) after used revolutions, CPU s of
    both)."""
    from muqi_graph.hardware.interface import OdomReading, ScanReading, TiltReading

    scan_s, update_s, poses, scan_c, update_c = [], [], [], [], []
    reading: OdomReading | ScanReading
    for t, _o, kind, i in events:
        if max_s is not None and t > max_s:
            break
        if kind == 1:
            slam.feed(TiltReading(t, float(m.tilt[i]), 0.0))
            continue
        if kind == 0:
            reading = OdomReading(
                t, float(m.odom.xyz[i, 0]), float(m.odom.xyz[i, 1]), float(od_yaw[i]), 0.0, 0.0
            )
        else:
            reading = ScanReading(
                float(sc.t[i]),
                sc.ranges[i],
                zeros,
                sc.angle_min,
                sc.angle_increment,
                sc.time_increment,
                scan_time,
                sc.range_min,
                sc.range_max,
            )
        # a revolution is processed by the feed that completes it: its own, or the odometry reading
        # that reaches its last beam (OnlineSlam.feed)
        before = slam.updates
        c0, t0 = time.process_time(), time.perf_counter()
        processed = slam.feed(reading)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        if not processed:
            continue
        scan_s.append(dt)
        scan_c.append(dc)
        if slam.updates > before:
            update_s.append(dt)
            update_c.append(dc)
        if slam.last_used:
            poses.append((t, *slam.pose()))
    return scan_s, update_s, poses, scan_c, update_c


def pose_error(poses: np.ndarray, gt: Any, start: dict | None) -> dict[str, float | int | str]:
    """Position (m) and yaw (deg) error of PF poses (K, 4: t, x, y, yaw in the odom frame) against a
    ground-truth PoseStream (world frame, interpolated to the poses' times)."""
    from muqi_graph.eval.sources import T_from_xyzyaw

    T_ow = (
        np.linalg.inv(T_from_xyzyaw(start["T_world_odom"]))
        if start and "T_world_odom" in start
        else np.eye(4)
    )
    xyz = gt.xyz @ T_ow[:3, :3].T + T_ow[:3, 3]
    yaw = np.unwrap(_yaw(gt.quat) + math.atan2(T_ow[1, 0], T_ow[0, 0]))
    t = poses[:, 0]
    ok = (t >= gt.t[0]) & (t <= gt.t[-1])
    t, p = t[ok], poses[ok]
    gx, gy, gyaw = (
        np.interp(t, gt.t, xyz[:, 0]),
        np.interp(t, gt.t, xyz[:, 1]),
        np.interp(t, gt.t, yaw),
    )
    e = np.hypot(p[:, 1] - gx, p[:, 2] - gy)
    de = np.degrees(np.angle(np.exp(1j * (p[:, 3] - gyaw))))
    if len(e) == 0:
        return {"count": 0}
    return {
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "max_m": float(e.max()),
        "final_m": float(e[-1]),
        "yaw_rmse_deg": float(np.sqrt(np.mean(de**2))),
        "count": int(len(e)),
        "frame": "odom (PF map frame = odom at the first scan), no alignment",
    }
