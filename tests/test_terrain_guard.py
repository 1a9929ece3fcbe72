"""The terrain guard (frontend/nav/terrain_guard.py): no driving onto unseen floor on uneven ground.

The grid is fed as in tests/test_traversability.py: rays cast with the nodding mount's geometry
in a mesh world, from standing poses.
"""

from __future__ import annotations

import math

import numpy as np

from muqi_graph.frontend.nav.terrain_guard import TerrainGuard
from muqi_graph.frontend.nav.traversability import TraversabilityGrid

from .test_traversability import _observe, _quad, _ramp_world, _room, _world


def _guard() -> TerrainGuard:
    return TerrainGuard(half_width=0.177, near=0.30, ahead=0.3, radius=2.0, level_slope_deg=2.0,
                        min_inliers=0.8, max_wait_s=17.6)  # fmt: skip


def _grid(world, poses) -> TraversabilityGrid:
    grid = TraversabilityGrid(0.10)
    _observe(grid, world, poses)
    return grid


def _tilted_room(deg: float):
    """A closed 12 x 12 m room whose floor rises at ``deg`` along +x through the origin."""
    t = math.tan(math.radians(deg))
    floor = _quad((-6.0, -6.0, -6.0 * t), (6.0, -6.0, 6.0 * t), (6.0, 6.0, 6.0 * t),
                  (-6.0, 6.0, -6.0 * t))  # fmt: skip
    return _world(_room(6.0, height=4.0, floor=False) + [floor])


def test_level_floor_never_holds_even_toward_unseen_floor():
    grid = _grid(_world(_room()), [(0.0, 0.0, 0.0)])
    guard = _guard()
    assert not guard.uneven(grid, 0.0, 0.0)
    # toward a corner of the room the grid has not seen (only one standing pose): still driven
    for yaw in np.linspace(-math.pi, math.pi, 16, endpoint=False):
        assert guard.filter(0.0, 0.3, 0.2, (0.0, 0.0, float(yaw)), grid) == (0.3, 0.2, False)
    assert guard.holds == 0


def test_a_slope_holds_forward_motion_toward_unseen_floor_only():
    grid = _grid(_tilted_room(6.0), [(0.0, 0.0, 0.0)])
    guard = _guard()
    assert guard.uneven(grid, 0.5, 0.0)
    # the floor just ahead was seen from the origin: drive on
    assert guard.filter(1.0, 0.3, 0.0, (0.5, 0.0, 0.0), grid) == (0.3, 0.0, False)
    # 3.6 m out the corridor reaches past the grid's 4 m range: hold forward motion, keep turning
    assert guard.unseen_ahead(grid, (3.6, 0.0, 0.0))
    assert guard.filter(1.0, 0.3, 0.5, (3.6, 0.0, 0.0), grid) == (0.0, 0.5, True)
    assert guard.filter(1.0, 0.3, 0.5, (3.6, 0.0, 0.0), grid) == (0.0, 0.5, True)
    assert guard.holds == 1  # one episode, however many control steps
    assert guard.waiting(1.0 + 17.6)  # within one nod cycle (max_wait_s) it is a wait ...
    assert not guard.waiting(1.0 + 17.7)  # ... after it, a dead end
    # backing off is never cut; on the way back, facing the seen floor, it drives again
    assert guard.filter(1.0, -0.1, 0.0, (3.6, 0.0, 0.0), grid) == (-0.1, 0.0, False)
    assert guard.filter(1.0, 0.3, 0.0, (1.0, 0.0, math.pi), grid) == (0.3, 0.0, False)


def test_an_8_deg_ramp_ahead_makes_the_ground_uneven():
    grid = _grid(_ramp_world(8.0), [(0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2)])
    assert _guard().uneven(grid, 0.5, 0.0)


def test_nothing_known_is_not_uneven():
    assert not _guard().uneven(TraversabilityGrid(0.10), 0.0, 0.0)
