"""The `muqi` command on corrupted inputs: one line `muqi: error: ...`, the documented exit code
(2 config, 3 input; README "Hardening"), no traceback."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import main
from muqi_graph.errors import ExitCode

from . import cases


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(argv)
        raise SystemExit(0)
    out = capsys.readouterr()
    return int(exc.value.code or 0), out.out, out.err


def one_error_line(err: str, code: int, expected: int, names: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == expected, err
    assert len(lines) == 1 and lines[0].startswith("muqi: error: "), err
    assert names in lines[0] and "Traceback" not in err


@pytest.fixture(scope="module")
def broken_bag(bag_corpus, tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("cli") / "broken"
    shutil.copytree(bag_corpus.bag, bag)
    (mcap,) = bag.glob("*.mcap")
    mcap.write_bytes(bag_corpus.mcap_bytes[: len(bag_corpus.mcap_bytes) // 2])
    return bag


@pytest.mark.parametrize("verb", [["bag", "info"], ["process", "--no-recon", "-o", "RUN"]])
def test_corrupted_bag(broken_bag: Path, tmp_path: Path, capsys, verb: list[str]) -> None:
    argv = [str(tmp_path / "run") if a == "RUN" else a for a in verb]
    code, _, err = run(argv + [str(broken_bag)], capsys)
    one_error_line(err, code, 3, str(broken_bag))
    assert not (tmp_path / "run").exists()  # no half run folder


def test_corrupted_config(tmp_path: Path, capsys) -> None:
    p = tmp_path / "muqi.yaml"
    p.write_text("lidar:\n  rate_hz: [1, 2\n")
    code, _, err = run(["--config", str(p), "config", "dump"], capsys)
    one_error_line(err, code, ExitCode.CONFIG, f"{p}: not valid YAML at line")
    p.write_text("lidar:\n  rate_hz: -3\n")
    code, _, err = run(["--config", str(p), "config", "dump"], capsys)
    one_error_line(err, code, ExitCode.CONFIG, "field lidar.rate_hz")


def test_corrupted_route_g2o_and_carmen(tmp_path: Path, capsys) -> None:
    route = tmp_path / "route.yaml"
    route.write_text("waypoints:\n  - [1.0, nan]\n")
    code, _, err = run(
        ["simulate", "--world", "box", "--route", str(route), "-o", str(tmp_path / "b")], capsys
    )
    one_error_line(err, code, 3, f"{route}: waypoint 0")
    g2o = tmp_path / "g.g2o"
    g2o.write_text(cases.g2o_corpus().replace("EDGE_SE2 1 2 1", "EDGE_SE2 1 2 x"))
    code, _, err = run(["graph", "optimize", str(g2o), "-o", str(tmp_path / "o.g2o")], capsys)
    one_error_line(err, code, 3, f"{g2o}:6:")
    clf = tmp_path / "log.clf"
    clf.write_text("FLASER 3 1.0 1.0\nODOM 1 2\n")
    code, _, err = run(["slam2d", str(clf), "-o", str(tmp_path / "s"), "--quiet"], capsys)
    one_error_line(err, code, 3, str(clf))


def test_corrupted_mesh_in_a_real_process(tmp_path: Path) -> None:
    """A whole `muqi` process, so that anything a library writes to the terminal is seen: this
    ASCII STL made trimesh log a traceback before the fix."""
    p = tmp_path / "room.stl"
    p.write_bytes(
        cases.mutate_bytes(
            cases.mesh_corpus()[".stl-ascii"], 1872810737, 986416297, 790444289, 133894701
        )
    )
    broken = tmp_path / "broken.obj"
    broken.write_bytes(b"v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n")
    for mesh, code in ((p, None), (broken, 3)):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "cli.main",
                "simulate",
                "--world",
                str(mesh),
                "--duration",
                "0.2",
                "-o",
                str(tmp_path / f"bag-{mesh.stem}"),
            ],
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parents[2],
        )
        assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
        if code is not None:
            one_error_line(proc.stderr, proc.returncode, code, str(mesh))
