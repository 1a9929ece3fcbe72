"""Soak: long `mine` missions processed end to end; time per stage, peak memory, and their growth.

For each mission length (default 15, 30, 60 and 120 minutes) the mine survey route is driven
over and over (``muqi simulate --world mine --laps 30 --duration D``: the route is repeated,
the mission ends at D seconds), then ``muqi process`` runs in a fresh process, reconstruction
included. Figures per run: wall time of each stage (from its ``metrics.json``), the peak resident
memory of the whole ``muqi process`` (the kernel's ``ru_maxrss`` of that child, read with
``os.wait4``) and the peak after each stage (``metrics.json`` ``peak_memory_mb``: the process's
peak so far, so the stage where it rises is the stage that set it), and the sweep ATE of the
optimised graph against the simulator's ground truth. Ratios are against the shortest run:
``time_ratio / length_ratio`` near 1 is linear growth; the peak-memory ratio shows how much of
the memory grows with mission length.

``--profile BAG`` instead runs the back end and reconstruction in this process with a thread
sampling the resident memory (``/proc/self/statm``, every 20 ms) and prints each stage's own
peak and its rise over the memory at the stage's start (how the per-stage memory was found).

Bags are kept in ``--bags`` (default ``/tmp/muqi-soak``) and reused when present (simulation is
deterministic: the same command and seed give the same bag). Results: ``bench/results/soak.json``
(rewritten after every run, so a stopped soak keeps what it measured).

    nice -n 10 .venv/bin/python -m bench.soak [--minutes 15,30,60,120] [--bags DIR]
    .venv/bin/python -m bench.soak --profile /tmp/muqi-soak/mine-900
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from bench.common import (
    RESULTS,
    ROOT,
    bench_command,
    import_checkout,
    repo_path,
    run_muqi,
    write_results,
)


def simulate(bags: Path, minutes: float, seed: int, laps: int) -> tuple[Path, dict]:
    """The bag of a ``minutes``-long mine mission (simulated unless already in ``bags``)."""
    duration = round(minutes * 60)
    bag = bags / f"mine-{duration}"
    summary_file = bags / f"mine-{duration}.summary.json"
    args = [
        "simulate",
        "--world",
        "mine",
        "--laps",
        str(laps),
        "--duration",
        str(duration),
        "--seed",
        str(seed),
        "-o",
        str(bag),
        "--force",
        "--json",
    ]
    if (
        bag.exists()
    ):  # simulated before by the same command (a summary is kept when this script simulated it)
        summary = json.loads(summary_file.read_text()) if summary_file.exists() else {}
    else:
        out, wall = run_muqi(args)
        summary = json.loads(out)
        summary["simulate_wall_s"] = wall
        summary_file.write_text(json.dumps(summary, indent=2))
    summary["command"] = "muqi " + " ".join(args)
    return bag, summary


def process(bag: Path, run: Path, log: Path) -> dict:
    """``muqi process BAG`` (with reconstruction) in a fresh process: its metrics, wall time and peak RSS."""
    t0 = time.perf_counter()
    with open(log, "w") as err:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cli.main",
                "process",
                str(bag),
                "-o",
                str(run),
                "--force",
                "--json",
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(
            f"muqi process {bag} failed ({os.waitstatus_to_exitcode(status)}): "
            f"{log.read_text()[-2000:]}"
        )
    m = json.loads((run / "metrics.json").read_text())
    return {
        "metrics": m,
        "wall_s": wall,
        "peak_rss_mb": usage.ru_maxrss / 1024.0,
        "cpu_s": usage.ru_utime + usage.ru_stime,
    }


def row_of(minutes: float, summary: dict, res: dict) -> dict:
    m = res["metrics"]
    acc = m.get("accuracy", {})
    ate = acc.get("sweep_ate_optimized", {}).get("rmse") if isinstance(acc, dict) else None
    return {
        "minutes": minutes,
        "mission_s": m["duration_s"],
        "distance_m": summary.get("distance_m"),
        "odometry_path_m": m.get("path_length_m"),
        "simulate_command": summary["command"],
        "bag_mb": summary.get("bag_bytes", 0) / 1e6,
        "scans": m.get("scans"),
        "sweeps": m.get("sweeps"),
        "loops_accepted": m.get("loops_accepted"),
        "loop_candidates": m.get("loop_candidates"),
        "loops_false": acc.get("loops_false") if isinstance(acc, dict) else None,
        "sweep_ate_optimized_m": ate,
        "recon_points": m.get("recon", {}).get("points"),
        "timings_s": m["timings_s"],
        "process_wall_s": res["wall_s"],
        "process_cpu_s": res["cpu_s"],
        "peak_rss_mb": res["peak_rss_mb"],
        "peak_memory_mb_after_stage": m["peak_memory_mb"],
    }


def ratios(rows: list[dict]) -> list[dict]:
    """Each run against the shortest and against the next shorter one: length, time per stage,
    wall and CPU time, peak memory."""
    if not rows:
        return []
    rows = sorted(rows, key=lambda r: r["mission_s"])
    return [_ratio(r, rows[0]) for r in rows] + [_ratio(b, a) for a, b in zip(rows[1:-1], rows[2:])]


def _ratio(r: dict, base: dict) -> dict:
    length = r["mission_s"] / base["mission_s"]
    stages = {
        k: (v / base["timings_s"][k] if base["timings_s"].get(k) else None)
        for k, v in r["timings_s"].items()
    }
    return {
        "minutes": r["minutes"],
        "against_minutes": base["minutes"],
        "length_ratio": length,
        "stage_time_ratio": stages,
        "wall_ratio": r["process_wall_s"] / base["process_wall_s"],
        "wall_ratio_per_length": r["process_wall_s"] / base["process_wall_s"] / length,
        "cpu_ratio": r["process_cpu_s"] / base["process_cpu_s"],
        "cpu_ratio_per_length": r["process_cpu_s"] / base["process_cpu_s"] / length,
        "peak_rss_ratio": r["peak_rss_mb"] / base["peak_rss_mb"],
    }


def print_row(r: dict) -> None:
    stages = ", ".join(f"{k} {v:.0f} s" for k, v in r["timings_s"].items())
    ate = r["sweep_ate_optimized_m"]
    print(
        f"{r['minutes']:5g} min ({r['mission_s']:.0f} s, {r['odometry_path_m']:.0f} m, {r['sweeps']} sweeps): "
        f"wall {r['process_wall_s']:.0f} s; peak RSS {r['peak_rss_mb']:.0f} MB; "
        f"ATE {'n/a' if ate is None else f'{ate * 100:.2f} cm'}; loops {r['loops_accepted']}/{r['loop_candidates']} "
        f"(false {r['loops_false']}); {stages}",
        flush=True,
    )


# --- profile mode -----------------------------------------------------------------------------


class RssSampler:
    """Samples this process's resident memory every ``period`` s; per-label peaks and start values."""

    def __init__(self, period: float = 0.02) -> None:
        self.period = period
        self.label = "start"
        self.peaks: dict[str, float] = {}
        self.starts: dict[str, float] = {}
        self._stop = threading.Event()
        self._page = os.sysconf("SC_PAGE_SIZE")
        self._thread = threading.Thread(target=self._run, daemon=True)

    def rss_mb(self) -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * self._page / 2**20

    def set(self, label: str) -> None:
        if label != self.label:
            self.label = label
            self.starts.setdefault(label, self.rss_mb())

    def _run(self) -> None:
        while not self._stop.is_set():
            v = self.rss_mb()
            if v > self.peaks.get(self.label, 0.0):
                self.peaks[self.label] = v
            time.sleep(self.period)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def profile(bag: Path, code: Path) -> dict:
    import_checkout(code)  # the muqi_graph profiled is ``code``'s (another checkout)
    from muqi_graph.backend.pipeline import optimized_odometry, process_mission
    from muqi_graph.config import MuqiConfig
    from muqi_graph.recon.pipeline import reconstruct_scans

    cfg = MuqiConfig()
    with RssSampler() as s:
        s.set("ingest")
        t0 = time.perf_counter()
        result = process_mission(str(bag), cfg, progress=lambda stage, d, n: s.set(stage))
        m = result.mission
        s.set("recon")
        recon = reconstruct_scans(
            m.scans,
            optimized_odometry(result),
            m.tilt_t if len(m.tilt_t) else None,
            m.tilt if len(m.tilt) else None,
            result.T_base_motor,
            result.laser_offset,
            cfg.recon,
            progress=lambda stage, d, n: s.set("recon-" + stage),
        )
        s.set("end")
        wall = time.perf_counter() - t0
    out = {
        "bag": repo_path(bag),
        "wall_s": wall,
        "timings_s": result.timings,
        "recon_timings_s": recon.timings,
        "scans": int(len(m.scans.t)),
        "sweeps": len(result.sweeps),
        "stages": {
            k: {"start_mb": s.starts.get(k), "peak_mb": v, "rise_mb": v - s.starts.get(k, v)}
            for k, v in s.peaks.items()
        },
    }
    src = getattr(result.sweeps[0], "_source", None) if result.sweeps else None
    if src is not None:
        out["sweeps_placed"] = src.placed
    for k, v in out["stages"].items():
        print(
            f"{k:16s} start {v['start_mb'] or 0:7.0f} MB  peak {v['peak_mb']:7.0f} MB  rise {v['rise_mb']:+7.0f} MB"
        )
    print(
        f"wall {wall:.0f} s; {out['scans']} scans, {out['sweeps']} sweeps"
        + (f", {out['sweeps_placed']} sweep placements" if "sweeps_placed" in out else "")
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--minutes", default="15,30,60,120", help="comma-separated mission lengths, minutes"
    )
    ap.add_argument(
        "--bags",
        type=Path,
        default=Path("/tmp/muqi-soak"),
        help="bags and run folders (kept, reused)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--laps",
        type=int,
        default=30,
        help="route repetitions (enough to last the longest mission)",
    )
    ap.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="BAG",
        help="per-stage memory profile of one bag",
    )
    ap.add_argument(
        "--code",
        type=Path,
        default=ROOT,
        help="with --profile: the checkout whose muqi_graph is profiled",
    )
    ap.add_argument("--jobs", type=int, default=1, help="process this many missions at once")
    ap.add_argument(
        "--merge",
        action="store_true",
        help="keep the runs of other lengths already in the results file",
    )
    ap.add_argument("--name", default="soak", help="results file name (bench/results/NAME.json)")
    args = ap.parse_args()
    if args.profile is not None:
        fig = profile(args.profile, args.code)
        print(
            f"wrote {write_results(args.name, {'profile': fig, 'command': bench_command('soak')})}"
        )
        return
    args.bags.mkdir(parents=True, exist_ok=True)
    command = bench_command("soak")
    results = RESULTS / f"{args.name}.json"
    rows: list[dict] = []
    lock = threading.Lock()

    def save() -> None:
        """Write the runs so far; with --merge, keep the other lengths' runs found in the file then."""
        runs, commands = list(rows), [command]
        if args.merge and results.exists():
            old = json.loads(results.read_text())["figures"]
            mine = {r["minutes"] for r in rows}
            runs += [r for r in old.get("runs", []) if r["minutes"] not in mine]
            commands = [c for c in old.get("commands", []) if c != command] + commands
        runs.sort(key=lambda r: r["mission_s"])
        write_results(
            args.name,
            {
                "commands": commands,
                "note": "timings on a shared, loaded 2-core machine; with --jobs > 1 or several "
                "commands at once the runs shared it with each other too (compare process_cpu_s)",
                "runs": runs,
                "ratios": ratios(runs),
            },
        )

    def one(minutes: float) -> None:
        bag, summary = simulate(args.bags, minutes, args.seed, args.laps)
        run = args.bags / f"run-{bag.name}"
        res = process(bag, run, args.bags / f"process-{bag.name}.log")
        row = row_of(minutes, summary, res)
        with lock:
            rows.append(row)
            print_row(row)
            save()

    lengths = [float(x) for x in args.minutes.split(",")]
    if args.jobs > 1:
        from concurrent.futures import ThreadPoolExecutor

        for minutes in lengths:  # simulate first, one at a time
            simulate(args.bags, minutes, args.seed, args.laps)
        with ThreadPoolExecutor(args.jobs) as pool:
            list(pool.map(one, lengths))
    else:
        for minutes in lengths:
            one(minutes)
    if args.merge and results.exists():
        rows = json.loads(results.read_text())["figures"]["runs"]
    for q in ratios(rows):
        print(
            f"{q['minutes']:5g} min / {q['against_minutes']:g} min: length x{q['length_ratio']:.2f}, "
            f"wall x{q['wall_ratio']:.2f} ({q['wall_ratio_per_length']:.2f} per length), "
            f"CPU x{q['cpu_ratio']:.2f} ({q['cpu_ratio_per_length']:.2f} per length), "
            f"peak RSS x{q['peak_rss_ratio']:.2f}"
        )
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
