"""Control points: the rigid fit recovers a known map-to-grid transform and bad control is refused
in one line (``muqi export --control``: tests/test_recon_cli.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.backend.georeference import ControlPoints, fit_control, read_control_points
from muqi_graph.errors import InputError

# a map frame tied to a mine grid: 0.7 deg of heading, a little tilt, grid coordinates in km
R_TRUE = Rotation.from_euler("zyx", [0.7, 0.05, -0.03], degrees=True).as_matrix()
T_TRUE = np.array([523410.41, 8841020.02, -312.55])  # UTM-like easting, northing
MAP_STATIONS = np.array(
    [[0.0, 0.0, 0.0], [30.0, 0.5, 0.1], [31.0, -12.0, 0.0], [5.0, -20.0, -0.2], [15.0, -8.0, 1.4]]
)


def _grid(map_xyz: np.ndarray) -> np.ndarray:
    return map_xyz @ R_TRUE.T + T_TRUE


def _write_control(
    path: Path, map_xyz: np.ndarray, grid_xyz: np.ndarray, header: str | None = None
) -> Path:
    lines = [header or "name,map_x,map_y,map_z,grid_x,grid_y,grid_z"]
    lines += [
        f"S{i + 1},{m[0]:.6f},{m[1]:.6f},{m[2]:.6f},{g[0]:.6f},{g[1]:.6f},{g[2]:.6f}"
        for i, (m, g) in enumerate(zip(map_xyz, grid_xyz))
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_fit_recovers_the_transform_and_reports_residuals(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.003, MAP_STATIONS.shape)
    pts = read_control_points(
        _write_control(tmp_path / "c.csv", MAP_STATIONS, _grid(MAP_STATIONS) + noise)
    )
    fit = fit_control(pts)
    assert pts.names == ("S1", "S2", "S3", "S4", "S5")
    angle = np.degrees(Rotation.from_matrix(fit.T_grid_map[:3, :3].T @ R_TRUE).magnitude())
    assert angle < 0.02  # 3 mm of survey noise over 30 m
    far = np.array([[60.0, 25.0, 1.0]])
    assert np.linalg.norm(fit.apply(far) - _grid(far)) < 0.02
    assert 0.0 < fit.rms_m < 0.01 and len(fit.residuals_m) == 5
    exact = fit_control(ControlPoints("exact", pts.names, MAP_STATIONS, _grid(MAP_STATIONS)))
    assert np.allclose(exact.T_grid_map[:3, :3], R_TRUE, atol=1e-9) and np.allclose(
        exact.T_grid_map[:3, 3], T_TRUE, atol=1e-6
    )


@pytest.mark.parametrize(
    "case",
    [
        "three_points",
        "on_a_line",
        "blunder",
        "missing_column",
        "not_a_number",
        "twice",
        "no_file",
        "missing_value",
        "column_twice",
    ],
)
def test_bad_control_is_refused_with_its_reason(tmp_path: Path, case: str) -> None:
    m, g = MAP_STATIONS.copy(), _grid(MAP_STATIONS)
    header = None
    if case == "three_points":
        m, g = m[:3], g[:3]
    elif case == "on_a_line":
        m = np.c_[np.linspace(0, 30, 5), np.zeros(5), np.zeros(5)]
        g = _grid(m)
    elif case == "blunder":
        g[2, 0] += 0.5  # a mistyped easting
    elif case == "missing_column":
        header = "name,map_x,map_y,map_z,grid_x,grid_y,elev"
    elif case == "column_twice":
        header = "name,map_x,map_y,map_z,grid_x,grid_y,grid_z,map_x"
    path = _write_control(tmp_path / "c.csv", m, g, header)
    if case == "not_a_number":
        path.write_text(path.read_text().replace("S3,31.000000", "S3,abc"))
    elif case == "twice":
        path.write_text(path.read_text().replace("S4,", "S2,"))
    elif case == "no_file":
        path = tmp_path / "none.csv"
    elif case == "missing_value":
        path.write_text(
            path.read_text().replace("S5,15.000000,-8.000000,1.400000,", "S5,15.000000,-8.000000,,")
        )
    expected = {
        "three_points": "at least 4",
        "missing_value": "line 6: map_z is missing",
        "column_twice": "column map_x appears twice",
        "on_a_line": "on a line",
        "blunder": "'S3' is 0.",
        "missing_column": "no column grid_z",
        "not_a_number": "map_x 'abc' is not a finite number",
        "twice": "'S2' is listed twice",
        "no_file": "cannot read control points",
    }[case]
    with pytest.raises(InputError, match=expected) as exc:
        fit_control(read_control_points(path))
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_spreadsheet_csv_quirks_are_read(tmp_path: Path) -> None:
    """A UTF-8 byte-order mark, trailing commas, extra columns and blank lines (Excel's "CSV UTF-8")."""
    path = _write_control(tmp_path / "c.csv", MAP_STATIONS, _grid(MAP_STATIONS))
    lines = path.read_text().splitlines()
    text = (
        "\ufeff"
        + lines[0]
        + ",note,\n"
        + "\n".join(f"{ln},checked," for ln in lines[1:3])
        + "\n\n\n"
    )
    text += "\n".join(f"{ln},," for ln in lines[3:]) + "\n"
    path.write_text(text, encoding="utf-8")
    pts = read_control_points(path)
    assert pts.names == ("S1", "S2", "S3", "S4", "S5") and np.allclose(
        pts.grid_xyz, _grid(MAP_STATIONS), atol=1e-6
    )
    path.write_text(text.replace("S4,5.000000", "S4,x5"), encoding="utf-8")
    with pytest.raises(
        InputError, match="line 7: map_x 'x5'"
    ):  # the file's line, blank lines counted
        read_control_points(path)


@pytest.mark.parametrize("k", range(5))
@pytest.mark.parametrize("axis", [0, 2])
def test_a_wrong_coordinate_is_named(k: int, axis: int) -> None:
    """One station's easting or elevation off by 0.3 m: refused, naming that station (leave one out)."""
    g = _grid(MAP_STATIONS)
    g[k, axis] += 0.3
    with pytest.raises(InputError, match=f"'S{k + 1}' is 0.3"):
        fit_control(ControlPoints("c.csv", ("S1", "S2", "S3", "S4", "S5"), MAP_STATIONS, g))
