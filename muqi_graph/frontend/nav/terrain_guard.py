"""Holds the robot short of floor the nodding lidar has not seen yet, where the ground is not level.

The traversability grid (:mod:`.traversability`) knows a cell's floor only once the nodding lidar
looked at it; the tilt pitches the scan plane, so the floor ahead is seen once per nod cycle, in
the down-forward half. A robot that drives on before that drives blind onto a slope or a rock the
height band cannot see. On ground that is not level (the plane fitted to the known floor within
``radius`` m of the robot slopes, or too little of that floor lies on it) the guard stops
forward motion while a cell of the corridor ahead (the robot's width, from ``near`` to
``near + ahead`` m in front of its centre) is unknown; turning is left alone. Nearer than ``near``
the lidar sees nothing from here (its own body), so those cells are not asked for. On level floor
it does nothing: there the height band sees what the base cannot climb.

Frames: the PF map frame (m, rad), as the traversability grid.
"""

from __future__ import annotations

import math

import numpy as np

from muqi_graph.frontend.nav.traversability import UNKNOWN, TraversabilityGrid


class TerrainGuard:
    """Cuts forward commands toward unseen floor on uneven ground (module doc).

    Args:
        half_width: half the corridor's width, m (the robot's body radius).
        near: where the corridor starts ahead of the robot's centre, m.
        ahead: its length, m.
        radius: the known floor within this of the robot decides whether the ground is level, m.
        level_slope_deg: that floor's plane is level up to this slope, deg.
        min_inliers: ... and where at least this share of its cells lie within 2 cm of it.
        max_wait_s: a hold longer than this is no longer a wait (:meth:`waiting`): the floor
            ahead stayed unseen (the nod cycle, s).
    """

    def __init__(
        self,
        half_width: float,
        near: float,
        ahead: float,
        radius: float,
        level_slope_deg: float,
        min_inliers: float,
        max_wait_s: float = math.inf,
    ) -> None:
        self.half_width = half_width
        self.near = near
        self.ahead = ahead
        self.radius = radius
        self.level_slope = math.tan(math.radians(level_slope_deg))
        self.min_inliers = min_inliers
        self.max_wait_s = max_wait_s
        self.holds = 0  # episodes of held forward motion
        self._holding = False
        self._held_since = math.inf
        self._uneven = False
        self._checked = (-1, math.inf, math.inf)  # grid revision and position of the last check

    def uneven(self, trav: TraversabilityGrid, x: float, y: float) -> bool:
        """Whether the known floor within ``radius`` of (x, y) is not one level plane: its fitted
        plane slopes more than ``level_slope_deg``, or fewer than ``min_inliers`` of its cells lie
        within 2 cm of it. Where too little is known for a plane, the last verdict stands (False
        before the first): uneven ground stays uneven until level floor is seen round the robot.
        Recomputed when the grid changed or the robot moved 10 cm."""
        rev, cx, cy = self._checked
        if trav.revision == rev and math.hypot(x - cx, y - cy) < 0.1:
            return self._uneven
        # a plane over the floor round the robot, not over the first strip the nod showed
        plane = trav.floor_plane(x, y, self.radius, min_cells=30, min_spread=0.1 * self.radius)
        if plane is not None:  # too little floor known for a plane: the last verdict stands
            self._uneven = (
                math.hypot(plane[1], plane[2]) > self.level_slope or plane[3] < self.min_inliers
            )
        self._checked = (trav.revision, x, y)
        return self._uneven

    def unseen_ahead(self, trav: TraversabilityGrid, pose: tuple[float, float, float]) -> bool:
        """Whether a cell of the corridor ahead of ``pose`` (x, y, yaw) is unknown."""
        step = 0.5 * trav.cell
        along = np.arange(self.near, self.near + self.ahead + 1e-9, step)
        across = np.arange(-self.half_width, self.half_width + 1e-9, step)
        a, b = np.meshgrid(along, across)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        px = pose[0] + c * a - s * b
        py = pose[1] + s * a + c * b
        return bool((trav.classes_at(px.ravel(), py.ravel()) == UNKNOWN).any())

    def filter(
        self,
        t: float,
        v: float,
        w: float,
        pose: tuple[float, float, float],
        trav: TraversabilityGrid | None,
    ) -> tuple[float, float, bool]:
        """(v, w, held): the command at time ``t`` s with forward motion cut where it would reach
        unseen floor on uneven ground, and whether it was cut."""
        held = (
            trav is not None
            and v > 0.0
            and self.uneven(trav, pose[0], pose[1])
            and self.unseen_ahead(trav, pose)
        )
        if held and not self._holding:
            self.holds += 1
            self._held_since = t
        self._holding = held
        return (0.0 if held else v), w, held

    def waiting(self, t: float) -> bool:
        """Whether the robot is held and has been for at most ``max_wait_s``: waiting for the nod
        to show the floor ahead. Longer, the floor there is not coming into view (a pit, a
        shadow) and the wait is a dead end like any other."""
        return self._holding and t - self._held_since <= self.max_wait_s
