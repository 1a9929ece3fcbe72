"""Read a mission bag into arrays: scans, tilt, odometry, ground truth, static extrinsics, events.

Times become float seconds relative to the bag's first message (``t0_ns``); never epoch
nanoseconds in float math.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import BagError
from muqi_graph.geometry import matrix_from_quat, transform
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import open_bag


@dataclass
class ScanArrays:
    """K scans of N beams. ``t`` (K,) s of the first beam; ``ranges`` (K, N) float32, m."""

    t: np.ndarray
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    time_increment: float
    range_min: float
    range_max: float
    frame_id: str


@dataclass
class PoseStream:
    """Timed poses: ``t`` (M,) s, ``xyz`` (M, 3) m, ``quat`` (M, 4) x, y, z, w; child in ``frame_id``."""

    t: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    frame_id: str


@dataclass
class MissionData:
    """Everything the offline side reads from a mission bag."""

    path: str
    t0_ns: int
    scans: ScanArrays
    tilt_t: np.ndarray  # (L,) s
    tilt: np.ndarray  # (L,) rad
    odom: PoseStream
    ground_truth: PoseStream | None
    static_tf: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)  # (parent, child) -> 4x4
    events: list[dict[str, Any]] = field(default_factory=list)


def _poses(msgs: list[tuple[int, Any]], t0: int) -> PoseStream:
    t = np.array([ns for ns, _ in msgs], dtype=np.int64)
    xyz = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for _, m in msgs])
    q = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                   m.pose.pose.orientation.w] for _, m in msgs])
    return PoseStream((t - t0) / 1e9, xyz.reshape(-1, 3), q.reshape(-1, 4), msgs[0][1].header.frame_id if msgs else "")


def read_mission(path: str | Path, *, scan_topic: str = "/scan", tilt_topic: str = "/tilt",
                 tilt_joint: str = "tilt_joint", odom_topic: str = "/odom",
                 ground_truth_topic: str = "/ground_truth/odom", events_topic: str = "/muqi/events") -> MissionData:
    """Decode the mission topics of a bag (header stamps, not log times, are the measurement times).

    Raises:
        BagError: a topic is missing, empty, or a message cannot be decoded.
    """
    wanted = {scan_topic, tilt_topic, odom_topic, ground_truth_topic, "/tf_static", events_topic}
    scans: list[tuple[int, Any]] = []
    tilts: list[tuple[int, float]] = []
    odom: list[tuple[int, Any]] = []
    gt: list[tuple[int, Any]] = []
    static: dict[tuple[str, str], np.ndarray] = {}
    events: list[dict[str, Any]] = []
    t0: int | None = None
    with open_bag(path) as reader:
        t0 = int(reader.start_time)
        conns = [c for c in reader.connections if c.topic in wanted]
        try:
            for conn, _log_ns, raw in reader.messages(connections=conns):
                msg = rm.deserialize(raw, conn.msgtype)
                if conn.topic == scan_topic:
                    scans.append((rm.stamp_ns(msg.header.stamp), msg))
                elif conn.topic == tilt_topic:
                    names = list(msg.name)
                    if tilt_joint in names:
                        tilts.append((rm.stamp_ns(msg.header.stamp), float(msg.position[names.index(tilt_joint)])))
                elif conn.topic == odom_topic:
                    odom.append((rm.stamp_ns(msg.header.stamp), msg))
                elif conn.topic == ground_truth_topic:
                    gt.append((rm.stamp_ns(msg.header.stamp), msg))
                elif conn.topic == "/tf_static":
                    for tr in msg.transforms:
                        r, p = tr.transform.rotation, tr.transform.translation
                        static[(tr.header.frame_id, tr.child_frame_id)] = transform(
                            matrix_from_quat(r.x, r.y, r.z, r.w), (p.x, p.y, p.z))
                elif conn.topic == events_topic:
                    try:
                        events.append(json.loads(msg.data))
                    except ValueError:
                        pass
        except BagError:
            raise
        except Exception as exc:  # rosbags raises many types on corrupt data
            raise BagError(f"{path}: bag is corrupt or truncated ({type(exc).__name__}: {exc})") from None
    if not scans:
        raise BagError(f"{path}: topic {scan_topic}: no LaserScan messages")
    if not odom:
        raise BagError(f"{path}: topic {odom_topic}: no Odometry messages")
    first = scans[0][1]
    n = len(first.ranges)
    if any(len(m.ranges) != n for _, m in scans):
        raise BagError(f"{path}: topic {scan_topic}: scans have different beam counts")
    scan_arr = ScanArrays(
        t=(np.array([s for s, _ in scans], dtype=np.int64) - t0) / 1e9,
        ranges=np.stack([np.asarray(m.ranges, dtype=np.float32) for _, m in scans]),
        angle_min=float(first.angle_min), angle_increment=float(first.angle_increment),
        time_increment=float(first.time_increment), range_min=float(first.range_min),
        range_max=float(first.range_max), frame_id=first.header.frame_id,
    )
    tilt_t = (np.array([s for s, _ in tilts], dtype=np.int64) - t0) / 1e9 if tilts else np.zeros(0)
    tilt = np.array([v for _, v in tilts]) if tilts else np.zeros(0)
    return MissionData(str(path), t0, scan_arr, tilt_t, tilt, _poses(odom, t0), _poses(gt, t0) if gt else None,
                       static, events)
