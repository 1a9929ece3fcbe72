"""Trajectory accuracy the way evo measures it: APE (ATE) and RPE against a reference.

We follow evo 1.38 (``evo_ape`` / ``evo_rpe``, ``evo.core.sync`` and ``evo.core.metrics``)
exactly, so that our figures and evo's agree to rounding (``tests/test_eval_traj.py`` checks 1e-6):

* **Association** (``sync.associate_trajectories``, nearest time, ``max_diff`` 0.01 s, no offset):
  the trajectory with fewer poses is the "short" one (the estimate when both have as many); each
  short stamp is matched with the nearest stamp of the long one when within ``max_diff``, ties
  going to the earlier stamp; short stamps outside ``[long_0 - max_diff, long_-1 + max_diff]``
  are dropped. A long pose may be matched more than once. No interpolation.
* **Alignment** (``--align se3`` = ``evo_ape -a``): the least-squares rigid transform (Umeyama
  1991, no scale) of the associated estimate positions onto the reference positions, applied to
  the whole estimate pose ``T' = T_align T``. ``none`` compares the poses as they are.
* **APE** (``PoseRelation.translation_part``): ``|p_est - p_ref|`` per associated pose, m.
* **RPE** (``translation_part`` and ``rotation_angle_deg``): for each index pair (i, j)
  ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with Q the reference and P the estimate; errors
  ``|t(E)|`` (m) and the angle of ``R(E)`` (deg). Pairs are *consecutive* and taken on the
  *estimate* (evo's defaults ``all_pairs=False, pairs_from_reference=False``): per distance
  (``Unit.meters``, ``filters.filter_pairs_by_path``) the path length is accumulated pose to pose
  and a pose is kept when it reaches ``delta``, the sum then restarting at zero; each kept pose
  pairs with the next kept one.
* **RPE per time**: evo has no time unit for RPE; we apply the same rule to time (accumulate
  ``|t_k - t_k-1|`` of the associated estimate, keep a pose when the sum reaches ``delta`` s).
  The test checks it against evo's path filter run on a trajectory whose x is the time.
* **Statistics** (``PE.get_all_statistics``): rmse, mean, median, std (population), min, max, sse.

Frames and units: poses are ``T_frame_base`` (4 x 4), positions m, times s, quaternions x y z w.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from muqi_graph.errors import InputError
from muqi_graph.geometry import umeyama_rigid

MAX_DIFF_S = 0.01  # evo's default association tolerance


@dataclass
class Trajectory:
    """Timed poses: ``t`` (M,) s, ``xyz`` (M, 3) m, ``quat`` (M, 4) x y z w (normalised on use)."""

    t: np.ndarray
    xyz: np.ndarray
    quat: np.ndarray
    name: str = ""

    def __len__(self) -> int:
        return len(self.t)

    def poses(self) -> np.ndarray:
        """(M, 4, 4) homogeneous poses."""
        T = np.tile(np.eye(4), (len(self.t), 1, 1))
        T[:, :3, :3] = Rotation.from_quat(self.quat).as_matrix()
        T[:, :3, 3] = self.xyz
        return T

    def subset(self, idx: np.ndarray | list[int]) -> Trajectory:
        """The poses at indices ``idx`` (K,), in that order, as a new trajectory."""
        idx = np.asarray(idx, dtype=np.int64)
        return Trajectory(self.t[idx], self.xyz[idx], self.quat[idx], self.name)

    def path_length(self) -> float:
        """Length (m) of the polyline through the positions; 0 for fewer than two poses."""
        return (
            float(np.sum(np.linalg.norm(np.diff(self.xyz, axis=0), axis=1)))
            if len(self) > 1
            else 0.0
        )


def matching_indices(
    short_t: np.ndarray, long_t: np.ndarray, max_diff: float = MAX_DIFF_S
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (short, long) of evo's nearest-time matches (see the module docstring)."""
    short_t = np.asarray(short_t, dtype=np.float64)
    long_t = np.asarray(long_t, dtype=np.float64)
    if len(long_t) == 0 or len(short_t) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if not np.all(np.diff(long_t) >= 0):  # evo's linear fallback for unsorted stamps
        d = np.abs(long_t[None, :] - short_t[:, None])
        j = np.argmin(d, axis=1)
        ok = d[np.arange(len(short_t)), j] <= max_diff
        return np.nonzero(ok)[0], j[ok]
    inside = (short_t >= long_t[0] - max_diff) & (short_t <= long_t[-1] + max_diff)
    j = np.minimum(np.searchsorted(long_t, short_t, side="right"), len(long_t) - 1)
    diff_ub = long_t[j] - short_t
    diff_lb = np.where(j > 0, short_t - long_t[np.maximum(j - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = inside & (take_ub | take_lb)
    best = np.where(take_ub, j, j - 1)
    return np.nonzero(ok)[0], best[ok]


def associate(
    ref: Trajectory, est: Trajectory, max_diff: float = MAX_DIFF_S
) -> tuple[Trajectory, Trajectory]:
    """(ref, est) reduced to their matched poses, in the order of the shorter one.

    Raises:
        InputError: no stamp of one lies within ``max_diff`` of the other.
    """
    est_longer = len(est) > len(ref)
    short, long_ = (ref, est) if est_longer else (est, ref)
    i_s, i_l = matching_indices(short.t, long_.t, max_diff)
    if len(i_s) == 0:
        raise InputError(
            f"{est.name or 'estimate'} and {ref.name or 'reference'}: no timestamps match within "
            f"{max_diff} s (estimate {est.t[0]:.3f}..{est.t[-1]:.3f} s, "
            f"reference {ref.t[0]:.3f}..{ref.t[-1]:.3f} s)"
        )
    s, lo = short.subset(i_s), long_.subset(i_l)
    return (s, lo) if est_longer else (lo, s)


def stats(e: np.ndarray) -> dict[str, float]:
    """Evo's statistics of an error vector."""
    e = np.asarray(e, dtype=np.float64)
    if e.size == 0:
        return {k: math.nan for k in ("rmse", "mean", "median", "std", "min", "max", "sse")} | {
            "count": 0
        }
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(e**2)),
        "count": int(e.size),
    }


def _accumulated_pairs(step: np.ndarray, delta: float) -> list[tuple[int, int]]:
    """Consecutive pairs of evo's path filter on per-step increments ``step`` (len M - 1)."""
    ids = [0]
    acc = 0.0
    for i, s in enumerate(step, start=1):
        acc += float(s)
        if acc >= delta:
            ids.append(i)
            acc = 0.0
    return list(zip(ids, ids[1:]))


def rpe_pairs(est: Trajectory, delta: float, unit: str) -> list[tuple[int, int]]:
    """Index pairs of the RPE on the (associated) estimate: ``unit`` "m" (path) or "s" (time)."""
    if delta <= 0:
        raise InputError(f"RPE delta {delta}: must be positive")
    if unit == "m":
        step = np.linalg.norm(np.diff(est.xyz, axis=0), axis=1)
    elif unit == "s":
        step = np.abs(np.diff(est.t))
    else:
        raise InputError(f"RPE delta unit {unit!r}: use 'm' or 's'")
    return _accumulated_pairs(step, delta)


def rpe_errors(
    ref_T: np.ndarray, est_T: np.ndarray, pairs: list[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """Translational (m) and rotational (deg) RPE of ``pairs`` on associated (M, 4, 4) poses."""
    if not pairs:
        return np.zeros(0), np.zeros(0)
    i, j = np.array(pairs).T
    Q = np.linalg.inv(ref_T[i]) @ ref_T[j]
    P = np.linalg.inv(est_T[i]) @ est_T[j]
    E = np.linalg.inv(Q) @ P
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.degrees(Rotation.from_matrix(E[:, :3, :3]).magnitude())
    return trans, rot


@dataclass
class TrajectoryEvaluation:
    """APE and RPE of an estimate against a reference (see the module docstring)."""

    align: str
    T_align: np.ndarray  # (4, 4) applied to the estimate
    ref: Trajectory  # associated reference
    est: Trajectory  # associated, aligned estimate
    ape: np.ndarray  # (K,) m
    rpe_delta: float
    rpe_unit: str
    rpe_pairs: list[tuple[int, int]]
    rpe_trans: np.ndarray  # m
    rpe_rot_deg: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The evaluation as JSON: convention, alignment, APE and RPE statistics (m, deg)."""
        ref_len = self.ref.path_length()
        return {
            "convention": "evo 1.38: nearest-time association (max_diff 0.01 s), Umeyama SE(3) "
            "alignment when align=se3, translation_part APE; consecutive RPE pairs on the estimate",
            "align": self.align,
            "T_align": self.T_align.tolist(),
            "associated_poses": len(self.ref),
            "reference_path_length_m": ref_len,
            "ape_m": stats(self.ape),
            "ape_rmse_percent_of_path": 100.0 * stats(self.ape)["rmse"] / ref_len
            if ref_len > 0
            else math.nan,
            "rpe": {
                "delta": self.rpe_delta,
                "unit": self.rpe_unit,
                "pairs": len(self.rpe_pairs),
                "translation_m": stats(self.rpe_trans),
                "rotation_deg": stats(self.rpe_rot_deg),
            },
            **self.extra,
        }


def evaluate_trajectory(
    est: Trajectory,
    ref: Trajectory,
    align: str = "se3",
    delta: float = 1.0,
    delta_unit: str = "m",
    max_diff: float = MAX_DIFF_S,
    rpe_required: bool = True,
) -> TrajectoryEvaluation:
    """Associate, align (``"se3"`` or ``"none"``) and measure APE and RPE (``delta`` in m or s).

    With ``rpe_required=False`` a trajectory too short for one RPE pair gets empty RPE errors
    (NaN statistics) and the reason in ``extra["rpe_not_computed"]`` instead of an error.

    Raises:
        InputError: unknown ``align``, no matching stamps, too few poses to align, no RPE pair.
    """
    if align not in ("se3", "none"):
        raise InputError(f"align {align!r}: use 'se3' or 'none'")
    r, e = associate(ref, est, max_diff)
    T_align = np.eye(4)
    if align == "se3":
        if len(e) < 3:
            raise InputError(f"only {len(e)} associated poses: need 3 to align")
        R, t = umeyama_rigid(e.xyz, r.xyz)
        T_align[:3, :3], T_align[:3, 3] = R, t
    est_T = T_align @ e.poses()
    e = Trajectory(e.t, est_T[:, :3, 3], Rotation.from_matrix(est_T[:, :3, :3]).as_quat(), e.name)
    ape = np.linalg.norm(e.xyz - r.xyz, axis=1)
    pairs = rpe_pairs(e, delta, delta_unit)
    extra: dict[str, Any] = {}
    if not pairs:
        span = e.path_length() if delta_unit == "m" else float(e.t[-1] - e.t[0])
        why = (
            f"RPE delta {delta} {delta_unit}: no pose pair that far apart (the associated estimate "
            f"spans {span:.3f} {delta_unit})"
        )
        if rpe_required:
            raise InputError(why + "; use a smaller --delta")
        extra["rpe_not_computed"] = why
    trans, rot = rpe_errors(r.poses(), est_T, pairs)
    return TrajectoryEvaluation(
        align, T_align, r, e, ape, delta, delta_unit, pairs, trans, rot, extra
    )
