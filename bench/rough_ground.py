"""Issue 20's acceptance bench, rough ground: the SubT cave models, a composed cave and the ramp.

Cases (``--cases``, default all): each SubT model alone (``../shared/data/worlds/subt/*.dae``:
cave_straight_80m, cave_L_20m, cave_3way_20m, tunnel_tile_1; skipped, saying so, where the folder
is absent), the composed cave ``data/worlds/subt_cave_150m.yaml`` (237 m of centre line), and the
built-in ``ramp`` world. For each, every stage a ``muqi`` command in its own process:

1. Caves: ``muqi explore --world W -o BAG --json`` (default configuration; ``--time-budget`` only
   where the bench is given one): collisions, home error (ground truth), the known area; then the
   share of the *traversable floor* observed, as ``muqi evaluate explore BAG`` gives it
   (:func:`muqi_graph.eval.online.evaluate_online`, called here in process): the bag's last
   ``/map`` (cells not unknown, placed in the world by the bag's ``T_world_odom``, so the PF's own
   drift is not corrected) over the world's traversable floor
   (:func:`muqi_graph.eval.online.traversable_floor`: 5 cm cells with a floor, the robot's
   height free above it, slope <= 15 deg, no step over 12 mm beyond that slope, beyond the
   collision radius, connected to the start).
   The ramp: ``muqi simulate --world ramp --duration 1200 -o BAG --json``, the world's route up
   to the upper level and back (the survey the back end is judged on; the route ends the
   mission, about 580 s): collisions, whether the route was completed.
2. ``muqi process BAG -o RUN``: the sweep ATE (``RUN/metrics.json`` accuracy, SE(3)-aligned).
3. ``muqi evaluate map RUN/cloud.ply TRUTH --bag BAG --json`` (TRUTH: the world's surface
   without its end caps, written by :meth:`World.save`): cloud-to-mesh RMS as placed by the
   bag's ``T_world_odom``, completeness of the seen surface within 5 cm.
4. The ramp only: each level's floor height from the cloud as placed (the median z of the
   points within 1 m of the level's true floor, 1 m inside its ends and 0.5 m off the walls)
   against the true height (``ramp`` dimensions ``lower_floor_z``, ``upper_floor_z``).

Targets (issue 20): caves: 0 collisions, >= 95 % of the traversable floor observed, home within
0.2 m, cloud RMS as placed <= 2 cm, completeness >= 90 % within 5 cm; ramp: 0 collisions, the
route completed, cloud RMS and completeness as the caves, sweep ATE <= 3 cm, each level's floor
within 2 cm. A failing command is recorded with its error line and the stages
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
RAMP_DURATION_S = 1200.0  # an upper bound: the route's end ends the mission
# a level's floor points: within this of its true height (the roof is 3 m above it; a map whose
# upper level sits 0.4 m low still has its floor measured)
LEVEL_WINDOW_M = 1.0


def _world_arg(case: str) -> list[str]:
    if case in SUBT_MODELS:
        return ["--world", str(SUBT / f"{case}.dae")]
    if case == "subt_cave_150m":
        return ["--world", str(COMPOSED)]
    return ["--world", case]


def floor_observed(bag: Path, world: Any) -> dict[str, Any]:
    """The share of the traversable floor known in the bag's last /map, as ``muqi evaluate
    explore BAG`` gives it (see the module docstring)."""
    from muqi_graph.config import load_config
    from muqi_graph.eval.online import evaluate_online
    from muqi_graph.eval.sources import read_bag_truth

    ev = evaluate_online(bag, read_bag_truth(bag), load_config(), world)
    c = ev.figures.get("coverage") or {}
    if not np.isfinite(c.get("final_fraction", math.nan)):
        return {"not_computed": ev.not_computed}
    return {
        "traversable_floor_m2": c["reachable_floor_m2"],
        "known_area_m2": c["final_known_area_m2"],
        "floor_observed": c["final_fraction"],
        "floor": c["floor"],
        "definition": c["definition"],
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
            & (np.abs(p[:, 2] - z_true) <= LEVEL_WINDOW_M)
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
    from muqi_graph.sim.world import load_world

    w = r.work / case
    w.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"case": case, "errors": []}
    world_args = _world_arg(case)
    bag = w / ("survey" if case == "ramp" else "explore")
    world = load_world(world_args[1])
    if case == "ramp":
        try:
            args = ["simulate", *world_args, "--duration", f"{RAMP_DURATION_S:g}", "-o", str(bag)]
            s = json_out(r.muqi([*args, "--json", "--force"], f"{case}-simulate", bag))
            res["simulate"] = {
                k: s.get(k)
                for k in (
                    "duration_s",
                    "distance_m",
                    "collisions",
                    "route_completed",
                    "end_reason",
                    "final_odom_error_m",
                    "wall_time_s",
                )
            }
        except StageFailed as exc:
            res["errors"].append({"stage": "simulate", "error": str(exc)})
            return res
    else:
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
        try:
            res["floor"] = floor_observed(bag, world)
        except Exception as exc:  # a figure computed here: record, do not stop
            res["errors"].append(
                {"stage": "floor_observed", "error": f"{type(exc).__name__}: {exc}"}
            )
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

    def at_most(name: str, value: Any, key: str) -> dict[str, Any]:
        return row(name, value, f"<= {T[key]}", (value or 0) <= T[key])

    def at_least(name: str, value: Any, key: str) -> dict[str, Any]:
        return row(name, value, f">= {T[key]}", (value or 0) >= T[key])

    ramp = res["case"] == "ramp"
    col = _get(res, "simulate" if ramp else "explore", "collisions")
    rows = [row("collisions", col, f"== {T['collisions']}", col == T["collisions"])]
    if ramp:
        done = _get(res, "simulate", "route_completed")
        rows.append(row("route completed", done, "== True", done is True))
    else:
        rows.append(
            at_most("home error m", _get(res, "explore", "home_error_m"), "home_error_max_m")
        )
        rows.append(
            at_least("floor observed", _get(res, "floor", "floor_observed"), "floor_observed_min")
        )
    rows.append(
        at_most("cloud RMS as placed m", _get(res, "map", "cloud_rms_m"), "cloud_rms_max_m")
    )
    rows.append(
        at_least("completeness 5 cm", _get(res, "map", "completeness_5cm"), "completeness_5cm_min")
    )
    if ramp:
        rows.append(at_most("sweep ATE m", _get(res, "process", "sweep_ate_m"), "ramp_ate_max_m"))
        limit = T["ramp_level_error_max_m"]
        for level in ("lower", "upper"):
            e = _get(res, "levels", level, "error_m")
            rows.append(row(f"{level} floor error m", e, f"|e| <= {limit}", abs(e or 0) <= limit))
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
