"""The thesis' polar controller experiment (Fig. 4.1): from the origin to (3 m, 3 m, 90 deg)."""

import math

import numpy as np

from muqi_graph.config import MuqiConfig, noise_free
from muqi_graph.frontend.polar import RouteFollower, polar_command
from muqi_graph.io.route import Waypoint
from muqi_graph.sim.kinematics import DiffDriveBase


def run_fig41(config: MuqiConfig) -> tuple[float, float, float]:
    """Simulated seconds to settle, final position error (m) and heading error (deg)."""
    cfg = noise_free(config)
    base = DiffDriveBase(cfg.robot, cfg.odometry, np.random.default_rng(0), (0.0, 0.0, 0.0))
    follower = RouteFollower([Waypoint(3.0, 3.0, math.pi / 2)], cfg.controller, cfg.robot)
    dt = 1.0 / cfg.sim.control_rate_hz
    t = 0.0
    while not follower.done and t < 60.0:
        base.step(*follower.command(base.odom), dt)
        t += dt
    err = math.hypot(base.x - 3.0, base.y - 3.0)
    return t, err, abs(math.degrees(base.yaw - math.pi / 2))


def test_fig_4_1_settles_within_thesis_bounds() -> None:
    # the thesis drove at 0.3 m/s (our survey default is slower)
    t, err, heading = run_fig41(MuqiConfig.model_validate({"controller": {"cruise_speed": 0.3}}))
    assert t < 20.0 and err < 0.02 and heading < 2.0


def test_polar_law_signs() -> None:
    cfg = MuqiConfig()
    # goal straight ahead: drive forward, no turn
    v, w = polar_command((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), cfg.controller, cfg.robot)
    assert v > 0 and abs(w) < 1e-12
    # goal to the left: turn left (positive w)
    v, w = polar_command((0.0, 0.0, 0.0), (1.0, 1.0, math.pi / 4), cfg.controller, cfg.robot)
    assert w > 0
    # goal behind: turn in place first (v scaled by max(cos alpha, 0))
    v, w = polar_command((0.0, 0.0, 0.0), (-1.0, 0.01, math.pi), cfg.controller, cfg.robot)
    assert v == 0.0 and w != 0.0
    # speed never exceeds the cruise limit
    v, _ = polar_command((0.0, 0.0, 0.0), (100.0, 0.0, 0.0), cfg.controller, cfg.robot)
    assert v == cfg.controller.cruise_speed
