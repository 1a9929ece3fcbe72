"""Reconstruction-only peak memory and time on long mine missions (bag + a run folder's trajectory).

For each run folder ``RUN`` made by ``muqi process`` of bag ``BAG`` (the soak's
``run-mine-900``/``-1800``/``-3600``), a fresh process reads the bag, takes the optimised
trajectory ``RUN/trajectory_tum.txt`` (odom frame, as ``muqi process`` placed the beams with) and
runs :func:`muqi_graph.recon.reconstruct_scans` with the default :class:`ReconConfig` of the code
checkout ``--code`` (so main's code and this branch's are measured the same way). The back end is
not re-run: the reconstruction sees the same trajectory as in the soak, in minutes, not hours.

Figures per run: the peak resident memory of the process (``ru_maxrss``), the memory after reading
the bag (what the reconstruction starts from), each recon stage's own peak (a thread sampling
``/proc/self/statm`` every 20 ms, stage labels from the progress callback), wall time per stage,
voxels, output points and mesh triangles, and ``(peak - after read) / output points`` in bytes.

    nice -n 10 .venv/bin/python -m bench.recon_memory --runs /tmp/soak6/bags \\
        --minutes 15,30,60 [--code /path/to/checkout] [--label main] [--name recon_memory]

Results: ``bench/results/NAME.json``; with ``--merge`` the rows of other labels already in that
file are kept (run once with main's checkout and ``--label main``, once with this one).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from bench.common import RESULTS, ROOT, bench_command, import_checkout, repo_path, write_results


def child(bag: Path, run: Path, code: Path) -> dict:
    """Reconstruct one mission in this process (``code``'s muqi_graph) and measure it."""
    from bench.soak import RssSampler

    # the muqi_graph measured is ``code``'s (another checkout), not this one's
    muqi_graph = import_checkout(code)
    from muqi_graph.backend.ingest import PoseStream, read_mission
    from muqi_graph.io.trajectory import read_tum
    from muqi_graph.recon import ReconConfig, reconstruct_scans

    assert Path(muqi_graph.__file__).resolve().is_relative_to(code.resolve()), muqi_graph.__file__
    with RssSampler() as s:
        s.set("read")
        t0 = time.perf_counter()
        m = read_mission(str(bag))
        t, xyz, quat = read_tum(run / "trajectory_tum.txt")
        poses = PoseStream(t - m.t0_ns / 1e9, xyz, quat, "odom")
        read_s = time.perf_counter() - t0
        s.set("after-read")
        after_read = s.rss_mb()
        time.sleep(0.1)
        T_bm = m.static_tf[("base_link", "tilt_motor")]
        d = float(m.static_tf[("tilt_link", "laser")][2, 3])
        cfg = ReconConfig()
        t1 = time.perf_counter()
        r = reconstruct_scans(
            m.scans,
            poses,
            m.tilt_t if len(m.tilt_t) else None,
            m.tilt if len(m.tilt) else None,
            T_bm,
            d,
            cfg,
            progress=lambda stage, done, n: s.set("recon-" + stage),
        )
        recon_s = time.perf_counter() - t1
        s.set("end")
    import resource

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    pts = int(len(r.points))
    return {
        "bag": repo_path(bag),
        "run": repo_path(run),
        "scans": int(len(m.scans.t)),
        "read_s": read_s,
        "recon_s": recon_s,
        "recon_timings_s": r.timings,
        "after_read_mb": after_read,
        "peak_rss_mb": peak,
        "recon_rise_mb": peak - after_read,
        "voxels": int(r.stats.get("voxels", 0)),
        "points": pts,
        "mesh_triangles": int(len(r.mesh_triangles)),
        "bytes_per_point": (peak - after_read) * 2**20 / max(pts, 1),
        "stats": json.loads(json.dumps(r.stats, default=str)),
        "config": {k: v for k, v in cfg.model_dump().items() if "tile" in k or "budget" in k},
        "stages": {k: {"start_mb": s.starts.get(k), "peak_mb": v} for k, v in s.peaks.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--runs",
        type=Path,
        default=Path("/tmp/soak6/bags"),
        help="folder with mine-N bags and run-mine-N runs",
    )
    ap.add_argument("--minutes", default="15,30,60")
    ap.add_argument(
        "--code", type=Path, default=ROOT, help="checkout whose muqi_graph reconstructs"
    )
    ap.add_argument("--label", default="branch", help="name of this code variant in the results")
    ap.add_argument("--name", default="recon_memory")
    ap.add_argument(
        "--merge", action="store_true", help="keep other labels' rows already in the results file"
    )
    ap.add_argument("--child", nargs=3, metavar=("BAG", "RUN", "CODE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(Path(args.child[0]), Path(args.child[1]), Path(args.child[2]))))
        return
    command = bench_command("recon_memory")
    results = RESULTS / f"{args.name}.json"
    rows: list[dict] = []
    old: list[dict] = []
    if args.merge and results.exists():
        old = [
            r
            for r in json.loads(results.read_text())["figures"]["runs"]
            if r["label"] != args.label
        ]
    for minutes in [float(x) for x in args.minutes.split(",")]:
        n = round(minutes * 60)
        bag, run = args.runs / f"mine-{n}", args.runs / f"run-mine-{n}"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "bench.recon_memory",
                "--child",
                str(bag),
                str(run),
                str(args.code),
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        if proc.returncode != 0:
            raise SystemExit(f"recon of {bag} failed: {proc.stderr[-3000:]}")
        row = {
            "label": args.label,
            "minutes": minutes,
            "code": repo_path(args.code),
            **json.loads(proc.stdout.splitlines()[-1]),
        }
        rows.append(row)
        st = ", ".join(f"{k} {v['peak_mb']:.0f}" for k, v in row["stages"].items())
        tm = ", ".join(f"{k} {v:.0f} s" for k, v in row["recon_timings_s"].items())
        print(
            f"{args.label:8s} {minutes:4g} min: peak RSS {row['peak_rss_mb']:.0f} MB (after read {row['after_read_mb']:.0f} MB, "
            f"recon rise {row['recon_rise_mb']:.0f} MB = {row['bytes_per_point']:.0f} B/point); "
            f"{row['voxels']} voxels, {row['points']} points, {row['mesh_triangles']} triangles; "
            f"recon {row['recon_s']:.0f} s ({tm}); stage peaks MB: {st}",
            flush=True,
        )
        write_results(
            args.name,
            {
                "commands": [command],
                "note": "timings on a shared, loaded 2-core machine",
                "runs": old + rows,
            },
        )
    print(f"wrote {results}")


if __name__ == "__main__":
    main()
