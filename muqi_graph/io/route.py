"""Route files: the waypoints a survey mission drives through.

YAML, world frame, metres and degrees::

    waypoints:          # at least one; [x, y] or [x, y, yaw_deg] (yaw only on the last is useful)
      - [1.0, 0.0]
      - [3.0, 3.0, 90]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from muqi_graph.errors import RouteError
from muqi_graph.io.yaml_file import read_yaml


@dataclass
class Waypoint:
    """A route point in the controller's frame: (x, y) m, heading rad or None (= along the
    route)."""

    x: float
    y: float
    yaw: float | None = None


def parse_waypoints(items: object, source: str) -> list[Waypoint]:
    """Waypoints (world frame, yaw in rad) from a list of [x, y] or [x, y, yaw_deg]."""
    if not isinstance(items, list) or not items:
        raise RouteError(
            f"{source}: 'waypoints' must be a non-empty list of [x, y] or [x, y, yaw_deg]"
        )
    out: list[Waypoint] = []
    for i, item in enumerate(items):
        if not isinstance(item, (list, tuple)) or len(item) not in (2, 3):
            raise RouteError(
                f"{source}: waypoint {i} must be [x, y] or [x, y, yaw_deg], got {item!r}"
            )
        try:
            vals = [float(v) for v in item]
        except (TypeError, ValueError):
            raise RouteError(f"{source}: waypoint {i} has a non-numeric value: {item!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise RouteError(f"{source}: waypoint {i} has a non-finite value: {item!r}")
        out.append(Waypoint(vals[0], vals[1], math.radians(vals[2]) if len(vals) == 3 else None))
    return out


def load_route(path: str | Path) -> list[Waypoint]:
    """Read a route YAML file; raises :class:`RouteError` naming the file and the problem."""
    p = Path(path)
    data = read_yaml(p, "route", RouteError)
    if not isinstance(data, dict) or "waypoints" not in data:
        raise RouteError(f"{p}: expected a mapping with a 'waypoints' list")
    return parse_waypoints(data["waypoints"], str(p))


def to_odom_frame(waypoints: list[Waypoint], start: tuple[float, float, float]) -> list[Waypoint]:
    """Waypoints re-expressed in the odom frame, whose origin is the robot's start pose."""
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    out = []
    for wp in waypoints:
        dx, dy = wp.x - x0, wp.y - y0
        out.append(
            Waypoint(c * dx + s * dy, -s * dx + c * dy, None if wp.yaw is None else wp.yaw - yaw0)
        )
    return out
