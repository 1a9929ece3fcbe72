"""Loop closure: Scan Context, candidates, verification, and detection on a simulated basement."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from muqi_graph.backend import loops
from muqi_graph.backend import scan_context as sc
from muqi_graph.backend.settings import LoopConfig
from muqi_graph.backend.sweeps import Sweep, invert, pose_at
from muqi_graph.geometry import planar_pose, rot_z, transform
from tests.conftest import short_config, simulated_sweeps


def _errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    E = invert(T_true) @ T_est
    return float(np.linalg.norm(E[:3, 3])), loops.rotation_angle_deg(E)


def _sweep(points: np.ndarray, index: int = 0) -> Sweep:
    n = len(points)
    origins = np.tile([0.0, 0.0, 0.29], (n, 1))
    return Sweep(index, 0.0, 0.0, 0.0, (0, 1), points, origins, np.zeros(n), np.eye(4))


@pytest.fixture(scope="module")
def basement(tmp_path_factory: pytest.TempPathFactory) -> SimpleNamespace:
    """150 s of the basement route (room A twice around): sweeps, odometry and true poses."""
    cfg = short_config(150.0)
    m, sweeps = simulated_sweeps(cfg, "basement", tmp_path_factory.mktemp("loops_basement") / "bag")
    start = next(e for e in m.events if e.get("kind") == "mission_start")["start_pose"]
    T_wo = planar_pose(*start)
    odom = [T_wo @ s.T_odom_ref for s in sweeps]
    gt = [pose_at(m.ground_truth, s.t_ref) for s in sweeps]
    return SimpleNamespace(sweeps=sweeps, odom=odom, gt=gt)


# --- Scan Context -----------------------------------------------------------------------------


def test_scan_context_rotation_and_other_place(basement: SimpleNamespace) -> None:
    pts = basement.sweeps[3].points
    d0 = sc.descriptor(pts)
    for yaw_deg in (42.0, -100.0, 180.0):
        d1 = sc.descriptor(pts @ rot_z(np.radians(yaw_deg)).T)
        dist, _, yaw = sc.distance(d1, d0)  # d1 is frame a = R_z(yaw) b
        assert dist < 0.05
        err = (np.degrees(yaw) - yaw_deg + 180.0) % 360.0 - 180.0
        assert abs(err) <= 360.0 / sc.NUM_SECTORS + 1e-9
    # a sweep in room B (x > 7.3 m) against one in room A
    far = next(k for k, T in enumerate(basement.gt) if T[0, 3] > 7.6)
    same, _, _ = sc.distance(d0, sc.descriptor(pts @ rot_z(0.3).T))
    other, _, _ = sc.distance(d0, sc.descriptor(basement.sweeps[far].points))
    assert other > same + 0.1


def test_scan_context_shift_convention() -> None:
    d = np.zeros((sc.NUM_RINGS, sc.NUM_SECTORS))
    d[3, 5], d[7, 20], d[12, 40] = 1.0, 2.0, 0.5
    dist, k, yaw = sc.distance(np.roll(d, 7, axis=1), d)
    assert dist == pytest.approx(0.0, abs=1e-12) and k == 7
    assert yaw == pytest.approx(7 * 2 * np.pi / sc.NUM_SECTORS)
    assert sc.distance(np.zeros_like(d), d)[0] == 1.0
    assert sc.ring_key(d).shape == (sc.NUM_RINGS,)


def test_scan_context_database_query() -> None:
    rng = np.random.default_rng(1)
    shape = (sc.NUM_RINGS, sc.NUM_SECTORS)
    descs = [rng.random(shape) * (rng.random(shape) > 0.5) for _ in range(20)]
    descs.append(np.roll(descs[4], -11, axis=1))
    db = sc.ScanContextDatabase(descs)
    allowed = np.zeros(21, dtype=bool)
    allowed[:15] = True
    best = db.query(20, allowed, num_keys=5)[0]
    assert best.index == 4 and best.distance < 1e-9
    assert best.yaw == pytest.approx(11 * 2 * np.pi / sc.NUM_SECTORS)  # yaw of T_4_20


# --- verification -----------------------------------------------------------------------------


def test_verify_recovers_known_transform(basement: SimpleNamespace) -> None:
    """Two disjoint halves of one sweep, one moved by a known T; guess 0.5 m and 10 deg off."""
    rng = np.random.default_rng(0)
    pts = basement.sweeps[4].points
    pts = pts[np.linalg.norm(pts - [0, 0, 0.29], axis=1) > loops.MIN_RANGE]
    half = rng.random(len(pts)) < 0.5
    T_true = transform(rot_z(np.radians(25.0)), (0.6, -0.3, 0.0))  # T_i_j
    a = pts[half]
    b = pts[~half] @ invert(T_true)[:3, :3].T + invert(T_true)[:3, 3]  # the same place in frame j
    sweeps = [_sweep(a, 0), _sweep(b, 1)]
    poses = [np.eye(4), np.eye(4)]
    guess = T_true @ transform(rot_z(np.radians(10.0)), (0.4, 0.3, 0.0))
    cand = loops.LoopCandidate(0, 1, "proximity", guess, None)
    res = loops.verify_candidate(sweeps, poses, cand, LoopConfig(submap_sweeps=0))
    et, er = _errors(res.T_ij, T_true)
    assert res.accepted, res.reason
    assert et < 0.02 and er < 0.5
    assert res.fitness > 0.9 and res.overlap > 0.9
    info = res.information
    assert info.shape == (6, 6) and np.allclose(info, info.T)
    assert np.linalg.eigvalsh(info).min() > 0
    # the systematic floor bounds the confidence: sigma >= 2 cm, 0.25 deg per axis
    cov = np.linalg.inv(info)
    assert np.all(np.sqrt(np.diag(cov)[:3]) >= loops.SIGMA_FLOOR_T * 0.999)
    assert np.all(np.sqrt(np.diag(cov)[3:]) >= np.radians(loops.SIGMA_FLOOR_R_DEG) * 0.999)


def test_verify_degenerate_corridor() -> None:
    """A featureless corridor (walls, floor, ceiling along x): translation along x is unknown.
    The default ("loosen") keeps the loop for the other five directions, with the guess's value
    and no information along x (the earlier rule, "refuse": test_slid_drift_loop_not_trusted_along_axis)."""
    rng = np.random.default_rng(2)
    n = 6000
    x = rng.uniform(-5.0, 5.0, n)
    side = rng.integers(0, 4, n)
    u = rng.uniform(-1.0, 1.0, n)
    y = np.where(side == 0, -1.0, np.where(side == 1, 1.0, u))
    z = np.where(side == 2, 0.0, np.where(side == 3, 2.5, 1.25 + 1.25 * u))
    pts = np.column_stack([x, y, z]) + rng.normal(0, 0.005, (n, 3))
    sweeps = [_sweep(pts, 0), _sweep(pts[::-1].copy() - [0.3, 0, 0], 1)]
    cand = loops.LoopCandidate(0, 1, "proximity", np.eye(4), None)
    res = loops.verify_candidate(sweeps, [np.eye(4)] * 2, cand, LoopConfig(submap_sweeps=0))
    assert res.accepted and res.details["weak_axis"] == 1.0, res.reason
    assert (
        abs(res.T_ij[0, 3]) < 1e-3
    )  # the guess's value along the (estimated) weak axis, not a slide
    cov = np.linalg.inv(res.information)
    assert (
        np.sqrt(cov[0, 0]) > 5.0 and np.sqrt(cov[1, 1]) < 0.5 and np.sqrt(cov[2, 2]) < 0.5
    )  # axis estimated within ~1 deg


def test_wrong_candidate_refused(basement: SimpleNamespace) -> None:
    """A sweep in room A against one in room B, guessed at the same place: refused."""
    a = next(k for k, T in enumerate(basement.gt) if T[0, 3] < 4.0)
    b = next(k for k, T in enumerate(basement.gt) if T[0, 3] > 7.6)
    cfg = LoopConfig(submap_sweeps=0)
    for yaw in (0.0, np.pi):
        guess = transform(rot_z(yaw), (0.0, 0.0, 0.0))
        cand = loops.LoopCandidate(a, b, "scan_context", guess, 0.2)
        res = loops.verify_candidate(basement.sweeps, basement.odom, cand, cfg)
        assert not res.accepted, (res.reason, res.fitness, res.inlier_rmse, res.overlap)


# --- candidates and detection -----------------------------------------------------------------


def test_candidate_rules(basement: SimpleNamespace) -> None:
    cfg = LoopConfig(max_candidates_per_sweep=2)
    cands = loops.find_candidates(basement.sweeps, basement.odom, cfg)
    assert cands
    s = loops.path_lengths(basement.odom)
    pairs = [(c.i, c.j) for c in cands]
    assert len(set(pairs)) == len(pairs)
    for c in cands:
        assert c.i < c.j and s[c.j] - s[c.i] >= cfg.min_travel
        assert c.source in ("proximity", "scan_context") and c.initial_guess.shape == (4, 4)
    per_j = np.bincount([c.j for c in cands])
    assert per_j.max() <= cfg.max_candidates_per_sweep
    assert loops.search_radius(cfg, 100.0) > loops.search_radius(cfg, 10.0) >= cfg.search_radius
    assert loops.find_candidates(basement.sweeps, basement.odom, LoopConfig(enabled=False)) == []
    # nearest first, and never outside the drift-aware radius (the consistency gate's bound)
    xyz = np.array([T[:3, 3] for T in basement.odom])
    one = loops.find_candidates(
        basement.sweeps, basement.odom, LoopConfig(max_candidates_per_sweep=1)
    )
    for c in one:
        assert c.source == "proximity"
        earlier = np.nonzero(s[c.j] - s[: c.j] >= cfg.min_travel)[0]
        ratio = np.linalg.norm(xyz[earlier] - xyz[c.j], axis=1) / loops.search_radius(
            cfg, s[c.j] - s[earlier]
        )
        assert ratio.min() == pytest.approx(ratio[list(earlier).index(c.i)])
    for c in cands:
        assert (
            np.linalg.norm(xyz[c.i] - xyz[c.j]) <= loops.search_radius(cfg, s[c.j] - s[c.i]) + 1e-9
        )


def test_detect_loops_basement_all_true(basement: SimpleNamespace) -> None:
    """Wheel-odometry poses; the first 11 sweeps (~95 s) already go round room A twice."""
    cfg = LoopConfig(submap_sweeps=0, max_candidates_per_sweep=1)
    seen: list[tuple[int, int]] = []
    n = 11
    results = loops.detect_loops(
        basement.sweeps[:n], basement.odom[:n], cfg, progress=lambda d, t: seen.append((d, t))
    )
    assert seen and seen[-1][0] == seen[-1][1] == len(results)
    accepted = [r for r in results if r.accepted]
    assert accepted, [r.reason for r in results]
    for r in accepted:
        T_true = invert(basement.gt[r.candidate.i]) @ basement.gt[r.candidate.j]
        et, er = _errors(r.T_ij, T_true)
        # 1.5 deg, not 1: true loops between sweeps deskewed with wheel odometry during turns
        # register to within ~1.1 deg of the truth (the sweeps themselves are that distorted)
        assert et < 0.05 and er < 1.5, (r.candidate.i, r.candidate.j, et, er)
    # the same input gives bit-identical loops (registration runs multithreaded)
    again = loops.detect_loops(basement.sweeps[:n], basement.odom[:n], cfg)
    assert [(r.accepted, r.reason) for r in again] == [(r.accepted, r.reason) for r in results]
    for a, b in zip(again, results):
        assert np.array_equal(a.T_ij, b.T_ij) and np.array_equal(a.information, b.information)


def _wavy_drift(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) points of a 14 m long, 4 m wide, 3 m high drift along x whose walls have a 3 cm
    ripple of 1 m period: the only feature along the axis, and a periodic one (mine ribs)."""
    x = rng.uniform(-7.0, 7.0, n)
    side = rng.integers(0, 4, n)
    u = rng.uniform(-1.0, 1.0, n)
    ripple = 0.03 * np.sin(2 * np.pi * x / 1.0)
    y = np.where(side == 0, -2.0 + ripple, np.where(side == 1, 2.0 - ripple, 2.0 * u))
    z = np.where(side == 2, 0.0, np.where(side == 3, 3.0, 1.5 + 1.5 * u))
    return np.column_stack([x, y, z]) + rng.normal(0, 0.004, (n, 3))


def test_slid_drift_loop_not_trusted_along_axis() -> None:
    """Two scans of the same drift; the guess is 0.7 m off along it, and GICP slides to the ripple's
    alias 1 m from the truth with a perfect fit (point-to-plane ICP, the default, happens to land on
    the truth here; it slides on real drifts too). The loop is accepted for the other directions
    only: along the axis it keeps the guess's value and says nothing (sigma >= 5 m); the earlier
    rule (``degenerate_axis="refuse"``) refuses the same registration."""
    rng = np.random.default_rng(3)
    T_true = transform(rot_z(np.radians(3.0)), (0.3, 0.1, 0.0))  # T_i_j
    a = _wavy_drift(rng, 30000)
    b = _wavy_drift(rng, 30000) @ invert(T_true)[:3, :3].T + invert(T_true)[:3, 3]
    guess = T_true @ transform(rot_z(np.radians(1.5)), (0.7, 0.06, 0.0))
    cand = loops.LoopCandidate(0, 1, "proximity", guess, None)
    res = loops.verify_candidate(
        [_sweep(a, 0), _sweep(b, 1)], [np.eye(4)] * 2, cand, LoopConfig(registration="gicp")
    )
    assert res.accepted, res.reason
    assert res.details["weak_axis"] == 1.0
    # the registration itself slid by about one ripple period along the drift
    slid = (invert(T_true) @ res.T_registered)[:3, 3]
    assert abs(slid[0]) > 0.5
    # the weak axis (sweep j's frame) is the drift's axis, x of frame i seen from j
    axis_j = invert(T_true)[:3, :3] @ np.array([1.0, 0.0, 0.0])
    cov_t = np.linalg.inv(res.information)[:3, :3]
    assert axis_j @ cov_t @ axis_j > 5.0**2
    across = np.array([-axis_j[1], axis_j[0], 0.0])
    assert np.sqrt(across @ cov_t @ across) < 0.05
    # along the axis: the guess's value; across it and in rotation: the truth
    E = invert(T_true) @ res.T_ij
    G = invert(T_true) @ guess
    assert E[:3, 3] @ axis_j == pytest.approx(
        G[:3, 3] @ axis_j, abs=1e-3
    )  # the estimated axis: within 0.1 deg
    assert abs(E[:3, 3] @ across) < 0.02 and abs(E[2, 3]) < 0.02
    assert loops.rotation_angle_deg(E) < 0.3
    # the truth check counts only the directions the loop constrains
    from muqi_graph.eval.backend_metrics import constrained_error

    assert np.linalg.norm(E[:3, 3]) > 0.5 and constrained_error(E[:3, 3], res.information) < 0.02
    # the same registration judged by the earlier rule: refused as degenerate
    old = loops.judge_loops([res], [np.eye(4)] * 2, LoopConfig(degenerate_axis="refuse"))[0]
    assert not old.accepted and old.reason.startswith("degenerate"), old.reason
    assert res.accepted  # judge_loops does not modify its input


def test_remap_along_keeps_guess_on_axis_only() -> None:
    T_reg = transform(rot_z(0.4), (1.0, 2.0, 0.1))
    guess = transform(rot_z(0.35), (1.5, 1.7, 0.0))
    axis = np.array([0.6, 0.8, 0.0])  # sweep j's frame
    T = loops.remap_along(T_reg, guess, axis)
    a = T_reg[:3, :3] @ axis
    assert (T[:3, 3] - guess[:3, 3]) @ a == pytest.approx(0.0, abs=1e-12)
    d = T[:3, 3] - T_reg[:3, 3]
    assert np.linalg.norm(d - (d @ a) * a) < 1e-12  # moved along the axis only
    assert np.allclose(T[:3, :3], T_reg[:3, :3])
