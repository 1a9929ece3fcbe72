"""Kobuki differential-drive base with encoder odometry, systematic errors and wheel slip.

The motor controller turns a (v, w) command into wheel speeds with the *nominal* geometry
(inverse kinematics, thesis 3.1.1: phi_r = (v + b w) / r, phi_l = (v - b w) / r). The base then
moves with its *true* geometry and loses a random slip fraction of each wheel's travel; the
encoders count the wheel rotation. Odometry integrates encoder ticks with the nominal geometry, so
it drifts from the truth by the configured errors. With a yaw gyro (:mod:`muqi_graph.sim.gyro`,
which senses the true turn rate) and ``use_gyro_heading``, odometry takes its heading increments
from the gyro's reported angle instead of the encoders' difference, as the Kobuki driver does
(``drivers/kobuki/odometry.py``). Velocities are constant within one control step
(the Kobuki's own controller runs at 50 Hz), and each step moves along an exact arc.

On a slope (``pitch``, ``roll`` of the body, set by the simulator from the floor) the wheels
still roll ``v dt`` along the ground and the body still turns ``w dt`` about its own z axis, so
the encoders and the gyro see what they see on the flat; the planar motion of the true pose is
the body's projected onto the horizontal: forward ``v cos(pitch)`` along the heading, heading rate
``w / (cos(pitch) cos(roll))`` (the yaw rate of R_z R_y R_x whose body z rate is ``w``, the roll
and pitch rates neglected). Level, both are exactly v and w.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from muqi_graph.geometry import integrate_arc
from muqi_graph.hardware.settings import RobotConfig
from muqi_graph.sim.gyro import YawGyro
from muqi_graph.sim.settings import OdometryNoiseConfig


def _clamp(value: float, limit: float) -> float:
    """``value`` clipped to [-limit, limit] (scalar; np.clip costs microseconds per call)."""
    return max(-limit, min(limit, float(value)))


class DiffDriveBase:
    """True motion and encoder odometry of the base.

    Args:
        robot: nominal geometry and limits.
        noise: systematic errors and slip.
        rng: the simulation's random generator (slip).
        start: true start pose (x, y, yaw) in the world frame.
        gyro: the base's yaw gyro, advanced with the true turn rate of every step (None: none).
        use_gyro_heading: odometry heading from ``gyro`` instead of the encoders.
    """

    def __init__(
        self,
        robot: RobotConfig,
        noise: OdometryNoiseConfig,
        rng: np.random.Generator,
        start: tuple[float, float, float],
        gyro: YawGyro | None = None,
        use_gyro_heading: bool = False,
    ) -> None:
        self.robot = robot
        self.noise = noise
        self.rng = rng
        self.x, self.y, self.yaw = start
        self.v = 0.0  # commanded-and-ramped body speeds (nominal), m/s and rad/s
        self.w = 0.0
        self.true_v = 0.0  # true body speeds during the last step
        self.true_w = 0.0
        self.planar_v = 0.0  # horizontal speed along the heading and heading rate, last step
        self.planar_w = 0.0
        self.roll = 0.0  # the body's tilt on the floor (rad), set by the simulator
        self.pitch = 0.0
        self._r_left = robot.wheel_radius * (1.0 + noise.left_radius_error)
        self._r_right = robot.wheel_radius * (1.0 + noise.right_radius_error)
        self._sep = robot.wheel_separation * (1.0 + noise.separation_error)
        self._slip = (0.0, 0.0)  # (left, right) slip ratios, an Ornstein-Uhlenbeck process
        self.burst_slip = (0.0, 0.0)  # extra (left, right) slip of an injected fault (sim.faults)
        self._slip_noise: list[np.ndarray] = []
        self.wheel_angle = [0.0, 0.0]  # accumulated (left, right) wheel rotation, rad
        self._ticks_seen = [0.0, 0.0]  # encoder count at the last odometry update
        self.odom = (0.0, 0.0, 0.0)  # odometry pose in the odom frame (origin = start pose)
        self.odom_v = 0.0
        self.odom_w = 0.0
        self.gyro = gyro
        self.use_gyro_heading = use_gyro_heading and gyro is not None
        self._gyro_seen = gyro.angle if gyro is not None else 0.0  # gyro angle at the last update

    def ramp(self, v_cmd: float, w_cmd: float, dt: float) -> tuple[float, float]:
        """Body speeds after one step of acceleration limits and saturation."""
        r = self.robot
        v_cmd = _clamp(v_cmd, r.max_linear_speed)
        w_cmd = _clamp(w_cmd, r.max_angular_speed)
        dv = _clamp(v_cmd - self.v, r.max_linear_accel * dt)
        dw = _clamp(w_cmd - self.w, r.max_angular_accel * dt)
        return self.v + dv, self.w + dw

    def _update_slip(self, dt: float) -> None:
        n = self.noise
        if n.slip_std <= 0:
            return
        if not self._slip_noise:
            # draw standard normals in blocks (one numpy call per 1000 steps, not per step)
            self._slip_noise = list(self.rng.standard_normal((1000, 2)))
        e = self._slip_noise.pop()
        a = math.exp(-dt / n.slip_time_constant)
        k = math.sqrt(1.0 - a * a) * n.slip_std
        self._slip = (a * self._slip[0] + k * e[0], a * self._slip[1] + k * e[1])

    def predict(self, v: float, w: float, dt: float) -> tuple[float, float, float, float, float]:
        """True pose after a step at nominal speeds (v, w), without committing it.

        Returns (x, y, yaw, true_v, true_w).
        """
        b = self.robot.wheel_separation / 2.0
        phi_l = (v - b * w) / self.robot.wheel_radius  # wheel rates, rad/s
        phi_r = (v + b * w) / self.robot.wheel_radius
        ground_l = (
            phi_l
            * self._r_left
            * (1.0 - min(_clamp(self._slip[0], 0.5) + self.burst_slip[0], 0.95))
        )
        ground_r = (
            phi_r
            * self._r_right
            * (1.0 - min(_clamp(self._slip[1], 0.5) + self.burst_slip[1], 0.95))
        )
        true_v = 0.5 * (ground_r + ground_l)
        true_w = (ground_r - ground_l) / self._sep
        planar_v, planar_w = self._planar_speeds(true_v, true_w)
        x, y, yaw = integrate_arc(self.x, self.y, self.yaw, planar_v * dt, planar_w * dt)
        return x, y, yaw, true_v, true_w

    def _planar_speeds(self, true_v: float, true_w: float) -> tuple[float, float]:
        """(horizontal speed m/s, heading rate rad/s) of body speeds on the current tilt."""
        cp = math.cos(self.pitch)
        return true_v * cp, true_w / (cp * math.cos(self.roll))

    def step(
        self,
        v_cmd: float,
        w_cmd: float,
        dt: float,
        blocked: Callable[[float, float], bool] | None = None,
        blocked_pose: Callable[[float, float, float], bool] | None = None,
    ) -> bool:
        """Advance one control step; returns False when ``blocked(x, y)`` or
        ``blocked_pose(x, y, yaw)`` (the candidate true pose, m and rad) stopped the motion."""
        self._update_slip(dt)
        v, w = self.ramp(v_cmd, w_cmd, dt)
        x, y, yaw, true_v, true_w = self.predict(v, w, dt)
        moving = v != 0.0 or w != 0.0
        if moving and (
            (blocked is not None and blocked(x, y))
            or (blocked_pose is not None and blocked_pose(x, y, yaw))
        ):
            self.v = self.w = self.true_v = self.true_w = 0.0
            self.planar_v = self.planar_w = 0.0
            if self.gyro is not None:
                self.gyro.advance(0.0, dt)
            self._encoder_update(0.0, 0.0, dt)
            return False
        self.v, self.w = v, w
        self.x, self.y, self.yaw = x, y, yaw
        self.true_v, self.true_w = true_v, true_w
        self.planar_v, self.planar_w = self._planar_speeds(true_v, true_w)
        if self.gyro is not None:
            self.gyro.advance(true_w, dt)
        b = self.robot.wheel_separation / 2.0
        self._encoder_update(
            (v - b * w) / self.robot.wheel_radius, (v + b * w) / self.robot.wheel_radius, dt
        )
        return True

    def _encoder_update(self, phi_l: float, phi_r: float, dt: float) -> None:
        per_rad = self.robot.ticks_per_revolution / (2.0 * math.pi)
        dist = [0.0, 0.0]
        for i, phi in enumerate((phi_l, phi_r)):
            self.wheel_angle[i] += phi * dt
            ticks = self.wheel_angle[i] * per_rad
            if self.noise.quantize_encoders:
                ticks = math.floor(ticks)
            dist[i] = (ticks - self._ticks_seen[i]) / per_rad * self.robot.wheel_radius
            self._ticks_seen[i] = ticks
        d = 0.5 * (dist[0] + dist[1])
        dyaw = (dist[1] - dist[0]) / self.robot.wheel_separation
        if self.use_gyro_heading:
            assert self.gyro is not None  # use_gyro_heading implies a gyro
            angle = self.gyro.angle
            dyaw = math.remainder(angle - self._gyro_seen, 2.0 * math.pi)
            self._gyro_seen = angle
        self.odom = integrate_arc(*self.odom, d, dyaw)
        self.odom_v, self.odom_w = d / dt, dyaw / dt

    def encoder_ticks(self) -> tuple[int, int]:
        """Current (left, right) encoder counts (unwrapped)."""
        per_rad = self.robot.ticks_per_revolution / (2.0 * math.pi)
        return math.floor(self.wheel_angle[0] * per_rad), math.floor(self.wheel_angle[1] * per_rad)
