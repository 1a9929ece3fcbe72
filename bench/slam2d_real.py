"""Bench: ``muqi slam2d`` on the real 2D logs (Intel and ACES bags, the MIT CSAIL log), over seeds.

    .venv/bin/python -m bench.slam2d_real [--logs intel,aces,mit-csail] [--seeds 0,1,2,3]
                                          [--pf JSON] [--backends pf,graph] [--threads N]
                                          [--jobs N]

Each log is read as ``muqi slam2d LOG`` reads it (a bag: LaserScan ``/scan``, Odometry ``/odom``,
the mounting from ``/tf_static``), mapped by the particle filter with the default configuration
(``--pf`` overrides PFConfig fields; such a variant writes ``slam2d_real_variant.json``), then by
the graph pass on its trajectory (``muqi slam2d --backend graph``; ``--backends pf``: the filter
only, written with ``_pf`` added to the name), each scored with the
benchmark's relations (Kuemmerle et al. 2009: translational mean +- std, m; rotational, deg;
CSAIL's relations are held back, so it has times only). Prints one row per log, seed and back
end, then per log and back end the spread over the seeds (median, worst) and the published figure
(gmapping for the filter, Cartographer for the graph); writes ``bench/results/slam2d_real.json``
and the runs' ``map.png`` (seed 0, and every run that says it is likely broken) beside it.
Each run has one numba thread (``--threads``); CPU times (the graph's include the filter's) are
per process, so ``--jobs 2`` keeps them comparable on two cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bench.common import SHARED, bench_command, write_results

DATA = SHARED / "data" / "real" / "freiburg-benchmark"
LOGS = {
    "intel": DATA / "intel.bag",
    "aces": DATA / "aces.bag",
    "mit-csail": SHARED / "data" / "real" / "mit-csail.clf",
}
# published relation errors (translational mean, std, m), ../shared/data/README.md
GMAPPING = {"intel": (0.070, 0.083), "aces": (0.060, 0.049), "mit-csail": (0.049, 0.049)}
CARTOGRAPHER = {"intel": (0.0229, 0.0239), "aces": (0.0375, 0.0426), "mit-csail": (0.0319, 0.0363)}


def _score(log, poses: np.ndarray, relations) -> dict:
    """Relation errors of per-scan poses (N, 3) against the log's relations (None: held back)."""
    from muqi_graph.eval.relations import relation_errors
    from muqi_graph.frontend.pf.run import yaw_to_quat

    if relations is None:
        return {"trans_mean_m": None, "trans_std_m": None, "rot_mean_deg": None}
    xyz = np.column_stack([poses[:, :2], np.zeros(len(poses))])
    err = relation_errors(log.scans.t, xyz, yaw_to_quat(poses[:, 2]), relations, 0.01, False)
    return {
        "trans_mean_m": err.trans_mean,
        "trans_std_m": err.trans_std,
        "rot_mean_deg": err.rot_mean_deg,
    }


def warm_up() -> None:
    """The filter's, the smoothing's and the graph's numba kernels compiled (or loaded from the
    cache) on a synthetic loop before any run is timed: else the first run after a source change
    carries the compilation in its CPU time."""
    from muqi_graph.frontend.graph2d import Graph2D
    from muqi_graph.frontend.pf.filter import ParticleFilter
    from muqi_graph.frontend.pf.run import render_map
    from muqi_graph.frontend.pf.settings import PFConfig
    from muqi_graph.frontend.pf.synthetic import make_run

    cfg = PFConfig(particles=4)
    scans = make_run(seed=0).scans
    poses = ParticleFilter(cfg, scans).run().poses
    g = Graph2D(cfg.graph, scans, poses)
    g.smoothed(cfg.smooth_scan_span, cfg.smooth_hold_xy, cfg.smooth_hold_angle)
    render_map(scans, g.run().poses, cfg)


def _map_png(name: str, seed: int, backend: str, log, res, cfg, over: dict) -> str | None:
    """``map.png`` of one run (the map with the filter's health under it) into the results as
    ``slam2d_real_LOG_BACKEND_sSEED.png``, for seed 0 and for every run that says it is likely
    broken (not for ``--pf`` variants); its file name, else None."""
    from PIL import Image

    from bench.common import RESULTS
    from muqi_graph.frontend.pf.run import map_png, map_verdict
    from muqi_graph.io.atomic import atomic_path

    if over or (seed != 0 and not map_verdict(res.stats).get("likely_broken")):
        return None
    path = RESULTS / f"slam2d_real_{name}_{backend}_s{seed}.png"
    with atomic_path(path) as tmp:
        Image.fromarray(map_png(log, res, cfg)).save(tmp, format="PNG")
    return path.name


def run_one(
    name: str, seed: int, over: dict, backends: tuple[str, ...] = ("pf", "graph")
) -> list[dict]:
    """Map one log with one seed: the particle filter and its smoothed trajectory (``--backend
    pf``), then (``"graph"`` in ``backends``) the graph pass on the filter's trajectory; a row per
    back end with its relation errors (None without relations; the pf row also the filter's own),
    times and the filter's health."""
    from muqi_graph.frontend.pf.filter import ParticleFilter
    from muqi_graph.frontend.pf.run import graph_pass, pf_backend_pass, read_log
    from muqi_graph.frontend.pf.settings import PFConfig

    cfg = PFConfig(**{**over, "seed": seed})
    from muqi_graph.eval.relations import read_relations

    path = DATA / f"{name}.relations"
    relations = read_relations(path) if path.exists() else None
    log, _ = read_log(LOGS[name])
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    pf = ParticleFilter(cfg, log.scans).run()
    pf_wall, pf_cpu = time.perf_counter() - t0, time.process_time() - cpu0
    # --backend pf's trajectory: the filter's, checked for loops and smoothed; the graph pass
    # starts from the filter's
    smoothed = pf_backend_pass(log, pf, cfg)
    sm_wall, sm_cpu = time.perf_counter() - t0, time.process_time() - cpu0
    common = {"log": name, "seed": seed, "duration_s": log.duration, "scans": len(log.scans)}
    pf_row = {
        **common,
        "backend": "pf",
        **_score(log, smoothed.poses, relations),
        "filter_only": _score(log, pf.poses, relations),
        "filter_cpu_s": pf_cpu,
        "wall_s": sm_wall,
        "cpu_s": sm_cpu,
        "updates": len(pf.update_scans),
        "resamplings": pf.stats["resamplings"],
        "neff_min": pf.stats["neff_min"],
        "matched_fraction_mean": pf.stats["matched_fraction_mean"],
        "update_ms_median": pf.stats["update_ms_median"],
        "update_ms_p95": pf.stats["update_ms_p95"],
        "loop_check": smoothed.stats.get("loop_check"),
        "map_png": _map_png(name, seed, "pf", log, smoothed, cfg, over),
    }
    if "graph" not in backends:
        return [pf_row]
    cpu1 = time.process_time()
    t1 = time.perf_counter()
    graph = graph_pass(log, pf, cfg)
    g_wall, g_cpu = time.perf_counter() - t1, time.process_time() - cpu1
    return [
        pf_row,
        {
            **common,
            "backend": "graph",
            **_score(log, graph.poses, relations),
            # the graph pass runs after the filter: its times include the filter's
            "wall_s": pf_wall + g_wall,
            "cpu_s": pf_cpu + g_cpu,
            **{k: v for k, v in graph.stats["graph"].items() if k != "wall_s"},
            "map_png": _map_png(name, seed, "graph", log, graph, cfg, over),
        },
    ]


def main() -> None:
    """Run the logs over the seeds, print the rows and the spread, write the results."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--logs", default="intel,aces,mit-csail", help="comma-separated: " + ", ".join(LOGS)
    )
    ap.add_argument("--seeds", default="0,1,2,3", help="comma-separated seeds")
    ap.add_argument("--pf", default="{}", help="PFConfig overrides, JSON (default: none)")
    ap.add_argument(
        "--backends", default="pf,graph", help="comma-separated: pf, graph (graph runs on pf's)"
    )
    ap.add_argument("--threads", type=int, default=1, help="numba threads (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="logs and seeds run at once (default 1)")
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
    backends = tuple(b for b in args.backends.split(",") if b)
    if not backends or any(b not in ("pf", "graph") for b in backends):
        raise SystemExit(f"slam2d_real: --backends: {args.backends!r}: pf and/or graph")
    tasks = [(name, seed) for name in logs for seed in seeds]
    print(
        f"{'log':9} {'seed':>4} {'back end':8} {'trans m':>16} {'rot deg':>8} {'cpu s':>7} "
        "loops move it (m)"
    )
    rows = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        # one worker compiles; the others (--jobs > 1) load its cache when their first run starts
        pool.submit(warm_up).result()
        futures = [pool.submit(run_one, name, seed, over, backends) for name, seed in tasks]
        for fut in futures:
            for r in fut.result():
                rows.append(r)
                score = (
                    f"{r['trans_mean_m']:7.3f} +- {r['trans_std_m']:5.3f} {r['rot_mean_deg']:8.2f}"
                    if r["trans_mean_m"] is not None
                    else f"{'(relations held back)':>25}"
                )
                check = r.get("loop_check") or r  # pf: the loop check; graph: its own loops
                moved = check.get("largest_correction_m")
                verdict = (
                    ""
                    if moved is None
                    else f" {moved:6.2f}" + (" likely broken" if check["likely_broken"] else "")
                )
                print(
                    f"{r['log']:9} {r['seed']:>4} {r['backend']:8} {score} {r['cpu_s']:7.1f}"
                    + verdict,
                    flush=True,
                )
    spread: dict[str, dict] = {}
    for name in logs:
        for backend in backends:
            mine = [r for r in rows if r["log"] == name and r["backend"] == backend]
            x_real = min(r["duration_s"] / r["cpu_s"] for r in mine)
            means = [r["trans_mean_m"] for r in mine if r["trans_mean_m"] is not None]
            entry: dict = {"worst_x_real_time_cpu": x_real}
            line = f"{name} {backend}: {x_real:.1f}x real time (CPU) at worst"
            if means:
                entry |= {
                    "median_trans_mean_m": statistics.median(means),
                    "worst_trans_mean_m": max(means),
                    "best_trans_mean_m": min(means),
                }
                line += (
                    f"; trans mean over {len(means)} seeds median {statistics.median(means):.3f}"
                    f" m, worst {max(means):.3f}, best {min(means):.3f}"
                )
            ref = (GMAPPING if backend == "pf" else CARTOGRAPHER).get(name)
            if ref:
                line += f"; published {'gmapping' if backend == 'pf' else 'Cartographer'} {ref}"
                entry["published_m"] = ref
            spread[f"{name}/{backend}"] = entry
            print(line)
    # the filter alone does not replace the full results (both back ends)
    name = "slam2d_real" + ("_variant" if over else "") + ("" if "graph" in backends else "_pf")
    path = write_results(
        name,
        {
            "command": bench_command("slam2d_real"),
            "pf_overrides": over,
            "threads": args.threads,
            "jobs": args.jobs,
            "backends": list(backends),
            "rows": rows,
            "spread": spread,
        },
    )
    print(f"results: {path}")


if __name__ == "__main__":
    main()
