"""``muqi evaluate relations TRAJ RELATIONS``: relation-based SLAM error (Kuemmerle et al. 2009).

Register under an ``evaluate`` group in ``cli/main.py``:
``evaluate.add_command(relations)`` (``from cli.relations_cmd import relations``).
"""

from __future__ import annotations

from pathlib import Path

import click


@click.command("relations")
@click.argument("traj", type=click.Path(path_type=Path))
@click.argument("relations_file", metavar="RELATIONS", type=click.Path(path_type=Path))
@click.option(
    "--tolerance",
    type=click.FloatRange(min=0),
    default=0.01,
    show_default=True,
    help="Largest |t_traj - t_relation| for the nearest-timestamp match, s.",
)
@click.option(
    "--interpolate", is_flag=True, help="Interpolate poses between trajectory timestamps instead."
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def relations(
    traj: Path, relations_file: Path, tolerance: float, interpolate: bool, as_json: bool
) -> None:
    """Translational and rotational relation errors of TRAJ (TUM) against RELATIONS
    (lines ``t1 t2 x y z roll pitch yaw``)."""
    import json

    from muqi_graph.errors import InputError
    from muqi_graph.eval.relations import evaluate_relations

    res = evaluate_relations(traj, relations_file, tolerance, interpolate)
    if res.used == 0:
        raise InputError(
            f"{relations_file}: no relation matches a pose of {traj} within {tolerance} s"
        )
    click.echo(json.dumps(res.to_dict(), indent=2) if as_json else res.text())
