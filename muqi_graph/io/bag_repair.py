"""Recover an unfinished recording (``muqi bag repair``).

A recorder killed mid-mission leaves ``<bag>.partial/<bag>/<bag>.mcap`` without summary, footer
or ``metadata.yaml``. Every chunk the recorder had closed (one per ``flush_interval_s``) is
complete on disk; the MCAP reference reader streams them until the cut, and we write those
messages into a new, valid bag. The partial input is never modified.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from muqi_graph.errors import BagError, OutputError
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import BagWriter


@dataclass
class RepairReport:
    """Outcome of a repair: messages kept, where reading stopped, the recovered time span (s)."""

    source: str
    out: str
    messages: int
    topics: int
    span_s: float
    stopped_because: str


def find_mcap(path: Path) -> Path:
    """The MCAP file of a bag folder, a partial folder, or the file itself."""
    if path.is_file():
        return path
    if path.is_dir():
        files = sorted(path.rglob("*.mcap"))
        if len(files) == 1:
            return files[0]
        if not files:
            raise BagError(f"{path}: no .mcap file inside")
        raise BagError(f"{path}: several .mcap files inside; give one")
    raise BagError(f"{path}: not found")


def repair_bag(source: str | Path, out: str | Path, *, overwrite: bool = False) -> RepairReport:
    """Copy every complete message of ``source`` (an unfinished MCAP bag) into the new bag ``out``.

    Raises:
        BagError: no MCAP data, or nothing recoverable.
        OutputError: ``out`` exists and ``overwrite`` is False.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    src = find_mcap(Path(source))
    out = Path(out)
    if out.exists() and not overwrite:
        raise OutputError(f"{out}: exists already; use --force to overwrite")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages: list[tuple[int, int, bytes]] = []
    stopped = "end of file"
    with src.open("rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Message):
                    messages.append((record.channel_id, record.log_time, bytes(record.data)))
        except (McapError, EOFError, ValueError, OSError, RuntimeError) as exc:
            stopped = f"cut at the first incomplete record ({type(exc).__name__})"
        except Exception as exc:  # zstd/struct errors inside a torn chunk: stop there too
            stopped = f"cut at the first incomplete record ({type(exc).__name__})"
    # a message naming no known channel (a garbled id in a chunk without CRC) is garbage
    messages = [m for m in messages if m[0] in channels]
    if not channels or not messages:
        raise BagError(f"{src}: nothing recoverable (no complete chunk with messages)")
    for topic, msgtype in sorted(set(channels.values())):
        if not msgtype:
            raise BagError(f"{src}: channel {topic} has no schema; cannot rebuild the bag")
        if msgtype not in rm.typestore().types:
            raise BagError(
                f"{src}: channel {topic}: unknown message type {msgtype!r}; cannot rebuild the bag"
            )
    writer = BagWriter(out, overwrite=overwrite)
    for topic, msgtype in sorted(set(channels.values())):
        writer.add_topic(topic, msgtype)
    for cid, t_ns, data in messages:
        writer.write_raw(channels[cid][0], t_ns, data)
    writer.close()
    stamps = [m[1] for m in messages]
    return RepairReport(
        str(src),
        str(out),
        len(messages),
        len(set(channels.values())),
        (max(stamps) - min(stamps)) / 1e9,
        stopped,
    )
