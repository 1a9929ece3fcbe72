"""`muqi batch` against `muqi process` one by one, on the four built-in worlds.

Simulates each built-in world (`muqi world list`) for ``--duration`` s with ``--seed``, processes
the four bags one after the other with `muqi process` (a fresh process each, as a user would), then
all at once with `muqi batch --workers N`, and compares: the batch's wall time, the sum of the
sequential wall times, their ratio (the speed-up), and whether every batch run folder is identical
to its sequential one (cli.batch_cmd.run_fingerprint: all files byte for byte, the JSON files
without their timing and memory figures). Writes bench/results/batch.json.

    nice .venv/bin/python -m bench.batch [--duration 30] [--seed 0] [--workers 2] [--no-recon]
        [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, bench_command, run_muqi, write_results
from cli.batch_cmd import SUMMARY_NAME, run_fingerprint

# `muqi batch` through cli.main's error handling; run with -c, so that the workers Dask spawns have
# no main module to import again
_BATCH = "import sys; from cli.main import main; main(sys.argv[1:])"


def _run_batch(args: list[str]) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _BATCH, "batch", *args], capture_output=True, text=True, cwd=ROOT
    )
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"muqi batch failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return proc.returncode, proc.stdout, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="Mission length per world, s.")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-recon", action="store_true", help="Trajectories only.")
    ap.add_argument(
        "--keep", type=Path, default=None, help="Work folder to keep (default: a temp)."
    )
    args = ap.parse_args()

    from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES

    work = args.keep or Path(tempfile.mkdtemp(prefix="muqi-bench-batch-"))
    work.mkdir(parents=True, exist_ok=True)
    recon = [] if not args.no_recon else ["--no-recon"]
    try:
        bags = []
        for name in BUILTIN_WORLD_NAMES:
            bag = work / "bags" / name
            cmd = ["simulate", "--world", name, "--duration", str(args.duration)]
            run_muqi([*cmd, "--seed", str(args.seed), "-o", str(bag), "--force"])
            bags.append(bag)
        load_before = os.getloadavg()
        seq_wall: dict[str, float] = {}
        for bag in bags:
            out = work / "seq" / bag.name
            _, seq_wall[bag.name] = run_muqi(
                ["process", str(bag), "-o", str(out), "--force", *recon]
            )
            print(f"sequential {bag.name}: {seq_wall[bag.name]:.1f} s")
        runs = work / "batch"
        code, stdout, batch_wall = _run_batch(
            [*map(str, bags), "-o", str(runs), "--workers", str(args.workers), "--force", *recon]
        )
        print(stdout, end="")
        load_after = os.getloadavg()
        with (runs / SUMMARY_NAME).open() as f:
            rows = {Path(r["bag"]).name: r for r in csv.DictReader(f)}
        missions = []
        for bag in bags:
            r = rows[bag.name]
            same = r["status"] == "ok" and run_fingerprint(runs / bag.name) == run_fingerprint(
                work / "seq" / bag.name
            )
            missions.append(
                {
                    "world": bag.name,
                    "status": r["status"],
                    "error": r["error"],
                    "sequential_wall_s": seq_wall[bag.name],
                    "batch_mission_wall_s": float(r["wall_s"]),
                    "scans": r["scans"],
                    "points": r["points"],
                    "triangles": r["triangles"],
                    "identical_to_sequential": same,
                }
            )
        seq_sum = sum(seq_wall.values())
        figures = {
            "command": bench_command("batch"),
            "duration_s": args.duration,
            "seed": args.seed,
            "workers": args.workers,
            "recon": not args.no_recon,
            "batch_exit_code": code,
            "batch_wall_s": batch_wall,
            "sequential_wall_s_sum": seq_sum,
            "speedup": seq_sum / batch_wall,
            "batch_missions_wall_s_sum": sum(m["batch_mission_wall_s"] for m in missions),
            "all_identical": all(m["identical_to_sequential"] for m in missions),
            "load_average_1min": [load_before[0], load_after[0]],
            "cpu_count": os.cpu_count(),
            "missions": missions,
        }
        path = write_results("batch", figures)
        print(
            f"batch {batch_wall:.1f} s wall ({args.workers} workers) vs {seq_sum:.1f} s sequential "
            f"-> {figures['speedup']:.2f} x; run folders identical: {figures['all_identical']} "
            f"-> {path}"
        )
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
