"""Deskew comparison: KISS-ICP on the sweeps of a 5-minute basement mission, deskewed several ways.

Sweep sets (all cut at the same half-nods, so they share the sweep times t_ref):

    per_beam  our deskew: every beam with its own odometry pose and tilt (``SweepConfig(deskew="per_beam")``)
    none      one odometry pose and one tilt per 0.1 s scan (``SweepConfig(deskew="none")``, the thesis way).
              NB: this is still motion-compensated by odometry at scan rate, only not within a scan.
    raw       every beam with its own tilt and time but *no* odometry: points in base_link at the
              beam's own time (sweeps assembled with an identity pose stream); what a nodding
              lidar driver without odometry would hand to KISS-ICP. T_odom_ref is then filled in
              from the odometry, for the prior only.

Runs (each with and without the wheel-odometry prior):

    a  per_beam + KISS deskew off
    b  none     + KISS deskew off
    c  none     + KISS deskew ("kiss"): the combination the brief asked for; the sweeps are already
                motion-compensated per scan, so KISS-ICP compensates the motion a second time
    c' raw      + KISS deskew: KISS-ICP's own constant-velocity deskew on uncompensated points
    d  raw      + KISS deskew off: no motion compensation at all

Figures per run: ATE RMSE of the sweep-pose translations against the ground truth at t_ref,
(1) after aligning the first pose to the ground truth and (2) after a best-fit SE(3) alignment of
the positions (Umeyama / Kabsch, rotation + translation, no scale); the final error (1); how many
sweeps were registered; the mean fitness; KISS-ICP's time (inside register_frame) and the whole
loop's. Wheel odometry at the same times is scored the same way.

    .venv/bin/python -m bench.deskew_compare [--bag PATH] [--duration 300] [--laps 2] [--world basement]

Without --bag it simulates the mission into a temporary folder with ``muqi simulate``.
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

import numpy as np

from bench.common import ROOT, peak_rss_mb, repo_path, write_results
from muqi_graph.geometry import umeyama_rigid


def simulate(out: Path, world: str, duration: float, laps: int) -> dict:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "simulate",
            "--world",
            world,
            "--duration",
            str(duration),
            "--laps",
            str(laps),
            "-o",
            str(out),
            "--force",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return json.loads(proc.stdout)


def score(poses: list[np.ndarray], truth: list[np.ndarray]) -> dict:
    """ATE figures (m) of poses against ground-truth poses at the same times."""
    from muqi_graph.geometry import invert

    A = truth[0] @ invert(poses[0])
    est = np.array([(A @ P)[:3, 3] for P in poses])
    gt = np.array([T[:3, 3] for T in truth])
    err_first = np.linalg.norm(est - gt, axis=1)
    R, t = umeyama_rigid(est, gt)
    err_fit = np.linalg.norm(est @ R.T + t - gt, axis=1)
    return {
        "ate_rmse_first_m": float(np.sqrt(np.mean(err_first**2))),
        "ate_rmse_se3_m": float(np.sqrt(np.mean(err_fit**2))),
        "final_error_m": float(err_first[-1]),
        "max_error_m": float(err_first.max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, help="an existing mission bag (default: simulate one)")
    ap.add_argument("--world", default="basement")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--laps", type=int, default=2)
    args = ap.parse_args()

    from muqi_graph.backend.ingest import PoseStream, read_mission
    from muqi_graph.backend.odometry import run_kiss_icp
    from muqi_graph.backend.settings import SweepConfig
    from muqi_graph.backend.sweeps import assemble_sweeps, pose_at
    from muqi_graph.config import MuqiConfig

    tmp = None
    sim_summary = None
    try:
        bag = args.bag
        if bag is None:
            tmp = Path(tempfile.mkdtemp(prefix="muqi-deskew-"))
            bag = tmp / "mission"
            t0 = time.perf_counter()
            sim_summary = simulate(bag, args.world, args.duration, args.laps)
            print(
                f"simulated {args.world}, {args.duration:.0f} s, {args.laps} laps in {time.perf_counter() - t0:.1f} s "
                f"({sim_summary.get('distance_m', float('nan')):.1f} m driven)"
            )
        m = read_mission(bag)
        if m.ground_truth is None:
            raise SystemExit(f"{bag}: no ground truth in the bag")
        cfg = MuqiConfig()
        T_base_motor = m.static_tf[("base_link", "tilt_motor")]
        d = m.static_tf[("tilt_link", "laser")][2, 3]
        identity = PoseStream(
            np.array([m.odom.t[0], m.odom.t[-1]]),
            np.zeros((2, 3)),
            np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
            cfg.ingest.base_frame,
        )
        sets = {}
        assembly_s = {}
        for name, scfg, poses in (
            ("per_beam", SweepConfig(deskew="per_beam"), None),
            ("none", SweepConfig(deskew="none"), None),
            ("raw", SweepConfig(deskew="per_beam"), identity),
        ):
            t0 = time.perf_counter()
            sweeps, _report = assemble_sweeps(m, T_base_motor, d, scfg, poses=poses)
            if poses is not None:
                sweeps = [s.replace(T_odom_ref=pose_at(m.odom, s.t_ref)) for s in sweeps]
            assembly_s[name] = time.perf_counter() - t0
            sets[name] = sweeps
        t_ref = [s.t_ref for s in sets["per_beam"]]
        assert all(np.allclose(t_ref, [s.t_ref for s in v]) for v in sets.values()), (
            "sweep times differ"
        )
        truth = [pose_at(m.ground_truth, t) for t in t_ref]
        odom = score([s.T_odom_ref for s in sets["per_beam"]], truth)
        runs = [
            ("a", "per_beam", "ours"),
            ("b", "none", "ours"),
            ("c", "none", "kiss"),
            ("c'", "raw", "kiss"),
            ("d", "raw", "ours"),
        ]
        rows = []
        for label, sweeps_name, deskew in runs:
            for prior in (True, False):
                res = run_kiss_icp(sets[sweeps_name], cfg.kiss, odometry_prior=prior, deskew=deskew)
                fit = [f for f in res.fitness if f == f]
                row = {
                    "run": label,
                    "sweeps": sweeps_name,
                    "kiss_deskew": deskew == "kiss",
                    "odometry_prior": prior,
                    **score(res.poses, truth),
                    "registered": int(sum(res.used)),
                    "n_sweeps": len(res.used),
                    "mean_fitness": float(np.mean(fit)) if fit else float("nan"),
                    "kiss_s": res.kiss_seconds,
                    "loop_s": res.seconds,
                }
                rows.append(row)
                print(
                    f"  {label:3s} {sweeps_name:8s} kiss_deskew={deskew == 'kiss'!s:5s} prior={prior!s:5s} "
                    f"ATE {row['ate_rmse_first_m']:.3f} m ({row['ate_rmse_se3_m']:.3f} SE3)  {res.kiss_seconds:.1f} s",
                    flush=True,
                )
        dist = float(np.sum(np.linalg.norm(np.diff([T[:3, 3] for T in truth], axis=0), axis=1)))
        header = (
            f"{'run':4s} {'sweeps':9s} {'kiss deskew':11s} {'prior':5s} {'ATE first':>10s} {'ATE SE3':>9s} "
            f"{'final':>7s} {'max':>7s} {'reg':>6s} {'fit':>5s} {'KISS s':>7s} {'loop s':>7s}"
        )
        lines = [header, "-" * len(header)]
        for r in rows:
            lines.append(
                f"{r['run']:4s} {r['sweeps']:9s} {'on' if r['kiss_deskew'] else 'off':11s} "
                f"{'yes' if r['odometry_prior'] else 'no':5s} {r['ate_rmse_first_m']:10.3f} "
                f"{r['ate_rmse_se3_m']:9.3f} {r['final_error_m']:7.3f} {r['max_error_m']:7.3f} "
                f"{r['registered']:>3d}/{r['n_sweeps']:<2d} {r['mean_fitness']:5.2f} {r['kiss_s']:7.2f} "
                f"{r['loop_s']:7.2f}"
            )
        lines.append(
            f"{'odom':4s} {'(wheels)':9s} {'':11s} {'':5s} {odom['ate_rmse_first_m']:10.3f} "
            f"{odom['ate_rmse_se3_m']:9.3f} {odom['final_error_m']:7.3f} {odom['max_error_m']:7.3f}"
        )
        print()
        print(
            f"{m.path}: {len(t_ref)} sweeps over {t_ref[-1] - t_ref[0]:.0f} s, {dist:.1f} m between the first "
            f"and last sweep (ground truth); errors in m, translations at the sweeps' t_ref"
        )
        print("\n".join(lines))
        figures = {
            "world": args.world if args.bag is None else None,
            "bag": repo_path(bag) if args.bag else None,
            "duration_s": args.duration if args.bag is None else None,
            "laps": args.laps if args.bag is None else None,
            "n_sweeps": len(t_ref),
            "distance_m": dist,
            "kiss_config": cfg.kiss.model_dump(),
            "alignment": {
                "first": "first pose aligned to the ground truth at its t_ref",
                "se3": "best-fit rotation + translation of the positions (Umeyama, no scale)",
            },
            "assembly_s": assembly_s,
            "wheel_odometry": odom,
            "runs": rows,
            "peak_rss_mb": peak_rss_mb(),
            "table": lines,
        }
        if sim_summary is not None:
            figures["simulation"] = {
                k: sim_summary.get(k)
                for k in ("duration_s", "distance_m", "collisions", "final_odom_error_m")
            }
        path = write_results("deskew_compare", figures)
        print(f"-> {path}")
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
