"""The ``muqi`` command: parses arguments, calls the package, prints, owns exit codes.

Every expected failure is a :class:`muqi_graph.errors.MuqiError`, printed as one line
``muqi: error: ...`` with the error's exit code (the table is
:class:`muqi_graph.errors.ExitCode`); ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from cli import lean_open3d
from muqi_graph.errors import ExitCode, MuqiError

if TYPE_CHECKING:
    from muqi_graph.solver.pose_graph import RobustKernel


class _Context:
    def __init__(self, debug: bool, config: Path | None) -> None:
        self.debug = debug
        self.config_path = config


def _load_config(ctx: _Context, overrides: dict[str, Any]) -> Any:
    from muqi_graph.config import load_config

    return load_config(ctx.config_path, overrides)


class _LazyGroup(click.Group):
    """A group whose commands in ``lazy`` (name -> "module:attribute") are imported when first
    asked for: their modules' imports (the survey's, the recorder's) were a tenth of a short
    command's start-up, and a command needs only its own."""

    def __init__(self, *args: Any, lazy: dict[str, str] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy and cmd_name not in self.commands:
            import importlib

            module, attribute = self.lazy[cmd_name].split(":")
            self.add_command(getattr(importlib.import_module(module), attribute), cmd_name)
        return super().get_command(ctx, cmd_name)


@click.group(
    cls=_LazyGroup,
    context_settings={"help_option_names": ["-h", "--help"]},
    lazy={
        name: f"cli.{module}:{name}"
        for name, module in (
            ("slam2d", "slam2d_cmd"),
            ("batch", "batch_cmd"),
            ("survey", "survey_cmd"),
            ("export", "export_cmd"),
            ("report", "report_cmd"),
            ("emulate", "emulate_cmd"),
            ("record", "record_cmd"),
            ("explore", "explore_cmd"),
            ("calibrate", "calibrate_cmd"),
        )
    },
)
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
@click.option(
    "--config",
    "config_path",
    type=click.Path(path_type=Path),
    default=None,
    help="YAML file with settings (see `muqi config dump`).",
)
@click.version_option(package_name="muqi_graph")
@click.pass_context
def cli(ctx: click.Context, debug: bool, config_path: Path | None) -> None:
    """muqi_graph: simulate or record a survey mission, then turn it into a 3D map."""
    ctx.obj = _Context(debug, config_path)


# -- config -----------------------------------------------------------------------------------
@cli.group()
def config() -> None:
    """Inspect the configuration."""


@config.command("dump")
@click.pass_obj
def config_dump(obj: _Context) -> None:
    """Print the resolved configuration (defaults, updated by --config) as YAML."""
    click.echo(_load_config(obj, {}).to_yaml(), nl=False)


# -- worlds -----------------------------------------------------------------------------------
@cli.group()
def world() -> None:
    """Built-in worlds (the ramp's floor is not flat): list them, export their ground-truth
    meshes."""


@world.command("list")
def world_list() -> None:
    """List the built-in worlds with their sizes."""
    from muqi_graph.sim.worlds import WORLD_NAMES, build_world

    for name in WORLD_NAMES:
        w = build_world(name)
        lo, hi = w.vertices.min(axis=0), w.vertices.max(axis=0)
        size = " x ".join(f"{v:.2f}" for v in hi - lo)
        click.echo(
            f"{name:9s} {size} m  {len(w.triangles):7d} triangles  route {len(w.route)} waypoints"
        )


@world.command("export")
@click.argument("name")
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    required=True,
    help="Mesh file (.ply, .obj, .stl, .glb).",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--force", is_flag=True, help="Overwrite an existing file.")
def world_export(name: str, out: Path, seed: int, force: bool) -> None:
    """Write the ground-truth mesh of built-in world NAME."""
    from muqi_graph.errors import OutputError
    from muqi_graph.io.atomic import atomic_path
    from muqi_graph.sim.world import builtin_world

    if out.exists() and not force:
        raise OutputError(f"{out}: exists already; use --force to overwrite")
    w = builtin_world(name, seed=seed)
    with atomic_path(out) as tmp:
        w.save(tmp)
    click.echo(f"wrote {out} ({len(w.triangles)} triangles)")


# -- simulate ---------------------------------------------------------------------------------
def _simulate(
    obj: _Context,
    world_name: str,
    units: str,
    route: Path | None,
    duration: float | None,
    seed: int | None,
    out: Path,
    force: bool,
    ideal: bool,
    start: tuple[float, float, float] | None,
    quiet: bool = False,
    laps: int = 1,
) -> Any:
    from muqi_graph.config import noise_free
    from muqi_graph.io.route import load_route
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world

    overrides: dict[str, Any] = {"world": {"name": world_name, "units": units}}
    if duration is not None:
        overrides["sim"] = {"duration_s": duration}
    if seed is not None:
        overrides.setdefault("sim", {})["seed"] = seed
    if start is not None:
        overrides["world"]["start_pose"] = list(start)
    cfg = _load_config(obj, overrides)
    if ideal:
        cfg = noise_free(cfg)
    if out.exists() and not force:
        from muqi_graph.errors import OutputError

        raise OutputError(f"{out}: exists already; use --force to overwrite")
    sp = cfg.world.start_pose
    world_obj = load_world(
        cfg.world.name,
        units=cfg.world.units,
        seed=cfg.world.seed,
        start_pose=None if sp is None else (sp[0], sp[1], math.radians(sp[2])),
        memory_budget_mb=cfg.limits.memory_budget_mb,
    )
    from muqi_graph.io.route import Waypoint

    waypoints = (
        load_route(route) if route is not None else [Waypoint(x, y) for x, y in world_obj.route]
    )
    waypoints = waypoints * laps
    if not waypoints:
        click.echo(
            f"note: {world_obj.name} has no default route; the robot stands still for "
            f"{cfg.sim.duration_s:g} s",
            err=True,
        )
    from cli.progress import MissionBar

    bar = MissionBar(cfg.sim.duration_s, "sim s", quiet)
    try:
        summary = run_mission(cfg, world_obj, waypoints, out, overwrite=force, progress=bar.route)
    finally:
        bar.close()
    return summary


def _print_summary(summary: Any) -> None:
    s = summary
    click.echo(f"mission bag       {s.bag}")
    click.echo(f"world, seed       {s.world}, {s.seed}")
    click.echo(
        f"simulated         {s.duration_s:.1f} s, {s.distance_m:.2f} m driven, end: {s.end_reason}"
    )
    click.echo(
        f"route             {s.route_waypoints} waypoints, completed: "
        f"{'yes' if s.route_completed else 'no'}"
    )
    click.echo(f"collisions        {s.collisions}")
    if s.safety_stops or s.recoveries:
        parts = [f"{n} stop(s): {why}" for why, n in s.safety_stops.items()] + [
            f"{n} x {what}" for what, n in s.recoveries.items()
        ]
        click.echo(f"sensor faults     {'; '.join(parts)}")
    click.echo(f"odometry drift    {s.final_odom_error_m:.3f} m at the end (against ground truth)")
    click.echo(
        f"speed             {s.realtime_factor:.1f} x real time ({s.wall_time_s:.2f} s wall)"
    )
    click.echo(f"bag size          {s.bag_bytes / 1e6:.2f} MB, {sum(s.messages.values())} messages")
    for topic, n in sorted(s.messages.items()):
        click.echo(f"  {topic:20s} {n}")


_world_opt = click.option(
    "--world",
    "world_name",
    default="basement",
    show_default=True,
    help="Built-in world (box, corridor, basement, mine, ramp), a mesh file (PLY, OBJ, STL, "
    "GLB/GLTF, OFF, COLLADA DAE) or a YAML of tiles.",
)


@cli.command()
@_world_opt
@click.option(
    "--units",
    type=click.Choice(["auto", "m", "cm", "mm"]),
    default="auto",
    show_default=True,
    help="Units of a mesh file: auto takes the unit a COLLADA file states (else metres); "
    "m, cm or mm override it.",
)
@click.option(
    "--route",
    type=click.Path(path_type=Path),
    default=None,
    help="Route YAML (default: the world's survey route).",
)
@click.option(
    "--duration",
    type=float,
    default=None,
    help="Upper bound of simulated time, s (default from config: 300).",
)
@click.option(
    "--seed", type=int, default=None, help="Seed of every random choice (default from config: 0)."
)
@click.option(
    "--start",
    type=(float, float, float),
    default=None,
    help="Start pose X Y YAW_DEG (default: the world's).",
)
@click.option(
    "--laps",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Drive the route this many times.",
)
@click.option("--ideal", is_flag=True, help="Switch off every sensor and odometry error.")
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
def simulate(
    obj: _Context,
    world_name: str,
    units: str,
    route: Path | None,
    duration: float | None,
    seed: int | None,
    start: tuple[float, float, float] | None,
    laps: int,
    ideal: bool,
    out: Path,
    force: bool,
    as_json: bool,
) -> None:
    """Simulate a survey mission of the muqi robot and record it as a ROS 2 bag."""
    summary = _simulate(
        obj,
        world_name,
        units,
        route,
        duration,
        seed,
        out,
        force,
        ideal,
        start,
        quiet=as_json,
        laps=laps,
    )
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))
    else:
        _print_summary(summary)


# -- offline processing, shared by process, bag info and demo --------------------------------
def _topic_or_none(topic: str) -> str | None:
    """A topic option's value: 'none' (any case) means no such topic."""
    return None if topic.lower() == "none" else topic


def _ingest_overrides(
    scan_topic: str | None,
    tilt_topic: str | None,
    tilt_joint: str | None,
    tilt_units: str | None,
    odom_topic: str | None,
    imu_topic: str | None = None,
) -> dict[str, Any]:
    ing: dict[str, Any] = {}
    if imu_topic:
        ing["imu_topic"] = _topic_or_none(imu_topic)
    if scan_topic:
        ing["scan_topic"] = scan_topic
    if tilt_topic:
        ing["tilt_topic"] = _topic_or_none(tilt_topic)
    if tilt_joint:
        ing["tilt_joint"] = tilt_joint
    if tilt_units:
        ing["tilt_units"] = tilt_units
    if odom_topic:
        ing["odom_topic"] = _topic_or_none(odom_topic)
    return {"ingest": ing} if ing else {}


def _run_process(
    obj: _Context,
    bag_path: Path,
    out: Path,
    force: bool,
    overrides: dict[str, Any],
    quiet: bool,
    reconstruct: bool = True,
    control: Path | None = None,
) -> dict[str, Any]:
    from muqi_graph.backend.pipeline import optimized_odometry, peak_memory_mb, process_mission
    from muqi_graph.report.run_folder import check_output, write_run

    cfg = _load_config(obj, overrides)
    check_output(out, force)
    stations = None
    if control is not None:
        from muqi_graph.backend.georeference import read_control_stations, require_enough

        stations = read_control_stations(control)
        require_enough(
            len(stations.names), stations.source, "station"
        )  # before minutes of back end; the rest after
    from cli.progress import StageBars

    bars = StageBars(quiet)
    recon = None
    try:
        result = process_mission(str(bag_path), cfg, progress=bars, control=stations)
        if reconstruct:
            from muqi_graph.backend.sweeps import placement_tilt
            from muqi_graph.recon.pipeline import reconstruct_scans

            m = result.mission
            tilt_t, tilt, _ = placement_tilt(m, cfg.sweeps)  # as the sweeps were placed
            recon = reconstruct_scans(
                m.scans,
                optimized_odometry(result),
                tilt_t,
                tilt,
                result.T_base_motor,
                result.laser_offset,
                cfg.recon,
                progress=bars,
            )
            result.timings["recon"] = float(sum(recon.timings.values()))
            result.peak_memory_mb["recon"] = peak_memory_mb()
    finally:
        bars.close()
    return write_run(result, cfg, out, overwrite=force, recon=recon)


def _motion_source(metrics: dict[str, Any], wheels: str, lidar: str, standing: str) -> str:
    """Which of the three words names where a run's motion came from (metrics.json)."""
    if metrics.get("wheel_odometry", True):
        return wheels
    return standing if metrics.get("standing") else lidar


def _print_process_summary(out: Path, metrics: dict[str, Any]) -> None:
    click.echo(f"run folder        {out}")
    click.echo(
        f"mission           {metrics['duration_s']:.1f} s, {metrics['scans']} scans, "
        + _motion_source(
            metrics,
            f"{metrics['path_length_m']:.1f} m by odometry",
            f"{metrics['path_length_m']:.1f} m by the lidar's own motion",
            "standing",
        )
    )
    click.echo(
        f"sweeps            {metrics['sweeps']} ({metrics['sweep_mode']}), "
        f"{metrics['sweeps_skipped']} skipped; "
        f"extrinsics from {metrics['extrinsics']}"
    )
    for note in metrics["ingest_notes"]:
        click.echo(f"note              {note}")
    for what, n in metrics["ingest_skipped"].items():
        click.echo(f"skipped           {n} x {what}")
    click.echo(
        f"loop closures     {metrics['loops_accepted']} accepted of {metrics['loop_candidates']} "
        "candidates"
    )
    if metrics.get("near_pairs"):
        click.echo(
            f"near edges        {metrics['near_edges']} accepted of {metrics['near_pairs']} pairs "
            "(x, y, heading)"
        )
    if metrics.get("loops_rejected"):
        click.echo(
            "loops refused     "
            + ", ".join(f"{n} x {why}" for why, n in metrics["loops_rejected"].items())
        )
    click.echo(
        f"graph error       {metrics['graph_error_initial']:.3g} -> "
        f"{metrics['graph_error_final']:.3g}"
    )
    if metrics.get("control"):
        c = metrics["control"]
        click.echo(
            f"survey control    {c['stations']} stations, grid frame; residuals "
            + ", ".join(f"{k} {100 * v:.1f} cm" for k, v in c["residuals_m"].items())
        )
    click.echo(
        "time              " + ", ".join(f"{k} {v:.2f} s" for k, v in metrics["timings_s"].items())
    )
    if "recon" in metrics:
        r = metrics["recon"]
        click.echo(
            f"reconstruction    {r['points']} cloud points, {r['mesh_triangles']} mesh triangles "
            f"({r['frame']} frame); "
            + ", ".join(f"{k} {v:.1f} s" for k, v in r["timings_s"].items())
        )
    acc = metrics["accuracy"]
    if isinstance(acc, str):
        click.echo(f"accuracy          {acc}")
        return
    first = _motion_source(metrics, "wheel_odometry", "lidar motion", "standing")
    click.echo(
        "sweep ATE (RMSE)  "
        + ", ".join(
            f"{label} {acc[f'sweep_ate_{name}']['rmse'] * 100:.1f} cm"
            for name, label in (
                ("wheel_odometry", first),
                ("kiss_icp", "kiss_icp"),
                ("optimized", "optimized"),
            )
        )
    )
    click.echo(
        f"trajectory ATE    {acc['scan_ate_optimized']['rmse'] * 100:.2f} cm RMSE per scan "
        f"({acc['scan_ate_percent_of_path']:.3f} % of {acc['ground_truth_path_length_m']:.1f} m); "
        f"loops true {acc['loops_true']}, false {acc['loops_false']}"
    )


_mapping_opts = [
    click.option("--scan-topic", default=None, help="LaserScan topic (default /scan)."),
    click.option(
        "--tilt-topic",
        default=None,
        help="Tilt topic: JointState, Float32/64 or Int32; 'none' for 2D.",
    ),
    click.option(
        "--tilt-joint",
        default=None,
        help="Joint name in a JointState tilt topic (default tilt_joint).",
    ),
    click.option(
        "--tilt-units",
        type=click.Choice(["rad", "deg"]),
        default=None,
        help="Units of a Float tilt topic.",
    ),
    click.option(
        "--odom-topic",
        default=None,
        help="Odometry topic, /tf (odom -> base_link), or 'none' (no wheel odometry).",
    ),
    click.option(
        "--imu-topic",
        default=None,
        help="sensor_msgs/Imu topic (default: the bag's only one), or 'none'.",
    ),
]


def _with_mapping(f: Any) -> Any:
    for opt in reversed(_mapping_opts):
        f = opt(f)
    return f


# -- bag --------------------------------------------------------------------------------------
@cli.group()
def bag() -> None:
    """Inspect, repair and filter mission bags."""


def _print_bag_info(info: Any) -> None:
    click.echo(f"bag        {info.path}")
    click.echo(f"duration   {info.duration_s:.2f} s, {info.message_count} messages")
    if info.events:
        click.echo("mission    " + ", ".join(f"{k}: {v}" for k, v in info.events.items()))
    click.echo(
        f"{'topic':22s} {'type':28s} {'count':>7s} {'rate Hz':>8s} {'max gap s':>9s} {'gaps':>5s}"
    )
    for t in info.topics:
        click.echo(
            f"{t.topic:22s} {t.msgtype:28s} {t.count:7d} {t.rate_hz:8.2f} {t.max_gap_s:9.3f} "
            f"{t.gaps:5d}"
        )
    m = info.mapping
    click.echo(
        "mapping    " + f"scan={m.scan}  tilt={m.tilt} [{m.tilt_kind}]  odometry={m.odometry}  "
        f"tf_static={'yes' if m.tf_static else 'no'}  ground_truth={m.ground_truth}  mode={m.mode}"
    )
    for p in info.problems:
        click.echo(f"warning    {p}")
    prop = info.proposal
    chosen = {
        "scan": prop.scan_topic,
        "tilt": prop.tilt_topic,
        "odometry": prop.odom_topic,
        "imu": prop.imu_topic,
    }
    click.echo("candidates (* = proposed)")
    for role, cands in info.candidates.items():
        if not cands:
            click.echo(f"  {role:9s}   (none)")
        for c in cands:
            mark = "*" if c.topic == chosen.get(role) else " "
            click.echo(f"  {role:9s} {mark} {c.topic:20s} {c.rate_hz:7.2f} Hz  {c.detail}")
    click.echo(f"proposal   {prop.command or '(none: the bag cannot be processed)'}")
    for note in prop.notes:
        click.echo(f"note       {note}")
    click.echo(f"verdict    {info.verdict}")


@bag.command("info")
@click.argument("bag_path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
@_with_mapping
@click.pass_obj
def bag_info_cmd(
    obj: _Context,
    bag_path: Path,
    as_json: bool,
    scan_topic: str | None,
    tilt_topic: str | None,
    tilt_joint: str | None,
    tilt_units: str | None,
    odom_topic: str | None,
    imu_topic: str | None,
) -> None:
    """Topics, rates, gaps of BAG, the topic mapping `muqi process` would use, candidates for
    each role, the proposed command line (`muqi process`, or `muqi slam2d` for a planar lidar), and
    a verdict."""
    from muqi_graph.backend.bag_info import bag_info

    cfg = _load_config(
        obj,
        _ingest_overrides(scan_topic, tilt_topic, tilt_joint, tilt_units, odom_topic, imu_topic),
    )
    info = bag_info(bag_path, cfg.ingest)
    if as_json:
        click.echo(json.dumps(info.to_dict(), indent=2))
    else:
        _print_bag_info(info)
    if info.verdict.startswith("NOT READY"):
        sys.exit(ExitCode.BAG_NOT_READY)


@bag.command("repair")
@click.argument("partial", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Repaired bag folder (default: PARTIAL without '.partial', or PARTIAL + '-repaired').",
)
@click.option("--force", is_flag=True, help="Overwrite an existing output.")
def bag_repair_cmd(partial: Path, out: Path | None, force: bool) -> None:
    """Recover the complete part of an unfinished recording (a killed recorder)."""
    from muqi_graph.io.bag import PARTIAL_SUFFIX
    from muqi_graph.io.bag_repair import repair_bag

    if out is None:
        name = partial.name
        out = partial.with_name(
            name[: -len(PARTIAL_SUFFIX)] if name.endswith(PARTIAL_SUFFIX) else name + "-repaired"
        )
    report = repair_bag(partial, out, overwrite=force)
    click.echo(
        f"repaired {report.source} -> {report.out}: {report.messages} messages on {report.topics} "
        f"topics, {report.span_s:.2f} s ({report.stopped_because})"
    )


@bag.command("filter")
@click.argument("bag_path", type=click.Path(path_type=Path))
@click.option(
    "-o", "--out", type=click.Path(path_type=Path), required=True, help="Bag folder to write."
)
@click.option(
    "--drop",
    default=None,
    metavar="TOPICS",
    help="Topics to leave out, comma separated: /odom,/tf.",
)
@click.option(
    "--delay",
    "delays",
    multiple=True,
    metavar="TOPIC:SECONDS",
    help="Shift TOPIC's header stamps and log times by SECONDS (repeatable).",
)
@click.option(
    "--tilt-as-int32",
    default=None,
    metavar="TOPIC",
    help="Re-publish a JointState tilt (tilt_joint, rad) as std_msgs/Int32 whole degrees.",
)
@click.option(
    "--tilt-zero-deg",
    type=float,
    default=None,
    help="Degrees the Int32 reads when level (default 90, as a hobby servo).",
)
@click.option(
    "--tilt-rate",
    type=float,
    default=None,
    metavar="HZ",
    help="Keep one Int32 tilt sample per 1/HZ s (default: every message).",
)
@click.option(
    "--tilt-topic-out", default=None, metavar="NAME", help="Int32 topic name (default: the same)."
)
@click.option(
    "--zero-time-increment",
    "zero_ti",
    multiple=True,
    metavar="TOPIC",
    help="Set LaserScan.time_increment to 0 on TOPIC (repeatable).",
)
@click.option("--force", is_flag=True, help="Overwrite an existing output.")
def bag_filter_cmd(
    bag_path: Path,
    out: Path,
    drop: str | None,
    delays: tuple[str, ...],
    tilt_as_int32: str | None,
    tilt_zero_deg: float | None,
    tilt_rate: float | None,
    tilt_topic_out: str | None,
    zero_ti: tuple[str, ...],
    force: bool,
) -> None:
    """Write BAG as another rig would have recorded it: topics dropped, delayed, tilt as Int32
    degrees, no per-beam timing. The input is not modified; the output is ROS 2 (MCAP)."""
    from muqi_graph.io.bag_filter import filter_bag, filter_spec, parse_topics

    spec = filter_spec(
        drop=parse_topics(drop),
        delays=delays,
        tilt_as_int32=tilt_as_int32,
        tilt_zero_deg=tilt_zero_deg,
        tilt_rate_hz=tilt_rate,
        tilt_topic_out=tilt_topic_out,
        zero_time_increment=[t for z in zero_ti for t in parse_topics(z)],
    )
    report = filter_bag(bag_path, out, spec, overwrite=force)
    click.echo(
        f"filtered {report.source} -> {report.out}: {report.messages_out} of {report.messages_in} "
        f"messages on {len(report.topics)} topics"
    )
    for line in report.changes:
        click.echo(f"  {line}")
    if report.tilt_range_deg is not None:
        lo, hi = report.tilt_range_deg
        click.echo(f"  tilt values written: {lo} .. {hi} deg")
    for what, n in report.skipped.items():
        click.echo(f"  skipped {n} x {what}")


# -- process ----------------------------------------------------------------------------------
@cli.command()
@click.argument("bag_path", type=click.Path(path_type=Path))
@click.option(
    "-o", "--out", type=click.Path(path_type=Path), required=True, help="Run folder to create."
)
@click.option("--force", is_flag=True, help="Replace an existing run folder.")
@click.option("--json", "as_json", is_flag=True, help="Print metrics.json instead of the summary.")
@click.option("--no-recon", is_flag=True, help="Trajectory only: skip the cloud and mesh.")
@click.option(
    "--control",
    type=click.Path(path_type=Path),
    default=None,
    help="Survey stations (CSV: name,stamp,grid_x,grid_y,grid_z): adjust the pose graph to them "
    "and write everything in grid coordinates.",
)
@_with_mapping
@click.pass_obj
def process(
    obj: _Context,
    bag_path: Path,
    out: Path,
    force: bool,
    as_json: bool,
    no_recon: bool,
    control: Path | None,
    scan_topic: str | None,
    tilt_topic: str | None,
    tilt_joint: str | None,
    tilt_units: str | None,
    odom_topic: str | None,
    imu_topic: str | None,
) -> None:
    """Turn a mission bag into an optimised 3D trajectory, a cleaned cloud and a mesh in run
    folder OUT."""
    metrics = _run_process(
        obj,
        bag_path,
        out,
        force,
        _ingest_overrides(scan_topic, tilt_topic, tilt_joint, tilt_units, odom_topic, imu_topic),
        as_json,
        reconstruct=not no_recon,
        control=control,
    )
    if as_json:
        click.echo(json.dumps(metrics, indent=2, default=float))
    else:
        _print_process_summary(out, metrics)


# -- graph ------------------------------------------------------------------------------------
@cli.group()
def graph() -> None:
    """Pose graphs."""


@graph.command("optimize")
@click.argument("g2o_file", type=click.Path(path_type=Path))
@click.option(
    "-o", "--out", type=click.Path(path_type=Path), required=True, help="Optimised graph (g2o)."
)
@click.option(
    "--robust",
    type=click.Choice(["none", "huber", "cauchy"]),
    default="none",
    show_default=True,
    help="Robust kernel on every edge (g2o files do not mark loop closures).",
)
@click.option("--iterations", type=click.IntRange(min=1), default=100, show_default=True)
@click.option("--force", is_flag=True, help="Overwrite an existing output.")
def graph_optimize(
    g2o_file: Path, out: Path, robust: RobustKernel, iterations: int, force: bool
) -> None:
    """Optimise a 2D or 3D g2o pose graph with GTSAM (Levenberg-Marquardt) and write it as g2o."""
    import time
    from dataclasses import replace

    from muqi_graph.errors import OutputError
    from muqi_graph.io.g2o import read_g2o, write_g2o
    from muqi_graph.solver.pose_graph import optimize_graph

    if out.exists() and not force:
        raise OutputError(f"{out}: exists already; use --force to overwrite")
    g = read_g2o(g2o_file)
    t0 = time.perf_counter()
    res = optimize_graph(g, robust_kernel=robust, loop_kernel_only=False, max_iterations=iterations)
    dt = time.perf_counter() - t0
    write_g2o(replace(g, poses=res.poses), out, overwrite=force)
    click.echo(
        f"{g2o_file}: {g.kind}, {len(g.poses)} poses, {len(g.edges)} edges; "
        f"error {res.initial_error:.6g} -> {res.final_error:.6g} in {res.iterations} iterations "
        f"({'converged' if res.converged else 'not converged'}, "
        f"{dt:.2f} s); wrote {out}"
    )


# -- demo -------------------------------------------------------------------------------------
DEMO_LAP_BOUND_S = 1800.0
"""Upper bound of the demo's one-lap mission, s (well above the basement lap: docs/commands.md)."""


@cli.command()
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=Path("runs/demo"),
    show_default=True,
    help="Folder for the demo's outputs (replaced if it exists).",
)
@_world_opt
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--duration",
    type=float,
    default=None,
    help="Mission length, s, driving the route over and over (default: one lap of the route).",
)
@click.pass_obj
def demo(obj: _Context, out: Path, world_name: str, seed: int, duration: float | None) -> None:
    """The main job on the embedded default: simulate one survey lap of the basement at the
    survey speed, check the bag, and process it into an optimised trajectory, a cloud, a mesh and
    a report."""
    from muqi_graph.backend.bag_info import bag_info

    bag_path = out / "mission"
    run_path = out / "run"
    one_lap = (
        duration is None
    )  # the lap ends the mission; the bound only stops a robot that never gets there
    summary = _simulate(
        obj,
        world_name,
        "m",
        None,
        DEMO_LAP_BOUND_S if one_lap else duration,
        seed,
        bag_path,
        True,
        False,
        None,
        laps=1 if one_lap else 10,
    )
    _print_summary(summary)
    click.echo("")
    _print_bag_info(bag_info(bag_path))
    click.echo("")
    metrics = _run_process(obj, bag_path, run_path, True, {}, False)
    _print_process_summary(run_path, metrics)
    click.echo("")
    click.echo(f"mission bag: {bag_path}")
    click.echo(
        f"run folder:  {run_path}  (trajectory_tum.txt, poses_kitti.txt, graph.g2o, loops.csv, "
        "metrics.json)"
    )
    click.echo(f"cloud:       {run_path / 'cloud.ply'}")
    click.echo(f"mesh:        {run_path / 'mesh.ply'}")
    from muqi_graph.report.html import build_report

    click.echo(f"report:      {build_report(run_path, bag_path)[0]}")


# -- commands that live in their own modules ---------------------------------------------------
@cli.group()
def evaluate() -> None:
    """Accuracy against references."""


def _register_commands() -> None:
    """The ``evaluate`` subcommands (the top-level ones in their modules load on first use,
    ``_LazyGroup``)."""
    from cli.evaluate_cmd import evaluate_explore, evaluate_map, evaluate_pf, evaluate_run, traj
    from cli.relations_cmd import relations

    evaluate.add_command(relations)
    for cmd in (traj, evaluate_map, evaluate_run, evaluate_pf, evaluate_explore):
        evaluate.add_command(cmd)


_register_commands()


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the CLI, turning MuqiError into one line and an exit code."""
    lean_open3d.install()
    debug = "--debug" in (argv if argv is not None else sys.argv[1:])
    try:
        cli.main(args=argv, prog_name="muqi", standalone_mode=False)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.Abort:
        click.echo("muqi: aborted", err=True)
        sys.exit(ExitCode.INTERRUPTED)
    except MuqiError as exc:
        if debug:
            raise
        click.echo(f"muqi: error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("muqi: interrupted", err=True)
        sys.exit(ExitCode.INTERRUPTED)
    except Exception as exc:  # a bug, not bad input: still one line unless --debug
        if debug:
            raise
        first = str(exc).splitlines()[0] if str(exc) else ""
        click.echo(
            f"muqi: internal error: {type(exc).__name__}: {first} (run with --debug for the "
            "traceback)",
            err=True,
        )
        sys.exit(ExitCode.INTERNAL)


if __name__ == "__main__":
    main()
