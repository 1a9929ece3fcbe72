"""Direction-wise constraint of a registration: a featureless drift vs a room."""

from __future__ import annotations

import numpy as np

from muqi_graph.backend import constraint as cs
from muqi_graph.backend.pipeline import build_graph
from muqi_graph.backend.settings import GraphConfig
from muqi_graph.backend.sweeps import Sweep


def _grid(a: np.ndarray, b: np.ndarray, step: float = 0.05) -> np.ndarray:
    u, v = np.meshgrid(a[::1], b[::1], indexing="ij")
    return np.column_stack([u.ravel(), v.ravel()])


def _corridor(rng: np.random.Generator) -> np.ndarray:
    """Floor, ceiling and two side walls of a 2 m wide corridor along x, 12 m long."""
    x = np.arange(-6.0, 6.0, 0.05)
    y = np.arange(-1.0, 1.0, 0.05)
    z = np.arange(0.0, 2.5, 0.05)
    xy = _grid(x, y)
    xz = _grid(x, z)
    parts = [
        np.column_stack([xy, np.zeros(len(xy))]),
        np.column_stack([xy, np.full(len(xy), 2.5)]),
        np.column_stack([xz[:, 0], np.full(len(xz), -1.0), xz[:, 1]]),
        np.column_stack([xz[:, 0], np.full(len(xz), 1.0), xz[:, 1]]),
    ]
    return np.concatenate(parts) + rng.normal(0, 0.003, (sum(len(p) for p in parts), 3))


def _room(rng: np.random.Generator) -> np.ndarray:
    """The corridor closed by end walls at x = +-2 m (a 4 x 2 m room)."""
    p = _corridor(rng)
    p = p[np.abs(p[:, 0]) <= 2.0]
    yz = _grid(np.arange(-1.0, 1.0, 0.05), np.arange(0.0, 2.5, 0.05))
    ends = [np.column_stack([np.full(len(yz), s), yz]) for s in (-2.0, 2.0)]
    return np.concatenate([p, *ends])


def _sweep(points: np.ndarray) -> Sweep:
    n = len(points)
    origins = np.tile([0.0, 0.0, 0.3], (n, 1))
    return Sweep(0, 0.0, 0.0, 0.0, (0, 1), points, origins, np.zeros(n), np.eye(4))


def test_drift_axis_is_the_weak_direction() -> None:
    rng = np.random.default_rng(3)
    corridor = [_sweep(_corridor(rng)) for _ in range(2)]
    room = [_sweep(_room(rng)) for _ in range(2)]
    H_corr = cs.consecutive_hessians(corridor, [np.eye(4), np.eye(4)])[0]
    H_room = cs.consecutive_hessians(room, [np.eye(4), np.eye(4)])[0]
    wt, vt, _, _ = cs.marginal_eigen(H_corr)
    assert wt[0] < 0.01  # nothing pins the position along the corridor
    assert abs(vt[0, 0]) > 0.99  # and that direction is x
    assert wt[1] > 0.1
    assert cs.marginal_eigen(H_room)[0][0] > 0.05


def test_kiss_factor_loosened_only_along_the_drift() -> None:
    rng = np.random.default_rng(4)
    T = np.eye(4)
    T[0, 3] = 0.5  # the second sweep is taken 0.5 m further along x
    corridor = [_sweep(_corridor(rng)), _sweep(_corridor(rng) - T[:3, 3])]
    room = [_sweep(_room(rng)), _sweep(_room(rng) - T[:3, 3])]
    cfg = GraphConfig()
    for sweeps, (lo, hi) in (
        (corridor, (0.9 * cs.MAX_SIGMA_SCALE, 1.01 * cs.MAX_SIGMA_SCALE)),
        (room, (1.0, 2.0)),
    ):
        H = cs.consecutive_hessians(sweeps, [np.eye(4), T])
        graph = build_graph([np.eye(4), T], [np.eye(4), T], [True, True], [], cfg, H)
        kiss_edge = graph.edges[0]
        cov = np.linalg.inv(kiss_edge.information)
        assert lo * cfg.kiss_sigma_xyz * 0.999 <= np.sqrt(cov[0, 0]) <= hi * cfg.kiss_sigma_xyz
        assert np.sqrt(cov[1, 1]) < 1.5 * cfg.kiss_sigma_xyz  # sideways stays tight


def test_constant_information_without_hessians() -> None:
    cfg = GraphConfig()
    T = np.eye(4)
    T[0, 3] = 0.5
    graph = build_graph([np.eye(4), T], [np.eye(4), T], [True, True], [], cfg, None)
    np.testing.assert_allclose(
        np.sqrt(np.diag(np.linalg.inv(graph.edges[0].information)))[:3], cfg.kiss_sigma_xyz
    )


def test_the_wheel_factors_are_loosened_by_the_wheel_scale_and_kiss_icps_are_not() -> None:
    cfg = GraphConfig()
    T = np.eye(4)
    T[0, 3] = 0.5
    plain = build_graph([np.eye(4), T], [np.eye(4), T], [True, True], [], cfg, None)
    loose = build_graph(
        [np.eye(4), T], [np.eye(4), T], [True, True], [], cfg, None, wheel_scale=10.0
    )
    kiss, wheel = plain.edges
    kiss_l, wheel_l = loose.edges
    np.testing.assert_allclose(kiss_l.information, kiss.information)
    np.testing.assert_allclose(wheel_l.information, wheel.information / 100.0)
