"""DXF of sections (closed 3D polylines) and of a mesh (MESH or POLYFACE), at float64 precision.

DXF stores every coordinate as a decimal text number that ezdxf writes with full double
precision, so grid coordinates (E 512 345.678, N 7 012 345.678) survive to far below 1 mm and
no local origin is needed. Pitfalls this module avoids (``/work/shared/docs/survey.md`` §2):

* Sections are written as 3D ``POLYLINE`` entities (``add_polyline3d(close=True)``), never as
  ``LWPOLYLINE``: an LWPOLYLINE is planar (one elevation) and ezdxf reads a third value per
  point as the *start width*, not z.
* The mesh is one ``MESH`` entity (AutoCAD 2010+) by default; ``mesh_entity="polyface"`` writes
  a ``POLYFACE`` (a POLYLINE with the polyface flag) that older importers read.

Units are metres (``$INSUNITS = 6``, ``$MEASUREMENT = 1``). Files go through
:func:`muqi_graph.io.atomic.atomic_path`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.atomic import atomic_path

MESH_ENTITIES: tuple[str, ...] = ("mesh", "polyface")
DXF_VERSION = "R2010"  # the first release with the MESH entity
INSUNITS_METRES = 6


def _polyline_array(p: np.ndarray, i: int) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) < 2:
        raise InputError(f"polyline {i}: expected a (P, 3) array with P >= 2, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"polyline {i}: has NaN or infinite coordinates")
    return a


def _mesh_arrays(mesh: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(mesh[0], dtype=np.float64)
    f = np.asarray(mesh[1])
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"mesh: expected V (N, 3) and F (M, 3), got {v.shape} and {f.shape}")
    if len(f) == 0:
        raise InputError("mesh: has no triangles")
    if not np.isfinite(v).all():
        raise InputError("mesh: has NaN or infinite vertices")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"mesh: triangle index out of range 0..{len(v) - 1}")
    return v, f.astype(np.int64)


def _check_layer(name: object) -> None:
    from ezdxf.lldxf.validator import is_valid_layer_name

    if not isinstance(name, str) or not name.strip() or not is_valid_layer_name(name):
        raise InputError(
            f'DXF layer {name!r}: not a valid layer name (empty, or has one of <>/\\":;?*|=`)'
        )


def write_dxf(
    path: str | Path,
    polylines: Iterable[np.ndarray] | Mapping[str, Iterable[np.ndarray]] = (),
    mesh: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    polyline_layer: str = "SECTIONS",
    mesh_layer: str = "MESH",
    mesh_entity: str = "mesh",
    origin: np.ndarray | None = None,
    open_polylines: Iterable[np.ndarray] = (),
    open_layer: str = "CENTRELINE",
) -> None:
    """Write a DXF (R2010, metres) of closed and open 3D polylines and/or one triangle mesh.

    Args:
        path: the ``.dxf`` file (written atomically).
        polylines: each a (P, 3) float64 array, m, in the frame the caller wants in the file
            (run frame or grid); written as a closed 3D POLYLINE on ``polyline_layer``. Do not
            repeat the first point at the end (the polyline is closed by its flag). Or a
            mapping layer name -> such arrays, to write several named layers (e.g. design
            and as-built sections); ``polyline_layer`` is then unused.
        mesh: (V (N, 3) float64 m, F (M, 3) int triangle indices into V), or None; written on
            ``mesh_layer`` as one MESH entity (``mesh_entity="mesh"``) or a POLYFACE
            (``"polyface"``).
        polyline_layer: layer name of the polylines.
        mesh_layer: layer name of the mesh.
        mesh_entity: ``"mesh"`` (one MESH entity) or ``"polyface"`` (a POLYFACE).
        origin: (3,) float64 m or None: recorded as the drawing's base point (``$INSBASE``),
            e.g. the local origin a caller used elsewhere; the coordinates are always written
            as given (absolute), never shifted.
        open_polylines: (P, 3) float64 arrays, m, written as open 3D POLYLINEs (a centreline)
            on ``open_layer``.
        open_layer: layer name of the open polylines.

    Raises:
        InputError: a polyline or the mesh has the wrong shape, non-finite values or bad
            indices; an unknown ``mesh_entity``.
        OutputError: the file cannot be written.
    """
    import ezdxf
    from ezdxf.render import MeshBuilder

    if mesh_entity not in MESH_ENTITIES:
        raise InputError(
            f"mesh entity {mesh_entity!r}: not one we write "
            f"(choose from {', '.join(MESH_ENTITIES)})"
        )
    groups = polylines if isinstance(polylines, Mapping) else {polyline_layer: polylines}
    layers: dict[str, list[np.ndarray]] = {}
    k = 0
    for name, group in groups.items():
        _check_layer(name)
        layers[name] = []
        for p in group:
            layers[name].append(_polyline_array(p, k))
            k += 1
    opens = [_polyline_array(p, k + i) for i, p in enumerate(open_polylines)]
    if opens:
        _check_layer(open_layer)
    if mesh is not None:
        _check_layer(mesh_layer)
    doc = ezdxf.new(DXF_VERSION, units=INSUNITS_METRES)
    doc.header["$MEASUREMENT"] = 1  # metric
    if origin is not None:
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.isfinite(o).all():
            raise InputError(f"DXF origin: expected 3 finite numbers, got {o.shape}")
        doc.header["$INSBASE"] = (float(o[0]), float(o[1]), float(o[2]))
    msp = doc.modelspace()
    drawn = [(name, lines, True) for name, lines in layers.items()]
    for name, lines, closed in [*drawn, (open_layer, opens, False)]:
        if lines and name not in doc.layers:
            doc.layers.add(name)
        for a in lines:
            # a 3D POLYLINE at full precision; never LWPOLYLINE (planar, z read as width)
            msp.add_polyline3d(
                [tuple(map(float, p)) for p in a], close=closed, dxfattribs={"layer": name}
            )
    if mesh is not None:
        v, f = _mesh_arrays(mesh)
        if mesh_layer not in doc.layers:
            doc.layers.add(mesh_layer)
        mb = MeshBuilder()
        mb.vertices = [ezdxf.math.Vec3(float(x), float(y), float(z)) for x, y, z in v]
        mb.faces = [tuple(int(i) for i in t) for t in f]
        if mesh_entity == "mesh":
            mb.render_mesh(msp, dxfattribs={"layer": mesh_layer})
        else:
            mb.render_polyface(msp, dxfattribs={"layer": mesh_layer})
    try:
        with atomic_path(path) as tmp:
            doc.saveas(tmp)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write DXF: {exc}") from None


def read_dxf(
    path: str | Path,
) -> tuple[list[np.ndarray], tuple[np.ndarray, np.ndarray] | None]:
    """Read what :func:`write_dxf` writes: (3D polylines, mesh or None).

    Returns:
        A list of (P, 3) float64 arrays, one per 3D POLYLINE in modelspace, any layer, in file
        order (closing point not repeated), and the first MESH or POLYFACE as (V (N, 3)
        float64, F (M, 3) int64) with quads split into two triangles and exactly coincident
        vertices merged (in the order first used), or None when there is neither.

    Raises:
        InputError: not a readable DXF, or a mesh face with fewer than 3 vertices.
    """
    named, mesh = _read(Path(path))
    return [a for _, a in named], mesh


def read_dxf_layers(path: str | Path) -> dict[str, list[np.ndarray]]:
    """The 3D polylines of a DXF by layer: layer name -> list of (P, 3) float64 arrays, m."""
    out: dict[str, list[np.ndarray]] = {}
    for layer, a in _read(Path(path))[0]:
        out.setdefault(layer, []).append(a)
    return out


def _read(
    path: Path,
) -> tuple[list[tuple[str, np.ndarray]], tuple[np.ndarray, np.ndarray] | None]:
    import ezdxf
    from ezdxf.render import MeshBuilder

    try:
        doc = ezdxf.readfile(str(path))
    except (OSError, UnicodeError, ezdxf.DXFError) as exc:
        raise InputError(f"{path}: cannot read DXF: {exc}") from None
    msp = doc.modelspace()
    lines: list[tuple[str, np.ndarray]] = []
    mesh: tuple[np.ndarray, np.ndarray] | None = None
    for e in msp:
        kind = e.dxftype()
        mb: MeshBuilder | None = None
        if kind == "POLYLINE" and e.is_3d_polyline:  # type: ignore[attr-defined]
            pts = [tuple(v.dxf.location) for v in e.vertices]  # type: ignore[attr-defined]
            lines.append((e.dxf.layer, np.asarray(pts, dtype=np.float64).reshape(-1, 3)))
        elif kind == "POLYLINE" and e.is_poly_face_mesh and mesh is None:  # type: ignore[attr-defined]
            mb = MeshBuilder.from_polyface(e)  # type: ignore[arg-type]
        elif kind == "MESH" and mesh is None:
            mb = MeshBuilder.from_mesh(e)  # type: ignore[arg-type]
        if mb is not None:
            mesh = _triangles(mb, path)
    return lines, mesh


def _triangles(mb: object, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(V, F) of an ezdxf MeshBuilder, fans of its faces as triangles."""
    v = np.asarray([tuple(p) for p in mb.vertices], dtype=np.float64).reshape(-1, 3)  # type: ignore[attr-defined]
    tris: list[tuple[int, int, int]] = []
    for face in mb.faces:  # type: ignore[attr-defined]
        idx = list(face)
        if len(idx) < 3:
            raise InputError(f"{path}: mesh face with {len(idx)} vertices")
        tris += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
    f = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(v) == 0:
        return v, f
    # a POLYFACE read back repeats each face's vertices: merge exact duplicates, first seen first
    _, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return v[first[order]], rank[inverse.reshape(-1)][f]
