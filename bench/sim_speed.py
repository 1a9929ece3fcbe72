"""Simulator speed: a 5-minute basement survey mission (default config), several repetitions.

Prints the real-time factor (simulated s per wall s), bag size and peak memory, and writes
bench/results/sim_speed.json. Each repetition runs in a fresh process (`muqi simulate`), so the
wall time includes start-up, world generation and bag writing, as a user sees it.

    .venv/bin/python -m bench.sim_speed [--repeats 3] [--duration 300] [--world basement]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, peak_rss_mb, write_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--world", default="basement")
    ap.add_argument(
        "--laps", type=int, default=2, help="route laps (the basement route alone takes ~3 min)"
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="muqi-bench-"))
    runs = []
    try:
        for i in range(args.repeats):
            out = tmp / f"mission{i}"
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            proc = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "cli.main",
                    "simulate",
                    "--world",
                    args.world,
                    "--duration",
                    str(args.duration),
                    "--laps",
                    str(args.laps),
                    "-o",
                    str(out),
                    "--json",
                ],
                capture_output=True,
                text=True,
                check=True,
                cwd=ROOT,
            )
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            s = json.loads(proc.stdout)
            runs.append(
                {
                    "process_wall_s": wall,
                    # user + system CPU time of the process: steadier than wall time on a
                    # machine that others load
                    "process_cpu_s": cpu,
                    "loop_wall_s": s["wall_time_s"],
                    "sim_s": s["duration_s"],
                    "bag_mb": s["bag_bytes"] / 1e6,
                    "distance_m": s["distance_m"],
                    "collisions": s["collisions"],
                    "odom_drift_m": s["final_odom_error_m"],
                }
            )
            print(
                f"run {i}: {s['duration_s']:.0f} sim s in {wall:.2f} s wall (process) -> "
                f"{s['duration_s'] / wall:.1f} x real time ({s['duration_s'] / cpu:.1f} x per CPU s); "
                f"mission loop alone {s['realtime_factor']:.1f} x; "
                f"bag {s['bag_bytes'] / 1e6:.2f} MB; {s['distance_m']:.1f} m; collisions {s['collisions']}"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rtf = [r["sim_s"] / r["process_wall_s"] for r in runs]
    figures = {
        "world": args.world,
        "duration_s": args.duration,
        "laps": args.laps,
        "runs": runs,
        "realtime_factor_process_median": statistics.median(rtf),
        "realtime_factor_process_min": min(rtf),
        "realtime_factor_process_cpu_median": statistics.median(
            r["sim_s"] / r["process_cpu_s"] for r in runs
        ),
        "realtime_factor_loop_median": statistics.median(
            r["sim_s"] / r["loop_wall_s"] for r in runs
        ),
        "bag_mb": runs[0]["bag_mb"],
        "bag_mb_per_min": runs[0]["bag_mb"] / (runs[0]["sim_s"] / 60.0),
        "peak_rss_mb_children": peak_rss_mb(children=True),
    }
    path = write_results(f"sim_speed-{args.world}", figures)
    print(
        f"median {figures['realtime_factor_process_median']:.1f} x real time (whole process; "
        f"{figures['realtime_factor_process_cpu_median']:.1f} x per CPU s), "
        f"{figures['realtime_factor_loop_median']:.1f} x (mission loop); bag {figures['bag_mb']:.2f} MB "
        f"({figures['bag_mb_per_min']:.2f} MB/min); peak RSS {figures['peak_rss_mb_children']:.0f} MB -> {path}"
    )


if __name__ == "__main__":
    main()
