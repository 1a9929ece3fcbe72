"""Potential field (thesis eqs. 2.4-2.7), its step rule, speed limits, and the local-minimum escape."""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.frontend.nav.grid_plan import build_plan_grid
from muqi_graph.frontend.nav.navigator import Navigator
from muqi_graph.frontend.nav.potential_field import (
    Obstacles,
    attractive_gradient,
    attractive_potential,
    circle_points,
    descend,
    field_step,
    repulsive_gradient,
    repulsive_potential,
    speed_limit,
)
from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.frontend.settings import ControllerConfig
from muqi_graph.hardware.settings import RobotConfig


def _numeric_grad(f, q, h=1e-6):
    g = np.zeros(2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        g[k] = (f(q + e) - f(q - e)) / (2 * h)
    return g


def test_attractive_gradient_is_the_derivative_of_eq_2_4():
    goal = np.array([10.0, 4.0])
    q = np.array([2.0, 18.0])
    num = _numeric_grad(lambda p: attractive_potential(p[None], goal, 0.7)[0], q)
    assert np.allclose(attractive_gradient(q[None], goal, 0.7)[0], num, atol=1e-5)
    assert np.allclose(attractive_gradient(q[None], goal, 0.7)[0], 0.7 * (q - goal))


def test_repulsive_gradient_is_the_derivative_of_eq_2_6_inside_q_star_and_zero_outside():
    obs = Obstacles([np.array([[0.0, 0.0]]), np.array([[3.0, 0.0]])])
    q = np.array([0.6, 0.3])  # D = 0.67 < Q* from the first point only
    num = _numeric_grad(lambda p: repulsive_potential(p[None], obs, 2.0, 1.0)[0], q)
    ana = repulsive_gradient(q[None], obs, 2.0, 1.0)[0]
    assert np.allclose(ana, num, rtol=1e-5)
    # eq. 2.7 written out: eta (1/Q* - 1/D) / D^2 * (q - c) / D
    d = np.hypot(*q)
    assert np.allclose(ana, 2.0 * (1 / 1.0 - 1 / d) / d**2 * q / d)
    far = np.array([[1.5, 0.0]])  # 1.5 m from both: beyond Q*
    assert np.allclose(repulsive_gradient(far, obs, 2.0, 1.0), 0.0)
    assert repulsive_potential(far, obs, 2.0, 1.0)[0] == 0.0


def test_force_points_away_from_obstacle():
    obs = Obstacles([circle_points((0.0, 0.0), 0.5)])
    g = repulsive_gradient(np.array([[0.8, 0.0]]), obs, 1.0, 0.5)[0]
    assert g[0] < 0 and abs(g[1]) < 1e-6  # -grad points to +x, away from the obstacle


def test_speed_limit_from_thesis_speeds():
    cfg = NavConfig()
    assert speed_limit(5.0, cfg) == pytest.approx(0.3)
    assert speed_limit(0.1, cfg) == pytest.approx(0.05)
    mid = speed_limit(0.5 * (cfg.slow_far + cfg.slow_near), cfg)
    assert 0.05 < mid < 0.3


def test_field_step_is_one_step_long_and_ends_on_goal():
    cfg = NavConfig(step=0.3)
    s = field_step((0.0, 0.0), (5.0, 0.0), Obstacles([]), cfg)
    assert s.goal == pytest.approx((0.3, 0.0))
    s = field_step((4.9, 0.0), (5.0, 0.0), Obstacles([]), cfg)
    assert s.goal == pytest.approx((5.0, 0.0))


def test_descend_goes_around_an_obstacle_on_the_straight_line():
    cfg = NavConfig(zeta=1.0, eta=40.0, q_star=1.5, step=0.25)
    obs = Obstacles([circle_points((6.0, 11.1), 1.0)])  # slightly off the line (2,18)-(10,4)
    path = descend((2.0, 18.0), (10.0, 4.0), obs, cfg, max_steps=400)
    assert np.hypot(*(path[-1] - (10.0, 4.0))) <= 0.05
    assert np.min(np.hypot(path[:, 0] - 6.0, path[:, 1] - 11.1)) > 1.0  # never inside


def _trap_map():
    """A 6 x 6 m known-free room (5 cm cells) with a U-shaped trap opening toward -x, the goal behind it."""
    n = 120
    lo = np.full((n, n), -2.0, np.float32)
    lo[0, :] = lo[-1, :] = lo[:, 0] = lo[:, -1] = 3.0
    # U: bottom at x = 3.5 m, arms from x = 2.0 to 3.5 at y = 2.0 and y = 4.0
    lo[40:81, 70] = 3.0
    lo[40, 40:71] = 3.0
    lo[80, 40:71] = 3.0
    return lo


def test_navigator_escapes_a_local_minimum_with_astar():
    cfg = NavConfig(eta=0.05, q_star=0.45)
    ctrl, robot = ControllerConfig(), RobotConfig()
    lo = _trap_map()
    grid = build_plan_grid(lo, 0.0, 0.0, 0.05, 0.1, cfg.inflation)
    occ = np.argwhere(lo > 0)
    pts = np.column_stack([(occ[:, 1] + 0.5) * 0.05, (occ[:, 0] + 0.5) * 0.05])
    obs = Obstacles([pts])
    nav = Navigator(cfg, ctrl, robot)
    goal = (5.0, 3.0)
    nav.set_route([goal])
    # kinematic point robot driven by the navigator's commands
    x, y, th = 1.0, 3.0, 0.0
    dt, t = 0.02, 0.0
    min_clear = math.inf
    for k in range(int(120 / dt)):
        if k % 5 == 0:
            nav.update(t, (x, y, th), obs, grid)
        v, w = nav.command((x, y, th))
        th += w * dt
        x += v * math.cos(th) * dt
        y += v * math.sin(th) * dt
        t += dt
        min_clear = min(min_clear, float(obs.clearance(np.array([[x, y]]))[0]))
        if nav.done or nav.blocked:
            break
    assert nav.status.local_minima >= 1, "the U trap must be detected as a local minimum"
    assert nav.done, f"did not reach the goal: mode {nav.status.mode} at ({x:.2f}, {y:.2f})"
    assert math.hypot(x - goal[0], y - goal[1]) < cfg.waypoint_tolerance + 0.05
    assert min_clear > 0.18  # never closer than the robot's radius


def test_a_held_robot_is_no_local_minimum_but_its_driving_between_holds_counts():
    cfg = NavConfig()
    nav = Navigator(cfg, ControllerConfig(), RobotConfig())
    nav.set_route([(5.0, 0.0)])
    pose = (0.0, 0.0, 0.0)
    obs = Obstacles([np.zeros((0, 2))])
    dt = 0.1
    t = 0.0
    # standing still, held by something else (the terrain guard) the whole time: no local minimum
    for _ in range(int(3 * cfg.stall_window_s / dt)):
        nav.update(t, pose, obs, None)
        nav.hold(dt)
        t += dt
    assert nav.status.local_minima == 0 and nav.status.mode == "field"
    # held every other step: the unheld half adds up to a stall window without progress
    for k in range(int(3 * cfg.stall_window_s / dt)):
        nav.update(t, pose, obs, None)
        if k % 2:
            nav.hold(dt)
        t += dt
    assert nav.status.local_minima == 1  # and with no grid to plan on, the route is given up
    assert nav.blocked
