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
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import InputError
from muqi_graph.eval.align import MIN_SPREAD_M, principal_spread
from muqi_graph.eval.trajectory import umeyama_rigid

COLUMNS = ("name", "map_x", "map_y", "map_z", "grid_x", "grid_y", "grid_z")
DEFAULT_MAX_RESIDUAL_M = 0.10  # a control point further than this from the fit is refused (a blunder)


@dataclass(frozen=True)
class ControlPoints:
    """Named pairs: ``map_xyz`` (N, 3) in the run's frame, ``grid_xyz`` (N, 3) in the survey's, m."""

    source: str
    names: tuple[str, ...]
    map_xyz: np.ndarray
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
        return float(np.sqrt(np.mean(self.residuals_m**2)))

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        """Points (P, 3) of the map frame in grid coordinates."""
        return np.asarray(xyz, dtype=np.float64) @ self.T_grid_map[:3, :3].T + self.T_grid_map[:3, 3]

    def rotate(self, vectors: np.ndarray) -> np.ndarray:
        """Directions (P, 3) (normals) of the map frame in the grid's axes."""
        return np.asarray(vectors, dtype=np.float64) @ self.T_grid_map[:3, :3].T

    def to_dict(self) -> dict[str, Any]:
        return {"control": self.points.source, "T_grid_map": self.T_grid_map.tolist(), "rms_m": self.rms_m,
                "residuals_m": dict(zip(self.points.names, map(float, self.residuals_m)))}


def read_control_points(path: str | Path) -> ControlPoints:
    """Read a control file (module docstring).

    Raises:
        InputError: unreadable file, a missing column, a value that is not a finite number, a
            repeated name.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                raise InputError(f"{path}: no column {', '.join(missing)} (the header needs {', '.join(COLUMNS)})")
            names: list[str] = []
            rows: list[list[float]] = []
            for line, raw in enumerate(reader, start=2):
                row = {(k or "").strip(): (v or "").strip() for k, v in raw.items()}
                if not any(row.values()):
                    continue
                name = row["name"] or f"line {line}"
                if name in names:
                    raise InputError(f"{path}, line {line}: control point {name!r} is listed twice")
                values = []
                for c in COLUMNS[1:]:
                    try:
                        v = float(row[c])
                    except ValueError:
                        v = float("nan")
                    if not np.isfinite(v):
                        raise InputError(f"{path}, line {line}: {c} {row[c]!r} is not a finite number")
                    values.append(v)
                names.append(name)
                rows.append(values)
    except OSError as exc:
        raise InputError(f"{path}: cannot read control points: {exc.strerror}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: not a CSV control file ({exc})") from None
    data = np.array(rows, dtype=np.float64).reshape(-1, 6)
    return ControlPoints(str(path), tuple(names), data[:, :3], data[:, 3:])


def fit_control(points: ControlPoints, max_residual_m: float = DEFAULT_MAX_RESIDUAL_M,
                min_spread_m: float = MIN_SPREAD_M) -> ControlFit:
    """Least-squares rigid fit of the map points onto the grid points.

    Raises:
        InputError: fewer than 3 points, points that do not span two directions (the rotation
            about their line would be free), or a point further than ``max_residual_m`` from
            the fit (named, with its residual).
    """
    n = len(points.names)
    if n < 3:
        raise InputError(f"{points.source}: {n} control point(s); a rigid fit needs at least 3, not on one line")
    spread = principal_spread(points.map_xyz)
    if spread[1] < min_spread_m:
        raise InputError(f"{points.source}: the control points lie on a line (they spread {spread[1]:.3f} m across "
                         f"it; at least {min_spread_m:g} m fixes the rotation about it)")
    R, t = umeyama_rigid(points.map_xyz, points.grid_xyz)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    residuals = np.linalg.norm(points.map_xyz @ R.T + t - points.grid_xyz, axis=1)
    worst = int(np.argmax(residuals))
    if residuals[worst] > max_residual_m:
        raise InputError(f"{points.source}: control point {points.names[worst]!r} is {residuals[worst]:.3f} m from the "
                         f"fit of all {n} (more than {max_residual_m:g} m): a wrong coordinate or a wrong pick?")
    return ControlFit(points, T, residuals)
