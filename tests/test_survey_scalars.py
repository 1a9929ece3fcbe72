"""The survey's values in the report's viewer: the overbreak cloud and the compare's change carried
onto the run's own cloud points, by nearest point, NaN where none is near."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.errors import InputError
from muqi_graph.report.survey_scalars import CHANGE_NAME, OVERBREAK_NAME, survey_scalars
from muqi_graph.survey.overbreak import read_signed_cloud_ply, write_signed_cloud_ply

GRID = np.array([512_345.678, 7_012_345.678, 100.0])


def _points(n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(0)
    return GRID + rng.uniform(-5.0, 5.0, (n, 3))


def test_signed_cloud_round_trip_keeps_grid_coordinates(tmp_path: Path) -> None:
    pts = _points()
    sd = np.linspace(-0.3, 0.3, len(pts))
    sd[3] = np.nan
    write_signed_cloud_ply(tmp_path / "c.ply", pts, sd)
    got, d = read_signed_cloud_ply(tmp_path / "c.ply")
    np.testing.assert_array_equal(got, pts)  # doubles: no loss at grid coordinates
    np.testing.assert_allclose(d, sd.astype(np.float32), equal_nan=True)
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with pytest.raises(InputError, match="bad.ply"):
        read_signed_cloud_ply(tmp_path / "bad.ply")


def test_no_survey_outputs_no_colourings(tmp_path: Path) -> None:
    assert survey_scalars(tmp_path, _points()) == {}


def test_overbreak_and_change_are_carried_to_the_cloud(tmp_path: Path) -> None:
    pts = _points()
    (tmp_path / "survey").mkdir()
    sd = np.linspace(-0.3, 0.3, len(pts))
    # the survey's cloud in another order, and one point of the run's cloud has none near
    order = np.arange(len(pts))[::-1]
    write_signed_cloud_ply(
        tmp_path / "survey" / "overbreak_cloud.ply", pts[order][1:], sd[order][1:]
    )
    # the compare: core points in the earlier survey's frame, this run moved by T onto it
    T = np.eye(4)
    T[:3, 3] = [2.0, -1.0, 0.5]
    core = pts[:10] + T[:3, 3]
    change = -0.01 * np.arange(10)
    (tmp_path / "compare").mkdir()
    (tmp_path / "compare" / "change.json").write_text(json.dumps({"alignment": {"T": T.tolist()}}))
    rows = "".join(
        f"{x:.4f},{y:.4f},{z:.4f},{c:.5f},0.01,1\n" for (x, y, z), c in zip(core, change)
    )
    (tmp_path / "compare" / "change.csv").write_text(
        "x,y,z,distance,uncertainty,significant\n" + rows
    )
    got = survey_scalars(tmp_path, pts)
    assert set(got) == {OVERBREAK_NAME, CHANGE_NAME}
    ob = got[OVERBREAK_NAME]
    np.testing.assert_allclose(ob[:-1], sd[:-1].astype(np.float32), rtol=1e-6)
    assert np.isnan(ob[-1])  # the point the survey's cloud lacks: the nearest is too far
    ch = got[CHANGE_NAME]
    np.testing.assert_allclose(ch[:10], change, atol=1e-6)
    # the other points are more than 0.5 m from every core point or take the nearest's change
    far = np.min(np.linalg.norm((pts[10:] + T[:3, 3])[:, None] - core[None], axis=2), axis=1)
    assert np.all(np.isnan(ch[10:][far > 0.5]))


def test_an_unreadable_change_names_its_folder(tmp_path: Path) -> None:
    (tmp_path / "compare").mkdir()
    (tmp_path / "compare" / "change.csv").write_text("x,y,z,distance\n1,2,3,0.1\n")
    with pytest.raises(InputError, match="compare"):
        survey_scalars(tmp_path, _points())
