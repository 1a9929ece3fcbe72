"""The mine survey end to end over several seeds: the fused cloud against the world mesh, placed
by the start pose and by the trajectory's fit, next to the reconstruction bars of issue 4.

For each seed: ``muqi simulate --world mine --duration 2400 --seed N`` (the survey route, 192 m;
the route ends the mission), ``muqi process`` (default configuration), ``muqi evaluate run``. Of
the evaluation it keeps, for both placements of the map (``muqi_graph/eval/align.py``):

* ``placed``: the cloud as the bag's ``T_world_odom`` places it -- the start pose only, so the
  heading the trajectory estimate has wandered to counts at every distance from the start;
* ``aligned``: the cloud moved by the rigid fit of the trajectory onto the ground truth (what
  survey control does for a surveyor's map; ``correction_yaw_deg`` is how far off the map's
  heading was);
* ``control``: the cloud placed as ``muqi export --control`` places it
  (:mod:`muqi_graph.backend.georeference`), by ``CONTROL_STATIONS`` control points: the robot's
  estimated position (the run's trajectory) at evenly spread moments of the mission, paired with
  its true position there plus ``CONTROL_SURVEY_STD_M`` of survey noise per axis (seeded) -- a
  prism on the robot measured by total station at a few stations of the route;
* ``control_graph``: the same stations given to ``muqi process --control`` (``backend/control.py``):
  the pose graph adjusted to them, the run in grid coordinates (= the world here);

cloud-to-mesh RMS, completeness within 5 cm of the seen surface, mesh-to-truth p95, each with
its verdict against the bars (RMS <= 1.5 cm, completeness >= 95 %, p95 <= 5 cm), and the
trajectory's APE (aligned and not) and loops. A different seed is a different noise realisation
of the same route (sensor noise, wheel slip): the spread is what one mission says about the next.

Writes bench/results/<name>.json (default ``mine_seeds``). ``--jobs 2`` runs two seeds at once
(the timings in the results are then not comparable with a lone run; none are reported).

    .venv/bin/python -m bench.mine_seeds [--seeds 0,1,2] [--jobs 2] [--work /tmp/muqi-mine-seeds] [--name NAME] [--reuse]
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from bench.common import run_muqi, write_results
from bench.explore_seeds import seed_range

BARS = {"rms_m": 0.015, "completeness_5cm": 0.95, "mesh_p95_m": 0.05}  # issue 4's acceptance
DURATION_S = "2400"
CONTROL_STATIONS = 4
CONTROL_SURVEY_STD_M = 0.005


def _map_figures(section: dict[str, Any]) -> dict[str, Any]:
    fig = {
        "rms_m": section["cloud_to_mesh"]["rms_m"],
        "completeness_5cm": section["completeness"]["0.05"],
        "mesh_p95_m": section["mesh_to_truth"]["p95_m"],
    }
    fig["met"] = {
        "rms": fig["rms_m"] <= BARS["rms_m"],
        "completeness": fig["completeness_5cm"] >= BARS["completeness_5cm"],
        "mesh_p95": fig["mesh_p95_m"] <= BARS["mesh_p95_m"],
    }
    return fig


def control_fit(run: Path, truth: Any, seed: int) -> tuple[Any, Any]:
    """The control-point fit of the module docstring (``georeference.ControlFit``, grid = world) and
    the same stations as ``georeference.ControlStations`` (their stamps, for ``muqi process --control``)."""
    import numpy as np

    from muqi_graph.backend.georeference import ControlPoints, ControlStations, fit_control
    from muqi_graph.eval.ape_rpe import matching_indices
    from muqi_graph.eval.sources import load_trajectory

    est = load_trajectory(run / "trajectory_tum.txt")
    gt = truth.trajectory
    wanted = np.round(
        (np.arange(CONTROL_STATIONS) + 0.5) / CONTROL_STATIONS * (len(est.t) - 1)
    ).astype(int)
    i, j = matching_indices(est.t[wanted], gt.t)  # nearest ground-truth stamp, within evo's 0.01 s
    k = wanted[i]
    rng = np.random.default_rng(seed)
    grid = gt.xyz[j] + rng.normal(0.0, CONTROL_SURVEY_STD_M, (len(j), 3))
    names = tuple(f"S{i + 1}" for i in range(len(k)))
    stations = ControlStations(f"{run} stations", names, est.t[k], grid)
    return fit_control(ControlPoints(f"{run} stations", names, est.xyz[k], grid)), stations


def write_stations(stations: Any, path: Path) -> None:
    """The station file ``muqi process --control`` reads."""
    rows = [",".join(("name", "stamp", "grid_x", "grid_y", "grid_z"))]
    rows += [
        f"{n},{t:.6f},{g[0]:.6f},{g[1]:.6f},{g[2]:.6f}"
        for n, t, g in zip(stations.names, stations.stamps, stations.grid_xyz)
    ]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


def one_seed(seed: int, work: Path, reuse: bool = False) -> dict[str, Any]:
    """Simulate, process and evaluate one seed (each a fresh ``muqi`` process; the control fit and
    its placement in this one); the figures kept."""
    from muqi_graph.errors import InputError
    from muqi_graph.eval.run_eval import evaluate_placement
    from muqi_graph.eval.sources import read_bag_truth

    bag, run = work / f"mine_s{seed}", work / f"run_s{seed}"
    reused = (
        reuse
        and (bag / "metadata.yaml").exists()
        and (run / "cloud.ply").exists()
        and (run / "mesh.ply").exists()
    )
    if not reused:
        run_muqi(
            [
                "simulate",
                "--world",
                "mine",
                "--duration",
                DURATION_S,
                "--seed",
                str(seed),
                "-o",
                str(bag),
                "--force",
            ]
        )
        run_muqi(["process", str(bag), "-o", str(run), "--force"])
    out, _ = run_muqi(["evaluate", "run", str(run), "--bag", str(bag), "--json"])
    ev = json.loads(out)
    truth = read_bag_truth(bag)  # once, for the stations and the placement
    try:
        fit, stations = control_fit(run, truth, seed)
        control: dict[str, Any] = {
            "control": _map_figures(evaluate_placement(run, truth, fit.T_grid_map)),
            "control_stations": len(fit.residuals_m),
            "control_fit_rms_m": fit.rms_m,
        }
    except InputError as exc:  # a refused fit is a result of the seed, not the end of the bench
        control = {"control_not_computed": str(exc)}
        stations = None
    if stations is not None:  # the same stations in the pose graph: muqi process --control
        csv_path, run_g = work / f"stations_s{seed}.csv", work / f"run_control_s{seed}"
        write_stations(stations, csv_path)
        try:
            run_muqi(["process", str(bag), "-o", str(run_g), "--force", "--control", str(csv_path)])
        except SystemExit as exc:  # a refusal of the stations is a result, not the end of the bench
            control["control_graph_not_computed"] = str(exc)
        else:
            out_g, _ = run_muqi(["evaluate", "run", str(run_g), "--bag", str(bag), "--json"])
            ev_g = json.loads(out_g)
            metrics_g = json.loads((run_g / "metrics.json").read_text(encoding="utf-8"))
            control |= {
                "control_graph": _map_figures(ev_g["map"]),
                "control_graph_placement": ev_g["map"]["placement"],
                "control_graph_ape_unaligned_m": ev_g["trajectory"]["ape_unaligned_m"]["rmse"],
                "control_graph_residuals_m": metrics_g["control"]["residuals_m"],
            }
    traj, loops = ev["trajectory"], ev["loops"]
    return {
        "seed": seed,
        "path_length_m": ev["path_length_m"],
        "ape_rmse_m": traj["ape_m"]["rmse"],
        "ape_unaligned_rmse_m": traj["ape_unaligned_m"]["rmse"],
        "loops_accepted": loops["accepted"],
        "loops_false": loops["false_accepted"],
        "map_heading_off_deg": ev["map_aligned"]["alignment"]["correction_yaw_deg"],
        "placed": _map_figures(ev["map"]),
        "aligned": _map_figures(ev["map_aligned"]),
        **control,
        "reused_run": reused,
    }


def _line(r: dict[str, Any]) -> str:
    def part(name: str) -> str:
        m = r[name]
        bad = [k for k, ok in m["met"].items() if not ok]
        return (
            f"{name} RMS {100 * m['rms_m']:.2f} cm, {100 * m['completeness_5cm']:.1f} % within 5 cm, mesh p95 "
            f"{100 * m['mesh_p95_m']:.2f} cm ({'bars met' if not bad else 'misses ' + ', '.join(bad)})"
        )

    return (
        f"seed {r['seed']}: APE {100 * r['ape_rmse_m']:.2f} cm (unaligned {100 * r['ape_unaligned_rmse_m']:.2f} cm), "
        f"{r['loops_accepted']} loops ({r['loops_false']} false), map heading {r['map_heading_off_deg']:+.3f} deg off; "
        f"{part('placed')}; {part('aligned')}; "
        + (
            f"{part('control')} ({r['control_stations']} stations, fit rms {100 * r['control_fit_rms_m']:.1f} cm)"
            if "control" in r
            else f"control not computed: {r['control_not_computed']}"
        )
        + (
            f"; {part('control_graph')} (unaligned APE {100 * r['control_graph_ape_unaligned_m']:.2f} cm)"
            if "control_graph" in r
            else f"; control graph not computed: {r.get('control_graph_not_computed')}"
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument(
        "--work",
        type=Path,
        default=Path("/tmp/muqi-mine-seeds"),
        help="bags and run folders (overwritten)",
    )
    ap.add_argument("--name", default="mine_seeds")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="reuse the bags and run folders an earlier run left in WORK "
        "(evaluate only: the code that made them is the caller's to vouch for; rows say reused_run, the "
        "README table says 'reused')",
    )
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    seeds = seed_range(args.seeds)
    with ThreadPoolExecutor(
        max_workers=max(1, args.jobs)
    ) as pool:  # each seed runs in its own processes
        rows = []
        for r in pool.map(lambda s: one_seed(s, args.work, args.reuse), seeds):
            print(_line(r), flush=True)
            rows.append(r)
    summary = {
        name: {
            bar: sum(r[name]["met"][bar] for r in rows if name in r)
            for bar in ("rms", "completeness", "mesh_p95")
        }
        | {"all": sum(all(r[name]["met"].values()) for r in rows if name in r)}
        for name in ("placed", "aligned", "control", "control_graph")
    }
    summary["runs"] = len(rows)
    print(
        f"mine, {len(rows)} seeds, runs meeting every bar: placed {summary['placed']['all']}, "
        f"aligned {summary['aligned']['all']}, control {summary['control']['all']}, "
        f"control in the graph {summary['control_graph']['all']}"
    )
    path = write_results(
        args.name,
        {
            "world": "mine",
            "seeds": args.seeds,
            "duration_s": float(DURATION_S),
            "bars": BARS,
            "control_stations": CONTROL_STATIONS,
            "control_survey_std_m": CONTROL_SURVEY_STD_M,
            "summary": summary,
            "rows": rows,
        },
    )
    print(f"-> {path}")


if __name__ == "__main__":
    main()
