"""Memory budget for reading inputs: refuse, before parsing, a bag or mesh too big to hold.

A hostile or simply huge input must fail up front with a clear message, not after minutes of
reading or in the kernel's OOM killer. The estimates come from what a file declares about itself
(an MCAP summary, a PLY header, a binary STL's facet count) and from its size, so they cost a few
kilobytes of reading. They are estimates of the *decoded* data the readers hold (float64 vertices
and their copies, decoded messages), deliberately on the high side; ``limits.memory_budget_mb``
sets the budget (``muqi config dump`` shows it).
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from muqi_graph.errors import BagError, WorldError

MB = 1024 * 1024
# bytes held per decoded message besides its payload (Python objects, lists, numpy headers)
MESSAGE_OVERHEAD_B = 400
# a decoded mesh is held about this many times (trimesh float64, our float64 copy, open3d's
# float32 copy and its ray-casting BVH), 24 bytes per vertex and per triangle each time
MESH_COPIES = 4
# an ASCII mesh spends at least this many bytes per number it declares ("0 " is 2)
ASCII_BYTES_PER_NUMBER = 2


class LimitsConfig(BaseModel):
    """How much memory reading one input may need (refused up front above it)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    memory_budget_mb: float = Field(
        8192.0,
        gt=0,
        description="refuse a bag or world mesh whose decoded data would need more than this, MB",
    )


def _refuse(error: type, path: Path, need_b: float, budget_mb: float, how: str) -> None:
    if need_b > budget_mb * MB:
        raise error(
            f"{path}: reading it needs about {need_b / MB:.0f} MB ({how}), over the memory budget "
            f"of {budget_mb:g} MB (limits.memory_budget_mb)"
        )


# -- bags ------------------------------------------------------------------------------------------
def bag_memory_estimate(path: str | Path) -> tuple[float, str]:
    """(bytes, how it was estimated) that decoding the whole bag at ``path`` would hold.

    MCAP with a summary: the uncompressed size of its chunks plus a per-message overhead; without
    one (a torn file) or another storage: the size of the files (sqlite3 and ROS 1 bags are not
    compressed here; an MCAP without summary is counted at 4 x, zstd's typical ratio on scans).
    """
    p = Path(path)
    files = (
        [p]
        if p.is_file()
        else sorted(
            f for f in p.rglob("*") if f.is_file() and f.suffix in (".mcap", ".db3", ".bag")
        )
    )
    total = 0.0
    hows = []
    for f in files:
        size = f.stat().st_size
        if f.suffix == ".mcap":
            declared = _mcap_declared(f)
            if declared is not None:
                uncompressed, messages = declared
                total += uncompressed + MESSAGE_OVERHEAD_B * messages
                hows.append(f"{messages} messages, {uncompressed / MB:.0f} MB uncompressed")
                continue
            total += 4 * size
            hows.append(f"{size / MB:.0f} MB of MCAP without summary")
        else:
            total += size
            hows.append(f"{size / MB:.0f} MB file")
    return total, "; ".join(hows) or "no data files"


def _mcap_declared(f: Path) -> tuple[int, int] | None:
    """(uncompressed chunk bytes, message count) from an MCAP file's summary, or None."""
    from mcap.reader import make_reader

    try:
        with f.open("rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # no or broken summary: the caller falls back to the file size
        return None
    if summary is None:
        return None
    uncompressed = sum(int(ci.uncompressed_size) for ci in summary.chunk_indexes)
    messages = int(summary.statistics.message_count) if summary.statistics is not None else 0
    return uncompressed, messages


def check_bag_budget(path: str | Path, budget_mb: float | None) -> None:
    """Raise :class:`BagError` when decoding the bag would need more than ``budget_mb`` MB
    (None: no check)."""
    if budget_mb is None:
        return
    need, how = bag_memory_estimate(path)
    _refuse(BagError, Path(path), need, budget_mb, how)


# -- meshes ----------------------------------------------------------------------------------------
def mesh_memory_estimate(path: str | Path) -> tuple[float, str]:
    """(bytes, how) that loading the mesh file at ``path`` for ray casting would hold.

    PLY: the vertex and face counts its header declares; binary STL: its facet count (3 vertices
    each, as trimesh reads them unmerged); other formats: the most numbers the file's size allows.
    """
    p = Path(path)
    size = p.stat().st_size
    with p.open("rb") as f:
        head = f.read(65536)
    if head[:3].lower() == b"ply":
        end = head.find(b"end_header")
        text = head[: end if end >= 0 else len(head)].decode("ascii", errors="replace")
        counts = {
            m.group(1): int(m.group(2))
            for m in re.finditer(r"^element\s+(\w+)\s+(\d+)", text, re.M)
        }
        nv, nf = counts.get("vertex", 0), counts.get("face", 0)
        return MESH_COPIES * 24.0 * (nv + nf), f"header declares {nv} vertices, {nf} faces"
    n = struct.unpack_from("<I", head, 80)[0] if len(head) >= 84 else 0
    binary_stl = size == 84 + 50 * n or not head[:5].lower().startswith(b"solid")
    if p.suffix.lower() == ".stl" and len(head) >= 84 and binary_stl:
        return MESH_COPIES * 24.0 * (3 * n + n), f"binary STL declares {n} facets"
    numbers = size / ASCII_BYTES_PER_NUMBER
    return MESH_COPIES * 8.0 * numbers, f"{size / MB:.0f} MB of text, up to {numbers:.0f} numbers"


def check_mesh_budget(path: str | Path, budget_mb: float | None) -> None:
    """Raise :class:`WorldError` when loading the mesh would need more than ``budget_mb`` MB
    (None: no check)."""
    if budget_mb is None:
        return
    need, how = mesh_memory_estimate(path)
    _refuse(WorldError, Path(path), need, budget_mb, how)
