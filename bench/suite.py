"""Benchmark suite: named missions end to end (simulate -> process -> evaluate), one table.

For each mission: ``muqi simulate`` (mission time / wall time of the whole ``muqi simulate``
process, start-up included, is the table's "sim x real time"; the simulator's own loop figure is
``sim_loop_x_realtime`` in the JSON),
``muqi process`` in a fresh process (back-end and reconstruction seconds from its metrics.json,
and its peak resident memory), then ``muqi evaluate run --json`` (ATE after SE(3) alignment,
cloud-to-mesh RMS and completeness of the seen surface within 5 cm twice: with the cloud placed
in the world by the bag's ``T_world_odom``, and aligned by the trajectory's SE(3) fit to the
ground truth (``muqi_graph/eval/align.py``), dimension errors of the world's named checks), and
``muqi evaluate pf BAG --one-core`` (the online 2D PF replayed on the bag, one core, one BLAS
thread: ms per filter update, median and p95, wall and CPU time; PF pose error against the
ground truth). ``total s per mission minute`` = (back end + reconstruction wall time of ``muqi
process``) / mission minutes. Missions:

=========  ==============================================  ===========
name       full                                            --quick
=========  ==============================================  ===========
box        static nodding in the thesis box, 60 s          20 s
corridor   out and back along the route (its end ends it)  40 s
basement   one lap of the survey route (its end ends it)   (not run)
mine       the mine survey route (its end ends it)         (not run)
=========  ==============================================  ===========

All at the default survey speed (0.1 m/s).

``--scaling [NAMES]`` runs the named missions (default: basement and mine; with ``--quick``, box
and corridor) again at 2x and 4x their length (more laps of the route, or a longer static
nod) and reports, against the 1x mission, the ratios of mission time, back-end, reconstruction
and total (wall) time, of the CPU time of ``muqi process`` (user + system; fairer than wall time
on a shared machine) and of peak memory, and the ATE at each length. The PF is not replayed on the
longer missions.

Writes ``bench/results/<date>-<host>[-quick].json`` (via ``common.write_results``) and the same
name ``.md`` with the markdown tables, and prints them. Results are rewritten after every
mission, so a stopped run keeps what it measured (``complete`` false).

    nice -n 10 .venv/bin/python -m bench.suite [--quick] [--only box,corridor] [--scaling [basement,mine]] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

from bench.common import RESULTS, ROOT, bench_command, run_muqi, write_results

# name: (world, simulate arguments full, simulate arguments quick or None)
MISSIONS: dict[str, tuple[str, list[str], list[str] | None]] = {
    "box": ("box", ["--duration", "60"], ["--duration", "20"]),
    "corridor": (
        "corridor",
        ["--duration", "600"],
        ["--duration", "40"],
    ),  # the route ends it (about 6 min)
    "basement": (
        "basement",
        ["--duration", "1200"],
        None,
    ),  # one lap of the route at the survey speed
    "mine": (
        "mine",
        ["--duration", "2400"],
        None,
    ),  # the route (about 32 minutes at the survey speed)
}
SAMPLES_FULL, SAMPLES_QUICK = 200_000, 50_000
SCALES = (2, 4)
PF_WARMUP_S = 15.0


def scaled(args: list[str], k: int) -> list[str]:
    """Simulate arguments for ``k`` times the mission: laps (1 when not given) and duration times k."""
    out = list(args)
    if "--laps" in out:
        i = out.index("--laps") + 1
        out[i] = str(int(out[i]) * k)
    else:  # a world without a route (the box) ignores laps
        out += ["--laps", str(k)]
    i = out.index("--duration") + 1
    out[i] = f"{float(out[i]) * k:g}"
    return out


def run_pf(bag: Path) -> tuple[dict, float]:
    """``muqi evaluate pf BAG --one-core --json`` in a fresh process with one BLAS / numba thread."""
    env = os.environ | {
        k: "1"
        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
    }
    t0 = time.perf_counter()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "evaluate",
            "pf",
            str(bag),
            "--one-core",
            "--json",
            "--warmup-s",
            str(PF_WARMUP_S),
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
    )
    if proc.returncode != 0:
        raise SystemExit(
            f"muqi evaluate pf {bag} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}"
        )
    return json.loads(proc.stdout), time.perf_counter() - t0


def one(
    name: str, world: str, sim_args: list[str], tmp: Path, samples: int, pf: bool = True
) -> dict:
    bag, run = tmp / f"{name}-bag", tmp / f"{name}-run"
    out, sim_wall = run_muqi(
        ["simulate", "--world", world, *sim_args, "-o", str(bag), "--force", "--json"]
    )
    sim = json.loads(out)
    cpu0 = _children_cpu_s()
    out, proc_wall = run_muqi(["process", str(bag), "-o", str(run), "--force", "--json"])
    proc_cpu = _children_cpu_s() - cpu0
    m = json.loads(out)
    out, eval_wall = run_muqi(
        ["evaluate", "run", str(run), "--bag", str(bag), "--samples", str(samples), "--json"]
    )
    ev = json.loads(out)
    t = dict(m["timings_s"])
    recon_s = float(t.pop("recon", 0.0))
    backend_s = float(sum(t.values()))
    minutes = sim["duration_s"] / 60.0
    mp, ma = ev.get("map", {}), ev.get("map_aligned", {})
    dims = {r["name"]: r["error_m"] for r in mp.get("dimensions", [])}
    row = {
        "mission": name,
        "world": world,
        "simulate_args": sim_args,
        "mission_s": sim["duration_s"],
        "distance_m": sim["distance_m"],
        "collisions": sim["collisions"],
        "ate_m": ev.get("trajectory", {}).get("ape_m", {}).get("rmse"),
        "rpe_1m_m": ev.get("trajectory", {}).get("rpe", {}).get("translation_m", {}).get("rmse"),
        "c2m_rms_m": mp.get("cloud_to_mesh", {}).get("rms_m"),
        "completeness_5cm": mp.get("completeness", {}).get("0.05"),
        "map_placement": mp.get("placement"),
        "c2m_rms_aligned_m": ma.get("cloud_to_mesh", {}).get("rms_m"),
        "completeness_5cm_aligned": ma.get("completeness", {}).get("0.05"),
        "alignment": ma.get("alignment"),
        "dimension_errors_m": dims,
        "dimension_errors_aligned_m": {r["name"]: r["error_m"] for r in ma.get("dimensions", [])},
        "loops": ev.get("loops", {}),
        "sim_x_realtime": sim["duration_s"] / sim_wall,
        "simulate_wall_s": sim_wall,
        "sim_loop_x_realtime": sim.get("realtime_factor"),
        "backend_s": backend_s,
        "recon_s": recon_s,
        "process_wall_s": proc_wall,
        "process_cpu_s": proc_cpu,
        "total_s_per_mission_min": (backend_s + recon_s) / minutes if minutes > 0 else float("nan"),
        "peak_memory_mb": max(m["peak_memory_mb"].values()),
        "evaluate_wall_s": eval_wall,
        "not_computed": ev.get("not_computed", {}),
    }
    if pf:
        p, pf_wall = run_pf(bag)
        row |= {
            "pf_update_ms_median": p["update_ms"]["median"],
            "pf_update_ms_p95": p["update_ms"]["p95"],
            "pf_update_cpu_ms_median": p["update_cpu_ms"]["median"],
            "pf_update_cpu_ms_p95": p["update_cpu_ms"]["p95"],
            "pf_updates": p["updates"],
            "pf_revolutions": p["revolutions"],
            "pf_particles": p["particles"],
            "pf_pose_rmse_m": p.get("pose_error", {}).get("rmse_m"),
            "pf_wall_s": pf_wall,
        }
    print(
        f"{name:11s} {row['mission_s']:5.0f} s  ATE {_cm(row['ate_m'])} cm  C2M {_cm(row['c2m_rms_m'])} cm "
        f"(aligned {_cm(row['c2m_rms_aligned_m'])})  complete {_pc(row['completeness_5cm'])} % (aligned "
        f"{_pc(row['completeness_5cm_aligned'])})  sim x{row['sim_x_realtime']:.1f}  back end {backend_s:.1f} s  "
        f"recon {recon_s:.1f} s  {row['total_s_per_mission_min']:.1f} s/min  peak {row['peak_memory_mb']:.0f} MB"
        + (f"  PF {_ms(row['pf_update_cpu_ms_median'])} ms CPU per update" if pf else ""),
        flush=True,
    )
    return row


def _children_cpu_s() -> float:
    """User + system CPU seconds of this process's finished children (on a shared machine the CPU
    time of ``muqi process`` is a fairer measure of its work than its wall time)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cm(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 100:.2f}"


def _pc(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 100:.1f}"


def _ms(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.0f}"


def _md(head: tuple[str, ...], body: list[list[str]]) -> str:
    return "\n".join(
        ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        + ["| " + " | ".join(r) + " |" for r in body]
    )


def table(rows: list[dict], scaling: dict | None = None) -> str:
    """Markdown: accuracy, speed and (when measured) scaling tables."""
    acc, speed = [], []
    for r in rows:
        dims = (
            ", ".join(
                f"{k} {v * 100:+.1f}" if v is not None else f"{k} not seen"
                for k, v in r["dimension_errors_m"].items()
            )
            or "none defined"
        )
        acc.append(
            [
                r["mission"],
                f"{r['mission_s'] / 60:.2f}",
                _cm(r["ate_m"]),
                _cm(r["c2m_rms_m"]),
                _cm(r.get("c2m_rms_aligned_m")),
                _pc(r["completeness_5cm"]),
                _pc(r.get("completeness_5cm_aligned")),
                dims,
            ]
        )
        pf = (
            (
                f"{_ms(r['pf_update_cpu_ms_median'])} / {_ms(r['pf_update_cpu_ms_p95'])} "
                f"({_ms(r['pf_update_ms_median'])} / {_ms(r['pf_update_ms_p95'])})"
            )
            if "pf_update_ms_median" in r
            else "not run"
        )
        speed.append(
            [
                r["mission"],
                f"{r['sim_x_realtime']:.1f}",
                pf,
                f"{r['backend_s']:.1f}",
                f"{r['recon_s']:.1f}",
                f"{r['total_s_per_mission_min']:.1f}",
                f"{r['peak_memory_mb']:.0f}",
            ]
        )
    out = [
        _md(
            (
                "mission",
                "min",
                "ATE cm",
                "C2M RMS cm (T_world_odom)",
                "C2M RMS cm (aligned)",
                "complete 5 cm % (T_world_odom)",
                "complete 5 cm % (aligned)",
                "dimension errors cm (T_world_odom)",
            ),
            acc,
        ),
        "",
        _md(
            (
                "mission",
                "sim x real time",
                "PF ms per update, median / p95, CPU (wall), 1 core",
                "back end s",
                "recon s",
                "total s / mission min",
                "peak MB",
            ),
            speed,
        ),
    ]
    if scaling:
        body = []
        for name, sc in scaling.items():
            for k, v in sc.items():
                body.append(
                    [
                        name,
                        k,
                        f"{v['mission_s_ratio']:.2f}",
                        f"{v['backend_s_ratio']:.2f}",
                        f"{v['recon_s_ratio']:.2f}",
                        f"{v['total_s_ratio']:.2f}",
                        f"{v['process_cpu_s_ratio']:.2f}",
                        f"{v['peak_memory_mb_ratio']:.2f}",
                        f"{_cm(v['ate_1x_m'])} -> {_cm(v['ate_m'])}",
                    ]
                )
        out += [
            "",
            _md(
                (
                    "mission",
                    "length",
                    "mission time ratio",
                    "back end time ratio",
                    "recon time ratio",
                    "total time ratio",
                    "`muqi process` CPU time ratio",
                    "peak memory ratio",
                    "ATE cm (1x -> this)",
                ),
                body,
            ),
        ]
    return "\n".join(out)


def ratios(base: dict, r: dict, k: int) -> dict:
    """Figures of the k-times mission ``r`` against the 1x mission ``base``."""

    def q(key: str) -> float:
        return r[key] / base[key] if base[key] else float("nan")

    tot = (r["backend_s"] + r["recon_s"]) / (base["backend_s"] + base["recon_s"])
    return {
        "mission": r["mission"],
        "factor": k,
        "mission_s": r["mission_s"],
        "mission_s_ratio": q("mission_s"),
        "backend_s_ratio": q("backend_s"),
        "recon_s_ratio": q("recon_s"),
        "total_s_ratio": tot,
        "process_wall_s_ratio": q("process_wall_s"),
        "process_cpu_s_ratio": q("process_cpu_s"),
        "peak_memory_mb_ratio": q("peak_memory_mb"),
        "ate_m": r["ate_m"],
        "ate_1x_m": base["ate_m"],
        "c2m_rms_aligned_m": r.get("c2m_rms_aligned_m"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="CI-sized: short box and corridor missions only"
    )
    ap.add_argument("--only", default=None, help="comma-separated mission names")
    ap.add_argument(
        "--scaling",
        nargs="?",
        const="",
        default=None,
        metavar="NAMES",
        help="also run these missions (comma-separated; default basement,mine, or box,corridor with "
        "--quick) at 2x and 4x their length",
    )
    ap.add_argument("--no-pf", action="store_true", help="skip the PF replay")
    ap.add_argument("--keep", type=Path, default=None, help="keep bags and run folders here")
    args = ap.parse_args()
    names = (
        args.only.split(",")
        if args.only
        else [n for n, v in MISSIONS.items() if not args.quick or v[2]]
    )
    scale_names: list[str] = []
    if args.scaling is not None:
        scale_names = (
            args.scaling.split(",")
            if args.scaling
            else (["box", "corridor"] if args.quick else ["basement", "mine"])
        )
    for n in names + scale_names:
        if n not in MISSIONS:
            raise SystemExit(f"unknown mission {n!r} (choose from {', '.join(MISSIONS)})")
        if args.quick and MISSIONS[n][2] is None:
            raise SystemExit(f"mission {n!r} has no --quick variant")
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="muqi-suite-"))
    tmp.mkdir(parents=True, exist_ok=True)
    samples = SAMPLES_QUICK if args.quick else SAMPLES_FULL
    name = f"{date.today().isoformat()}-{socket.gethostname()}" + ("-quick" if args.quick else "")
    rows: list[dict] = []
    scaled_rows: list[dict] = []
    scaling: dict = {}
    t0 = time.perf_counter()

    def save(done: bool) -> Path:
        """Results so far (rewritten after every mission, so a stopped run keeps what it measured)."""
        figures = {
            "mode": "quick" if args.quick else "full",
            "complete": done,
            "missions": rows,
            "scaled_missions": scaled_rows,
            "scaling": scaling,
            "scaling_planned": scale_names,
            "suite_wall_s": time.perf_counter() - t0,
            "command": bench_command("suite"),
        }
        (RESULTS / f"{name}.md").parent.mkdir(parents=True, exist_ok=True)
        (RESULTS / f"{name}.md").write_text(table(rows, scaling) + "\n", encoding="utf-8")
        return write_results(name, figures)

    def args_of(n: str) -> list[str]:
        _w, full, quick = MISSIONS[n]
        return quick if args.quick and quick else full

    try:
        for n in names:
            rows.append(one(n, MISSIONS[n][0], args_of(n), tmp, samples, pf=not args.no_pf))
            save(False)
        for n in scale_names:
            base = next((r for r in rows if r["mission"] == n), None)
            if base is None:
                base = one(n, MISSIONS[n][0], args_of(n), tmp, samples, pf=False)
                scaled_rows.append(base)
            for k in SCALES:
                r = one(f"{n}-{k}x", MISSIONS[n][0], scaled(args_of(n), k), tmp, samples, pf=False)
                scaled_rows.append(r)
                scaling.setdefault(n, {})[f"{k}x"] = ratios(base, r, k)
                save(False)
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    path = save(True)
    print()
    print(table(rows, scaling))
    print(f"-> {path} and {RESULTS / (name + '.md')}")


if __name__ == "__main__":
    main()
