"""``muqi evaluate traj|map|run|pf|explore``: accuracy of a trajectory, a map, a whole run
folder, the replayed PF, or an exploration's online side.

Registered in ``cli/main.py`` under the ``evaluate`` group (next to ``relations``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click


def _fmt(v: Any, scale: float = 1.0, digits: int = 4) -> str:
    if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
        return f"{v * scale:.{digits}f}"
    return "n/a"


def _table(rows: Sequence[tuple[str, ...]]) -> str:
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    return "\n".join(
        "  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(r, widths)))
        for r in rows
    )


def traj_table(d: dict[str, Any]) -> str:
    """Terminal table of a trajectory evaluation's dict."""
    rows: list[tuple[str, ...]] = [
        ("metric", "rmse", "mean", "median", "std", "min", "max", "count")
    ]
    for name, s in (
        ("APE [m]", d["ape_m"]),
        (f"RPE trans [m] / {d['rpe']['delta']:g} {d['rpe']['unit']}", d["rpe"]["translation_m"]),
        (f"RPE rot [deg] / {d['rpe']['delta']:g} {d['rpe']['unit']}", d["rpe"]["rotation_deg"]),
    ):
        rows.append(
            (
                name,
                *(_fmt(s[k]) for k in ("rmse", "mean", "median", "std", "min", "max")),
                str(s["count"]),
            )
        )
    extra = (
        f"align {d['align']}, {d['associated_poses']} associated poses, reference path "
        f"{d['reference_path_length_m']:.2f} m, APE rmse "
        f"{_fmt(d['ape_rmse_percent_of_path'], 1, 3)} % of path"
    )
    return _table(rows) + "\n" + extra


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    from muqi_graph.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2, default=float) + "\n", encoding="utf-8")


@click.command("traj")
@click.argument("est", type=click.Path(path_type=Path))
@click.argument("gt", type=click.Path(path_type=Path))
@click.option(
    "--align",
    type=click.Choice(["se3", "none"]),
    default="se3",
    show_default=True,
    help="se3: best rigid fit of the estimate onto the ground truth (evo_ape -a); "
    "none: as they are.",
)
@click.option(
    "--delta",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="RPE pair spacing.",
)
@click.option(
    "--delta-unit",
    type=click.Choice(["m", "s"]),
    default="m",
    show_default=True,
    help="RPE spacing in path length (m) or time (s).",
)
@click.option(
    "--max-diff",
    type=click.FloatRange(min=0),
    default=0.01,
    show_default=True,
    help="Largest time difference of associated poses, s (evo's default).",
)
@click.option(
    "--topic",
    default="/ground_truth/odom",
    show_default=True,
    help="Ground-truth topic when GT is a bag.",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder for metrics.json and the PNG plots.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
def traj(
    est: Path,
    gt: Path,
    align: str,
    delta: float,
    delta_unit: str,
    max_diff: float,
    topic: str,
    out: Path | None,
    as_json: bool,
) -> None:
    """APE (ATE) and RPE of EST (TUM file) against GT (TUM file, or a bag's ground truth, taken into
    the bag's odometry frame). Conventions are evo's (see muqi_graph/eval/ape_rpe.py)."""
    from muqi_graph.eval.ape_rpe import evaluate_trajectory
    from muqi_graph.eval.plots import trajectory_plots
    from muqi_graph.eval.sources import load_trajectory

    e = load_trajectory(est, topic)
    g = load_trajectory(gt, topic, odom_frame=True)
    res = evaluate_trajectory(e, g, align, delta, delta_unit, max_diff)
    d = {"estimate": str(est), "ground_truth": str(gt), **res.to_dict()}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        d["plots"] = [str(p) for p in trajectory_plots(res, out)]
        _write_json(out / "metrics.json", d)
    click.echo(json.dumps(d, indent=2, default=float) if as_json else traj_table(d))
    if out is not None and not as_json:
        click.echo(f"wrote {out / 'metrics.json'} and {len(d['plots'])} plots")


def map_table(d: dict[str, Any]) -> str:
    """Terminal lines of a map evaluation's figures."""
    c = d["cloud_to_mesh"]
    lines = [
        f"cloud to mesh   {d['points']} points: rms {_fmt(c['rms_m'], 100, 2)} cm, mean "
        f"{_fmt(c['mean_m'], 100, 2)}, "
        f"p50 {_fmt(c['p50_m'], 100, 2)}, p95 {_fmt(c['p95_m'], 100, 2)}, max "
        f"{_fmt(c['max_m'], 100, 1)} cm",
        f"completeness    ({d['completeness_of']}) "
        + ", ".join(
            f"{_fmt(v, 100, 1)} % within {float(k) * 100:g} cm"
            for k, v in d["completeness"].items()
        ),
    ]
    if d.get("planes"):
        walls = [p for p in d["planes"] if p.get("kind") == "wall"]
        lines.append(
            f"planes          {len(d['planes'])} of the true mesh with points, {len(walls)} walls: "
            f"worst wall rms {_fmt(d['worst_wall_rms_m'], 100, 2)} cm"
        )
    if "mesh_to_truth" in d:
        m = d["mesh_to_truth"]
        lines.append(
            f"mesh to truth   rms {_fmt(m['rms_m'], 100, 2)} cm, p50 {_fmt(m['p50_m'], 100, 2)}, "
            f"p95 {_fmt(m['p95_m'], 100, 2)}, max {_fmt(m['max_m'], 100, 1)} cm; mesh completeness "
            + ", ".join(
                f"{_fmt(v, 100, 1)} % within {float(k) * 100:g} cm"
                for k, v in d["mesh_completeness"].items()
            )
        )
    rows = [("dimension", "nominal [m]", "measured [m]", "error [cm]")]
    for r in d.get("dimensions", []):
        rows.append(
            (
                r["name"],
                f"{r['nominal_m']:.3f}",
                _fmt(r["measured_m"], 1, 3) if r["measured_m"] is not None else "not seen",
                _fmt(r["error_m"], 100, 2) if r["error_m"] is not None else "n/a",
            )
        )
    if len(rows) > 1:
        lines.append(_table(rows))
    return "\n".join(lines)


@click.command("map")
@click.argument("cloud", type=click.Path(path_type=Path))
@click.argument("truth", metavar="MESH_OR_WORLD")
@click.option(
    "--mesh",
    type=click.Path(path_type=Path),
    default=None,
    help="Reconstructed mesh (PLY) for mesh-to-mesh.",
)
@click.option(
    "--bag",
    type=click.Path(path_type=Path),
    default=None,
    help="Mission bag: its T_world_odom takes the cloud (odom frame) into the world, its ground "
    "truth gives the laser positions for the seen surface.",
)
@click.option(
    "--traj",
    "traj_path",
    type=click.Path(path_type=Path),
    default=None,
    help="The run's trajectory (TUM, odom frame): with --bag, place the cloud and mesh by the "
    "SE(3) fit "
    "of this trajectory onto the bag's ground truth (evo_ape -a) instead of by T_world_odom.",
)
@click.option(
    "--tolerance",
    "tolerances",
    type=click.FloatRange(min=0, min_open=True),
    multiple=True,
    help="Completeness tolerance, m (repeatable; default 0.02 0.05 0.10).",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1000),
    default=200_000,
    show_default=True,
    help="Surface samples for completeness and mesh-to-mesh.",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder for metrics.json and plots.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
def evaluate_map(
    cloud: Path,
    truth: str,
    mesh: Path | None,
    bag: Path | None,
    traj_path: Path | None,
    tolerances: tuple[float, ...],
    samples: int,
    out: Path | None,
    as_json: bool,
) -> None:
    """Cloud-to-mesh distances, completeness, mesh-to-mesh and (for a built-in world) dimension
    checks of CLOUD (PLY) against MESH_OR_WORLD (a built-in world name or a mesh file, world frame).

    The cloud is in the odom frame when --bag is given (placed by the bag's T_world_odom, or with
    --traj by the fit of the run's trajectory onto the ground truth), else in the world frame."""
    import numpy as np

    from muqi_graph.errors import InputError
    from muqi_graph.eval.dimensions import dimension_checks
    from muqi_graph.eval.map_metrics import TOLERANCES, MeshScene
    from muqi_graph.eval.map_metrics import evaluate_map as run_map
    from muqi_graph.eval.plots import map_plots
    from muqi_graph.eval.sources import read_bag_truth
    from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply
    from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES, WORLD_NAMES, build_world

    if not cloud.exists():
        raise InputError(f"{cloud}: not found")
    if traj_path is not None and bag is None:
        raise InputError(f"--traj {traj_path}: needs --bag (the ground truth to fit it to)")
    M = np.eye(4)
    laser = None
    world_seed = 0
    placement = "as given (world frame)"
    alignment = None
    if bag is not None:
        bt = read_bag_truth(bag)
        placement = (
            "T_world_odom of the bag"
            if bt.T_world_odom is not None
            else "identity (the bag has no T_world_odom)"
        )
        world_seed = bt.world_seed
        if bt.T_world_odom is not None:
            M = bt.T_world_odom
        if bt.trajectory is not None:
            T_bm = bt.static_tf.get(("base_link", "tilt_motor"), np.eye(4))
            P = bt.trajectory.poses()
            laser = P[:, :3, 3] + np.einsum("pij,j->pi", P[:, :3, :3], T_bm[:3, 3])
        if traj_path is not None:
            from muqi_graph.eval.align import trajectory_alignment
            from muqi_graph.eval.sources import load_trajectory, transform

            if bt.trajectory is None:
                raise InputError(
                    f"{bag}: no ground truth (/ground_truth/odom) to fit --traj {traj_path} to"
                )
            gt = (
                bt.trajectory
                if bt.T_world_odom is None
                else transform(bt.trajectory, np.linalg.inv(bt.T_world_odom))
            )
            alignment = trajectory_alignment(load_trajectory(traj_path), gt, bt.T_world_odom)
            M = alignment.T_world_fit
            placement = "trajectory fitted to the ground truth (SE(3), evo_ape -a)"
    if truth in WORLD_NAMES:
        w = build_world(truth, seed=world_seed)  # the bag's world seed (the mine's roughness)
        tv, tt = w.vertices, w.triangles
    elif Path(truth).exists():
        tv, tt = read_mesh_ply(truth) if truth.endswith(".ply") else _read_mesh(Path(truth))
    else:
        raise InputError(
            f"{truth}: neither a built-in world ({', '.join(WORLD_NAMES)}) nor a mesh file"
        )
    pts = read_cloud_ply(cloud)[0] @ M[:3, :3].T + M[:3, 3]
    m = None
    if mesh is not None:
        mv, mt = read_mesh_ply(mesh)
        m = (mv @ M[:3, :3].T + M[:3, 3], mt)
    res = run_map(pts, MeshScene(tv, tt), laser, m, tuple(tolerances) or TOLERANCES, samples)
    rows, walls = dimension_checks(pts, truth) if truth in BUILTIN_WORLD_NAMES else ([], {})
    d = {
        "cloud": str(cloud),
        "truth": truth,
        "placement": placement,
        **res.figures,
        "dimensions": rows,
    }
    if alignment is not None:
        d["alignment"] = alignment.to_dict()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        d["plots"] = [str(p) for p in map_plots(res, walls, out)]
        _write_json(out / "metrics.json", d)
    if as_json:
        click.echo(json.dumps(d, indent=2, default=float))
    else:
        a = d.get("alignment")
        click.echo(
            f"placement       {placement}"
            + (
                f"; correction {a['correction_rotation_deg']:.3f} deg, "
                f"{a['correction_translation_m'] * 100:.1f} cm"
                if a
                else ""
            )
        )
        click.echo(map_table(d))


def _read_mesh(path: Path) -> tuple[Any, Any]:
    """A truth mesh file (any world format, the unit a COLLADA file states), or a YAML of tiles
    (their union without the end caps)."""
    from muqi_graph.sim.world import load_world, read_mesh_file

    if path.suffix.lower() in (".yaml", ".yml"):
        return load_world(str(path)).surface()
    return read_mesh_file(path)


def _run_table(d: dict[str, Any]) -> str:
    """The human-readable report of one run's figures (the dict of ``muqi evaluate --json``)."""
    lines = [
        f"run {d['run']}  (bag {d['bag'] or 'none'}): {d['duration_s']:.1f} s, "
        f"{d['path_length_m']:.1f} m"
    ]
    if "mission" in d:
        lines.append("simulator       " + ", ".join(f"{k} {v}" for k, v in d["mission"].items()))
    if "trajectory" in d:
        t = d["trajectory"]
        lines += [
            "",
            "trajectory (estimate vs ground truth, odom frame)",
            traj_table(t),
            f"RPE per 1 s: trans rmse {_fmt(t['rpe_per_s']['translation_m']['rmse'])} m, "
            f"rot rmse {_fmt(t['rpe_per_s']['rotation_deg']['rmse'])} deg; "
            f"APE without alignment rmse {_fmt(t['ape_unaligned_m']['rmse'])} m",
        ]
    if "loops" in d:
        lp = d["loops"]
        s = f"loops           {lp['accepted']} accepted of {lp['candidates']} candidates"
        if "precision" in lp:
            s += (
                f"; true {lp['true_accepted']}, false {lp['false_accepted']}, precision "
                f"{_fmt(lp['precision'], 1, 3)}, "
                f"recall {_fmt(lp['recall'], 1, 3)} (of {lp['true_candidates']} true candidates)"
            )
        lines += ["", s]
    if "online" in d:
        o = d["online"]
        if "collisions" in o:
            lines += [
                "",
                f"collisions      {o['collisions']['count']}"
                + "".join(
                    f"; at {e['t']} s ({e['x']}, {e['y']})" for e in o["collisions"]["events"][:5]
                ),
            ]
        if "exploration" in o:
            x = o["exploration"]
            lines.append(
                f"exploration     {x['goals']} goals, explore end: {x['explore_end']} at "
                f"{x['explore_end_s']} s"
            )
        if "coverage" in o:
            c = o["coverage"]
            pts = c["curve"]
            sel = (
                [pts[int(round(i * (len(pts) - 1) / 4))] for i in range(5)] if len(pts) > 5 else pts
            )
            lines.append(
                f"coverage        known {c['final_known_area_m2']:.1f} m2, reachable floor known "
                f"{_fmt(c['final_fraction'], 100, 1)} % of {_fmt(c['reachable_floor_m2'], 1, 1)} "
                "m2; over time: "
                + ", ".join(
                    f"{t:.0f} s {_fmt(fr, 100, 1) if fr is not None else f'{a:.1f} m2'}"
                    + ("%" if fr is not None else "")
                    for t, a, fr in sel
                )
            )
        if "pf_error" in o:
            e = o["pf_error"]
            lines.append(
                f"PF pose error   rmse {_fmt(e['rmse_m'], 100, 2)} cm, max "
                f"{_fmt(e['max_m'], 100, 2)} cm, yaw rmse "
                f"{_fmt(e['yaw_rmse_deg'], 1, 2)} deg ({e['count']} poses of /pf/pose, odom frame, "
                "no alignment)"
            )
    if "map" in d:
        lines += [
            "",
            f"map (world {d['map']['world']}) as placed by "
            f"{d['map'].get('placement', 'T_world_odom')}",
            map_table(d["map"]),
        ]
    if "map_aligned" in d:
        a = d["map_aligned"]["alignment"]
        lines += [
            "",
            f"map (world {d['map_aligned']['world']}) aligned: trajectory fitted to the ground "
            f"truth (SE(3), evo_ape -a; correction {a['correction_rotation_deg']:.3f} deg, "
            f"{a['correction_translation_m'] * 100:.1f} cm)",
            map_table(d["map_aligned"]),
        ]
    for what, why in d["not_computed"].items():
        lines.append(f"not computed: {what}: {why}")
    return "\n".join(lines)


@click.command("run")
@click.argument("run_dir", type=click.Path(path_type=Path))
@click.option(
    "--bag",
    type=click.Path(path_type=Path),
    default=None,
    help="Mission bag (default: the one named in the run's metrics.json).",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1000),
    default=200_000,
    show_default=True,
    help="Surface samples for completeness and mesh-to-mesh.",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder for evaluation.json and plots (default: RUN_DIR/eval).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def evaluate_run(
    run_dir: Path, bag: Path | None, samples: int, out: Path | None, as_json: bool
) -> None:
    """Evaluate everything a run folder has: trajectory vs the bag's ground truth, loop precision
    and recall, the map vs the built-in world the bag names. Says what cannot be computed and
    why."""
    from muqi_graph.eval.plots import coverage_plot, map_plots, trajectory_plots
    from muqi_graph.eval.run_eval import evaluate_run as run_eval

    ev = run_eval(run_dir, bag, samples)
    out = out or run_dir / "eval"
    out.mkdir(parents=True, exist_ok=True)
    plots = []
    if ev.traj is not None:
        plots += trajectory_plots(ev.traj, out)
    if ev.map is not None:
        plots += map_plots(ev.map, ev.walls, out)
    if ev.online is not None and len(ev.online.curve) > 1:
        plots.append(coverage_plot(out / "coverage.png", ev.online.curve))
    ev.figures["plots"] = [str(p) for p in plots]
    _write_json(out / "evaluation.json", ev.figures)
    click.echo(
        json.dumps(ev.figures, indent=2, default=float) if as_json else _run_table(ev.figures)
    )
    if not as_json:
        click.echo(f"wrote {out / 'evaluation.json'} and {len(plots)} plots")


def explore_table(d: dict[str, Any]) -> str:
    """The human-readable report of ``muqi evaluate explore``'s figures."""
    lines = [f"bag {d['bag']}  (world {d['world']})"]
    if "collisions" in d:
        c = d["collisions"]
        lines.append(
            f"collisions      {c['count']}"
            + "".join(f"; at {e['t']} s ({e['x']}, {e['y']})" for e in c["events"][:5])
        )
    if "exploration" in d:
        x = d["exploration"]
        lines.append(
            f"exploration     {x['goals']} goals, explore end: {x['explore_end']} at "
            f"{x['explore_end_s']} s"
        )
    if "coverage" in d:
        c = d["coverage"]
        lines.append(
            f"floor observed  {_fmt(c['final_fraction'], 100, 1)} % of "
            f"{_fmt(c['reachable_floor_m2'], 1, 1)} m2 of {c['floor']} (known "
            f"{c['final_known_area_m2']:.1f} m2 of the last /map, placed by T_world_odom)"
        )
    if "pf_error" in d:
        e = d["pf_error"]
        lines.append(
            f"PF pose error   rmse {_fmt(e['rmse_m'], 100, 2)} cm, max {_fmt(e['max_m'], 100, 2)} "
            f"cm ({e['count']} poses of /pf/pose, odom frame, no alignment)"
        )
    for what, why in d["not_computed"].items():
        lines.append(f"not computed: {what}: {why}")
    return "\n".join(lines)


@click.command("explore")
@click.argument("bag", type=click.Path(path_type=Path))
@click.option(
    "--world",
    "world_name",
    default=None,
    help="The world the bag was recorded in: a built-in name, a mesh file or a YAML of tiles "
    "(default: the one its mission_start event names).",
)
@click.option(
    "--units",
    type=click.Choice(["auto", "m", "cm", "mm"]),
    default=None,
    help="Units of a --world mesh file (default: as the bag's recorded configuration says).",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=None,
    help="Folder for evaluation.json and coverage.png.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def evaluate_explore(
    bag: Path, world_name: str | None, units: str | None, out: Path | None, as_json: bool
) -> None:
    """The online side of an exploration bag (`muqi explore`): collisions, the share of the
    world's reachable floor known in the PF's map over time (each /map placed by the bag's
    T_world_odom), and the PF pose error. Says what cannot be computed and why.

    Reachable floor: on the flat built-in worlds, 5 cm cells of the world's sections 0.05-0.35 m
    above the floor; on any other world (the ramp, mesh files, tiles) the traversable floor: 5 cm
    cells with a floor, the robot's height free above it, slope at most 15 deg, no step over
    12 mm beyond that slope; both beyond the collision radius and connected to the start."""
    from muqi_graph.config import load_config
    from muqi_graph.errors import InputError
    from muqi_graph.eval.online import evaluate_online, recorded_world_units
    from muqi_graph.eval.plots import coverage_plot
    from muqi_graph.eval.sources import read_bag_truth

    if not bag.exists():
        raise InputError(f"{bag}: not found")
    cfg = load_config(getattr(click.get_current_context().find_root().obj, "config_path", None))
    truth = read_bag_truth(bag)
    world = None
    if world_name is not None:
        from muqi_graph.sim.world import load_world

        world = load_world(
            world_name, units=units or recorded_world_units(truth), seed=truth.world_seed
        )
    ev = evaluate_online(bag, truth, cfg, world)
    d = {
        "bag": str(bag),
        "world": world_name or truth.world,
        **ev.figures,
        "not_computed": ev.not_computed,
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        d["plots"] = (
            [str(coverage_plot(out / "coverage.png", ev.curve))] if len(ev.curve) > 1 else []
        )
        _write_json(out / "evaluation.json", d)
    click.echo(json.dumps(d, indent=2, default=float) if as_json else explore_table(d))


def pf_table(d: dict[str, Any]) -> str:
    """Terminal lines of a PF replay's figures."""
    rows = [("per revolution", "median [ms]", "p95 [ms]", "max [ms]", "count")]
    for name, k in (
        ("update, wall", "update_ms"),
        ("update, CPU", "update_cpu_ms"),
        ("any scan, wall", "scan_ms"),
        ("any scan, CPU", "scan_cpu_ms"),
    ):
        s = d[k]
        rows.append(
            (
                name,
                _fmt(s["median"], 1, 1),
                _fmt(s["p95"], 1, 1),
                _fmt(s["max"], 1, 1),
                str(s["count"]),
            )
        )
    lines = [
        f"PF replay of {d['bag']}: {d['revolutions']} revolutions, {d['updates']} filter updates, "
        f"{d['particles']} particles, {d['scan_mode']} scans; {d['mission_s']:.1f} s of mission in "
        f"{d['pf_s_total']:.1f} s wall ({d['pf_cpu_s_total']:.1f} s CPU)"
        + (", one core" if d.get("one_core") else ""),
        _table(rows),
    ]
    e = d.get("pose_error")
    if e and e.get("count"):
        lines.append(
            f"PF pose vs ground truth ({e['frame']}): rmse {_fmt(e['rmse_m'], 100, 2)} cm, max "
            f"{_fmt(e['max_m'], 100, 2)} cm, final {_fmt(e['final_m'], 100, 2)} cm, yaw rmse "
            f"{_fmt(e['yaw_rmse_deg'], 1, 2)} deg ({e['count']} poses)"
        )
    else:
        lines.append(
            "not computed: PF pose error: the bag has no ground truth (/ground_truth/odom)"
        )
    return "\n".join(lines)


@click.command("pf")
@click.argument("bag", type=click.Path(path_type=Path))
@click.option(
    "--max-s",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Replay only this much of the mission, s.",
)
@click.option(
    "--warmup-s",
    type=click.FloatRange(min=0),
    default=15.0,
    show_default=True,
    help="Replay this much once first, uncounted "
    "(numba compiles the filter's kernels on first use).",
)
@click.option(
    "--one-core", is_flag=True, help="Pin this process to one CPU core (set OMP_NUM_THREADS=1 too)."
)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def evaluate_pf(
    bag: Path, max_s: float | None, warmup_s: float, one_core: bool, as_json: bool
) -> None:
    """Replay the online 2D PF SLAM (the filter `muqi explore` runs, with the settings of --config)
    on BAG's odometry, tilt and scans: milliseconds per filter update (median, p95) and, with
    ground truth, the PF pose error."""
    import os

    from muqi_graph.config import load_config
    from muqi_graph.errors import InputError
    from muqi_graph.eval.pf_replay import replay_pf

    if not bag.exists():
        raise InputError(f"{bag}: not found")
    cfg = load_config(getattr(click.get_current_context().find_root().obj, "config_path", None))
    if one_core:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    d = replay_pf(bag, cfg, max_s=max_s, warmup_s=warmup_s).figures | {"one_core": one_core}
    click.echo(json.dumps(d, indent=2, default=float) if as_json else pf_table(d))
