"""The thesis' box experiment: static nodding in ``box`` for 40 s; per-wall mean and spread.

Walls x = -0.44 / +0.44 and y = -0.255 / +0.255 m. For each wall we take the points within 3 cm
of it and at least 4 cm from its edges (floor, ceiling, corners), and report the mean and
standard deviation of their coordinate across the wall: of the raw beams (what the thesis
measured, Figs. 4.10-4.11) and of the reconstructed cloud (default :class:`ReconConfig`, beams
placed with the ground-truth trajectory - the robot stands still). Histograms like the thesis'
figures go to bench/results/recon_box_walls.png; figures to bench/results/recon_box.json.

    .venv/bin/python -m bench.recon_box [--bag /tmp/recon/box]

The bag is simulated first if missing: ``muqi simulate --world box --duration 40 -o BAG``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from bench.common import RESULTS, ROOT, repo_path, write_results

THESIS = {"x-": (-0.439, 0.008), "x+": (0.445, 0.011), "y-": (-0.253, 0.003), "y+": (0.248, 0.003)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, default=Path("/tmp/recon/box"))
    args = ap.parse_args()
    if not args.bag.exists():
        subprocess.run(
            [
                sys.executable,
                "-m",
                "cli.main",
                "simulate",
                "--world",
                "box",
                "--duration",
                "40",
                "-o",
                str(args.bag),
            ],
            check=True,
            capture_output=True,
            cwd=ROOT,
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from muqi_graph.backend.beams import place_beams
    from muqi_graph.backend.ingest import read_mission
    from muqi_graph.recon import ReconConfig, reconstruct_scans
    from muqi_graph.recon.walls import BOX_WALLS, wall_points

    m = read_mission(args.bag)
    T = m.static_tf[("base_link", "tilt_motor")]
    d = float(m.static_tf[("tilt_link", "laser")][2, 3])
    raw = place_beams(m.scans, m.ground_truth, m.tilt_t, m.tilt, T, d).points
    r = reconstruct_scans(m.scans, m.ground_truth, m.tilt_t, m.tilt, T, d, ReconConfig())
    figures: dict = {
        "walls": {},
        "bag": repo_path(args.bag),
        "points": int(len(r.points)),
        "beams": int(len(raw)),
    }
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.5))
    print(
        f"{'wall':5s} {'true':>8s} | {'thesis mean':>11s} {'sd':>6s} | {'raw mean':>9s} {'sd':>6s} {'n':>6s} | "
        f"{'cloud mean':>10s} {'sd':>6s} {'n':>5s} | {'|err|':>6s}"
    )
    ok = True
    for col, (name, axis, coord) in enumerate(BOX_WALLS):
        vr = wall_points(raw, axis, coord)
        vc = wall_points(r.points, axis, coord)
        tm, ts = THESIS[name]
        err = abs(vc.mean() - coord)
        ok &= err <= 0.002
        figures["walls"][name] = {
            "true_m": coord,
            "thesis_mean_m": tm,
            "thesis_sd_m": ts,
            "raw_mean_m": float(vr.mean()),
            "raw_sd_m": float(vr.std()),
            "raw_n": int(len(vr)),
            "cloud_mean_m": float(vc.mean()),
            "cloud_sd_m": float(vc.std()),
            "cloud_n": int(len(vc)),
            "cloud_error_m": float(vc.mean() - coord),
        }
        print(
            f"{name:5s} {coord:8.4f} | {tm:11.3f} {ts:6.3f} | {vr.mean():9.4f} {vr.std():6.4f} {len(vr):6d} | "
            f"{vc.mean():10.4f} {vc.std():6.4f} {len(vc):5d} | {err * 1000:5.2f}mm"
        )
        for row, (v, what) in enumerate(((vr, "raw beams"), (vc, "fused cloud"))):
            ax = axes[row, col]
            ax.hist(
                v, bins=60, range=(coord - 0.03, coord + 0.03), color="C0" if row == 0 else "C2"
            )
            ax.axvline(coord, color="k", lw=1, label="true wall")
            ax.axvline(v.mean(), color="r", lw=1, ls="--", label=f"mean {v.mean():.4f}")
            ax.set_title(
                f"wall {name} ({'xy'[axis]} = {coord:+.3f} m), {what}\nsd {v.std() * 1000:.1f} mm, n = {len(v)}",
                fontsize=9,
            )
            ax.set_xlabel(f"{'xy'[axis]} (m)")
            ax.legend(fontsize=7)
    fig.suptitle(
        "Box experiment, static nodding 40 s: wall positions (cf. thesis Figs. 4.10-4.11; "
        "thesis means -0.439 / 0.445 / -0.253 / 0.248 m, sd 8 / 11 / 3 / 3 mm)",
        fontsize=10,
    )
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / "recon_box_walls.png"
    fig.savefig(png, dpi=110)
    figures["all_walls_within_2mm"] = bool(ok)
    print(f"all walls within 2 mm: {ok}; wrote {png} and {write_results('recon_box', figures)}")


if __name__ == "__main__":
    main()
