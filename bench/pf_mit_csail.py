"""Bench: 2D particle-filter SLAM (``muqi slam2d``) on the whole MIT CSAIL CARMEN log, default config.

    .venv/bin/python -m bench.pf_mit_csail [--log PATH] [--particles N] [--threads N] [--out DIR] [--pf JSON]

``--pf '{"match_prior": true}'`` overrides PFConfig fields; such a variant writes ``pf_mit_csail_variant.*``.

Runs on ONE core by default: numba's thread pool is set to 1 thread (``NUMBA_NUM_THREADS``, before
numba is imported; ``--threads`` changes it). Prints wall time and process CPU time
(``time.process_time``: on a shared, loaded machine the wall time also holds the time the process
waited for a core, the CPU time does not), x real time (the log holds 424 s) by both, filter
update time with the configured particles (default 30; median / p95, wall clock per update),
number of updates, peak memory; writes ``bench/results/pf_mit_csail.json`` (via
``common.write_results``) and ``pf_mit_csail.png``.

The official figure (Kuemmerle et al. 2009 relation error against the benchmark's relations)
cannot be computed here: the relations of this log are held back. As a proxy of map
consistency it reports where the scan end points of EVERY scan, placed with the output
trajectory, fall relative to the final map: the fraction within 0.10 m / 0.05 m of an occupied
cell and the median distance (a mis-registered scan or a doubled wall shows up as end points off
the walls), and the same for raw odometry placed into the map frame by the first pose (drifts).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from bench.common import RESULTS, SHARED, repo_path, write_results

LOG = SHARED / "data" / "real" / "mit-csail.clf"


def endpoint_consistency(
    log, poses: np.ndarray, pgm: Path, yaml_origin, cell: float, max_range: float
) -> dict:
    img = np.array(__import__("PIL.Image", fromlist=["Image"]).open(pgm))
    occ = img[::-1] == 0  # row 0 = lowest y
    dist = ndimage.distance_transform_edt(~occ) * cell
    s = log.scans
    a = s.angles(0)
    ds = []
    for i in range(len(s)):
        r = s.ranges[i].astype(float)
        ok = r < min(max_range, s.max_range[i])
        x, y, th = poses[i]
        ex = x + r[ok] * np.cos(th + a[ok])
        ey = y + r[ok] * np.sin(th + a[ok])
        cx = np.floor((ex - yaml_origin[0]) / cell).astype(int)
        cy = np.floor((ey - yaml_origin[1]) / cell).astype(int)
        inside = (cx >= 0) & (cy >= 0) & (cx < occ.shape[1]) & (cy < occ.shape[0])
        d = np.full(cx.shape, 10.0)
        d[inside] = dist[cy[inside], cx[inside]]
        ds.append(d)
    d = np.concatenate(ds)
    return {
        "endpoints": int(d.size),
        "within_0.10m": float((d <= 0.10).mean()),
        "within_0.05m": float((d <= 0.05).mean()),
        "median_m": float(np.median(d)),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", type=Path, default=LOG)
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1, help="numba threads (default 1: one core)")
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder of the PNG and a copy of the JSON (default: bench/results only)",
    )
    ap.add_argument(
        "--pf",
        default="{}",
        help="PFConfig overrides, JSON (default: none, the default configuration)",
    )
    args = ap.parse_args()
    # numba's thread pool is sized when numba is imported (by muqi_graph's filter): set it first
    os.environ["NUMBA_NUM_THREADS"] = str(args.threads)
    from muqi_graph.frontend.pf.run import run_slam2d
    from muqi_graph.frontend.pf.settings import PFConfig
    from muqi_graph.io.carmen import read_carmen
    from muqi_graph.io.trajectory import read_tum

    over = json.loads(args.pf)
    if args.particles is not None:
        over["particles"] = args.particles
    cfg = PFConfig(**over)
    tmp = Path(tempfile.mkdtemp(prefix="pf_mit_"))
    try:
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        summary = run_slam2d(args.log, tmp, cfg, force=True)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        log = read_carmen(args.log)
        t, xyz, q = read_tum(tmp / "trajectory.tum")
        yaw = 2 * np.arctan2(q[:, 2], q[:, 3])
        poses = np.column_stack([xyz[:, :2], yaw])
        origin = summary["map"]["origin"]
        pf_c = endpoint_consistency(
            log, poses, tmp / "map.pgm", origin, cfg.cell, cfg.max_range_used
        )
        # raw odometry, moved so that its first pose is the trajectory's first pose
        o = log.scans.odom_pose
        c0 = math.cos(poses[0, 2] - o[0, 2])
        s0 = math.sin(poses[0, 2] - o[0, 2])
        dx, dy = o[:, 0] - o[0, 0], o[:, 1] - o[0, 1]
        od = np.column_stack(
            [
                poses[0, 0] + c0 * dx - s0 * dy,
                poses[0, 1] + s0 * dx + c0 * dy,
                o[:, 2] - o[0, 2] + poses[0, 2],
            ]
        )
        od_c = endpoint_consistency(log, od, tmp / "map.pgm", origin, cfg.cell, cfg.max_range_used)
        out = args.out or RESULTS
        out.mkdir(parents=True, exist_ok=True)
        # a run with overrides is a variant: its own files, the default run's stay
        name = (
            "pf_mit_csail"
            if not over or over == {"particles": args.particles}
            else "pf_mit_csail_variant"
        )
        shutil.copy(tmp / "map.png", out / f"{name}.png")
        from numba import get_num_threads

        res = {
            "command": ".venv/bin/python -m bench.pf_mit_csail"
            + (f" --particles {args.particles}" if args.particles else "")
            + (f" --threads {args.threads}" if args.threads != 1 else "")
            + (f" --pf '{args.pf}'" if json.loads(args.pf) else ""),
            "numba_threads": get_num_threads(),
            "log": repo_path(args.log),
            "data_s": log.duration,
            "scans": len(log.scans),
            "wall_s": wall,
            "cpu_s": cpu,
            "x_real_time": log.duration / wall,
            "x_real_time_cpu": log.duration / cpu,
            "updates": summary["updates"],
            "resamplings": summary["resamplings"],
            "update_ms_median": summary["update_ms_median"],
            "update_ms_p95": summary["update_ms_p95"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "map_tiles_mb": summary["map_memory_mb"],
            "proxy_endpoint_consistency_pf": pf_c,
            "proxy_endpoint_consistency_odometry": od_c,
            "official_relation_error": "not computable here: the benchmark relations of this log are held back",
            "particles": summary["particles"],
        }
        print(json.dumps(res, indent=2))
        if args.out is None:
            print(f"-> {write_results(name, res)}")
        else:
            (out / f"{name}.json").write_text(json.dumps(res, indent=2) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
