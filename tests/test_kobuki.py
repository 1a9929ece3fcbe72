"""Kobuki protocol, odometry and driver safety, against frames assembled by hand from the
Kobuki protocol specification (header AA 55, length, sub-payloads, XOR checksum)."""

from __future__ import annotations

import math
import os
import time

import pytest

from muqi_graph.drivers.kobuki import protocol as kp
from muqi_graph.drivers.kobuki.driver import KobukiDriver
from muqi_graph.drivers.kobuki.odometry import TickOdometry, tick_delta
from muqi_graph.drivers.settings import BaseDriverConfig
from muqi_graph.hardware.settings import RobotConfig

H = bytes.fromhex
B = 0.230

# basic sensor data: ts 0xFFF0, no bumper/drop/cliff, left 0xFFFE, right 0x0002, pwm 0 0,
# buttons 0, charger 0, battery 0xA0 (16.0 V), over-current 0; then inertia: 90.00 deg, -1.00 deg/s
BASIC_1 = H("01 0F F0 FF 00 00 00 FE FF 02 00 00 00 00 00 A0 00")
INERTIA_1 = H("04 07 28 23 9C FF 00 00 00")
FRAME_1 = (
    H("AA 55 1A") + BASIC_1 + INERTIA_1 + H("D3")
)  # 26 payload bytes; xor of 1A + payload = D3
# 20 ms later (timestamp wrapped to 0x0004): left 0x0002 (+4 ticks across the wrap), right 0x0006 (+4), bumper centre
BASIC_2_BUMPED = H("01 0F 04 00 02 00 00 02 00 06 00 00 00 00 00 A0 00")


def frame(payload: bytes) -> bytes:
    c = len(payload)
    for b in payload:
        c ^= b
    return H("AA 55") + bytes((len(payload),)) + payload + bytes((c,))


def test_feedback_frame_hand_assembled() -> None:
    ps = kp.FrameParser()
    payloads = ps.feed(FRAME_1)
    assert len(payloads) == 1
    subs = dict(kp.split_subpayloads(payloads[0]))
    d = kp.decode_basic(subs[kp.ID_BASIC_SENSOR])
    assert (d.timestamp_ms, d.left_encoder, d.right_encoder, d.battery_v) == (
        0xFFF0,
        0xFFFE,
        2,
        16.0,
    )
    assert (d.bumper, d.wheel_drop, d.cliff) == (0, 0, 0)
    g = kp.decode_inertia(subs[kp.ID_INERTIA])
    assert g.angle == pytest.approx(math.pi / 2) and g.rate == pytest.approx(math.radians(-1.0))
    assert kp.encode_frame(BASIC_1 + INERTIA_1) == FRAME_1
    assert kp.encode_basic(d) == BASIC_1
    assert kp.encode_inertia(g.angle, g.rate) == INERTIA_1


def test_base_control_hand_assembled() -> None:
    # straight 100 mm/s: AA 55 06 | 01 04 | 64 00 | 00 00 | 06^01^04^64 = 67
    assert kp.encode_base_control(*kp.base_control_from_twist(0.1, 0.0, B)) == H(
        "AA 55 06 01 04 64 00 00 00 67"
    )
    # turn in place at 1 rad/s: radius 1, speed = 1000 * 0.23 * 1 / 2 = 115 = 0x73
    assert kp.encode_base_control(*kp.base_control_from_twist(0.0, 1.0, B)) == H(
        "AA 55 06 01 04 73 00 01 00 71"
    )
    # clockwise in place: speed -115 = 0xFF8D, radius still 1
    assert kp.encode_base_control(*kp.base_control_from_twist(0.0, -1.0, B)) == H(
        "AA 55 06 01 04 8D FF 01 00 70"
    )
    # arc v = 0.2, w = 1: radius 200 mm, speed of the outer wheel (200 + 115) * 1 = 315 = 0x013B
    assert kp.encode_base_control(*kp.base_control_from_twist(0.2, 1.0, B)) == H(
        "AA 55 06 01 04 3B 01 C8 00 F1"
    )
    # stop
    assert kp.encode_base_control(0, 0) == H("AA 55 06 01 04 00 00 00 00 03")


@pytest.mark.parametrize(
    "v, w",
    [(0.3, 0.0), (0.0, 0.7), (0.0, -2.0), (0.2, 1.0), (0.25, -0.4), (-0.1, 0.3), (-0.2, -0.5)],
)
def test_base_control_round_trip(v: float, w: float) -> None:
    speed, radius = kp.base_control_from_twist(v, w, B)
    v2, w2 = kp.twist_from_base_control(speed, radius, B)
    assert v2 == pytest.approx(v, abs=2e-3) and w2 == pytest.approx(w, abs=1e-2)


def test_parser_resync_bad_checksum_and_garbage() -> None:
    ps = kp.FrameParser()
    bad = bytearray(FRAME_1)
    bad[-1] ^= 0x01  # bad checksum
    cut = frame(BASIC_1)[:-1] + H("00")  # wrong checksum too
    stream = H("00 AA 12 55") + bytes(bad) + cut + FRAME_1 + H("AA")
    out = ps.feed(stream)
    assert out == [BASIC_1 + INERTIA_1]
    assert ps.bad_frames >= 2
    # the trailing AA is kept: the rest of a frame completes it
    assert ps.feed(frame(BASIC_2_BUMPED)[1:]) == [BASIC_2_BUMPED]


def test_parser_rejects_inconsistent_subpayload_lengths() -> None:
    ps = kp.FrameParser()
    broken = H("01 10") + BASIC_1[2:]  # claims 16 data bytes, frame holds 15
    assert ps.feed(frame(broken) + FRAME_1) == [BASIC_1 + INERTIA_1]


def test_tick_wrap_and_odometry() -> None:
    assert tick_delta(0x0002, 0xFFFE) == 4
    assert tick_delta(0xFFFE, 0x0002) == -4
    assert tick_delta(100, 100) == 0
    robot = RobotConfig()
    odo = TickOdometry(robot)
    odo.update(0xFFF0, 0xFFFE, 2)
    odo.update(0x0004, 0x0002, 0x0006)  # +4 ticks each over 20 ms across both wraps
    d = 4 * 2 * math.pi * 0.035 / 2578.33
    assert odo.x == pytest.approx(d) and odo.yaw == pytest.approx(0.0)
    assert odo.v == pytest.approx(d / 0.020)
    # one full wheel turn of the right wheel only, in 100 frames: yaw = 2 pi r / b
    odo2 = TickOdometry(robot)
    left, right = 1000, 65000
    odo2.update(0, left, right)
    per = 2578.33 / 100
    for k in range(1, 101):
        odo2.update(20 * k, left, (right + round(k * per)) & 0xFFFF)
    assert odo2.yaw == pytest.approx(2 * math.pi * 0.035 / 0.230, rel=1e-3)


# -- the driver on a pseudo-terminal -----------------------------------------------------------
def _read_all(fd: int, wait: float = 0.05) -> bytes:
    time.sleep(wait)
    os.set_blocking(fd, False)
    try:
        return os.read(fd, 65536)
    except BlockingIOError:
        return b""


@pytest.fixture()
def pty_base():
    master, slave = os.openpty()
    drv = KobukiDriver(os.ttyname(slave), RobotConfig(), BaseDriverConfig(feedback_timeout_s=0.1))
    drv.open()
    yield master, drv
    drv.close()
    os.close(master)
    os.close(slave)


@pytest.mark.timeout(10)
def test_driver_bumper_stops_within_one_frame(pty_base) -> None:
    master, drv = pty_base
    os.write(master, FRAME_1)
    drv.wait_for_feedback(1.0)
    drv.command(0.3, 0.0)
    assert _read_all(master).endswith(H("AA 55 06 01 04 2C 01 00 00 2E"))  # 300 mm/s straight
    os.write(master, frame(BASIC_2_BUMPED))
    deadline = time.monotonic() + 1.0
    while drv.safety is None and time.monotonic() < deadline:
        drv.poll()
    assert drv.safety == "bumper"
    # the stop went out in the poll that parsed the bumped frame, before any further command
    assert _read_all(master) == H("AA 55 06 01 04 00 00 00 00 03")
    drv.command(0.3, 0.0)  # refused while latched
    assert _read_all(master) == H("AA 55 06 01 04 00 00 00 00 03")
    kinds = [e.kind for e in drv.take_events()]
    assert "base_safety_stop" in kinds


@pytest.mark.timeout(10)
def test_driver_feedback_timeout_stops_and_reports(pty_base) -> None:
    master, drv = pty_base
    os.write(master, FRAME_1)
    drv.wait_for_feedback(1.0)
    drv.command(0.2, 0.0)
    _read_all(master)
    time.sleep(0.15)  # > 0.1 s without a frame
    drv.poll()
    assert drv.feedback_lost
    assert _read_all(master) == H("AA 55 06 01 04 00 00 00 00 03")
    assert [e.kind for e in drv.take_events()] == ["base_feedback_lost"]
    os.write(master, frame(BASIC_1))
    deadline = time.monotonic() + 1.0
    while drv.feedback_lost and time.monotonic() < deadline:
        drv.poll()
    assert not drv.feedback_lost
    assert [e.kind for e in drv.take_events()] == ["base_feedback_restored"]


@pytest.mark.timeout(10)
def test_driver_no_feedback_is_a_clear_error(pty_base) -> None:
    from muqi_graph.errors import DeviceError

    _master, drv = pty_base
    with pytest.raises(DeviceError, match="no valid feedback"):
        drv.wait_for_feedback(0.2)


@pytest.mark.timeout(10)
def test_driver_stamps_odometry_with_the_device_clock(pty_base) -> None:
    """Frames read late and in a burst keep their 20 ms spacing from the device's own stamps."""
    master, drv = pty_base
    stamps = [0xFFC4 + 20 * k for k in range(8)]  # crosses the 16-bit wrap
    frames = [
        kp.encode_frame(
            kp.encode_basic(
                kp.BasicSensorData(ts & 0xFFFF, 0, 0, 0, 10 * k, 10 * k, 0, 0, 0, 0, 160, 0)
            )
        )
        for k, ts in enumerate(stamps)
    ]
    os.write(master, frames[0])
    drv.wait_for_feedback(1.0)
    time.sleep(0.2)  # longer than the 140 ms the device stamps span: the burst is late, not early
    os.write(master, b"".join(frames[1:]))  # a burst: all read in one poll
    odom = []
    deadline = time.monotonic() + 1.0
    while len(odom) < 7 and time.monotonic() < deadline:
        odom += drv.poll()
    assert [round(b.t - a.t, 6) for a, b in zip(odom, odom[1:])] == [0.02] * 6


def test_gyro_heading_option() -> None:
    odo = TickOdometry(RobotConfig(), use_gyro=True)
    odo.update(0, 0, 0, gyro_angle=3.0)
    odo.update(
        20, 100, 300, gyro_angle=-3.0
    )  # wheels say a left turn; the gyro wrapped through +-pi
    assert odo.yaw == pytest.approx(2 * math.pi - 6.0)


@pytest.mark.timeout(10)
def test_reader_thread_stops_on_bumper_without_the_control_loop(pty_base) -> None:
    master, drv = pty_base
    os.write(master, FRAME_1)
    drv.wait_for_feedback(1.0)
    drv.start_reader()
    drv.command(0.3, 0.0)
    _read_all(master)
    os.write(master, frame(BASIC_2_BUMPED))
    time.sleep(0.05)  # nobody calls poll(): the reader thread parses and stops the wheels itself
    assert _read_all(master, 0.0) == H("AA 55 06 01 04 00 00 00 00 03")
    assert drv.safety == "bumper"
    assert len(drv.poll()) == 1  # the bumped frame's odometry, handed over later
    assert [e.kind for e in drv.take_events()] == ["base_safety_stop"]
