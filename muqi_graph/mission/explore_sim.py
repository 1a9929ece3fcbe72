"""A simulated autonomous exploration: the explorer drives the simulated robot, everything is
recorded.

``run_exploration`` = one bag (same topics as ``muqi simulate`` plus /map, /pf/pose, map -> odom)
and, beside it, the PF map as map_server PGM + YAML and a PNG (``<bag stem>_map.*``). The
explorer only sees the :class:`RobotInterface`; collisions and the ground truth come from the
simulator for the summary.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, cast

from muqi_graph import __version__
from muqi_graph.config import MuqiConfig
from muqi_graph.errors import OutputError
from muqi_graph.frontend.nav.explorer import ExplorationResult, Explorer, ExplorerHooks
from muqi_graph.frontend.nav.recording import ExplorationRecorder
from muqi_graph.frontend.pf.run import map_image, write_pgm
from muqi_graph.hardware.interface import GroundTruthReading, Reading
from muqi_graph.io.atomic import atomic_path
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import World

if TYPE_CHECKING:
    from muqi_graph.frontend.pf.filter import PFResult


@dataclass
class ExploreSummary:
    """What a simulated ``muqi explore`` did: the bag, map files, world, how and when exploring
    ended."""

    bag: str
    map_files: list[str]
    world: str
    seed: int
    strategy: str
    duration_s: float
    explore_end_s: float
    distance_m: float
    collisions: int
    end_reason: str
    returned_home: bool
    home_error_m: float  # ground truth distance of the final pose from the start pose
    goals: int
    goals_blocked: int
    local_minima: int
    watchdog_scan_timeouts: int
    watchdog_proximity_stops: int
    sensor_stops: dict[
        str, int
    ]  # stop episodes while the nodding mount was stalled (frontend/monitor.py)
    known_area_m2: float
    pf_updates: int
    pf_scans_used: int
    pf_scans_skipped: int
    wall_time_s: float
    realtime_factor: float
    messages: dict[str, int] = field(default_factory=dict)
    loop_closures: int = 0  # online loop closures that corrected the PF's path and map

    def to_dict(self) -> dict[str, Any]:
        """The summary as a JSON-ready dict."""
        return asdict(self)


def map_paths(bag: Path) -> dict[str, Path]:
    """Paths of the occupancy map files next to ``bag`` by extension (pgm, yaml, png)."""
    stem = bag.name[: -len(bag.suffix)] if bag.suffix else bag.name
    return {ext: bag.parent / f"{stem}_map.{ext}" for ext in ("pgm", "yaml", "png")}


class _GroundTruthTap(ExplorerHooks):
    """Wraps the recorder's hooks to keep the last ground-truth pose (and optional extra hooks)."""

    def __init__(self, recorder: ExplorationRecorder, extra=None) -> None:
        self.rec = recorder
        self.extra = extra
        self.last_gt: GroundTruthReading | None = None
        self.gt: list[GroundTruthReading] = []

    def reading(self, r: Reading) -> None:
        self.rec.reading(r)
        if isinstance(r, GroundTruthReading):
            self.last_gt = r
            self.gt.append(r)
        if self.extra is not None:
            self.extra.reading(r)

    def command(self, t, v, w):
        self.rec.command(t, v, w)

    def scan_update(self, t, slam):
        self.rec.scan_update(t, slam)
        if self.extra is not None:
            self.extra.scan_update(t, slam)

    def map_update(self, t, slam):
        self.rec.map_update(t, slam)
        if self.extra is not None:
            self.extra.map_update(t, slam)

    def event(self, t, kind, data):
        self.rec.event(t, kind, data)


def write_map_files(paths: dict[str, Path], explorer: Explorer, config: MuqiConfig) -> None:
    """Write the explorer's best particle map as PGM + YAML (map_server) and PNG at ``paths``."""
    cfg = config.pf
    pf = explorer.slam.pf
    # map_image reads only .maps and .best of a PF result
    res = cast("PFResult", SimpleNamespace(maps=pf.maps, best=pf.best()))
    img, ox, oy = map_image(res, cfg)
    try:
        with atomic_path(paths["pgm"]) as tmp:
            write_pgm(tmp, img)
        with atomic_path(paths["yaml"]) as tmp:
            tmp.write_text(
                f"image: {paths['pgm'].name}\nresolution: {cfg.cell}\n"
                f"origin: [{ox:.6f}, {oy:.6f}, 0.0]\nnegate: 0\n"
                f"occupied_thresh: {cfg.occupied_threshold}\nfree_thresh: {cfg.free_threshold}\n"
                "mode: trinary\n",
                encoding="ascii",
            )
        from PIL import Image

        with atomic_path(paths["png"]) as tmp:
            Image.fromarray(img).save(tmp, format="PNG")
    except OSError as exc:
        raise OutputError(
            f"{paths['pgm'].parent}: cannot write the map: {exc.strerror or exc}"
        ) from None


def run_exploration(
    config: MuqiConfig,
    world: World,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[float, float, float], None] | None = None,
    extra_hooks=None,
) -> tuple[ExploreSummary, Explorer, _GroundTruthTap]:
    """Explore ``world`` autonomously and record it to the bag folder ``out``.

    Raises:
        OutputError: ``out`` or one of the map files exists and ``overwrite`` is False.
    """
    out = Path(out)
    paths = map_paths(out)
    if not overwrite:
        for p in paths.values():
            if p.exists():
                raise OutputError(f"{p}: exists already; use --force to overwrite")
    robot = SimulatedRobot(config, world)
    recorder = ExplorationRecorder(config, out, overwrite=overwrite)
    tap = _GroundTruthTap(recorder, extra_hooks)
    max_s = config.nav.time_budget_s + config.nav.return_allowance_s
    explorer = Explorer(config, max_s, tap)
    x0, y0, yaw0 = world.start_pose
    wall0 = time.perf_counter()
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
            "mode": "explore",
            "strategy": config.nav.strategy,
            "config": config.to_dict(),
        },
    )
    try:
        res: ExplorationResult = explorer.run(robot, progress)
    except BaseException as exc:
        recorder.event(robot.now(), "mission_aborted", {"reason": f"{type(exc).__name__}: {exc}"})
        recorder.close()
        raise
    home_err = math.nan
    if tap.last_gt is not None:
        home_err = math.hypot(tap.last_gt.x - x0, tap.last_gt.y - y0)
    recorder.event(
        robot.now(),
        "mission_end",
        {
            "reason": res.end_reason,
            "distance_m": round(robot.distance_travelled, 4),
            "collisions": robot.collisions,
            "returned_home": res.returned_home,
            "known_area_m2": round(res.known_area_m2, 3),
            "loop_closures": res.loop_closures,
        },
    )
    bag = recorder.close()
    write_map_files(paths, explorer, config)
    wall = time.perf_counter() - wall0
    s = explorer.slam
    summary = ExploreSummary(
        bag=str(bag),
        map_files=[str(p) for p in paths.values()],
        world=world.name,
        seed=config.sim.seed,
        strategy=config.nav.strategy,
        duration_s=res.duration_s,
        explore_end_s=res.explore_end_s,
        distance_m=robot.distance_travelled,
        collisions=robot.collisions,
        end_reason=res.end_reason,
        returned_home=res.returned_home,
        home_error_m=home_err,
        goals=res.goals,
        goals_blocked=res.goals_blocked,
        local_minima=res.local_minima,
        watchdog_scan_timeouts=res.watchdog_scan_timeouts,
        watchdog_proximity_stops=res.watchdog_proximity_stops,
        sensor_stops=res.sensor_stops,
        known_area_m2=res.known_area_m2,
        pf_updates=s.updates,
        pf_scans_used=s.scans_used,
        pf_scans_skipped=s.scans_skipped,
        wall_time_s=wall,
        realtime_factor=res.duration_s / wall if wall > 0 else math.inf,
        messages=dict(recorder.counts),
        loop_closures=res.loop_closures,
    )
    return summary, explorer, tap
