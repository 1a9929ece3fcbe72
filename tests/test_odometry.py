"""KISS-ICP odometry adapter: synthetic rooms, guards against KISS-ICP's failure modes, a short mission."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.backend.odometry import IcpOdometryResult, relative_poses, run_kiss_icp
from muqi_graph.backend.settings import KissConfig
from muqi_graph.backend.sweeps import Sweep, invert, pose_at
from muqi_graph.errors import InputError
from muqi_graph.geometry import se3_power

from .conftest import short_config

ROOT = Path(__file__).resolve().parents[1]


def _T(xyz=(0.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = xyz
    return T


def _room(rng: np.random.Generator, n: int = 10000) -> np.ndarray:
    """Points on a 7 x 5 x 2.5 m box room with a pillar and a crate (breaks the box's symmetry), m."""
    lo, hi = np.array([-3.0, -2.0, 0.0]), np.array([4.0, 3.0, 2.5])
    faces = []
    for axis in range(3):
        for bound in (lo, hi):
            p = rng.uniform(lo, hi, (n // 8, 3))
            p[:, axis] = bound[axis]
            faces.append(p)
    # pillar 0.4 x 0.4 m at (2, -1), floor to ceiling; crate 1 x 0.6 x 0.8 m at (-1.5, 1.5)
    for cx, cy, sx, sy, h in ((2.0, -1.0, 0.4, 0.4, 2.5), (-1.5, 1.5, 1.0, 0.6, 0.8)):
        p = rng.uniform([cx - sx / 2, cy - sy / 2, 0.0], [cx + sx / 2, cy + sy / 2, h], (n // 8, 3))
        side = rng.integers(0, 4, len(p))
        p[side == 0, 0] = cx - sx / 2
        p[side == 1, 0] = cx + sx / 2
        p[side == 2, 1] = cy - sy / 2
        p[side == 3, 1] = cy + sy / 2
        faces.append(p)
    return np.concatenate(faces)


def _sweep(
    k: int,
    points: np.ndarray,
    T_odom: np.ndarray,
    times: np.ndarray | None = None,
    t_ref: float = 0.0,
    duration: float = 1.0,
) -> Sweep:
    times = np.zeros(len(points)) if times is None else times
    return Sweep(
        k,
        t_ref,
        t_ref - duration / 2,
        t_ref + duration / 2,
        (k, k + 1),
        points,
        np.zeros_like(points),
        times,
        T_odom,
    )


def _observe(
    T_world_base: np.ndarray, cloud: np.ndarray, rng: np.random.Generator, noise: float = 0.003
) -> np.ndarray:
    Ti = invert(T_world_base)
    return cloud @ Ti[:3, :3].T + Ti[:3, 3] + rng.normal(0.0, noise, cloud.shape)


def _rot_err_deg(T: np.ndarray) -> float:
    return float(np.rad2deg(np.linalg.norm(Rotation.from_matrix(T[:3, :3]).as_rotvec())))


# a short 3D trajectory inside the room: steps of 0.15-0.3 m and a few degrees, some roll/pitch
TRUE_STEPS = [
    _T((0.3, 0.0, 0.0), (0, 0, 3)),
    _T((0.25, 0.05, 0.01), (0.5, 0, 4)),
    _T((0.2, -0.05, 0.0), (0, -0.5, -5)),
    _T((0.3, 0.02, -0.01), (0, 0, 2)),
    _T((0.15, 0.0, 0.0), (0, 0, 8)),
]


def _true_poses() -> list[np.ndarray]:
    poses = [_T((-1.0, 0.2, 0.3), (0, 0, 10))]
    for step in TRUE_STEPS:
        poses.append(poses[-1] @ step)
    return poses


@pytest.mark.parametrize("prior", [True, False])
def test_synthetic_room_recovers_motion(prior: bool) -> None:
    rng = np.random.default_rng(1)
    truth = _true_poses()
    # wheel odometry with a few cm / a degree of error per step
    odom = [np.eye(4)]
    for step in TRUE_STEPS:
        odom.append(
            odom[-1] @ step @ _T(rng.normal(0, 0.03, 3) * [1, 1, 0], (0, 0, rng.normal(0, 1.0)))
        )
    sweeps = [
        _sweep(k, _observe(T, _room(rng), rng), odom[k], t_ref=float(k))
        for k, T in enumerate(truth)
    ]
    res = run_kiss_icp(sweeps, KissConfig(), odometry_prior=prior)
    assert isinstance(res, IcpOdometryResult)
    assert all(res.used) and len(res.poses) == len(sweeps)
    assert np.allclose(res.poses[0], np.eye(4))
    for k, (est, true) in enumerate(zip(relative_poses(res.poses), relative_poses(truth))):
        err = invert(true) @ est
        assert np.linalg.norm(err[:3, 3]) < 0.006, f"step {k}: translation error {err[:3, 3]}"
        assert _rot_err_deg(err) < 0.3, f"step {k}: rotation error {_rot_err_deg(err):.3f} deg"
    assert res.fitness[0] != res.fitness[0]  # NaN: nothing to compare the first sweep with
    assert all(0.5 < f <= 1.0 for f in res.fitness[1:]), res.fitness
    assert res.seconds >= res.kiss_seconds > 0


def test_kiss_deskew_gives_t_ref_poses() -> None:
    """Raw points (each in base_link at its own time), a constant twist within each sweep and a
    speed that changes between sweeps: KISS-ICP's deskew with the odometry as predictor, and the
    conversion of its end-of-sweep poses, give the t_ref poses."""
    rng = np.random.default_rng(2)
    steps = [
        _T((v, 0.0, 0.0), (0, 0, yaw))
        for v, yaw in ((0.1, 0), (0.2, 2), (0.3, 4), (0.3, 6), (0.2, 4), (0.1, 2))
    ]  # motion per 1 s sweep
    start = _T((-1.0, 0.0, 0.3))
    sweeps, truth, ends = [], [], []
    T_ref = start
    for k, step in enumerate(steps):
        if k:
            T_ref = T_ref @ se3_power(steps[k - 1], 0.5) @ se3_power(step, 0.5)
        cloud = _room(rng)
        tau = rng.uniform(-0.5, 0.5, len(cloud))  # beam times relative to t_ref
        pts = np.empty_like(cloud)
        for lo in np.linspace(-0.5, 0.5, 101)[:-1]:  # group beams in 10 ms bins for speed
            sel = (tau >= lo) & (tau < lo + 0.01)
            tau[sel] = lo + 0.005
            pts[sel] = _observe(T_ref @ se3_power(step, lo + 0.005), cloud[sel], rng)
        truth.append(T_ref)
        ends.append(T_ref @ se3_power(step, 0.5))
        sweeps.append(_sweep(k, pts, invert(start) @ T_ref, tau, t_ref=float(k), duration=1.0))
    res = run_kiss_icp(sweeps, KissConfig(), odometry_prior=True, deskew="kiss")
    assert all(res.used) and all(res.deskewed)
    for k, est in enumerate(res.poses):
        err = invert(invert(truth[0]) @ truth[k]) @ est
        assert np.linalg.norm(err[:3, 3]) < 0.015, f"sweep {k}: {err[:3, 3]}"
        assert _rot_err_deg(err) < 0.3
    # KISS-ICP's own poses refer to the sweep ends; taken as t_ref poses they would be off
    naive = [invert(ends[0]) @ E for E in ends]
    off = max(
        np.linalg.norm((invert(invert(truth[0]) @ T) @ N)[:3, 3]) for T, N in zip(truth, naive)
    )
    assert off > 0.04


def test_empty_sweep_list_raises() -> None:
    with pytest.raises(InputError, match="no sweeps"):
        run_kiss_icp([], KissConfig())


def test_bad_shapes_raise() -> None:
    rng = np.random.default_rng(0)
    pts = _observe(np.eye(4), _room(rng, 4000), rng)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        run_kiss_icp([_sweep(0, pts[:, :2], np.eye(4))], KissConfig())
    with pytest.raises(InputError, match="times"):
        run_kiss_icp([_sweep(0, pts, np.eye(4), times=np.zeros(10))], KissConfig(), deskew="kiss")


def test_tiny_sweep_is_skipped_and_predicted() -> None:
    rng = np.random.default_rng(3)
    truth = _true_poses()[:4]
    odom = [invert(truth[0]) @ T for T in truth]
    sweeps = [
        _sweep(k, _observe(T, _room(rng), rng), odom[k], t_ref=float(k))
        for k, T in enumerate(truth)
    ]
    sweeps[2].points = sweeps[2].points[:5]
    sweeps[2].times = sweeps[2].times[:5]
    for prior in (True, False):
        res = run_kiss_icp(sweeps, KissConfig(), odometry_prior=prior)
        assert res.used == [True, True, False, True]
        assert res.points[2] == 5
        assert np.isnan(res.fitness[2]) and np.isnan(res.sigma[2])
        if prior:  # predicted from wheel odometry (exact here)
            assert np.allclose(res.poses[2], odom[2], atol=0.01)
        else:  # constant velocity: sweep 1's motion once more
            expected = res.poses[1] @ relative_poses(res.poses[:2])[0]
            assert np.allclose(res.poses[2], expected, atol=1e-9)
        # the next sweep registers normally
        assert np.linalg.norm(res.poses[3][:3, 3] - odom[3][:3, 3]) < 0.01


def test_nan_and_out_of_range_points_are_dropped() -> None:
    rng = np.random.default_rng(4)
    truth = _true_poses()[:3]
    odom = [invert(truth[0]) @ T for T in truth]
    sweeps = []
    for k, T in enumerate(truth):
        pts = _observe(T, _room(rng), rng)
        bad = rng.random(len(pts)) < 0.1
        pts[bad] = np.nan
        pts[:50] = np.inf
        pts[50:100] = 0.01  # inside min_range: the robot's own body
        sweeps.append(_sweep(k, pts, odom[k], t_ref=float(k)))
    for deskew in ("ours", "kiss"):
        res = run_kiss_icp(sweeps, KissConfig(), deskew=deskew)
        n_ok = np.sum(np.all(np.isfinite(sweeps[0].points), axis=1)) - 50
        assert res.points[0] <= n_ok
        assert all(res.used)
        assert all(np.all(np.isfinite(T)) for T in res.poses)
        assert np.linalg.norm(res.poses[2][:3, 3] - odom[2][:3, 3]) < 0.01


def _run_isolated(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter: a KISS-ICP abort kills that one, not pytest."""
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )


def test_kiss_icp_aborts_on_equal_timestamps() -> None:
    """Pins the failure mode the adapter guards against (KISS-ICP 1.3.0): if this ever starts to
    pass cleanly, the guard is harmless; if the behaviour moves, revisit ``_prepare``."""
    proc = _run_isolated("""
        import numpy as np
        from kiss_icp.pybind import kiss_icp_pybind as k
        delta = np.eye(4); delta[0, 3] = 0.5
        pre = k._Preprocessor(10.0, 0.1, True, 0)
        pre._preprocess(k._Vector3dVector(np.ones((100, 3))), np.full(100, 0.3), delta)
        print("survived")
    """)
    assert proc.returncode != 0 or "survived" not in proc.stdout


def test_kiss_icp_deskews_into_the_last_stamp_frame() -> None:
    """KISS-ICP 1.3.0 moves a point with normalised stamp s by exp((s - 1) log(delta)); the
    adapter's conversion of its poses to t_ref relies on it."""
    proc = _run_isolated("""
        import numpy as np
        from kiss_icp.pybind import kiss_icp_pybind as k
        delta = np.eye(4); delta[0, 3] = 0.5
        pre = k._Preprocessor(10.0, 0.1, True, 0)
        out = np.asarray(pre._preprocess(k._Vector3dVector(np.tile([1.0, 0, 0], (3, 1))),
                                         np.array([10.0, 15.0, 20.0]), delta))
        print(repr(out[:, 0].round(6).tolist()))
    """)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[0.5, 0.75, 1.0]"


def test_equal_timestamps_in_kiss_mode_do_not_abort() -> None:
    proc = _run_isolated("""
        import numpy as np
        from muqi_graph.backend.odometry import run_kiss_icp
        from muqi_graph.backend.sweeps import Sweep
        from muqi_graph.config import KissConfig
        rng = np.random.default_rng(0)
        pts = rng.uniform([-3, -3, -1], [3, 3, 2], (2000, 3))
        step = np.eye(4); step[0, 3] = 0.1
        sweeps = [Sweep(k, float(k), k - 0.5, k + 0.5, (k, k + 1), pts - [0.1 * k, 0, 0], pts * 0,
                        np.full(len(pts), 0.25), np.linalg.matrix_power(step, k)) for k in range(3)]
        res = run_kiss_icp(sweeps, KissConfig(), deskew="kiss", odometry_prior=True)
        print("ok", res.used, res.deskewed)
    """)
    assert proc.returncode == 0, f"process died (rc {proc.returncode}): {proc.stderr[-500:]}"
    assert "ok [True, True, True] [False, False, False]" in proc.stdout


def test_epoch_scale_times_are_normalised() -> None:
    rng = np.random.default_rng(5)
    truth = _true_poses()[:3]
    odom = [invert(truth[0]) @ T for T in truth]
    sweeps = []
    for k, T in enumerate(truth):
        pts = _observe(T, _room(rng), rng)
        ns = (
            1_767_225_600_000_000_000 + k * 1_000_000_000 + rng.integers(0, 1_000_000_000, len(pts))
        )
        sweeps.append(_sweep(k, pts, odom[k], times=ns.astype(np.int64), t_ref=float(k)))
    with pytest.warns(UserWarning, match="epoch-scale"):
        res = run_kiss_icp(sweeps, KissConfig(), deskew="kiss")
    assert all(res.used) and all(np.all(np.isfinite(T)) for T in res.poses)


def test_relative_poses() -> None:
    poses = _true_poses()
    rel = relative_poses(poses)
    assert len(rel) == len(poses) - 1
    for step, r in zip(TRUE_STEPS, rel):
        assert np.allclose(step, r)
    assert relative_poses([np.eye(4)]) == []


# ---------------------------------------------------------------------------------------------
# a short simulated corridor mission with the default noise


@pytest.fixture(scope="module")
def corridor_mission(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    from muqi_graph.backend.ingest import read_mission
    from muqi_graph.backend.sweeps import assemble_sweeps
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world

    cfg = short_config(45.0)
    out = tmp_path_factory.mktemp("odo_corridor") / "bag"
    run_mission(cfg, load_world("corridor"), None, out)
    m = read_mission(out)
    T_base_motor = m.static_tf[("base_link", "tilt_motor")]
    d = m.static_tf[("tilt_link", "laser")][2, 3]
    sweeps, _ = assemble_sweeps(m, T_base_motor, d, cfg.sweeps)
    return cfg, m, sweeps


def _errors(poses: list[np.ndarray], sweeps: list[Sweep], gt) -> np.ndarray:  # noqa: ANN001
    """Translation errors (m) after aligning the first pose to the ground truth at its time."""
    truth = [pose_at(gt, s.t_ref) for s in sweeps]
    A = truth[0] @ invert(poses[0])
    return np.array([np.linalg.norm((A @ P)[:3, 3] - T[:3, 3]) for P, T in zip(poses, truth)])


def test_corridor_mission_beats_wheel_odometry(corridor_mission) -> None:  # noqa: ANN001
    cfg, m, sweeps = corridor_mission
    assert len(sweeps) >= 4
    res = run_kiss_icp(sweeps, cfg.kiss, odometry_prior=True)
    assert all(res.used)
    kiss_err = _errors(res.poses, sweeps, m.ground_truth)
    odom_err = _errors([s.T_odom_ref for s in sweeps], sweeps, m.ground_truth)
    msg = (
        f"final error KISS {kiss_err[-1]:.3f} m vs wheel odometry {odom_err[-1]:.3f} m "
        f"(RMSE {np.sqrt(np.mean(kiss_err**2)):.3f} vs {np.sqrt(np.mean(odom_err**2)):.3f} m, "
        f"{len(sweeps)} sweeps)"
    )
    print(msg)
    assert kiss_err[-1] < odom_err[-1], msg


def test_kiss_config_carries_our_settings_one_thread_and_the_convergence() -> None:
    """The KISS-ICP configuration: one thread (determinism), our map and range settings, and
    ``KISS_CONVERGENCE`` as its stopping criterion."""
    from muqi_graph.backend import odometry

    cfg = KissConfig(voxel_size=0.07, max_points_per_voxel=13, max_range=5.5)
    k = odometry.kiss_config(cfg, deskew=False)
    assert k.registration.max_num_threads == 1
    assert k.registration.convergence_criterion == odometry.KISS_CONVERGENCE
    assert (k.mapping.voxel_size, k.mapping.max_points_per_voxel) == (0.07, 13)
    assert (k.data.max_range, k.data.deskew) == (5.5, False)
