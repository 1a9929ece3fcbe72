"""Over/underbreak against a design (issue 21, item 2): synthetic straight drifts with known
answers, the design YAML's errors, the signed-distance cloud and the CLI on a tiny run folder."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.errors import EstimationError, InputError
from muqi_graph.survey.centreline import Stations as _Stations
from muqi_graph.survey.design import (
    Design,
    DesignProfile,
    design_from_mapping,
    design_ring,
    design_rings,
    read_design,
)
from muqi_graph.survey.overbreak import (
    CSV_FIELDS,
    integrate_along,
    overbreak_rows,
    overbreak_totals,
    ring_extent_at,
    signed_distance_cloud,
    write_overbreak_csv,
    write_overbreak_json,
    write_signed_cloud_ply,
)

WALL, CROWN = 3.5, 4.2
DESIGN_YAML = "profile: {width: 3.6, wall_height: 3.5, back_height: 4.2, shape: arched}\n"


@dataclass(frozen=True)
class _Section:
    station: int
    drift: int
    chainage: float
    ring: np.ndarray
    complete: bool = True


def _straight_stations(length: float = 20.0, step: float = 1.0, y0: float = 0.0) -> _Stations:
    x = np.arange(0.0, length + 1e-9, step)
    k = len(x)
    return _Stations(
        drift=np.zeros(k, dtype=np.int64),
        chainage=x.copy(),
        origin=np.column_stack([x, np.full(k, y0), np.zeros(k)]),
        tangent=np.tile([1.0, 0.0, 0.0], (k, 1)),
        right=np.tile([0.0, -1.0, 0.0], (k, 1)),  # tangent x up
        up=np.tile([0.0, 0.0, 1.0], (k, 1)),
    )


def _sections(ring: np.ndarray, st: _Stations) -> list[_Section]:
    return [
        _Section(k, int(st.drift[k]), float(st.chainage[k]), ring) for k in range(len(st.chainage))
    ]


def _arched(width: float) -> DesignProfile:
    return DesignProfile(width_m=width, wall_height_m=WALL, back_height_m=CROWN)


def _design(width: float = 3.6) -> Design:
    return Design(profile=_arched(width))


def test_arch_ring_area_matches_the_analytic_area() -> None:
    p = _arched(4.0)
    import shapely

    assert shapely.Polygon(design_ring(p)).area == pytest.approx(p.area(), rel=2e-4)
    assert p.area() == pytest.approx(4.0 * 3.5 + 0.7 * 4.0 * math.pi / 4)


def test_wider_drift_gives_overbreak_of_the_width_difference() -> None:
    st = _straight_stations(20.0, 1.0)
    rows = overbreak_rows(_sections(design_ring(_arched(4.0)), st), design_rings(_design(), st))
    assert len(rows) == 21
    for r in rows:
        assert r.left_overbreak_m == pytest.approx(0.2, abs=0.01)
        assert r.right_overbreak_m == pytest.approx(0.2, abs=0.01)
        assert r.underbreak_area_m2 == pytest.approx(0.0, abs=1e-6)
        assert r.deviation_pct == pytest.approx(100 * (4.0 / 3.6 - 1), abs=0.05)
    tot = overbreak_totals(rows)
    analytic = (_arched(4.0).area() - _arched(3.6).area()) * 20.0
    assert tot.overbreak_m3 == pytest.approx(analytic, rel=0.02)
    assert tot.underbreak_m3 == pytest.approx(0.0, abs=1e-6)
    assert tot.design_m3 == pytest.approx(_arched(3.6).area() * 20, rel=0.01)
    assert tot.length_m == pytest.approx(20.0)
    assert tot.left_mean_overbreak_m == pytest.approx(0.2, abs=0.01)
    assert tot.left_median_overbreak_m == pytest.approx(0.2, abs=0.01)
    assert (tot.sections, tot.incomplete_sections) == (21, 0)


def test_narrower_drift_gives_underbreak() -> None:
    st = _straight_stations(10.0, 0.5)
    rows = overbreak_rows(_sections(design_ring(_arched(3.2)), st), design_rings(_design(), st))
    tot = overbreak_totals(rows)
    analytic = (_arched(3.6).area() - _arched(3.2).area()) * 10.0
    assert tot.underbreak_m3 == pytest.approx(analytic, rel=0.02)
    assert tot.overbreak_m3 == pytest.approx(0.0, abs=1e-6)
    assert tot.right_mean_overbreak_m == pytest.approx(-0.2, abs=0.01)
    assert tot.deviation_pct < -10


def test_offset_drift_splits_into_left_under_and_right_over() -> None:
    st = _straight_stations(5.0, 1.0)
    ring = design_ring(_arched(3.6)) + [0.1, 0.0]  # the as-built drive 0.1 m to the right
    rows = overbreak_rows(_sections(ring, st), design_rings(_design(), st))
    for r in rows:
        assert r.right_overbreak_m == pytest.approx(0.1, abs=0.005)
        assert r.left_overbreak_m == pytest.approx(-0.1, abs=0.005)
        assert r.overbreak_area_m2 == pytest.approx(r.underbreak_area_m2, rel=1e-6)
        assert r.overbreak_area_m2 > 0.3  # 0.1 m x 3.5 m of wall plus the arch's share


def test_incomplete_sections_break_the_integral_and_all_incomplete_raises() -> None:
    st = _straight_stations(4.0, 1.0)
    ring = design_ring(_arched(4.0))
    secs = [_Section(k, 0, float(k), ring, complete=k != 2) for k in range(5)]
    tot = overbreak_totals(overbreak_rows(secs, design_rings(_design(), st)))
    assert tot.length_m == pytest.approx(4.0)  # section 2 is bridged by 1 and 3
    assert tot.incomplete_sections == 1
    rows = overbreak_rows(
        [*secs, _Section(4, 0, 4.0, np.zeros((0, 2)), complete=False)], design_rings(_design(), st)
    )
    assert math.isnan(rows[2].actual_area_m2) and math.isnan(rows[5].left_overbreak_m)
    assert rows[5].design_area_m2 == pytest.approx(_arched(3.6).area(), rel=1e-3)
    bad = [_Section(k, 0, float(k), ring, complete=False) for k in range(5)]
    with pytest.raises(EstimationError, match="no complete"):
        overbreak_totals(overbreak_rows(bad, design_rings(_design(), st)))


def test_integrate_along_is_per_drift() -> None:
    drift = np.array([0, 0, 1, 1, 0, 0])
    ch = np.array([0.0, 1.0, 0.0, 2.0, 3.0, 2.0])
    vals = np.array([1.0, 3.0, 5.0, 5.0, 3.0, np.nan])
    assert integrate_along(drift, ch, vals) == pytest.approx(2.0 + 6.0 + 10.0)
    # the ends carried to the branch lengths: drift 0 to 5 m (3 x 2), drift 1 from -1 (not < 0)
    assert integrate_along(drift, ch, vals, {0: 5.0, 1: 2.0}) == pytest.approx(18.0 + 6.0)


def test_ring_extent_at_levels() -> None:
    ext = ring_extent_at(design_ring(_arched(4.0)), np.array([1.0, 4.19, 5.0]))
    assert ext[0] == pytest.approx([-2.0, 2.0])
    assert -0.5 < ext[1, 0] < 0 < ext[1, 1] < 0.5
    assert np.isnan(ext[2]).all()


def test_segments_change_the_design_by_chainage() -> None:
    doc = {
        "profile": {"width": 3.6, "wall_height": 3.5, "back_height": 4.2},
        "segments": [{"from_chainage": 0, "to_chainage": 5, "width": 4.0}],
    }
    st = _straight_stations(10.0, 1.0)
    rows = overbreak_rows(
        _sections(design_ring(_arched(4.0)), st), design_rings(design_from_mapping(doc), st)
    )
    over = np.array([r.left_overbreak_m for r in rows])
    assert np.allclose(over[:6], 0.0, atol=1e-6) and np.allclose(over[6:], 0.2, atol=0.01)


def test_left_right_and_flat_profile() -> None:
    doc = {"profile": {"left": 1.5, "right": 2.5, "wall_height": 3.0, "shape": "flat"}}
    p = design_from_mapping(doc).profile
    assert p is not None and (p.left, p.right, p.crown) == (1.5, 2.5, 3.0)
    assert p.area() == pytest.approx(12.0)
    ring = design_ring(p)
    assert ring[:, 0].min() == -1.5 and ring[:, 0].max() == 2.5 and ring[:, 1].max() == 3.0


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("profile: {wall_height: 3.5}\n", "profile.width missing"),
        ("profile: {width: 3.6}\n", "profile.wall_height missing"),
        ("profile: {width: 3.6, wall_height: high}\n", "profile.wall_height: expected a number"),
        ("profile: {width: 3.6, wall_height: 3.5, shape: round}\n", "shape: 'round'"),
        ("profile: {width: 3.6, wall_height: 3.5, colour: red}\n", "unknown field 'colour'"),
        ("profile: {width: -1, wall_height: 3.5}\n", "width .* must be positive"),
        ("profile: {width: 3.6, wall_height: 3.5, back_height: 3.0}\n", "back_height 3.0 is below"),
        ("profile: [1, 2]\n", "profile: expected a mapping"),
        ("- 1\n", "expected a mapping"),
        ("profil: {width: 3.6}\n", "unknown field 'profil'"),
        ("profile: {width: 3.6, wall_height: 3.5\n", "cannot read the design YAML"),
        (DESIGN_YAML + "segments: {width: 4}\n", "segments: expected a list"),
        (DESIGN_YAML + "segments: [{width: 4, drift: x}]\n", r"segments\[0\].drift"),
        (DESIGN_YAML + "segments: [{from_chainage: 9, to_chainage: 1}]\n", r"segments\[0\]: from"),
        (DESIGN_YAML + "segments: [{to_chainage: 1, width: 0}]\n", r"segments\[0\]: width"),
    ],
)
def test_bad_design_yaml_names_the_file_and_field(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "design.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_design(p)
    assert str(p) in str(info.value)


def test_design_file_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        read_design(tmp_path / "none.yaml")
    (tmp_path / "d.txt").write_text(DESIGN_YAML)
    with pytest.raises(InputError, match="unknown design format"):
        read_design(tmp_path / "d.txt")
    (tmp_path / "d.stl").write_bytes(b"not a mesh")
    with pytest.raises(InputError, match="d.stl"):
        read_design(tmp_path / "d.stl")
    (tmp_path / "d.yaml").write_text(DESIGN_YAML)
    d = read_design(tmp_path / "d.yaml")
    assert d.profile == _arched(3.6)


def test_signed_distance_of_known_points() -> None:
    st = _straight_stations(10.0, 1.0, y0=7_012_345.0)
    rings = design_rings(_design(), st)
    y0 = 7_012_345.0
    # (x, y, z): y = y0 - u
    pts = np.array(
        [
            [3.3, y0 - 2.0, 1.5],  # right wall 0.2 m outside the design
            [4.0, y0 + 1.6, 2.0],  # left wall 0.2 m inside
            [5.0, y0, 1.0],  # open drive, 1 m above the floor
            [6.0, y0, 4.4],  # 0.2 m above the crown
            [15.0, y0, 1.0],  # beyond the last station
        ]
    )
    sd = signed_distance_cloud(pts, rings, st)
    assert sd[:4] == pytest.approx([0.2, -0.2, -1.0, 0.2], abs=0.005)
    assert np.isnan(sd[4])
    assert np.array_equal(signed_distance_cloud(pts, _design(), st), sd, equal_nan=True)


def test_signed_cloud_ply_keeps_float64_and_colours(tmp_path: Path) -> None:
    from muqi_graph.recon.export import read_cloud_ply

    pts = np.array([[512345.678, 7012345.678, 1.25], [512346.0, 7012346.0, 2.0], [0, 0, 0]])
    sd = np.array([0.5, -0.5, np.nan])
    p = tmp_path / "c.ply"
    write_signed_cloud_ply(p, pts, sd, scale_m=0.3)
    back, _, _ = read_cloud_ply(p)
    assert np.array_equal(back, pts)
    raw = p.read_bytes()
    body = raw[raw.index(b"end_header\n") + len(b"end_header\n") :]
    rec = np.frombuffer(
        body,
        dtype=[("xyz", "<f8", 3), ("rgb", "u1", 3), ("d", "<f4")],
    )
    assert rec["rgb"].tolist() == [[255, 0, 0], [0, 0, 255], [128, 128, 128]]
    assert rec["d"][:2] == pytest.approx([0.5, -0.5]) and np.isnan(rec["d"][2])


def test_csv_and_json_outputs(tmp_path: Path) -> None:
    st = _straight_stations(3.0, 1.0)
    rows = overbreak_rows(_sections(design_ring(_arched(4.0)), st), design_rings(_design(), st))
    write_overbreak_csv(tmp_path / "o.csv", rows)
    with open(tmp_path / "o.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0]) == CSV_FIELDS and len(table) == 4
    assert float(table[1]["left_overbreak_m"]) == pytest.approx(0.2, abs=0.01)
    assert table[1]["complete"] == "1"
    write_overbreak_json(tmp_path / "o.json", overbreak_totals(rows), {"design": "d.yaml"})
    doc = json.loads((tmp_path / "o.json").read_text())
    assert doc["design"] == "d.yaml" and doc["overbreak_m3"] > 4.5


# -- with survey.sections / centreline / run_inputs --------------------------------


def _tube(width: float, length: float, step: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A closed straight drift along +x: the arched ring (u right = -y, v up = z) extruded from
    x = 0 to ``length``, with end caps (fans); outward normals."""
    ring = design_ring(_arched(width), n=48)[:-1]  # CCW in (u, v); open ring
    m = len(ring)
    xs = np.arange(0.0, length + 1e-9, step)
    V = np.concatenate([np.column_stack([np.full(m, x), -ring[:, 0], ring[:, 1]]) for x in xs])
    F = []
    for i in range(len(xs) - 1):
        a, b = i * m, (i + 1) * m
        for j in range(m):
            j2 = (j + 1) % m
            F += [[a + j, a + j2, b + j2], [a + j, b + j2, b + j]]
    c0, c1 = len(V), len(V) + 1
    V = np.vstack([V, [[0.0, 0.0, 1.0], [length, 0.0, 1.0]]])
    last = (len(xs) - 1) * m
    for j in range(m):
        j2 = (j + 1) % m
        F += [[c0, j2, j], [c1, last + j, last + j2]]
    F_arr = np.asarray(F, dtype=np.int64)
    import trimesh

    tm = trimesh.Trimesh(V, F_arr, process=False)
    if tm.volume < 0:
        F_arr = F_arr[:, ::-1]
    return V, F_arr


def _fake_run(tmp_path: Path, width: float = 4.0, length: float = 10.0) -> Path:
    from muqi_graph.io.trajectory import write_tum
    from muqi_graph.recon.export import write_cloud_ply, write_mesh_ply

    run = tmp_path / "run"
    run.mkdir()
    V, F = _tube(width, length)
    write_mesh_ply(run / "mesh.ply", V, F)
    write_cloud_ply(run / "cloud.ply", V[:-2])
    x = np.arange(0.0, length + 1e-9, 0.5)
    xyz = np.column_stack([x, np.zeros_like(x), np.full_like(x, 1.0)])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(x), 1))
    write_tum(run / "trajectory_tum.txt", (1e9 * (1 + x)).astype(np.int64), xyz, quat)
    return run


def test_mesh_design_cut_like_the_as_built(tmp_path: Path) -> None:
    from muqi_graph.recon.export import write_mesh_ply
    from muqi_graph.survey.sections import cut_sections

    Vd, Fd = _tube(3.6, 20.0)
    write_mesh_ply(tmp_path / "design.ply", Vd, Fd)
    design = read_design(tmp_path / "design.ply")
    assert design.mesh is not None and design.profile is None
    st = _straight_stations(20.0, 1.0)
    st = _Stations(
        st.drift[2:-2],
        st.chainage[2:-2],
        *(a[2:-2] for a in (st.origin, st.tangent, st.right, st.up)),
    )
    Va, Fa = _tube(4.0, 20.0)
    rows = overbreak_rows(cut_sections(Va, Fa, st), design_rings(design, st))
    assert len(rows) >= 10
    # a design solid shorter than the stations: the stations past its end have no design ring
    short = Design(mesh=_tube(3.6, 10.0))
    assert max(design_rings(short, st)) < 11 < len(st)
    for r in rows:
        assert r.left_overbreak_m == pytest.approx(0.2, abs=0.01)
        assert r.right_overbreak_m == pytest.approx(0.2, abs=0.01)


def test_cli_on_a_tiny_run(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from cli.survey_overbreak_cmd import overbreak_cmd
    from muqi_graph.errors import OutputError

    run = _fake_run(tmp_path)
    (tmp_path / "design.yaml").write_text(DESIGN_YAML)
    args = [str(run), "--design", str(tmp_path / "design.yaml"), "--step", "1.0"]
    res = CliRunner().invoke(overbreak_cmd, args)
    out = run / "survey"  # the default, beside muqi survey sections
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert "overbreak" in res.output and "wrote" in res.output
    doc = json.loads((out / "overbreak.json").read_text())
    assert doc["left_mean_overbreak_m"] == pytest.approx(0.2, abs=0.01)
    assert doc["right_mean_overbreak_m"] == pytest.approx(0.2, abs=0.01)
    per_m = _arched(4.0).area() - _arched(3.6).area()
    assert doc["overbreak_m3"] == pytest.approx(per_m * doc["length_m"], rel=0.02)
    assert doc["underbreak_m3"] == pytest.approx(0.0, abs=0.01)
    with open(out / "overbreak.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == doc["sections"]
    from muqi_graph.recon.export import read_cloud_ply
    from muqi_graph.survey.centreline import centreline_from_mesh
    from muqi_graph.survey.run_inputs import read_run
    from muqi_graph.survey.sections import cut_sections
    from muqi_graph.survey.volumes import volume_by_sections

    pts, _, _ = read_cloud_ply(out / "overbreak_cloud.ply")
    assert len(pts) > 100
    assert [p.name for p in out.glob("overbreak_sections_*.png")] == ["overbreak_sections_01.png"]
    # the as-built volume integrates like survey.volumes does
    ri = read_run(run)
    st = centreline_from_mesh(ri.V, ri.F, ri.trajectory).stations(1.0)
    vol = volume_by_sections(cut_sections(ri.V, ri.F, st), st)
    assert doc["actual_m3"] == pytest.approx(vol.volume_m3, rel=1e-6)
    assert doc["length_m"] == pytest.approx(vol.length_m)
    again = CliRunner().invoke(overbreak_cmd, args)
    assert isinstance(again.exception, OutputError)
    forced = CliRunner().invoke(overbreak_cmd, [*args, "--force", "-o", str(out), "--no-sheets"])
    assert forced.exit_code == 0, forced.output + repr(forced.exception)
    assert not list(out.glob("overbreak_sections_*.png"))  # the old sheet went with --force


@pytest.mark.slow
def test_builtin_mine_against_a_narrower_design() -> None:
    """The built-in mine (4.0 m wide, 6 cm rms rock) against a 3.6 m design: 0.2 m per wall."""
    from muqi_graph.sim.worlds import build_mine
    from muqi_graph.survey.centreline import centreline_from_mesh
    from muqi_graph.survey.sections import cut_sections

    w = build_mine(0)
    st = centreline_from_mesh(w.vertices, w.triangles).stations(1.0)
    rows = overbreak_rows(cut_sections(w.vertices, w.triangles, st), design_rings(_design(), st))
    good = [r for r in rows if r.complete]
    assert len(good) > 150
    assert np.median([r.left_overbreak_m for r in good]) == pytest.approx(0.2, abs=0.02)
    assert np.median([r.right_overbreak_m for r in good]) == pytest.approx(0.2, abs=0.02)
    assert np.median([r.underbreak_area_m2 for r in good]) < 0.1


def test_cell_areas_cut_the_design_and_the_as_built_to_the_branch_cell() -> None:
    # a section with its cell part (u <= 1 m: another branch beyond) against the design cut alike
    from dataclasses import replace

    import shapely

    from muqi_graph.survey.sections import Section

    st = _straight_stations(4.0, 1.0)
    full = design_ring(_arched(4.0))
    part = np.asarray(
        shapely.intersection(shapely.Polygon(full), shapely.box(-5, -1, 1.0, 9)).exterior.coords
    )[:-1]
    base = Section(
        0, 0, 0.0, full, 16.2, 4.0, 4.2, 0.0, 4.2, True, part, shapely.Polygon(part).area
    )
    secs = [replace(base, station=k, chainage=float(k)) for k in range(len(st.chainage))]
    cells = np.tile([-np.inf, 1.0], (len(st.chainage), 1))
    rows = overbreak_rows(secs, design_rings(_design(), st), cells)
    r = rows[0]
    box = shapely.box(-5, -1, 1.0, 9)
    des = shapely.intersection(shapely.Polygon(design_ring(_arched(3.6))), box).area
    assert r.cell_design_area_m2 == pytest.approx(des, rel=1e-9)
    assert r.cell_actual_area_m2 == pytest.approx(shapely.Polygon(part).area, rel=1e-9)
    # only the left wall's 0.2 m (and the arch's share) is overbreak in the cell
    assert r.cell_overbreak_area_m2 == pytest.approx(r.cell_actual_area_m2 - des, rel=1e-6)
    assert r.overbreak_area_m2 > 1.5 * r.cell_overbreak_area_m2  # the whole section: both walls
    tot = overbreak_totals(rows, None, st)
    assert tot.actual_m3 == pytest.approx(4.0 * r.cell_actual_area_m2, rel=1e-6)
    assert "cell_moments" not in CSV_FIELDS and "cell_overbreak_area_m2" in CSV_FIELDS
