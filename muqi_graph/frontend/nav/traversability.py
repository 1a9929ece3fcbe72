"""Traversability from the nodding lidar's 3D points: a 2.5D grid beside the PF's occupancy map.

Every revolution's returns, placed in 3D with their own tilt (the virtual scan's geometry) and
moved into the map frame with the PF pose, are binned into square cells of ``cell`` m (cell
(r, c) covers ``x0 + c*cell .. x0 + (c+1)*cell``, rows along y; cells are aligned to multiples of
``cell`` in the map frame). Per cell the grid keeps the point count, the sums of z and z^2 and
the highest height above ``floor_ref`` of the points between ``floor_ref - max_depth`` and the
robot's height above the floor the robot stands on (``floor_ref``; higher points cannot touch the
robot). From those:

- **floor height** ``h``: the mean height of the cell's points (m, map frame; NaN = unknown, fewer
  than ``min_points`` points);
- **slope**: the gradient of ``h``, a least-squares plane over the known 8-neighbours within a
  step plus the steepest slope of the cell's height (rad; a farther neighbour is a discontinuity);
- **step**: how far the cell stands above a known 8-neighbour after the slope
  (``max(h - h_n + grad h . d)``, m): a discontinuity the wheels must climb; only its higher
  side is an obstacle (a rock's top, a ledge's rim), so the floor beside a wall's foot or a rock
  is not (the planner's inflation keeps the robot off it);
- **roughness**: the standard deviation of the cell's heights (m): rubble, a wall's foot, a rock's
  side;
- **drop-off** (negative obstacle): rays that went below ``floor_ref - drop_margin`` where the
  floor should have stopped them (returns below that level, and rays without a return pointed
  down steeply enough to have met a floor within range) cross that level above a cell; the cell
  is a drop when it has no floor of its own or a floor lower than the crossing by more than a
  step.

A cell is an *obstacle* when its step, slope or roughness is over the robot's limits (Kobuki:
12 mm step, about 15 deg slope), a *drop* as above, *free* when known and neither, *unknown*
otherwise (:data:`UNKNOWN`, :data:`FREE`, :data:`OBSTACLE`, :data:`DROP`). An obstacle cell with
a point higher than ``tall`` above its ``floor_ref`` is *tall* (:meth:`TraversabilityGrid.tall`):
the height band saw it too, so the occupancy map holds it and only the low obstacles (rocks,
steps, slopes under the band) and the drops are added to the planner, field and watchdog.
Everything is vectorised numpy; classes are recomputed lazily, only over the cells changed since
the last query (and a one-cell margin), so a long mission costs per revolution what a short one
does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UNKNOWN, FREE, OBSTACLE, DROP = 0, 1, 2, 3
DROP_EVIDENCE = 2.0  # a drop needs two returns below the floor level, or four lost ones
_GROW = 128  # cells added on a side when the grid grows (12.8 m at 0.1 m)
_NB = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass(frozen=True)
class TerrainLimits:
    """What the robot drives over, and how the grid reads points (SI units, m and rad).

    Attributes:
        max_step: highest discontinuity the wheels climb, m (Kobuki: 12 mm).
        max_slope: steepest slope driven, rad (about 15 deg).
        max_roughness: largest standard deviation of a cell's heights, m.
        min_points: points a cell needs to be known.
        robot_height: points higher than this above ``floor_ref`` (plus what the slope allows at
            their distance) are ignored: they cannot touch the robot, m.
        max_depth: points lower than ``floor_ref`` by more than this are ignored, m.
        drop_margin: rays below ``floor_ref - drop_margin`` are drop-off evidence, m.
        drop_range: ... where they cross that level within this horizontal distance of the
            robot, m.
        drop_range_lost: ... and rays without a return within this, m.
        drop_slack: a return is drop-off evidence only this much lower still per metre of its
            horizontal distance (the tilt's error; 0: off), m/m.
        min_range: points closer than this horizontally to the robot are ignored (its body), m.
        max_range: points farther than this horizontally from the robot are ignored, m.
        tall: an obstacle cell with a point higher than this above the ``floor_ref`` it came with
            is *tall* (a wall's foot, a drum): the height band, which follows the same floor,
            saw that point, so the occupancy map holds it and the planner, field and watchdog
            take it from there, m.
        down_slope: a ray going down at least this steeply (rise over run) is a floor ray; a
            horizontal one hits a wall at the laser's height, never the floor.
    """

    max_step: float = 0.012
    max_slope: float = math.radians(15.0)
    max_roughness: float = 0.015
    min_points: int = 3
    robot_height: float = 0.45
    max_depth: float = 2.0
    drop_margin: float = 0.02
    drop_range: float = 3.0
    drop_slack: float = 0.0
    drop_range_lost: float = 1.0
    min_range: float = 0.30
    max_range: float = 4.0
    tall: float = 0.20
    down_slope: float = math.tan(math.radians(2.0))


class TraversabilityGrid:
    """The growing 2.5D grid (module doc); all positions in the map frame, m.

    Args:
        cell: cell size, m.
        limits: the robot's limits and the point selection.
    """

    def __init__(self, cell: float = 0.10, limits: TerrainLimits | None = None) -> None:
        self.cell = float(cell)
        self.lim = limits or TerrainLimits()
        self._c0 = 0  # map cell index of column 0 (x) and row 0 (y)
        self._r0 = 0
        self.n = np.zeros((0, 0), np.int32)
        self.sz = np.zeros((0, 0))
        self.szz = np.zeros((0, 0))
        self.floor_n = np.zeros((0, 0), np.int32)  # floor points: of rays going down
        self.floor_sz = np.zeros((0, 0))  # ... and the sum of their z
        self.zrel = np.zeros((0, 0), np.float32)  # highest point above the floor_ref it came with
        self.drop_n = np.zeros((0, 0))  # drop evidence: 1 per return, 0.5 per ray without one
        self.drop_u = np.zeros((0, 0), np.float32)  # the floor lies below this where drop_n > 0
        self.driven = np.zeros((0, 0), bool)  # cells under the robot's footprint so far
        self._cls = np.zeros((0, 0), np.uint8)
        self._tall = np.zeros((0, 0), bool)
        self._h = np.zeros((0, 0), np.float32)
        self._dirty: list[int] | None = None  # [r0, r1, c0, c1) of cells changed, array indices
        self.revision = 0  # grows with every change

    # -- geometry ------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(rows along y, cols along x)."""
        return self.n.shape

    @property
    def x0(self) -> float:
        """The x of column 0's left edge, m."""
        return self._c0 * self.cell

    @property
    def y0(self) -> float:
        """The y of row 0's lower edge, m."""
        return self._r0 * self.cell

    def _ensure(self, ix: np.ndarray, iy: np.ndarray) -> None:
        """Grow the arrays so that map cell indices ix, iy (N,) fall inside."""
        H, W = self.shape
        if H and ix.min() >= self._c0 and ix.max() < self._c0 + W:
            if iy.min() >= self._r0 and iy.max() < self._r0 + H:
                return
        lo_c, hi_c = self._span(int(ix.min()), int(ix.max()) + 1, self._c0, W)
        lo_r, hi_r = self._span(int(iy.min()), int(iy.max()) + 1, self._r0, H)
        nh, nw = hi_r - lo_r, hi_c - lo_c
        dr, dc = self._r0 - lo_r, self._c0 - lo_c

        def grown(a: np.ndarray, fill=0) -> np.ndarray:
            out = np.full((nh, nw), fill, a.dtype)
            if a.size:
                out[dr : dr + H, dc : dc + W] = a
            return out

        self.n, self.sz, self.szz = grown(self.n), grown(self.sz), grown(self.szz)
        self.floor_n, self.floor_sz = grown(self.floor_n), grown(self.floor_sz)
        self.zrel = grown(self.zrel, -np.inf)
        self.drop_n, self.drop_u = grown(self.drop_n), grown(self.drop_u, -np.inf)
        self._cls, self._h = grown(self._cls), grown(self._h, np.nan)
        self._tall = grown(self._tall)
        self.driven = grown(self.driven)
        if self._dirty is not None:
            self._dirty = [
                self._dirty[0] + dr,
                self._dirty[1] + dr,
                self._dirty[2] + dc,
                self._dirty[3] + dc,
            ]
        self._r0, self._c0 = lo_r, lo_c

    @staticmethod
    def _span(lo: int, hi: int, start: int, size: int) -> tuple[int, int]:
        """New [lo, hi) of one axis holding [lo, hi) and the old extent, with room to spare."""
        if not size:
            return lo - 16, hi + 16
        a = start if lo >= start else lo - _GROW
        b = start + size if hi <= start + size else hi + _GROW
        return a, b

    def _mark(self, r: np.ndarray, c: np.ndarray) -> None:
        box = [int(r.min()), int(r.max()) + 1, int(c.min()), int(c.max()) + 1]
        if self._dirty is None:
            self._dirty = box
        else:
            d = self._dirty
            self._dirty = [
                min(d[0], box[0]),
                max(d[1], box[1]),
                min(d[2], box[2]),
                max(d[3], box[3]),
            ]
        self.revision += 1

    # -- input ---------------------------------------------------------------------------------
    def add(
        self,
        origins: np.ndarray,
        ends: np.ndarray,
        hit: np.ndarray,
        robot_xy: tuple[float, float],
        floor_ref: float = 0.0,
    ) -> None:
        """Add one revolution's rays.

        Args:
            origins: (N, 3) laser origin of each ray, map frame, m.
            ends: (N, 3) each ray's endpoint (a return), or for a ray without a return the point
                at the lidar's maximum range, map frame, m.
            hit: (N,) bool, the ray returned (False: no return within range).
            robot_xy: the robot's position (x, y), map frame, m.
            floor_ref: height of the floor under the robot, map frame, m.
        """
        lim = self.lim
        o = np.asarray(origins, float).reshape(-1, 3)
        e = np.asarray(ends, float).reshape(-1, 3)
        hit = np.asarray(hit, bool).reshape(-1)
        if not len(e):
            return
        dh = np.hypot(e[:, 0] - robot_xy[0], e[:, 1] - robot_xy[1])
        rel = e[:, 2] - floor_ref
        top = lim.robot_height + math.tan(lim.max_slope) * dh
        use = hit & (dh >= lim.min_range) & (dh <= lim.max_range)
        use &= (rel >= -lim.max_depth) & (rel <= top)
        # drop evidence: the ray crosses floor_ref - drop_margin, going down, where a floor should
        # have stopped it
        u = floor_ref - lim.drop_margin
        # a return may have to lie lower still by the tilt's error at its range (off by default)
        below = (e[:, 2] < u - np.where(hit, lim.drop_slack * dh, 0.0)) & (o[:, 2] > u)
        s = np.zeros(len(e))
        s[below] = (u - o[below, 2]) / (e[below, 2] - o[below, 2])
        q = o + s[:, None] * (e - o)
        dq = np.hypot(q[:, 0] - robot_xy[0], q[:, 1] - robot_xy[1])
        # a floor seen at a grazing angle often returns nothing (the A2 loses returns beyond
        # about 80 deg of incidence): lost rays count only where they would have met it steeply
        reach = np.where(hit, lim.drop_range, lim.drop_range_lost)
        below &= (dq >= lim.min_range) & (dq <= reach)
        if not (use.any() or below.any()):
            return
        pts = np.vstack([e[use, :2], q[below, :2]])
        ix = np.floor(pts[:, 0] / self.cell).astype(np.int64)
        iy = np.floor(pts[:, 1] / self.cell).astype(np.int64)
        self._ensure(ix, iy)
        r = iy - self._r0
        c = ix - self._c0
        k = int(use.sum())
        W = self.shape[1]
        if k:
            u_, inv = np.unique(r[:k] * W + c[:k], return_inverse=True)
            z = e[use, 2]
            self.n.ravel()[u_] += np.bincount(inv).astype(np.int32)
            self.sz.ravel()[u_] += np.bincount(inv, weights=z)
            self.szz.ravel()[u_] += np.bincount(inv, weights=z * z)
            np.maximum.at(self.zrel.ravel(), u_[inv], (z - floor_ref).astype(np.float32))
            # floor points: of rays going down (``use`` already holds returns within range)
            run = np.hypot(e[use, 0] - o[use, 0], e[use, 1] - o[use, 1])
            down = o[use, 2] - z >= lim.down_slope * run
            self.floor_n.ravel()[u_] += np.bincount(inv, weights=down).astype(np.int32)
            self.floor_sz.ravel()[u_] += np.bincount(inv, weights=np.where(down, z, 0.0))
        if len(pts) > k:
            u_, inv = np.unique(r[k:] * W + c[k:], return_inverse=True)
            # a lost return (a dark or grazing floor) is weaker evidence than a return below it
            wgt = np.where(hit[below], 1.0, 0.5)
            self.drop_n.ravel()[u_] += np.bincount(inv, weights=wgt)
            self.drop_u.ravel()[u_] = np.maximum(self.drop_u.ravel()[u_], np.float32(u))
        self._mark(r, c)

    def mark_driven(self, x: float, y: float, radius: float) -> None:
        """The cells within ``radius`` m of (x, y) (the robot's footprint) are floor: free where
        no point says otherwise (the lidar never sees the floor under the robot)."""
        k = int(math.ceil(radius / self.cell))
        cx, cy = int(math.floor(x / self.cell)), int(math.floor(y / self.cell))
        ix, iy = np.meshgrid(np.arange(cx - k, cx + k + 1), np.arange(cy - k, cy + k + 1))
        px, py = (ix + 0.5) * self.cell, (iy + 0.5) * self.cell
        inside = np.hypot(px - x, py - y) <= radius
        ix, iy = ix[inside], iy[inside]
        if not ix.size:
            return
        self._ensure(ix, iy)
        r, c = iy - self._r0, ix - self._c0
        if self.driven[r, c].all():
            return
        self.driven[r, c] = True
        self._mark(r, c)

    # -- analysis ------------------------------------------------------------------------------
    def _update(self) -> None:
        if self._dirty is None:
            return
        H, W = self.shape
        ra, rb, ca, cb = self._dirty
        self._dirty = None
        # the changed cells and their neighbours are reclassified; read one more ring around
        ra, rb, ca, cb = max(ra - 1, 0), min(rb + 1, H), max(ca - 1, 0), min(cb + 1, W)
        pa, pb, qa, qb = max(ra - 1, 0), min(rb + 1, H), max(ca - 1, 0), min(cb + 1, W)
        cls, h, tall = self._classify(pa, pb, qa, qb)
        self._cls[ra:rb, ca:cb] = cls[ra - pa : rb - pa, ca - qa : cb - qa]
        self._tall[ra:rb, ca:cb] = tall[ra - pa : rb - pa, ca - qa : cb - qa]
        self._h[ra:rb, ca:cb] = h[ra - pa : rb - pa, ca - qa : cb - qa]

    def _classify(
        self, ra: int, rb: int, ca: int, cb: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Classes (uint8), floor heights (NaN: unknown) and tall obstacles (bool) of the window
        [ra, rb) x [ca, cb)."""
        lim = self.lim
        n = self.n[ra:rb, ca:cb].astype(float)
        known = n >= lim.min_points
        with np.errstate(invalid="ignore", divide="ignore"):
            h = np.where(known, self.sz[ra:rb, ca:cb] / n, np.nan)
            var = np.where(known, self.szz[ra:rb, ca:cb] / n - h * h, 0.0)
        rough = np.sqrt(np.clip(var, 0.0, None))
        hp = np.pad(h, 1, constant_values=np.nan)
        kp = np.pad(known, 1)

        def shifted(a: np.ndarray, dr: int, dc: int) -> np.ndarray:
            return a[1 + dr : a.shape[0] - 1 + dr, 1 + dc : a.shape[1] - 1 + dc]

        cs = self.cell
        # slope: least-squares plane through the cell's height over its known 8-neighbours
        # (h_n - h = g . d) that lie within a step and the steepest slope of it (a farther one is
        # a discontinuity, left to the step test: a wall's foot beside a floor cell must not tilt
        # the floor's plane); where those lie on one line, the slope along it
        reach = lim.max_step + math.tan(lim.max_slope) * cs
        sxx = np.zeros_like(h)
        syy, sxy, sxh, syh = (np.zeros_like(h) for _ in range(4))
        with np.errstate(invalid="ignore"):
            for dr, dc in _NB:
                dh = shifted(hp, dr, dc) - h
                ok = shifted(kp, dr, dc) & known & (np.abs(dh) <= reach * math.hypot(dr, dc))
                dh = np.where(ok, dh, 0.0)
                x, y = dc * cs, dr * cs
                sxx += ok * x * x
                syy += ok * y * y
                sxy += ok * x * y
                sxh += x * dh
                syh += y * dh
            det = sxx * syy - sxy * sxy
            full = det > 1e-3 * cs**4
            tr = np.where(sxx + syy > 0, sxx + syy, 1.0)
            sdet = np.where(full, det, 1.0)
            gx = np.where(full, (syy * sxh - sxy * syh) / sdet, sxh / tr)
            gy = np.where(full, (sxx * syh - sxy * sxh) / sdet, syh / tr)
            # step: how far the cell stands above a known neighbour, the slope taken off; only
            # the higher cell of a discontinuity is an obstacle (a rock's top, a ledge's rim), so
            # the floor beside a wall's foot or a rock stays free (the inflation keeps the robot
            # off) and walls are not thickened by a cell
            step = np.zeros_like(h)
            for dr, dc in _NB:
                ok = shifted(kp, dr, dc) & known
                up = h - shifted(hp, dr, dc) + (gx * dc + gy * dr) * cs
                step = np.where(ok, np.fmax(step, up), step)
        gx, gy = np.nan_to_num(gx), np.nan_to_num(gy)
        slope = np.arctan(np.hypot(gx, gy))
        obst = known & (
            (step > lim.max_step) | (slope > lim.max_slope) | (rough > lim.max_roughness)
        )
        dn = self.drop_n[ra:rb, ca:cb]
        du = self.drop_u[ra:rb, ca:cb]
        with np.errstate(invalid="ignore"):
            drop = (dn >= DROP_EVIDENCE) & (~known | (h < du - lim.max_step))
        # the first cells past a rim are in its shadow (unknown): the drop reaches into them
        dp = np.pad(drop, 1)
        grown = np.zeros_like(drop)
        for dr, dc in _NB:
            grown |= shifted(dp, dr, dc)
        drop |= grown & ~known
        cls = np.where(known | self.driven[ra:rb, ca:cb], FREE, UNKNOWN).astype(np.uint8)
        cls[obst] = OBSTACLE
        cls[drop] = DROP
        # tall: a point of the cell stood higher above the floor under the robot than ``tall``,
        # in the height band that follows that floor (online.py): the band saw it as well
        tall = (cls == OBSTACLE) & (self.zrel[ra:rb, ca:cb] > lim.tall)
        return cls, h.astype(np.float32), tall

    def classes(self) -> tuple[np.ndarray, float, float]:
        """(classes (H, W) uint8, x0, y0): :data:`UNKNOWN`, :data:`FREE`, :data:`OBSTACLE` or
        :data:`DROP` per cell (module doc); rows along y from y0, m. Read-only."""
        self._update()
        return self._cls, self.x0, self.y0

    def tall(self) -> np.ndarray:
        """Tall obstacle cells (H, W) bool, aligned with :meth:`classes` (:class:`TerrainLimits`
        ``tall``: the height band's). Read-only."""
        self._update()
        return self._tall

    def heights(self) -> np.ndarray:
        """Floor heights (H, W) float32, map frame, m; NaN where unknown. Read-only."""
        self._update()
        return self._h

    def classes_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Class (N,) of the cells holding the points (x, y) (N,) m; UNKNOWN off the grid."""
        cls, _, _ = self.classes()
        r = np.floor(np.asarray(y, float) / self.cell).astype(np.int64) - self._r0
        c = np.floor(np.asarray(x, float) / self.cell).astype(np.int64) - self._c0
        H, W = cls.shape
        ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        out = np.full(r.shape, UNKNOWN, np.uint8)
        out[ok] = cls[r[ok], c[ok]]
        return out

    def floor_near(self, x: float, y: float, radius: float = 0.5) -> float | None:
        """Median floor height (m) of the free cells within ``radius`` m of (x, y); None when
        there is none."""
        cls, h = self._window(x, y, radius)
        ok = cls == FREE
        return float(np.median(h[ok])) if ok.any() else None

    def floor_plane(
        self,
        x: float,
        y: float,
        radius: float,
        min_cells: int = 8,
        reject: float = 0.02,
        min_spread: float | None = None,
    ) -> tuple[float, float, float, float] | None:
        """(z m, gx, gy, inliers): the plane ``z + gx (x' - x) + gy (y' - y)`` through the floor
        heights (the mean z of the points of rays going down, ``down_slope``) of the free cells
        whose centres lie within ``radius`` m of (x, y), least squares, then again without the
        cells more than ``reject`` m off the first fit, and the share of the cells within
        ``reject`` of it; None with fewer than ``min_cells`` cells left or where they lie along a
        line: the standard deviation of their positions across their main axis under
        ``min_spread`` m (default half a cell; the gradient across it unknown)."""
        box = self._box(x, y, radius)
        if box is None:
            return None
        ra, rb, ca, cb = box
        n = self.floor_n[ra:rb, ca:cb]
        rr, cc = np.nonzero((n >= self.lim.min_points) & (self._cls[ra:rb, ca:cb] == FREE))
        dx = self.x0 + (cc + ca + 0.5) * self.cell - x
        dy = self.y0 + (rr + ra + 0.5) * self.cell - y
        inside = np.hypot(dx, dy) <= radius
        rr, cc, dx, dy = rr[inside], cc[inside], dx[inside], dy[inside]
        z = self.floor_sz[ra:rb, ca:cb][rr, cc] / n[rr, cc]
        keep = np.ones(len(z), bool)
        spread = 0.5 * self.cell if min_spread is None else min_spread
        sol = None
        for _ in range(2):
            if keep.sum() < min_cells:
                return None
            A = np.column_stack([np.ones(int(keep.sum())), dx[keep], dy[keep]])
            # a strip of cells along a line leaves the gradient across it unknown
            if np.linalg.eigvalsh(np.cov(A[:, 1:].T))[0] < spread**2:
                return None
            sol = np.linalg.lstsq(A, z[keep], rcond=None)[0]
            keep = np.abs(sol[0] + sol[1] * dx + sol[2] * dy - z) <= reject
        assert sol is not None
        return float(sol[0]), float(sol[1]), float(sol[2]), float(keep.mean())

    def blocked_near(
        self, x: float, y: float, radius: float, tall: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centres (M, 2) of the obstacle and drop cells within ``radius`` m of (x, y), map
        frame, m, and whether each is a drop (M,) bool; tall obstacles (:meth:`tall`, the
        height band's) only with ``tall``."""
        box = self._box(x, y, radius, margin=1)
        if box is None:
            return np.zeros((0, 2)), np.zeros(0, bool)
        ra, rb, ca, cb = box
        win = self._cls[ra:rb, ca:cb]
        blocked = win >= OBSTACLE
        if not tall:
            blocked &= ~self._tall[ra:rb, ca:cb]
        rr, cc = np.nonzero(blocked)
        px = self.x0 + (cc + ca + 0.5) * self.cell
        py = self.y0 + (rr + ra + 0.5) * self.cell
        near = np.hypot(px - x, py - y) < radius
        return np.column_stack([px[near], py[near]]), win[rr[near], cc[near]] == DROP

    def _box(
        self, x: float, y: float, radius: float, margin: int = 0
    ) -> tuple[int, int, int, int] | None:
        """Array rows [ra, rb) and columns [ca, cb) of the cells within ``radius`` m (plus
        ``margin`` cells) of (x, y), clipped to the grid (classes brought up to date first);
        None where that is empty."""
        self._update()
        H, W = self.shape
        k = int(math.ceil(radius / self.cell)) + margin
        r0 = int(math.floor(y / self.cell)) - self._r0
        c0 = int(math.floor(x / self.cell)) - self._c0
        ra, rb, ca, cb = max(r0 - k, 0), min(r0 + k + 1, H), max(c0 - k, 0), min(c0 + k + 1, W)
        return None if ra >= rb or ca >= cb else (ra, rb, ca, cb)

    def _window(self, x: float, y: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
        box = self._box(x, y, radius)
        if box is None:
            return np.zeros(0, np.uint8), np.zeros(0, np.float32)
        ra, rb, ca, cb = box
        return self._cls[ra:rb, ca:cb].ravel(), self._h[ra:rb, ca:cb].ravel()
