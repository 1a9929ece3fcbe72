"""The real muqi behind :class:`RobotInterface`: RPLidar A2 + Kobuki + nodding stepper.

One :meth:`HardwareRobot.spin` waits for the next control period (real time, ``control_rate_hz``),
then polls the three drivers and returns their readings in receipt order. Mission time is the
host's monotonic clock minus the moment :meth:`start` began.

Start-up order: base feedback -> stepper homing -> lidar (stop, flush, health, motor, scan) ->
the nodding schedule, whose first step is ``tilt.homing_s`` after the scan request (the lidar
emulator starts its tilt model on that request too, so both follow the same schedule).

The robot counts as stopped after a base safety stop (bumper, cliff, wheel drop) or when a
driver gave up (device lost for good); either is reported as a ``robot_stopped`` event and the
wheels get a zero command.
"""

from __future__ import annotations

import time
from typing import Any

from muqi_graph.config import MuqiConfig
from muqi_graph.drivers.kobuki.driver import KobukiDriver
from muqi_graph.drivers.rplidar.driver import RPLidarDriver
from muqi_graph.drivers.stepper import StepperTilt
from muqi_graph.errors import ConfigError, DeviceError
from muqi_graph.hardware.interface import EventReading, Reading, TiltReading, receipt_time


def check_tilt_spec(spec: str) -> None:
    """Raises ConfigError for a spec :func:`make_tilt` would refuse (checked before any device
    opens)."""
    if spec in ("none", "mock", "gpio"):
        return
    if spec.startswith("gpio:"):
        parts = spec[5:].split(",")
        if len(parts) == 4 and all(x.strip().isdigit() and 0 <= int(x) <= 27 for x in parts):
            return
        raise ConfigError(
            f"--tilt {spec}: expected gpio:STEP,DIR,ENABLE,HOME (four BCM pin numbers 0..27)"
        )
    raise ConfigError(f"--tilt {spec}: use gpio, gpio:STEP,DIR,ENABLE,HOME, mock or none")


def make_tilt(
    spec: str, config: MuqiConfig, clock: Any, mount_listener: Any = None
) -> tuple[StepperTilt | None, Any]:
    """``gpio`` (the Pi's pins), ``gpio:STEP,DIR,ENABLE,HOME`` (BCM numbers), ``mock`` (simulated
    mount on mock pins) or ``none`` (a level lidar). Returns (stepper, mock mount or None).

    Raises:
        ConfigError: an unknown spec.
    """
    s = config.drivers.stepper
    if spec == "none":
        return None, None
    if spec == "mock":
        from muqi_graph.drivers.mock_mount import MockMount

        mount = MockMount(s, step_deg=config.tilt.step_deg, listener=mount_listener)
        return StepperTilt(config.tilt, s, pin_factory=mount.factory, clock=clock), mount
    if spec == "gpio" or spec.startswith("gpio:"):
        if spec.startswith("gpio:"):
            try:
                step, dir_, en, home = (int(x) for x in spec[5:].split(","))
            except ValueError:
                raise ConfigError(
                    f"--tilt {spec}: expected gpio:STEP,DIR,ENABLE,HOME (four BCM pin numbers)"
                ) from None
            s = s.model_copy(
                update={"step_pin": step, "dir_pin": dir_, "enable_pin": en, "home_pin": home}
            )
        return StepperTilt(config.tilt, s, clock=clock), None
    raise ConfigError(f"--tilt {spec}: use gpio, gpio:STEP,DIR,ENABLE,HOME, mock or none")


class HardwareRobot:
    """Args: config (robot, lidar, tilt, drivers sections), serial ports, tilt spec (see
    :func:`make_tilt`)."""

    def __init__(
        self,
        config: MuqiConfig,
        lidar_port: str,
        base_port: str,
        tilt: str = "gpio",
        mount_listener: Any = None,
    ) -> None:
        check_tilt_spec(tilt)
        self.mount_listener = mount_listener  # for --tilt mock: told of every step (see MockMount)
        self.config = config
        self._t0 = time.monotonic()
        self.lidar = RPLidarDriver(lidar_port, config.lidar, config.drivers.lidar, clock=self.now)
        self.base = KobukiDriver(base_port, config.robot, config.drivers.base, clock=self.now)
        self.tilt_spec = tilt
        self.stepper: StepperTilt | None = None
        self.mount: Any = None
        self.dt = 1.0 / config.drivers.control_rate_hz
        self._k = 0
        self._stopped = False
        self._pending: list[Reading] = []
        self.mission_start_monotonic = self._t0
        if not config.tilt.enabled and tilt != "none":
            self.tilt_spec = "none"

    def start(self) -> None:
        """Bring up the three devices (see the module doc).

        Raises:
            DeviceError: a device is missing or faulty.
        """
        self._t0 = self.mission_start_monotonic = time.monotonic()
        self.base.open()
        self.base.wait_for_feedback(1.0)
        self.base.stop()
        self.base.start_reader()
        self.stepper, self.mount = make_tilt(
            self.tilt_spec, self.config, self.now, self.mount_listener
        )
        if self.stepper is not None:
            self.stepper.home()
        self.lidar.start()
        self.lidar.start_reader()
        if self.stepper is not None:
            assert self.lidar.scan_started_at is not None  # set by lidar.start()
            self.stepper.start(
                self.lidar.scan_started_at + self.config.tilt.homing_s, threaded=True
            )
            self._pending.extend(self.stepper.update())
        else:
            self._pending.append(TiltReading(self.now(), 0.0, 0.0))
        self._k = int(self.now() / self.dt) + 1

    def close(self) -> None:
        """Close the base, the lidar and the stepper, ignoring device errors."""
        for dev in (self.base, self.lidar):
            try:
                dev.close()
            except DeviceError:
                pass
        if self.stepper is not None:
            self.stepper.close()

    # -- RobotInterface ---------------------------------------------------------------------
    def now(self) -> float:
        """Mission time, s since :meth:`start`."""
        return time.monotonic() - self._t0

    def command(self, v: float, w: float) -> None:
        """Command ``v`` m/s and ``w`` rad/s to the base (zero once stopped); a failure stops the
        mission."""
        if self._stopped:
            v = w = 0.0
        try:
            self.base.command(v, w)
        except DeviceError as exc:
            self._stop(str(exc))

    def stopped(self) -> bool:
        """Whether a device failure or a safety stop ended the mission."""
        return self._stopped

    def spin(self) -> list[Reading]:
        """Wait for the next control period and return the readings that arrived since the last
        call."""
        due = self._k * self.dt
        wait = due - self.now()
        if wait > 0:
            time.sleep(wait)
        self._k = max(self._k + 1, int(self.now() / self.dt) + 1)  # skip periods we were late for
        out: list[Reading] = self._pending
        self._pending = []
        try:
            out.extend(self.base.poll())
        except DeviceError as exc:
            self._stop(str(exc))
        try:
            out.extend(self.lidar.poll())
        except DeviceError as exc:
            self._stop(str(exc))
        if self.stepper is not None:
            out.extend(self.stepper.update())
            out.extend(self.stepper.take_events())
        out.extend(self.base.take_events())
        out.extend(self.lidar.take_events())
        if self.base.safety is not None and not self._stopped:
            self._stop(f"safety stop: {self.base.safety}")
        out.extend(self._pending)
        self._pending = []
        out.sort(key=receipt_time)
        return out

    def drain(self) -> list[Reading]:
        """Events raised since the last :meth:`spin` (e.g. a stop from a failed command)."""
        out = self._pending + self.base.take_events() + self.lidar.take_events()
        self._pending = []
        return out

    def _stop(self, reason: str) -> None:
        if self._stopped:
            return
        self._stopped = True
        try:
            self.base.stop()
        except DeviceError:
            pass
        self._pending.append(EventReading(self.now(), "robot_stopped", {"reason": reason}))
