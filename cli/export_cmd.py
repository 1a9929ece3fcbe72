"""``muqi export RUN --format ply|las|laz|e57|obj|stl|dxf|plan`` (options ``-o PATH``, ``--force``,
``--control CSV [--max-residual M]``).

Reads ``RUN/cloud.ply`` (ply, las, laz, e57, plan) or ``RUN/mesh.ply`` (obj, stl, dxf), which
``muqi process`` writes, and writes the other formats. Register with ``cli.add_command(export)``
in ``cli/main.py`` (the error handling of ``cli.main.main`` turns the InputError / OutputError
raised here into one line and exit code 3 / 4).
"""

from __future__ import annotations

from pathlib import Path

import click


@click.command("export")
@click.argument("run", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    required=True,
    metavar="FORMAT",
    help="Cloud: ply (copy), las (LAS 1.4, 1 mm), laz (compressed LAS), e57 (local coordinates "
    "+ origin pose). Mesh: obj, stl, dxf (MESH entity, metres). plan (PGM + YAML + PNG).",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Output file (default: RUN/cloud.las, .laz, .e57, RUN/mesh.obj, .stl, .dxf, "
    "RUN/plan.pgm; ply needs -o).",
)
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@click.option(
    "--control",
    type=click.Path(path_type=Path),
    default=None,
    help="Control points (CSV: name,map_x,map_y,map_z,grid_x,grid_y,grid_z): write grid "
    "coordinates, placed by their rigid fit.",
)
@click.option(
    "--max-residual",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Refuse the control fit when a point is further than this from it, m (default 0.1).",
)
@click.pass_context
def export(
    ctx: click.Context,
    run: Path,
    fmt: str,
    out: Path | None,
    force: bool,
    control: Path | None,
    max_residual: float | None,
) -> None:
    """Write the cloud or mesh of run folder RUN in another format (with --control, in the survey's
    grid coordinates)."""
    from muqi_graph.backend.georeference import (
        DEFAULT_MAX_RESIDUAL_M,
        fit_control,
        read_control_points,
    )
    from muqi_graph.recon.outputs import export_run

    cfg = None
    obj = ctx.obj
    config_path = getattr(obj, "config_path", None)
    if config_path is not None:  # the recon section of --config, once the root config nests it
        from muqi_graph.config import load_config

        root = load_config(config_path)
        cfg = getattr(root, "recon", None)
    fit = None
    if control is not None:
        fit = fit_control(read_control_points(control), max_residual or DEFAULT_MAX_RESIDUAL_M)
        for name, r in zip(fit.points.names, fit.residuals_m):
            click.echo(f"control {name}: residual {100 * r:.1f} cm")
        click.echo(f"control fit: {len(fit.residuals_m)} points, rms {100 * fit.rms_m:.1f} cm")
    elif max_residual is not None:
        raise click.UsageError("--max-residual needs --control")
    written = export_run(run, fmt.lower(), out, force=force, cfg=cfg, control=fit)
    for p in written:
        click.echo(f"wrote {p}")
