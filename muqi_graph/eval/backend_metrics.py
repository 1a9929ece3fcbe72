"""Figures of a back-end run: counts, timings and, with ground truth, accuracy of each stage.

Accuracy is the ATE (RMSE, m) of sweep poses at their reference times against the ground truth
interpolated there, after the best rigid alignment (``ate(..., align="se3")``, as ``evo_ape -a``),
for wheel odometry alone, KISS-ICP alone and the optimised graph; and of the per-scan trajectory.
Loop closures are checked against the ground-truth relative pose of their two sweeps: a loop is
*true* when its rotation is within ``LOOP_TRUE_DEG`` and its translation within ``LOOP_TRUE_M`` in
the directions it claims to know, those whose standard deviation in the loop's own information is
at most ``LOOP_TRUE_M`` (all three for a fully constrained loop). A loop accepted along a drift
says nothing along the drift's axis (``backend/loops.py``, ``degenerate_axis="loosen"``): an error
there cannot pull the graph and is not counted; the full translation error is reported beside it
(``truth_error_m``, ``loops_false_any_direction``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.backend.beams import interpolate_poses
from muqi_graph.eval.trajectory import ate
from muqi_graph.geometry import invert

LOOP_TRUE_M = 0.10  # a loop is true when its relative pose is within these of the ground truth
LOOP_TRUE_DEG = 2.0


def _gt_poses(result: Any, times: np.ndarray) -> list[np.ndarray] | None:
    gt = result.mission.ground_truth
    if gt is None:
        return None
    R, p = interpolate_poses(gt, times)
    out = []
    for r, t in zip(R, p):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = r, t
        out.append(T)
    return out


def constrained_error(e_t: np.ndarray, information: np.ndarray) -> float:
    """Norm (m) of the translation error ``e_t`` (3,) (in the loop's tangent frame) along the
    directions where the translation std of ``information`` (6, 6, g2o order) is <= LOOP_TRUE_M."""
    info = np.asarray(information, dtype=np.float64)
    try:
        cov_t = np.linalg.inv(info)[:3, :3]
    except np.linalg.LinAlgError:
        return float(np.linalg.norm(e_t))
    w, V = np.linalg.eigh(0.5 * (cov_t + cov_t.T))
    if not np.isfinite(w).all():
        return float(np.linalg.norm(e_t))
    known = V[:, w <= LOOP_TRUE_M**2]
    return float(np.linalg.norm(known.T @ e_t))


def is_true_loop(truth: tuple[float, float, float] | None) -> bool:
    """Whether a :func:`loop_truth` entry is within the tolerances (module docstring)."""
    return truth is not None and truth[2] <= LOOP_TRUE_M and truth[1] <= LOOP_TRUE_DEG


def loop_truth(result: Any) -> list[tuple[float, float, float] | None]:
    """For each loop result: (translation error m, rotation error deg, translation error m in the
    directions the loop constrains, :func:`constrained_error`) of its T_ij against the ground
    truth, or None without ground truth."""
    times = np.array([s.t_ref for s in result.sweeps])
    gt = _gt_poses(result, times)
    out: list[tuple[float, float, float] | None] = []
    for loop in result.loops:
        if gt is None:
            out.append(None)
            continue
        c = loop.candidate
        T_true = invert(gt[c.i]) @ gt[c.j]
        E = invert(T_true) @ loop.T_ij
        ang = float(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1.0, 1.0))))
        info = loop.information if np.any(loop.information) else np.eye(6) * 1e6
        out.append((float(np.linalg.norm(E[:3, 3])), ang, constrained_error(E[:3, 3], info)))
    return out


def backend_metrics(
    result: Any, truths: list[tuple[float, float, float] | None] | None = None
) -> dict[str, Any]:
    """metrics.json content of a run; ``truths`` = :func:`loop_truth` of it, if already computed."""
    m = result.mission
    accepted = [lp for lp in result.loops if lp.accepted]
    metrics: dict[str, Any] = {
        # absolute, as `muqi batch` hands it to its workers: the run folder is the same however
        # the bag was named on the command line
        "bag": str(Path(m.path).absolute()),
        "duration_s": float(m.scans.t[-1] - m.scans.t[0]),
        "scans": int(len(m.scans.t)),
        "sweeps": len(result.sweeps),
        "sweep_mode": result.sweep_report.mode,
        "sweeps_skipped": len(result.sweep_report.skipped),
        "extrinsics": result.extrinsics_source,
        "wheel_odometry": m.wheel_odometry,
        "standing": m.standing,
        "imu": m.imu.topic if m.imu is not None else None,
        "ingest_notes": m.notes,
        "ingest_skipped": m.skipped,
        "loop_candidates": len(result.loops),
        "loops_accepted": len(accepted),
        "near_edges": sum(1 for e in result.near_edges if e.accepted),
        "near_pairs": len(result.near_edges),
        "graph_error_initial": result.graph_errors[0],
        "graph_error_final": result.graph_errors[1],
        "timings_s": result.timings,
        "peak_memory_mb": result.peak_memory_mb,
        "path_length_m": float(np.sum(np.linalg.norm(np.diff(m.odom.xyz, axis=0), axis=1))),
        "health": getattr(result, "health", {}),
    }
    times = np.array([s.t_ref for s in result.sweeps])
    gt = _gt_poses(result, times)
    if gt is None:
        metrics["accuracy"] = "no ground truth in the bag: accuracy not computed"
        return metrics
    ref = np.array([T[:3, 3] for T in gt])
    acc: dict[str, Any] = {}
    for name, poses in (
        ("wheel_odometry", result.wheel_poses),
        ("kiss_icp", result.kiss_poses),
        ("optimized", result.optimized_poses),
    ):
        acc[f"sweep_ate_{name}"] = ate(np.array([T[:3, 3] for T in poses]), ref, "se3").to_dict()
    R, p = interpolate_poses(m.ground_truth, result.scan_poses.t)
    acc["scan_ate_optimized"] = ate(result.scan_poses.xyz, p, "se3").to_dict()
    gt_len = float(np.sum(np.linalg.norm(np.diff(m.ground_truth.xyz, axis=0), axis=1)))
    acc["ground_truth_path_length_m"] = gt_len
    acc["scan_ate_percent_of_path"] = (
        100.0 * acc["scan_ate_optimized"]["rmse"] / gt_len if gt_len > 0 else float("nan")
    )
    if truths is None:
        truths = loop_truth(result)
    true_acc = [t for lp, t in zip(result.loops, truths) if lp.accepted and is_true_loop(t)]
    acc["loops_true"] = len(true_acc)
    acc["loops_false"] = len(accepted) - len(true_acc)
    acc["loops_false_any_direction"] = sum(
        1
        for lp, t in zip(result.loops, truths)
        if lp.accepted and t is not None and not (t[0] <= LOOP_TRUE_M and t[1] <= LOOP_TRUE_DEG)
    )
    acc["loop_precision"] = len(true_acc) / len(accepted) if accepted else float("nan")
    metrics["accuracy"] = acc
    return metrics
