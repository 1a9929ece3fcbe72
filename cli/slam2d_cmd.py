"""``muqi slam2d LOG -o OUT``: 2D particle-filter SLAM of a CARMEN log or a ROS bag's LaserScan.

Errors are raised as :class:`muqi_graph.errors.MuqiError` subclasses; ``cli.main`` prints them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import click


@click.command("slam2d")
@click.argument("log", type=click.Path(path_type=Path))
@click.option("-o", "--out", type=click.Path(path_type=Path), required=True, help="Output folder.")
@click.option(
    "--scan-topic",
    default="/scan",
    show_default=True,
    help="A bag's sensor_msgs/LaserScan topic (CARMEN logs: ignored).",
)
@click.option(
    "--odom-topic",
    default="/odom",
    show_default=True,
    help="A bag's nav_msgs/Odometry topic, or /tf for its odom -> base transforms.",
)
@click.option(
    "--backend",
    type=click.Choice(["pf", "graph"]),
    default="pf",
    show_default=True,
    help="pf: the particle filter's trajectory; graph: then a pose graph with loop closures "
    "found by correlative matching, optimised with GTSAM (post-processing).",
)
@click.option(
    "--particles",
    type=click.IntRange(1, 10000),
    default=None,
    help="Number of particles (default 60, pf.particles).",
)
@click.option(
    "--seed", type=int, default=None, help="Random seed (default 0); same seed, same outputs."
)
@click.option("--force", is_flag=True, help="Overwrite outputs in OUT.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def slam2d(
    log: Path,
    out: Path,
    scan_topic: str,
    odom_topic: str,
    backend: Literal["pf", "graph"],
    particles: int | None,
    seed: int | None,
    force: bool,
    quiet: bool,
    as_json: bool,
) -> None:
    """Map a 2D laser log with a Rao-Blackwellized particle filter.

    LOG is a CARMEN log (FLASER / ROBOTLASER1 / ODOM) or a bag (ROS 1 .bag, ROS 2 folder or
    .mcap) with a LaserScan topic, odometry and, where present, the laser's mounting on
    /tf_static. Writes OUT/trajectory.tum (a pose per scan), OUT/map.pgm + map.yaml
    (map_server), OUT/map.png and OUT/summary.json.
    """
    import json

    from cli.progress import StageBars
    from muqi_graph.config import load_config
    from muqi_graph.frontend.pf.run import check_out_dir, run_slam2d

    kw = {}
    if particles is not None:
        kw["particles"] = particles
    if seed is not None:
        kw["seed"] = seed
    # the `pf` section of the root configuration (``muqi --config FILE slam2d ...``), then the flags
    ctx_obj = click.get_current_context().find_root().obj
    cfg = load_config(getattr(ctx_obj, "config_path", None), {"pf": kw}).pf
    check_out_dir(out, force)
    bars = StageBars(quiet)
    try:
        summary = run_slam2d(
            log,
            out,
            cfg,
            force=force,
            progress=lambda i, n: bars("slam2d", i, n),
            graph_progress=lambda i, n: bars("loops", i, n),
            smooth_progress=lambda i, n: bars("smooth", i, n),
            backend=backend,
            scan_topic=scan_topic,
            odom_topic=odom_topic,
        )
    finally:
        bars.close()
    if as_json:
        click.echo(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2))
        return
    sk = summary["skipped_lines"]
    click.echo(
        f"log               {summary['log']} "
        f"({summary['scans']} scans, {summary['duration_s']:.1f} s)"
    )
    scan = summary.get("scan")
    if scan:
        click.echo(
            f"scan              {scan['topic']}: {scan['n_beams']} beams from "
            f"{math.degrees(scan['angle_min']):.1f} deg by "
            f"{math.degrees(scan['angle_increment']):.3f} deg, "
            f"{scan['range_min']:g}-{scan['range_max']:g} m; laser at "
            f"{', '.join(f'{v:g}' for v in scan['mount_xy_yaw'])} (x m, y m, yaw rad; "
            f"{scan['mount_source']}); odometry {summary['odometry']}"
        )
    click.echo(
        f"skipped lines     {sk['skipped']}"
        + (
            "  ("
            + ", ".join(
                f"{r}: {v['count']} e.g. line {v['lines'][0]}" for r, v in sk["by_reason"].items()
            )
            + ")"
            if sk["skipped"]
            else ""
        )
    )
    click.echo(
        f"particles         {summary['particles']}, updates {summary['updates']}, "
        f"resamplings {summary['resamplings']}"
    )
    click.echo(
        f"time              {summary['wall_s']:.1f} s ({summary['x_real_time']:.1f} x real time), "
        f"update median {summary['update_ms_median']:.1f} ms, p95 {summary['update_ms_p95']:.1f} ms"
    )
    click.echo(
        f"map               {summary['map']['width']} x {summary['map']['height']} cells of "
        f"{summary['map']['resolution']} m, {summary['map_memory_mb']:.1f} MB of tiles"
    )
    h = summary.get("health", {})
    if "largest_step_vs_odometry_m" in h:
        click.echo(
            f"health            poor matches in {100 * h['poor_match_share']:.1f} % of updates, "
            f"N_eff min {h.get('neff_min', float('nan')):.1f} "
            f"at {h.get('neff_min_at_s', 0):.0f} s, "
            f"largest step against odometry {h['largest_step_vs_odometry_m']:.2f} m at "
            f"{h['largest_step_at_s']:.0f} s"
        )
    lc = summary.get("loop_check")
    if lc and "error" in lc:
        click.echo(f"loop check        not done: {lc['error']}")
    elif lc:
        click.echo(
            f"loop check        {lc['loops']} loops accepted of {lc['candidates']} candidates "
            "from the filter's trajectory; solved, they move it by "
            f"{lc['largest_correction_m']:.2f} m at most, {lc['wall_s']:.1f} s"
        )
        if lc["likely_broken"]:
            click.echo(
                "warning: loops the filter did not close would move its trajectory by "
                f"{lc['largest_correction_m']:.2f} m after a rigid fit, the most "
                f"{lc['largest_correction_at_s']:.0f} s into the log: its map is likely "
                "inconsistent (--backend graph closes such loops)",
                err=True,
            )
    sm = summary.get("smooth")
    if sm:
        click.echo(
            f"smoothing         {sm['scan_edges']} scan-to-scan matches with the odometry, "
            f"{sm['wall_s']:.1f} s"
        )
    g = summary.get("graph")
    if g:
        click.echo(
            f"graph             {g['keyframes']} keyframes, {g['loops']} loops accepted of "
            f"{g['loop_candidates']} candidates, largest correction {g['largest_correction_m']:.2f}"
            f" m, {g['wall_s']:.1f} s"
        )
        if g["likely_broken"]:
            click.echo(
                "warning: the loops moved the filter's trajectory by "
                f"{g['largest_correction_m']:.2f} m after a rigid fit "
                f"(the most {g['largest_correction_at_s']:.0f} s into the log): the filter's own "
                "map (--backend pf) is likely inconsistent",
                err=True,
            )
    click.echo(f"outputs           {out}/trajectory.tum map.pgm map.yaml map.png summary.json")
