"""Pairwise consistency of loop closures (backend/loop_consistency.py) on synthetic laps."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import chi2  # the reference for the gate the module computes without it

from muqi_graph.backend import loop_consistency as lc
from muqi_graph.geometry import invert, rot_z, transform

STEP_SIGMA = np.array(
    [0.02, 0.02, 0.01, np.radians(0.2), np.radians(0.2), np.radians(0.5)]
)  # (t, r)
LOOP_SIGMA = np.array([0.02, 0.02, 0.02, np.radians(0.25), np.radians(0.25), np.radians(0.25)])


def _hat(xi: np.ndarray) -> np.ndarray:
    """(4, 4) se(3) matrix of xi = (t, r)."""
    t, r = xi[:3], xi[3:]
    X = np.zeros((4, 4))
    X[:3, :3] = [[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]]
    X[:3, 3] = t
    return X


def _exp(xi: np.ndarray) -> np.ndarray:
    return expm(_hat(xi))


def test_adjoint_moves_a_perturbation_across() -> None:
    T = transform(rot_z(0.7), (1.0, -2.0, 0.5))
    xi = np.array([0.01, -0.02, 0.03, 0.002, -0.001, 0.004])
    np.testing.assert_allclose(T @ _exp(xi), _exp(lc.adjoint(T) @ xi) @ T, atol=1e-12)


def _laps(seed: int = 0) -> SimpleNamespace:
    """A 20 m x 8 m rectangular route driven twice, a sweep every 2 m (28 per lap): the true poses
    and an odometry estimate drifting with STEP_SIGMA per step."""
    rng = np.random.default_rng(seed)
    corners = [(0.0, 0.0), (20.0, 0.0), (20.0, 8.0), (0.0, 8.0)]
    pts = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1]):
        n = int(round(np.hypot(x1 - x0, y1 - y0) / 2.0))
        pts += [
            (x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, np.arctan2(y1 - y0, x1 - x0))
            for k in range(n)
        ]
    lap = len(pts)
    gt = [transform(rot_z(th), (x, y, 0.0)) for x, y, th in pts * 2]
    est = [gt[0]]
    for k in range(len(gt) - 1):
        est.append(est[-1] @ invert(gt[k]) @ gt[k + 1] @ _exp(rng.normal(0.0, STEP_SIGMA)))
    step_cov = [np.diag(STEP_SIGMA**2)] * (len(gt) - 1)
    return SimpleNamespace(gt=gt, est=est, step_cov=step_cov, lap=lap, rng=rng)


def _loop(w: SimpleNamespace, i: int, j: int, offset: np.ndarray | None = None) -> SimpleNamespace:
    """A verified loop i -> j: the true relative pose with LOOP_SIGMA noise, or, with ``offset``
    (m, in sweep i's frame), registered to a look-alike place that far away (aliasing)."""
    Z = invert(w.gt[i]) @ w.gt[j] @ _exp(w.rng.normal(0.0, LOOP_SIGMA))
    if offset is not None:
        Z = transform(np.eye(3), offset) @ Z
    return SimpleNamespace(
        candidate=SimpleNamespace(i=i, j=j),
        T_ij=Z,
        accepted=True,
        reason="ok",
        information=np.diag(1.0 / LOOP_SIGMA**2),
    )


def test_relative_covariance_matches_chaining() -> None:
    w = _laps()
    odom = lc.OdometryCovariance(w.est, w.step_cov)
    a, b = 7, 31
    cov = np.zeros((6, 6))
    for k in range(a, b):  # cov(X Y) = Ad(Y^-1) cov(X) Ad(Y^-1)^T + cov(Y), step by step
        Y = invert(w.est[k]) @ w.est[k + 1]
        A = lc.adjoint(invert(Y))
        cov = A @ cov @ A.T + w.step_cov[k]
    X, got = odom.relative(a, b)
    np.testing.assert_allclose(X, invert(w.est[a]) @ w.est[b], atol=1e-12)
    np.testing.assert_allclose(got, cov, rtol=1e-9, atol=1e-12)
    Xi, back = odom.relative(b, a)
    np.testing.assert_allclose(Xi, invert(X), atol=1e-12)
    A = lc.adjoint(X)
    np.testing.assert_allclose(back, A @ cov @ A.T, rtol=1e-9, atol=1e-12)


def test_true_loops_agree_aliased_loop_does_not() -> None:
    w = _laps()
    odom = lc.OdometryCovariance(w.est, w.step_cov)
    gate = chi2.ppf(0.999, 6)
    true = [_loop(w, i, i + w.lap) for i in (3, 4, 5, 6, 20, 21)]
    for x, a in enumerate(true):
        for b in true[x + 1 :]:
            assert lc.cycle_distance(a, b, odom) < gate
    # a parallel drift 4 m to the side: the registration fits as well, the place is wrong
    alias = _loop(w, 5, 5 + w.lap + 1, offset=np.array([0.0, 4.0, 0.0]))
    assert all(lc.cycle_distance(t, alias, odom) > gate for t in true)


def test_largest_consistent_set_rejects_aliased_loops() -> None:
    """Five true loops and two aliased ones that agree with each other (the same look-alike drift,
    twice): the largest mutually consistent set is the five true ones."""
    w = _laps(seed=1)
    odom = lc.OdometryCovariance(w.est, w.step_cov)
    results = [_loop(w, i, i + w.lap) for i in (2, 3, 4, 20, 21)]
    results.insert(2, _loop(w, 10, 10 + w.lap, offset=np.array([0.0, 4.0, 0.0])))
    results.append(_loop(w, 11, 11 + w.lap, offset=np.array([0.0, 4.0, 0.0])))
    refused = SimpleNamespace(
        candidate=SimpleNamespace(i=0, j=40),
        T_ij=np.eye(4),
        accepted=False,
        reason="fitness 0.2 < 0.6",
        information=np.eye(6),
    )
    results.append(refused)
    aliased = {2, 6}
    assert lc.cycle_distance(results[2], results[6], odom) < chi2.ppf(
        0.999, 6
    )  # they agree: a clique of 2
    lc.reject_inconsistent(results, odom, 0.999)
    for k, r in enumerate(results[:-1]):
        assert r.accepted == (k not in aliased), (k, r.reason)
        if k in aliased:
            assert r.reason.startswith("pairwise inconsistent")
    assert results[-1].reason == "fitness 0.2 < 0.6"  # refused loops are left alone


@pytest.mark.parametrize("n", [0, 1])
def test_fewer_than_two_loops_kept(n: int) -> None:
    w = _laps()
    odom = lc.OdometryCovariance(w.est, w.step_cov)
    results = [_loop(w, 3, 3 + w.lap, offset=np.array([0.0, 4.0, 0.0]))][:n]
    assert lc.consistent_set(results, odom, 0.999) == set(range(n))


def test_step_count_checked() -> None:
    with pytest.raises(ValueError, match="step covariances"):
        lc.OdometryCovariance([np.eye(4)] * 3, [np.eye(6)])
