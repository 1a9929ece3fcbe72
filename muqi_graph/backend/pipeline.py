"""The offline back end as one run of short, named steps.

    ingest -> sweeps (per-beam deskew on wheel odometry) -> KISS-ICP odometry on the sweeps
    -> loop closures (candidates, verification) -> GTSAM pose graph -> per-scan trajectory

Frames: every estimate is ``T_odom_base`` in the bag's odometry frame (its origin is where the
mission started). The core never prints: progress goes through the ``progress`` callback.

Memory: what grows with the mission's length is what the bag holds -- the ranges (float32, 4 B
per beam), the odometry, tilt and ground-truth streams -- plus a few hundred bytes per sweep
(times, pose, Scan Context descriptor). Beams are never placed for the whole mission at once:
sweeps place theirs on demand (:class:`~muqi_graph.backend.sweeps.SweepSource`),
the placed ones are kept up to ``sweeps.SOURCE_CACHE_MB`` (and dropped once the graph is
solved), loop verification keeps a bounded cache of submaps, and the reconstruction places and
fuses ``ReconConfig.chunk_beams`` at a time.
``bench/soak.py`` measures it on long missions.
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from muqi_graph.backend.beams import interpolate_poses
from muqi_graph.backend.health import (
    degraded_segments,
    distrusted_odometry,
    doubtful_sweeps,
    health_report,
)
from muqi_graph.backend.ingest import MissionData, PoseStream, extrinsics, read_mission
from muqi_graph.backend.settings import GraphConfig
from muqi_graph.backend.sweeps import Sweep, SweepReport, assemble_sweeps, release_points
from muqi_graph.config import MuqiConfig
from muqi_graph.errors import InputError
from muqi_graph.geometry import invert, quats_from_matrices
from muqi_graph.io.g2o import Edge, PoseGraph

if TYPE_CHECKING:  # at run time floor_prior is imported where it is used, as elsewhere here
    from muqi_graph.backend.floor_prior import AttitudePriors

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass
class ProcessResult:
    """What the back end produced; poses are (4, 4) ``T_odom_base`` (``T_grid_base`` for the
    optimised ones, the graph's and the per-scan ones when ``frame`` is "grid")."""

    mission: MissionData
    sweeps: list[Sweep]
    sweep_report: SweepReport
    extrinsics_source: str
    T_base_motor: np.ndarray
    laser_offset: float
    wheel_poses: list[np.ndarray]
    kiss_poses: list[np.ndarray]
    optimized_poses: list[np.ndarray]
    loops: list[Any]
    graph: PoseGraph
    scan_poses: PoseStream  # one pose per scan, at the scan's stamp
    timings: dict[str, float] = field(default_factory=dict)
    peak_memory_mb: dict[str, float] = field(default_factory=dict)  # peak RSS after each stage
    graph_errors: tuple[float, float] = (float("nan"), float("nan"))  # initial, final
    health: dict[str, Any] = field(default_factory=dict)  # degraded segments (backend/health.py)
    # the frame of every pose above but the wheel and KISS-ICP ones: "odom", or "grid" (survey
    # control)
    frame: str = "odom"
    # the stations' residuals (backend/control.py)
    control: dict[str, Any] = field(default_factory=dict)
    # every near pair's registration (``loops.LoopResult``, backend/near_edges.py), as ``loops``
    near_edges: list[Any] = field(default_factory=list)


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reporter(progress: Progress | None) -> Progress:
    """``progress`` itself, or a callback that does nothing."""
    return progress if progress is not None else (lambda stage, done, total: None)


def _stage(
    timings: dict[str, float], name: str, t0: float, memory: dict[str, float] | None = None
) -> float:
    """Record a stage's wall time (s) and the process's peak resident memory so far (MB)."""
    now = time.perf_counter()
    timings[name] = now - t0
    if memory is not None:
        memory[name] = peak_memory_mb()
    return now


def between_information(T: np.ndarray, sigma_xyz: float, sigma_rot: float) -> np.ndarray:
    """(6, 6) diagonal information in g2o order (translation, then rotation)."""
    return np.diag([1 / sigma_xyz**2] * 3 + [1 / sigma_rot**2] * 3)


WHEEL_PLANAR_SIGMAS = (0.1, 0.05)
"""(z m, roll/pitch rad) sigmas of a wheel increment on level ground: the wheels measure none
of the three, but between two sweeps on one level floor the base neither climbs nor tilts."""
WHEEL_UNEVEN_SIGMAS = (1.0, 0.5)
"""(z m, roll/pitch rad) sigmas where the floor is not level (a ramp at either end of the pair):
free in effect. Measured on the ``ramp`` world: with the level sigmas the four pairs that enter or
leave the 8 deg ramp each held 7.1-7.5 deg of pitch change at 2.5-2.6 sigma."""


def wheel_information(T: np.ndarray, cfg: GraphConfig, uneven: bool = False) -> np.ndarray:
    """Information of a wheel-odometry increment ``T``: planar, uncertainty growing with motion.

    x (along the base's heading): ``wheel_sigma_along_per_m`` of the distance; y (sideways):
    ``wheel_sigma_lateral_per_m``; yaw: ``wheel_sigma_yaw_per_rad`` of the turn plus
    ``wheel_sigma_yaw_per_m`` of the distance (slip); z, roll, pitch: loose (wheels do not
    measure them): :data:`WHEEL_PLANAR_SIGMAS`, or :data:`WHEEL_UNEVEN_SIGMAS` where ``uneven``.
    """
    dist = float(np.linalg.norm(T[:2, 3]))
    dyaw = abs(float(np.arctan2(T[1, 0], T[0, 0])))
    s_x = max(cfg.wheel_sigma_along_per_m * dist, 0.002)
    s_y = max(cfg.wheel_sigma_lateral_per_m * dist, 0.002)
    s_yaw = max(cfg.wheel_sigma_yaw_per_rad * dyaw + cfg.wheel_sigma_yaw_per_m * dist, 0.002)
    s_z, s_tilt = WHEEL_UNEVEN_SIGMAS if uneven else WHEEL_PLANAR_SIGMAS
    return np.diag([1 / s_x**2, 1 / s_y**2, 1 / s_z**2, 1 / s_tilt**2, 1 / s_tilt**2, 1 / s_yaw**2])


def build_graph(
    wheel: list[np.ndarray],
    kiss: list[np.ndarray],
    kiss_used: list[bool],
    loops: list[Any],
    cfg: GraphConfig,
    kiss_hessians: list[np.ndarray] | None = None,
    distrust: tuple[set[int], set[int]] = (set(), set()),
    uneven: set[int] | None = None,
    wheel_scale: float = 1.0,
) -> PoseGraph:
    """Pose3 graph over the sweeps: KISS-ICP and wheel-odometry between factors, verified loops
    (robust). Initial values: the KISS-ICP chain anchored at the first wheel pose.

    ``uneven``: the pairs (k, k + 1) whose wheel factor leaves z, roll and pitch free
    (:func:`wheel_information`; :func:`uneven_pairs`).

    ``kiss_hessians`` (one per consecutive pair, :func:`constraint.consecutive_hessians`): when
    given, each KISS-ICP factor is loosened along the directions its sweeps constrain weakly.
    ``distrust`` (wheel pairs, KISS-ICP pairs; :func:`health.distrusted_odometry`): those pairs'
    factors get ``cfg.distrust_factor`` times their sigmas. ``wheel_scale``: the wheel factors'
    sigmas times this (a mission without wheels, whose "wheel" chain is the lidar's own motion).
    """
    from muqi_graph.backend.constraint import scaled_information

    anchor = wheel[0] @ invert(kiss[0])
    poses = {k: anchor @ T for k, T in enumerate(kiss)}
    edges: list[Edge] = []
    s_rot = np.deg2rad(cfg.kiss_sigma_rot_deg)
    for k in range(len(kiss) - 1):
        if kiss_used[k] and kiss_used[k + 1]:
            T = invert(kiss[k]) @ kiss[k + 1]
            if kiss_hessians is not None:
                info = scaled_information(kiss_hessians[k], cfg.kiss_sigma_xyz, s_rot)
            else:
                info = between_information(T, cfg.kiss_sigma_xyz, s_rot)
            if k in distrust[1]:
                info = info / cfg.distrust_factor**2
            edges.append(Edge(k, k + 1, T, info))
        if cfg.use_wheel_odometry or not (kiss_used[k] and kiss_used[k + 1]):
            T = invert(wheel[k]) @ wheel[k + 1]
            info = wheel_information(T, cfg, uneven is not None and k in uneven) / wheel_scale**2
            if k in distrust[0]:
                info = info / cfg.distrust_factor**2
            edges.append(Edge(k, k + 1, T, info))
    edges.extend(loop_edges(loops))
    return PoseGraph("SE3", poses, edges, {0})


def solve_graph(graph: PoseGraph, cfg: GraphConfig, attitude: Any = None, **extra: Any) -> Any:
    """``graph.optimize_graph`` with the kernel, iterations and ground prior of ``cfg``; ``extra``:
    its other keyword arguments (e.g. survey control's position priors, ``backend/control.py``).

    ``attitude`` (``floor_prior.AttitudePriors``, one per vertex): the per-sweep roll/pitch
    priors in place of ``cfg.ground_prior_sigma_deg`` on every pose."""
    from muqi_graph.solver.pose_graph import optimize_graph

    if attitude is not None:
        return optimize_graph(
            graph,
            robust_kernel=cfg.robust_kernel,
            max_iterations=cfg.max_iterations,
            attitude_priors=attitude.priors(),
            gauge_tilt_free=attitude.first_uneven(cfg),
            **extra,
        )
    return optimize_graph(
        graph,
        robust_kernel=cfg.robust_kernel,
        max_iterations=cfg.max_iterations,
        ground_prior_sigma_rad=None
        if cfg.ground_prior_sigma_deg is None
        else float(np.deg2rad(cfg.ground_prior_sigma_deg)),
        **extra,
    )


def mission_attitude_priors(
    mission: MissionData,
    sweeps: list[Sweep],
    poses: list[np.ndarray],
    cfg: GraphConfig,
    earlier: Any = None,
) -> Any:
    """The per-sweep roll/pitch priors (``floor_prior.AttitudePriors``) of a mission: gravity
    where its IMU has an accelerometer, else from each sweep's floor (``backend/floor_prior.py``);
    ``poses``: the trajectory estimate (4, 4) ``T_odom_base`` of each sweep. ``earlier``: the
    priors of the same sweeps on another estimate, whose fitted floors are reused."""
    from muqi_graph.backend.floor_prior import attitude_priors, gravity_up, has_accelerometer

    gravity = None
    accel = getattr(mission.imu, "accel", None)  # (M, 3) m/s^2, where ingest reads it
    if mission.imu is not None and has_accelerometer(accel):
        t_ref = np.array([s.t_ref for s in sweeps])
        half = 0.5 * float(np.median([s.t_end - s.t_start for s in sweeps]))
        gravity = gravity_up(t_ref, mission.imu.t, np.asarray(accel), half)
    need_points = gravity is None and cfg.ground_prior == "floor"
    floors = earlier.floors if earlier is not None and earlier.source == "floor" else None
    points = [s.points if need_points and floors is None else np.zeros((0, 3)) for s in sweeps]
    return attitude_priors(points, [np.asarray(T)[:3, :3] for T in poses], cfg, gravity, floors)


def uneven_pairs(attitude: Any, cfg: GraphConfig) -> set[int]:
    """The pairs (k, k + 1) of sweeps with either one on a ramp: its floor sloped more than
    ``cfg.floor_slope_free_deg`` in the odometry frame (``attitude``: ``floor_prior.
    AttitudePriors``; none but with the floor's prior)."""
    if attitude.source != "floor":
        return set()
    ramp = np.nan_to_num(attitude.tilt, nan=0.0) > np.radians(cfg.floor_slope_free_deg)
    ramp &= ~np.isfinite(attitude.sigma)
    return {k for k in range(len(ramp) - 1) if ramp[k] or ramp[k + 1]}


def loop_edges(loops: list[Any]) -> list[Edge]:
    """Robust edges of the accepted loops (``loops.LoopResult``)."""
    return [
        Edge(lp.candidate.i, lp.candidate.j, lp.T_ij, lp.information, robust=True)
        for lp in loops
        if lp.accepted
    ]


def trajectory_at(
    times: np.ndarray,
    sweeps: list[Sweep],
    optimized: list[np.ndarray],
    odom: PoseStream,
    frame: str = "odom",
) -> PoseStream:
    """Per-time poses: wheel odometry at each time, corrected by the optimised sweep poses (in
    ``frame``: the odometry frame, or the grid of survey control).

    The correction ``C_k = T_opt_k inv(T_odom_k)`` is known at each sweep's reference time and
    interpolated on SE(3) between them (held before the first and after the last).
    """
    t_ref = np.array([s.t_ref for s in sweeps])
    corr = [T @ invert(s.T_odom_ref) for T, s in zip(optimized, sweeps)]
    corr_arr = np.array(corr)
    cstream = PoseStream(
        t_ref, corr_arr[:, :3, 3], quats_from_matrices(corr_arr[:, :3, :3]), "odom"
    )
    if len(sweeps) == 1:
        cstream = PoseStream(
            np.r_[t_ref, t_ref + 1.0],
            np.repeat(cstream.xyz, 2, 0),
            np.repeat(cstream.quat, 2, 0),
            "odom",
        )
    Rc, pc = interpolate_poses(cstream, times)
    Ro, po = interpolate_poses(odom, times)
    R = np.einsum("pij,pjk->pik", Rc, Ro)
    p = np.einsum("pij,pj->pi", Rc, po) + pc
    return PoseStream(times, p, quats_from_matrices(R), frame)


def optimized_odometry(result: ProcessResult) -> PoseStream:
    """The optimised trajectory at every odometry stamp (for placing beams): wheel odometry
    corrected by the optimised sweep poses, in ``result.frame``."""
    return trajectory_at(
        result.mission.odom.t,
        result.sweeps,
        result.optimized_poses,
        result.mission.odom,
        result.frame,
    )


@dataclass
class PreparedMission:
    """The stages before loop closure (:func:`prepare_mission`): what :func:`finish_mission` needs.
    ``kiss_odom``: the KISS-ICP poses (4, 4) anchored at the first wheel pose (odom frame);
    ``floor_priors``: the sweeps' floor priors where :func:`slope_attitudes` fitted them on these
    sweeps (their floors are reused by the graph), else None."""

    mission: MissionData
    sweeps: list[Sweep]
    sweep_report: SweepReport
    extrinsics_source: str
    T_base_motor: np.ndarray
    laser_offset: float
    icp: Any  # odometry.KissResult
    kiss_odom: list[np.ndarray]
    timings: dict[str, float] = field(default_factory=dict)
    peak_memory_mb: dict[str, float] = field(default_factory=dict)
    floor_priors: AttitudePriors | None = None  # fitted on these sweeps, or None


def odometry_step_covariances(graph: PoseGraph, n: int) -> list[np.ndarray]:
    """(n - 1) covariances (6, 6, g2o order) of each consecutive pair of sweeps from the
    odometry factors of ``graph`` between them (their informations add: independent factors on
    the same increment)."""
    info = [np.zeros((6, 6)) for _ in range(max(n - 1, 0))]
    for e in graph.edges:
        if e.j == e.i + 1 and not e.robust:
            info[e.i] = info[e.i] + np.asarray(e.information)
    return [np.linalg.inv(inf + 1e-12 * np.eye(6)) for inf in info]


def prepare_mission(
    bag: str, config: MuqiConfig, progress: Progress | None = None
) -> PreparedMission:
    """Ingest, sweeps and KISS-ICP odometry of one bag.

    Raises:
        BagError / InputError: unreadable bag, missing topics, or no usable sweep.
    """
    from muqi_graph.backend.odometry import run_kiss_icp

    report = _reporter(progress)
    timings: dict[str, float] = {}
    memory: dict[str, float] = {}
    t = time.perf_counter()
    report("ingest", 0, 1)
    mission = read_mission(bag, config.ingest, memory_budget_mb=config.limits.memory_budget_mb)
    t = _stage(timings, "ingest", t, memory)
    report("sweeps", 0, 1)
    T_base_motor, laser_offset, ext_source = extrinsics(
        mission, config.sweeps, config.ingest.base_frame
    )
    # without wheels, mission.odom is the standing placeholder (the identity) until the back end
    # finds the motion
    sweeps, sweep_report = assemble_sweeps(mission, T_base_motor, laser_offset, config.sweeps)
    if len(sweeps) < 2:
        raise InputError(
            f"{bag}: only {len(sweeps)} usable sweep(s) ({len(sweep_report.skipped)} skipped with "
            f"fewer than {config.sweeps.min_points} points); nothing to register"
        )
    t = _stage(timings, "sweeps", t, memory)
    if not mission.wheel_odometry:
        mission, sweeps, sweep_report = _motion_without_wheels(
            mission, sweeps, sweep_report, T_base_motor, laser_offset, config, report
        )
        t = _stage(timings, "lidar motion", t, memory)
    report("kiss-icp", 0, len(sweeps))
    icp = run_kiss_icp(sweeps, config.kiss)
    anchor = sweeps[0].T_odom_ref @ invert(icp.poses[0])
    kiss_odom = [anchor @ T for T in icp.poses]
    lifted, floor_priors = slope_attitudes(mission, sweeps, kiss_odom, config.graph)
    if lifted is not None:
        from muqi_graph.backend.slope_odometry import lift_odometry

        report("kiss-icp", 0, len(sweeps))
        odom = lift_odometry(mission.odom, np.array([s.t_ref for s in sweeps]), lifted)
        mission = replace(mission, odom=odom)
        mission.notes.append(
            "slopes: the wheel odometry lifted onto the estimated roll and pitch "
            "(backend/slope_odometry.py); sweeps and KISS-ICP run again on it"
        )
        sweeps, sweep_report = assemble_sweeps(mission, T_base_motor, laser_offset, config.sweeps)
        floor_priors = None  # sweeps placed anew: their floors are fitted again
        icp = run_kiss_icp(sweeps, config.kiss)
        anchor = sweeps[0].T_odom_ref @ invert(icp.poses[0])
        kiss_odom = [anchor @ T for T in icp.poses]
    _stage(timings, "kiss-icp", t, memory)
    return PreparedMission(
        mission,
        sweeps,
        sweep_report,
        ext_source,
        T_base_motor,
        laser_offset,
        icp,
        kiss_odom,
        timings,
        memory,
        floor_priors,
    )


def slope_attitudes(
    mission: MissionData, sweeps: list[Sweep], kiss_odom: list[np.ndarray], cfg: GraphConfig
) -> tuple[np.ndarray | None, AttitudePriors | None]:
    """(K, 3, 3) the attitude each sweep's wheel odometry is lifted onto
    (``backend/slope_odometry.py``), or None where nothing is lifted: without wheel odometry,
    with ``cfg.slope_odometry`` off, a prior other than the floor's, or no sweep on a ramp; and
    the floor priors it fitted on the way (``floor_prior.AttitudePriors``, None if none).

    A sweep on a ramp (its floor sloped more than ``cfg.floor_slope_free_deg`` in the odometry
    frame by KISS-ICP's estimate ``kiss_odom``, (4, 4) each) gets KISS-ICP's rotation; one on a
    level floor the base's tilt relative to that floor; one without a floor none (level, as the
    planar odometry). The floors are only fitted when KISS-ICP tilts some sweep that much."""
    from muqi_graph.backend.floor_prior import FloorPlane
    from muqi_graph.backend.slope_odometry import roll_pitch

    if not (mission.wheel_odometry and cfg.slope_odometry and cfg.ground_prior == "floor"):
        return None, None
    R = np.array([np.asarray(T)[:3, :3] for T in kiss_odom])
    free = np.radians(cfg.floor_slope_free_deg)
    if not np.any(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0)) > free):
        return None, None
    attitude = mission_attitude_priors(mission, sweeps, kiss_odom, cfg)
    if attitude.source != "floor":
        return None, None
    ramp = (np.nan_to_num(attitude.tilt, nan=0.0) > free) & ~np.isfinite(attitude.sigma)
    if not ramp.any():
        return None, attitude
    out = np.tile(np.eye(3), (len(sweeps), 1, 1))
    for k, f in enumerate(attitude.floors):
        if ramp[k]:
            rp = roll_pitch(R[k])
            roll, pitch = float(rp[0]), float(rp[1])
        elif isinstance(f, FloorPlane):
            roll, pitch = f.roll, f.pitch
        else:
            continue
        out[k] = _rot_y(pitch) @ _rot_x(roll)
    return out, attitude


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _motion_without_wheels(
    mission: MissionData,
    sweeps: list[Sweep],
    sweep_report: SweepReport,
    T_base_motor: np.ndarray,
    laser_offset: float,
    config: MuqiConfig,
    report: Progress,
) -> tuple[MissionData, list[Sweep], SweepReport]:
    """Without wheels: the rig held at one pose where it stood (``sweeps``: on the standing
    placeholder), else its motion from the lidar (:func:`lidar_motion`), turned by the gyro where
    there is one.

    Standing is the sweeps' own verdict (:func:`lidar_motion.stood_still`). Along a drift the
    sweeps of a driving base can look alike (a fit of one onto the ones before it barely moves),
    so where a gyro lets the lidar follow the base, its estimate must have stood as well (within
    ``standing_radius_m`` of its mean, ``standing_angle_deg`` of its start).
    """
    from muqi_graph.backend.lidar_motion import estimate_spread, stood_still

    cfg = config.lidar_motion
    stood, reach, turn = stood_still(sweeps, cfg)
    if stood and mission.imu is None:
        return _held_standing(mission, reach, turn), sweeps, sweep_report
    moving, moving_sweeps = mission, sweeps
    if mission.imu is not None:
        # the standing placeholder turns as the gyro says (lidar_motion corrects it); the notes
        # of this estimate are its own until it is kept
        gyro = replace(mission.imu.rotation(), frame_id=mission.odom.frame_id)
        moving = replace(mission, odom=gyro, notes=list(mission.notes))
        moving_sweeps, _ = assemble_sweeps(moving, T_base_motor, laser_offset, config.sweeps)
    report("lidar motion", 0, len(moving_sweeps))
    moved = lidar_motion(
        moving,
        moving_sweeps,
        T_base_motor,
        laser_offset,
        config,
        lambda d, n: report("lidar motion", d, n),
        lambda d, n: report("lidar refine", d, n),
    )
    if stood:
        spread, spread_turn = estimate_spread(moved[0].odom)
        if spread <= cfg.standing_radius_m and spread_turn <= cfg.standing_angle_deg:
            return _held_standing(mission, reach, turn), sweeps, sweep_report
    return moved


def _held_standing(mission: MissionData, reach: float, turn: float) -> MissionData:
    """``mission`` marked as standing (its odometry the standing placeholder), said in its notes
    with the sweeps' largest fit (``reach`` m, ``turn`` deg)."""
    mission.notes.append(
        f"the rig stood still (each sweep fits onto the ones before it, as they stand, within "
        f"{reach * 100:.1f} cm and {turn:.2f} deg): held at one pose"
    )
    return replace(mission, standing=True)


def lidar_motion(
    mission: MissionData,
    standing: list[Sweep],
    T_base_motor: np.ndarray,
    laser_offset: float,
    config: MuqiConfig,
    progress: Callable[[int, int], None] | None = None,
    refine_progress: Callable[[int, int], None] | None = None,
) -> tuple[MissionData, list[Sweep], Any]:
    """The motion of a mission without wheel odometry, from the lidar alone.

    ``standing``: the sweeps placed on the standing placeholder (each beam in base_link at its own
    time, turned by the gyro where there is one). The lidar follows the base
    (:func:`lidar_motion.lidar_motion_stream`); that stream takes the odometry's place: the sweeps
    are placed again on it beam by beam, and the rest of the back end runs as with wheels.

    Returns (the mission with ``odom`` the lidar estimate, the new sweeps, their report).
    """
    from muqi_graph.backend.lidar_motion import lidar_motion_stream

    rotation = None
    if mission.imu is None:
        mission.notes.append(
            "no IMU either: the lidar alone follows the base where it drives straight, not "
            "where it turns within a sweep: expect large errors (docs/foreign-bags.md)"
        )
    else:
        mission.notes.append(f"the rotation between and within sweeps from {mission.imu.topic}")
        rotation = mission.odom  # the gyro's, placed by prepare_mission
    stream = lidar_motion_stream(
        standing, config.lidar_motion, mission.odom.frame_id, rotation, progress, refine_progress
    )
    mission = replace(mission, odom=stream)
    sweeps, sweep_report = assemble_sweeps(mission, T_base_motor, laser_offset, config.sweeps)
    return mission, sweeps, sweep_report


def finish_mission(
    prep: PreparedMission,
    config: MuqiConfig,
    progress: Progress | None = None,
    registrations: list[Any] | None = None,
    control: Any = None,
) -> ProcessResult:
    """Loop closures, the pose graph and the per-scan trajectory of a prepared mission.

    ``registrations``: the loops of an earlier finish of the same ``prep`` (``result.loops``):
    their registrations are judged again with ``config.loops`` (``loops.judge_loops``) instead
    of being searched and registered anew (the same candidates and the same GICP results: a
    comparison of acceptance rules without the cost of registration).

    The odometry part of the graph is built first: its factors' covariances are what the
    pairwise consistency of the loops is tested against (``backend/loop_consistency.py``).
    ``prep`` is not modified (it can be finished again with another ``config.loops``).

    ``control`` (``georeference.ControlStations``): the solution is adjusted to survey control
    (``backend/control.py``) and every pose after it is in the grid (``result.frame`` "grid").

    Raises:
        InputError: survey control that cannot be used (``backend/control.py``)."""
    from muqi_graph.backend.loops import find_candidates, judge_loops
    from muqi_graph.backend.near_edges import detect_near_edges, register_with_loops

    report = _reporter(progress)
    mission, sweeps, icp, kiss_odom = prep.mission, prep.sweeps, prep.icp, prep.kiss_odom
    timings, memory = dict(prep.timings), dict(prep.peak_memory_mb)
    t = time.perf_counter()
    report("graph", 0, 1)
    wheel = [s.T_odom_ref for s in sweeps]
    hessians = None
    if config.graph.kiss_information == "registration":
        from muqi_graph.backend.constraint import consecutive_hessians

        hessians = consecutive_hessians(sweeps, kiss_odom)
    segments = degraded_segments(mission, sweeps, wheel, kiss_odom, icp.used, hessians)
    distrust = (
        distrusted_odometry(mission, sweeps, wheel, kiss_odom, icp.used, hessians, segments)
        if config.graph.distrust_factor > 1.0
        else (set(), set())
    )
    g = config.graph
    # without wheels the "wheel" chain is the lidar's own motion (backend/lidar_motion.py): from
    # the same beams as KISS-ICP, so its factors are loose, and decide where KISS-ICP's are weak
    wheel_scale = 1.0 if mission.wheel_odometry or mission.standing else g.lidar_motion_sigma_scale
    # the roll/pitch priors from the initial estimate (the graph's initial values: kiss_odom)
    attitude = mission_attitude_priors(mission, sweeps, kiss_odom, g, prep.floor_priors)
    odometry_graph = build_graph(
        wheel,
        icp.poses,
        icp.used,
        [],
        g,
        hessians,
        distrust,
        uneven_pairs(attitude, g),
        wheel_scale,
    )
    t_odometry_graph = time.perf_counter() - t
    t = time.perf_counter()
    loops: list[Any] = []
    near: list[Any] = []
    if config.loops.enabled:
        doubtful = doubtful_sweeps(sweeps, segments)
        step_cov = (
            odometry_step_covariances(odometry_graph, len(sweeps))
            if config.loops.pairwise_consistency
            else None
        )
        if registrations is None:  # loops and near pairs in one pass (submaps built once)
            registrations, near = register_with_loops(
                sweeps,
                kiss_odom,
                find_candidates(sweeps, kiss_odom, config.loops),
                config.loops,
                progress=lambda d, n: report("loops", d, n),
                doubtful=doubtful,
            )
        else:
            near = detect_near_edges(
                sweeps,
                kiss_odom,
                config.loops,
                progress=lambda d, n: report("near", d, n),
                doubtful=doubtful,
            )
        loops = judge_loops(registrations, kiss_odom, config.loops, step_cov, doubtful)
    t = _stage(timings, "loops", t, memory)
    graph = replace(
        odometry_graph, edges=odometry_graph.edges + loop_edges(loops) + loop_edges(near)
    )
    if attitude.first_uneven(g):
        # the base starts tilted: the estimate's frame is tilted with it, and so is every
        # slope measured in it. First a solve with every floor's prior (widened, none left out
        # as a ramp) and the gauge's tilt free, then the priors again on that solution.
        wide = g.model_copy(update={"floor_slope_free_deg": 180.0})
        first = solve_graph(
            graph, wide, mission_attitude_priors(mission, sweeps, kiss_odom, wide, attitude)
        )
        levelled = [first.poses[k] for k in range(len(sweeps))]
        attitude = mission_attitude_priors(mission, sweeps, levelled, g, attitude)
        graph = replace(graph, poses=dict(enumerate(levelled)))
    result = solve_graph(graph, g, attitude)
    optimized = [result.poses[k] for k in range(len(sweeps))]
    frame, control_report = "odom", {}
    if control is not None:
        from muqi_graph.backend.control import adjust_to_control

        adjusted = adjust_to_control(graph, optimized, sweeps, mission, control, g, attitude)
        optimized, frame, control_report = adjusted.poses, "grid", adjusted.report(control)
    t = _stage(timings, "graph", t, memory)
    timings["graph"] += t_odometry_graph
    scan_poses = trajectory_at(mission.scans.t, sweeps, optimized, mission.odom, frame)
    # the placed sweeps were cached for the stages above; the reconstruction places its own beams
    release_points(sweeps)
    _stage(timings, "trajectory", t, memory)
    return ProcessResult(
        mission,
        sweeps,
        prep.sweep_report,
        prep.extrinsics_source,
        prep.T_base_motor,
        prep.laser_offset,
        wheel,
        kiss_odom,
        optimized,
        loops,
        graph,
        scan_poses,
        timings,
        memory,
        (result.initial_error, result.final_error),
        health_report(segments)
        | {
            "graph_loosened": {
                "wheel_pairs": sorted(distrust[0]),
                "kiss_pairs": sorted(distrust[1]),
            },
            "ground_prior": attitude.summary(g),
        },
        frame,
        control_report,
        near,
    )


def process_mission(
    bag: str, config: MuqiConfig, progress: Progress | None = None, control: Any = None
) -> ProcessResult:
    """Run the whole back end on one bag (:func:`prepare_mission`, then :func:`finish_mission`,
    with survey ``control`` if given).

    Raises:
        BagError / InputError: unreadable bag, missing topics, no usable sweep, unusable control.
    """
    return finish_mission(prepare_mission(bag, config, progress), config, progress, control=control)
