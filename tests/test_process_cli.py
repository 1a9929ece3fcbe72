"""`muqi process` and `muqi graph optimize`: run folders appear whole, bad input is one line."""

import json
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import BagWriter
from muqi_graph.io.trajectory import read_tum
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.world import load_world

from .conftest import short_config
from .test_cli import run

RUN_FILES = {
    "config.yaml",
    "trajectory_tum.txt",
    "sweeps_tum.txt",
    "poses_kitti.txt",
    "graph.g2o",
    "loops.csv",
    "metrics.json",
}


@pytest.fixture(scope="module")
def corridor_40s(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("proc") / "bag"
    run_mission(short_config(40.0), load_world("corridor"), None, out)
    return out


def test_process_writes_a_whole_run_folder(corridor_40s: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    code, stdout, _ = run(
        ["process", str(corridor_40s), "-o", str(out), "--no-recon", "--json"], capsys
    )
    assert code == 0
    assert RUN_FILES <= {p.name for p in out.iterdir()}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == json.loads(stdout)
    acc = metrics["accuracy"]
    # KISS-ICP and the graph beat wheel odometry on the same sweeps
    assert acc["sweep_ate_optimized"]["rmse"] < acc["sweep_ate_wheel_odometry"]["rmse"]
    t, xyz, q = read_tum(out / "trajectory_tum.txt")
    assert len(t) == metrics["scans"] and np.all(np.diff(t) > 0)
    assert len((out / "poses_kitti.txt").read_text().splitlines()) == metrics["sweeps"]
    # an existing run folder is refused, and left as it was
    before = (out / "metrics.json").read_text()
    code, _, err = run(["process", str(corridor_40s), "-o", str(out), "--no-recon"], capsys)
    assert code == 4 and "exists already" in err and (out / "metrics.json").read_text() == before


def test_process_bag_without_scans_fails_cleanly(tmp_path: Path, capsys) -> None:
    w = BagWriter(tmp_path / "noscan")
    w.add_topic("/muqi/events", rm.STRING)
    w.write("/muqi/events", 1_000_000_000, rm.string("{}"))
    w.close()
    out = tmp_path / "run"
    code, _, err = run(["process", str(tmp_path / "noscan"), "-o", str(out)], capsys)
    assert code == 3 and "topic /scan: not in the bag" in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob(".run.partial*"))


def test_graph_optimize_verb(tmp_path: Path, capsys) -> None:
    # a square of 4 poses with noisy odometry and one loop closure back to the start
    lines = [
        "VERTEX_SE2 0 0 0 0",
        "VERTEX_SE2 1 1.1 0 1.6",
        "VERTEX_SE2 2 1.0 1.1 3.1",
        "VERTEX_SE2 3 -0.1 1.0 -1.5",
    ]
    info = "100 0 0 100 0 1000"
    lines += [f"EDGE_SE2 {i} {i + 1} 1 0 1.5707963 {info}" for i in range(3)] + [
        f"EDGE_SE2 3 0 1 0 1.5707963 {info}"
    ]
    src = tmp_path / "square.g2o"
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "opt.g2o"
    code, stdout, _ = run(["graph", "optimize", str(src), "-o", str(out)], capsys)
    assert code == 0 and "converged" in stdout
    from muqi_graph.io.g2o import read_g2o

    g = read_g2o(out)
    assert np.allclose(g.poses[2][:2], (1.0, 1.0), atol=1e-3)
    code, _, err = run(
        ["graph", "optimize", str(tmp_path / "missing.g2o"), "-o", str(tmp_path / "x.g2o")], capsys
    )
    assert code == 3 and len(err.strip().splitlines()) == 1


def test_process_with_unusable_survey_control_fails_cleanly(
    corridor_40s: Path, tmp_path: Path, capsys
) -> None:
    """`muqi process --control` refusals end to end: stations from the corridor bag's ground truth (a
    drive along a line: refused as on a line, after the back end), a file without the grid columns
    (refused before it); one line each, no run folder. The accepted path: tests/test_control_graph.py
    and bench/mine_seeds.py."""
    from muqi_graph.eval.sources import read_bag_truth

    gt = read_bag_truth(corridor_40s).trajectory
    k = np.linspace(len(gt.t) * 0.1, len(gt.t) * 0.9, 4).astype(int)
    lines = ["name,stamp,grid_x,grid_y,grid_z"] + [
        f"S{i + 1},{gt.t[j]:.6f},{gt.xyz[j, 0]:.6f},{gt.xyz[j, 1]:.6f},{gt.xyz[j, 2]:.6f}"
        for i, j in enumerate(k)
    ]
    control = tmp_path / "stations.csv"
    control.write_text("\n".join(lines) + "\n")
    out = tmp_path / "run"
    code, _, err = run(
        ["process", str(corridor_40s), "-o", str(out), "--no-recon", "--control", str(control)],
        capsys,
    )
    assert (
        code == 3 and "on a line" in err and len(err.strip().splitlines()) == 1 and not out.exists()
    )
    control.write_text("name,stamp,grid_x\nS1,1.0,2.0\n")
    code, _, err = run(
        ["process", str(corridor_40s), "-o", str(out), "--no-recon", "--control", str(control)],
        capsys,
    )
    assert (
        code == 3 and "no column grid_y, grid_z" in err and str(control) in err and not out.exists()
    )
