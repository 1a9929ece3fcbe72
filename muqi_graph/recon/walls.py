"""Per-wall statistics of a cloud in the thesis' box (used by the box bench and its test)."""

from __future__ import annotations

import numpy as np

# (name, axis, true coordinate) of the four walls of the box world
BOX_WALLS: tuple[tuple[str, int, float], ...] = (
    ("x-", 0, -0.44),
    ("x+", 0, 0.44),
    ("y-", 1, -0.255),
    ("y+", 1, 0.255),
)


def wall_points(
    points: np.ndarray,
    axis: int,
    coord: float,
    band: float = 0.03,
    edge: float = 0.04,
    half_extent: tuple[float, float] = (0.44, 0.255),
    z_range: tuple[float, float] = (0.0, 0.60),
) -> np.ndarray:
    """Coordinates along ``axis`` of the points within ``band`` of the wall ``coord``, away from its
    edges by ``edge``."""
    other = 1 - axis
    sel = (
        (np.abs(points[:, axis] - coord) < band)
        & (np.abs(points[:, other]) < half_extent[other] - edge)
        & (points[:, 2] > z_range[0] + edge)
        & (points[:, 2] < z_range[1] - edge)
    )
    return points[sel, axis]


def wall_stats(
    points: np.ndarray, band: float = 0.03, edge: float = 0.04
) -> dict[str, dict[str, float]]:
    """Mean, standard deviation and count of each box wall's points."""
    out = {}
    for name, axis, coord in BOX_WALLS:
        v = wall_points(points, axis, coord, band, edge)
        out[name] = {
            "true": coord,
            "mean": float(v.mean()) if len(v) else float("nan"),
            "sd": float(v.std()) if len(v) else float("nan"),
            "n": int(len(v)),
        }
    return out
