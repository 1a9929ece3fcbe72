"""Read a mission bag into arrays: scans, tilt, odometry, ground truth, static extrinsics, events.

Any bag rosbags reads (ROS 1 ``.bag``, ROS 2 sqlite3 or MCAP folders, single ``.mcap`` files).
Topics and types come from :class:`muqi_graph.config.IngestConfig`, never from our own names:
the tilt may be a JointState joint, a Float32/Float64 (rad or deg) or an Int32 (deg); odometry a
nav_msgs/Odometry topic or ``odom_frame -> base_frame`` on /tf. Without a tilt source the mission
is read in 2D mode (tilt 0) and :attr:`MissionData.notes` says so. Without wheel odometry
(``odom_topic`` None, or a bag that has none) :attr:`MissionData.wheel_odometry` is False and
``odom`` is a standing placeholder that the back end replaces by its own estimate.

Times become float seconds relative to the bag's first message (``t0_ns``); never epoch
nanoseconds in float math. Header stamps, not log times, are the measurement times (message types
without a header use the log time).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.backend.settings import IngestConfig, SweepConfig
from muqi_graph.errors import BagError
from muqi_graph.geometry import invert, matrix_from_quat, transform
from muqi_graph.io import cdr
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import open_bag
from muqi_graph.io.limits import check_bag_budget

TILT_TYPES = rm.TILT_TYPES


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
    """Timed poses: ``t`` (M,) s, ``xyz`` (M, 3) m, ``quat`` (M, 4) x, y, z, w; child in
    ``frame_id``."""

    t: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    frame_id: str


@dataclass
class ImuStream:
    """An IMU's rates: ``t`` (M,) s, ``gyro`` (M, 3) rad/s about base_link's axes; ``topic``;
    ``accel`` (M, 3) m/s^2 its linear accelerations (specific force; all zero where the IMU
    does not measure them, REP-145's "not provided", as the Kobuki's yaw gyro)."""

    t: np.ndarray
    gyro: np.ndarray
    topic: str
    accel: np.ndarray | None = None

    def rotation(self) -> PoseStream:
        """The gyro's rates integrated (first order on SO(3)) from the identity at ``t[0]``:
        rotation only, zero translation, frame ``gyro``."""
        from scipy.spatial.transform import Rotation

        dt = np.diff(self.t, prepend=self.t[0])
        steps = Rotation.from_rotvec(self.gyro * dt[:, None])
        q = np.zeros((len(self.t), 4))
        R = Rotation.identity()
        for i in range(len(self.t)):  # a cumulative product: no vectorised form in scipy
            R = R * steps[i]
            q[i] = R.as_quat()
        return PoseStream(self.t.copy(), np.zeros((len(self.t), 3)), q, "gyro")


@dataclass
class MissionData:
    """Everything the offline side reads from a mission bag."""

    path: str
    t0_ns: int
    scans: ScanArrays
    tilt_t: np.ndarray  # (L,) s; empty in 2D mode
    tilt: np.ndarray  # (L,) rad
    odom: PoseStream
    ground_truth: PoseStream | None
    static_tf: dict[tuple[str, str], np.ndarray] = field(
        default_factory=dict
    )  # (parent, child) -> 4x4
    events: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what the reader decided or skipped
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> count
    # False: the bag had no wheel odometry; ``odom`` is then the identity at the first and last
    # scan until the back end puts its lidar estimate there (backend/pipeline.py)
    wheel_odometry: bool = True
    imu: ImuStream | None = None  # the IMU's rates in base_link (imu_mounting), if the bag has one
    # True: without wheels, the back end found that the rig stood still (backend/pipeline.py):
    # ``odom`` holds it at one pose, trusted as wheel odometry would be
    standing: bool = False

    def start_event(self) -> dict[str, Any] | None:
        """The simulator's mission_start event, if any."""
        return next((e for e in self.events if e.get("kind") == "mission_start"), None)


class _Rows:
    """Values appended one at a time (ints, floats, tuples or 1-D arrays of one length), kept as
    numpy blocks of ``BLOCK`` rows: a two-hour mission's 360 000 odometry poses would otherwise
    stay Python tuples of floats (about 280 B each instead of 56 B) until the end of the read."""

    BLOCK = 4096

    def __init__(self, dtype: Any) -> None:
        self.dtype = dtype
        self._blocks: list[np.ndarray] = []
        self._buffer: list[Any] = []
        self._n = 0

    def append(self, value: Any) -> None:
        self._buffer.append(value)
        self._n += 1
        if len(self._buffer) >= self.BLOCK:
            self._flush()

    def _flush(self) -> None:
        if self._buffer:
            self._blocks.append(np.array(self._buffer, dtype=self.dtype))
            self._buffer = []

    def __len__(self) -> int:
        return self._n

    def array(self) -> np.ndarray:
        """All rows, (n,) or (n, width)."""
        self._flush()
        if not self._blocks:
            return np.zeros(0, dtype=self.dtype)
        out = np.concatenate(self._blocks) if len(self._blocks) > 1 else self._blocks[0]
        self._blocks = [out]
        return out


def _pose_stream(
    t_ns: _Rows, poses: _Rows, t0: int, frame: str, what: str, path: str, skipped: dict[str, int]
) -> PoseStream:
    t = t_ns.array()
    p = poses.array().reshape(-1, 7)
    order = np.argsort(t, kind="stable")
    t, p = t[order], p[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) & np.all(np.isfinite(p), axis=1)
    if (~keep).any():
        skipped[f"{what}: duplicate, unsorted or non-finite stamps"] = int((~keep).sum())
    t, p = t[keep], p[keep]
    q = p[:, 3:]
    norm = np.linalg.norm(q, axis=1)
    if np.any(norm < 1e-9):
        raise BagError(f"{path}: {what}: zero quaternion")
    return PoseStream((t - t0) / 1e9, p[:, :3], q / norm[:, None], frame)


def read_mission(
    path: str | Path, cfg: IngestConfig | None = None, *, memory_budget_mb: float | None = None
) -> MissionData:
    """Decode the mission topics of a bag; ``memory_budget_mb``: refuse up front a bag whose
    decoding would need more (None: no check; see :mod:`muqi_graph.io.limits`).

    Raises:
        BagError: over the memory budget, the scan or odometry topic is missing or empty, the tilt
            topic has an unsupported type, scans disagree in beam count, or the bag is corrupt.
    """
    cfg = cfg or IngestConfig()
    path = str(path)
    skipped: dict[str, int] = {}
    notes: list[str] = []
    scan_t = _Rows(np.int64)
    scan_ranges = _Rows(np.float32)
    beams: int | None = None
    scan_meta: tuple[float, ...] | None = None
    scan_frame = ""
    tilt_t = _Rows(np.int64)
    tilt_v = _Rows(np.float64)
    odom_t = _Rows(np.int64)
    odom_p = _Rows(np.float64)
    odom_frame = cfg.odom_frame
    gt_t = _Rows(np.int64)
    imu_t = _Rows(np.int64)
    imu_w = _Rows(np.float64)
    imu_a = _Rows(np.float64)
    imu_frame = ""
    gt_p = _Rows(np.float64)
    static: dict[tuple[str, str], np.ndarray] = {}
    events: list[dict[str, Any]] = []
    check_bag_budget(path, memory_budget_mb)
    with open_bag(path) as reader:
        t0 = int(reader.start_time)
        types = {c.topic: c.msgtype for c in reader.connections}
        if cfg.scan_topic not in types:
            raise BagError(
                f"{path}: topic {cfg.scan_topic}: not in the bag (topics: "
                f"{', '.join(sorted(types))})"
            )
        if types[cfg.scan_topic] != rm.LASER_SCAN:
            raise BagError(
                f"{path}: topic {cfg.scan_topic}: type {types[cfg.scan_topic]}, expected "
                f"{rm.LASER_SCAN}"
            )
        tilt_kind = None
        if cfg.tilt_topic is None or cfg.tilt_topic not in types:
            notes.append(
                "no tilt source"
                + (f" ({cfg.tilt_topic} not in the bag)" if cfg.tilt_topic else "")
                + ": 2D mode, the lidar is taken as level"
            )
        else:
            found = TILT_TYPES.get(types[cfg.tilt_topic])
            if found is None:
                raise BagError(
                    f"{path}: topic {cfg.tilt_topic}: unsupported tilt type "
                    f"{types[cfg.tilt_topic]} "
                    "(use JointState, Float32, Float64 or Int32)"
                )
            if cfg.tilt_type != "auto" and cfg.tilt_type != found:
                raise BagError(
                    f"{path}: topic {cfg.tilt_topic}: type {types[cfg.tilt_topic]} does not match "
                    f"tilt_type {cfg.tilt_type}"
                )
            tilt_kind = found
        odom_topic, odom_required = _odometry_source(path, cfg, types, notes)
        odom_from_tf = odom_topic == "/tf"
        wanted = {cfg.scan_topic, "/tf_static", "/muqi/events"}
        imu_topic = _imu_source(path, cfg, types)
        if imu_topic is not None:
            wanted.add(imu_topic)
        if odom_topic is not None:
            wanted.add(odom_topic)
        if tilt_kind and cfg.tilt_topic is not None:
            wanted.add(cfg.tilt_topic)
        if types.get(cfg.ground_truth_topic) == rm.ODOMETRY:
            wanted.add(cfg.ground_truth_topic)
        conns = [c for c in reader.connections if c.topic in wanted]
        fast = all(getattr(c, "msgtype", None) for c in conns) and _is_cdr(reader)
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                topic = conn.topic
                if topic == cfg.scan_topic:
                    if fast:
                        stamp, frame, meta, ranges = cdr.decode_laser_scan(raw)
                    else:
                        m = reader.deserialize(raw, conn.msgtype)
                        stamp, frame = rm.stamp_ns(m.header.stamp), m.header.frame_id
                        meta = (
                            m.angle_min,
                            m.angle_max,
                            m.angle_increment,
                            m.time_increment,
                            m.scan_time,
                            m.range_min,
                            m.range_max,
                        )
                        ranges = np.asarray(m.ranges, dtype=np.float32)
                    if scan_meta is None:
                        scan_meta, scan_frame = meta, frame
                    beams = len(ranges) if beams is None else beams
                    if len(ranges) != beams:
                        skipped["scan: wrong beam count"] = (
                            skipped.get("scan: wrong beam count", 0) + 1
                        )
                        continue
                    scan_t.append(stamp)
                    scan_ranges.append(ranges)
                elif topic == cfg.tilt_topic:
                    value = _tilt_value(reader, raw, conn.msgtype, tilt_kind, cfg, fast, log_ns)
                    if value is None:
                        skipped["tilt: joint not in message"] = (
                            skipped.get("tilt: joint not in message", 0) + 1
                        )
                        continue
                    tilt_t.append(value[0])
                    tilt_v.append(value[1])
                elif topic == odom_topic and not odom_from_tf:
                    stamp, frame, _child, pose = _odometry(reader, raw, conn.msgtype, fast)
                    odom_frame = frame or odom_frame
                    odom_t.append(stamp)
                    odom_p.append(pose)
                elif topic == cfg.ground_truth_topic:
                    stamp, _frame, _child, pose = _odometry(reader, raw, conn.msgtype, fast)
                    gt_t.append(stamp)
                    gt_p.append(pose)
                elif topic in ("/tf_static", "/tf"):
                    msg = reader.deserialize(raw, conn.msgtype)
                    for tr in msg.transforms:
                        r, p = tr.transform.rotation, tr.transform.translation
                        key = (rm.bare_frame(tr.header.frame_id), rm.bare_frame(tr.child_frame_id))
                        if topic == "/tf_static":
                            static[key] = transform(
                                matrix_from_quat(r.x, r.y, r.z, r.w), (p.x, p.y, p.z)
                            )
                        elif odom_from_tf and key == (cfg.odom_frame, cfg.base_frame):
                            odom_t.append(rm.stamp_ns(tr.header.stamp))
                            odom_p.append((p.x, p.y, p.z, r.x, r.y, r.z, r.w))
                elif topic == imu_topic:
                    if fast:
                        stamp, frame, _q, rate, acc = cdr.decode_imu(raw)
                    else:
                        m = reader.deserialize(raw, conn.msgtype)
                        w, a = m.angular_velocity, m.linear_acceleration
                        stamp, rate = rm.stamp_ns(m.header.stamp), (w.x, w.y, w.z)
                        acc = (a.x, a.y, a.z)
                        frame = m.header.frame_id
                    imu_frame = imu_frame or rm.bare_frame(frame)
                    imu_t.append(stamp)
                    imu_w.append(rate)
                    imu_a.append(acc)
                elif topic == "/muqi/events":
                    try:
                        events.append(json.loads(reader.deserialize(raw, conn.msgtype).data))
                    except (ValueError, AttributeError):
                        skipped["events: not JSON"] = skipped.get("events: not JSON", 0) + 1
        except BagError:
            raise
        except Exception as exc:  # rosbags raises many types on corrupt data
            raise BagError(
                f"{path}: bag is corrupt or truncated ({type(exc).__name__}: {exc})"
            ) from None
    if not scan_t:
        raise BagError(f"{path}: topic {cfg.scan_topic}: no LaserScan messages")
    wheel_odometry = odom_topic is not None
    src = f"/tf {cfg.odom_frame} -> {cfg.base_frame}" if odom_from_tf else odom_topic
    if wheel_odometry and len(odom_t) < 2:
        if odom_required:
            raise BagError(f"{path}: {src}: fewer than 2 odometry poses")
        notes.append(
            f"no wheel odometry ({cfg.odom_topic} not in the bag, {src}: fewer than 2 poses): "
            f"{NO_ODOMETRY}"
        )
        wheel_odometry = False
    elif wheel_odometry and not odom_required:
        notes.append(f"odometry from {src} ({cfg.odom_topic} not in the bag)")
    assert scan_meta is not None
    st = scan_t.array()
    ranges = scan_ranges.array()
    del scan_ranges
    order = np.argsort(st, kind="stable")
    st, ranges = st[order], ranges[order]
    keep = np.concatenate([[True], np.diff(st) > 0])
    if (~keep).any():
        skipped["scan: duplicate stamps"] = int((~keep).sum())
    st, ranges = st[keep], ranges[keep]
    scans = ScanArrays(
        t=(st - t0) / 1e9,
        ranges=ranges,
        angle_min=float(scan_meta[0]),
        angle_increment=float(scan_meta[2]),
        time_increment=float(scan_meta[3]),
        range_min=float(scan_meta[5]),
        range_max=float(scan_meta[6]),
        frame_id=scan_frame,
    )
    if scans.time_increment <= 0:
        scans.time_increment = _spread_beams(scans, float(scan_meta[4]), st, cfg, notes)
    if tilt_t:
        tt = tilt_t.array()
        tv = tilt_v.array()
        order = np.argsort(tt, kind="stable")
        tt, tv = tt[order], tv[order]
        keep = np.concatenate([[True], np.diff(tt) > 0]) & np.isfinite(tv)
        if (~keep).any():
            skipped["tilt: duplicate, unsorted or non-finite"] = int((~keep).sum())
        tilt_s, tilt_arr = (tt[keep] - t0) / 1e9, tv[keep]
    else:
        tilt_s, tilt_arr = np.zeros(0), np.zeros(0)
        if tilt_kind:
            notes.append(f"{cfg.tilt_topic}: no usable tilt samples: 2D mode")
    if wheel_odometry:
        odom = _pose_stream(odom_t, odom_p, t0, odom_frame, "odometry", path, skipped)
    else:
        odom = standing_odometry(scans.t, odom_frame)
    gt = (
        _pose_stream(gt_t, gt_p, t0, "world", "ground truth", path, skipped)
        if len(gt_t) > 1
        else None
    )
    imu = None
    if imu_topic is not None and len(imu_t) > 1:
        it, iw = imu_t.array(), imu_w.array().reshape(-1, 3)
        ia = imu_a.array().reshape(-1, 3)
        order = np.argsort(it, kind="stable")
        it, iw, ia = it[order], iw[order], ia[order]
        keep = np.concatenate([[True], np.diff(it) > 0]) & np.all(np.isfinite(iw), axis=1)
        if (~keep).any():
            skipped["imu: duplicate, unsorted or non-finite"] = int((~keep).sum())
        specific_force = np.where(np.isfinite(ia[keep]), ia[keep], 0.0)
        R = imu_mounting(static, cfg.base_frame, imu_frame, imu_topic, notes)
        imu = ImuStream((it[keep] - t0) / 1e9, iw[keep] @ R.T, imu_topic, specific_force @ R.T)
    return MissionData(
        path,
        t0,
        scans,
        tilt_s,
        tilt_arr,
        odom,
        gt,
        static,
        events,
        notes,
        skipped,
        wheel_odometry=wheel_odometry,
        imu=imu,
    )


def _spread_beams(
    scans: ScanArrays, scan_time: float, stamps_ns: np.ndarray, cfg: IngestConfig, notes: list[str]
) -> float:
    """The time between two beams (s) of scans whose ``time_increment`` is not set: the
    revolution's time (``scan_time``, else the median time between scans) shared out by angle,
    or 0 (every beam at the scan stamp) with ``cfg.zero_time_increment`` "instant"."""
    what = f"{cfg.scan_topic}: time_increment is {scans.time_increment}"
    period, source = scan_time, "scan_time"
    if period <= 0 and len(stamps_ns) > 1:
        period, source = float(np.median(np.diff(stamps_ns))) / 1e9, "the time between scans"
    if cfg.zero_time_increment == "instant" or period <= 0:
        notes.append(f"{what}: every beam placed at its scan's stamp")
        return 0.0
    inc = period * abs(scans.angle_increment) / (2.0 * np.pi)
    notes.append(
        f"{what}: beams spread over the revolution ({source}, {period:.4f} s): "
        f"{inc * 1e6:.1f} us apart"
    )
    return inc


def static_chain(
    static_tf: dict[tuple[str, str], np.ndarray], parent: str, child: str
) -> np.ndarray | None:
    """``T_parent_child`` (4, 4) through the static transforms ``static_tf`` ((parent, child) ->
    (4, 4)), each usable either way; None where no chain joins the two frames. Frames are
    compared by :func:`ros_messages.bare_frame` (a leading "/" does not make another)."""
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (p, c), T in static_tf.items():
        p, c = rm.bare_frame(p), rm.bare_frame(c)
        edges.setdefault(p, []).append((c, T))
        edges.setdefault(c, []).append((p, invert(T)))
    parent, child = rm.bare_frame(parent), rm.bare_frame(child)
    found = {parent: np.eye(4)}
    todo = [parent]
    while todo:
        frame = todo.pop(0)
        if frame == child:
            return found[frame]
        for nxt, T in edges.get(frame, []):
            if nxt not in found:
                found[nxt] = found[frame] @ T
                todo.append(nxt)
    return None


def imu_mounting(
    static_tf: dict[tuple[str, str], np.ndarray],
    base_frame: str,
    imu_frame: str,
    topic: str,
    notes: list[str],
) -> np.ndarray:
    """The rotation (3, 3) that turns the IMU's axes (its messages' ``imu_frame``) into
    ``base_frame``'s, from /tf_static; the identity, said in ``notes``, where it has no chain."""
    if not imu_frame or rm.bare_frame(imu_frame) == rm.bare_frame(base_frame):
        return np.eye(3)
    T = static_chain(static_tf, base_frame, imu_frame)
    if T is None:
        notes.append(
            f"{topic}: frame {imu_frame} is not joined to {base_frame} by /tf_static: its axes "
            f"are taken as {base_frame}'s"
        )
        return np.eye(3)
    notes.append(f"{topic}: rates turned from {imu_frame} into {base_frame} (/tf_static)")
    return T[:3, :3]


def _imu_source(path: str, cfg: IngestConfig, types: dict[str, str]) -> str | None:
    """The Imu topic to read: the configured one, or with "auto" the bag's only Imu topic.

    Raises:
        BagError: a configured topic that is missing or not sensor_msgs/Imu.
    """
    if cfg.imu_topic is None:
        return None
    if cfg.imu_topic == "auto":
        found = sorted(t for t, ty in types.items() if ty == rm.IMU)
        return found[0] if len(found) == 1 else None
    if types.get(cfg.imu_topic) != rm.IMU:
        what = "not in the bag" if cfg.imu_topic not in types else f"type {types[cfg.imu_topic]}"
        raise BagError(f"{path}: topic {cfg.imu_topic}: {what}, expected {rm.IMU}")
    return cfg.imu_topic


NO_ODOMETRY = "sweeps deskewed and registered on KISS-ICP's own motion estimate"


def _odometry_source(
    path: str, cfg: IngestConfig, types: dict[str, str], notes: list[str]
) -> tuple[str | None, bool]:
    """(the topic to read odometry from, "/tf", or None for none; whether it must be there).

    A configured topic that the bag lacks is an error when the bag has another Odometry topic (a
    wrong name); when it has none, /tf's ``odom_frame -> base_frame`` is tried, else the mission is
    read without wheel odometry and ``notes`` says so.

    Raises:
        BagError: the topic has another type, or is missing while another Odometry topic is there.
    """
    topic = cfg.odom_topic
    if topic is None:
        notes.append(f"no wheel odometry (ingest.odom_topic is none): {NO_ODOMETRY}")
        return None, False
    if topic == "/tf":
        return "/tf", True
    if topic in types:
        if types[topic] != rm.ODOMETRY:
            raise BagError(f"{path}: topic {topic}: type {types[topic]}, expected {rm.ODOMETRY}")
        return topic, True
    others = sorted(
        t for t, ty in types.items() if ty == rm.ODOMETRY and t != cfg.ground_truth_topic
    )
    if others:
        raise BagError(
            f"{path}: topic {topic}: not in the bag (Odometry topics: {', '.join(others)}); set "
            "--odom-topic, or 'none' to run without wheel odometry"
        )
    if "/tf" in types:
        return "/tf", False  # read_mission notes which way it went
    notes.append(f"no wheel odometry ({topic} not in the bag): {NO_ODOMETRY}")
    return None, False


def standing_odometry(scan_t: np.ndarray, frame: str) -> PoseStream:
    """A placeholder odometry that stands still at the origin from the first to the last scan
    time (s): (2,) times, identity poses."""
    t = np.array([scan_t[0], max(float(scan_t[-1]), float(scan_t[0]) + 1e-3)])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
    return PoseStream(t, np.zeros((2, 3)), quat, frame)


def _is_cdr(reader: Any) -> bool:
    """True when the bag's payloads are ROS 2 CDR (our fast decoders apply)."""
    return bool(getattr(reader, "is2", False))


def _odometry(
    reader: Any, raw: bytes, msgtype: str, fast: bool
) -> tuple[int, str, str, tuple[float, ...]]:
    if fast:
        return cdr.decode_odometry_pose(raw)
    m = reader.deserialize(raw, msgtype)
    p, q = m.pose.pose.position, m.pose.pose.orientation
    return (
        rm.stamp_ns(m.header.stamp),
        m.header.frame_id,
        m.child_frame_id,
        (p.x, p.y, p.z, q.x, q.y, q.z, q.w),
    )


def _tilt_value(
    reader: Any,
    raw: bytes,
    msgtype: str,
    kind: str | None,
    cfg: IngestConfig,
    fast: bool,
    log_ns: int,
) -> tuple[int, float] | None:
    """(stamp ns, tilt rad) of one tilt message, or None when the joint is absent."""
    if kind == "joint_state":
        if fast:
            stamp, names, pos = cdr.decode_joint_state(raw)
        else:
            m = reader.deserialize(raw, msgtype)
            stamp, names, pos = rm.stamp_ns(m.header.stamp), list(m.name), tuple(m.position)
        if cfg.tilt_joint not in names or names.index(cfg.tilt_joint) >= len(pos):
            return None
        return stamp, float(pos[names.index(cfg.tilt_joint)])
    value = float(reader.deserialize(raw, msgtype).data)
    if kind == "int32" or cfg.tilt_units == "deg":
        value = np.deg2rad(value)
    return log_ns, value


def extrinsics(
    mission: MissionData, cfg: SweepConfig, base_frame: str = "base_link"
) -> tuple[np.ndarray, float, str]:
    """(T_base_motor (4, 4), laser offset d (m), where they came from): /tf_static, else (or
    with ``cfg.extrinsics`` "config") the config."""
    T_bm = mission.static_tf.get((base_frame, "tilt_motor"))
    T_tl = mission.static_tf.get(("tilt_link", "laser"))
    if cfg.extrinsics == "auto" and T_bm is not None and T_tl is not None:
        return T_bm, float(T_tl[2, 3]), "/tf_static"
    T = np.eye(4)
    T[:3, 3] = cfg.motor_offset
    why = (
        "sweeps.extrinsics is config"
        if cfg.extrinsics == "config"
        else "no base_link -> tilt_motor and tilt_link -> laser in /tf_static"
    )
    return T, float(cfg.laser_offset), f"config ({why})"
