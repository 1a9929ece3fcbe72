"""Tie a run's map to survey control: the rigid transform from the map frame to the mine grid.

A run's cloud and mesh are in the map (odometry) frame: its origin and heading are where the
mission started, and the heading the trajectory estimate wandered to counts at every distance
from there (README, "Two placements of the map"). A surveyor places such a map by control points:
identifiable points (survey stations, spads, targets) picked in the cloud, with their surveyed
coordinates. This module reads those pairs and fits the least-squares rigid transform (Umeyama
1991, no scale: a survey map keeps its own scale; bad control must not stretch it), and reports
each point's residual so that a mistyped coordinate or a wrong pick shows.

Control file (CSV, UTF-8, one header row, any column order; lengths in metres)::

    name,map_x,map_y,map_z,grid_x,grid_y,grid_z
    S1,0.012,-0.004,0.000,1523.410,8841.020,-312.550
    ...

``map_*``: the point in the run's frame (as in ``cloud.ply``); ``grid_*``: the same point in the
survey's coordinates (e.g. easting, northing, elevation).

Station file (``muqi process --control``, :func:`read_control_stations`; the pose graph is adjusted
to them, ``backend/control.py``): ``name,stamp,grid_x,grid_y,grid_z``, where ``stamp`` is the
moment (bag clock, s) the robot's ``base_link`` origin was at the surveyed point.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import InputError
from muqi_graph.geometry import principal_spread, transform, umeyama_rigid

COLUMNS = ("name", "map_x", "map_y", "map_z", "grid_x", "grid_y", "grid_z")
STATION_COLUMNS = ("name", "stamp", "grid_x", "grid_y", "grid_z")  # muqi process --control
# m: a control point further than this from the fit is refused (a blunder)
DEFAULT_MAX_RESIDUAL_M = 0.10
# with 3, a rigid fit absorbs a wrong coordinate by tilting (docs/hardening.md, "Figures behind
# the code")
MIN_POINTS = 4
# m: std of the map points across their main direction (fixes the rotation about it)
MIN_SPREAD_M = 0.2
# the map is level (the pose graph's roll/pitch prior) and a grid's elevation axis vertical: a fit
# that tilts the map more than this is a wrong elevation absorbed by tilting (docs/hardening.md,
# "Figures behind the code")
MAX_TILT_DEG = 0.25


@dataclass(frozen=True)
class ControlPoints:
    """Named pairs: ``map_xyz`` (N, 3) in the run's frame, ``grid_xyz`` (N, 3) in the survey's,
    m."""

    source: str
    names: tuple[str, ...]
    map_xyz: np.ndarray
    grid_xyz: np.ndarray


@dataclass(frozen=True)
class ControlStations:
    """Where the robot stood: ``stamps`` (N,) s on the bag's clock, ``grid_xyz`` (N, 3) m, the
    surveyed position of its ``base_link`` origin then (``muqi process --control``)."""

    source: str
    names: tuple[str, ...]
    stamps: np.ndarray
    grid_xyz: np.ndarray


@dataclass(frozen=True)
class ControlFit:
    """``T_grid_map`` (4, 4): a point of the map frame in grid coordinates is ``R p + t``;
    ``residuals_m`` (N,): distance of each control point from its fitted position."""

    points: ControlPoints
    T_grid_map: np.ndarray
    residuals_m: np.ndarray

    @property
    def rms_m(self) -> float:
        """RMS of the control points' residuals, m."""
        return float(np.sqrt(np.mean(self.residuals_m**2)))

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        """Points (P, 3) of the map frame in grid coordinates."""
        return (
            np.asarray(xyz, dtype=np.float64) @ self.T_grid_map[:3, :3].T + self.T_grid_map[:3, 3]
        )

    def rotate(self, vectors: np.ndarray) -> np.ndarray:
        """Directions (P, 3) (normals) of the map frame in the grid's axes."""
        return np.asarray(vectors, dtype=np.float64) @ self.T_grid_map[:3, :3].T

    def to_dict(self) -> dict[str, Any]:
        """The fit as JSON-ready values: source file, ``T_grid_map``, RMS and residuals (m)."""
        return {
            "control": self.points.source,
            "T_grid_map": self.T_grid_map.tolist(),
            "rms_m": self.rms_m,
            "residuals_m": dict(zip(self.points.names, map(float, self.residuals_m))),
        }


def _read_rows(path: Path, columns: tuple[str, ...]) -> tuple[tuple[str, ...], np.ndarray]:
    """(names, values (N, len(columns) - 1)) of a CSV whose first column in ``columns`` is ``name``
    and the rest numbers (the rules of :func:`read_control_points`)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in columns if c not in header]
            if missing:
                raise InputError(
                    f"{path}: no column {', '.join(missing)} (the header needs "
                    f"{', '.join(columns)})"
                )
            twice = sorted({h for h in header if h in columns and header.count(h) > 1})
            if twice:
                raise InputError(f"{path}: column {', '.join(twice)} appears twice in the header")
            col = {c: header.index(c) for c in columns}
            names: list[str] = []
            rows: list[list[float]] = []
            for fields in reader:
                line = reader.line_num
                fields = [v.strip() for v in fields]
                if not any(fields):
                    continue
                cell = {c: fields[i] if i < len(fields) else "" for c, i in col.items()}
                name = cell["name"] or f"line {line}"
                if name in names:
                    raise InputError(f"{path}, line {line}: control point {name!r} is listed twice")
                values = []
                for c in columns[1:]:
                    if not cell[c]:
                        raise InputError(f"{path}, line {line}: {c} is missing")
                    try:
                        v = float(cell[c])
                    except ValueError:
                        v = float("nan")
                    if not np.isfinite(v):
                        raise InputError(
                            f"{path}, line {line}: {c} {cell[c]!r} is not a finite number"
                        )
                    values.append(v)
                names.append(name)
                rows.append(values)
    except OSError as exc:
        raise InputError(f"{path}: cannot read control points: {exc.strerror}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: not a CSV control file ({exc})") from None
    return tuple(names), np.array(rows, dtype=np.float64).reshape(-1, len(columns) - 1)


def read_control_points(path: str | Path) -> ControlPoints:
    """Read a control file (module docstring).

    Raises:
        InputError: unreadable file, a missing or repeated column, a missing value or one that
            is not a finite number, a repeated name. Extra columns (and a spreadsheet's trailing
            commas) are ignored; a UTF-8 byte-order mark is allowed; lines are the file's.
    """
    names, data = _read_rows(Path(path), COLUMNS)
    return ControlPoints(str(path), names, data[:, :3], data[:, 3:])


def read_control_stations(path: str | Path) -> ControlStations:
    """Read a station file: ``name,stamp,grid_x,grid_y,grid_z`` (``stamp``: the bag's clock, s, as
    in ``trajectory_tum.txt``: the moment the robot's ``base_link`` origin was at the surveyed
    point).
    The same rules and errors as :func:`read_control_points`."""
    names, data = _read_rows(Path(path), STATION_COLUMNS)
    return ControlStations(str(path), names, data[:, 0], data[:, 1:])


def _residuals(
    map_xyz: np.ndarray, grid_xyz: np.ndarray, fit_on: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(T (4, 4), residuals (N,) m of every point) of the rigid fit made on the points ``fit_on``
    (N,) bool."""
    R, t = umeyama_rigid(map_xyz[fit_on], grid_xyz[fit_on])
    return transform(R, t), np.linalg.norm(map_xyz @ R.T + t - grid_xyz, axis=1)


def tilt_deg(T: np.ndarray) -> float:
    """Angle (deg) between the z axes of the two frames of a transform ``T`` (4, 4)."""
    return float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


def require_enough(n: int, source: str, what: str = "control point") -> None:
    """Refuse fewer than ``MIN_POINTS`` control points or stations (InputError naming
    ``source``)."""
    if n < MIN_POINTS:
        raise InputError(
            f"{source}: {n} {what}(s); give at least {MIN_POINTS}, not on one line "
            "(with 3 a wrong coordinate tilts the fit without showing in the residuals)"
        )


def fit_control(
    points: ControlPoints,
    max_residual_m: float = DEFAULT_MAX_RESIDUAL_M,
    min_spread_m: float = MIN_SPREAD_M,
    max_tilt_deg: float = MAX_TILT_DEG,
    what: str = "control point",
    blunder: str = "coordinate or a wrong pick",
) -> ControlFit:
    """Least-squares rigid fit of the map points onto the grid points.

    When a point is further than ``max_residual_m`` from the fit of all, or the fit tilts the
    map by more than ``max_tilt_deg``, the one named is the point whose removal leaves the
    others fitting best (a single wrong point pulls the fit towards itself, so its own residual
    need not be the largest).

    Raises:
        InputError: fewer than ``MIN_POINTS`` points, points that do not span two directions
            (the rotation about their line would be free), or a point off the fit (named, with
            its distance from the fit of the others).
    """
    n = len(points.names)
    require_enough(n, points.source, what)
    spread = principal_spread(points.map_xyz)
    if spread[1] < min_spread_m:
        raise InputError(
            f"{points.source}: the {what}s lie on a line (they spread {spread[1]:.3f} m across "
            f"it; at least {min_spread_m:g} m fixes the rotation about it)"
        )
    T, residuals = _residuals(points.map_xyz, points.grid_xyz, np.ones(n, bool))
    if residuals.max() > max_residual_m or tilt_deg(T) > max_tilt_deg:
        best_rms, suspect, off = np.inf, 0, 0.0
        for k in range(
            n
        ):  # leave one out: the blunder is the point whose removal fits the rest best
            others = np.arange(n) != k
            _, r = _residuals(points.map_xyz, points.grid_xyz, others)
            rms = float(np.sqrt(np.mean(r[others] ** 2)))
            if rms < best_rms:
                best_rms, suspect, off = rms, k, float(r[k])
        raise InputError(
            f"{points.source}: {what} {points.names[suspect]!r} is {off:.3f} m from the fit of the "
            f"other {n - 1} (the fit of all {n} misses by up to {residuals.max():.3f} m and tilts "
            "the map "
            f"{tilt_deg(T):.2f} deg; limits {max_residual_m:g} m, {max_tilt_deg:g} deg): a wrong "
            f"{blunder}?"
        )
    return ControlFit(points, T, residuals)
