"""Bounded memory of the back end: sweeps placed on demand, beams placed in blocks, ingest in
numpy blocks -- each must give exactly what placing / reading everything at once gives."""

from __future__ import annotations

import numpy as np

from muqi_graph.backend import beams as beams_mod
from muqi_graph.backend import ingest as ingest_mod
from muqi_graph.backend.beams import place_beams
from muqi_graph.backend.ingest import read_mission
from muqi_graph.backend.settings import SweepConfig
from muqi_graph.backend.sweeps import Sweep, assemble_sweeps, pose_at
from muqi_graph.geometry import invert


def _extrinsics(m):  # noqa: ANN001, ANN202
    return m.static_tf[("base_link", "tilt_motor")], float(
        m.static_tf[("tilt_link", "laser")][2, 3]
    )


def test_lazy_sweeps_equal_placing_every_beam_at_once(corridor_bag) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag)
    T_bm, d = _extrinsics(m)
    sweeps, report = assemble_sweeps(m, T_bm, d, SweepConfig(min_points=1), cache_size=1)
    assert len(sweeps) >= 2 and report.sweeps == len(sweeps)
    # the pre-soak way: every valid beam of the mission placed in one call, then sliced per sweep
    everything = place_beams(m.scans, m.odom, m.tilt_t, m.tilt, T_bm, d)
    first = np.searchsorted(everything.scan_index, np.arange(len(m.scans.t) + 1))
    for s in sweeps:
        lo, hi = first[s.scans[0]], first[s.scans[1]]
        T_inv = invert(pose_at(m.odom, s.t_ref))
        assert np.allclose(
            s.points, everything.points[lo:hi] @ T_inv[:3, :3].T + T_inv[:3, 3], atol=1e-12
        )
        assert np.allclose(
            s.origins, everything.origins[lo:hi] @ T_inv[:3, :3].T + T_inv[:3, 3], atol=1e-12
        )
        assert np.array_equal(s.times, everything.t[lo:hi] - s.t_ref)
    source = sweeps[0]._source
    assert source is not None and len(source._cache) == 1  # the cache is bounded ...
    again = sweeps[0].points  # ... and placing a sweep again gives the same arrays, bit for bit
    assert source.placed > len(sweeps) and np.array_equal(again, sweeps[0].points)
    assert not again.flags.writeable  # shared by the cache: read-only


def test_skipped_sweeps_are_counted_without_placing_beams(corridor_bag) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag)
    T_bm, d = _extrinsics(m)
    all_sweeps, _ = assemble_sweeps(m, T_bm, d, SweepConfig(min_points=1))
    sizes = sorted(len(s.points) for s in all_sweeps)
    cut = sizes[len(sizes) // 2]
    kept, report = assemble_sweeps(m, T_bm, d, SweepConfig(min_points=cut))
    assert len(kept) == sum(n >= cut for n in sizes) and len(report.skipped) == sum(
        n < cut for n in sizes
    )
    assert all(len(s.points) >= cut for s in kept)


def test_assigning_points_detaches_a_lazy_sweep(corridor_bag) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag)
    T_bm, d = _extrinsics(m)
    s = assemble_sweeps(m, T_bm, d, SweepConfig(min_points=1))[0][0]
    n = len(s.points)
    s.points = s.points[:5]
    assert len(s.points) == 5 and len(s.origins) == n and s._source is None
    moved = s.replace(T_odom_ref=np.eye(4))
    assert (
        isinstance(moved, Sweep)
        and len(moved.points) == 5
        and np.array_equal(moved.T_odom_ref, np.eye(4))
    )


def test_beams_placed_in_blocks_equal_one_block(corridor_bag, monkeypatch) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag)
    T_bm, d = _extrinsics(m)
    one = place_beams(m.scans, m.odom, m.tilt_t, m.tilt, T_bm, d)
    monkeypatch.setattr(beams_mod, "PLACE_BLOCK_BEAMS", 997)
    blocks = place_beams(m.scans, m.odom, m.tilt_t, m.tilt, T_bm, d)
    assert len(one.points) > 10 * 997
    assert np.allclose(one.points, blocks.points, atol=1e-12) and np.allclose(
        one.origins, blocks.origins, atol=1e-12
    )
    assert np.array_equal(one.t, blocks.t) and np.array_equal(one.scan_index, blocks.scan_index)


def test_ingest_in_small_blocks_reads_the_same_mission(corridor_bag, monkeypatch) -> None:
    bag, _ = corridor_bag
    ref = read_mission(bag)
    monkeypatch.setattr(ingest_mod._Rows, "BLOCK", 7)
    m = read_mission(bag)
    assert np.array_equal(ref.scans.t, m.scans.t) and np.array_equal(
        ref.scans.ranges, m.scans.ranges
    )
    assert ref.scans.ranges.dtype == m.scans.ranges.dtype == np.float32
    assert np.array_equal(ref.tilt_t, m.tilt_t) and np.array_equal(ref.tilt, m.tilt)
    for a, b in ((ref.odom, m.odom), (ref.ground_truth, m.ground_truth)):
        assert (
            np.array_equal(a.t, b.t)
            and np.array_equal(a.xyz, b.xyz)
            and np.array_equal(a.quat, b.quat)
        )
