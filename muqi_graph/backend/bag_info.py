"""What is in a bag, and whether the offline pipeline has what it needs (``muqi bag info``).

The check a surveyor runs before leaving the mine: topics, types, counts, rates, duration, time
gaps, the topic mapping the offline side would pick, and a verdict.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.backend.settings import IngestConfig
from muqi_graph.errors import BagError
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import open_bag

TILT_SCALAR_TYPES = tuple(t for t, kind in rm.TILT_TYPES.items() if kind != "joint_state")
GAP_FACTOR = 5.0  # a gap is an interval longer than this many median periods (and > 0.2 s)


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
    """Which topics the offline pipeline would use (None = not found)."""

    scan: str | None = None
    tilt: str | None = None
    tilt_kind: str | None = None  # "JointState:<joint>", "Float32 rad", "Int32 deg", ...
    odometry: str | None = None
    tf_static: bool = False
    ground_truth: str | None = None
    mode: str = "unusable"  # "3D", "2D", "unusable"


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


def _pick(
    topics: dict[str, str], msgtype: str, preferred: str | None, exclude: tuple[str, ...] = ()
) -> str | None:
    cands = [t for t, ty in topics.items() if ty == msgtype and t not in exclude]
    if preferred in cands:
        return preferred
    return sorted(cands)[0] if cands else None


def bag_info(path: str | Path, ingest: IngestConfig | None = None) -> BagInfo:
    """Read the whole bag once and summarise it; the mapping is what ``muqi process`` would use
    with the ingest settings ``ingest`` (topics named there first, else found by type).

    Raises:
        BagError: the bag is missing, corrupt or truncated (the message says where).
    """
    ingest = ingest or IngestConfig()
    scan_topic, tilt_topic, tilt_joint = ingest.scan_topic, ingest.tilt_topic, ingest.tilt_joint
    odom_topic, ground_truth_topic = ingest.odom_topic, ingest.ground_truth_topic
    path = Path(path)
    stamps: dict[str, list[int]] = {}
    types: dict[str, str] = {}
    seen: set[str] = set()
    events: list[dict[str, Any]] = []
    joint_names: dict[str, list[str]] = {}
    with open_bag(path) as reader:
        for c in reader.connections:
            types[c.topic] = c.msgtype
            stamps.setdefault(c.topic, [])
        try:
            for conn, t_ns, raw in reader.messages():
                stamps[conn.topic].append(int(t_ns))
                if conn.topic not in seen:
                    seen.add(conn.topic)
                    if conn.msgtype == rm.JOINT_STATE:
                        joint_names[conn.topic] = list(reader.deserialize(raw, rm.JOINT_STATE).name)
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
    present = {i.topic: i.msgtype for i in infos}

    mapping = TopicMapping()
    problems: list[str] = []
    mapping.scan = _pick(present, rm.LASER_SCAN, scan_topic)
    mapping.odometry = (
        odom_topic
        if odom_topic == "/tf" and "/tf" in present
        else _pick(present, rm.ODOMETRY, odom_topic, exclude=(ground_truth_topic,))
    )
    mapping.ground_truth = (
        ground_truth_topic if present.get(ground_truth_topic) == rm.ODOMETRY else None
    )
    mapping.tf_static = "/tf_static" in present
    if (
        tilt_topic is not None
        and tilt_topic in present
        and present[tilt_topic] in TILT_SCALAR_TYPES
    ):
        mapping.tilt = tilt_topic
        unit: str = "deg" if present[tilt_topic] == rm.INT32 else ingest.tilt_units
        mapping.tilt_kind = f"{present[tilt_topic].split('/')[-1]} ({unit})"
    joint_topics = [t for t, ty in present.items() if ty == rm.JOINT_STATE]
    for t in sorted(joint_topics, key=lambda x: x != tilt_topic):
        if mapping.tilt is not None:
            break
        if tilt_joint in joint_names.get(t, []):
            mapping.tilt, mapping.tilt_kind = t, f"JointState:{tilt_joint} (rad)"
    if mapping.tilt is None:
        scalar = [t for t, ty in present.items() if ty in TILT_SCALAR_TYPES and "tilt" in t]
        if scalar:
            t = sorted(scalar)[0]
            unit = "deg" if present[t] == rm.INT32 else "rad (set ingest.tilt_units if deg)"
            mapping.tilt, mapping.tilt_kind = t, f"{present[t].split('/')[-1]} {unit}"
    if mapping.tilt is not None and mapping.tilt != tilt_topic:
        problems.append(
            f"tilt found on {mapping.tilt}, not on the configured {tilt_topic}: "
            f"pass --tilt-topic {mapping.tilt} to muqi process"
        )
    if mapping.scan is not None and mapping.scan != scan_topic:
        problems.append(
            f"scans found on {mapping.scan}, not on the configured {scan_topic}: pass "
            f"--scan-topic {mapping.scan}"
        )
    if mapping.odometry is None and "/tf" in present:
        mapping.odometry = "/tf"
    if mapping.scan is None:
        problems.append("no sensor_msgs/LaserScan topic")
        mapping.mode = "unusable"
    elif mapping.tilt is None:
        problems.append(
            "no tilt source (JointState with the tilt joint, or a Float32/Float64/Int32 tilt "
            "topic): 2D only"
        )
        mapping.mode = "2D"
    else:
        mapping.mode = "3D"
    if mapping.odometry is None:
        problems.append("no odometry (nav_msgs/Odometry or /tf)")
    if not mapping.tf_static:
        problems.append("no /tf_static: extrinsics will come from the config")
    for i in infos:
        if i.gaps and i.topic in (mapping.scan, mapping.tilt, mapping.odometry):
            problems.append(f"{i.topic}: {i.gaps} time gap(s), longest {i.max_gap_s:.2f} s")
    ev: dict[str, Any] = {}
    for e in events:
        kind = e.get("kind")
        if kind == "mission_start":
            ev["world"], ev["seed"] = e.get("world"), e.get("seed")
        elif kind in ("mission_end", "mission_aborted"):
            ev["end"] = f"{kind}: {e.get('reason')}"
        elif kind == "collision":
            ev["collisions"] = ev.get("collisions", 0) + 1
    if mapping.mode == "unusable" or mapping.odometry is None:
        verdict = "NOT READY: " + "; ".join(
            p for p in problems if not p.startswith("no /tf_static")
        )
    elif mapping.mode == "2D":
        verdict = "READY for 2D processing only (no tilt source)"
    else:
        verdict = "READY for 3D processing"
    return BagInfo(
        str(path), (t1 - t0) / 1e9, t0, t1, len(all_stamps), infos, mapping, verdict, problems, ev
    )
