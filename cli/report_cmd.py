"""``muqi report RUN``: a self-contained report.html of a run folder (muqi_graph/report/)."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("report")
@click.argument("run_dir", metavar="RUN", type=click.Path(path_type=Path))
@click.option(
    "--bag",
    type=click.Path(path_type=Path),
    default=None,
    help="Mission bag for ground truth (default: the one named in the run's metrics.json).",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="HTML file (default: RUN/report.html).",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1000),
    default=100_000,
    show_default=True,
    help="Surface samples for completeness and mesh-to-mesh.",
)
def report(run_dir: Path, bag: Path | None, out: Path | None, samples: int) -> None:
    """Write report.html (images embedded) of RUN: summary, trajectory, plan, cloud and mesh views,
    error histograms, accuracy, timings and the configuration used."""
    from muqi_graph.report.html import build_report

    path, fig = build_report(run_dir, bag, out, samples)
    for what, why in fig.get("not_computed", {}).items():
        click.echo(f"not computed: {what}: {why}")
    click.echo(f"report: {path}")
