"""``muqi slam2d LOG.clf -o OUT``: 2D particle-filter SLAM of a CARMEN log.

Register in ``cli/main.py`` with ``cli.add_command(slam2d)`` (``from cli.slam2d_cmd import slam2d``).
Errors are raised as :class:`muqi_graph.errors.MuqiError` subclasses; ``cli.main`` prints them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click


@click.command("slam2d")
@click.argument("log", type=click.Path(path_type=Path))
@click.option("-o", "--out", type=click.Path(path_type=Path), required=True, help="Output folder.")
@click.option(
    "--particles",
    type=click.IntRange(1, 10000),
    default=None,
    help="Number of particles (default 30).",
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
    particles: int | None,
    seed: int | None,
    force: bool,
    quiet: bool,
    as_json: bool,
) -> None:
    """Map a CARMEN log (FLASER / ROBOTLASER1 / ODOM) with a Rao-Blackwellized particle filter.

    Writes OUT/trajectory.tum (a pose per scan), OUT/map.pgm + map.yaml (map_server), OUT/map.png
    and OUT/summary.json.
    """
    import json

    from tqdm import tqdm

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
    bar = None

    def progress(i: int, n: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=n, unit="scan", file=sys.stderr, disable=quiet or None, desc="slam2d")
        bar.update(1)

    try:
        summary = run_slam2d(log, out, cfg, force=force, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    if as_json:
        click.echo(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2))
        return
    sk = summary["skipped_lines"]
    click.echo(
        f"log               {summary['log']} ({summary['scans']} scans, {summary['duration_s']:.1f} s)"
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
    click.echo(f"outputs           {out}/trajectory.tum map.pgm map.yaml map.png summary.json")
