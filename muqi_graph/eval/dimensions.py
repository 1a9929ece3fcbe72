"""Named dimension checks of a cloud against a built-in world: wall pairs and room sizes.

A check is a pair of parallel planes of the world (``axis`` x, y or z at the nominal coordinates
``lo`` and ``hi``, taken from ``BuiltinWorld.dimensions``) and a box ``region`` (the other two
axes' ranges) where both planes are plain wall, floor or ceiling (away from doors, columns,
beams, pillars). A plane's measured position is the median coordinate of the cloud points of the
region within ``BAND`` of the nominal plane; the measured dimension is ``hi - lo`` of the measured
positions; its error is measured minus nominal. The residuals (coordinate minus nominal) of each
plane's points are kept for the per-wall histograms. World frame, metres.

The mine has no planar walls (seeded roughness on curved drifts): it has no checks here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

BAND = 0.08  # m: points this close to a nominal plane belong to it (columns etc. stand further off)
MIN_POINTS = 30  # a plane with fewer points is "not seen"
AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class Check:
    """Dimension ``name`` = distance between planes ``axis = lo`` and ``axis = hi`` inside
    ``region`` ({other axis: (min, max)})."""

    name: str
    axis: str
    lo: float
    hi: float
    region: dict[str, tuple[float, float]]
    exclude: tuple[tuple[str, float, float], ...] = ()  # (axis, min, max) slabs left out (columns)

    @property
    def nominal(self) -> float:
        """The true dimension ``hi - lo``, m."""
        return self.hi - self.lo


def checks_for(world: str) -> list[Check]:
    """The checks of a built-in world (empty for worlds without planar walls or unknown names)."""
    from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES, build_world

    if world not in BUILTIN_WORLD_NAMES or world == "mine":
        return []
    d = build_world(world).dimensions
    m = 0.05  # keep off the corners
    if world == "box":
        wx, wy, h = d["wall_x"], d["wall_y"], d["height"]
        return [
            Check("length", "x", -wx, wx, {"y": (-wy + m, wy - m), "z": (m, h - m)}),
            Check("width", "y", -wy, wy, {"x": (-wx + m, wx - m), "z": (m, h - m)}),
            Check("height", "z", 0.0, h, {"x": (-wx + m, wx - m), "y": (-wy + m, wy - m)}),
        ]
    if world == "corridor":
        from muqi_graph.sim.worlds import _CORRIDOR_COLUMNS  # the generator's column table

        x0, x1, hw, h = d["x_min"], d["x_max"], d["corridor_width"] / 2, d["ceiling_height"]
        cols = tuple(
            ("x", xc - d["column_size"] / 2 - 0.1, xc + d["column_size"] / 2 + 0.1)
            for xc, _side, _p in _CORRIDOR_COLUMNS
        )
        return [
            Check(
                "corridor_width",
                "y",
                -hw,
                hw,
                {"x": (x0 + 0.3, x1 - 0.3), "z": (0.1, h - 0.1)},
                cols,
            ),
            Check(
                "ceiling_height",
                "z",
                0.0,
                h,
                {"x": (x0 + 0.3, x1 - 0.3), "y": (-hw + 0.4, hw - 0.4)},
            ),
            Check(
                "corridor_length", "x", x0, x1, {"y": (-hw + 0.4, hw - 0.4), "z": (0.1, h - 0.1)}
            ),
        ]
    if world == "basement":
        H, z = d["ceiling_height"], (0.1, 2.0)  # below the beams, tray and pipe
        a_l, a_w = d["room_a_length"], d["room_a_width"] / 2
        c_x0 = a_l + d["wall_thickness"]
        c_x1 = c_x0 + d["corridor_length"]
        b_x0 = c_x1 + d["wall_thickness"]
        b_l, b_w, c_w = d["room_b_length"], d["room_b_width"] / 2, d["corridor_width"] / 2
        return [
            Check("room_a_length", "x", 0.0, a_l, {"y": (-a_w + m, -0.7), "z": z}),
            Check("room_a_width", "y", -a_w, a_w, {"x": (m, a_l - m), "z": z}),
            Check("room_b_length", "x", b_x0, b_x0 + b_l, {"y": (-b_w + m, -0.6), "z": z}),
            Check("room_b_width", "y", -b_w, b_w, {"x": (b_x0 + m, b_x0 + b_l - 0.7), "z": z}),
            Check("corridor_width", "y", -c_w, c_w, {"x": (c_x0 + m, c_x1 - m), "z": z}),
            Check("ceiling_height", "z", 0.0, H, {"x": (1.25, 2.25), "y": (0.3, a_w - m)}),
            Check("total_length", "x", 0.0, d["total_length"], {"y": (-1.4, -0.7), "z": z}),
        ]
    return []


def _plane_points(points: np.ndarray, c: Check, coord: float) -> np.ndarray:
    ax = AXES[c.axis]
    keep = np.abs(points[:, ax] - coord) <= BAND
    for other, (a, b) in c.region.items():
        o = AXES[other]
        keep &= (points[:, o] >= a) & (points[:, o] <= b)
    for other, a, b in c.exclude:
        o = AXES[other]
        keep &= ~((points[:, o] >= a) & (points[:, o] <= b))
    return points[keep, ax] - coord


def dimension_checks(
    points: np.ndarray, world: str
) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]]:
    """Results of the world's checks on ``points`` (P, 3, world frame) and per-wall residuals.

    Returns:
        (rows, residuals): a row per check (name, nominal_m, measured_m or None, error_m or None,
        points of each plane, why when not measured); residuals {"name: axis=coord": (k,) m}.
    """
    rows: list[dict[str, Any]] = []
    res: dict[str, np.ndarray] = {}
    for c in checks_for(world):
        r_lo, r_hi = _plane_points(points, c, c.lo), _plane_points(points, c, c.hi)
        res[f"{c.name}: {c.axis}={c.lo:g}"] = r_lo
        res[f"{c.name}: {c.axis}={c.hi:g}"] = r_hi
        row: dict[str, Any] = {
            "name": c.name,
            "nominal_m": c.nominal,
            "points_lo": int(len(r_lo)),
            "points_hi": int(len(r_hi)),
        }
        if len(r_lo) < MIN_POINTS or len(r_hi) < MIN_POINTS:
            row |= {
                "measured_m": None,
                "error_m": None,
                "why": f"fewer than {MIN_POINTS} cloud points on a plane "
                "(the map did not cover it)",
            }
        else:
            meas = (c.hi + float(np.median(r_hi))) - (c.lo + float(np.median(r_lo)))
            row |= {"measured_m": meas, "error_m": meas - c.nominal}
        rows.append(row)
    return rows, res


def plan_dimension_checks(
    points: np.ndarray, world: str, height: float, thickness: float
) -> list[dict[str, Any]]:
    """The world's horizontal checks measured on the plan slice only: the cloud points (P, 3,
    world frame) within ``height +- thickness / 2`` (what the 2D plan shows). Vertical checks
    (ceiling height) do not exist on a slice and are left out."""
    slab = points[np.abs(points[:, 2] - height) <= thickness / 2]
    rows, _ = dimension_checks(slab, world)
    horizontal = {c.name for c in checks_for(world) if c.axis != "z"}
    return [r | {"slice_height_m": height} for r in rows if r["name"] in horizontal]
