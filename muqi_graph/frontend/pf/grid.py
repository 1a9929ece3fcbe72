"""Occupancy grids of all particles, in shared copy-on-write tiles.

The world is cut into tiles of 64 x 64 cells (cell (ix, iy) holds the points
``ix * cell <= x < (ix + 1) * cell``). Every particle has a table ``table[p, jy, jx]`` of tile ids
(-1: never seen) into one pool. A tile holds, per cell: the occupancy log-odds, the number of
beam endpoints that fell into it, and the mean position of those endpoints inside the cell (as in
gmapping's point accumulators: the scan matcher measures distances to that mean, which gives
sub-cell precision). Tiles are reference counted: resampling copies tables (tile ids), not
cells; a particle that writes into a tile it shares first copies it (copy on write). The pool
grows by doubling; tiles whose count drops to zero go back on a free stack.

Memory is therefore one map plus the tiles the particles changed since their last common
ancestor: 64 KiB per tile (4 float32 channels x 4096 cells).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TILE_SHIFT = 6
TILE = 1 << TILE_SHIFT
TMASK = TILE - 1


@njit(cache=True)
def _copy_on_write(table, p, jy, jx, lo, mx, my, cnt, refcnt, free_stack, nfree):
    """Give particle p a tile of its own at (jy, jx): a fresh zero tile or a copy of the shared
    one; returns its id.

    Callers test ``tid < 0 or refcnt[tid] != 1`` themselves and call this only then: calling it
    for every cell (LLVM does not inline a function that copies tiles) made the insertion take
    twice as long (docs/speed.md)."""
    tid = table[p, jy, jx]
    k = nfree[0] - 1
    new = free_stack[k]
    nfree[0] = k
    if tid < 0:
        lo[new] = 0.0
        mx[new] = 0.0
        my[new] = 0.0
        cnt[new] = 0.0
    else:
        lo[new] = lo[tid]
        mx[new] = mx[tid]
        my[new] = my[tid]
        cnt[new] = cnt[tid]
        refcnt[tid] -= 1
    refcnt[new] = 1
    table[p, jy, jx] = new
    return new


@njit(cache=True)
def integrate_scans(
    start_p,
    poses,
    lox,
    loy,
    bx,
    by,
    hit,
    trace,
    inv_res,
    l_occ,
    l_free,
    l_min,
    l_max,
    table,
    tx0,
    ty0,
    lo,
    mx,
    my,
    cnt,
    refcnt,
    free_stack,
    nfree,
    w_occ=None,
    trace_frac=None,
):
    """Insert one scan into the maps of particles start_p.. (robot poses ``poses`` (P, 3)).

    ``bx, by`` (B,): beam end points in the robot frame (m), clipped to the usable range;
    ``lox, loy``: laser origin in the robot frame; ``hit[b]``: the end point is an obstacle;
    ``trace[b]``: trace free space along beam b. Returns the first particle not done (P when all
    are done): the caller grows the pool when it returns early (too few free tiles), then calls
    again from there. The table must cover every cell touched.
    ``w_occ`` (B,) or None: beam b's hit adds ``w_occ[b] * l_occ`` (a noisy far return counts less).
    ``trace_frac`` (B,) or None: free space is traced over this fraction of beam b, from the laser
    (a noisy return that overshoots the wall must not erase it); None: up to the end cell.
    """
    P = poses.shape[0]
    B = bx.shape[0]
    for p in range(start_p, P):
        c = math.cos(poses[p, 2])
        s = math.sin(poses[p, 2])
        ox = (poses[p, 0] + c * lox - s * loy) * inv_res
        oy = (poses[p, 1] + s * lox + c * loy) * inv_res
        # upper bound of the tiles written: the bounding box of the scan
        x0 = ox
        x1 = ox
        y0 = oy
        y1 = oy
        for b in range(B):
            if not (hit[b] or trace[b]):
                continue
            ex = (poses[p, 0] + c * bx[b] - s * by[b]) * inv_res
            ey = (poses[p, 1] + s * bx[b] + c * by[b]) * inv_res
            x0 = min(x0, ex)
            x1 = max(x1, ex)
            y0 = min(y0, ey)
            y1 = max(y1, ey)
        ntiles = ((int(math.floor(x1)) >> TILE_SHIFT) - (int(math.floor(x0)) >> TILE_SHIFT) + 1) * (
            (int(math.floor(y1)) >> TILE_SHIFT) - (int(math.floor(y0)) >> TILE_SHIFT) + 1
        )
        if ntiles > nfree[0]:
            return p
        cx0 = int(math.floor(ox))
        cy0 = int(math.floor(oy))
        for b in range(B):
            if not (hit[b] or trace[b]):
                continue
            exf = (poses[p, 0] + c * bx[b] - s * by[b]) * inv_res
            eyf = (poses[p, 1] + s * bx[b] + c * by[b]) * inv_res
            cx1 = int(math.floor(exf))
            cy1 = int(math.floor(eyf))
            if trace[b]:
                # Bresenham from the laser cell to the end cell, end cell excluded
                tx1 = cx1
                ty1 = cy1
                if trace_frac is not None:
                    f = trace_frac[b]
                    tx1 = int(math.floor(ox + f * (exf - ox)))
                    ty1 = int(math.floor(oy + f * (eyf - oy)))
                dx = abs(tx1 - cx0)
                dy = -abs(ty1 - cy0)
                sx = 1 if cx0 < tx1 else -1
                sy = 1 if cy0 < ty1 else -1
                err = dx + dy
                x = cx0
                y = cy0
                last_jx = -1 << 40
                last_jy = -1 << 40
                tid = -1
                while not (x == tx1 and y == ty1):
                    jx = (x >> TILE_SHIFT) - tx0
                    jy = (y >> TILE_SHIFT) - ty0
                    if jx != last_jx or jy != last_jy:
                        tid = table[p, jy, jx]
                        if tid < 0 or refcnt[tid] != 1:
                            tid = _copy_on_write(
                                table, p, jy, jx, lo, mx, my, cnt, refcnt, free_stack, nfree
                            )
                        last_jx = jx
                        last_jy = jy
                    v = lo[tid, y & TMASK, x & TMASK] + l_free
                    lo[tid, y & TMASK, x & TMASK] = v if v > l_min else l_min
                    e2 = 2 * err
                    if e2 >= dy:
                        err += dy
                        x += sx
                    if e2 <= dx:
                        err += dx
                        y += sy
            if hit[b]:
                jx = (cx1 >> TILE_SHIFT) - tx0
                jy = (cy1 >> TILE_SHIFT) - ty0
                tid = table[p, jy, jx]
                if tid < 0 or refcnt[tid] != 1:
                    tid = _copy_on_write(
                        table, p, jy, jx, lo, mx, my, cnt, refcnt, free_stack, nfree
                    )
                ly = cy1 & TMASK
                lx = cx1 & TMASK
                if w_occ is None:
                    v = lo[tid, ly, lx] + l_occ
                else:
                    v = lo[tid, ly, lx] + w_occ[b] * l_occ
                lo[tid, ly, lx] = v if v < l_max else l_max
                n = cnt[tid, ly, lx] + 1.0
                cnt[tid, ly, lx] = n
                mx[tid, ly, lx] += (exf - cx1 - mx[tid, ly, lx]) / n
                my[tid, ly, lx] += (eyf - cy1 - my[tid, ly, lx]) / n
    return P


@njit(cache=True)
def _resample_tables(table, idx, refcnt, free_stack, nfree):
    P, H, W = table.shape
    new = np.empty_like(table)
    for p in range(P):
        new[p] = table[idx[p]]
    for p in range(P):
        for jy in range(H):
            for jx in range(W):
                t = new[p, jy, jx]
                if t >= 0:
                    refcnt[t] += 1
    for p in range(P):
        for jy in range(H):
            for jx in range(W):
                t = table[p, jy, jx]
                if t >= 0:
                    refcnt[t] -= 1
                    if refcnt[t] == 0:
                        free_stack[nfree[0]] = t
                        nfree[0] += 1
    table[:] = new


class TileMaps:
    """The occupancy maps of ``n_particles`` particles in one reference-counted tile pool."""

    def __init__(self, n_particles: int, cell: float, capacity: int = 64) -> None:
        self.cell = float(cell)
        self.inv_res = 1.0 / self.cell
        self.P = int(n_particles)
        self.tx0 = 0
        self.ty0 = 0
        self.table = np.full((self.P, 0, 0), -1, dtype=np.int32)
        self._alloc(capacity)

    # -- pool -------------------------------------------------------------------------------
    def _alloc(self, capacity: int) -> None:
        self.lo = np.zeros((capacity, TILE, TILE), np.float32)
        self.mx = np.zeros_like(self.lo)
        self.my = np.zeros_like(self.lo)
        self.cnt = np.zeros_like(self.lo)
        self.refcnt = np.zeros(capacity, np.int32)
        self.free_stack = np.arange(capacity - 1, -1, -1, dtype=np.int32)
        self.nfree = np.array([capacity], np.int64)

    @property
    def capacity(self) -> int:
        """Number of tiles the pool has room for (used and free)."""
        return self.lo.shape[0]

    @property
    def tiles_in_use(self) -> int:
        """Number of pool tiles referenced by some particle."""
        return int(self.capacity - self.nfree[0])

    def grow_pool(self) -> None:
        """Double the pool's capacity, keeping every tile's id and contents."""
        old = self.capacity
        new = old * 2
        for name in ("lo", "mx", "my", "cnt"):
            a = getattr(self, name)
            b = np.zeros((new, TILE, TILE), np.float32)
            b[:old] = a
            setattr(self, name, b)
        rc = np.zeros(new, np.int32)
        rc[:old] = self.refcnt
        self.refcnt = rc
        fs = np.empty(new, np.int32)
        k = int(self.nfree[0])
        fs[:k] = self.free_stack[:k]
        added = np.arange(new - 1, old - 1, -1, dtype=np.int32)
        fs[k : k + len(added)] = added
        self.free_stack = fs
        self.nfree = np.array([k + len(added)], np.int64)

    def memory_bytes(self) -> int:
        """Bytes of the tiles in use plus the tables (the pool's spare capacity not counted)."""
        return self.tiles_in_use * TILE * TILE * 4 * 4 + self.table.nbytes

    # -- tables --------------------------------------------------------------------------------
    def ensure_covers(self, x0: float, y0: float, x1: float, y1: float, pad_tiles: int = 4) -> None:
        """Grow the tile tables so that the box [x0, x1] x [y0, y1] (m) is covered."""
        tx_lo = int(math.floor(x0 * self.inv_res)) >> TILE_SHIFT
        tx_hi = int(math.floor(x1 * self.inv_res)) >> TILE_SHIFT
        ty_lo = int(math.floor(y0 * self.inv_res)) >> TILE_SHIFT
        ty_hi = int(math.floor(y1 * self.inv_res)) >> TILE_SHIFT
        H, W = self.table.shape[1:]
        if (
            H
            and W
            and tx_lo >= self.tx0
            and ty_lo >= self.ty0
            and tx_hi < self.tx0 + W
            and ty_hi < self.ty0 + H
        ):
            return
        if H and W:
            tx_lo, ty_lo = min(tx_lo, self.tx0), min(ty_lo, self.ty0)
            tx_hi, ty_hi = max(tx_hi, self.tx0 + W - 1), max(ty_hi, self.ty0 + H - 1)
        tx_lo -= pad_tiles
        ty_lo -= pad_tiles
        tx_hi += pad_tiles
        ty_hi += pad_tiles
        new = np.full((self.P, ty_hi - ty_lo + 1, tx_hi - tx_lo + 1), -1, np.int32)
        if H and W:
            oy, ox = self.ty0 - ty_lo, self.tx0 - tx_lo
            new[:, oy : oy + H, ox : ox + W] = self.table
        self.table = new
        self.tx0, self.ty0 = tx_lo, ty_lo

    # -- operations ----------------------------------------------------------------------------
    def integrate(
        self,
        poses: np.ndarray,
        lox: float,
        loy: float,
        bx: np.ndarray,
        by: np.ndarray,
        hit: np.ndarray,
        trace: np.ndarray,
        l_occ: float,
        l_free: float,
        l_min: float,
        l_max: float,
        w_occ: np.ndarray | None = None,
        trace_frac: np.ndarray | None = None,
    ) -> None:
        """Insert one scan into every particle's map (poses (P, 3) robot poses); ``w_occ`` (B,):
        per-beam weight of ``l_occ`` (None: 1); ``trace_frac`` (B,): traced fraction of each beam
        (None: all of it); see :func:`integrate_scans`."""
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        reach = (
            float(np.sqrt(bx * bx + by * by).max(initial=0.0))
            + math.hypot(lox, loy)
            + 2 * self.cell
        )
        self.ensure_covers(
            poses[:, 0].min() - reach,
            poses[:, 1].min() - reach,
            poses[:, 0].max() + reach,
            poses[:, 1].max() + reach,
        )
        p = 0
        while p < self.P:
            p = integrate_scans(
                p,
                poses,
                lox,
                loy,
                bx,
                by,
                hit,
                trace,
                self.inv_res,
                l_occ,
                l_free,
                l_min,
                l_max,
                self.table,
                self.tx0,
                self.ty0,
                self.lo,
                self.mx,
                self.my,
                self.cnt,
                self.refcnt,
                self.free_stack,
                self.nfree,
                w_occ,
                trace_frac,
            )
            if p < self.P:
                self.grow_pool()

    def resample(self, idx: np.ndarray) -> None:
        """Particle p takes the map of particle idx[p] (tile references are copied, not cells)."""
        _resample_tables(
            self.table, np.asarray(idx, np.int64), self.refcnt, self.free_stack, self.nfree
        )

    def share_from(self, src: int) -> None:
        """Every particle takes particle src's map (used after the first scan)."""
        self.resample(np.full(self.P, src, np.int64))

    def unique_tiles(self) -> int:
        """Number of distinct tiles referenced by all particles' tables."""
        t = self.table[self.table >= 0]
        return int(np.unique(t).size)

    def dense(self, p: int) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Particle p's map as dense arrays over its known tiles: (log-odds, hit counts, x0, y0).

        Arrays are (rows = y, cols = x) with row 0 at y0 (the lowest y); unknown cells are 0.
        """
        tab = self.table[p]
        ys, xs = np.nonzero(tab >= 0)
        if ys.size == 0:
            return np.zeros((1, 1), np.float32), np.zeros((1, 1), np.float32), 0.0, 0.0
        jy0, jy1, jx0, jx1 = ys.min(), ys.max(), xs.min(), xs.max()
        H = (jy1 - jy0 + 1) * TILE
        W = (jx1 - jx0 + 1) * TILE
        lo = np.zeros((H, W), np.float32)
        cnt = np.zeros((H, W), np.float32)
        for jy, jx in zip(ys, xs):
            t = tab[jy, jx]
            r, c = (jy - jy0) * TILE, (jx - jx0) * TILE
            lo[r : r + TILE, c : c + TILE] = self.lo[t]
            cnt[r : r + TILE, c : c + TILE] = self.cnt[t]
        x0 = (self.tx0 + jx0) * TILE * self.cell
        y0 = (self.ty0 + jy0) * TILE * self.cell
        return lo, cnt, x0, y0

    def logodds_at(self, p: int, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Log-odds of particle p's map at points (m); 0 where unknown."""
        ix = np.floor(np.asarray(x) * self.inv_res).astype(np.int64)
        iy = np.floor(np.asarray(y) * self.inv_res).astype(np.int64)
        jx = (ix >> TILE_SHIFT) - self.tx0
        jy = (iy >> TILE_SHIFT) - self.ty0
        H, W = self.table.shape[1:]
        ok = (jx >= 0) & (jy >= 0) & (jx < W) & (jy < H)
        out = np.zeros(ix.shape, np.float32)
        t = np.full(ix.shape, -1, np.int64)
        t[ok] = self.table[p, jy[ok], jx[ok]]
        k = t >= 0
        out[k] = self.lo[t[k], iy[k] & TMASK, ix[k] & TMASK]
        return out
