"""The joint refinement of a no-wheels mission's knots (backend/lidar_motion_refine.py)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from muqi_graph.backend.lidar_motion_refine import refine_knots
from muqi_graph.backend.settings import LidarMotionConfig

ROOM = np.array([[0.0, -3.0, 0.0], [10.0, 3.0, 3.0]])  # a box: min and max corner, m
SPEED = 0.1  # m/s along x
SWEEP_S, KNOTS = 8.0, 8  # a sweep's duration and its segments


def _position(t: np.ndarray) -> np.ndarray:
    return np.c_[2.0 + SPEED * t, np.zeros_like(t), np.full_like(t, 0.3)]


def _hits(origin: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Where rays (N, 3) from ``origin`` (N, 3) inside the box leave it."""
    with np.errstate(divide="ignore"):
        far = np.where(d > 0, (ROOM[1] - origin) / d, (ROOM[0] - origin) / d)
    return origin + d * np.nanmin(np.where(far > 0, far, np.inf), axis=1)[:, None]


def _mission(sweeps: int, seed: int) -> tuple[list[Any], list[tuple[np.ndarray, np.ndarray]]]:
    """Sweeps (their times) and their points in base_link at beam time (the base does not turn),
    with ``s`` over each sweep."""
    rng = np.random.default_rng(seed)
    out, inputs = [], []
    for k in range(sweeps):
        t0 = k * SWEEP_S
        out.append(SimpleNamespace(t_start=t0, t_end=t0 + SWEEP_S))
        t = np.sort(rng.uniform(t0, t0 + SWEEP_S, 3000))
        d = rng.normal(size=(len(t), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = _position(t)
        inputs.append((_hits(p, d) - p + rng.normal(0.0, 0.005, (len(t), 3)), (t - t0) / SWEEP_S))
    return out, inputs


def _knots(sweeps: list[Any], bump: float) -> list[list[np.ndarray]]:
    """The true knots, with the last three of every other sweep pushed ``bump`` m along x (a
    chain that overshot at the nod's end) and the next sweep starting there."""
    knots = []
    for k, sw in enumerate(sweeps):
        t = np.linspace(sw.t_start, sw.t_end, KNOTS + 1)
        kn = []
        for j, p in enumerate(_position(t)):
            T = np.eye(4)
            T[:3, 3] = p - _position(np.zeros(1))[0]
            if (k % 2 == 0 and j >= KNOTS - 2) or (k % 2 == 1 and j == 0):
                T[0, 3] += bump
            kn.append(T)
        knots.append(kn)
    return knots


def _error(sweeps: list[Any], knots: list[list[np.ndarray]]) -> float:
    truth = _knots(sweeps, 0.0)
    return max(
        float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
        for ka, kb in zip(knots, truth)
        for a, b in zip(ka, kb)
    )


def test_the_neighbours_take_out_a_chain_that_overshot_at_the_nods_ends() -> None:
    sweeps, inputs = _mission(6, seed=0)
    chain = _knots(sweeps, 0.08)
    refined = refine_knots(sweeps, inputs, chain, LidarMotionConfig())  # type: ignore[arg-type]
    assert _error(sweeps, chain) > 0.079
    assert _error(sweeps, refined) < 0.02


def test_the_refinement_leaves_true_knots_where_they_are_and_is_repeatable() -> None:
    sweeps, inputs = _mission(4, seed=1)
    truth = _knots(sweeps, 0.0)
    a = refine_knots(sweeps, inputs, truth, LidarMotionConfig())  # type: ignore[arg-type]
    b = refine_knots(sweeps, inputs, truth, LidarMotionConfig())  # type: ignore[arg-type]
    assert _error(sweeps, a) < 0.005
    assert all(np.array_equal(x, y) for ka, kb in zip(a, b) for x, y in zip(ka, kb))
