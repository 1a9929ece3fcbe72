"""A simulated nodding mount on gpiozero's mock pins, for ``--tilt mock`` and the tests.

The mount counts rising edges of STEP with the DIR level and closes the home switch (pulls the
input low) at or below position 0, the way the real cam closes it. With it the same
:class:`StepperTilt` code homes and nods without a Raspberry Pi.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from gpiozero.pins.mock import MockFactory, MockPin

from muqi_graph.drivers.settings import StepperDriverConfig


class MockMount:
    """Mock pins plus the mechanism; ``factory`` goes to :class:`StepperTilt`.

    Args:
        settings: pin numbers.
        start_steps: where the mount rests before homing, in steps above home.
        switch_works: False simulates a broken switch (homing must fail).
        step_deg: tilt per step, deg (for ``listener``).
        listener: called with (host monotonic time, tilt angle rad) after every step; the lidar
            emulator uses it, in the same process, to see the mount where it really is.
    """

    def __init__(
        self,
        settings: StepperDriverConfig,
        start_steps: int = 5,
        switch_works: bool = True,
        step_deg: float = 1.0,
        listener: Callable[[float, float], None] | None = None,
    ) -> None:
        self.settings = settings
        self.step_deg = step_deg
        self.listener = listener
        self.factory = MockFactory()
        self.pos = start_steps
        self.switch_works = switch_works
        self.miss = 0  # the next this many STEP pulses do not move the mount (a slipping motor)
        mount = self

        class StepPin(MockPin):
            def _change_state(self, value):  # noqa: ANN001, ANN202 - MockPin's hook
                changed = super()._change_state(value)
                if changed and value:
                    mount._on_step()
                return changed

        self.factory.pin(settings.step_pin, pin_class=StepPin)
        self.update_switch()

    def _on_step(self) -> None:
        if self.miss > 0:
            self.miss -= 1
            return
        s = self.settings
        high = self.factory.pin(s.dir_pin).state
        positive = high if s.dir_positive_high else not high
        self.pos += 1 if positive else -1
        self.update_switch()
        if self.listener is not None:
            self.listener(time.monotonic(), math.radians(self.pos * self.step_deg))

    def update_switch(self) -> None:
        """Drive the home pin as the switch would be at the current position."""
        home = self.factory.pin(self.settings.home_pin)
        if self.switch_works and self.pos <= 0:
            home.drive_low()  # switch to ground with the pull-up: closed = low = pressed
        else:
            home.drive_high()
