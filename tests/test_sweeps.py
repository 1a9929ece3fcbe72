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


# -- coarse tilt sources: reversals, interpolation, lag, zero and sign -------------------------
def _stepper(t: np.ndarray) -> np.ndarray:
    from muqi_graph.hardware.nodding import NoddingTilt
    from muqi_graph.hardware.settings import TiltConfig

    return NoddingTilt(TiltConfig(), 0.5).angle_at(t)


def _coarse_reading(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The stepper's tilt as a hobby servo would report it: whole degrees about a level 90, at
    6 Hz with jittered stamps and 1.5 deg of noise (rad)."""
    rng = np.random.default_rng(seed)
    t6 = np.sort(np.arange(0.0, 60.0, 1 / 6) + rng.uniform(0.0, 0.02, 360))
    deg = np.round(np.degrees(_stepper(t6)) + 90.0 + rng.normal(0.0, 1.5, len(t6)))
    return t6, np.deg2rad(deg)


def test_reversals_of_a_coarse_noisy_tilt_match_the_clean_stream() -> None:
    t = np.arange(0.0, 60.0, 0.02)
    clean = tilt_reversals(t, _stepper(t))
    t6, coarse = _coarse_reading()
    rev = tilt_reversals(t6, coarse)
    assert len(clean) == 7 and len(rev) == len(clean)
    assert np.all(np.abs(rev - clean) <= 1 / 6 + 0.02)  # within one sample of the 6 Hz stream
    # the test has teeth: the raw differences change sign many times more than the tilt turns
    d = np.diff(coarse)
    s = np.sign(d[d != 0])
    assert np.sum(s[1:] != s[:-1]) > 3 * len(clean)


def test_the_sweep_split_of_a_coarse_tilt_matches_the_clean_one() -> None:
    scan_t = np.arange(0.0, 60.0, 0.1)
    t = np.arange(0.0, 60.0, 0.02)
    mode, clean = split_scans(scan_t, 0.1, t, _stepper(t), SweepConfig())
    t6, coarse = _coarse_reading(1)
    mode6, groups = split_scans(scan_t, 0.1, t6, coarse, SweepConfig())
    assert mode == mode6 == "nodding" and len(groups) == len(clean) == 8
    assert all(abs(a[0] - b[0]) <= 2 for a, b in zip(groups, clean))  # 1/6 s: < 2 scans


def test_auto_interpolation_holds_a_stepper_and_interpolates_a_servo() -> None:
    from muqi_graph.backend.beams import resolve_interpolation

    assert resolve_interpolation(np.arange(0.0, 10.0, 0.02), "auto") == "hold"  # 50 Hz
    assert resolve_interpolation(np.arange(0.0, 10.0, 1 / 6), "auto") == "linear"  # 6 Hz
    assert resolve_interpolation(np.arange(0.0, 10.0, 1 / 6), "hold") == "hold"
    assert resolve_interpolation(None, "auto") == "hold"


def _synthetic_mission(tilt_t: np.ndarray, reading: np.ndarray):  # noqa: ANN202
    """50 scans of 90 beams at 2 m while the base drives along x at 0.2 m/s and turns."""
    from muqi_graph.backend.ingest import MissionData, ScanArrays

    k, n = 50, 90
    scans = ScanArrays(
        t=np.arange(k) * 0.1,
        ranges=np.full((k, n), 2.0, dtype=np.float32),
        angle_min=-np.pi,
        angle_increment=2 * np.pi / n,
        time_increment=0.1 / n,
        range_min=0.1,
        range_max=6.0,
        frame_id="laser",
    )
    tt = np.array([-1.0, 10.0])
    yaw = 0.05 * tt
    quat = np.stack([np.zeros(2), np.zeros(2), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    odom = PoseStream(tt, np.stack([0.2 * tt, np.zeros(2), np.zeros(2)], axis=1), quat, "odom")
    return MissionData("synthetic", 0, scans, tilt_t, reading, odom, None)


@pytest.mark.parametrize(
    ("interpolation", "lag", "zero_deg", "sign"),
    [("linear", 0.04, 90.0, 1), ("linear", -0.03, 90.0, -1), ("hold", 0.04, 12.0, -1)],
)
def test_beams_placed_with_lag_zero_and_sign_match_the_true_geometry(
    interpolation: str, lag: float, zero_deg: float, sign: int
) -> None:
    """A reading that lags the true tilt by ``lag``, reads ``zero_deg`` at level and runs the other
    way for ``sign`` -1, corrected by the sweep settings, places every beam where the true angle
    puts it. Linear: a servo read at 6 Hz on a ramp (linear is exact there); hold: a stepper whose
    every step is published ``lag`` late."""
    from muqi_graph.backend.sweeps import pose_at
    from muqi_graph.geometry import invert

    if interpolation == "linear":

        def phi(t: np.ndarray) -> np.ndarray:
            return -1.0 + 0.3 * t

        tau = np.arange(-1.0, 7.0, 1 / 6)
        tilt_t, true = tau + lag, phi(tau)
    else:
        step_t = np.arange(-1.0, 7.0, 0.05) + 0.0123  # no beam at a step's time

        def phi(t: np.ndarray) -> np.ndarray:
            return -1.0 + np.deg2rad(1.0) * np.floor((t + 1.0 - 0.0123) / 0.05 + 1e-9)

        tilt_t, true = step_t + lag, phi(step_t)
    m = _synthetic_mission(tilt_t, np.deg2rad(zero_deg) + sign * true)
    T = np.eye(4)
    T[:3, 3] = (0.05, 0.0, 0.25)
    cfg = SweepConfig(
        mode="fixed",
        min_points=1,
        tilt_interpolation=interpolation,
        tilt_lag_s=lag,
        tilt_zero_deg=zero_deg,
        tilt_sign=sign,
    )
    sweeps, _ = assemble_sweeps(m, T, 0.04, cfg)
    assert len(sweeps) == 5
    for s in sweeps:
        a, b = s.scans
        k, i = np.divmod(np.arange((b - a) * 90), 90)
        t = m.scans.t[a + k] + i * m.scans.time_increment
        bearing = m.scans.angle_min + i * m.scans.angle_increment
        ph = phi(t)
        c, sn = np.cos(ph), np.sin(ph)
        lx, ly = 2.0 * np.cos(bearing), 2.0 * np.sin(bearing)
        # R_y(phi) @ T_z(d) @ (lx, ly, 0), then the motor offset
        pb = np.stack([c * lx + sn * 0.04, ly, -sn * lx + c * 0.04], axis=1) + T[:3, 3]
        R, p = interpolate_poses(m.odom, t)
        p_odom = np.einsum("pij,pj->pi", R, pb) + p
        T_ref = invert(pose_at(m.odom, s.t_ref))
        truth = p_odom @ T_ref[:3, :3].T + T_ref[:3, 3]
        assert np.allclose(s.points, truth, atol=1e-9)


def test_default_settings_place_our_bags_as_before(corridor_bag) -> None:
    """Defaults: the recorded stream itself, held (bit for bit what the sweeps were before the tilt
    corrections)."""
    from muqi_graph.backend.beams import place_beams, resolve_interpolation, true_tilt
    from muqi_graph.geometry import invert

    bag, _ = corridor_bag
    m = read_mission(bag)
    tt, phi = true_tilt(m.tilt_t, m.tilt)
    assert tt is m.tilt_t and phi is m.tilt
    assert resolve_interpolation(m.tilt_t, SweepConfig().tilt_interpolation) == "hold"
    T = m.static_tf[("base_link", "tilt_motor")]
    d = m.static_tf[("tilt_link", "laser")][2, 3]
    sweeps, _ = assemble_sweeps(m, T, d, SweepConfig(min_points=1))
    s = sweeps[1]
    b = place_beams(m.scans, m.odom, m.tilt_t, m.tilt, T, d, np.arange(*s.scans), "hold")
    T_inv = invert(s.T_odom_ref)
    assert np.array_equal(s.points, b.points @ T_inv[:3, :3].T + T_inv[:3, 3])


def test_the_source_places_each_sweep_once_within_its_byte_bound(corridor_bag) -> None:
    """Read twice over, in order and back: each sweep is placed once while they all fit in the
    byte bound, and again (identically) after :func:`release_points`; with room for one sweep only,
    every other read places again, and the cache never holds more than its bound (but always the
    sweep just read)."""
    from muqi_graph.backend.sweeps import release_points

    bag, _ = corridor_bag
    m = read_mission(bag)
    T_bm = m.static_tf[("base_link", "tilt_motor")]
    d = float(m.static_tf[("tilt_link", "laser")][2, 3])
    sweeps, _ = assemble_sweeps(m, T_bm, d, SweepConfig(min_points=1))
    n = len(sweeps)
    assert n >= 2
    source = sweeps[0]._source
    assert source is not None
    first = [s.points for s in sweeps]
    for s in reversed(sweeps):
        s.points  # noqa: B018 - read again
    assert source.placed == n and len(source._cache) == n
    sizes = [sum(a.nbytes for a in source._cache[s.scans]) for s in sweeps]
    assert source._cached_bytes == sum(sizes) == sum(56 * len(a) for a in first)
    release_points(sweeps)
    assert len(source._cache) == 0 and source._cached_bytes == 0
    assert all(np.array_equal(a, s.points) for a, s in zip(first, sweeps))  # placed again
    assert source.placed == 2 * n

    tight, _ = assemble_sweeps(m, T_bm, d, SweepConfig(min_points=1))
    small = tight[0]._source
    assert small is not None
    small.cache_bytes = float(max(sizes))  # the largest sweep fits, no two do
    for s in tight + tight:
        assert len(s.points) and len(small._cache) == 1
        assert small._cached_bytes <= small.cache_bytes
    assert small.placed == 2 * n
    assert all(np.array_equal(a, s.points) for a, s in zip(first, tight))
    small.cache_bytes = 0.0  # smaller than any sweep: the one just read is still kept
    assert len(tight[0].points) and len(small._cache) == 1
