"""Planning on the occupancy grid: classes of cells, inflation, reachability, A*, waypoints.

A :class:`PlanGrid` is the PF map (log-odds, :meth:`TileMaps.dense`) downsampled to ``plan_cell``
(m): a planning cell is *occupied* when any of its map cells is occupied, *free* when it holds a
known cell and no occupied one, *unknown* otherwise. *Traversable* cells are free cells farther
than ``inflation`` (m) from every occupied cell: where the robot's centre may go. Arrays are
(rows = y, cols = x), row 0 at ``y0``; cell (r, c) covers ``x0 + c*cell .. x0 + (c+1)*cell``.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from muqi_graph.frontend.nav.traversability import DROP, FREE, OBSTACLE, UNKNOWN, TraversabilityGrid

SQRT2 = math.sqrt(2.0)
_NEIGHBOURS = [
    (-1, -1, SQRT2),
    (-1, 0, 1.0),
    (-1, 1, SQRT2),
    (0, -1, 1.0),
    (0, 1, 1.0),
    (1, -1, SQRT2),
    (1, 0, 1.0),
    (1, 1, SQRT2),
]


@dataclass
class PlanGrid:
    """Planning grid: (H, W) masks of the cell classes and the clearance (m) of every cell."""

    free: np.ndarray  # (H, W) bool
    occupied: np.ndarray  # (H, W) bool
    known: np.ndarray  # (H, W) bool
    clearance: np.ndarray  # (H, W) float, distance to the nearest occupied cell centre, m
    traversable: np.ndarray  # (H, W) bool
    x0: float
    y0: float
    cell: float

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (rows along y, cols along x)."""
        return self.free.shape

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a point (may lie outside the grid)."""
        return int(math.floor((y - self.y0) / self.cell)), int(
            math.floor((x - self.x0) / self.cell)
        )

    def center(self, r: int | np.ndarray, c: int | np.ndarray) -> tuple:
        """(x, y) of cell centres."""
        return self.x0 + (np.asarray(c) + 0.5) * self.cell, self.y0 + (
            np.asarray(r) + 0.5
        ) * self.cell

    def inside(self, r: int, c: int) -> bool:
        """True when cell (row, col) lies on the grid."""
        return 0 <= r < self.shape[0] and 0 <= c < self.shape[1]

    def nearest_traversable(
        self, x: float, y: float, max_dist: float = 1.0, mask: np.ndarray | None = None
    ) -> tuple[int, int] | None:
        """Traversable cell (within ``mask`` if given) nearest to (x, y), within ``max_dist`` m."""
        ok = self.traversable if mask is None else (self.traversable & mask)
        r0, c0 = self.cell_of(x, y)
        k = int(math.ceil(max_dist / self.cell))
        ra, rb = max(r0 - k, 0), min(r0 + k + 1, self.shape[0])
        ca, cb = max(c0 - k, 0), min(c0 + k + 1, self.shape[1])
        if ra >= rb or ca >= cb:
            return None
        rr, cc = np.nonzero(ok[ra:rb, ca:cb])
        if rr.size == 0:
            return None
        d = (rr + ra - r0) ** 2 + (cc + ca - c0) ** 2
        j = int(np.argmin(d))
        if math.sqrt(d[j]) * self.cell > max_dist:
            return None
        return int(rr[j] + ra), int(cc[j] + ca)


def logodds_classes(
    lo: np.ndarray, occupied_threshold: float, free_threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(occupied, free, known) masks of a log-odds grid; unknown cells hold exactly 0."""
    known = lo != 0
    # p > threshold  <=>  log-odds > logit(threshold): no exp over the whole grid
    occ = known & (lo > math.log(occupied_threshold / (1.0 - occupied_threshold)))
    free = known & (lo < math.log(free_threshold / (1.0 - free_threshold)))
    return occ, free, known


def build_plan_grid(
    lo: np.ndarray,
    x0: float,
    y0: float,
    map_cell: float,
    plan_cell: float,
    inflation: float,
    occupied_threshold: float = 0.65,
    free_threshold: float = 0.196,
    pad: float = 1.0,
) -> PlanGrid:
    """Planning grid of a log-odds map ``lo`` (rows = y from ``y0``, cols = x from ``x0``, cells of
    ``map_cell`` m), padded with ``pad`` m of unknown so that frontiers at the map's edge exist."""
    occ, free, known = logodds_classes(lo, occupied_threshold, free_threshold)
    k = max(1, int(round(plan_cell / map_cell)))
    H, W = lo.shape
    Hp, Wp = -(-H // k) * k, -(-W // k) * k

    def pool(m: np.ndarray) -> np.ndarray:
        full = np.zeros((Hp, Wp), bool)
        full[:H, :W] = m
        out = full[
            0::k, 0::k
        ].copy()  # OR of the k*k strided views: much faster than any() over axes
        for dr in range(k):
            for dc in range(k):
                if dr or dc:
                    out |= full[dr::k, dc::k]
        return out

    occ_p, free_p, known_p = pool(occ), pool(free), pool(known)
    free_p &= ~occ_p
    cell = k * map_cell
    n = int(math.ceil(pad / cell))
    occ_p = np.pad(occ_p, n)
    free_p = np.pad(free_p, n)
    known_p = np.pad(known_p, n)
    if occ_p.any():
        clearance = ndimage.distance_transform_edt(~occ_p, sampling=cell)
    else:
        clearance = np.full(occ_p.shape, np.inf)
    trav = free_p & (clearance > inflation)
    return PlanGrid(free_p, occ_p, known_p, clearance, trav, x0 - n * cell, y0 - n * cell, cell)


def merge_traversability(
    grid: PlanGrid,
    trav: TraversabilityGrid,
    inflation: float,
    wall_margin: float = 0.15,
    pad: float = 1.0,
    floor_free: bool = True,
) -> PlanGrid:
    """The planning grid with the traversability grid's cells added (both in the map frame).

    The grid grows to hold every known traversability cell (and ``pad`` m of unknown round
    them). Known floor (FREE) is known free space where the occupancy map has none (a cavern
    wider than the lidar's range shows its floor before any wall); OBSTACLE cells farther than
    ``wall_margin`` m from an occupied cell and not tall (:meth:`TraversabilityGrid.tall`: the
    height band sees those), and every DROP cell, become occupied. Clearance and
    traversable cells (farther than ``inflation`` m from every occupied cell) follow. With
    ``floor_free`` False only the obstacles and drops are added (the grid keeps its extent).
    """
    cls, tx0, ty0 = trav.classes()
    seen = (cls != UNKNOWN) if floor_free else (cls >= OBSTACLE)
    if not seen.any():
        return grid
    tr, tc = np.nonzero(seen)
    tcell = trav.cell
    cell = grid.cell
    H, W = grid.shape
    # the union of both extents, on the planning grid's lattice
    pad = pad if floor_free else 0.0
    lo_x = min(grid.x0, tx0 + tc.min() * tcell - pad)
    hi_x = max(grid.x0 + W * cell, tx0 + (tc.max() + 1) * tcell + pad)
    lo_y = min(grid.y0, ty0 + tr.min() * tcell - pad)
    hi_y = max(grid.y0 + H * cell, ty0 + (tr.max() + 1) * tcell + pad)
    c_lo = int(math.floor((lo_x - grid.x0) / cell + 1e-9))
    r_lo = int(math.floor((lo_y - grid.y0) / cell + 1e-9))
    Wn = int(math.ceil((hi_x - grid.x0) / cell - 1e-9)) - c_lo
    Hn = int(math.ceil((hi_y - grid.y0) / cell - 1e-9)) - r_lo
    dr, dc = -r_lo, -c_lo

    def grown(a: np.ndarray, fill) -> np.ndarray:
        out = np.full((Hn, Wn), fill, a.dtype)
        out[dr : dr + H, dc : dc + W] = a
        return out

    free, occ, known = (
        grown(grid.free, False),
        grown(grid.occupied, False),
        grown(grid.known, False),
    )
    # new cells lie >= pad from every occupied cell of the old grid
    clearance = grown(grid.clearance, max(pad, float(np.max(grid.clearance, initial=0.0))))
    x0, y0 = grid.x0 + c_lo * cell, grid.y0 + r_lo * cell
    # the traversability class at every planning cell's centre (within the grid's seen box)
    ra, rb = tr.min(), tr.max() + 1
    ca, cb = tc.min(), tc.max() + 1
    ys = y0 + (np.arange(Hn) + 0.5) * cell
    xs = x0 + (np.arange(Wn) + 0.5) * cell
    ir = np.floor((ys - ty0) / tcell).astype(int)
    ic = np.floor((xs - tx0) / tcell).astype(int)
    rows = np.nonzero((ir >= ra) & (ir < rb))[0]
    cols = np.nonzero((ic >= ca) & (ic < cb))[0]
    if not (rows.size and cols.size):
        return grid
    sub = cls[np.ix_(ir[rows], ic[cols])]
    win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    low = ~trav.tall()[np.ix_(ir[rows], ic[cols])]  # tall obstacles are the occupancy map's
    blocked = (sub == DROP) | ((sub == OBSTACLE) & low & (clearance[win] > wall_margin))
    if floor_free:
        known[win] |= sub != UNKNOWN
        free[win] |= (sub == FREE) & ~occ[win]
    else:
        known[win] |= blocked
    if blocked.any():
        occ[win] |= blocked
        free[win] &= ~blocked
        # clearance: the nearer of the old occupied cells and the new ones, near the new ones
        br, bc = np.nonzero(blocked)
        m = int(math.ceil(max(inflation, 0.6) / cell)) + 2
        pr0, pr1 = max(rows[0] + br.min() - m, 0), min(rows[0] + br.max() + m + 1, Hn)
        pc0, pc1 = max(cols[0] + bc.min() - m, 0), min(cols[0] + bc.max() + m + 1, Wn)
        newb = np.zeros((pr1 - pr0, pc1 - pc0), bool)
        newb[rows[0] + br - pr0, cols[0] + bc - pc0] = True
        d = ndimage.distance_transform_edt(~newb, sampling=cell)
        clearance[pr0:pr1, pc0:pc1] = np.minimum(clearance[pr0:pr1, pc0:pc1], d)
    trav_ok = free & (clearance > inflation)
    return PlanGrid(free, occ, known, clearance, trav_ok, x0, y0, cell)


def reachable_from(grid: PlanGrid, start: tuple[int, int]) -> np.ndarray:
    """Traversable cells 8-connected to ``start``, bool (H, W); empty if it is not traversable."""
    out = np.zeros(grid.shape, bool)
    if not grid.inside(*start) or not grid.traversable[start]:
        return out
    labels, _ = ndimage.label(grid.traversable, structure=np.ones((3, 3), int))
    return labels == labels[start]


def astar(
    grid: PlanGrid,
    start: tuple[int, int],
    goal: tuple[int, int],
    prefer_clearance: float = 0.6,
    clearance_weight: float = 2.0,
) -> list[tuple[int, int]] | None:
    """A* over traversable cells, 8-connected; step cost = length * (1 + clearance_weight * max(0,
    prefer_clearance - clearance) / prefer_clearance), which keeps paths off the walls. Octile
    heuristic (admissible: costs are >= lengths). Returns the cells from start to goal or None.

    Hand-written (heapq) because the grid changes at every replan and is small (~10^4 cells); a
    library planner would need a graph built each time.
    """
    if not (grid.inside(*start) and grid.inside(*goal)):
        return None
    trav = grid.traversable
    if not trav[start] or not trav[goal]:
        return None
    H, W = grid.shape
    pen = (
        1.0
        + clearance_weight
        * np.clip(prefer_clearance - grid.clearance, 0.0, None)
        / prefer_clearance
    )
    gr, gc = goal

    def h(r: int, c: int) -> float:
        dr, dc = abs(r - gr), abs(c - gc)
        return (dr + dc) + (SQRT2 - 2.0) * min(dr, dc)

    best = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(*start), 0.0, start)]
    closed = set()
    while heap:
        _, g, node = heapq.heappop(heap)
        if node in closed:
            continue
        if node == goal:
            path = [node]
            while node in parent:
                node = parent[node]
                path.append(node)
            return path[::-1]
        closed.add(node)
        r, c = node
        for dr, dc, length in _NEIGHBOURS:
            nr, nc = r + dr, c + dc
            if nr < 0 or nc < 0 or nr >= H or nc >= W or not trav[nr, nc]:
                continue
            ng = g + length * 0.5 * (pen[r, c] + pen[nr, nc])
            nb = (nr, nc)
            if ng < best.get(nb, math.inf):
                best[nb] = ng
                parent[nb] = node
                heapq.heappush(heap, (ng + h(nr, nc), ng, nb))
    return None


def line_clear(
    grid: PlanGrid, a: tuple[int, int], b: tuple[int, int], min_clearance: float = 0.0
) -> bool:
    """True when every cell on the segment between cell centres a and b is traversable and at
    least ``min_clearance`` m from the nearest occupied cell."""
    n = int(max(abs(b[0] - a[0]), abs(b[1] - a[1])) * 2) + 1
    rr = np.rint(np.linspace(a[0], b[0], n + 1)).astype(int)
    cc = np.rint(np.linspace(a[1], b[1], n + 1)).astype(int)
    return bool(
        grid.traversable[rr, cc].all() and (grid.clearance[rr, cc] >= min_clearance - 1e-9).all()
    )


def path_waypoints(
    grid: PlanGrid, path: list[tuple[int, int]], max_spacing: float, comfort: float = 0.45
) -> list[tuple[float, float]]:
    """Waypoints (x, y) m along a cell path: repeatedly the farthest cell, at most ``max_spacing`` m
    on, whose straight segment stays on traversable cells with a clearance of at least ``comfort``
    m, or of the path's own smallest clearance in between where the path is tighter (so shortcuts
    never hug a wall more than the path does); ends at the path's end."""
    if not path:
        return []
    out = []
    i = 0
    max_cells = max(1, int(max_spacing / grid.cell))
    clear = np.array([grid.clearance[c] for c in path])
    while i < len(path) - 1:
        j = min(len(path) - 1, i + max_cells)
        while j > i + 1 and not line_clear(
            grid, path[i], path[j], min(comfort, float(clear[i : j + 1].min()))
        ):
            j -= 1
        out.append(path[j])
        i = j
    return [(float(x), float(y)) for x, y in (grid.center(r, c) for r, c in out)]


def path_length(grid: PlanGrid, path: list[tuple[int, int]]) -> float:
    """Length of a cell path, m."""
    if len(path) < 2:
        return 0.0
    p = np.asarray(path, float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() * grid.cell)
