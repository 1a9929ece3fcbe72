"""``muqi export``: outputs, and bad input as one line, a non-zero exit and nothing overwritten."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cli.export_cmd import export
from cli import main as cli_main
from muqi_graph.recon.export import write_cloud_ply, write_mesh_ply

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
    write_cloud_ply(r / "cloud.ply", pts, None, np.ones(len(pts), int))
    m = trimesh.creation.box(extents=(2, 2, 2))
    write_mesh_ply(r / "mesh.ply", np.asarray(m.vertices), np.asarray(m.faces))
    (r / "trajectory_tum.txt").write_text("# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n")
    return r


def test_export_every_format(run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for fmt, name in (("las", "cloud.las"), ("obj", "mesh.obj"), ("stl", "mesh.stl"), ("plan", "plan.pgm")):
        code, out, _ = _muqi(capsys, "export", str(run), "--format", fmt)
        assert code == 0 and (run / name).is_file() and name in out
    code, _, _ = _muqi(capsys, "export", str(run), "--format", "ply", "-o", str(run / "copy.ply"))
    assert code == 0 and (run / "copy.ply").is_file()


@pytest.mark.parametrize("case", ["no_dir", "no_cloud", "bad_format", "no_mesh"])
def test_bad_input_one_line(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str) -> None:
    fmt = "las"
    target = run
    if case == "no_dir":
        target = tmp_path / "nothing"
    elif case == "no_cloud":
        (run / "cloud.ply").unlink()
    elif case == "bad_format":
        fmt = "e57"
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
    code, _, err = _muqi(capsys, "export", str(run), "--format", "ply", "-o", str(run / "cloud.ply"))
    assert code == 4 and err.count("\n") == 1
    code, _, err = _muqi(capsys, "export", str(run), "--format", "ply")
    assert code == 4 and err.count("\n") == 1
    code, _, _ = _muqi(capsys, "export", str(run), "--format", "las", "--force")
    assert code == 0 and (run / "cloud.las").read_bytes()[:4] == b"LASF"
