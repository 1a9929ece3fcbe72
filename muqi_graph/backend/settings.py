"""Settings of the offline back end: ingest, sweeps, KISS-ICP, loop closures, the pose graph."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from muqi_graph.hardware.settings import Section


class IngestConfig(Section):
    """How the offline side reads a bag: topic and type mapping, never assumed from our own
    names."""

    scan_topic: str = Field("/scan", description="sensor_msgs/LaserScan topic")
    tilt_topic: str | None = Field(
        "/tilt", description="tilt source topic; None = no tilt (2D mode)"
    )
    tilt_type: Literal["auto", "joint_state", "float", "int32"] = Field(
        "auto",
        description="JointState (by joint name), std_msgs Float32/Float64, or Int32 (deg, as hobby "
        "servos publish)",
    )
    tilt_joint: str = Field("tilt_joint", description="joint name in a JointState tilt source")
    tilt_units: Literal["rad", "deg"] = Field(
        "rad", description="units of a Float32/Float64 tilt source (Int32 is always deg)"
    )
    odom_topic: str | None = Field(
        "/odom",
        description="nav_msgs/Odometry topic, '/tf' for odom_frame -> base_frame on /tf, or None: "
        "no wheel odometry",
    )
    zero_time_increment: Literal["spread", "instant"] = Field(
        "spread",
        description="scans without time_increment: beams spread over the revolution by angle, "
        "or all at the scan stamp",
    )
    imu_topic: str | None = Field(
        "auto", description="sensor_msgs/Imu topic; 'auto': the bag's only Imu topic; None: none"
    )
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    ground_truth_topic: str = Field(
        "/ground_truth/odom", description="simulator ground truth (used only for evaluation)"
    )


class SweepConfig(Section):
    """Sweep assembly: a sweep is one half-nod of the mount, or a fixed duration without nodding."""

    mode: Literal["auto", "nodding", "fixed"] = Field(
        "auto", description="auto: nodding when the tilt moves, else fixed"
    )
    fixed_duration_s: float = Field(1.0, gt=0, description="sweep length without nodding, s")
    min_points: int = Field(
        300, ge=1, description="sweeps with fewer valid points are skipped (and counted)"
    )
    deskew: Literal["per_beam", "none"] = Field(
        "per_beam",
        description="per_beam: every beam with its own odometry pose and tilt; none: one pose per "
        "scan",
    )
    motor_offset: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.25), description="tilt_motor in base_link when the bag has no /tf_static, m"
    )
    laser_offset: float = Field(
        0.04, description="d, laser along the motor Z axis when the bag has no /tf_static, m"
    )
    extrinsics: Literal["auto", "config"] = Field(
        "auto",
        description="auto: the bag's /tf_static where it has the mount, else motor_offset and "
        "laser_offset; config: these always (a calibration)",
    )
    tilt_interpolation: Literal["auto", "hold", "linear"] = Field(
        "auto",
        description="tilt between samples: hold (the last sample: a stepper publishing every "
        "step), linear (a servo read a few times a second); auto: hold for a stream of 40 Hz "
        "or more, else linear (backend/beams.py)",
    )
    tilt_lag_s: float = Field(
        0.0,
        ge=-1.0,
        le=1.0,
        description="the tilt reading lags the true angle by this (a beam at t takes the reading "
        "at t + lag), s",
    )
    tilt_zero_deg: float = Field(
        0.0,
        ge=-360.0,
        le=360.0,
        description="the tilt reading when the laser is level (subtracted), deg; 90 for a hobby "
        "servo centred at 90",
    )
    tilt_sign: Literal[1, -1] = Field(
        1,
        description="+1: the reading grows as the laser looks down (R_y); -1: it grows as it "
        "looks up",
    )


class KissConfig(Section):
    """KISS-ICP on the sweeps, tuned for a 6 m indoor lidar."""

    voxel_size: float = Field(0.08, gt=0, description="m")
    max_range: float = Field(6.0, gt=0, description="m, from the sweep origin")
    min_range: float = Field(0.35, ge=0, description="m; also drops the robot's own body")
    max_points_per_voxel: int = Field(20, ge=1)
    initial_threshold: float = Field(0.5, gt=0, description="m")
    min_motion_th: float = Field(0.02, ge=0, description="m")
    use_odometry_prior: bool = Field(
        True,
        description="initial guess of each registration from wheel odometry, not constant velocity",
    )


class LidarMotionConfig(Section):
    """The motion of a mission without wheel odometry, from the lidar (backend/lidar_motion.py)."""

    hold_sigma_m: float = Field(
        0.01, gt=0, description="m: a sweep's first pose against the previous sweep's last"
    )
    hold_sigma_deg: float = Field(0.2, gt=0, description="deg, likewise")
    motion_sigma_m: float = Field(
        0.5, gt=0, description="m: a sweep's motion against the previous sweep's"
    )
    motion_sigma_deg: float = Field(10.0, gt=0, description="deg, likewise")
    gyro_motion_sigma_deg: float = Field(
        1.0, gt=0, description="deg, likewise, where a gyro gives the rotation"
    )
    knot_s: float = Field(1.0, gt=0, description="s between the poses estimated within a sweep")
    smooth_sigma_m: float = Field(
        0.002, gt=0, description="m: how much the correction may bend from knot to knot"
    )
    smooth_sigma_deg: float = Field(2.0, gt=0, description="deg, likewise")
    gyro_smooth_sigma_deg: float = Field(
        0.2, gt=0, description="deg, likewise, where a gyro gives the rotation"
    )
    gyro_rate_sigma_deg: float = Field(
        0.05, gt=0, description="deg per knot: how fast the gyro's rotation may need correcting"
    )
    rotation_rate_sigma_deg: float | None = Field(
        None, description="deg per knot, likewise without a gyro (None: no such prior)"
    )
    refine_passes: int = Field(
        30,
        ge=0,
        description="at most this many passes that optimise every sweep's knots at once after the "
        "chain, each on the neighbours' map placed by the pass before "
        "(backend/lidar_motion_refine.py; 0: none)",
    )
    refine_iterations: int = Field(1, ge=1, description="Gauss-Newton steps of one such pass")
    refine_stop_m: float = Field(
        0.001, gt=0, description="m: the passes stop once 95 % of the knots move less in one"
    )
    refine_window_sweeps: int = Field(
        4, ge=1, description="sweeps before and after a sweep whose points it is registered to"
    )
    standing_radius_m: float = Field(
        0.08,
        ge=0,
        description="m: when every sweep, fitted rigidly onto the sweeps before it as they stand, "
        "moves less than this (and turns less than standing_angle_deg), the rig is taken as "
        "standing and held at one pose (a tripod scan: a standing rig's fits move under 1 cm and "
        "0.1 deg, a driving robot's by most of a metre; docs/foreign-bags.md); 0: never",
    )
    standing_angle_deg: float = Field(2.0, ge=0, description="deg, likewise")
    refine_correspondence_m: float = Field(
        0.15, gt=0, description="m, the farthest map point a point is paired with in a pass"
    )
    refine_smooth_sigma_m: float = Field(
        0.01, gt=0, description="m: the path's second difference from knot to knot in a pass"
    )
    warmup_sweeps: int = Field(
        4, ge=2, description="sweeps of a first pass that gives the first sweep's speed"
    )
    output_step_s: float = Field(0.05, gt=0, description="s between poses of a gyro-aided stream")
    point_sigma_m: float = Field(0.05, gt=0, description="m, point-to-plane residual")
    kernel_m: float = Field(0.1, gt=0, description="m, Cauchy kernel width")
    max_correspondence_m: float = Field(0.6, gt=0, description="m, first half of iterations")
    iterations: int = Field(20, ge=1)
    source_voxel_m: float = Field(0.1, gt=0, description="m, a sweep's points thinned to")
    map_voxel_m: float = Field(0.05, gt=0, description="m, the local map's resolution")
    map_radius_m: float = Field(12.0, gt=0, description="m, the local map kept around the base")
    min_range_m: float = Field(0.35, ge=0, description="m; drops the robot's own body")
    max_range_m: float = Field(12.0, gt=0, description="m")


class LoopConfig(Section):
    """Loop closure candidates and their verification."""

    enabled: bool = True
    search_radius: float = Field(
        3.0, gt=0, description="candidate if the estimated poses are this close, m"
    )
    min_travel: float = Field(
        8.0, gt=0, description="only after this much travel between the two sweeps, m"
    )
    drift_fraction: float = Field(
        0.03,
        ge=0,
        description="growth of the search radius per metre travelled between the two sweeps (drift "
        "of the KISS-ICP estimate)",
    )
    max_candidates_per_sweep: int = Field(
        1,
        ge=1,
        description="best-ranked candidates verified per sweep (verification is the costly step)",
    )
    use_scan_context: bool = Field(
        True, description="also propose candidates by Scan Context descriptor"
    )
    scan_context_threshold: float = Field(
        0.25, gt=0, le=1, description="max descriptor distance of a candidate"
    )
    submap_sweeps: int = Field(
        0,
        ge=0,
        description="neighbouring sweeps merged on each side to make a submap (a half-nod is "
        "already a full 3D scan)",
    )
    voxel_size: float = Field(0.05, gt=0, description="m")
    max_correspondence: float = Field(0.15, gt=0, description="m")
    registration: Literal["point_to_plane", "gicp"] = Field(
        "point_to_plane",
        description="loop registration: point-to-plane ICP, or generalized ICP (biased on a "
        "nodding lidar's sparse scan lines, backend/loops.py)",
    )
    min_fitness: float = Field(
        0.6, gt=0, le=1, description="fraction of source points with a correspondence"
    )
    max_rmse: float = Field(0.04, gt=0, description="point-to-plane inlier RMSE, m")
    min_overlap: float = Field(0.5, gt=0, le=1, description="mutual overlap of the two submaps")
    max_correction: float = Field(
        2.0, gt=0, description="refuse a loop whose correction exceeds this, m"
    )
    degenerate_axis: Literal["loosen", "refuse"] = Field(
        "loosen",
        description="a loop with one weakly constrained translation direction: loosen = accept it "
        "with no information along it (backend/loops.py); refuse = refuse it",
    )
    max_weak_directions: int = Field(
        2,
        ge=1,
        le=2,
        description="degenerate_axis loosen: at most this many weak translation directions are "
        "loosened, more refused (2: a wide, low cave's floor and ceiling leave both horizontal "
        "directions weak per correspondence; 1: the earlier rule)",
    )
    # = constraint.WELL_CONSTRAINED
    weak_constraint: float = Field(
        0.12,
        gt=0,
        description="translation directions whose per-correspondence constraint "
        "(marginal eigenvalue, at most 1) is below this are weak; more than max_weak_directions: "
        "refused",
    )
    pairwise_consistency: bool = Field(
        True,
        description="keep only the largest set of accepted loops that agree with each "
        "other and the odometry (backend/loop_consistency.py)",
    )
    pairwise_confidence: float = Field(
        0.999, gt=0, lt=1, description="chi-square confidence of the pairwise test"
    )
    near_span: int = Field(
        1,
        ge=1,
        description="each sweep is also registered to the sweeps 2 .. near_span after it, for "
        "x, y and heading (backend/near_edges.py); 1 = none (2 helps the mine and hurts the "
        "ramp's placement: docs/results.md, 'Near edges')",
    )


class GraphConfig(Section):
    """GTSAM pose graph over the sweeps."""

    use_wheel_odometry: bool = True
    wheel_sigma_along_per_m: float = Field(
        0.01,
        gt=0,
        description="wheel odometry std of the distance driven, per m (scale: wheel radius and "
        "slip)",
    )
    wheel_sigma_lateral_per_m: float = Field(
        0.05, gt=0, description="wheel odometry sideways std per m travelled"
    )
    wheel_sigma_yaw_per_rad: float = Field(
        0.05, gt=0, description="wheel odometry heading std per rad turned"
    )
    wheel_sigma_yaw_per_m: float = Field(
        0.02, gt=0, description="wheel odometry heading std per m travelled (slip), rad/m"
    )
    lidar_motion_sigma_scale: float = Field(
        10.0,
        ge=1.0,
        description="a mission without wheels: the factors of the lidar's own motion "
        "(backend/lidar_motion.py) in its wheel odometry's place, with the wheel sigmas times this",
    )
    kiss_sigma_xyz: float = Field(
        0.02, gt=0, description="KISS-ICP between-sweep translation std, m"
    )
    kiss_sigma_rot_deg: float = Field(
        0.5, gt=0, description="KISS-ICP between-sweep rotation std, deg"
    )
    kiss_information: Literal["constant", "registration"] = Field(
        "registration",
        description="constant: kiss_sigma_* in every direction; registration: looser along the "
        "directions the sweeps' geometry leaves weak (backend/constraint.py)",
    )
    distrust_factor: float = Field(
        10.0,
        ge=1.0,
        description="sigma multiplier of the odometry source judged wrong where "
        "wheels and KISS-ICP disagree between two sweeps (backend/health.py); 1 = off",
    )
    robust_kernel: Literal["none", "huber", "cauchy"] = "cauchy"
    ground_prior_sigma_deg: float | None = Field(
        1.0, gt=0, description="roll/pitch prior of a ground robot on a level floor; None = off"
    )
    ground_prior: Literal["floor", "constant"] = Field(
        "floor",
        description="floor: each sweep's prior only as strong as the floor under the robot "
        "allows (widened on a slope or rough ground, none without a floor; "
        "backend/floor_prior.py); constant: ground_prior_sigma_deg on every sweep",
    )
    floor_level_tolerance_deg: float = Field(
        2.0,
        gt=0,
        description="a floor tilted less than this (against the base and in the odometry "
        "frame) is level, deg",
    )
    floor_rough_tolerance_m: float = Field(
        0.02, gt=0, description="a floor whose plane fits within this RMS is planar, m"
    )
    floor_slope_free_deg: float = Field(
        4.0,
        gt=0,
        description="a floor sloped more than this in the odometry frame (by the trajectory "
        "estimate) is a ramp: its sweeps get no level prior, deg (below it, down to "
        "floor_level_tolerance_deg, the prior widens: a gentle grade or the estimate's drift)",
    )
    slope_odometry: bool = Field(
        True,
        description="on a mission where some sweep is on a ramp (floor_slope_free_deg), lift the "
        "planar wheel odometry onto the estimated roll and pitch and run the sweeps and KISS-ICP "
        "again on it (backend/slope_odometry.py); level missions are not touched",
    )
    gravity_sigma_deg: float = Field(
        0.5,
        gt=0,
        description="roll/pitch prior from an IMU's accelerometer (where the bag has one), deg",
    )
    max_iterations: int = Field(100, ge=1)
    control_sigma_m: float = Field(
        0.01,
        gt=0,
        description="std of a survey-control station's position (survey and "
        "timing), m, per axis (muqi process --control)",
    )
    control_rigid_max_residual_m: float = Field(
        1.0,
        gt=0,
        description="a station further than this from the rigid fit "
        "of the stations to the unadjusted solution is refused (a gross blunder), m",
    )
