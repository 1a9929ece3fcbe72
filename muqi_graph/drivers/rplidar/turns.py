"""Samples of the RPLidar (device angles, clockwise) into REP-103 LaserScan turns on a fixed grid.

The A2 spins clockwise seen from above, so in time order its REP-103 (counter-clockwise) bearing
*decreases*. A turn is published in time order on a fixed grid of ``n`` beams:

* bearing of beam ``j``: ``angle_min + j * angle_increment`` with ``angle_min = 0`` (the device's
  0 deg, the laser frame's +x) and ``angle_increment = -2 pi / n``;
* time of beam ``j``: ``t + j * time_increment`` with ``t`` the time at device angle 0 (the first
  sample of the turn) and ``time_increment`` = the measured turn period / ``n``;
* ``+inf`` where no sample fell in a beam's bin or the sample had no return (distance 0) or lay
  beyond ``range_max``; ``-inf`` below ``range_min``; intensities aligned (0 where no return).

A fixed beam count is what the offline side needs (it rejects scans of another length). Each
sample goes to its nearest bin; if two fall in one bin, the one nearer the bin centre wins.

Samples lost on the wire (a damaged capsule or node) leave their bins at +inf; a silence longer
than half a turn after which the angles do not continue drops the turn in progress. A late read
(the host stalled) loses nothing: see the backlog rule in :meth:`TurnAssembler.add`.

Timing: the host clock at reception bounds each sample's measurement time from above (a sample
cannot be read before it is measured). With the rotation rate ``b`` (s/deg), the turn's start is
bounded by ``a = min_i (t_rx_i - b * angle_i)``: the tightest bound, met by the last sample of each
read chunk. The bounds of the last ``ENVELOPE_TURNS`` turns tighten it further: the turns follow
one another a period apart, so the true starts lie on a line under all the bounds, and the lower
convex hull of the (turn number, bound) points is the tightest such line. The period (and so
``b`` and ``time_increment``) is that line's slope: a late reception (the host stalled) only
raises a bound above the hull and changes neither. Turns are numbered one per wrap of the
angles, so a late turn cannot be counted twice.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from muqi_graph.hardware.interface import ScanReading

WRAP_DEG = 180.0  # an angle drop larger than this between samples starts a new turn
ENVELOPE_TURNS = (
    20  # turns whose start bounds are combined (2 s at 10 Hz: short against motor drift)
)
MIN_SLOPE_SPAN = 5  # the hull gives the period once its edge under the middle spans this many turns
MAX_JUMP_DEG = 45.0  # after a silence, samples that do not continue within this much mean lost data


@dataclass(frozen=True)
class TurnStats:
    """How one turn came out: samples received, bins filled, and the turn period used, s."""

    samples: int
    filled: int
    period: float


class TurnAssembler:
    """Collects samples into turns.

    Args:
        beams: beams per published turn (the grid).
        range_min, range_max: m.
        nominal_period: s per turn before any has been measured (1 / rate_hz).
        latency: s subtracted from reception times (USB / driver delay; 0 by default).
    """

    def __init__(
        self,
        beams: int,
        range_min: float,
        range_max: float,
        nominal_period: float,
        latency: float = 0.0,
        smoothing: float = 0.2,
    ) -> None:
        self.beams = beams
        self.range_min = range_min
        self.range_max = range_max
        self.period = nominal_period
        self.latency = latency
        self.smoothing = smoothing
        self._angles: list[np.ndarray] = []
        self._dist: list[np.ndarray] = []
        self._qual: list[np.ndarray] = []
        self._trx: list[np.ndarray] = []
        self._last_angle: float | None = None
        self._last_rx: float | None = None
        self._hist: deque[tuple[int, float]] = deque(maxlen=ENVELOPE_TURNS)
        self._turn = 0
        self._started = False  # the first (partial) turn is dropped
        self.last_stats: TurnStats | None = None

    def reset(self) -> None:
        """Drop the turn in progress (after a resync or restart: its samples may be incomplete)."""
        self._angles, self._dist, self._qual, self._trx = [], [], [], []
        self._last_angle = None
        self._last_rx = None
        self._hist.clear()  # a restart begins a new rotation phase
        self._started = False

    def add(
        self, angles_deg: np.ndarray, dist_mm: np.ndarray, quality: np.ndarray, t_rx: float
    ) -> list[ScanReading]:
        """Add samples (device angle deg clockwise, mm, quality) all received at host time ``t_rx``;
        return the turns they completed."""
        out: list[ScanReading] = []
        angles_deg = np.asarray(angles_deg, dtype=np.float64)
        if angles_deg.size == 0:
            return out
        if (
            self._last_rx is not None
            and self._last_angle is not None
            and t_rx - self._last_rx > 0.5 * self.period
            and (angles_deg[0] - self._last_angle) % 360.0 > MAX_JUMP_DEG
        ):
            self.reset()  # a silence with samples lost: the turn in progress cannot be trusted
        self._last_rx = t_rx
        prev = np.concatenate(
            [[self._last_angle if self._last_angle is not None else angles_deg[0]], angles_deg[:-1]]
        )
        cuts = np.nonzero(prev - angles_deg > WRAP_DEG)[0]
        finished: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        lo = 0
        for c in cuts.tolist() + [angles_deg.size]:
            if c > lo:
                self._angles.append(angles_deg[lo:c])
                self._dist.append(np.asarray(dist_mm[lo:c], dtype=np.float64))
                self._qual.append(np.asarray(quality[lo:c], dtype=np.float64))
                self._trx.append(np.full(c - lo, t_rx - self.latency))
            if c < angles_deg.size:
                turn = self._take()
                if turn is not None:
                    finished.append(turn)
            lo = c
        self._last_angle = float(angles_deg[-1])
        if not finished:
            return out
        # Each turn's start is bounded by its own samples and, because the turns follow one
        # another a period apart, by the next turn's bound minus a period. That matters when
        # several turns arrive in one read (a backlog after a stall): their own bounds are all
        # the same late reception time.
        bound = (
            self._bound(np.concatenate(self._trx), np.concatenate(self._angles))
            if self._angles
            else math.inf
        )
        starts = []
        for b_own, *_ in reversed(finished):
            bound = min(b_own, bound - self.period)
            starts.append(bound)
        for start, (b_own, ang, dist, qual) in zip(reversed(starts), finished):
            # the hull takes the turn's own bound (the backlog rule leans on the period estimate,
            # which the hull is there to give); the stamp is the tighter of the two
            start = min(start, self._envelope(b_own))
            if not self._started:
                self._started = True  # the first turn after a (re)start may be partial
                continue
            out.append(self._grid(start, ang, dist, qual))
        return out

    def _envelope(self, bound: float) -> float:
        """Tighten a turn's start bound with the recent turns': the lower convex hull of the
        (turn number, bound) points of the last ``ENVELOPE_TURNS`` turns, on its edge under the
        window's middle, evaluated at this turn; that edge's slope is the period. Never later
        than ``bound`` itself."""
        h = self._hist
        if h:
            # one turn per wrap of the angles: a silence long enough to lose turns resets the
            # assembler (see add), so a bound far later than the last is a stall, not lost turns
            if bound - h[-1][1] > ENVELOPE_TURNS * self.period:
                h.clear()  # a long stall: the old turns say nothing any more
            self._turn += 1
        h.append((self._turn, bound))
        if len(h) < 3:
            if len(h) == 2 and h[1][0] - h[0][0] == 1:
                measured = h[1][1] - h[0][1]
                if (
                    0.5 * self.period < measured < 2.0 * self.period
                ):  # a first guess, until the hull has one
                    self.period += self.smoothing * (measured - self.period)
            return bound
        hull: list[tuple[int, float]] = []
        for pt in h:  # monotone chain, lower hull (indices increase)
            while len(hull) >= 2 and _cross(hull[-2], hull[-1], pt) <= 0:
                hull.pop()
            hull.append(pt)
        mid = 0.5 * (h[0][0] + h[-1][0])
        for (i0, b0), (i1, b1) in zip(hull, hull[1:]):
            if i0 <= mid <= i1:
                slope = (b1 - b0) / (i1 - i0)
                if (
                    h[-1][0] - h[0][0] >= MIN_SLOPE_SPAN
                    and 0.5 * self.period < slope < 2.0 * self.period
                ):
                    self.period = slope
                return min(bound, b0 + slope * (self._turn - i0))
        return bound

    def _bound(self, trx: np.ndarray, ang: np.ndarray) -> float:
        """Latest possible time of device angle 0 given samples received at ``trx``."""
        return float(np.min(trx - (self.period / 360.0) * ang))

    def _take(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray] | None:
        """Close the turn in progress: (own start bound, angles, distances, qualities)."""
        if not self._angles:
            self._started = True
            return None
        ang = np.concatenate(self._angles)
        dist = np.concatenate(self._dist)
        qual = np.concatenate(self._qual)
        trx = np.concatenate(self._trx)
        self._angles, self._dist, self._qual, self._trx = [], [], [], []
        return self._bound(trx, ang), ang, dist, qual

    def _grid(
        self, start: float, ang: np.ndarray, dist: np.ndarray, qual: np.ndarray
    ) -> ScanReading:
        n = self.beams
        ang = np.mod(ang, 360.0)
        pos = ang * n / 360.0
        keep = np.rint(pos) < n  # a sample just short of 360 deg belongs to no bin of this turn
        pos, dist, qual = pos[keep], dist[keep], qual[keep]
        j = np.rint(pos).astype(np.int64)
        off = np.abs(pos - j)
        order = np.lexsort((off, j))  # per bin, nearest first
        j_sorted = j[order]
        first = np.concatenate([[True], j_sorted[1:] != j_sorted[:-1]])
        pick = order[first]
        ranges = np.full(n, np.inf, dtype=np.float32)
        inten = np.zeros(n, dtype=np.float32)
        r = dist[pick] / 1000.0
        valid = r > 0
        r_out = np.where(
            ~valid,
            np.inf,
            np.where(r > self.range_max, np.inf, np.where(r < self.range_min, -np.inf, r)),
        )
        ranges[j[pick]] = r_out.astype(np.float32)
        inten[j[pick]] = np.where(valid, qual[pick], 0.0).astype(np.float32)
        self.last_stats = TurnStats(int(keep.size), int(pick.size), self.period)
        return ScanReading(
            t=start,
            ranges=ranges,
            intensities=inten,
            angle_min=0.0,
            angle_increment=-2.0 * math.pi / n,
            time_increment=self.period / n,
            scan_time=self.period,
            range_min=self.range_min,
            range_max=self.range_max,
        )


def _cross(o: tuple[int, float], a: tuple[int, float], b: tuple[int, float]) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
