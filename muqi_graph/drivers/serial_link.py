"""Reconnecting a serial device, the same way for every driver."""

from __future__ import annotations

import time
from collections.abc import Callable

import serial

from muqi_graph.errors import DeviceError

BACKOFF_S = 0.05  # pause before attempt k is k * BACKOFF_S


def open_port(
    factory: Callable[..., serial.Serial], name: str, baudrate: int, timeout: float, device: str
) -> serial.Serial:
    """Open a serial port (non-blocking writes time out after 1 s); a failure is a one-line
    :class:`DeviceError` naming the ``device`` ("RPLidar", "Kobuki") and the port."""
    try:
        return factory(name, baudrate, timeout=timeout, write_timeout=1.0)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"{device} {name}: cannot open ({exc})") from None


def close_quietly(port: serial.Serial | None) -> None:
    """Close ``port``, ignoring the errors of a device that is already gone."""
    try:
        if port is not None:
            port.close()
    except (serial.SerialException, OSError, AttributeError):
        pass


def reopen(open_and_start: Callable[[], None], attempts: int) -> int | None:
    """Call ``open_and_start`` up to ``attempts`` times with a growing pause until it raises no
    DeviceError; the 1-based attempt that worked, or None when all failed."""
    for attempt in range(attempts):
        time.sleep(BACKOFF_S * (attempt + 1))
        try:
            open_and_start()
        except DeviceError:
            continue
        return attempt + 1
    return None
