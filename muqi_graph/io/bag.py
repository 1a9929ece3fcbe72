"""Mission bags: writing ROS 2 bags with MCAP storage through rosbags, opening any bag to read.

Writing is crash-safe: the bag is built in ``<out>.partial/`` and moved to ``<out>`` only when it
is closed, and the MCAP chunk in progress is closed and flushed to the file every
``flush_interval_s`` of mission time, so a killed recorder leaves a partial bag whose complete
chunks :func:`repair_bag` turns back into a valid bag.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from muqi_graph.errors import BagError, OutputError
from muqi_graph.io import ros_messages as rm

PARTIAL_SUFFIX = ".partial"


def partial_path(out: Path) -> Path:
    """Folder where a bag for ``out`` is built before it is complete."""
    return out.with_name(out.name + PARTIAL_SUFFIX)


class BagWriter:
    """Thin adapter over ``rosbags.rosbag2.Writer`` (version 9, MCAP storage, zstd chunks).

    Args:
        out: the bag folder to create (it will hold ``metadata.yaml`` and ``<name>.mcap``).
        overwrite: replace an existing ``out``.

    Raises:
        OutputError: ``out`` exists and ``overwrite`` is False, or it cannot be created.
    """

    def __init__(self, out: str | Path, *, overwrite: bool = False, compress: bool = True) -> None:
        from rosbags.rosbag2 import Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
        from rosbags.rosbag2.writer import StoragePlugin

        self.out = Path(out)
        if self.out.exists() and not overwrite:
            raise OutputError(f"{self.out}: exists already; use --force to overwrite")
        self.tmp_root = partial_path(self.out)
        if self.tmp_root.exists():
            shutil.rmtree(self.tmp_root)
        try:
            self.tmp_root.mkdir(parents=True)
        except OSError as exc:
            raise OutputError(
                f"{self.tmp_root}: cannot create bag folder: {exc.strerror}"
            ) from None
        self._bag_dir = self.tmp_root / self.out.name
        self._writer = Writer(self._bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._writer.open()
        except OSError as exc:
            raise OutputError(
                f"{self.tmp_root}: cannot create the bag: {exc.strerror or exc}"
            ) from None
        self._connections: dict[str, Any] = {}
        self.message_count = 0
        self.overwrite = overwrite
        self.broken: OutputError | None = None  # set by the first failed write

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic with its ROS 2 message type (e.g. ``sensor_msgs/msg/LaserScan``)."""
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=rm.typestore()
        )

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Write one message object with log time ``t_ns`` (integer ns)."""
        self.write_raw(topic, t_ns, rm.serialize(msg))

    def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Write one already serialised (CDR) message with log time ``t_ns``.

        Raises:
            OutputError: the disk is full or the file cannot be written (see :meth:`_failed`).
        """
        if self.broken is not None:
            raise self.broken
        try:
            self._writer.write(self._connections[topic], int(t_ns), data)
        except OSError as exc:
            raise self._failed(exc) from None
        self.message_count += 1

    def _failed(self, exc: OSError) -> OutputError:
        """The error of a failed write (disk full, I/O error). The chunks flushed before it are
        complete on disk in the partial folder, which is left for ``muqi bag repair``; the
        writer is closed for good (a later :meth:`close` raises the same error)."""
        try:  # close the file (its descriptor would keep the disk busy); what is buffered is lost
            self._writer.abort()
        except OSError:
            pass
        self.broken = OutputError(
            f"{self.out}: cannot write the bag ({exc.strerror or exc}); the recording so far is in "
            f"{self.tmp_root}: recover it with `muqi bag repair {self.tmp_root}` once there is "
            "space"
        )
        return self.broken

    def flush(self) -> None:
        """Close the MCAP chunk in progress and push it to the file.

        rosbags closes a chunk only at 1 MiB, which at our data rates is tens of seconds of
        mission; a recording must not lose that much when killed, so we close it ourselves
        through the storage plugin (checked to exist, as it is not rosbags' public API).
        """
        if self.broken is not None:
            raise self.broken
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if storage is None or chunk is None or not hasattr(storage, "close_chunk"):
            return
        try:
            if chunk.bio.tell():
                storage.close_chunk()
            # flush to the OS: a killed process loses nothing the OS has (no fsync: that guards
            # against power loss, which a robot's shutdown handles, and costs ms per call)
            storage.bio.flush()
        except OSError as exc:
            raise self._failed(exc) from None

    def close(self, extra_files: dict[str, str] | None = None) -> Path:
        """Finish the bag (index, metadata.yaml), add ``extra_files`` (name -> text) to its
        folder, and move it into place; returns ``out``.

        Raises:
            OutputError: an earlier write failed, or closing fails (disk full); the partial
                folder is left for ``muqi bag repair``.
        """
        if self.broken is not None:
            raise self.broken
        try:
            self._writer.close()
            for name, text in (extra_files or {}).items():
                (self._bag_dir / name).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise self._failed(exc) from None
        if self.out.exists():
            if self.out.is_dir():
                shutil.rmtree(self.out)
            else:
                self.out.unlink()
        os.replace(self._bag_dir, self.out)
        shutil.rmtree(self.tmp_root, ignore_errors=True)
        return self.out


@dataclass(frozen=True)
class BagMessage:
    """One message read from a bag: topic, type, log time (ns) and the raw CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    raw: bytes

    def decode(self) -> Any:
        """The message object (rosbags dataclass)."""
        return rm.deserialize(self.raw, self.msgtype)


def is_bag(path: str | Path) -> bool:
    """True when ``path`` looks like a bag (a folder, or a .mcap, .bag or .db3 file)."""
    p = Path(path)
    return p.is_dir() or p.suffix in (".mcap", ".bag", ".db3")


def _bag_paths(path: Path) -> list[Path]:
    if not path.exists():
        raise BagError(f"{path}: bag not found")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        if path.name.endswith(PARTIAL_SUFFIX):
            raise BagError(
                f"{path}: an unfinished recording (no metadata.yaml); run `muqi bag repair {path}`"
            )
        raise BagError(f"{path}: folder has no metadata.yaml; not a ROS 2 bag")
    return [path]


def _one_line(exc: BaseException) -> str:
    """The first line of an exception's text (library messages may span lines)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else "no detail"


@contextmanager
def open_bag(path: str | Path) -> Iterator[Any]:
    """Open any bag rosbags reads (ROS 1 .bag, ROS 2 folder with .db3 or .mcap, a single .mcap).

    Yields a ``rosbags.highlevel.AnyReader`` with the ROS 2 Humble type store.

    Raises:
        BagError: missing, truncated or corrupt bag, with the reason.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    p = Path(path)
    paths = _bag_paths(p)
    try:
        reader = AnyReader(paths, default_typestore=rm.typestore())
        reader.open()
    except AnyReaderError as exc:
        raise BagError(f"{p}: cannot open bag: {_one_line(exc)}") from None
    # rosbags raises many types on a corrupt index (struct, zstd, MemoryError on a garbled
    # record length): all of them mean the same thing to the user
    except Exception as exc:
        raise BagError(f"{p}: cannot open bag: {type(exc).__name__}: {_one_line(exc)}") from None
    try:
        yield reader
    finally:
        reader.close()


def iter_messages(path: str | Path, topics: list[str] | None = None) -> Iterator[BagMessage]:
    """Messages of ``topics`` (all if None) in log-time order.

    Raises:
        BagError: on a truncated or corrupt bag, naming where reading stopped.
    """
    with open_bag(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, int(t_ns), bytes(raw))
        except BagError:
            raise
        except Exception as exc:  # rosbags raises many types on corrupt data
            raise BagError(
                f"{path}: bag is corrupt or truncated while reading "
                f"({type(exc).__name__}: {_one_line(exc)})"
            ) from None
