"""The inputs of the survey deliverables, read from a run folder (what ``muqi process`` writes):
``mesh.ply``, ``cloud.ply``, ``trajectory_tum.txt`` and ``metrics.json`` (its ``frame``)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from muqi_graph.errors import InputError

MESH = "mesh.ply"
CLOUD = "cloud.ply"
TRAJECTORY = "trajectory_tum.txt"
METRICS = "metrics.json"


@dataclass
class RunInputs:
    """A run folder's geometry, all in the run's frame (``frame``), float64 m.

    Attributes:
        V: (N, 3) mesh vertices; F: (M, 3) int triangles (empty when not read).
        cloud: (Q, 3) points (empty when not read).
        trajectory: (T, 3) xyz of the robot (empty when not read).
        frame: the frame named in metrics.json ("frame"), or "odom" when absent.
        path: the run folder.
    """

    V: np.ndarray
    F: np.ndarray
    cloud: np.ndarray
    trajectory: np.ndarray
    frame: str
    path: Path


def read_run(
    run_dir: str | Path,
    *,
    require: Iterable[str] = (MESH, CLOUD, TRAJECTORY),
    read: Iterable[str] = (MESH, CLOUD, TRAJECTORY),
) -> RunInputs:
    """Read a run folder. Files named in ``require`` must exist; those named in ``read`` are read
    when there (a verb that needs no cloud does not load millions of points); the rest are left
    empty.

    Raises:
        InputError: the folder or a required file is missing, or a file is unreadable (the
            message names the file).
    """
    from muqi_graph.io.trajectory import read_tum
    from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply

    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(f"{run}: not a run folder")
    need = set(require)
    wanted = need | set(read)
    for name in sorted(need):
        if not (run / name).is_file():
            raise InputError(f"{run / name}: missing (the run folder needs it)")
    V = np.zeros((0, 3))
    F = np.zeros((0, 3), dtype=np.int64)
    if MESH in wanted and (run / MESH).is_file():
        V, F = read_mesh_ply(run / MESH)
        V = np.asarray(V, dtype=np.float64)
    cloud = np.zeros((0, 3))
    if CLOUD in wanted and (run / CLOUD).is_file():
        cloud = np.asarray(read_cloud_ply(run / CLOUD)[0], dtype=np.float64)
    traj = np.zeros((0, 3))
    if TRAJECTORY in wanted and (run / TRAJECTORY).is_file():
        traj = np.asarray(read_tum(run / TRAJECTORY)[1], dtype=np.float64).reshape(-1, 3)
    frame = "odom"
    if (run / METRICS).is_file():
        try:
            meta = json.loads((run / METRICS).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"{run / METRICS}: cannot read: {exc}") from None
        if isinstance(meta, dict) and isinstance(meta.get("frame"), str):
            frame = meta["frame"]
    return RunInputs(
        V=V, F=np.asarray(F, dtype=np.int64), cloud=cloud, trajectory=traj, frame=frame, path=run
    )
