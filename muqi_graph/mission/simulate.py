"""A simulated survey mission: the robot follows a route while the recorder writes the bag.

The route follower steers on wheel odometry, as the real robot does without SLAM; the ground
truth is only recorded. One call of :func:`run_mission` = one bag.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from muqi_graph import __version__
from muqi_graph.config import MuqiConfig
from muqi_graph.errors import OutputError
from muqi_graph.frontend.monitor import MissionMonitor
from muqi_graph.frontend.polar import RouteFollower
from muqi_graph.frontend.recorder import MissionRecorder
from muqi_graph.hardware.interface import GroundTruthReading, OdomReading, Reading, RobotInterface
from muqi_graph.io.route import Waypoint, to_odom_frame
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import World


@dataclass
class MissionSummary:
    """What a mission did; figures in SI units."""

    bag: str
    world: str
    seed: int
    duration_s: float
    distance_m: float
    collisions: int
    route_waypoints: int
    route_completed: bool
    end_reason: str
    wall_time_s: float
    realtime_factor: float
    bag_bytes: int
    final_odom_error_m: float
    messages: dict[str, int] = field(default_factory=dict)
    safety_stops: dict[str, int] = field(
        default_factory=dict
    )  # stop episodes by reason (frontend/monitor.py)
    recoveries: dict[str, int] = field(
        default_factory=dict
    )  # faults corrected on line (tilt re-references)

    def to_dict(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return asdict(self)


def _bag_size(path: Path) -> int:
    return (
        sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        if path.is_dir()
        else path.stat().st_size
    )


def _world_to_start_frame(
    gt: GroundTruthReading, start: tuple[float, float, float]
) -> tuple[float, float, float]:
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = gt.x - x0, gt.y - y0
    return c * dx + s * dy, -s * dx + c * dy, gt.yaw - yaw0


class RouteRecorder(Protocol):
    """What :func:`drive_route` writes to: a :class:`MissionRecorder`, or a wrapper of one."""

    def event(self, t: float, kind: str, data: dict[str, Any] | None = None) -> None:
        """Record a mission event ``kind`` at mission time ``t`` (s) with its JSON data."""

    def command(self, t: float, v: float, w: float) -> None:
        """Record the command sent at mission time ``t`` (s): ``v`` m/s, ``w`` rad/s."""

    def record(self, reading: Reading) -> None:
        """Record one reading the robot delivered."""


def drive_route(
    robot: RobotInterface,
    follower: RouteFollower,
    recorder: RouteRecorder,
    duration_s: float,
    stop_at_route_end: bool,
    progress: Callable[[float], None] | None = None,
    start_pose: tuple[float, float, float] | None = None,
    monitor: MissionMonitor | None = None,
) -> tuple[str, OdomReading | None, GroundTruthReading | None]:
    """The control loop: pose -> route follower -> monitor -> command -> robot -> readings -> bag.

    The follower works in the odom frame (origin at the start pose). It steers on odometry, or,
    when ``start_pose`` (world frame) is given, on the ground truth re-expressed in that frame.
    The ``monitor`` (optional) stops the robot while a survey sensor fails; its stops and resumes
    go into the bag as events.

    Returns (end reason, last odometry, last ground truth).
    """
    pose = (0.0, 0.0, 0.0)
    steer_on_odom = start_pose is None
    last_odom: OdomReading | None = None
    last_gt: GroundTruthReading | None = None
    reason = "duration reached"
    while robot.now() < duration_s - 1e-9:
        if robot.stopped():
            reason = "robot stopped"
            break
        v, w = follower.command(pose)
        if monitor is not None:
            v, w, transitions = monitor.filter(robot.now(), v, w)
            for tr in transitions:
                recorder.event(tr.t, tr.kind, {"reason": tr.reason})
        robot.command(v, w)
        recorder.command(robot.now(), v, w)
        for reading in robot.spin():
            recorder.record(reading)
            if monitor is not None:
                monitor.observe(reading)
            if isinstance(reading, OdomReading):
                if steer_on_odom:
                    pose = (reading.x, reading.y, reading.yaw)
                last_odom = reading
            elif isinstance(reading, GroundTruthReading):
                last_gt = reading
                if start_pose is not None:
                    pose = _world_to_start_frame(reading, start_pose)
        if progress is not None:
            progress(robot.now())
        if stop_at_route_end and follower.done and follower.waypoints:
            reason = "route completed"
            break
    return reason, last_odom, last_gt


def run_mission(
    config: MuqiConfig,
    world: World,
    route: list[Waypoint] | None,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[float], None] | None = None,
) -> MissionSummary:
    """Simulate a mission in ``world`` along ``route`` (world frame; None = the world's default)
    and record it to the bag folder ``out``.

    Raises:
        OutputError: ``out`` exists and ``overwrite`` is False.
    """
    out = Path(out)
    if route is None:
        route = [Waypoint(x, y) for x, y in world.route]
    robot = SimulatedRobot(config, world)
    recorder = MissionRecorder(config, out, overwrite=overwrite)
    follower = RouteFollower(
        to_odom_frame(route, world.start_pose), config.controller, config.robot
    )
    ctrl = config.controller
    monitor = (
        MissionMonitor(ctrl.scan_timeout_s, ctrl.tilt_timeout_s if config.tilt.enabled else None)
        if ctrl.stop_on_sensor_fault
        else None
    )
    wall0 = time.perf_counter()
    x0, y0, yaw0 = world.start_pose
    recorder.write_static_transforms(0.0)
    recorder.event(
        0.0,
        "mission_start",
        {
            "muqi_graph_version": __version__,
            "seed": config.sim.seed,
            "world": world.name,
            "world_seed": config.world.seed,
            "start_pose": [x0, y0, yaw0],
            "floor_z": world.floor_z,
            # odom's origin is base_link at the start: on uneven ground its z is the start
            # stance's (the floor under the wheels), on a level floor world.floor_z exactly
            "T_world_odom": {"x": x0, "y": y0, "z": robot.stance.z, "yaw": yaw0},
            "route": [[wp.x, wp.y] + ([wp.yaw] if wp.yaw is not None else []) for wp in route],
            "config": config.to_dict(),
        },
    )
    try:
        steer_start = world.start_pose if config.controller.pose_source == "ground_truth" else None
        reason, last_odom, last_gt = drive_route(
            robot,
            follower,
            recorder,
            config.sim.duration_s,
            config.sim.stop_at_route_end,
            progress,
            steer_start,
            monitor,
        )
    except BaseException as exc:  # stop the robot, keep what was recorded: close the bag as aborted
        robot.command(0.0, 0.0)
        try:
            recorder.event(
                robot.now(), "mission_aborted", {"reason": f"{type(exc).__name__}: {exc}"}
            )
            recorder.close()
        except OutputError:  # the bag cannot be finished (disk full): its flushed part stays as
            pass  # a partial for `muqi bag repair`; the first error is the one to report
        raise
    odom_err = float("nan")
    if last_odom is not None and last_gt is not None:
        c, s = math.cos(yaw0), math.sin(yaw0)
        ex = x0 + c * last_odom.x - s * last_odom.y - last_gt.x
        ey = y0 + s * last_odom.x + c * last_odom.y - last_gt.y
        odom_err = math.hypot(ex, ey)
    t_end = robot.now()
    robot_sim = robot if isinstance(robot, SimulatedRobot) else None
    distance = robot_sim.distance_travelled if robot_sim else float("nan")
    collisions = robot_sim.collisions if robot_sim else 0
    recorder.event(
        t_end,
        "mission_end",
        {
            "reason": reason,
            "distance_m": round(distance, 4),
            "collisions": collisions,
            "route_completed": follower.done and bool(route),
            "safety_stops": dict(monitor.stops) if monitor is not None else {},
        },
    )
    bag = recorder.close()
    wall = time.perf_counter() - wall0
    return MissionSummary(
        bag=str(bag),
        world=world.name,
        seed=config.sim.seed,
        duration_s=t_end,
        distance_m=distance,
        collisions=collisions,
        route_waypoints=len(route),
        route_completed=follower.done and bool(route),
        end_reason=reason,
        wall_time_s=wall,
        realtime_factor=t_end / wall if wall > 0 else float("inf"),
        bag_bytes=_bag_size(bag),
        final_odom_error_m=odom_err,
        messages=dict(recorder.counts),
        safety_stops=dict(monitor.stops) if monitor is not None else {},
        recoveries=dict(monitor.recoveries) if monitor is not None else {},
    )
