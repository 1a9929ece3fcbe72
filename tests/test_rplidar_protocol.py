"""RPLidar protocol: every request, descriptor and packet against bytes assembled by hand from the
protocol definition (Slamtec interface protocol / SDK sl_lidar_cmd.h), then the parser's resync."""

from __future__ import annotations

import numpy as np
import pytest

from muqi_graph.drivers.rplidar import protocol as p
from muqi_graph.drivers.rplidar.parser import CapsuleEvent, Nodes, Response, StreamParser

H = bytes.fromhex


# -- requests ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cmd, wire",
    [
        (p.CMD_STOP, "A5 25"),
        (p.CMD_RESET, "A5 40"),
        (p.CMD_SCAN, "A5 20"),
        (p.CMD_GET_INFO, "A5 50"),
        (p.CMD_GET_HEALTH, "A5 52"),
        (p.CMD_GET_SAMPLERATE, "A5 59"),
    ],
)
def test_requests_without_payload(cmd: int, wire: str) -> None:
    assert p.encode_request(cmd) == H(wire)
    assert p.decode_request(H(wire)) == (cmd, b"", 2)


def test_express_scan_request_bytes() -> None:
    # A5 82 05 | 00 0000 0000 | checksum = A5 ^ 82 ^ 05 = 22
    assert p.express_scan_request() == H("A5 82 05 00 00 00 00 00 22")
    assert p.decode_request(H("A5 82 05 00 00 00 00 00 22"))[:2] == (p.CMD_EXPRESS_SCAN, bytes(5))


def test_motor_pwm_and_acc_board_requests() -> None:
    # 660 = 0x0294 little endian; A5^F0^02^94^02 = C1
    assert p.set_motor_pwm_request(660) == H("A5 F0 02 94 02 C1")
    # A5^FF^04^00^00^00^00 = 5E
    assert p.acc_board_flag_request() == H("A5 FF 04 00 00 00 00 5E")
    with pytest.raises(ValueError):
        p.set_motor_pwm_request(1024)


def test_request_bad_checksum_and_short() -> None:
    with pytest.raises(p.ProtocolError, match="checksum"):
        p.decode_request(H("A5 F0 02 94 02 C2"))
    with pytest.raises(IndexError):
        p.decode_request(H("A5 F0 02 94"))


# -- descriptors and single answers ----------------------------------------------------------
@pytest.mark.parametrize(
    "wire, length, mode, dtype",
    [
        ("A5 5A 14 00 00 00 04", 20, 0, p.ANS_DEVINFO),
        ("A5 5A 03 00 00 00 06", 3, 0, p.ANS_HEALTH),
        ("A5 5A 04 00 00 00 15", 4, 0, p.ANS_SAMPLERATE),
        ("A5 5A 05 00 00 40 81", 5, 1, p.ANS_MEASUREMENT),  # 0x40 in the top byte = mode 1 << 30
        ("A5 5A 54 00 00 40 82", 84, 1, p.ANS_MEASUREMENT_CAPSULED),
        ("A5 5A 04 00 00 00 FF", 4, 0, p.ANS_ACC_BOARD_FLAG),
    ],
)
def test_descriptors(wire: str, length: int, mode: int, dtype: int) -> None:
    d = p.decode_descriptor(H(wire))
    assert (d.length, d.mode, d.data_type) == (length, mode, dtype)
    assert p.encode_descriptor(length, mode, dtype) == H(wire)


def test_descriptor_rejects_bad_sync() -> None:
    with pytest.raises(p.ProtocolError):
        p.decode_descriptor(H("A5 5B 05 00 00 40 81"))


def test_info_health_samplerate_payloads() -> None:
    info = p.decode_info(H("28 18 01 05") + bytes(range(16)))  # model 0x28, fw 1.24, hw 5
    assert (info.model, info.firmware, info.hardware) == (0x28, (1, 0x18), 5)
    assert info.serial_hex == "000102030405060708090A0B0C0D0E0F"
    assert p.encode_info(info) == H("28 18 01 05") + bytes(range(16))
    h = p.decode_health(H("02 34 12"))
    assert (h.status, h.error_code, h.name) == (2, 0x1234, "error")
    assert p.decode_samplerate(H("F4 01 FA 00")) == (500, 250)  # 500 us standard, 250 us express
    assert p.decode_acc_board_flag(H("01 00 00 00")) == 1
    with pytest.raises(p.ProtocolError):
        p.decode_health(H("00 00"))


# -- SCAN nodes --------------------------------------------------------------------------------
def test_scan_node_hand_assembled() -> None:
    # quality 15, S = 1: 15 << 2 | 0 << 1 | 1 = 0x3D; 90 deg = 5760 q6 -> 5760 << 1 | 1 = 0x2D01;
    # 1000 mm = 4000 q2 = 0x0FA0
    node = H("3D 01 2D A0 0F")
    n = p.decode_node(node)
    assert (n.start, n.quality, n.angle_deg, n.distance_mm) == (True, 15, 90.0, 1000.0)
    assert p.encode_node(True, 15, 90.0, 1000.0) == node
    # not a start: byte0 = 15 << 2 | 1 << 1 | 0 = 0x3E; 359.984375 deg = 23039 q6 -> 0xB3FF; no return
    n2 = p.decode_node(H("3E FF B3 00 00"))
    assert (n2.start, n2.angle_deg, n2.distance_mm) == (False, 23039 / 64, 0.0)
    np.testing.assert_allclose(
        p.decode_nodes(node + H("3E FF B3 00 00")),
        [[1, 15, 90.0, 1000.0], [0, 15, 23039 / 64, 0.0]],
    )


@pytest.mark.parametrize("bad", ["3C 01 2D A0 0F", "3F 01 2D A0 0F", "3D 00 2D A0 0F"])
def test_scan_node_sync_and_check_bits(bad: str) -> None:
    # S == !S (both 0, both 1) or the check bit C = 0
    assert not p.check_node(H(bad))
    with pytest.raises(p.ProtocolError):
        p.decode_node(H(bad))


# -- EXPRESS_SCAN capsules ---------------------------------------------------------------------
# cabin: d1 = 1000 mm, dtheta1 = 18 (0b01_0010, 2.25 deg), d2 = 2000 mm, dtheta2 = 5 (0.625 deg)
# word1 = 1000 << 2 | 0b01 = 0x0FA1, word2 = 2000 << 2 | 0b00 = 0x1F40, byte = 0x2 | 0x5 << 4 = 0x52
CABIN = H("A1 0F 40 1F 52")


def hand_capsule(start_q6: int, new_scan: bool) -> bytes:
    word = start_q6 | (0x8000 if new_scan else 0)
    body = bytes((word & 0xFF, word >> 8)) + CABIN * 16
    chk = 0
    for b in body:  # 16 identical cabins cancel out: chk = xor of the angle bytes
        chk ^= b
    return bytes((0xA0 | (chk & 0xF), 0x50 | (chk >> 4))) + body


def test_capsule_hand_assembled() -> None:
    raw = hand_capsule(640, True)  # 10 deg
    assert raw[:4] == H("A2 50 80 82")  # chk = 0x80 ^ 0x82 = 0x02: low nibble 2, high 0
    assert len(raw) == p.CAPSULE_LEN and p.check_capsule(raw)
    cap = p.decode_capsule(raw)
    assert cap.start_angle_deg == 10.0 and cap.new_scan
    assert list(cap.distances_mm[:4]) == [1000, 2000, 1000, 2000]
    assert list(cap.dtheta_q3[:4]) == [18, 5, 18, 5]
    assert p.encode_capsule(10.0, True, cap.distances_mm, cap.dtheta_q3) == raw


def test_capsule_bad_checksum_and_sync() -> None:
    raw = bytearray(hand_capsule(640, False))
    raw[40] ^= 0x10
    assert not p.check_capsule(bytes(raw))
    raw2 = bytearray(hand_capsule(640, False))
    raw2[0] = 0xB2
    assert not p.check_capsule(bytes(raw2))
    with pytest.raises(p.ProtocolError):
        p.decode_capsule(bytes(raw))


def test_capsule_angles_interpolate_toward_next_start() -> None:
    cap = p.decode_capsule(hand_capsule(640, False))  # 10 deg, next at 20 deg: 10/32 deg per sample
    angles, dist = p.capsule_samples(cap, 20 * 64)
    assert angles[0] == pytest.approx(10.0 - 2.25)
    assert angles[1] == pytest.approx(10.0 + 10 / 32 - 0.625)
    assert angles[31] == pytest.approx(10.0 + 31 * 10 / 32 - 0.625)
    assert dist[31] == 2000


def test_capsule_angles_wrap_around_360() -> None:
    cap = p.decode_capsule(hand_capsule(355 * 64, False))
    angles, _ = p.capsule_samples(cap, 3 * 64)  # next start wrapped: diff = 8 deg, not -352
    assert angles[0] == pytest.approx(355 - 2.25)
    assert angles[30] == pytest.approx((355 + 30 * 8 / 32 - 2.25) % 360)  # 0.25 deg
    assert np.all((angles >= 0) & (angles < 360))


# -- parser: framing and resync ----------------------------------------------------------------
def test_parser_single_answer_after_garbage() -> None:
    ps = StreamParser()
    ps.expect(p.CMD_GET_HEALTH)
    evs = ps.feed(H("00 FF A5 13") + H("A5 5A 03 00"), 1.0)  # garbage, a lone A5, half a descriptor
    assert evs == []
    evs = ps.feed(H("00 00 06 00 00 00 99"), 2.0)
    assert evs == [Response(p.ANS_HEALTH, H("00 00 00"), 2.0)]
    assert ps.garbage_bytes == 4 + 1  # the 4 leading bytes, then the trailing 0x99 in idle state


def test_parser_skips_stale_scan_data_with_fake_descriptor() -> None:
    """A scan left running: stale nodes, even an A5 5A inside them, precede the real answer."""
    ps = StreamParser()
    ps.expect(p.CMD_GET_HEALTH)
    stale = (
        p.encode_node(False, 10, 12.0, 500.0) * 3
        + H("A5 5A 05 00 00 40 81")
        + p.encode_node(False, 10, 13.0, 500.0)
    )
    evs = ps.feed(stale + H("A5 5A 03 00 00 00 06 01 07 00"), 0.5)
    assert evs == [Response(p.ANS_HEALTH, H("01 07 00"), 0.5)]


def test_parser_nodes_split_across_reads() -> None:
    ps = StreamParser()
    ps.expect(p.CMD_SCAN)
    stream = H("A5 5A 05 00 00 40 81") + b"".join(
        p.encode_node(i == 0, 15, i * 1.0, 100.0 + i) for i in range(10)
    )
    evs = []
    for k in range(0, len(stream), 3):  # 3-byte reads cut every node
        evs += ps.feed(stream[k : k + 3], float(k))
    nodes = np.concatenate([e.nodes for e in evs if isinstance(e, Nodes)])
    np.testing.assert_allclose(nodes[:, 2], np.arange(10.0))
    np.testing.assert_allclose(nodes[:, 3], 100.0 + np.arange(10))
    assert ps.garbage_bytes == 0 and ps.resyncs == 0


def test_parser_node_resync_after_garbage() -> None:
    ps = StreamParser()
    ps.expect(p.CMD_SCAN)
    good = [p.encode_node(False, 15, 100.0 + i, 1234.0) for i in range(20)]
    stream = H("A5 5A 05 00 00 40 81") + b"".join(good[:5]) + H("00 11 22") + b"".join(good[5:])
    evs = ps.feed(stream, 0.0)
    nodes = [e for e in evs if isinstance(e, Nodes)]
    got = np.concatenate([e.nodes for e in nodes])
    assert ps.resyncs == 1
    assert nodes[-1].contiguous is False
    # everything after the garbage is recovered, nothing invented
    np.testing.assert_allclose(got[:, 2], 100.0 + np.arange(20))
    assert ps.garbage_bytes == 3


def test_parser_capsule_resync_after_corruption() -> None:
    ps = StreamParser()
    ps.expect(p.CMD_EXPRESS_SCAN)
    caps = [hand_capsule((10 * i) * 64, i == 0) for i in range(5)]
    bad = bytearray(caps[2])
    bad[50] ^= 0xFF
    stream = (
        H("A5 5A 54 00 00 40 82") + caps[0] + caps[1] + H("13 37") + bytes(bad) + caps[3] + caps[4]
    )
    evs = ps.feed(stream, 0.0)
    got = [e for e in evs if isinstance(e, CapsuleEvent)]
    assert [e.capsule.start_angle_deg for e in got] == [0.0, 10.0, 30.0, 40.0]
    assert [e.contiguous for e in got] == [True, True, False, True]
    assert ps.resyncs == 1


def test_parser_wrong_descriptor_is_not_taken() -> None:
    ps = StreamParser()
    ps.expect(p.CMD_EXPRESS_SCAN)
    assert ps.feed(H("A5 5A 05 00 00 40 81") + p.encode_node(True, 1, 1.0, 1.0), 0.0) == []
    assert ps.state == "descriptor"
