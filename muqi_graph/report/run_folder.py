"""The run folder ``muqi process`` leaves: written whole into a temporary sibling, then renamed.

Contents: ``config.yaml`` (resolved), ``trajectory_tum.txt`` (one pose per scan, evo's TUM format,
odom frame, or the grid of survey control: ``metrics.json`` "frame"), ``sweeps_tum.txt``
(optimised sweep poses), ``poses_kitti.txt`` (optimised sweep poses, KITTI), ``graph.g2o`` (the
pose graph with optimised vertices), ``loops.csv`` (every candidate with its verdict),
``metrics.json`` (counts, timings, accuracy where ground truth exists; ``loops_rejected``: the
refused loop candidates counted by the check that refused them).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.backend.pipeline import ProcessResult
from muqi_graph.config import MuqiConfig
from muqi_graph.errors import OutputError
from muqi_graph.eval.backend_metrics import backend_metrics, loop_truth
from muqi_graph.geometry import quats_from_matrices
from muqi_graph.io.g2o import write_g2o
from muqi_graph.io.trajectory import write_kitti, write_tum


def check_output(out: Path, overwrite: bool) -> None:
    """Refuse an existing run folder unless ``overwrite`` (before any work is done)."""
    if out.exists() and not overwrite:
        raise OutputError(f"{out}: exists already; use --force to overwrite")


def write_run(
    result: ProcessResult,
    config: MuqiConfig,
    out: str | Path,
    *,
    overwrite: bool = False,
    recon: Any = None,
) -> dict[str, Any]:
    """Write the run folder atomically; returns the metrics written to ``metrics.json``.

    ``recon`` (a :class:`muqi_graph.recon.pipeline.ReconResult`) adds ``cloud.ply``, ``mesh.ply``
    and ``recon.json`` to the folder.
    """
    out = Path(out)
    check_output(out, overwrite)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        m = result.mission
        (tmp / "config.yaml").write_text(config.to_yaml(), encoding="utf-8")
        scan_ns = m.t0_ns + np.round(result.scan_poses.t * 1e9).astype(np.int64)
        write_tum(
            tmp / "trajectory_tum.txt", scan_ns, result.scan_poses.xyz, result.scan_poses.quat
        )
        sweep_ns = m.t0_ns + np.round(np.array([s.t_ref for s in result.sweeps]) * 1e9).astype(
            np.int64
        )
        opt = result.optimized_poses
        opt_arr = np.array(opt)
        write_tum(
            tmp / "sweeps_tum.txt",
            sweep_ns,
            opt_arr[:, :3, 3],
            quats_from_matrices(opt_arr[:, :3, :3]),
        )
        write_kitti(tmp / "poses_kitti.txt", opt)
        write_g2o(replace(result.graph, poses=dict(enumerate(opt))), tmp / "graph.g2o")
        truths = loop_truth(result)
        with open(tmp / "loops.csv", "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(
                [
                    "i",
                    "j",
                    "source",
                    "accepted",
                    "reason",
                    "fitness",
                    "inlier_rmse",
                    "overlap",
                    "t_i",
                    "t_j",
                    "truth_error_m",
                    "truth_error_deg",
                    "truth_error_constrained_m",
                    "weak_axis",
                ]
            )
            for loop, truth in zip(result.loops, truths):
                c = loop.candidate
                w.writerow(
                    [
                        c.i,
                        c.j,
                        c.source,
                        int(loop.accepted),
                        loop.reason,
                        f"{loop.fitness:.4f}",
                        f"{loop.inlier_rmse:.5f}",
                        f"{loop.overlap:.4f}",
                        f"{result.sweeps[c.i].t_ref:.3f}",
                        f"{result.sweeps[c.j].t_ref:.3f}",
                        "" if truth is None else f"{truth[0]:.4f}",
                        "" if truth is None else f"{truth[1]:.3f}",
                        "" if truth is None else f"{truth[2]:.4f}",
                        int(loop.details.get("weak_axis", 0.0)),
                    ]
                )
        from muqi_graph.backend.loops import rejection_counts  # open3d: only when writing a run

        metrics = backend_metrics(result, truths)
        # the refused candidates by the check that refused them (backend/loops.py)
        metrics["loops_rejected"] = rejection_counts(result.loops)
        metrics["frame"] = result.frame
        if result.control:
            metrics["control"] = result.control
        if recon is not None:
            from muqi_graph.recon.outputs import write_outputs

            write_outputs(recon, tmp, ("ply",), config.recon)
            metrics["recon"] = {
                "points": int(len(recon.points)),
                "mesh_triangles": int(len(recon.mesh_triangles)),
                "timings_s": recon.timings,
                "frame": recon.frame_id,
            }
        (tmp / "metrics.json").write_text(
            json.dumps(metrics, indent=2, default=float) + "\n", encoding="utf-8"
        )
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return metrics
