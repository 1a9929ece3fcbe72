"""The simulated robot as a whole: collisions, readings, determinism."""

import json
from pathlib import Path

import numpy as np

from muqi_graph.hardware.interface import EventReading, ScanReading, TiltReading
from muqi_graph.io.bag import iter_messages
from muqi_graph.io.route import Waypoint
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import load_world

from .conftest import short_config


def test_driving_into_a_wall_is_a_logged_collision_that_stops_the_robot(tmp_path: Path) -> None:
    world = load_world("corridor")  # walls at y = +-1.0
    out = tmp_path / "crash"
    summary = run_mission(short_config(30.0), world, [Waypoint(0.0, 3.0)], out)
    assert summary.collisions >= 1 and summary.end_reason == "robot stopped"
    events = [json.loads(m.decode().data) for m in iter_messages(out, ["/muqi/events"])]
    hit = next(e for e in events if e["kind"] == "collision")
    assert 1.0 - hit["y"] < 0.18 + 0.03  # stopped at the footprint radius from the wall


def test_readings_come_in_receipt_order_with_the_expected_rates() -> None:
    cfg = short_config(2.0)
    robot = SimulatedRobot(cfg, load_world("box"))
    readings = []
    while robot.now() < 2.0 - 1e-9:
        readings.extend(robot.spin())
    scans = [r for r in readings if isinstance(r, ScanReading)]
    tilts = [r for r in readings if isinstance(r, TiltReading)]
    assert len(scans) == 20 and all(len(s.ranges) == 360 for s in scans)
    t_tilt = np.array([r.t for r in tilts])
    assert np.all(np.diff(t_tilt) > 0) and np.max(np.diff(t_tilt)) <= 0.02 + 1e-9
    assert not any(isinstance(r, EventReading) for r in readings)


def test_the_robot_sees_its_own_body_at_steep_tilts() -> None:
    cfg = short_config(12.0)
    robot = SimulatedRobot(cfg, load_world("box"))
    near = 0
    while robot.now() < 12.0 - 1e-9:
        for r in robot.spin():
            if isinstance(r, ScanReading):
                rr = r.ranges[np.isfinite(r.ranges)]
                near += int(np.sum(rr < 0.25))  # the deck is ~0.17-0.2 m below the lidar
    assert near > 100
