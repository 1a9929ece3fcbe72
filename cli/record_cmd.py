"""``muqi record``: a survey mission on the real robot (or on `muqi emulate`), recorded to a bag."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import click

from cli.progress import MissionBar


@click.command()
@click.option(
    "--lidar", "lidar_port", required=True, help="RPLidar serial port (e.g. /dev/rplidar)."
)
@click.option("--base", "base_port", required=True, help="Kobuki serial port (e.g. /dev/kobuki).")
@click.option(
    "--tilt",
    "tilt",
    default="gpio",
    show_default=True,
    help="Stepper: gpio, gpio:STEP,DIR,ENABLE,HOME (BCM pins), mock (simulated mount) or none.",
)
@click.option(
    "--route",
    type=click.Path(path_type=Path),
    default=None,
    help="Route YAML in the start frame (x ahead, y left of the start pose, m).",
)
@click.option(
    "--world",
    "world_name",
    default=None,
    help="Use this built-in world's survey route, re-expressed in the start frame "
    "(for `muqi emulate`).",
)
@click.option("--laps", type=click.IntRange(min=1), default=1, show_default=True)
@click.option(
    "--duration",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Upper bound of the mission, s (default: 300 on a route; with --explore, "
    "nav.time_budget_s + nav.return_allowance_s).",
)
@click.option(
    "--explore",
    is_flag=True,
    help="Explore autonomously (PF SLAM + explorer, as `muqi explore`) "
    "instead of following a route.",
)
@click.option(
    "--strategy",
    type=click.Choice(["frontier", "random"]),
    default=None,
    help="--explore: goal selection (default from config: frontier).",
)
@click.option(
    "--time-budget",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="--explore: exploration time, s, then the robot drives home (default from config).",
)
@click.option(
    "--scan-mode",
    type=click.Choice(["band", "thesis"]),
    default=None,
    help="--explore: PF input "
    "(band = beams of every tilted scan in a height band; thesis = tilt ~0 only).",
)
@click.option(
    "--seed",
    type=int,
    default=None,
    help="--explore: seed of every random choice (default from config).",
)
@click.option(
    "--min-free-mb",
    type=float,
    default=200.0,
    show_default=True,
    help="End the mission cleanly when the bag's disk has less free space than this.",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    required=True,
    help="Bag folder to write (ROS 2, MCAP).",
)
@click.option("--force", is_flag=True, help="Overwrite an existing bag.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_obj
def record(
    obj,
    lidar_port: str,
    base_port: str,
    tilt: str,
    route: Path | None,
    world_name: str | None,
    laps: int,
    duration: float | None,
    explore: bool,
    strategy: str | None,
    time_budget: float | None,
    scan_mode: str | None,
    seed: int | None,
    min_free_mb: float,
    out: Path,
    force: bool,
    as_json: bool,
) -> None:
    """Drive a route on wheel odometry (or, with --explore, explore autonomously and come home) and
    record lidar, tilt, odometry and events to a bag."""
    from cli.main import _load_config
    from muqi_graph.drivers.robot import HardwareRobot
    from muqi_graph.errors import ConfigError
    from muqi_graph.io.route import Waypoint, load_route, to_odom_frame
    from muqi_graph.mission.record import record_mission

    nav: dict = {}
    for key, value in (
        ("strategy", strategy),
        ("time_budget_s", time_budget),
        ("scan_mode", scan_mode),
    ):
        if value is not None:
            nav[key] = value
    if not explore and (nav or seed is not None):
        raise ConfigError("--strategy, --time-budget, --scan-mode and --seed go with --explore")
    if explore and (route is not None or world_name is not None or laps != 1):
        raise ConfigError("--explore chooses its own goals: no --route, --world or --laps with it")
    overrides: dict = {"nav": nav} if nav else {}
    if seed is not None:
        overrides["sim"] = {"seed": seed}
    cfg = _load_config(obj, overrides)
    if explore:
        _explore(cfg, lidar_port, base_port, tilt, duration, min_free_mb, out, force, as_json)
        return
    duration = 300.0 if duration is None else duration
    if route is not None and world_name is not None:
        raise ConfigError("give --route or --world, not both")
    waypoints: list[Waypoint] = []
    if route is not None:
        waypoints = load_route(route)
    elif world_name is not None:
        from muqi_graph.sim.world import builtin_world
        from muqi_graph.sim.worlds import WORLD_NAMES

        if world_name not in WORLD_NAMES:
            raise ConfigError(
                f"--world {world_name}: not a built-in world ({', '.join(WORLD_NAMES)})"
            )
        w = builtin_world(world_name, seed=cfg.world.seed)
        waypoints = to_odom_frame([Waypoint(x, y) for x, y in w.route], w.start_pose)
    waypoints = waypoints * laps
    robot = HardwareRobot(cfg, lidar_port, base_port, tilt)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    bar = MissionBar(duration, "s", as_json)
    try:
        s = record_mission(
            cfg,
            robot,
            waypoints,
            out,
            duration_s=duration,
            overwrite=force,
            min_free_mb=min_free_mb,
            progress=bar.route,
        )
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps(s.to_dict(), indent=2))
        return
    click.echo(f"mission bag       {s.bag}")
    click.echo(f"recorded          {s.duration_s:.1f} s, end: {s.end_reason}")
    click.echo(
        f"route             {s.route_waypoints} waypoints, completed: "
        f"{'yes' if s.route_completed else 'no'}"
    )
    if s.lidar:
        click.echo(
            f"lidar             model 0x{s.lidar['model']:02X}, firmware {s.lidar['firmware']}, "
            f"serial {s.lidar['serial']}"
        )
    _print_hardware_counts(s)


def _print_hardware_counts(s) -> None:  # noqa: ANN001 - RecordSummary or HardwareExploreSummary
    """The driver counters and per-event / per-topic counts both hardware summaries share."""
    click.echo(f"lidar restarts    {s.lidar_restarts}, resyncs {s.lidar_resyncs}")
    click.echo(f"base frames       {s.base_frames}")
    for kind, n in sorted(s.events.items()):
        click.echo(f"  event {kind:22s} {n}")
    for topic, n in sorted(s.messages.items()):
        click.echo(f"  {topic:20s} {n}")


def _explore(
    cfg,
    lidar_port: str,
    base_port: str,
    tilt: str,
    duration: float | None,
    min_free_mb: float,
    out: Path,
    force: bool,
    as_json: bool,
) -> None:
    from muqi_graph.drivers.robot import HardwareRobot
    from muqi_graph.mission.explore_robot import explore_mission

    robot = HardwareRobot(cfg, lidar_port, base_port, tilt)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    total = duration if duration is not None else cfg.nav.time_budget_s + cfg.nav.return_allowance_s
    bar = MissionBar(total, "s", as_json, exploring=True)
    try:
        s = explore_mission(
            cfg,
            robot,
            out,
            overwrite=force,
            min_free_mb=min_free_mb,
            max_duration_s=duration,
            progress=bar.exploring,
        )
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps(s.to_dict(), indent=2))
        return
    click.echo(f"mission bag       {s.bag}")
    click.echo(f"map               {', '.join(Path(p).name for p in s.map_files)}")
    click.echo(
        f"recorded          {s.duration_s:.1f} s (exploring {s.explore_end_s:.1f} s), end: "
        f"{s.end_reason}"
    )
    click.echo(
        f"explored          {s.known_area_m2:.1f} m2 known, {s.goals} goals ({s.goals_blocked} "
        f"blocked), {s.odom_distance_m:.1f} m driven (odometry)"
    )
    x, y, yaw = s.final_pose_map
    click.echo(
        f"home              {'yes' if s.returned_home else 'no'}; "
        f"final PF pose ({x:.3f}, {y:.3f}) m"
    )
    click.echo(
        f"PF                {s.pf_updates} updates, {s.pf_scans_used} scans used, "
        f"{s.pf_scans_skipped} skipped"
    )
    _print_hardware_counts(s)
