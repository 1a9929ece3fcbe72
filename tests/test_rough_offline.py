"""Offline on rough ground: the roll/pitch prior from the floor under the robot (or gravity),
loops between rock walls (two weak horizontal directions), the refused loops' reasons."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.backend import floor_prior as fp
from muqi_graph.backend import loops
from muqi_graph.backend.settings import GraphConfig, LoopConfig
from muqi_graph.geometry import invert
from muqi_graph.io.g2o import Edge, PoseGraph

from .conftest import short_config


def _rot(roll_deg: float, pitch_deg: float) -> np.ndarray:
    """R_y(pitch) R_x(roll), (3, 3)."""
    return Rotation.from_euler("YX", [pitch_deg, roll_deg], degrees=True).as_matrix()


def _room_sweep(roll_deg: float, pitch_deg: float, seed: int = 0, rough: float = 0.0) -> np.ndarray:
    """(N, 3) points in base_link of a base tilted (roll, pitch) on a level floor (z = 0) in a
    4 m x 5 m room 2.4 m high: floor within 3 m, walls, a box on the floor, noise 5 mm
    (``rough``: extra floor roughness, m RMS)."""
    rng = np.random.default_rng(seed)
    n = 6000
    floor = np.column_stack(
        [rng.uniform(-2.0, 2.0, n), rng.uniform(-2.5, 2.5, n), rng.normal(0, rough, n)]
    )
    wall_y = rng.uniform(-2.5, 2.5, n // 2)
    walls = np.column_stack(
        [np.where(rng.random(n // 2) < 0.5, -2.0, 2.0), wall_y, rng.uniform(0, 2.4, n // 2)]
    )
    box = np.column_stack(
        [rng.uniform(0.8, 1.2, 500), rng.uniform(-0.2, 0.2, 500), np.full(500, 0.15)]
    )
    world = np.concatenate([floor, walls, box]) + rng.normal(0, 0.005, (n + n // 2 + 500, 3))
    # the base at the origin, tilted: world = R base, so base = R^T world
    return world @ _rot(roll_deg, pitch_deg)


@pytest.mark.parametrize(
    ("roll", "pitch"), [(0.0, 0.0), (3.0, -2.0), (-5.0, 4.0), (8.0, 0.0), (0.0, -8.0)]
)
def test_floor_plane_roll_pitch_within_0p2_deg(roll: float, pitch: float) -> None:
    f = fp.floor_plane(_room_sweep(roll, pitch, seed=int(abs(10 * roll + pitch))))
    assert f is not None
    assert np.degrees(f.roll) == pytest.approx(roll, abs=0.2)
    assert np.degrees(f.pitch) == pytest.approx(pitch, abs=0.2)
    assert np.degrees(f.tilt) == pytest.approx(np.hypot(roll, pitch), abs=0.3)
    assert f.rms < 0.01 and f.inliers >= fp.FLOOR_MIN_POINTS


def test_roll_pitch_of_normal_inverts_the_attitude() -> None:
    R = _rot(4.0, -6.0)
    roll, pitch = fp.roll_pitch_of_normal(R.T @ np.array([0.0, 0.0, 1.0]))
    assert np.degrees([roll, pitch]) == pytest.approx([4.0, -6.0], abs=1e-9)


def test_no_floor_without_points_below_the_base() -> None:
    pts = _room_sweep(0.0, 0.0)
    walls_only = pts[pts[:, 2] > 0.25]
    assert fp.floor_plane(walls_only) is None
    strip = pts[(np.abs(pts[:, 2]) < 0.05) & (pts[:, 0] > 0.3) & (pts[:, 1] > 0.3)]
    assert fp.floor_plane(strip) is None  # one quadrant only: not a floor around the robot


def test_prior_strong_on_level_floor_weak_on_8_deg_slope() -> None:
    cfg = GraphConfig()
    base = np.radians(cfg.ground_prior_sigma_deg)
    level = _room_sweep(0.0, 0.0, seed=1)
    sloped = _room_sweep(0.0, 8.0, seed=2)  # the floor 8 deg from the base (a level estimate)
    grade = _room_sweep(0.0, 3.0, seed=4)  # 3 deg: a gentle grade, or the estimate's drift
    eye = np.eye(3)
    a = fp.attitude_priors([level, sloped, grade], [eye, eye, eye], cfg)
    assert a.source == "floor"
    assert a.sigma[0] == pytest.approx(base)  # level and planar: today's prior
    # 8 deg of slope (more than floor_slope_free_deg): a ramp, no level prior at all
    assert cfg.floor_slope_free_deg < 8.0
    assert not np.isfinite(a.sigma[1]) and np.degrees(a.tilt[1]) == pytest.approx(8.0, abs=0.3)
    # 3 deg: widened to about the slope
    assert np.degrees(a.sigma[2]) == pytest.approx(np.hypot(1.0, 3.0), abs=0.3)
    # a base resting on the ramp: level in its own frame, pitched 8 deg in the estimate
    b = fp.attitude_priors([level], [_rot(0.0, 8.0)], cfg)
    assert not np.isfinite(b.sigma[0])
    # the earlier rule (a prior widened to the slope) where the threshold is raised
    wide = fp.attitude_priors(
        [level], [_rot(0.0, 8.0)], cfg.model_copy(update={"floor_slope_free_deg": 20.0})
    )
    assert np.degrees(wide.sigma[0]) > 7.5
    # a rough floor weakens it too; the earlier constant rule does not look
    rough = fp.attitude_priors([_room_sweep(0.0, 0.0, seed=3, rough=0.04)], [eye], cfg)
    assert rough.sigma[0] > 3 * base
    const = fp.attitude_priors([sloped], [eye], cfg.model_copy(update={"ground_prior": "constant"}))
    assert const.sigma[0] == pytest.approx(base)
    # no floor seen: no prior
    none = fp.attitude_priors([level[level[:, 2] > 0.25]], [eye], cfg)
    assert not np.isfinite(none.sigma[0]) and none.priors() == []
    s = a.summary(cfg)
    assert s["sweeps_with_floor"] == 3 and s["weakened"] == 1 and s["without_prior"] == 1
    assert s["on_slope_without_prior"] == 1


def test_gravity_replaces_the_floor_where_an_accelerometer_is() -> None:
    cfg = GraphConfig()
    R = _rot(2.0, -3.0)  # the base's attitude: specific force at rest = R^T (0, 0, g)
    t = np.arange(0.0, 10.0, 0.02)
    accel = np.tile(R.T @ np.array([0.0, 0.0, 9.81]), (len(t), 1))
    accel += np.random.default_rng(0).normal(0, 0.05, accel.shape)
    assert fp.has_accelerometer(accel) and not fp.has_accelerometer(np.zeros((5, 3)))
    up = fp.gravity_up(np.array([2.0, 7.0, 20.0]), t, accel, 1.0)
    assert np.isnan(up[2]).all()  # no reading near t = 20 s
    expected = R.T @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(up[:2] @ expected, -1, 1))) == pytest.approx(
        [0.0, 0.0], abs=0.2
    )
    a = fp.attitude_priors([np.zeros((0, 3))] * 3, [np.eye(3)] * 3, cfg, gravity=up)
    assert a.source == "gravity"
    assert [k for k, _, _ in a.priors()] == [0, 1]
    assert a.sigma[0] == pytest.approx(np.radians(cfg.gravity_sigma_deg))


def test_attitude_prior_holds_the_given_body_direction_up() -> None:
    """Two poses joined by an odometry factor that says nothing about tilt: the level-floor prior
    pulls pose 1 level, a gravity prior holds it at the accelerometer's 5 deg roll."""
    from muqi_graph.solver.pose_graph import optimize_graph

    T1 = np.eye(4)
    T1[:3, :3] = _rot(5.0, 0.0)
    T1[0, 3] = 1.0
    loose = np.diag([1e4] * 3 + [1e-6] * 3)  # translation known, rotation free
    graph = PoseGraph("SE3", {0: np.eye(4), 1: T1}, [Edge(0, 1, T1, loose)], {0})
    level = optimize_graph(graph, attitude_priors=[(1, np.array([0.0, 0.0, 1.0]), 0.01)])
    grav = optimize_graph(
        graph, attitude_priors=[(1, T1[:3, :3].T @ np.array([0.0, 0.0, 1.0]), 0.01)]
    )
    tilt = [loops._relative_tilt_deg(r.poses[1]) for r in (level, grav)]
    assert tilt[0] < 0.1 and tilt[1] == pytest.approx(5.0, abs=0.1)


def _sweep(points: np.ndarray, index: int) -> loops.Sweep:
    n = len(points)
    origins = np.tile([0.0, 0.0, 0.29], (n, 1))
    return loops.Sweep(index, 0.0, 0.0, 0.0, (0, 1), points, origins, np.zeros(n), np.eye(4))


def _low_cave(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) a wide, low chamber: mostly floor and ceiling (1.2 m apart, gently undulating),
    short rough walls 6 m apart, a few boulders: both horizontal directions weak per
    correspondence, yet fixed by the walls and boulders."""
    kind = rng.random(n)
    x, y = rng.uniform(-4.0, 4.0, n), rng.uniform(-3.0, 3.0, n)
    z = np.where(kind < 0.45, 0.05 * np.sin(1.3 * x) * np.cos(0.9 * y), 1.2)
    wall = kind > 0.92
    side = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    y = np.where(wall, side * (3.0 + 0.15 * np.sin(2.0 * x)), y)
    z = np.where(wall, rng.uniform(0.0, 1.2, n), z)
    pts = np.column_stack([x, y, z])
    boulders = [(1.5, 1.0), (-2.0, -1.5), (0.0, 2.0)]
    for bx, by in boulders:
        m = 600
        d = rng.normal(size=(m, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = np.vstack([pts, np.array([bx, by, 0.2]) + 0.35 * d])
    return pts + rng.normal(0, 0.004, pts.shape)


def test_loop_between_rock_walls_loosened_in_two_directions() -> None:
    """A loop whose two horizontal directions are weak per correspondence (floor and ceiling
    take most of them): accepted with both loosened (the heading, z, roll and pitch kept); the
    earlier rule (``max_weak_directions=1``) refuses it, and says why."""
    rng = np.random.default_rng(4)
    T_true = np.eye(4)
    T_true[:3, :3] = Rotation.from_euler("z", 4.0, degrees=True).as_matrix()
    T_true[:3, 3] = (0.4, -0.2, 0.0)
    a = _low_cave(rng, 20000)
    b = _low_cave(rng, 20000) @ invert(T_true)[:3, :3].T + invert(T_true)[:3, 3]
    guess = T_true.copy()
    guess[:3, 3] += (0.05, 0.04, 0.0)
    guess[:3, :3] = Rotation.from_euler("z", 1.0, degrees=True).as_matrix() @ guess[:3, :3]
    cand = loops.LoopCandidate(0, 1, "proximity", guess, None)
    res = loops.verify_candidate([_sweep(a, 0), _sweep(b, 1)], [np.eye(4)] * 2, cand, LoopConfig())
    d = res.details
    assert d["translation_constraint_2"] < LoopConfig().weak_constraint, d
    assert res.accepted, res.reason
    assert d["weak_axis"] == 2.0
    E = invert(T_true) @ res.T_ij
    assert loops.rotation_angle_deg(E) < 0.3  # the heading: from the loop, not the guess
    cov_t = np.linalg.inv(res.information)[:3, :3]
    assert np.linalg.eigvalsh(cov_t)[1] > 5.0**2  # nothing claimed along the weak axes
    old = loops.judge_loops([res], [np.eye(4)] * 2, LoopConfig(max_weak_directions=1))[0]
    assert not old.accepted and old.reason.startswith("degenerate: 2 translation"), old.reason
    assert loops.rejection_counts([old, res]) == {"degenerate translation": 1}


def test_rejection_kinds_cover_every_reason() -> None:
    reasons = {
        "fitness 0.53 < 0.6": "fitness",
        "rmse 0.050 m > 0.04 m": "rmse",
        "overlap 0.40 < 0.5": "overlap",
        "correction 2.5 m > 2.0 m": "correction",
        "tilt 6.0 deg > 5.0 deg": "tilt",
        "degenerate: registration diverged": "diverged",
        "degenerate: rotation constraint 0.010 m^2 < 0.05": "degenerate rotation",
        "degenerate: 3 translation directions constraint 0.01, 0.02, 0.05 < 0.12": (
            "degenerate translation"
        ),
        "inconsistent with the trajectory estimate: 3 m": "inconsistent with the estimate",
        "pairwise inconsistent: outside the largest set": "pairwise inconsistent",
        "sweep 4 is in a degraded segment (metrics.json health)": "degraded segment",
    }
    for reason, kind in reasons.items():
        assert loops.rejection_kind(reason) == kind, reason
    assert loops.rejection_kind("something new") == "other"


def test_metrics_list_refused_loops_by_reason(tmp_path: Path) -> None:
    """metrics.json ``loops_rejected`` counts the refused candidates by the check that refused
    them (the loops of a short real run, replaced by judged ones)."""
    from muqi_graph.backend.pipeline import process_mission
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.report.run_folder import write_run
    from muqi_graph.sim.world import load_world

    cfg = short_config(24.0)
    bag = tmp_path / "bag"
    run_mission(cfg, load_world("corridor"), None, bag)
    result = process_mission(str(bag), cfg)
    n = len(result.sweeps)
    assert n >= 2
    cand = loops.LoopCandidate(0, n - 1, "proximity", np.eye(4), None)

    def judged(accepted: bool, reason: str) -> loops.LoopResult:
        return loops.LoopResult(cand, accepted, reason, np.eye(4), np.eye(6), 0.5, 0.01, 0.5)

    fake = [
        judged(False, "fitness 0.51 < 0.6"),
        judged(False, "fitness 0.53 < 0.6"),
        judged(False, "degenerate: 3 translation directions constraint 0.01, 0.02, 0.03 < 0.12"),
        judged(True, "ok"),
    ]
    metrics = write_run(replace(result, loops=fake), cfg, tmp_path / "run")
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["loops_rejected"] == {"fitness": 2, "degenerate translation": 1}
    assert metrics["loops_rejected"] == on_disk["loops_rejected"]
    assert on_disk["loop_candidates"] == 4 and on_disk["loops_accepted"] == 1
    gp = on_disk["health"]["ground_prior"]
    assert gp["source"] == "floor" and gp["sweeps"] == n
    assert gp["sweeps_with_floor"] == n and gp["weakened"] == 0  # a flat corridor


def _planar_stream(n: int = 201, speed: float = 0.1, yaw_rate: float = 0.0):  # noqa: ANN202
    """A planar odometry PoseStream: 10 Hz, straight (or turning) at ``speed`` m/s."""
    from muqi_graph.backend.ingest import PoseStream
    from muqi_graph.geometry import integrate_arc

    t = np.arange(n) * 0.1
    xyz, yaw = np.zeros((n, 3)), np.zeros(n)
    x = y = h = 0.0
    for i in range(1, n):
        x, y, h = integrate_arc(x, y, h, speed * 0.1, yaw_rate * 0.1)
        xyz[i, :2], yaw[i] = (x, y), h
    quat = Rotation.from_euler("z", yaw[:, None]).as_quat()
    return PoseStream(t, xyz, quat, "odom")


def test_lifted_odometry_climbs_the_slope_and_keeps_level_ground() -> None:
    from muqi_graph.backend.slope_odometry import lift_odometry, roll_pitch

    odom = _planar_stream(yaw_rate=0.05)
    t_att = np.array([0.0, 20.0])
    level = lift_odometry(odom, t_att, np.stack([np.eye(3)] * 2))
    assert np.allclose(level.xyz, odom.xyz, atol=1e-12)  # level attitude: the planar stream
    assert np.allclose(np.abs(np.sum(level.quat * odom.quat, axis=1)), 1.0, atol=1e-12)
    # nose up 8 deg all along (REP-103: negative pitch climbs when driving along +x)
    straight = _planar_stream()
    up = lift_odometry(straight, t_att, np.stack([_rot(0.0, -8.0)] * 2))
    dist = 0.1 * 20.0  # m rolled along the slope
    assert up.xyz[-1, 2] == pytest.approx(dist * np.sin(np.radians(8.0)), rel=1e-9)
    assert up.xyz[-1, 0] == pytest.approx(dist * np.cos(np.radians(8.0)), rel=1e-9)
    R = Rotation.from_quat(up.quat).as_matrix()
    assert np.degrees(roll_pitch(R)[1]) == pytest.approx(-8.0, abs=1e-9)

    # the body-frame increments are the planar odometry's
    def T(s, i: int) -> np.ndarray:  # noqa: ANN001 - a PoseStream
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = Rotation.from_quat(s.quat[i]).as_matrix(), s.xyz[i]
        return out

    for i in (10, 150):
        d_lift = invert(T(up, i)) @ T(up, i + 1)
        d_odom = invert(T(straight, i)) @ T(straight, i + 1)
        assert np.allclose(d_lift[:3, 3], d_odom[:3, 3], atol=1e-12)


def test_wheel_factors_free_in_z_and_tilt_next_to_a_ramp() -> None:
    from muqi_graph.backend.pipeline import uneven_pairs, wheel_information

    cfg = GraphConfig()
    level = _room_sweep(0.0, 0.0, seed=1)
    eye, ramp = np.eye(3), _rot(0.0, 8.0)
    a = fp.attitude_priors([level] * 5, [eye, eye, ramp, ramp, eye], cfg)
    assert uneven_pairs(a, cfg) == {1, 2, 3}
    const = fp.attitude_priors(
        [level] * 3, [eye, ramp, eye], cfg.model_copy(update={"ground_prior": "constant"})
    )
    assert uneven_pairs(const, cfg) == set()
    T = np.eye(4)
    T[0, 3] = 0.9
    flat, free = wheel_information(T, cfg), wheel_information(T, cfg, uneven=True)
    assert np.allclose(np.diag(flat)[[0, 1, 5]], np.diag(free)[[0, 1, 5]])  # x, y, yaw kept
    assert np.all(np.diag(free)[2:5] < 0.02 * np.diag(flat)[2:5])  # z, roll, pitch let go


def test_gauge_leaves_the_first_pose_tilt_to_the_priors_when_asked() -> None:
    """A base that starts rolled 10 deg (its odometry's first pose level): with the gauge's tilt
    free, the priors tilt the first pose as they tilt the second; the default holds it level."""
    from muqi_graph.solver.pose_graph import optimize_graph

    T1 = np.eye(4)
    T1[0, 3] = 1.0
    info = np.diag([1e4] * 6)  # the two poses rigidly joined
    graph = PoseGraph("SE3", {0: np.eye(4), 1: T1}, [Edge(0, 1, T1, info)], {0})
    up = _rot(10.0, 0.0).T @ np.array([0.0, 0.0, 1.0])  # world up seen from a rolled base
    priors = [(0, up, 0.01), (1, up, 0.01)]
    held = optimize_graph(graph, attitude_priors=priors)
    free = optimize_graph(graph, attitude_priors=priors, gauge_tilt_free=True)
    assert loops._relative_tilt_deg(held.poses[0]) < 1e-3
    assert loops._relative_tilt_deg(free.poses[0]) == pytest.approx(10.0, abs=0.1)
    assert np.allclose(free.poses[0][:3, 3], 0.0, atol=1e-4)  # position and yaw still held
    assert abs(np.arctan2(free.poses[0][1, 0], free.poses[0][0, 0])) < 1e-3
    cfg = GraphConfig()
    level, rolled = _room_sweep(0.0, 0.0, seed=1), _room_sweep(0.0, 0.0, seed=5)
    a = fp.attitude_priors([level, rolled], [np.eye(3), _rot(10.0, 0.0)], cfg)
    assert not a.first_uneven(cfg)
    b = fp.attitude_priors([rolled, level], [_rot(10.0, 0.0), np.eye(3)], cfg)
    assert b.first_uneven(cfg)
