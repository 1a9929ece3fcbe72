"""Change between two surveys (muqi_graph/survey/registration.py, change.py, cli/survey_compare_cmd.py)
against synthetic drifts with known answers.

A: a closed straight box drift, x in [0, 20] m, 4 m wide (y in [-2, 2]), 4 m high, sampled every 5 cm
with 5 mm noise. B: the same drift resurveyed after the left wall (y = +2) moved 5 cm into the void
over x in [5, 15] and the face advanced 2 m (to x = 22), seen in a frame off by 0.3 deg of yaw and
5 cm. Known answers: the offset, -0.05 m on the moved wall, 0 elsewhere, advance 2 m, 4*4*2 = 32 m3.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.survey_compare_cmd import compare_cmd
from muqi_graph.errors import EstimationError, InputError, OutputError
from muqi_graph.io.trajectory import write_tum
from muqi_graph.recon.export import read_cloud_ply, write_cloud_ply
from muqi_graph.survey.change import face_advance, m3c2_change
from muqi_graph.survey.registration import align_surveys

WIDTH, HEIGHT = 4.0, 4.0


def box_drift(length, *, spacing=0.05, noise=0.005, seed=0, moved=None):
    """(N, 3) surface points of the closed box drift x in [0, length]; ``moved`` = (x0, x1, s): the
    y = +WIDTH/2 wall moved s m into the void over x0 <= x <= x1."""
    rng = np.random.default_rng(seed)
    hw = WIDTH / 2
    xs = np.arange(spacing / 2, length, spacing)
    ys = np.arange(-hw + spacing / 2, hw, spacing)
    zs = np.arange(spacing / 2, HEIGHT, spacing)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    floor = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    roof = np.c_[X.ravel(), Y.ravel(), np.full(X.size, HEIGHT)]
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    left = np.c_[X.ravel(), np.full(X.size, hw), Z.ravel()]
    if moved is not None:
        x0, x1, s = moved
        left[(left[:, 0] >= x0) & (left[:, 0] <= x1), 1] -= s
    right = np.c_[X.ravel(), np.full(X.size, -hw), Z.ravel()]
    Y, Z = np.meshgrid(ys, zs, indexing="ij")
    back = np.c_[np.zeros(Y.size), Y.ravel(), Z.ravel()]
    face = np.c_[np.full(Y.size, length), Y.ravel(), Z.ravel()]
    p = np.concatenate([floor, roof, left, right, back, face])
    return p + rng.normal(0.0, noise, p.shape)


def centreline(length, n=200):
    """(n, 3) a trajectory down the middle of the drift, 1.5 m up, stopping 2 m short of the face."""
    return np.c_[np.linspace(0.5, length - 2.0, n), np.zeros(n), np.full(n, 1.5)]


def rigid(yaw_deg, t):
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def move(points, T):
    return points @ T[:3, :3].T + T[:3, 3]


T_OFF = rigid(0.3, (0.04, 0.03, 0.0))  # B's frame relative to A's: 0.3 deg yaw, 5 cm


@pytest.fixture(scope="module")
def surveys():
    a = box_drift(20.0, seed=1)
    b_true = box_drift(22.0, seed=2, moved=(5.0, 15.0, 0.05))
    b_seen = move(b_true, T_OFF)
    al = align_surveys(b_seen, a)
    b_in_a = al.apply(b_seen)
    traj = centreline(20.0)
    ch = m3c2_change(a, b_in_a, void_axis=traj, registration_error_m=al.rms_m)
    return a, b_in_a, al, ch, traj


def test_alignment_recovers_the_offset(surveys):
    _, _, al, _, _ = surveys
    assert al.method == "robust-icp"
    E = al.T @ T_OFF  # identity when T undoes the offset
    corners = np.array([[0, -2, 0], [0, 2, 4], [20, -2, 0], [20, 2, 4]], dtype=float)
    err = np.linalg.norm(move(corners, E) - corners, axis=1)
    assert err.max() < 0.005, err  # the changed wall and face did not pull the fit
    assert al.rms_m < 0.01
    assert 0.6 < al.inlier_fraction < 0.95  # the changed regions are left out


def test_alignment_in_one_grid_frame_is_the_identity():
    a = box_drift(8.0, spacing=0.1, seed=3)
    b = box_drift(8.0, spacing=0.1, seed=4)
    al = align_surveys(b, a, frames=("mine_grid", "mine_grid"))
    assert al.method == "control"
    np.testing.assert_array_equal(al.T, np.eye(4))
    assert al.rms_m < 0.01


def test_alignment_takes_an_initial_guess_and_refuses_no_overlap():
    a = box_drift(8.0, spacing=0.1, seed=11)
    off = rigid(4.0, (0.6, 0.4, 0.1))  # beyond what the coarse level gathers from the identity
    b = move(box_drift(8.0, spacing=0.1, seed=12), off)
    guess = np.linalg.inv(rigid(3.0, (0.5, 0.35, 0.1)))
    al = align_surveys(b, a, init=guess)
    corners = np.array([[0, -2, 0], [8, 2, 4]], dtype=float)
    assert np.linalg.norm(move(corners, al.T @ off) - corners, axis=1).max() < 0.01
    with pytest.raises(EstimationError, match="no overlap"):
        align_surveys(b + 100.0, a)
    with pytest.raises(InputError, match="init"):
        align_surveys(b, a, init=np.ones((4, 4)))


def test_alignment_rejects_bad_clouds():
    with pytest.raises(InputError, match="cloud of run B"):
        align_surveys(np.zeros((500, 2)), box_drift(4.0, spacing=0.2))
    with pytest.raises(InputError, match="at least"):
        align_surveys(np.zeros((5, 3)), box_drift(4.0, spacing=0.2))


def test_m3c2_convergence_is_negative_on_the_moved_wall(surveys):
    _, _, _, ch, _ = surveys
    c, d = ch.core, ch.distance
    wall = (c[:, 1] > 1.9) & (c[:, 0] > 5.5) & (c[:, 0] < 14.5) & (c[:, 2] > 0.3) & (c[:, 2] < 3.7)
    assert wall.sum() > 500
    assert np.isfinite(d[wall]).all()
    assert abs(np.median(d[wall]) + 0.05) < 0.01
    assert (d[wall] < 0).mean() > 0.99  # oriented into the void: no random sign on walls
    assert ch.significant[wall].mean() > 0.95
    # normals point into the void: towards the centreline
    assert (ch.normals[wall, 1] < -0.9).all()


def test_m3c2_elsewhere_no_change(surveys):
    _, _, _, ch, _ = surveys
    c, d = ch.core, ch.distance
    near_change = ((c[:, 1] > 1.5) & (c[:, 0] > 4.5) & (c[:, 0] < 15.5)) | (c[:, 0] > 19.0)
    rest = d[~near_change]
    assert np.isfinite(rest).mean() > 0.95
    assert (np.abs(rest[np.isfinite(rest)]) < 0.02).mean() > 0.95
    assert np.abs(np.median(rest[np.isfinite(rest)])) < 0.002


def test_m3c2_excavation_is_positive():
    # the reverse: a wall moved 8 cm into the rock (overbreak) on a short drift
    a = box_drift(8.0, spacing=0.1, seed=5)
    b = box_drift(8.0, spacing=0.1, seed=6, moved=(2.0, 6.0, -0.08))
    ch = m3c2_change(a, b, void_axis=centreline(8.0))
    c = ch.core
    wall = (c[:, 1] > 1.9) & (c[:, 0] > 2.5) & (c[:, 0] < 5.5) & (c[:, 2] > 0.3) & (c[:, 2] < 3.7)
    assert abs(np.nanmedian(ch.distance[wall]) - 0.08) < 0.01


def test_face_advance_and_volume(surveys):
    a, b_in_a, _, _, traj = surveys
    fa = face_advance(a, b_in_a, void_axis=traj)
    assert len(fa.regions) == 1
    r = fa.regions[0]
    assert abs(r.advance_m - 2.0) < 0.1
    assert abs(r.volume_m3 - WIDTH * HEIGHT * 2.0) < 0.05 * 32.0
    assert abs(r.section_area_m2 - WIDTH * HEIGHT) < 0.05 * 16.0
    assert r.direction[0] > 0.99  # out of the old workings, along +x
    assert abs(r.origin[0] - 21.0) < 1.0


def test_face_advance_none_without_change():
    a = box_drift(8.0, spacing=0.1, seed=7)
    b = box_drift(8.0, spacing=0.1, seed=8)
    fa = face_advance(a, b, void_axis=centreline(8.0))
    assert fa.regions == ()
    assert fa.advance_m == 0.0 and fa.volume_m3 == 0.0


def _fake_run(folder, points, traj, frame="odom"):
    folder.mkdir()
    write_cloud_ply(folder / "cloud.ply", points)
    n = len(traj)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    write_tum(folder / "trajectory_tum.txt", np.arange(n, dtype=np.int64) * 100_000_000, traj, quat)
    (folder / "metrics.json").write_text(json.dumps({"frame": frame}), encoding="utf-8")


def test_cli_compare_writes_the_change(tmp_path):
    a = box_drift(10.0, spacing=0.1, seed=9)
    b = move(
        box_drift(12.0, spacing=0.1, seed=10, moved=(3.0, 7.0, 0.05)), rigid(0.2, (0.03, 0.0, 0.0))
    )
    _fake_run(tmp_path / "A", a, centreline(10.0, 50))
    _fake_run(tmp_path / "B", b, centreline(12.0, 50))
    runner = CliRunner()
    res = runner.invoke(compare_cmd, [str(tmp_path / "A"), str(tmp_path / "B")])
    assert res.exit_code == 0, res.output
    assert "robust-icp" in res.output and "face advance: 2.0" in res.output
    out = tmp_path / "B" / "compare"
    doc = json.loads((out / "change.json").read_text())
    assert doc["alignment"]["method"] == "robust-icp"
    assert abs(doc["face_advance"]["advance_m"] - 2.0) < 0.15
    assert abs(doc["face_advance"]["volume_m3"] - 32.0) < 0.08 * 32.0
    rows = np.genfromtxt(out / "change.csv", delimiter=",", names=True)
    assert set(rows.dtype.names) == {"x", "y", "z", "distance", "uncertainty", "significant"}
    assert len(rows) == doc["stats"]["core_points"]
    assert (out / "change_histogram.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pts, _, _ = read_cloud_ply(out / "change_cloud.ply")
    assert len(pts) == len(b)
    import open3d as o3d

    cols = np.asarray(o3d.io.read_point_cloud(str(out / "change_cloud.ply")).colors)
    moved = (
        (pts[:, 1] > 1.8)
        & (pts[:, 0] > 3.5)
        & (pts[:, 0] < 6.5)
        & (pts[:, 2] > 0.5)
        & (pts[:, 2] < 3.5)
    )
    assert (cols[moved, 2] > cols[moved, 0]).mean() > 0.9  # convergence shows blue
    # a second run without --force refuses; with it, overwrites
    res = runner.invoke(compare_cmd, [str(tmp_path / "A"), str(tmp_path / "B")])
    assert isinstance(res.exception, OutputError)
    res = runner.invoke(
        compare_cmd,
        [str(tmp_path / "A"), str(tmp_path / "B"), "--force", "-o", str(tmp_path / "c")],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "c" / "change.json").exists()


def test_cli_compare_missing_cloud(tmp_path):
    (tmp_path / "A").mkdir()
    (tmp_path / "B").mkdir()
    res = CliRunner().invoke(compare_cmd, [str(tmp_path / "A"), str(tmp_path / "B")])
    assert isinstance(res.exception, InputError)
    assert "cloud.ply" in str(res.exception)


@pytest.mark.slow
def test_builtin_mine_change():
    import trimesh

    from muqi_graph.sim.worlds import MineChange, build_mine, mine_wall_shift

    change = MineChange(face_advance_m=2.0, wall_shift_m=0.05)
    wa, wb = build_mine(0), build_mine(0, change)

    def sample(w, seed):
        m = trimesh.Trimesh(w.vertices, w.triangles, process=False)
        p, _ = trimesh.sample.sample_surface_even(
            m, int(m.area / 0.0064), seed=seed
        )  # 8 cm spacing
        return np.asarray(p, dtype=np.float64)

    a, b = sample(wa, 1), sample(wb, 2)
    traj = np.c_[np.asarray(wa.route, dtype=float), np.full(len(wa.route), 1.5)]
    # densify the route into a trajectory
    seg = [
        np.linspace(p, q, max(2, int(np.linalg.norm(q - p) / 0.2)))
        for p, q in zip(traj[:-1], traj[1:])
    ]
    traj = np.concatenate(seg)
    al = align_surveys(move(b, T_OFF), a)
    b_in_a = al.apply(move(b, T_OFF))
    assert al.rms_m < 0.02
    ch = m3c2_change(a, b_in_a, void_axis=traj, registration_error_m=al.rms_m)
    shift = mine_wall_shift(ch.core[:, :2], change)
    full = (shift > 0.049) & (ch.core[:, 2] > 0.3) & (ch.core[:, 2] < 3.0)
    assert abs(np.nanmedian(ch.distance[full]) + 0.05) < 0.015
    fa = face_advance(a, b_in_a, void_axis=traj)
    assert abs(fa.regions[0].advance_m - 2.0) < 0.15
    assert abs(fa.regions[0].volume_m3 - 33.1) < 0.05 * 33.1


def test_tiled_registration_removes_a_slow_map_distortion():
    """B's map bends sideways along a 45 m drift, 6 cm at the ends (a SLAM map's slow distortion):
    one rigid registration leaves part of it in the change of the moved wall, tiles do not."""
    from muqi_graph.survey.local_change import m3c2_change_tiled

    a = box_drift(45.0, spacing=0.08, seed=3)
    b = box_drift(45.0, spacing=0.08, seed=4, moved=(33.0, 39.0, 0.05))
    b[:, 1] += 0.06 * ((b[:, 0] - 22.5) / 22.5) ** 2  # a bend no rigid fit can take out
    traj = centreline(45.0)
    moved = lambda core: (  # noqa: E731
        (core[:, 0] > 34.0) & (core[:, 0] < 38.0) & (core[:, 1] > 1.5) & (core[:, 2] > 0.5)
    )
    al = align_surveys(b, a)
    whole = m3c2_change(a, al.apply(b), void_axis=traj, registration_error_m=al.rms_m)
    tiled, tiles = m3c2_change_tiled(a, al.apply(b), void_axis=traj, global_rms_m=al.rms_m)
    err_whole = abs(np.nanmedian(whole.distance[moved(whole.core)]) + 0.05)
    err_tiled = abs(np.nanmedian(tiled.distance[moved(tiled.core)]) + 0.05)
    assert err_tiled < 0.006  # measured 4.2 mm: the bend's curvature within a tile
    assert err_whole > 0.015  # measured 4.3 cm: the bend shows without the tiles
    assert len(tiles) >= 3 and all(t.core_points > 0 for t in tiles)
    assert sum(t.core_points for t in tiles) == len(tiled.core)
    # away from the moved wall, no change beyond 2 cm on 95 % of the core points
    rest = np.isfinite(tiled.distance) & ~moved(tiled.core) & (tiled.core[:, 0] < 43.0)
    assert np.mean(np.abs(tiled.distance[rest]) < 0.02) > 0.95


def test_face_advance_not_from_coverage():
    """B saw a stretch of wall that A's survey missed: new points, but no face of A gone behind
    them, so no advance."""
    b = box_drift(20.0, seed=5)
    a = box_drift(20.0, seed=6)
    gap = (a[:, 1] < -1.9) & (a[:, 0] > 8.0) & (a[:, 0] < 12.0) & (a[:, 2] > 1.0)
    faces = face_advance(a[~gap], b, void_axis=centreline(20.0))
    assert faces.regions == () and faces.advance_m == 0.0


def test_the_cli_tile_default_is_the_library_default():
    # the CLI states its default without importing the survey layer at start-up: keep the two equal
    import inspect

    from muqi_graph.survey.local_change import m3c2_change_tiled

    option = next(p for p in compare_cmd.params if p.name == "tile")
    assert option.default == inspect.signature(m3c2_change_tiled).parameters["tile_m"].default
