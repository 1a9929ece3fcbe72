"""The thesis' polar controller (section 2.2.2) and a waypoint route follower built on it.

For a robot at (x, y, theta) and a goal (x_d, y_d, theta_d)::

    rho   = |goal - p|
    alpha = atan2(dy, dx) - theta
    beta  = theta_d - atan2(dy, dx)
    v = k_rho rho,   w = k_alpha alpha + k_beta beta

(stable for k_rho > 0, k_beta < 0, k_alpha > k_rho). Two additions make it usable on a real base:
v is scaled by max(cos alpha, 0) so the robot turns toward a goal behind it instead of driving
away, and inside ``goal_tolerance`` the robot turns in place to theta_d (the polar law alone
converges only asymptotically in heading).
"""

from __future__ import annotations

import math

import numpy as np

from muqi_graph.frontend.settings import ControllerConfig
from muqi_graph.hardware.settings import RobotConfig
from muqi_graph.io.route import Waypoint


def _wrap(a: float) -> float:
    """Scalar angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def polar_command(
    pose: tuple[float, float, float],
    goal: tuple[float, float, float],
    ctrl: ControllerConfig,
    robot: RobotConfig,
    speed_limit: float | None = None,
) -> tuple[float, float]:
    """(v m/s, w rad/s) that drive ``pose`` (x, y, yaw) toward ``goal`` (x, y, yaw), one frame."""
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    rho = math.hypot(dx, dy)
    limit = ctrl.cruise_speed if speed_limit is None else speed_limit
    if rho < ctrl.goal_tolerance:
        err = _wrap(goal[2] - pose[2])
        return 0.0, _clamp(ctrl.k_alpha * err, robot.max_angular_speed)
    bearing = math.atan2(dy, dx)
    alpha = _wrap(bearing - pose[2])
    beta = _wrap(goal[2] - bearing)
    v = ctrl.k_rho * rho * max(math.cos(alpha), 0.0)
    w = ctrl.k_alpha * alpha + ctrl.k_beta * beta
    return min(v, limit, robot.max_linear_speed), _clamp(w, robot.max_angular_speed)


class RouteFollower:
    """Drives through waypoints with the polar controller, then settles on the last one.

    Pass-through waypoints count as reached within ``waypoint_tolerance`` and aim at the next
    waypoint's direction; the last one must be reached within ``goal_tolerance`` and
    ``heading_tolerance_deg``.
    """

    def __init__(
        self, waypoints: list[Waypoint], ctrl: ControllerConfig, robot: RobotConfig
    ) -> None:
        self.waypoints = waypoints
        self.ctrl = ctrl
        self.robot = robot
        self.index = 0
        self.done = len(waypoints) == 0
        self.reached: list[int] = []

    def _goal(self, i: int, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        wp = self.waypoints[i]
        if wp.yaw is not None:
            return wp.x, wp.y, wp.yaw
        if i + 1 < len(self.waypoints):
            nxt = self.waypoints[i + 1]
            return wp.x, wp.y, float(np.arctan2(nxt.y - wp.y, nxt.x - wp.x))
        prev = self.waypoints[i - 1] if i > 0 else Waypoint(pose[0], pose[1])
        if np.hypot(wp.x - prev.x, wp.y - prev.y) < 1e-6:
            return wp.x, wp.y, pose[2]
        return wp.x, wp.y, float(np.arctan2(wp.y - prev.y, wp.x - prev.x))

    def command(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """Velocity command for the current pose estimate; (0, 0) once the route is done."""
        if self.done:
            return 0.0, 0.0
        last = self.index == len(self.waypoints) - 1
        goal = self._goal(self.index, pose)
        rho = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
        if not last and rho < self.ctrl.waypoint_tolerance:
            self.reached.append(self.index)
            self.index += 1
            return self.command(pose)
        if (
            last
            and rho < self.ctrl.goal_tolerance
            and abs(_wrap(goal[2] - pose[2])) < math.radians(self.ctrl.heading_tolerance_deg)
        ):
            self.reached.append(self.index)
            self.done = True
            return 0.0, 0.0
        if not last:
            # pass-through: aim at the waypoint itself, heading handled by the next leg
            dx, dy = goal[0] - pose[0], goal[1] - pose[1]
            goal = (goal[0], goal[1], math.atan2(dy, dx))
        return polar_command(pose, goal, self.ctrl, self.robot)
