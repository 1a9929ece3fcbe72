"""Odometry motion model: sample statistics against Thrun's formulas (table 5.6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.frontend.pf.motion import (
    motion_gaussian,
    odometry_deltas,
    predict,
    sample_motion_batch,
)

ALPHAS = (0.05, 0.02, 0.04, 0.03)


def test_deltas_and_predict_roundtrip():
    o0 = (1.0, 2.0, 0.3)
    o1 = (1.5, 2.4, 0.9)
    r1, t, r2 = odometry_deltas(*o0, *o1)
    assert t == pytest.approx(math.hypot(0.5, 0.4))
    np.testing.assert_allclose(predict(*o0, r1, t, r2), o1, atol=1e-12)
    # backwards motion: negative translation, small rot1
    r1b, tb, r2b = odometry_deltas(0, 0, 0, -0.3, 0.0, 0.0)
    assert tb == pytest.approx(-0.3) and abs(r1b) < 1e-12
    np.testing.assert_allclose(predict(0, 0, 0, r1b, tb, r2b), (-0.3, 0, 0), atol=1e-12)


def test_sample_statistics_match_thrun():
    rng = np.random.default_rng(1)
    start = np.array([0.5, -0.2, 0.4])
    o0 = np.array([0.0, 0.0, 0.0])
    o1 = np.array([0.8, 0.3, 0.5])
    r1, t, r2 = odometry_deltas(*o0, *o1)
    n = 40000
    s = sample_motion_batch(start, o0, o1, ALPHAS, rng, n)
    # recover the sampled (rot1, trans, rot2) of each sample relative to the start pose
    d = np.array([odometry_deltas(*start, *p) for p in s])
    a1, a2, a3, a4 = ALPHAS
    var = [a1 * r1**2 + a2 * t**2, a3 * t**2 + a4 * (r1**2 + r2**2), a1 * r2**2 + a2 * t**2]
    mean = [r1, t, r2]
    for k in range(3):
        se = math.sqrt(var[k] / n)
        assert d[:, k].mean() == pytest.approx(mean[k], abs=5 * se)
        assert d[:, k].var() == pytest.approx(var[k], rel=0.05)


def test_linearized_covariance_matches_samples():
    rng = np.random.default_rng(2)
    start = np.array([0.0, 0.0, 0.2])
    o0 = np.array([0.0, 0.0, 0.0])
    o1 = np.array([0.3, 0.05, 0.1])
    r1, t, r2 = odometry_deltas(*o0, *o1)
    s = sample_motion_batch(start, o0, o1, (0.01, 0.01, 0.01, 0.01), rng, 40000)
    S = motion_gaussian(start[2], r1, t, r2, 0.01, 0.01, 0.01, 0.01, 0.0, 0.0)
    C = np.cov(s.T)
    np.testing.assert_allclose(C, S, atol=0.05 * np.abs(S).max())


def test_floors_add_variance():
    rng = np.random.default_rng(3)
    s = sample_motion_batch(
        np.zeros(3), np.zeros(3), np.zeros(3), (0, 0, 0, 0), rng, 20000, 0.01, 0.02
    )
    assert s[:, 2].std() == pytest.approx(math.sqrt(2) * 0.02, rel=0.05)
