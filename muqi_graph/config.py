"""Configuration: one pydantic model per subsystem, nested in :class:`MuqiConfig`.

Every figure of the simulated hardware is a default here (sources: the thesis digest in
``shared/docs/thesis-digest.md`` and the public Kobuki / RPLidar A2 data sheets). Units are SI and
angles are in degrees only where the field name ends in ``_deg``.

Load with :func:`load_config` (YAML, partial files allowed: missing fields keep their defaults),
print with ``muqi config dump``. Every run writes its resolved config next to its outputs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from muqi_graph.drivers.settings import DriversConfig
from muqi_graph.errors import ConfigError
from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.frontend.pf.settings import PFConfig
from muqi_graph.io.limits import LimitsConfig
from muqi_graph.sim.faults import FaultsConfig
from muqi_graph.recon.settings import ReconConfig


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class RobotConfig(_Section):
    """Kobuki differential-drive base (thesis 3.1; Yujin data sheet)."""

    wheel_radius: float = Field(0.035, gt=0, description="nominal wheel radius, m")
    wheel_separation: float = Field(0.230, gt=0, description="nominal distance between wheels (2b), m")
    ticks_per_revolution: float = Field(2578.33, gt=0, description="encoder ticks per wheel turn")
    max_linear_speed: float = Field(0.70, gt=0, description="m/s")
    max_angular_speed: float = Field(3.1416, gt=0, description="rad/s (180 deg/s)")
    max_linear_accel: float = Field(1.0, gt=0, description="m/s^2")
    max_angular_accel: float = Field(4.0, gt=0, description="rad/s^2")
    body_radius: float = Field(0.177, gt=0, description="radius of the round body, m")
    body_height: float = Field(0.12, ge=0, description="top of the body and deck above the floor, m; lidar beams can hit it")
    collision_radius: float = Field(0.18, gt=0, description="footprint radius used for collision checks, m")
    collision_min_height: float = Field(0.02, ge=0, description="obstacles lower than this are driven over, m")
    collision_max_height: float = Field(0.45, gt=0, description="robot + mast height for collision checks, m")


class OdometryNoiseConfig(_Section):
    """Errors of the wheel odometry: systematic (true geometry differs from nominal) and slip.

    The simulator moves the robot with the *true* wheel radii and separation and counts encoder
    ticks of the true wheel rotation; odometry integrates the ticks with the *nominal* geometry,
    so a relative error e makes odometry drift by about e of the distance (radii) or heading
    (separation), as UMBmark describes.
    """

    left_radius_error: float = Field(0.0005, description="true/nominal - 1 of the left wheel radius")
    right_radius_error: float = Field(-0.0005, description="true/nominal - 1 of the right wheel radius")
    separation_error: float = Field(0.005, description="true/nominal - 1 of the wheel separation")
    slip_std: float = Field(0.002, ge=0, description="std of the per-wheel slip ratio (fraction of wheel travel lost)")
    slip_time_constant: float = Field(0.5, gt=0, description="correlation time of the slip process, s")
    quantize_encoders: bool = Field(True, description="count whole encoder ticks as the real encoder does")


class LidarConfig(_Section):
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
    grazing_cos: float = Field(0.17, ge=0, le=1, description="|cos(incidence)| below which returns start to drop (about 80 deg)")
    grazing_dropout: float = Field(0.5, ge=0, le=1, description="dropout probability at exactly grazing incidence")
    random_dropout: float = Field(0.002, ge=0, le=1, description="probability that any return is lost")
    see_robot_body: bool = Field(True, description="beams can hit the robot's own body cylinder")

    @property
    def time_increment(self) -> float:
        """Seconds between two beams."""
        return 1.0 / (self.rate_hz * self.beams_per_turn)

    @property
    def scan_time(self) -> float:
        """Seconds per revolution."""
        return 1.0 / self.rate_hz


class TiltConfig(_Section):
    """Nodding mount: a stepper turns the lidar about the motor's Y axis (thesis 3.1.3).

    ``T_base_motor`` is a pure translation ``motor_offset``; ``T_motor_laser(phi) = R_y(phi) T_z(d)``
    with ``d = laser_offset``. Pattern after homing at 0: 0 -> min -> max -> min -> ...
    """

    enabled: bool = Field(True, description="False keeps the lidar level (a 2D robot)")
    step_deg: float = Field(1.0, gt=0, description="stepper resolution, deg")
    min_deg: float = Field(-88.0, ge=-90, le=0, description="deg")
    max_deg: float = Field(88.0, ge=0, le=90, description="deg")
    speed_deg_s: float = Field(20.0, gt=0, description="nodding speed, deg/s (one step every step_deg/speed s)")
    homing_s: float = Field(0.5, ge=0, description="mission time when homing is done and the first step is taken, s")
    rereference_at_home: bool = Field(True, description="reset the step count each time the home switch at 0 deg "
                                      "closes, so missed steps are corrected at the next pass")
    publish_rate_hz: float = Field(50.0, ge=50, description="JointState rate; every step is also published when it happens")
    motor_offset: tuple[float, float, float] = Field((0.0, 0.0, 0.25), description="tilt_motor origin in base_link, m")
    laser_offset: float = Field(0.04, description="d: laser origin along the motor's Z axis, m")
    joint_name: str = "tilt_joint"


class WorldConfig(_Section):
    """Where the robot drives: a built-in world name or a mesh file."""

    name: str = Field("basement", description="built-in world (box, corridor, basement, mine) or a mesh file path")
    units: Literal["m", "cm", "mm"] = Field("m", description="units of a mesh file")
    seed: int = Field(0, description="seed of the procedural built-in worlds")
    start_pose: tuple[float, float, float] | None = Field(None, description="(x m, y m, yaw deg); default: the world's own")


class ControllerConfig(_Section):
    """Polar (Siegwart) controller: v = k_rho rho, w = k_alpha alpha + k_beta beta (thesis 2.2.2)."""

    k_rho: float = Field(1.0, gt=0)
    k_alpha: float = Field(3.0, gt=0)
    k_beta: float = Field(-1.5, lt=0)
    cruise_speed: float = Field(0.1, gt=0, description="speed limit while following a survey route, m/s; 0.1 so the "
                                "nodding lidar samples a drift's walls densely (the thesis drove at 0.3; see bench/recon_accuracy.py)")
    waypoint_tolerance: float = Field(0.15, gt=0, description="distance at which a pass-through waypoint counts as reached, m")
    goal_tolerance: float = Field(0.01, gt=0, description="final position tolerance, m")
    heading_tolerance_deg: float = Field(1.0, gt=0, description="final heading tolerance, deg")
    pose_source: Literal["ground_truth", "odometry"] = Field(
        "ground_truth",
        description="what the route follower steers on in simulation: ground_truth stands in for the "
        "localisation of the PF SLAM; odometry drives blind on the wheels (and drifts into walls)",
    )
    stop_on_sensor_fault: bool = Field(True, description="stop while the lidar is silent or the nodding mount is "
                                       "stalled, go on when it is back (frontend/monitor.py)")
    scan_timeout_s: float = Field(0.5, gt=0, description="longest gap between scans before the robot stops, s")
    tilt_timeout_s: float = Field(0.5, gt=0, description="longest time without a tilt step while nodding before the robot stops, s")


class RecorderConfig(_Section):
    """Mission bag: ROS 2, MCAP storage, standard message types (design.md)."""

    odom_rate_hz: float = Field(50.0, gt=0, description="wheel odometry and odom->base_link tf (Kobuki feedback rate)")
    ground_truth_rate_hz: float = Field(50.0, gt=0)
    flush_interval_s: float = Field(1.0, gt=0, description="mission seconds between chunk flushes; a killed recording loses at most this")
    scan_topic: str = "/scan"
    tilt_topic: str = "/tilt"
    odom_topic: str = "/odom"
    cmd_vel_topic: str = "/cmd_vel"
    ground_truth_topic: str = "/ground_truth/odom"
    events_topic: str = "/muqi/events"
    record_ground_truth: bool = True
    start_time_ns: int = Field(1_767_225_600_000_000_000, ge=0, description="stamp of mission time 0 in the bag, ns since the epoch (fixed so the same seed gives the same bag)")


class SimConfig(_Section):
    """The mission: how long, with which seed, at which control rate."""

    duration_s: float = Field(300.0, gt=0, description="upper bound of simulated time, s")
    seed: int = Field(0, description="seed of every random choice of the simulation")
    control_rate_hz: float = Field(50.0, gt=0, description="physics and control steps per second (velocities constant within a step)")
    stop_at_route_end: bool = Field(True, description="end the mission when the route is done")


class IngestConfig(_Section):
    """How the offline side reads a bag: topic and type mapping, never assumed from our own names."""

    scan_topic: str = Field("/scan", description="sensor_msgs/LaserScan topic")
    tilt_topic: str | None = Field("/tilt", description="tilt source topic; None = no tilt (2D mode)")
    tilt_type: Literal["auto", "joint_state", "float", "int32"] = Field(
        "auto", description="JointState (by joint name), std_msgs Float32/Float64, or Int32 (deg, as hobby servos publish)")
    tilt_joint: str = Field("tilt_joint", description="joint name in a JointState tilt source")
    tilt_units: Literal["rad", "deg"] = Field("rad", description="units of a Float32/Float64 tilt source (Int32 is always deg)")
    tilt_interpolation: Literal["hold", "linear"] = Field(
        "hold", description="hold: the last sample (a stepper publishing every step); linear: between samples (a servo)")
    odom_topic: str = Field("/odom", description="nav_msgs/Odometry topic, or '/tf' to take odom_frame -> base_frame from /tf")
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    ground_truth_topic: str = Field("/ground_truth/odom", description="simulator ground truth (used only for evaluation)")


class SweepConfig(_Section):
    """Sweep assembly: a sweep is one half-nod of the mount, or a fixed duration without nodding."""

    mode: Literal["auto", "nodding", "fixed"] = Field("auto", description="auto: nodding when the tilt moves, else fixed")
    fixed_duration_s: float = Field(1.0, gt=0, description="sweep length without nodding, s")
    min_points: int = Field(300, ge=1, description="sweeps with fewer valid points are skipped (and counted)")
    deskew: Literal["per_beam", "none"] = Field(
        "per_beam", description="per_beam: every beam with its own odometry pose and tilt; none: one pose per scan")
    motor_offset: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.25), description="tilt_motor in base_link when the bag has no /tf_static, m")
    laser_offset: float = Field(0.04, description="d, laser along the motor Z axis when the bag has no /tf_static, m")


class KissConfig(_Section):
    """KISS-ICP on the sweeps, tuned for a 6 m indoor lidar."""

    voxel_size: float = Field(0.08, gt=0, description="m")
    max_range: float = Field(6.0, gt=0, description="m, from the sweep origin")
    min_range: float = Field(0.35, ge=0, description="m; also drops the robot's own body")
    max_points_per_voxel: int = Field(20, ge=1)
    initial_threshold: float = Field(0.5, gt=0, description="m")
    min_motion_th: float = Field(0.02, ge=0, description="m")
    use_odometry_prior: bool = Field(True, description="initial guess of each registration from wheel odometry, not constant velocity")


class LoopConfig(_Section):
    """Loop closure candidates and their verification."""

    enabled: bool = True
    search_radius: float = Field(3.0, gt=0, description="candidate if the estimated poses are this close, m")
    min_travel: float = Field(8.0, gt=0, description="only after this much travel between the two sweeps, m")
    drift_fraction: float = Field(0.03, ge=0, description="growth of the search radius per metre travelled between the two sweeps (drift of the KISS-ICP estimate the candidates come from)")
    max_candidates_per_sweep: int = Field(1, ge=1, description="best-ranked candidates verified per sweep (verification is the costly step)")
    use_scan_context: bool = Field(True, description="also propose candidates by Scan Context descriptor")
    scan_context_threshold: float = Field(0.25, gt=0, le=1, description="max descriptor distance of a candidate")
    submap_sweeps: int = Field(0, ge=0, description="neighbouring sweeps merged on each side to make a submap (a half-nod is already a full 3D scan)")
    voxel_size: float = Field(0.05, gt=0, description="m")
    max_correspondence: float = Field(0.15, gt=0, description="m")
    registration: Literal["point_to_plane", "gicp"] = Field(
        "point_to_plane", description="loop registration: point-to-plane ICP, or generalized ICP (biased on a nodding "
        "lidar's sparse scan lines, backend/loops.py)")
    min_fitness: float = Field(0.6, gt=0, le=1, description="fraction of source points with a correspondence")
    max_rmse: float = Field(0.04, gt=0, description="point-to-plane inlier RMSE, m")
    min_overlap: float = Field(0.5, gt=0, le=1, description="mutual overlap of the two submaps")
    max_correction: float = Field(2.0, gt=0, description="refuse a loop whose correction exceeds this, m")
    degenerate_axis: Literal["loosen", "refuse"] = Field(
        "loosen", description="a loop whose registration leaves one translation direction weakly constrained (a drift's "
        "axis): loosen = accept it with no information along that axis and the trajectory estimate's value there "
        "(backend/loops.py decide); refuse = refuse it below the fixed constraint threshold (the earlier rule)")
    weak_constraint: float = Field(0.12, gt=0, description="translation directions whose per-correspondence constraint "  # = constraint.WELL_CONSTRAINED
                                   "(marginal eigenvalue, at most 1) is below this are weak; two weak directions: refused")
    pairwise_consistency: bool = Field(True, description="keep only the largest set of accepted loops that agree with each "
                                       "other and the odometry (backend/loop_consistency.py)")
    pairwise_confidence: float = Field(0.999, gt=0, lt=1, description="chi-square confidence of the pairwise test")


class GraphConfig(_Section):
    """GTSAM pose graph over the sweeps."""

    use_wheel_odometry: bool = True
    wheel_sigma_along_per_m: float = Field(0.01, gt=0, description="wheel odometry std of the distance driven, per m (scale: wheel radius and slip)")
    wheel_sigma_lateral_per_m: float = Field(0.05, gt=0, description="wheel odometry sideways std per m travelled")
    wheel_sigma_yaw_per_rad: float = Field(0.05, gt=0, description="wheel odometry heading std per rad turned")
    wheel_sigma_yaw_per_m: float = Field(0.02, gt=0, description="wheel odometry heading std per m travelled (slip), rad/m")
    kiss_sigma_xyz: float = Field(0.02, gt=0, description="KISS-ICP between-sweep translation std, m")
    kiss_sigma_rot_deg: float = Field(0.5, gt=0, description="KISS-ICP between-sweep rotation std, deg")
    kiss_information: Literal["constant", "registration"] = Field(
        "registration", description="constant: kiss_sigma_* in every direction; registration: looser along the directions the "
        "sweeps' geometry leaves weakly constrained (a featureless drift), see backend/constraint.py")
    distrust_factor: float = Field(10.0, ge=1.0, description="sigma multiplier of the odometry source judged wrong where "
                                   "wheels and KISS-ICP disagree between two sweeps (backend/health.py); 1 = off")
    robust_kernel: Literal["none", "huber", "cauchy"] = "cauchy"
    ground_prior_sigma_deg: float | None = Field(1.0, description="roll/pitch prior of a ground robot; None = off")
    max_iterations: int = Field(100, ge=1)
    control_sigma_m: float = Field(0.01, gt=0, description="std of a survey-control station's position (survey and "
                                   "timing), m, per axis (muqi process --control)")
    control_rigid_max_residual_m: float = Field(1.0, gt=0, description="a station further than this from the rigid fit "
                                                "of the stations to the unadjusted solution is refused (a gross blunder), m")


class MuqiConfig(_Section):
    """Root of the configuration."""

    robot: RobotConfig = RobotConfig()
    odometry: OdometryNoiseConfig = OdometryNoiseConfig()
    lidar: LidarConfig = LidarConfig()
    tilt: TiltConfig = TiltConfig()
    world: WorldConfig = WorldConfig()
    controller: ControllerConfig = ControllerConfig()
    recorder: RecorderConfig = RecorderConfig()
    sim: SimConfig = SimConfig()
    ingest: IngestConfig = IngestConfig()
    sweeps: SweepConfig = SweepConfig()
    kiss: KissConfig = KissConfig()
    loops: LoopConfig = LoopConfig()
    graph: GraphConfig = GraphConfig()
    recon: ReconConfig = ReconConfig()
    pf: PFConfig = PFConfig()
    drivers: DriversConfig = DriversConfig()
    limits: LimitsConfig = LimitsConfig()
    faults: FaultsConfig = FaultsConfig()
    nav: NavConfig = NavConfig()

    @model_validator(mode="after")
    def _check(self) -> MuqiConfig:
        if self.lidar.range_min >= self.lidar.range_max:
            raise ValueError("lidar.range_min must be below lidar.range_max")
        if self.robot.collision_min_height >= self.robot.collision_max_height:
            raise ValueError("robot.collision_min_height must be below robot.collision_max_height")
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON-compatible dictionary (tuples as lists)."""
        return self.model_dump(mode="json")

    def to_yaml(self) -> str:
        """YAML text of the whole resolved configuration."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def noise_free(config: MuqiConfig) -> MuqiConfig:
    """Copy of ``config`` with every sensor and odometry error switched off (for exactness tests)."""
    data = config.to_dict()
    data["odometry"].update(
        left_radius_error=0.0, right_radius_error=0.0, separation_error=0.0, slip_std=0.0,
        quantize_encoders=False,
    )
    data["lidar"].update(range_noise_near=0.0, range_noise_far=0.0, grazing_dropout=0.0, random_dropout=0.0)
    return MuqiConfig.model_validate(data)


def _deep_update(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_update(out[key], value)
        else:
            out[key] = value
    return out


def _format_validation_error(source: str, err: ValidationError) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "(root)"
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{source}: field {where}: {first['msg']}{more}"


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> MuqiConfig:
    """Defaults, updated by a YAML file (if given), then by ``overrides`` (nested dict).

    Raises:
        ConfigError: the file is missing, not YAML, not a mapping, or a field is invalid.
    """
    data: dict[str, Any] = MuqiConfig().to_dict()
    source = "config"
    if path is not None:
        path = Path(path)
        source = str(path)
        from muqi_graph.io.yaml_file import read_yaml

        loaded = read_yaml(path, "config", ConfigError)
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: expected a mapping of sections at the top level")
        data = _deep_update(data, loaded)
    if overrides:
        data = _deep_update(data, overrides)
    try:
        return MuqiConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(source, err)) from None
