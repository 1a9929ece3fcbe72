"""Online loop closure of the PF (frontend/pf/loop_closure.py) on synthetic worlds with known answers."""

from __future__ import annotations

import math

import numpy as np

from muqi_graph.config import MuqiConfig
from muqi_graph.frontend.pf.loop_closure import LoopCloser, match_query
from muqi_graph.frontend.pf.online import OnlineParticleFilter, ScanStore
from muqi_graph.frontend.pf.synthetic import make_run, raycast, wall_segments
from muqi_graph.geometry import compose_planar as compose
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.geometry import transform_planar as transform

ANGLES = np.linspace(-math.pi, math.pi, 721, endpoint=False)


def _scan_points(pose: np.ndarray, segs: np.ndarray, max_range: float = 12.0) -> np.ndarray:
    """Endpoints (M, 2) in the base frame of a 360-degree scan from ``pose`` (noise-free)."""
    r = raycast(pose, ANGLES, segs, max_range)
    ok = r < max_range
    return np.column_stack([r[ok] * np.cos(ANGLES[ok]), r[ok] * np.sin(ANGLES[ok])])


def test_match_query_recovers_a_known_offset_in_a_room():
    segs = wall_segments()
    old = [np.array([2.0, 1.5, 0.0]), np.array([4.0, 1.5, 0.0]), np.array([2.0, 3.5, 1.5])]
    sub = np.vstack([transform(p, _scan_points(p, segs)) for p in old])
    true = np.array([2.5, 2.0, 0.3])
    query = _scan_points(true, segs)
    guess = compose(true, np.array([0.6, -0.4, math.radians(4.0)]))
    m = match_query(sub, query, guess, radius=3.0, angle=math.radians(8.0), ambiguity_distance=1.0)
    err = relative(true, m.pose)
    assert math.hypot(err[0], err[1]) < 0.03
    assert abs(math.degrees(err[2])) < 0.3
    assert m.score > 0.8
    assert m.ambiguity < 0.85


def test_match_query_in_a_straight_corridor_is_ambiguous_along_its_axis():
    # two parallel walls 4 m apart, 40 m long: a scan fixes the across position and the heading,
    # not the position along the axis
    segs = np.array([[0.0, -2.0, 40.0, -2.0], [40.0, 2.0, 0.0, 2.0]])
    old = [np.array([x, 0.0, 0.0]) for x in (8.0, 12.0, 16.0)]
    sub = np.vstack([transform(p, _scan_points(p, segs)) for p in old])
    true = np.array([12.0, 0.3, 0.05])
    m = match_query(
        sub,
        _scan_points(true, segs),
        compose(true, np.array([0.5, 0.2, 0.03])),
        radius=3.0,
        angle=math.radians(8.0),
        ambiguity_distance=1.0,
    )
    assert m.ambiguity > MuqiConfig().nav.loop_max_ambiguity


def _loop_fixture(error_deg: float):
    """The synthetic room's loop around the block (about 30 m of path): scans from the true poses,
    and a path whose poses after the far corner are rotated by ``error_deg`` about it (an
    accumulated heading error the filter did not see)."""
    run = make_run(seed=0, step=0.3)
    truth = run.truth
    segs = wall_segments()
    cfg = MuqiConfig()
    store = ScanStore()
    for k, p in enumerate(truth):
        store.append(float(k), p, _scan_points(p, segs))
    pf_cfg = cfg.pf.model_copy(update={"particles": 4})
    pf = OnlineParticleFilter(pf_cfg, store)
    k0 = int(np.argmin(np.hypot(truth[:, 0] - 10.0, truth[:, 1] - 6.5)))
    pivot = np.array([truth[k0, 0], truth[k0, 1], 0.0])
    rot = np.array([0.0, 0.0, math.radians(error_deg)])
    est = np.array(
        [
            p if k <= k0 else compose(compose(pivot, rot), relative(pivot, p))
            for k, p in enumerate(truth)
        ]
    )
    return cfg, store, pf, truth, est


def _drive(cfg, store, pf, est, closer: LoopCloser):
    events = []
    parents = np.full(pf.P, -1, np.int64)
    for k, p in enumerate(est):
        if pf.last_update is not None and events:
            # after a closure the filter carries on from its corrected pose: the path's next steps
            # are the same relative motions
            p = compose(pf.poses[0], relative(est[k - 1], est[k]))
        pf.poses = np.tile(p, (pf.P, 1))
        pf._add_nodes(k, pf.poses, parents)
        parents = pf.node.copy()
        pf.last_update = k
        ev = closer.after_update(pf, store)
        if ev is not None:
            events.append(ev)
            parents = pf.node.copy()
    return events


def test_loop_closer_corrects_a_rotated_path_on_return():
    cfg, store, pf, truth, est = _loop_fixture(3.0)
    closer = LoopCloser(cfg.nav)
    events = _drive(cfg, store, pf, est, closer)
    assert events, closer.summary()
    first = events[0]
    assert abs(math.degrees(first.correction[2]) + 3.0) < 0.5  # undoes the rotation
    # the final pose after the closure(s) is back near the truth (it was about 0.5 m off)
    final_err = math.hypot(pf.poses[0, 0] - truth[-1, 0], pf.poses[0, 1] - truth[-1, 1])
    before = math.hypot(est[-1, 0] - truth[-1, 0], est[-1, 1] - truth[-1, 1])
    assert before > 0.3
    assert final_err < 0.06
    # every particle restarted from that pose with the rebuilt map (shared tiles)
    assert np.allclose(pf.poses, pf.poses[0])
    assert pf.maps.tiles_in_use > 0 and pf.maps.unique_tiles() == pf.maps.tiles_in_use


def test_loop_closer_leaves_a_consistent_path_alone():
    cfg, store, pf, truth, est = _loop_fixture(0.0)
    closer = LoopCloser(cfg.nav)
    events = _drive(cfg, store, pf, est, closer)
    assert not events
    assert closer.checks > 0 and closer.consistent > 0


def test_loop_closer_is_deterministic():
    out = []
    for _ in range(2):
        cfg, store, pf, truth, est = _loop_fixture(3.0)
        closer = LoopCloser(cfg.nav)
        _drive(cfg, store, pf, est, closer)
        out.append(pf.poses[0].copy())
    assert np.array_equal(out[0], out[1])
