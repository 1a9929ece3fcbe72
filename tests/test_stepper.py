"""Stepper and home switch through gpiozero's mock pins: homing, the simulator's nodding pattern,
the step-rate limit, JointState readings from the step count."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gpiozero.pins.mock import MockFactory, MockPin

from muqi_graph.drivers.settings import StepperDriverConfig
from muqi_graph.drivers.stepper import StepperTilt
from muqi_graph.errors import ConfigError, DeviceError
from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.hardware.settings import TiltConfig

S = StepperDriverConfig()


class Mechanism:
    """The mount: counts STEP rising edges with the DIR level; closes the switch at or below 0."""

    def __init__(self, factory: MockFactory, start_steps: int, switch_works: bool = True) -> None:
        self.factory = factory
        self.pos = start_steps
        self.switch_works = switch_works
        mech = self

        class StepPin(MockPin):
            def _change_state(self, value):  # noqa: ANN001 - MockPin's signature
                changed = super()._change_state(value)
                if changed and value:
                    mech.on_step()
                return changed

        factory.pin(S.step_pin, pin_class=StepPin)
        self.update_switch()

    def on_step(self) -> None:
        self.pos += 1 if self.factory.pin(S.dir_pin).state else -1
        self.update_switch()

    def update_switch(self) -> None:
        home = self.factory.pin(S.home_pin)
        if self.switch_works and self.pos <= 0:
            home.drive_low()  # switch to ground, pull-up: closed = low = pressed
        else:
            home.drive_high()


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def make(tilt: TiltConfig, start_steps: int = 7, switch_works: bool = True):
    factory = MockFactory()
    mech = Mechanism(factory, start_steps, switch_works)
    clock = Clock()
    st = StepperTilt(tilt, S, pin_factory=factory, clock=clock, sleep=lambda s: None)
    mech.update_switch()
    return st, mech, clock, factory


def test_homing_from_above_and_from_on_the_switch() -> None:
    st, mech, _c, factory = make(TiltConfig(), start_steps=7)
    assert st.home(direction=-1) == 7
    assert mech.pos == 0 and st.count == 0 and st.angle == 0.0
    assert factory.pin(S.enable_pin).state is False  # ENABLE active low: driver enabled
    st.close()
    # already on the switch (2 steps past it): back off until it opens, then approach again
    st2, mech2, _c2, _f2 = make(TiltConfig(), start_steps=-2)
    assert st2.home(direction=-1) == 3 + 1
    assert mech2.pos == 0


def test_homing_gives_up_with_a_clear_error() -> None:
    st, _m, _c, _f = make(TiltConfig(), start_steps=5, switch_works=False)
    with pytest.raises(DeviceError, match="home switch .*not reached after 400 steps"):
        st.home()


def test_nodding_follows_the_simulator_pattern() -> None:
    tilt = TiltConfig(min_deg=-5.0, max_deg=5.0, step_deg=1.0, speed_deg_s=20.0)  # 20 steps/s
    st, mech, clock, _f = make(tilt, start_steps=3)
    st.home()
    st.start(first_step_s=0.5)
    ref = NoddingTilt(tilt, 0.5)
    angles, times = [], []
    for k in range(0, 200):  # 4 s in 20 ms control periods
        clock.t = k * 0.02
        for r in st.update():
            angles.append(r.position)
            times.append(r.t)
        assert mech.pos == st.count  # the mechanism moved exactly as counted
        assert st.angle == pytest.approx(float(ref.angle_at(clock.t)), abs=1e-12)
    # published from the step count; every step and a 50 Hz heartbeat
    assert np.all(np.diff(times) >= 0)
    assert max(angles) == pytest.approx(math.radians(5)) and min(angles) == pytest.approx(
        math.radians(-5)
    )


def test_step_rate_limit_holds_late_steps() -> None:
    tilt = TiltConfig(min_deg=-80.0, max_deg=80.0, speed_deg_s=20.0)
    st, mech, clock, _f = make(tilt, start_steps=0)
    st.home()
    st.start(first_step_s=0.0)
    ref = NoddingTilt(tilt, 0.0)
    clock.t = 1.0  # 21 steps due at once (the loop was blocked for a second)
    st.update()
    assert st.count == -1  # one pulse: the clock did not move, so a second would exceed 200 steps/s
    pulses = []
    for k in range(1, 60):  # updates every 6 ms: at most one pulse each under the 5 ms limit
        clock.t = 1.0 + k * 0.006
        before = st.count
        st.update()
        pulses.append(abs(st.count - before))
    assert max(pulses) == 1
    assert st.count == round(math.degrees(float(ref.angle_at(clock.t))))  # caught up
    assert mech.pos == st.count


def test_too_fast_nodding_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="max_step_rate_hz"):
        make(TiltConfig(speed_deg_s=300.0))


def test_threaded_pulses_follow_the_schedule_in_real_time() -> None:
    import time

    tilt = TiltConfig(min_deg=-10.0, max_deg=10.0, speed_deg_s=50.0)  # a step every 20 ms
    factory = MockFactory()
    mech = Mechanism(factory, 2)
    t0 = time.monotonic()
    st = StepperTilt(tilt, S, pin_factory=factory, clock=lambda: time.monotonic() - t0)
    st.home()
    start = time.monotonic() - t0 + 0.05
    st.start(start, threaded=True)
    got = []
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        got += st.update()
        time.sleep(0.03)  # a slow control loop: the pulses must not wait for it
    st.close()
    # step readings (the angle changed) carry the time of the actual pulse: never before the
    # schedule, and on the median only a thread wake-up after it (a loose bound: the test machine
    # is shared and loaded)
    steps, prev = [], 0.0  # homed at 0
    for r in got:
        if r.position != prev:
            steps.append(r)
            prev = r.position
    assert len(steps) >= 15
    late = np.array(
        [r.t - (start + k * 0.02) for k, r in enumerate(steps)]
    )  # step k is due at start + k * 20 ms
    assert late.min() >= -1e-6 and np.median(late) < 0.01
    assert mech.pos == st.count
    assert all(b.t >= a.t for a, b in zip(got, got[1:]))


@pytest.mark.parametrize("rereference", [True, False])
def test_missed_steps_end_at_the_next_pass_of_the_home_switch(rereference: bool) -> None:
    from muqi_graph.drivers.mock_mount import MockMount

    tilt = TiltConfig(
        min_deg=-5.0, max_deg=5.0, step_deg=1.0, speed_deg_s=20.0, rereference_at_home=rereference
    )
    mount = MockMount(S, start_steps=3)
    clock = Clock()
    st = StepperTilt(tilt, S, pin_factory=mount.factory, clock=clock, sleep=lambda s: None)
    st.home()
    st.start(first_step_s=0.5)
    offsets = []
    for k in range(0, 150):  # 3 s in 20 ms control periods: 0 -> -5 -> +5 -> ...
        clock.t = k * 0.02
        if k == 30:  # at 0.6 s, two steps down: the motor misses the next two pulses
            mount.miss = 2
        st.update()
        offsets.append(st.count - mount.pos)
    assert min(offsets) == -2  # on the way down the count ran two steps beyond the mount
    events = st.take_events()
    if rereference:
        # on the way up the switch opens when the mount reaches +1, with the count at -1: corrected there
        assert [n for _t, n in st.rereferences] == [-2] and [e.data["steps"] for e in events] == [
            -2
        ]
        assert offsets[-1] == 0 and st.count == mount.pos
        assert events[0].kind == "tilt_rereferenced" and 0.6 < events[0].t < 2.0
    else:
        assert st.rereferences == [] and events == [] and offsets[-1] == -2
    st.close()
