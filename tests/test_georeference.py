"""Control points: the rigid fit recovers a known map-to-grid transform, bad control is refused in
one line, and ``muqi export --control`` writes grid coordinates (nothing written on a refusal)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cli import main as cli_main
from muqi_graph.errors import InputError
from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply, write_cloud_ply, write_mesh_ply
from muqi_graph.recon.georeference import ControlPoints, fit_control, read_control_points

# a map frame tied to a mine grid: 0.7 deg of heading, a little tilt, grid coordinates in km
R_TRUE = Rotation.from_euler("zyx", [0.7, 0.05, -0.03], degrees=True).as_matrix()
T_TRUE = np.array([1523.41, 8841.02, -312.55])
MAP_STATIONS = np.array([[0.0, 0.0, 0.0], [30.0, 0.5, 0.1], [31.0, -12.0, 0.0], [5.0, -20.0, -0.2], [15.0, -8.0, 1.4]])


def _grid(map_xyz: np.ndarray) -> np.ndarray:
    return map_xyz @ R_TRUE.T + T_TRUE


def _write_control(path: Path, map_xyz: np.ndarray, grid_xyz: np.ndarray, header: str | None = None) -> Path:
    lines = [header or "name,map_x,map_y,map_z,grid_x,grid_y,grid_z"]
    lines += [f"S{i + 1},{m[0]:.6f},{m[1]:.6f},{m[2]:.6f},{g[0]:.6f},{g[1]:.6f},{g[2]:.6f}"
              for i, (m, g) in enumerate(zip(map_xyz, grid_xyz))]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_fit_recovers_the_transform_and_reports_residuals(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.003, MAP_STATIONS.shape)
    pts = read_control_points(_write_control(tmp_path / "c.csv", MAP_STATIONS, _grid(MAP_STATIONS) + noise))
    fit = fit_control(pts)
    assert pts.names == ("S1", "S2", "S3", "S4", "S5")
    angle = np.degrees(Rotation.from_matrix(fit.T_grid_map[:3, :3].T @ R_TRUE).magnitude())
    assert angle < 0.02  # 3 mm of survey noise over 30 m
    far = np.array([[60.0, 25.0, 1.0]])
    assert np.linalg.norm(fit.apply(far) - _grid(far)) < 0.02
    assert 0.0 < fit.rms_m < 0.01 and len(fit.residuals_m) == 5
    exact = fit_control(ControlPoints("exact", pts.names, MAP_STATIONS, _grid(MAP_STATIONS)))
    assert np.allclose(exact.T_grid_map[:3, :3], R_TRUE, atol=1e-9) and np.allclose(exact.T_grid_map[:3, 3], T_TRUE, atol=1e-6)


@pytest.mark.parametrize("case", ["two_points", "on_a_line", "blunder", "missing_column", "not_a_number", "twice", "no_file"])
def test_bad_control_is_refused_with_its_reason(tmp_path: Path, case: str) -> None:
    m, g = MAP_STATIONS.copy(), _grid(MAP_STATIONS)
    header = None
    if case == "two_points":
        m, g = m[:2], g[:2]
    elif case == "on_a_line":
        m = np.c_[np.linspace(0, 30, 5), np.zeros(5), np.zeros(5)]
        g = _grid(m)
    elif case == "blunder":
        g[2, 0] += 0.5  # a mistyped easting
    elif case == "missing_column":
        header = "name,map_x,map_y,map_z,grid_x,grid_y,elev"
    path = _write_control(tmp_path / "c.csv", m, g, header)
    if case == "not_a_number":
        path.write_text(path.read_text().replace("S3,31.000000", "S3,abc"))
    elif case == "twice":
        path.write_text(path.read_text().replace("S4,", "S2,"))
    elif case == "no_file":
        path = tmp_path / "none.csv"
    expected = {"two_points": "at least 3", "on_a_line": "on a line", "blunder": "'S3' is 0.", "missing_column": "no column grid_z",
                "not_a_number": "map_x 'abc' is not a finite number", "twice": "'S2' is listed twice",
                "no_file": "cannot read control points"}[case]
    with pytest.raises(InputError, match=expected) as exc:
        fit_control(read_control_points(path))
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def _muqi(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        cli_main.main(list(args))
        raise SystemExit(0)
    out = capsys.readouterr()
    return int(exc.value.code or 0), out.out, out.err


@pytest.fixture()
def run(tmp_path: Path) -> Path:
    import trimesh

    r = tmp_path / "run"
    r.mkdir()
    pts = np.random.default_rng(1).uniform(0, 3, size=(2000, 3))
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    write_cloud_ply(r / "cloud.ply", pts, normals, np.ones(len(pts), int))
    box = trimesh.creation.box(extents=(2, 2, 2))
    write_mesh_ply(r / "mesh.ply", np.asarray(box.vertices), np.asarray(box.faces))
    (r / "trajectory_tum.txt").write_text("# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n")
    return r


def test_export_with_control_writes_grid_coordinates(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import laspy
    import trimesh

    ctrl = _write_control(tmp_path / "c.csv", MAP_STATIONS, _grid(MAP_STATIONS))
    code, out, _ = _muqi(capsys, "export", str(run), "--format", "ply", "-o", str(tmp_path / "grid.ply"), "--control", str(ctrl))
    assert code == 0 and "control S3: residual 0.0 cm" in out and "control fit: 5 points" in out
    src, src_n, _ = read_cloud_ply(run / "cloud.ply")
    pts, nrm, cnt = read_cloud_ply(tmp_path / "grid.ply")
    assert np.allclose(pts, _grid(src), atol=1e-6) and np.allclose(nrm, src_n @ R_TRUE.T, atol=1e-6)
    assert len(cnt) == len(src)
    code, _, _ = _muqi(capsys, "export", str(run), "--format", "las", "--control", str(ctrl))
    las = laspy.read(str(run / "cloud.las"))
    assert code == 0 and np.abs(np.c_[las.x, las.y, las.z] - _grid(src)).max() <= 0.0006  # 1 mm steps
    code, _, _ = _muqi(capsys, "export", str(run), "--format", "obj", "--control", str(ctrl))
    mesh = trimesh.load(str(run / "mesh.obj"), process=False, force="mesh")
    assert code == 0 and np.allclose(np.asarray(mesh.vertices), _grid(read_mesh_ply(run / "mesh.ply")[0]), atol=1e-6)


@pytest.mark.parametrize("case", ["stl_float32", "plan", "blunder"])
def test_export_with_control_refuses_in_one_line_and_writes_nothing(run: Path, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str], case: str) -> None:
    g = _grid(MAP_STATIONS)
    if case == "blunder":
        g[1, 1] += 1.0
    ctrl = _write_control(tmp_path / "c.csv", MAP_STATIONS, g)
    fmt = {"stl_float32": "stl", "plan": "plan", "blunder": "las"}[case]
    code, out, err = _muqi(capsys, "export", str(run), "--format", fmt, "--control", str(ctrl))
    assert code != 0 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert {"stl_float32": "float32", "plan": "map frame", "blunder": "'S2'"}[case] in err
    assert not any((run / n).exists() for n in ("mesh.stl", "plan.pgm", "cloud.las"))
