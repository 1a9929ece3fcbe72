"""Near edges (backend/near_edges.py): pairs, planar information, registrations on a mission."""

from __future__ import annotations

import numpy as np
import pytest

from muqi_graph.backend import loops, near_edges
from muqi_graph.backend.settings import LoopConfig
from muqi_graph.backend.sweeps import invert, pose_at
from muqi_graph.geometry import transform
from tests.conftest import short_config, simulated_sweeps


def test_near_candidates_pairs_and_doubtful() -> None:
    poses = [transform(np.eye(3), (float(k), 0.0, 0.0)) for k in range(6)]
    c = near_edges.near_candidates(6, poses, 3, doubtful={4})
    assert [(x.i, x.j) for x in c] == [(0, 2), (0, 3), (1, 3), (2, 5), (3, 5)]
    assert all(x.source == "near" for x in c)
    assert np.allclose(c[1].initial_guess, transform(np.eye(3), (3.0, 0.0, 0.0)))
    assert near_edges.near_candidates(6, poses, 1) == []


def test_planar_information_is_the_marginal_on_x_y_yaw() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    info = A @ A.T + 6 * np.eye(6)
    out = near_edges.planar_information(info)
    assert np.allclose(out, out.T) and np.linalg.eigvalsh(out).min() > 0
    cov, cov_out = np.linalg.inv(info), np.linalg.inv(out)
    keep = list(near_edges.PLANAR_AXES)
    # the x, y, yaw block of the covariance is kept: the same marginal
    assert np.allclose(cov_out[np.ix_(keep, keep)], cov[np.ix_(keep, keep)])
    free = [2, 3, 4]
    assert np.allclose(np.diag(cov_out)[free], near_edges.FREE_SIGMA**2)
    assert np.allclose(cov_out[np.ix_(free, keep)], 0.0)


@pytest.fixture(scope="module")
def corridor_sweeps(tmp_path_factory: pytest.TempPathFactory):
    cfg = short_config(90.0)
    m, sweeps = simulated_sweeps(cfg, "corridor", tmp_path_factory.mktemp("near_corridor") / "bag")
    odom = [s.T_odom_ref for s in sweeps]
    gt = [pose_at(m.ground_truth, s.t_ref) for s in sweeps]
    return sweeps, odom, gt


def test_near_edges_measure_the_steps_they_span(corridor_sweeps) -> None:
    """On a simulated corridor (and its turn at the end), the accepted near edges match the true
    relative poses in x, y and heading within their information, most of them, and say nothing
    about z, roll and pitch."""
    sweeps, odom, gt = corridor_sweeps
    assert len(sweeps) >= 5
    cfg = LoopConfig(near_span=3)
    results = near_edges.detect_near_edges(sweeps, odom, cfg)
    edges, pairs = [r for r in results if r.accepted], len(results)
    assert pairs == sum(1 for i in range(len(sweeps)) for g in (2, 3) if i + g < len(sweeps))
    assert len(edges) >= pairs // 2
    chi2, yaw_err = [], []
    for e in edges:
        i, j = e.candidate.i, e.candidate.j
        assert j - i in (2, 3)
        E = invert(invert(gt[i]) @ gt[j]) @ e.T_ij
        yaw = float(np.arctan2(E[1, 0], E[0, 0]))
        err = np.array([E[0, 3], E[1, 3], 0.0, 0.0, 0.0, yaw])
        chi2.append(err @ e.information @ err / near_edges.INFORMATION_SCALE)
        yaw_err.append(abs(np.degrees(yaw)))
        cov = np.linalg.inv(e.information)
        free = np.sqrt(np.diag(cov)[[2, 3, 4]] * near_edges.INFORMATION_SCALE)
        assert np.all(free >= near_edges.FREE_SIGMA * 0.999)
    # chi-square, 3 degrees of freedom, 0.999: the Cauchy kernel takes care of the rest
    assert np.mean(np.array(chi2) < 16.3) >= 0.75
    assert max(yaw_err) < 0.5
    none = near_edges.detect_near_edges(sweeps, odom, LoopConfig())
    assert none == []  # off by default


def test_one_pass_with_the_loops_gives_the_same_registrations(corridor_sweeps) -> None:
    """Loops and near pairs registered in one pass (as muqi process does) give what each gives
    alone, the loops in their order."""
    sweeps, odom, _ = corridor_sweeps
    cfg = LoopConfig(min_travel=4.0, near_span=2)
    cands = loops.find_candidates(sweeps, odom, cfg)
    assert cands, "the corridor's return should give loop candidates"
    got_loops, got_near = near_edges.register_with_loops(sweeps, odom, cands, cfg)
    alone_loops = loops.register_pairs(sweeps, odom, cands, cfg)
    alone_near = near_edges.detect_near_edges(sweeps, odom, cfg)
    assert [(r.candidate.i, r.candidate.j) for r in got_loops] == [(c.i, c.j) for c in cands]
    assert len(got_near) == len(alone_near)  # the same pairs, with the same verdicts
    assert [r.accepted for r in got_near] == [r.accepted for r in alone_near]
    for a, b in zip(got_loops + got_near, alone_loops + alone_near):
        assert np.array_equal(a.T_ij, b.T_ij) and np.allclose(a.information, b.information)
