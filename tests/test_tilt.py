import numpy as np

from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.hardware.settings import TiltConfig


def test_pattern_home_min_max_min() -> None:
    tilt = NoddingTilt(TiltConfig(speed_deg_s=20.0), first_step_s=0.5)
    t = np.arange(0.0, 40.0, 0.001)
    deg = np.rad2deg(tilt.angle_at(t))
    assert deg[t < 0.5].max() == 0.0 and deg[t < 0.5].min() == 0.0  # homed at 0
    assert deg.min() == -88.0 and deg.max() == 88.0
    steps = np.diff(deg)
    assert np.allclose(np.abs(steps[np.abs(steps) > 1e-9]), 1.0)  # whole 1-degree steps
    # first reaches -88, then +88, then -88 again
    i_min = np.argmax(deg == -88.0)
    i_max = np.argmax(deg == 88.0)
    assert i_min < i_max and np.any(deg[i_max:] == -88.0)
    # one step every step/speed seconds: 176 steps per half nod = 8.8 s
    assert abs(t[i_max] - t[i_min] - 176 * 0.05) < 0.002


def test_staircase_holds_between_steps() -> None:
    tilt = NoddingTilt(TiltConfig(), first_step_s=0.1)
    times = tilt.step_times_between(0.0, 1.0)
    assert np.allclose(np.diff(times), 0.05)
    before = tilt.angle_at(times - 1e-4)
    after = tilt.angle_at(times + 1e-4)
    assert np.allclose(np.abs(after - before), np.deg2rad(1.0))
    mid = tilt.angle_at(times[:-1] + 0.025)
    assert np.allclose(mid, after[:-1])


def test_scalar_path_matches_vector_path() -> None:
    tilt = NoddingTilt(TiltConfig(speed_deg_s=33.0), first_step_s=0.3)
    for t in np.linspace(0, 30, 777):
        a, _ = tilt.state_at(float(t))
        assert a == float(tilt.angle_at(t))


def test_disabled_mount_stays_level() -> None:
    tilt = NoddingTilt(TiltConfig(enabled=False))
    assert (
        np.all(tilt.angle_at(np.linspace(0, 50, 100)) == 0)
        and len(tilt.step_times_between(0, 50)) == 0
    )
