"""Settings of the simulator: the world, the mission, the wheel odometry's errors, the faults."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator

from muqi_graph.hardware.settings import Section


class OdometryNoiseConfig(Section):
    """Errors of the wheel odometry: systematic (true geometry differs from nominal) and slip.

    The simulator moves the robot with the *true* wheel radii and separation and counts encoder
    ticks of the true wheel rotation; odometry integrates the ticks with the *nominal* geometry,
    so a relative error e makes odometry drift by about e of the distance (radii) or heading
    (separation), as UMBmark describes.
    """

    left_radius_error: float = Field(
        0.0005, description="true/nominal - 1 of the left wheel radius"
    )
    right_radius_error: float = Field(
        -0.0005, description="true/nominal - 1 of the right wheel radius"
    )
    separation_error: float = Field(0.005, description="true/nominal - 1 of the wheel separation")
    slip_std: float = Field(
        0.002, ge=0, description="std of the per-wheel slip ratio (fraction of wheel travel lost)"
    )
    slip_time_constant: float = Field(
        0.5, gt=0, description="correlation time of the slip process, s"
    )
    quantize_encoders: bool = Field(
        True, description="count whole encoder ticks as the real encoder does"
    )


class WorldConfig(Section):
    """Where the robot drives: a built-in world name or a mesh file."""

    name: str = Field(
        "basement", description="built-in world (box, corridor, basement, mine) or a mesh file path"
    )
    units: Literal["auto", "m", "cm", "mm"] = Field(
        "auto",
        description="units of a mesh file: auto (the unit a COLLADA file states, else metres), "
        "or m, cm, mm overriding it",
    )
    seed: int = Field(0, description="seed of the procedural built-in worlds")
    start_pose: tuple[float, float, float] | None = Field(
        None, description="(x m, y m, yaw deg); default: the world's own"
    )


class GyroConfig(Section):
    """The Kobuki's factory-calibrated yaw gyro (the Inertia sub-payload), as the simulator models
    it and as the recorder states its covariances on ``/imu`` (simulated or real base).

    Sources (each figure's reasoning in ``muqi_graph/sim/gyro.py``): the Kobuki specification
    (kobuki-base/kobuki_documentation ``doc/specifications.rst``: "Gyro: factory calibrated, 1 axis
    (110 deg/s)", "> 110 deg/s gyro performance will degrade", "Sensor Data Rate: 50Hz"); the rate
    noise density of the only gyro data sheet the Kobuki's own driver cites (kobuki_node
    ``publishRawInertia``: ST L3G4200D); the maintainer's "a couple of degrees a minute at worst"
    (yujinrobot/kobuki#371) for the residual bias; the same thread's public test (20 deg after 10
    turns) for the scale factor. The data sheet gives no bias instability; the in-run walk is the
    L3G4200D's zero-rate change for 1 degC within an hour.
    """

    enabled: bool = Field(True, description="simulate the yaw gyro and record /imu")
    use_for_heading: bool = Field(
        False,
        description="odometry heading from the simulated gyro, as drivers.base.use_gyro_heading "
        "on the real base (off: the wheels' heading, so a seed's /odom stays as before the gyro)",
    )
    rate_noise_density_dps_rthz: float = Field(
        0.03, ge=0, description="white rate noise, deg/s/sqrt(Hz) (angle random walk)"
    )
    bias_std_dps: float = Field(
        0.011, ge=0, description="residual bias after the power-on calibration (std), deg/s"
    )
    bias_walk_dps_rts: float = Field(
        0.0005, ge=0, description="in-run random walk of the bias, deg/s per sqrt(s)"
    )
    scale_error_std: float = Field(
        0.0025, ge=0, description="residual scale-factor error after factory calibration (std)"
    )
    rated_rate_dps: float = Field(
        110.0, gt=0, description="rated range; beyond it the sheet says performance degrades"
    )
    over_range_scale_error: float = Field(
        0.01, ge=0, description="extra scale error of the rate beyond the rated range (assumed)"
    )


class TerrainConfig(Section):
    """How the simulated base rests on an uneven floor (``muqi_graph/sim/terrain.py``).

    Caster positions: the Kobuki's URDF (kobuki_description: ``caster_front_joint`` at x = 0.115 m,
    ``caster_back_joint`` at x = -0.135 m); the step: the Kobuki data sheet's "maximum climbing:
    12 mm or lower (e.g. carpet, thresholds)". The data sheet gives no slope; ``max_slope_deg`` is
    an assumption above the 15 deg that mine declines (about 1:7, 8 deg) and ramps call for.
    """

    enabled: bool = Field(
        True,
        description="rest the base on the world's mesh (z, roll, pitch from the floor under its "
        "wheels and casters; steps and drop-offs stop it); off: drive on the plane z = floor_z",
    )
    caster_front_x: float = Field(0.115, gt=0, description="front caster on base_link's x, m")
    caster_back_x: float = Field(-0.135, lt=0, description="back caster on base_link's x, m")
    max_step: float = Field(
        0.012, gt=0, description="highest step up or down under a contact that the base drives, m"
    )
    max_slope_deg: float = Field(
        20.0,
        gt=0,
        lt=60,
        description="steepest drivable slope, deg: a steeper rise counts toward a step, a body "
        "tilted further stops",
    )
    probe_height: float = Field(
        0.15,
        gt=0,
        description="the floor below a contact is sought from this far above the base, m",
    )


class SimConfig(Section):
    """The mission: how long, with which seed, at which control rate."""

    duration_s: float = Field(300.0, gt=0, description="upper bound of simulated time, s")
    seed: int = Field(0, description="seed of every random choice of the simulation")
    control_rate_hz: float = Field(
        50.0,
        gt=0,
        description="physics and control steps per second (velocities constant within a step)",
    )
    stop_at_route_end: bool = Field(True, description="end the mission when the route is done")
    gyro: GyroConfig = GyroConfig()
    terrain: TerrainConfig = TerrainConfig()


class FaultsConfig(Section):
    """Faults injected by the simulator (see ``sim/faults.py``)."""

    lidar_silent: list[tuple[float, float]] = Field(
        default_factory=list, description="[start s, duration s] windows without scans"
    )
    tilt_stuck: list[tuple[float, float]] = Field(
        default_factory=list, description="[start s, duration s] windows without tilt steps"
    )
    tilt_slip: list[tuple[float, float, float]] = Field(
        default_factory=list,
        description="[start s, duration s, fraction of steps missed] (published angle unaware)",
    )
    wheel_slip: list[tuple[float, float, float, float]] = Field(
        default_factory=list, description="[start s, duration s, left slip, right slip] bursts"
    )
    kidnap: list[tuple[float, float, float, float]] = Field(
        default_factory=list,
        description="[time s, dx m, dy m, dyaw deg] teleports of the true pose",
    )

    @field_validator("lidar_silent", "tilt_stuck", "tilt_slip", "wheel_slip")
    @classmethod
    def _windows(cls, v: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
        for w in v:
            if not all(math.isfinite(x) for x in w) or w[0] < 0 or w[1] <= 0:
                raise ValueError(f"window {list(w)}: start must be >= 0 and duration > 0")
            if any(not 0.0 <= x <= 0.9 for x in w[2:]):
                raise ValueError(f"window {list(w)}: fractions must be within [0, 0.9]")
        return v

    @field_validator("kidnap")
    @classmethod
    def _kidnaps(cls, v: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
        for k in v:
            if not all(math.isfinite(x) for x in k) or k[0] < 0:
                raise ValueError(f"kidnap {list(k)}: time must be >= 0 and values finite")
        return v

    @property
    def any(self) -> bool:
        """True when at least one fault is configured."""
        return bool(
            self.lidar_silent or self.tilt_stuck or self.tilt_slip or self.wheel_slip or self.kidnap
        )
