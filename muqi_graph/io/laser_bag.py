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

from muqi_graph import libm
from muqi_graph.errors import BagError
from muqi_graph.geometry import compose_planar, interpolate_planar
from muqi_graph.io.bag import open_bag
from muqi_graph.io.carmen import CarmenLog, LaserScans, Odometry, SkipReport
from muqi_graph.io.ros_messages import LASER_SCAN as SCAN_TYPE
from muqi_graph.io.ros_messages import ODOMETRY as ODOM_TYPE
from muqi_graph.io.ros_messages import TF_MESSAGE as TF_TYPE
from muqi_graph.io.ros_messages import bare_frame

BASE_FRAMES = ("base_link", "base_footprint", "base")
FIRST_TF_MESSAGES = 500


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


def _stamp(msg: Any) -> float:
    """A message header's stamp, s."""
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def _yaw(q: Any) -> float:
    """Yaw (rad) of a geometry_msgs quaternion (x, y, z, w)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _planar(tf: Any) -> np.ndarray:
    """(x, y, yaw) of a geometry_msgs Transform, m and rad."""
    return np.array([tf.translation.x, tf.translation.y, _yaw(tf.rotation)])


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
            parent[bare_frame(t.child_frame_id)] = (
                bare_frame(t.header.frame_id),
                _planar(t.transform),
            )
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


def _odometry_pose(msg: Any, from_tf: bool, base: str) -> tuple[float, np.ndarray, str] | None:
    """(stamp s, (x, y, yaw), base frame) of an Odometry message, or of the odom -> base transform
    in a ``/tf`` message (None when it holds none)."""
    if not from_tf:
        p = msg.pose.pose
        pose = np.array([p.position.x, p.position.y, _yaw(p.orientation)])
        return _stamp(msg), pose, base or bare_frame(msg.child_frame_id)
    for tr in msg.transforms:
        child = bare_frame(tr.child_frame_id)
        if bare_frame(tr.header.frame_id) == "odom" and (child == base or child in BASE_FRAMES):
            return _stamp(tr), _planar(tr.transform), child
    return None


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
    from_tf = odom_topic == "/tf"
    t_od: list[float] = []
    od_poses: list[np.ndarray] = []
    base = ""
    static: list[Any] = []
    # older drivers publish the laser's mounting on /tf, at a rate: its first messages are kept
    first_tf: list[Any] = []
    scans_read: list[tuple[int, int, Any]] = []  # (message index, log time ns, message)
    with open_bag(path) as reader:
        scan_conns = _connections(reader, path, scan_topic, SCAN_TYPE, "scan")
        odom_conns = (
            _connections(reader, path, "/tf", TF_TYPE, "odometry")
            if from_tf
            else _connections(reader, path, odom_topic, ODOM_TYPE, "odometry")
        )
        tf_conns = [c for c in reader.connections if c.topic == "/tf" and c.msgtype == TF_TYPE]
        static_conns = [c for c in reader.connections if c.topic == "/tf_static"]
        conns = {id(c): c for c in scan_conns + odom_conns + tf_conns + static_conns}
        # one pass over the bag, in log-time order
        for conn, log_ns, raw in reader.messages(connections=list(conns.values())):
            topic = conn.topic
            if topic == "/tf" and not from_tf and len(first_tf) >= FIRST_TF_MESSAGES:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if topic == scan_topic:
                scans_read.append((len(scans_read) + 1, int(log_ns), msg))
            elif topic == "/tf_static":
                static.append(msg)
            if topic == odom_topic:
                odo = _odometry_pose(msg, from_tf, base)
                if odo is not None:
                    t_od.append(odo[0])
                    od_poses.append(odo[1])
                    base = odo[2]
            if topic == "/tf" and len(first_tf) < FIRST_TF_MESSAGES:
                first_tf.append(msg)
    if len(t_od) < 2:
        raise BagError(f"{path}: odometry topic {odom_topic}: fewer than 2 poses")
    if not scans_read:
        raise BagError(f"{path}: scan topic {scan_topic}: no message")
    first = scans_read[0][2]
    geometry = ScanGeometry(
        scan_topic,
        bare_frame(first.header.frame_id),
        len(first.ranges),
        float(first.angle_min),
        float(first.angle_increment),
        float(first.range_min),
        float(first.range_max),
        float(first.time_increment),
        float(first.scan_time),
    )
    rows: dict[str, list[Any]] = {k: [] for k in ("r", "start", "res", "maxr", "t", "lt", "index")}
    last_t = -math.inf
    t_first, t_last = min(t_od), max(t_od)
    for index, log_ns, msg in scans_read:
        r = np.asarray(msg.ranges, dtype=np.float32)
        t = _stamp(msg)
        if r.size != geometry.n_beams:
            skips.add(index, f"wrong beam count: {r.size}, the first scan has {geometry.n_beams}")
            continue
        if t <= last_t:
            skips.add(index, f"stamp not after the scan before: {t:.6f} <= {last_t:.6f}")
            continue
        if not (t_first <= t <= t_last):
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
    if not rows["t"]:
        raise BagError(
            f"{path}: scan topic {scan_topic}: no usable scan ({skips.n_skipped} skipped)"
        )
    base = base or "base_link"
    mount_topic = "/tf_static"
    mount_found = _mounting(static, geometry.frame_id, base)
    if mount_found is None:
        mount_topic = "/tf"
        mount_found = _mounting(static + first_tf, geometry.frame_id, base)
    n_messages = len(scans_read)
    order = np.argsort(np.asarray(t_od), kind="stable")
    t_odom = np.asarray(t_od)[order]
    odom_pose = np.asarray(od_poses).reshape(-1, 3)[order]
    t_scan = np.asarray(rows["t"], dtype=np.float64)
    at_scan = interpolate_planar(t_odom, odom_pose, t_scan)
    at_scan[:, 2] = libm.wrap(at_scan[:, 2])
    mount = np.zeros(3) if mount_found is None else mount_found
    if mount_found is not None:
        geometry = replace(
            geometry,
            mount_xy_yaw=(float(mount[0]), float(mount[1]), float(mount[2])),
            mount_source=f"{mount_topic} {base} -> {geometry.frame_id}",
        )
    # every scan's odometry pose composed with the mounting (compose_planar, for all scans)
    c, s_ = np.cos(at_scan[:, 2]), np.sin(at_scan[:, 2])
    yaw = at_scan[:, 2] + mount[2]
    laser_pose = np.column_stack(
        [
            at_scan[:, 0] + c * mount[0] - s_ * mount[1],
            at_scan[:, 1] + s_ * mount[0] + c * mount[1],
            libm.wrap(yaw),
        ]
    )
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
