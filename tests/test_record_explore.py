"""`muqi record --explore`: the simulator's explorer + PF SLAM + exploration recorder on the
hardware robot, against the emulators' ptys. A short budget checks the wiring (bag topics, map
files, events, the PF sees the lidar); the slow test explores the whole basement and processes
the bag offline against the emulator's ground truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli.main import main
from muqi_graph.backend.bag_info import bag_info
from muqi_graph.config import load_config
from muqi_graph.drivers.robot import HardwareRobot
from muqi_graph.errors import ExitCode
from muqi_graph.io.bag import iter_messages
from muqi_graph.mission.emulate.runner import EmulatorSet
from muqi_graph.mission.explore_robot import explore_mission
from muqi_graph.sim.world import load_world


def events(bag) -> list[dict]:
    return [json.loads(m.decode().data) for m in iter_messages(bag, ["/muqi/events"])]


@pytest.mark.timeout(90)
def test_record_explore_wiring_on_a_short_budget(tmp_path, capsys) -> None:
    world = load_world("basement")  # the box is too small for the inflated robot to plan in
    emu = EmulatorSet(load_config(), world, tmp_path / "emu").start()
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
                "--explore",
                "--time-budget",
                "6",
                "--duration",
                "12",
                "-o",
                str(bag),
                "--json",
            ]
        )
    finally:
        emu.stop()
    s = json.loads(capsys.readouterr().out)
    assert (
        s["duration_s"] <= 12 + 5
    )  # the limit, plus one loop iteration's lateness on a loaded machine
    assert s["pf_updates"] >= 5  # the PF got the lidar's turns and the tilt
    assert s["known_area_m2"] > 5.0  # and mapped the rooms around the robot
    assert bag_info(bag).verdict == "READY for 3D processing"
    counts = s["messages"]
    assert counts["/map"] >= 5 and counts["/pf/pose"] >= 5 and counts["/scan"] >= 80
    for path in s["map_files"]:
        assert (tmp_path / path.split("/")[-1]).stat().st_size > 0
    kinds = [e["kind"] for e in events(bag)]
    assert kinds[0] == "mission_start" and kinds[-1] == "mission_end"
    assert (
        "explore_goal" in kinds and "explore_end" in kinds
    )  # goals, then the budget sent the robot home
    start = events(bag)[0]
    assert start["mode"] == "explore" and start["robot"] == "hardware"
    # the emulated base moved under the explorer's commands
    assert any(sp != 0 for _t, sp, _r in emu.base.commands)


@pytest.mark.parametrize(
    "args, word",
    [(["--strategy", "random"], "--explore"), (["--explore", "--world", "basement"], "--explore")],
)
def test_explore_options_are_checked(tmp_path, capsys, args, word) -> None:
    with pytest.raises(SystemExit) as ex:
        main(
            [
                "record",
                "--lidar",
                "x",
                "--base",
                "y",
                "--tilt",
                "mock",
                *args,
                "-o",
                str(tmp_path / "bag"),
            ]
        )
    assert ex.value.code == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert err.startswith("muqi: error:") and word in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_whole_basement_exploration_through_the_emulators(tmp_path) -> None:
    """The acceptance run: the explorer explores `basement` over the ptys, comes home, and its bag
    processed offline (`muqi process --no-recon`) is accurate against the emulator's truth."""
    from muqi_graph.eval.trajectory import ate

    cfg = load_config()
    world = load_world("basement")
    emu = EmulatorSet(cfg, world, tmp_path / "emu").start()
    try:
        emu.core.couple_mount()
        robot = HardwareRobot(
            cfg, emu.lidar_path, emu.base_path, "mock", mount_listener=emu.core.mount_step
        )
        s = explore_mission(cfg, robot, tmp_path / "bag")
    finally:
        emu.stop()
    assert s.returned_home, s.end_reason
    assert emu.core.collisions == 0
    assert s.known_area_m2 > 20.0
    x0, y0, _ = world.start_pose
    last = emu.core.truth[-1]
    assert math.hypot(last.x - x0, last.y - y0) < 0.2
    main(["process", str(tmp_path / "bag"), "-o", str(tmp_path / "run"), "--no-recon"])
    tum = np.loadtxt(tmp_path / "run" / "trajectory_tum.txt")
    offset = emu.t0_monotonic - robot.mission_start_monotonic
    tr_t = np.array([g.t for g in emu.core.truth]) + offset
    t = tum[:, 0] - cfg.recorder.start_time_ns / 1e9
    keep = (t >= tr_t[0]) & (t <= tr_t[-1])
    ref = np.stack(
        [np.interp(t[keep], tr_t, [getattr(g, k) for g in emu.core.truth]) for k in "xyz"], axis=1
    )
    assert ate(tum[keep, 1:4], ref, "se3").rmse < 0.03
