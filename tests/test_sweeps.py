import numpy as np
import pytest

from muqi_graph.backend.beams import interpolate_poses
from muqi_graph.backend.ingest import PoseStream, read_mission
from muqi_graph.backend.settings import SweepConfig
from muqi_graph.backend.sweeps import assemble_sweeps, split_scans, tilt_reversals


def test_reversals_of_the_nodding_pattern() -> None:
    t = np.arange(0, 40, 0.05)
    from muqi_graph.hardware.nodding import NoddingTilt
    from muqi_graph.hardware.settings import TiltConfig

    tilt = NoddingTilt(TiltConfig(), 0.5).angle_at(t)
    rev = tilt_reversals(t, tilt)
    # after homing: -88 reached at 0.5 + 87 * 0.05 s, then every 176 steps (8.8 s)
    assert np.allclose(np.diff(rev), 8.8, atol=0.051)
    assert np.allclose(np.degrees(tilt[np.searchsorted(t, rev)]), [-88, 88, -88, 88][: len(rev)])


def test_half_nod_sweeps_and_relative_times(corridor_bag) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag)
    T = m.static_tf[("base_link", "tilt_motor")]
    sweeps, rep = assemble_sweeps(
        m, T, m.static_tf[("tilt_link", "laser")][2, 3], SweepConfig(min_points=1)
    )
    assert rep.mode == "nodding" and len(sweeps) >= 2
    for s in sweeps:
        assert s.points.shape == s.origins.shape and s.times.shape == (len(s.points),)
        assert (
            s.times.min() >= s.t_start - s.t_ref - 1e-9
            and s.times.max() <= s.t_end - s.t_ref + 1e-9
        )
    # consecutive sweeps share no scans and cover them all
    assert sweeps[0].scans[0] == 0 and all(
        a.scans[1] == b.scans[0] for a, b in zip(sweeps, sweeps[1:])
    )


def test_fixed_duration_without_tilt() -> None:
    scan_t = np.arange(0, 10, 0.1)
    mode, groups = split_scans(
        scan_t, 0.1, np.zeros(0), np.zeros(0), SweepConfig(fixed_duration_s=1.0)
    )
    assert mode == "fixed" and len(groups) == 10 and all(b - a == 10 for a, b in groups)


def test_slerp_matches_scipy() -> None:
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(0)
    t = np.arange(10.0)
    q = Rotation.random(10, random_state=1).as_quat()
    stream = PoseStream(t, rng.normal(size=(10, 3)), q, "x")
    tt = rng.uniform(0, 9, 500)
    R, p = interpolate_poses(stream, tt)
    assert np.allclose(R, Slerp(t, Rotation.from_quat(q))(tt).as_matrix(), atol=1e-12)
    assert np.allclose(p[:, 0], np.interp(tt, t, stream.xyz[:, 0]))


@pytest.mark.parametrize("deskew", ["per_beam", "none"])
def test_deskew_modes_give_the_same_sweep_layout(corridor_bag, deskew: str) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag)
    T = m.static_tf[("base_link", "tilt_motor")]
    sweeps, _ = assemble_sweeps(m, T, 0.04, SweepConfig(deskew=deskew, min_points=1))
    ref, _ = assemble_sweeps(m, T, 0.04, SweepConfig(min_points=1))
    assert [s.scans for s in sweeps] == [s.scans for s in ref]
