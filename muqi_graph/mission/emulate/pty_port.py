"""A pseudo-terminal that a driver opens like a serial port, behind a stable symlink.

The emulator writes the device's bytes on the master side; the driver opens the slave by the
link path with pyserial. The slave is put in raw mode at once (no echo, no line editing), and the
emulator keeps a slave descriptor open so the pty does not hang up while the driver reopens it.
A disconnect closes both ends (the driver's reads fail); a reconnect makes a new pty and points
the link at it, as udev does for a re-plugged USB device.
"""

from __future__ import annotations

import os
import tty
from pathlib import Path


class PtyPort:
    """A pty behind the symlink ``link``; the emulator's end is ``master`` (non-blocking)."""

    def __init__(self, link: str | Path) -> None:
        self.link = Path(link)
        self.master = -1
        self._slave = -1
        self.connected = False
        self.dropped_bytes = 0  # bytes the driver did not read fast enough (buffer full)
        self.open()

    def open(self) -> None:
        """Make a new raw pty and point the link at its slave (atomically)."""
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        tmp = self.link.with_name(self.link.name + ".tmp")
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(os.ttyname(self._slave))
        os.replace(tmp, self.link)
        self.connected = True

    @property
    def slave_name(self) -> str:
        """Device path of the pty the link points at (``/dev/pts/N``)."""
        return os.readlink(self.link)

    def disconnect(self) -> None:
        """Close both ends, as an unplugged USB device (the driver's reads fail)."""
        if not self.connected:
            return
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.connected = False
        if self.link.is_symlink():
            self.link.unlink()

    def close(self) -> None:
        """Close the port (same as :meth:`disconnect`)."""
        self.disconnect()

    def write(self, data: bytes) -> None:
        """Write ``data`` to the driver; bytes that do not fit the pty buffer are counted as
        dropped."""
        if not self.connected or not data:
            return
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            n = 0
        except OSError:
            return
        self.dropped_bytes += len(data) - n

    def read(self) -> bytes:
        """Bytes the driver wrote (up to 4096), empty when none or disconnected."""
        if not self.connected:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""
