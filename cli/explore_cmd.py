"""``muqi explore``: autonomous exploration of a simulated world, recorded as a mission bag.

Register in ``cli/main.py`` with ``cli.add_command(explore)``
(``from cli.explore_cmd import explore``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import click


@click.command("explore")
@click.option(
    "--world",
    "world_name",
    default="basement",
    show_default=True,
    help="Built-in world (box, corridor, basement, mine, ramp), a mesh file (PLY, OBJ, STL, "
    "GLB/GLTF, OFF, COLLADA DAE) or a YAML of tiles.",
)
@click.option(
    "--units",
    type=click.Choice(["auto", "m", "cm", "mm"]),
    default="auto",
    show_default=True,
    help="Units of a mesh file: auto takes the unit a COLLADA file states (else metres); "
    "m, cm or mm override it.",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    required=True,
    help="Bag folder to write (ROS 2, MCAP).",
)
@click.option(
    "--strategy",
    type=click.Choice(["frontier", "random"]),
    default=None,
    help="Goal selection (default from config: frontier); random = the thesis' random goals.",
)
@click.option(
    "--time-budget",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Exploration time, simulated s, then the robot drives home (default from config: 3000; it "
    "ends earlier when no reachable frontier is left).",
)
@click.option(
    "--scan-mode",
    type=click.Choice(["band", "thesis"]),
    default=None,
    help="PF input: band = beams of every tilted scan in a height band; "
    "thesis = only scans at tilt ~0.",
)
@click.option(
    "--seed", type=int, default=None, help="Seed of every random choice (default from config: 0)."
)
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Live plot: write the PF map, path and robot as PNG frames into this folder.",
)
@click.option(
    "--plot-window", is_flag=True, help="Live plot in a matplotlib window (needs a display)."
)
@click.option(
    "--plot-period",
    type=click.FloatRange(min=0, min_open=True),
    default=5.0,
    show_default=True,
    help="Simulated s between two live-plot frames.",
)
@click.option("--force", is_flag=True, help="Overwrite an existing bag and map.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def explore(
    world_name: str,
    units: str,
    out: Path,
    strategy: str | None,
    time_budget: float | None,
    scan_mode: str | None,
    seed: int | None,
    plot_dir: Path | None,
    plot_window: bool,
    plot_period: float,
    force: bool,
    quiet: bool,
    as_json: bool,
) -> None:
    """Explore a world autonomously (PF SLAM + frontier explorer + potential field), come home,
    record it.

    Writes the bag OUT (same topics as `muqi simulate`, plus /map, /pf/pose and map -> odom on /tf)
    and the PF map beside it as OUT-stem_map.pgm + .yaml (map_server) and .png.
    """
    from cli.progress import MissionBar
    from muqi_graph.config import load_config
    from muqi_graph.errors import OutputError
    from muqi_graph.mission.explore_sim import run_exploration
    from muqi_graph.sim.world import load_world

    overrides: dict = {"world": {"name": world_name, "units": units}, "nav": {}}
    if strategy is not None:
        overrides["nav"]["strategy"] = strategy
    if time_budget is not None:
        overrides["nav"]["time_budget_s"] = time_budget
    if scan_mode is not None:
        overrides["nav"]["scan_mode"] = scan_mode
    if seed is not None:
        overrides["sim"] = {"seed": seed}
    ctx_obj = click.get_current_context().find_root().obj
    cfg = load_config(getattr(ctx_obj, "config_path", None), overrides)
    if out.exists() and not force:
        raise OutputError(f"{out}: exists already; use --force to overwrite")
    sp = cfg.world.start_pose
    world = load_world(
        cfg.world.name,
        units=cfg.world.units,
        seed=cfg.world.seed,
        start_pose=None if sp is None else (sp[0], sp[1], math.radians(sp[2])),
    )
    total = cfg.nav.time_budget_s + cfg.nav.return_allowance_s
    bar = MissionBar(total, "sim s", quiet or as_json, exploring=True)

    plot = None
    if plot_dir is not None or plot_window:
        import os

        from muqi_graph.errors import ConfigError
        from muqi_graph.frontend.nav.live_plot import LivePlot

        if plot_window and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ConfigError(
                "--plot-window: no display (DISPLAY is not set); use --plot DIR for PNG frames"
            )
        plot = LivePlot(plot_dir, window=plot_window, period_s=plot_period)
    try:
        summary, _, _ = run_exploration(
            cfg, world, out, overwrite=force, progress=bar.exploring, extra_hooks=plot
        )
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))
        return
    s = summary
    click.echo(f"mission bag       {s.bag}")
    click.echo(f"map               {', '.join(Path(p).name for p in s.map_files)}")
    click.echo(f"world, seed       {s.world}, {s.seed}; strategy {s.strategy}")
    click.echo(
        f"simulated         {s.duration_s:.1f} s (exploring until {s.explore_end_s:.1f} s), "
        f"{s.distance_m:.2f} m driven"
    )
    click.echo(
        f"end               {s.end_reason}; home: {'yes' if s.returned_home else 'no'} "
        f"({s.home_error_m:.3f} m from the start, ground truth)"
    )
    click.echo(f"collisions        {s.collisions}")
    click.echo(
        f"mapped            {s.known_area_m2:.1f} m2; goals {s.goals} ({s.goals_blocked} blocked), "
        f"local minima escaped {s.local_minima}"
    )
    from muqi_graph.frontend.monitor import TILT_STALLED

    stalls = s.sensor_stops.get(TILT_STALLED, 0)
    click.echo(
        f"watchdog          {s.watchdog_proximity_stops} proximity stops, "
        f"{s.watchdog_scan_timeouts} scan timeouts, "
        f"{stalls} stops for a stalled nodding mount"
    )
    click.echo(
        f"PF                {s.pf_updates} updates, {s.pf_scans_used} scans used, "
        f"{s.pf_scans_skipped} skipped, "
        f"{s.loop_closures} loop closures"
    )
    click.echo(
        f"speed             {s.realtime_factor:.1f} x real time ({s.wall_time_s:.1f} s wall)"
    )
    if plot is not None and plot.folder is not None:
        click.echo(f"live plot         {len(plot.frames)} frames in {plot.folder}")
