"""Worlds composed of tiles: a YAML of meshes, each placed by a pose, loaded as one world.

A long cave or a mine level is built from the tiles of a model library (the SubT cave tiles join
at their openings on a 20 m grid). The YAML (paths relative to the YAML file's folder)::

    description: a 240 m loop of SubT cave     # optional
    tiles:                                     # at least one
      - mesh: ../tiles/cave_straight_80m.dae   # any mesh file load_world reads
        pose: [0.0, 0.13, 0.0, 0.0]            # x m, y m, z m, yaw deg: tile frame -> world
        units: auto                            # optional: auto (the file's own), m, cm, mm
    start: [0.0, 0.0, 90.0]                    # optional: x m, y m, yaw deg (default: the
                                               # file-world default, load_world's)
    route: [[0.0, 10.0], [0.0, 0.0]]           # optional: waypoints x m, y m
    cap_ends: auto                             # optional: auto, true or false

A tile's vertices ``p`` (metres after its units) go to the world as ``R_z(yaw) p + (x, y, z)``.
The world is the union of the placed tiles (no welding: tiles that meet at their openings leave
the seam open, as the SubT tiles are made to). ``cap_ends`` adds the end caps of
:func:`muqi_graph.sim.world.with_end_caps` (true), never (false), or, with ``auto``, where some
rays from the start escape while the mesh is above and below it
(:func:`muqi_graph.sim.world.open_at_ends_only`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.errors import WorldError

__all__ = ["cap_box", "load_composition", "place"]

_KEYS = {"tiles", "start", "route", "cap_ends", "description"}
_TILE_KEYS = {"mesh", "pose", "units"}


def cap_box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned box from corner ``lo`` (3,) to ``hi`` (3,), m: (vertices (8, 3)
    float64, triangles (12, 3) int32), normals pointing inwards (into the enclosed space)."""
    x = (lo[0], hi[0])
    y = (lo[1], hi[1])
    z = (lo[2], hi[2])
    v = np.array([(x[i], y[j], z[k]) for k in (0, 1) for j in (0, 1) for i in (0, 1)], float)
    # vertex index = i + 2 j + 4 k; quads wound so that the right-hand normal points inwards
    quads = [
        (0, 1, 3, 2),  # z = lo, normal +z
        (4, 6, 7, 5),  # z = hi, normal -z
        (0, 4, 5, 1),  # y = lo, normal +y
        (2, 3, 7, 6),  # y = hi, normal -y
        (0, 2, 6, 4),  # x = lo, normal +x
        (1, 5, 7, 3),  # x = hi, normal -x
    ]
    t = [(a, b, c) for a, b, c, _ in quads] + [(a, c, d) for a, _, c, d in quads]
    return v, np.asarray(t, dtype=np.int32)


def place(vertices: np.ndarray, pose: tuple[float, float, float, float]) -> np.ndarray:
    """Tile vertices (N, 3) m in the tile frame -> world frame by ``pose`` (x m, y m, z m,
    yaw deg): ``R_z(yaw) p + t``."""
    x, y, z, yaw_deg = pose
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(vertices, dtype=np.float64) @ R.T + np.array([x, y, z])


def _numbers(value: Any, n: int, where: str, what: str) -> tuple[float, ...]:
    ok = (
        isinstance(value, list | tuple)
        and len(value) == n
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and all(math.isfinite(float(v)) for v in value)
    )
    if not ok:
        raise WorldError(f"{where}: expected {what} ({n} finite numbers), got {value!r}")
    return tuple(float(v) for v in value)


def _read_yaml(path: Path) -> dict[str, Any]:
    import yaml

    if not path.exists():
        raise WorldError(f"{path}: world file not found")
    if path.is_dir():
        raise WorldError(f"{path}: is a folder, expected a composition YAML")
    try:
        doc = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else "no detail"
        raise WorldError(f"{path}: not valid YAML ({first})") from None
    if not isinstance(doc, dict):
        raise WorldError(f"{path}: expected a mapping with 'tiles', got {type(doc).__name__}")
    unknown = sorted(set(map(str, doc)) - _KEYS)
    if unknown:
        raise WorldError(f"{path}: unknown key(s) {', '.join(unknown)}; known: {sorted(_KEYS)}")
    return doc


def load_composition(
    path: Path,
    start_pose: tuple[float, float, float] | None = None,
    memory_budget_mb: float | None = None,
) -> Any:
    """Load the composition YAML ``path`` into a :class:`~muqi_graph.sim.world.World` (not yet
    closure-checked; :func:`muqi_graph.sim.world.load_world` does that).

    Args:
        path: the YAML file.
        start_pose: (x m, y m, yaw rad) overriding the YAML's ``start``.
        memory_budget_mb: applied to every tile's file.

    Raises:
        WorldError: unreadable YAML, an unknown key, a missing or bad tile (its index and field
            named), a bad start or route, no floor under the start.
    """
    from muqi_graph.sim import world as W

    doc = _read_yaml(path)
    tiles = doc.get("tiles")
    if not isinstance(tiles, list) or not tiles:
        raise WorldError(f"{path}: tiles: expected a non-empty list of {{mesh, pose}}")
    verts: list[np.ndarray] = []
    tris: list[np.ndarray] = []
    offset = 0
    for i, tile in enumerate(tiles):
        where = f"{path}: tiles[{i}]"
        if not isinstance(tile, dict):
            raise WorldError(f"{where}: expected a mapping with mesh and pose, got {tile!r}")
        unknown = sorted(set(map(str, tile)) - _TILE_KEYS)
        if unknown:
            raise WorldError(f"{where}: unknown key(s) {', '.join(unknown)}")
        mesh = tile.get("mesh")
        if not isinstance(mesh, str) or not mesh:
            raise WorldError(f"{where}.mesh: expected a file name, got {mesh!r}")
        pose = _numbers(tile.get("pose"), 4, f"{where}.pose", "[x, y, z, yaw_deg]")
        units = tile.get("units", "auto")
        W.check_units(str(units), f"{where}.units")
        mesh_path = (path.parent / mesh) if not Path(mesh).is_absolute() else Path(mesh)
        if mesh_path.suffix.lower() in W.COMPOSITION_SUFFIXES:
            raise WorldError(f"{where}.mesh: {mesh}: a composition cannot hold a composition")
        try:
            v, t = W.read_mesh_file(mesh_path, str(units), memory_budget_mb)
        except WorldError as exc:
            raise WorldError(f"{where}.mesh: {exc}") from None
        verts.append(place(v, pose))  # type: ignore[arg-type]
        tris.append(t.astype(np.int64) + offset)
        offset += len(v)
    world = W.make_world(
        str(path), np.concatenate(verts), np.concatenate(tris).astype(np.int32), (0.0, 0.0, 0.0)
    )
    world.description = str(doc.get("description", ""))
    if "route" in doc:
        route = doc["route"]
        if not isinstance(route, list):
            raise WorldError(f"{path}: route: expected a list of [x, y], got {route!r}")
        world.route = tuple(
            (lambda p: (p[0], p[1]))(_numbers(p, 2, f"{path}: route[{k}]", "[x, y]"))
            for k, p in enumerate(route)
        )
    if start_pose is None and "start" in doc:
        x, y, yaw = _numbers(doc["start"], 3, f"{path}: start", "[x, y, yaw_deg]")
        start_pose = (x, y, math.radians(yaw))
    world.start_pose = start_pose or W.default_start(world)
    world.floor_z = W._find_floor(world, world.start_pose[0], world.start_pose[1])
    cap = doc.get("cap_ends", "auto")
    if cap not in (True, False, "auto"):
        raise WorldError(f"{path}: cap_ends: expected true, false or auto, got {cap!r}")
    if cap is True or (cap == "auto" and W.open_at_ends_only(world)):
        world = W.with_end_caps(world)
    return world
