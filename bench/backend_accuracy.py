"""Back-end accuracy and speed on simulated missions (default configuration and noise).

For each mission: simulate (`muqi simulate`), then `muqi process` in a fresh process, and read the
run's metrics.json. Reports the sweep-pose ATE RMSE (after a rigid fit, like `evo_ape -a`) of wheel
odometry alone, KISS-ICP alone and the optimised graph, the per-scan trajectory ATE (also as % of
the path length), loop closures (accepted, true/false against ground truth), each stage's time
and the peak memory of the back-end process (its own peak RSS, in metrics.json). With --scaling it also runs 5-, 10- and 20-minute
basement missions and reports time and memory ratios.

    .venv/bin/python -m bench.backend_accuracy [--missions basement mine] [--scaling]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from bench.common import RESULTS, git_revision, run_muqi, write_results

MISSIONS = {
    # name: (world, laps, duration s)
    "basement": ("basement", 2, 300.0),
    "mine": ("mine", 1, 900.0),
    "basement-10min": ("basement", 4, 600.0),
    "basement-20min": ("basement", 7, 1200.0),
}


def one(name: str, tmp: Path) -> dict:
    world, laps, duration = MISSIONS[name]
    bag = tmp / f"{name}-bag"
    out, _ = run_muqi(
        [
            "simulate",
            "--world",
            world,
            "--laps",
            str(laps),
            "--duration",
            str(duration),
            "-o",
            str(bag),
            "--json",
        ]
    )
    sim = json.loads(out)
    out, wall = run_muqi(["process", str(bag), "-o", str(tmp / f"{name}-run"), "--json"])
    m = json.loads(out)
    acc = m["accuracy"]
    row = {
        "mission": name,
        "world": world,
        "sim_s": sim["duration_s"],
        "path_m": acc["ground_truth_path_length_m"],
        "sweeps": m["sweeps"],
        "ate_wheel_m": acc["sweep_ate_wheel_odometry"]["rmse"],
        "ate_kiss_m": acc["sweep_ate_kiss_icp"]["rmse"],
        "ate_optimized_m": acc["sweep_ate_optimized"]["rmse"],
        "scan_ate_m": acc["scan_ate_optimized"]["rmse"],
        "scan_ate_percent_path": acc["scan_ate_percent_of_path"],
        "loop_candidates": m["loop_candidates"],
        "loops_accepted": m["loops_accepted"],
        "loops_true": acc["loops_true"],
        "loops_false": acc["loops_false"],
        "timings_s": m["timings_s"],
        "backend_process_s": wall,
        "peak_memory_mb": max(m["peak_memory_mb"].values()),
        "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "revision": git_revision(),
    }
    print(
        f"{name:15s} {row['path_m']:6.1f} m  sweeps {row['sweeps']:3d}  ATE wheel {row['ate_wheel_m'] * 100:6.1f} cm  "
        f"KISS {row['ate_kiss_m'] * 100:6.1f} cm  graph {row['ate_optimized_m'] * 100:6.2f} cm  "
        f"per-scan {row['scan_ate_m'] * 100:6.2f} cm ({row['scan_ate_percent_path']:.3f} % of path)  "
        f"loops {row['loops_accepted']}/{row['loop_candidates']} (false {row['loops_false']})  "
        f"back end {wall:.1f} s, {row['peak_memory_mb']:.0f} MB",
        flush=True,
    )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", nargs="*", default=["basement", "mine"], choices=sorted(MISSIONS))
    ap.add_argument(
        "--scaling", action="store_true", help="also 10- and 20-minute basement missions"
    )
    args = ap.parse_args()
    names = list(args.missions)
    if args.scaling:
        names += [n for n in ("basement", "basement-10min", "basement-20min") if n not in names]
    tmp = Path(tempfile.mkdtemp(prefix="muqi-backend-"))
    rows = []
    try:
        for n in names:
            rows.append(one(n, tmp))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    by = {r["mission"]: r for r in rows}  # this run only: ratios never mix runs
    old = RESULTS / "backend_accuracy.json"
    if (
        old.exists()
    ):  # keep the missions not rerun this time (each row says when and at which revision it ran)
        rerun = {r["mission"] for r in rows}
        rows = [
            r
            for r in json.loads(old.read_text()).get("figures", {}).get("missions", [])
            if r["mission"] not in rerun and "revision" in r
        ] + rows
    figures: dict = {"missions": rows}
    if all(k in by for k in ("basement", "basement-10min", "basement-20min")):
        base = by["basement"]["backend_process_s"]
        figures["scaling_time_ratio"] = {
            k: by[k]["backend_process_s"] / base for k in ("basement-10min", "basement-20min")
        }
        print(
            "scaling (back-end wall time vs 5 min): "
            + ", ".join(f"{k} {v:.2f}x" for k, v in figures["scaling_time_ratio"].items())
        )
    path = write_results("backend_accuracy", figures)
    print(f"-> {path}")


if __name__ == "__main__":
    main()
