"""Files of a reconstruction in a run folder, and re-export of a run folder's cloud and mesh.

:func:`write_outputs` is what ``muqi process`` calls; :func:`export_run` is ``muqi export``.

Run folder files (names fixed, :data:`OUTPUT_NAMES`): ``cloud.ply`` (float64 cloud with normals
and counts), ``mesh.ply``, ``cloud.las``, ``cloud.laz``, ``cloud.e57``, ``mesh.obj``,
``mesh.stl``, ``mesh.dxf``, ``plan.pgm`` + ``plan.yaml`` + ``plan.png``, and ``recon.json``
(stats and timings of the reconstruction).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.backend.georeference import ControlFit
from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.atomic import atomic_path
from muqi_graph.recon.dxf import write_dxf
from muqi_graph.recon.e57 import write_e57
from muqi_graph.recon.export import (
    read_cloud_ply,
    read_mesh_ply,
    write_cloud_ply,
    write_las,
    write_laz,
    write_mesh_ply,
    write_mesh_trimesh,
)
from muqi_graph.recon.pipeline import ReconResult
from muqi_graph.recon.plan import make_plan, write_plan
from muqi_graph.recon.settings import ReconConfig

FORMATS: tuple[str, ...] = ("ply", "las", "laz", "e57", "obj", "stl", "dxf", "plan")
OUTPUT_NAMES: dict[str, tuple[str, ...]] = {
    "ply": ("cloud.ply", "mesh.ply"),
    "las": ("cloud.las",),
    "laz": ("cloud.laz",),
    "e57": ("cloud.e57",),
    "obj": ("mesh.obj",),
    "stl": ("mesh.stl",),
    "dxf": ("mesh.dxf",),
    "plan": ("plan.pgm", "plan.yaml", "plan.png"),
}
MESH_FORMATS: tuple[str, ...] = ("obj", "stl", "dxf")  # made from mesh.ply; the rest from cloud.ply
CLOUD, MESH, TRAJECTORY = "cloud.ply", "mesh.ply", "trajectory_tum.txt"


def _check_formats(formats: tuple[str, ...] | list[str]) -> None:
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise InputError(f"format {bad[0]}: not one we write (choose from {', '.join(FORMATS)})")


def write_outputs(
    result: ReconResult,
    run_dir: str | Path,
    formats: tuple[str, ...] | list[str] = ("ply",),
    cfg: ReconConfig | None = None,
) -> dict[str, list[Path]]:
    """Write the chosen formats of ``result`` into ``run_dir`` (each file atomically) and
    ``recon.json``.

    ``ply`` writes ``cloud.ply`` and, when there is a mesh, ``mesh.ply``; the mesh formats are
    skipped without a mesh. Existing files are replaced (the caller owns the run folder).
    Returns format -> written paths.
    """
    _check_formats(formats)
    cfg = cfg or ReconConfig()
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    has_mesh = len(result.mesh_triangles) > 0
    comment = [f"muqi_graph reconstruction, frame {result.frame_id or 'unknown'}"]
    written: dict[str, list[Path]] = {}
    for fmt in formats:
        paths: list[Path] = []
        if fmt == "ply":
            write_cloud_ply(run / CLOUD, result.points, result.normals, result.counts, comment)
            paths.append(run / CLOUD)
            if has_mesh:
                write_mesh_ply(run / MESH, result.mesh_vertices, result.mesh_triangles, comment)
                paths.append(run / MESH)
        elif fmt == "las":
            write_las(run / "cloud.las", result.points, result.counts)
            paths.append(run / "cloud.las")
        elif fmt == "laz":
            write_laz(run / "cloud.laz", result.points, result.counts)
            paths.append(run / "cloud.laz")
        elif fmt == "e57":
            write_e57(run / "cloud.e57", result.points, intensity=result.counts)
            paths.append(run / "cloud.e57")
        elif fmt in ("obj", "stl") and has_mesh:
            write_mesh_trimesh(
                run / f"mesh.{fmt}", result.mesh_vertices, result.mesh_triangles, fmt
            )
            paths.append(run / f"mesh.{fmt}")
        elif fmt == "dxf" and has_mesh:
            write_dxf(run / "mesh.dxf", mesh=(result.mesh_vertices, result.mesh_triangles))
            paths.append(run / "mesh.dxf")
        elif fmt == "plan":
            paths += write_plan(run / "plan.pgm", make_plan(result.points, cfg), cfg)
        written[fmt] = paths
    info: dict[str, Any] = {
        "frame_id": result.frame_id,
        "points": int(len(result.points)),
        "mesh_vertices": int(len(result.mesh_vertices)),
        "mesh_triangles": int(len(result.mesh_triangles)),
        "stats": result.stats,
        "timings_s": result.timings,
    }
    with atomic_path(run / "recon.json") as tmp:
        tmp.write_text(json.dumps(info, indent=2, default=_json_default) + "\n", encoding="utf-8")
    return written


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return str(o)


def export_targets(run_dir: str | Path, fmt: str, out: str | Path | None) -> list[Path]:
    """The files ``export_run`` would write (for the overwrite check)."""
    run = Path(run_dir)
    if fmt == "plan":
        base = Path(out).with_suffix(".pgm") if out is not None else run / "plan.pgm"
        return [base, base.with_suffix(".yaml"), base.with_suffix(".png")]
    if out is not None:
        return [Path(out)]
    if fmt == "ply":
        raise OutputError(f"{run / CLOUD}: is the PLY already; give -o PATH to write a copy")
    return [run / OUTPUT_NAMES[fmt][0]]


STL_MAX_COORDINATE_M = (
    16384.0  # float32 (24-bit significand) steps by 2**-10 m (0.98 mm) up to 2**14 m
)


def export_run(
    run_dir: str | Path,
    fmt: str,
    out: str | Path | None = None,
    *,
    force: bool = False,
    cfg: ReconConfig | None = None,
    control: ControlFit | None = None,
) -> list[Path]:
    """Write format ``fmt`` from ``RUN/cloud.ply`` (ply, las, laz, e57, plan) or ``RUN/mesh.ply``
    (obj, stl, dxf).

    ``out`` defaults to the run folder's own name for the format (``cloud.las``, ``cloud.laz``,
    ``cloud.e57``, ``mesh.obj``, ``mesh.stl``, ``mesh.dxf``, ``plan.pgm``); ``ply`` needs
    ``out`` (a copy of the cloud, e.g. elsewhere). E57 holds float32 coordinates: it is written
    as local coordinates with the local origin as the scan's pose (:mod:`muqi_graph.recon.e57`).
    ``control`` (:func:`~muqi_graph.backend.georeference.fit_control`): write the points (and
    normals) or mesh vertices in the control's grid coordinates instead of the map frame, to
    ``out`` (required: the run folder's names stay map-frame files) and the fit beside it as
    ``<out>.control.json``; not for ``plan`` (drawn in the map frame). Every check happens
    before anything is written.

    Raises:
        InputError: ``run_dir`` is not a run folder (no cloud.ply / trajectory), the format is
            not one we write, the source file is missing or unreadable; ``plan`` with ``control``.
        OutputError: an output exists and ``force`` is False, or it would overwrite the source;
            an STL whose grid coordinates float32 cannot hold to a millimetre (likewise an E57
            whose local coordinates reach beyond 16 km).
    """
    cfg = cfg or ReconConfig()
    run = Path(run_dir)
    _check_formats([fmt])
    if control is not None and fmt == "plan":
        raise InputError(
            f"{control.points.source}: the plan is drawn in the map frame; control points apply to "
            + ", ".join(f for f in FORMATS if f != "plan")
        )
    if control is not None and out is None:
        raise OutputError(
            f"{control.points.source}: give -o for the grid-coordinate file (the run folder's own "
            "names are map-frame files)"
        )
    if not run.is_dir():
        raise InputError(f"{run}: not a run folder (no such directory)")
    if not (run / CLOUD).is_file():
        what = (
            "run folder"
            if (run / TRAJECTORY).is_file()
            else "not a run folder (no trajectory_tum.txt) and"
        )
        raise InputError(f"{run}: {what} has no {CLOUD}; run `muqi process` first")
    source = run / (MESH if fmt in MESH_FORMATS else CLOUD)
    if not source.is_file():
        raise InputError(f"{source}: missing; the run has no mesh (recon.mesh was off?)")
    targets = export_targets(run, fmt, out)
    if control is not None:
        targets.append(targets[0].with_name(targets[0].name + ".control.json"))
    for t in targets:
        if control is not None and t.resolve() == Path(control.points.source).resolve():
            raise OutputError(f"{t}: would overwrite the control points; choose another -o")
        if (
            t.resolve() == source.resolve()
            or t.resolve() == (run / CLOUD).resolve()
            or t.resolve() == (run / MESH).resolve()
        ):
            raise OutputError(f"{t}: would overwrite the run's source file; choose another -o")
        if t.exists() and not force:
            raise OutputError(f"{t}: exists already; use --force to overwrite")
        if t.exists() and t.is_dir():
            raise OutputError(f"{t}: is a directory")
    if fmt in MESH_FORMATS:
        v, tri = read_mesh_ply(source)
        if len(tri) == 0:
            raise InputError(f"{source}: mesh has no triangles")
        if control is not None:
            v = control.apply(v)
        if fmt == "stl" and len(v) and float(np.abs(v).max()) > STL_MAX_COORDINATE_M:
            raise OutputError(
                f"{targets[0]}: STL stores float32, which holds coordinates up to "
                f"{STL_MAX_COORDINATE_M:g} m "
                f"to a millimetre (these reach {float(np.abs(v).max()):.0f} m); export obj or ply "
                "instead"
            )
        if fmt == "dxf":
            write_dxf(targets[0], mesh=(v, tri))
        else:
            write_mesh_trimesh(targets[0], v, tri, fmt)
        _write_control_report(targets, control)
        return targets
    pts, nrm, cnt = read_cloud_ply(source)
    if len(pts) == 0:
        raise InputError(f"{source}: cloud has no points")
    if control is not None:
        pts = control.apply(pts)
        nrm = None if nrm is None else control.rotate(nrm)
    if fmt == "ply":
        comments = ["muqi_graph reconstruction (exported)"]
        if control is not None:
            comments.append(
                f"grid coordinates by {len(control.points.names)} control points, rms "
                f"{control.rms_m:.4f} m"
            )
        write_cloud_ply(targets[0], pts, nrm, cnt, comments)
    elif fmt == "las":
        write_las(targets[0], pts, cnt)
    elif fmt == "laz":
        write_laz(targets[0], pts, cnt)
    elif fmt == "e57":
        write_e57(targets[0], pts, intensity=cnt)
    else:
        write_plan(targets[0], make_plan(pts, cfg), cfg)
    _write_control_report(targets, control)
    return targets


def _write_control_report(targets: list[Path], control: ControlFit | None) -> None:
    """The control fit (transform, residuals) as the last target, ``<out>.control.json``."""
    if control is not None:
        with atomic_path(targets[-1]) as tmp:
            tmp.write_text(
                json.dumps(control.to_dict() | {"output": str(targets[0])}, indent=2) + "\n",
                encoding="utf-8",
            )
