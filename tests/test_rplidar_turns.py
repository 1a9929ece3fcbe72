"""Turn assembly: device samples (clockwise degrees) -> REP-103 LaserScan turns on a fixed grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.drivers.rplidar.turns import TurnAssembler

N = 360
PERIOD = 0.1


def feed_turns(asm: TurnAssembler, turns: int, chunk: int = 40, dist=lambda a: 1000.0 + a):
    """Samples every 1 deg starting at t = 0 at device angle 0; delivered in chunks, each received
    right when its last sample is measured."""
    out = []
    angles = np.tile(np.arange(N, dtype=float), turns)
    t_meas = np.arange(angles.size) * PERIOD / N
    for k in range(0, angles.size, chunk):
        a = angles[k : k + chunk]
        out += asm.add(
            a,
            np.array([dist(x) for x in a]),
            np.full(a.size, 15.0),
            float(t_meas[k : k + chunk][-1]),
        )
    return out


def test_turns_on_grid_rep103() -> None:
    asm = TurnAssembler(N, 0.15, 6.0, PERIOD)
    scans = feed_turns(asm, 5)
    # the first turn is dropped (it may be partial); the last one is not finished yet
    assert len(scans) == 3
    s = scans[0]
    assert s.angle_min == 0.0 and s.angle_increment == pytest.approx(
        -2 * math.pi / N
    )  # clockwise device
    assert s.time_increment == pytest.approx(PERIOD / N)
    assert s.t == pytest.approx(
        1 * PERIOD, abs=1e-9
    )  # stamp: time of the first sample (device 0 deg)
    assert [sc.t for sc in scans] == pytest.approx([0.1, 0.2, 0.3], abs=1e-9)
    # beam j is device angle j deg, range 1 + j/1000 m; bearing = -j deg (counter-clockwise positive)
    np.testing.assert_allclose(s.ranges[:5], [1.0, 1.001, 1.002, 1.003, 1.004], rtol=1e-6)
    assert np.all(s.intensities == 15.0)


def test_no_return_and_limits() -> None:
    asm = TurnAssembler(N, 0.15, 6.0, PERIOD)
    # 0 mm = no return -> +inf, intensity 0; 100 mm below range_min -> -inf; 7 m beyond range_max -> +inf
    scans = feed_turns(asm, 3, dist=lambda a: {10.0: 0.0, 20.0: 100.0, 30.0: 7000.0}.get(a, 2000.0))
    s = scans[0]
    assert s.ranges[10] == np.inf and s.intensities[10] == 0
    assert s.ranges[20] == -np.inf
    assert s.ranges[30] == np.inf
    assert s.ranges[11] == pytest.approx(2.0)


def test_missing_samples_give_inf_and_period_is_measured() -> None:
    asm = TurnAssembler(N, 0.15, 6.0, 0.08)  # nominal period wrong by 20 %
    angles = np.arange(0, 360, 2.0)  # only every other bin filled
    out = []
    for turn in range(30):
        t = turn * PERIOD + angles / 360 * PERIOD
        for k in range(0, angles.size, 30):
            out += asm.add(
                angles[k : k + 30], np.full(30, 1500.0), np.full(30, 10.0), float(t[k : k + 30][-1])
            )
    last = out[-1]
    assert last.scan_time == pytest.approx(PERIOD, rel=0.02)  # smoothed toward the true 0.1 s
    assert np.isinf(last.ranges[1::2]).all() and np.isfinite(last.ranges[0::2]).all()
    assert asm.last_stats is not None and asm.last_stats.filled == 180


def test_backlog_of_turns_read_at_once_keeps_distinct_stamps() -> None:
    """The host stalls: turns measured over [0.3, 0.6) s and the first sample of the next arrive in
    one read at 0.65 s. Their stamps are the least upper bounds: one period apart, ending at
    0.65 - 0.1 s, not all the same late reception time."""
    asm = TurnAssembler(N, 0.15, 6.0, PERIOD)
    early = feed_turns(
        asm, 3
    )  # turns 0-2 measured and read in time up to 0.3 s (turn 2 in progress)
    assert [round(s.t, 9) for s in early] == [0.1]
    angles = np.concatenate([np.tile(np.arange(N, dtype=float), 3), [0.0]])
    out = asm.add(angles, np.full(angles.size, 1000.0), np.full(angles.size, 15.0), 0.65)
    t = np.array([s.t for s in out])
    # never later than each turn's own bound (0.2, then 0.65 - k * 0.1), never before the truth
    assert np.all(t <= np.array([0.2, 0.35, 0.45, 0.55]) + 1e-9)
    assert np.all(t >= np.array([0.2, 0.3, 0.4, 0.5]) - 1e-9)
    assert t[1] == pytest.approx(0.3)  # the earlier turns' envelope already pins this one down


def test_envelope_tightens_jittery_stamps() -> None:
    """Reads at random moments (the host's loop): every turn's stamp gets close to the truth."""
    rng = np.random.default_rng(4)
    asm = TurnAssembler(N, 0.15, 6.0, PERIOD)
    angles = np.tile(np.arange(N, dtype=float), 40)
    t_meas = np.arange(angles.size) * PERIOD / N
    out, k = [], 0
    while k < angles.size:
        n = int(rng.integers(20, 140))  # 5.6 to 39 ms worth of samples per read
        a = angles[k : k + n]
        delay = float(rng.uniform(0.0, 0.012))  # the read happens up to 12 ms after the last sample
        out += asm.add(
            a, np.full(a.size, 1000.0), np.full(a.size, 15.0), float(t_meas[k : k + n][-1]) + delay
        )
        k += n
    err = np.array([s.t - round(s.t / PERIOD) * PERIOD for s in out[10:]])
    # each turn's own bound alone is 2.3 ms late on average here (max 6.7 ms); the envelope of
    # the last turns brings that under a millisecond, at the price of stamps up to ~1 ms early
    assert np.mean(np.abs(err)) < 1e-3 and np.max(np.abs(err)) < 4e-3


def test_stalls_move_neither_stamps_nor_period() -> None:
    """A loaded host: reads come 0-1 ms after the samples, but now and then the host stalls for
    30-90 ms and reads the backlog at once. The stalled turns' own bounds are late; the stamps and
    the period (time_increment) come from the lower hull of the last turns and stay right."""
    rng = np.random.default_rng(7)
    period = 0.1004  # the motor is not exactly at the nominal 10 Hz
    asm = TurnAssembler(N, 0.15, 6.0, PERIOD)
    angles = np.tile(np.arange(N, dtype=float), 120)
    t_meas = np.arange(angles.size) * period / N
    out, k, next_stall = [], 0, 0.5
    while k < angles.size:
        n = 32
        t_read = float(t_meas[min(k + n, angles.size) - 1]) + float(rng.uniform(0.0, 0.001))
        if t_read > next_stall:  # the backlog of a stall arrives in one read
            t_read += float(rng.uniform(0.03, 0.09))
            n = int(np.searchsorted(t_meas, t_read)) - k
            next_stall = t_read + float(rng.uniform(0.4, 1.0))
        a = angles[k : k + n]
        out += asm.add(a, np.full(a.size, 1000.0), np.full(a.size, 15.0), t_read)
        k += n
    late = out[25:]  # after the window has filled
    err = np.array([s.t - round(s.t / period) * period for s in late])
    assert np.max(np.abs(err)) < 1.5e-3 and np.mean(np.abs(err)) < 0.5e-3
    inc = np.array([s.time_increment for s in late])
    assert np.max(np.abs(inc * N / period - 1.0)) < 0.01
