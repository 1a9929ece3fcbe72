"""Reconstruction accuracy, completeness, speed and memory against the simulator's world meshes.

For each mission (default: one lap of the basement survey route, a 5-minute and a 20-minute
basement mission for the speed target and the growth ratios, and the mine survey; all at the default
survey speed, 0.1 m/s), beams are placed with the simulator's ground-truth trajectory
(world frame), or with a run folder's trajectory (``--run WORLD=RUN``: ``RUN/trajectory_tum.txt``,
odom frame, mapped to the world with the bag's ``T_world_odom``), reconstructed with the default
:class:`ReconConfig`, and compared with the world mesh:

* cloud-to-mesh distance of every cloud point (open3d ``RaycastingScene.compute_distance``):
  RMS, mean, p50, p95, max;
* completeness: 200 000 points sampled uniformly (by area) on the true surface; a sample was
  *seen* when some laser position of the mission (one per scan) lies within 6 m (the A2's range)
  of it with a clear line of sight (a ray cast from that laser position reaches the sample within
  1 cm; up to 16 nearest laser positions are tried) and an incidence below 80 deg (the simulator's
  grazing dropout starts there); completeness is the fraction of seen samples within 5 cm of a
  cloud point; ``completeness_resolvable`` is the same for samples seen from within the range at
  which the lidar's angular step (1 deg) is at most the tolerance times sqrt(2) (4.05 m for 5 cm):
  beyond it even a perfect single pass leaves gaps wider than the tolerance;
  (``completeness_mesh``: the same within 5 cm of the reconstructed mesh, which bridges the gaps
  between the nodding lidar's scan lines where the mine's sampling is sparser than 5 cm);
* mesh-to-truth: distance of 200 000 points sampled on the mesh, p95 (and RMS);
* timings of fusion (beam placement included), cleaning (surface fit, filters) and meshing, and
  the peak resident memory of a fresh process that reads the bag and reconstructs (bag reading
  included; reported beside the process's memory after reading).

Each mission runs in its own process (peak memory is per process). Missing bags are simulated
first with the exact commands below. Writes bench/results/recon_accuracy.json.

    .venv/bin/python -m bench.recon_accuracy [--bags /tmp/muqi-recon] [--only basement,basement5,mine,basement20]
        [--run basement=runs/basement]

Bags: ``muqi simulate --world basement --duration 1200 -o BAGS/basement`` (the lap ends the mission),
``muqi simulate --world basement --laps 2 --duration 300 -o BAGS/basement5``,
``muqi simulate --world basement --laps 6 --duration 1200 -o BAGS/basement20``,
``muqi simulate --world mine --duration 2400 -o BAGS/mine`` (the route ends the mission), and for
comparison the mine at the thesis' 0.3 m/s: ``muqi --config BAGS/mine_thesis_speed.yaml simulate --world
mine --duration 700 -o BAGS/mine_thesis_speed`` (the yaml sets ``controller.cruise_speed: 0.3``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import RESULTS, ROOT, git_revision, peak_rss_mb, repo_path, write_results
from muqi_graph.eval.map_metrics import COMPLETE_WITHIN, SAMPLES, SEEN_MAX_INCIDENCE_DEG, SEEN_RANGE

MISSIONS = {
    "basement": ("basement", ["--duration", "1200"]),
    "basement5": ("basement", ["--laps", "2", "--duration", "300"]),
    "basement20": ("basement", ["--laps", "6", "--duration", "1200"]),
    "mine": ("mine", ["--duration", "2400"]),
    # the mine at the thesis' 0.3 m/s instead of the survey speed: sparser walls (see README)
    "mine_thesis_speed": ("mine", ["--duration", "700"]),
}
MISSION_CONFIG = {
    "mine_thesis_speed": "controller: {cruise_speed: 0.3}\n"
}  # written to BAGS/KEY.yaml, passed as --config


def _pose_stream_from_run(run: Path, mission):  # noqa: ANN001, ANN202
    from muqi_graph.backend.ingest import PoseStream
    from muqi_graph.io.trajectory import read_tum

    t, xyz, quat = read_tum(run / "trajectory_tum.txt")
    return PoseStream(t - mission.t0_ns / 1e9, xyz, quat, "odom")


def _world_from_odom(mission) -> np.ndarray:  # noqa: ANN001
    ev = mission.start_event() or {}
    T = ev.get("T_world_odom", {"x": 0.0, "y": 0.0, "z": 0.0, "yaw": 0.0})
    c, s = np.cos(T["yaw"]), np.sin(T["yaw"])
    M = np.eye(4)
    M[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    M[:3, 3] = [T["x"], T["y"], T.get("z", 0.0)]
    return M


def child(bag: Path, world_name: str, run: Path | None) -> dict:
    """Reconstruct one mission and measure it (runs in its own process)."""
    import open3d as o3d

    from muqi_graph.backend.ingest import read_mission
    from muqi_graph.eval.map_metrics import MeshScene, completeness, sample_surface, seen_mask
    from muqi_graph.recon import ReconConfig, reconstruct_scans
    from muqi_graph.sim.world import builtin_world

    m = read_mission(bag)
    rss_read = peak_rss_mb()
    T_bm = m.static_tf[("base_link", "tilt_motor")]
    d = float(m.static_tf[("tilt_link", "laser")][2, 3])
    poses = m.ground_truth if run is None else _pose_stream_from_run(run, m)
    cfg = ReconConfig()
    t0 = time.perf_counter()
    r = reconstruct_scans(m.scans, poses, m.tilt_t, m.tilt, T_bm, d, cfg)
    wall = time.perf_counter() - t0
    rss_peak = peak_rss_mb()
    pts, mv = r.points, r.mesh_vertices
    if run is not None:  # odom -> world for the comparison
        M = _world_from_odom(m)
        pts = pts @ M[:3, :3].T + M[:3, 3]
        mv = mv @ M[:3, :3].T + M[:3, 3]

    w = builtin_world(world_name)
    scene = MeshScene(w.vertices, w.triangles)
    dist = scene.distance
    dc = dist(pts)
    # completeness (definitions in muqi_graph/eval/map_metrics.py)
    samples, snorm = sample_surface(w.vertices, w.triangles, SAMPLES, seed=0)
    # laser positions, one per scan, in the world frame (ground truth poses + motor offset)
    from muqi_graph.backend.beams import interpolate_poses

    R, p = interpolate_poses(m.ground_truth, m.scans.t)
    laser = p + np.einsum("pij,j->pi", R, T_bm[:3, 3])
    seen = seen_mask(samples, snorm, laser, scene, SEEN_RANGE, SEEN_MAX_INCIDENCE_DEG)
    complete = (
        completeness(samples[seen], pts, (COMPLETE_WITHIN,))[f"{COMPLETE_WITHIN:g}"]
        if seen.any()
        else float("nan")
    )
    # the same within the range where the lidar's angular step can sample the tolerance at all
    # (two beams one step apart at range r are r * step apart; a sample midway is within the
    # tolerance of one of them in both directions only if r * step <= tolerance * sqrt(2))
    lidar = (m.start_event() or {}).get("config", {}).get("lidar", {})
    step = 2.0 * np.pi / float(lidar.get("beams_per_turn", 360))
    resolvable_range = min(SEEN_RANGE, COMPLETE_WITHIN * np.sqrt(2.0) / step)
    seen_r = seen_mask(samples, snorm, laser, scene, resolvable_range, SEEN_MAX_INCIDENCE_DEG)
    complete_r = (
        completeness(samples[seen_r], pts, (COMPLETE_WITHIN,))[f"{COMPLETE_WITHIN:g}"]
        if seen_r.any()
        else float("nan")
    )
    # mesh to truth
    mesh_fig: dict = {}
    if len(r.mesh_triangles):
        d_mesh = MeshScene(mv, r.mesh_triangles).distance(samples[seen])
        mesh_fig["completeness_mesh"] = float(np.mean(d_mesh <= COMPLETE_WITHIN))
        om = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(mv), o3d.utility.Vector3iVector(r.mesh_triangles)
        )
        ms = np.asarray(om.sample_points_uniformly(SAMPLES).points)
        dm = dist(ms)
        mesh_fig |= {
            "mesh_p95_m": float(np.percentile(dm, 95)),
            "mesh_rms_m": float(np.sqrt(np.mean(dm**2))),
            "mesh_p50_m": float(np.percentile(dm, 50)),
            "mesh_triangles": int(len(r.mesh_triangles)),
            "mesh_watertight": bool(r.stats["mesh"]["watertight"]),
            "mesh_depth": r.stats["mesh"].get("depth"),
        }
    from muqi_graph.eval.dimensions import plan_dimension_checks

    plan_dims = plan_dimension_checks(pts, world_name, cfg.plan_height, cfg.plan_thickness)
    return {
        "plan_dimensions": plan_dims,
        "bag": repo_path(bag),
        "world": world_name,
        "trajectory": "ground_truth" if run is None else repo_path(run),
        "duration_s": float(m.scans.t[-1] - m.scans.t[0]),
        "beams": int(r.stats["beams_in"]),
        "points": int(len(pts)),
        "rms_m": float(np.sqrt(np.mean(dc**2))),
        "mean_m": float(dc.mean()),
        "p50_m": float(np.percentile(dc, 50)),
        "p95_m": float(np.percentile(dc, 95)),
        "max_m": float(dc.max()),
        "completeness": complete,
        "seen_fraction": float(seen.mean()),
        "completeness_resolvable": complete_r,
        "resolvable_range_m": float(resolvable_range),
        "seen_resolvable_fraction": float(seen_r.mean()),
        **mesh_fig,
        "t_fusion_s": r.timings["fusion"],
        "t_clean_s": r.timings["clean"],
        "t_mesh_s": r.timings.get("mesh", 0.0),
        "t_total_s": wall,
        "rss_after_read_mb": rss_read,
        "rss_peak_mb": rss_peak,
        "stats": r.stats,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", type=Path, default=Path("/tmp/muqi-recon"))
    ap.add_argument("--only", default="basement,basement5,mine,basement20")
    ap.add_argument(
        "--run", action="append", default=[], help="WORLDKEY=RUN: use RUN/trajectory_tum.txt"
    )
    ap.add_argument("--child", nargs=3, metavar=("BAG", "WORLD", "RUN"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        bag, world, run = args.child
        print(json.dumps(child(Path(bag), world, None if run == "-" else Path(run))))
        return
    runs = dict(kv.split("=", 1) for kv in args.run)
    results = {}
    old = RESULTS / "recon_accuracy.json"
    if (
        old.exists()
    ):  # keep the missions not rerun this time (those that say which revision made them)
        results = {
            k: v
            for k, v in json.loads(old.read_text()).get("figures", {}).get("missions", {}).items()
            if k in MISSIONS and "revision" in v
        }
    for key in args.only.split(","):
        world, sim_args = MISSIONS[key]
        bag = args.bags / key
        if not bag.exists():
            pre: list[str] = []
            if key in MISSION_CONFIG:
                conf = args.bags / f"{key}.yaml"
                conf.write_text(MISSION_CONFIG[key])
                pre = ["--config", str(conf)]
            cmd = [
                sys.executable,
                "-m",
                "cli.main",
                *pre,
                "simulate",
                "--world",
                world,
                *sim_args,
                "-o",
                str(bag),
            ]
            print("simulating:", " ".join(cmd[2:]), flush=True)
            subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "bench.recon_accuracy",
                "--child",
                str(bag),
                world,
                runs.get(key, "-"),
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"{key}: child failed")
        results[key] = json.loads(proc.stdout.strip().splitlines()[-1]) | {
            "revision": git_revision()
        }
        rr = results[key]
        print(
            f"{key:11s} {rr['duration_s']:6.0f}s {rr['beams']:9d} beams {rr['points']:8d} pts  "
            f"rms {rr['rms_m'] * 100:.2f} cm  mean {rr['mean_m'] * 100:.2f}  p50 {rr['p50_m'] * 100:.2f}  "
            f"p95 {rr['p95_m'] * 100:.2f}  max {rr['max_m'] * 100:.1f}  complete {rr['completeness'] * 100:.1f} % "
            f"(within {rr['resolvable_range_m']:.2f} m: {rr['completeness_resolvable'] * 100:.1f} %; mesh {rr.get('completeness_mesh', float('nan')) * 100:.1f} %)  "
            f"mesh p95 {rr.get('mesh_p95_m', float('nan')) * 100:.2f} cm  "
            f"fusion {rr['t_fusion_s']:.1f} s clean {rr['t_clean_s']:.1f} s mesh {rr['t_mesh_s']:.1f} s  "
            f"peak {rr['rss_peak_mb']:.0f} MB",
            flush=True,
        )
        for d in rr.get("plan_dimensions", []):
            err = (
                "not measured: " + d.get("why", "")
                if d["measured_m"] is None
                else f"error {d['error_m'] * 100:+.2f} cm"
            )
            print(
                f"    plan slice z={d['slice_height_m']:.2f} m  {d['name']:15s} true {d['nominal_m']:.3f} m  {err}",
                flush=True,
            )
    figures: dict = {
        "missions": results,
        "definitions": {
            "seen": f"a laser position within {SEEN_RANGE} m, clear line of sight, incidence "
            f"< {SEEN_MAX_INCIDENCE_DEG} deg",
            "complete_within_m": COMPLETE_WITHIN,
            "seen_resolvable": "the same within tolerance * sqrt(2) / angular step of the lidar",
            "samples": SAMPLES,
        },
        "targets": {
            "rms_m": 0.015,
            "completeness": 0.95,
            "mesh_p95_m": 0.05,
            "t_total_5min_s": 30,
            "rss_5min_mb": 2048,
        },
    }
    if "basement5" in results and "basement20" in results:
        a, b = results["basement5"], results["basement20"]
        figures["growth_5_to_20_min"] = {
            k: b[k] / a[k]
            for k in (
                "duration_s",
                "beams",
                "points",
                "t_fusion_s",
                "t_clean_s",
                "t_mesh_s",
                "t_total_s",
                "rss_peak_mb",
            )
        }
        g = figures["growth_5_to_20_min"]
        print("growth 5 -> 20 min: " + "  ".join(f"{k} x{v:.2f}" for k, v in g.items()))
    print("wrote", write_results("recon_accuracy", figures))


if __name__ == "__main__":
    main()
