"""Centreline, sections square to the drift, void volumes and the ``survey sections/volume``
commands, on synthetic drifts with known answers (tests/survey_fixtures.py) and the built-in
mine."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from muqi_graph.errors import EstimationError, InputError
from muqi_graph.survey.centreline import centreline_from_mesh, centreline_from_polylines
from muqi_graph.survey.sections import cut_sections, sections_table, write_sections_csv
from muqi_graph.survey.sheets import write_section_sheets
from muqi_graph.survey.volumes import closed_mesh_volume, void_volumes, volume_by_sections
from tests.survey_fixtures import (
    arched_area,
    curved_drift,
    polygon_area,
    profile_ring,
    remove_caps,
    straight_drift,
)


def _complete(secs):
    return [s for s in secs if s.complete]


@pytest.mark.parametrize("step", [1.0, 5.0])
def test_straight_drift_sections_and_spacing(step):
    V, F = straight_drift(20.0, 4.0, 3.5)
    st = centreline_from_polylines([np.array([[0.0, 0.0], [20.0, 0.0]])]).stations(step)
    assert np.allclose(np.diff(st.chainage), step)
    assert st.chainage[0] == 0.0 and st.chainage[-1] == pytest.approx(20.0)
    secs = cut_sections(V, F, st)
    ok = _complete(secs)
    assert len(ok) >= len(secs) - 1  # the station on the start cap may be incomplete
    for s in ok:
        assert s.area == pytest.approx(14.0, rel=0.005)
        assert abs(s.width - 4.0) < 0.01 and abs(s.height - 3.5) < 0.01
        assert abs(s.floor_rl - 0.0) < 0.01 and abs(s.back_rl - 3.5) < 0.01
        w = s.ring_world(st)
        assert np.allclose(w[:, 0], st.origin[s.station, 0], atol=1e-9)  # in the station plane
    vs = volume_by_sections(secs, st)
    assert vs.volume_m3 == pytest.approx(280.0, rel=0.005)
    assert vs.length_m == pytest.approx(20.0)


def test_arched_profile_matches_the_mine_arch():
    ring = profile_ring(4.0, 3.5, arched=True, crown=4.2)
    exact = arched_area(4.0, 3.5, 4.2)
    assert polygon_area(ring) == pytest.approx(exact, rel=1e-3)
    V, F = straight_drift(12.0, 4.0, 3.5, arched=True, crown=4.2)
    st = centreline_from_polylines([np.array([[0.0, 0.0], [12.0, 0.0]])]).stations(1.0)
    ok = _complete(cut_sections(V, F, st))
    assert len(ok) >= 11
    for s in ok:
        assert s.area == pytest.approx(exact, rel=0.005)
        assert abs(s.height - 4.2) < 0.01 and abs(s.width - 4.0) < 0.01


@pytest.mark.parametrize("step", [1.0, 5.0])
def test_curved_drift_sections_square_to_the_curve(step):
    V, F, true_cl = curved_drift(30.0, 60.0, 5.0, 5.0)
    st = centreline_from_polylines([true_cl]).stations(step)
    length = 30.0 * np.deg2rad(60.0)
    # every step, and one more at the branch's end (off the step)
    assert np.allclose(np.diff(st.chainage[:-1]), step)
    assert st.chainage[-1] == pytest.approx(length, rel=1e-5)  # the polyline's chord length
    assert len(st.chainage) == int(length // step) + 2
    secs = cut_sections(V, F, st)
    ok = _complete(secs)
    assert len(ok) >= len(secs) - 2  # the stations on the two end caps may be incomplete
    for s in ok:
        assert s.area == pytest.approx(25.0, rel=0.005)
        assert abs(s.width - 5.0) < 0.01 and abs(s.height - 5.0) < 0.01
    pappus = 25.0 * 30.0 * np.deg2rad(60.0)
    vs = volume_by_sections(secs, st)
    assert vs.volume_m3 == pytest.approx(pappus, rel=0.005)
    assert vs.n_skipped == len(secs) - len(ok)


def test_closed_mesh_volume_and_open_mesh():
    V, F, _ = curved_drift(30.0, 60.0, 5.0, 5.0)
    pappus = 25.0 * 30.0 * np.deg2rad(60.0)
    assert closed_mesh_volume(V, F) == pytest.approx(pappus, rel=0.001)
    Vo, Fo = remove_caps(V, F)
    assert closed_mesh_volume(Vo, Fo) is None
    st = centreline_from_polylines([np.array([[0.0, 0.0], [20.0, 0.0]])]).stations(1.0)
    Vs, Fs = straight_drift()
    v = void_volumes(Vs, Fs, cut_sections(Vs, Fs, st), st)
    assert v["mesh_m3"] == pytest.approx(280.0, rel=1e-6)
    assert abs(v["difference_pct"]) < 0.5


def test_window_and_holes():
    V, F = straight_drift(20.0, 4.0, 3.5)
    st = centreline_from_polylines([np.array([[0.0, 0.0], [20.0, 0.0]])]).stations(1.0)
    k = 10
    # a window smaller than the section cannot hold its ring
    small = cut_sections(V, F, st, window_m=2.0)
    assert not small[k].complete and np.isnan(small[k].area)
    # a hole in the back (two quads of 0.1 m x 0.25 m either side of the station plane): a 0.1 m
    # gap in the cut, bridged; area unchanged within 0.5 %
    cen = V[F].mean(axis=1)
    hole = (np.abs(cen[:, 0] - 10.0) < 0.25) & (np.abs(cen[:, 1]) < 0.06) & (cen[:, 2] > 3.4)
    assert hole.sum() == 4
    sec = cut_sections(V, F[~hole], st)[k]
    assert sec.complete and sec.area == pytest.approx(14.0, rel=0.005)
    # a hole wider than max_gap_m: no closed ring
    wide = (np.abs(cen[:, 0] - 10.0) < 0.25) & (np.abs(cen[:, 1]) < 1.0) & (cen[:, 2] > 3.4)
    assert not cut_sections(V, F[~wide], st, max_gap_m=0.3)[k].complete


def test_centreline_from_mesh_on_a_bend():
    V, F, true_cl = curved_drift(30.0, 60.0, 5.0, 5.0)
    cl = centreline_from_mesh(V, F)
    assert len(cl.branches) == 1
    b = cl.branches[0]
    assert np.allclose(b[:, 2], 0.0, atol=1e-6)  # floor level
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(b, axis=0), axis=1))])
    inner = b[(s > 5.0) & (s < s[-1] - 5.0)]  # away from the faces (the skeleton ends there)
    d, _ = cKDTree(true_cl).query(inner)
    assert d.max() < 0.05
    # ends within ~0.3 m of the faces
    ends = np.sort(cKDTree(b[[0, -1], :2]).query(true_cl[[0, -1], :2])[0])
    assert ends.max() < 0.4
    assert cl.length_m == pytest.approx(30.0 * np.deg2rad(60.0), rel=0.02)


def test_junction_ends_of_known_polylines():
    cl = centreline_from_polylines(
        {
            "main": [(0.0, 0.0), (20.0, 0.0)],
            "side": [(10.0, 0.0), (10.0, 8.0)],
            "x": [(0, 0), (0, -5)],
        }
    )
    # "side" starts on the middle of "main" (not an end): only ends meeting ends count
    assert cl.junction_ends().tolist() == [[True, False], [False, False], [True, False]]
    st = cl.stations(1.0)
    assert st.at_junction is not None and st.at_junction.shape == (len(st), 2)
    assert cl.names == ["main", "side", "x"]


def test_centreline_from_mesh_no_drift():
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    with pytest.raises(EstimationError, match="no closed drift outline"):
        centreline_from_mesh(V, np.array([[0, 1, 2]]))
    with pytest.raises(InputError):
        centreline_from_mesh(V, np.zeros((0, 3), dtype=int))


def test_mine_centreline_length_and_sections():
    from muqi_graph.sim.worlds import (
        _MINE_DRIFTS,
        _dist_to_polyline,
        _polyline_length,
        build_mine,
    )

    w = build_mine(0)
    cl = centreline_from_mesh(w.vertices, w.triangles)
    true = sum(_polyline_length(p) for p in _MINE_DRIFTS.values())
    # the found centreline runs on to the faces: 2 m (the half width) past each of the 4
    # dead-end points of the polylines
    assert cl.length_m == pytest.approx(true + 4 * 2.0, rel=0.05)
    assert len(cl.branches) == 9  # 4 loop pieces between the 4 junctions, 5 other drifts
    pts = np.concatenate(cl.branches)
    d = np.min([_dist_to_polyline(pts[:, 0], pts[:, 1], p) for p in _MINE_DRIFTS.values()], 0)
    assert np.median(d) < 0.06 and np.mean(d < 0.25) > 0.85
    st = cl.stations(1.0)
    assert st.at_junction is not None and st.at_junction.sum(axis=0).all()
    secs = cut_sections(w.vertices, w.triangles, st)
    areas = np.array([s.area for s in _complete(secs)])
    assert len(areas) > 0.75 * len(secs)
    # the mine's arch (4 m wide, walls 3.5 m, crown 4.2 m), rough walls: median within 1 %
    assert np.median(areas) == pytest.approx(arched_area(4.0, 3.5, 4.2), rel=0.01)
    # every section's part in its branch's cell is had but at the 4 faces (and one more)
    assert sum(not np.isfinite(s.cell_area) for s in secs) <= 6
    # each junction counted once, bends swept by the slab rule: measured +0.05 % (1 m steps)
    v = void_volumes(w.vertices, w.triangles, secs, st)
    assert v["mesh_m3"] is not None and abs(v["difference_pct"]) < 0.5


def test_csv_and_sheets(tmp_path):
    V, F = straight_drift(10.0, 4.0, 3.5)
    st = centreline_from_polylines([np.array([[0.0, 0.0], [10.0, 0.0]])]).stations(1.0)
    secs = cut_sections(V, F, st)
    write_sections_csv(tmp_path / "s.csv", secs, st)
    rows = list(csv.DictReader(open(tmp_path / "s.csv", encoding="utf-8")))
    assert len(rows) == len(secs) == len(sections_table(secs, st))
    ok = [r for r in rows if r["complete"] == "1"]
    assert ok and all(abs(float(r["area_m2"]) - 14.0) < 0.01 for r in ok)
    paths = write_section_sheets(tmp_path / "sections.png", secs, per_sheet=4)
    assert [p.name for p in paths] == ["sections_01.png", "sections_02.png", "sections_03.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)


def _fake_run(tmp_path, offset):
    from muqi_graph.io.trajectory import write_tum
    from muqi_graph.recon.export import write_mesh_ply

    run = tmp_path / "run"
    run.mkdir()
    V, F = straight_drift(16.0, 4.0, 3.5)
    write_mesh_ply(run / "mesh.ply", V + offset, F)
    x = np.linspace(1.0, 15.0, 30)
    xyz = np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.3)]) + offset
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(x), 1))
    write_tum(run / "trajectory_tum.txt", (np.arange(len(x)) * 1e8).astype(np.int64), xyz, q)
    return run


def test_cli_sections_and_volume(tmp_path):
    from click.testing import CliRunner

    from cli.survey_sections_cmd import sections_cmd, volume_cmd
    from muqi_graph.recon.dxf import read_dxf

    offset = np.array([512345.678, 7012345.678, 100.0])  # grid coordinates: float64 throughout
    run = _fake_run(tmp_path, offset)
    res = CliRunner().invoke(sections_cmd, [str(run), "--step", "2"])
    assert res.exit_code == 0, res.output
    out = run / "survey"
    for name in ("sections.csv", "sections.dxf", "centreline.csv", "sections_01.png"):
        assert (out / name).is_file(), name
    rows = list(csv.DictReader(open(out / "sections.csv", encoding="utf-8")))
    ch = np.array([float(r["chainage_m"]) for r in rows])
    assert np.allclose(np.diff(ch), 2.0)
    ok = [r for r in rows if r["complete"] == "1"]
    assert len(ok) >= len(rows) - 2
    for r in ok:
        assert abs(float(r["area_m2"]) - 14.0) < 0.07
        assert abs(float(r["width_m"]) - 4.0) < 0.02 and abs(float(r["height_m"]) - 3.5) < 0.01
        assert abs(float(r["y"]) - offset[1]) < 0.02 and abs(float(r["z"]) - offset[2]) < 1e-3
    lines, mesh = read_dxf(out / "sections.dxf")
    assert mesh is None and len(lines) == len(ok) + 1  # sections and the centreline
    assert "stations" in res.output and "median area" in res.output
    # outputs exist: refused without --force
    again = CliRunner().invoke(sections_cmd, [str(run)])
    assert again.exit_code != 0 and "exists" in str(again.exception)
    res = CliRunner().invoke(volume_cmd, [str(run), "--json"])
    assert res.exit_code == 0, res.output
    v = json.loads(res.output)
    assert v["mesh_m3"] == pytest.approx(14.0 * 16.0, rel=1e-6)
    assert v["sections_m3"] == pytest.approx(14.0 * 16.0, rel=0.01)


def test_read_run_names_the_missing_file(tmp_path):
    from muqi_graph.survey.run_inputs import read_run

    run = _fake_run(tmp_path, np.zeros(3))
    with pytest.raises(InputError, match="cloud.ply"):
        read_run(run)
    r = read_run(run, require=("mesh.ply",))
    assert len(r.F) > 0 and r.trajectory.shape == (30, 3) and r.frame == "odom"


def test_branch_cells_split_a_junction_by_nearest_branch():
    # a T: "main" ends on the node where "left" goes on and "side" leaves square to it
    cl = centreline_from_polylines(
        {"main": [(0.0, 0.0), (10.0, 0.0)], "on": [(10.0, 0.0), (20.0, 0.0)],
         "side": [(10.0, 0.0), (10.0, 10.0)]}
    )  # fmt: skip
    st = cl.stations(1.0)
    assert st.cell is not None and st.cell.shape == (len(st), 2)
    k = int(np.flatnonzero((st.drift == 0) & np.isclose(st.chainage, 8.0))[0])
    # main's right is -y: the side drift (+y) is on its left; the bisector is 2 m away there
    assert st.cell[k, 0] == pytest.approx(-2.0, abs=0.03) and st.cell[k, 1] == np.inf
    k0 = int(np.flatnonzero((st.drift == 2) & (st.chainage == 0.0))[0])
    assert abs(st.cell[k0, 1] - st.cell[k0, 0]) < 0.03  # the side's start: a cell of no width
    far = int(np.flatnonzero((st.drift == 2) & np.isclose(st.chainage, 8.0))[0])
    assert np.isinf(st.cell[far]).all()


def test_slab_integral_takes_the_fanning_of_a_bend():
    from muqi_graph.survey.sections import Section
    from muqi_graph.survey.volumes import ring_moments

    # a 90 degree left bend of radius 10 m; the sections (2 x 3 m) lie 0..2 m to the right of
    # the centreline, outside the bend: their centroids sweep 11 m x pi/2 (Pappus)
    ang = np.linspace(0.0, np.pi / 2, 400)
    arc = np.column_stack([10.0 * np.sin(ang), 10.0 - 10.0 * np.cos(ang)])
    st = centreline_from_polylines([arc]).stations(1.0)
    ring = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0], [0.0, 3.0]])
    assert ring_moments(ring) == pytest.approx((6.0, 6.0, 9.0))
    secs = [
        Section(k, 0, float(st.chainage[k]), ring, 6.0, 2.0, 3.0, 0.0, 3.0, True, ring, 6.0)
        for k in range(len(st))
    ]
    exact = 6.0 * 11.0 * np.pi / 2
    # (the end stations' tangents are chords over 0.5 m, not square to the arc: 0.3 %)
    assert volume_by_sections(secs, st).volume_m3 == pytest.approx(exact, rel=5e-3)
    # the trapezoid rule on chainage would give 6 x 10 x pi / 2: 9 % short
    assert 6.0 * st.branch_length_m[0] < 0.92 * exact
