"""The mission recorder: readings of a robot (simulated or real) into a ROS 2 mission bag.

Topics and frames as in ``docs/design.md``: /scan (frame ``laser``), /tilt (JointState), /odom and
odom -> base_link on /tf, /tf_static (base_link -> tilt_motor, tilt_link -> laser; the joint
tilt_motor -> tilt_link is R_y(/tilt)), /cmd_vel, /ground_truth/odom (frame ``world``, simulator
only), /muqi/events (JSON strings), /imu (sensor_msgs/Imu, frame ``base_link``: the base's yaw
gyro, see :meth:`MissionRecorder.record`; bags from before it lack the topic, which nothing
requires). Log times are when each reading was complete (a scan at its
last beam); header stamps are when it was measured (a scan at its first beam).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from muqi_graph.config import MuqiConfig
from muqi_graph.geometry import quat_from_yaw
from muqi_graph.hardware.interface import (
    EventReading,
    GroundTruthReading,
    ImuReading,
    OdomReading,
    Reading,
    ScanReading,
    TiltReading,
)
from muqi_graph.io import cdr
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import BagWriter

FRAME_ODOM = "odom"
FRAME_BASE = "base_link"
FRAME_MOTOR = "tilt_motor"
FRAME_TILT = "tilt_link"
FRAME_LASER = "laser"
FRAME_WORLD = "world"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
IMU_TOPIC = "/imu"


def _diag36(*d: float) -> tuple[float, ...]:
    m = [0.0] * 36
    for i, v in enumerate(d):
        m[7 * i] = v
    return tuple(m)


# wheel odometry covariance (x, y, z, roll, pitch, yaw / vx .. wz); z, roll, pitch unobserved
ODOM_POSE_COV = _diag36(1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-3)
ODOM_TWIST_COV = _diag36(1e-4, 1e6, 1e6, 1e6, 1e6, 1e-3)
ZERO_COV = (0.0,) * 36
UNOBSERVED_VAR = 1e6  # roll and pitch of a yaw-only gyro, rad^2 (as the odometry's z, roll, pitch)
NOT_PROVIDED_COV = (-1.0,) + (0.0,) * 8  # REP 145 / sensor_msgs/Imu: "no estimate" of a quantity


ANGLE_LSB_RAD = math.radians(0.01)  # the Kobuki's Inertia fields: angle 0.01 deg, rate 0.01 deg/s


def _quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of R_z(yaw) R_y(pitch) R_x(roll), rad; level: exactly
    :func:`quat_from_yaw` (so that a flat world's ground truth is as it was)."""
    if roll == 0.0 and pitch == 0.0:
        return quat_from_yaw(yaw)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def gyro_yaw_variance(gyro: Any, t: float) -> float:
    """Variance (rad^2) of a yaw gyro's heading ``t`` s after power-on: residual bias, bias walk,
    angle random walk and quantisation (the scale error is left out: it depends on the path
    turned). ``gyro``: the figures of ``sim.gyro`` (deg/s, deg/s/sqrt(Hz), deg/s/sqrt(s))."""
    t = max(t, 0.0)
    sb = math.radians(gyro.bias_std_dps)
    q = math.radians(gyro.bias_walk_dps_rts)
    n = math.radians(gyro.rate_noise_density_dps_rthz)
    return (sb * t) ** 2 + q * q * t**3 / 3.0 + n * n * t + ANGLE_LSB_RAD**2 / 12.0


def gyro_rate_variance(gyro: Any, sample_period: float) -> float:
    """Variance ((rad/s)^2) of a reported rate, the mean over ``sample_period`` s: white noise,
    residual bias and quantisation."""
    n = math.radians(gyro.rate_noise_density_dps_rthz)
    sb = math.radians(gyro.bias_std_dps)
    return n * n / sample_period + sb * sb + ANGLE_LSB_RAD**2 / 12.0


def imu_covariances(config: MuqiConfig, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(orientation, angular velocity) covariances, 9 row-major values each, of a yaw gyro reading
    ``t`` s after the mission start: roll and pitch ``UNOBSERVED_VAR``, yaw
    :func:`gyro_yaw_variance`, rate :func:`gyro_rate_variance` of one feedback period. From the
    figures of ``sim.gyro``: the Kobuki's gyro, which the simulator models (a real bag gets the
    same, data-sheet, figures)."""
    g = config.sim.gyro
    period = 1.0 / config.recorder.odom_rate_hz
    u = UNOBSERVED_VAR
    o = (u, 0.0, 0.0, 0.0, u, 0.0, 0.0, 0.0, gyro_yaw_variance(g, t))
    w = (u, 0.0, 0.0, 0.0, u, 0.0, 0.0, 0.0, gyro_rate_variance(g, period))
    return o, w


class MissionRecorder:
    """Writes readings into a bag as they arrive; closes it whole or leaves a repairable partial.

    Args:
        config: resolved configuration (topics, rates, extrinsics); recorded in the start event.
        out: bag folder to create.
        overwrite: replace an existing bag.
    """

    def __init__(self, config: MuqiConfig, out: str | Path, *, overwrite: bool = False) -> None:
        self.config = config
        rec = config.recorder
        self.topics = {
            "scan": rec.scan_topic,
            "tilt": rec.tilt_topic,
            "odom": rec.odom_topic,
            "cmd_vel": rec.cmd_vel_topic,
            "gt": rec.ground_truth_topic,
            "events": rec.events_topic,
        }
        self.writer = BagWriter(out, overwrite=overwrite)
        w = self.writer
        w.add_topic(rec.scan_topic, rm.LASER_SCAN)
        w.add_topic(rec.tilt_topic, rm.JOINT_STATE)
        w.add_topic(rec.odom_topic, rm.ODOMETRY)
        w.add_topic(TF_TOPIC, rm.TF_MESSAGE)
        w.add_topic(TF_STATIC_TOPIC, rm.TF_MESSAGE)
        w.add_topic(rec.cmd_vel_topic, rm.TWIST)
        if rec.record_ground_truth:
            w.add_topic(rec.ground_truth_topic, rm.ODOMETRY)
        w.add_topic(rec.events_topic, rm.STRING)
        w.add_topic(IMU_TOPIC, rm.IMU)
        self._last_flush = 0.0
        self._flush_interval = rec.flush_interval_s
        self._start_ns = rec.start_time_ns
        self.counts: dict[str, int] = {}
        # one writer per reading type (the readings are distinct classes)
        self._recorders: dict[type, Any] = {
            TiltReading: self._record_tilt,
            OdomReading: self._record_odom,
            ImuReading: self._record_imu,
            GroundTruthReading: self._record_ground_truth,
            ScanReading: self._record_scan,
            EventReading: self._record_event,
        }

    def ns(self, t: float) -> int:
        """Bag stamp (ns) of mission time ``t`` (s)."""
        return self._start_ns + int(round(t * 1e9))

    def _write(self, topic: str, t: float, msg: Any) -> None:
        self.writer.write(topic, self.ns(t), msg)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _write_raw(self, topic: str, t: float, data: bytes) -> None:
        self.writer.write_raw(topic, self._start_ns + int(round(t * 1e9)), data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_static_transforms(self, t: float = 0.0) -> None:
        """The mount's extrinsics on /tf_static."""
        tilt = self.config.tilt
        stamp = self.ns(t)
        mx, my, mz = tilt.motor_offset
        msg = rm.tf_message(
            [
                rm.transform_stamped(
                    stamp, FRAME_BASE, FRAME_MOTOR, (mx, my, mz), (0.0, 0.0, 0.0, 1.0)
                ),
                rm.transform_stamped(
                    stamp,
                    FRAME_TILT,
                    FRAME_LASER,
                    (0.0, 0.0, tilt.laser_offset),
                    (0.0, 0.0, 0.0, 1.0),
                ),
            ]
        )
        self._write(TF_STATIC_TOPIC, t, msg)

    def event(self, t: float, kind: str, data: dict[str, Any] | None = None) -> None:
        """A JSON event on /muqi/events: ``{"t": s, "kind": ..., **data}``."""
        payload = {"t": round(t, 6), "kind": kind, **(data or {})}
        self._write(self.topics["events"], t, rm.string(json.dumps(payload, sort_keys=True)))

    def command(self, t: float, v: float, w: float) -> None:
        """The velocity command sent at ``t``."""
        self._write_raw(self.topics["cmd_vel"], t, cdr.twist(v, w))

    def record(self, reading: Reading) -> None:
        """Write one reading; flushes a chunk every ``flush_interval_s`` of mission time."""
        write = self._recorders.get(type(reading))
        if write is None:  # a subclass of a reading type
            write = next((f for c, f in self._recorders.items() if isinstance(reading, c)), None)
        if write is None:  # pragma: no cover - the Reading union is closed
            raise TypeError(f"unknown reading {type(reading).__name__}")
        log_t = write(reading)
        if log_t - self._last_flush >= self._flush_interval:
            self.writer.flush()
            self._last_flush = log_t

    # each _record_* writes its reading and returns its log time (s)
    def _record_scan(self, reading: ScanReading) -> float:
        n = len(reading.ranges)
        # the float32 fields as rosbags would write them (angle_max: REP-103, the last beam)
        meta = (
            float(reading.angle_min),
            float(reading.angle_min + (n - 1) * reading.angle_increment),
            float(reading.angle_increment),
            float(reading.time_increment),
            float(reading.scan_time),
            float(reading.range_min),
            float(reading.range_max),
        )
        data = cdr.laser_scan(
            self.ns(reading.t), FRAME_LASER, meta, reading.ranges, reading.intensities
        )
        log_t = reading.t + reading.scan_time
        self._write_raw(self.topics["scan"], log_t, data)
        return log_t

    def _record_tilt(self, reading: TiltReading) -> float:
        self._write_raw(
            self.topics["tilt"],
            reading.t,
            cdr.joint_state_single(
                self.ns(reading.t),
                self.config.tilt.joint_name,
                reading.position,
                reading.velocity,
            ),
        )
        return reading.t

    def _record_odom(self, reading: OdomReading) -> float:
        stamp = self.ns(reading.t)
        q = quat_from_yaw(reading.yaw)
        self._write_raw(
            self.topics["odom"],
            reading.t,
            cdr.odometry(
                stamp,
                FRAME_ODOM,
                FRAME_BASE,
                (reading.x, reading.y, 0.0),
                q,
                reading.v,
                reading.w,
                ODOM_POSE_COV,
                ODOM_TWIST_COV,
            ),
        )
        self._write_raw(
            TF_TOPIC,
            reading.t,
            cdr.tf_single(stamp, FRAME_ODOM, FRAME_BASE, (reading.x, reading.y, 0.0), q),
        )
        return reading.t

    def _record_imu(self, reading: ImuReading) -> float:
        o_cov, w_cov = imu_covariances(self.config, reading.t)
        self._write_raw(
            IMU_TOPIC,
            reading.t,
            cdr.imu(
                self.ns(reading.t),
                FRAME_BASE,
                quat_from_yaw(reading.yaw),
                (0.0, 0.0, reading.rate),
                (0.0, 0.0, 0.0),
                o_cov,
                w_cov,
                NOT_PROVIDED_COV,
            ),
        )
        return reading.t

    def _record_ground_truth(self, reading: GroundTruthReading) -> float:
        if self.config.recorder.record_ground_truth:
            self._write_raw(
                self.topics["gt"],
                reading.t,
                cdr.odometry(
                    self.ns(reading.t),
                    FRAME_WORLD,
                    FRAME_BASE,
                    (reading.x, reading.y, reading.z),
                    _quat_from_rpy(reading.roll, reading.pitch, reading.yaw),
                    reading.v,
                    reading.w,
                    ZERO_COV,
                    ZERO_COV,
                ),
            )
        return reading.t

    def _record_event(self, reading: EventReading) -> float:
        self.event(reading.t, reading.kind, reading.data)
        return reading.t

    def close(self) -> Path:
        """Finish the bag, with the resolved ``config.yaml`` beside its data; move it into place."""
        return self.writer.close({"config.yaml": self.config.to_yaml()})
