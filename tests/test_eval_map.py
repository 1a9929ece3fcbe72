"""Map metrics, dimension checks and the run evaluator on synthetic maps with known answers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.eval.dimensions import dimension_checks
from muqi_graph.eval.map_metrics import MeshScene, evaluate_map, sample_surface
from muqi_graph.eval.run_eval import evaluate_run, loop_figures
from muqi_graph.eval.sources import load_trajectory
from muqi_graph.io.trajectory import write_tum
from muqi_graph.recon.export import write_cloud_ply
from muqi_graph.sim.worlds import build_world


def _box_cloud(offset: float, n: int = 60_000, seed: int = 5) -> tuple[np.ndarray, MeshScene]:
    """Points on the box's surface moved ``offset`` m *out* of the free space (normals point in)."""
    w = build_world("box")
    s, nrm = sample_surface(w.vertices, w.triangles, n, seed)
    return s - offset * nrm, MeshScene(w.vertices, w.triangles)


def test_cloud_to_mesh_and_completeness_known_offset() -> None:
    pts, scene = _box_cloud(0.01)
    ev = evaluate_map(pts, scene, samples=20_000).figures
    c = ev["cloud_to_mesh"]
    # every point is 1 cm off a face; near edges the nearest face can be the other one (closer)
    assert c["p50_m"] == pytest.approx(0.01, abs=1e-4)
    assert c["max_m"] <= 0.01 + 1e-5 and c["rms_m"] == pytest.approx(0.01, abs=5e-4)
    comp = ev["completeness"]
    assert comp["0.02"] > 0.99 and comp["0.1"] == 1.0
    ev0 = evaluate_map(pts, scene, tolerances=(0.005,), samples=20_000).figures
    assert ev0["completeness"]["0.005"] < 0.02  # the cloud sits 1 cm off: nothing within 5 mm


def test_half_a_cloud_is_half_complete() -> None:
    pts, scene = _box_cloud(0.0, n=100_000)
    half = pts[pts[:, 0] < 0.0]
    comp = evaluate_map(half, scene, tolerances=(0.02,), samples=20_000).figures["completeness"][
        "0.02"
    ]
    assert comp == pytest.approx(0.5, abs=0.03)


def test_mesh_to_mesh_of_the_truth_itself_is_zero() -> None:
    w = build_world("box")
    pts, scene = _box_cloud(0.0)
    f = evaluate_map(pts, scene, mesh=(w.vertices, w.triangles), samples=20_000).figures
    assert f["mesh_to_truth"]["max_m"] < 1e-5
    assert f["mesh_completeness"]["0.02"] == 1.0
    f2 = evaluate_map(
        pts, scene, mesh=(w.vertices + [0, 0, 0.03], w.triangles), samples=20_000
    ).figures
    assert f2["mesh_to_truth"]["max_m"] == pytest.approx(0.03, abs=1e-4)  # a 3 cm lift


def test_dimension_checks_box_grown_by_two_cm() -> None:
    pts, _ = _box_cloud(0.01)
    rows, walls = dimension_checks(pts, "box")
    by = {r["name"]: r for r in rows}
    for name, nominal in (("length", 0.88), ("width", 0.51), ("height", 0.60)):
        assert by[name]["nominal_m"] == pytest.approx(nominal)
        assert by[name]["error_m"] == pytest.approx(0.02, abs=1e-3), name
    assert len(walls) == 6 and all(len(r) > 100 for r in walls.values())
    rows, _ = dimension_checks(pts[pts[:, 0] < 0.3], "box")  # the +x wall is missing
    assert {r["name"]: r["measured_m"] for r in rows}["length"] is None
    assert dimension_checks(pts, "mine") == ([], {})


def test_basement_checks_on_the_true_surface() -> None:
    w = build_world("basement")
    s, _ = sample_surface(w.vertices, w.triangles, 400_000, 1)
    rows, _ = dimension_checks(s, "basement")
    assert len(rows) == 7
    for r in rows:
        assert r["error_m"] == pytest.approx(0.0, abs=2e-3), r


def test_loop_figures() -> None:
    rows = [
        {"accepted": "1", "truth_error_m": "0.02", "truth_error_deg": "0.5"},
        {"accepted": "1", "truth_error_m": "0.50", "truth_error_deg": "0.5"},
        {"accepted": "0", "truth_error_m": "0.03", "truth_error_deg": "0.2"},
        {"accepted": "0", "truth_error_m": "1.0", "truth_error_deg": "9"},
    ]
    f = loop_figures(rows)
    assert (f["true_accepted"], f["false_accepted"], f["true_candidates"]) == (1, 1, 2)
    assert f["precision"] == 0.5 and f["recall"] == 0.5
    assert "not_computed" in loop_figures(
        [{"accepted": "1", "truth_error_m": "", "truth_error_deg": ""}]
    )


def _fake_run(tmp: Path, bag: Path) -> Path:
    """A run folder whose trajectory is the bag's ground truth and whose cloud is the box's surface
    1 cm out, both in the odom frame."""
    run = tmp / "run"
    run.mkdir()
    gt = load_trajectory(bag, odom_frame=True)
    write_tum(run / "trajectory_tum.txt", np.round(gt.t * 1e9).astype(np.int64), gt.xyz, gt.quat)
    pts, _ = _box_cloud(0.01)
    write_cloud_ply(run / "cloud.ply", pts)
    (run / "loops.csv").write_text(
        "i,j,source,accepted,reason,fitness,inlier_rmse,overlap,t_i,t_j,truth_error_m,"
        "truth_error_deg\n0,3,radius,1,ok,0.9,0.01,0.8,0,3,0.01,0.2\n",
        encoding="utf-8",
    )
    (run / "metrics.json").write_text(json.dumps({"bag": str(bag)}), encoding="utf-8")
    return run


def test_evaluate_run_with_and_without_ground_truth(box_drive_bag, tmp_path: Path) -> None:  # noqa: ANN001
    bag, _ = box_drive_bag
    run = _fake_run(tmp_path, bag)
    ev = evaluate_run(run, samples=20_000)
    f = ev.figures
    assert f["trajectory"]["ape_m"]["rmse"] < 1e-6
    assert f["loops"]["precision"] == 1.0
    assert f["map"]["world"] == "box"
    assert f["map"]["cloud_to_mesh"]["p50_m"] == pytest.approx(0.01, abs=2e-4)
    assert {r["name"]: r["error_m"] for r in f["map"]["dimensions"]}["length"] == pytest.approx(
        0.02, abs=1e-3
    )
    assert f["map"]["completeness_of"] == "seen surface"
    assert set(f["not_computed"]) == {
        "mesh-to-mesh",
        "map aligned to the ground truth",
        "online: coverage over time",
        "online: PF pose error",
    }
    assert "muqi evaluate pf" in f["not_computed"]["online: PF pose error"]
    assert f["online"]["collisions"]["count"] == 0
    assert (
        "across its main direction" in f["not_computed"]["map aligned to the ground truth"]
    )  # a line and a turn
    from muqi_graph.eval.run_eval import evaluate_placement
    from muqi_graph.eval.sources import read_bag_truth

    truth = read_bag_truth(bag)
    placed = evaluate_placement(run, truth, truth.T_world_odom, samples=20_000)
    assert placed == {
        k: v for k, v in f["map"].items() if k != "placement"
    }  # the same placement, the same figures
    moved = truth.T_world_odom.copy()
    moved[0, 3] += 0.05
    shifted = evaluate_placement(run, truth, moved, samples=20_000)
    assert (
        shifted["cloud_to_mesh"]["rms_m"] > placed["cloud_to_mesh"]["rms_m"] + 0.01
    )  # 5 cm off: the end walls further
    (run / "metrics.json").write_text("{}", encoding="utf-8")  # no bag known
    f = evaluate_run(run).figures
    assert "trajectory" not in f and "map" not in f and f["loops"]["accepted"] == 1
    assert (
        "no bag given" in f["not_computed"]["trajectory"]
        and "no bag given" in f["not_computed"]["map"]
    )
    (run / "metrics.json").write_text(json.dumps({"bag": str(tmp_path / "gone")}), encoding="utf-8")
    assert "is not there" in evaluate_run(run).figures["not_computed"]["map"]
    (run / "metrics.json").write_text(
        json.dumps({"bag": str(run / "cloud.ply")}), encoding="utf-8"
    )  # not a bag
    f = evaluate_run(run).figures
    assert "cannot open bag" in f["not_computed"]["trajectory"] and f["loops"]["accepted"] == 1
    gt = load_trajectory(
        bag, odom_frame=True
    )  # an estimate from another time: nothing to associate
    write_tum(
        run / "trajectory_tum.txt",
        np.round((gt.t + 1000.0) * 1e9).astype(np.int64),
        gt.xyz,
        gt.quat,
    )
    f = evaluate_run(run, bag, samples=20_000).figures
    assert "no timestamps match" in f["not_computed"]["trajectory"] and "map" in f


def test_cli_evaluate_run_names_what_is_missing(box_drive_bag, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from click.testing import CliRunner

    from cli.main import cli

    bag, _ = box_drive_bag
    run = _fake_run(tmp_path, bag)
    (run / "metrics.json").write_text("{}", encoding="utf-8")
    r = CliRunner().invoke(cli, ["evaluate", "run", str(run)])
    assert r.exit_code == 0, r.output
    assert "not computed: trajectory: no bag given" in r.output
    r = CliRunner().invoke(
        cli, ["evaluate", "run", str(run), "--bag", str(bag), "--samples", "20000"]
    )
    assert r.exit_code == 0, r.output
    assert "APE [m]" in r.output and "length" in r.output
    assert (run / "eval" / "walls_hist.png").stat().st_size > 5000
    from cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "run", str(tmp_path)])
    assert exc.value.code == 3
    assert "not a run folder" in capsys.readouterr().err


def test_plan_slice_dimensions_of_the_true_basement() -> None:
    """Points sampled on the true basement surface: every horizontal check measured on the 1 m
    slice within 2 mm; a cloud shifted 1 cm along x keeps lengths (a translation) exactly."""
    from muqi_graph.eval.dimensions import plan_dimension_checks
    from muqi_graph.eval.map_metrics import sample_surface
    from muqi_graph.sim.world import builtin_world

    w = builtin_world("basement")
    pts = sample_surface(w.vertices, w.triangles, 400_000, seed=1)[0]
    rows = plan_dimension_checks(pts, "basement", 1.0, 0.10)
    assert {r["name"] for r in rows} == {
        "room_a_length",
        "room_a_width",
        "room_b_length",
        "room_b_width",
        "corridor_width",
        "total_length",
    }
    for r in rows:
        assert r["measured_m"] is not None and abs(r["error_m"]) < 0.002, r
    shifted = plan_dimension_checks(pts + [0.01, 0.0, 0.0], "basement", 1.0, 0.10)
    for a, b in zip(rows, shifted):
        assert abs(a["measured_m"] - b["measured_m"]) < 0.002
    assert all(r["measured_m"] is None for r in plan_dimension_checks(pts, "basement", 3.0, 0.10))
