"""Map placement by the trajectory fit (muqi_graph/eval/align.py): known transforms recovered."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.errors import InputError
from muqi_graph.eval.align import apply, principal_spread, trajectory_alignment
from muqi_graph.eval.ape_rpe import Trajectory
from muqi_graph.eval.map_metrics import MeshScene, evaluate_map, sample_surface
from muqi_graph.sim.worlds import build_world


def _T(rotvec_deg: tuple[float, float, float], t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def _moved(traj: Trajectory, T: np.ndarray) -> Trajectory:
    P = T @ traj.poses()
    return Trajectory(traj.t, P[:, :3, 3], Rotation.from_matrix(P[:, :3, :3]).as_quat(), traj.name)


def _loop(n: int = 400) -> Trajectory:
    """A 4 x 2 m rectangle driven in room A of the basement (world frame), z = 0."""
    s = np.linspace(0, 12, n, endpoint=False)
    x = np.interp(s, [0, 4, 6, 10, 12], [0.7, 4.7, 4.7, 0.7, 0.7])
    y = np.interp(s, [0, 4, 6, 10, 12], [-1.3, -1.3, 0.7, 0.7, -1.3])
    yaw = np.interp(s, [0, 4, 6, 10, 12], [0, 0, np.pi / 2, np.pi, 1.5 * np.pi])
    return Trajectory(
        s * 2.0, np.c_[x, y, np.zeros(n)], Rotation.from_euler("z", yaw[:, None]).as_quat(), "loop"
    )


def test_alignment_recovers_a_known_transform_of_cloud_and_trajectory() -> None:
    """The world's truth as seen from an odometry frame (T_world_odom known) with an estimate off by a
    known rigid error E: the fit gives T_world_fit = T_world_odom E^-1 and puts the cloud back on the
    world mesh; the bag's placement alone leaves it centimetres off."""
    w = build_world("basement")
    scene = MeshScene(w.vertices, w.triangles)
    surface, _ = sample_surface(w.vertices, w.triangles, 30_000, seed=3)
    T_wo = _T((0, 0, 30.0), (0.7, -1.3, 0.0))
    E = _T((0.2, -0.1, 1.5), (0.04, -0.03, 0.02))  # the estimate's error, odom frame
    gt_world = _loop()
    gt_odom = _moved(gt_world, np.linalg.inv(T_wo))
    est = _moved(gt_odom, E)
    cloud_odom = apply(E @ np.linalg.inv(T_wo), surface)

    al = trajectory_alignment(est, gt_odom, T_wo)
    np.testing.assert_allclose(al.T_world_fit, T_wo @ np.linalg.inv(E), atol=1e-9)
    np.testing.assert_allclose(apply(al.T_world_fit, cloud_odom), surface, atol=1e-8)
    d = al.to_dict()
    assert d["correction_rotation_deg"] == pytest.approx(
        np.degrees(np.linalg.norm(np.radians([0.2, -0.1, 1.5]))), abs=1e-6
    )
    assert d["associated_poses"] == len(gt_world)

    placed = evaluate_map(apply(T_wo, cloud_odom), scene, samples=10_000).figures
    aligned = evaluate_map(apply(al.T_world_fit, cloud_odom), scene, samples=10_000).figures
    own = evaluate_map(
        surface, scene, samples=10_000
    ).figures  # the true surface itself (float32 distances)
    assert aligned["cloud_to_mesh"]["rms_m"] == pytest.approx(
        own["cloud_to_mesh"]["rms_m"], abs=1e-6
    )
    assert aligned["cloud_to_mesh"]["rms_m"] < 1e-4
    assert placed["cloud_to_mesh"]["rms_m"] > 0.03  # 1.5 deg over a 10 m basement
    assert (
        aligned["completeness"] == own["completeness"]
    )  # 30 000 points: sparse, but all of them in place
    assert aligned["completeness"]["0.02"] > 5 * placed["completeness"]["0.02"]


def test_alignment_refuses_a_straight_line() -> None:
    n = 50
    line = Trajectory(
        np.arange(n) * 0.1,
        np.c_[np.linspace(0, 5, n), np.zeros(n), np.zeros(n)],
        np.tile([0, 0, 0, 1.0], (n, 1)),
        "line",
    )
    assert principal_spread(line.xyz)[1] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InputError, match="spans 0.000 m across its main direction"):
        trajectory_alignment(line, line, np.eye(4))


@pytest.fixture(scope="module")
def basement_l_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Noise-free 22 s drive round a corner of room A (an L: 1.6 m along x, 1.4 m along y)."""
    from muqi_graph.config import noise_free
    from muqi_graph.io.route import Waypoint
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world
    from tests.conftest import short_config

    out = tmp_path_factory.mktemp("basement_l") / "bag"
    run_mission(
        noise_free(short_config(22.0)),
        load_world("basement"),
        [Waypoint(2.3, -1.3), Waypoint(2.3, 0.1)],
        out,
    )
    return out


def test_evaluate_run_reports_placed_and_aligned_map(basement_l_bag: Path, tmp_path: Path) -> None:
    """A run whose trajectory and cloud carry the same known error E: ``map`` (placed by T_world_odom)
    shows it, ``map_aligned`` removes it (the cloud is the true surface 1 cm out), and the fit is the
    one the trajectory's APE used."""
    from muqi_graph.eval.run_eval import evaluate_run
    from muqi_graph.eval.sources import load_trajectory, read_bag_truth
    from muqi_graph.io.trajectory import write_tum
    from muqi_graph.recon.export import write_cloud_ply

    truth = read_bag_truth(basement_l_bag)
    E = _T((0.0, 0.0, 2.0), (0.05, 0.02, 0.0))
    gt = load_trajectory(basement_l_bag, odom_frame=True)
    assert principal_spread(gt.xyz)[1] > 0.2  # an L spans both directions
    est = _moved(gt, E)
    run = tmp_path / "run"
    run.mkdir()
    write_tum(run / "trajectory_tum.txt", np.round(est.t * 1e9).astype(np.int64), est.xyz, est.quat)
    w = build_world("basement")
    s, nrm = sample_surface(w.vertices, w.triangles, 60_000, seed=5)
    write_cloud_ply(run / "cloud.ply", apply(E @ np.linalg.inv(truth.T_world_odom), s - 0.01 * nrm))
    (run / "metrics.json").write_text(json.dumps({"bag": str(basement_l_bag)}), encoding="utf-8")

    ev = evaluate_run(run, samples=20_000)
    f = ev.figures
    assert (
        f["trajectory"]["ape_unaligned_m"]["rmse"] > 0.03
        and f["trajectory"]["ape_m"]["rmse"] < 1e-6
    )
    np.testing.assert_allclose(ev.alignment.T_align, ev.traj.T_align, atol=1e-12)
    np.testing.assert_allclose(
        ev.alignment.T_world_fit, truth.T_world_odom @ np.linalg.inv(E), atol=1e-6
    )
    assert f["map_aligned"]["cloud_to_mesh"]["p50_m"] == pytest.approx(0.01, abs=2e-4)
    assert (
        f["map"]["cloud_to_mesh"]["rms_m"] > 0.08
    )  # 2 deg about the start: up to 0.35 m at the far wall
    assert f["map_aligned"]["completeness"]["0.05"] > f["map"]["completeness"]["0.05"] + 0.3
    assert f["map_aligned"]["alignment"]["correction_yaw_deg"] == pytest.approx(-2.0, abs=1e-4)
    assert "T_world_odom" in f["map"]["placement"] and "fitted" in f["map_aligned"]["placement"]
    assert "map aligned to the ground truth" not in f["not_computed"]


def test_cli_map_with_traj_places_by_the_fit(basement_l_bag: Path, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from click.testing import CliRunner

    from cli.main import cli
    from muqi_graph.eval.sources import load_trajectory, read_bag_truth
    from muqi_graph.io.trajectory import write_tum
    from muqi_graph.recon.export import write_cloud_ply

    truth = read_bag_truth(basement_l_bag)
    E = _T((0.0, 0.0, -1.0), (0.0, 0.03, 0.0))
    est = _moved(load_trajectory(basement_l_bag, odom_frame=True), E)
    write_tum(tmp_path / "traj.txt", np.round(est.t * 1e9).astype(np.int64), est.xyz, est.quat)
    w = build_world("basement")
    s, _ = sample_surface(w.vertices, w.triangles, 30_000, seed=1)
    write_cloud_ply(tmp_path / "cloud.ply", apply(E @ np.linalg.inv(truth.T_world_odom), s))
    args = [
        "evaluate",
        "map",
        str(tmp_path / "cloud.ply"),
        "basement",
        "--bag",
        str(basement_l_bag),
        "--samples",
        "20000",
        "--json",
    ]
    r = CliRunner().invoke(cli, [*args, "--traj", str(tmp_path / "traj.txt")])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["cloud_to_mesh"]["rms_m"] < 1e-4 and d["alignment"][
        "correction_yaw_deg"
    ] == pytest.approx(1.0, abs=1e-4)
    placed = json.loads(CliRunner().invoke(cli, args).output)
    assert (
        placed["placement"] == "T_world_odom of the bag" and placed["cloud_to_mesh"]["rms_m"] > 0.02
    )
    from cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(
            [
                "evaluate",
                "map",
                str(tmp_path / "cloud.ply"),
                "basement",
                "--traj",
                str(tmp_path / "traj.txt"),
            ]
        )
    assert exc.value.code != 0 and "needs --bag" in capsys.readouterr().err
