"""What is in a bag, and whether the offline pipeline has what it needs (``muqi bag info``).

The check a surveyor runs before leaving the mine: topics, types, counts, rates, duration, time
gaps, the topic mapping the offline side would pick with the configured ingest settings, and a
verdict. For a bag from another rig it also *proposes*: candidates for each role (scan, tilt,
odometry, IMU) found by type and name, with their rates and the values they carried, and the
``muqi process`` command line that uses the best of them.

The values of tilt candidates are sampled (at most ``MAX_SAMPLES`` messages per topic, evenly
spread): a scalar topic is in degrees when it is an Int32 or when any value exceeds 2 pi, else in
radians; a JointState topic lists each joint's range (rad).
"""

from __future__ import annotations

import json
import math
import re
import shlex
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.backend.settings import IngestConfig
from muqi_graph.errors import BagError
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import open_bag

TILT_SCALAR_TYPES = tuple(t for t, kind in rm.TILT_TYPES.items() if kind != "joint_state")
IMU = rm.IMU
GAP_FACTOR = 5.0  # a gap is an interval longer than this many median periods (and > 0.2 s)
MAX_SAMPLES = 2000  # messages decoded per candidate topic for its values (evenly spread)
TILT_NAME = re.compile(r"tilt|servo|angle|nod", re.IGNORECASE)  # a scalar tilt topic's name
NOD_MIN_SPAN_RAD = math.radians(10.0)  # a joint of another name that moves this much, within
# +-pi, nods (a wheel's position grows without bound)
SERVO_LEVEL_DEG = 90.0  # where a hobby servo reads level
NO_ODOMETRY = "no wheel odometry: KISS-ICP's own prediction"


@dataclass
class TopicInfo:
    """Statistics of one topic; times in s from the bag start."""

    topic: str
    msgtype: str
    count: int
    first_s: float
    last_s: float
    rate_hz: float
    max_gap_s: float
    gaps: int


@dataclass
class TopicMapping:
    """Which topics the offline pipeline would use with the configured ingest settings (None =
    not found)."""

    scan: str | None = None
    tilt: str | None = None
    tilt_kind: str | None = None  # "JointState:<joint> (rad)", "Float32 (rad)", "Int32 (deg)"
    odometry: str | None = None
    tf_static: bool = False
    ground_truth: str | None = None
    mode: str = "unusable"  # "3D", "2D", "unusable"


@dataclass
class Candidate:
    """A topic that could play a role (``scan``, ``tilt``, ``odometry``, ``imu``).

    Tilt: ``units`` of the values (``rad``/``deg``), ``value_min``/``value_max`` in those units
    (JointState: of ``joint``), ``joints`` each joint's [min, max] in rad, ``zero_deg`` where the
    tilt seems to read level when that is not 0 (None: 0 or unknown). Odometry: ``frames`` (parent
    -> child), ``value_min``/``value_max`` the x range seen, m. ``usable`` False: listed, but
    ``muqi process`` cannot use it as it is (``detail`` says why).
    """

    role: str
    topic: str
    msgtype: str
    count: int
    rate_hz: float
    detail: str = ""
    usable: bool = True
    units: str | None = None
    joint: str | None = None
    value_min: float | None = None
    value_max: float | None = None
    joints: dict[str, list[float]] = field(default_factory=dict)
    frames: str | None = None
    zero_deg: float | None = None


@dataclass
class Proposal:
    """The mapping made of the best candidates, and the command that uses it.

    ``odom_topic`` None: no wheel odometry (``--odom-topic none``); ``tilt_topic`` None: 2D.
    ``command`` is ``muqi process`` for a tilting lidar; for a planar one with odometry it is
    ``muqi slam2d`` (a 2D map, with loop closures), and ``process_command`` the ``muqi process``
    that would take the lidar as level. ``command`` is None when the bag cannot be processed (no
    LaserScan).
    """

    scan_topic: str | None = None
    tilt_topic: str | None = None
    tilt_joint: str | None = None
    tilt_units: str | None = None
    odom_topic: str | None = None
    imu_topic: str | None = None
    mode: str = "unusable"
    args: list[str] = field(default_factory=list)
    command: str | None = None
    process_command: str | None = None
    notes: list[str] = field(default_factory=list)


@dataclass
class BagInfo:
    """Everything ``muqi bag info`` prints."""

    path: str
    duration_s: float
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicInfo]
    mapping: TopicMapping
    verdict: str
    problems: list[str] = field(default_factory=list)
    events: dict[str, Any] = field(default_factory=dict)
    candidates: dict[str, list[Candidate]] = field(default_factory=dict)  # role -> best first
    proposal: Proposal = field(default_factory=Proposal)

    def to_dict(self) -> dict[str, Any]:
        """The report as nested plain dicts and lists (for ``--json``)."""
        return asdict(self)


def _topic_stats(topic: str, msgtype: str, stamps_ns: np.ndarray, t0: int) -> TopicInfo:
    t = (stamps_ns - t0) / 1e9
    n = len(t)
    span = float(t[-1] - t[0]) if n > 1 else 0.0
    rate = (n - 1) / span if span > 0 else 0.0
    if n > 2:
        d = np.diff(t)
        median = float(np.median(d))
        gaps = int(np.sum(d > max(GAP_FACTOR * median, 0.2)))
        max_gap = float(d.max())
    else:
        gaps, max_gap = 0, 0.0
    return TopicInfo(
        topic,
        msgtype,
        n,
        float(t[0]) if n else 0.0,
        float(t[-1]) if n else 0.0,
        rate,
        max_gap,
        gaps,
    )


@dataclass
class _Samples:
    """Values seen on one topic while reading (every ``stride``-th message is decoded)."""

    stride: int = 1
    seen: int = 0
    values: list[float] = field(default_factory=list)  # scalar tilt
    joints: dict[str, list[float]] = field(default_factory=dict)  # JointState: name -> [lo, hi]
    joint_unbounded: set[str] = field(default_factory=set)
    first: Any = None  # the first message (LaserScan, Imu, Odometry)
    frames: dict[tuple[str, str], int] = field(default_factory=dict)  # /tf: (parent, child) -> n
    x: list[float] = field(default_factory=list)  # Odometry x, m


def _sample(s: _Samples, msg: Any, msgtype: str, topic: str) -> None:
    if s.first is None and msgtype in (rm.LASER_SCAN, IMU, rm.ODOMETRY):
        s.first = msg
    if msgtype in TILT_SCALAR_TYPES:
        v = float(msg.data)
        if math.isfinite(v):
            s.values.append(v)
    elif msgtype == rm.JOINT_STATE:
        for name, pos in zip(msg.name, msg.position, strict=False):
            p = float(pos)
            if not math.isfinite(p):
                continue
            lo_hi = s.joints.setdefault(str(name), [p, p])
            lo_hi[0], lo_hi[1] = min(lo_hi[0], p), max(lo_hi[1], p)
    elif msgtype == rm.ODOMETRY:
        s.x.append(float(msg.pose.pose.position.x))
    elif msgtype == rm.TF_MESSAGE and topic == "/tf":
        for tr in msg.transforms:
            key = (rm.bare_frame(str(tr.header.frame_id)), rm.bare_frame(str(tr.child_frame_id)))
            s.frames[key] = s.frames.get(key, 0) + 1


def _wants_samples(topic: str, msgtype: str, ingest: IngestConfig) -> bool:
    """Whether a topic is a candidate whose messages are sampled: a scalar is a tilt candidate
    when it is the configured tilt topic or its name says tilt, servo, angle or nod."""
    return (
        (
            msgtype in TILT_SCALAR_TYPES
            and (topic == ingest.tilt_topic or bool(TILT_NAME.search(topic)))
        )
        or msgtype in (rm.JOINT_STATE, rm.LASER_SCAN, IMU, rm.ODOMETRY)
        or (msgtype == rm.TF_MESSAGE and topic == "/tf")
    )


def bag_info(path: str | Path, ingest: IngestConfig | None = None) -> BagInfo:
    """Read the whole bag once and summarise it; the mapping is what ``muqi process`` would use
    with the ingest settings ``ingest`` (topics named there first, else found by type), the
    proposal what it should be told to use.

    Raises:
        BagError: the bag is missing, corrupt or truncated (the message says where).
    """
    ingest = ingest or IngestConfig()
    path = Path(path)
    stamps: dict[str, list[int]] = {}
    types: dict[str, str] = {}
    samples: dict[str, _Samples] = {}
    events: list[dict[str, Any]] = []
    with open_bag(path) as reader:
        for c in reader.connections:
            types[c.topic] = c.msgtype
            stamps.setdefault(c.topic, [])
            if _wants_samples(c.topic, c.msgtype, ingest):
                count = int(getattr(c, "msgcount", 0) or 0)
                new = samples.setdefault(c.topic, _Samples())
                new.stride = max(new.stride, count // MAX_SAMPLES, 1)
        try:
            for conn, t_ns, raw in reader.messages():
                stamps[conn.topic].append(int(t_ns))
                smp = samples.get(conn.topic)
                if smp is not None:
                    only_first = conn.msgtype in (rm.LASER_SCAN, IMU)
                    if smp.seen % smp.stride == 0 and not (only_first and smp.first is not None):
                        msg = reader.deserialize(raw, conn.msgtype)
                        _sample(smp, msg, conn.msgtype, conn.topic)
                    smp.seen += 1
                if conn.msgtype == rm.STRING and conn.topic.endswith("events"):
                    try:
                        events.append(json.loads(reader.deserialize(raw, rm.STRING).data))
                    except (ValueError, TypeError):
                        pass
        except Exception as exc:  # rosbags raises many types on corrupt data
            raise BagError(
                f"{path}: bag is corrupt or truncated ({type(exc).__name__}: {exc}); "
                "try `muqi bag repair`"
            ) from None
    all_stamps = [s for v in stamps.values() for s in v]
    if not all_stamps:
        raise BagError(f"{path}: bag has no messages")
    t0, t1 = min(all_stamps), max(all_stamps)
    infos = [
        _topic_stats(t, types[t], np.array(sorted(stamps[t]), dtype=np.int64), t0)
        for t in sorted(types)
        if stamps[t]
    ]
    by_topic = {i.topic: i for i in infos}
    candidates = {
        "scan": _scan_candidates(by_topic, samples, ingest),
        "tilt": _tilt_candidates(by_topic, samples, ingest),
        "odometry": _odometry_candidates(by_topic, samples, ingest),
        "imu": _imu_candidates(by_topic, samples),
    }
    proposal = _propose(path, candidates, ingest)
    mapping, problems = _mapping(by_topic, candidates, proposal, ingest)
    ev: dict[str, Any] = {}
    for e in events:
        kind = e.get("kind")
        if kind == "mission_start":
            ev["world"], ev["seed"] = e.get("world"), e.get("seed")
        elif kind in ("mission_end", "mission_aborted"):
            ev["end"] = f"{kind}: {e.get('reason')}"
        elif kind == "collision":
            ev["collisions"] = ev.get("collisions", 0) + 1
    verdict = _verdict(proposal, ingest)
    return BagInfo(
        str(path),
        (t1 - t0) / 1e9,
        t0,
        t1,
        len(all_stamps),
        infos,
        mapping,
        verdict,
        problems,
        ev,
        candidates,
        proposal,
    )


# -- candidates, best first ------------------------------------------------------------------
def _base(role: str, info: TopicInfo) -> Candidate:
    return Candidate(role, info.topic, info.msgtype, info.count, info.rate_hz)


def _scan_candidates(
    by_topic: dict[str, TopicInfo], samples: dict[str, _Samples], ingest: IngestConfig
) -> list[Candidate]:
    out = []
    for info in by_topic.values():
        if info.msgtype != rm.LASER_SCAN:
            continue
        c = _base("scan", info)
        m = samples.get(info.topic, _Samples()).first
        if m is not None:
            beams = len(m.ranges)
            fov = math.degrees(float(m.angle_increment) * max(beams - 1, 0))
            ti = float(m.time_increment)
            c.detail = (
                f"{beams} beams over {fov:.0f} deg, range {float(m.range_min):g}-"
                f"{float(m.range_max):g} m, "
                + (
                    f"time_increment {ti:.3g} s"
                    if ti > 0
                    else "time_increment 0 (beams placed at the scan stamp)"
                )
            )
        out.append(c)
    return sorted(out, key=lambda c: (c.topic != ingest.scan_topic, -c.count, c.topic))


def _deg_zero(lo: float, hi: float) -> float | None:
    """Where a degree tilt seems to read level: 90 when every value lies in a hobby servo's
    0 .. 180 and the values pass through 90 (a tilt about 0 would go negative); else None."""
    if 0 <= lo <= SERVO_LEVEL_DEG <= hi <= 2 * SERVO_LEVEL_DEG:
        return SERVO_LEVEL_DEG
    return None


def _joint_rank(name: str, lo_hi: list[float], tilt_joint: str) -> int:
    """How much a joint looks like the tilt: 0 the configured joint, 1 named tilt, servo, angle,
    nod or pitch, 3 a joint that nods (after a scalar topic named as a tilt, 2), 9 not a tilt."""
    if name == tilt_joint:
        return 0
    if TILT_NAME.search(name) or "pitch" in name.lower():
        return 1
    lo, hi = lo_hi
    if hi - lo >= NOD_MIN_SPAN_RAD and max(abs(lo), abs(hi)) <= math.pi:
        return 3
    return 9


def _tilt_candidates(
    by_topic: dict[str, TopicInfo], samples: dict[str, _Samples], ingest: IngestConfig
) -> list[Candidate]:
    ranked: list[tuple[tuple[Any, ...], Candidate]] = []
    for info in by_topic.values():
        s = samples.get(info.topic)
        if s is None:
            continue
        if info.msgtype == rm.JOINT_STATE:
            c = _base("tilt", info)
            c.joints = {k: [float(v[0]), float(v[1])] for k, v in sorted(s.joints.items())}
            c.units = "rad"
            named = sorted((_joint_rank(n, r, ingest.tilt_joint), n) for n, r in c.joints.items())
            joint_list = ", ".join(
                f"{n} {math.degrees(r[0]):.0f}..{math.degrees(r[1]):.0f} deg"
                for n, r in c.joints.items()
            )
            if named and named[0][0] < 9:
                r0, c.joint = named[0]
                c.value_min, c.value_max = c.joints[c.joint]
                c.detail = f"joints: {joint_list}; tilt joint {c.joint}"
                key: tuple[Any, ...] = (info.topic != ingest.tilt_topic, r0, -c.count, c.topic)
            else:
                c.usable = False
                c.detail = (
                    f"joints: {joint_list or 'none'}; none looks like a tilt (pass --tilt-joint "
                    "NAME if one is)"
                )
                key = (True, 99, -c.count, c.topic)
            ranked.append((key, c))
        elif info.msgtype in TILT_SCALAR_TYPES:
            c = _base("tilt", info)
            kind = info.msgtype.split("/")[-1]
            if s.values:
                lo, hi = min(s.values), max(s.values)
                c.value_min, c.value_max = lo, hi
                deg = info.msgtype == rm.INT32 or max(abs(lo), abs(hi)) > 2 * math.pi
            else:
                lo = hi = 0.0
                deg = info.msgtype == rm.INT32
            c.units = "deg" if deg else "rad"
            why = (
                "Int32: degrees"
                if info.msgtype == rm.INT32
                else ("values beyond 2 pi: degrees" if deg else "values within 2 pi: radians")
            )
            c.detail = f"{kind}, values {lo:g} .. {hi:g} {c.units} ({why})"
            if deg and s.values:
                c.zero_deg = _deg_zero(lo, hi)
                if c.zero_deg is not None:
                    c.detail += f"; level looks like {c.zero_deg:g} deg"
            moves = hi > lo
            if not moves:
                c.detail += "; the value never changes"
            key = (info.topic != ingest.tilt_topic, 2 if moves else 8, -c.count, c.topic)
            ranked.append((key, c))
    return [c for _, c in sorted(ranked, key=lambda kc: kc[0])]


def _odometry_candidates(
    by_topic: dict[str, TopicInfo], samples: dict[str, _Samples], ingest: IngestConfig
) -> list[Candidate]:
    ranked: list[tuple[tuple[Any, ...], Candidate]] = []
    for info in by_topic.values():
        if info.msgtype != rm.ODOMETRY:
            continue
        if info.topic == ingest.ground_truth_topic or "ground_truth" in info.topic:
            continue  # the simulator's truth: evaluation only
        c = _base("odometry", info)
        s = samples.get(info.topic, _Samples())
        if s.first is not None:
            c.frames = f"{s.first.header.frame_id} -> {s.first.child_frame_id}"
        if s.x:
            c.value_min, c.value_max = min(s.x), max(s.x)
        c.detail = f"nav_msgs/Odometry {c.frames or ''}".strip() + (
            f", x {c.value_min:.2f} .. {c.value_max:.2f} m" if s.x else ""
        )
        key = (info.topic != ingest.odom_topic, "odom" not in info.topic, -c.count, c.topic)
        ranked.append((key, c))
    tf = by_topic.get("/tf")
    if tf is not None and tf.msgtype == rm.TF_MESSAGE:
        pair = (ingest.odom_frame, ingest.base_frame)
        n = samples.get("/tf", _Samples()).frames.get(pair, 0)
        if n:
            c = _base("odometry", tf)
            c.frames = f"{pair[0]} -> {pair[1]}"
            c.detail = f"transforms {c.frames} on /tf"
            ranked.append(((ingest.odom_topic != "/tf", True, 0, "/tf"), c))
    return [c for _, c in sorted(ranked, key=lambda kc: kc[0])]


def _imu_candidates(
    by_topic: dict[str, TopicInfo], samples: dict[str, _Samples]
) -> list[Candidate]:
    out = []
    for info in by_topic.values():
        if info.msgtype != IMU:
            continue
        c = _base("imu", info)
        m = samples.get(info.topic, _Samples()).first
        c.frames = str(m.header.frame_id) if m is not None else None
        c.detail = f"frame {c.frames}"
        out.append(c)
    return sorted(out, key=lambda c: (-c.count, c.topic))


# -- the proposal, the mapping and the verdict -----------------------------------------------
def _best(cands: list[Candidate]) -> Candidate | None:
    return next((c for c in cands if c.usable), None)


def _propose(path: Path, candidates: dict[str, list[Candidate]], ingest: IngestConfig) -> Proposal:
    p = Proposal()
    scan = _best(candidates["scan"])
    tilt = _best(candidates["tilt"]) if ingest.tilt_topic is not None else None
    odom = _best(candidates["odometry"]) if ingest.odom_topic is not None else None
    imu = _best(candidates["imu"])
    p.scan_topic = scan.topic if scan else None
    p.imu_topic = imu.topic if imu else None
    if tilt is not None:
        p.tilt_topic = tilt.topic
        if tilt.msgtype == rm.JOINT_STATE:
            p.tilt_joint = tilt.joint
        else:
            p.tilt_units = tilt.units
            if tilt.zero_deg is not None:
                p.notes.append(
                    f"{tilt.topic}: the zero looks like {tilt.zero_deg:g} deg (level reads "
                    f"{tilt.zero_deg:g}, as a hobby servo; values {tilt.value_min:g} .. "
                    f"{tilt.value_max:g}): `muqi calibrate` estimates it"
                )
            elif tilt.units == "rad":
                p.notes.append(
                    f"{tilt.topic}: values within 2 pi, read as radians; if they are degrees, "
                    "use --tilt-units deg"
                )
    p.odom_topic = odom.topic if odom else None
    if odom is None:
        p.notes.append(
            "no wheel odometry: the command runs with --odom-topic none (KISS-ICP's own prediction)"
        )
    if imu is not None:
        p.notes.append(
            f"IMU on {imu.topic}: listed for information (not an option of muqi process)"
        )
    if scan is None:
        p.mode = "unusable"
        p.notes.append("no sensor_msgs/LaserScan topic: nothing to process")
        return p
    p.mode = "3D" if tilt is not None else "2D"
    run = f"runs/{path.stem or path.name}"
    args = ["--scan-topic", scan.topic, "--tilt-topic", tilt.topic if tilt else "none"]
    if tilt is not None:
        if tilt.msgtype == rm.JOINT_STATE and tilt.joint is not None:
            args += ["--tilt-joint", tilt.joint]
        elif tilt.units is not None:
            args += ["--tilt-units", tilt.units]
    args += ["--odom-topic", odom.topic if odom else "none"]
    p.args = ["muqi", "process", str(path), "-o", run, *args]
    p.command = p.process_command = " ".join(shlex.quote(a) for a in p.args)
    if p.mode == "2D" and odom is not None:
        # a building or drift seen by a planar lidar: the 2D SLAM's map, not a level "3D" cloud
        # whose sweeps are single scans (KISS-ICP and the 3D loop check are made for 3D sweeps)
        p.args = ["muqi", "slam2d", str(path), "-o", run]
        p.args += ["--scan-topic", scan.topic, "--odom-topic", odom.topic]
        p.command = " ".join(shlex.quote(a) for a in p.args)
        p.notes.append(
            "no tilt source: a planar lidar, mapped in 2D by `muqi slam2d` (add --backend graph "
            "for loop closures by a pose graph); as a level lidar in 3D: " + p.process_command
        )
    return p


def _mapping(
    by_topic: dict[str, TopicInfo],
    candidates: dict[str, list[Candidate]],
    proposal: Proposal,
    ingest: IngestConfig,
) -> tuple[TopicMapping, list[str]]:
    """What ``muqi process`` would use with ``ingest`` (the proposal where ``ingest`` names
    nothing usable), and the problems of that mapping."""
    present = {t: i.msgtype for t, i in by_topic.items()}
    mapping = TopicMapping()
    problems: list[str] = []
    mapping.scan = (
        ingest.scan_topic
        if present.get(ingest.scan_topic) == rm.LASER_SCAN
        else proposal.scan_topic
    )
    mapping.ground_truth = (
        ingest.ground_truth_topic if present.get(ingest.ground_truth_topic) == rm.ODOMETRY else None
    )
    mapping.tf_static = "/tf_static" in present
    configured_tilt = next(
        (c for c in candidates["tilt"] if c.topic == ingest.tilt_topic and c.usable), None
    )
    tilt = configured_tilt or next(
        (c for c in candidates["tilt"] if c.topic == proposal.tilt_topic), None
    )
    if ingest.tilt_topic is not None and tilt is not None:
        mapping.tilt = tilt.topic
        kind = tilt.msgtype.split("/")[-1]
        if tilt.msgtype == rm.JOINT_STATE:
            joint = (
                ingest.tilt_joint
                if tilt is configured_tilt and ingest.tilt_joint in tilt.joints
                else tilt.joint
            )
            mapping.tilt_kind = f"JointState:{joint} (rad)"
        else:
            unit = (
                "deg"
                if tilt.msgtype == rm.INT32
                else (ingest.tilt_units if tilt is configured_tilt else tilt.units)
            )
            mapping.tilt_kind = f"{kind} ({unit})"
    configured_odom = next(
        (c for c in candidates["odometry"] if c.topic == ingest.odom_topic), None
    )
    if ingest.odom_topic is not None:
        mapping.odometry = configured_odom.topic if configured_odom else proposal.odom_topic
    if mapping.tilt is not None and mapping.tilt != ingest.tilt_topic:
        problems.append(
            f"tilt found on {mapping.tilt}, not on the configured {ingest.tilt_topic}: "
            f"pass --tilt-topic {mapping.tilt} to muqi process"
        )
    if (
        configured_tilt is not None
        and configured_tilt.msgtype in (rm.FLOAT32, rm.FLOAT64)
        and configured_tilt.units != ingest.tilt_units
    ):
        problems.append(
            f"{configured_tilt.topic}: values look like {configured_tilt.units} "
            f"({configured_tilt.value_min:g} .. {configured_tilt.value_max:g}), the settings say "
            f"{ingest.tilt_units}: pass --tilt-units {configured_tilt.units}"
        )
    if (
        tilt is not None
        and tilt.msgtype == rm.JOINT_STATE
        and mapping.tilt_kind is not None
        and ingest.tilt_joint not in tilt.joints
    ):
        problems.append(
            f"{tilt.topic}: no joint {ingest.tilt_joint}; the tilt looks like joint {tilt.joint}: "
            f"pass --tilt-joint {tilt.joint}"
        )
    if mapping.scan is not None and mapping.scan != ingest.scan_topic:
        problems.append(
            f"scans found on {mapping.scan}, not on the configured {ingest.scan_topic}: pass "
            f"--scan-topic {mapping.scan}"
        )
    if mapping.odometry is not None and mapping.odometry != ingest.odom_topic:
        problems.append(
            f"odometry found on {mapping.odometry}, not on the configured {ingest.odom_topic}: "
            f"pass --odom-topic {mapping.odometry}"
        )
    if mapping.scan is None:
        problems.append("no sensor_msgs/LaserScan topic")
        mapping.mode = "unusable"
    elif mapping.tilt is None:
        problems.append(
            "no tilt source (JointState with a tilt joint, or a Float32/Float64/Int32 topic "
            "named tilt, servo, angle or nod): 2D only"
        )
        mapping.mode = "2D"
    else:
        mapping.mode = "3D"
    if mapping.odometry is None:
        problems.append(
            "no wheel odometry (no nav_msgs/Odometry topic, no "
            f"{ingest.odom_frame} -> {ingest.base_frame} on /tf): KISS-ICP's own prediction"
            if ingest.odom_topic is not None
            else "no wheel odometry (--odom-topic none): KISS-ICP's own prediction"
        )
    if not mapping.tf_static:
        problems.append("no /tf_static: extrinsics will come from the config")
    for i in by_topic.values():
        if i.gaps and i.topic in (mapping.scan, mapping.tilt, mapping.odometry):
            problems.append(f"{i.topic}: {i.gaps} time gap(s), longest {i.max_gap_s:.2f} s")
    return mapping, problems


def _verdict(p: Proposal, ingest: IngestConfig) -> str:
    if p.mode == "unusable":
        return "NOT READY: no sensor_msgs/LaserScan topic"
    verdict = (
        "READY for 3D processing"
        if p.mode == "3D"
        else "READY for 2D processing only (no tilt source)"
    )
    if (p.scan_topic, p.tilt_topic, p.odom_topic) != (
        ingest.scan_topic,
        ingest.tilt_topic,
        ingest.odom_topic,
    ):
        verdict += " with the proposed options"
    if p.odom_topic is None:
        verdict += f" ({NO_ODOMETRY})"
    return verdict
