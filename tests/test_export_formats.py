"""LAZ, E57 and DXF at mine-grid coordinates come back within 1 mm (issue 21, item 5).

The cloud sits at E 512 345.678, N 7 012 345.678, Z 1 234.567, spread over about 100 m, where a
float32 step is 3-50 cm: every check below would fail by centimetres if a float32 step crept in
(the naive pye57 E57 is shown to fail). Known points (the centre and corners) are checked exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.export_cmd import export
from muqi_graph.errors import InputError, OutputError
from muqi_graph.recon.dxf import read_dxf, read_dxf_layers, write_dxf
from muqi_graph.recon.e57 import E57_MAX_LOCAL_M, read_e57, write_e57
from muqi_graph.recon.export import (
    read_las,
    write_cloud_ply,
    write_las,
    write_laz,
    write_mesh_ply,
)
from muqi_graph.recon.outputs import FORMATS, OUTPUT_NAMES, write_outputs
from muqi_graph.recon.pipeline import ReconResult
from tests.test_georeference import MAP_STATIONS, R_TRUE, _grid, _write_control

GRID = np.array([512345.678, 7012345.678, 1234.567])
KNOWN = GRID + np.array(
    [[0.0, 0.0, 0.0], [50.0, 50.0, 10.0], [-50.0, -50.0, -10.0], [12.345, -33.333, 4.321]]
)
MM = 1e-3


def _cloud(n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n + 4, 3) m: random over +-50 m x +-50 m x +-10 m then KNOWN, unit normals,
    counts)."""
    rng = np.random.default_rng(seed)
    pts = np.vstack([GRID + rng.uniform([-50, -50, -10], [50, 50, 10], size=(n, 3)), KNOWN])
    nrm = rng.normal(size=pts.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm, rng.integers(1, 70000, len(pts))


def _mesh() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=5.0)
    return np.asarray(m.vertices) + GRID, np.asarray(m.faces, dtype=np.int64)


def _sections() -> list[np.ndarray]:
    """Two 5 m x 4 m drift profiles (closed, first point not repeated), in a vertical plane."""
    box = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 0.0, 4.0], [0.0, 0.0, 4.0]])
    return [GRID + box, GRID + box + [0.0, 10.0, 0.0]]


def _triangle_set(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The mesh's triangles as rows of 9 coordinates, independent of vertex and corner order."""
    corners = np.sort(v[f].round(6).view([("", v.dtype)] * 3).reshape(len(f), 3), axis=1)
    rows = corners.view(v.dtype).reshape(len(f), 9)
    return rows[np.lexsort(rows.T[::-1])]


# ---------------------------------------------------------------- LAZ


def test_laz_round_trip_at_grid_coordinates(tmp_path: Path) -> None:
    import laspy

    pts, nrm, cnt = _cloud()
    write_laz(tmp_path / "c.laz", pts, cnt, nrm)
    las = laspy.read(str(tmp_path / "c.laz"))
    assert las.header.are_points_compressed
    assert np.allclose(las.header.scales, MM)
    assert np.array_equal(las.header.offsets, np.floor(pts.min(axis=0)))
    got, got_cnt = read_las(tmp_path / "c.laz")
    assert np.abs(got - pts).max() <= 0.5 * MM + 1e-9  # 1 mm integers: rounding, no float32
    assert np.abs(got[-len(KNOWN) :] - KNOWN).max() < 1e-6  # whole millimetres come back exact
    assert np.array_equal(got_cnt, cnt)
    assert np.array_equal(las.intensity, np.clip(cnt, 0, 65535))
    assert np.abs(np.c_[las.nx, las.ny, las.nz] - nrm).max() < 1e-6
    # the same LAS data as write_las, only compressed
    write_las(tmp_path / "c.las", pts, cnt, nrm)
    las_pts, las_cnt = read_las(tmp_path / "c.las")
    assert np.array_equal(las_pts, got) and np.array_equal(las_cnt, got_cnt)
    assert (tmp_path / "c.laz").stat().st_size < (tmp_path / "c.las").stat().st_size
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


@pytest.mark.parametrize(
    "bad",
    [
        (np.zeros((4, 2)), None, None),
        (np.array([[0.0, 0.0, np.nan]]), None, None),
        (np.zeros((4, 3)), np.ones(3), None),
        (np.zeros((4, 3)), None, np.ones((3, 3))),
    ],
    ids=["shape", "nan", "counts", "normals"],
)
def test_laz_bad_input(tmp_path: Path, bad: tuple) -> None:
    with pytest.raises(InputError):
        write_laz(tmp_path / "c.laz", *bad)
    assert not list(tmp_path.iterdir())


def test_read_las_garbage(tmp_path: Path) -> None:
    (tmp_path / "x.laz").write_bytes(b"not a las file" * 10)
    with pytest.raises(InputError, match="x.laz"):
        read_las(tmp_path / "x.laz")


# ---------------------------------------------------------------- E57


def test_e57_round_trip_at_grid_coordinates(tmp_path: Path) -> None:
    import pye57

    pts, _, cnt = _cloud()
    rgb = np.random.default_rng(1).integers(0, 256, size=pts.shape)
    origin = write_e57(tmp_path / "c.e57", pts, colors=rgb, intensity=cnt)
    assert np.array_equal(origin, np.round((pts.min(0) + pts.max(0)) / 2))
    got = read_e57(tmp_path / "c.e57")
    assert got.dtype == np.float64 and got.shape == pts.shape
    assert np.abs(got - pts).max() < 1e-5  # float32 of +-50 m local coordinates: microns
    assert np.abs(got[-len(KNOWN) :] - KNOWN).max() < 1e-5
    e = pye57.E57(str(tmp_path / "c.e57"))
    try:
        h = e.get_header(0)
        assert np.array_equal(h.translation, origin) and h.point_count == len(pts)
        raw = e.read_scan(
            0, transform=False, colors=True, intensity=True, ignore_missing_fields=True
        )
    finally:
        e.close()
    assert np.abs(raw["cartesianX"]).max() <= 51.0  # local, small numbers
    assert np.array_equal(raw["colorRed"], rgb[:, 0])
    assert np.allclose(raw["intensity"], cnt, rtol=1e-6)
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_e57_written_naively_in_float32_fails_the_same_check(tmp_path: Path) -> None:
    """What the local origin avoids: pye57 alone stores grid coordinates as float32."""
    import pye57

    pts, _, _ = _cloud(500)
    e = pye57.E57(str(tmp_path / "naive.e57"), mode="w")
    try:
        e.write_scan_raw(
            {"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2]}
        )
    finally:
        e.close()
    err = np.abs(read_e57(tmp_path / "naive.e57") - pts).max()
    assert err > 100 * MM  # 0.25 m measured (survey.md §2); the 1 mm check above would fail


def test_e57_given_origin_and_far_cloud(tmp_path: Path) -> None:
    pts, _, _ = _cloud(200)
    origin = write_e57(tmp_path / "o.e57", pts, origin=GRID)
    assert np.array_equal(origin, GRID)
    assert np.abs(read_e57(tmp_path / "o.e57") - pts).max() < 1e-5
    far = np.vstack([GRID, GRID + [2 * E57_MAX_LOCAL_M + 10.0, 0.0, 0.0]])
    with pytest.raises(OutputError, match="float32"):
        write_e57(tmp_path / "far.e57", far)
    assert not (tmp_path / "far.e57").exists()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"points": np.zeros((0, 3))},
        {"points": np.zeros((5, 2))},
        {"points": np.full((5, 3), np.inf)},
        {"points": np.zeros((5, 3)), "colors": np.zeros((4, 3))},
        {"points": np.zeros((5, 3)), "colors": np.full((5, 3), 256)},
        {"points": np.zeros((5, 3)), "intensity": np.zeros(6)},
        {"points": np.zeros((5, 3)), "origin": np.zeros(2)},
    ],
    ids=["empty", "shape", "inf", "colors", "colors_range", "intensity", "origin"],
)
def test_e57_bad_input(tmp_path: Path, kwargs: dict) -> None:
    with pytest.raises(InputError):
        write_e57(tmp_path / "c.e57", **kwargs)
    assert not list(tmp_path.iterdir())


def test_read_e57_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such"):
        read_e57(tmp_path / "none.e57")
    (tmp_path / "g.e57").write_bytes(b"garbage" * 200)
    with pytest.raises(InputError, match="cannot read E57") as exc:
        read_e57(tmp_path / "g.e57")
    assert "\n" not in str(exc.value)  # libE57's debug pages cut to one line


# ---------------------------------------------------------------- DXF


@pytest.mark.parametrize("entity", ["mesh", "polyface"])
def test_dxf_round_trip_at_grid_coordinates(tmp_path: Path, entity: str) -> None:
    import ezdxf

    v, f = _mesh()
    secs = _sections()
    write_dxf(tmp_path / "s.dxf", secs, (v, f), mesh_entity=entity, origin=GRID)
    lines, mesh = read_dxf(tmp_path / "s.dxf")
    assert len(lines) == 2
    assert all(np.abs(a - b).max() < 1e-9 for a, b in zip(lines, secs))  # text doubles
    assert mesh is not None and len(mesh[1]) == len(f)
    assert np.abs(_triangle_set(*mesh) - _triangle_set(v, f)).max() < 1e-9
    if entity == "mesh":  # one MESH keeps the vertex order
        assert np.abs(mesh[0] - v).max() < 1e-9 and np.array_equal(mesh[1], f)
    doc = ezdxf.readfile(str(tmp_path / "s.dxf"))
    msp = doc.modelspace()
    assert doc.header["$INSUNITS"] == 6 and np.allclose(doc.header["$INSBASE"], GRID)
    assert not msp.query("LWPOLYLINE")  # z would be read as width
    polys = [e for e in msp.query("POLYLINE") if e.is_3d_polyline]
    assert len(polys) == 2 and all(e.is_closed and e.dxf.layer == "SECTIONS" for e in polys)
    meshes = msp.query("MESH") if entity == "mesh" else msp.query("POLYLINE[layer=='MESH']")
    assert len(meshes) == 1 and meshes[0].dxf.layer == "MESH"


def test_dxf_named_layers(tmp_path: Path) -> None:
    secs = _sections()
    write_dxf(tmp_path / "l.dxf", {"DESIGN": secs[:1], "ASBUILT": [s + 0.1 for s in secs]})
    layers = read_dxf_layers(tmp_path / "l.dxf")
    assert sorted(layers) == ["ASBUILT", "DESIGN"]
    assert len(layers["DESIGN"]) == 1 and len(layers["ASBUILT"]) == 2
    assert np.abs(layers["ASBUILT"][1] - (secs[1] + 0.1)).max() < 1e-9
    assert read_dxf(tmp_path / "l.dxf")[1] is None


def test_dxf_open_polylines(tmp_path: Path) -> None:
    import ezdxf

    secs = _sections()
    line = np.array([[512345.678, 7012345.678, 1234.567], [512350.0, 7012346.0, 1234.6]])
    write_dxf(tmp_path / "c.dxf", secs, open_polylines=[line], open_layer="CENTRELINE")
    layers = read_dxf_layers(tmp_path / "c.dxf")
    assert np.abs(layers["CENTRELINE"][0] - line).max() < 1e-9
    closed = {e.dxf.layer: e.is_closed for e in ezdxf.readfile(tmp_path / "c.dxf").modelspace()}
    assert closed == {"SECTIONS": True, "CENTRELINE": False}


@pytest.mark.parametrize(
    "kwargs",
    [
        {"polylines": [np.zeros((1, 3))]},
        {"polylines": [np.zeros((4, 2))]},
        {"polylines": [np.full((4, 3), np.nan)]},
        {"mesh": (np.zeros((3, 3)), np.array([[0, 1, 3]]))},
        {"mesh": (np.zeros((3, 3)), np.zeros((0, 3), int))},
        {"mesh": (np.zeros((3, 3)), np.array([[0, 1, 2]])), "mesh_entity": "3dface"},
        {"polylines": {"A/B": [np.zeros((4, 3))]}},
        {"polylines": {"": [np.zeros((4, 3))]}},
        {"polylines": [np.zeros((4, 3))], "origin": np.zeros(2)},
    ],
    ids=["short", "shape", "nan", "index", "no_tris", "entity", "layer", "empty_layer", "origin"],
)
def test_dxf_bad_input(tmp_path: Path, kwargs: dict) -> None:
    with pytest.raises(InputError):
        write_dxf(tmp_path / "b.dxf", **kwargs)
    assert not list(tmp_path.iterdir())


def test_read_dxf_garbage(tmp_path: Path) -> None:
    (tmp_path / "g.dxf").write_bytes(bytes(range(256)) * 8)
    with pytest.raises(InputError, match="cannot read DXF"):
        read_dxf(tmp_path / "g.dxf")
    with pytest.raises(InputError):
        read_dxf(tmp_path / "none.dxf")


# ---------------------------------------------------------------- run folder and CLI


def test_write_outputs_new_formats(tmp_path: Path) -> None:
    pts, nrm, cnt = _cloud(500)
    v, f = _mesh()
    r = ReconResult(pts, nrm, cnt, pts, v, f, "grid", {}, {})
    written = write_outputs(r, tmp_path / "run", ("laz", "e57", "dxf"))
    assert {k: [p.name for p in ps] for k, ps in written.items()} == {
        k: list(OUTPUT_NAMES[k]) for k in ("laz", "e57", "dxf")
    }
    assert {"laz", "e57", "dxf"} <= set(FORMATS)
    assert np.abs(read_las(tmp_path / "run" / "cloud.laz")[0] - pts).max() <= 0.5 * MM + 1e-9
    assert np.abs(read_e57(tmp_path / "run" / "cloud.e57") - pts).max() < 1e-5
    mesh = read_dxf(tmp_path / "run" / "mesh.dxf")[1]
    assert mesh is not None and np.abs(mesh[0] - v).max() < 1e-9


@pytest.fixture()
def run(tmp_path: Path) -> Path:
    """A tiny run folder of what ``muqi process`` writes, in the map frame (metres from 0)."""
    r = tmp_path / "run"
    r.mkdir()
    pts, nrm, cnt = _cloud(1000)
    write_cloud_ply(r / "cloud.ply", pts - GRID, nrm, cnt)
    v, f = _mesh()
    write_mesh_ply(r / "mesh.ply", v - GRID, f)
    (r / "trajectory_tum.txt").write_text("# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n")
    return r


def test_cli_export_new_formats(run: Path) -> None:
    pts, _, cnt = _cloud(1000)
    v, _ = _mesh()
    runner = CliRunner()
    for fmt, name in (("laz", "cloud.laz"), ("e57", "cloud.e57"), ("dxf", "mesh.dxf")):
        res = runner.invoke(export, [str(run), "--format", fmt])
        assert res.exit_code == 0, res.output
        assert f"wrote {run / name}" in res.output
    got, got_cnt = read_las(run / "cloud.laz")
    assert np.abs(got - (pts - GRID)).max() <= 0.5 * MM + 1e-9 and np.array_equal(got_cnt, cnt)
    assert np.abs(read_e57(run / "cloud.e57") - (pts - GRID)).max() < 1e-5
    mesh = read_dxf(run / "mesh.dxf")[1]
    assert mesh is not None and np.abs(mesh[0] - (v - GRID)).max() < 1e-9
    res = runner.invoke(export, [str(run), "--format", "e57"])  # exists: needs --force
    assert isinstance(res.exception, OutputError) and "--force" in str(res.exception)


def test_cli_export_new_formats_in_grid_coordinates(run: Path, tmp_path: Path) -> None:
    """--control: the run's map frame placed by the control fit (northing 8 841 020 m)."""
    from muqi_graph.recon.export import read_cloud_ply, read_mesh_ply

    ctrl = _write_control(tmp_path / "c.csv", MAP_STATIONS, _grid(MAP_STATIONS))
    src, src_n, _ = read_cloud_ply(run / "cloud.ply")
    src_v, _ = read_mesh_ply(run / "mesh.ply")
    runner = CliRunner()
    for fmt in ("laz", "e57", "dxf"):
        out = tmp_path / f"grid.{fmt}"
        res = runner.invoke(
            export, [str(run), "--format", fmt, "-o", str(out), "--control", str(ctrl)]
        )
        assert res.exit_code == 0, res.output
        assert "control fit: 5 points" in res.output
        report = json.loads((tmp_path / f"grid.{fmt}.control.json").read_text())
        assert report["output"] == str(out)
    assert np.abs(read_las(tmp_path / "grid.laz")[0] - _grid(src)).max() <= 0.5 * MM + 1e-6
    assert np.abs(read_e57(tmp_path / "grid.e57") - _grid(src)).max() < 1e-5
    mesh = read_dxf(tmp_path / "grid.dxf")[1]
    assert mesh is not None and np.abs(mesh[0] - _grid(src_v)).max() < 1e-6
    assert R_TRUE.shape == (3, 3) and src_n.shape == src.shape


@pytest.mark.parametrize("case", ["no_cloud", "no_mesh", "bad_format", "not_a_run"])
def test_cli_export_bad_input_is_input_error(run: Path, tmp_path: Path, case: str) -> None:
    fmt = {"no_cloud": "e57", "no_mesh": "dxf", "bad_format": "e58", "not_a_run": "laz"}[case]
    target = tmp_path / "nothing" if case == "not_a_run" else run
    if case == "no_cloud":
        (run / "cloud.ply").unlink()
    if case == "no_mesh":
        (run / "mesh.ply").unlink()
    before = sorted(p.name for p in run.iterdir())
    res = CliRunner().invoke(export, [str(target), "--format", fmt])
    assert isinstance(res.exception, InputError), res.output
    assert sorted(p.name for p in run.iterdir()) == before
