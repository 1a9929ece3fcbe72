"""``muqi export RUN --format ply|las|obj|stl|plan [-o PATH] [--force]``.

Reads ``RUN/cloud.ply`` (ply, las, plan) or ``RUN/mesh.ply`` (obj, stl), which ``muqi process``
writes, and writes the other formats. Register with ``cli.add_command(export)`` in ``cli/main.py``
(the error handling of ``cli.main.main`` turns the InputError / OutputError raised here into one
line and exit code 3 / 4).
"""

from __future__ import annotations

from pathlib import Path

import click


@click.command("export")
@click.argument("run", type=click.Path(path_type=Path))
@click.option("--format", "fmt", required=True, metavar="FORMAT",
              help="ply (copy of the cloud), las (LAS 1.4, 1 mm), obj, stl (mesh), plan (PGM + YAML + PNG).")
@click.option("-o", "--out", type=click.Path(path_type=Path), default=None,
              help="Output file (default: RUN/cloud.las, RUN/mesh.obj, RUN/mesh.stl, RUN/plan.pgm; ply needs -o).")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@click.pass_context
def export(ctx: click.Context, run: Path, fmt: str, out: Path | None, force: bool) -> None:
    """Write the cloud or mesh of run folder RUN in another format."""
    from muqi_graph.recon.outputs import export_run

    cfg = None
    obj = ctx.obj
    config_path = getattr(obj, "config_path", None)
    if config_path is not None:  # the recon section of --config, once the root config nests it
        from muqi_graph.config import load_config

        root = load_config(config_path)
        cfg = getattr(root, "recon", None)
    written = export_run(run, fmt.lower(), out, force=force, cfg=cfg)
    for p in written:
        click.echo(f"wrote {p}")
