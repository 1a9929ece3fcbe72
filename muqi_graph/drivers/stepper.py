"""The nodding mount's stepper on the Raspberry Pi's GPIO (gpiozero): homing, the nodding
pattern of the simulator, step-rate limits, the tilt angle as JointState readings.

One STEP pulse turns the mount by ``tilt.step_deg``; the angle is the signed step count times
that (open loop, as in the thesis; the home switch defines 0). The pattern and its timing are
the simulator's (:class:`muqi_graph.hardware.nodding.NoddingTilt`): 0 -> min -> max -> min ...,
first step ``first_step_s`` after homing, one step every ``step_deg / speed_deg_s`` s. The pulses
are issued from :meth:`StepperTilt.update`, called by the control loop; when it falls behind, the
late steps go out at once but never faster than ``max_step_rate_hz``, and each reading carries
the time the pulse was actually issued.

Missed steps (a stalled or slipping motor) cannot be seen in the count; with
``tilt.rereference_at_home`` the count is reset each time the home switch changes state while
nodding (the cam closes it at 0 and below: closing means the mount is at 0, opening at +1 step),
so an error ends at the next pass of 0 deg; :attr:`StepperTilt.rereferences` lists them and
:meth:`StepperTilt.take_events` hands them on as ``tilt_rereferenced`` events.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

from gpiozero import Button, DigitalOutputDevice

from muqi_graph.drivers.settings import StepperDriverConfig
from muqi_graph.errors import ConfigError, DeviceError
from muqi_graph.hardware.interface import EventReading, TiltReading
from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.hardware.settings import TiltConfig


class StepperTilt:
    """Step/dir/enable outputs and a home switch input.

    Args:
        tilt: the pattern (step size, limits, speed) and JointState rate.
        settings: pins, rate limits, homing.
        pin_factory: gpiozero pin factory (``MockFactory()`` in tests; None = the Pi's default).
        clock: mission time source, s.
        sleep: blocking wait (homing and pulse width); injectable for tests.
    """

    def __init__(
        self,
        tilt: TiltConfig,
        settings: StepperDriverConfig | None = None,
        pin_factory: Any = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.tilt = tilt
        self.settings = s = settings or StepperDriverConfig()
        rate = tilt.speed_deg_s / tilt.step_deg
        if tilt.enabled and rate > s.max_step_rate_hz:
            raise ConfigError(
                f"tilt.speed_deg_s {tilt.speed_deg_s} needs {rate:.0f} steps/s, above "
                f"drivers.stepper.max_step_rate_hz {s.max_step_rate_hz}"
            )
        self.clock = clock
        self.sleep = sleep
        kw = {"pin_factory": pin_factory}
        self.step_pin = DigitalOutputDevice(s.step_pin, **kw)
        self.dir_pin = DigitalOutputDevice(s.dir_pin, **kw)
        self.enable_pin = DigitalOutputDevice(
            s.enable_pin, active_high=False, **kw
        )  # driver ENABLE is active low
        self.home_switch = Button(s.home_pin, pull_up=True, **kw)
        self.count = 0  # signed steps from home
        self.schedule: NoddingTilt | None = None
        self._done = 0  # schedule steps issued
        self._last_pulse = -math.inf
        self._last_pub = -math.inf
        self._dir = 0
        self._lock = threading.Lock()
        self._queue: list[TiltReading] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._home_pressed = True
        self.rereferences: list[
            tuple[float, int]
        ] = []  # (mission time s, count minus true position, steps)
        self._events: list[EventReading] = []

    @property
    def angle(self) -> float:
        """Tilt angle, rad, from the step count."""
        return math.radians(self.count * self.tilt.step_deg)

    def close(self) -> None:
        """Stop the stepping thread, disable the driver and release the pins."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.enable_pin.off()
        for dev in (self.step_pin, self.dir_pin, self.enable_pin, self.home_switch):
            dev.close()

    def _pulse(self, direction: int) -> float:
        """One STEP pulse; returns the mission time of its rising edge (when the driver steps)."""
        if direction != self._dir:
            positive = direction > 0
            self.dir_pin.value = positive if self.settings.dir_positive_high else not positive
            self._dir = direction
        self.step_pin.on()
        t_edge = self.clock()
        self.sleep(self.settings.pulse_s)
        self.step_pin.off()
        self.count += direction
        return t_edge

    def home(self, direction: int = -1) -> int:
        """Enable the driver and step toward the switch until it closes; that is angle 0.

        If the switch is already closed, first step away until it opens. Returns the steps taken.

        Raises:
            DeviceError: the switch did not close within ``homing_max_steps``.
        """
        s = self.settings
        dt = 1.0 / min(s.homing_rate_hz, s.max_step_rate_hz)
        self.enable_pin.on()
        taken = 0
        while self.home_switch.is_pressed and taken < s.homing_max_steps:
            self._pulse(-direction)
            taken += 1
            self.sleep(dt)
        while not self.home_switch.is_pressed:
            if taken >= s.homing_max_steps:
                self.enable_pin.off()
                raise DeviceError(
                    f"tilt stepper: home switch (GPIO{s.home_pin}) not reached after "
                    f"{s.homing_max_steps} steps; "
                    "check the switch wiring and drivers.stepper.home_pin"
                )
            self._pulse(direction)
            taken += 1
            self.sleep(dt)
        self.count = 0
        return taken

    def start(self, first_step_s: float, threaded: bool = False) -> None:
        """Begin the nodding pattern: its first step at mission time ``first_step_s``."""
        self.schedule = NoddingTilt(self.tilt, first_step_s)
        self._done = 0
        self._home_pressed = self.home_switch.is_pressed
        if threaded and self.tilt.enabled:
            self._thread = threading.Thread(target=self._run, name="muqi-stepper", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        assert self.schedule is not None
        while not self._stop.is_set():
            due = self.schedule.first_step_s + self._done * self.schedule.step_interval
            wait = due - self.clock()
            if wait > 0:
                self._stop.wait(min(wait, 0.05))
                continue
            with self._lock:
                self._queue.extend(self._issue_due())

    def _issue_due(self) -> list[TiltReading]:
        """Pulse the steps due by now (within the rate limit); a reading per pulse."""
        out: list[TiltReading] = []
        if self.schedule is None or not self.tilt.enabled:
            return out
        speed = math.radians(self.tilt.speed_deg_s)
        due = int(self.schedule.steps_done(self.clock()))
        min_dt = 1.0 / self.settings.max_step_rate_hz
        while self._done < due:
            t = self.clock()
            if t - self._last_pulse < min_dt:
                break  # the rate limit holds the rest for later
            target = round(
                math.degrees(
                    float(
                        self.schedule.angle_at(
                            self.schedule.first_step_s + self._done * self.schedule.step_interval
                        )
                    )
                )
                / self.tilt.step_deg
            )
            direction = 1 if target > self.count else -1
            t_edge = self._pulse(
                direction
            )  # the reading carries the step's own time, not the loop's
            self._rereference(t_edge)
            self._done += 1
            self._last_pulse = t_edge
            out.append(TiltReading(t_edge, self.angle, direction * speed))
        return out

    def _rereference(self, t: float) -> None:
        """After a pulse: if the home switch changed state, the mount is at 0 (closed) or +1 step
        (opened); a count that says otherwise lost steps and is corrected."""
        pressed = self.home_switch.is_pressed
        if self.tilt.rereference_at_home and pressed != self._home_pressed:
            expected = 0 if pressed else 1
            wrong = self.count - expected
            if wrong:
                self.count = expected
                self.rereferences.append((t, wrong))
                self._events.append(EventReading(t, "tilt_rereferenced", {"steps": wrong}))
        self._home_pressed = pressed

    def take_events(self) -> list[EventReading]:
        """The re-reference events since the last call."""
        with self._lock:
            out, self._events = self._events, []
        return out

    def update(self) -> list[TiltReading]:
        """Issue the steps due by now; return a reading per step plus heartbeats at the publish
        rate."""
        with self._lock:  # the pulse thread steps under the lock: time and angle are read together
            if self._thread is not None:
                out, self._queue = self._queue, []
            else:
                out = self._issue_due()
            now = self.clock()
            angle = self.angle
        if out:
            self._last_pub = max(self._last_pub, out[-1].t)
        period = 1.0 / self.tilt.publish_rate_hz
        if (
            now - self._last_pub >= 0.75 * period
        ):  # the control loop runs at about this period: allow its jitter
            vel = 0.0
            if (
                self.schedule is not None
                and self.tilt.enabled
                and now >= self.schedule.first_step_s
            ):
                vel = float(self.schedule.velocity_at(now))
            out.append(TiltReading(now, angle, vel))
            self._last_pub = now
        return out
