"""Build and read standard ROS 2 messages with rosbags' type store (ROS 2 Humble definitions).

Only this module and :mod:`muqi_graph.io.bag` know rosbags' message classes; the rest of the
package passes plain numbers and numpy arrays.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

LASER_SCAN = "sensor_msgs/msg/LaserScan"
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TWIST = "geometry_msgs/msg/Twist"
STRING = "std_msgs/msg/String"
FLOAT32 = "std_msgs/msg/Float32"
FLOAT64 = "std_msgs/msg/Float64"
INT32 = "std_msgs/msg/Int32"

# message types a tilt source may have, and how the offline side reads each (the one table both
# `muqi bag info` and the ingest use)
TILT_TYPES = {JOINT_STATE: "joint_state", FLOAT32: "float", FLOAT64: "float", INT32: "int32"}


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The shared rosbags type store with the ROS 2 Humble message definitions."""
    return get_typestore(Stores.ROS2_HUMBLE)


def _t(name: str) -> Any:
    return typestore().types[name]


def stamp(t_ns: int) -> Any:
    """builtin_interfaces/Time of an integer nanosecond stamp."""
    return _t("builtin_interfaces/msg/Time")(
        sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000)
    )


def stamp_ns(time_msg: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(time_msg.sec) * 1_000_000_000 + int(time_msg.nanosec)


def bare_frame(frame_id: str) -> str:
    """A frame id without the leading slash ROS 1 bags often carry (tf2 strips it too)."""
    return frame_id.lstrip("/")


def header(t_ns: int, frame_id: str) -> Any:
    """std_msgs/Header."""
    return _t("std_msgs/msg/Header")(stamp=stamp(t_ns), frame_id=frame_id)


def _vec3(x: float, y: float, z: float) -> Any:
    return _t("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _quat(q: tuple[float, float, float, float]) -> Any:
    return _t("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3])


def transform_stamped(
    t_ns: int,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    q: tuple[float, float, float, float],
) -> Any:
    """geometry_msgs/TransformStamped of ``child`` in ``parent`` (translation m, quaternion
    xyzw)."""
    return _t("geometry_msgs/msg/TransformStamped")(
        header=header(t_ns, parent),
        child_frame_id=child,
        transform=_t("geometry_msgs/msg/Transform")(translation=_vec3(*xyz), rotation=_quat(q)),
    )


def tf_message(transforms: list[Any]) -> Any:
    """tf2_msgs/TFMessage."""
    return _t(TF_MESSAGE)(transforms=transforms)


def laser_scan(
    t_ns: int,
    frame_id: str,
    angle_min: float,
    angle_increment: float,
    time_increment: float,
    scan_time: float,
    range_min: float,
    range_max: float,
    ranges: np.ndarray,
    intensities: np.ndarray,
) -> Any:
    """sensor_msgs/LaserScan; ``angle_max`` is the bearing of the last beam (REP-103)."""
    n = len(ranges)
    return _t(LASER_SCAN)(
        header=header(t_ns, frame_id),
        angle_min=float(angle_min),
        angle_max=float(angle_min + (n - 1) * angle_increment),
        angle_increment=float(angle_increment),
        time_increment=float(time_increment),
        scan_time=float(scan_time),
        range_min=float(range_min),
        range_max=float(range_max),
        ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.asarray(intensities, dtype=np.float32),
    )


def joint_state(t_ns: int, names: list[str], position: list[float], velocity: list[float]) -> Any:
    """sensor_msgs/JointState (position rad, velocity rad/s, no effort)."""
    return _t(JOINT_STATE)(
        header=header(t_ns, ""),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )


def odometry(
    t_ns: int,
    frame_id: str,
    child: str,
    xyz: tuple[float, float, float],
    q: tuple[float, float, float, float],
    v: float,
    w: float,
    pose_cov_diag: tuple[float, ...] = (1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-3),
    twist_cov_diag: tuple[float, ...] = (1e-4, 1e6, 1e6, 1e6, 1e6, 1e-3),
) -> Any:
    """nav_msgs/Odometry of a planar base; twist in the child frame (v along x, w about z)."""
    pose_cov = np.zeros(36)
    pose_cov[::7] = pose_cov_diag
    twist_cov = np.zeros(36)
    twist_cov[::7] = twist_cov_diag
    pose = _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
        orientation=_quat(q),
    )
    twist = _t("geometry_msgs/msg/Twist")(linear=_vec3(v, 0, 0), angular=_vec3(0, 0, w))
    return _t(ODOMETRY)(
        header=header(t_ns, frame_id),
        child_frame_id=child,
        pose=_t("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=pose_cov),
        twist=_t("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=twist_cov),
    )


def imu(
    t_ns: int,
    frame_id: str,
    q: tuple[float, float, float, float],
    angular_velocity: tuple[float, float, float],
    linear_acceleration: tuple[float, float, float],
    orientation_cov: tuple[float, ...] = (0.0,) * 9,
    angular_velocity_cov: tuple[float, ...] = (0.0,) * 9,
    linear_acceleration_cov: tuple[float, ...] = (0.0,) * 9,
) -> Any:
    """sensor_msgs/Imu (quaternion xyzw, rad/s, m/s^2; covariances 9 row-major values each)."""
    return _t(IMU)(
        header=header(t_ns, frame_id),
        orientation=_quat(q),
        orientation_covariance=np.asarray(orientation_cov, dtype=np.float64),
        angular_velocity=_vec3(*angular_velocity),
        angular_velocity_covariance=np.asarray(angular_velocity_cov, dtype=np.float64),
        linear_acceleration=_vec3(*linear_acceleration),
        linear_acceleration_covariance=np.asarray(linear_acceleration_cov, dtype=np.float64),
    )


def twist(v: float, w: float) -> Any:
    """geometry_msgs/Twist of a planar command."""
    return _t(TWIST)(linear=_vec3(v, 0, 0), angular=_vec3(0, 0, w))


def string(text: str) -> Any:
    """std_msgs/String."""
    return _t(STRING)(data=text)


def serialize(msg: Any) -> memoryview:
    """CDR bytes of a message."""
    return typestore().serialize_cdr(msg, msg.__msgtype__)


def deserialize(raw: bytes | memoryview, msgtype: str) -> Any:
    """Message object from CDR bytes."""
    return typestore().deserialize_cdr(raw, msgtype)
