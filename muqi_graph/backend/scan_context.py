"""Scan Context place descriptor (after Kim & Kim, IROS 2018), vectorised numpy.

A sweep's points (base_link at the sweep's reference time, z up, floor near z = 0) are binned in
polar coordinates about the base_link origin: ``num_rings`` equal rings out to ``max_radius``
and ``num_sectors`` equal sectors of azimuth. Each bin holds the maximum height (z) of its points,
clipped at 0; an empty bin is 0. The descriptor is the (rings, sectors) matrix.

*   **Ring key**: per ring, the fraction of non-empty sectors: invariant to yaw, used for fast
    retrieval (k-d tree, :class:`ScanContextDatabase`).
*   **Distance**: for every column shift ``k`` the mean cosine distance of the columns
    (sectors) that are non-empty in both descriptors; the minimum over shifts is the distance,
    in [0, 1] (0: identical up to a rotation about z), and its shift gives the yaw.

Yaw convention: if ``points_a = R_z(yaw) @ points_b`` (the same place seen from frame ``b``
rotated by ``yaw`` into frame ``a``, i.e. the rotation of ``T_a_b``), then
``np.roll(desc_b, k, axis=1) ~ desc_a`` and :func:`distance` returns ``yaw ~ k * 2 pi / sectors``,
wrapped to (-pi, pi]: it is the yaw of ``T_a_b`` to within a sector (6 deg with 60 sectors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

NUM_RINGS = 20
NUM_SECTORS = 60
MAX_RADIUS = 6.0
MIN_RADIUS = 0.35  # drops the robot's own body and mast


def descriptor(
    points: np.ndarray,
    num_rings: int = NUM_RINGS,
    num_sectors: int = NUM_SECTORS,
    max_radius: float = MAX_RADIUS,
    min_radius: float = MIN_RADIUS,
) -> np.ndarray:
    """(num_rings, num_sectors) max-height grid of ``points`` (N, 3), m.

    Ring ``r`` covers horizontal distances [r, r + 1) * max_radius / num_rings; sector ``s``
    covers azimuths [s, s + 1) * 2 pi / num_sectors - pi.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rho = np.hypot(pts[:, 0], pts[:, 1])
    keep = (rho >= min_radius) & (rho < max_radius) & np.isfinite(pts).all(axis=1)
    pts, rho = pts[keep], rho[keep]
    desc = np.zeros((num_rings, num_sectors))
    if len(pts) == 0:
        return desc
    ring = np.minimum((rho * (num_rings / max_radius)).astype(np.int64), num_rings - 1)
    theta = np.arctan2(pts[:, 1], pts[:, 0]) + np.pi
    sector = np.minimum((theta * (num_sectors / (2 * np.pi))).astype(np.int64), num_sectors - 1)
    height = np.maximum(pts[:, 2], 0.0)
    np.maximum.at(desc.reshape(-1), ring * num_sectors + sector, height)
    return desc


def ring_key(desc: np.ndarray) -> np.ndarray:
    """(num_rings,) fraction of non-empty sectors of every ring (yaw invariant)."""
    return (np.asarray(desc) > 0).mean(axis=1)


def sector_key(desc: np.ndarray) -> np.ndarray:
    """(num_sectors,) mean of every column (used to pre-align, not needed for the distance)."""
    return np.asarray(desc).mean(axis=0)


def distance(desc_a: np.ndarray, desc_b: np.ndarray) -> tuple[float, int, float]:
    """Scan Context distance of two descriptors over all column shifts.

    Returns:
        (distance in [0, 1], best shift k with ``np.roll(desc_b, k, axis=1) ~ desc_a``,
        yaw of T_a_b in rad, wrapped to (-pi, pi]). Two empty descriptors give distance 1.
    """
    a = np.asarray(desc_a, dtype=np.float64)
    b = np.asarray(desc_b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"descriptor shapes differ: {a.shape} vs {b.shape}")
    n_sec = a.shape[1]
    na = np.linalg.norm(a, axis=0)
    nb = np.linalg.norm(b, axis=0)
    an = np.divide(a, na, out=np.zeros_like(a), where=na > 0)
    bn = np.divide(b, nb, out=np.zeros_like(b), where=nb > 0)
    # shifted[k] = np.roll(bn, k, axis=1): column j of it is column (j - k) of bn
    idx = (np.arange(n_sec)[None, :] - np.arange(n_sec)[:, None]) % n_sec  # (k, j)
    shifted = bn[:, idx]  # (rings, k, j)
    dots = np.einsum("rj,rkj->kj", an, shifted)  # cosine similarity of column j for shift k
    valid = (na > 0)[None, :] & (nb[idx] > 0)  # (k, j)
    count = valid.sum(axis=1)
    sim = np.where(valid, dots, 0.0).sum(axis=1)
    mean_sim = np.divide(sim, count, out=np.zeros(n_sec), where=count > 0)
    dist = 1.0 - mean_sim
    dist[count == 0] = 1.0
    k = int(np.argmin(dist))
    yaw = float(np.angle(np.exp(1j * k * 2 * np.pi / n_sec)))
    return float(np.clip(dist[k], 0.0, 1.0)), k, yaw


@dataclass
class ScanContextMatch:
    """A retrieval result: database index, descriptor distance and yaw of T_match_query."""

    index: int
    distance: float
    yaw: float


class ScanContextDatabase:
    """Descriptors and ring keys of a list of sweeps, with a k-d tree over the ring keys."""

    def __init__(self, descriptors: list[np.ndarray]) -> None:
        self.descriptors = [np.asarray(d) for d in descriptors]
        keys = np.array([ring_key(d) for d in self.descriptors])
        self.keys = keys.reshape(len(self.descriptors), -1)
        self.tree = cKDTree(self.keys) if len(self.descriptors) else None

    @classmethod
    def from_points(cls, clouds: list[np.ndarray], **kwargs: float) -> ScanContextDatabase:
        """Database of the descriptors of ``clouds`` (each (N, 3), its own base_link frame)."""
        return cls([descriptor(c, **kwargs) for c in clouds])  # type: ignore[arg-type]

    def query(self, q: int, allowed: np.ndarray, num_keys: int = 10) -> list[ScanContextMatch]:
        """Best matches of descriptor ``q`` among the indices where ``allowed`` (bool mask) holds.

        The ``num_keys`` nearest ring keys (among the allowed ones) are compared with the full
        column-shift distance; returns them sorted by distance. ``yaw`` is that of T_match_q.
        """
        if self.tree is None or not allowed.any():
            return []
        n_allowed = int(allowed.sum())
        k = min(len(self.descriptors), num_keys)
        # query more than needed, then filter by the mask; fall back to brute force if too few
        _, idx = self.tree.query(self.keys[q], k=min(len(self.descriptors), k * 4))
        idx = np.atleast_1d(idx)
        idx = [int(i) for i in idx if i < len(self.descriptors) and allowed[i]][:k]
        if len(idx) < min(k, n_allowed):
            cand = np.nonzero(allowed)[0]
            d = np.linalg.norm(self.keys[cand] - self.keys[q], axis=1)
            idx = [int(i) for i in cand[np.argsort(d)[:k]]]
        out = []
        for i in idx:
            dist, _, yaw = distance(self.descriptors[i], self.descriptors[q])
            out.append(ScanContextMatch(i, dist, yaw))
        out.sort(key=lambda m: m.distance)
        return out
