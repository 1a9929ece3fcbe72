"""E57 point clouds (ASTM E2807) at grid coordinates, through pye57, without its float32 loss.

pye57 0.4.19 ``write_scan_raw`` hard-codes ``is_scaled = False`` and so stores x, y, z as
``E57_SINGLE`` (float32): at E 512 345.678, N 7 012 345.678 the step of a float32 is 3-50 cm and
the measured error was 0.25 m (``/work/shared/docs/survey.md`` §2). So this module writes
*local* coordinates (``points - origin``, small numbers that float32 holds to microns) and
stores the origin as the scan's pose translation, a double (``FloatNode`` default precision).
Readers that apply the pose (pye57 ``read_scan(transform=True)``, CloudCompare, SCENE, Cyclone)
get the full-frame coordinates back; a reader that ignores the pose sees the local ones.

The local origin is the centre of the cloud's bounding box rounded to whole metres, so the
local coordinates are at most half the extent. float32 (24-bit significand) holds values below
2**14 m = 16 384 m to 2**-11 m (0.49 mm) or better: a cloud whose local coordinates reach
further is refused rather than written below a millimetre (:data:`E57_MAX_LOCAL_M`).

Files go through :func:`muqi_graph.io.atomic.atomic_path`; its temporary name keeps the
``.e57`` suffix (``.<stem>.tmp-<pid>.e57``), which libE57 is given as is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.atomic import atomic_path

E57_MAX_LOCAL_M = 16384.0  # float32 steps by 2**-10 m (0.98 mm) up to 2**14 m: error <= 0.49 mm
_IDENTITY_QUATERNION = np.array([1.0, 0.0, 0.0, 0.0])  # w, x, y, z


def _first_line(exc: BaseException) -> str:
    """libE57's messages carry pages of debug context after the first line."""
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def default_origin(points: np.ndarray) -> np.ndarray:
    """(3,) float64 m: the centre of the bounding box of ``points`` (N, 3), rounded to 1 m."""
    pts = np.asarray(points, dtype=np.float64)
    return np.round((pts.min(axis=0) + pts.max(axis=0)) / 2.0)


def _checked(
    points: np.ndarray,
    colors: np.ndarray | None,
    intensity: np.ndarray | None,
    origin: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f"E57 points: expected a non-empty (N, 3) array, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise InputError("E57 points: have NaN or infinite coordinates")
    rgb = None
    if colors is not None:
        rgb = np.asarray(colors)
        if rgb.shape != pts.shape:
            raise InputError(f"E57 colors: expected {pts.shape} (0-255 RGB), got {rgb.shape}")
        if rgb.size and (rgb.min() < 0 or rgb.max() > 255):
            raise InputError("E57 colors: outside 0-255")
    inten = None
    if intensity is not None:
        inten = np.asarray(intensity, dtype=np.float64)
        if inten.shape != (len(pts),):
            raise InputError(f"E57 intensity: expected ({len(pts)},), got {inten.shape}")
        if not np.isfinite(inten).all():
            raise InputError("E57 intensity: has NaN or infinite values")
    o = default_origin(pts) if origin is None else np.asarray(origin, dtype=np.float64)
    if o.shape != (3,) or not np.isfinite(o).all():
        raise InputError(f"E57 origin: expected 3 finite numbers, got {o.shape}")
    return pts, rgb, inten, o


def write_e57(
    path: str | Path,
    points: np.ndarray,
    *,
    colors: np.ndarray | None = None,
    intensity: np.ndarray | None = None,
    origin: np.ndarray | None = None,
) -> np.ndarray:
    """Write one E57 scan of ``points`` as local coordinates with ``origin`` as its pose.

    Args:
        path: the ``.e57`` file (written atomically).
        points: (N, 3) float64, m, in the frame wanted in the file (map frame or grid).
        colors: (N, 3) 0-255 RGB, or None.
        intensity: (N,) e.g. beams fused per point (stored as float32), or None.
        origin: (3,) float64 m, the local origin (pose translation; rotation identity), or None
            for :func:`default_origin`.

    Returns:
        The origin used, (3,) float64 m.

    Raises:
        InputError: bad arrays.
        OutputError: the local coordinates reach beyond :data:`E57_MAX_LOCAL_M` (float32 would
            lose the millimetre; nothing is written), or the file cannot be written.
    """
    import pye57
    from pye57 import libe57

    pts, rgb, inten, o = _checked(points, colors, intensity, origin)
    local = pts - o
    reach = float(np.abs(local).max())
    if reach > E57_MAX_LOCAL_M:
        raise OutputError(
            f"{path}: E57 stores float32 local coordinates, which hold {E57_MAX_LOCAL_M:g} m "
            f"from the origin to a millimetre (these reach {reach:.0f} m from {o.tolist()}); "
            "give an origin inside the cloud or export las/laz"
        )
    data: dict[str, np.ndarray] = {
        "cartesianX": np.ascontiguousarray(local[:, 0]),
        "cartesianY": np.ascontiguousarray(local[:, 1]),
        "cartesianZ": np.ascontiguousarray(local[:, 2]),
    }
    if inten is not None:
        data["intensity"] = inten
    if rgb is not None:
        for k, name in enumerate(("colorRed", "colorGreen", "colorBlue")):
            data[name] = np.ascontiguousarray(rgb[:, k], dtype=np.uint8)
    try:
        with atomic_path(path) as tmp:
            e57 = pye57.E57(str(tmp), mode="w")
            try:
                e57.write_scan_raw(
                    data, name="muqi_graph", rotation=_IDENTITY_QUATERNION, translation=o
                )
            finally:
                e57.close()
    except (OSError, RuntimeError, ValueError, libe57.E57Exception) as exc:
        raise OutputError(f"{path}: cannot write E57: {_first_line(exc)}") from None
    return o


def read_e57(path: str | Path) -> np.ndarray:
    """Read every scan of an E57 file in the full frame (each scan's pose applied): (N, 3)
    float64 m, scans concatenated in file order.

    Raises:
        InputError: not a readable E57 file, or a scan without Cartesian coordinates.
    """
    import pye57
    from pye57 import libe57

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such E57 file")
    parts: list[np.ndarray] = []
    try:
        e57 = pye57.E57(str(path), mode="r")
        try:
            for i in range(e57.scan_count):
                # without ignore_missing_fields pye57 raises ValueError on its own files
                d = e57.read_scan(i, transform=True, ignore_missing_fields=True)
                parts.append(np.stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]], axis=1))
        finally:
            e57.close()
    except (OSError, RuntimeError, ValueError, KeyError, libe57.E57Exception) as exc:
        raise InputError(f"{path}: cannot read E57: {_first_line(exc)}") from None
    if not parts:
        return np.zeros((0, 3))
    return np.concatenate(parts).astype(np.float64)
