"""Synthetic drifts with known sections, centrelines and volumes (shared by the survey tests).

Section coordinates: ``u`` to the right of the centreline, ``v`` up from the floor, metres. The
arched profile is the built-in mine's back (``muqi_graph.sim.worlds._build_mine``): at a distance
``d`` from the nearer wall, ``v = wall_h + (crown - wall_h) * sqrt(1 - (1 - s)^2)`` with
``s = clip(d / half_width, 0, 1)`` (an elliptic quadrant each side).

All meshes are closed (end caps fanned from the profile's centroid), consistently wound, float64.
"""

from __future__ import annotations

import numpy as np


def arch_v(u: np.ndarray, width: float, wall_h: float, crown: float) -> np.ndarray:
    """Height of the mine's arched back above the floor at offset ``u`` from the centreline, m."""
    half = 0.5 * width
    s = np.clip((half - np.abs(u)) / half, 0.0, 1.0)
    return wall_h + (crown - wall_h) * np.sqrt(1.0 - (1.0 - s) ** 2)


def profile_ring(
    width: float = 4.0,
    height: float = 3.5,
    arched: bool = False,
    crown: float | None = None,
    step: float = 0.1,
    n_arch: int = 64,
) -> np.ndarray:
    """(P, 2) closed profile (first point not repeated), counter-clockwise in (u, v).

    Flat: a ``width`` x ``height`` rectangle, floor at v = 0. Arched: walls ``height`` high and the
    mine's arch up to ``crown`` (default ``height + 0.7``), ``n_arch`` points per half arch.
    """
    half = 0.5 * width
    nf = max(int(round(width / step)), 1)
    nw = max(int(round(height / step)), 1)
    floor = np.column_stack([np.linspace(-half, half, nf + 1)[:-1], np.zeros(nf)])
    right = np.column_stack([np.full(nw, half), np.linspace(0.0, height, nw + 1)[:-1]])
    if arched:
        c = height + 0.7 if crown is None else crown
        phi = np.linspace(0.0, np.pi / 2, n_arch + 1)
        d = half * (1.0 - np.cos(phi))  # from the wall: (1 - s) = cos(phi), v - wall = sin(phi)
        v = height + (c - height) * np.sin(phi)
        r_arch = np.column_stack([half - d, v])  # right wall top -> crown
        l_arch = np.column_stack([-(half - d), v])[::-1][1:]  # crown -> left wall top
        back = np.concatenate([r_arch, l_arch])
    else:
        back = np.column_stack([np.linspace(half, -half, nf + 1), np.full(nf + 1, height)])
    left = np.column_stack([np.full(nw, -half), np.linspace(height, 0.0, nw + 1)[1:]])
    ring = np.concatenate([floor, right, back, left[:-1] if len(left) > 1 else left])
    # drop exact duplicates (corners)
    keep = np.ones(len(ring), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(ring, axis=0), axis=1) > 1e-12
    ring = ring[keep]
    if np.linalg.norm(ring[0] - ring[-1]) < 1e-12:
        ring = ring[:-1]
    return ring


def polygon_area(ring: np.ndarray) -> float:
    """Shoelace area of a closed (P, 2) ring, m^2."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def arched_area(width: float, wall_h: float, crown: float) -> float:
    """Analytic area of the arched profile: rectangle plus two elliptic quadrants, m^2."""
    return width * wall_h + (crown - wall_h) * (0.5 * width) * np.pi / 2.0


def sweep(
    ring: np.ndarray, centre: np.ndarray, right: np.ndarray, caps: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Sweep a (P, 2) profile along a centreline (S, 3) with per-station right vectors (S, 3)
    (up = world z): a tube (S * P vertices), closed by two fan caps when ``caps``.

    Returns (V (N, 3) float64, F (M, 3) int64), outward normals.
    """
    s, p = len(centre), len(ring)
    up = np.array([0.0, 0.0, 1.0])
    v = (
        centre[:, None, :]
        + ring[None, :, :1] * right[:, None, :]
        + ring[None, :, 1:2] * up[None, None, :]
    ).reshape(-1, 3)
    i = np.arange(s - 1)[:, None] * p
    j = np.arange(p)[None, :]
    a = i + j
    b = i + (j + 1) % p
    c = a + p
    d = b + p
    f = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    if caps:
        c0 = len(v)
        cen = ring.mean(axis=0)
        ends = []
        for k, ctr in ((0, centre[0]), (s - 1, centre[-1])):
            ends.append(ctr + cen[0] * right[k] + cen[1] * up)
        v = np.vstack([v, ends])
        jj = np.arange(p)
        cap0 = np.stack([np.full(p, c0), (jj + 1) % p, jj], -1)
        last = (s - 1) * p
        cap1 = np.stack([np.full(p, c0 + 1), last + jj, last + (jj + 1) % p], -1)
        f = np.concatenate([f, cap0, cap1])
    # outward normals: flip when the signed volume is negative
    tri = v[f]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if vol < 0:
        f = f[:, ::-1]
    return v, f.astype(np.int64)


def straight_drift(
    length: float = 20.0,
    width: float = 4.0,
    height: float = 3.5,
    arched: bool = False,
    crown: float | None = None,
    step: float = 0.25,
    caps: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """A closed straight drift along +x from (0, 0, 0) to (length, 0, 0), floor at z = 0.

    Its section is :func:`profile_ring` (width, height, arched, crown): area
    ``polygon_area(profile_ring(...))``, volume that times ``length``.
    """
    n = max(int(round(length / step)), 1)
    x = np.linspace(0.0, length, n + 1)
    centre = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    right = np.tile([0.0, -1.0, 0.0], (len(x), 1))  # cross(+x, +z) = -y
    return sweep(profile_ring(width, height, arched, crown), centre, right, caps)


def arc_centreline(radius: float, angle_deg: float, step: float = 0.05) -> np.ndarray:
    """(S, 3) arc of ``radius`` about the z axis from angle 0 counter-clockwise, z = 0."""
    th = np.deg2rad(angle_deg)
    n = max(int(np.ceil(radius * th / step)), 2)
    phi = np.linspace(0.0, th, n + 1)
    return np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.zeros_like(phi)])


def curved_drift(
    radius: float = 30.0,
    angle_deg: float = 60.0,
    width: float = 5.0,
    height: float = 5.0,
    arched: bool = False,
    crown: float | None = None,
    step: float = 0.25,
    caps: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed bend of the profile along an arc of ``radius`` (about the z axis, from angle 0
    counter-clockwise): (V, F, true centreline (S, 3) at 5 cm steps).

    The profile is symmetric about the centreline, so by Pappus the volume is
    ``area * radius * angle`` (the arc length at the centreline radius).
    """
    th = np.deg2rad(angle_deg)
    n = max(int(np.ceil(radius * th / step)), 2)
    phi = np.linspace(0.0, th, n + 1)
    centre = np.column_stack([radius * np.cos(phi), radius * np.sin(phi), np.zeros_like(phi)])
    right = np.column_stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])  # radial outwards
    v, f = sweep(profile_ring(width, height, arched, crown), centre, right, caps)
    return v, f, arc_centreline(radius, angle_deg)


def remove_caps(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same tube without its two end caps (an open mesh): drops the triangles that use the
    two cap-centre vertices (the last two vertices of :func:`sweep`)."""
    n = len(V)
    keep = ~np.isin(F, [n - 2, n - 1]).any(axis=1)
    return V, F[keep]
