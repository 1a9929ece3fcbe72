"""Per-point survey values for the report's 3D viewer, from what ``muqi survey`` left in a run.

- ``RUN/survey/overbreak_cloud.ply`` (``muqi survey overbreak RUN``): each point's signed distance
  to the design, m (positive: overbreak, outside the design);
- ``RUN/compare/change.json`` and ``change.csv`` (``muqi survey compare A RUN``, written into the
  resurvey's folder): the M3C2 change at A's core points, m (negative: into the void), and this
  run's alignment onto A (``alignment.T``, 4 x 4).

Each is carried onto the points the viewer shows (``RUN/cloud.ply``, the run's own frame) from the
nearest of its points within a radius (the change: as ``muqi survey compare`` colours
``change_cloud.ply``); a point with none near gets NaN (drawn grey).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from muqi_graph.errors import InputError
from muqi_graph.survey.change import COLOUR_RADIUS_M, values_at_nearest
from muqi_graph.survey.overbreak import read_signed_cloud_ply

OVERBREAK_NAME = "over/under break against the design (m)"
CHANGE_NAME = "change since the earlier survey (m)"
OVERBREAK_RADIUS_M = 0.1  # the overbreak cloud is the run's own cloud: its points coincide


def _change_at(folder: Path, points: np.ndarray) -> np.ndarray:
    """The change (m) at each point (N, 3) of the resurvey, from ``folder``'s change.json/csv."""
    doc_path, table_path = folder / "change.json", folder / "change.csv"
    try:
        T = np.asarray(json.loads(doc_path.read_text(encoding="utf-8"))["alignment"]["T"], float)
        table = np.loadtxt(table_path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{folder}: cannot read change.json / change.csv: {exc}") from None
    if T.shape != (4, 4) or table.shape[1] < 4:
        raise InputError(
            f"{folder}: change.json's alignment or change.csv's columns are not as written"
        )
    in_a = points @ T[:3, :3].T + T[:3, 3]  # this run's points in the earlier survey's frame
    return values_at_nearest(table[:, :3], table[:, 3], in_a, COLOUR_RADIUS_M)


def survey_scalars(run: str | Path, points: np.ndarray) -> dict[str, np.ndarray]:
    """Viewer colourings (name -> (N,) float64 m, NaN where unknown) for the run's cloud points
    (N, 3), from the survey outputs present in run folder ``run``; {} when there are none.

    Raises:
        InputError: a survey output is there but cannot be read.
    """
    run = Path(run)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out: dict[str, np.ndarray] = {}
    overbreak = run / "survey" / "overbreak_cloud.ply"
    if overbreak.exists():
        src, sd = read_signed_cloud_ply(overbreak)
        out[OVERBREAK_NAME] = values_at_nearest(src, sd, pts, OVERBREAK_RADIUS_M)
    compare = run / "compare"
    if (compare / "change.csv").exists():
        out[CHANGE_NAME] = _change_at(compare, pts)
    return out
