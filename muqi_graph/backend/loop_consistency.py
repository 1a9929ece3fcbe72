"""Pairwise consistency of loop closures with each other and the odometry (PCM).

A loop that passed its own checks (``loops.decide``) can still be a wrong place: two parallel
drifts of a mine look alike, and a registration between them fits well. One loop alone cannot
tell, but two loops can: for loops ``a = (i1, j1, Z1)`` and ``b = (i2, j2, Z2)`` (``Z`` = T_i_j)
the cycle

    E = Z1 * O(j1 -> j2) * Z2^-1 * O(i2 -> i1)

(``O`` the odometry between two sweeps) is the identity when both loops are right. Following
Mangelson, Dominic, Eustice & Vasudevan (ICRA 2018, "Pairwise Consistent Measurement Set
Maximization for Robust Multi-robot Map Merging"), ``a`` and ``b`` are *consistent* when the
squared Mahalanobis norm of ``log(E)`` under the cycle's covariance is below the chi-square
quantile (6 degrees of freedom, ``LoopConfig.pairwise_confidence``), and the kept loops are the
largest set that is consistent pair by pair: the maximum clique of the consistency graph
(``networkx.max_weight_clique``, exact branch and bound; the graphs here are a few hundred nodes,
nearly complete, where it is fast).

Covariances, all (6, 6) in g2o order (translation, rotation) for a right perturbation
``T exp(xi)``: each loop's is the inverse of its information (a weak drift axis carries
``WEAK_AXIS_SIGMA``, so the test does not look along it); the odometry's is accumulated from
the per-step covariances of the pose graph's odometry factors (the same noise model the graph
optimises with) by first-order propagation, ``cov(X Y) = Ad(Y^-1) cov(X) Ad(Y^-1)^T + cov(Y)``.
Approximation: when the two odometry legs of a cycle overlap (interleaved loops) they are
treated as independent.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import gammaincinv

from muqi_graph.geometry import hat, invert


def adjoint(T: np.ndarray) -> np.ndarray:
    """(6, 6) adjoint of a (4, 4) transform in (translation, rotation) order:
    ``T exp(xi) = exp(Ad(T) xi) T``."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = hat(t) @ R
    A[3:, 3:] = R
    return A


def _transport(cov: np.ndarray, T: np.ndarray) -> np.ndarray:
    A = adjoint(T)
    return A @ cov @ A.T


class OdometryCovariance:
    """Covariance of the odometry between any two sweeps, from per-step covariances.

    ``poses``: (n) T_world_sweep (4, 4), the estimate the loops came from; ``step_cov``: (n - 1)
    covariances (6, 6) of ``poses[k]^-1 poses[k+1]`` (right perturbation, frame k+1).
    Prefix sums make each query O(1): ``C[k]`` is the covariance of ``poses[0]^-1 poses[k]``.
    """

    def __init__(self, poses: list[np.ndarray], step_cov: list[np.ndarray]) -> None:
        if len(step_cov) != max(len(poses) - 1, 0):
            raise ValueError(f"{len(poses)} poses but {len(step_cov)} step covariances")
        self.poses = [np.asarray(T, dtype=np.float64) for T in poses]
        C = [np.zeros((6, 6))]
        for k, S in enumerate(step_cov):
            X = invert(self.poses[k]) @ self.poses[k + 1]
            C.append(_transport(C[-1], invert(X)) + np.asarray(S, dtype=np.float64))
        self.C = C

    def relative(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """(T_a_b (4, 4), its covariance (6, 6)) of the odometry from sweep a to sweep b (either
        order)."""
        lo, hi = min(a, b), max(a, b)
        X = invert(self.poses[lo]) @ self.poses[hi]
        cov = self.C[hi] - _transport(self.C[lo], invert(X))
        w, V = np.linalg.eigh(0.5 * (cov + cov.T))  # the difference of prefixes: clip round-off
        cov = (V * np.maximum(w, 0.0)) @ V.T
        if a <= b:
            return X, cov
        return invert(X), _transport(cov, X)  # (X exp(xi))^-1 = X^-1 exp(-Ad(X) xi)


def cycle_distance(a: Any, b: Any, odom: OdometryCovariance) -> float:
    """Squared Mahalanobis norm of the cycle of loops ``a`` and ``b`` (LoopResults) through the
    odometry."""
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    parts.append((a.T_ij, np.linalg.inv(a.information)))
    parts.append(odom.relative(a.candidate.j, b.candidate.j))
    Zb = b.T_ij
    parts.append((invert(Zb), _transport(np.linalg.inv(b.information), Zb)))
    parts.append(odom.relative(b.candidate.i, a.candidate.i))
    E = np.eye(4)
    for T, _ in parts:
        E = E @ T
    cov = np.zeros((6, 6))
    B = np.eye(4)  # product of the factors after the current one
    for T, S in reversed(parts):
        cov += _transport(S, invert(B))
        B = T @ B
    xi = np.concatenate([E[:3, 3], Rotation.from_matrix(E[:3, :3]).as_rotvec()])
    try:
        return float(xi @ np.linalg.solve(0.5 * (cov + cov.T), xi))
    except np.linalg.LinAlgError:
        return float("inf")


def consistent_set(results: list[Any], odom: OdometryCovariance, confidence: float) -> set[int]:
    """Indices (into ``results``) of the largest pairwise-consistent set among the accepted ones."""
    import networkx as nx

    acc = [k for k, r in enumerate(results) if r.accepted]
    if len(acc) < 2:
        return set(acc)
    # the chi-square quantile with 6 degrees of freedom, 2 P^-1(3, q): scipy.stats' chi2.ppf gives
    # the same values, but importing scipy.stats costs 0.5 s CPU per run (docs/speed.md)
    gate = float(2.0 * gammaincinv(3.0, confidence))
    G = nx.Graph()
    G.add_nodes_from(acc)
    for x, ka in enumerate(acc):
        for kb in acc[x + 1 :]:
            if cycle_distance(results[ka], results[kb], odom) <= gate:
                G.add_edge(ka, kb)
    clique, _ = nx.max_weight_clique(G, weight=None)
    return set(clique)


def reject_inconsistent(
    results: list[Any], odom: OdometryCovariance, confidence: float
) -> list[Any]:
    """Refuse (in place) the accepted loops outside :func:`consistent_set`; returns ``results``."""
    keep = consistent_set(results, odom, confidence)
    n_acc = sum(r.accepted for r in results)
    for k, r in enumerate(results):
        if r.accepted and k not in keep:
            r.accepted = False
            r.reason = (
                f"pairwise inconsistent: outside the largest set of mutually consistent loops "
                f"({len(keep)} of {n_acc})"
            )
    return results
