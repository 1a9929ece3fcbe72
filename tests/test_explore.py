"""Exploration: virtual scan, grid planning, frontiers, watchdog, online PF, closed loop, CLI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from muqi_graph.config import load_config, noise_free
from muqi_graph.frontend.nav.frontier import find_frontiers, geodesic, random_goal
from muqi_graph.frontend.nav.grid_plan import astar, build_plan_grid, line_clear, path_waypoints
from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.frontend.nav.watchdog import SafetyWatchdog, points_in_base
from muqi_graph.frontend.pf.online import OnlineSlam
from muqi_graph.frontend.pf.virtual_scan import virtual_scan
from muqi_graph.hardware.interface import GroundTruthReading, OdomReading, ScanReading
from muqi_graph.io.bag import iter_messages
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import load_world

MOUNT = ((0.0, 0.0, 0.25), 0.04)


def _scan(tilt: float, mode: str = "band", r: float = 1.0, band_max: float = 1.9):
    n = 360
    ranges = np.full(n, r, np.float32)
    odom_t = np.array([0.0, 1.0])
    odom = np.zeros((2, 3))
    return virtual_scan(
        ranges,
        0.0,
        -math.pi,
        2 * math.pi / n,
        1e-4,
        0.15,
        6.0,
        lambda t: np.full_like(t, tilt),
        odom_t,
        odom,
        MOUNT[0],
        MOUNT[1],
        NavConfig(scan_mode=mode, band_max=band_max),
    )


def test_virtual_scan_level_keeps_every_beam_at_its_range():
    vs = _scan(0.0)
    assert len(vs.points) == 360
    assert np.allclose(np.hypot(vs.points[:, 0], vs.points[:, 1]), 1.0, atol=1e-9)


def test_virtual_scan_band_keeps_side_beams_of_a_steep_nod_and_drops_floor_and_ceiling():
    # tilt +60 deg: forward beams go down to the floor, backward ones up; at 3 m the backward
    # ones end above the band (ceiling), the ones along the tilt axis (+-90 deg) stay level
    vs = _scan(math.radians(60.0), r=3.0)
    bearing = np.degrees(np.arctan2(vs.points[:, 1], vs.points[:, 0]))
    assert 0 < len(vs.points) < 100
    assert np.all(np.abs(np.abs(bearing) - 90.0) < 40.0)
    near = _scan(math.radians(60.0), r=1.0)  # at 1 m the backward beams end in the band
    nb = np.degrees(np.arctan2(near.points[:, 1], near.points[:, 0]))
    assert np.all(np.abs(nb) > 75.0) and np.any(np.abs(nb) > 170.0)
    assert len(_scan(math.radians(60.0), "thesis").points) == 0
    assert len(_scan(math.radians(1.0), "thesis").points) == 360


def test_virtual_scan_deskews_with_odometry():
    # the robot drives +x at 1 m/s during the scan; a wall point measured late sits 0 from the final base
    n = 4
    ranges = np.full(n, 2.0, np.float32)
    odom_t = np.array([0.0, 0.1])
    odom = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    vs = virtual_scan(
        ranges,
        0.0,
        0.0,
        0.0,
        0.1 / (n - 1),
        0.15,
        6.0,
        lambda t: np.zeros_like(t),
        odom_t,
        odom,
        (0.0, 0.0, 0.25),
        0.0,
        NavConfig(),
    )
    # all beams point +x at a wall that was 2 m ahead of where each was measured: first beam at
    # x = 2.0 in the base frame at t = 0, i.e. 1.9 at the end of the scan
    assert vs.points[0, 0] == pytest.approx(1.9) and vs.points[-1, 0] == pytest.approx(2.0)


def _room(opening: bool):
    lo = np.zeros((100, 200), np.float32)
    lo[10:90, 10:150] = -3
    lo[10:90, 10] = lo[10:90, 149] = 3
    lo[10, 10:150] = lo[89, 10:150] = 3
    if opening:
        lo[40:60, 149] = -3
    return build_plan_grid(lo, 0.0, 0.0, 0.05, 0.1, 0.32)


def test_frontiers_only_where_the_room_opens():
    cfg = NavConfig()
    closed = _room(False)
    geo = geodesic(closed, closed.cell_of(2.0, 2.0))
    assert len(find_frontiers(closed, geo, cfg)) == 0
    open_ = _room(True)
    geo = geodesic(open_, open_.cell_of(2.0, 2.0))
    fr = find_frontiers(open_, geo, cfg)
    assert len(fr) > 0
    x, y = open_.center(*fr.best())
    assert x > 7.0 and 2.0 < y < 3.0  # at the gap in the wall x = 7.45, y 2.0 .. 3.0
    assert random_goal(open_, geo, cfg, np.random.default_rng(0)) is not None


def test_astar_path_is_traversable_and_waypoints_see_each_other():
    g = _room(False)
    s, t = g.cell_of(1.0, 1.0), g.cell_of(6.5, 4.0)
    path = astar(g, s, t)
    assert path is not None and path[0] == s and path[-1] == t
    assert all(g.traversable[c] for c in path)
    wps = path_waypoints(g, path, 3.0)
    cells = [s] + [g.cell_of(*w) for w in wps]
    assert all(line_clear(g, a, b) for a, b in zip(cells[:-1], cells[1:]))
    assert astar(g, s, g.cell_of(0.2, 0.2)) is None  # outside the room


def test_watchdog_stops_on_stale_scans_and_on_obstacles_in_the_margin():
    wd = SafetyWatchdog(0.5, 0.22)
    assert wd.filter(1.0, 0.4, 0.3, 0.1, None)[:2] == (0.0, 0.0)
    assert wd.scan_timeouts == 1
    ahead = np.array([[0.2, 0.0], [3.0, 0.0]])
    v, w, why = wd.filter(1.0, 0.9, 0.3, 0.5, ahead)
    assert v == 0.0 and w == 0.5 and why
    assert wd.filter(1.0, 0.9, -0.05, 0.0, ahead)[0] == -0.05  # backing away is allowed
    assert wd.filter(1.0, 0.9, 0.3, 0.0, np.array([[1.0, 0.0]]))[:2] == (0.3, 0.0)


def test_online_pf_tracks_a_noise_free_drive_with_the_nodding_lidar():
    cfg = noise_free(load_config(None, {"world": {"name": "basement"}}))
    world = load_world("basement")
    robot, slam = SimulatedRobot(cfg, world), OnlineSlam(cfg)
    x0, y0, _ = world.start_pose
    gt, errs = [], []
    for k in range(400):  # 8 s: forward 0.2 m/s, then a curve
        robot.command(0.2, 0.0 if k < 250 else 0.3)
        for r in robot.spin():
            if isinstance(r, GroundTruthReading):
                gt.append((r.t, r.x - x0, r.y - y0))
            if slam.feed(r) and slam.last_used:
                g = np.array(gt)
                px, py, _ = slam.pose()
                errs.append(math.hypot(px - g[-1, 1], py - g[-1, 2]))
    assert slam.updates >= 3
    assert max(errs) < 0.05


def test_online_pf_reference_pose_of_a_revolution_while_turning_in_place():
    """A revolution ends up to one odometry period after the newest odometry reading; its
    reference pose is extrapolated there, not held (holding: 20 ms x 2 rad/s = 2.3 deg)."""
    cfg = noise_free(load_config(None, {"world": {"name": "basement"}}))
    world = load_world("basement")
    robot, slam = SimulatedRobot(cfg, world), OnlineSlam(cfg)
    gt = []
    for _ in range(100):  # 2 s turning in place at 2 rad/s (after 0.5 s of acceleration)
        robot.command(0.0, 2.0)
        for r in robot.spin():
            if isinstance(r, GroundTruthReading):
                gt.append((r.t, r.yaw - world.start_pose[2]))
            slam.feed(r)
    g = np.array(gt)
    t, yaw = slam.store.t, slam.store.odom_pose[:, 2]
    late = t > 0.6  # turning at full rate
    assert late.sum() >= 10
    err = np.angle(np.exp(1j * (yaw[late] - np.interp(t[late], g[:, 0], np.unwrap(g[:, 1])))))
    assert np.degrees(np.abs(err)).max() < 0.2


def _revolution_ending_at(t_end: float) -> ScanReading:
    """A 360-beam revolution of a 4 m circular wall, finishing at ``t_end``."""
    n = 360
    return ScanReading(
        t_end - 0.1,
        np.full(n, 4.0, np.float32),
        np.zeros(n, np.float32),
        -math.pi,
        2 * math.pi / n,
        0.1 / n,
        0.1,
        0.15,
        12.0,
    )


def test_online_pf_revolution_waits_for_the_odometry_of_its_last_beam():
    """The odometry reading that covers a revolution's end comes after the revolution: it is
    processed then, with measured odometry; one still waiting when the next revolution comes is
    processed first (odometry late or lost), extrapolating."""
    cfg = load_config(None, {"tilt": {"enabled": False}})
    slam = OnlineSlam(cfg, min_points=10)
    for k in range(6):
        slam.feed(OdomReading(0.02 * k, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert slam.feed(_revolution_ending_at(0.11)) is False  # odometry up to 0.10 s only: waits
    assert slam.pending_scan is not None and len(slam.store) == 0
    assert slam.feed(OdomReading(0.12, 0.001, 0.0, 0.0, 0.05, 0.0)) is True
    assert slam.pending_scan is None and len(slam.store) == 1 and slam.last_used
    assert slam.feed(_revolution_ending_at(0.21)) is False
    # no odometry came: the next revolution flushes the waiting one first, then waits itself
    assert slam.feed(_revolution_ending_at(0.31)) is True
    assert len(slam.store) == 2 and slam.pending_scan is not None
    # a revolution whose end the odometry already covers is processed at once
    for k in range(7, 20):
        slam.feed(OdomReading(0.02 * k, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert slam.pending_scan is None and len(slam.store) == 3
    assert slam.feed(_revolution_ending_at(0.35)) is True and len(slam.store) == 4


def _tiny_explore(
    tmp_path: Path, capsys, strategy: str = "frontier", extra: tuple = ()
) -> tuple[int, str, Path]:
    out = tmp_path / "mission.mcap"
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "explore",
                "--world",
                "corridor",
                "-o",
                str(out),
                "--time-budget",
                "12",
                "--strategy",
                strategy,
                "--quiet",
                *extra,
            ]
        )
        raise SystemExit(0)
    return int(exc.value.code or 0), capsys.readouterr().out, out


def test_explore_corridor_comes_home_and_records_map_topics(tmp_path: Path, capsys):
    code, out, bag = _tiny_explore(tmp_path, capsys)
    assert code == 0, out
    assert "collisions        0" in out
    assert "home: yes" in out
    home = float(out.split("home: yes (")[1].split(" m")[0])
    assert home < 0.2
    for ext in ("pgm", "yaml", "png"):
        assert (tmp_path / f"mission_map.{ext}").stat().st_size > 0
    topics = {}
    for m in iter_messages(bag, ["/map", "/pf/pose", "/scan", "/tf"]):
        topics[m.topic] = topics.get(m.topic, 0) + 1
    assert (
        topics.get("/map", 0) >= 10
        and topics.get("/pf/pose", 0) >= 10
        and topics.get("/scan", 0) > 100
    )


def test_explore_live_plot_writes_frames_of_map_path_and_robot(tmp_path: Path, capsys):
    from PIL import Image

    frames = tmp_path / "frames"
    code, out, _ = _tiny_explore(
        tmp_path, capsys, extra=("--plot", str(frames), "--plot-period", "4")
    )
    assert code == 0, out
    files = sorted(frames.glob("frame_*.png"))
    assert len(files) >= 3 and f"{len(files)} frames in {frames}" in out
    img = np.asarray(Image.open(files[-1]).convert("RGB")).astype(int)
    red = (img[..., 0] > 180) & (img[..., 1] < 80) & (img[..., 2] < 80)  # the path
    blue = (img[..., 2] > 180) & (img[..., 0] < 80)  # the robot
    black = img.sum(axis=2) == 0  # occupied cells
    assert red.sum() > 20 and blue.sum() > 5 and black.sum() > 50


def test_explore_plot_window_without_a_display_is_one_line(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(SystemExit) as exc:
        main(["explore", "--world", "box", "-o", str(tmp_path / "m.mcap"), "--plot-window"])
    err = capsys.readouterr().err
    assert exc.value.code != 0 and "--plot-window" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "args, needle",
    [
        (["explore", "--world", "nowhere.ply", "-o", "{tmp}/m.mcap"], "nowhere.ply"),
        (["explore", "--strategy", "spiral", "-o", "{tmp}/m.mcap"], "spiral"),
    ],
)
def test_explore_bad_input_is_one_line(tmp_path: Path, capsys, args, needle):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code != 0 and needle in err and "Traceback" not in err


def test_explore_refuses_to_overwrite(tmp_path: Path, capsys):
    (tmp_path / "m.mcap").mkdir()
    with pytest.raises(SystemExit) as exc:
        main(["explore", "--world", "box", "-o", str(tmp_path / "m.mcap")])
    assert exc.value.code != 0 and "exists" in capsys.readouterr().err


@pytest.mark.slow
def test_explored_bag_processes_offline(tmp_path: Path, capsys):
    code, _, bag = _tiny_explore(tmp_path, capsys)
    assert code == 0
    with pytest.raises(SystemExit) as exc:
        main(["process", str(bag), "-o", str(tmp_path / "run"), "--no-recon"])
        raise SystemExit(0)
    assert int(exc.value.code or 0) == 0, capsys.readouterr().err
    assert (tmp_path / "run" / "trajectory_tum.txt").exists()


@pytest.mark.parametrize("before_fix", [False, True])
def test_watchdog_keeps_a_wall_stopped_while_standing_at_it(before_fix):
    """Driving at a wall, the watchdog stops the robot within body radius + margin (0.217 m) and
    must keep it stopped. A wall that close ahead is in the height band only while the nod's tilt
    is between about -38 and +52 deg, so for seconds of every nod cycle no revolution sees it.
    Before the fix the watchdog saw the last 2 s of revolutions (nav.obstacle_revolutions) and,
    like the PF, nothing closer than 0.25 m: the robot crept on into the wall."""
    over = {"world": {"name": "basement"}}
    if before_fix:
        over["nav"] = {
            "obstacle_min_range": 0.25,
            "watchdog_revolutions": 1,
            "watchdog_memory_radius": 0.01,
        }
    cfg = load_config(None, over)
    world = load_world("basement")
    robot, slam = SimulatedRobot(cfg, world), OnlineSlam(cfg)
    wd = SafetyWatchdog(cfg.nav.scan_timeout_s, cfg.robot.body_radius + cfg.nav.footprint_margin)
    yaw = 0.0
    for _ in range(2000):  # turn to face the south wall (-90 deg), then creep at it for 30 s
        t = robot.now()
        w = float(np.clip(3.0 * (-math.pi / 2 - yaw), -1.0, 1.0)) if t < 4.0 else 0.0
        v = 0.0 if t < 4.0 else 0.05
        pts = np.vstack([slam.scan_points_map(), slam.near_points_map()])
        v, w, _ = wd.filter(
            t,
            slam.last_scan_t if slam.last_scan is not None else 0.0,
            v,
            w,
            points_in_base(pts, slam.pose()) if len(pts) else None,
        )
        robot.command(v, w)
        for r in robot.spin():
            if isinstance(r, GroundTruthReading):
                yaw = r.yaw - world.start_pose[2]
            slam.feed(r)
        if robot.now() > 34.0:
            break
    if before_fix:
        assert robot.collisions >= 1
    else:
        assert wd.proximity_stops >= 1 and robot.collisions == 0
