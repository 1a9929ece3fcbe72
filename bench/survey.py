"""Survey deliverables on the built-in mine against its known answers (issue 21's acceptance).

Two simulated surveys of the whole mine network (``data/routes/mine_network.yaml``): A of the mine
as built, B of the mine after :class:`muqi_graph.sim.worlds.MineChange` (one wall 5 cm into the
void over 10 m, the south face 2 m further), its route's south dead end moved on with the face.
Both are processed by ``muqi process`` with the default configuration, then:

* sections every 1 m along the centreline found in A's mesh, cut in A's mesh and in the true mesh
  at the same stations (both in the world frame, A placed by the bag's ``T_world_odom``): area
  error median and p95, width and height error median; void volume by sections of both (and
  against the true mesh's closed solid);
* over/underbreak of A's mesh and of the true mesh against a design 0.2 m narrower than the
  drift (3.6 m for 4.0 m) laid along the drifts' design centrelines: the median overbreak per
  wall and the m3 against the true mesh's (its rough walls: not exactly the nominal 0.2 m); A
  placed by the rigid fit of its trajectory to the truth (as a tie to survey control places it),
  and as placed by the start pose alone;
* ``muqi survey compare runA runB``: the M3C2 change on the moved wall (true -5 cm) and elsewhere
  (true 0), the face advance in m and m3 against the truth of the two true meshes.

``python -m bench.survey [--work DIR] [--reuse] [--seed N]`` prints the figures and writes
``bench/results/survey.json`` (``survey_seedN.json`` for A's seed N, B's N + 1). About 60 minutes on 2 cores, most of it ``muqi process``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import ROOT, Runner, StageFailed, bench_command, write_results

NAME = "survey"
ROUTE = ROOT / "data" / "routes" / "mine_network.yaml"
ROUTE_STOP_M = 0.5  # the route's cross-cut waypoints stand this far before a drift's end
DURATION_S = 3600
CHANGE = {"face_advance_m": 2.0, "wall_shift_m": 0.05}
DESIGN_WIDTH_M = 3.6  # the built-in drift is 4.0 m wide: 0.2 m of overbreak on each wall
TARGETS = {
    "area_error_median": 0.01,
    "area_error_p95": 0.03,
    "width_height_error_median_m": 0.02,
    "volume_error": 0.01,
    "overbreak_per_wall_tol_m": 0.01,
    "overbreak_m3_error": 0.02,
    "moved_wall_m3c2_m": -0.05,
    "moved_wall_tol_m": 0.01,
    "stable_within_m": 0.02,
    "stable_share": 0.95,
    "advance_tol_m": 0.1,
    "advance_m3_error": 0.05,
}


def _resurvey_route(path: Path) -> Path:
    """The network route with the south dead end's waypoint moved on with the face (a resurvey
    drives as close to the face as it is now), written to ``path``."""
    import yaml

    from muqi_graph.sim.worlds import _MINE_DRIFTS

    a, b = (np.asarray(p, dtype=float) for p in _MINE_DRIFTS["south_crosscut"])
    u = (b - a) / np.linalg.norm(b - a)
    old_end = b - ROUTE_STOP_M * u  # the route's dead-end waypoint
    points = yaml.safe_load(ROUTE.read_text())["waypoints"]
    moved = []
    for p in points:
        q = np.asarray(p, dtype=float)
        if np.linalg.norm(q - old_end) < 0.01:
            q = q + CHANGE["face_advance_m"] * u
        moved.append([round(float(q[0]), 3), round(float(q[1]), 3)])
    if moved == points:
        raise StageFailed(f"{ROUTE}: no waypoint {ROUTE_STOP_M} m before the south end to move")
    path.write_text(yaml.safe_dump({"waypoints": moved}, default_flow_style=None))
    return path


def _world_mesh(world: Any, path: Path) -> Path:
    from muqi_graph.recon.export import write_mesh_ply

    write_mesh_ply(path, world.vertices, world.triangles)
    return path


def _placements(run: Path, bag: Path) -> dict[str, np.ndarray]:
    """World from the run's odom frame (4, 4): ``placed`` by the bag's ``T_world_odom`` (the start
    pose alone: the map's heading and drift errors count), ``fitted`` by the rigid fit of the
    trajectory onto the ground truth (what a tie to survey control does: the map's own worth)."""
    from muqi_graph.eval.align import trajectory_alignment
    from muqi_graph.eval.sources import load_trajectory, read_bag_truth, transform

    truth = read_bag_truth(bag)
    T = truth.T_world_odom
    if T is None or truth.trajectory is None:
        raise StageFailed(f"{bag}: no ground truth or no T_world_odom in its events")
    est = load_trajectory(run / "trajectory_tum.txt")
    fit = trajectory_alignment(est, transform(truth.trajectory, np.linalg.inv(T)), T)
    return {"placed": np.asarray(T), "fitted": fit.T_world_fit}


def _placed(run: Path, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run folder's mesh (V, F) and trajectory in the world frame, moved by ``T`` (4, 4)."""
    from muqi_graph.survey.run_inputs import MESH, TRAJECTORY, read_run

    r = read_run(run, require=(MESH, TRAJECTORY), read=(MESH, TRAJECTORY))

    def move(p: np.ndarray) -> np.ndarray:
        return np.asarray(p, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]

    return move(r.V), np.asarray(r.F), move(r.trajectory)


def _section_figures(V: np.ndarray, F: np.ndarray, traj: np.ndarray, true_world: Any) -> dict:
    from dataclasses import replace

    from muqi_graph.survey.centreline import centreline_from_mesh
    from muqi_graph.survey.sections import cut_sections
    from muqi_graph.survey.volumes import closed_mesh_volume, volume_by_sections

    t0 = time.perf_counter()
    line = centreline_from_mesh(V, F, traj)
    stations = line.stations(1.0)
    got = cut_sections(V, F, stations)
    true = cut_sections(true_world.vertices, true_world.triangles, stations)
    wall = time.perf_counter() - t0
    both = [(g, t) for g, t in zip(got, true, strict=True) if g.complete and t.complete]
    area = np.array([abs(g.area - t.area) / t.area for g, t in both])
    width = np.array([abs(g.width - t.width) for g, t in both])
    height = np.array([abs(g.height - t.height) for g, t in both])
    # volumes: each section's part in its branch's plan cell
    vst, vgot, vtrue = stations, got, true
    vol_got = volume_by_sections(vgot, vst)
    vol_true = volume_by_sections(vtrue, vst)
    # like for like: both integrated over the sections whose cell part is had in both, the rest
    # bridged alike
    nan = float("nan")
    ok = [
        bool(np.isfinite(g.cell_area) and np.isfinite(t.cell_area))
        for g, t in zip(vgot, vtrue, strict=True)
    ]
    same_got = volume_by_sections(
        [g if k else replace(g, cell_area=nan) for g, k in zip(vgot, ok, strict=True)], vst
    )
    same_true = volume_by_sections(
        [t if k else replace(t, cell_area=nan) for t, k in zip(vtrue, ok, strict=True)], vst
    )
    closed_true = closed_mesh_volume(true_world.vertices, true_world.triangles)
    closed_got = closed_mesh_volume(V, F)
    return {
        "centreline_length_m": round(float(line.length_m), 2),
        "stations": len(stations),
        "sections_compared": len(both),
        "incomplete_recon": sum(not g.complete for g in got),
        "incomplete_true": sum(not t.complete for t in true),
        "cell_missing_recon": sum(not np.isfinite(g.cell_area) for g in vgot),
        "cell_missing_true": sum(not np.isfinite(t.cell_area) for t in vtrue),
        "area_error_median": float(np.median(area)),
        "area_error_p95": float(np.percentile(area, 95)),
        "width_error_median_m": float(np.median(width)),
        "height_error_median_m": float(np.median(height)),
        "volume_by_sections_m3": round(vol_got.volume_m3, 2),
        "true_volume_by_sections_m3": round(vol_true.volume_m3, 2),
        "volume_error": abs(same_got.volume_m3 - same_true.volume_m3) / same_true.volume_m3,
        "volume_by_sections_same_m3": round(same_got.volume_m3, 2),
        "true_volume_by_sections_same_m3": round(same_true.volume_m3, 2),
        "volume_error_each_as_cut": abs(vol_got.volume_m3 - vol_true.volume_m3)
        / vol_true.volume_m3,
        "volume_error_vs_true_closed": (
            abs(vol_got.volume_m3 - closed_true) / closed_true if closed_true else None
        ),
        "closed_mesh_volume_m3": closed_got,
        "true_closed_mesh_volume_m3": closed_true,
        "true_sections_vs_closed": (
            abs(vol_true.volume_m3 - closed_true) / closed_true if closed_true else None
        ),
        "signed_vs_true_closed": (
            (vol_got.volume_m3 - closed_true) / closed_true if closed_true else None
        ),
        "true_signed_vs_closed": (
            (vol_true.volume_m3 - closed_true) / closed_true if closed_true else None
        ),
        "wall_s": round(wall, 1),
    }


def _overbreak_figures(V: np.ndarray, F: np.ndarray, true_world: Any) -> dict:
    """Over/underbreak of the run's mesh and of the true mesh against a design 0.2 m narrower,
    laid along the drifts' design centrelines (the plan the mine was driven to), at the same
    stations; a section counts only where it is complete in both meshes."""
    from dataclasses import replace

    from muqi_graph.sim.worlds import _MINE_DRIFTS
    from muqi_graph.survey.centreline import centreline_from_polylines
    from muqi_graph.survey.design import Design, DesignProfile, design_rings
    from muqi_graph.survey.overbreak import branch_lengths, overbreak_rows, overbreak_totals
    from muqi_graph.survey.sections import cut_sections

    stations = centreline_from_polylines(dict(_MINE_DRIFTS)).stations(1.0)
    design = Design(DesignProfile(width_m=DESIGN_WIDTH_M, wall_height_m=3.5, back_height_m=4.2))
    rings = design_rings(design, stations)
    got = cut_sections(V, F, stations)
    true = cut_sections(true_world.vertices, true_world.triangles, stations)
    # a section counts where it is complete in both meshes (its cell part: where that is had)
    both = [g.complete and t.complete for g, t in zip(got, true, strict=True)]
    cell = [
        bool(np.isfinite(g.cell_area) and np.isfinite(t.cell_area))
        for g, t in zip(got, true, strict=True)
    ]
    nan = float("nan")

    def keep(x: Any, full: bool, part: bool) -> Any:
        return replace(x, complete=x.complete and full, cell_area=x.cell_area if part else nan)

    got = [keep(x, a, b) for x, a, b in zip(got, both, cell, strict=True)]
    true = [keep(x, a, b) for x, a, b in zip(true, both, cell, strict=True)]
    lengths = branch_lengths(stations)
    g, t = (
        overbreak_totals(overbreak_rows(c, rings, stations.cell), lengths, stations)
        for c in (got, true)
    )
    return {
        "design_width_m": DESIGN_WIDTH_M,
        "stations": len(stations),
        "sections_compared": int(sum(both)),
        "cell_parts_compared": int(sum(cell)),
        "overbreak_median_left_m": g.left_median_overbreak_m,
        "overbreak_median_right_m": g.right_median_overbreak_m,
        "overbreak_mean_left_m": g.left_mean_overbreak_m,
        "overbreak_mean_right_m": g.right_mean_overbreak_m,
        "true_overbreak_median_left_m": t.left_median_overbreak_m,
        "true_overbreak_median_right_m": t.right_median_overbreak_m,
        "overbreak_m3": g.overbreak_m3,
        "true_overbreak_m3": t.overbreak_m3,
        "overbreak_m3_error": abs(g.overbreak_m3 - t.overbreak_m3) / t.overbreak_m3,
        "underbreak_m3": g.underbreak_m3,
        "true_underbreak_m3": t.underbreak_m3,
    }


def _change_figures(out: Path, bag_a: Path) -> dict:
    """Score ``muqi survey compare``'s change.csv (run A's frame) against the true change."""
    from muqi_graph.eval.sources import read_bag_truth
    from muqi_graph.sim.worlds import MineChange, mine_wall_shift

    T = read_bag_truth(bag_a).T_world_odom
    rows = list(csv.DictReader(open(out / "change.csv", encoding="utf-8")))
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    d = np.array([float(r["distance"]) for r in rows])
    w = xyz @ T[:3, :3].T + T[:3, 3]
    shift = mine_wall_shift(w[:, :2], MineChange(**CHANGE))
    wall_band = (w[:, 2] > 0.5) & (w[:, 2] < 3.0)
    moved = wall_band & np.isclose(shift, CHANGE["wall_shift_m"]) & np.isfinite(d)
    summary = json.loads((out / "change.json").read_text())
    adv = summary.get("face_advance", {})
    # stable: no wall shift and away from the advanced face (3 m around the south face's ends)
    from muqi_graph.sim.worlds import _MINE_DRIFTS

    face = np.asarray(_MINE_DRIFTS["south_crosscut"][1])
    far_face = np.linalg.norm(w[:, :2] - face, axis=1) > 3.0 + CHANGE["face_advance_m"]
    stable = (shift == 0) & far_face & np.isfinite(d)
    return {
        "core_points": len(d),
        "registration": summary.get("alignment"),
        "moved_wall_points": int(moved.sum()),
        "moved_wall_median_m": float(np.median(d[moved])) if moved.any() else None,
        "stable_points": int(stable.sum()),
        "stable_share_within_2cm": float(np.mean(np.abs(d[stable]) <= 0.02)),
        "advance_m": adv.get("advance_m"),
        "advance_m3": adv.get("volume_m3"),
    }


def _true_advance_m3() -> float:
    """Volume the face advance added to the true void: the two true meshes' closed volumes."""
    from muqi_graph.sim.worlds import MineChange, build_mine
    from muqi_graph.survey.volumes import closed_mesh_volume

    a = build_mine(0)
    b = build_mine(0, MineChange(face_advance_m=CHANGE["face_advance_m"]))
    va = closed_mesh_volume(a.vertices, a.triangles)
    vb = closed_mesh_volume(b.vertices, b.triangles)
    if va is None or vb is None:
        raise StageFailed("the true mine meshes are not closed")
    return vb - va


def _verdicts(f: dict[str, Any]) -> dict[str, bool]:
    s, o, c = f["sections"], f["overbreak"], f["change"]
    t = TARGETS
    verdicts = {
        "area_median": s["area_error_median"] <= t["area_error_median"],
        "area_p95": s["area_error_p95"] <= t["area_error_p95"],
        "width_height": max(s["width_error_median_m"], s["height_error_median_m"])
        <= t["width_height_error_median_m"],
        # like for like and against the true mesh's closed solid (the stricter reading)
        "volume": max(s["volume_error"], s["volume_error_vs_true_closed"] or 0.0)
        <= t["volume_error"],
        # against the true mesh's walls at the same stations, as the areas and volumes are: the
        # rough rock of this mine stands 3-6 mm outside the nominal 0.2 m (docs/survey.md)
        "overbreak_per_wall": max(
            abs(o["overbreak_median_left_m"] - o["true_overbreak_median_left_m"]),
            abs(o["overbreak_median_right_m"] - o["true_overbreak_median_right_m"]),
        )
        <= t["overbreak_per_wall_tol_m"],
        "overbreak_m3": o["overbreak_m3_error"] <= t["overbreak_m3_error"],
        "moved_wall": c["moved_wall_median_m"] is not None
        and abs(c["moved_wall_median_m"] - t["moved_wall_m3c2_m"]) <= t["moved_wall_tol_m"],
        "stable": c["stable_share_within_2cm"] >= t["stable_share"],
        "advance_m": c["advance_m"] is not None
        and abs(c["advance_m"] - CHANGE["face_advance_m"]) <= t["advance_tol_m"],
        "advance_m3": c["advance_m3"] is not None
        and abs(c["advance_m3"] - f["true_advance_m3"]) / f["true_advance_m3"]
        <= t["advance_m3_error"],
    }
    return {k: bool(v) for k, v in verdicts.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a temp dir)")
    ap.add_argument("--reuse", action="store_true", help="reuse bags and runs in --work")
    ap.add_argument(
        "--seed", type=int, default=0, help="survey A's seed; B's is the next (default 0)"
    )
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="muqi-survey-"))
    work.mkdir(parents=True, exist_ok=True)
    r = Runner(work, args.reuse)
    from muqi_graph.sim.worlds import MineChange, build_mine

    world_a = build_mine(0)
    world_b = build_mine(0, MineChange(**CHANGE))
    mesh_b = _world_mesh(world_b, work / "mine_changed.ply")
    x, y, yaw = world_b.start_pose
    bag_a, bag_b, run_a, run_b = (work / n for n in ("bagA", "bagB", "runA", "runB"))
    route_b = _resurvey_route(work / "route_b.yaml")
    common = ["--duration", str(DURATION_S), "--force"]
    t0 = time.perf_counter()
    try:
        r.muqi(
            [
                "simulate",
                "--world",
                "mine",
                "--route",
                str(ROUTE),
                "--seed",
                str(args.seed),
                "-o",
                str(bag_a),
            ]
            + common,
            "simA",
            bag_a,
        )
        r.muqi(
            [
                "simulate", "--world", str(mesh_b), "--start", str(x), str(y),
                str(np.degrees(yaw)), "--route", str(route_b), "--seed", str(args.seed + 1), "-o", str(bag_b),
                *common,
            ],
            "simB",
            bag_b,
        )  # fmt: skip
        r.muqi(["process", str(bag_a), "-o", str(run_a), "--force"], "procA", run_a)
        r.muqi(["process", str(bag_b), "-o", str(run_b), "--force"], "procB", run_b)
        compare = work / "compare"
        r.muqi(
            ["survey", "compare", str(run_a), str(run_b), "-o", str(compare), "--force"], "compare"
        )
        r.muqi(
            ["survey", "sections", str(run_a), "-o", str(work / "sectionsA"), "--force"], "sections"
        )
    except StageFailed as exc:
        print(f"FAILED: {exc}", file=sys.stderr)
        return 1
    places = _placements(run_a, bag_a)
    V, F, traj = _placed(run_a, places["placed"])
    refit = places["fitted"] @ np.linalg.inv(places["placed"])
    Vf = V @ refit[:3, :3].T + refit[:3, 3]
    figures: dict[str, Any] = {
        "sections": _section_figures(V, F, traj, world_a),
        "overbreak": _overbreak_figures(Vf, F, world_a),
        "overbreak_as_placed": _overbreak_figures(V, F, world_a),
        "change": _change_figures(work / "compare", bag_a),
        "true_advance_m3": _true_advance_m3(),
        "seeds": {"A": args.seed, "B": args.seed + 1},
        "missions": {
            n: json.loads((run / "metrics.json").read_text()).get("duration_s")
            for n, run in (("A", run_a), ("B", run_b))
        },
    }
    figures["verdicts"] = _verdicts(figures)
    figures["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(figures, indent=2, default=float))
    name = NAME if args.seed == 0 else f"{NAME}_seed{args.seed}"
    write_results(name, {"command": bench_command(NAME, argv), "targets": TARGETS, **figures})
    return 0 if all(figures["verdicts"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
