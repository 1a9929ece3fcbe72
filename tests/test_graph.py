"""GTSAM back end: synthetic loops with known truth, robust kernels, information order, ground prior,
and the real M3500 / Killian graphs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.errors import InputError
from muqi_graph.geometry import wrap_angle
from muqi_graph.io.g2o import Edge, PoseGraph, read_g2o
from muqi_graph.solver.pose_graph import chi2_per_edge, optimize_graph

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


# ------------------------------------------------------------------------------------------ SE(2)


def se2_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def se2_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])


def square_truth_se2(side: int = 10) -> list[np.ndarray]:
    """Poses 1 m apart around a side x side m square, turning 90 deg at the corners."""
    poses = [np.zeros(3)]
    for k in range(4 * side - 1):
        step = np.array([1.0, 0.0, np.pi / 2 if (k + 1) % side == 0 else 0.0])
        poses.append(se2_compose(poses[-1], step))
    return poses


def se2_position_error(poses: dict[int, np.ndarray], truth: list[np.ndarray]) -> float:
    return float(
        np.sqrt(np.mean([np.sum((poses[k][:2] - t[:2]) ** 2) for k, t in enumerate(truth)]))
    )


def assert_se2_close(a: np.ndarray, b: np.ndarray, atol: float) -> None:
    assert np.allclose(a[:2], b[:2], atol=atol) and abs(float(wrap_angle(a[2] - b[2]))) < atol, (
        a,
        b,
    )


def noisy_square_se2(seed: int) -> tuple[PoseGraph, list[np.ndarray]]:
    """Odometry with noise along the square, dead reckoning as the guess, one true loop closure."""
    rng = np.random.default_rng(seed)
    truth = square_truth_se2()
    sig = np.array([0.02, 0.02, 0.02])  # m, m, rad
    info = np.diag(1.0 / sig**2)
    edges, dead = [], [truth[0].copy()]
    for k in range(len(truth) - 1):
        z = se2_between(truth[k], truth[k + 1]) + rng.normal(size=3) * sig
        edges.append(Edge(k, k + 1, z, info))
        dead.append(se2_compose(dead[-1], z))
    n = len(truth)
    edges.append(Edge(n - 1, 0, se2_between(truth[n - 1], truth[0]), info, robust=True))
    return PoseGraph("SE2", dict(enumerate(dead)), edges, set()), truth


def test_se2_square_loop() -> None:
    ratios = []
    for seed in range(5):
        graph, truth = noisy_square_se2(seed)
        before = se2_position_error(graph.poses, truth)
        res = optimize_graph(graph)
        assert res.converged and 0 < res.iterations < 100
        assert res.final_error < 0.5 * res.initial_error, (seed, res.initial_error, res.final_error)
        ratios.append(se2_position_error(res.poses, truth) / before)
        assert_se2_close(res.poses[0], truth[0], 1e-9)  # gauge: the lowest id is held
        assert set(res.poses) == set(graph.poses) and res.poses[5].shape == (3,)
    # one loop closure removes most, not all, of the drift; observed ratios 0.18 0.27 0.15 0.41 0.20
    assert max(ratios) < 0.7 and np.mean(ratios) < 0.5, ratios


def test_chi2_matches_gtsam_error() -> None:
    graph, _ = noisy_square_se2(0)
    res = optimize_graph(graph)
    chi2 = chi2_per_edge(graph, res.poses)
    # a consistent solution: about 3 per edge (odometry-only edges, all small)
    assert chi2.shape == (len(graph.edges),) and chi2.mean() < 6
    # with no robust kernel, gtsam's error is half the summed chi2 (the gauge prior adds nothing
    # at the initial guess)
    plain = optimize_graph(graph, robust_kernel="none", max_iterations=1)
    assert plain.initial_error == pytest.approx(0.5 * chi2_per_edge(graph).sum(), rel=1e-9)
    assert plain.iterations == 1
    # the loop closure is the only inconsistent edge of the dead-reckoning guess
    start = chi2_per_edge(graph)
    assert np.all(start[:-1] < 1e-12) and start[-1] > 10


def test_se2_fixed_vertex_and_ground_prior_ignored() -> None:
    truth = square_truth_se2(3)
    info = np.eye(3) * 100.0
    edges = [
        Edge(k, k + 1, se2_between(truth[k], truth[k + 1]), info) for k in range(len(truth) - 1)
    ]
    start = {k: t + np.array([0.1, -0.1, 0.05]) * (k % 2) for k, t in enumerate(truth)}
    start[4] = truth[4].copy()
    res = optimize_graph(PoseGraph("SE2", start, edges, {4}), ground_prior_sigma_rad=0.01)
    assert res.converged
    for k, t in enumerate(truth):
        assert_se2_close(res.poses[k], t, 1e-5)


def test_disconnected_components_are_anchored() -> None:
    info = np.eye(3)
    poses = {
        0: np.zeros(3),
        1: np.array([1.0, 0, 0]),
        5: np.array([3.0, 3, 0]),
        6: np.array([4.0, 3, 0]),
    }
    edges = [Edge(0, 1, np.array([1.2, 0, 0]), info), Edge(5, 6, np.array([0.8, 0, 0]), info)]
    res = optimize_graph(PoseGraph("SE2", poses, edges, set()))
    assert res.converged
    assert np.allclose(res.poses[1], [1.2, 0, 0], atol=1e-5)
    assert np.allclose(res.poses[5], [3.0, 3, 0], atol=1e-5)
    assert np.allclose(res.poses[6], [3.8, 3, 0], atol=1e-5)


def test_pose_priors_weigh_against_the_edges_and_anchor_their_component() -> None:
    """Two vertices 1 m apart by their edge, each held about a pose 1.2 m apart with the same
    information: the optimum lies between them (1 + 0.2 / 3 m), the mean position stays where the
    priors put it (no gauge prior pins vertex 0); a component without a prior is anchored."""
    info = np.eye(3) * 100.0
    poses = {0: np.zeros(3), 1: np.array([1.2, 0, 0]), 5: np.array([3.0, 3, 0]), 6: np.zeros(3)}
    edges = [Edge(0, 1, np.array([1.0, 0, 0]), info), Edge(5, 6, np.array([0.8, 0, 0]), info)]
    priors = {0: (np.zeros(3), info), 1: (np.array([1.2, 0, 0]), info)}
    res = optimize_graph(PoseGraph("SE2", poses, edges, set()), pose_priors=priors)
    assert res.converged
    assert np.allclose(res.poses[1][0] - res.poses[0][0], 1.0 + 0.2 / 3, atol=1e-6)
    assert np.allclose(0.5 * (res.poses[0][0] + res.poses[1][0]), 0.6, atol=1e-6)
    assert np.allclose(res.poses[5], [3.0, 3, 0], atol=1e-5)
    assert np.allclose(res.poses[6], [3.8, 3, 0], atol=1e-5)
    with pytest.raises(ValueError, match="no pose"):
        optimize_graph(PoseGraph("SE2", poses, edges, set()), pose_priors={9: priors[0]})


def test_bad_arguments() -> None:
    graph = PoseGraph("SE2", {0: np.zeros(3)}, [], set())
    with pytest.raises(ValueError, match="robust_kernel"):
        optimize_graph(graph, robust_kernel="tukey")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="ground_prior"):
        optimize_graph(graph, ground_prior_sigma_rad=0.0)
    with pytest.raises(InputError, match="refers to a vertex"):
        optimize_graph(
            PoseGraph("SE2", {0: np.zeros(3)}, [Edge(0, 1, np.zeros(3), np.eye(3))], set())
        )


# ------------------------------------------------------------------------------------------ SE(3)


def se3(rotvec: np.ndarray | list[float], t: np.ndarray | list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def loop_truth_se3(side: int = 8) -> list[np.ndarray]:
    """A square loop that climbs and descends a ramp, with some roll and pitch wobble."""
    poses = [np.eye(4)]
    for k in range(4 * side - 1):
        yaw = np.pi / 2 if (k + 1) % side == 0 else 0.0
        dz = 0.1 if k < 2 * side - 1 else -0.1
        step = se3([0.02 * np.sin(k), 0.02 * np.cos(k), yaw], [1.0, 0.0, dz])
        poses.append(poses[-1] @ step)
    return poses


def se3_position_error(poses: dict[int, np.ndarray], truth: list[np.ndarray]) -> float:
    return float(
        np.sqrt(np.mean([np.sum((poses[k][:3, 3] - t[:3, 3]) ** 2) for k, t in enumerate(truth)]))
    )


def noisy_se3_graph(rng: np.random.Generator, outlier: bool) -> tuple[PoseGraph, list[np.ndarray]]:
    truth = loop_truth_se3()
    sig_t, sig_r = 0.01, 0.02  # heading noise dominates the drift, as on a skid-steer base
    info = np.diag([1 / sig_t**2] * 3 + [1 / sig_r**2] * 3)  # g2o order: translation, rotation
    edges, dead = [], [truth[0].copy()]
    for k in range(len(truth) - 1):
        z = (
            np.linalg.inv(truth[k])
            @ truth[k + 1]
            @ se3(rng.normal(size=3) * sig_r, rng.normal(size=3) * sig_t)
        )
        edges.append(Edge(k, k + 1, z, info))
        dead.append(dead[-1] @ z)
    n = len(truth)
    edges.append(Edge(n - 1, 0, np.linalg.inv(truth[n - 1]) @ truth[0], info, robust=True))
    if outlier:  # "pose 4 is where pose 20 is": a wrong place recognition
        edges.append(Edge(4, 20, np.eye(4), info, robust=True))
    return PoseGraph("SE3", dict(enumerate(dead)), edges, set()), truth


SEEDS = range(5)


def test_se3_loop() -> None:
    ratios = []
    for seed in SEEDS:
        graph, truth = noisy_se3_graph(np.random.default_rng(seed), outlier=False)
        before = se3_position_error(graph.poses, truth)
        res = optimize_graph(graph)
        assert res.converged
        assert res.final_error < 0.5 * res.initial_error, (seed, res.initial_error, res.final_error)
        ratios.append(se3_position_error(res.poses, truth) / before)
        T = res.poses[7]
        assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.allclose(res.poses[0], np.eye(4), atol=1e-9)
    # one loop closure cannot remove all drift; observed ratios 0.46 0.24 0.23 0.40 0.23
    assert max(ratios) < 0.7 and np.mean(ratios) < 0.5, ratios


def test_se3_outlier_is_down_weighted() -> None:
    for seed in SEEDS:
        errors = {}
        for kernel in ("none", "huber", "cauchy"):
            graph, truth = noisy_se3_graph(np.random.default_rng(seed), outlier=True)
            errors[kernel] = se3_position_error(
                optimize_graph(graph, robust_kernel=kernel).poses, truth
            )
        graph, truth = noisy_se3_graph(np.random.default_rng(seed), outlier=False)
        clean = se3_position_error(optimize_graph(graph, robust_kernel="cauchy").poses, truth)
        # observed: none 5.5-5.9 m, cauchy 0.14-0.28 m (the same as without the outlier)
        assert errors["cauchy"] < 0.1 * errors["none"], (seed, errors)
        # Huber bounds the pull but does not remove it (observed 1.2-4.5 m against 5.5-5.9 m)
        assert errors["huber"] < 0.9 * errors["none"], (seed, errors)
        # under Cauchy the wrong closure has almost no pull: as if it were not there
        assert abs(errors["cauchy"] - clean) < 0.02, (seed, errors, clean)
    # the kernel applies to robust edges only, unless asked for every edge
    graph, truth = noisy_se3_graph(np.random.default_rng(0), outlier=True)
    every = optimize_graph(graph, robust_kernel="cauchy", loop_kernel_only=False)
    assert every.converged
    assert every.final_error != optimize_graph(graph, robust_kernel="cauchy").final_error


def test_se3_information_order() -> None:
    """A residual along x costs what the g2o information says for x (translation first)."""
    # g2o order (x, y, z, rx, ry, rz): tight on translation x, tight-ish on rotation about y
    info = np.diag([1e4, 1.0, 1.0, 1.0, 400.0, 1.0])
    graph = PoseGraph("SE3", {0: np.eye(4), 1: np.eye(4)}, [Edge(0, 1, np.eye(4), info)], set())
    d = 0.01
    for pose1, expected in [
        (se3([0, 0, 0], [d, 0, 0]), 1e4 * d**2),
        (se3([0, 0, 0], [0, d, 0]), 1.0 * d**2),
        (se3([d, 0, 0], [0, 0, 0]), 1.0 * d**2),
        (se3([0, d, 0], [0, 0, 0]), 400.0 * d**2),
    ]:
        chi2 = chi2_per_edge(graph, {0: np.eye(4), 1: pose1})
        assert chi2[0] == pytest.approx(expected, rel=1e-6)

    # a full (correlated) information with a small mixed residual: chi2 = xi^T Omega xi
    rng = np.random.default_rng(5)
    A = rng.normal(size=(6, 6))
    info = A @ A.T + np.eye(6)
    xi_t, xi_r = rng.normal(size=3) * 1e-4, rng.normal(size=3) * 1e-4
    graph = PoseGraph("SE3", {0: np.eye(4), 1: np.eye(4)}, [Edge(0, 1, np.eye(4), info)], set())
    chi2 = chi2_per_edge(graph, {0: np.eye(4), 1: se3(xi_r, xi_t)})
    xi = np.concatenate([xi_t, xi_r])
    assert chi2[0] == pytest.approx(xi @ info @ xi, rel=1e-3)
    # and a wrong (gtsam-order) reading would give a clearly different value
    xi_wrong = np.concatenate([xi_r, xi_t])
    assert abs(xi_wrong @ info @ xi_wrong - chi2[0]) > 1e-2 * chi2[0]


def test_ground_prior_keeps_roll_near_zero() -> None:
    # each step: 1 m forward, +0.05 rad roll (a miscalibrated gyro), +0.03 rad yaw (a real turn)
    step = se3(Rotation.from_euler("ZYX", [0.03, 0.0, 0.05]).as_rotvec(), [1.0, 0.0, 0.0])
    info = np.diag([100.0] * 3 + [100.0] * 3)  # rotation sigma 0.1 rad
    poses, edges = {0: np.eye(4)}, []
    for k in range(20):
        poses[k + 1] = poses[k] @ step
        edges.append(Edge(k, k + 1, step, info))
    graph = PoseGraph("SE3", poses, edges, set())

    def roll_pitch_yaw(T: np.ndarray) -> np.ndarray:
        yaw, pitch, roll = Rotation.from_matrix(T[:3, :3]).as_euler("ZYX")
        return np.array([roll, pitch, yaw])

    free = optimize_graph(graph)
    assert abs(roll_pitch_yaw(free.poses[20])[0]) > 0.5  # without the prior the roll piles up
    res = optimize_graph(graph, ground_prior_sigma_rad=0.01)
    assert res.converged
    rpy = np.array([roll_pitch_yaw(res.poses[k]) for k in range(21)])
    assert np.max(np.abs(rpy[:, 0])) < 0.02, rpy[:, 0]
    assert np.max(np.abs(rpy[:, 1])) < 0.02, rpy[:, 1]
    # yaw and translation stay free: the turn and the distance travelled survive
    assert rpy[20, 2] == pytest.approx(20 * 0.03, abs=0.03)
    steps = [np.linalg.norm(res.poses[k + 1][:3, 3] - res.poses[k][:3, 3]) for k in range(20)]
    assert np.allclose(steps, 1.0, atol=0.01)


# ------------------------------------------------------------------------------------------ real data


@pytest.mark.parametrize(("name", "ratio"), [("manhattan.g2o", 0.5), ("killian.g2o", 0.95)])
def test_real_graphs(name: str, ratio: float) -> None:
    path = REAL / name
    if not path.is_file():
        pytest.skip("shared data not present")
    graph = read_g2o(path)
    res = optimize_graph(graph)
    # observed (gtsam 4.3.0, defaults): manhattan 1306433.4 -> 72.939 in 5 iterations;
    # killian 117.49 -> 100.65 in 3 (its stored guess is already close to optimal)
    assert res.converged and res.iterations < 100
    assert res.final_error < ratio * res.initial_error, (res.initial_error, res.final_error)
    assert set(res.poses) == set(graph.poses)
    chi2 = chi2_per_edge(graph, res.poses)
    assert 0.5 * chi2.sum() == pytest.approx(res.final_error, rel=1e-6)


def test_bad_information_is_refused() -> None:
    poses = {0: np.zeros(3), 1: np.array([1.0, 0, 0])}
    for info in (
        np.diag([1.0, -1.0, 1.0]),
        np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
        np.full((3, 3), np.nan),
    ):
        graph = PoseGraph("SE2", poses, [Edge(0, 1, np.array([1.0, 0, 0]), info)], set())
        with pytest.raises(InputError, match="symmetric positive definite"):
            optimize_graph(graph)
        with pytest.raises(InputError, match="symmetric positive definite"):
            chi2_per_edge(graph)
