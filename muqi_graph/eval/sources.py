"""Where trajectories and ground truth come from: TUM files and mission bags.

A bag's ground truth is its ``/ground_truth/odom`` (nav_msgs/Odometry of ``base_link`` in the
simulator's world frame; header stamps, s). The simulator's ``mission_start`` event on
``/muqi/events`` names the world and gives ``T_world_odom`` (x, y, z, yaw): where the odometry
frame, in which ``muqi process`` writes its estimates, lies in the world.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from muqi_graph.errors import BagError, InputError
from muqi_graph.eval.ape_rpe import Trajectory
from muqi_graph.io import cdr
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import is_bag
from muqi_graph.io.trajectory import read_tum

GROUND_TRUTH_TOPIC = "/ground_truth/odom"
EVENTS_TOPIC = "/muqi/events"


@dataclass
class BagTruth:
    """Ground truth of a bag: ``trajectory`` in the world frame (None when the bag has none),
    the mission_start event's world name and ``T_world_odom`` (4, 4) (None without the event)."""

    trajectory: Trajectory | None
    world: str | None
    T_world_odom: np.ndarray | None
    events: list[dict[str, Any]] = field(default_factory=list)
    static_tf: dict[tuple[str, str], np.ndarray] = field(
        default_factory=dict
    )  # (parent, child) -> (4, 4)
    world_seed: int = 0  # the mine's roughness depends on it

    def mission_end(self) -> dict[str, Any] | None:
        """The simulator's mission_end event (collisions, distance_m, reason), if any."""
        return next((e for e in self.events if e.get("kind") == "mission_end"), None)


def T_from_xyzyaw(d: dict[str, float]) -> np.ndarray:
    """(4, 4) pose from an event's {x, y, z, yaw} (m, rad; missing keys are 0): yaw about z."""
    T = np.eye(4)
    c, s = np.cos(d.get("yaw", 0.0)), np.sin(d.get("yaw", 0.0))
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [d.get("x", 0.0), d.get("y", 0.0), d.get("z", 0.0)]
    return T


def read_bag_truth(bag: str | Path, topic: str = GROUND_TRUTH_TOPIC) -> BagTruth:
    """Read the ground-truth topic and the events of a bag (nothing else is decoded).

    Raises:
        BagError: the bag cannot be read, or ``topic`` exists with a type other than Odometry.
    """
    from muqi_graph.io.bag import open_bag

    t_ns: list[int] = []
    poses: list[tuple[float, ...]] = []
    events: list[dict[str, Any]] = []
    static: dict[tuple[str, str], np.ndarray] = {}
    with open_bag(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        if topic in types and types[topic] != rm.ODOMETRY:
            raise BagError(f"{bag}: topic {topic}: type {types[topic]}, expected {rm.ODOMETRY}")
        conns = [c for c in reader.connections if c.topic in (topic, EVENTS_TOPIC, "/tf_static")]
        fast = bool(getattr(reader, "is2", False))
        try:
            for conn, _log, raw in reader.messages(connections=conns):
                if conn.topic == topic:
                    if fast:
                        stamp, _f, _c, pose = cdr.decode_odometry_pose(raw)
                    else:
                        m = reader.deserialize(raw, conn.msgtype)
                        p, q = m.pose.pose.position, m.pose.pose.orientation
                        stamp, pose = (
                            rm.stamp_ns(m.header.stamp),
                            (p.x, p.y, p.z, q.x, q.y, q.z, q.w),
                        )
                    t_ns.append(stamp)
                    poses.append(pose)
                elif conn.topic == "/tf_static":
                    for tr in reader.deserialize(raw, conn.msgtype).transforms:
                        r, p = tr.transform.rotation, tr.transform.translation
                        T = np.eye(4)
                        T[:3, :3] = Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix()
                        T[:3, 3] = [p.x, p.y, p.z]
                        static[(tr.header.frame_id, tr.child_frame_id)] = T
                else:
                    try:
                        events.append(json.loads(reader.deserialize(raw, conn.msgtype).data))
                    except (ValueError, AttributeError):
                        pass
        except BagError:
            raise
        except Exception as exc:  # rosbags raises many types on corrupt data
            raise BagError(
                f"{bag}: bag is corrupt or truncated while reading ({type(exc).__name__}: {exc})"
            ) from None
    traj = None
    if t_ns:
        t = np.array(t_ns, dtype=np.int64)
        p = np.array(poses, dtype=np.float64)
        order = np.argsort(t, kind="stable")
        traj = Trajectory(t[order] / 1e9, p[order, :3], p[order, 3:], f"{bag}:{topic}")
    start = next((e for e in events if e.get("kind") == "mission_start"), None)
    world = start.get("world") if start else None
    T_wo = T_from_xyzyaw(start["T_world_odom"]) if start and "T_world_odom" in start else None
    return BagTruth(
        traj, world, T_wo, events, static, int(start.get("world_seed", 0)) if start else 0
    )


def transform(traj: Trajectory, T: np.ndarray) -> Trajectory:
    """``traj`` with every pose left-multiplied by ``T`` (4, 4): a change of the fixed frame."""
    P = T @ traj.poses()
    return Trajectory(traj.t, P[:, :3, 3], Rotation.from_matrix(P[:, :3, :3]).as_quat(), traj.name)


def load_trajectory(
    path: str | Path, topic: str = GROUND_TRUTH_TOPIC, odom_frame: bool = False
) -> Trajectory:
    """A TUM file, or a bag's ground truth (``topic``; with ``odom_frame`` expressed in the bag's
    odometry frame via ``T_world_odom``, as ``muqi process`` estimates are).

    Raises:
        InputError: the file cannot be read, or the bag has no ground truth.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: not found")
    if is_bag(p):
        truth = read_bag_truth(p, topic)
        if truth.trajectory is None:
            raise InputError(f"{p}: no ground truth (topic {topic} is not in the bag)")
        if odom_frame and truth.T_world_odom is not None:
            return transform(truth.trajectory, np.linalg.inv(truth.T_world_odom))
        return truth.trajectory
    t, xyz, quat = read_tum(p)
    return Trajectory(t, xyz, quat, str(p))
