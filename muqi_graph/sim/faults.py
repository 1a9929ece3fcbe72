"""Sensor and robot faults the simulator can inject, to test that the offline side copes.

Configured in the ``faults`` section (:class:`~muqi_graph.sim.settings.FaultsConfig`) (all
empty by default: no fault). Times are mission time, s.

* ``lidar_silent``: ``[start, duration]`` windows in which the lidar publishes no scan (a USB
  hiccup, a driver restart). Scans whose revolution overlaps a window are dropped.
* ``tilt_stuck``: ``[start, duration]`` windows in which the stepper takes no step (a jammed
  mount); it resumes its pattern where it stopped. Its published angle holds too (the driver
  reports the position it commanded last), so the stall is visible in /tilt.
* ``tilt_slip``: ``[start, duration, fraction]``: the motor misses ``fraction`` of its steps
  during the window; the driver keeps publishing the commanded angle, so the true angle lags the
  published one by the missed steps (open-loop steppers cannot see this) until the mount next
  passes its home switch at 0 deg: with ``tilt.rereference_at_home`` the driver then resets its
  count to the switch (the simulator logs a ``tilt_rereferenced`` event with the steps corrected).
* ``wheel_slip``: ``[start, duration, left, right]``: extra slip ratio of each wheel (fraction of
  wheel travel lost, 0..0.9) during the burst; odometry counts the full wheel travel.
* ``kidnap``: ``[time, dx, dy, dyaw_deg]``: the robot is moved instantly (world frame, m and
  deg); odometry does not see it.

The truth of what was injected is in the bag: the mission_start event holds the whole config.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.sim.settings import FaultsConfig


def _overlap_before(
    t: np.ndarray | float,
    windows: Sequence[tuple[float, ...]],
    fraction: Sequence[float] | None = None,
) -> np.ndarray:
    """Time (s) spent inside ``windows`` before each ``t``, each window weighted by its fraction."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros_like(t)
    for k, w in enumerate(windows):
        f = 1.0 if fraction is None else fraction[k]
        out += f * np.clip(t - w[0], 0.0, w[1])
    return out


class FaultyTilt:
    """A :class:`NoddingTilt` whose motor stalls (``tilt_stuck``) or misses steps (``tilt_slip``).

    The schedule is a time warp of the healthy one: a stall pauses the stepper's clock, missed
    steps slow it. ``angle_at`` (the true angle, used for the beams) runs on the stepper's true
    clock; ``state_at`` and ``step_times_between`` (what is published) on the driver's, which sees
    stalls but not missed steps.
    """

    def __init__(self, tilt: NoddingTilt, faults: FaultsConfig) -> None:
        self.healthy = tilt
        self.config = tilt.config
        self.stuck = list(faults.tilt_stuck)
        self.slip = list(faults.tilt_slip)
        self._rerefs: list[
            tuple[float, int]
        ] = []  # (mission time, steps taken off the driver's count)

    def _driver_clock(self, t: np.ndarray | float) -> np.ndarray:
        return np.asarray(t, dtype=np.float64) - _overlap_before(t, self.stuck)

    def _true_clock(self, t: np.ndarray | float) -> np.ndarray:
        return self._driver_clock(t) - _overlap_before(t, self.slip, [w[2] for w in self.slip])

    def angle_at(self, t: np.ndarray | float) -> np.ndarray:
        """True tilt (rad) at mission time(s) ``t``."""
        return self.healthy.angle_at(self._true_clock(t))

    def _count_offset(self, t: float) -> int:
        """Steps taken off the driver's count by the re-references up to ``t``."""
        n = 0
        for r, k in self._rerefs:
            if r <= t:
                n = k
        return n

    def rereference(self, t: float) -> int:
        """The home switch closed at ``t`` (the true angle is 0): the driver re-references its step
        count there, so what it publishes is the true angle again. Returns the steps it corrected
        (0 when its count was right)."""
        k_driver = int(self.healthy.steps_done(float(self._driver_clock(t))))
        k_true = int(self.healthy.steps_done(float(self._true_clock(t))))
        n = k_driver - k_true
        change = n - self._count_offset(t)
        if change:
            self._rerefs.append((t, n))
        return change

    def state_at(self, t: float) -> tuple[float, float]:
        """Published (angle rad, velocity rad/s) at ``t``; velocity 0 while stalled."""
        n = self._count_offset(t)
        if n == 0:
            a, v = self.healthy.state_at(float(self._driver_clock(t)))
        else:  # the driver's count minus the steps its last re-reference found missing
            a, v = self.healthy.state_of_step(
                int(self.healthy.steps_done(float(self._driver_clock(t)))) - n
            )
        if any(w[0] <= t < w[0] + w[1] for w in self.stuck):
            v = 0.0
        return a, v

    def step_times_between(self, t0: float, t1: float) -> np.ndarray:
        """Mission times in [t0, t1) at which the driver publishes a step (none while stalled)."""
        c0, c1 = float(self._driver_clock(t0)), float(self._driver_clock(t1))
        steps = self.healthy.step_times_between(c0, c1) if c1 > c0 else np.zeros(0)
        if not len(steps):
            return steps
        # invert the driver clock: piecewise linear, slope 1 outside stalls and 0 inside
        grid = np.linspace(t0, t1, 64)
        clock = self._driver_clock(grid)
        return np.interp(steps, clock, grid)


class FaultSchedule:
    """What the simulator asks at each step: is the lidar silent, how much extra slip, a kidnap?"""

    def __init__(self, faults: FaultsConfig) -> None:
        self.faults = faults
        self._kidnaps = sorted(faults.kidnap)

    def lidar_silent(self, t0: float, t1: float) -> bool:
        """True when a lidar revolution over [t0, t1) overlaps a silent window."""
        return any(t0 < w[0] + w[1] and w[0] < t1 for w in self.faults.lidar_silent)

    def wheel_slip(self, t: float) -> tuple[float, float]:
        """Extra (left, right) slip ratios at mission time ``t``."""
        for w in self.faults.wheel_slip:
            if w[0] <= t < w[0] + w[1]:
                return w[2], w[3]
        return 0.0, 0.0

    def kidnaps_between(self, t0: float, t1: float) -> list[tuple[float, float, float]]:
        """(dx m, dy m, dyaw rad) of every kidnap in [t0, t1)."""
        return [(k[1], k[2], math.radians(k[3])) for k in self._kidnaps if t0 <= k[0] < t1]
