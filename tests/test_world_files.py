"""Mesh-file worlds: formats, units, polygon faces, and clear errors for bad files."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from muqi_graph.errors import WorldError
from muqi_graph.sim.world import load_world


def room_mesh() -> trimesh.Trimesh:
    """A closed 4 x 3 x 2.5 m room (normals inward do not matter for ray casting)."""
    m = trimesh.creation.box(extents=(4.0, 3.0, 2.5))
    m.apply_translation((0.0, 0.0, 1.25))
    return m


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj", ".glb"])
def test_formats_load_with_the_same_geometry(tmp_path: Path, suffix: str) -> None:
    p = tmp_path / f"room{suffix}"
    room_mesh().export(p)
    w = load_world(str(p))
    lo, hi = w.bounds()
    assert np.allclose(lo, (-2.0, -1.5, 0.0)) and np.allclose(hi, (2.0, 1.5, 2.5))
    assert w.floor_z == pytest.approx(0.0, abs=1e-6)
    d, _ = w.cast(np.array([[0.0, 0.0, 0.3]]), np.array([[1.0, 0.0, 0.0]]))
    assert d[0] == pytest.approx(2.0, abs=1e-6)


def test_units_scale_a_file_world(tmp_path: Path) -> None:
    m = room_mesh()
    m.apply_scale(1000.0)  # the same room in millimetres
    p = tmp_path / "room_mm.ply"
    m.export(p)
    w = load_world(str(p), units="mm")
    assert np.allclose(w.bounds()[1], (2.0, 1.5, 2.5))


def test_obj_quads_are_triangulated_not_dropped(tmp_path: Path) -> None:
    # a cube written with quad faces only, as many modelling tools do
    v = [
        (-2, -2, 0),
        (2, -2, 0),
        (2, 2, 0),
        (-2, 2, 0),
        (-2, -2, 3),
        (2, -2, 3),
        (2, 2, 3),
        (-2, 2, 3),
    ]
    quads = [(1, 2, 3, 4), (5, 8, 7, 6), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 8, 4), (4, 8, 5, 1)]
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(
        "f " + " ".join(map(str, q)) + "\n" for q in quads
    )
    p = tmp_path / "quads.obj"
    p.write_text(text)
    w = load_world(str(p))
    assert len(w.triangles) == 12
    assert w.escape_fraction() == 0.0


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda d: d / "missing.ply", "world file not found"),
        (lambda d: _write(d / "empty.ply", b""), "is empty"),
        (
            lambda d: _write(d / "junk.ply", b"this is not a mesh at all\n" * 10),
            "not a readable mesh|no triangle",
        ),
        (lambda d: _write(d / "w.xyz", b"1 2 3\n"), "unsupported mesh format"),
        (lambda d: d, "is a folder"),
    ],
)
def test_bad_world_files_are_one_clear_line(tmp_path: Path, make, match: str) -> None:
    path = make(tmp_path)
    with pytest.raises(WorldError, match=match) as err:
        load_world(str(path))
    assert "\n" not in str(err.value)


def test_open_world_is_refused(tmp_path: Path) -> None:
    floor = trimesh.Trimesh(
        vertices=[(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)], faces=[(0, 1, 2), (0, 2, 3)]
    )
    p = tmp_path / "floor.ply"
    floor.export(p)
    with pytest.raises(WorldError, match="not closed enough"):
        load_world(str(p), start_pose=(0.0, 0.0, 0.0))


def test_unknown_world_name_lists_the_builtins() -> None:
    with pytest.raises(WorldError, match="unknown world 'moon'.*box, corridor, basement, mine"):
        load_world("moon")
