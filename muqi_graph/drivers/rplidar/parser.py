"""Byte-stream parser of the RPLidar's answers, with resync after garbage.

The driver tells the parser which command it sent (:meth:`StreamParser.expect`); the parser then
skips everything up to a response descriptor that matches that command's answer (so stale scan
data still in the pipe before the descriptor is dropped, even if it happens to contain ``A5 5A``),
reads single answers, or cuts the stream of a scan into nodes / capsules. A node or capsule that
fails its checks costs one byte, and the parser hunts for the next offset where several nodes in a
row (or one capsule with its 8-bit checksum and sync nibbles) pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.drivers.rplidar import protocol as p

HUNT_NODES = 4  # consecutive valid nodes needed to accept an alignment after garbage


@dataclass(frozen=True)
class Response:
    """A single answer: its data type and payload bytes, received at host time ``t``."""

    data_type: int
    payload: bytes
    t: float


@dataclass(frozen=True)
class Nodes:
    """Consecutive legacy SCAN nodes (N, 4) [start, quality, angle deg cw, distance mm], received
    at ``t``.

    ``contiguous`` is False when bytes were dropped between the previous node and these.
    """

    nodes: np.ndarray
    t: float
    contiguous: bool


@dataclass(frozen=True)
class CapsuleEvent:
    """One express capsule received at ``t``; ``contiguous`` as for :class:`Nodes`."""

    capsule: p.Capsule
    t: float
    contiguous: bool


Event = Response | Nodes | CapsuleEvent


class StreamParser:
    """Incremental parser: :meth:`feed` bytes as they arrive, get the complete events back."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._expected: tuple[int, int, int] | None = None
        self._state = "idle"  # idle | descriptor | payload | nodes | capsules
        self._length = 0
        self._data_type = 0
        self._hunting = False
        self._dropped_since_event = False
        self.garbage_bytes = 0  # bytes skipped because they fit nothing expected
        self.resyncs = 0  # times a scan stream lost and regained its alignment

    def expect(self, cmd: int) -> None:
        """A request ``cmd`` was just sent: wait for its descriptor (or nothing, if it has no
        answer)."""
        self._expected = p.EXPECTED_ANSWER.get(cmd)
        self._state = "descriptor" if self._expected is not None else "idle"
        self._hunting = False

    def reset(self) -> None:
        """Forget the buffer and any expectation (after a flush of the port)."""
        self._buf.clear()
        self._expected = None
        self._state = "idle"

    @property
    def state(self) -> str:
        """What the parser waits for: idle, descriptor, payload, nodes or capsules."""
        return self._state

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self.garbage_bytes += n
        self._dropped_since_event = True

    def feed(self, data: bytes, t: float) -> list[Event]:
        """Add bytes received at host time ``t`` (s); return the events they completed."""
        self._buf += data
        out: list[Event] = []
        while True:
            before = len(self._buf), self._state
            if self._state == "idle":
                if self._buf:
                    self._drop(len(self._buf))
            elif self._state == "descriptor":
                self._find_descriptor()
            elif self._state == "payload":
                if len(self._buf) >= self._length:
                    out.append(Response(self._data_type, bytes(self._buf[: self._length]), t))
                    del self._buf[: self._length]
                    self._state = "idle"
            elif self._state == "nodes":
                self._cut_nodes(t, out)
            elif self._state == "capsules":
                self._cut_capsules(t, out)
            if (len(self._buf), self._state) == before:
                return out

    def _find_descriptor(self) -> None:
        buf = self._buf
        i = buf.find(bytes((p.SYNC, p.SYNC2)))
        if i < 0:
            keep = 1 if buf and buf[-1] == p.SYNC else 0
            if len(buf) - keep:
                self._drop(len(buf) - keep)
            return
        if i:
            self._drop(i)
        if len(buf) < p.DESCRIPTOR_LEN:
            return
        d = p.decode_descriptor(bytes(buf[: p.DESCRIPTOR_LEN]))
        assert self._expected is not None
        dtype, length, mode = self._expected
        if (d.data_type, d.length, d.mode) != (dtype, length, mode):
            self._drop(1)  # an A5 5A inside stale data, or another command's answer
            return
        del buf[: p.DESCRIPTOR_LEN]
        self._data_type, self._length = d.data_type, d.length
        if mode == p.SEND_MODE_SINGLE:
            self._state = "payload"
        else:
            self._state = "nodes" if dtype == p.ANS_MEASUREMENT else "capsules"
            self._hunting = False
            self._dropped_since_event = False

    def _cut_nodes(self, t: float, out: list[Event]) -> None:
        buf = self._buf
        n = len(buf) // p.NODE_LEN
        if n == 0:
            return
        if self._hunting:
            if n < HUNT_NODES:
                return
            a = np.frombuffer(bytes(buf[: HUNT_NODES * p.NODE_LEN]), dtype=np.uint8).reshape(
                -1, p.NODE_LEN
            )
            if not _valid_nodes(a).all():
                self._drop(1)
                return
            self._hunting = False
        a = np.frombuffer(bytes(buf[: n * p.NODE_LEN]), dtype=np.uint8).reshape(-1, p.NODE_LEN)
        ok = _valid_nodes(a)
        good = n if ok.all() else int(np.argmin(ok))
        if good:
            raw = bytes(buf[: good * p.NODE_LEN])
            del buf[: good * p.NODE_LEN]
            out.append(Nodes(p.decode_nodes(raw), t, not self._dropped_since_event))
            self._dropped_since_event = False
        if good < n:
            self.resyncs += 1
            self._hunting = True
            self._drop(1)

    def _cut_capsules(self, t: float, out: list[Event]) -> None:
        buf = self._buf
        if len(buf) < p.CAPSULE_LEN:
            return
        if p.check_capsule(bytes(buf[: p.CAPSULE_LEN])):
            cap = p.decode_capsule(bytes(buf[: p.CAPSULE_LEN]))
            del buf[: p.CAPSULE_LEN]
            out.append(CapsuleEvent(cap, t, not self._dropped_since_event))
            self._dropped_since_event = False
            self._hunting = False
            return
        if not self._hunting:
            self.resyncs += 1
            self._hunting = True
        # skip to the next byte that can start a capsule (sync nibble 0xA followed by 0x5)
        j = 1
        while j + 1 < len(buf) and not (buf[j] >> 4 == 0xA and buf[j + 1] >> 4 == 0x5):
            j += 1
        self._drop(j)


def _valid_nodes(a: np.ndarray) -> np.ndarray:
    """(N,) bool: S != !S, check bit set, angle below 360 deg, for (N, 5) node bytes."""
    s_ok = ((a[:, 0] & 1) ^ ((a[:, 0] >> 1) & 1)) == 1
    c_ok = (a[:, 1] & 1) == 1
    angle_q6 = (a[:, 1].astype(np.uint16) | (a[:, 2].astype(np.uint16) << 8)) >> 1
    return s_ok & c_ok & (angle_q6 < 360 * 64)
