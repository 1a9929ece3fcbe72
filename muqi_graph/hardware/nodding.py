"""The nodding mount's stepper: a staircase of whole steps in the pattern 0 -> min -> max -> min ...

The motor is homed on its switch at 0 deg when the mission starts; its first step happens at
``first_step_s`` and then one every ``step_deg / speed_deg_s`` seconds. Between steps the angle
holds (a stepper does not move between steps), so the tilt of any beam is the angle of the last
step before the beam's time. Every step is published when it happens, so a zero-order hold over
the recorded /tilt stream is exact.
"""

from __future__ import annotations

import numpy as np

from muqi_graph.hardware.settings import TiltConfig


class NoddingTilt:
    """Deterministic stepper schedule of the nodding lidar mount.

    Args:
        config: the mount's settings (step size, limits, speed).
        first_step_s: mission time of the first step, s.
    """

    def __init__(self, config: TiltConfig, first_step_s: float = 0.0) -> None:
        self.config = config
        self.first_step_s = first_step_s
        self._step = np.deg2rad(config.step_deg)
        self._n_down = int(round(-config.min_deg / config.step_deg))  # steps from 0 to min
        self._n_span = int(round((config.max_deg - config.min_deg) / config.step_deg))  # min -> max
        self._period = max(2 * self._n_span, 1)
        self._step_dt = config.step_deg / config.speed_deg_s  # s between steps

    @property
    def step_interval(self) -> float:
        """Seconds between two steps."""
        return self._step_dt

    def _angle_of_step(self, k: np.ndarray) -> np.ndarray:
        """Angle (rad) after ``k`` steps since homing; ``k`` int array."""
        k = np.asarray(k, dtype=np.int64)
        steps = np.where(k <= self._n_down, -k, 0)
        m = np.mod(k - self._n_down, self._period)
        after = np.where(m <= self._n_span, -self._n_down + m, -self._n_down + 2 * self._n_span - m)
        steps = np.where(k <= self._n_down, steps, after)
        return steps * self._step

    def steps_done(self, t: np.ndarray | float) -> np.ndarray:
        """Number of whole steps taken by mission time ``t`` (s); 0 before the first step."""
        rel = np.asarray(t, dtype=np.float64) - self.first_step_s
        # a tiny epsilon keeps a step that happens exactly at t counted (float round-off)
        return np.where(rel < 0, 0, np.floor(rel / self._step_dt + 1e-9) + 1).astype(np.int64)

    def angle_at(self, t: np.ndarray | float) -> np.ndarray:
        """Tilt angle phi (rad) at mission time(s) ``t`` (s); same shape as ``t``."""
        if not self.config.enabled:
            return np.zeros_like(np.asarray(t, dtype=np.float64))
        return self._angle_of_step(self.steps_done(t))

    def velocity_at(self, t: np.ndarray | float) -> np.ndarray:
        """Mean angular velocity (rad/s) of the nodding at time ``t``: +-speed, sign of travel."""
        if not self.config.enabled:
            return np.zeros_like(np.asarray(t, dtype=np.float64))
        k = self.steps_done(t)
        nxt = self._angle_of_step(k + 1) - self._angle_of_step(k)
        return np.sign(nxt) * np.deg2rad(self.config.speed_deg_s)

    def state_at(self, t: float) -> tuple[float, float]:
        """Scalar fast path: (angle rad, velocity rad/s) at mission time ``t``."""
        if not self.config.enabled:
            return 0.0, 0.0
        rel = t - self.first_step_s
        return self.state_of_step(0 if rel < 0 else int(rel / self._step_dt + 1e-9) + 1)

    def state_of_step(self, k: int) -> tuple[float, float]:
        """(angle rad, velocity rad/s) after ``k`` steps since homing (nodding enabled)."""
        a0 = self._scalar_step_angle(k)
        a1 = self._scalar_step_angle(k + 1)
        speed = np.deg2rad(self.config.speed_deg_s)
        return a0 * self._step, (speed if a1 > a0 else -speed)

    def _scalar_step_angle(self, k: int) -> int:
        if k <= self._n_down:
            return -k
        m = (k - self._n_down) % self._period
        return -self._n_down + m if m <= self._n_span else -self._n_down + 2 * self._n_span - m

    def step_times_between(self, t0: float, t1: float) -> np.ndarray:
        """Times (s) of the steps that happen in [t0, t1)."""
        if not self.config.enabled:
            return np.zeros(0)
        # step k >= 1 happens at first_step_s + (k - 1) * step_dt
        k0 = int(np.ceil((t0 - self.first_step_s) / self._step_dt - 1e-9))
        k1 = int(np.ceil((t1 - self.first_step_s) / self._step_dt - 1e-9))
        j = np.arange(max(k0, 0), max(k1, 0))
        return self.first_step_s + j * self._step_dt
