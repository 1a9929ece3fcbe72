"""The 2D pose-graph back end (``muqi slam2d --backend graph``) on worlds with known answers."""

from __future__ import annotations

import math

import numpy as np

from muqi_graph.frontend.graph2d import Graph2D
from muqi_graph.frontend.pf.settings import Graph2DConfig
from muqi_graph.frontend.pf.synthetic import make_run, raycast
from muqi_graph.geometry import compose_planar as compose
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.io.carmen import LaserScans


def drifted(truth: np.ndarray, yaw_per_scan: float) -> np.ndarray:
    """The true trajectory re-integrated from its increments with a heading bias per scan."""
    out = [truth[0]]
    for a, b in zip(truth[:-1], truth[1:]):
        inc = relative(a, b)
        inc[2] += yaw_per_scan
        out.append(compose(out[-1], inc))
    return np.array(out)


def position_rms(poses: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((poses[:, :2] - truth[:, :2]) ** 2, axis=1))))


def step_rms(poses: np.ndarray, truth: np.ndarray) -> float:
    """RMS error (m) of the relative translations between consecutive scans (as relations)."""
    err = [
        relative(poses[k], poses[k + 1])[:2] - relative(truth[k], truth[k + 1])[:2]
        for k in range(len(poses) - 1)
    ]
    return float(np.sqrt(np.mean(np.sum(np.square(err), axis=1))))


def _corridor_scans(segs: np.ndarray, truth: np.ndarray, rng: np.random.Generator) -> LaserScans:
    """Scans of the walls ``segs`` (W, 4: x0, y0, x1, y1, m) from the poses ``truth`` (N, 3: x, y,
    yaw), 0.2 s apart: 181 beams over 180 deg, 1 cm range noise drawn from ``rng``; the odometry
    and the laser poses are the truth."""
    n, beams = len(truth), 181
    angles = -math.pi / 2 + math.pi / (beams - 1) * np.arange(beams)
    ranges = np.array(
        [raycast(p, angles, segs, 30.0) + rng.normal(0, 0.01, beams) for p in truth], np.float32
    )
    t = 0.2 * np.arange(n)
    return LaserScans(
        t=t,
        logger_t=t,
        ranges=ranges,
        start_angle=np.full(n, -math.pi / 2),
        resolution=np.full(n, math.pi / (beams - 1)),
        max_range=np.full(n, 81.91),
        laser_pose=truth.copy(),
        odom_pose=truth.copy(),
        line=np.arange(1, n + 1),
        kind=["FLASER"] * n,
    )


def test_loop_around_the_block_undoes_the_drift() -> None:
    run = make_run(seed=2)
    start = drifted(run.truth, 0.001)
    before = position_rms(start, run.truth)
    res = Graph2D(Graph2DConfig(), run.scans, start).run()
    after = position_rms(res.poses, run.truth)
    assert before > 0.3  # the drift is real
    assert len(res.loops) >= 3
    assert after < 0.3 * before, (before, after)
    assert res.poses.shape == run.truth.shape
    # the search stops at the first round that finds no new loop, before the most it may run
    assert 2 <= res.stats["rounds"] < Graph2DConfig().rounds


def test_loop_check_tells_a_trajectory_that_did_not_close_its_loop() -> None:
    """The check solves a sample of the loops a trajectory implies without changing it: the true
    trajectory barely moves; one that drifted 1 m (RMS) round the block moves past the bar."""
    run = make_run(seed=2)
    cfg = Graph2DConfig()
    true = Graph2D(cfg, run.scans, run.truth).loop_check(cfg.check_pairs)
    g = Graph2D(cfg, run.scans, drifted(run.truth, 0.002))
    start = g.estimate.copy()
    off = g.loop_check(cfg.check_pairs)
    assert true.loops >= 3 and off.loops >= 3
    assert true.largest_correction_m < 0.05, true
    assert off.largest_correction_m > cfg.broken_correction_m, off
    assert 0 <= off.at_scan < len(run.scans)
    np.testing.assert_array_equal(g.estimate, start)
    # the smoothing after the check is the smoothing without it (the graph's caches are shared)
    args = (1, 0.03, 0.02)
    fresh = Graph2D(cfg, run.scans, drifted(run.truth, 0.002)).smoothed(*args)[0]
    np.testing.assert_array_equal(g.smoothed(*args)[0], fresh)
    # a sample of the candidates, evenly along the log
    few = Graph2D(cfg, run.scans, run.truth).loop_check(4)
    assert few.candidates == 4


def test_a_featureless_corridor_constrains_only_across_it() -> None:
    """Down a 200 m corridor and back: a revisit matches anywhere along the axis, so its loop holds
    the robot across the corridor and its heading only; a true trajectory stays true."""
    segs = np.array([[-100.0, -1.0, 100.0, -1.0], [-100.0, 1.0, 100.0, 1.0]])
    out = [(x, 0.0, 0.0) for x in np.arange(0.0, 20.0, 0.2)]
    turn = [(20.0, 0.0, a) for a in np.linspace(0.0, math.pi, 10)[1:]]
    back = [(x, 0.0, math.pi) for x in np.arange(20.0, 0.0, -0.2)]
    truth = np.array(out + turn + back)
    scans = _corridor_scans(segs, truth, np.random.default_rng(0))
    res = Graph2D(Graph2DConfig(), scans, truth).run()
    assert res.candidates > 10 and res.loops
    for lc in res.loops:
        # in the measured pose's frame (facing back along the corridor): x along the axis
        sigma = np.sqrt(np.diag(np.linalg.inv(lc.information)))
        assert sigma[0] > 2 * sigma[1], sigma
    # a loop is measured on the fine grid of the window (0.02 m): across, it holds to about that
    np.testing.assert_allclose(res.poses[:, 1], truth[:, 1], atol=0.03)
    # along the axis only the revisits near the corridor's known end bound it (docs: 0.75 m)
    np.testing.assert_allclose(res.poses[:, 0], truth[:, 0], atol=1.0)
    assert np.abs(np.angle(np.exp(1j * (res.poses[:, 2] - truth[:, 2])))).max() < 0.01


def test_slam2d_backend_graph_end_to_end(tmp_path) -> None:
    """``muqi slam2d LOG --backend graph``: per-scan trajectory, map and the graph's figures."""
    import json

    from click.testing import CliRunner

    from cli.slam2d_cmd import slam2d
    from muqi_graph.frontend.pf.synthetic import write_clf
    from muqi_graph.io.trajectory import read_tum

    run = make_run(seed=4)
    write_clf(tmp_path / "block.clf", run.scans)
    out = tmp_path / "out"
    r = CliRunner().invoke(
        slam2d,
        [str(tmp_path / "block.clf"), "-o", str(out), "--backend", "graph", "--particles", "4"],
    )
    assert r.exit_code == 0, r.output
    assert "loops accepted" in r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["backend"] == "graph" and summary["graph"]["loops"] >= 1
    t, xyz, _ = read_tum(out / "trajectory.tum")
    assert len(t) == len(run.scans)
    assert position_rms(np.column_stack([xyz[:, :2], np.zeros(len(t))]), run.truth) < 0.1
    assert (out / "map.png").stat().st_size > 0
    # deterministic: the same seed gives the same trajectory, byte for byte
    again = tmp_path / "again"
    args = [str(tmp_path / "block.clf"), "--backend", "graph", "--particles", "4", "--quiet"]
    assert CliRunner().invoke(slam2d, [*args, "-o", str(again)]).exit_code == 0
    assert (again / "trajectory.tum").read_bytes() == (out / "trajectory.tum").read_bytes()


def test_slam2d_backend_pf_smooths_the_filter_trajectory(tmp_path) -> None:
    """``muqi slam2d LOG`` (``--backend pf``): the summary says how many scan-to-scan matches the
    smoothing used; with ``pf.smooth_scan_span: 0`` the trajectory is the filter's own, and the
    smoothed one differs from it by millimetres, not metres."""
    import json

    from click.testing import CliRunner

    from cli.slam2d_cmd import slam2d
    from muqi_graph.frontend.pf.synthetic import write_clf
    from muqi_graph.io.trajectory import read_tum

    run = make_run(seed=4)
    write_clf(tmp_path / "block.clf", run.scans)
    (tmp_path / "raw.yaml").write_text("pf: {smooth_scan_span: 0}\n")
    base = [str(tmp_path / "block.clf"), "--particles", "4", "--quiet"]
    r = CliRunner().invoke(slam2d, [*base, "-o", str(tmp_path / "smooth")])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "smooth" / "summary.json").read_text())
    assert summary["smooth"]["scan_edges"] > 0.9 * (len(run.scans) - 1)
    check = summary["loop_check"]
    assert check["loops"] >= 1 and not check["likely_broken"], check
    from cli.main import cli

    r = CliRunner().invoke(
        cli, ["--config", str(tmp_path / "raw.yaml"), "slam2d", *base, "-o", str(tmp_path / "raw")]
    )
    assert r.exit_code == 0, r.output
    assert "smooth" not in json.loads((tmp_path / "raw" / "summary.json").read_text())
    # a bar no run passes: the summary says the map is likely broken and the command warns
    (tmp_path / "strict.yaml").write_text("pf: {graph: {broken_correction_m: 0.000001}}\n")
    r = CliRunner().invoke(
        cli,
        ["--config", str(tmp_path / "strict.yaml"), "slam2d", *base, "-o", str(tmp_path / "b")],
    )
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["loop_check"]["likely_broken"]
    assert "warning: loops the filter did not close" in r.output
    # and map.png marks the place and time in red; the run that is not broken has no red
    from PIL import Image

    def red(folder: str, rows: slice) -> int:
        px = np.asarray(Image.open(tmp_path / folder / "map.png")).astype(int)[rows]
        return int(np.sum((px[..., 0] > 150) & (px[..., 1] < 80) & (px[..., 2] < 80)))

    pgm = (tmp_path / "b" / "map.pgm").read_bytes().split(b"\n")
    map_rows = slice(0, int(pgm[2].split()[1]))  # the ring lies on the map, the line under it
    assert red("b", map_rows) > 20 and red("b", slice(map_rows.stop, None)) > 20
    assert red("smooth", slice(None)) == 0
    _, smooth, _ = read_tum(tmp_path / "smooth" / "trajectory.tum")
    _, raw, _ = read_tum(tmp_path / "raw" / "trajectory.tum")
    moved = np.hypot(*(smooth[:, :2] - raw[:, :2]).T)
    assert 0 < moved.max() < 0.1, moved.max()


def test_a_loop_check_that_cannot_solve_does_not_cost_the_run(tmp_path, monkeypatch) -> None:
    """The solver failing in the check: the run's outputs are written, the summary and the
    command say the check was not done."""
    import json

    from click.testing import CliRunner

    from cli.slam2d_cmd import slam2d
    from muqi_graph.errors import EstimationError
    from muqi_graph.frontend.pf.synthetic import write_clf

    def fails(self, max_pairs):
        raise EstimationError("pose-graph optimisation failed: indeterminant system")

    monkeypatch.setattr(Graph2D, "loop_check", fails)
    run = make_run(seed=4)
    write_clf(tmp_path / "block.clf", run.scans)
    r = CliRunner().invoke(
        slam2d, [str(tmp_path / "block.clf"), "--particles", "4", "-o", str(tmp_path / "o")]
    )
    assert r.exit_code == 0, r.output
    assert "loop check        not done: pose-graph optimisation failed" in r.output
    check = json.loads((tmp_path / "o" / "summary.json").read_text())["loop_check"]
    assert "indeterminant" in check["error"] and not check["likely_broken"]
    assert (tmp_path / "o" / "trajectory.tum").exists()


def test_icp_recovers_a_scan_pair_to_millimetres() -> None:
    """Point-to-line ICP of one scan onto another 0.45 m back finds their true relative pose from
    a guess 6 cm and 1 degree off; its information is positive definite."""
    from muqi_graph.frontend.graph2d import scan_points
    from muqi_graph.frontend.scan_refine import LineMap, icp

    run = make_run(seed=2)
    a, b = 10, 13
    lines = LineMap.of([scan_points(run.scans, a, 30.0)])
    true = relative(run.truth[a], run.truth[b])
    m = icp(lines, scan_points(run.scans, b, 30.0), true + np.array([0.05, -0.04, 0.02]))
    assert np.hypot(*(m.pose[:2] - true[:2])) < 0.005, (m.pose, true)
    assert abs(m.pose[2] - true[2]) < 0.002
    assert m.inliers > 0.5
    assert np.linalg.eigvalsh(m.information).min() > 0


def test_refinement_undoes_grid_jitter_between_keyframes() -> None:
    """The filter's per-scan poses sit on its 5 cm grid: true poses jittered by up to 2.5 cm and
    0.01 rad come back from the sub-cell matching closer to the truth, interpolation does not."""
    run = make_run(seed=3)
    rng = np.random.default_rng(0)
    jitter = rng.uniform(-1, 1, run.truth.shape) * np.array([0.025, 0.025, 0.01])
    start = run.truth + jitter
    off = Graph2D(Graph2DConfig(refine=False), run.scans, start).run()
    on = Graph2D(Graph2DConfig(), run.scans, start).run()
    assert on.stats["refined_scans"] > 0.9 * len(start)
    before = step_rms(off.poses, run.truth)
    after = step_rms(on.poses, run.truth)
    assert before > 0.01
    assert after < 0.5 * before, (before, after)


def _jittered_corridor() -> tuple[LaserScans, np.ndarray, np.ndarray]:
    """Scans of a featureless 2 m wide corridor driven 15 m from a true trajectory (N, 3), and
    that trajectory with its positions jittered by up to 4 cm along the axis (the filter's)."""
    segs = np.array([[-100.0, -1.0, 100.0, -1.0], [-100.0, 1.0, 100.0, 1.0]])
    truth = np.array([(x, 0.0, 0.0) for x in np.arange(0.0, 15.0, 0.15)])
    rng = np.random.default_rng(1)
    scans = _corridor_scans(segs, truth, rng)
    start = truth.copy()
    start[:, 0] += rng.uniform(-0.04, 0.04, len(truth))
    return scans, truth, start


def test_local_bundle_takes_the_corridor_axis_from_odometry() -> None:
    """Down a featureless corridor no scan match fixes the axis: the filter's poses jittered by
    up to 4 cm along it come back from the local bundle and the scans' matches (guess: the raw
    odometry, here true) with steps close to the truth; interpolating the filter's does not."""
    scans, truth, start = _jittered_corridor()
    off = Graph2D(Graph2DConfig(refine=False), scans, start).run()
    on = Graph2D(Graph2DConfig(), scans, start).run()
    before, after = step_rms(off.poses, truth), step_rms(on.poses, truth)
    assert before > 0.02
    # the keyframes keep part of their jitter (the bundle holds them about the graph's poses)
    assert after < 0.5 * before, (before, after)


def test_loop_poses_refined_below_the_window_grid() -> None:
    """A loop's correlative pose lies on the window's fine grid (2 cm, 0.2 deg); the ICP of the
    later keyframe's scan onto the earlier keyframes (``loop_icp_span``) brings it to millimetres
    of the true relative pose (the true trajectory in, so every loop has a known answer)."""
    run = make_run(seed=2)

    def loop_errors(cfg: Graph2DConfig) -> np.ndarray:
        g = Graph2D(cfg, run.scans, run.truth)
        res = g.run()
        assert len(res.loops) >= 3
        return np.array(
            [
                np.hypot(
                    *(
                        lc.measurement[:2]
                        - relative(run.truth[g.keys[lc.i]], run.truth[g.keys[lc.j]])[:2]
                    )
                )
                for lc in res.loops
            ]
        )

    grid = loop_errors(Graph2DConfig(loop_icp_span=-1))
    refined = loop_errors(Graph2DConfig())
    assert np.median(refined) < 0.005, np.median(refined)
    assert np.median(refined) < 0.5 * np.median(grid), (np.median(refined), np.median(grid))


def test_scan_chain_smooths_the_corridor_axis_with_odometry() -> None:
    """Down a featureless corridor the scans' matches leave the axis to their guesses; the chain
    of consecutive scans' odometry (here true) makes the steps between nearby scans the
    odometry's: closer to the truth than without the chain."""
    scans, truth, start = _jittered_corridor()
    off = Graph2D(Graph2DConfig(scan_chain=False), scans, start).run()
    on = Graph2D(Graph2DConfig(), scans, start).run()
    before, after = step_rms(off.poses, truth), step_rms(on.poses, truth)
    assert after < 0.7 * before, (before, after)


def test_scan_chain_ignores_an_odometry_slip() -> None:
    """Where the odometry jumps (a 20 cm slip at a keyframe), the chain of consecutive scans'
    odometry, under its robust kernel, spreads none of it: the steps near the slip and overall
    are no worse than without the chain."""
    run = make_run(seed=3)
    scans = run.scans
    g = Graph2D(Graph2DConfig(), scans, run.truth)
    k0 = int(g.keys[len(g.keys) // 2])
    scans.odom_pose[k0:, 0] += 0.2
    off = Graph2D(Graph2DConfig(scan_chain=False), scans, run.truth).run()
    on = Graph2D(Graph2DConfig(), scans, run.truth).run()
    near = slice(k0 - 5, k0 + 5)
    err_on = step_rms(on.poses[near], run.truth[near])
    err_off = step_rms(off.poses[near], run.truth[near])
    assert err_on < err_off + 0.005, (err_on, err_off)
    assert step_rms(on.poses, run.truth) < 1.1 * step_rms(off.poses, run.truth)


def test_scan_chain_takes_the_steps_from_the_scans_where_the_odometry_lags() -> None:
    """Where the odometry cannot referee the steps between scans (here every other reading is
    the one before, as where several of a log's scans share one stamp) and each scan's match
    carries its own 2 cm of noise, the chain's ICP of each scan onto its next ones
    (``chain_scan_span``) gives the steps between nearby scans to millimetres; without it they
    keep the matches' noise."""
    run = make_run(seed=3)
    for poses_of_scans in (run.scans.odom_pose, run.scans.laser_pose):
        poses_of_scans[1::2] = poses_of_scans[0:-1:2]
    g = Graph2D(Graph2DConfig(), run.scans, run.truth)
    keys = [int(k) for k in g.keys]
    rng = np.random.default_rng(0)
    matched = run.truth + rng.uniform(-1, 1, run.truth.shape) * np.array([0.02, 0.02, 0.01])
    matched[keys] = run.truth[keys]
    info = np.diag([0.012**-2, 0.012**-2, 0.006**-2])
    infos = {i: info for i in range(len(matched)) if i not in set(keys)}

    def steps_error(span: int) -> float:
        g.cfg = Graph2DConfig(chain_scan_span=span)
        return step_rms(g.scan_chain(matched, infos), run.truth)

    alone, tied = steps_error(0), steps_error(3)
    assert alone > 0.01, alone
    assert tied < 0.3 * alone, (tied, alone)


def test_smoothed_filter_trajectory_has_steps_closer_to_the_truth() -> None:
    """The filter's per-scan poses carry grid-level jitter (here up to 2.5 cm and 0.01 rad about
    the truth); smoothing them along the log (``Graph2D.smoothed``: the odometry, each scan's ICP
    onto the next, each scan held about its pose) brings the steps between scans closer to the
    truth without moving the trajectory as a whole."""
    run = make_run(seed=3)
    rng = np.random.default_rng(0)
    start = run.truth + rng.uniform(-1, 1, run.truth.shape) * np.array([0.025, 0.025, 0.01])
    out, n_edges = Graph2D(Graph2DConfig(), run.scans, start).smoothed(1, 0.03, 0.02)
    assert n_edges > 0.9 * (len(start) - 1)
    before, after = step_rms(start, run.truth), step_rms(out, run.truth)
    assert after < 0.5 * before, (before, after)
    assert position_rms(out, run.truth) < position_rms(start, run.truth)
