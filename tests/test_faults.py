"""Sensor and robot faults injected by the simulator (muqi_graph/sim/faults.py): each shows in
the bag as designed, and the offline side completes on them, marks the degraded segments it can
see in metrics.json and accepts no false loop closure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.backend.ingest import read_mission
from muqi_graph.errors import ConfigError
from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.hardware.settings import TiltConfig
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.faults import FaultyTilt
from muqi_graph.sim.settings import FaultsConfig
from muqi_graph.sim.world import load_world

from .conftest import short_config


def test_fault_windows_are_validated() -> None:
    with pytest.raises(ConfigError, match="field faults.lidar_silent"):
        short_config(faults={"lidar_silent": [[5.0, -1.0]]})
    with pytest.raises(ConfigError, match="field faults.wheel_slip"):
        short_config(faults={"wheel_slip": [[5.0, 1.0, 1.5, 0.0]]})
    assert not FaultsConfig().any and FaultsConfig(kidnap=[(1.0, 0.1, 0.0, 0.0)]).any


def test_stuck_and_slipping_tilt_clocks() -> None:
    tilt = NoddingTilt(TiltConfig(), 0.5)
    t = np.linspace(0.0, 30.0, 3001)
    stuck = FaultyTilt(tilt, FaultsConfig(tilt_stuck=[(10.0, 3.0)]))
    held = stuck.angle_at(t[(t > 10.05) & (t < 13.0)])
    assert np.all(held == held[0])  # no step while stuck
    assert np.allclose(
        stuck.angle_at(t[t >= 13.0]), tilt.angle_at(t[t >= 13.0] - 3.0)
    )  # resumes where it stopped
    assert (
        len(stuck.step_times_between(10.5, 12.5)) == 0
        and len(stuck.step_times_between(13.5, 14.5)) == 20
    )
    slip = FaultyTilt(tilt, FaultsConfig(tilt_slip=[(10.0, 4.0, 0.5)]))
    late = t[t >= 14.0]
    assert np.allclose(
        slip.angle_at(late), tilt.angle_at(late - 2.0)
    )  # half the steps of 4 s missed
    assert [slip.state_at(x) for x in late[:50]] == [
        tilt.state_at(x) for x in late[:50]
    ]  # driver unaware


def test_each_fault_shows_in_the_bag(tmp_path: Path) -> None:
    world = load_world("corridor")
    faults = {
        "lidar_silent": [[5.0, 2.0]],
        "tilt_stuck": [[10.0, 3.0]],
        "wheel_slip": [[3.0, 2.0, 0.5, 0.5]],
        "kidnap": [[15.0, 0.3, 0.1, 5.0]],
    }
    run_mission(short_config(18.0, faults=faults), world, None, tmp_path / "f")
    run_mission(short_config(18.0), world, None, tmp_path / "ok")
    f, ok = read_mission(tmp_path / "f"), read_mission(tmp_path / "ok")
    gaps = np.diff(f.scans.t)
    assert gaps.max() == pytest.approx(2.1, abs=0.01) and 4.8 < f.scans.t[np.argmax(gaps)] < 5.0
    assert len(ok.scans.t) - len(f.scans.t) == 20
    hold = f.tilt[(f.tilt_t > 10.05) & (f.tilt_t < 13.0)]
    assert (
        np.all(hold == hold[0])
        and len(np.unique(ok.tilt[(ok.tilt_t > 10.05) & (ok.tilt_t < 13.0)])) > 50
    )
    gt_len = lambda m: np.linalg.norm(np.diff(m.ground_truth.xyz[:, :2], axis=0), axis=1)  # noqa: E731
    steps = gt_len(f)
    k = int(np.argmax(steps))
    assert (
        steps[k] == pytest.approx(np.hypot(0.3, 0.1), abs=0.02)
        and 14.9 < f.ground_truth.t[k] < 15.1
    )
    assert (
        np.sum(gt_len(f)[f.ground_truth.t[1:] < 5.0])
        < np.sum(gt_len(ok)[ok.ground_truth.t[1:] < 5.0]) - 0.2
    )


def test_process_marks_degraded_segments_and_accepts_no_false_loop(tmp_path: Path) -> None:
    from cli.main import main

    faults = {
        "lidar_silent": [[12.0, 2.0]],
        "tilt_stuck": [[21.0, 3.0]],
        "kidnap": [[33.0, 0.4, 0.2, 8.0]],
        "tilt_slip": [[4.0, 2.0, 0.5]],
        "wheel_slip": [[36.0, 1.0, 0.3, 0.3]],
    }
    cfg = tmp_path / "faults.yaml"
    # the driver's re-referencing at the home switch would end the tilt slip at the next pass and
    # shift every later sweep; this test is about what the offline side marks of each fault as
    # injected (with re-referencing the kidnap of this scenario goes unmarked: KISS-ICP follows the
    # wheels through it, see the README's faults section)
    cfg.write_text(
        json.dumps(
            {"sim": {"duration_s": 55.0}, "faults": faults, "tilt": {"rereference_at_home": False}}
        )
    )
    bag, run = tmp_path / "bag", tmp_path / "run"
    main(
        ["--config", str(cfg), "simulate", "--world", "corridor", "-o", str(bag)]
    )  # raises SystemExit on error
    main(["--config", str(cfg), "process", str(bag), "-o", str(run), "--no-recon"])
    metrics = json.loads((run / "metrics.json").read_text())
    segs = metrics["health"]["segments"]

    def found(kind: str, t0: float, t1: float) -> bool:
        return any(s["kind"] == kind and s["t0"] <= t1 and t0 <= s["t1"] for s in segs)

    assert (
        found("scan_gap", 12.0, 14.0)
        and found("tilt_stall", 21.0, 24.0)
        and found("odometry_disagreement", 33.0, 33.0)
    ), segs
    assert all(s["t0"] <= 14.0 and 12.0 <= s["t1"] for s in segs if s["kind"] == "scan_gap")
    assert metrics["accuracy"]["loops_false"] == 0


def test_health_detectors_on_known_series() -> None:
    from muqi_graph.backend.health import odometry_disagreement, scan_gaps, tilt_stalls
    from muqi_graph.geometry import planar_pose

    t = np.r_[np.arange(0.0, 5.0, 0.1), np.arange(7.0, 9.0, 0.1)]
    (gap,) = scan_gaps(t)
    assert (gap.kind, gap.t0, gap.t1) == ("scan_gap", pytest.approx(4.9), pytest.approx(7.0))
    assert scan_gaps(np.arange(0.0, 9.0, 0.1)) == []
    tt = np.arange(0.0, 10.0, 0.05)
    angle = np.round(np.sin(tt), 2)
    angle[(tt >= 4.0) & (tt < 6.5)] = angle[np.searchsorted(tt, 4.0)]
    stalls = tilt_stalls(tt, angle)
    assert (
        len(stalls) == 1
        and stalls[0].t0 == pytest.approx(4.0, abs=0.06)
        and stalls[0].t1 == pytest.approx(6.5, abs=0.06)
    )
    assert tilt_stalls(tt, np.zeros_like(tt)) == []  # a level lidar does not stall
    wheel = [planar_pose(k * 2.0, 0.0, 0.0) for k in range(4)]
    kiss = [planar_pose(k * 2.0, 0.0, 0.0) for k in range(2)] + [
        planar_pose(3.5, 0.0, 0.0),
        planar_pose(5.5, 0.0, 0.0),
    ]
    (d,) = odometry_disagreement(np.array([0.0, 9.0, 18.0, 27.0]), wheel, kiss, [True] * 4)
    assert (d.t0, d.t1) == (9.0, 18.0) and "0.50 m" in d.detail
    assert (
        odometry_disagreement(
            np.array([0.0, 9.0, 18.0, 27.0]), wheel, kiss, [True, True, False, True]
        )
        == []
    )


def test_graph_loosens_the_odometry_source_that_a_disagreement_blames() -> None:
    from types import SimpleNamespace

    from muqi_graph.backend.health import distrusted_odometry, tilt_rereferences
    from muqi_graph.geometry import planar_pose

    wheel = [planar_pose(k * 2.0, 0.0, 0.0) for k in range(4)]  # the wheels say 2 m per sweep
    kiss = [planar_pose(k * 2.0, 0.0, 0.0) for k in range(2)] + [
        planar_pose(3.5, 0.0, 0.0),
        planar_pose(5.5, 0.0, 0.0),
    ]
    sweeps = [SimpleNamespace(t_ref=t) for t in (4.5, 13.5, 22.5, 31.5)]
    tt = np.arange(0.0, 36.0, 0.05)
    nodding = SimpleNamespace(tilt_t=tt, tilt=np.round(np.sin(tt), 2), events=[])
    room = [np.eye(6) / 3.0] * 3  # every direction well constrained (a room)
    drift = [
        np.diag([0.01, 1 / 3, 1 / 3, 1 / 3, 1 / 3, 1 / 3])
    ] * 3  # x unconstrained (a drift along x)
    # KISS-ICP saw 1.5 m where the wheels counted 2 m (pair 1): in a room the wheels slipped
    assert distrusted_odometry(nodding, sweeps, wheel, kiss, [True] * 4, room) == ({1}, set())
    # along a featureless drift the registration cannot tell: nothing beyond its own loosening
    assert distrusted_odometry(nodding, sweeps, wheel, kiss, [True] * 4, drift) == (set(), set())
    # a tilt fault in the pair's time: its sweeps are distorted, KISS-ICP is the one to doubt
    stalled = np.round(np.sin(tt), 2)
    stalled[(tt >= 15.0) & (tt < 18.0)] = stalled[np.searchsorted(tt, 15.0)]
    jammed = SimpleNamespace(tilt_t=tt, tilt=stalled, events=[])
    assert distrusted_odometry(jammed, sweeps, wheel, kiss, [True] * 4, room) == (set(), {1})
    # a re-reference event reaches back to the previous pass of 0 deg
    zero_pass = SimpleNamespace(
        tilt_t=tt,
        tilt=np.round(np.sin(tt), 2),
        events=[{"kind": "tilt_rereferenced", "t": 20.0, "steps": 12}],
    )
    (seg,) = tilt_rereferences(zero_pass)
    assert (
        seg.t0 == pytest.approx(6 * np.pi, abs=0.06) and seg.t1 == 20.0 and "12 steps" in seg.detail
    )
    assert distrusted_odometry(zero_pass, sweeps, wheel, kiss, [True] * 4, room) == (set(), {1})


def test_disagreement_counts_only_well_constrained_directions() -> None:
    """A 12 cm disagreement over 0.9 m (a wheel-slip burst at the survey speed) is marked in a
    room, not along a featureless drift's axis (KISS-ICP's own slide there); 1.5 cm (the
    fault-free basement's largest) is not marked."""
    from muqi_graph.backend.health import disagreeing_pairs, odometry_disagreement
    from muqi_graph.geometry import planar_pose

    kiss = [planar_pose(0.0, 0.0, 0.0), planar_pose(0.9, 0.0, 0.0)]
    slipped = [
        planar_pose(0.0, 0.0, 0.0),
        planar_pose(1.02, 0.0, 0.0),
    ]  # the wheels counted 12 cm more
    sideways = [planar_pose(0.0, 0.0, 0.0), planar_pose(0.9, 0.12, 0.0)]
    fine = [planar_pose(0.0, 0.0, 0.0), planar_pose(0.915, 0.0, 0.0)]
    room = [np.eye(6) / 3.0]
    drift = [np.diag([0.01, 1 / 3, 1 / 3, 1 / 3, 1 / 3, 1 / 3])]  # x unconstrained
    used = [True, True]
    assert [k for k, *_ in disagreeing_pairs(slipped, kiss, used, room)] == [0]
    assert disagreeing_pairs(slipped, kiss, used, drift) == []
    assert [k for k, *_ in disagreeing_pairs(sideways, kiss, used, drift)] == [
        0
    ]  # across the drift: known
    assert disagreeing_pairs(fine, kiss, used, room) == []
    assert [k for k, *_ in disagreeing_pairs(slipped, kiss, used)] == [
        0
    ]  # without normal matrices: the full difference
    (seg,) = odometry_disagreement(np.array([4.4, 13.2]), slipped, kiss, used, room)
    assert seg.kind == "odometry_disagreement" and "0.12 m" in seg.detail


def test_loops_touching_a_degraded_sweep_are_refused() -> None:
    """The sweeps of a disagreeing pair or under a tilt fault are in doubt; a loop touching one
    is refused with the reason, the others are judged as before."""
    from types import SimpleNamespace

    from muqi_graph.backend import loops
    from muqi_graph.backend.health import Segment, doubtful_sweeps
    from muqi_graph.backend.settings import LoopConfig

    sweeps = [
        SimpleNamespace(t_start=9.0 * k, t_end=9.0 * k + 8.8, t_ref=9.0 * k + 4.4) for k in range(6)
    ]
    segs = [
        Segment("odometry_disagreement", 13.4, 22.4, "wheels and KISS-ICP differ"),  # pair (1, 2)
        Segment("scan_gap", 40.0, 42.0, "no scan"),  # sparse, not distorted
        Segment("tilt_stall", 46.0, 47.0, "held"),
    ]  # sweep 5
    assert doubtful_sweeps(sweeps, segs) == {1, 2, 5}
    res = loops.LoopResult(
        loops.LoopCandidate(0, 2, "proximity", np.eye(4)),
        True,
        "ok",
        np.eye(4),
        np.eye(6),
        0.9,
        0.02,
        0.9,
        {"inliers": 1000.0},
        np.eye(6) / 3.0,
        np.eye(4),
    )
    poses = [np.eye(4)] * 6
    (judged,) = loops.judge_loops([res], poses, LoopConfig(min_travel=0.1), doubtful={1, 2, 5})
    assert not judged.accepted and "sweep 2 is in a degraded segment" in judged.reason
    (judged,) = loops.judge_loops([res], poses, LoopConfig(min_travel=0.1), doubtful={4})
    assert judged.accepted, judged.reason
