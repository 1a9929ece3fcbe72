"""The robot's hardware as every layer sees it: the Kobuki base, the RPLidar A2, the nodding mount.

Defaults are the real hardware's (the thesis digest in ``shared/docs/thesis-digest.md`` and the
public Kobuki / RPLidar A2 data sheets); the simulator, the drivers, the online side and the back
end read the same figures. Units are SI; angles in degrees only where a field name ends in ``_deg``.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Section(BaseModel):
    """Base of every configuration section: unknown keys are refused, assignments validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class RobotConfig(Section):
    """Kobuki differential-drive base (thesis 3.1; Yujin data sheet)."""

    wheel_radius: float = Field(0.035, gt=0, description="nominal wheel radius, m")
    wheel_separation: float = Field(
        0.230, gt=0, description="nominal distance between wheels (2b), m"
    )
    ticks_per_revolution: float = Field(2578.33, gt=0, description="encoder ticks per wheel turn")
    max_linear_speed: float = Field(0.70, gt=0, description="m/s")
    max_angular_speed: float = Field(3.1416, gt=0, description="rad/s (180 deg/s)")
    max_linear_accel: float = Field(1.0, gt=0, description="m/s^2")
    max_angular_accel: float = Field(4.0, gt=0, description="rad/s^2")
    body_radius: float = Field(0.177, gt=0, description="radius of the round body, m")
    body_height: float = Field(
        0.12,
        ge=0,
        description="top of the body and deck above the floor, m; lidar beams can hit it",
    )
    collision_radius: float = Field(
        0.18, gt=0, description="footprint radius used for collision checks, m"
    )
    collision_min_height: float = Field(
        0.02, ge=0, description="obstacles lower than this are driven over, m"
    )
    collision_max_height: float = Field(
        0.45, gt=0, description="robot + mast height for collision checks, m"
    )


class LidarConfig(Section):
    """RPLidar A2 (Slamtec data sheet, thesis 3.1.2). Beams are measured one at a time.

    Range noise: standard deviation ``range_noise_near * r`` up to ``range_noise_knee`` m and
    ``range_noise_far * r`` beyond (the data sheet gives 1 % of range up to 3 m and 2 % up to 5 m
    as accuracy; we read those as 2-sigma bounds).
    """

    beams_per_turn: int = Field(360, ge=8, description="samples per revolution")
    rate_hz: float = Field(10.0, gt=0, le=20, description="revolutions per second")
    range_min: float = Field(0.15, ge=0, description="m")
    range_max: float = Field(6.0, gt=0, description="m")
    range_noise_near: float = Field(0.005, ge=0, description="std / range below the knee")
    range_noise_far: float = Field(0.01, ge=0, description="std / range above the knee")
    range_noise_knee: float = Field(3.0, gt=0, description="m")
    grazing_cos: float = Field(
        0.17,
        ge=0,
        le=1,
        description="|cos(incidence)| below which returns start to drop (about 80 deg)",
    )
    grazing_dropout: float = Field(
        0.5, ge=0, le=1, description="dropout probability at exactly grazing incidence"
    )
    random_dropout: float = Field(
        0.002, ge=0, le=1, description="probability that any return is lost"
    )
    see_robot_body: bool = Field(True, description="beams can hit the robot's own body cylinder")

    @property
    def time_increment(self) -> float:
        """Seconds between two beams."""
        return 1.0 / (self.rate_hz * self.beams_per_turn)

    @property
    def scan_time(self) -> float:
        """Seconds per revolution."""
        return 1.0 / self.rate_hz


class TiltConfig(Section):
    """Nodding mount: a stepper turns the lidar about the motor's Y axis (thesis 3.1.3).

    ``T_base_motor`` is a pure translation ``motor_offset``;
    ``T_motor_laser(phi) = R_y(phi) T_z(d)`` with ``d = laser_offset``.
    Pattern after homing at 0: 0 -> min -> max -> min -> ...
    """

    enabled: bool = Field(True, description="False keeps the lidar level (a 2D robot)")
    step_deg: float = Field(1.0, gt=0, description="stepper resolution, deg")
    min_deg: float = Field(-88.0, ge=-90, le=0, description="deg")
    max_deg: float = Field(88.0, ge=0, le=90, description="deg")
    speed_deg_s: float = Field(
        20.0, gt=0, description="nodding speed, deg/s (one step every step_deg/speed s)"
    )
    homing_s: float = Field(
        0.5, ge=0, description="mission time when homing is done and the first step is taken, s"
    )
    rereference_at_home: bool = Field(
        True,
        description="reset the step count each time the home switch at 0 deg "
        "closes, so missed steps are corrected at the next pass",
    )
    publish_rate_hz: float = Field(
        50.0, ge=50, description="JointState rate; every step is also published when it happens"
    )
    motor_offset: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.25), description="tilt_motor origin in base_link, m"
    )
    laser_offset: float = Field(0.04, description="d: laser origin along the motor's Z axis, m")
    joint_name: str = "tilt_joint"

    @property
    def cycle_s(self) -> float:
        """One nod cycle, s: the tilt from one end to the other and back."""
        return 2.0 * (self.max_deg - self.min_deg) / self.speed_deg_s
