"""The thesis' artificial potential field (section 2.3.1, eqs. 2.3-2.7) and its step rule (3.2).

For a robot position q = (x, y) and a goal q_goal, in one planar frame (m)::

    U(q)      = U_att(q) + U_rep(q)                                        (2.3)
    U_att(q)  = 1/2 zeta d^2(q, q_goal)                                    (2.4)
    grad U_att = zeta (q - q_goal)                                         (2.5)
    U_rep(q)  = 1/2 eta (1/D(q) - 1/Q*)^2   if D(q) <= Q*, else 0          (2.6)
    grad U_rep = eta (1/Q* - 1/D(q)) (1/D(q)^2) grad D(q)   if D <= Q*     (2.7)

D(q) is the distance to the nearest point of an obstacle and grad D(q) = (q - c) / D(q) the unit
vector from that nearest point c to q. Obstacles are given as point sets (lidar endpoints, map
cells, sampled outlines); each set is one obstacle with its own D, and the repulsive terms of
several obstacles add up (superposition, as the thesis' Fig. 3.10b shows one field per obstacle).
With a single point set (a scan, the map) D is the distance to the nearest obstacle point, exactly
as eq. 2.6 defines it.

One *field step* (thesis 3.2) moves ``step`` metres down the gradient: the intermediate goal
``q - step * grad U / |grad U|`` that the polar controller drives to next (the goal itself when it
is closer than one step). The speed limit falls from ``speed_open`` (0.3 m/s) in the open to
``speed_near`` (0.05 m/s) near obstacles (thesis 3.3), linearly in the nearest-obstacle distance
between ``slow_far`` and ``slow_near``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from muqi_graph.frontend.nav.settings import NavConfig


class Obstacles:
    """Obstacle point sets with nearest-point queries.

    Args:
        sets: a list of (N_i, 2) arrays of obstacle points, m, in the field's frame; one array per
            obstacle. Empty arrays are ignored.
    """

    def __init__(self, sets: list[np.ndarray]) -> None:
        self.sets = [np.asarray(s, float).reshape(-1, 2) for s in sets]
        self.sets = [s for s in self.sets if len(s)]
        self.trees = [cKDTree(s) for s in self.sets]

    def __len__(self) -> int:
        return len(self.sets)

    def nearest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per obstacle: distances D (K, M) and nearest points (K, M, 2) of query points (M, 2)."""
        q = np.atleast_2d(q)
        if not self.trees:
            return np.full((0, len(q)), np.inf), np.zeros((0, len(q), 2))
        d = np.empty((len(self.trees), len(q)))
        c = np.empty((len(self.trees), len(q), 2))
        for k, (tree, pts) in enumerate(zip(self.trees, self.sets)):
            dk, ik = tree.query(q)
            d[k] = dk
            c[k] = pts[ik]
        return d, c

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Distance to the nearest obstacle point of any set, (M,) m (inf without obstacles)."""
        d, _ = self.nearest(q)
        return d.min(axis=0) if len(d) else np.full(len(np.atleast_2d(q)), np.inf)


def attractive_potential(q: np.ndarray, goal: np.ndarray, zeta: float) -> np.ndarray:
    """Eq. 2.4 at points q (M, 2) -> (M,)."""
    d = np.atleast_2d(q) - np.asarray(goal, float)
    return 0.5 * zeta * np.einsum("ij,ij->i", d, d)


def attractive_gradient(q: np.ndarray, goal: np.ndarray, zeta: float) -> np.ndarray:
    """Eq. 2.5 at points q (M, 2) -> (M, 2)."""
    return zeta * (np.atleast_2d(q) - np.asarray(goal, float))


def repulsive_potential(
    q: np.ndarray, obstacles: Obstacles, eta: float, q_star: float
) -> np.ndarray:
    """Eq. 2.6 summed over the obstacles, at points q (M, 2) -> (M,).

    Inside an obstacle point (D = 0): inf.
    """
    d, _ = obstacles.nearest(q)
    with np.errstate(divide="ignore"):
        u = np.where(d <= q_star, 0.5 * eta * (1.0 / d - 1.0 / q_star) ** 2, 0.0)
    return u.sum(axis=0) if len(u) else np.zeros(len(np.atleast_2d(q)))


def repulsive_gradient(
    q: np.ndarray, obstacles: Obstacles, eta: float, q_star: float
) -> np.ndarray:
    """Eq. 2.7 summed over the obstacles, at points q (M, 2) -> (M, 2)."""
    q = np.atleast_2d(q)
    d, c = obstacles.nearest(q)
    g = np.zeros_like(q, dtype=float)
    for k in range(len(d)):
        dk = np.maximum(d[k], 1e-9)
        inside = dk <= q_star
        grad_d = (q - c[k]) / dk[:, None]
        mag = eta * (1.0 / q_star - 1.0 / dk) / dk**2
        g += np.where(inside[:, None], mag[:, None] * grad_d, 0.0)
    return g


def total_gradient(
    q: np.ndarray, goal: np.ndarray, obstacles: Obstacles, zeta: float, eta: float, q_star: float
) -> np.ndarray:
    """Grad U = grad U_att + grad U_rep (eq. 2.3) at q (M, 2) -> (M, 2)."""
    return attractive_gradient(q, goal, zeta) + repulsive_gradient(q, obstacles, eta, q_star)


def speed_limit(clearance: float, cfg: NavConfig) -> float:
    """Speed limit (m/s) for the nearest-obstacle distance ``clearance`` (m), thesis 3.3."""
    if clearance >= cfg.slow_far:
        return cfg.speed_open
    if clearance <= cfg.slow_near:
        return cfg.speed_near
    u = (clearance - cfg.slow_near) / (cfg.slow_far - cfg.slow_near)
    return cfg.speed_near + u * (cfg.speed_open - cfg.speed_near)


@dataclass(frozen=True)
class FieldStep:
    """One step of the field from q: the intermediate goal (x, y) m, grad U there, the nearest
    obstacle distance D (m) and the speed limit (m/s) for the polar controller."""

    goal: tuple[float, float]
    gradient: tuple[float, float]
    clearance: float
    speed: float

    @property
    def gradient_norm(self) -> float:
        """|grad U| at q (a vanishing one away from the waypoint marks a local minimum)."""
        return float(np.hypot(*self.gradient))


def field_step(
    q: tuple[float, float],
    goal: tuple[float, float],
    obstacles: Obstacles,
    cfg: NavConfig,
    step: float | None = None,
) -> FieldStep:
    """The next intermediate goal from q toward ``goal``: ``step`` m down the gradient of U."""
    step = cfg.step if step is None else step
    qa = np.asarray(q, float)
    ga = np.asarray(goal, float)
    g = total_gradient(qa[None], ga, obstacles, cfg.zeta, cfg.eta, cfg.q_star)[0]
    clearance = float(obstacles.clearance(qa[None])[0])
    speed = speed_limit(clearance, cfg)
    n = float(np.hypot(*g))
    to_goal = float(np.hypot(*(ga - qa)))
    if to_goal <= step and clearance > cfg.q_star:
        return FieldStep((float(ga[0]), float(ga[1])), (float(g[0]), float(g[1])), clearance, speed)
    if n < 1e-12:
        return FieldStep((float(qa[0]), float(qa[1])), (0.0, 0.0), clearance, speed)
    nxt = qa - min(step, max(to_goal, 1e-3)) * g / n
    return FieldStep((float(nxt[0]), float(nxt[1])), (float(g[0]), float(g[1])), clearance, speed)


def descend(
    start: tuple[float, float],
    goal: tuple[float, float],
    obstacles: Obstacles,
    cfg: NavConfig,
    step: float | None = None,
    tolerance: float = 0.05,
    max_steps: int = 2000,
) -> np.ndarray:
    """The path of repeated field steps from ``start`` (the thesis' white dots of Fig. 3.10):
    (K, 2) positions, ending within ``tolerance`` of the goal or after ``max_steps``."""
    q = (float(start[0]), float(start[1]))
    path = [q]
    for _ in range(max_steps):
        if np.hypot(goal[0] - q[0], goal[1] - q[1]) <= tolerance:
            break
        q = field_step(q, goal, obstacles, cfg, step).goal
        path.append(q)
    return np.array(path)


def circle_points(center: tuple[float, float], radius: float, spacing: float = 0.05) -> np.ndarray:
    """Points (N, 2) on a circle's outline, ``spacing`` m apart: a round obstacle as a point set."""
    n = max(8, int(np.ceil(2 * np.pi * radius / spacing)))
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])
