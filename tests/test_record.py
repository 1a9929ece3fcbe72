"""`muqi record` against the emulators' ptys: a short mission ends in a bag `muqi bag info` accepts;
the hardware robot stops on a bumper hit and on a lost base; the disk watchdog ends a mission."""

from __future__ import annotations

import json

import pytest

from cli.main import main
from muqi_graph.backend.bag_info import bag_info
from muqi_graph.config import load_config
from muqi_graph.drivers.robot import HardwareRobot
from muqi_graph.errors import ExitCode
from muqi_graph.io.bag import iter_messages
from muqi_graph.io.route import Waypoint
from muqi_graph.mission.emulate.faults import FaultPlan
from muqi_graph.mission.emulate.runner import EmulatorSet
from muqi_graph.mission.record import record_mission
from muqi_graph.sim.world import load_world

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def corridor():
    return load_world("corridor")


def events(bag) -> list[dict]:
    return [json.loads(m.decode().data) for m in iter_messages(bag, ["/muqi/events"])]


def test_muqi_record_against_emulators(corridor, tmp_path, capsys) -> None:
    emu = EmulatorSet(load_config(), corridor, tmp_path / "emu").start()
    bag = tmp_path / "mission"
    try:
        main(
            [
                "record",
                "--lidar",
                emu.lidar_path,
                "--base",
                emu.base_path,
                "--tilt",
                "mock",
                "--world",
                "corridor",
                "--duration",
                "4",
                "-o",
                str(bag),
                "--json",
            ]
        )  # returns on success
    finally:
        emu.stop()
    summary = json.loads(capsys.readouterr().out)
    assert summary["end_reason"] == "duration reached"
    assert summary["lidar"]["model"] == 0x28
    assert bag_info(bag).verdict == "READY for 3D processing"
    main(["bag", "info", str(bag)])
    out = capsys.readouterr().out
    assert "READY for 3D processing" in out
    counts = summary["messages"]
    # 4 s at 10 scans/s, 50 Hz odometry, tilt at least 50 Hz; with a margin for a loaded machine (the
    # recorder runs in real time: a starved thread logs fewer messages, not wrong ones)
    assert counts["/scan"] >= 30 and counts["/odom"] >= 120 and counts["/tilt"] >= 120
    # the robot drove: odometry moved forward along the corridor route (survey speed 0.1 m/s)
    odom = [m.decode() for m in iter_messages(bag, ["/odom"])]
    assert odom[-1].pose.pose.position.x > 0.2
    # scans are REP-103 turns of the clockwise A2: fixed length, negative increment
    scan = next(iter_messages(bag, ["/scan"])).decode()
    assert len(scan.ranges) == 360 and scan.angle_increment < 0 and scan.time_increment > 0
    kinds = [e["kind"] for e in events(bag)]
    assert kinds[0] == "mission_start" and kinds[-1] == "mission_end"


def test_bumper_hit_stops_the_mission(corridor, tmp_path) -> None:
    cfg = load_config()
    emu = EmulatorSet(cfg, corridor, tmp_path / "emu", FaultPlan(base_bumper_at=[1.5])).start()
    try:
        robot = HardwareRobot(cfg, emu.lidar_path, emu.base_path, "mock")
        s = record_mission(cfg, robot, [Waypoint(3.0, 0.0)], tmp_path / "bag", duration_s=5.0)
    finally:
        emu.stop()
    assert s.end_reason == "robot stopped"
    assert s.events.get("base_safety_stop") == 1 and s.events.get("robot_stopped") == 1
    ev = {e["kind"]: e for e in events(tmp_path / "bag")}
    assert ev["robot_stopped"]["reason"] == "safety stop: bumper"
    # the stop reaches the base within a few 20 ms frames of the bumped frame (sent at 1.5 s; a
    # command the loop sent before that frame arrived may still land just after 1.5 s; real time,
    # so the margin covers a loaded machine), and after it nothing but zero
    t_stop = ev["base_safety_stop"]["t"]
    after = [(t, sp) for t, sp, r in emu.base.commands if t >= 1.5]
    first_zero = next(i for i, (t, sp) in enumerate(after) if sp == 0)
    assert after[first_zero][0] < 1.5 + 0.1
    assert all(sp == 0 for t, sp in after[first_zero:])
    assert t_stop < 5.0


def test_lost_base_stops_the_robot(corridor, tmp_path) -> None:
    cfg = load_config(overrides={"drivers": {"base": {"reconnect_attempts": 1}}})
    emu = EmulatorSet(cfg, corridor, tmp_path / "emu", FaultPlan(base_disconnect_at=1.5)).start()
    try:
        robot = HardwareRobot(cfg, emu.lidar_path, emu.base_path, "mock")
        s = record_mission(cfg, robot, [Waypoint(3.0, 0.0)], tmp_path / "bag", duration_s=5.0)
    finally:
        emu.stop()
    assert s.end_reason == "robot stopped"
    ev = {e["kind"]: e for e in events(tmp_path / "bag")}
    assert (
        "base_disconnected" in ev and "reconnect attempts failed" in ev["robot_stopped"]["reason"]
    )


def test_disk_watchdog_ends_the_mission_cleanly(corridor, tmp_path, monkeypatch) -> None:
    import muqi_graph.mission.record as rec

    cfg = load_config()
    calls = {"n": 0}

    def fake_usage(path):  # plenty of space for 1 s, then almost none
        calls["n"] += 1
        free = 10**10 if calls["n"] < 3 else 10**6

        class U:
            pass

        u = U()
        u.free = free
        return u

    monkeypatch.setattr(rec.shutil, "disk_usage", fake_usage)
    emu = EmulatorSet(cfg, corridor, tmp_path / "emu").start()
    try:
        robot = HardwareRobot(cfg, emu.lidar_path, emu.base_path, "mock")
        s = record_mission(
            cfg, robot, [Waypoint(3.0, 0.0)], tmp_path / "bag", duration_s=8.0, min_free_mb=200
        )
    finally:
        emu.stop()
    assert s.end_reason == "free disk space below the limit"
    assert s.duration_s < 4.0
    kinds = [e["kind"] for e in events(tmp_path / "bag")]
    assert "disk_low" in kinds and kinds[-1] == "mission_end"


def test_record_without_devices_is_one_clear_error(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "record",
                "--lidar",
                str(tmp_path / "no-lidar"),
                "--base",
                str(tmp_path / "no-base"),
                "--tilt",
                "mock",
                "-o",
                str(tmp_path / "bag"),
            ]
        )
    assert ex.value.code == 5
    err = capsys.readouterr().err
    assert err.startswith("muqi: error: Kobuki") and "cannot open" in err and "Traceback" not in err
    assert not (tmp_path / "bag").exists() and not (tmp_path / "bag.partial").exists()


def test_sigterm_ends_the_recording_cleanly(corridor, tmp_path) -> None:
    """What `systemctl stop muqi-mission` does: SIGTERM to `muqi record` -> a whole bag."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    emu = EmulatorSet(load_config(), corridor, tmp_path / "emu").start()
    bag = tmp_path / "bag"
    try:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cli.main",
                "record",
                "--lidar",
                emu.lidar_path,
                "--base",
                emu.base_path,
                "--tilt",
                "mock",
                "--world",
                "corridor",
                "--duration",
                "60",
                "-o",
                str(bag),
                "--json",
            ],
            cwd=Path(__file__).resolve().parents[1],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 30
        while not (tmp_path / "bag.partial").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)
        os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        emu.stop()
    assert proc.returncode == 0, err
    assert json.loads(out)["end_reason"] == "interrupted"
    assert bag_info(bag).verdict == "READY for 3D processing"
    assert events(bag)[-1]["kind"] == "mission_end"


@pytest.mark.parametrize("spec", ["servo", "gpio:1,2,3", "gpio:1,2,3,99"])
def test_bad_tilt_spec_is_a_config_error(tmp_path, capsys, spec) -> None:
    with pytest.raises(SystemExit) as ex:
        main(["record", "--lidar", "x", "--base", "y", "--tilt", spec, "-o", str(tmp_path / "bag")])
    assert ex.value.code == ExitCode.CONFIG
    assert capsys.readouterr().err.startswith(f"muqi: error: --tilt {spec}:")
