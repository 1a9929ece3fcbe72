"""Safety watchdog between the navigator and the robot.

- No scan for ``scan_timeout_s`` (0.5 s): stop (v = w = 0) until scans come back.
- An obstacle inside the footprint margin (an endpoint of the last virtual scan within
  ``body_radius + footprint_margin`` of the robot centre): stop every motion toward it. The
  robot is round, so turning in place is still allowed, and so is moving away from the obstacle
  (forward when it is behind, backward when it is in front); without that a robot that stopped
  next to a wall could never leave.
"""

from __future__ import annotations

import math

import numpy as np


class SafetyWatchdog:
    """Filters velocity commands; counts the stops it made."""

    def __init__(self, scan_timeout_s: float, stop_radius: float) -> None:
        self.scan_timeout_s = scan_timeout_s
        self.stop_radius = stop_radius
        self.scan_timeouts = 0
        self.proximity_stops = 0
        self._active: str | None = None

    def filter(
        self, t: float, last_scan_t: float, v: float, w: float, points_base: np.ndarray | None
    ) -> tuple[float, float, str | None]:
        """(v, w, reason): the command to send and why it was cut (None = untouched).

        Args:
            t: now, s.
            last_scan_t: receipt time of the last scan, s.
            v: commanded linear velocity, m/s.
            w: commanded angular velocity, rad/s (never cut by an obstacle: the robot is round).
            points_base: (M, 2) obstacle points in base_link, m (None = none known).
        """
        if t - last_scan_t > self.scan_timeout_s:
            self._count("scan timeout")
            return 0.0, 0.0, "scan timeout"
        if points_base is not None and len(points_base):
            d = np.hypot(points_base[:, 0], points_base[:, 1])
            j = int(np.argmin(d))
            if d[j] < self.stop_radius:
                ahead = points_base[j, 0] > 0.0
                if (ahead and v > 0.0) or (not ahead and v < 0.0):
                    self._count("obstacle in footprint margin")
                    return 0.0, w, "obstacle in footprint margin"
        self._active = None
        return v, w, None

    def _count(self, reason: str) -> None:
        if self._active != reason:  # count episodes, not control steps
            if reason == "scan timeout":
                self.scan_timeouts += 1
            else:
                self.proximity_stops += 1
        self._active = reason


def points_in_base(points_map: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Map-frame points (M, 2) expressed in base_link at ``pose`` (x, y, yaw)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = points_map[:, 0] - pose[0], points_map[:, 1] - pose[1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy])
