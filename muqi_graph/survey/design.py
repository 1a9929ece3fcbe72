"""The design a drive is compared with: a profile along the centreline (as Vulcan's *Create UG
Drive* takes it: width or left/right offsets, wall height, back height, floor offset, per chainage)
or a design solid (a closed triangle mesh cut square to the centreline like the as-built).

Section coordinates are those of :mod:`muqi_graph.survey.sections`: ``u`` to the right of the
centreline, ``v`` up from the floor-level point on the centreline (the station origin), metres.

YAML form::

    profile: {width: 3.6, wall_height: 3.5, back_height: 4.2, shape: arched}
    segments:                      # optional overrides, later entries win
      - {from_chainage: 0, to_chainage: 20, drift: 0, width: 4.0}

Profile keys: ``width`` (or ``left`` and ``right``, the offsets of the walls from the centreline),
``wall_height``, ``back_height`` (the crown on the centre; defaults to ``wall_height``), ``shape``
(``arched`` or ``flat``), ``floor_offset`` (design floor above the station origin). A segment
takes ``from_chainage``, ``to_chainage`` (m, inclusive; either may be left out), ``drift`` (an id
of :class:`Stations.drift`; left out: every drift) and any profile key.

The arch is the built-in mine's back (:func:`muqi_graph.sim.worlds._build_mine`): at a distance
``d`` from the nearer wall, ``v = wall_h + (crown - wall_h) * sqrt(1 - (1 - s)^2)`` with
``s = clip(d / half_width, 0, 1)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from muqi_graph.errors import InputError

if TYPE_CHECKING:
    from muqi_graph.survey.centreline import Stations

MESH_SUFFIXES = (".ply", ".obj", ".stl")
SHAPES = ("arched", "flat")


@dataclass(frozen=True)
class DesignProfile:
    """A drive profile in section coordinates (m).

    Attributes:
        width_m: wall to wall, m (used when ``left_m``/``right_m`` are not given).
        wall_height_m: height of the straight walls above the design floor, m.
        back_height_m: crown height on the centre above the design floor, m (= wall height for a
            flat back); ignored for ``shape="flat"``.
        shape: "arched" (the mine's arch) or "flat".
        floor_offset_m: design floor above the station origin (the grade line), m.
        left_m, right_m: offsets of the left and right walls from the centreline, m (positive);
            an asymmetric drive. When given they override ``width_m``.
    """

    width_m: float
    wall_height_m: float
    back_height_m: float
    shape: str = "arched"
    floor_offset_m: float = 0.0
    left_m: float | None = None
    right_m: float | None = None

    @property
    def left(self) -> float:
        """Offset of the left wall from the centreline, m (positive)."""
        return 0.5 * self.width_m if self.left_m is None else self.left_m

    @property
    def right(self) -> float:
        """Offset of the right wall from the centreline, m (positive)."""
        return 0.5 * self.width_m if self.right_m is None else self.right_m

    @property
    def crown(self) -> float:
        """Crown height above the design floor, m."""
        return self.wall_height_m if self.shape == "flat" else self.back_height_m

    def area(self) -> float:
        """Analytic cross-section area, m2 (the arch's excess is pi/4 of its bounding box)."""
        w = self.left + self.right
        return w * self.wall_height_m + (self.crown - self.wall_height_m) * w * math.pi / 4.0

    def check(self, where: str = "design") -> None:
        """Raise InputError naming ``where`` when a dimension is impossible."""
        if self.shape not in SHAPES:
            raise InputError(f"{where}: shape {self.shape!r}; expected one of {', '.join(SHAPES)}")
        for name in ("width_m", "wall_height_m", "back_height_m", "floor_offset_m"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"{where}: {name[:-2]} must be a finite number")
        if self.left <= 0 or self.right <= 0 or not math.isfinite(self.left + self.right):
            raise InputError(f"{where}: width (or left/right) must be positive")
        if self.wall_height_m <= 0:
            raise InputError(f"{where}: wall_height must be positive")
        if self.shape == "arched" and self.back_height_m < self.wall_height_m:
            raise InputError(
                f"{where}: back_height {self.back_height_m} is below wall_height "
                f"{self.wall_height_m}"
            )


def design_ring(profile: DesignProfile, n: int = 128) -> np.ndarray:
    """The profile as a closed ring (P, 2) float64 in (u right, v up) section coordinates, m.

    Counter-clockwise: floor left to right, right wall up, the back (``n`` points of the arch, or
    the flat back) right to left, left wall down; the first point is repeated at the end.
    """
    lo, ro = profile.left, profile.right
    f0 = profile.floor_offset_m
    wh = profile.wall_height_m
    if profile.shape == "flat" or profile.crown <= wh:
        back = np.array([[ro, f0 + wh], [-lo, f0 + wh]])
    else:
        half = 0.5 * (lo + ro)
        centre = 0.5 * (ro - lo)
        # cosine spacing: dense near the walls, where the arch is steep
        t = 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, max(int(n), 3))))
        u = ro - (lo + ro) * t
        s = np.clip((half - np.abs(u - centre)) / half, 0.0, 1.0)
        v = f0 + wh + (profile.crown - wh) * np.sqrt(np.clip(1.0 - (1.0 - s) ** 2, 0.0, None))
        back = np.column_stack([u, v])
    ring = np.concatenate([[[-lo, f0], [ro, f0]], back, [[-lo, f0]]]).astype(np.float64)
    return ring


@dataclass(frozen=True)
class DesignSegment:
    """A profile override over a chainage range of one drift (or every drift when ``drift`` is
    None); ``values`` holds DesignProfile field names and values."""

    from_chainage: float = -math.inf
    to_chainage: float = math.inf
    drift: int | None = None
    values: Mapping[str, Any] = field(default_factory=dict)

    def covers(self, drift: int, chainage: float) -> bool:
        """True when this segment applies at ``chainage`` (m) of ``drift``."""
        return (self.drift is None or self.drift == drift) and (
            self.from_chainage <= chainage <= self.to_chainage
        )


@dataclass(frozen=True)
class Design:
    """A design: a profile with per-segment overrides, or a design solid.

    Attributes:
        profile: the default profile (None for a mesh design).
        segments: overrides, later ones win.
        mesh: (V (N, 3) float64 world m, F (M, 3) int) of a design solid, or None.
        source: the file it was read from, if any.
    """

    profile: DesignProfile | None = None
    segments: tuple[DesignSegment, ...] = ()
    mesh: tuple[np.ndarray, np.ndarray] | None = None
    source: Path | None = None

    def profile_at(self, drift: int, chainage: float) -> DesignProfile:
        """The profile at ``chainage`` (m) of ``drift`` (raises InputError for a mesh design)."""
        if self.profile is None:
            raise InputError(f"{self.source or 'design'}: a design mesh has no profile")
        p = self.profile
        for seg in self.segments:
            if seg.covers(drift, chainage):
                p = replace(p, **seg.values)
        return p


_KEYS = {
    "width": "width_m",
    "wall_height": "wall_height_m",
    "back_height": "back_height_m",
    "shape": "shape",
    "floor_offset": "floor_offset_m",
    "left": "left_m",
    "right": "right_m",
}
_SEGMENT_KEYS = {"from_chainage", "to_chainage", "drift"}


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where}: expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{where}: expected a finite number, got {value!r}")
    return x


def _profile_values(d: Mapping[str, Any], where: str, allowed_extra: set[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if k in allowed_extra:
            continue
        if k not in _KEYS:
            raise InputError(f"{where}: unknown field {k!r} (expected {', '.join(sorted(_KEYS))})")
        if k == "shape":
            if v not in SHAPES:
                raise InputError(f"{where}.shape: {v!r}; expected one of {', '.join(SHAPES)}")
            out["shape"] = v
        else:
            out[_KEYS[k]] = _number(v, f"{where}.{k}")
    return out


def design_from_mapping(doc: Any, source: str | Path = "design") -> Design:
    """Build a Design from a parsed YAML document (see the module doc); InputError names
    ``source`` and the field when it is malformed."""
    src = str(source)
    if not isinstance(doc, Mapping):
        raise InputError(f"{src}: expected a mapping with a 'profile' field")
    unknown = set(doc) - {"profile", "segments"}
    if unknown:
        raise InputError(
            f"{src}: unknown field {sorted(unknown)[0]!r} (expected profile, segments)"
        )
    prof = doc.get("profile")
    if not isinstance(prof, Mapping):
        raise InputError(f"{src}: profile: expected a mapping (width, wall_height, ...)")
    values = _profile_values(prof, f"{src}: profile", set())
    if "width_m" not in values and not {"left_m", "right_m"} <= set(values):
        raise InputError(f"{src}: profile.width missing (or give both left and right)")
    if "wall_height_m" not in values:
        raise InputError(f"{src}: profile.wall_height missing")
    values.setdefault("width_m", values.get("left_m", 0.0) + values.get("right_m", 0.0))
    values.setdefault("back_height_m", values["wall_height_m"])
    profile = DesignProfile(**values)
    profile.check(f"{src}: profile")
    segs_doc = doc.get("segments") or []
    if not isinstance(segs_doc, list):
        raise InputError(f"{src}: segments: expected a list")
    segments = []
    for i, s in enumerate(segs_doc):
        where = f"{src}: segments[{i}]"
        if not isinstance(s, Mapping):
            raise InputError(f"{where}: expected a mapping")
        vals = _profile_values(s, where, _SEGMENT_KEYS)
        lo = _number(s["from_chainage"], f"{where}.from_chainage") if "from_chainage" in s else None
        hi = _number(s["to_chainage"], f"{where}.to_chainage") if "to_chainage" in s else None
        drift = s.get("drift")
        if drift is not None and (isinstance(drift, bool) or not isinstance(drift, int)):
            raise InputError(f"{where}.drift: expected an integer drift id, got {drift!r}")
        seg = DesignSegment(
            from_chainage=-math.inf if lo is None else lo,
            to_chainage=math.inf if hi is None else hi,
            drift=drift,
            values=vals,
        )
        if seg.from_chainage > seg.to_chainage:
            raise InputError(f"{where}: from_chainage is after to_chainage")
        replace(profile, **vals).check(where)
        segments.append(seg)
    return Design(profile=profile, segments=tuple(segments), source=Path(src))


def read_design(path: str | Path) -> Design:
    """Read a design: YAML (``.yaml``/``.yml``, see the module doc) or a design solid
    (``.ply``/``.obj``/``.stl`` triangle mesh in the run's frame, m).

    Raises:
        InputError: missing or unreadable file, malformed YAML (naming the file and field), an
            empty mesh, an unknown suffix.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: design file not found")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        import yaml

        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(f"{path}: cannot read the design YAML: {first}") from None
        return design_from_mapping(doc, path)
    if suffix in MESH_SUFFIXES:
        if suffix == ".ply":
            from muqi_graph.recon.export import read_mesh_ply

            V, F = read_mesh_ply(path)
        else:
            import trimesh

            try:
                m = trimesh.load(str(path), process=False, force="mesh")
                V = np.asarray(m.vertices, dtype=np.float64)  # type: ignore[attr-defined]
                F = np.asarray(m.faces, dtype=np.int64)  # type: ignore[attr-defined]
            except Exception as exc:  # trimesh raises many kinds
                raise InputError(f"{path}: cannot read the design mesh: {exc}") from None
        if len(V) < 4 or len(F) < 4:
            raise InputError(f"{path}: the design mesh is empty")
        return Design(mesh=(V, np.asarray(F, dtype=np.int64)), source=path)
    raise InputError(
        f"{path}: unknown design format {suffix!r} (expected .yaml, .yml, .ply, .obj, .stl)"
    )


def design_rings(design: Design, stations: Stations, n: int = 128) -> dict[int, np.ndarray]:
    """The design ring (P, 2) float64 (u, v, m) at each station index ``k`` of ``stations``.

    A profile design gives every station; a mesh design is cut square to the centreline with
    :func:`muqi_graph.survey.sections.cut_sections`, and a station where the cut is incomplete (open
    or missing) is absent.
    """
    if design.mesh is not None:
        from muqi_graph.survey.sections import cut_sections

        V, F = design.mesh
        return {
            int(s.station): np.asarray(s.ring, dtype=np.float64)
            for s in cut_sections(V, F, stations)
            if s.complete and len(s.ring) >= 3
        }
    cache: dict[DesignProfile, np.ndarray] = {}
    out: dict[int, np.ndarray] = {}
    for k in range(len(stations.chainage)):
        p = design.profile_at(int(stations.drift[k]), float(stations.chainage[k]))
        if p not in cache:
            cache[p] = design_ring(p, n)
        out[k] = cache[p]
    return out


__all__ = [
    "Design",
    "DesignProfile",
    "DesignSegment",
    "design_from_mapping",
    "design_ring",
    "design_rings",
    "read_design",
]
