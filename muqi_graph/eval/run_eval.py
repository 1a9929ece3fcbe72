"""Evaluate whatever a run folder (``muqi process``) and its mission bag allow.

* trajectory: ``trajectory_tum.txt`` (odom frame) against the bag's ground truth, taken into the
  odom frame with the bag's ``T_world_odom``; APE after SE(3) alignment and RPE per 1 m and per
  1 s (evo's conventions, :mod:`muqi_graph.eval.ape_rpe`); also APE without alignment.
* loops: ``loops.csv``. A candidate is *true* when its relative pose is within
  ``LOOP_TRUE_M`` / ``LOOP_TRUE_DEG`` of the ground truth (columns ``truth_error_*``, written by
  ``muqi process`` when the bag has ground truth; translation in the directions the loop
  constrains, ``truth_error_constrained_m``, see :mod:`muqi_graph.eval.backend_metrics`).
  Precision = true accepted / accepted; recall = true accepted / true candidates (of the
  candidates the detector proposed; revisits it never proposed are not counted).
* map: ``cloud.ply`` (and ``mesh.ply``) compared with the built-in world the bag's
  ``mission_start`` event names (:mod:`muqi_graph.eval.map_metrics`,
  :mod:`muqi_graph.eval.dimensions`), placed in the world twice (:mod:`muqi_graph.eval.align`):
  ``map`` as the bag's ``T_world_odom`` places it (the heading error of the estimate counts), and
  ``map_aligned`` by the rigid fit of the trajectory onto the ground truth (a surveyor's
  placement: what the map itself is worth). Laser positions for "seen" are the ground-truth poses
  moved by ``base_link -> tilt_motor``.

* online side (:mod:`muqi_graph.eval.online`): coverage over time (``/map``), collisions (the
  simulator's events), PF pose error (``/pf/pose`` against the ground truth), as the bag allows.

Whatever cannot be computed is listed in ``not_computed`` with the reason; the rest is computed.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import BagError, InputError
from muqi_graph.eval.backend_metrics import LOOP_TRUE_DEG, LOOP_TRUE_M


@dataclass
class RunEvaluation:
    """``figures`` (JSON-ready) plus what the plots need (``traj``: TrajectoryEvaluation,
    ``map``: MapEvaluation as placed by ``T_world_odom``, ``map_aligned``: after the trajectory fit,
    ``walls``: per-wall residuals, ``loops``: rows of loops.csv)."""

    figures: dict[str, Any]
    traj: Any = None
    traj_time: Any = None
    map: Any = None
    walls: dict[str, np.ndarray] = field(default_factory=dict)
    loops: list[dict[str, str]] = field(default_factory=list)
    world_from_odom: np.ndarray | None = None
    map_aligned: Any = None  # MapEvaluation of the cloud placed by the trajectory fit
    walls_aligned: dict[str, np.ndarray] = field(default_factory=dict)
    alignment: Any = None  # muqi_graph.eval.align.MapAlignment
    online: Any = None  # muqi_graph.eval.online.OnlineEvaluation


def read_loops(path: Path) -> list[dict[str, str]]:
    """The rows of a run's ``loops.csv`` as dicts of strings (InputError if unreadable)."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))
    except OSError as exc:
        raise InputError(f"{path}: cannot read loops: {exc.strerror}") from None


def loop_figures(rows: list[dict[str, str]]) -> dict[str, Any]:
    """Precision and recall of loops.csv rows against their ground-truth errors."""
    if not rows:
        return {"candidates": 0, "accepted": 0, "not_computed": "no loop candidates"}
    acc = [r for r in rows if r.get("accepted") == "1"]
    out: dict[str, Any] = {"candidates": len(rows), "accepted": len(acc)}
    if any(r.get("truth_error_m", "") == "" for r in rows):
        out["not_computed"] = "loops.csv has no ground-truth errors (the bag had no ground truth)"
        return out

    def true(r: dict[str, str]) -> bool:
        # in the directions the loop constrains (backend_metrics); older loops.csv: all directions
        err = r.get("truth_error_constrained_m") or r["truth_error_m"]
        return float(err) <= LOOP_TRUE_M and float(r["truth_error_deg"]) <= LOOP_TRUE_DEG

    tp = sum(true(r) for r in acc)
    pos = sum(true(r) for r in rows)
    out |= {
        "true_candidates": pos,
        "true_accepted": tp,
        "false_accepted": len(acc) - tp,
        "precision": tp / len(acc) if acc else math.nan,
        "recall": tp / pos if pos else math.nan,
        "truth_tolerance": {"m": LOOP_TRUE_M, "deg": LOOP_TRUE_DEG},
    }
    return out


def run_frame(run: Path) -> str:
    """The frame of a run folder's poses and cloud: "odom", or "grid" when ``muqi process
    --control`` adjusted it to survey control (``metrics.json`` "frame"; older runs: "odom")."""
    try:
        return str(
            json.loads((run / "metrics.json").read_text(encoding="utf-8")).get("frame", "odom")
        )
    except (OSError, ValueError, AttributeError):
        return "odom"


def world_from_run(run: Path, truth: Any) -> tuple[np.ndarray | None, str]:
    """(T_world_run or None, how): a grid-frame run is taken as in the world (the simulator's
    survey control is given in world coordinates); an odom-frame one is placed by the bag's
    ``T_world_odom`` (None without it: identity)."""
    if run_frame(run) == "grid":
        return np.eye(4), "grid coordinates of the run's survey control (taken as the world frame)"
    if truth.T_world_odom is not None:
        return truth.T_world_odom, "T_world_odom of the bag's mission_start event"
    return None, "identity (the bag has no T_world_odom)"


def _bag_of(run: Path, bag: Path | None) -> tuple[Path | None, str]:
    """(the mission bag, or None and why not)."""
    if bag is not None:
        return bag, ""
    try:
        b = json.loads((run / "metrics.json").read_text(encoding="utf-8")).get("bag")
    except (OSError, ValueError):
        b = None
    if not b:
        return None, "no bag given (--bag) and none named in metrics.json"
    if not Path(b).exists():
        return None, f"the bag named in metrics.json, {b}, is not there; give it with --bag"
    return Path(b), ""


def evaluate_run(
    run: str | Path, bag: str | Path | None = None, samples: int | None = None
) -> RunEvaluation:
    """Evaluate the run folder ``run`` against ``bag`` (default: the bag named in its metrics.json).

    Raises:
        InputError: ``run`` is not a run folder (no trajectory_tum.txt).
    """
    from muqi_graph.eval.ape_rpe import evaluate_trajectory
    from muqi_graph.eval.sources import load_trajectory, read_bag_truth, transform

    run = Path(run)
    if not (run / "trajectory_tum.txt").exists():
        raise InputError(f"{run}: not a run folder (no trajectory_tum.txt)")
    bag_path, why = _bag_of(run, Path(bag) if bag is not None else None)
    fig: dict[str, Any] = {"run": str(run), "bag": str(bag_path) if bag_path else None}
    missing: dict[str, str] = {}
    ev = RunEvaluation(fig)
    truth = None
    gt = None
    if bag_path is None:
        missing |= {"trajectory": why, "map": why}
    else:
        try:
            truth = read_bag_truth(bag_path)
        except BagError as exc:  # an unreadable bag costs the ground truth, not the rest
            missing |= {"trajectory": str(exc), "map": str(exc)}
    if truth is not None and truth.trajectory is None:
        missing["trajectory"] = f"{bag_path}: no ground truth (/ground_truth/odom not in the bag)"
    end = truth.mission_end() if truth is not None else None
    if end is not None:  # the simulator's own account of the mission
        fig["mission"] = {
            k: end[k] for k in ("collisions", "distance_m", "reason", "route_completed") if k in end
        }
    est = load_trajectory(run / "trajectory_tum.txt")
    fig["path_length_m"] = est.path_length()
    fig["duration_s"] = float(est.t[-1] - est.t[0])
    placement = world_from_run(run, truth) if truth is not None else (None, "")
    if truth is not None and truth.trajectory is not None:
        T_wr = placement[0]
        gt = transform(truth.trajectory, np.linalg.inv(T_wr) if T_wr is not None else np.eye(4))
        try:
            ev.traj = evaluate_trajectory(est, gt, "se3", 1.0, "m", rpe_required=False)
            ev.traj_time = evaluate_trajectory(est, gt, "se3", 1.0, "s", rpe_required=False)
            unaligned = evaluate_trajectory(est, gt, "none", 1.0, "m", rpe_required=False)
        except InputError as exc:  # e.g. no stamps in common, too few poses
            ev.traj = ev.traj_time = None
            missing["trajectory"] = str(exc)
        else:
            for e_ in (ev.traj, ev.traj_time):
                if "rpe_not_computed" in e_.extra:
                    missing[f"RPE per 1 {e_.rpe_unit}"] = e_.extra["rpe_not_computed"]
            fig["trajectory"] = ev.traj.to_dict() | {
                "rpe_per_s": ev.traj_time.to_dict()["rpe"],
                "ape_unaligned_m": unaligned.to_dict()["ape_m"],
            }
    if (run / "loops.csv").exists():
        ev.loops = read_loops(run / "loops.csv")
        fig["loops"] = loop_figures(ev.loops)
        if "not_computed" in fig["loops"]:
            missing["loop precision/recall"] = fig["loops"]["not_computed"]
    else:
        missing["loops"] = f"{run}: no loops.csv"
    if truth is not None:
        from muqi_graph.eval.online import evaluate_online

        assert bag_path is not None  # the ground truth was read from it
        try:
            ev.online = evaluate_online(bag_path, truth)
        except BagError as exc:
            missing["online"] = str(exc)
        else:
            fig["online"] = ev.online.figures
            missing |= {f"online: {k}": v for k, v in ev.online.not_computed.items()}
            if "PF pose error" in ev.online.not_computed:
                missing["online: PF pose error"] += (
                    f"; `muqi evaluate pf {bag_path}` replays the PF on the bag"
                )
    else:
        missing["online"] = (
            why if bag_path is None else missing.get("trajectory", "the bag could not be read")
        )
    if truth is not None:
        _map_section(
            run, truth, placement, ev, missing, samples, est, gt if ev.traj is not None else None
        )
    fig["not_computed"] = missing
    return ev


def _map_section(
    run: Path,
    truth: Any,
    placement: tuple[np.ndarray | None, str],
    ev: RunEvaluation,
    missing: dict[str, str],
    samples: int | None,
    est: Any = None,
    gt: Any = None,
) -> None:
    """``map`` (placed by ``placement``, :func:`world_from_run`) and ``map_aligned`` (placed by the
    trajectory fit; needs the estimate ``est`` and the ground truth ``gt``, run frame) figures."""
    from muqi_graph.eval.align import trajectory_alignment

    try:
        pts_odom, mesh_odom, scene, laser = _map_inputs(run, truth)
    except InputError as exc:
        missing["map"] = str(exc)
        return
    T_wr, placed = placement
    M = T_wr if T_wr is not None else np.eye(4)
    ev.world_from_odom = M
    if mesh_odom is None:
        missing["mesh-to-mesh"] = f"{run}: no mesh.ply"
    if laser is None:
        missing["completeness of the seen surface"] = (
            "no ground truth: completeness is of the whole surface"
        )
    ev.map, ev.figures["map"], ev.walls = _map_figures(
        pts_odom, mesh_odom, M, scene, laser, truth.world, samples, missing
    )
    ev.figures["map"]["placement"] = placed
    if est is None or gt is None:
        missing["map aligned to the ground truth"] = "no trajectory evaluation (see trajectory)"
        return
    try:
        al = trajectory_alignment(est, gt, T_wr)
    except InputError as exc:
        missing["map aligned to the ground truth"] = str(exc)
        return
    ev.map_aligned, fig, ev.walls_aligned = _map_figures(
        pts_odom, mesh_odom, al.T_world_fit, scene, laser, truth.world, samples, None
    )
    ev.alignment = al
    ev.figures["map_aligned"] = fig | {
        "placement": "trajectory fitted to the ground truth (SE(3), evo_ape -a)",
        "alignment": al.to_dict(),
    }


def _map_inputs(run: Path, truth: Any) -> tuple[np.ndarray, Any, Any, np.ndarray | None]:
    """(cloud (P, 3, odom frame), mesh (vertices, triangles) or None, the world's MeshScene, laser
    positions (one per ground-truth pose, world frame) or None without ground truth) of a run
    folder whose bag names a built-in world.

    Raises:
        InputError: no cloud.ply, or the bag names no built-in world."""
    from muqi_graph.eval.map_metrics import MeshScene
    from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply
    from muqi_graph.sim.worlds import WORLD_NAMES, build_world

    if not (run / "cloud.ply").exists():
        raise InputError(f"{run}: no cloud.ply (processed with --no-recon?)")
    if truth.world not in WORLD_NAMES:  # the ramp too: nothing here needs a flat floor
        raise InputError(
            f"the bag names no built-in world (mission_start world: {truth.world!r}); "
            "use `muqi evaluate map CLOUD MESH` with the world's mesh"
        )
    pts_odom = read_cloud_ply(run / "cloud.ply")[0]
    mesh_odom = read_mesh_ply(run / "mesh.ply") if (run / "mesh.ply").exists() else None
    w = build_world(truth.world, seed=truth.world_seed)
    laser = None
    if truth.trajectory is not None:
        T_bm = truth.static_tf.get(("base_link", "tilt_motor"), np.eye(4))
        P = truth.trajectory.poses()
        laser = P[:, :3, 3] + np.einsum("pij,j->pi", P[:, :3, :3], T_bm[:3, 3])
    return pts_odom, mesh_odom, MeshScene(w.vertices, w.triangles), laser


def evaluate_placement(
    run: str | Path, truth: Any, T_world_map: np.ndarray, samples: int | None = None
) -> dict:
    """Map figures (as ``map`` of :func:`evaluate_run`) of run folder ``run``'s cloud and mesh
    placed in the world by ``T_world_map`` (4, 4; e.g. a control-point fit,
    :mod:`muqi_graph.backend.georeference`), against the built-in world that the mission bag's
    ``truth`` (:func:`~muqi_graph.eval.sources.read_bag_truth`) names.

    Raises:
        InputError: no cloud.ply, or the bag names no built-in world.
    """
    pts_odom, mesh_odom, scene, laser = _map_inputs(Path(run), truth)
    return _map_figures(
        pts_odom,
        mesh_odom,
        np.asarray(T_world_map, dtype=np.float64),
        scene,
        laser,
        truth.world,
        samples,
        None,
    )[1]


def _map_figures(
    pts_odom: np.ndarray,
    mesh_odom: Any,
    T: np.ndarray,
    scene: Any,
    laser: np.ndarray | None,
    world: str,
    samples: int | None,
    missing: dict[str, str] | None,
) -> tuple[Any, dict, dict]:
    """(MapEvaluation, figures, per-wall residuals) of the cloud (and mesh) moved by ``T``
    (4, 4)."""
    from muqi_graph.eval.align import apply
    from muqi_graph.eval.dimensions import dimension_checks
    from muqi_graph.eval.map_metrics import SAMPLES, evaluate_map

    pts = apply(T, pts_odom)
    mesh = None if mesh_odom is None else (apply(T, mesh_odom[0]), mesh_odom[1])
    m = evaluate_map(pts, scene, laser, mesh, samples=samples or SAMPLES)
    rows, walls = dimension_checks(pts, world)
    if not rows and missing is not None:
        missing["dimension checks"] = f"world {world}: no planar dimension checks defined"
    return m, {"world": world, **m.figures, "dimensions": rows}, walls
