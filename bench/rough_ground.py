"""Issue 20's acceptance bench, rough ground: the SubT cave models, a composed cave and the ramp.

Cases (``--cases``, default all): each SubT model alone (``../shared/data/worlds/subt/*.dae``:
cave_straight_80m, cave_L_20m, cave_3way_20m, tunnel_tile_1; skipped, saying so, where the folder
is absent), the composed cave ``data/worlds/subt_cave_150m.yaml`` (237 m of centre line), and the
built-in ``ramp`` world. For each, every stage a ``muqi`` command in its own process:

1. ``muqi explore --world W -o BAG --json`` (default configuration; ``--time-budget`` only where
   the bench is given one): collisions, home error (ground truth), the known area. The share of
   the *traversable floor* observed is not in the explore summary: the bench computes it from
   the bag's last ``/map`` (cells not unknown, placed in the world by the bag's ``T_world_odom``,
   so the PF's own drift is not corrected) over the world's traversable floor: 5 cm cells where
   :meth:`World.floor_heights` finds a floor with 0.5 m of headroom, sloping at most 15 deg
   (over 10 cm), farther than the robot's collision radius from any other cell, connected to
   the start.
2. ``muqi process BAG -o RUN``: the sweep ATE (``RUN/metrics.json`` accuracy, SE(3)-aligned).
3. ``muqi evaluate map RUN/cloud.ply TRUTH --bag BAG --json`` (TRUTH: the world's surface
   without its end caps, written by :meth:`World.save`): cloud-to-mesh RMS as placed by the
   bag's ``T_world_odom``, completeness of the seen surface within 5 cm.
4. The ramp only: each level's floor height from the cloud as placed (the median z of the
   points within 0.3 m of the level's true floor, 1 m inside its ends and 0.5 m off the walls)
   against the true height (``ramp`` dimensions ``lower_floor_z``, ``upper_floor_z``).

Targets (issue 20): caves: 0 collisions, >= 95 % of the traversable floor observed, home within
0.2 m, cloud RMS as placed <= 2 cm, completeness >= 90 % within 5 cm; ramp: ATE <= 3 cm, each
level's floor within 2 cm. A failing command is recorded with its error line and the stages
that need its output are skipped; the bench carries on with the next case and always writes
``bench/results/rough_ground.json`` (atomically; ``--name`` changes the file name).

    .venv/bin/python -m bench.rough_ground [--cases ramp,cave_L_20m,...] [--time-budget S]
        [--work DIR] [--keep] [--reuse] [--name rough_ground]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import ROOT, SHARED, Runner, StageFailed, bench_command, json_out, write_results

NAME = "rough_ground"
SUBT = SHARED / "data" / "worlds" / "subt"
SUBT_MODELS = ("cave_straight_80m", "cave_L_20m", "cave_3way_20m", "tunnel_tile_1")
COMPOSED = ROOT / "data" / "worlds" / "subt_cave_150m.yaml"
ALL_CASES = (*SUBT_MODELS, "subt_cave_150m", "ramp")
TARGETS = {
    "collisions": 0,
    "floor_observed_min": 0.95,
    "home_error_max_m": 0.2,
    "cloud_rms_max_m": 0.02,
    "completeness_5cm_min": 0.90,
    "ramp_ate_max_m": 0.03,
    "ramp_level_error_max_m": 0.02,
}
CELL = 0.05  # m, the traversable-floor grid (the same as muqi_graph.eval.online's)
HEADROOM = 0.5  # m
MAX_SLOPE_DEG = 15.0


def _world_arg(case: str) -> list[str]:
    if case in SUBT_MODELS:
        return ["--world", str(SUBT / f"{case}.dae")]
    if case == "subt_cave_150m":
        return ["--world", str(COMPOSED)]
    return ["--world", case]


def traversable_floor(world: Any, radius: float) -> tuple[np.ndarray, float, float]:
    """(mask (H, W) bool of traversable 5 cm cells, x0, y0 of the grid's lower-left corner m),
    world frame: floor found, :data:`HEADROOM` free above it, slope <= :data:`MAX_SLOPE_DEG`,
    farther than ``radius`` from any other cell, 8-connected to the start."""
    from scipy import ndimage

    lo, hi = world.bounds()
    x0, y0 = float(lo[0]) - 0.5, float(lo[1]) - 0.5
    W = int(np.ceil((hi[0] + 0.5 - x0) / CELL))
    H = int(np.ceil((hi[1] + 0.5 - y0) / CELL))
    cx = x0 + (np.arange(W) + 0.5) * CELL
    cy = y0 + (np.arange(H) + 0.5) * CELL
    X, Y = np.meshgrid(cx, cy)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    z = world.floor_heights(xy)
    ok = np.isfinite(z)
    head = np.zeros(len(z))
    if ok.any():
        up, _ = world.cast(
            np.column_stack([xy[ok], z[ok] + 0.01]), np.tile([0.0, 0.0, 1.0], (int(ok.sum()), 1))
        )
        head[ok] = up + 0.01
    z = z.reshape(H, W)
    good = ok.reshape(H, W) & (head.reshape(H, W) >= HEADROOM)
    zf = np.where(np.isfinite(z), z, 0.0)
    gy, gx = np.gradient(zf, CELL)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    good &= slope <= MAX_SLOPE_DEG
    good &= ndimage.distance_transform_edt(good, sampling=CELL) > radius
    labels, _ = ndimage.label(good, structure=np.ones((3, 3), int))
    sx, sy, _ = world.start_pose
    r, c = int((sy - y0) / CELL), int((sx - x0) / CELL)
    start = labels[r, c] if 0 <= r < H and 0 <= c < W else 0
    if start == 0:  # the start itself too near a wall: the component nearest to it
        rr, cc = np.nonzero(labels)
        if not len(rr):
            return np.zeros_like(good), x0, y0
        k = int(np.argmin((rr - r) ** 2 + (cc - c) ** 2))
        start = labels[rr[k], cc[k]]
    return labels == start, x0, y0


def floor_observed(bag: Path, world: Any, radius: float) -> dict[str, Any]:
    """The share of the traversable floor known in the bag's last /map (see the docstring)."""
    from muqi_graph.eval.online import _read, coverage_curve  # the bag's /map messages
    from muqi_graph.eval.sources import read_bag_truth

    truth = read_bag_truth(bag)
    maps, _ = _read(bag)
    if not maps or truth.T_world_odom is None:
        return {"not_computed": "no /map or no T_world_odom in the bag"}
    reach = traversable_floor(world, radius)
    curve = coverage_curve(maps, maps[0][0], reach, truth.T_world_odom, step_s=1e9)
    return {
        "traversable_floor_m2": float(reach[0].sum() * CELL * CELL),
        "known_area_m2": float(curve[-1, 1]),
        "floor_observed": float(curve[-1, 2]),
        "definition": "known cells of the last /map (placed by T_world_odom) over the world's "
        f"traversable 5 cm floor cells (headroom {HEADROOM} m, slope <= {MAX_SLOPE_DEG:g} deg, "
        "beyond the collision radius, connected to the start)",
    }


def ramp_levels(cloud: Path, bag: Path, dims: dict[str, float]) -> dict[str, Any]:
    """Each level's floor height from the cloud as placed by the bag's T_world_odom."""
    from muqi_graph.eval.sources import read_bag_truth
    from muqi_graph.recon.export import read_cloud_ply

    T = read_bag_truth(bag).T_world_odom
    M = np.eye(4) if T is None else T
    p = read_cloud_ply(cloud)[0] @ M[:3, :3].T + M[:3, 3]
    hw = 0.5 * dims["drift_width"] - 0.5
    out: dict[str, Any] = {}
    for level, (xa, xb, z_true) in {
        "lower": (1.0, dims["ramp_x0"] - 1.0, dims["lower_floor_z"]),
        "upper": (dims["ramp_x1"] + 1.0, dims["total_length"] - 1.0, dims["upper_floor_z"]),
    }.items():
        sel = (
            (p[:, 0] >= xa)
            & (p[:, 0] <= xb)
            & (np.abs(p[:, 1]) <= hw)
            & (np.abs(p[:, 2] - z_true) <= 0.3)
        )
        z = float(np.median(p[sel, 2])) if sel.sum() >= 30 else math.nan
        out[level] = {
            "true_z_m": z_true,
            "measured_z_m": z,
            "error_m": z - z_true,
            "points": int(sel.sum()),
        }
    return out


def run_case(r: Runner, case: str, time_budget: float | None) -> dict[str, Any]:
    """All the stages of one case; a failed command is recorded, the stages after it skipped."""
    from muqi_graph.config import load_config
    from muqi_graph.sim.world import load_world

    w = r.work / case
    w.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"case": case, "errors": []}
    world_args = _world_arg(case)
    bag = w / "explore"
    try:
        args = ["explore", *world_args, "-o", str(bag), "--json", "--force", "--quiet"]
        if time_budget is not None:
            args += ["--time-budget", f"{time_budget:g}"]
        s = json_out(r.muqi(args, f"{case}-explore", bag))
        res["explore"] = {
            k: s.get(k)
            for k in (
                "duration_s",
                "explore_end_s",
                "distance_m",
                "collisions",
                "end_reason",
                "returned_home",
                "home_error_m",
                "known_area_m2",
                "goals",
                "loop_closures",
                "wall_time_s",
            )
        }
    except StageFailed as exc:
        res["errors"].append({"stage": "explore", "error": str(exc)})
        return res
    world = load_world(world_args[1])
    try:
        res["floor"] = floor_observed(bag, world, load_config().robot.collision_radius)
    except Exception as exc:  # a figure the bench computes itself: record, do not stop
        res["errors"].append({"stage": "floor_observed", "error": f"{type(exc).__name__}: {exc}"})
    run = w / "run"
    try:
        r.muqi(["process", str(bag), "-o", str(run), "--force"], f"{case}-process", run)
        m = json.loads((run / "metrics.json").read_text())
        acc = m.get("accuracy") if isinstance(m.get("accuracy"), dict) else {}
        res["process"] = {
            "sweeps": m.get("sweeps"),
            "loops_accepted": m.get("loops_accepted"),
            "loop_candidates": m.get("loop_candidates"),
            "sweep_ate_m": (acc.get("sweep_ate_optimized") or {}).get("rmse"),
            "scan_ate_m": (acc.get("scan_ate_optimized") or {}).get("rmse"),
        }
    except StageFailed as exc:
        res["errors"].append({"stage": "process", "error": str(exc)})
        return res
    truth = w / "truth.ply"
    world.save(truth)
    try:
        ev = json_out(
            r.muqi(
                [
                    "evaluate",
                    "map",
                    str(run / "cloud.ply"),
                    str(truth),
                    "--bag",
                    str(bag),
                    "--tolerance",
                    "0.05",
                    "--json",
                ],
                f"{case}-evaluate",
            )
        )
        res["map"] = {
            "placement": ev.get("placement"),
            "cloud_rms_m": ev["cloud_to_mesh"]["rms_m"],
            "completeness_of": ev.get("completeness_of"),
            "completeness_5cm": (ev.get("completeness") or {}).get("0.05"),
        }
    except (StageFailed, KeyError) as exc:
        res["errors"].append({"stage": "evaluate", "error": str(exc)})
    if case == "ramp":
        try:
            res["levels"] = ramp_levels(run / "cloud.ply", bag, world.dimensions)
        except Exception as exc:  # the bench's own figure: record, do not stop
            res["errors"].append({"stage": "levels", "error": f"{type(exc).__name__}: {exc}"})
    return res


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def checks(res: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets of one case: name, value, target, ok (None: not measured)."""
    T = TARGETS

    def row(name: str, value: Any, target: str, ok: Any) -> dict[str, Any]:
        good = None if value is None or (isinstance(value, float) and math.isnan(value)) else ok
        return {"name": name, "value": value, "target": target, "ok": good}

    col = _get(res, "explore", "collisions")
    home = _get(res, "explore", "home_error_m")
    seen = _get(res, "floor", "floor_observed")
    rms = _get(res, "map", "cloud_rms_m")
    comp = _get(res, "map", "completeness_5cm")
    rows = [
        row("collisions", col, f"== {T['collisions']}", col == T["collisions"]),
        row(
            "home error m",
            home,
            f"<= {T['home_error_max_m']}",
            (home or 0) <= T["home_error_max_m"],
        ),
    ]
    if res["case"] != "ramp":
        rows.append(
            row(
                "floor observed",
                seen,
                f">= {T['floor_observed_min']}",
                (seen or 0) >= T["floor_observed_min"],
            )
        )
    rows += [
        row(
            "cloud RMS as placed m",
            rms,
            f"<= {T['cloud_rms_max_m']}",
            (rms or 0) <= T["cloud_rms_max_m"],
        ),
        row(
            "completeness 5 cm",
            comp,
            f">= {T['completeness_5cm_min']}",
            (comp or 0) >= T["completeness_5cm_min"],
        ),
    ]
    if res["case"] == "ramp":
        ate = _get(res, "process", "sweep_ate_m")
        rows.append(
            row("sweep ATE m", ate, f"<= {T['ramp_ate_max_m']}", (ate or 0) <= T["ramp_ate_max_m"])
        )
        for level in ("lower", "upper"):
            e = _get(res, "levels", level, "error_m")
            rows.append(
                row(
                    f"{level} floor error m",
                    e,
                    f"|e| <= {T['ramp_level_error_max_m']}",
                    abs(e or 0) <= T["ramp_level_error_max_m"],
                )
            )
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(ALL_CASES), help="comma-separated cases")
    ap.add_argument("--time-budget", type=float, default=None, help="explore budget, sim s")
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--keep", action="store_true")
    ap.add_argument("--reuse", action="store_true")
    ap.add_argument("--name", default=NAME, help="results file name (bench/results/NAME.json)")
    a = ap.parse_args(argv)
    cases = [c for c in a.cases.split(",") if c]
    unknown = sorted(set(cases) - set(ALL_CASES))
    if unknown:
        raise SystemExit(f"unknown case(s) {', '.join(unknown)}; cases: {', '.join(ALL_CASES)}")
    work = a.work or Path(tempfile.mkdtemp(prefix="rough_ground_"))
    r = Runner(work, a.reuse)
    results: list[dict[str, Any]] = []
    skipped: dict[str, str] = {}
    for case in cases:
        if (case in SUBT_MODELS or case == "subt_cave_150m") and not SUBT.is_dir():
            skipped[case] = f"{SUBT} is absent (the SubT models are not in this repository)"
            print(f"{case}: skipped ({skipped[case]})", flush=True)
            continue
        print(f"{case}:", flush=True)
        res = run_case(r, case, a.time_budget)
        res["checks"] = checks(res)
        results.append(res)
    print(f"\n{'case':18s} {'target':24s} {'value':>10s} {'want':>12s}  result")
    for res in results:
        for c in res["checks"]:
            v = c["value"]
            shown = "-" if v is None else (f"{v:.4f}" if isinstance(v, float) else str(v))
            verdict = {True: "pass", False: "FAIL", None: "not measured"}[c["ok"]]
            print(f"{res['case']:18s} {c['name']:24s} {shown:>10s} {c['target']:>12s}  {verdict}")
        for e in res["errors"]:
            print(f"{res['case']:18s} stage {e['stage']} failed: {e['error']}")
    figures = {
        "command": bench_command(NAME, argv),
        "targets": TARGETS,
        "time_budget_s": a.time_budget,
        "cases": results,
        "skipped": skipped,
        "commands": r.commands,
    }
    path = write_results(a.name, figures)
    print(f"\nwrote {path.relative_to(ROOT)}")
    if not a.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main(sys.argv[1:])
