"""An RPLidar A2 on a pseudo-terminal, speaking the Slamtec protocol, measuring the simulated world.

It answers GET_INFO, GET_HEALTH, GET_SAMPLERATE, GET_ACC_BOARD_FLAG, SET_MOTOR_PWM, STOP, RESET,
SCAN and EXPRESS_SCAN. While scanning it spins clockwise at ``lidar.rate_hz`` with
``lidar.beams_per_turn`` samples per turn: sample k is measured at ``t0 + k / (rate * n)`` at
device angle ``(k mod n) * 360 / n`` deg (REP-103 bearing minus that), and is written as soon as
its node (SCAN) or its capsule of 32 samples (EXPRESS_SCAN) is complete. Distances are whole mm;
no return and closer than range_min are both 0 mm, as the device reports them.

"As soon as" matters: the host stamps turns by reception time, so a capsule written late makes
its turn's stamp late. Ray casting a capsule's samples takes time (docs/robot.md), so the samples
due in the next ``LOOKAHEAD_S`` are measured ahead of time (the emulated base's motion is known up
to the end of the control step in progress) and written the moment they are due. A sample whose
tilt changed in between (a coupled mount stepped) is measured again at write time.
"""

from __future__ import annotations

import math
import time

import numpy as np

from muqi_graph.drivers.rplidar import protocol as p
from muqi_graph.mission.emulate.core import EmulatedMuqi
from muqi_graph.mission.emulate.faults import FaultPlan
from muqi_graph.mission.emulate.pty_port import PtyPort

INFO = p.DeviceInfo(model=0x28, firmware=(1, 29), hardware=5, serial=bytes(range(0x10, 0x20)))
QUALITY = 47
LOOKAHEAD_S = (
    0.005  # samples due within this are measured ahead (a bit more than the emulator's 2 ms tick)
)


class RPLidarEmulator:
    """An RPLidar A2 on a pty: answers requests and streams scans of the emulated world."""

    def __init__(self, core: EmulatedMuqi, port: PtyPort, faults: FaultPlan | None = None) -> None:
        self.core = core
        self.port = port
        self.faults = faults or FaultPlan()
        self.rng = np.random.default_rng(self.faults.seed + 1)
        cfg = core.config.lidar
        self.n = cfg.beams_per_turn
        self.dt = 1.0 / (cfg.rate_hz * self.n)
        self._rx = bytearray()
        self.mode: str | None = None  # None | "scan" | "express"
        self._t0 = 0.0
        self._k = 0  # next sample index
        self._first_capsule = True
        self._cache: tuple[np.ndarray, np.ndarray] = (
            np.zeros(0),
            np.zeros(0),
        )  # tilts, mm of samples _k...
        self.motor_pwm = 0
        self.requests: list[int] = []
        self._garbage_due = sorted(self.faults.lidar_garbage_at)
        self._disconnected_at: float | None = None
        self._stalled = False
        # diagnostics (with core.trace on): (emulator time of the write, time of the last sample
        # written)
        self.write_log: list[tuple[float, float]] = []
        if self.faults.lidar_stale_scan:
            self._begin("scan", 0.0, start_tilt=False)

    # -- requests ----------------------------------------------------------------------------
    def _handle(self, cmd: int, payload: bytes, now: float) -> None:
        self.requests.append(cmd)
        if cmd == p.CMD_STOP:
            self.mode = None
        elif cmd == p.CMD_RESET:
            self.mode = None
            self.port.write(
                b"RP LIDAR System.\r\nFirmware Ver 1.29 - rtm, HW Ver 5\r\nModel: 40\r\n"
            )
        elif cmd == p.CMD_GET_INFO:
            self._answer(p.ANS_DEVINFO, p.encode_info(INFO))
        elif cmd == p.CMD_GET_HEALTH:
            self._answer(
                p.ANS_HEALTH,
                p.encode_health(
                    p.Health(self.faults.lidar_health, 0x0123 if self.faults.lidar_health else 0)
                ),
            )
        elif cmd == p.CMD_GET_SAMPLERATE:
            us = int(round(self.dt * 1e6))
            self._answer(p.ANS_SAMPLERATE, bytes((us & 0xFF, us >> 8, us & 0xFF, us >> 8)))
        elif cmd == p.CMD_GET_ACC_BOARD_FLAG:
            self._answer(p.ANS_ACC_BOARD_FLAG, p.ACC_BOARD_MOTOR_CTRL.to_bytes(4, "little"))
        elif cmd == p.CMD_SET_MOTOR_PWM and len(payload) == 2:
            self.motor_pwm = int.from_bytes(payload, "little")
        elif cmd in (p.CMD_SCAN, p.CMD_FORCE_SCAN):
            self.port.write(p.encode_descriptor(p.NODE_LEN, p.SEND_MODE_MULTI, p.ANS_MEASUREMENT))
            self._begin("scan", now)
        elif cmd == p.CMD_EXPRESS_SCAN:
            self.port.write(
                p.encode_descriptor(p.CAPSULE_LEN, p.SEND_MODE_MULTI, p.ANS_MEASUREMENT_CAPSULED)
            )
            self._begin("express", now)

    def _answer(self, dtype: int, payload: bytes) -> None:
        self.port.write(p.encode_descriptor(len(payload), p.SEND_MODE_SINGLE, dtype) + payload)

    def _begin(self, mode: str, now: float, start_tilt: bool = True) -> None:
        self.mode = mode
        self._t0 = now
        self._k = 0
        self._first_capsule = True
        self._cache = (np.zeros(0), np.zeros(0))
        if start_tilt:
            self.core.start_tilt(now)

    # -- the loop ----------------------------------------------------------------------------
    def pump(self, now: float) -> None:
        """Serve requests and write the samples measured by ``now`` (emulator time, s)."""
        self._faults(now)
        if not self.port.connected:
            return
        self._rx += self.port.read()
        while self._rx:
            try:
                cmd, payload, used = p.decode_request(bytes(self._rx))
            except IndexError:
                break
            except p.ProtocolError:
                del self._rx[:1]
                continue
            del self._rx[:used]
            self._handle(cmd, payload, now)
        if self.mode is not None:
            self._stream(now)

    def _measure(
        self, k0: int, k1: int, tilts: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Tilts (rad) and distances (mm) of samples k0..k1-1 (tilts: the mount's, unless given)."""
        k = np.arange(k0, k1)
        times = self._t0 + k * self.dt
        bearings = -np.radians((k % self.n) * (360.0 / self.n))
        if tilts is None:
            tilts = self.core.tilt_at(times)
        ranges = self.core.measure(times, bearings, tilts)
        return tilts, np.where(np.isfinite(ranges), np.rint(ranges * 1000.0), 0.0)

    def _precompute(self, now: float) -> None:
        """Measure ahead the samples due by ``now + LOOKAHEAD_S`` whose motion is already known."""
        horizon = min(now + LOOKAHEAD_S, self.core.t)
        k_ahead = int(math.floor((horizon - self._t0) / self.dt)) + 1
        tilts, mm = self._cache
        k_have = self._k + mm.size
        if k_ahead > k_have:
            t_new, mm_new = self._measure(k_have, k_ahead)
            self._cache = (np.concatenate([tilts, t_new]), np.concatenate([mm, mm_new]))

    def _samples(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
        """Device angles (deg) and distances (mm) of samples k0..k1-1 (k0 = the next to write),
        from the ahead-measured cache where its tilt still holds."""
        tilts, mm = self._cache
        m = min(mm.size, k1 - k0)
        if m < k1 - k0:
            t_new, mm_new = self._measure(k0 + m, k1)
            tilts, mm = np.concatenate([tilts[:m], t_new]), np.concatenate([mm[:m], mm_new])
            m = k1 - k0
        self._cache = (tilts[m:], mm[m:])
        tilts, mm = tilts[:m].copy(), mm[:m].copy()
        k = np.arange(k0, k1)
        times = self._t0 + k * self.dt
        actual = self.core.tilt_at(
            times
        )  # a coupled mount may have stepped since they were measured
        moved = np.nonzero(actual != tilts)[0]
        if moved.size:
            i0, i1 = int(moved[0]), int(moved[-1]) + 1
            _, mm[i0:i1] = self._measure(k0 + i0, k0 + i1, actual[i0:i1])
            tilts = actual
        angle = (k % self.n) * (360.0 / self.n)
        if self.core.trace is not None:
            self.core.trace.append((times, -np.radians(angle), tilts, self.core.pose_at(times)))
        return angle, mm

    def _stream(self, now: float) -> None:
        k_end = int(math.floor((now - self._t0) / self.dt)) + 1  # samples measured by now
        if self.mode == "scan":
            if k_end <= self._k:
                self._precompute(now)
                return
            angle, mm = self._samples(self._k, k_end)
            start = (np.arange(self._k, k_end) % self.n) == 0
            out = b"".join(
                p.encode_node(bool(s), QUALITY if d > 0 else 0, a, d)
                for s, a, d in zip(start, angle, mm)
            )
            self._k = k_end
            self._write(out, self._t0 + (k_end - 1) * self.dt)
        else:
            chunks = []
            while self._k + p.SAMPLES_PER_CAPSULE <= k_end:
                angle, mm = self._samples(self._k, self._k + p.SAMPLES_PER_CAPSULE)
                chunks.append(
                    p.encode_capsule(
                        angle[0],
                        self._first_capsule,
                        mm,
                        np.zeros(p.SAMPLES_PER_CAPSULE, dtype=np.int64),
                    )
                )
                self._first_capsule = False
                self._k += p.SAMPLES_PER_CAPSULE
            if chunks:
                self._write(b"".join(chunks), self._t0 + (self._k - 1) * self.dt)
        self._precompute(now)

    def _write(self, data: bytes, t_last: float | None = None) -> None:
        f = self.faults
        if f.lidar_corrupt_prob and self.rng.random() < f.lidar_corrupt_prob:
            b = bytearray(data)
            b[int(self.rng.integers(len(b)))] ^= 1 << int(self.rng.integers(8))
            data = bytes(b)
        if f.lidar_drop_prob and self.rng.random() < f.lidar_drop_prob:
            i = int(self.rng.integers(len(data)))
            data = data[:i] + data[i + 1 :]
        self.port.write(data)
        if self.core.trace is not None and t_last is not None:
            self.write_log.append((time.monotonic() - self.core.t0_monotonic, t_last))

    def _faults(self, now: float) -> None:
        f = self.faults
        while self._garbage_due and now >= self._garbage_due[0]:
            self._garbage_due.pop(0)
            if self.mode is not None:
                self.port.write(self.rng.integers(0, 256, 40, dtype=np.uint8).tobytes())
        if f.lidar_stall_at is not None and not self._stalled and now >= f.lidar_stall_at:
            self._stalled = True
            self.mode = None
        if (
            f.lidar_disconnect_at is not None
            and self._disconnected_at is None
            and now >= f.lidar_disconnect_at
        ):
            self._disconnected_at = now
            self.mode = None
            self.port.disconnect()
        if (
            self._disconnected_at is not None
            and f.lidar_reconnect_after is not None
            and not self.port.connected
            and now >= self._disconnected_at + f.lidar_reconnect_after
        ):
            self.port.open()
            self._rx.clear()
