"""Sensor and robot faults: a mission per fault, processed by `muqi process --no-recon`; prints
what the run marked as degraded (metrics.json ``health``), the loop closures (true / false against
the ground truth) and the trajectory error, next to the fault-free mission; and what the online
side did (the mission summary's safety stops and recoveries, frontend/monitor.py).

    .venv/bin/python -m bench.faults [--world basement] [--duration 60]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, write_results

FAULTS = {
    "none": {},
    "lidar silent 2 s": {"lidar_silent": [[15.0, 2.0]]},
    "tilt stuck 3 s": {"tilt_stuck": [[15.0, 3.0]]},
    "tilt slipping (half the steps for 3 s)": {"tilt_slip": [[15.0, 3.0, 0.5]]},
    "tilt slipping, no re-reference at the home switch": {"tilt_slip": [[15.0, 3.0, 0.5]]},
    "wheel-slip burst (0.5 both wheels, 3 s)": {"wheel_slip": [[15.0, 3.0, 0.5, 0.5]]},
    "kidnap (0.5 m, 0.2 m, 10 deg)": {"kidnap": [[16.0, 0.5, 0.2, 10.0]]},
}


def muqi(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cli.main", *args], cwd=ROOT, capture_output=True, text=True
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="basement")
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="muqi-faults-"))
    figures: dict = {"world": args.world, "duration_s": args.duration, "faults": {}}
    try:
        for name, faults in FAULTS.items():
            cfg = tmp / "cfg.yaml"
            extra = {"tilt": {"rereference_at_home": False}} if "no re-reference" in name else {}
            cfg.write_text(
                json.dumps({"sim": {"duration_s": args.duration}, "faults": faults, **extra})
            )
            bag, run = tmp / "bag", tmp / "run"
            shutil.rmtree(bag, ignore_errors=True)
            shutil.rmtree(run, ignore_errors=True)
            t0 = time.perf_counter()
            sim = muqi(
                "--config", str(cfg), "simulate", "--world", args.world, "-o", str(bag), "--json"
            )
            proc = muqi(
                "--config", str(cfg), "process", str(bag), "-o", str(run), "--no-recon", "--json"
            )
            wall = time.perf_counter() - t0
            if sim.returncode or proc.returncode:
                print(
                    f"{name}: FAILED (simulate {sim.returncode}, process {proc.returncode}): "
                    f"{(sim.stderr + proc.stderr).strip().splitlines()[-1:]}"
                )
                figures["faults"][name] = {
                    "completed": False,
                    "error": (sim.stderr + proc.stderr)[-400:],
                }
                continue
            summary = json.loads(sim.stdout)  # the online side's reaction (frontend/monitor.py)
            m = json.loads((run / "metrics.json").read_text())
            acc = m["accuracy"]
            segs = m["health"]["segments"]
            figures["faults"][name] = {
                "completed": True,
                "injected": faults,
                "degraded_segments": segs,
                "loop_candidates": m["loop_candidates"],
                "loops_accepted": m["loops_accepted"],
                "loops_true": acc["loops_true"],
                "loops_false": acc["loops_false"],
                "sweep_ate_wheel_m": acc["sweep_ate_wheel_odometry"]["rmse"],
                "sweep_ate_kiss_m": acc["sweep_ate_kiss_icp"]["rmse"],
                "sweep_ate_optimized_m": acc["sweep_ate_optimized"]["rmse"],
                "wall_s": round(wall, 1),
                "online_safety_stops": summary.get("safety_stops", {}),
                "online_recoveries": summary.get("recoveries", {}),
                "route_completed": summary.get("route_completed"),
                "collisions": summary.get("collisions"),
            }
            f = figures["faults"][name]
            print(
                f"{name}: completed; loops {f['loops_accepted']} accepted of {f['loop_candidates']} "
                f"(true {f['loops_true']}, false {f['loops_false']}); sweep ATE wheel {100 * f['sweep_ate_wheel_m']:.1f} cm, "
                f"KISS-ICP {100 * f['sweep_ate_kiss_m']:.1f} cm, optimised {100 * f['sweep_ate_optimized_m']:.1f} cm; "
                f"online: stops {f['online_safety_stops'] or 'none'}, recoveries {f['online_recoveries'] or 'none'}, "
                f"collisions {f['collisions']}"
            )
            for s in segs:
                print(f"    {s['kind']:22s} {s['t0']:7.2f} - {s['t1']:7.2f} s  {s['detail']}")
            if not segs:
                print("    (no degraded segment marked)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"wrote {write_results(f'faults-{args.world}', figures)}")


if __name__ == "__main__":
    main()
