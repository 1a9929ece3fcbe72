"""RPLidar A2 driver over a serial port (pyserial): start, health, scanning, recovery.

Non-blocking: :meth:`RPLidarDriver.poll` reads what the port holds and returns the turns it
completed, so one thread can serve lidar, base and stepper. With :meth:`start_reader` a thread
of its own reads the port and stamps every chunk with its arrival time; ``poll`` then parses the
stamped chunks. The turn stamps are bounds from reception times (see
:mod:`muqi_graph.drivers.rplidar.turns`), so this matters: read by a 50 Hz control loop, a chunk
is stamped up to 20 ms after it arrived. Recovery (always from the caller of ``poll``, with the
reader held off the port):

* a scan left running by a previous process: :meth:`start` always sends STOP, waits, flushes
  the input and only then asks for health and starts the scan;
* no valid scan bytes for ``stall_timeout_s`` (garbage, a stalled device): STOP, flush, restart;
* the port vanished (unplugged, emulator died): reopen up to ``reconnect_attempts`` times,
  restart, and report; then give up with :class:`DeviceError`.

Every such happening is queued as an :class:`EventReading` (drain with :meth:`take_events`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import serial

from muqi_graph.drivers.rplidar import protocol as p
from muqi_graph.drivers.rplidar.parser import CapsuleEvent, Nodes, Response, StreamParser
from muqi_graph.drivers.rplidar.turns import TurnAssembler
from muqi_graph.drivers.serial_link import close_quietly, open_port, reopen
from muqi_graph.drivers.settings import LidarDriverConfig
from muqi_graph.errors import DeviceError
from muqi_graph.hardware.interface import EventReading, ScanReading
from muqi_graph.hardware.settings import LidarConfig

STOP_SETTLE_S = 0.002  # the protocol asks for >= 1 ms after STOP before the next request
RESET_SETTLE_S = 0.5  # RESET reboots the core; it prints a banner for a while
READER_TIMEOUT_S = 0.02  # the reader thread's blocking read returns at the first byte or after this


class RPLidarDriver:
    """One RPLidar on one serial port.

    Args:
        port: device path (``/dev/rplidar``, a pty path in tests).
        lidar: beams per turn, rate, range limits (the same section the simulator uses).
        settings: baud rate, scan mode, motor PWM, timeouts.
        clock: mission time source, s (host monotonic clock minus the mission start).
        serial_factory: opens the port (tests can substitute).
    """

    def __init__(
        self,
        port: str,
        lidar: LidarConfig,
        settings: LidarDriverConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        serial_factory: Callable[..., Any] = serial.Serial,
    ) -> None:
        self.port_name = port
        self.lidar = lidar
        self.settings = settings or LidarDriverConfig()
        self.clock = clock
        self._factory = serial_factory
        self._ser: Any = None
        self.parser = StreamParser()
        self.turns = TurnAssembler(
            lidar.beams_per_turn,
            lidar.range_min,
            lidar.range_max,
            1.0 / lidar.rate_hz,
            self.settings.latency_s,
        )
        self._events: list[EventReading] = []
        self._scanning = False
        self._last_data = 0.0
        self._prev_capsule: tuple[p.Capsule, float] | None = None
        self.info: p.DeviceInfo | None = None
        self.health: p.Health | None = None
        self.motor_ctrl = False
        self.restarts = 0
        self.reconnects = 0
        self.scan_started_at: float | None = None  # mission time of the first scan request
        self.bytes_read = 0
        # reader thread (start_reader): chunks stamped at arrival, handed over under _qlock;
        # the thread reads under _io_lock and not at all while _hold is set (requests, flushes)
        self._reader: threading.Thread | None = None
        self._stop_reader = threading.Event()
        self._hold = threading.Event()
        self._io_lock = threading.Lock()
        self._qlock = threading.Lock()
        self._queue: list[tuple[float, bytes]] = []
        self._read_error: str | None = None

    # -- port --------------------------------------------------------------------------------
    def open(self) -> None:
        """Open the port.

        Raises:
            DeviceError: the port cannot be opened.
        """
        timeout = READER_TIMEOUT_S if self._reader is not None else 0
        self._ser = open_port(
            self._factory, self.port_name, self.settings.baudrate, timeout, "RPLidar"
        )

    def close(self) -> None:
        """Stop the reader thread, stop the scan if one runs (best effort) and close the port."""
        self._stop_reader.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
            self._reader = None
        if self._ser is not None:
            try:
                if self._scanning:
                    self.stop()
            except DeviceError:
                pass
            close_quietly(self._ser)
            self._ser = None

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise DeviceError(f"RPLidar {self.port_name}: not connected")
        try:
            self._ser.write(data)
            self._ser.flush()
        except (serial.SerialException, OSError) as exc:
            raise DeviceError(f"RPLidar {self.port_name}: write failed ({exc})") from None

    def _read_available(self) -> bytes:
        if self._ser is None:
            raise DeviceError(f"RPLidar {self.port_name}: not connected")
        try:
            n = self._ser.in_waiting
            data = self._ser.read(n if n else 1)
        except (serial.SerialException, OSError, TypeError) as exc:
            raise DeviceError(f"RPLidar {self.port_name}: read failed ({exc})") from None
        self.bytes_read += len(data)
        return data

    def _flush_input(self) -> None:
        with self._qlock:
            self._queue.clear()  # chunks read before the flush belong to the old stream
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self.parser.reset()

    # -- single requests ---------------------------------------------------------------------
    def request(self, cmd: int, payload: bytes = b"") -> bytes:
        """Send ``cmd`` and return the payload of its single answer.

        Raises:
            DeviceError: no answer within ``response_timeout_s``.
        """
        with self._reader_held():
            return self._request_held(cmd, payload)

    def _request_held(self, cmd: int, payload: bytes) -> bytes:
        self.parser.expect(cmd)
        self._write(p.encode_request(cmd, payload))
        deadline = time.monotonic() + self.settings.response_timeout_s
        while time.monotonic() < deadline:
            data = self._read_available()
            if not data:
                time.sleep(0.001)
                continue
            for ev in self.parser.feed(data, self.clock()):
                if isinstance(ev, Response):
                    return ev.payload
        raise DeviceError(
            f"RPLidar {self.port_name}: no answer to command 0x{cmd:02X} within "
            f"{self.settings.response_timeout_s} s "
            f"(wrong port or baud rate {self.settings.baudrate}?)"
        )

    def get_info(self) -> p.DeviceInfo:
        """GET_INFO: model, firmware, hardware and serial number (kept in ``info``)."""
        self.info = p.decode_info(self.request(p.CMD_GET_INFO))
        return self.info

    def get_health(self) -> p.Health:
        """GET_HEALTH: status and error code (kept in ``health``)."""
        self.health = p.decode_health(self.request(p.CMD_GET_HEALTH))
        return self.health

    def get_samplerate(self) -> tuple[int, int]:
        """GET_SAMPLERATE: (standard, express) time per sample, microseconds."""
        return p.decode_samplerate(self.request(p.CMD_GET_SAMPLERATE))

    def get_acc_board_flag(self) -> int:
        """GET_ACC_BOARD_FLAG: the accessory board's flags (bit 0: motor PWM control)."""
        return p.decode_acc_board_flag(self.request(p.CMD_GET_ACC_BOARD_FLAG, b"\0\0\0\0"))

    def stop(self) -> None:
        """STOP the scan and the motor."""
        self._write(p.encode_request(p.CMD_STOP))
        self.parser.expect(p.CMD_STOP)
        self._scanning = False
        time.sleep(STOP_SETTLE_S)
        self._set_motor(0)

    def reset(self) -> None:
        """RESET the core, wait for it to reboot, flush its banner."""
        self._write(p.encode_request(p.CMD_RESET))
        self._scanning = False
        time.sleep(RESET_SETTLE_S)
        self._flush_input()

    def _set_motor(self, pwm: int) -> None:
        if self.motor_ctrl:
            self._write(p.set_motor_pwm_request(pwm))
            return
        # Without the accessory board the A2's motor runs while DTR is low; a pseudo-terminal has
        # no modem lines, so this is best effort.
        try:
            self._ser.dtr = pwm == 0
        except (serial.SerialException, OSError, ValueError):
            pass

    # -- scanning ----------------------------------------------------------------------------
    def start(self) -> None:
        """Stop whatever runs, flush, check health, spin the motor, start the scan.

        Raises:
            DeviceError: no answer, or the device reports a health error.
        """
        with self._reader_held():
            self._start_held()

    def _start_held(self) -> None:
        if self._ser is None:
            self.open()
        self._write(p.encode_request(p.CMD_STOP))
        time.sleep(STOP_SETTLE_S + 0.01)
        self._flush_input()
        health = self.get_health()
        if health.status == p.HEALTH_ERROR:
            self._event("lidar_health", {"status": health.name, "error_code": health.error_code})
            self.reset()
            health = self.get_health()
            if health.status == p.HEALTH_ERROR:
                raise DeviceError(
                    f"RPLidar {self.port_name}: health error, code 0x{health.error_code:04X} "
                    "(still after a RESET; power-cycle the lidar)"
                )
        if health.status == p.HEALTH_WARNING:
            self._event("lidar_health", {"status": health.name, "error_code": health.error_code})
        if self.info is None:
            self.get_info()
        try:
            self.motor_ctrl = bool(self.get_acc_board_flag() & p.ACC_BOARD_MOTOR_CTRL)
        except DeviceError:
            self.motor_ctrl = False  # older firmware does not answer; use DTR
        self._set_motor(self.settings.motor_pwm)
        self._start_scan()

    def _start_scan(self) -> None:
        self.turns.reset()
        self._prev_capsule = None
        if self.settings.scan_mode == "express":
            self.parser.expect(p.CMD_EXPRESS_SCAN)
            self._write(p.express_scan_request())
        else:
            self.parser.expect(p.CMD_SCAN)
            self._write(p.encode_request(p.CMD_SCAN))
        self._scanning = True
        self._last_data = time.monotonic()
        if self.scan_started_at is None:
            self.scan_started_at = self.clock()

    def restart_scan(self, reason: str) -> None:
        """STOP, flush, start the scan again (no health round trip: the fast path)."""
        self.restarts += 1
        self._event("lidar_restart", {"reason": reason, "restarts": self.restarts})
        with self._reader_held():
            self._write(p.encode_request(p.CMD_STOP))
            time.sleep(STOP_SETTLE_S)
            self._flush_input()
            self._start_scan()

    # -- reader thread -------------------------------------------------------------------------
    def start_reader(self) -> None:
        """Read the port from a thread of its own (after :meth:`start`): every chunk is stamped
        with the mission time it arrived at, which is what the turn stamps are bounded by."""
        if self._reader is not None:
            return
        if self._ser is not None:
            self._ser.timeout = READER_TIMEOUT_S
        self._stop_reader.clear()
        self._reader = threading.Thread(target=self._reader_loop, name="muqi-rplidar", daemon=True)
        self._reader.start()

    @contextmanager
    def _reader_held(self) -> Iterator[None]:
        """Keep the reader thread off the port (for requests, flushes, reopening); reentrant."""
        if self._reader is None or self._hold.is_set():
            yield
            return
        self._hold.set()
        with self._io_lock:  # waits for a read in progress
            pass
        try:
            yield
        finally:
            self._hold.clear()

    def _reader_loop(self) -> None:
        while not self._stop_reader.is_set():
            with self._io_lock:
                ser = self._ser
                if self._hold.is_set() or ser is None or self._read_error is not None:
                    data = None
                else:
                    try:
                        data = ser.read(max(1, ser.in_waiting))  # blocks up to READER_TIMEOUT_S
                        t = self.clock()
                    except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                        with self._qlock:
                            self._read_error = f"read failed ({exc})"  # poll() reconnects
                        data = None
            if data:
                self.bytes_read += len(data)
                with self._qlock:
                    self._queue.append((t, data))
            elif data is None:
                self._stop_reader.wait(0.002)

    def poll(self) -> list[ScanReading]:
        """Read what is there; return the completed turns (mission-time stamps)."""
        if not self._scanning:
            return []
        if self._reader is not None:
            with self._qlock:
                chunks, self._queue = self._queue, []
                error = self._read_error  # cleared by _reconnect, with the reader held
            if error is not None:
                self._reconnect(error)
                return []
        else:
            try:
                data = self._read_available()
            except DeviceError as exc:
                self._reconnect(str(exc))
                return []
            chunks = [(self.clock(), data)] if data else []
        now = time.monotonic()
        if not chunks:
            if now - self._last_data > self.settings.stall_timeout_s:
                self.restart_scan("no scan data")
            return []
        before = self.parser.resyncs
        out: list[ScanReading] = []
        got_samples = False
        for t_rx, data in chunks:
            for ev in self.parser.feed(data, t_rx):
                if isinstance(ev, Nodes):
                    got_samples = True
                    n = ev.nodes
                    out.extend(self.turns.add(n[:, 2], n[:, 3], n[:, 1], ev.t))
                elif isinstance(ev, CapsuleEvent):
                    got_samples = True
                    out.extend(self._capsule(ev))
        if self.parser.resyncs != before:
            self._event(
                "lidar_resync",
                {"resyncs": self.parser.resyncs, "garbage_bytes": self.parser.garbage_bytes},
            )
        if got_samples:
            self._last_data = now
        elif now - self._last_data > self.settings.stall_timeout_s:
            self.restart_scan("garbage only")
        return out

    def _capsule(self, ev: CapsuleEvent) -> list[ScanReading]:
        prev = self._prev_capsule
        self._prev_capsule = (ev.capsule, ev.t)
        if ev.capsule.new_scan or not ev.contiguous:
            # a new measurement run, or capsules lost in between: the previous one cannot be
            # interpolated toward this start angle, so its samples are lost (their bins stay +inf)
            return []
        if prev is None:
            return []
        # the previous capsule's samples were all measured before it was received: its own
        # reception time bounds them (the next capsule only supplies the end angle)
        cap, t_rx = prev
        angles, dist = p.capsule_samples(cap, ev.capsule.start_angle_q6)
        quality = np.where(dist > 0, 47.0, 0.0)  # express mode has no quality; the SDK reports 47
        return self.turns.add(angles, dist, quality, t_rx)

    def _reconnect(self, why: str) -> None:
        with self._reader_held():
            self._reconnect_held(why)

    def _reconnect_held(self, why: str) -> None:
        with self._qlock:
            self._read_error = None
        self._event("lidar_disconnected", {"reason": why})
        close_quietly(self._ser)
        self._ser = None

        def open_and_start() -> None:
            try:
                self.open()
                self.start()
            except DeviceError:
                self._ser = None
                raise

        attempt = reopen(open_and_start, self.settings.reconnect_attempts)
        if attempt is None:
            self._scanning = False
            raise DeviceError(
                f"RPLidar {self.port_name}: lost ({why}); "
                f"{self.settings.reconnect_attempts} reconnect attempts failed"
            )
        self.reconnects += 1
        self._event("lidar_reconnected", {"attempts": attempt})

    # -- events ------------------------------------------------------------------------------
    def _event(self, kind: str, data: dict[str, Any]) -> None:
        self._events.append(EventReading(self.clock(), kind, {"port": self.port_name, **data}))

    def take_events(self) -> list[EventReading]:
        """Events (health, restarts, disconnects, reconnects) since the last call, oldest first."""
        out, self._events = self._events, []
        return out
