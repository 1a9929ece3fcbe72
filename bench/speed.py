"""Issue 23's acceptance bench: the offline pipeline's and the simulator's speed against the mission.

Every figure comes from fresh ``muqi`` processes started by this bench in one sitting (so ratios
are measured on the same machine at the same time), each timed whole (start-up, imports, bag
reading and writing included) with its CPU seconds and peak resident memory from ``os.wait4``:

* **demo**: ``muqi process`` of the demo's mission (``muqi demo``: one survey lap of the basement,
  ``muqi simulate --duration 1800 --seed 0``, which ends with the lap after about 498 s), as a
  multiple of the mission's duration (target at least 25 x);
* **bare**: the same sweeps (built from the bag with the default configuration, every sweep
  placed before the clock starts) through KISS-ICP alone, ``KissICP.register_frame`` with our
  ``kiss_config`` and the wheel-odometry prior in ``last_delta``, one process, nothing else; the
  demo's whole ``muqi process`` as a multiple of it (target at most 1.5 x);
* **mine**: ``muqi process`` of the mine's survey route (``muqi simulate --world mine --duration
  2400 --seed 0``; ``--quick``: 300 s) as a multiple of the mission, and its peak memory (targets
  at least 15 x, under 2000 MB);
* **doubling**: basement missions of 5, 10 and 20 minutes (``--laps 10``; ``--quick``: 75, 150,
  300 s): time and peak of ``muqi process`` per doubling (target at most 2.1 x each);
* **simulate**: ``muqi simulate`` of a 300 s basement mission as a whole process, real-time factor
  (target at least 100 x; the doubling's 300 s bag is this one, simulated once);
* **explore**: ``muqi explore`` of the basement (seed 0) as a whole process, simulated seconds per
  wall second (target at least 30 x).

Numba's compiled kernels are kept in a cache folder of this bench run (``NUMBA_CACHE_DIR``), filled
first by processing a 60 s basement mission (its time is reported as the cold-cache run), so the
figures are those of a warm installation and do not depend on other edits of the checkout during
the run. On a shared machine wall times depend on the load (recorded before and after every
command); CPU seconds are steadier, and the ratios are given for both.

    nice -n 10 .venv/bin/python -m bench.speed [--quick] [--only demo,bare,mine,doubling,simulate,explore]
        [--work DIR] [--keep] [--name NAME]

Results: ``bench/results/speed.json`` (``--quick``: ``speed-quick.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import ROOT, bench_command, write_results

PARTS = ("demo", "bare", "mine", "doubling", "simulate", "explore")

TARGETS = {
    "demo_x_mission": (">=", 25.0),
    "mine_x_mission": (">=", 15.0),
    "mine_peak_mb": ("<", 2000.0),
    "process_over_bare_kiss": ("<=", 1.5),
    "doubling_time_ratio_max": ("<=", 2.1),
    "doubling_peak_ratio_max": ("<=", 2.1),
    "simulate_x_real_time": (">=", 100.0),
    "explore_x_real_time": (">=", 30.0),
}
"""Issue 23's acceptance figures: (comparison, bound)."""

DEMO_DURATION_S = 1800.0
"""``muqi demo``'s bound on its one-lap mission (cli/main.py ``DEMO_LAP_BOUND_S``)."""


class Bench:
    """Runs ``muqi`` commands in fresh processes under one numba cache; logs and records them."""

    def __init__(self, work: Path) -> None:
        self.work = work
        self.logs = work / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, NUMBA_CACHE_DIR=str(work / "numba-cache"))
        self.n = 0
        self.commands: list[dict[str, Any]] = []

    def run(self, args: list[str], label: str) -> dict[str, Any]:
        """``python -m ARGS...`` from the repository root: wall s, CPU s (user + system), peak RSS
        MB of the process, its stdout, and the 1-minute load before and after. A failure ends the
        bench with the command and the tail of its stderr."""
        self.n += 1
        log = self.logs / f"{self.n:02d}-{label}"
        shown = " ".join(args).replace(str(self.work), "WORK")
        print(f"  [{time.strftime('%H:%M:%S')}] {shown}", flush=True)
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        with open(log.with_suffix(".out"), "w") as out, open(log.with_suffix(".err"), "w") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", *args], cwd=ROOT, env=self.env, stdout=out, stderr=err
            )
            _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        code = os.waitstatus_to_exitcode(status)
        row = {
            "command": shown,
            "rc": code,
            "wall_s": wall,
            "cpu_s": usage.ru_utime + usage.ru_stime,
            "peak_rss_mb": usage.ru_maxrss / 1024.0,
            "load_1min": [load0, os.getloadavg()[0]],
        }
        self.commands.append(row)
        print(
            f"             {wall:7.1f} s wall, {row['cpu_s']:7.1f} s CPU, peak "
            f"{row['peak_rss_mb']:6.0f} MB, load {load0:.1f} -> {row['load_1min'][1]:.1f}",
            flush=True,
        )
        if code != 0:
            tail = log.with_suffix(".err").read_text()[-2000:]
            raise SystemExit(f"{shown} failed ({code}): {tail}")
        return {**row, "stdout": log.with_suffix(".out").read_text()}

    def muqi(self, args: list[str], label: str) -> dict[str, Any]:
        return self.run(["cli.main", *args], label)

    def simulate(self, name: str, args: list[str]) -> tuple[Path, dict[str, Any]]:
        """``muqi simulate ARGS -o WORK/bags/NAME --json``: the bag and the timed run with the
        mission's summary under ``summary``."""
        bag = self.work / "bags" / name
        r = self.muqi(["simulate", *args, "-o", str(bag), "--force", "--json"], f"sim-{name}")
        r["summary"] = json.loads(r.pop("stdout"))
        return bag, r

    def process(self, bag: Path, name: str) -> dict[str, Any]:
        """``muqi process BAG`` (with reconstruction): the timed run, its metrics' stage timings and
        per-stage peaks, and the mission's duration."""
        run = self.work / "runs" / name
        r = self.muqi(["process", str(bag), "-o", str(run), "--force", "--json"], f"proc-{name}")
        r.pop("stdout")
        m = json.loads((run / "metrics.json").read_text())
        r["mission_s"] = float(m["duration_s"])
        r["sweeps"] = m.get("sweeps")
        r["timings_s"] = m.get("timings_s", {})
        r["stage_peak_mb"] = m.get("peak_memory_mb", {})
        r["x_mission"] = r["mission_s"] / r["wall_s"]
        r["x_mission_cpu"] = r["mission_s"] / r["cpu_s"]
        acc = m.get("accuracy")
        if isinstance(acc, dict):
            r["sweep_ate_cm"] = {
                k[len("sweep_ate_") :]: 100.0 * v["rmse"]
                for k, v in acc.items()
                if k.startswith("sweep_ate_")
            }
        recon = run / "recon.json"
        if recon.exists():
            r["recon_timings_s"] = json.loads(recon.read_text()).get("timings_s", {})
        return r


def bare_kiss(bag: Path) -> dict[str, Any]:
    """KISS-ICP alone on the sweeps of ``bag`` (default configuration), in this process.

    The sweeps are built and every one placed (:func:`~muqi_graph.backend.odometry._prepare`:
    finite points inside the range window, base_link at t_ref, float64, m) before the clock
    starts; then each is registered with ``KissICP.register_frame`` after writing the wheel
    odometry's motion since the previous sweep into ``last_delta``, as ``run_kiss_icp`` does.
    Returns the loop's wall and CPU seconds, the sweep count and the median points per sweep.
    """
    import numpy as np
    from kiss_icp.kiss_icp import KissICP

    from muqi_graph.backend.ingest import extrinsics, read_mission
    from muqi_graph.backend.odometry import _prepare, kiss_config
    from muqi_graph.backend.sweeps import assemble_sweeps
    from muqi_graph.config import MuqiConfig
    from muqi_graph.geometry import invert

    cfg = MuqiConfig()
    mission = read_mission(str(bag), cfg.ingest, memory_budget_mb=cfg.limits.memory_budget_mb)
    T_bm, d, _ = extrinsics(mission, cfg.sweeps, cfg.ingest.base_frame)
    sweeps, _ = assemble_sweeps(mission, T_bm, d, cfg.sweeps)
    points = [_prepare(s, cfg.kiss, False)[0] for s in sweeps]
    motions = [np.eye(4)] + [
        invert(a.T_odom_ref) @ b.T_odom_ref for a, b in zip(sweeps[:-1], sweeps[1:])
    ]
    empty = np.zeros(0)
    kiss = KissICP(kiss_config(cfg.kiss, deskew=False))
    c0, t0 = time.process_time(), time.perf_counter()
    for k, pts in enumerate(points):
        if k > 0 and cfg.kiss.use_odometry_prior:
            kiss.last_delta = motions[k]
        kiss.register_frame(pts, empty)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "sweeps": len(points),
        "median_points": float(np.median([len(p) for p in points])),
        "wall_s": wall,
        "cpu_s": cpu,
        "prior": cfg.kiss.use_odometry_prior,
    }


def _verdict(value: float | None, target: tuple[str, float]) -> bool | None:
    if value is None:
        return None
    op, bound = target
    return {">=": value >= bound, "<=": value <= bound, "<": value < bound}[op]


def main() -> None:  # noqa: C901, PLR0915 - one run of every part, in order
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter mine and doubling missions")
    ap.add_argument("--only", default=",".join(PARTS), help=f"parts to run, of {','.join(PARTS)}")
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a temp)")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    ap.add_argument("--name", default=None, help="results name (default speed / speed-quick)")
    ap.add_argument("--bare-child", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.bare_child is not None:
        print(json.dumps(bare_kiss(args.bare_child)))
        return
    parts = [p for p in args.only.split(",") if p]
    if unknown := sorted(set(parts) - set(PARTS)):
        ap.error(f"unknown parts {unknown}; choose from {','.join(PARTS)}")
    mine_s = 300.0 if args.quick else 2400.0
    doubling_s = [75.0, 150.0, 300.0] if args.quick else [300.0, 600.0, 1200.0]
    work = args.work or Path(tempfile.mkdtemp(prefix="muqi-bench-speed-"))
    work.mkdir(parents=True, exist_ok=True)
    b = Bench(work)
    fig: dict[str, Any] = {
        "command": bench_command("speed"),
        "quick": args.quick,
        "parts": parts,
        "cpu_count": os.cpu_count(),
    }
    values: dict[str, float | None] = dict.fromkeys(TARGETS)
    t_start = time.perf_counter()
    try:
        print("warm-up (fills this run's numba cache):")
        wbag, _ = b.simulate("warmup", ["--duration", "60", "--seed", "0"])
        fig["cold_cache_process_60s"] = b.process(wbag, "warmup")
        if "demo" in parts or "bare" in parts:
            print("demo mission:")
            bag, sim = b.simulate("demo", ["--duration", f"{DEMO_DURATION_S:g}", "--seed", "0"])
            demo: dict[str, Any] = {"simulate": sim}
            if "demo" in parts:
                demo["process"] = p = b.process(bag, "demo")
                values["demo_x_mission"] = p["x_mission"]
            if "bare" in parts:
                r = b.run(["bench.speed", "--bare-child", str(bag)], "bare-kiss")
                demo["bare_kiss"] = bare = {**json.loads(r.pop("stdout")), "process": r}
                if "process" in demo:
                    p = demo["process"]
                    demo["process_over_bare_wall"] = p["wall_s"] / bare["wall_s"]
                    demo["process_over_bare_cpu"] = p["cpu_s"] / bare["cpu_s"]
                    demo["kiss_stage_over_bare_wall"] = p["timings_s"]["kiss-icp"] / bare["wall_s"]
                    values["process_over_bare_kiss"] = demo["process_over_bare_wall"]
            fig["demo"] = demo
        if "mine" in parts:
            print("mine survey route:")
            bag, sim = b.simulate(
                f"mine-{mine_s:g}", ["--world", "mine", "--duration", f"{mine_s:g}", "--seed", "0"]
            )
            p = b.process(bag, f"mine-{mine_s:g}")
            fig["mine"] = {"duration_arg_s": mine_s, "simulate": sim, "process": p}
            values["mine_x_mission"] = p["x_mission"]
            values["mine_peak_mb"] = p["peak_rss_mb"]
        sim300: dict[str, Any] | None = None
        if "doubling" in parts:
            print("basement doubling:")
            rows = []
            for d in doubling_s:
                bag, sim = b.simulate(
                    f"basement-{d:g}", ["--duration", f"{d:g}", "--laps", "10", "--seed", "0"]
                )
                if d == 300.0:
                    sim300 = sim
                rows.append(
                    {
                        "duration_arg_s": d,
                        "simulate": sim,
                        "process": b.process(bag, f"basement-{d:g}"),
                    }
                )
            for prev, row in zip(rows[:-1], rows[1:]):
                p0, p1 = prev["process"], row["process"]
                row["time_ratio"] = p1["wall_s"] / p0["wall_s"]
                row["cpu_ratio"] = p1["cpu_s"] / p0["cpu_s"]
                row["peak_ratio"] = p1["peak_rss_mb"] / p0["peak_rss_mb"]
            fig["doubling"] = rows
            values["doubling_time_ratio_max"] = max(r["time_ratio"] for r in rows[1:])
            values["doubling_peak_ratio_max"] = max(r["peak_ratio"] for r in rows[1:])
        if "simulate" in parts:
            if sim300 is None:
                print("simulate, 300 s basement:")
                _, sim300 = b.simulate(
                    "basement-300", ["--duration", "300", "--laps", "10", "--seed", "0"]
                )
            s = sim300["summary"]
            fig["simulate"] = {
                "run": sim300,
                "x_real_time": s["duration_s"] / sim300["wall_s"],
                "x_real_time_cpu": s["duration_s"] / sim300["cpu_s"],
                "mission_loop_x_real_time": s["realtime_factor"],
            }
            values["simulate_x_real_time"] = fig["simulate"]["x_real_time"]
        if "explore" in parts:
            print("explore, basement:")
            bag = work / "bags" / "explore-basement"
            r = b.muqi(
                [
                    "explore",
                    "--world",
                    "basement",
                    "--seed",
                    "0",
                    "-o",
                    str(bag),
                    "--force",
                    "--quiet",
                    "--json",
                ],
                "explore",
            )
            s = json.loads(r.pop("stdout"))
            fig["explore"] = {
                "run": r,
                "summary": {
                    k: s[k] for k in ("duration_s", "end_reason", "collisions", "realtime_factor")
                },
                "x_real_time": s["duration_s"] / r["wall_s"],
                "x_real_time_cpu": s["duration_s"] / r["cpu_s"],
            }
            values["explore_x_real_time"] = fig["explore"]["x_real_time"]
    finally:
        fig["bench_wall_s"] = time.perf_counter() - t_start
        fig["commands"] = b.commands
        if not args.keep and args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    fig["acceptance"] = {
        k: {
            "value": values[k],
            "target": f"{op} {bound:g}",
            "met": _verdict(values[k], (op, bound)),
        }
        for k, (op, bound) in TARGETS.items()
    }
    path = write_results(args.name or ("speed-quick" if args.quick else "speed"), fig)
    _print_summary(fig)
    print(f"-> {path} ({fig['bench_wall_s']:.0f} s)")


def _print_summary(fig: dict[str, Any]) -> None:
    print("\nfigure                          value      target   met")
    for k, a in fig["acceptance"].items():
        v = "-" if a["value"] is None else f"{a['value']:.2f}"
        met = {True: "yes", False: "NO", None: "-"}[a["met"]]
        print(f"{k:30s} {v:>8s}  {a['target']:>8s}   {met}")
    if "demo" in fig and "process" in fig["demo"]:
        p = fig["demo"]["process"]
        st = ", ".join(f"{k} {v:.1f}" for k, v in p["timings_s"].items())
        print(
            f"demo: {p['mission_s']:.0f} s mission, process {p['wall_s']:.1f} s wall ({p['cpu_s']:.1f} CPU; {st})"
        )
        if "bare_kiss" in fig["demo"]:
            bk = fig["demo"]["bare_kiss"]
            print(
                f"bare KISS-ICP: {bk['sweeps']} sweeps (median {bk['median_points']:.0f} points) "
                f"{bk['wall_s']:.1f} s wall ({bk['cpu_s']:.1f} CPU); process / bare: wall "
                f"{fig['demo']['process_over_bare_wall']:.2f}, CPU {fig['demo']['process_over_bare_cpu']:.2f}; "
                f"the kiss-icp stage / bare (wall) {fig['demo']['kiss_stage_over_bare_wall']:.2f}"
            )
    if "mine" in fig:
        p = fig["mine"]["process"]
        print(
            f"mine: {p['mission_s']:.0f} s mission, process {p['wall_s']:.1f} s wall ({p['cpu_s']:.1f} CPU), "
            f"x {p['x_mission']:.2f} (CPU x {p['x_mission_cpu']:.2f}), peak {p['peak_rss_mb']:.0f} MB"
        )
    for row in fig.get("doubling", []):
        p = row["process"]
        extra = (
            f"; x{row['time_ratio']:.2f} time (CPU x{row['cpu_ratio']:.2f}), x{row['peak_ratio']:.2f} peak"
            if "time_ratio" in row
            else ""
        )
        print(
            f"basement {p['mission_s']:.0f} s: process {p['wall_s']:.1f} s wall ({p['cpu_s']:.1f} CPU), peak {p['peak_rss_mb']:.0f} MB{extra}"
        )
    for k in ("simulate", "explore"):
        if k in fig:
            print(
                f"{k}: x{fig[k]['x_real_time']:.1f} real time (CPU x{fig[k]['x_real_time_cpu']:.1f})"
            )


if __name__ == "__main__":
    main()
