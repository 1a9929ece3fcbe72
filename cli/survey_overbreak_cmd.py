"""``muqi survey overbreak RUN_DIR --design DESIGN [--step 1.0] [-o OUT_DIR] [--force]``.

Compares the run's as-built mesh (``RUN_DIR/mesh.ply``) with a design (YAML profile or a design
solid, see :mod:`muqi_graph.survey.design`) at stations every ``--step`` m along the drive's
centreline, and writes into OUT_DIR (default RUN_DIR/survey, beside ``muqi survey sections``):

- ``overbreak.csv``: one row per station (areas m2, deviation %, per-wall overbreak m);
- ``overbreak.json``: totals (m3), the overall deviation and the per-wall means;
- ``overbreak_cloud.ply``: the run's cloud coloured by signed distance to the design (blue under,
  red over; float ``distance`` field, m);
- ``overbreak_sections_01.png``, ...: section sheets with the design outline dashed (not with
  ``--no-sheets``).

The cloud (``cloud.ply``) and trajectory (``trajectory_tum.txt``) are used when the run has them:
without a cloud the mesh's vertices are coloured.

A command of the ``muqi survey`` group (``cli/survey_cmd.py``); ``cli.main.main`` turns the
InputError / OutputError / EstimationError raised here into one line.
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

OUTPUT_NAMES = ("overbreak.csv", "overbreak.json", "overbreak_cloud.ply")
SHEET_NAME = "overbreak_sections.png"


@click.command("overbreak")
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option(
    "--design",
    "design_path",
    required=True,
    type=click.Path(path_type=Path),
    help="Design: YAML profile (profile: {width, wall_height, back_height, shape}) or a design "
    "solid (.ply, .obj, .stl) in the run's frame.",
)
@click.option(
    "--step",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="Station spacing along the centreline, m.",
)
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Output folder (default RUN_DIR/survey).",
)
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@click.option(
    "--sheets/--no-sheets",
    default=True,
    show_default=True,
    help="Write the section sheets (PNG; about 3 s a sheet of 12 sections).",
)
def overbreak_cmd(
    run_dir: Path, design_path: Path, step: float, out_dir: Path | None, force: bool, sheets: bool
) -> None:
    """Over- and underbreak of run folder RUN_DIR against a design, section by section."""
    from muqi_graph.errors import OutputError
    from muqi_graph.survey.centreline import centreline_from_mesh
    from muqi_graph.survey.design import design_rings, read_design
    from muqi_graph.survey.overbreak import (
        branch_lengths,
        overbreak_rows,
        overbreak_totals,
        signed_distance_cloud,
        write_overbreak_csv,
        write_overbreak_json,
        write_signed_cloud_ply,
    )
    from muqi_graph.survey.run_inputs import MESH, read_run
    from muqi_graph.survey.sections import cut_sections
    from muqi_graph.survey.sheets import write_section_sheets

    out = run_dir / "survey" if out_dir is None else out_dir
    targets = [out / n for n in OUTPUT_NAMES]
    targets += sorted(out.glob(SHEET_NAME.replace(".png", "_*.png"))) if out.is_dir() else []
    for target in targets:
        if target.exists() and not force:
            raise OutputError(f"{target}: exists already; use --force to overwrite")
    design = read_design(design_path)
    run = read_run(run_dir, require=(MESH,))  # the cloud and trajectory are used when there
    traj = run.trajectory if len(run.trajectory) >= 2 else None
    stations = centreline_from_mesh(run.V, run.F, traj).stations(step)
    sections = cut_sections(run.V, run.F, stations)
    rings = design_rings(design, stations)
    rows = overbreak_rows(sections, rings, stations.cell)
    totals = overbreak_totals(rows, branch_lengths(stations), stations)
    pts = run.cloud if len(run.cloud) else run.V  # no cloud: the mesh's vertices
    sd = signed_distance_cloud(pts, rings, stations)

    out.mkdir(parents=True, exist_ok=True)
    csv_p, json_p, ply_p = (out / n for n in OUTPUT_NAMES)
    write_overbreak_csv(csv_p, rows)
    write_overbreak_json(
        json_p, totals, {"design": str(design_path), "run": str(run_dir), "step_m": step}
    )
    write_signed_cloud_ply(ply_p, pts, sd)
    written = [csv_p, json_p, ply_p]
    pngs = write_section_sheets(out / SHEET_NAME, sections, design_rings=rings) if sheets else []
    for stale in set(targets[len(OUTPUT_NAMES) :]) - set(pngs):  # --force: fewer sheets now
        stale.unlink(missing_ok=True)

    t = totals
    click.echo(
        f"{t.sections} sections over {t.length_m:.1f} m ({t.incomplete_sections} incomplete): "
        f"design {t.design_m3:.1f} m3, as-built {t.actual_m3:.1f} m3 ({t.deviation_pct:+.1f} %)"
    )
    click.echo(f"overbreak {t.overbreak_m3:.2f} m3, underbreak {t.underbreak_m3:.2f} m3")
    click.echo(
        f"wall overbreak, median (mean): left {100 * t.left_median_overbreak_m:.1f} "
        f"({100 * t.left_mean_overbreak_m:.1f}) cm, right {100 * t.right_median_overbreak_m:.1f} "
        f"({100 * t.right_mean_overbreak_m:.1f}) cm"
    )
    fin = sd[np.isfinite(sd)]
    if len(fin):
        click.echo(
            f"cloud: {len(fin)} of {len(sd)} points measured, median signed distance "
            f"{100 * float(np.median(fin)):+.1f} cm"
        )
    for p in written:
        click.echo(f"wrote {p}")
    if pngs:
        more = f" .. {pngs[-1].name}" if len(pngs) > 1 else ""
        click.echo(f"wrote {len(pngs)} section sheet(s): {pngs[0]}{more}")
