"""Frontier-based goal selection (Yamauchi 1997) on the planning grid, and the thesis' random goals.

A *frontier cell* is a reachable traversable cell with an unknown 8-neighbour. Frontier cells are
grouped into 8-connected clusters; clusters smaller than ``min_frontier_cells`` are dropped. Every
frontier cell is scored by::

    score = gain - distance_weight * path_length

with ``gain`` the unknown area (m^2) within ``gain_radius`` of the cell (the expected information
of a visit: what the lidar can still uncover there) and ``path_length`` the geodesic cost (m, the
path length lengthened near walls, :func:`geodesic`) from the robot over traversable cells
(Dijkstra, scipy.sparse.csgraph). The best cell is the goal. The gain is counted at the frontier
cells only (:func:`unknown_area_near`), not convolved over the whole grid: a mine level's grid
has a million cells, its frontier a few hundred.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from muqi_graph.frontend.nav.grid_plan import PlanGrid
from muqi_graph.frontend.nav.settings import NavConfig

_EIGHT = np.ones((3, 3), bool)


@dataclass
class Geodesic:
    """Distances (m, inf = unreachable) from the robot's cell over traversable cells.

    ``pred`` holds the Dijkstra predecessors, so :meth:`path_to` can walk a path back.
    """

    dist: np.ndarray  # (H, W)
    pred: np.ndarray  # (H*W,) flat predecessor index, -9999 = none
    start: tuple[int, int]
    shape: tuple[int, int]

    def path_to(self, cell: tuple[int, int]) -> list[tuple[int, int]] | None:
        """Cells from the start to ``cell`` (None if unreachable)."""
        if not np.isfinite(self.dist[cell]):
            return None
        W = self.shape[1]
        k = cell[0] * W + cell[1]
        s = self.start[0] * W + self.start[1]
        out = []
        while k != s:
            out.append(divmod(int(k), W))
            k = self.pred[k]
            if k < 0:
                return None
        out.append(self.start)
        return out[::-1]


def geodesic(
    grid: PlanGrid,
    start: tuple[int, int],
    prefer_clearance: float = 0.6,
    clearance_weight: float = 2.0,
) -> Geodesic:
    """Dijkstra over the 8-connected traversable cells from ``start`` (which must be traversable).

    Edge cost = length * (1 + clearance_weight * max(0, prefer_clearance - clearance) /
    prefer_clearance) with the mean clearance of its two cells, as in :func:`.grid_plan.astar`:
    paths keep off the walls; ``dist`` is this cost (m, >= the path length).
    """
    H, W = grid.shape
    trav = grid.traversable
    pen = (
        1.0
        + clearance_weight
        * np.clip(prefer_clearance - grid.clearance, 0.0, None)
        / prefer_clearance
    )
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, w = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = trav[max(0, -dr) : H - max(0, dr), max(0, -dc) : W - max(0, dc)]
        b = trav[max(0, dr) : H - max(0, -dr) or None, max(0, dc) : W - max(0, -dc) or None]
        ia = idx[max(0, -dr) : H - max(0, dr), max(0, -dc) : W - max(0, dc)]
        ib = idx[max(0, dr) : H - max(0, -dr) or None, max(0, dc) : W - max(0, -dc) or None]
        ok = a & b
        rows.append(ia[ok])
        cols.append(ib[ok])
        pa = pen[max(0, -dr) : H - max(0, dr), max(0, -dc) : W - max(0, dc)][ok]
        pb = pen[max(0, dr) : H - max(0, -dr) or None, max(0, dc) : W - max(0, -dc) or None][ok]
        w.append(grid.cell * (math.sqrt(2) if dr and dc else 1.0) * 0.5 * (pa + pb))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    ww = np.concatenate(w)
    g = csr_matrix((ww, (r, c)), shape=(H * W, H * W))
    s = start[0] * W + start[1]
    d, pred = dijkstra(g, directed=False, indices=s, return_predecessors=True)
    return Geodesic(d.reshape(H, W), pred, start, (H, W))


@dataclass
class Frontiers:
    """Frontier cells (K, 2) (row, col) with their scores, gains (m^2) and path lengths (m)."""

    cells: np.ndarray
    scores: np.ndarray
    gains: np.ndarray
    lengths: np.ndarray
    clusters: int

    def __len__(self) -> int:
        return len(self.cells)

    def best(self) -> tuple[int, int] | None:
        """(row, col) of the highest-scoring frontier cell, or None when there are none."""
        if not len(self.cells):
            return None
        j = int(np.argmax(self.scores))
        return int(self.cells[j, 0]), int(self.cells[j, 1])


def find_frontiers(
    grid: PlanGrid, geo: Geodesic, cfg: NavConfig, excluded: np.ndarray | None = None
) -> Frontiers:
    """Reachable frontier cells, scored (see module doc).

    ``excluded``: (H, W) bool of cells not to use.
    """
    reach = np.isfinite(geo.dist)
    unknown = ~grid.known
    near_unknown = ndimage.binary_dilation(unknown, structure=_EIGHT)
    front = reach & near_unknown
    if excluded is not None:
        front &= ~excluded
    labels, n = ndimage.label(front, structure=_EIGHT)
    if n:
        sizes = ndimage.sum(front, labels, index=np.arange(1, n + 1))
        keep = np.zeros(n + 1, bool)
        keep[1:] = sizes >= cfg.min_frontier_cells
        front = keep[labels]
        n_kept = int(keep.sum())
    else:
        n_kept = 0
    rr, cc = np.nonzero(front)
    if rr.size == 0:
        z = np.zeros(0)
        return Frontiers(np.zeros((0, 2), int), z, z, z, 0)
    gains = unknown_area_near(unknown, rr, cc, cfg.gain_radius, grid.cell)
    lengths = geo.dist[rr, cc]
    scores = gains - cfg.distance_weight * lengths
    return Frontiers(np.column_stack([rr, cc]), scores, gains, lengths, n_kept)


def unknown_area_near(
    unknown: np.ndarray,
    rr: np.ndarray,
    cc: np.ndarray,
    radius: float,
    cell: float,
    chunk: int = 512,
) -> np.ndarray:
    """Unknown area (m^2) within ``radius`` m of each cell (rr[k], cc[k]) of the (H, W) mask
    ``unknown`` (a disk of whole cells; outside the grid counts as unknown): the same counts as a
    convolution of the whole mask with the disk, read at those cells."""
    k = int(math.ceil(radius / cell))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    disk = (yy**2 + xx**2) <= k * k
    pad = np.pad(unknown, k, constant_values=True)
    win = np.lib.stride_tricks.sliding_window_view(pad, disk.shape)
    out = np.empty(len(rr))
    for a in range(0, len(rr), chunk):  # (chunk, 2k+1, 2k+1) windows at a time
        out[a : a + chunk] = (win[rr[a : a + chunk], cc[a : a + chunk]] & disk).sum(axis=(1, 2))
    return out * cell**2


def random_goal(
    grid: PlanGrid, geo: Geodesic, cfg: NavConfig, rng: np.random.Generator
) -> tuple[int, int] | None:
    """The thesis' strategy: a random reachable free cell at least ``random_min_distance`` away."""
    reach = np.isfinite(geo.dist) & (geo.dist >= cfg.random_min_distance)
    rr, cc = np.nonzero(reach)
    if rr.size == 0:
        return None
    j = int(rng.integers(rr.size))
    return int(rr[j]), int(cc[j])
