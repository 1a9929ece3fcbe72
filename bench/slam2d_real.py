"""Bench: ``muqi slam2d`` on the real 2D logs (Intel and ACES bags, the MIT CSAIL log), over seeds.

    .venv/bin/python -m bench.slam2d_real [--logs intel,aces,mit-csail] [--seeds 0,1,2,3]
                                          [--pf JSON] [--threads N]

Each log is read as ``muqi slam2d LOG`` reads it (a bag: LaserScan ``/scan``, Odometry ``/odom``,
the mounting from ``/tf_static``), mapped with the default configuration (``--pf`` overrides
PFConfig fields; such a variant writes ``slam2d_real_variant.json``) and scored with the
benchmark's relations (Kuemmerle et al. 2009: translational mean +- std, m; rotational, deg;
CSAIL's relations are held back, so it has times only). Prints one row per log and seed, then per
log the spread over the seeds (median, worst) and the published gmapping figure; writes
``bench/results/slam2d_real.json``. Runs on one numba thread by default
(``--threads``), so that the wall times of the rows compare.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from bench.common import SHARED, bench_command, write_results

DATA = SHARED / "data" / "real" / "freiburg-benchmark"
LOGS = {
    "intel": DATA / "intel.bag",
    "aces": DATA / "aces.bag",
    "mit-csail": SHARED / "data" / "real" / "mit-csail.clf",
}
# published relation errors (translational mean, std, m), ../shared/data/README.md
GMAPPING = {"intel": (0.070, 0.083), "aces": (0.060, 0.049), "mit-csail": (0.049, 0.049)}


def run_one(name: str, seed: int, over: dict) -> dict:
    """Map one log with one seed; its relation errors (None without relations) and times."""
    from muqi_graph.eval.relations import evaluate_relations
    from muqi_graph.frontend.pf.run import run_slam2d
    from muqi_graph.frontend.pf.settings import PFConfig

    cfg = PFConfig(**{**over, "seed": seed})
    relations = DATA / f"{name}.relations"
    with tempfile.TemporaryDirectory(prefix="slam2d_real_") as tmp:
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        summary = run_slam2d(LOGS[name], Path(tmp), cfg, force=True)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        err = (
            evaluate_relations(Path(tmp) / "trajectory.tum", relations)
            if relations.exists()
            else None
        )
    return {
        "log": name,
        "seed": seed,
        "trans_mean_m": None if err is None else err.trans_mean,
        "trans_std_m": None if err is None else err.trans_std,
        "rot_mean_deg": None if err is None else err.rot_mean_deg,
        "relations_used": 0 if err is None else err.used,
        "wall_s": wall,
        "cpu_s": cpu,
        "scans": summary["scans"],
        "updates": summary["updates"],
        "resamplings": summary["resamplings"],
        "duration_s": summary["duration_s"],
    }


def main() -> None:
    """Run the logs over the seeds, print the rows and the spread, write the results."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--logs", default="intel,aces,mit-csail", help="comma-separated: " + ", ".join(LOGS)
    )
    ap.add_argument("--seeds", default="0,1,2,3", help="comma-separated seeds")
    ap.add_argument("--pf", default="{}", help="PFConfig overrides, JSON (default: none)")
    ap.add_argument("--threads", type=int, default=1, help="numba threads (default 1)")
    args = ap.parse_args()
    os.environ["NUMBA_NUM_THREADS"] = str(args.threads)  # before numba is imported
    over = json.loads(args.pf)
    logs = [s for s in args.logs.split(",") if s]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    unknown = [n for n in logs if n not in LOGS]
    if unknown:
        raise SystemExit(f"slam2d_real: --logs: unknown log {unknown[0]!r}")
    missing = [n for n in logs if not LOGS[n].exists()]
    if missing:
        raise SystemExit(f"slam2d_real: {LOGS[missing[0]]}: not found")
    rows = []
    print(f"{'log':6} {'seed':>4} {'trans m':>16} {'rot deg':>8} {'wall s':>7} {'cpu s':>7}")
    for name in logs:
        for seed in seeds:
            r = run_one(name, seed, over)
            rows.append(r)
            score = (
                f"{r['trans_mean_m']:7.3f} +- {r['trans_std_m']:5.3f} {r['rot_mean_deg']:8.2f}"
                if r["trans_mean_m"] is not None
                else f"{'(relations held back)':>25}"
            )
            print(f"{name:6} {seed:>4} {score} {r['wall_s']:7.1f} {r['cpu_s']:7.1f}", flush=True)
    spread = {}
    for name in logs:
        x_real = [r["duration_s"] / r["cpu_s"] for r in rows if r["log"] == name]
        means = [r["trans_mean_m"] for r in rows if r["log"] == name and r["trans_mean_m"]]
        if not means:
            print(f"{name}: {min(x_real):.1f}x real time (CPU) at worst; no relations here")
            spread[name] = {"worst_x_real_time_cpu": min(x_real)}
            continue
        spread[name] = {
            "worst_x_real_time_cpu": min(x_real),
            "median_trans_mean_m": statistics.median(means),
            "worst_trans_mean_m": max(means),
            "best_trans_mean_m": min(means),
            "gmapping_published_m": GMAPPING.get(name),
        }
        g = GMAPPING.get(name)
        print(
            f"{name}: trans mean over {len(means)} seeds median {statistics.median(means):.3f} m, "
            f"worst {max(means):.3f}, best {min(means):.3f}; {min(x_real):.1f}x real time (CPU)"
            + (f"; published gmapping {g[0]:.3f} +- {g[1]:.3f}" if g else "")
        )
    name = "slam2d_real_variant" if over else "slam2d_real"
    path = write_results(
        name,
        {
            "command": bench_command("slam2d_real"),
            "pf_overrides": over,
            "threads": args.threads,
            "rows": rows,
            "spread": spread,
        },
    )
    print(f"results: {path}")


if __name__ == "__main__":
    main()
