"""Reader for CARMEN log files (``.clf``): laser scans (FLASER, ROBOTLASER1) and odometry (ODOM).

Message formats (CARMEN logger, as written in the header of every ``.clf``):

- ``FLASER num r1 .. rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname
  logger_timestamp``: front laser, 180 deg field of view starting at -90 deg (resolution
  ``pi / (num - 1)``); ``x y theta`` is the laser's pose, ``odom_*`` the robot's raw odometry pose.
- ``ROBOTLASER1 laser_type start_angle fov resolution max_range accuracy remission_mode num
  r1 .. rn num_remissions [remissions] laser_x laser_y laser_theta robot_x robot_y robot_theta
  tv rv forward_safety_dist side_safety_dist turn_axis ipc_timestamp hostname logger_timestamp``.
- ``ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp``.

Other message types (PARAM, SYNC, RAWLASER, ...) are counted as ignored. A line that cannot be
read (truncated, a garbled number, a beam count that does not match ``num`` or the log's first
scan, NaN / inf / negative values, a timestamp earlier than the previous message of its stream)
is skipped and recorded with its line number and reason in :class:`SkipReport`; reading never
crashes on content. A missing, unreadable or scan-less file is an :class:`InputError`.

The laser stream is FLASER and ROBOTLASER1 together, in file order; the time check runs per
stream (laser, odometry) on the ipc timestamp.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from muqi_graph.errors import InputError

FLASER_MAX_RANGE = 81.91  # CARMEN's "no return" value of the SICK LMS logs


@dataclass
class SkipReport:
    """Lines that were skipped, with their line numbers and reasons."""

    skipped: list[tuple[int, str]] = field(default_factory=list)
    ignored: Counter = field(default_factory=Counter)  # message type -> count (not an error)
    comments: int = 0

    def add(self, line: int, reason: str) -> None:
        """Record that ``line`` was skipped for ``reason`` (``kind: detail``)."""
        self.skipped.append((line, reason))

    @property
    def n_skipped(self) -> int:
        """Number of skipped lines."""
        return len(self.skipped)

    def by_reason(self) -> dict[str, list[int]]:
        """Skipped line numbers per kind of reason (the part before the first colon)."""
        out: dict[str, list[int]] = {}
        for n, r in self.skipped:
            out.setdefault(r.split(":")[0], []).append(n)
        return out

    def summary(self, max_lines: int = 20) -> dict:
        """JSON-ready summary: counts per reason with (the first ``max_lines``) line numbers."""
        return {
            "skipped": self.n_skipped,
            "by_reason": {
                r: {"count": len(ls), "lines": ls[:max_lines]} for r, ls in self.by_reason().items()
            },
            "ignored_messages": dict(self.ignored),
            "comments": self.comments,
        }


@dataclass
class LaserScans:
    """N scans of B beams each. Angles in rad, in the laser frame (0 = forward, CCW positive)."""

    t: np.ndarray  # (N,) ipc timestamp, s
    logger_t: np.ndarray  # (N,) logger timestamp, s
    ranges: np.ndarray  # (N, B) float32, m
    start_angle: np.ndarray  # (N,) rad
    resolution: np.ndarray  # (N,) rad between beams
    max_range: np.ndarray  # (N,) m; ranges >= this are "no return"
    laser_pose: np.ndarray  # (N, 3) x, y, theta of the laser in the odometry frame
    odom_pose: np.ndarray  # (N, 3) x, y, theta of the robot (raw odometry)
    line: np.ndarray  # (N,) line numbers in the file (1-based)
    kind: list[str]  # (N,) "FLASER" or "ROBOTLASER1"

    def __len__(self) -> int:
        return len(self.t)

    @property
    def n_beams(self) -> int:
        """Number of beams per scan."""
        return self.ranges.shape[1]

    def angles(self, i: int = 0) -> np.ndarray:
        """Beam bearings (n_beams,), rad, of scan ``i`` in the laser frame."""
        return self.start_angle[i] + self.resolution[i] * np.arange(self.n_beams)

    def laser_offset(self, i: int = 0) -> np.ndarray:
        """Pose of the laser in the robot frame (from laser_pose and odom_pose of scan i)."""
        lx, ly, lt = self.laser_pose[i]
        ox, oy, ot = self.odom_pose[i]
        c, s = math.cos(ot), math.sin(ot)
        dx, dy = lx - ox, ly - oy
        dth = math.atan2(math.sin(lt - ot), math.cos(lt - ot))
        return np.array([c * dx + s * dy, -s * dx + c * dy, dth])


@dataclass
class Odometry:
    """Odometry messages (ODOM) of a CARMEN log: ipc time, pose (x m, y m, theta rad), velocities,
    line numbers."""

    t: np.ndarray  # (M,) ipc timestamp
    pose: np.ndarray  # (M, 3)
    tv: np.ndarray  # (M,)
    rv: np.ndarray  # (M,)
    line: np.ndarray  # (M,)


@dataclass
class CarmenLog:
    """A parsed CARMEN log: laser scans, odometry and the lines skipped."""

    path: Path
    scans: LaserScans
    odom: Odometry
    skips: SkipReport
    n_lines: int

    @property
    def duration(self) -> float:
        """Time from the first to the last scan, s (0 without scans)."""
        return float(self.scans.t[-1] - self.scans.t[0]) if len(self.scans) else 0.0


class _Bad(Exception):
    pass


def _floats(parts: list[str], what: str) -> list[float]:
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise _Bad(f"garbled number: {what}") from None
    for v in vals:
        if not math.isfinite(v):
            raise _Bad(f"non-finite value: {what}")
    return vals


def _parse_flaser(p: list[str]) -> tuple:
    if len(p) < 2:
        raise _Bad("truncated: no beam count")
    try:
        n = int(p[1])
    except ValueError:
        raise _Bad("garbled number: beam count") from None
    if n <= 0 or n > 100000:
        raise _Bad(f"wrong beam count: {n}")
    need = 2 + n + 6 + 3
    if len(p) < need:
        raise _Bad(f"truncated or wrong beam count: {len(p)} fields, {need} expected for {n} beams")
    if len(p) > need:
        raise _Bad(f"wrong beam count: {len(p)} fields, {need} expected for {n} beams")
    ranges = _floats(p[2 : 2 + n], "ranges")
    poses = _floats(p[2 + n : 8 + n], "poses")
    ipc = _floats([p[8 + n]], "ipc timestamp")[0]
    logger = _floats([p[10 + n]], "logger timestamp")[0]
    res = math.pi / (n - 1) if n > 1 else math.pi
    return ranges, -math.pi / 2, res, FLASER_MAX_RANGE, poses[0:3], poses[3:6], ipc, logger


def _parse_robotlaser(p: list[str]) -> tuple:
    if len(p) < 9:
        raise _Bad("truncated: ROBOTLASER1 header")
    head = _floats(p[2:7], "laser parameters")
    try:
        n = int(p[8])
    except ValueError:
        raise _Bad("garbled number: beam count") from None
    if n <= 0 or n > 100000:
        raise _Bad(f"wrong beam count: {n}")
    if len(p) < 9 + n + 1:
        raise _Bad("truncated: ranges")
    ranges = _floats(p[9 : 9 + n], "ranges")
    try:
        nr = int(p[9 + n])
    except ValueError:
        raise _Bad("garbled number: remission count") from None
    if nr < 0:
        raise _Bad(f"wrong remission count: {nr}")
    k = 10 + n + nr
    need = k + 11 + 3
    if len(p) != need:
        raise _Bad(f"truncated or wrong beam count: {len(p)} fields, {need} expected")
    _floats(p[10 + n : k], "remissions")
    poses = _floats(p[k : k + 6], "poses")
    _floats(p[k + 6 : k + 11], "velocities")
    ipc = _floats([p[k + 11]], "ipc timestamp")[0]
    logger = _floats([p[k + 13]], "logger timestamp")[0]
    start, fov, res, maxr, _acc = head
    if res <= 0 or maxr <= 0:
        raise _Bad("bad laser parameters: resolution and max range must be > 0")
    return ranges, start, res, maxr, poses[0:3], poses[3:6], ipc, logger


def _parse_odom(p: list[str]) -> tuple:
    if len(p) != 10:
        raise _Bad(f"truncated or extra fields: {len(p)} fields, 10 expected")
    v = _floats(p[1:7], "odometry")
    ipc = _floats([p[7]], "ipc timestamp")[0]
    _floats([p[9]], "logger timestamp")
    return v[0:3], v[3], v[4], ipc


def read_carmen(path: str | Path) -> CarmenLog:
    """Read a CARMEN log. Bad lines are skipped and reported in ``log.skips``.

    Raises:
        InputError: the file is missing, unreadable, or holds no valid laser scan.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read CARMEN log: {exc.strerror or exc}") from None
    text = raw.decode("utf-8", errors="replace")
    lines = text.splitlines()
    if not any(s.strip() for s in lines):
        raise InputError(f"{path}: empty CARMEN log")
    skips = SkipReport()
    sc: dict[str, list] = {
        k: [] for k in ("r", "start", "res", "maxr", "lp", "op", "t", "lt", "line", "kind")
    }
    od: dict[str, list] = {k: [] for k in ("pose", "tv", "rv", "t", "line")}
    n_beams: int | None = None
    last_laser_t = -math.inf
    last_odom_t = -math.inf
    for n, line in enumerate(lines, 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            skips.comments += 1
            continue
        p = s.split()
        kind = p[0]
        try:
            if kind in ("FLASER", "ROBOTLASER1"):
                r, start, res, maxr, lp, op, t, lt = (
                    _parse_flaser(p) if kind == "FLASER" else _parse_robotlaser(p)
                )
                if any(v < 0 for v in r):
                    raise _Bad("negative range")
                if n_beams is None:
                    n_beams = len(r)
                elif len(r) != n_beams:
                    raise _Bad(f"wrong beam count: {len(r)} beams, the log's scans have {n_beams}")
                if t < last_laser_t:
                    raise _Bad(f"time going backwards: {t:.6f} < {last_laser_t:.6f}")
                last_laser_t = t
                for k, v in zip(
                    ("r", "start", "res", "maxr", "lp", "op", "t", "lt", "line", "kind"),
                    (r, start, res, maxr, lp, op, t, lt, n, kind),
                ):
                    sc[k].append(v)
            elif kind == "ODOM":
                pose, tv, rv, t = _parse_odom(p)
                if t < last_odom_t:
                    raise _Bad(f"time going backwards: {t:.6f} < {last_odom_t:.6f}")
                last_odom_t = t
                for k, v in zip(("pose", "tv", "rv", "t", "line"), (pose, tv, rv, t, n)):
                    od[k].append(v)
            else:
                skips.ignored[kind] += 1
        except _Bad as exc:
            skips.add(n, f"{kind} {exc}")
    if not sc["t"]:
        detail = (
            f" ({skips.n_skipped} bad laser lines, first at line {skips.skipped[0][0]})"
            if skips.skipped
            else ""
        )
        raise InputError(f"{path}: no valid laser scan (FLASER or ROBOTLASER1){detail}")
    scans = LaserScans(
        t=np.array(sc["t"], dtype=np.float64),
        logger_t=np.array(sc["lt"], dtype=np.float64),
        ranges=np.array(sc["r"], dtype=np.float32),
        start_angle=np.array(sc["start"], dtype=np.float64),
        resolution=np.array(sc["res"], dtype=np.float64),
        max_range=np.array(sc["maxr"], dtype=np.float64),
        laser_pose=np.array(sc["lp"], dtype=np.float64).reshape(-1, 3),
        odom_pose=np.array(sc["op"], dtype=np.float64).reshape(-1, 3),
        line=np.array(sc["line"], dtype=np.int64),
        kind=sc["kind"],
    )
    odom = Odometry(
        t=np.array(od["t"], dtype=np.float64),
        pose=np.array(od["pose"], dtype=np.float64).reshape(-1, 3),
        tv=np.array(od["tv"], dtype=np.float64),
        rv=np.array(od["rv"], dtype=np.float64),
        line=np.array(od["line"], dtype=np.int64),
    )
    return CarmenLog(path=path, scans=scans, odom=odom, skips=skips, n_lines=len(lines))
