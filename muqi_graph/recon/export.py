"""Writers (and the readers ``muqi export`` needs) of the surveyor's files.

* Cloud PLY: binary little-endian, ``x y z`` as float64, ``nx ny nz`` float32, ``count`` uint32.
  Written here with a numpy structured array, not with open3d: open3d's PLY writer picks float32
  or float64 by the cloud's dtype and version and silently rounds to float32 in some paths, and a
  float32 coordinate near 500 000 m (UTM easting of a mine) has a step of 3-6 cm; a surveyor needs
  millimetres, so the precision is decided here, explicitly.
* Mesh PLY: binary little-endian, float64 vertices, ``vertex_indices`` as uchar count + int32.
* OBJ, STL (binary): trimesh. Binary STL is float32 by definition and has no offset field, so a
  mesh far from the origin loses precision in STL; use PLY or OBJ (text, 9 decimals here) for
  survey coordinates.
* LAS 1.4 (point format 6) via laspy: scale 0.001 m (1 mm) and offsets at the floor of the
  cloud's minimum, so every coordinate is an exact multiple of 1 mm from the offset; the beam
  count goes to the ``intensity`` field (clipped to 65535) and to an extra ``count`` dimension.
* LAZ: the same LAS data compressed losslessly by laspy's lazrs backend (:func:`write_laz`).

Every file goes through :func:`muqi_graph.io.atomic.atomic_path`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np

from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.atomic import atomic_path

CLOUD_DTYPE = np.dtype(
    [
        ("x", "<f8"),
        ("y", "<f8"),
        ("z", "<f8"),
        ("nx", "<f4"),
        ("ny", "<f4"),
        ("nz", "<f4"),
        ("count", "<u4"),
    ]
)
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_NP_TO_PLY = {
    "i1": "char",
    "u1": "uchar",
    "i2": "short",
    "u2": "ushort",
    "i4": "int",
    "u4": "uint",
    "f4": "float",
    "f8": "double",
}


def _header(elements: list[tuple[str, int, list[str]]], comments: list[str]) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0"] + [f"comment {c}" for c in comments]
    for name, n, props in elements:
        lines.append(f"element {name} {n}")
        lines += props
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_cloud_ply(
    path: str | Path,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    counts: np.ndarray | None = None,
    comments: list[str] | None = None,
) -> None:
    """Binary little-endian PLY: float64 x y z, float32 normals, uint32 count (see module doc)."""
    n = len(points)
    a = np.zeros(n, dtype=CLOUD_DTYPE)
    a["x"], a["y"], a["z"] = np.asarray(points, dtype=np.float64).T
    if normals is not None:
        a["nx"], a["ny"], a["nz"] = np.asarray(normals, dtype=np.float32).T
    if counts is not None:
        a["count"] = np.clip(np.asarray(counts), 0, np.iinfo(np.uint32).max).astype(np.uint32)
    props = [f"property {_NP_TO_PLY[CLOUD_DTYPE[f].str[1:]]} {f}" for f in CLOUD_DTYPE.names or ()]
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(_header([("vertex", n, props)], comments or []))
        f.write(a.tobytes())


def write_mesh_ply(
    path: str | Path, vertices: np.ndarray, triangles: np.ndarray, comments: list[str] | None = None
) -> None:
    """Binary little-endian PLY mesh: float64 vertices, uchar-counted int32 triangle indices."""
    v = np.ascontiguousarray(vertices, dtype="<f8")
    faces = np.zeros(len(triangles), dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    faces["n"] = 3
    faces["i"] = triangles
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(
            _header(
                [
                    (
                        "vertex",
                        len(v),
                        ["property double x", "property double y", "property double z"],
                    ),
                    ("face", len(faces), ["property list uchar int vertex_indices"]),
                ],
                comments or [],
            )
        )
        f.write(v.tobytes())
        f.write(faces.tobytes())


def _read_ply_header(f, path: Path) -> tuple[list[tuple[str, int, list[tuple]]], int]:  # noqa: ANN001
    first = f.readline()
    if first.strip() != b"ply":
        raise InputError(f"{path}: not a PLY file")
    elements: list[tuple[str, int, list[tuple]]] = []
    fmt = None
    while True:
        line = f.readline()
        if not line:
            raise InputError(f"{path}: PLY header has no end_header")
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "end_header":
            break
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                count = int(words[2])
                if count < 0:
                    raise ValueError(count)
                elements.append((words[1], count, []))
            elif words[0] == "property" and elements:
                if len(words) != (5 if words[1] == "list" else 3):
                    raise ValueError(words)
                elements[-1][2].append(tuple(words[1:]))
        except (IndexError, ValueError):
            raise InputError(
                f"{path}: malformed PLY header line "
                f"{line.decode('ascii', 'replace').strip()[:60]!r}"
            ) from None
    if fmt != "binary_little_endian":
        raise InputError(
            f"{path}: PLY format {fmt}; expected binary_little_endian (as muqi writes)"
        )
    return elements, f.tell()


def read_cloud_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Read a binary little-endian PLY point cloud: (points (P, 3) float64, normals or None, counts
    or None).

    Reads any binary little-endian vertex element of scalar properties (ours, or open3d's).

    Raises:
        InputError: not a PLY, not binary little-endian, no vertex x/y/z, truncated.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            elements, _ = _read_ply_header(f, path)
            if not elements or elements[0][0] != "vertex":
                raise InputError(f"{path}: PLY has no vertex element first")
            _, n, props = elements[0]
            if any(p[0] == "list" for p in props):
                raise InputError(f"{path}: PLY vertex element has list properties")
            dt = np.dtype([(p[1], "<" + _PLY_TYPES[p[0]]) for p in props])
            left = path.stat().st_size - f.tell()
            if n * dt.itemsize > left:  # checked before reading: a garbled count must not allocate
                raise InputError(
                    f"{path}: truncated PLY ({left // max(dt.itemsize, 1)} of {n} vertices)"
                )
            data = np.fromfile(f, dtype=dt, count=n)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    except KeyError as exc:
        raise InputError(f"{path}: unknown PLY property type {exc}") from None
    except ValueError as exc:  # e.g. two properties with one name
        raise InputError(f"{path}: PLY vertex properties cannot be read: {exc}") from None
    if len(data) != n:
        raise InputError(f"{path}: truncated PLY ({len(data)} of {n} vertices)")
    names = dt.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{path}: PLY vertices lack x, y, z")
    with np.errstate(invalid="ignore"):  # a corrupt file's NaNs are the caller's to judge
        pts = np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)
        nrm = (
            np.stack([data["nx"], data["ny"], data["nz"]], axis=1).astype(np.float64)
            if {"nx", "ny", "nz"} <= set(names)
            else None
        )
        cnt = data["count"].astype(np.int64) if "count" in names else None
    return pts, nrm, cnt


def read_mesh_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh PLY (any PLY trimesh reads): (vertices (N, 3) float64, triangles (M, 3)
    int32)."""
    import trimesh

    path = Path(path)
    try:
        # force="mesh" makes trimesh return a Trimesh (its stubs say Geometry)
        m = cast(
            trimesh.Trimesh, trimesh.load(str(path), file_type="ply", process=False, force="mesh")
        )
    except Exception as exc:  # trimesh raises many kinds
        raise InputError(f"{path}: cannot read mesh: {exc}") from None
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int32)


def write_mesh_trimesh(
    path: str | Path, vertices: np.ndarray, triangles: np.ndarray, file_type: str
) -> None:
    """OBJ (text, 9 decimals) or binary STL through trimesh."""
    import trimesh

    m = trimesh.Trimesh(
        np.asarray(vertices, dtype=np.float64), np.asarray(triangles), process=False
    )
    if file_type == "obj":
        data = trimesh.exchange.obj.export_obj(
            m, include_normals=False, include_color=False, include_texture=False, digits=9
        )
        with atomic_path(path) as tmp:
            Path(tmp).write_text(data, encoding="ascii")
    elif file_type == "stl":
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(trimesh.exchange.stl.export_stl(m))
    else:
        raise ValueError(f"unknown mesh type {file_type}")


def las_header_values(points: np.ndarray, scale: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """(scales (3,), offsets (3,)) of a LAS file for mm precision: offsets at floor(min), in whole
    m."""
    lo = np.floor(points.min(axis=0)) if len(points) else np.zeros(3)
    return np.full(3, scale), lo


def _las_data(
    points: np.ndarray,
    counts: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> Any:
    """The ``laspy.LasData`` that :func:`write_las` and :func:`write_laz` write.

    LAS 1.4, point format 6, scale 1 mm, offsets at floor(min) (:func:`las_header_values`: a
    zero offset overflows the int32 records at grid coordinates, survey.md §2). ``counts`` (N,)
    go to ``intensity`` (clipped to 65535) and to an extra uint32 dimension ``count``;
    ``normals`` (N, 3), when given, to extra float32 dimensions ``nx ny nz``.

    Raises:
        InputError: points not (N, 3) finite, or counts / normals of another length.
    """
    import laspy

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"LAS points: expected an (N, 3) array, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise InputError("LAS points: have NaN or infinite coordinates")
    if counts is not None and np.shape(counts) != (len(pts),):
        raise InputError(f"LAS counts: expected ({len(pts)},), got {np.shape(counts)}")
    if normals is not None and np.shape(normals) != pts.shape:
        raise InputError(f"LAS normals: expected {pts.shape}, got {np.shape(normals)}")
    header = laspy.LasHeader(point_format=6, version="1.4")
    scales, offsets = las_header_values(pts)
    header.scales, header.offsets = scales, offsets
    extra = [laspy.ExtraBytesParams(name="count", type=np.uint32, description="beams fused")]
    if normals is not None:
        extra += [
            laspy.ExtraBytesParams(name=n, type=np.float32, description=f"normal {n[1]}")
            for n in ("nx", "ny", "nz")
        ]
    header.add_extra_dims(extra)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    if counts is not None:
        c = np.asarray(counts)
        las.intensity = np.clip(c, 0, 65535).astype(np.uint16)
        las.count = np.clip(c, 0, np.iinfo(np.uint32).max).astype(np.uint32)
    if normals is not None:
        n = np.asarray(normals, dtype=np.float32)
        las.nx, las.ny, las.nz = n[:, 0], n[:, 1], n[:, 2]
    return las


def write_las(
    path: str | Path,
    points: np.ndarray,
    counts: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> None:
    """LAS 1.4, point format 6, 1 mm scale, offsets at floor(min); count in intensity and an extra
    dim, normals (if given) in extra dims ``nx ny nz`` (:func:`_las_data`)."""
    las = _las_data(points, counts, normals)
    with atomic_path(path) as tmp:
        las.write(str(tmp), do_compress=False)


def write_laz(
    path: str | Path,
    points: np.ndarray,
    counts: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> None:
    """LAZ: the LAS of :func:`write_las` (same header, 1 mm integers from floor(min)) compressed
    by the lazrs backend (lossless, so the precision is the LAS's: within 0.5 mm).

    Args:
        path: the ``.laz`` file (written atomically).
        points: (N, 3) float64, m, in the frame wanted in the file (map frame or grid).
        counts: (N,) beams fused per point, or None.
        normals: (N, 3) unit normals, or None.

    Raises:
        InputError: bad arrays (:func:`_las_data`).
        OutputError: no LAZ backend (lazrs) is installed.
    """
    import laspy

    backends = laspy.LazBackend.detect_available()
    if laspy.LazBackend.Lazrs not in backends:
        raise OutputError(f"{path}: cannot write LAZ: the lazrs package is not installed")
    las = _las_data(points, counts, normals)
    with atomic_path(path) as tmp:
        las.write(str(tmp), do_compress=True, laz_backend=laspy.LazBackend.Lazrs)


def read_las(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a LAS or LAZ file: (points (N, 3) float64 m, counts (N,) int64 or None).

    Raises:
        InputError: not a readable LAS/LAZ file.
    """
    import laspy

    try:
        las = laspy.read(str(path))
    except (OSError, laspy.errors.LaspyException) as exc:
        raise InputError(f"{path}: cannot read LAS/LAZ: {exc}") from None
    pts = np.stack([las.x, las.y, las.z], axis=1).astype(np.float64)
    names = set(las.point_format.extra_dimension_names)
    cnt = np.asarray(las.count, dtype=np.int64) if "count" in names else None
    return pts, cnt
