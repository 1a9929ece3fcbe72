"""An autonomous exploration on the real robot: the simulator's explorer, PF SLAM and exploration
recorder (:mod:`muqi_graph.frontend.nav`) on a :class:`HardwareRobot`, with the free-disk
watchdog of :mod:`muqi_graph.mission.record`.

The explorer only sees the robot interface, so this is
:func:`muqi_graph.mission.explore_sim.run_exploration` with the hardware robot in place of the
simulated one and no ground truth. The bag has the topics of ``muqi record`` plus ``/map``,
``/pf/pose`` and ``map -> odom`` on ``/tf``; the PF map is written beside it
(``<bag stem>_map.pgm/.yaml/.png``). The mission ends when the explorer is home, at
``nav.time_budget_s + nav.return_allowance_s`` (or ``max_duration_s``), when the robot stops
(safety stop, device lost), when the disk fills, or on Ctrl-C / SIGTERM; the bag is closed whole
with a ``mission_end`` event in every case.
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
from muqi_graph.errors import OutputError
from muqi_graph.frontend.nav.explorer import Explorer, ExplorerHooks
from muqi_graph.frontend.nav.recording import ExplorationRecorder
from muqi_graph.frontend.pf.online import OnlineSlam
from muqi_graph.hardware.interface import EventReading, Reading
from muqi_graph.io.bag import partial_path
from muqi_graph.mission.explore_sim import map_paths, write_map_files
from muqi_graph.mission.record import DiskWatchdog


@dataclass
class HardwareExploreSummary:
    """What ``muqi explore --robot`` did: the bag, map files, how and when exploring ended."""

    bag: str
    map_files: list[str]
    strategy: str
    duration_s: float
    explore_end_s: float
    end_reason: str
    returned_home: bool
    final_pose_map: tuple[float, float, float]
    odom_distance_m: float
    goals: int
    goals_blocked: int
    local_minima: int
    watchdog_scan_timeouts: int
    watchdog_proximity_stops: int
    known_area_m2: float
    pf_updates: int
    pf_scans_used: int
    pf_scans_skipped: int
    lidar: dict[str, Any]
    lidar_restarts: int
    lidar_resyncs: int
    base_frames: int
    wall_time_s: float
    events: dict[str, int] = field(default_factory=dict)
    messages: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return asdict(self)


class _CountingHooks(ExplorerHooks):
    """The recorder as the explorer's hooks, counting the events that pass through it."""

    def __init__(self, recorder: ExplorationRecorder) -> None:
        self.rec = recorder
        self.events: dict[str, int] = {}

    def reading(self, r: Reading) -> None:
        if isinstance(r, EventReading):
            self.events[r.kind] = self.events.get(r.kind, 0) + 1
        self.rec.reading(r)

    def command(self, t: float, v: float, w: float) -> None:
        self.rec.command(t, v, w)

    def scan_update(self, t: float, slam: OnlineSlam) -> None:
        self.rec.scan_update(t, slam)

    def map_update(self, t: float, slam: OnlineSlam) -> None:
        self.rec.map_update(t, slam)

    def event(self, t: float, kind: str, data: dict) -> None:
        self.rec.event(t, kind, data)


def _known_area(slam: OnlineSlam) -> float:
    """Known (observed) area of the PF map, m²."""
    lo, _, _ = slam.dense_map()
    return float((lo != 0).sum()) * slam.cfg.cell**2


def explore_mission(
    config: MuqiConfig,
    robot: HardwareRobot,
    out: str | Path,
    *,
    overwrite: bool = False,
    min_free_mb: float = 200.0,
    max_duration_s: float | None = None,
    progress: Callable[[float, float, float], None] | None = None,
) -> HardwareExploreSummary:
    """Start the robot, explore (``config.nav``), come home, record everything, close the bag.

    Args:
        config: resolved configuration (navigation, SLAM, recording).
        robot: the hardware robot, not started yet; it is started here and closed at the end.
        out: path of the bag folder to write; the map files go next to it.
        overwrite: replace an existing bag and map files instead of refusing them.
        min_free_mb: stop the mission (and come to rest) once less disk space than this is free, MB.
        max_duration_s: hard end of the mission, s (default
            ``nav.time_budget_s + nav.return_allowance_s``).
        progress: called with (mission time s, known map area m², odometry distance m) once per
            map update.

    Raises:
        OutputError: the bag or a map file exists and ``overwrite`` is False.
        DeviceError: a device could not be brought up (no bag is left then; an old one stays).
    """
    out = Path(out)
    paths = map_paths(out)
    if not overwrite:
        for p in paths.values():
            if p.exists():
                raise OutputError(f"{p}: exists already; use --force to overwrite")
    config = config.model_copy(
        update={"recorder": config.recorder.model_copy(update={"record_ground_truth": False})}
    )
    recorder = ExplorationRecorder(config, out, overwrite=overwrite)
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
    hooks = _CountingHooks(recorder)
    limit = (
        max_duration_s
        if max_duration_s is not None
        else config.nav.time_budget_s + config.nav.return_allowance_s
    )
    explorer = Explorer(config, limit, hooks)
    watched = DiskWatchdog(robot, out.parent, min_free_mb)
    wall0 = time.perf_counter()
    recorder.write_static_transforms(0.0)
    recorder.event(
        0.0,
        "mission_start",
        {
            "muqi_graph_version": __version__,
            "robot": "hardware",
            "mode": "explore",
            "strategy": config.nav.strategy,
            "seed": config.sim.seed,
            "lidar_port": robot.lidar.port_name,
            "base_port": robot.base.port_name,
            "tilt": robot.tilt_spec,
            "lidar": lidar,
            "host_monotonic_start": robot.mission_start_monotonic,
            "lidar_health": robot.lidar.health.name if robot.lidar.health else None,
            "config": config.to_dict(),
        },
    )
    res = None
    reason = "interrupted"
    try:
        res = explorer.run(watched, progress)
        reason = res.end_reason
        if watched.low:
            reason = "free disk space below the limit"
    except KeyboardInterrupt:
        pass
    finally:
        robot.command(0.0, 0.0)
        t_end = robot.now()
        robot.close()
        for reading in watched.drain():
            hooks.reading(reading)
    s = explorer.slam
    recorder.event(
        t_end,
        "mission_end",
        {
            "reason": reason,
            "returned_home": bool(res and res.returned_home),
            "known_area_m2": round(_known_area(explorer.slam), 3),
            "odom_distance_m": round(explorer.odom_distance, 4),
            "loop_closures": explorer.loop_closures,
        },
    )
    bag = recorder.close()
    write_map_files(paths, explorer, config)
    return HardwareExploreSummary(
        bag=str(bag),
        map_files=[str(p) for p in paths.values()],
        strategy=config.nav.strategy,
        duration_s=t_end,
        explore_end_s=res.explore_end_s if res else t_end,
        end_reason=reason,
        returned_home=bool(res and res.returned_home),
        final_pose_map=s.pose(),
        odom_distance_m=explorer.odom_distance,
        goals=explorer.goals,
        goals_blocked=explorer.goals_blocked,
        local_minima=explorer.nav.status.local_minima,
        watchdog_scan_timeouts=explorer.watchdog.scan_timeouts,
        watchdog_proximity_stops=explorer.watchdog.proximity_stops,
        known_area_m2=_known_area(s),
        pf_updates=s.updates,
        pf_scans_used=s.scans_used,
        pf_scans_skipped=s.scans_skipped,
        lidar=lidar,
        lidar_restarts=robot.lidar.restarts,
        lidar_resyncs=robot.lidar.parser.resyncs,
        base_frames=robot.base.frames,
        wall_time_s=time.perf_counter() - wall0,
        events=hooks.events,
        messages=dict(recorder.counts),
    )
