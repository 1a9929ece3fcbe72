"""The Kobuki serial protocol (Yujin, "Kobuki protocol specification", kobuki_driver appendix),
as pure functions on bytes.

Frame: ``AA 55 len payload checksum``; ``len`` = bytes of payload; checksum = XOR of ``len`` and
every payload byte. The payload is a sequence of sub-payloads ``id len data``. Multi-byte fields
are little endian.

Feedback (robot -> host, every 20 ms):

* Basic Sensor Data, id 0x01, 15 bytes: u16 timestamp (ms, wraps at 65536), u8 bumper
  (1 right, 2 centre, 4 left), u8 wheel drop (1 right, 2 left), u8 cliff (1 right, 2 centre,
  4 left), u16 left encoder, u16 right encoder (ticks, wrap at 65536), s8 left PWM, s8 right PWM,
  u8 buttons, u8 charger, u8 battery (0.1 V), u8 over-current flags.
* Inertial Sensor Data, id 0x04, 7 bytes: s16 angle (0.01 deg), s16 angle rate (0.01 deg/s),
  3 unused bytes.

Command (host -> robot): Base Control, id 0x01, 4 bytes: s16 speed (mm/s), s16 radius (mm);
radius 0 = straight, radius 1 = turn in place (speed = wheel speed, positive counter-clockwise).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

HEADER = b"\xaa\x55"
ID_BASIC_SENSOR = 0x01
ID_INERTIA = 0x04
ID_BASE_CONTROL = 0x01
LEN_BASIC_SENSOR = 15
LEN_INERTIA = 7
LEN_BASE_CONTROL = 4

BUMPER_RIGHT, BUMPER_CENTRE, BUMPER_LEFT = 1, 2, 4
WHEEL_DROP_RIGHT, WHEEL_DROP_LEFT = 1, 2
CLIFF_RIGHT, CLIFF_CENTRE, CLIFF_LEFT = 1, 2, 4
MAX_FRAME_PAYLOAD = 255


class ProtocolError(ValueError):
    """Bytes that are not a valid Kobuki frame or sub-payload."""


def checksum(length_and_payload: bytes) -> int:
    """XOR of the length byte and the payload."""
    c = 0
    for b in length_and_payload:
        c ^= b
    return c


def encode_frame(payload: bytes) -> bytes:
    """``AA 55 len payload xor``."""
    if not 0 < len(payload) <= MAX_FRAME_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes")
    body = bytes((len(payload),)) + payload
    return HEADER + body + bytes((checksum(body),))


def split_subpayloads(payload: bytes) -> list[tuple[int, bytes]]:
    """[(id, data)] of a frame payload.

    Raises:
        ProtocolError: a sub-payload runs past the end of the payload.
    """
    out: list[tuple[int, bytes]] = []
    i = 0
    while i < len(payload):
        if i + 2 > len(payload):
            raise ProtocolError(f"sub-payload header cut at byte {i}")
        sid, n = payload[i], payload[i + 1]
        if i + 2 + n > len(payload):
            raise ProtocolError(f"sub-payload 0x{sid:02X} of {n} bytes runs past the payload")
        out.append((sid, bytes(payload[i + 2 : i + 2 + n])))
        i += 2 + n
    return out


@dataclass(frozen=True)
class BasicSensorData:
    """Sub-payload 0x01 of the feedback."""

    timestamp_ms: int
    bumper: int
    wheel_drop: int
    cliff: int
    left_encoder: int
    right_encoder: int
    left_pwm: int
    right_pwm: int
    buttons: int
    charger: int
    battery: int
    over_current: int

    @property
    def battery_v(self) -> float:
        """Battery voltage, V (the field is in 0.1 V)."""
        return self.battery / 10.0


_BASIC = struct.Struct("<HBBBHHbbBBBB")
_INERTIA = struct.Struct("<hh3s")


def decode_basic(data: bytes) -> BasicSensorData:
    """Basic Sensor Data of its 15-byte sub-payload (without id and length)."""
    if len(data) != LEN_BASIC_SENSOR:
        raise ProtocolError(f"basic sensor data: {len(data)} bytes, expected {LEN_BASIC_SENSOR}")
    return BasicSensorData(*_BASIC.unpack(data))


def encode_basic(d: BasicSensorData) -> bytes:
    """Basic Sensor Data sub-payload with its id and length (emulator side)."""
    return bytes((ID_BASIC_SENSOR, LEN_BASIC_SENSOR)) + _BASIC.pack(
        d.timestamp_ms & 0xFFFF,
        d.bumper,
        d.wheel_drop,
        d.cliff,
        d.left_encoder & 0xFFFF,
        d.right_encoder & 0xFFFF,
        d.left_pwm,
        d.right_pwm,
        d.buttons,
        d.charger,
        d.battery,
        d.over_current,
    )


@dataclass(frozen=True)
class Inertia:
    """Sub-payload 0x04: gyro heading (rad, counter-clockwise) and rate (rad/s)."""

    angle: float
    rate: float


def decode_inertia(data: bytes) -> Inertia:
    """Inertia (angle, rate in rad, rad/s) of its 7-byte sub-payload (without id and length)."""
    if len(data) != LEN_INERTIA:
        raise ProtocolError(f"inertia: {len(data)} bytes, expected {LEN_INERTIA}")
    a, r, _ = _INERTIA.unpack(data)
    return Inertia(math.radians(a / 100.0), math.radians(r / 100.0))


def encode_inertia(angle: float, rate: float) -> bytes:
    """Inertia sub-payload with its id and length of ``angle`` rad and ``rate`` rad/s (emulator
    side)."""
    a = (math.degrees(angle) + 180.0) % 360.0 - 180.0
    r = max(-32768, min(32767, int(round(math.degrees(rate) * 100))))
    return bytes((ID_INERTIA, LEN_INERTIA)) + _INERTIA.pack(int(round(a * 100)), r, b"\0\0\0")


# -- Base Control ------------------------------------------------------------------------------
EPS = 1e-4


def base_control_from_twist(v: float, w: float, wheel_separation: float) -> tuple[int, int]:
    """(speed mm/s, radius mm) of the Base Control command for body speeds v (m/s), w (rad/s).

    Straight (|w| ~ 0): radius 0, speed = v. Turn in place (|v| ~ 0, or |radius| <= 1 mm):
    radius 1, speed = w * b / 2 (the wheel speed; its sign gives the direction). Otherwise
    radius = v / w and speed is the speed of the outer wheel, (radius +- b/2) * w, as the
    firmware expects.
    """
    b_mm = wheel_separation * 1000.0
    if abs(w) < EPS:
        return _s16(1000.0 * v), 0
    radius = 1000.0 * v / w
    if abs(v) < EPS or abs(radius) <= 1.0:
        return _s16(1000.0 * wheel_separation * w / 2.0), 1
    speed = (radius + b_mm / 2.0) * w if radius > 0 else (radius - b_mm / 2.0) * w
    return _s16(speed), _s16(radius)


def twist_from_base_control(
    speed_mm: int, radius_mm: int, wheel_separation: float
) -> tuple[float, float]:
    """Inverse of :func:`base_control_from_twist` (what the firmware drives): (v m/s, w rad/s)."""
    b_mm = wheel_separation * 1000.0
    if radius_mm == 0:
        return speed_mm / 1000.0, 0.0
    if radius_mm == 1:
        return 0.0, 2.0 * speed_mm / b_mm
    outer = radius_mm + b_mm / 2.0 if radius_mm > 0 else radius_mm - b_mm / 2.0
    w = speed_mm / outer
    return radius_mm * w / 1000.0, w


def _s16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def encode_base_control(speed_mm: int, radius_mm: int) -> bytes:
    """Whole frame: ``AA 55 06 01 04 speed radius xor``."""
    return encode_frame(
        bytes((ID_BASE_CONTROL, LEN_BASE_CONTROL)) + struct.pack("<hh", speed_mm, radius_mm)
    )


def decode_base_control(data: bytes) -> tuple[int, int]:
    """(speed mm/s, radius mm) of a Base Control payload (emulator side)."""
    if len(data) != LEN_BASE_CONTROL:
        raise ProtocolError(f"base control: {len(data)} bytes, expected {LEN_BASE_CONTROL}")
    return struct.unpack("<hh", data)


# -- stream parser -----------------------------------------------------------------------------
class FrameParser:
    """Cuts a byte stream into valid frame payloads; resyncs on the next ``AA 55`` after any bad
    length, checksum or sub-payload layout (dropping one byte at a time)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage_bytes = 0
        self.bad_frames = 0

    def reset(self) -> None:
        """Drop the buffered bytes (after a reconnect)."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[bytes]:
        """Valid frame payloads (without header, length and checksum) completed by ``data``."""
        self._buf += data
        buf = self._buf
        out: list[bytes] = []
        while True:
            i = buf.find(HEADER)
            if i < 0:
                keep = 1 if buf and buf[-1] == 0xAA else 0
                self.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if i:
                self.garbage_bytes += i
                del buf[:i]
            if len(buf) < 3:
                return out
            n = buf[2]
            if len(buf) < 3 + n + 1:
                return out
            body = bytes(buf[2 : 3 + n])
            ok = n >= 3 and checksum(body) == buf[3 + n]
            if ok:
                try:
                    split_subpayloads(body[1:])
                except ProtocolError:
                    ok = False
            if not ok:
                self.bad_frames += 1
                self.garbage_bytes += 1
                del buf[:1]
                continue
            out.append(body[1:])
            del buf[: 3 + n + 1]
