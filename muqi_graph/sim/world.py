"""A world the simulated robot drives in: a triangle mesh with an open3d ray-casting scene.

Worlds come from the built-in generators (:mod:`muqi_graph.sim.worlds`) or from a mesh file
(PLY, OBJ, STL, GLB/GLTF, OFF). Files are read with trimesh, which triangulates quad and polygon
faces (open3d's OBJ reader silently drops them, so it is not used for loading). The world frame is
the mesh's frame, metres, z up; the robot drives on the floor plane ``z = floor_z``.
"""

from __future__ import annotations

import logging
import re
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from muqi_graph.errors import WorldError

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf", ".off")
# A world is "closed enough" when at most this fraction of rays from the start escape to infinity.
MAX_ESCAPE_FRACTION = 0.01


@dataclass
class World:
    """Triangle mesh world.

    Attributes:
        name: built-in name or file path.
        vertices: (N, 3) float64, world frame, m.
        triangles: (M, 3) int32.
        start_pose: (x m, y m, yaw rad) of base_link at the start.
        floor_z: height of the floor the robot drives on, m.
        route: default survey route, ((x, y), ...) in the world frame, m; may be empty.
        dimensions: documented true dimensions, m (built-in worlds).
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    start_pose: tuple[float, float, float]
    floor_z: float = 0.0
    route: tuple[tuple[float, float], ...] = ()
    dimensions: dict[str, float] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        import open3d as o3d

        self._scene = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        # open3d's stubs make Tensor's dtype and device required; they default from the array
        mesh.vertex.positions = o3d.core.Tensor(self.vertices.astype(np.float32))  # type: ignore[call-overload]
        mesh.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.int32))  # type: ignore[call-overload]
        self._scene.add_triangles(mesh)
        self._o3d = o3d

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cast rays; returns (distance (N,) float64 m, inf where nothing is hit; normals (N, 3)).

        Args:
            origins: (N, 3) world frame, m.
            directions: (N, 3) unit vectors, world frame.
        """
        rays = np.empty((origins.shape[0], 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        # open3d's stubs make Tensor's dtype and device required; they default from the array
        out = self._scene.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]
        return out["t_hit"].numpy().astype(np.float64), out["primitive_normals"].numpy().astype(
            np.float64
        )

    def horizontal_clearance(
        self, x: float, y: float, heights: np.ndarray, n_rays: int = 24
    ) -> float:
        """Shortest horizontal distance (m) from the vertical line at (x, y) to the world.

        Casts ``n_rays`` horizontal rays at each height above the floor (``heights`` in m).
        """
        angles = np.arange(n_rays) * (2.0 * np.pi / n_rays)
        dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros(n_rays)], axis=1)
        origins = np.repeat(
            np.stack(
                [np.full(len(heights), x), np.full(len(heights), y), self.floor_z + heights], axis=1
            ),
            n_rays,
            axis=0,
        )
        dist, _ = self.cast(origins, np.tile(dirs, (len(heights), 1)))
        return float(dist.min())

    def escape_fraction(self, n_rays: int = 2000, seed: int = 0) -> float:
        """Fraction of random rays from the start (0.3 m above the floor) that hit nothing."""
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(n_rays, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        x, y, _ = self.start_pose
        origins = np.tile([x, y, self.floor_z + 0.3], (n_rays, 1))
        dist, _ = self.cast(origins, d)
        return float(np.mean(~np.isfinite(dist)))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min (3,), max (3,)) corners of the axis-aligned bounding box, m."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def save(self, path: str | Path) -> None:
        """Write the world mesh (the ground truth) to ``path``; format from the suffix."""
        import trimesh

        trimesh.Trimesh(self.vertices, self.triangles, process=False).export(str(path))


def builtin_world(name: str, seed: int = 0) -> World:
    """A built-in world by name (box, corridor, basement, mine)."""
    from muqi_graph.sim import worlds

    w = worlds.build_world(name, seed=seed)  # WorldError for an unknown name
    return World(
        name=w.name,
        vertices=np.asarray(w.vertices, dtype=np.float64),
        triangles=np.asarray(w.triangles, dtype=np.int32),
        start_pose=cast(tuple[float, float, float], tuple(w.start_pose)),
        floor_z=0.0,
        route=tuple(cast(tuple[float, float], tuple(p)) for p in w.route),
        dimensions=dict(w.dimensions),
        description=w.description,
    )


@contextmanager
def _quiet_mesh_loading() -> Iterator[None]:
    """While trimesh parses a file: no log records (it logs tracebacks of the fallbacks it tries
    on a malformed file, which would reach the user's terminal) and no numpy warnings."""
    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _read_mesh_file(
    path: Path, units: str, memory_budget_mb: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    from muqi_graph.io.limits import check_mesh_budget

    if not path.exists():
        raise WorldError(f"{path}: world file not found")
    if path.is_dir():
        raise WorldError(f"{path}: is a folder, expected a mesh file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise WorldError(
            f"{path}: unsupported mesh format {path.suffix!r}; "
            f"use one of {', '.join(MESH_SUFFIXES)}"
        )
    if path.stat().st_size == 0:
        raise WorldError(f"{path}: world file is empty")
    check_mesh_budget(path, memory_budget_mb)
    try:
        with _quiet_mesh_loading():
            loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on malformed files
        first = str(exc).splitlines()[0] if str(exc) else "no detail"
        raise WorldError(f"{path}: not a readable mesh ({type(exc).__name__}: {first})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise WorldError(f"{path}: contains no triangle mesh")
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * UNIT_SCALE[units]
    triangles = np.asarray(loaded.faces, dtype=np.int64)
    if len(vertices) == 0 or len(triangles) == 0:
        raise WorldError(f"{path}: mesh has no triangles")
    # a malformed file can parse into vertices without three coordinates or faces without three
    # corners (e.g. OBJ lines cut short); open3d would fail on them deep inside
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise WorldError(f"{path}: vertices have shape {vertices.shape}, expected (N, 3)")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise WorldError(f"{path}: faces have shape {triangles.shape}, expected (M, 3) triangles")
    if not np.all(np.isfinite(vertices)):
        raise WorldError(f"{path}: mesh has non-finite vertex coordinates")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise WorldError(f"{path}: triangle indices out of range")
    return vertices, triangles.astype(np.int32)


def _find_floor(world: World, x: float, y: float) -> float:
    lo, hi = world.bounds()
    z_mid = 0.5 * (lo[2] + hi[2])
    dist, _ = world.cast(np.array([[x, y, z_mid]]), np.array([[0.0, 0.0, -1.0]]))
    if not np.isfinite(dist[0]):
        raise WorldError(f"{world.name}: no floor below the start position ({x:.2f}, {y:.2f})")
    return float(z_mid - dist[0])


def load_world(
    name_or_path: str,
    *,
    units: str = "m",
    seed: int = 0,
    start_pose: tuple[float, float, float] | None = None,
    memory_budget_mb: float | None = None,
) -> World:
    """Load a built-in world or a mesh file and check that the robot can be simulated in it.

    Args:
        name_or_path: ``box``, ``corridor``, ``basement``, ``mine`` or a mesh file path.
        units: units of a mesh file (``m``, ``cm``, ``mm``).
        seed: seed of a procedural built-in world.
        start_pose: (x m, y m, yaw rad) overriding the world's start; for a file the default is
            the centre of its bounding box, on the floor found below it.
        memory_budget_mb: refuse a mesh file whose loading would need more (None: no check;
            see :mod:`muqi_graph.io.limits`).

    Raises:
        WorldError: unknown name, missing/empty/unreadable file, over the memory budget, or a
            world not closed enough for ray casting around the start.
    """
    from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES

    if units not in UNIT_SCALE:
        raise WorldError(f"unknown units {units!r}; use m, cm or mm")
    if name_or_path in BUILTIN_WORLD_NAMES:
        world = builtin_world(name_or_path, seed=seed)
        if start_pose is not None:
            world.start_pose = start_pose
    else:
        path = Path(name_or_path)
        if path.suffix == "" and not path.exists():
            raise WorldError(
                f"unknown world {name_or_path!r}; "
                f"built-in worlds: {', '.join(BUILTIN_WORLD_NAMES)}, or give a mesh file"
            )
        vertices, triangles = _read_mesh_file(path, units, memory_budget_mb)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        start = start_pose or (float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])), 0.0)
        try:
            world = World(name=str(path), vertices=vertices, triangles=triangles, start_pose=start)
        except RuntimeError as exc:  # open3d refuses the triangles (its message spans lines)
            detail = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().splitlines()
            first = detail[0][:160] if detail else "no detail"
            raise WorldError(f"{path}: the ray caster refuses the mesh ({first})") from None
        world.floor_z = _find_floor(world, start[0], start[1])
    escaped = world.escape_fraction()
    if escaped > MAX_ESCAPE_FRACTION:
        raise WorldError(
            f"{world.name}: not closed enough to ray-cast: "
            f"{100 * escaped:.1f} % of rays from the start hit nothing "
            f"(at most {100 * MAX_ESCAPE_FRACTION:.0f} % allowed)"
        )
    return world
