"""What the online stack sees of a robot: readings in, velocity commands out.

The simulator (:class:`muqi_graph.sim.simulated_robot.SimulatedRobot`) implements
:class:`RobotInterface`; a hardware driver implements the same protocol, so the route follower,
the recorder and (later) the explorer run unchanged on the real muqi.

Times are float seconds of mission time (0 at the start); the recorder turns them into integer
nanosecond stamps. Angles in rad, distances in m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass(frozen=True)
class OdomReading:
    """Wheel odometry: pose of base_link in the odom frame and body-frame twist."""

    t: float
    x: float
    y: float
    yaw: float
    v: float
    w: float


@dataclass(frozen=True)
class GroundTruthReading:
    """True pose of base_link in the world frame (simulator only), full SE(3).

    Position (x, y, z) m; orientation R_z(yaw) R_y(pitch) R_x(roll), rad (REP-103: a nose-up
    pitch is negative; level floors give roll = pitch = 0); ``v`` m/s along and ``w`` rad/s about
    base_link's own x and z axes.
    """

    t: float
    x: float
    y: float
    yaw: float
    v: float
    w: float
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0


@dataclass(frozen=True)
class ImuReading:
    """The base's yaw gyro (the Kobuki's Inertia sub-payload), with every feedback frame.

    ``yaw``: heading of base_link about its z axis, rad, counter-clockwise, wrapped to [-pi, pi),
    0 = the heading at the mission's first frame (so it is the odom frame's heading as the gyro
    sees it); ``rate``: yaw rate, rad/s. Roll and pitch are not measured.
    """

    t: float
    yaw: float
    rate: float


@dataclass(frozen=True)
class TiltReading:
    """Angle of the nodding joint, rad, and its velocity, rad/s."""

    t: float
    position: float
    velocity: float


@dataclass(frozen=True)
class ScanReading:
    """One lidar revolution, REP-103/117 conventions.

    ``ranges[i]`` (m, float32) was measured at ``t + i * time_increment`` at bearing
    ``angle_min + i * angle_increment`` (counter-clockwise in the laser frame); +inf = no return
    (or beyond range_max), -inf = closer than range_min.
    """

    t: float
    ranges: np.ndarray
    intensities: np.ndarray
    angle_min: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float


@dataclass(frozen=True)
class EventReading:
    """Something that happened: mission start/end, collision, fault. ``data`` is JSON-safe."""

    t: float
    kind: str
    data: dict[str, Any] = field(default_factory=dict)


Reading = OdomReading | ImuReading | GroundTruthReading | TiltReading | ScanReading | EventReading


class RobotInterface(Protocol):
    """A robot the online stack drives: simulated or real."""

    def now(self) -> float:
        """Mission time, s."""

    def command(self, v: float, w: float) -> None:
        """Set the commanded linear (m/s) and angular (rad/s) velocity."""

    def spin(self) -> list[Reading]:
        """Advance one control period and return the readings produced in it, in time order."""

    def stopped(self) -> bool:
        """True when the robot can no longer move (e.g. collision, hardware fault)."""


def receipt_time(reading: Reading) -> float:
    """When a reading is complete and can be logged: a scan at its last beam, others at ``t``."""
    if isinstance(reading, ScanReading):
        return reading.t + reading.scan_time
    return reading.t
