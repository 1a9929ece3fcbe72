"""The corridor bench's plane checks on synthetic points with known offsets (no simulation)."""

from __future__ import annotations

import numpy as np

from bench import corridor_static as cs
from muqi_graph.sim.worlds import build_world


def _plane_cloud(rng: np.random.Generator, plane: dict, offset: float, n: int = 400) -> np.ndarray:
    """``n`` points uniformly in ``plane``'s region, at its nominal coordinate + ``offset``."""
    pts = np.zeros((n, 3))
    for o in range(3):
        if o == plane["axis"]:
            pts[:, o] = plane["coord"] + offset
        elif o in plane["region"]:
            a, b = plane["region"][o]
            pts[:, o] = rng.uniform(a, b, n)
    out = np.ones(n, bool)
    for a, b in plane["exclude"]:  # the walls' column slabs: measured apart
        out &= ~((pts[:, 0] >= a) & (pts[:, 0] <= b))
    return pts[out]


def test_plane_errors_are_the_offsets_and_column_sides_stay_out() -> None:
    dims = build_world("corridor").dimensions
    planes = cs.planes(dims)
    names = [p["name"] for p in planes]
    assert names[:2] == ["wall y-", "wall y+"] and names[-1] == "ceiling"
    # only columns within the lidar's range of the robot at x = 9 (3.5 is 5.5 m away, 15.5 is 6.5 m)
    assert "column x=3.5 (-y, 0.25 m)" in names and not any(
        n.startswith("column x=15.5") for n in names
    )
    rng = np.random.default_rng(0)
    offsets = {n: 0.001 * (i + 1) * (-1) ** i for i, n in enumerate(names)}
    offsets["column x=9.5 (+y, 0.15 m)"] = None  # not seen: no points
    clouds = {
        p["name"]: _plane_cloud(rng, p, offsets[p["name"]])
        for p in planes
        if offsets[p["name"]] is not None
    }
    assert 0 < len(clouds["wall y+"]) < 400  # the slabs took some
    # the side face of the column at x = 9.5 (+y), next to the wall: within BAND of y = 1.0, must be excluded
    side = np.column_stack(
        [np.full(300, 9.5 - 0.15), rng.uniform(0.96, 1.0, 300), rng.uniform(0.2, 2.4, 300)]
    )
    rows, res = cs.measure(np.vstack(list(clouds.values()) + [side]), dims)
    by = {r["plane"]: r for r in rows}
    for name, off in offsets.items():
        if off is None:
            assert by[name]["measured_m"] is None and by[name]["points"] == 0
        else:
            assert abs(by[name]["error_m"] - off) < 1e-12, name
            assert by[name]["sd_m"] < 1e-12
            assert len(res[name]) == len(clouds[name])
