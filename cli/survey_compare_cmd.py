"""``muqi survey compare RUN_A RUN_B [-o OUT_DIR] [--force] [--max-distance M] [--tile M]``:
change between two surveys (muqi_graph/survey/registration.py, change.py, local_change.py).

Reads ``cloud.ply``, ``trajectory_tum.txt`` and ``metrics.json`` ("frame") of both run folders
(as ``muqi process`` writes them), aligns B onto A (identity when both are in one grid frame of
survey control, else robust ICP), registers it again tile by tile (``--tile``), measures M3C2
change at core points of A and the face advance,
and writes ``change.json``, ``change.csv``, ``change_histogram.png`` and ``change_cloud.ply`` into
OUT_DIR (default RUN_B/compare). A command of the ``muqi survey`` group; ``cli.main.main``
turns the InputError / OutputError / EstimationError raised here into one line and exit code
3 / 4 / 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click


@click.command("compare")
@click.argument("run_a", metavar="RUN_A", type=click.Path(path_type=Path))
@click.argument("run_b", metavar="RUN_B", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Output folder (default: RUN_B/compare).",
)
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@click.option(
    "--max-distance",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="Largest change M3C2 looks for, m (half-length of its cylinder).",
)
@click.option(
    "--tile",
    type=click.FloatRange(min=0),
    default=10.0,
    show_default=True,
    help="Register B to A again in plan tiles of this size, m, against the maps' own slow "
    "distortions (0: one registration for the whole).",
)
def compare_cmd(
    run_a: Path, run_b: Path, out: Path | None, force: bool, max_distance: float, tile: float
) -> None:
    """Change from survey RUN_A to the resurvey RUN_B: alignment, M3C2 distances (negative:
    convergence into the void), face advance (m) and excavated volume (m3)."""
    from muqi_graph.errors import OutputError
    from muqi_graph.survey.change import (
        CHANGE_FILES,
        face_advance,
        m3c2_change,
        write_change_outputs,
    )
    from muqi_graph.survey.registration import align_surveys

    out = run_b / "compare" if out is None else out
    if out.exists() and not force and any((out / n).exists() for n in CHANGE_FILES):
        raise OutputError(f"{out}: change outputs exist already; use --force to overwrite")
    from muqi_graph.survey.run_inputs import CLOUD, TRAJECTORY, read_run

    a = read_run(run_a, require=(CLOUD,), read=(CLOUD, TRAJECTORY))
    b = read_run(run_b, require=(CLOUD,), read=(CLOUD,))
    cloud_a, frame_a, cloud_b, frame_b = a.cloud, a.frame, b.cloud, b.frame
    traj_a = a.trajectory if len(a.trajectory) else None
    if traj_a is None:
        click.echo(f"{run_a}: no trajectory_tum.txt; normals face the cloud's centroid", err=True)
    alignment = align_surveys(cloud_b, cloud_a, frames=(frame_b, frame_a))
    b_in_a = alignment.apply(cloud_b)
    tiles: list[Any] = []
    if tile > 0:  # registered again tile by tile: the two maps' own slow distortions
        from muqi_graph.survey.local_change import m3c2_change_tiled

        change, tiles = m3c2_change_tiled(
            cloud_a,
            b_in_a,
            tile_m=tile,
            max_distance_m=max_distance,
            global_rms_m=alignment.rms_m,
            void_axis=traj_a,
        )
    else:
        change = m3c2_change(
            cloud_a,
            b_in_a,
            max_distance_m=max_distance,
            registration_error_m=alignment.rms_m,
            void_axis=traj_a,
        )
    faces = face_advance(cloud_a, b_in_a, void_axis=traj_a)
    written = write_change_outputs(
        out,
        change,
        alignment,
        faces,
        b_in_a,
        sources={"run_a": str(run_a), "run_b": str(run_b), "frames": [frame_a, frame_b]},
        tiles=[t.to_dict() for t in tiles],
    )
    st = change.stats()
    click.echo(
        f"alignment: {alignment.method}, rms {100 * alignment.rms_m:.1f} cm, "
        f"{100 * alignment.inlier_fraction:.0f} % inliers"
    )
    if "median_m" in st:
        click.echo(
            f"change: median {100 * float(st['median_m']):+.1f} cm, p5 "
            f"{100 * float(st['p5_m']):+.1f} cm, p95 {100 * float(st['p95_m']):+.1f} cm, "
            f"{100 * float(st['share_significant']):.0f} % significant"
        )
    else:
        click.echo("change: no core point found B within --max-distance")
    click.echo(
        f"face advance: {faces.advance_m:.2f} m, {faces.volume_m3:.1f} m3 "
        f"({len(faces.regions)} region(s))"
    )
    for p in written:
        click.echo(f"wrote {p}")
