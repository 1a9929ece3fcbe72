"""g2o pose-graph files: read and write SE(2) and SE(3) pose graphs.

Supported lines (whitespace separated; blank lines and lines starting with ``#`` are ignored)::

    VERTEX_SE2 id x y theta
    EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33
    VERTEX_SE3:QUAT id x y z qx qy qz qw
    EDGE_SE3:QUAT i j x y z qx qy qz qw I11 I12 ... I16 I22 ... I66
    FIX id [id ...]

Units are metres and radians; information matrices are given as their upper triangle, row by row,
in g2o's order: (x, y, theta) for SE(2), (x, y, z, qx, qy, qz) — translation first, then rotation —
for SE(3). An SE(3) vertex ``T_world_body`` is stored as a (4, 4) transform, an SE(3) edge
measurement as ``T_i_j`` (pose of vertex ``j`` in the frame of vertex ``i``).

A file holds either SE(2) or SE(3) poses, not both; landmark vertices and edges (``VERTEX_XY``,
``EDGE_SE2_XY``, ...) are refused. Every problem in a file raises :class:`InputError` with a
one-line message ``"<file>:<line>: <what is wrong>"``.

Writing uses the shortest decimal form that reads back as the same double (``repr``), so an SE(2)
graph round-trips bit for bit. SE(3) rotations go through a quaternion, so they round-trip to
within a few units in the last place (about 1e-16), not bit for bit.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Literal

import numpy as np

from muqi_graph.errors import InputError, OutputError
from muqi_graph.geometry import matrix_from_quat, quat_from_matrix
from muqi_graph.io.atomic import atomic_path

Kind = Literal["SE2", "SE3"]

#: tag -> (graph kind, number of values after the tag)
_VERTEX_TAGS: dict[str, tuple[Kind, int]] = {
    "VERTEX_SE2": ("SE2", 4),
    "VERTEX_SE3:QUAT": ("SE3", 8),
}
_EDGE_TAGS: dict[str, tuple[Kind, int]] = {"EDGE_SE2": ("SE2", 11), "EDGE_SE3:QUAT": ("SE3", 30)}
_LANDMARK_TAGS = {
    "VERTEX_XY",
    "VERTEX_POINTXY",
    "VERTEX_TRACKXYZ",
    "VERTEX_POINTXYZ",
    "EDGE_SE2_XY",
    "EDGE_SE2_POINTXY",
    "EDGE_BEARING_SE2_XY",
    "EDGE_SE2_XY_CALIB",
    "EDGE_SE3_TRACKXYZ",
    "EDGE_SE3_POINTXYZ",
    "EDGE_PROJECT_XYZ",
}
#: quaternions are normalised on reading; a norm further than this from 1 means a malformed line
_QUAT_NORM_TOL = 1e-2


@dataclass
class Edge:
    """A relative-pose measurement between vertices ``i`` and ``j``.

    ``measurement``: SE2 (3,) ``(dx, dy, dtheta)`` of ``j`` in the frame of ``i`` (m, m, rad);
    SE3 (4, 4) ``T_i_j``. ``information``: SE2 (3, 3) in g2o order (x, y, theta); SE3 (6, 6) in g2o
    order (x, y, z, rx, ry, rz), translation first, then rotation. ``robust``: the back end puts a
    robust kernel on this edge (loop closures); g2o files do not say, so reading gives ``False``.
    """

    i: int
    j: int
    measurement: np.ndarray
    information: np.ndarray
    robust: bool = False


@dataclass
class PoseGraph:
    """A pose graph: vertex poses (initial guess), relative-pose edges, and fixed vertices.

    ``poses``: vertex id -> SE2 (3,) ``(x, y, theta)`` in m, m, rad, or SE3 (4, 4) ``T_world_body``.
    ``fixed``: ids of vertices held in place (g2o ``FIX`` lines); empty means none.
    """

    kind: Kind
    poses: dict[int, np.ndarray]
    edges: list[Edge]
    fixed: set[int] = field(default_factory=set)


# ------------------------------------------------------------------------------------------ read


_TRIU = {n: np.triu_indices(n) for n in (3, 6)}


def _upper_to_full(values: list[float], n: int) -> np.ndarray:
    """(n, n) symmetric matrix from its upper triangle listed row by row."""
    rows, cols = _TRIU[n]
    m = np.empty((n, n))
    m[rows, cols] = values
    m[cols, rows] = values
    return m


def _full_to_upper(m: np.ndarray) -> list[float]:
    """Upper triangle of a square matrix, row by row."""
    n = m.shape[0]
    return m[_TRIU[n] if n in _TRIU else np.triu_indices(n)].tolist()


class _LineParser:
    """Parses the value tokens of one line, raising errors that name the file and the line."""

    def __init__(self, source: str, lineno: int, tag: str, tokens: list[str]):
        self.where = f"{source}:{lineno}"
        self.tag = tag
        self.tokens = tokens

    def fail(self, what: str) -> InputError:
        return InputError(f"{self.where}: {what}")

    def vertex_id(self, k: int, name: str = "vertex id") -> int:
        tok = self.tokens[k]
        try:
            v = int(tok)
        except ValueError:
            raise self.fail(f"{self.tag} {name} must be an integer, got {tok!r}") from None
        if v < 0:
            raise self.fail(f"{self.tag} {name} must not be negative, got {v}")
        return v

    def floats(self, start: int) -> list[float]:
        try:
            out = [float(tok) for tok in self.tokens[start:]]
        except ValueError:
            bad = next(t for t in self.tokens[start:] if not _is_float(t))
            raise self.fail(f"{self.tag} value {bad!r} is not a number") from None
        if not all(map(math.isfinite, out)):
            bad = next(t for t, v in zip(self.tokens[start:], out) if not math.isfinite(v))
            raise self.fail(f"{self.tag} value {bad!r} is not finite")
        return out

    def rotation(self, q: list[float]) -> np.ndarray:
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise self.fail(f"{self.tag} quaternion (qx qy qz qw) has norm {norm:.6g}, expected 1")
        return matrix_from_quat(*q)


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _check_information(source: str, kind: Kind, edges: list[Edge], edge_lines: list[int]) -> None:
    """Raise :class:`InputError` at the first edge whose information is not positive definite."""
    if not edges:
        return
    stack = np.stack([e.information for e in edges])
    smallest = np.linalg.eigvalsh(stack)[:, 0]
    # eigvalsh reads one triangle only; the matrices are symmetric by construction
    bad = np.flatnonzero(~(smallest > 0.0))
    if bad.size:
        k = int(bad[0])
        tag = "EDGE_SE2" if kind == "SE2" else "EDGE_SE3:QUAT"
        raise InputError(
            f"{source}:{edge_lines[k]}: {tag} information matrix is not positive definite "
            f"(smallest eigenvalue {float(smallest[k]):.6g})"
        )


def _read_lines(src: str | Path | IO[str]) -> tuple[str, list[str]]:
    """(name for messages, lines) of a path or an open text file."""
    if hasattr(src, "read"):
        name = str(getattr(src, "name", "<stream>"))
        try:
            text = src.read()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{name}: cannot read g2o file: {exc}") from None
        if isinstance(text, bytes):
            return _decode(name, text)
        return name, text.splitlines()
    p = Path(src)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{p}: g2o file not found") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read g2o file: {exc.strerror or exc}") from None
    return _decode(str(p), data)


def _decode(name: str, data: bytes) -> tuple[str, list[str]]:
    lines = data.splitlines()
    out: list[str] = []
    for lineno, raw in enumerate(lines, start=1):
        try:
            out.append(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise InputError(f"{name}:{lineno}: not UTF-8 text (is this a g2o file?)") from None
    return name, out


def read_g2o(path: str | Path | IO[str]) -> PoseGraph:
    """Read a g2o pose-graph file (a path, or an open text file).

    Returns a :class:`PoseGraph` whose poses, edges and fixed ids are in file order. Raises
    :class:`InputError` (``"<file>:<line>: ..."``) for unreadable files, unknown or landmark tags,
    wrong value counts, non-numeric or non-finite values, quaternions far from unit norm,
    information matrices that are not positive definite, duplicate vertex ids, edges or ``FIX``
    lines naming missing vertices, self-loop edges, files mixing SE(2) and SE(3), and files without
    vertices.
    """
    source, lines = _read_lines(path)
    kind: Kind | None = None
    kind_line = 0
    poses: dict[int, np.ndarray] = {}
    vertex_line: dict[int, int] = {}
    edges: list[Edge] = []
    edge_lines: list[int] = []
    fixed: dict[int, int] = {}  # id -> line

    for lineno, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        tokens = stripped.split()
        tag = tokens[0]
        lp = _LineParser(source, lineno, tag, tokens[1:])

        if tag in _VERTEX_TAGS or tag in _EDGE_TAGS:
            line_kind, n = _VERTEX_TAGS.get(tag) or _EDGE_TAGS[tag]
            if kind is None:
                kind, kind_line = line_kind, lineno
            elif line_kind != kind:
                raise lp.fail(
                    f"{tag} in an {kind} file (line {kind_line} is {kind}); "
                    "mixing SE2 and SE3 is not supported"
                )
            if len(lp.tokens) != n:
                raise lp.fail(f"{tag} needs {n} numbers, got {len(lp.tokens)}")
            if tag in _VERTEX_TAGS:
                vid = lp.vertex_id(0)
                vals = lp.floats(1)
                if vid in poses:
                    raise lp.fail(
                        f"duplicate vertex id {vid} (first defined on line {vertex_line[vid]})"
                    )
                if kind == "SE2":
                    poses[vid] = np.array(vals)
                else:
                    T = np.eye(4)
                    T[:3, :3] = lp.rotation(vals[3:7])
                    T[:3, 3] = vals[0:3]
                    poses[vid] = T
                vertex_line[vid] = lineno
            else:
                i = lp.vertex_id(0, "first vertex id")
                j = lp.vertex_id(1, "second vertex id")
                if i == j:
                    raise lp.fail(f"{tag} connects vertex {i} to itself")
                vals = lp.floats(2)
                if kind == "SE2":
                    meas = np.array(vals[0:3])
                    info = _upper_to_full(vals[3:], 3)
                else:
                    meas = np.eye(4)
                    meas[:3, :3] = lp.rotation(vals[3:7])
                    meas[:3, 3] = vals[0:3]
                    info = _upper_to_full(vals[7:], 6)
                edges.append(Edge(i, j, meas, info))
                edge_lines.append(lineno)
        elif tag == "FIX":
            if len(lp.tokens) == 0:
                raise lp.fail("FIX needs at least one vertex id")
            for k in range(len(lp.tokens)):
                fixed.setdefault(lp.vertex_id(k), lineno)
        elif tag in _LANDMARK_TAGS or tag.endswith(("_XY", "XYZ")):
            raise lp.fail(
                f"{tag}: landmarks are not supported (pose graphs with SE2 or SE3 poses only)"
            )
        else:
            raise lp.fail(
                f"unknown tag {tag!r} "
                "(expected VERTEX_SE2, EDGE_SE2, VERTEX_SE3:QUAT, EDGE_SE3:QUAT or FIX)"
            )

    if kind is None or not poses:
        raise InputError(f"{source}: no VERTEX_SE2 or VERTEX_SE3:QUAT lines (empty g2o file?)")
    for e, lineno in zip(edges, edge_lines):
        for v in (e.i, e.j):
            if v not in poses:
                raise InputError(
                    f"{source}:{lineno}: edge {e.i} -> {e.j} refers to vertex {v}, "
                    "which is not defined"
                )
    _check_information(source, kind, edges, edge_lines)
    for v, lineno in fixed.items():
        if v not in poses:
            raise InputError(f"{source}:{lineno}: FIX refers to vertex {v}, which is not defined")
    return PoseGraph(kind, poses, edges, set(fixed))


# ----------------------------------------------------------------------------------------- write


def _fmt(values: list[float] | np.ndarray) -> str:
    """Shortest decimal forms that read back as the same doubles."""
    return " ".join(repr(float(v)) for v in values)


def _se3_values(T: np.ndarray) -> list[float]:
    """X y z qx qy qz qw of a (4, 4) transform."""
    return [float(v) for v in T[:3, 3]] + list(quat_from_matrix(T[:3, :3]))


def format_g2o(graph: PoseGraph) -> str:
    """The g2o text of ``graph``: vertices (dict order), ``FIX`` lines (sorted), edges (list order).

    Information matrices are written as their upper triangle. Raises ``ValueError`` if an array
    has the wrong shape for ``graph.kind``.
    """
    if graph.kind not in ("SE2", "SE3"):
        raise ValueError(f"unknown graph kind {graph.kind!r}")
    se2 = graph.kind == "SE2"
    pose_shape, info_n = ((3,), 3) if se2 else ((4, 4), 6)
    vtag, etag = ("VERTEX_SE2", "EDGE_SE2") if se2 else ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT")
    out: list[str] = []
    for vid, pose in graph.poses.items():
        pose = np.asarray(pose, dtype=float)
        if pose.shape != pose_shape:
            raise ValueError(
                f"vertex {vid}: pose shape {pose.shape}, expected {pose_shape} for {graph.kind}"
            )
        out.append(f"{vtag} {int(vid)} {_fmt(pose if se2 else _se3_values(pose))}")
    for vid in sorted(graph.fixed):
        out.append(f"FIX {int(vid)}")
    for k, e in enumerate(graph.edges):
        meas = np.asarray(e.measurement, dtype=float)
        info = np.asarray(e.information, dtype=float)
        if meas.shape != pose_shape or info.shape != (info_n, info_n):
            raise ValueError(
                f"edge {k} ({e.i} -> {e.j}): measurement {meas.shape} / information {info.shape}, "
                f"expected {pose_shape} / {(info_n, info_n)} for {graph.kind}"
            )
        m = meas if se2 else _se3_values(meas)
        out.append(f"{etag} {int(e.i)} {int(e.j)} {_fmt(m)} {_fmt(_full_to_upper(info))}")
    return "\n".join(out) + "\n"


def write_g2o(graph: PoseGraph, path: str | Path | IO[str], *, overwrite: bool = False) -> None:
    """Write ``graph`` as a g2o file (see :func:`format_g2o` for the layout).

    To a path the file appears whole or not at all (temporary sibling, then ``os.replace``); an
    existing path is refused with :class:`OutputError` unless ``overwrite``. An open text file is
    simply written to. Raises :class:`OutputError` when the file cannot be written.
    """
    text = format_g2o(graph)
    if hasattr(path, "write"):
        path.write(text)
        return
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p}: is a folder, cannot write a g2o file there")
    if p.exists() and not overwrite:
        raise OutputError(f"{p}: exists already; use --force to overwrite")
    try:
        with atomic_path(p) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise OutputError(f"{p}: cannot write g2o file: {exc.strerror or exc}") from None
