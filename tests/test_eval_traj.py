"""ATE/RPE of muqi_graph.eval.ape_rpe against evo's Python API on the same TUM files (1e-6)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.errors import InputError
from muqi_graph.eval.ape_rpe import Trajectory, evaluate_trajectory, matching_indices
from muqi_graph.eval.sources import load_trajectory
from muqi_graph.io.trajectory import write_tum

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core import filters, lie_algebra, sync  # noqa: E402
from evo.tools import file_interface  # noqa: E402

TOL = 1e-6


def _write(path: Path, t: np.ndarray, xyz: np.ndarray, quat: np.ndarray) -> Path:
    write_tum(path, np.round(t * 1e9).astype(np.int64), xyz, quat)
    return path


def _pair(tmp_path: Path, seed: int = 0) -> tuple[Path, Path]:
    """A wavy 3D drive (ground truth, 20 Hz) and a drifting, noisy, rotated, time-jittered estimate
    (10 Hz plus a few extra stamps that match nothing) in another fixed frame."""
    rng = np.random.default_rng(seed)
    t_gt = 1000.0 + np.arange(0, 60, 0.05)
    s = t_gt - t_gt[0]
    xyz = np.c_[3 * np.sin(0.1 * s) + 0.1 * s, 2 * np.cos(0.13 * s), 0.2 * np.sin(0.3 * s)]
    rpy = np.c_[0.05 * np.sin(0.4 * s), 0.03 * np.cos(0.2 * s), 0.11 * s]
    q_gt = Rotation.from_euler("xyz", rpy).as_quat()
    gt = _write(tmp_path / "gt.txt", t_gt, xyz, q_gt)
    t_est = 1000.0 + np.arange(0, 60, 0.1) + rng.uniform(-0.004, 0.004, 600)
    t_est = np.sort(np.r_[t_est, [999.0, 1070.0]])
    s_e = t_est - 1000.0
    xyz_e = np.c_[
        3 * np.sin(0.1 * s_e) + 0.1 * s_e, 2 * np.cos(0.13 * s_e), 0.2 * np.sin(0.3 * s_e)
    ]
    xyz_e += np.cumsum(rng.normal(0, 0.003, (len(s_e), 3)), axis=0)
    R_e = Rotation.from_euler(
        "xyz", np.c_[0.05 * np.sin(0.4 * s_e), 0.03 * np.cos(0.2 * s_e), 0.11 * s_e]
    )
    R_e = R_e * Rotation.from_rotvec(rng.normal(0, 0.01, (len(s_e), 3)))
    G = Rotation.from_euler("xyz", [0.02, -0.01, 0.7])  # a different fixed frame
    est = _write(
        tmp_path / "est.txt", t_est, G.apply(xyz_e) + [1.0, -2.0, 0.3], (G * R_e).as_quat()
    )
    return est, gt


def _evo(est: Path, gt: Path, align: bool, delta: float) -> dict:
    ref = file_interface.read_tum_trajectory_file(str(gt))
    e = file_interface.read_tum_trajectory_file(str(est))
    ref, e = sync.associate_trajectories(ref, e, max_diff=0.01)
    if align:
        e.align(ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    out = {"ape": ape.get_all_statistics(), "n": ref.num_poses}
    for rel, key in (
        (evo_metrics.PoseRelation.translation_part, "rpe_t"),
        (evo_metrics.PoseRelation.rotation_angle_deg, "rpe_r"),
    ):
        rpe = evo_metrics.RPE(rel, delta=delta, delta_unit=evo_metrics.Unit.meters)
        rpe.process_data((ref, e))
        out[key] = rpe.get_all_statistics()
        out[key + "_n"] = len(rpe.error)
    out["ref"], out["est"] = ref, e
    return out


@pytest.mark.parametrize("align", ["se3", "none"])
@pytest.mark.parametrize("delta", [0.5, 2.0])
def test_ape_rpe_match_evo(tmp_path: Path, align: str, delta: float) -> None:
    est, gt = _pair(tmp_path)
    ours = evaluate_trajectory(
        load_trajectory(est), load_trajectory(gt), align, delta, "m"
    ).to_dict()
    ev = _evo(est, gt, align == "se3", delta)
    assert ours["associated_poses"] == ev["n"] == 600  # the two stray stamps match nothing
    for k in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        assert ours["ape_m"][k] == pytest.approx(ev["ape"][k], abs=TOL), k
        assert ours["rpe"]["translation_m"][k] == pytest.approx(ev["rpe_t"][k], abs=TOL), k
        assert ours["rpe"]["rotation_deg"][k] == pytest.approx(ev["rpe_r"][k], abs=TOL), k
    assert ours["rpe"]["pairs"] == ev["rpe_t_n"]
    if align == "none":  # the estimate is in another frame: unaligned APE is large
        assert ours["ape_m"]["rmse"] > 1.0
    else:
        assert ours["ape_m"]["rmse"] < 0.2


def test_rpe_per_time_is_evos_path_rule_on_time(tmp_path: Path) -> None:
    """Time pairs = evo's consecutive path filter run on a trajectory whose x is the time; the errors
    of those pairs = evo's rpe_base."""
    est, gt = _pair(tmp_path, seed=3)
    res = evaluate_trajectory(load_trajectory(est), load_trajectory(gt), "se3", 1.5, "s")
    ev = _evo(est, gt, True, 1.0)
    ref, e = ev["ref"], ev["est"]
    fake = [lie_algebra.se3(np.eye(3), np.array([ts, 0.0, 0.0])) for ts in e.timestamps]
    pairs = filters.filter_pairs_by_path(fake, 1.5)
    assert res.rpe_pairs == pairs
    E = [
        evo_metrics.RPE.rpe_base(ref.poses_se3[i], ref.poses_se3[j], e.poses_se3[i], e.poses_se3[j])
        for i, j in pairs
    ]
    np.testing.assert_allclose(res.rpe_trans, [np.linalg.norm(x[:3, 3]) for x in E], atol=TOL)
    np.testing.assert_allclose(
        res.rpe_rot_deg, [lie_algebra.so3_log_angle(x[:3, :3], True) for x in E], atol=TOL
    )


def test_association_matches_evo_on_ties_and_edges() -> None:
    from evo.core.sync import matching_time_indices

    rng = np.random.default_rng(1)
    long_t = np.sort(rng.uniform(0, 10, 300).round(3))
    short_t = np.r_[rng.uniform(-0.1, 10.1, 200).round(3), long_t[:5] + 0.0005, [-0.005, 10.5]]
    a, b = matching_indices(short_t, long_t, 0.01)
    ea, eb = matching_time_indices(short_t, long_t, 0.01)
    assert list(a) == list(ea) and list(b) == list(eb)


def test_bag_ground_truth(corridor_bag, tmp_path: Path) -> None:  # noqa: ANN001
    """The bag's ground truth read directly equals evo reading it as TUM."""
    bag, _ = corridor_bag
    gt = load_trajectory(bag)
    assert len(gt) > 10
    p = _write(tmp_path / "gt.txt", gt.t, gt.xyz, gt.quat)
    noisy = Trajectory(
        gt.t, gt.xyz + np.random.default_rng(0).normal(0, 0.01, gt.xyz.shape), gt.quat
    )
    e = _write(tmp_path / "e.txt", noisy.t, noisy.xyz, noisy.quat)
    ours = evaluate_trajectory(load_trajectory(e), gt, "se3", 0.5, "m").to_dict()
    ev = _evo(e, p, True, 0.5)
    assert ours["ape_m"]["rmse"] == pytest.approx(ev["ape"]["rmse"], abs=TOL)
    assert ours["rpe"]["translation_m"]["rmse"] == pytest.approx(ev["rpe_t"]["rmse"], abs=TOL)


def test_bad_inputs(tmp_path: Path) -> None:
    a = Trajectory(np.arange(5.0), np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)), "a")
    b = Trajectory(np.arange(5.0) + 100, np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)), "b")
    with pytest.raises(InputError, match="no timestamps match"):
        evaluate_trajectory(a, b)
    with pytest.raises(InputError, match="no pose pair"):
        evaluate_trajectory(a, a, "none", 1.0, "m")  # it never moves
    res = evaluate_trajectory(a, a, "none", 1.0, "m", rpe_required=False)  # what evaluate run does
    assert "no pose pair" in res.extra["rpe_not_computed"] and res.to_dict()["rpe"]["pairs"] == 0
    assert res.to_dict()["ape_m"]["rmse"] == 0.0
    with pytest.raises(InputError, match="not found"):
        load_trajectory(tmp_path / "missing.txt")


def test_cli_traj(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cli.main import cli

    est, gt = _pair(tmp_path)
    out = tmp_path / "ev"
    r = CliRunner().invoke(cli, ["evaluate", "traj", str(est), str(gt), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "APE [m]" in r.output and "RPE trans" in r.output
    d = json.loads((out / "metrics.json").read_text())
    ev = _evo(est, gt, True, 1.0)
    assert d["ape_m"]["rmse"] == pytest.approx(ev["ape"]["rmse"], abs=TOL)
    for name in ("trajectory.png", "ape.png", "rpe_hist.png"):
        assert (out / name).stat().st_size > 5000
