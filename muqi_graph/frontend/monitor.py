"""Online fault handling of a survey mission: stop while a sensor fails, go on when it is back.

A route mission records what the offline side needs; driving on while the lidar is silent or the
nodding mount is jammed leaves a hole in the survey that no processing can fill, and driving
blind (no scan) is unsafe. So the monitor sits between the route follower and the robot:

* **lidar silent**: no scan for ``scan_timeout_s`` -> stop (v = w = 0) until scans come back;
* **tilt stalled**: nodding is on, the mount has taken its first step, and the tilt angle has not
  changed for ``tilt_timeout_s`` -> stop until it moves again;
* **tilt missed steps**: not visible in the angle the driver publishes (the one it commanded);
  the driver re-references its count at the home switch each time the mount passes 0 deg
  (``tilt.rereference_at_home``), which ends the error at the next pass; the monitor counts those
  corrections (``tilt_rereferenced`` events) in ``recoveries``.

Every stop and resume is returned as a transition for the recorder to log as an event
(``safety_stop`` / ``safety_resume`` with the reason), so the bag says why the robot stood still.
What the monitor does *not* see: wheel slip and a kidnap (odometry cannot tell; the route
follower steering on a localisation, the ground truth in simulation or the PF, recovers from
them); the offline side marks those in its health report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from muqi_graph.hardware.interface import EventReading, ScanReading, TiltReading

LIDAR_SILENT = "lidar silent"
TILT_STALLED = "tilt stalled"


@dataclass
class Transition:
    """A change of the monitor's state at time ``t`` (s): ``kind`` safety_stop or safety_resume."""

    t: float
    kind: str
    reason: str


@dataclass
class MissionMonitor:
    """Filters the route follower's commands; counts the stop episodes by reason.

    Args:
        scan_timeout_s: longest gap between scans before stopping, s.
        tilt_timeout_s: longest time without a tilt change before stopping, s; None = no tilt check
            (a level lidar, or nodding disabled).
    """

    scan_timeout_s: float
    tilt_timeout_s: float | None
    stops: dict[str, int] = field(default_factory=dict)
    recoveries: dict[str, int] = field(default_factory=dict)
    _last_scan_t: float | None = None
    _last_tilt: float | None = None
    _last_tilt_change_t: float | None = None
    _stopped_for: str | None = None

    def observe(self, reading: object) -> None:
        """Note a reading from the robot (scans, tilt, re-reference events; others are ignored)."""
        if isinstance(reading, EventReading):
            if reading.kind == "tilt_rereferenced":
                self.recoveries[reading.kind] = self.recoveries.get(reading.kind, 0) + 1
        elif isinstance(reading, ScanReading):
            self._last_scan_t = reading.t
        elif isinstance(reading, TiltReading):
            if self._last_tilt is None:
                self._last_tilt = reading.position
            elif reading.position != self._last_tilt:
                self._last_tilt = reading.position
                self._last_tilt_change_t = reading.t

    def fault(self, t: float) -> str | None:
        """Reason to stop at time ``t`` (s), or None; checks start once the sensor has spoken."""
        if self._last_scan_t is not None and t - self._last_scan_t > self.scan_timeout_s:
            return LIDAR_SILENT
        if (
            self.tilt_timeout_s is not None
            and self._last_tilt_change_t is not None
            and t - self._last_tilt_change_t > self.tilt_timeout_s
        ):
            return TILT_STALLED
        return None

    def filter(self, t: float, v: float, w: float) -> tuple[float, float, list[Transition]]:
        """(v, w, transitions): the command to send at ``t`` and the state changes it caused."""
        reason = self.fault(t)
        out: list[Transition] = []
        if reason != self._stopped_for:
            if self._stopped_for is not None:
                out.append(Transition(t, "safety_resume", self._stopped_for))
            if reason is not None:
                out.append(Transition(t, "safety_stop", reason))
                self.stops[reason] = self.stops.get(reason, 0) + 1
            self._stopped_for = reason
        if reason is not None:
            return 0.0, 0.0, out
        return v, w, out
