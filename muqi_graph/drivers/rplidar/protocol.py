"""The RPLidar serial protocol (Slamtec "RPLIDAR Interface Protocol and Application Notes" and
the SDK's ``sl_lidar_cmd.h``), as pure functions on bytes.

Request:  ``A5 cmd`` or, with a payload, ``A5 cmd size payload checksum`` where checksum is the
XOR of every byte before it (``A5``, ``cmd``, ``size`` and the payload).

Response descriptor (7 bytes): ``A5 5A`` + u32 little endian (low 30 bits: response length in
bytes, top 2 bits: send mode, 0 = single response, 1 = multiple responses) + u8 data type.

Angles on the wire are the device's own: degrees, *clockwise* seen from above, 0 at the device's
front. Distances: mm. Conversion to REP-103 happens in :mod:`.turns`.

Written by hand (not a library) because the existing Python packages lack resync, express mode or
A2 motor control (issue 8); every layout below is tested against hand-assembled bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

SYNC = 0xA5
SYNC2 = 0x5A

# commands
CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_FORCE_SCAN = 0x21
CMD_EXPRESS_SCAN = 0x82
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
CMD_GET_SAMPLERATE = 0x59
CMD_SET_MOTOR_PWM = 0xF0
CMD_GET_ACC_BOARD_FLAG = 0xFF

# response data types
ANS_DEVINFO = 0x04
ANS_HEALTH = 0x06
ANS_SAMPLERATE = 0x15
ANS_MEASUREMENT = 0x81
ANS_MEASUREMENT_CAPSULED = 0x82
ANS_ACC_BOARD_FLAG = 0xFF

SEND_MODE_SINGLE = 0
SEND_MODE_MULTI = 1

DESCRIPTOR_LEN = 7
NODE_LEN = 5  # legacy SCAN measurement node
CAPSULE_LEN = 84  # EXPRESS_SCAN capsule: 4 header bytes + 16 cabins of 5 bytes
CABINS = 16
SAMPLES_PER_CAPSULE = 2 * CABINS

HEALTH_GOOD, HEALTH_WARNING, HEALTH_ERROR = 0, 1, 2
HEALTH_NAMES = {HEALTH_GOOD: "good", HEALTH_WARNING: "warning", HEALTH_ERROR: "error"}
ACC_BOARD_MOTOR_CTRL = 0x1  # GET_ACC_BOARD_FLAG bit: motor speed is set by SET_MOTOR_PWM
DEFAULT_MOTOR_PWM = 660  # the SDK's default PWM for the A2 (0..1023)
MAX_MOTOR_PWM = 1023

# what each command answers: (data type, length, send mode); None = no answer
EXPECTED_ANSWER: dict[int, tuple[int, int, int] | None] = {
    CMD_STOP: None,
    CMD_RESET: None,
    CMD_SET_MOTOR_PWM: None,
    CMD_GET_INFO: (ANS_DEVINFO, 20, SEND_MODE_SINGLE),
    CMD_GET_HEALTH: (ANS_HEALTH, 3, SEND_MODE_SINGLE),
    CMD_GET_SAMPLERATE: (ANS_SAMPLERATE, 4, SEND_MODE_SINGLE),
    CMD_GET_ACC_BOARD_FLAG: (ANS_ACC_BOARD_FLAG, 4, SEND_MODE_SINGLE),
    CMD_SCAN: (ANS_MEASUREMENT, NODE_LEN, SEND_MODE_MULTI),
    CMD_FORCE_SCAN: (ANS_MEASUREMENT, NODE_LEN, SEND_MODE_MULTI),
    CMD_EXPRESS_SCAN: (ANS_MEASUREMENT_CAPSULED, CAPSULE_LEN, SEND_MODE_MULTI),
}


class ProtocolError(ValueError):
    """Bytes that do not follow the protocol (bad sync, length, check bit or checksum)."""


# -- requests ----------------------------------------------------------------------------------
def encode_request(cmd: int, payload: bytes = b"") -> bytes:
    """Request bytes: ``A5 cmd`` or ``A5 cmd size payload xor``."""
    if not payload:
        return bytes((SYNC, cmd))
    if len(payload) > 255:
        raise ValueError("payload longer than 255 bytes")
    head = bytes((SYNC, cmd, len(payload))) + payload
    chk = 0
    for b in head:
        chk ^= b
    return head + bytes((chk,))


def decode_request(data: bytes) -> tuple[int, bytes, int]:
    """(cmd, payload, bytes used) of the request at the start of ``data`` (emulator side).

    Commands >= 0x80 carry a payload (size, payload, checksum); others are two bytes.

    Raises:
        ProtocolError: no sync byte, or a bad checksum.
        IndexError: ``data`` is too short to hold the whole request (read more).
    """
    if data[0] != SYNC:
        raise ProtocolError(f"request starts with 0x{data[0]:02X}, not 0xA5")
    cmd = data[1]
    if cmd < 0x80:
        return cmd, b"", 2
    size = data[2]
    end = 3 + size + 1
    if len(data) < end:
        raise IndexError("request incomplete")
    chk = 0
    for b in data[: end - 1]:
        chk ^= b
    if chk != data[end - 1]:
        raise ProtocolError(
            f"request 0x{cmd:02X}: checksum 0x{data[end - 1]:02X}, expected 0x{chk:02X}"
        )
    return cmd, bytes(data[3 : end - 1]), end


def express_scan_request(working_mode: int = 0) -> bytes:
    """EXPRESS_SCAN with its 5-byte payload: working mode u8 (0 = legacy express) + u16 + u16
    reserved."""
    return encode_request(CMD_EXPRESS_SCAN, struct.pack("<BHH", working_mode, 0, 0))


def set_motor_pwm_request(pwm: int) -> bytes:
    """SET_MOTOR_PWM (accessory board of the A2): u16 PWM 0..1023, 0 stops the motor."""
    if not 0 <= pwm <= MAX_MOTOR_PWM:
        raise ValueError(f"motor PWM {pwm} outside 0..{MAX_MOTOR_PWM}")
    return encode_request(CMD_SET_MOTOR_PWM, struct.pack("<H", pwm))


def acc_board_flag_request() -> bytes:
    """GET_ACC_BOARD_FLAG with its u32 reserved payload."""
    return encode_request(CMD_GET_ACC_BOARD_FLAG, struct.pack("<I", 0))


# -- response descriptors ----------------------------------------------------------------------
@dataclass(frozen=True)
class Descriptor:
    """A response descriptor: ``length`` bytes per response, ``mode`` single/multi,
    ``data_type``."""

    length: int
    mode: int
    data_type: int


def encode_descriptor(length: int, mode: int, data_type: int) -> bytes:
    """``A5 5A`` + (length | mode << 30) u32 LE + type."""
    return bytes((SYNC, SYNC2)) + struct.pack(
        "<IB", (length & 0x3FFFFFFF) | (mode << 30), data_type
    )


def decode_descriptor(data: bytes) -> Descriptor:
    """Parse 7 descriptor bytes.

    Raises:
        ProtocolError: not ``A5 5A`` or not 7 bytes.
    """
    if len(data) != DESCRIPTOR_LEN or data[0] != SYNC or data[1] != SYNC2:
        raise ProtocolError(f"not a response descriptor: {bytes(data).hex(' ')}")
    word, dtype = struct.unpack_from("<IB", data, 2)
    return Descriptor(word & 0x3FFFFFFF, word >> 30, dtype)


# -- single responses --------------------------------------------------------------------------
@dataclass(frozen=True)
class DeviceInfo:
    """GET_INFO: model id, firmware major.minor, hardware version, 16-byte serial number."""

    model: int
    firmware: tuple[int, int]
    hardware: int
    serial: bytes

    @property
    def serial_hex(self) -> str:
        """Serial number as upper-case hex (32 characters)."""
        return self.serial.hex().upper()


def decode_info(payload: bytes) -> DeviceInfo:
    """20 bytes: model u8, firmware minor u8, firmware major u8, hardware u8, serial 16 bytes."""
    if len(payload) != 20:
        raise ProtocolError(f"device info: {len(payload)} bytes, expected 20")
    model, minor, major, hw = payload[0], payload[1], payload[2], payload[3]
    return DeviceInfo(model, (major, minor), hw, bytes(payload[4:20]))


def encode_info(info: DeviceInfo) -> bytes:
    """GET_INFO response payload of ``info`` (emulator side)."""
    return bytes((info.model, info.firmware[1], info.firmware[0], info.hardware)) + info.serial[
        :16
    ].ljust(16, b"\0")


@dataclass(frozen=True)
class Health:
    """GET_HEALTH: status 0 good / 1 warning / 2 error, and the device's error code."""

    status: int
    error_code: int

    @property
    def name(self) -> str:
        """Status name: good, warning or error."""
        return HEALTH_NAMES.get(self.status, f"unknown status {self.status}")


def decode_health(payload: bytes) -> Health:
    """3 bytes: status u8, error code u16."""
    if len(payload) != 3:
        raise ProtocolError(f"health: {len(payload)} bytes, expected 3")
    status, code = struct.unpack("<BH", payload)
    return Health(status, code)


def encode_health(health: Health) -> bytes:
    """GET_HEALTH response payload of ``health`` (emulator side)."""
    return struct.pack("<BH", health.status, health.error_code)


def decode_samplerate(payload: bytes) -> tuple[int, int]:
    """4 bytes: (standard, express) time per sample, microseconds."""
    if len(payload) != 4:
        raise ProtocolError(f"sample rate: {len(payload)} bytes, expected 4")
    return struct.unpack("<HH", payload)


def decode_acc_board_flag(payload: bytes) -> int:
    """4 bytes: u32 flags (bit 0: motor speed by SET_MOTOR_PWM)."""
    if len(payload) != 4:
        raise ProtocolError(f"accessory board flag: {len(payload)} bytes, expected 4")
    return struct.unpack("<I", payload)[0]


# -- SCAN measurement nodes --------------------------------------------------------------------
@dataclass(frozen=True)
class ScanNode:
    """One legacy SCAN sample: new turn flag, quality 0..63, angle deg (clockwise), distance mm
    (0 = none)."""

    start: bool
    quality: int
    angle_deg: float
    distance_mm: float


def check_node(data: bytes) -> bool:
    """True when 5 bytes can be a SCAN node: S and !S differ and the check bit C is 1."""
    b0 = data[0]
    return ((b0 & 1) ^ ((b0 >> 1) & 1)) == 1 and (data[1] & 1) == 1


def decode_node(data: bytes) -> ScanNode:
    """byte0 = quality << 2 | !S << 1 | S; u16 LE = angle_q6 << 1 | C; u16 LE = distance_q2.

    Raises:
        ProtocolError: the sync or check bits are wrong.
    """
    if len(data) != NODE_LEN or not check_node(data):
        raise ProtocolError(f"bad SCAN node {bytes(data).hex(' ')}")
    angle_c, dist_q2 = struct.unpack_from("<HH", data, 1)
    return ScanNode(bool(data[0] & 1), data[0] >> 2, (angle_c >> 1) / 64.0, dist_q2 / 4.0)


def encode_node(start: bool, quality: int, angle_deg: float, distance_mm: float) -> bytes:
    """Legacy SCAN node (5 bytes) of one sample: angle in degrees, distance in mm (emulator
    side)."""
    s = 1 if start else 0
    angle_q6 = int(round(angle_deg * 64.0)) % (360 * 64)
    dist_q2 = min(int(round(distance_mm * 4.0)), 0xFFFF)
    return struct.pack(
        "<BHH", (min(quality, 63) << 2) | ((1 - s) << 1) | s, (angle_q6 << 1) | 1, dist_q2
    )


def decode_nodes(data: bytes) -> np.ndarray:
    """Vectorised decode of whole, already checked nodes: (N, 4) float [start, quality, angle deg,
    mm]."""
    a = np.frombuffer(data, dtype=np.uint8).reshape(-1, NODE_LEN)
    start = (a[:, 0] & 1).astype(np.float64)
    quality = (a[:, 0] >> 2).astype(np.float64)
    angle_q6 = (a[:, 1].astype(np.uint16) | (a[:, 2].astype(np.uint16) << 8)) >> 1
    dist_q2 = a[:, 3].astype(np.uint16) | (a[:, 4].astype(np.uint16) << 8)
    return np.stack([start, quality, angle_q6 / 64.0, dist_q2 / 4.0], axis=1)


# -- EXPRESS_SCAN capsules ---------------------------------------------------------------------
@dataclass(frozen=True)
class Capsule:
    """One express capsule: start angle (deg, clockwise), new-scan flag, 32 distances (mm) and
    32 angle compensations dtheta (deg), in sample order (cabin k gives samples 2k and 2k+1)."""

    start_angle_deg: float
    start_angle_q6: int
    new_scan: bool
    distances_mm: np.ndarray
    dtheta_q3: np.ndarray


def capsule_checksum(data: bytes) -> int:
    """XOR of bytes 2..83 (everything after the two sync/checksum bytes)."""
    chk = 0
    for b in data[2:CAPSULE_LEN]:
        chk ^= b
    return chk


def check_capsule(data: bytes) -> bool:
    """Sync nibbles 0xA (byte 0) and 0x5 (byte 1) and the split checksum (low nibble in byte 0,
    high nibble in byte 1) match."""
    if len(data) != CAPSULE_LEN or data[0] >> 4 != 0xA or data[1] >> 4 != 0x5:
        return False
    return ((data[0] & 0xF) | ((data[1] & 0xF) << 4)) == capsule_checksum(data)


def decode_capsule(data: bytes) -> Capsule:
    """Layout: sync1|chk_lo, sync2|chk_hi, u16 start_angle_q6 | S << 15, then 16 cabins of
    (u16 distance1, u16 distance2, u8 dtheta1_lo | dtheta2_lo << 4), where each distance word is
    distance_mm << 2 | dtheta_hi (2 bits); dtheta is 6 bits, q3 degrees.

    Raises:
        ProtocolError: bad sync nibbles or checksum.
    """
    if not check_capsule(data):
        raise ProtocolError("bad express capsule (sync or checksum)")
    word = struct.unpack_from("<H", data, 2)[0]
    cab = np.frombuffer(data, dtype=np.uint8, offset=4).reshape(CABINS, 5).astype(np.uint16)
    d1 = cab[:, 0] | (cab[:, 1] << 8)
    d2 = cab[:, 2] | (cab[:, 3] << 8)
    off = cab[:, 4]
    th1 = (off & 0xF) | ((d1 & 0x3) << 4)
    th2 = (off >> 4) | ((d2 & 0x3) << 4)
    dist = np.stack([d1 >> 2, d2 >> 2], axis=1).reshape(-1).astype(np.float64)
    dth = np.stack([th1, th2], axis=1).reshape(-1).astype(np.int64)
    q6 = word & 0x7FFF
    return Capsule(q6 / 64.0, q6, bool(word >> 15), dist, dth)


def encode_capsule(
    start_angle_deg: float, new_scan: bool, distances_mm: np.ndarray, dtheta_q3: np.ndarray
) -> bytes:
    """Bytes of one capsule (emulator side); 32 distances (mm, < 16384) and dtheta (0..63, q3
    deg)."""
    q6 = int(round(start_angle_deg * 64.0)) % (360 * 64)
    dist = np.clip(np.asarray(distances_mm, dtype=np.int64), 0, 0x3FFF)
    dth = np.asarray(dtheta_q3, dtype=np.int64) & 0x3F
    body = bytearray(struct.pack("<H", q6 | (0x8000 if new_scan else 0)))
    for k in range(CABINS):
        i, j = 2 * k, 2 * k + 1
        body += struct.pack(
            "<HHB",
            int((dist[i] << 2) | (dth[i] >> 4)),
            int((dist[j] << 2) | (dth[j] >> 4)),
            int((dth[i] & 0xF) | ((dth[j] & 0xF) << 4)),
        )
    chk = 0
    for b in body:
        chk ^= b
    return bytes((0xA0 | (chk & 0xF), 0x50 | (chk >> 4))) + bytes(body)


def capsule_samples(current: Capsule, next_start_q6: int) -> tuple[np.ndarray, np.ndarray]:
    """Angles (deg, clockwise, in [0, 360)) and distances (mm) of the 32 samples of ``current``.

    The SDK's rule: the capsule's samples spread evenly from its start angle toward the *next*
    capsule's start angle (+360 deg when that wraps), sample i at
    ``start + i * diff / 32 - dtheta_i``. So a capsule is decoded only when the next one is in.
    The SDK treats dtheta as an unsigned 6-bit q3 value; so do we.
    """
    start = current.start_angle_q6 / 64.0
    diff = (next_start_q6 - current.start_angle_q6) / 64.0
    if next_start_q6 < current.start_angle_q6:
        diff += 360.0
    i = np.arange(SAMPLES_PER_CAPSULE)
    angles = np.mod(start + diff * i / SAMPLES_PER_CAPSULE - current.dtheta_q3 / 8.0, 360.0)
    return angles, current.distances_mm
