"""Mission bags: writing ROS 2 bags with MCAP storage through rosbags, opening any bag to read.

Writing is crash-safe: the bag is built in ``<out>.partial/`` and moved to ``<out>`` only when it
is closed, and the MCAP chunk in progress is closed and flushed to the file every
``flush_interval_s`` of mission time, so a killed recorder leaves a partial bag whose complete
chunks :func:`repair_bag` turns back into a valid bag.
"""

from __future__ import annotations

import os
import shutil
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from muqi_graph.errors import BagError, OutputError
from muqi_graph.io import ros_messages as rm

PARTIAL_SUFFIX = ".partial"

# An MCAP Message record (op 0x05): record length, channel id, sequence (0, as rosbags writes),
# log time, publish time (= log time), then the data: 1 + 8 + 22 bytes before the data.
_MCAP_MESSAGE = struct.Struct("<BQHIQQ")
_MCAP_MESSAGE_FIELDS = 22  # the record's bytes before the data, after its length
_MCAP_CHUNK_LIMIT = 2**20  # rosbags' McapWriter closes the chunk in progress beyond this size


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
        self._mcap = self._mcap_storage()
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

    def _mcap_storage(self) -> Any:
        """The MCAP storage writer of rosbags when :meth:`write_raw` may append to it directly (the
        attributes it keeps up are all there and messages are not compressed one by one), else
        None (then every message goes through ``Writer.write``)."""
        from rosbags.rosbag2.enums import CompressionMode
        from rosbags.rosbag2.storage_mcap import McapWriter

        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if (
            type(storage) is not McapWriter
            or self._writer.compression_mode == CompressionMode.MESSAGE
            or not all(
                hasattr(self._writer, a) for a in ("counts", "min_timestamp", "max_timestamp")
            )
            or not all(
                hasattr(storage, a)
                for a in ("channel_stats", "message_start_time", "message_end_time", "close_chunk")
            )
            or not all(
                hasattr(chunk, a) for a in ("bio", "msgs", "message_start_time", "message_end_time")
            )
        ):
            return None
        return storage

    def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Write one already serialised (CDR) message with log time ``t_ns``.

        With MCAP storage the message record is appended to the chunk in progress here, with the
        statistics and index entries ``rosbags``' ``Writer.write`` and ``McapWriter.write`` keep,
        in one ``struct`` call: the same bytes (``tests/test_bag_writer.py``) at a fraction of the
        per-message cost.

        Raises:
            OutputError: the disk is full or the file cannot be written (see :meth:`_failed`).
        """
        if self.broken is not None:
            raise self.broken
        conn = self._connections[topic]
        ts = int(t_ns)
        try:
            st = self._mcap
            if st is None:
                self._writer.write(conn, ts, data)
            else:
                cid = conn.id
                w = self._writer
                w.counts[cid] += 1
                st.channel_stats[cid] += 1
                if ts < w.min_timestamp:
                    w.min_timestamp = ts
                if ts > w.max_timestamp:
                    w.max_timestamp = ts
                if ts < st.message_start_time:
                    st.message_start_time = ts
                if ts > st.message_end_time:
                    st.message_end_time = ts
                chunk = st.chunk
                if ts < chunk.message_start_time:
                    chunk.message_start_time = ts
                if ts > chunk.message_end_time:
                    chunk.message_end_time = ts
                bio = chunk.bio
                chunk.msgs[cid].append((ts, bio.tell()))
                n = len(data) if isinstance(data, bytes) else memoryview(data).nbytes
                bio.write(_MCAP_MESSAGE.pack(0x05, _MCAP_MESSAGE_FIELDS + n, cid, 0, ts, ts))
                bio.write(data)
                if bio.tell() > _MCAP_CHUNK_LIMIT:
                    st.close_chunk()
        except OSError as exc:
            raise self._failed(exc) from None
        self.message_count += 1

    def _failed(self, exc: OSError) -> OutputError:
        """The error of a failed write (disk full, I/O error). The chunks flushed before it are
        complete on disk in the partial folder, which is left for ``muqi bag repair``; the
        writer is closed for good (a later :meth:`close` raises the same error)."""
        self._mcap = None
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
        self._mcap = None  # later writes go through rosbags, which refuses them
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
