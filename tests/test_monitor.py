"""Online fault handling (frontend/monitor.py): the robot stops while the lidar is silent or the
nodding mount is stalled, says so in the bag, and goes on when the sensor is back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from muqi_graph.backend.ingest import read_mission
from muqi_graph.frontend.monitor import LIDAR_SILENT, TILT_STALLED, MissionMonitor
from muqi_graph.hardware.interface import ScanReading, TiltReading
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.world import load_world

from .conftest import short_config


def _scan(t: float) -> ScanReading:
    return ScanReading(
        t, np.ones(4, np.float32), np.zeros(4, np.float32), 0.0, 1.0, 1e-4, 0.1, 0.15, 6.0
    )


def test_monitor_stops_on_silence_and_stall_and_resumes() -> None:
    mon = MissionMonitor(scan_timeout_s=0.5, tilt_timeout_s=0.5)
    assert mon.filter(10.0, 0.3, 0.1)[:2] == (0.3, 0.1)  # nothing heard yet: no judgement
    mon.observe(_scan(0.0))
    mon.observe(TiltReading(0.0, 0.0, 0.0))
    mon.observe(TiltReading(0.05, -0.0175, 0.0))
    assert mon.filter(0.4, 0.3, 0.1) == (0.3, 0.1, [])
    v, w, tr = mon.filter(0.56, 0.3, 0.1)  # 0.56 s after the last scan (and 0.51 s without a step)
    assert (v, w) == (0.0, 0.0) and [(x.kind, x.reason) for x in tr] == [
        ("safety_stop", LIDAR_SILENT)
    ]
    assert mon.filter(0.6, 0.3, 0.1)[2] == []  # one episode, not one per control step
    mon.observe(_scan(0.6))
    v, w, tr = mon.filter(0.62, 0.3, 0.1)  # scans back, but the mount still has not stepped
    assert (v, w) == (0.0, 0.0)
    assert [(x.kind, x.reason) for x in tr] == [
        ("safety_resume", LIDAR_SILENT),
        ("safety_stop", TILT_STALLED),
    ]
    mon.observe(TiltReading(0.64, -0.035, 0.0))
    v, w, tr = mon.filter(0.66, 0.3, 0.1)
    assert (v, w) == (0.3, 0.1) and [(x.kind, x.reason) for x in tr] == [
        ("safety_resume", TILT_STALLED)
    ]
    assert mon.stops == {LIDAR_SILENT: 1, TILT_STALLED: 1}
    level = MissionMonitor(scan_timeout_s=0.5, tilt_timeout_s=None)  # a level lidar never "stalls"
    level.observe(_scan(0.0))
    level.observe(TiltReading(0.0, 0.0, 0.0))
    level.observe(TiltReading(0.05, 0.01, 0.0))
    assert level.filter(0.3, 0.2, 0.0)[:2] == (0.2, 0.0) and level.fault(5.0) == LIDAR_SILENT


def test_simulated_robot_stands_still_while_a_sensor_fails(tmp_path: Path) -> None:
    world = load_world("corridor")
    faults = {"lidar_silent": [[4.0, 2.0]], "tilt_stuck": [[9.0, 2.0]]}
    summary = run_mission(short_config(14.0, faults=faults), world, None, tmp_path / "f")
    run_mission(
        short_config(14.0, controller={"stop_on_sensor_fault": False}, faults=faults),
        world,
        None,
        tmp_path / "blind",
    )
    assert summary.safety_stops == {LIDAR_SILENT: 1, TILT_STALLED: 1}
    f, blind = read_mission(tmp_path / "f"), read_mission(tmp_path / "blind")

    def travelled(m, t0: float, t1: float) -> float:  # noqa: ANN001
        sel = (m.ground_truth.t >= t0) & (m.ground_truth.t <= t1)
        return float(np.linalg.norm(np.diff(m.ground_truth.xyz[sel, :2], axis=0), axis=1).sum())

    # the last scan before the silent window starts at ~3.9 s: stopped from ~4.4 s until scans return ~6.1 s
    assert travelled(f, 4.8, 5.9) < 0.005 and travelled(blind, 4.8, 5.9) > 0.3
    assert (
        travelled(f, 9.8, 10.9) < 0.005 and travelled(blind, 9.8, 10.9) > 0.3
    )  # tilt stalled 9-11 s (braking to 9.8 s)
    assert (
        travelled(f, 6.5, 8.5) > 0.3 and travelled(f, 11.5, 13.5) > 0.3
    )  # and it went on each time
    safety = [e for e in f.events if e["kind"].startswith("safety_")]
    ev = [(e["kind"], e.get("reason")) for e in safety]
    assert ev == [
        ("safety_stop", LIDAR_SILENT),
        ("safety_resume", LIDAR_SILENT),
        ("safety_stop", TILT_STALLED),
        ("safety_resume", TILT_STALLED),
    ]
    times = [e["t"] for e in safety]
    assert times[0] == pytest.approx(4.4, abs=0.1) and times[2] == pytest.approx(9.5, abs=0.1)


def test_missed_tilt_steps_are_corrected_at_the_next_pass_of_the_home_switch(
    tmp_path: Path,
) -> None:
    from muqi_graph.hardware.nodding import NoddingTilt
    from muqi_graph.hardware.settings import TiltConfig
    from muqi_graph.sim.faults import FaultyTilt
    from muqi_graph.sim.settings import FaultsConfig

    healthy = NoddingTilt(TiltConfig(), 0.5)
    slip = FaultyTilt(
        healthy, FaultsConfig(tilt_slip=[(1.0, 2.0, 0.5)])
    )  # 1 s of missed steps = 20 steps
    assert slip.rereference(0.2) == 0  # a healthy count is left alone
    # the true mount is back at 0 deg at its step 176 (0 -> -88 -> 0), taken at 0.5 + 175 * 0.05 s on
    # its own clock, which the missed steps set back by 1 s
    t_home = 0.5 + 175 * 0.05 + 1.0
    assert abs(float(slip.angle_at(t_home + 0.01))) < 1e-9
    before = slip.state_at(t_home - 0.5)[0]
    assert before - float(slip.angle_at(t_home - 0.5)) == pytest.approx(
        np.deg2rad(20.0)
    )  # published leads by 20 steps
    assert slip.rereference(t_home + 0.01) == 20
    late = np.arange(t_home + 0.01, t_home + 20.0, 0.05) + 0.001
    pub = np.array([slip.state_at(x)[0] for x in late])
    assert (
        np.max(np.abs(pub - slip.angle_at(late))) <= np.deg2rad(1.0) + 1e-9
    )  # within one step of the truth
    assert np.mean(np.abs(pub - slip.angle_at(late)) < 1e-9) > 0.5

    world = load_world("corridor")
    cfg = short_config(22.0, faults={"tilt_slip": [[2.0, 3.0, 0.5]]})
    summary = run_mission(cfg, world, None, tmp_path / "slip")
    assert summary.recoveries == {"tilt_rereferenced": 1}
    m = read_mission(tmp_path / "slip")
    (ev,) = [e for e in m.events if e["kind"] == "tilt_rereferenced"]
    assert ev["steps"] == 30  # 3 s at 20 steps/s, half missed
    # after the re-reference the recorded tilt is the true one again (within a step)
    truth = FaultyTilt(
        NoddingTilt(cfg.tilt, cfg.tilt.homing_s + 0.5 * cfg.lidar.time_increment), cfg.faults
    )
    sel = m.tilt_t > ev["t"] + 0.01
    assert (
        np.max(np.abs(m.tilt[sel] - truth.angle_at(m.tilt_t[sel] + 1e-6))) <= np.deg2rad(1.0) + 1e-6
    )
    sel = (m.tilt_t > 6.0) & (m.tilt_t < ev["t"] - 0.1)
    assert np.median(np.abs(m.tilt[sel] - truth.angle_at(m.tilt_t[sel] + 1e-6))) > np.deg2rad(
        25.0
    )  # ~30 steps off before (less at the turn)


def test_exploration_stands_still_while_the_nodding_mount_is_stalled(tmp_path: Path) -> None:
    from muqi_graph.mission.explore_sim import run_exploration

    world = load_world("corridor")
    cfg = short_config(
        20.0,
        faults={"tilt_stuck": [[6.0, 2.0]]},
        nav={"time_budget_s": 12.0, "return_allowance_s": 8.0},
    )
    summary, _, _ = run_exploration(cfg, world, tmp_path / "x")
    assert summary.sensor_stops == {TILT_STALLED: 1} and summary.collisions == 0
    m = read_mission(tmp_path / "x")
    ev = [(e["kind"], e.get("reason"), e["t"]) for e in m.events if e["kind"].startswith("safety_")]
    assert [(k, r) for k, r, _ in ev] == [
        ("safety_stop", TILT_STALLED),
        ("safety_resume", TILT_STALLED),
    ]
    t_stop, t_go = ev[0][2], ev[1][2]
    assert (
        6.0 < t_stop < 7.0 and 8.0 <= t_go < 8.5
    )  # stalled 6-8 s: stopped 0.5 s after the last step
    sel = (m.ground_truth.t >= t_stop + 0.5) & (m.ground_truth.t <= t_go)
    assert float(np.linalg.norm(np.diff(m.ground_truth.xyz[sel, :2], axis=0), axis=1).sum()) < 0.005
