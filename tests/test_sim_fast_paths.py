"""The simulator's shortcuts give bit for bit what the direct computations give: the beam table
(rays and body distances per whole tilt step), the scalar stepper schedule, and the scans they
make."""

from __future__ import annotations

import numpy as np
import pytest

from muqi_graph.config import MuqiConfig
from muqi_graph.hardware.interface import ScanReading, TiltReading
from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.hardware.settings import TiltConfig
from muqi_graph.sim.lidar import BeamTable, body_hit_distance, laser_rays_in_base
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import load_world

BEARINGS = -np.pi + (2.0 * np.pi / 360) * np.arange(360)


def test_the_beam_table_holds_exactly_the_direct_rays_and_body_distances() -> None:
    tilt = TiltConfig()
    table = BeamTable(BEARINGS, tilt, 0.177, 0.12)
    rng = np.random.default_rng(1)
    nod = NoddingTilt(tilt)
    for _ in range(20):
        tilts = nod.angle_at(rng.uniform(0.0, 40.0) + 0.0003 * np.arange(360))
        got = table.lookup(tilts)
        assert got is not None
        o, d = laser_rays_in_base(BEARINGS, tilts, tilt)
        body = body_hit_distance(o, d, 0.177, 0.12)
        for a, b in zip(got, (o, d, body), strict=True):
            assert np.array_equal(a.view(np.int64), b.view(np.int64))
    steep = table.lookup(
        np.full(360, -88 * table.step)
    )  # at -88 deg some beams point down at the deck
    assert steep is not None and np.isfinite(steep[2]).sum() > 10


@pytest.mark.parametrize(
    "tilts",
    [
        np.full(360, 0.5 * np.deg2rad(1.0)),  # half a step
        np.full(360, -0.0),  # the sign of a zero matters to the sine
        np.full(360, np.deg2rad(120.0)),  # beyond the table
        np.zeros(359),  # another number of beams
        np.full(360, np.nan),
    ],
)
def test_the_beam_table_refuses_tilts_off_its_steps(tilts: np.ndarray) -> None:
    assert BeamTable(BEARINGS, TiltConfig(), 0.177, 0.12).lookup(tilts) is None


def test_the_scalar_step_schedule_is_the_mounts_own() -> None:
    robot = SimulatedRobot(MuqiConfig(), load_world("box"))
    assert type(robot.tilt) is NoddingTilt
    dt = robot.dt
    for k in range(0, 3000, 7):
        t0, t1 = k * dt, (k + 1) * dt
        want = robot.tilt.step_times_between(t0, t1).tolist()
        assert robot._step_times(t0, t1) == want
    wide = robot._step_times(0.0, 30.0)
    assert wide == robot.tilt.step_times_between(0.0, 30.0).tolist() and len(wide) > 500


def test_scans_through_the_table_are_the_directly_computed_ones() -> None:
    world = load_world("box")

    def run(table: bool) -> tuple[list[np.ndarray], list[tuple[float, float, float]]]:
        robot = SimulatedRobot(MuqiConfig(), world)
        lookup = robot._beams.lookup

        def counted(tilts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
            out = lookup(tilts) if table else None
            hits.append(out is not None)
            return out

        robot._beams.lookup = counted  # type: ignore[method-assign]
        scans, tilts = [], []
        for k in range(400):
            robot.command(0.15, 0.4 * np.sin(0.03 * k))
            for r in robot.spin():
                if isinstance(r, ScanReading):
                    scans.append(r.ranges)
                elif isinstance(r, TiltReading):
                    tilts.append((r.t, r.position, r.velocity))
        return scans, tilts

    hits: list[bool] = []
    s_table, t_table = run(True)
    assert len(hits) == 80 and all(hits)  # every scan of a healthy mount came from the table
    s_direct, t_direct = run(False)
    assert len(s_table) == 80 and t_table == t_direct
    assert all(np.array_equal(a, b) for a, b in zip(s_table, s_direct, strict=True))
