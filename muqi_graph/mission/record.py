"""A survey mission on the real robot: the simulator's route follower and mission recorder on a
:class:`HardwareRobot`, with a free-disk watchdog.

The route is in the odom frame (origin at the start pose, x ahead); the follower steers on wheel
odometry. The mission ends at the route's end, after ``duration_s``, when the robot stops
(safety stop, device lost), when the free space on the bag's disk falls below ``min_free_mb``,
or on Ctrl-C / SIGTERM; in every case the bag is closed whole with a ``mission_end`` event.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from muqi_graph import __version__
from muqi_graph.config import MuqiConfig
from muqi_graph.drivers.robot import HardwareRobot
from muqi_graph.frontend.polar import RouteFollower
from muqi_graph.frontend.recorder import MissionRecorder
from muqi_graph.hardware.interface import EventReading, Reading
from muqi_graph.io.bag import partial_path
from muqi_graph.io.route import Waypoint
from muqi_graph.mission.simulate import drive_route

DISK_CHECK_S = 1.0


@dataclass
class RecordSummary:
    """What ``muqi record`` did: the bag, its duration, why it ended and per-device counts."""

    bag: str
    duration_s: float
    end_reason: str
    route_waypoints: int
    route_completed: bool
    lidar: dict[str, Any]
    lidar_restarts: int
    lidar_resyncs: int
    base_frames: int
    events: dict[str, int] = field(default_factory=dict)
    messages: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return asdict(self)


class DiskWatchdog:
    """Wraps a robot: reports it stopped once the free space under ``folder`` is below
    ``min_free_mb`` MB."""

    def __init__(
        self,
        robot: HardwareRobot,
        folder: Path,
        min_free_mb: float,
        free_bytes: Callable[[Path], int] = lambda p: shutil.disk_usage(p).free,
    ) -> None:
        self.robot = robot
        self.folder = folder
        self.min_free = min_free_mb * 1e6
        self.free_bytes = free_bytes
        self.low = False
        self._next = 0.0
        self._event: list[Reading] = []

    def now(self) -> float:
        """Mission time of the wrapped robot, s."""
        return self.robot.now()

    def command(self, v: float, w: float) -> None:
        """Pass ``v`` m/s and ``w`` rad/s on, or zero once the disk is low."""
        self.robot.command(0.0, 0.0) if self.low else self.robot.command(v, w)

    def spin(self) -> list[Reading]:
        """The wrapped robot's readings, plus the disk-low event once."""
        out = self.robot.spin()
        if self._event:
            out.extend(self._event)
            self._event = []
        return out

    def drain(self) -> list[Reading]:
        """Readings not yet handed out (events raised after the last spin)."""
        out, self._event = self._event, []
        return out + self.robot.drain()

    def stopped(self) -> bool:
        """Whether the wrapped robot stopped or the disk is low (checked every ``DISK_CHECK_S``)."""
        t = time.monotonic()
        if not self.low and t >= self._next:
            self._next = t + DISK_CHECK_S
            free = self.free_bytes(self.folder)
            if free < self.min_free:
                self.low = True
                self.robot.command(0.0, 0.0)
                self._event.append(
                    EventReading(self.robot.now(), "disk_low", {"free_mb": round(free / 1e6, 1)})
                )
        return self.low or self.robot.stopped()


def record_mission(
    config: MuqiConfig,
    robot: HardwareRobot,
    route: list[Waypoint],
    out: str | Path,
    *,
    duration_s: float,
    overwrite: bool = False,
    min_free_mb: float = 200.0,
    progress: Callable[[float], None] | None = None,
) -> RecordSummary:
    """Start the robot, drive ``route`` (odom frame) recording everything, close the bag.

    Raises:
        OutputError: the bag exists and ``overwrite`` is False.
        DeviceError: a device could not be brought up (no bag is left then; an old one stays).
    """
    out = Path(out)
    config = config.model_copy(
        update={"recorder": config.recorder.model_copy(update={"record_ground_truth": False})}
    )
    # the bag is opened first, so that the first control period follows the start-up at once
    recorder = MissionRecorder(config, out, overwrite=overwrite)
    try:
        robot.start()
    except BaseException:
        robot.close()
        shutil.rmtree(
            partial_path(out), ignore_errors=True
        )  # a robot that does not come up leaves no bag
        raise
    info = robot.lidar.info
    lidar = (
        {
            "model": info.model,
            "firmware": f"{info.firmware[0]}.{info.firmware[1]}",
            "hardware": info.hardware,
            "serial": info.serial_hex,
        }
        if info
        else {}
    )
    follower = RouteFollower(route, config.controller, config.robot)
    watched = DiskWatchdog(robot, out.parent, min_free_mb)
    recorder.write_static_transforms(0.0)
    recorder.event(
        0.0,
        "mission_start",
        {
            "muqi_graph_version": __version__,
            "robot": "hardware",
            "lidar_port": robot.lidar.port_name,
            "base_port": robot.base.port_name,
            "tilt": robot.tilt_spec,
            "lidar": lidar,
            "host_monotonic_start": robot.mission_start_monotonic,
            "lidar_health": robot.lidar.health.name if robot.lidar.health else None,
            "route": [[wp.x, wp.y] + ([wp.yaw] if wp.yaw is not None else []) for wp in route],
            "config": config.to_dict(),
        },
    )
    events: dict[str, int] = {}
    reason = "duration reached"

    class _Counting:
        """Counts events as they pass to the recorder."""

        def __getattr__(self, name: str) -> Any:
            return getattr(recorder, name)

        def record(self, reading: Reading) -> None:
            if isinstance(reading, EventReading):
                events[reading.kind] = events.get(reading.kind, 0) + 1
            recorder.record(reading)

    try:
        reason, _odom, _gt = drive_route(
            watched,
            follower,
            _Counting(),
            duration_s,
            config.sim.stop_at_route_end,
            progress,
            None,
        )
        if watched.low:
            reason = "free disk space below the limit"
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        robot.command(0.0, 0.0)
        t_end = robot.now()
        robot.close()
        for reading in watched.drain():
            _Counting().record(reading)
    recorder.event(
        t_end, "mission_end", {"reason": reason, "route_completed": follower.done and bool(route)}
    )
    bag = recorder.close()
    return RecordSummary(
        bag=str(bag),
        duration_s=t_end,
        end_reason=reason,
        route_waypoints=len(route),
        route_completed=follower.done and bool(route),
        lidar=lidar,
        lidar_restarts=robot.lidar.restarts,
        lidar_resyncs=robot.lidar.parser.resyncs,
        base_frames=robot.base.frames,
        events=events,
        messages=dict(recorder.counts),
    )
