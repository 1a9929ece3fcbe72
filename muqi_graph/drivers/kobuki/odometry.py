"""Wheel odometry from the Kobuki's 16-bit encoder counts (and optionally its gyro heading).

Ticks wrap at 65536: the step between two frames is taken modulo 65536 into [-32768, 32768),
which is exact while a wheel turns less than 32768 ticks (12.7 turns, 2.8 m) per 20 ms frame.
Distance per tick: 2 pi r / ticks_per_revolution. Integration on the arc, as the simulator's
odometry does, in the odom frame (origin at the first frame).
"""

from __future__ import annotations

import math

from muqi_graph.geometry import integrate_arc
from muqi_graph.hardware.settings import RobotConfig


def tick_delta(new: int, old: int) -> int:
    """Signed change of a 16-bit counter."""
    return ((new - old + 32768) & 0xFFFF) - 32768


class TickOdometry:
    """Pose (x m, y m, yaw rad) and body speeds from successive encoder and timestamp readings."""

    def __init__(self, robot: RobotConfig, use_gyro: bool = False) -> None:
        self.robot = robot
        self.use_gyro = use_gyro
        self.m_per_tick = 2.0 * math.pi * robot.wheel_radius / robot.ticks_per_revolution
        self.x = self.y = self.yaw = 0.0
        self.v = self.w = 0.0
        self._last: tuple[int, int, int] | None = None
        self._gyro0: float | None = None
        self._gyro_last: float | None = None

    def update(
        self, timestamp_ms: int, left: int, right: int, gyro_angle: float | None = None
    ) -> bool:
        """Add one frame; False for the first (it only sets the reference)."""
        if self._last is None:
            self._last = (timestamp_ms, left, right)
            self._gyro0 = self._gyro_last = gyro_angle
            return False
        t0, l0, r0 = self._last
        self._last = (timestamp_ms, left, right)
        dl = tick_delta(left, l0) * self.m_per_tick
        dr = tick_delta(right, r0) * self.m_per_tick
        d = 0.5 * (dl + dr)
        dyaw = (dr - dl) / self.robot.wheel_separation
        if self.use_gyro and gyro_angle is not None and self._gyro_last is not None:
            dyaw = math.remainder(gyro_angle - self._gyro_last, 2 * math.pi)
            self._gyro_last = gyro_angle
        self.x, self.y, self.yaw = integrate_arc(self.x, self.y, self.yaw, d, dyaw)
        dt = ((timestamp_ms - t0) & 0xFFFF) / 1000.0
        if dt > 0:
            self.v, self.w = d / dt, dyaw / dt
        return True
