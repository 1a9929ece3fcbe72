"""Fast CDR (little-endian XCDR1) encoders for the high-rate fixed-layout messages we record.

rosbags builds a dataclass tree per message and walks it to serialise, too slow for the
simulator's high-rate topics (profile in docs/commands.md). These encoders write the same bytes
with ``struct`` directly; ``tests/test_cdr.py`` checks them byte for byte against
``rosbags``' ``serialize_cdr``, which stays the reference (and is used for every other type).
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

_HEADER = b"\x00\x01\x00\x00"  # CDR little-endian encapsulation


class _Buf:
    __slots__ = ("parts", "pos")

    def __init__(self) -> None:
        self.parts: list[bytes] = [_HEADER]
        self.pos = 0  # offset from the end of the encapsulation header (alignment origin)

    def align(self, n: int) -> None:
        pad = (-self.pos) % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.pos += pad

    def raw(self, b: bytes) -> None:
        self.parts.append(b)
        self.pos += len(b)

    def u32(self, v: int) -> None:
        self.align(4)
        self.raw(struct.pack("<I", v))

    def time(self, t_ns: int) -> None:
        self.align(4)
        self.raw(struct.pack("<iI", t_ns // 1_000_000_000, t_ns % 1_000_000_000))

    def string(self, s: str) -> None:
        data = s.encode() + b"\x00"
        self.u32(len(data))
        self.raw(data)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _time(t_ns: int) -> bytes:
    return _TIME.pack(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


@lru_cache(maxsize=64)
def _after_time(*strings: str, align_to: int = 8) -> bytes:
    """The constant bytes after a header's stamp: the strings, then padding to ``align_to``."""
    b = _Buf()
    b.time(0)
    for s in strings:
        b.string(s)
    b.align(align_to)
    return b.bytes()[len(_HEADER) + 8 :]


_TIME = struct.Struct("<iI")
_D7 = struct.Struct("<7d")
_D6 = struct.Struct("<6d")
_D9 = struct.Struct("<9d")
_D4 = struct.Struct("<4d")
_D3 = struct.Struct("<3d")
_D1 = struct.Struct("<d")


@lru_cache(maxsize=16)
def _doubles(vals: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(vals)}d", *vals)


def odometry(
    t_ns: int,
    frame_id: str,
    child: str,
    xyz: tuple[float, float, float],
    q: tuple[float, float, float, float],
    v: float,
    w: float,
    pose_cov: tuple[float, ...],
    twist_cov: tuple[float, ...],
) -> bytes:
    """nav_msgs/Odometry; covariances as 36 row-major values each."""
    return b"".join(
        (
            _HEADER,
            _time(t_ns),
            _after_time(frame_id, child),
            _D7.pack(*xyz, *q),
            _doubles(pose_cov),
            _D6.pack(v, 0.0, 0.0, 0.0, 0.0, w),
            _doubles(twist_cov),
        )
    )


_F7 = struct.Struct("<7f")
_U32 = struct.Struct("<I")


def laser_scan(
    t_ns: int,
    frame_id: str,
    meta: tuple[float, float, float, float, float, float, float],
    ranges: np.ndarray,
    intensities: np.ndarray,
) -> bytes:
    """sensor_msgs/LaserScan; ``meta`` = (angle_min, angle_max, angle_increment, time_increment,
    scan_time, range_min, range_max), written as float32; ``ranges``, ``intensities`` (N,)
    written as float32 sequences (the header's string leaves the offset 4-aligned, so the
    floats and the sequence lengths need no padding after it)."""
    import numpy as np

    r = np.ascontiguousarray(ranges, dtype="<f4")
    i = np.ascontiguousarray(intensities, dtype="<f4")
    return b"".join(
        (
            _HEADER,
            _time(t_ns),
            _after_time(frame_id, align_to=4),
            _F7.pack(*meta),
            _U32.pack(len(r)),
            r.tobytes(),
            _U32.pack(len(i)),
            i.tobytes(),
        )
    )


def tf_single(
    t_ns: int,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    q: tuple[float, float, float, float],
) -> bytes:
    """tf2_msgs/TFMessage holding one TransformStamped."""
    # sequence length 1 (4 bytes) comes before the stamp, so the stamp sits at offset 4
    return b"".join(
        (_HEADER, b"\x01\x00\x00\x00", _time(t_ns), _tf_tail(parent, child), _D7.pack(*xyz, *q))
    )


@lru_cache(maxsize=16)
def _tf_tail(parent: str, child: str) -> bytes:
    b = _Buf()
    b.u32(1)
    b.time(0)
    b.string(parent)
    b.string(child)
    b.align(8)
    return b.bytes()[len(_HEADER) + 12 :]


@lru_cache(maxsize=16)
def _joint_parts(name: str) -> tuple[bytes, bytes]:
    b = _Buf()
    b.time(0)
    b.string("")
    b.u32(1)
    b.string(name)
    b.u32(1)
    b.align(8)
    first = b.bytes()[len(_HEADER) + 8 :]
    # after one double the position is 8-aligned again, so the middle part is fixed too
    mid = b"\x01\x00\x00\x00" + b"\x00" * 4
    return first, mid


def joint_state_single(t_ns: int, name: str, position: float, velocity: float) -> bytes:
    """sensor_msgs/JointState with one joint, no effort, empty frame_id."""
    first, mid = _joint_parts(name)
    return b"".join(
        (_HEADER, _time(t_ns), first, _D1.pack(position), mid, _D1.pack(velocity), b"\x00" * 4)
    )


def twist(v: float, w: float) -> bytes:
    """geometry_msgs/Twist of a planar command."""
    return _HEADER + _D6.pack(v, 0.0, 0.0, 0.0, 0.0, w)


def imu(
    t_ns: int,
    frame_id: str,
    q: tuple[float, float, float, float],
    angular_velocity: tuple[float, float, float],
    linear_acceleration: tuple[float, float, float],
    orientation_cov: tuple[float, ...],
    angular_velocity_cov: tuple[float, ...],
    linear_acceleration_cov: tuple[float, ...],
) -> bytes:
    """sensor_msgs/Imu: orientation quaternion (x, y, z, w), angular velocity rad/s and linear
    acceleration m/s^2 in ``frame_id``; covariances as 9 row-major values each (REP 145: -1 in
    the first element = that quantity is not provided)."""
    return b"".join(
        (
            _HEADER,
            _time(t_ns),
            _after_time(frame_id),
            _D4.pack(*q),
            _D9.pack(*orientation_cov),
            _D3.pack(*angular_velocity),
            _D9.pack(*angular_velocity_cov),
            _D3.pack(*linear_acceleration),
            _D9.pack(*linear_acceleration_cov),
        )
    )


# -- decoding -------------------------------------------------------------------------------------
# rosbags' generic deserialiser builds a dataclass tree for each message, slow over a mission's
# Odometry/JointState/LaserScan messages (profile in docs/commands.md). These read just the
# fields the back end needs from CDR bytes; tests/test_cdr.py compares them with rosbags.


class _Reader:
    __slots__ = ("data", "pos")

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = memoryview(data)[4:]  # after the encapsulation header
        self.pos = 0

    def align(self, n: int) -> None:
        self.pos += (-self.pos) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from("<I", self.data, self.pos)
        self.pos += 4
        return v

    def time_ns(self) -> int:
        self.align(4)
        sec, nsec = _TIME.unpack_from(self.data, self.pos)
        self.pos += 8
        return sec * 1_000_000_000 + nsec

    def string(self) -> str:
        n = self.u32()
        s = bytes(self.data[self.pos : self.pos + n - 1]).decode()
        self.pos += n
        return s

    def f64s(self, n: int) -> tuple[float, ...]:
        self.align(8)
        vals = struct.unpack_from(f"<{n}d", self.data, self.pos)
        self.pos += 8 * n
        return vals

    def f32s(self, n: int) -> tuple[float, ...]:
        self.align(4)
        vals = struct.unpack_from(f"<{n}f", self.data, self.pos)
        self.pos += 4 * n
        return vals

    def f32_array(self) -> np.ndarray:
        import numpy as np

        n = self.u32()
        arr = np.frombuffer(self.data, dtype="<f4", count=n, offset=self.pos).copy()
        self.pos += 4 * n
        return arr


def decode_odometry_pose(data: bytes | memoryview) -> tuple[int, str, str, tuple[float, ...]]:
    """(stamp ns, frame_id, child_frame_id, (x, y, z, qx, qy, qz, qw)) of a nav_msgs/Odometry."""
    r = _Reader(data)
    t = r.time_ns()
    frame = r.string()
    child = r.string()
    return t, frame, child, r.f64s(7)


def decode_joint_state(data: bytes | memoryview) -> tuple[int, list[str], tuple[float, ...]]:
    """(stamp ns, names, positions) of a sensor_msgs/JointState."""
    r = _Reader(data)
    t = r.time_ns()
    r.string()
    names = [r.string() for _ in range(r.u32())]
    n = r.u32()
    return t, names, r.f64s(n)


def decode_laser_scan(data: bytes | memoryview) -> tuple[int, str, tuple[float, ...], np.ndarray]:
    """(stamp ns, frame_id, (angle_min, angle_max, angle_increment, time_increment, scan_time,
    range_min, range_max), ranges float32) of a sensor_msgs/LaserScan."""
    r = _Reader(data)
    t = r.time_ns()
    frame = r.string()
    meta = r.f32s(7)
    return t, frame, meta, r.f32_array()


def decode_imu(
    data: bytes | memoryview,
) -> tuple[int, str, tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(stamp ns, frame_id, orientation (qx, qy, qz, qw), angular velocity (x, y, z) rad/s,
    linear acceleration (x, y, z) m/s^2) of a sensor_msgs/Imu (covariances skipped)."""
    r = _Reader(data)
    t = r.time_ns()
    frame = r.string()
    q = r.f64s(4)
    r.f64s(9)
    w = r.f64s(3)
    r.f64s(9)
    return t, frame, q, w, r.f64s(3)
