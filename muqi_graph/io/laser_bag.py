"""Reader of a 2D laser log from a ROS bag (ROS 1, ROS 2 sqlite3 or MCAP) into a :class:`CarmenLog`.

A ``sensor_msgs/LaserScan`` topic gives the scans; an ``nav_msgs/Odometry`` topic, or ``/tf``
(odom -> base), the raw odometry, interpolated at each scan's header stamp (one pose per scan, as
in a CARMEN log); ``/tf_static`` the laser's mounting on the base (else the first messages of
``/tf``, else the base origin). Every scan's geometry (beam count, angle_min, angle_increment,
range_min, range_max) is read from its message. Ranges below range_min or NaN become NaN (no
reading); inf or at least range_max become range_max (no return within range). Scans that cannot
be used (a beam count other than the first scan's, a stamp not after the scan before, outside the
odometry's time span) are skipped and reported with their message index, as a CARMEN log's bad
lines are.

rosbags reads the bag (its typestore also decodes ROS 1 messages); only the shaping into arrays
is ours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import BagError
from muqi_graph.geometry import compose_planar
from muqi_graph.io.bag import open_bag
from muqi_graph.io.carmen import CarmenLog, LaserScans, Odometry, SkipReport
from muqi_graph.io.ros_messages import LASER_SCAN as SCAN_TYPE
from muqi_graph.io.ros_messages import ODOMETRY as ODOM_TYPE
from muqi_graph.io.ros_messages import TF_MESSAGE as TF_TYPE

BASE_FRAMES = ("base_link", "base_footprint", "base")


@dataclass(frozen=True)
class ScanGeometry:
    """What the first scan's message says about the sensor (angles rad, ranges m, times s), and
    where the laser sits on the base (x m, y m, yaw rad) with where that came from."""

    topic: str
    frame_id: str
    n_beams: int
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    time_increment: float
    scan_time: float
    mount_xy_yaw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_source: str = "none in the bag: the base origin"


def is_laser_bag(path: str | Path) -> bool:
    """True when ``path`` looks like a bag (``.bag``, ``.mcap``, ``.db3`` or a ROS 2 bag folder)."""
    p = Path(path)
    return p.suffix in (".bag", ".mcap", ".db3") or (p.is_dir() and (p / "metadata.yaml").exists())


def _stamp(msg: Any) -> float:
    """A message header's stamp, s."""
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def _yaw(q: Any) -> float:
    """Yaw (rad) of a geometry_msgs quaternion (x, y, z, w)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _planar(tf: Any) -> np.ndarray:
    """(x, y, yaw) of a geometry_msgs Transform, m and rad."""
    return np.array([tf.translation.x, tf.translation.y, _yaw(tf.rotation)])


def _strip(frame: str) -> str:
    """A frame id without the leading slash ROS 1 bags often carry."""
    return frame.lstrip("/")


def _topic_of_type(reader: Any, msgtype: str) -> list[str]:
    """Topics of the bag carrying ``msgtype``."""
    return sorted({c.topic for c in reader.connections if c.msgtype == msgtype})


def _connections(reader: Any, path: Path, topic: str, msgtype: str, role: str) -> list[Any]:
    """The bag's connections of ``topic``, checked to carry ``msgtype``.

    Raises:
        BagError: the topic is absent or of another type, naming the candidates.
    """
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        others = _topic_of_type(reader, msgtype)
        hint = f" ({msgtype} topics: {', '.join(others)})" if others else f" (no {msgtype} topic)"
        raise BagError(f"{path}: {role} topic {topic}: not in the bag{hint}")
    wrong = [c.msgtype for c in conns if c.msgtype != msgtype]
    if wrong:
        raise BagError(f"{path}: {role} topic {topic}: is {wrong[0]}, not {msgtype}")
    return conns


def _mounting(static: list[Any], laser_frame: str, base_frame: str) -> np.ndarray | None:
    """The laser frame's planar pose in ``base_frame`` from the static transforms (None if the
    chain is not there)."""
    parent: dict[str, tuple[str, np.ndarray]] = {}
    for tf_msg in static:
        for t in tf_msg.transforms:
            parent[_strip(t.child_frame_id)] = (_strip(t.header.frame_id), _planar(t.transform))
    pose = np.zeros(3)
    frame = laser_frame
    for _ in range(len(parent) + 1):
        if frame == base_frame:
            return pose
        if frame not in parent:
            break
        up, rel = parent[frame]
        pose = compose_planar(rel, pose)
        frame = up
    return None


def _first_tf(reader: Any, limit: int = 500) -> list[Any]:
    """The first ``limit`` messages of ``/tf``: bags of older drivers publish the laser's mounting
    there, at a rate, rather than on ``/tf_static``."""
    conns = [c for c in reader.connections if c.topic == "/tf" and c.msgtype == TF_TYPE]
    out = []
    for conn, _, raw in reader.messages(connections=conns):
        out.append(reader.deserialize(raw, conn.msgtype))
        if len(out) >= limit:
            break
    return out


def _odometry_from_topic(
    reader: Any, conns: list[Any]
) -> tuple[list[float], list[np.ndarray], str]:
    """Header stamps (s), (x, y, yaw) poses and the child frame of an Odometry topic."""
    t: list[float] = []
    poses: list[np.ndarray] = []
    child = ""
    for conn, _, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        p = msg.pose.pose
        t.append(_stamp(msg))
        poses.append(np.array([p.position.x, p.position.y, _yaw(p.orientation)]))
        child = child or _strip(msg.child_frame_id)
    return t, poses, child


def _odometry_from_tf(reader: Any, conns: list[Any]) -> tuple[list[float], list[np.ndarray], str]:
    """Stamps, poses and base frame of the odom -> base transforms on ``/tf``."""
    t: list[float] = []
    poses: list[np.ndarray] = []
    base = ""
    for conn, _, raw in reader.messages(connections=conns):
        for tr in reader.deserialize(raw, conn.msgtype).transforms:
            child = _strip(tr.child_frame_id)
            if _strip(tr.header.frame_id) == "odom" and (child == base or child in BASE_FRAMES):
                base = child
                t.append(_stamp(tr))
                poses.append(_planar(tr.transform))
    return t, poses, base


def _interpolate_poses(t_odom: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Odometry (M, 3) at times ``t`` (N,), linear in x, y and the unwrapped yaw."""
    yaw = np.unwrap(poses[:, 2])
    out = np.empty((len(t), 3))
    for k, col in enumerate((poses[:, 0], poses[:, 1], yaw)):
        out[:, k] = np.interp(t, t_odom, col)
    return out


def read_laser_bag(
    path: str | Path, scan_topic: str = "/scan", odom_topic: str = "/odom"
) -> tuple[CarmenLog, ScanGeometry]:
    """Read a bag's LaserScan topic and odometry as a CARMEN log.

    Args:
        path: a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or MCAP) or a single ``.mcap``.
        scan_topic: the ``sensor_msgs/LaserScan`` topic.
        odom_topic: an ``nav_msgs/Odometry`` topic, or ``/tf`` for its odom -> base transforms.

    Returns:
        The log (poses per scan in the odometry frame, laser poses from the static mounting) and
        the first scan's geometry.

    Raises:
        BagError: the bag cannot be read, a topic is missing or of the wrong type, or no scan can
            be used.
    """
    path = Path(path)
    skips = SkipReport()
    with open_bag(path) as reader:
        scan_conns = _connections(reader, path, scan_topic, SCAN_TYPE, "scan")
        if odom_topic == "/tf":
            tf_conns = _connections(reader, path, "/tf", TF_TYPE, "odometry")
            t_od, od_poses, base = _odometry_from_tf(reader, tf_conns)
        else:
            odom_conns = _connections(reader, path, odom_topic, ODOM_TYPE, "odometry")
            t_od, od_poses, base = _odometry_from_topic(reader, odom_conns)
        if len(t_od) < 2:
            raise BagError(f"{path}: odometry topic {odom_topic}: fewer than 2 poses")
        static_conns = [c for c in reader.connections if c.topic == "/tf_static"]
        static = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages(connections=static_conns)
        ]
        rows: dict[str, list[Any]] = {k: [] for k in ("r", "start", "res", "maxr", "t", "lt")}
        rows["index"] = []
        geometry: ScanGeometry | None = None
        last_t = -math.inf
        n_messages = 0
        for index, (conn, log_ns, raw) in enumerate(
            reader.messages(connections=scan_conns), start=1
        ):
            n_messages = index
            msg = reader.deserialize(raw, conn.msgtype)
            r = np.asarray(msg.ranges, dtype=np.float32)
            if geometry is None:
                geometry = ScanGeometry(
                    scan_topic,
                    _strip(msg.header.frame_id),
                    int(r.size),
                    float(msg.angle_min),
                    float(msg.angle_increment),
                    float(msg.range_min),
                    float(msg.range_max),
                    float(msg.time_increment),
                    float(msg.scan_time),
                )
            t = _stamp(msg)
            if r.size != geometry.n_beams:
                skips.add(
                    index, f"wrong beam count: {r.size}, the first scan has {geometry.n_beams}"
                )
                continue
            if t <= last_t:
                skips.add(index, f"stamp not after the scan before: {t:.6f} <= {last_t:.6f}")
                continue
            if not (t_od[0] <= t <= t_od[-1]):
                skips.add(index, "outside the odometry's time span")
                continue
            last_t = t
            r = np.where(np.isnan(r) | (r < msg.range_min), np.nan, r)
            r = np.where(np.isnan(r), r, np.minimum(r, np.float32(msg.range_max)))
            for key, value in (
                ("r", r),
                ("start", float(msg.angle_min)),
                ("res", float(msg.angle_increment)),
                ("maxr", float(msg.range_max)),
                ("t", t),
                ("lt", 1e-9 * log_ns),
                ("index", index),
            ):
                rows[key].append(value)
        base = base or "base_link"
        mount_topic = "/tf_static"
        mount_found = None
        if geometry is not None:
            mount_found = _mounting(static, geometry.frame_id, base)
            if mount_found is None:
                mount_topic = "/tf"
                mount_found = _mounting(static + _first_tf(reader), geometry.frame_id, base)
    if geometry is None:
        raise BagError(f"{path}: scan topic {scan_topic}: no message")
    if not rows["t"]:
        raise BagError(
            f"{path}: scan topic {scan_topic}: no usable scan ({skips.n_skipped} skipped)"
        )
    order = np.argsort(np.asarray(t_od), kind="stable")
    t_odom = np.asarray(t_od)[order]
    odom_pose = np.asarray(od_poses).reshape(-1, 3)[order]
    t_scan = np.asarray(rows["t"], dtype=np.float64)
    at_scan = _interpolate_poses(t_odom, odom_pose, t_scan)
    at_scan[:, 2] = np.arctan2(np.sin(at_scan[:, 2]), np.cos(at_scan[:, 2]))
    mount = np.zeros(3) if mount_found is None else mount_found
    if mount_found is not None:
        geometry = replace(
            geometry,
            mount_xy_yaw=(float(mount[0]), float(mount[1]), float(mount[2])),
            mount_source=f"{mount_topic} {base} -> {geometry.frame_id}",
        )
    laser_pose = np.array([compose_planar(p, mount) for p in at_scan]).reshape(-1, 3)
    n = len(t_scan)
    scans = LaserScans(
        t=t_scan,
        logger_t=np.asarray(rows["lt"], dtype=np.float64),
        ranges=np.asarray(rows["r"], dtype=np.float32).reshape(n, geometry.n_beams),
        start_angle=np.asarray(rows["start"], dtype=np.float64),
        resolution=np.asarray(rows["res"], dtype=np.float64),
        max_range=np.asarray(rows["maxr"], dtype=np.float64),
        laser_pose=laser_pose,
        odom_pose=at_scan,
        line=np.asarray(rows["index"], dtype=np.int64),
        kind=["LaserScan"] * n,
    )
    odom = Odometry(
        t=t_odom,
        pose=odom_pose,
        tv=np.zeros(len(t_odom)),
        rv=np.zeros(len(t_odom)),
        line=np.arange(1, len(t_odom) + 1, dtype=np.int64),
    )
    log = CarmenLog(path=path, scans=scans, odom=odom, skips=skips, n_lines=n_messages)
    return log, geometry
