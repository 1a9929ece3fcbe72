"""Relation-based SLAM error (Kuemmerle et al. 2009, "On measuring the accuracy of SLAM
algorithms").

A relations file holds lines ``t1 t2 x y z roll pitch yaw``: the pose of the robot at time t2
expressed in its frame at time t1 (the reference). For each relation the estimated relative pose
``delta = T(t1)^-1 * T(t2)`` is taken from the trajectory and compared with the reference ``r``;
the error is ``e = r^-1 * delta`` (as in the paper: ``delta ominus r``), with translational error
|e_xy| (m; z is ignored in 2D, used in 3D) and rotational error |e_yaw| (rad, wrapped; in 3D the
angle of the error rotation). Mean and standard deviation of the absolute and the squared errors
are reported, as in the benchmark's tables.

Poses at t1 and t2 are looked up in the trajectory (TUM) by the NEAREST timestamp within
``tolerance`` (default 0.01 s; the benchmark's timestamps are those of the scans, so with a
per-scan trajectory the match is exact); with ``interpolate=True`` poses are interpolated
linearly (position) and by slerp (rotation) between the neighbouring poses when t lies inside
the trajectory. A relation whose times cannot be matched is skipped and counted.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from muqi_graph.errors import InputError
from muqi_graph.io.trajectory import read_tum


@dataclass
class Relations:
    """K reference relations: pose at ``t2`` (s) in the robot's frame at ``t1`` (s), xyz m, rpy."""

    t1: np.ndarray
    t2: np.ndarray
    xyz: np.ndarray  # (K, 3)
    rpy: np.ndarray  # (K, 3) roll pitch yaw, rad


def read_relations(path: str | Path) -> Relations:
    """Read a relations file (``#`` comments and blank lines allowed; 8 numbers per line)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(
            f"{p}: cannot read relations: {getattr(exc, 'strerror', None) or exc}"
        ) from None
    rows = []
    for n, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 8:
            raise InputError(
                f"{p}:{n}: expected 8 numbers (t1 t2 x y z roll pitch yaw), got {len(parts)}"
            )
        try:
            v = [float(x) for x in parts]
        except ValueError:
            raise InputError(f"{p}:{n}: not a number in {s!r}") from None
        if not all(math.isfinite(x) for x in v):
            raise InputError(f"{p}:{n}: non-finite value")
        rows.append(v)
    if not rows:
        raise InputError(f"{p}: no relations")
    a = np.array(rows)
    return Relations(a[:, 0], a[:, 1], a[:, 2:5], a[:, 5:8])


def write_relations(path: str | Path, rel: Relations) -> None:
    """Write ``rel`` as a relations file (``t1 t2 x y z roll pitch yaw`` per line, ASCII)."""
    with open(path, "w", encoding="ascii") as f:
        for i in range(len(rel.t1)):
            f.write(
                f"{rel.t1[i]:.6f} {rel.t2[i]:.6f} "
                + " ".join(f"{v:.9f}" for v in rel.xyz[i])
                + " "
                + " ".join(f"{v:.9f}" for v in rel.rpy[i])
                + "\n"
            )


@dataclass
class RelationError:
    """Relation errors: statistics (translation m, m^2; rotation deg, deg^2) and per relation."""

    used: int
    skipped: int
    trans_mean: float
    trans_std: float
    trans_sq_mean: float
    trans_sq_std: float
    rot_mean_deg: float
    rot_std_deg: float
    rot_sq_mean_deg2: float
    rot_sq_std_deg2: float
    trans_errors: np.ndarray
    rot_errors_deg: np.ndarray

    def to_dict(self) -> dict:
        """The statistics as JSON, without the per-relation error arrays."""
        d = asdict(self)
        d.pop("trans_errors")
        d.pop("rot_errors_deg")
        return d

    def text(self) -> str:
        """The statistics as three lines of text for the terminal."""
        return (
            f"relations used {self.used}, skipped {self.skipped}\n"
            f"translational error  abs {self.trans_mean:.4f} +- {self.trans_std:.4f} m   "
            f"squared {self.trans_sq_mean:.5f} +- {self.trans_sq_std:.5f} m^2\n"
            f"rotational error     abs {self.rot_mean_deg:.3f} +- {self.rot_std_deg:.3f} deg "
            f"squared {self.rot_sq_mean_deg2:.3f} +- {self.rot_sq_std_deg2:.3f} deg^2"
        )


def _lookup(t: np.ndarray, q: float, tol: float) -> int:
    k = int(np.searchsorted(t, q))
    best = -1
    bd = math.inf
    for j in (k - 1, k):
        if 0 <= j < len(t) and abs(t[j] - q) < bd:
            best, bd = j, abs(t[j] - q)
    return best if bd <= tol else -1


def relation_errors(
    t: np.ndarray,
    xyz: np.ndarray,
    quat: np.ndarray,
    rel: Relations,
    tolerance: float = 0.01,
    interpolate: bool = False,
    planar: bool = True,
) -> RelationError:
    """Errors of the relations ``rel`` on the trajectory (t (M,), xyz (M, 3), quat (M, 4) x y z
    w)."""
    order = np.argsort(t, kind="stable")
    t, xyz, quat = np.asarray(t)[order], np.asarray(xyz)[order], np.asarray(quat)[order]
    R = Rotation.from_quat(quat)
    slerp = Slerp(t, R) if interpolate and len(t) >= 2 and np.all(np.diff(t) > 0) else None

    def pose(q: float) -> tuple[np.ndarray, Rotation] | None:
        if slerp is not None and t[0] <= q <= t[-1]:
            k = int(np.clip(np.searchsorted(t, q), 1, len(t) - 1))
            a = (q - t[k - 1]) / (t[k] - t[k - 1])
            return xyz[k - 1] * (1 - a) + xyz[k] * a, slerp([q])[0]
        j = _lookup(t, q, tolerance)
        return None if j < 0 else (xyz[j], R[j])

    te, re = [], []
    skipped = 0
    for i in range(len(rel.t1)):
        a, b = pose(rel.t1[i]), pose(rel.t2[i])
        if a is None or b is None:
            skipped += 1
            continue
        (pa, Ra), (pb, Rb) = a, b
        d_t = Ra.inv().apply(pb - pa)
        d_R = Ra.inv() * Rb
        r_R = Rotation.from_euler("xyz", rel.rpy[i])
        # error e = r^-1 * delta
        e_t = r_R.inv().apply(d_t - rel.xyz[i])
        e_R = r_R.inv() * d_R
        if planar:
            te.append(math.hypot(e_t[0], e_t[1]))
            yaw = d_R.as_euler("xyz")[2] - rel.rpy[i, 2]
            re.append(abs(math.degrees(math.atan2(math.sin(yaw), math.cos(yaw)))))
        else:
            te.append(float(np.linalg.norm(e_t)))
            re.append(math.degrees(float(np.linalg.norm(e_R.as_rotvec()))))
    tr = np.array(te)
    ro = np.array(re)

    def ms(v: np.ndarray) -> tuple[float, float]:
        return (float(v.mean()), float(v.std())) if v.size else (math.nan, math.nan)

    return RelationError(len(tr), skipped, *ms(tr), *ms(tr**2), *ms(ro), *ms(ro**2), tr, ro)


def evaluate_relations(
    traj_path: str | Path,
    relations_path: str | Path,
    tolerance: float = 0.01,
    interpolate: bool = False,
) -> RelationError:
    """Read a TUM trajectory and a relations file and compute the errors (planar, see above)."""
    t, xyz, quat = read_tum(traj_path)
    rel = read_relations(relations_path)
    return relation_errors(t, xyz, quat, rel, tolerance, interpolate)
