"""``muqi survey sections RUN [-o OUT] [--step M] [--force]`` and ``muqi survey volume RUN
[--step M] [--json]``.

``sections`` takes the centreline of the run's ``mesh.ply`` (the trajectory, when there, picks
the drifts the robot drove), cuts sections square to it every ``--step`` m and writes to OUT
(default RUN/survey): ``sections.csv``, ``sections.dxf`` (closed 3D polylines on layer SECTIONS,
the centreline as 3D polylines on layer CENTRELINE), ``sections_NN.png`` sheets and
``centreline.csv``. ``volume`` prints the void volume from the sections and of the closed mesh
side by side. Register with ``survey.add_command(sections_cmd)`` and
``survey.add_command(volume_cmd)`` in ``cli/main.py``; errors are MuqiError (one line, exit code).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from muqi_graph.survey.centreline import Centreline, Stations
    from muqi_graph.survey.run_inputs import RunInputs
    from muqi_graph.survey.sections import Section

SHEET_PANELS = 20  # sections per PNG sheet
CENTRELINE_LAYER = "CENTRELINE"


def _cut(run: Path, step: float) -> tuple[RunInputs, Centreline, Stations, list[Section]]:
    from muqi_graph.survey.centreline import centreline_from_mesh
    from muqi_graph.survey.run_inputs import MESH, TRAJECTORY, read_run
    from muqi_graph.survey.sections import cut_sections

    inputs = read_run(run, require=(MESH,), read=(MESH, TRAJECTORY))
    traj = inputs.trajectory if len(inputs.trajectory) else None
    cl = centreline_from_mesh(inputs.V, inputs.F, traj)
    st = cl.stations(step)
    return inputs, cl, st, cut_sections(inputs.V, inputs.F, st)


def _write_centreline_csv(path: Path, cl: Centreline) -> None:
    import csv

    from muqi_graph.errors import OutputError
    from muqi_graph.io.atomic import atomic_path

    try:
        with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(["drift", "name", "chainage_m", "x", "y", "z"])
            for i, (b, name) in enumerate(zip(cl.branches, cl.names)):
                seg = [0.0]
                for p, q in zip(b[:-1], b[1:]):
                    seg.append(seg[-1] + float(sum((q - p) ** 2)) ** 0.5)
                for c, p in zip(seg, b):
                    w.writerow([i, name, f"{c:.3f}", f"{p[0]:.4f}", f"{p[1]:.4f}", f"{p[2]:.4f}"])
    except OSError as exc:
        raise OutputError(f"{path}: cannot write centreline CSV: {exc}") from None


@click.command("sections")
@click.argument("run", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Output folder (default RUN/survey).",
)
@click.option(
    "--step",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="Section spacing along the centreline, m.",
)
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
def sections_cmd(run: Path, out: Path | None, step: float, force: bool) -> None:
    """Cut sections square to the drift centreline of run folder RUN's mesh."""
    import numpy as np

    from muqi_graph.errors import OutputError
    from muqi_graph.recon.dxf import write_dxf
    from muqi_graph.survey.sections import write_sections_csv
    from muqi_graph.survey.sheets import write_section_sheets

    out_dir = out if out is not None else run / "survey"
    csv_path, dxf_path = out_dir / "sections.csv", out_dir / "sections.dxf"
    cl_path, png = out_dir / "centreline.csv", out_dir / "sections.png"
    if not force:
        for p in (csv_path, dxf_path, cl_path):
            if p.exists():
                raise OutputError(f"{p}: exists (use --force to overwrite)")
    _, cl, st, secs = _cut(run, step)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot create folder: {exc}") from None
    write_sections_csv(csv_path, secs, st)
    _write_centreline_csv(cl_path, cl)
    rings = [s.ring_world(st) for s in secs if s.complete]
    write_dxf(
        dxf_path,
        polylines=rings,
        polyline_layer="SECTIONS",
        open_polylines=cl.branches,
        open_layer=CENTRELINE_LAYER,
    )
    sheets = write_section_sheets(png, secs, per_sheet=SHEET_PANELS)
    areas = np.array([s.area for s in secs if s.complete])
    n_ok = len(areas)
    click.echo(
        f"{len(secs)} stations every {step:g} m on {len(cl.branches)} drifts, "
        f"{cl.length_m:.1f} m of centreline; {n_ok} sections complete"
    )
    if n_ok:
        click.echo(f"median area {float(np.median(areas)):.2f} m2")
    for p in (csv_path, dxf_path, cl_path, *sheets):
        click.echo(f"wrote {p}")


@click.command("volume")
@click.argument("run", type=click.Path(path_type=Path))
@click.option(
    "--step",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="Section spacing along the centreline, m.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def volume_cmd(run: Path, step: float, as_json: bool) -> None:
    """Void volume of run folder RUN: from sections along the centreline and of the closed mesh."""
    from muqi_graph.survey.volumes import void_volumes

    inputs, _, st, secs = _cut(run, step)
    v: dict[str, Any] = void_volumes(inputs.V, inputs.F, secs, st)
    if as_json:
        click.echo(json.dumps(v, indent=2, sort_keys=True))
        return
    click.echo(
        f"sections: {v['sections_m3']:.2f} m3 over {v['length_m']:.1f} m "
        f"({v['n_sections']} sections, {v['n_skipped']} skipped)"
    )
    if v["mesh_m3"] is None:
        click.echo("closed mesh: not computed (the mesh is not closed)")
    else:
        click.echo(f"closed mesh: {v['mesh_m3']:.2f} m3")
        click.echo(f"difference: {v['difference_m3']:+.2f} m3 ({v['difference_pct']:+.2f} %)")
