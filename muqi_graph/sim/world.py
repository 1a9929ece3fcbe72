"""A world the simulated robot drives in: a triangle mesh with an open3d ray-casting scene.

Worlds come from the built-in generators (:mod:`muqi_graph.sim.worlds`), from a mesh file
(PLY, OBJ, STL, GLB/GLTF, OFF, COLLADA DAE) or from a composition of tiles (a YAML of meshes and
poses, :mod:`muqi_graph.sim.tiles`). Files are read with trimesh, which triangulates quad and
polygon faces (open3d's OBJ reader silently drops them, so it is not used for loading) and
applies a COLLADA file's node transforms. The world frame is the mesh's frame, metres, z up.

Units: ``units="auto"`` (the default) takes the scale from the file where it states one (a
COLLADA ``<asset><unit meter="0.01"/>`` is centimetres; trimesh reports it as ``loaded.units``
and leaves the coordinates as written, so the scale is applied here once), else metres; ``m``,
``cm`` or ``mm`` override whatever the file says.

Open ends: a tile cut from a longer drift (the SubT models) is open where it joins the next one,
and rays leaving through the opening hit nothing. Such a world gets *end caps*: a closed box
:data:`CAP_MARGIN` beyond its bounding box on every side, far outside the lidar's range (so the
lidar reports no return through an opening, as in a longer drift), marked in ``World.cap_mask``:
caps are not in the saved ground-truth mesh (:meth:`World.save`, what map evaluation compares
with), have no floor (:meth:`World.floor_heights` is NaN over them) and count as hits only in the
closure check. A mesh file is capped when some rays from the start hit nothing although the mesh
is above and below the start (:func:`open_at_ends_only`: open ends, closed above and below); a
composition says ``cap_ends: auto | true | false``.

The robot's floor: ``World.floor_z`` is the floor height under the start pose;
:meth:`World.floor_heights` gives the floor under any (x, y) for uneven ground.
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
UNIT_CHOICES = ("auto", *UNIT_SCALE)
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf", ".off", ".dae")
COMPOSITION_SUFFIXES = (".yaml", ".yml")
# End caps stand this far outside the world's bounding box, m (the lidar's range is 6 m).
CAP_MARGIN = 20.0
# A floor is searched for from this far above the world's top, m.
_ABOVE_TOP = 1.0
# A floor found from above lies at least this far below the roof over it, m.
FLOOR_MIN_HEADROOM = 0.3
# Surfaces a vertical ray passes at most when looking for the floor.
_MAX_LAYERS = 8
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
        description: one paragraph on the world.
        cap_mask: (M,) bool, True for the triangles of end caps (not surface; see the module
            docstring), or None when there are none.
        flat_floor: the floor is one plane at ``floor_z`` wherever the base can go (the flat
            built-in worlds), so the simulator need not cast its contacts' rays.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    start_pose: tuple[float, float, float]
    floor_z: float = 0.0
    route: tuple[tuple[float, float], ...] = ()
    dimensions: dict[str, float] = field(default_factory=dict)
    description: str = ""
    cap_mask: np.ndarray | None = None
    flat_floor: bool = False

    def __post_init__(self) -> None:
        import open3d as o3d

        self._scene = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        # open3d's stubs make Tensor's dtype and device required; they default from the array
        mesh.vertex.positions = o3d.core.Tensor(self.vertices.astype(np.float32))  # type: ignore[call-overload]
        mesh.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.int32))  # type: ignore[call-overload]
        self._scene.add_triangles(mesh)
        self._o3d = o3d
        v = self.vertices
        if self.cap_mask is not None and self.cap_mask.any():
            v = v[np.unique(self.triangles[~self.cap_mask])]
        self._bounds = (v.min(axis=0), v.max(axis=0))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cast rays; returns (distance (N,) float64 m, inf where nothing is hit; normals (N, 3)).

        Args:
            origins: (N, 3) world frame, m.
            directions: (N, 3) unit vectors, world frame.
        """
        out = self._cast_raw(origins, directions)
        return out["t_hit"].numpy().astype(np.float64), out["primitive_normals"].numpy().astype(
            np.float64
        )

    def _cast_raw(self, origins: np.ndarray, directions: np.ndarray) -> dict:
        """open3d's answer (t_hit, primitive_ids, primitive_normals tensors) for (N, 3) origins
        and unit directions, world frame."""
        rays = np.empty((origins.shape[0], 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        # open3d's stubs make Tensor's dtype and device required; they default from the array
        return self._scene.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]

    def _cast_surface(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) distance m to the first hit, NaN where nothing or an end cap is hit first.

        Args:
            origins: (N, 3) world frame, m.
            directions: (N, 3) unit vectors, world frame.
        """
        t, ids = self.cast_hits(origins, directions)
        hit = np.isfinite(t)
        if self.cap_mask is not None:
            hit[hit] &= ~self.cap_mask[ids[hit]]
        return np.where(hit, t, np.nan)

    def cast_hits(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cast rays; returns (distance (N,) float64 m, inf where nothing is hit; index (N,) int64
        of the triangle hit, meaningless where nothing is).

        Args:
            origins: (N, 3) world frame, m.
            directions: (N, 3) unit vectors, world frame.
        """
        out = self._cast_raw(origins, directions)
        t_hit = out["t_hit"].numpy().astype(np.float64)
        return t_hit, out["primitive_ids"].numpy().astype(np.int64)

    def floor_heights(self, xy: np.ndarray, z_from: float | np.ndarray | None = None) -> np.ndarray:
        """Height of the floor under points: (N,) float64 m, world frame; NaN where there is none.

        With ``z_from`` (a scalar or (N,) heights, m, in the free space: e.g. a little above the
        robot's current floor) the floor is the first surface straight below it. Without, a
        vertical ray from above the world's top counts the surfaces it passes (whatever way
        they face): the 1st, 3rd, ... enter the free space (a roof), the 2nd, 4th, ... leave it
        (a floor); the floor is the first leaving surface at least :data:`FLOOR_MIN_HEADROOM`
        below the roof over it ("cast down from just below the roof"; the top of a beam or a
        cable tray just under the roof is not taken, and in a world of several levels the upper
        one is). NaN where a ray hits nothing, an end cap, or more than :data:`_MAX_LAYERS`
        surfaces first. Where the count fails (a surface that is no closed shell, such as a
        single sheet hanging under the roof), a surface whose normal points up leaves the free
        space and one whose normal points down enters it (the worlds here face their free space).

        Args:
            xy: (N, 2) world frame, m.
            z_from: None, or the height(s) to look down from, m.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        n = len(xy)
        down_dir = np.array([0.0, 0.0, -1.0])
        floor = np.full(n, np.nan)
        if z_from is not None:
            z = np.broadcast_to(np.asarray(z_from, dtype=np.float64), (n,)).copy()
            ok = np.nonzero(np.isfinite(z))[0]
            if len(ok):
                d = self._cast_surface(
                    np.column_stack([xy[ok], z[ok]]), np.tile(down_dir, (len(ok), 1))
                )
                floor[ok] = z[ok] - d
            return floor
        floor = self._floor_from_above(xy, by_normals=False)
        gaps = np.nonzero(np.isnan(floor))[0]
        if len(gaps):
            floor[gaps] = self._floor_from_above(xy[gaps], by_normals=True)
        return floor

    def _floor_from_above(self, xy: np.ndarray, by_normals: bool) -> np.ndarray:
        """(N,) floor heights m (NaN: none) from above the world's top: a surface enters the free
        space by parity (1st, 3rd, ...) or, ``by_normals``, where its normal points down."""
        n = len(xy)
        z = np.full(n, float(self.bounds()[1][2]) + _ABOVE_TOP)
        floor = np.full(n, np.nan)
        roof = np.full(n, np.nan)  # the last surface that entered the free space, m
        inside = np.zeros(n, bool)  # parity: between an entering and a leaving surface
        active = np.arange(n)
        for _ in range(_MAX_LAYERS):
            if not len(active):
                break
            out = self._cast_raw(
                np.column_stack([xy[active], z[active]]),
                np.tile([0.0, 0.0, -1.0], (len(active), 1)),
            )
            t = out["t_hit"].numpy().astype(np.float64)
            hit = np.isfinite(t)
            if self.cap_mask is not None:
                ids = out["primitive_ids"].numpy().astype(np.int64)
                hit[hit] &= ~self.cap_mask[ids[hit]]
            zh = z[active] - np.where(hit, t, 0.0)
            if by_normals:
                leaving = out["primitive_normals"].numpy()[:, 2] > 0.0
            else:
                leaving = inside[active]
            r = roof[active]
            accept = hit & leaving & (np.isnan(r) | (r - zh >= FLOOR_MIN_HEADROOM))
            if not by_normals:
                accept &= np.isfinite(r)
            floor[active[accept]] = zh[accept]
            enter = hit & ~leaving
            roof[active[enter]] = zh[enter]
            inside[active[hit]] = ~inside[active[hit]]
            z[active] = zh - 1e-4
            active = active[hit & ~accept]
        return floor

    def floor_height_at(self, x: float, y: float, z: float | None = None) -> float:
        """Floor height (m) under (x, y), NaN where none; see :meth:`floor_heights`."""
        return float(self.floor_heights(np.array([[x, y]]), z)[0])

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

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """The world's surface without end caps: (vertices (N, 3) m, triangles (M, 3) int32)."""
        if self.cap_mask is None or not self.cap_mask.any():
            return self.vertices, self.triangles
        tri = self.triangles[~self.cap_mask]
        used, inv = np.unique(tri, return_inverse=True)
        return self.vertices[used], inv.reshape(tri.shape).astype(np.int32)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min (3,), max (3,)) corners of the surface's axis-aligned bounding box (end caps
        left out), m."""
        return self._bounds[0].copy(), self._bounds[1].copy()

    def save(self, path: str | Path) -> None:
        """Write the world's surface (the ground truth, end caps left out) to ``path``; format
        from the suffix."""
        import trimesh

        v, t = self.surface()
        trimesh.Trimesh(v, t, process=False).export(str(path))


def builtin_world(name: str, seed: int = 0) -> World:
    """A built-in world by name (box, corridor, basement, mine, ramp)."""
    from muqi_graph.sim import worlds

    w = worlds.build_world(name, seed=seed)  # WorldError for an unknown name
    return World(
        name=w.name,
        vertices=np.asarray(w.vertices, dtype=np.float64),
        triangles=np.asarray(w.triangles, dtype=np.int32),
        start_pose=cast(tuple[float, float, float], tuple(w.start_pose)),
        floor_z=float(w.dimensions.get("start_floor_z", 0.0)),
        route=tuple(cast(tuple[float, float], tuple(p)) for p in w.route),
        dimensions=dict(w.dimensions),
        description=w.description,
        flat_floor=name in worlds.BUILTIN_WORLD_NAMES,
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


def check_units(units: str, where: str = "units") -> None:
    """Raise WorldError unless ``units`` is one of :data:`UNIT_CHOICES`."""
    if units not in UNIT_CHOICES:
        raise WorldError(f"{where}: unknown units {units!r}; use {', '.join(UNIT_CHOICES)}")


def _file_unit_scale(path: Path, declared: object) -> float:
    """Metres per file unit from what trimesh read of the file (``loaded.units``: ``"meters"``,
    ``"0.01 * meters"``, None where the format or file states none: then metres)."""
    if not declared:
        return 1.0
    import trimesh

    try:
        scale = float(trimesh.units.unit_conversion(str(declared), "meters"))
    except (ValueError, KeyError, TypeError):
        raise WorldError(
            f"{path}: unknown unit {declared!r} in the file; give --units m, cm or mm"
        ) from None
    if not np.isfinite(scale) or scale <= 0:
        raise WorldError(f"{path}: unit {declared!r} gives scale {scale}; give --units")
    return scale


def read_mesh_file(
    path: Path, units: str = "auto", memory_budget_mb: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Read a mesh file into (vertices (N, 3) float64 m, triangles (M, 3) int32), world frame.

    ``units``: ``auto`` (the file's own unit where it states one, COLLADA's ``<unit meter>``,
    else metres) or ``m``/``cm``/``mm`` overriding it. A COLLADA file's node transforms are
    applied (trimesh flattens its scene).

    Raises:
        WorldError: missing, empty, unsupported, unreadable or malformed file; over the budget.
    """
    import trimesh

    from muqi_graph.io.limits import check_mesh_budget

    check_units(units)
    if not path.exists():
        raise WorldError(f"{path}: world file not found")
    if path.is_dir():
        raise WorldError(f"{path}: is a folder, expected a mesh file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise WorldError(
            f"{path}: unsupported mesh format {path.suffix!r}; "
            f"use one of {', '.join(MESH_SUFFIXES + COMPOSITION_SUFFIXES)}"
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
    scale = (
        _file_unit_scale(path, getattr(loaded, "units", None))
        if units == "auto"
        else UNIT_SCALE[units]
    )
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * scale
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


def make_world(
    name: str,
    vertices: np.ndarray,
    triangles: np.ndarray,
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    cap_mask: np.ndarray | None = None,
) -> World:
    """A World from raw arrays; WorldError (one line) where open3d refuses the triangles."""
    try:
        return World(
            name=name,
            vertices=vertices,
            triangles=triangles,
            start_pose=start_pose,
            cap_mask=cap_mask,
        )
    except RuntimeError as exc:  # open3d refuses the triangles (its message spans lines)
        detail = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().splitlines()
        first = detail[0][:160] if detail else "no detail"
        raise WorldError(f"{name}: the ray caster refuses the mesh ({first})") from None


def open_at_ends_only(world: World) -> bool:
    """Whether ``world`` looks like a drift open only at its ends, to be capped: some rays from
    the start escape (the closure check's rays), yet straight up and straight down from the start
    and from the points 0.5 m around it (4 directions) the mesh is hit: a roof above and a floor
    below. An open floor, a start outside the mesh or on its roof fail this and stay uncapped."""
    if world.escape_fraction() == 0.0:
        return False
    x, y, _ = world.start_pose
    pts = np.array(
        [[x, y]] + [[x + dx, y + dy] for dx, dy in ((0.5, 0), (-0.5, 0), (0, 0.5), (0, -0.5))]
    )
    o = np.column_stack([pts, np.full(len(pts), world.floor_z + 0.3)])
    up, _ = world.cast(o, np.tile([0.0, 0.0, 1.0], (len(o), 1)))
    down, _ = world.cast(o, np.tile([0.0, 0.0, -1.0], (len(o), 1)))
    return bool(np.isfinite(up).all() and np.isfinite(down).all())


def with_end_caps(world: World) -> World:
    """``world`` with end caps added: a closed box :data:`CAP_MARGIN` outside its bounding box
    (12 triangles, marked in ``cap_mask``); start pose, floor and route kept."""
    from muqi_graph.sim.tiles import cap_box

    lo, hi = world.bounds()
    cv, ct = cap_box(lo - CAP_MARGIN, hi + CAP_MARGIN)
    old = world.cap_mask if world.cap_mask is not None else np.zeros(len(world.triangles), bool)
    capped = make_world(
        world.name,
        np.concatenate([world.vertices, cv]),
        np.concatenate([world.triangles, ct + len(world.vertices)]).astype(np.int32),
        world.start_pose,
        np.concatenate([old, np.ones(len(ct), bool)]),
    )
    capped.floor_z, capped.route = world.floor_z, world.route
    capped.dimensions, capped.description = world.dimensions, world.description
    return capped


# the default start of a file world: candidates on this grid, m
_START_GRID = 0.25
_START_HEADROOM = 1.0  # m of free height above the floor
_START_LEVEL = 0.05  # m: the floor 0.3 m around the point within this of its height
_START_CLEARANCE = 0.5  # m: nothing nearer horizontally, 0.1-0.5 m above the floor


def default_start(world: World, max_candidates: int = 200_000) -> tuple[float, float, float]:
    """The default start of a file world: a point on its floor near the middle, facing along the
    longest free direction.

    Candidates are the points of a :data:`_START_GRID` grid over the bounding box (coarser where
    it would exceed ``max_candidates``) whose floor (:meth:`World.floor_heights`, below the roof)
    has at least :data:`_START_HEADROOM` of free height above it, is level within
    :data:`_START_LEVEL` 0.3 m around, and has nothing within :data:`_START_CLEARANCE`
    horizontally at 0.1, 0.3 and 0.5 m above it. The candidate nearest the bounding box's centre
    (x, y) wins; its yaw is the one of 36 horizontal directions (0.3 m above the floor) with the
    farthest hit. Where no candidate qualifies, the centre itself (yaw 0), as before.

    Returns:
        (x m, y m, yaw rad).
    """
    lo, hi = world.bounds()
    centre = 0.5 * (lo[:2] + hi[:2])
    step = _START_GRID
    span = hi[:2] - lo[:2]
    while np.prod(np.floor(span / step) + 1) > max_candidates:
        step *= 2.0
    gx = centre[0] + step * np.arange(
        -np.floor(span[0] / 2 / step), np.floor(span[0] / 2 / step) + 1
    )
    gy = centre[1] + step * np.arange(
        -np.floor(span[1] / 2 / step), np.floor(span[1] / 2 / step) + 1
    )
    xy = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    xy = xy[np.argsort(np.hypot(*(xy - centre).T), kind="stable")]
    z = world.floor_heights(xy)
    ok = np.isfinite(z)
    xy, z = xy[ok], z[ok]
    if len(xy):
        up = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
        head, _ = world.cast(np.column_stack([xy, z + 0.01]), up)
        keep = head >= _START_HEADROOM
        xy, z = xy[keep], z[keep]
    if len(xy):
        offs = 0.3 * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        around = world.floor_heights(
            (xy[:, None, :] + offs[None]).reshape(-1, 2), np.repeat(z + 0.3, 4)
        ).reshape(-1, 4)
        level = np.all(np.abs(around - z[:, None]) <= _START_LEVEL, axis=1)
        xy, z = xy[level], z[level]
    n_dir = 24
    ang = np.arange(n_dir) * (2.0 * np.pi / n_dir)
    dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros(n_dir)], axis=1)
    for k0 in range(0, len(xy), 256):  # nearest first, in batches
        bxy, bz = xy[k0 : k0 + 256], z[k0 : k0 + 256]
        clear = np.full(len(bxy), np.inf)
        for h in (0.1, 0.3, 0.5):
            o = np.repeat(np.column_stack([bxy, bz + h]), n_dir, axis=0)
            dist, _ = world.cast(o, np.tile(dirs, (len(bxy), 1)))
            clear = np.minimum(clear, dist.reshape(-1, n_dir).min(axis=1))
        good = np.nonzero(clear >= _START_CLEARANCE)[0]
        if len(good):
            x, y = (float(round(c, 6)) for c in bxy[good[0]])
            look = np.linspace(0.0, 2.0 * np.pi, 36, endpoint=False)
            far = world._cast_surface(
                np.tile([x, y, float(bz[good[0]]) + 0.3], (36, 1)),
                np.stack([np.cos(look), np.sin(look), np.zeros(36)], axis=1),
            )
            far = np.where(np.isfinite(far), far, 1e9)  # an open end or a cap: the longest
            return x, y, float(look[int(np.argmax(far))])
    return float(centre[0]), float(centre[1]), 0.0


def _find_floor(world: World, x: float, y: float) -> float:
    """The floor under (x, y) (:meth:`World.floor_heights`); for a mesh that is no shell there
    (one surface, e.g. an open floor: the closure check then refuses it), the first surface below
    the middle of the bounding box, as before."""
    z = world.floor_height_at(x, y)
    if not np.isfinite(z):
        lo, hi = world.bounds()
        z_mid = 0.5 * (lo[2] + hi[2])
        z = z_mid - float(
            world._cast_surface(np.array([[x, y, z_mid]]), np.array([[0.0, 0.0, -1.0]]))[0]
        )
    if not np.isfinite(z):
        raise WorldError(f"{world.name}: no floor below the start position ({x:.2f}, {y:.2f})")
    return z


def load_world(
    name_or_path: str,
    *,
    units: str = "auto",
    seed: int = 0,
    start_pose: tuple[float, float, float] | None = None,
    memory_budget_mb: float | None = None,
) -> World:
    """Load a built-in world, a mesh file or a composition of tiles, and check that the robot can
    be simulated in it.

    Args:
        name_or_path: a built-in name (``box``, ``corridor``, ``basement``, ``mine``, ``ramp``), a
            mesh file (PLY, OBJ, STL, GLB/GLTF, OFF, DAE) or a composition YAML
            (:mod:`muqi_graph.sim.tiles`).
        units: units of a single mesh file: ``auto`` (the file's own where it states one, else
            metres), ``m``, ``cm``, ``mm``. Ignored for built-in worlds and compositions (each
            tile of a composition has its own ``units``).
        seed: seed of a procedural built-in world.
        start_pose: (x m, y m, yaw rad) overriding the world's start; for a file (or a
            composition without ``start``) the default is :func:`default_start`.
        memory_budget_mb: refuse a mesh file whose loading would need more (None: no check;
            see :mod:`muqi_graph.io.limits`).

    Raises:
        WorldError: unknown name, missing/empty/unreadable file, bad composition, over the memory
            budget, or a world not closed enough for ray casting around the start.
    """
    from muqi_graph.sim.worlds import WORLD_NAMES

    check_units(units)
    if name_or_path in WORLD_NAMES:
        world = builtin_world(name_or_path, seed=seed)
        if start_pose is not None:
            world.start_pose = start_pose
            if not world.flat_floor:  # else one floor at z = 0
                world.floor_z = _find_floor(world, start_pose[0], start_pose[1])
    else:
        path = Path(name_or_path)
        if path.suffix == "" and not path.exists():
            raise WorldError(
                f"unknown world {name_or_path!r}; "
                f"built-in worlds: {', '.join(WORLD_NAMES)}, or give a mesh file"
            )
        if path.suffix.lower() in COMPOSITION_SUFFIXES:
            from muqi_graph.sim.tiles import load_composition

            world = load_composition(path, start_pose, memory_budget_mb)
        else:
            vertices, triangles = read_mesh_file(path, units, memory_budget_mb)
            world = make_world(str(path), vertices, triangles)
            world.start_pose = start_pose or default_start(world)
            world.floor_z = _find_floor(world, world.start_pose[0], world.start_pose[1])
            if open_at_ends_only(world):
                world = with_end_caps(world)
    check_closed(world)
    return world


def check_closed(world: World) -> None:
    """Raise WorldError when more than :data:`MAX_ESCAPE_FRACTION` of the rays from the start
    hit nothing."""
    escaped = world.escape_fraction()
    if escaped > MAX_ESCAPE_FRACTION:
        raise WorldError(
            f"{world.name}: not closed enough to ray-cast: "
            f"{100 * escaped:.1f} % of rays from the start hit nothing "
            f"(at most {100 * MAX_ESCAPE_FRACTION:.0f} % allowed)"
        )
