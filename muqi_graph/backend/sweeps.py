"""Sweeps: the 3D frames of the offline pipeline, assembled beam by beam.

A sweep is one half-nod of the mount (between two reversals of the tilt) or, without nodding, a
fixed duration. Its points are placed per beam with the odometry pose and the tilt at that beam's
time (our motion compensation from measured odometry), then expressed in ``base_link`` at the
sweep's reference time ``t_ref`` (the middle of the sweep), with per-point times relative to it.

Memory: :func:`assemble_sweeps` places no beam. It cuts the mission into sweeps and keeps, per
sweep, only its times, scan range and reference pose; a sweep's points are placed from the
mission's scans when first asked for (``sweep.points``) by its :class:`SweepSource`, which keeps
the placed sweeps most recently read up to ``SOURCE_CACHE_MB`` of arrays. The stages that walk
the sweeps (KISS-ICP, the registration Hessians, the floor priors, loop verification) read each
sweep several times: within that bound each is placed once (a 300 s basement mission: 35
placements instead of 173), and past it the least recently used are placed again, so the
memory does not grow with the mission's length (whose placed beams grew with it:
docs/hardening.md, "Figures behind the code"). :func:`release_points` empties the cache once the
back end is done with the points. Placing a sweep again gives the same arrays bit for bit, so
the cache changes the speed, not the result.

Tilt: the sweeps are cut and placed on the mount's true angle, the reading corrected by
``SweepConfig.tilt_lag_s``, ``tilt_zero_deg`` and ``tilt_sign`` (:func:`~muqi_graph.backend.beams.
true_tilt`) and read between samples by ``tilt_interpolation``. Reversals are found with
hysteresis (:func:`tilt_reversals`), so a coarse source (whole degrees a few times a second, with
noise) splits as the clean stream does.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from muqi_graph.backend.beams import (
    interpolate_poses,
    place_beams,
    resolve_interpolation,
    true_tilt,
    valid_beams,
)
from muqi_graph.backend.ingest import MissionData, PoseStream, ScanArrays
from muqi_graph.backend.settings import SweepConfig
from muqi_graph.geometry import invert

SOURCE_CACHE_SWEEPS: int | None = None
"""Placed sweeps a :class:`SweepSource` keeps at most (least recently used dropped); None: as many
as :data:`SOURCE_CACHE_MB` holds."""

SOURCE_CACHE_MB = 256.0
"""MB of placed sweeps' arrays a :class:`SweepSource` keeps (56 B per beam: points, origins and
times in float64; about 1.5 MB for a basement sweep of 27 000 beams, so a 500 s mission's 58
sweeps take 90 MB and stay placed, while a longer one's oldest are dropped); at least one sweep
is kept whatever its size."""

COUNT_CHUNK_SCANS = 20_000
"""Scans whose valid beams are counted at a time (a float64 copy of 20 000 x 360 ranges: 58 MB)."""


class _SweepArray:
    """One of a sweep's arrays (``points``, ``origins``, ``times``): the stored array, or, while the
    sweep has a source, the one the source places on reading; assigning one makes the sweep hold
    all three from then on (``Sweep._detach``)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name, self.slot = name, "_" + name

    def __get__(self, sweep: Sweep | None, owner: type | None = None) -> Any:
        if sweep is None:
            return self
        return (
            getattr(sweep, self.slot)
            if sweep._source is None
            else getattr(sweep._cloud(), self.name)
        )

    def __set__(self, sweep: Sweep, value: np.ndarray) -> None:
        sweep._detach()
        setattr(sweep, self.slot, value)


class SweepCloud(NamedTuple):
    """The placed beams of one sweep: ``points`` (N, 3), ``origins`` (N, 3) (base_link at t_ref,
    m, float64) and ``times`` (N,) (beam time - t_ref, s); read-only arrays."""

    points: np.ndarray
    origins: np.ndarray
    times: np.ndarray


class SweepSource:
    """Places the beams of a sweep on demand, from the mission's scans, tilt and a pose stream.

    ``tilt_t``, ``tilt``: the true tilt's samples (:func:`~muqi_graph.backend.beams.true_tilt`),
    read between samples by ``interpolation`` (``"hold"``, ``"linear"`` or ``"auto"``).
    The placed sweeps read most recently are kept (LRU), at most ``cache_size`` of them (None: no
    bound on the count) and at most ``cache_mb`` MB of arrays (at least one sweep). The scans, tilt
    and poses are referenced, not copied.
    """

    def __init__(
        self,
        scans: ScanArrays,
        poses: PoseStream,
        tilt_t: np.ndarray | None,
        tilt: np.ndarray | None,
        T_base_motor: np.ndarray,
        laser_offset: float,
        cache_size: int | None = SOURCE_CACHE_SWEEPS,
        interpolation: str = "auto",
        cache_mb: float = SOURCE_CACHE_MB,
    ) -> None:
        self.scans, self.poses, self.tilt_t, self.tilt = scans, poses, tilt_t, tilt
        self.interpolation = resolve_interpolation(tilt_t, interpolation)
        self.T_base_motor, self.laser_offset = (
            np.asarray(T_base_motor, dtype=np.float64),
            float(laser_offset),
        )
        self.cache_size = None if cache_size is None else max(1, int(cache_size))
        self.cache_bytes = max(0.0, float(cache_mb)) * 2**20
        self._cache: OrderedDict[tuple[int, int], SweepCloud] = OrderedDict()
        self._cached_bytes = 0
        self.placed = 0  # sweeps placed so far (cache misses), for profiling

    def clear(self) -> None:
        """Drop every placed sweep (they are placed again, identically, when next read)."""
        self._cache.clear()
        self._cached_bytes = 0

    def cloud(self, scans: tuple[int, int], t_ref: float, T_place: np.ndarray) -> SweepCloud:
        """The beams of scans ``[scans[0], scans[1])`` in base_link at ``t_ref`` (pose
        ``T_place``)."""
        key = (int(scans[0]), int(scans[1]))
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        b = place_beams(
            self.scans,
            self.poses,
            self.tilt_t,
            self.tilt,
            self.T_base_motor,
            self.laser_offset,
            np.arange(key[0], key[1]),
            self.interpolation,
        )
        T_inv = invert(T_place)
        pts = b.points @ T_inv[:3, :3].T + T_inv[:3, 3]
        org = b.origins @ T_inv[:3, :3].T + T_inv[:3, 3]
        out = SweepCloud(pts, org, b.t - t_ref)
        for a in out:
            a.setflags(write=False)
        self._cache[key] = out
        self._cached_bytes += _nbytes(out)
        while len(self._cache) > 1 and (
            (self.cache_size is not None and len(self._cache) > self.cache_size)
            or self._cached_bytes > self.cache_bytes
        ):
            _, dropped = self._cache.popitem(last=False)
            self._cached_bytes -= _nbytes(dropped)
        self.placed += 1
        return out


def _nbytes(cloud: SweepCloud) -> int:
    """Bytes of a placed sweep's arrays."""
    return sum(a.nbytes for a in cloud)


def release_points(sweeps: list[Sweep]) -> None:
    """Empty the caches of the sources the ``sweeps`` place their points from (the points are
    placed again, identically, if read later): once the back end has done with them, so that the
    reconstruction's peak does not carry them."""
    for source in {id(s._source): s._source for s in sweeps if s._source is not None}.values():
        source.clear()
    _return_freed_memory()


def _return_freed_memory() -> None:
    """Hand the heap's free pages back to the system (glibc's ``malloc_trim``; nothing elsewhere).

    The placed sweeps' arrays (0.2-1 MB each) come from the heap once glibc has raised its mmap
    threshold, and freeing them leaves them resident: measured on a 300 s basement mission,
    RSS 173 MB with its 35 sweeps placed, still 173 MB after they were dropped, 100 MB after the
    trim; without it the reconstruction's peak was 35 MB higher."""
    import ctypes

    try:
        trim = ctypes.CDLL(None).malloc_trim  # the process's own symbols: libc's where glibc
    except (OSError, AttributeError):
        return
    trim(0)


class Sweep:
    """One 3D sweep.

    Attributes:
        index: position in the mission's list of sweeps.
        t_ref: reference time, s from the bag start (the sweep's frame is base_link at t_ref).
        t_start, t_end: first and last beam times, s.
        scans: (first, last + 1) indices of the scans it is made of.
        points: (N, 3) float64, base_link at t_ref, m.
        origins: (N, 3) float64, laser position of each beam, same frame, m.
        times: (N,) float64, beam time - t_ref, s.
        T_odom_ref: (4, 4) odometry pose of base_link at t_ref.

    Either built with its arrays (``points``, ``origins``, ``times``), or with a ``source``
    (:class:`SweepSource`) that places them when they are first read; ``T_place`` is then the
    pose the points are expressed against (``T_odom_ref`` unless replaced later).
    """

    __slots__ = (
        "index",
        "t_ref",
        "t_start",
        "t_end",
        "scans",
        "T_odom_ref",
        "_points",
        "_origins",
        "_times",
        "_source",
        "_T_place",
    )

    def __init__(
        self,
        index: int,
        t_ref: float,
        t_start: float,
        t_end: float,
        scans: tuple[int, int],
        points: np.ndarray | None = None,
        origins: np.ndarray | None = None,
        times: np.ndarray | None = None,
        T_odom_ref: np.ndarray | None = None,
        *,
        source: SweepSource | None = None,
        T_place: np.ndarray | None = None,
    ) -> None:
        self.index, self.t_ref, self.t_start, self.t_end, self.scans = (
            index,
            t_ref,
            t_start,
            t_end,
            scans,
        )
        self.T_odom_ref = np.eye(4) if T_odom_ref is None else T_odom_ref
        if source is None and (points is None or origins is None or times is None):
            raise ValueError("Sweep: give points, origins and times, or a source")
        self._points, self._origins, self._times = points, origins, times
        self._source = source
        self._T_place = self.T_odom_ref if T_place is None else T_place

    def _cloud(self) -> SweepCloud:
        assert self._source is not None
        return self._source.cloud(self.scans, self.t_ref, self._T_place)

    def _detach(self) -> None:
        """Hold the arrays from now on (before one of them is assigned)."""
        if self._source is not None:
            self._points, self._origins, self._times = self._cloud()
            self._source = None

    points = _SweepArray()
    origins = _SweepArray()
    times = _SweepArray()

    def replace(self, **changes: Any) -> Sweep:
        """A copy with some attributes changed (as ``dataclasses.replace``); a lazy sweep keeps its
        source and the pose its points were placed against."""
        kw: dict[str, Any] = {
            "index": self.index,
            "t_ref": self.t_ref,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "scans": self.scans,
            "T_odom_ref": self.T_odom_ref,
        }
        if self._source is None:
            kw.update(points=self._points, origins=self._origins, times=self._times)
        else:
            kw.update(source=self._source, T_place=self._T_place)
        kw.update(changes)
        return Sweep(**kw)

    def __repr__(self) -> str:
        return (
            f"Sweep(index={self.index}, t_ref={self.t_ref:.3f}, scans={self.scans}, "
            f"{'lazy' if self._source is not None else f'{len(self.points)} points'})"
        )


@dataclass
class SweepReport:
    """What assembly did: mode, count, skipped sweeps (too few points) and their time spans."""

    mode: str
    sweeps: int
    skipped: list[tuple[float, float, int]]  # (t_start, t_end, points)


REVERSAL_HYSTERESIS_DEG = 3.0
"""A reversal counts once the tilt has come back this far from its extreme (deg): more than the
noise and the rounding of a servo read in whole degrees, less than any nod."""


def tilt_reversals(
    tilt_t: np.ndarray, tilt: np.ndarray, hysteresis_deg: float = REVERSAL_HYSTERESIS_DEG
) -> np.ndarray:
    """Times (s) where the tilt changes direction (the ends of half-nods), (R,) s.

    ``tilt`` (L,) rad at ``tilt_t`` (L,) s. A turn is confirmed when a running median of three
    samples has come back ``hysteresis_deg`` from its extreme, so noise, rounding to whole
    degrees, a stall or a small jump back (a re-referenced stepper) make none. The reversal is the
    first sample at the extreme of the raw readings since the previous one was confirmed: for a
    stepper, the sample where the last step of the old direction landed.
    """
    n = len(tilt)
    if n < 3:
        return np.zeros(0)
    x = np.asarray(tilt, dtype=np.float64)
    smooth = x.copy()
    smooth[1:-1] = np.median(np.stack([x[:-2], x[1:-1], x[2:]]), axis=0)
    h = np.deg2rad(hysteresis_deg)
    out: list[int] = []
    direction = 0  # +1 rising, -1 falling, 0 not yet known
    hi = lo = 0  # indices of the smoothed extremes since the last confirmed turn
    start = 0  # first sample after the last confirmed turn (the raw extreme is searched from it)
    for i in range(1, n):
        v = smooth[i]
        if direction >= 0 and v > smooth[hi]:
            hi = i
        if direction <= 0 and v < smooth[lo]:
            lo = i
        if direction >= 0 and smooth[hi] - v > h:
            if direction > 0:
                seg = x[start : i + 1]
                out.append(start + int(np.argmax(seg)))
                start = i
            direction, lo = -1, i
        elif direction <= 0 and v - smooth[lo] > h:
            if direction < 0:
                seg = x[start : i + 1]
                out.append(start + int(np.argmin(seg)))
                start = i
            direction, hi = 1, i
    return tilt_t[np.asarray(out, dtype=np.int64)]


def split_scans(
    scan_t: np.ndarray, scan_time: float, tilt_t: np.ndarray, tilt: np.ndarray, cfg: SweepConfig
) -> tuple[str, list[tuple[int, int]]]:
    """Group consecutive scans into sweeps; returns (mode, [(first, last + 1), ...])."""
    reversals = tilt_reversals(tilt_t, tilt) if len(tilt) else np.zeros(0)
    moving = len(tilt) > 1 and float(np.ptp(tilt)) > np.deg2rad(5.0)
    mode = cfg.mode if cfg.mode != "auto" else ("nodding" if moving else "fixed")
    mid = scan_t + 0.5 * scan_time
    if mode == "nodding":
        label = np.searchsorted(reversals, mid)
    else:
        label = np.floor((scan_t - scan_t[0]) / cfg.fixed_duration_s + 1e-6).astype(np.int64)
    bounds = np.nonzero(np.diff(label))[0] + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [len(scan_t)]])
    return mode, [(int(a), int(b)) for a, b in zip(starts, ends)]


def pose_at(stream: PoseStream, t: float) -> np.ndarray:
    """(4, 4) pose of the stream at time ``t`` (s)."""
    R, p = interpolate_poses(stream, np.array([t]))
    T = np.eye(4)
    T[:3, :3] = R[0]
    T[:3, 3] = p[0]
    return T


def assemble_sweeps(
    mission: MissionData,
    T_base_motor: np.ndarray,
    laser_offset: float,
    cfg: SweepConfig,
    poses: PoseStream | None = None,
    cache_size: int | None = SOURCE_CACHE_SWEEPS,
) -> tuple[list[Sweep], SweepReport]:
    """Cut the mission into sweeps (per-beam deskew by ``poses``, default the wheel odometry).

    No beam is placed here: the sweeps share one :class:`SweepSource` that places a sweep's
    beams when its points are first read (:class:`SweepSource`'s cache, bounded by
    ``cache_size`` sweeps where given and by :data:`SOURCE_CACHE_MB`). A sweep with fewer
    than ``cfg.min_points`` valid beams is skipped (counted from the ranges alone).

    With ``cfg.deskew == "none"`` every beam of a scan gets the pose and tilt of the scan's first
    beam (what the thesis did), for comparison.

    The mission's tilt is the reading; the sweeps are cut and placed on the true angle
    (``cfg.tilt_lag_s``, ``tilt_zero_deg``, ``tilt_sign``, ``tilt_interpolation``).
    """
    poses = mission.odom if poses is None else poses
    scans = mission.scans
    scan_time = (
        float(np.median(np.diff(scans.t)))
        if len(scans.t) > 1
        else scans.time_increment * scans.ranges.shape[1]
    )
    tilt_t, tilt, interpolation = placement_tilt(mission, cfg)
    mode, groups = split_scans(
        scans.t,
        scan_time,
        np.zeros(0) if tilt_t is None else tilt_t,
        np.zeros(0) if tilt is None else tilt,
        cfg,
    )
    time_increment = scans.time_increment
    if cfg.deskew == "none":
        scans = _single_pose_scans(scans)
    source = SweepSource(
        scans, poses, tilt_t, tilt, T_base_motor, laser_offset, cache_size, interpolation
    )
    first_of_scan = np.concatenate([[0], np.cumsum(valid_beam_counts(scans))])
    sweeps: list[Sweep] = []
    skipped: list[tuple[float, float, int]] = []
    for a, b in groups:
        n_valid = int(first_of_scan[b] - first_of_scan[a])
        t0 = float(scans.t[a])
        t1 = float(scans.t[b - 1] + time_increment * scans.ranges.shape[1])
        if n_valid < cfg.min_points:
            skipped.append((t0, t1, n_valid))
            continue
        t_ref = 0.5 * (t0 + t1)
        sweeps.append(
            Sweep(
                len(sweeps), t_ref, t0, t1, (a, b), T_odom_ref=pose_at(poses, t_ref), source=source
            )
        )
    return sweeps, SweepReport(mode, len(sweeps), skipped)


def placement_tilt(
    mission: MissionData, cfg: SweepConfig
) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """The tilt the mission's beams are placed with, as :func:`assemble_sweeps` places them:
    (times (L,) s, true angles (L,) rad; both None without a tilt stream, and the interpolation,
    "hold" or "linear"). Whatever else places the mission's beams (the reconstruction) passes
    these to :func:`~muqi_graph.backend.beams.place_beams` so that it agrees with the sweeps."""
    if not len(mission.tilt):
        return None, None, "hold"
    tt, phi = true_tilt(
        mission.tilt_t, mission.tilt, cfg.tilt_lag_s, cfg.tilt_zero_deg, cfg.tilt_sign
    )
    return tt, phi, resolve_interpolation(tt, cfg.tilt_interpolation)


def valid_beam_counts(scans: ScanArrays, chunk: int = COUNT_CHUNK_SCANS) -> np.ndarray:
    """(K,) number of valid beams of each scan (as :func:`place_beams` keeps them), int64."""
    out = np.zeros(len(scans.t), dtype=np.int64)
    for s in range(0, len(scans.t), chunk):
        out[s : s + chunk] = valid_beams(scans, scans.ranges[s : s + chunk]).sum(axis=1)
    return out


def _single_pose_scans(scans):  # noqa: ANN001, ANN202 - a ScanArrays copy
    from dataclasses import replace

    return replace(scans, time_increment=0.0)
