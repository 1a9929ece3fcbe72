"""Driving waypoints with the potential field and the polar controller; A* out of local minima.

Every navigation step (one per scan, ~10 Hz) the potential field (:mod:`.potential_field`) takes
one step from the robot toward the current waypoint over the obstacles of the current scan and
the map; that step is the intermediate goal the polar controller drives to (thesis 3.2), at the
field's speed limit. The control loop asks :meth:`Navigator.command` at its own rate.

Local minima (Koren & Borenstein 1991): when the distance to the waypoint shrank by less than
``stall_progress`` in ``stall_window_s``, or grad U vanishes away from the waypoint, the robot is
in a local minimum of U. The navigator then plans A* on the inflated grid to the waypoint and
lets the field chase a carrot ``escape_lookahead`` m ahead along that path until the waypoint is
reached (repulsion still acts). When no path exists the navigator reports itself ``blocked``.

Frames: everything in the map frame of the PF SLAM (m, rad).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from muqi_graph.frontend.nav.grid_plan import PlanGrid, astar
from muqi_graph.frontend.nav.potential_field import FieldStep, Obstacles, field_step
from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.frontend.polar import polar_command
from muqi_graph.frontend.settings import ControllerConfig
from muqi_graph.hardware.settings import RobotConfig


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class NavStatus:
    """What the last navigation step did."""

    mode: str = "idle"  # idle | field | escape | settle | done | blocked
    waypoint: int = 0
    local_minima: int = 0
    step: FieldStep | None = None
    events: list[str] = field(default_factory=list)


class Navigator:
    """Follows waypoints (x, y) in the map frame; the last one optionally with a final heading.

    Args:
        cfg: navigation settings; ctrl, robot: the polar controller and base limits.
    """

    def __init__(self, cfg: NavConfig, ctrl: ControllerConfig, robot: RobotConfig) -> None:
        self.cfg = cfg
        self.ctrl = ctrl
        self.robot = robot
        self.waypoints: list[tuple[float, float]] = []
        self.final_yaw: float | None = None
        self.status = NavStatus()
        self._target: tuple[float, float, float] | None = None
        self._speed = cfg.speed_near
        self._history: deque[tuple[float, float]] = deque()
        self._escape: list[tuple[float, float]] | None = None
        self._remaining = 0.0

    # -- route -------------------------------------------------------------------------------
    def set_route(
        self, waypoints: list[tuple[float, float]], final_yaw: float | None = None
    ) -> None:
        """Drive through ``waypoints``; settle on the last one with ``final_yaw`` when given."""
        self.waypoints = list(waypoints)
        self.final_yaw = final_yaw
        self.status = NavStatus(
            mode="field" if waypoints else "done", local_minima=self.status.local_minima
        )
        self._history.clear()
        self._escape = None
        self._target = None

    @property
    def done(self) -> bool:
        """True when the route is finished (or none was set)."""
        return self.status.mode in ("done", "idle")

    @property
    def blocked(self) -> bool:
        """True when the route was given up: no path out of a local minimum, or stuck on it."""
        return self.status.mode == "blocked"

    def hold(self, dt: float) -> None:
        """The robot was held still by something else (the terrain guard) for ``dt`` s: that time
        does not count toward a local minimum (the progress history moves forward by it), the
        time it drove between holds does."""
        self._history = deque((t + dt, d) for t, d in self._history)

    def stop(self) -> None:
        """Drop the route and the intermediate goal; :meth:`command` gives (0, 0) until the next."""
        self.waypoints = []
        self.status.mode = "idle"
        self._target = None

    # -- one navigation step -----------------------------------------------------------------
    def update(
        self,
        t: float,
        pose: tuple[float, float, float],
        obstacles: Obstacles,
        grid: PlanGrid | None,
    ) -> None:
        """Recompute the intermediate goal from the pose (x, y, yaw), the obstacles and the grid."""
        st = self.status
        if st.mode in ("idle", "done", "blocked"):
            self._target = None
            return
        cfg = self.cfg
        x, y = pose[0], pose[1]
        last = st.waypoint == len(self.waypoints) - 1
        wx, wy = self.waypoints[st.waypoint]
        dist = math.hypot(wx - x, wy - y)
        if not last and dist < cfg.waypoint_tolerance:
            st.waypoint += 1
            self._history.clear()
            self._escape = None
            return self.update(t, pose, obstacles, grid)
        if last:
            if self.final_yaw is None and dist < cfg.waypoint_tolerance:
                st.mode = "done"
                self._target = None
                return
            if self.final_yaw is not None and dist < max(3 * cfg.goal_tolerance, 0.15):
                st.mode = "settle"  # close in with the polar controller alone, to the exact pose
                self._target = (wx, wy, self.final_yaw)
                self._speed = cfg.speed_near
                if dist < cfg.goal_tolerance and abs(
                    _wrap(self.final_yaw - pose[2])
                ) < math.radians(self.ctrl.heading_tolerance_deg):
                    st.mode = "done"
                    self._target = None
                return
        goal = (wx, wy)
        # what must shrink: the distance to the waypoint, or what is left of the escape path
        progress_dist = dist
        if self._escape is not None:
            goal = self._carrot(x, y)
            if self._escape is not None:
                progress_dist = self._remaining
        step = field_step((x, y), goal, obstacles, cfg)
        st.step = step
        # local-minimum test
        self._history.append((t, progress_dist))
        # on the escape path the robot may first have to turn round and back out slowly: twice the
        # window
        window = cfg.stall_window_s * (2.0 if self._escape is not None else 1.0)
        while self._history and t - self._history[0][0] > window:
            self._history.popleft()
        stalled = (
            t - self._history[0][0] >= 0.95 * window
            and self._history[0][1] - progress_dist < cfg.stall_progress
        )
        flat = step.gradient_norm < cfg.min_gradient and dist > cfg.waypoint_tolerance
        if (stalled or flat) and self._escape is None:
            st.local_minima += 1
            st.events.append(f"local minimum at ({x:.2f}, {y:.2f}), t={t:.1f} s")
            path = self._plan(grid, (x, y), (wx, wy))
            self._history.clear()
            if path is None:
                st.mode = "blocked"
                self._target = None
                return
            self._escape = path
            st.mode = "escape"
            step = field_step((x, y), self._carrot(x, y), obstacles, cfg)
            st.step = step
        elif stalled and self._escape is not None:
            # stuck even on the A* path: give up this route, the explorer chooses again
            st.mode = "blocked"
            self._target = None
            return
        heading = (
            math.atan2(step.goal[1] - y, step.goal[0] - x)
            if (step.goal[0], step.goal[1]) != (x, y)
            else pose[2]
        )
        self._target = (step.goal[0], step.goal[1], heading)
        self._speed = step.speed

    def _plan(
        self, grid: PlanGrid | None, a: tuple[float, float], b: tuple[float, float]
    ) -> list[tuple[float, float]] | None:
        if grid is None:
            return None
        s = grid.nearest_traversable(a[0], a[1], 0.6)
        g = grid.nearest_traversable(b[0], b[1], 0.6)
        if s is None or g is None:
            return None
        cells = astar(grid, s, g)
        if cells is None:
            return None
        xs, ys = grid.center(np.array([c[0] for c in cells]), np.array([c[1] for c in cells]))
        return list(zip(xs.tolist(), ys.tolist())) + [b]

    def _carrot(self, x: float, y: float) -> tuple[float, float]:
        """The point ``escape_lookahead`` m along the escape path past its point nearest (x, y)."""
        assert self._escape is not None  # only called on an escape path
        p = np.asarray(self._escape)
        j = int(np.argmin(np.hypot(p[:, 0] - x, p[:, 1] - y)))
        # drop what is behind
        self._escape = self._escape[j:]
        p = p[j:]
        seg = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
        acc = np.concatenate([[0.0], np.cumsum(seg)])
        self._remaining = float(acc[-1])
        k = int(np.searchsorted(acc, self.cfg.escape_lookahead))
        if k >= len(p) - 1:
            self._escape = None  # the end of the escape path is the waypoint itself
            self._history.clear()
            return (float(p[-1, 0]), float(p[-1, 1]))
        return (float(p[k, 0]), float(p[k, 1]))

    # -- control -----------------------------------------------------------------------------
    def command(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """(v, w) toward the intermediate goal with the polar controller; (0, 0) without one."""
        if self._target is None:
            return 0.0, 0.0
        if self.status.mode == "settle":
            return polar_command(pose, self._target, self.ctrl, self.robot, speed_limit=self._speed)
        # pass-through target: aim at it, no final heading (as RouteFollower does for pass-through
        # waypoints)
        tx, ty, th = self._target
        ctrl = self.ctrl
        if math.hypot(tx - pose[0], ty - pose[1]) < ctrl.goal_tolerance:
            return 0.0, 0.0
        return polar_command(pose, (tx, ty, th), ctrl, self.robot, speed_limit=self._speed)
