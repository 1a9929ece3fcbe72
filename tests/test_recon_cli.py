"""``muqi export``: outputs, and bad input as one line, a non-zero exit and nothing overwritten."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli import main as cli_main
from cli.export_cmd import export
from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply, write_cloud_ply, write_mesh_ply
from tests.test_georeference import MAP_STATIONS, R_TRUE, T_TRUE, _grid, _write_control

if "export" not in cli_main.cli.commands:  # until cli/main.py registers it
    cli_main.cli.add_command(export)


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
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 3, size=(3000, 3))
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    write_cloud_ply(r / "cloud.ply", pts, normals, np.ones(len(pts), int))
    m = trimesh.creation.box(extents=(2, 2, 2))
    write_mesh_ply(r / "mesh.ply", np.asarray(m.vertices), np.asarray(m.faces))
    (r / "trajectory_tum.txt").write_text("# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n")
    return r


def test_export_every_format(run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for fmt, name in (
        ("las", "cloud.las"),
        ("obj", "mesh.obj"),
        ("stl", "mesh.stl"),
        ("plan", "plan.pgm"),
    ):
        code, out, _ = _muqi(capsys, "export", str(run), "--format", fmt)
        assert code == 0 and (run / name).is_file() and name in out
    code, _, _ = _muqi(capsys, "export", str(run), "--format", "ply", "-o", str(run / "copy.ply"))
    assert code == 0 and (run / "copy.ply").is_file()


@pytest.mark.parametrize("case", ["no_dir", "no_cloud", "bad_format", "no_mesh"])
def test_bad_input_one_line(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    fmt = "las"
    target = run
    if case == "no_dir":
        target = tmp_path / "nothing"
    elif case == "no_cloud":
        (run / "cloud.ply").unlink()
    elif case == "bad_format":
        fmt = "xyz"
    elif case == "no_mesh":
        (run / "mesh.ply").unlink()
        fmt = "obj"
    before = sorted(p.name for p in run.iterdir())
    code, _, err = _muqi(capsys, "export", str(target), "--format", fmt)
    assert code == 3
    assert err.startswith("muqi: error: ") and err.count("\n") == 1
    assert sorted(p.name for p in run.iterdir()) == before


def test_existing_output_needs_force(run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (run / "cloud.las").write_bytes(b"keep me")
    (run / "plan.yaml").write_text("keep me")
    for fmt in ("las", "plan"):
        code, _, err = _muqi(capsys, "export", str(run), "--format", fmt)
        assert code == 4 and err.count("\n") == 1 and "--force" in err
    assert (run / "cloud.las").read_bytes() == b"keep me" and not (run / "plan.pgm").exists()
    code, _, err = _muqi(
        capsys, "export", str(run), "--format", "ply", "-o", str(run / "cloud.ply")
    )
    assert code == 4 and err.count("\n") == 1
    code, _, err = _muqi(capsys, "export", str(run), "--format", "ply")
    assert code == 4 and err.count("\n") == 1
    code, _, _ = _muqi(capsys, "export", str(run), "--format", "las", "--force")
    assert code == 0 and (run / "cloud.las").read_bytes()[:4] == b"LASF"


def test_export_with_control_writes_grid_coordinates(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import laspy
    import trimesh

    ctrl = _write_control(tmp_path / "c.csv", MAP_STATIONS, _grid(MAP_STATIONS))
    code, out, _ = _muqi(
        capsys,
        "export",
        str(run),
        "--format",
        "ply",
        "-o",
        str(tmp_path / "grid.ply"),
        "--control",
        str(ctrl),
    )
    assert code == 0 and "control S3: residual 0.0 cm" in out and "control fit: 5 points" in out
    src, src_n, _ = read_cloud_ply(run / "cloud.ply")
    pts, nrm, cnt = read_cloud_ply(tmp_path / "grid.ply")
    assert np.allclose(pts, _grid(src), atol=1e-6) and np.allclose(nrm, src_n @ R_TRUE.T, atol=1e-6)
    assert len(cnt) == len(src)
    code, _, _ = _muqi(
        capsys,
        "export",
        str(run),
        "--format",
        "las",
        "-o",
        str(tmp_path / "grid.las"),
        "--control",
        str(ctrl),
    )
    las = laspy.read(str(tmp_path / "grid.las"))
    assert (
        code == 0 and np.abs(np.c_[las.x, las.y, las.z] - _grid(src)).max() <= 0.0006
    )  # 1 mm steps
    code, _, _ = _muqi(
        capsys,
        "export",
        str(run),
        "--format",
        "obj",
        "-o",
        str(tmp_path / "grid.obj"),
        "--control",
        str(ctrl),
    )
    mesh = trimesh.load(str(tmp_path / "grid.obj"), process=False, force="mesh")
    assert code == 0 and np.allclose(
        np.asarray(mesh.vertices), _grid(read_mesh_ply(run / "mesh.ply")[0]), atol=1e-6
    )
    report = json.loads((tmp_path / "grid.obj.control.json").read_text())
    assert np.allclose(
        report["T_grid_map"], np.r_[np.c_[R_TRUE, T_TRUE], [[0, 0, 0, 1]]], atol=1e-6
    )
    assert set(report["residuals_m"]) == {"S1", "S2", "S3", "S4", "S5"}


@pytest.mark.parametrize("case", ["stl_float32", "plan", "blunder", "no_out", "over_control"])
def test_export_with_control_refuses_in_one_line_and_writes_nothing(
    run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    g = _grid(MAP_STATIONS)
    if case == "blunder":
        g[1, 1] += 1.0
    ctrl = _write_control(tmp_path / "c.csv", MAP_STATIONS, g)
    fmt = {
        "stl_float32": "stl",
        "plan": "plan",
        "blunder": "las",
        "no_out": "las",
        "over_control": "las",
    }[case]
    out = (
        []
        if case == "no_out"
        else ["-o", str(ctrl if case == "over_control" else tmp_path / f"grid.{fmt}"), "--force"]
    )
    before = ctrl.read_bytes()
    code, _, err = _muqi(capsys, "export", str(run), "--format", fmt, *out, "--control", str(ctrl))
    assert code != 0 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert {
        "stl_float32": "float32",
        "plan": "map frame",
        "blunder": "'S2'",
        "no_out": "give -o",
        "over_control": "would overwrite the control points",
    }[case] in err
    assert not any(
        (tmp_path / n).exists()
        for n in ("grid.stl", "grid.plan", "grid.las", "grid.las.control.json")
    )
    assert (
        not any((run / n).exists() for n in ("mesh.stl", "plan.pgm", "cloud.las"))
        and ctrl.read_bytes() == before
    )
