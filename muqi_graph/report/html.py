"""``report.html``: one self-contained page (PNGs embedded as base64) about a run folder.

Sections: mission summary, trajectory (estimate vs ground truth, loop closures, on the plan
slice), plan slice and PF map (when the run has ``map.png``), rendered views of the cloud and the
mesh, an interactive 3D viewer of both (WebGL, inlined: :mod:`muqi_graph.report.viewer`), error
histograms, evaluation figures (with what could not be computed and why), time per
stage, and the configuration used. Everything comes from the run folder and, for ground truth,
the mission bag (:func:`muqi_graph.eval.run_eval.evaluate_run`).
"""

from __future__ import annotations

import base64
import html
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.eval import plots
from muqi_graph.eval.backend_metrics import LOOP_TRUE_DEG, LOOP_TRUE_M
from muqi_graph.io.atomic import atomic_path

SECTIONS = (
    "summary",
    "trajectory",
    "plan",
    "views",
    "viewer",
    "errors",
    "evaluation",
    "timings",
    "config",
)
_CSS = (
    "body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;color:#222}"
    "h1{border-bottom:2px solid #456}h2{color:#345;border-bottom:1px solid #ccd;margin-top:1.6em}"
    "table{border-collapse:collapse;margin:.5em 0}"
    "td,th{border:1px solid #bbc;padding:3px 8px;text-align:right}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%;display:block;margin:.6em 0}"
    "pre{background:#f4f4f8;padding:.6em;overflow:auto;font-size:12px}.missing{color:#a33}"
)


def _img(path: Path, alt: str, style: str = "") -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    st = f' style="{style}"' if style else ""
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"{st}>'


def _fmt(v: Any, scale: float = 1.0, digits: int = 3, unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int) and scale == 1.0:
        return f"{v}{unit}"
    if isinstance(v, (int, float)):
        return f"{v * scale:.{digits}f}{unit}"
    return html.escape(str(v))


def _table(rows: list[tuple[Any, ...]], head: tuple[str, ...]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{c if isinstance(c, str) else _fmt(c)}</td>" for c in r) + "</tr>"
        for r in rows
    )
    return f"<table><tr>{h}</tr>{body}</table>"


def _read_json(p: Path) -> dict[str, Any]:
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _sweep_xy(run: Path) -> np.ndarray | None:
    from muqi_graph.io.trajectory import read_tum

    p = run / "sweeps_tum.txt"
    return read_tum(p)[1][:, :2] if p.exists() else None


def _loop_segments(
    ev: Any, sweep_xy: np.ndarray | None
) -> list[tuple[np.ndarray, np.ndarray, bool | None]]:
    if sweep_xy is None:
        return []
    segs = []
    for r in ev.loops:
        if r.get("accepted") != "1":
            continue
        i, j = int(r["i"]), int(r["j"])
        if i >= len(sweep_xy) or j >= len(sweep_xy):
            continue
        ok = None
        if r.get("truth_error_m", ""):
            err = (
                r.get("truth_error_constrained_m") or r["truth_error_m"]
            )  # see eval/backend_metrics.py
            ok = float(err) <= LOOP_TRUE_M and float(r["truth_error_deg"]) <= LOOP_TRUE_DEG
        segs.append((sweep_xy[i], sweep_xy[j], ok))
    return segs


def build_report(
    run: str | Path,
    bag: str | Path | None = None,
    out: str | Path | None = None,
    samples: int = 100_000,
    viewer_scalars: dict[str, np.ndarray] | None = None,
) -> tuple[Path, dict[str, Any]]:
    """Write the report of run folder ``run`` (default ``RUN/report.html``); returns (path,
    figures).

    ``viewer_scalars`` (name -> (P,) float, one value per point of ``RUN/cloud.ply``, e.g. the
    change or the over/under break in m) adds colourings to the interactive 3D viewer; None: those
    of the survey outputs in the run folder (``survey/overbreak_cloud.ply``,
    ``compare/change.csv``; :func:`muqi_graph.report.survey_scalars.survey_scalars`).

    Raises:
        InputError: ``run`` is not a run folder, or a survey output in it cannot be read.
    """
    from muqi_graph.eval.run_eval import evaluate_run
    from muqi_graph.io.trajectory import read_tum
    from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply
    from muqi_graph.recon.plan import FREE, make_plan
    from muqi_graph.report.render import render_cloud, render_mesh
    from muqi_graph.report.survey_scalars import survey_scalars
    from muqi_graph.report.viewer import viewer_html

    run = Path(run)
    ev = evaluate_run(run, bag, samples)
    fig = ev.figures
    metrics = _read_json(run / "metrics.json")
    parts: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="muqi-report-") as tmpd:
        tmp = Path(tmpd)
        # -- plan slice (odom frame) from the cloud
        pts = read_cloud_ply(run / "cloud.ply")[0] if (run / "cloud.ply").exists() else None
        plan = make_plan(pts) if pts is not None and len(pts) else None
        bg = None
        if plan is not None:
            h, w = plan.image.shape
            x0, y0 = plan.origin
            bg = (plan.image, (x0, x0 + w * plan.resolution, y0, y0 + h * plan.resolution))
        # -- summary
        t, xyz, _ = read_tum(run / "trajectory_tum.txt")
        dur = float(t[-1] - t[0])
        dist = float(np.sum(np.linalg.norm(np.diff(xyz, axis=0), axis=1)))
        rows = [
            ("mission bag", _fmt(fig.get("bag") or metrics.get("bag"))),
            ("duration", _fmt(dur, 1, 1, " s")),
            ("distance driven (estimate)", _fmt(dist, 1, 2, " m")),
            ("scans", _fmt(metrics.get("scans"))),
            ("sweeps", _fmt(metrics.get("sweeps"))),
            (
                "loop closures accepted",
                f"{metrics.get('loops_accepted', 'n/a')} of "
                f"{metrics.get('loop_candidates', 'n/a')}",
            ),
        ]
        for k, v in fig.get("mission", {}).items():
            rows.append((f"simulator: {k.replace('_', ' ')}", _fmt(v)))
        if plan is not None:
            rows.append(
                (
                    "coverage: free floor in the plan slice",
                    _fmt(float(np.sum(plan.image == FREE)) * plan.resolution**2, 1, 1, " m²"),
                )
            )
        if "map" in fig:
            m = fig["map"]
            rows.append(
                (
                    f"coverage: surface of world {m['world']} seen / mapped within 5 cm",
                    f"{_fmt(m.get('seen_fraction'), 100, 1)} % / "
                    f"{_fmt(m['completeness'].get('0.05'), 100, 1)} %",
                )
            )
        if pts is not None:
            rows.append(
                (
                    "cloud points / mesh triangles",
                    f"{len(pts)} / {metrics.get('recon', {}).get('mesh_triangles', 'n/a')}",
                )
            )
        parts["summary"] = _table(rows, ("", ""))
        # -- trajectory with loops on the plan
        gt_xy = None
        if (
            ev.traj is not None
        ):  # ground truth in the odom frame, unaligned, so that it sits on the plan
            gt_xy = ev.traj.ref.xyz[:, :2]
        p = plots.plot_trajectories(
            tmp / "traj.png",
            gt_xy,
            xyz[:, :2],
            "trajectory (odom frame) and loop closures on the plan slice",
            _loop_segments(ev, _sweep_xy(run)),
            bg,
        )
        note = "" if gt_xy is not None else '<p class="missing">no ground truth: estimate only</p>'
        parts["trajectory"] = note + _img(p, "trajectory plot")
        # -- plan and PF map
        pl = ""
        if plan is not None:
            from PIL import Image

            Image.fromarray(plan.image).save(tmp / "plan.png")
            pl += (
                f"<p>plan slice, {plan.resolution * 100:g} cm per pixel "
                "(black occupied, white free, grey unknown)</p>"
            )
            pl += _img(
                tmp / "plan.png",
                "plan slice",
                "width:70%;image-rendering:pixelated;border:1px solid #999",
            )
        for name in ("plan.png", "map.png"):
            if (run / name).exists() and name == "map.png":
                pl += "<p>particle-filter map</p>" + _img(run / name, "PF map")
        if ev.online is not None and len(ev.online.curve) > 1:
            pl += "<p>exploration coverage over time (from /map)</p>" + _img(
                plots.coverage_plot(tmp / "coverage.png", ev.online.curve), "coverage over time"
            )
        parts["plan"] = (
            pl or '<p class="missing">no cloud: no plan slice; no PF map in the run folder</p>'
        )
        # -- views
        vw = ""
        if pts is not None:
            vw += _img(render_cloud(tmp / "cloud.png", pts), "cloud views")
        mesh = None
        if (run / "mesh.ply").exists():
            mv, mt = read_mesh_ply(run / "mesh.ply")
            if len(mt):
                mesh = (mv, mt)
                vw += _img(render_mesh(tmp / "mesh.png", mv, mt), "mesh view")
        parts["views"] = vw or '<p class="missing">no cloud.ply / mesh.ply in the run folder</p>'
        # -- interactive 3D viewer (WebGL, inlined: works offline)
        if (pts is not None and len(pts)) or mesh is not None:
            if viewer_scalars is None and pts is not None:
                viewer_scalars = survey_scalars(run, pts)
            parts["viewer"] = viewer_html(
                pts if pts is not None else np.zeros((0, 3)), mesh, scalars=viewer_scalars
            )
        else:
            parts["viewer"] = '<p class="missing">no cloud.ply / mesh.ply: nothing to view</p>'
        # -- error histograms
        er = ""
        if ev.traj is not None:
            for q in plots.trajectory_plots(ev.traj, tmp, "e_")[1:]:
                er += _img(q, q.stem)
        if ev.map is not None:
            for q in plots.map_plots(ev.map, ev.walls, tmp):
                er += _img(q, q.stem)
        parts["errors"] = er or '<p class="missing">no ground truth: no error histograms</p>'
        # -- evaluation
        parts["evaluation"] = _evaluation_html(fig)
        # -- timings
        tm = {
            f"back end: {k}" + (" (all of reconstruction)" if k == "recon" else ""): float(v)
            for k, v in metrics.get("timings_s", {}).items()
        }
        tm |= {
            f"recon: {k}": float(v)
            for k, v in metrics.get("recon", {}).get("timings_s", {}).items()
        }
        if tm:
            parts["timings"] = _img(
                plots.plot_timings(tmp / "timings.png", tm), "timings"
            ) + _table(
                [(k, _fmt(v, 1, 2, " s")) for k, v in tm.items()]
                + [
                    (
                        "peak memory",
                        _fmt(
                            max(metrics.get("peak_memory_mb", {"": float("nan")}).values()),
                            1,
                            0,
                            " MB",
                        ),
                    )
                ],
                ("stage", "time"),
            )
        else:
            parts["timings"] = '<p class="missing">metrics.json has no timings</p>'
        cfg = (
            (run / "config.yaml").read_text(encoding="utf-8")
            if (run / "config.yaml").exists()
            else "(no config.yaml)"
        )
        parts["config"] = f"<pre>{html.escape(cfg)}</pre>"
    titles = {
        "summary": "Mission summary",
        "trajectory": "Trajectory",
        "plan": "Plan slice and PF map",
        "views": "Cloud and mesh",
        "viewer": "3D viewer",
        "errors": "Error histograms",
        "evaluation": "Accuracy",
        "timings": "Time per stage",
        "config": "Configuration used",
    }
    body = "".join(f'<section id="{k}"><h2>{titles[k]}</h2>{parts[k]}</section>' for k in SECTIONS)
    doc = (
        "<!DOCTYPE html><html><head><meta charset='utf-8'>"
        f"<title>muqi report: {html.escape(run.name)}</title>"
        f"<style>{_CSS}</style></head><body>"
        f"<h1>Survey report: {html.escape(str(run))}</h1>{body}</body></html>"
    )
    out = Path(out) if out is not None else run / "report.html"
    with atomic_path(out) as tmpf:
        tmpf.write_text(doc, encoding="utf-8")
    return out, fig


def _map_html(m: dict[str, Any], title: str) -> str:
    c = m["cloud_to_mesh"]
    s = f"<h3>Map against world {html.escape(m['world'])}, {html.escape(title)}</h3>" + _table(
        [
            (
                "cloud to mesh [cm]",
                c["rms_m"] * 100,
                c["mean_m"] * 100,
                c["p50_m"] * 100,
                c["p95_m"] * 100,
                c["max_m"] * 100,
            )
        ]
        + (
            [
                (
                    "mesh to truth [cm]",
                    *(
                        m["mesh_to_truth"][k] * 100
                        for k in ("rms_m", "mean_m", "p50_m", "p95_m", "max_m")
                    ),
                )
            ]
            if "mesh_to_truth" in m
            else []
        ),
        ("", "rms", "mean", "p50", "p95", "max"),
    )
    s += (
        f"<p>completeness ({html.escape(m['completeness_of'])}): "
        + ", ".join(
            f"{_fmt(v, 100, 1)} % within {float(k) * 100:g} cm"
            for k, v in m["completeness"].items()
        )
        + "</p>"
    )
    if m.get("dimensions"):
        s += _table(
            [
                (
                    r["name"],
                    r["nominal_m"],
                    r["measured_m"] if r["measured_m"] is not None else "not seen",
                    r["error_m"] * 100 if r["error_m"] is not None else "n/a",
                )
                for r in m["dimensions"]
            ],
            ("dimension", "nominal [m]", "measured [m]", "error [cm]"),
        )
    return s


def _evaluation_html(fig: dict[str, Any]) -> str:
    s = ""
    if "trajectory" in fig:
        t = fig["trajectory"]
        rows = [
            (
                "APE after SE(3) alignment [m]",
                *(t["ape_m"][k] for k in ("rmse", "mean", "median", "max")),
            ),
            (
                "APE without alignment [m]",
                *(t["ape_unaligned_m"][k] for k in ("rmse", "mean", "median", "max")),
            ),
            (
                "RPE per 1 m, translation [m]",
                *(t["rpe"]["translation_m"][k] for k in ("rmse", "mean", "median", "max")),
            ),
            (
                "RPE per 1 m, rotation [deg]",
                *(t["rpe"]["rotation_deg"][k] for k in ("rmse", "mean", "median", "max")),
            ),
            (
                "RPE per 1 s, translation [m]",
                *(t["rpe_per_s"]["translation_m"][k] for k in ("rmse", "mean", "median", "max")),
            ),
        ]
        s += "<h3>Trajectory</h3>" + _table(rows, ("", "rmse", "mean", "median", "max"))
        s += (
            f"<p>APE rmse {_fmt(t['ape_rmse_percent_of_path'], 1, 3)} % of the "
            f"{t['reference_path_length_m']:.1f} m path.</p>"
        )
    if "loops" in fig and "precision" in fig["loops"]:
        lp = fig["loops"]
        s += (
            f"<h3>Loop closures</h3><p>{lp['accepted']} accepted of {lp['candidates']} candidates; "
            f"{lp['true_accepted']} true, {lp['false_accepted']} false; "
            f"precision {_fmt(lp['precision'])}, "
            f"recall {_fmt(lp['recall'])} (of {lp['true_candidates']} true candidates).</p>"
        )
    if "online" in fig:
        o = fig["online"]
        rows = []
        if "collisions" in o:
            rows.append(("collisions", str(o["collisions"]["count"])))
        if "coverage" in o:
            c = o["coverage"]
            rows.append(
                ("PF map known area at the end", _fmt(c["final_known_area_m2"], 1, 1, " m²"))
            )
            rows.append(
                (
                    "reachable floor known at the end",
                    f"{_fmt(c['final_fraction'], 100, 1)} % of "
                    f"{_fmt(c['reachable_floor_m2'], 1, 1)} m²",
                )
            )
        if "pf_error" in o:
            e = o["pf_error"]
            rows.append(
                (
                    "PF pose error (/pf/pose, odom frame, no alignment)",
                    f"rmse {_fmt(e['rmse_m'], 100, 2)} cm, max {_fmt(e['max_m'], 100, 2)} cm, "
                    "yaw rmse "
                    f"{_fmt(e['yaw_rmse_deg'], 1, 2)} deg",
                )
            )
        if rows:
            s += "<h3>Online side</h3>" + _table(rows, ("", ""))
    for key, title in (
        ("map", "placed by the bag's T_world_odom"),
        ("map_aligned", "aligned by the trajectory's SE(3) fit to the ground truth"),
    ):
        if key in fig:
            s += _map_html(fig[key], title)
    for what, why in fig.get("not_computed", {}).items():
        s += f'<p class="missing">not computed: {html.escape(what)}: {html.escape(why)}</p>'
    return s or '<p class="missing">nothing to evaluate</p>'
