"""The simulated muqi robot: Kobuki base + nodding RPLidar A2 in a mesh world.

Implements :class:`muqi_graph.hardware.interface.RobotInterface`. One :meth:`spin` advances
one control step (1 / ``sim.control_rate_hz`` s). The true motion of every step is kept for a
short while so that each lidar beam is placed with the exact pose at its own time.

The base carries the Kobuki's yaw gyro (``sim.gyro``, :mod:`muqi_graph.sim.gyro`): an
:class:`ImuReading` goes out with every odometry reading, and with ``sim.gyro.use_for_heading``
the odometry's heading comes from it, as ``drivers.base.use_gyro_heading`` does on the real base.

The base rests on the world's floor (``sim.terrain``, :mod:`muqi_graph.sim.terrain`): every
control step that moves it finds the floor under its wheels and casters, gives base_link its z,
roll and pitch (interpolated within the step for the lidar's beams), and stops it at a step or a
drop-off as at a wall. The collision fan and the nodding mount ride on the tilted body. On a level
floor everything is bit for bit the planar model's, so the flat built-in worlds
(``World.flat_floor``) skip the floor's rays altogether.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from muqi_graph.config import MuqiConfig
from muqi_graph.geometry import integrate_arc_batch
from muqi_graph.hardware.interface import (
    EventReading,
    GroundTruthReading,
    ImuReading,
    OdomReading,
    Reading,
    ScanReading,
    TiltReading,
    receipt_time,
)
from muqi_graph.hardware.nodding import NoddingTilt
from muqi_graph.sim.faults import FaultSchedule, FaultyTilt
from muqi_graph.sim.gyro import YawGyro
from muqi_graph.sim.kinematics import DiffDriveBase
from muqi_graph.sim.lidar import BeamTable, RPLidarSim, body_hit_distance, laser_rays_in_base
from muqi_graph.sim.terrain import Stance, Terrain, base_to_world, fan_clearance, tilt_frame
from muqi_graph.sim.world import World

COLLISION_HEIGHTS = np.array([0.05, 0.12, 0.2, 0.3, 0.45])
STUCK_AFTER_S = 2.0  # blocked this long in a row -> the robot reports itself stopped


class SimulatedRobot:
    """Simulated robot; all randomness from one seeded generator (the gyro's from one of its own,
    seeded from ``sim.seed``, so that it leaves the other streams as they were).

    Args:
        config: the resolved configuration (robot, odometry, lidar, tilt, sim, recorder).
        world: the world to drive in.
        rng: random generator (default: seeded from ``config.sim.seed``).
    """

    def __init__(
        self, config: MuqiConfig, world: World, rng: np.random.Generator | None = None
    ) -> None:
        self.config = config
        self.world = world
        self.rng = rng if rng is not None else np.random.default_rng(config.sim.seed)
        self.dt = 1.0 / config.sim.control_rate_hz
        self.gyro = YawGyro(config.sim.gyro, config.sim.seed) if config.sim.gyro.enabled else None
        self.base = DiffDriveBase(
            config.robot,
            config.odometry,
            self.rng,
            world.start_pose,
            gyro=self.gyro,
            use_gyro_heading=config.sim.gyro.use_for_heading,
        )
        # The stepper's timer is not synchronised with the lidar. Steps are put half a beam
        # interval off the beam grid so that no beam is measured at the very instant of a step:
        # then a zero-order hold over the recorded /tilt stamps gives every beam its true tilt.
        self.tilt: NoddingTilt | FaultyTilt = NoddingTilt(
            config.tilt, config.tilt.homing_s + 0.5 * config.lidar.time_increment
        )
        self.lidar = RPLidarSim(config.lidar, self.rng)
        # a revolution's beams: their time offsets, and their rays per whole tilt step
        self._beam_offsets = np.arange(config.lidar.beams_per_turn) * config.lidar.time_increment
        self._beams = BeamTable(
            self.lidar.bearings, config.tilt, config.robot.body_radius, config.robot.body_height
        )
        self.faults = FaultSchedule(config.faults) if config.faults.any else None
        if config.faults.tilt_stuck or config.faults.tilt_slip:
            self.tilt = FaultyTilt(self.tilt, config.faults)
        self._step_index = 0
        self._cmd = (0.0, 0.0)
        # segments of true motion: (t_start, x, y, yaw, v, w, z0, roll0, pitch0, z1, roll1,
        # pitch1): the planar pose moves along an arc at constant horizontal (v, w) until the next
        # one; z, roll, pitch go linearly from their values at the start (0) to the end (1)
        self._segments: deque[tuple[float, ...]] = deque()
        self._next_scan = 0  # index of the next scan to emit
        self._last_tilt_t = (
            -1.0 / config.tilt.publish_rate_hz
        )  # so the first tilt goes out at t = 0
        self._at_home = True  # homed on the switch at the start
        self._blocked_since: float | None = None
        self._stopped = False
        self._collisions = 0
        self._odom_every = max(1, round(config.sim.control_rate_hz / config.recorder.odom_rate_hz))
        self._gt_every = max(
            1, round(config.sim.control_rate_hz / config.recorder.ground_truth_rate_hz)
        )
        self.distance_travelled = 0.0
        r = config.robot
        self._collision_heights = COLLISION_HEIGHTS[
            (COLLISION_HEIGHTS >= r.collision_min_height)
            & (COLLISION_HEIGHTS <= r.collision_max_height)
        ]
        self._clear_at: tuple[float, float, float, float, float, float, float] | None = None
        x, y, yaw = world.start_pose
        # on a flat floor every contact stands at floor_z: the stance is level without a ray
        uneven = config.sim.terrain.enabled and not world.flat_floor
        self.terrain = Terrain(world, r, config.sim.terrain) if uneven else None
        self.stance = self._stance_here(x, y, yaw)
        self._candidate: Stance | None = None
        self._block_cause: str | None = None
        self._apply_stance()

    # -- RobotInterface ---------------------------------------------------------------------
    def now(self) -> float:
        """Mission time, s."""
        return self._step_index * self.dt

    def command(self, v: float, w: float) -> None:
        """Set the commanded linear (m/s) and angular (rad/s) velocity."""
        self._cmd = (float(v), float(w))

    def stopped(self) -> bool:
        """True when the robot can no longer move (a collision stopped it)."""
        return self._stopped

    @property
    def collisions(self) -> int:
        """Number of collision episodes so far."""
        return self._collisions

    def spin(self) -> list[Reading]:
        """Advance one control period and return the readings produced in it, in time order."""
        t0 = self.now()
        t1 = (self._step_index + 1) * self.dt
        readings: list[Reading] = []
        base = self.base
        if self.faults is not None:
            self._inject_faults(t0, t1)
        x0, y0, yaw0 = base.x, base.y, base.yaw
        st0 = self.stance
        self._block_cause = None
        moved = base.step(self._cmd[0], self._cmd[1], self.dt, blocked_pose=self._blocked)
        if moved and self._candidate is not None:
            self.stance = self._candidate
            self._apply_stance()
        self._candidate = None
        st1 = self.stance
        self._segments.append(
            (
                t0,
                x0,
                y0,
                yaw0,
                base.planar_v,
                base.planar_w,
                st0.z,
                st0.roll,
                st0.pitch,
                st1.z,
                st1.roll,
                st1.pitch,
            )
        )
        self._step_index += 1
        self.distance_travelled += abs(base.true_v) * self.dt
        if not moved:
            if self._blocked_since is None:
                self._blocked_since = t0
                self._collisions += 1
                where: dict[str, object] = {
                    "x": round(x0, 4),
                    "y": round(y0, 4),
                    "yaw": round(yaw0, 5),
                }
                if self._block_cause is not None:  # the floor, not a wall (sim.terrain)
                    where["cause"] = self._block_cause
                readings.append(EventReading(t0, "collision", where))
            elif t1 - self._blocked_since >= STUCK_AFTER_S and not self._stopped:
                self._stopped = True
                readings.append(
                    EventReading(t1, "robot_stopped", {"reason": "blocked by an obstacle"})
                )
        elif self._cmd != (0.0, 0.0):
            self._blocked_since = None
        readings.extend(self._tilt_readings(t0, t1))
        readings.extend(self._home_switch(t1))
        readings.extend(self._scans_until(t1))
        if self._step_index % self._odom_every == 0:
            ox, oy, oyaw = base.odom
            readings.append(OdomReading(t1, ox, oy, oyaw, base.odom_v, base.odom_w))
            if self.gyro is not None:
                readings.append(ImuReading(t1, self.gyro.angle, self.gyro.rate))
        if self._step_index % self._gt_every == 0:
            readings.append(
                GroundTruthReading(
                    t1,
                    base.x,
                    base.y,
                    base.yaw,
                    base.true_v,
                    base.true_w,
                    st1.z,
                    st1.roll,
                    st1.pitch,
                )
            )
        readings.sort(key=receipt_time)
        return readings

    # -- internals -------------------------------------------------------------------------
    def _inject_faults(self, t0: float, t1: float) -> None:
        """Wheel-slip bursts and kidnaps of this step (sim.faults); odometry sees neither."""
        assert self.faults is not None
        self.base.burst_slip = self.faults.wheel_slip(t0)
        for dx, dy, dyaw in self.faults.kidnaps_between(t0, t1):
            self.base.x += dx
            self.base.y += dy
            self.base.yaw += dyaw
            self._clear_at = None
            self.stance = self._stance_here(self.base.x, self.base.y, self.base.yaw)
            self._apply_stance()

    def _stance_here(self, x: float, y: float, yaw: float) -> Stance:
        """The base standing at (x, y, yaw) with no history (the start, a kidnap)."""
        if self.terrain is None:
            zero = (0.0,) * 4
            return Stance(self.world.floor_z, 0.0, 0.0, zero, [(0.0, 0.0)] * 4, zero, zero)
        return self.terrain.stance(x, y, yaw, self.world.floor_z)

    def _apply_stance(self) -> None:
        """The base's tilt follows the committed stance (its planar motion depends on it)."""
        self.base.roll, self.base.pitch = self.stance.roll, self.stance.pitch

    def _blocked(self, x: float, y: float, yaw: float) -> bool:
        """Whether the base cannot move to the true pose (x, y, yaw): a step, a drop-off or too
        steep a floor under it (sim.terrain), or the world within its footprint. Leaves the stance
        it would have there in ``self._candidate``."""
        stance = self.stance
        if self.terrain is not None:
            stance = self.terrain.advance(self.stance, x, y, yaw)
            if stance.cause is not None:
                self._block_cause = stance.cause
                return True
            self._candidate = stance
        return self._collides(x, y, yaw, stance)

    def _collides(self, x: float, y: float, yaw: float, stance: Stance) -> bool:
        """Footprint test by ray fans at several heights in the body's plane (horizontal on a
        level floor).

        A test at (x, y) with clearance c also clears every position within half of
        (c - radius) of it, less what the body's change of z and tilt since then can move the
        fan's rays (its top ray's shift: ``h_max`` times the tilt change, the body's tilt times
        the heading change on a slope, plus the z change), so in the open the fan is cast only
        every few steps (on a level floor the margin is exactly the planar one).
        """
        r = self.config.robot
        z, roll, pitch = stance.z, stance.roll, stance.pitch
        if self._clear_at is not None:
            cx, cy, free, cz, croll, cpitch, cyaw = self._clear_at
            h_max = float(self._collision_heights[-1]) if len(self._collision_heights) else 0.0
            turn = (abs(roll) + abs(pitch)) * abs(yaw - cyaw) if roll or pitch else 0.0
            free = free - h_max * (abs(roll - croll) + abs(pitch - cpitch) + turn) - abs(z - cz)
            if free > 0.0 and (x - cx) ** 2 + (y - cy) ** 2 < free * free:
                return False
        # the body's roll and pitch are about its own axes: the fan's plane depends on the heading
        clearance = fan_clearance(
            self.world, (x, y, z), tilt_frame(roll, pitch, yaw), self._collision_heights
        )
        self._clear_at = (
            (x, y, 0.5 * (clearance - r.collision_radius), z, roll, pitch, yaw)
            if clearance > r.collision_radius
            else None
        )
        return clearance < r.collision_radius

    def _home_switch(self, t: float) -> list[Reading]:
        """The mount's home switch at 0 deg, checked once per physics step (the step period is at
        least two of them): when it closes, a driver that re-references resets its step count
        (only a faulty tilt can be off) and publishes the corrected angle at once."""
        tilt_cfg = self.config.tilt
        if not (
            tilt_cfg.enabled and tilt_cfg.rereference_at_home and isinstance(self.tilt, FaultyTilt)
        ):
            return []
        at_home = abs(float(self.tilt.angle_at(t))) < 0.5 * np.deg2rad(tilt_cfg.step_deg)
        out: list[Reading] = []
        if at_home and not self._at_home:
            corrected = self.tilt.rereference(t)
            if corrected:
                out.append(EventReading(t, "tilt_rereferenced", {"steps": corrected}))
                out.append(TiltReading(t, *self.tilt.state_at(t)))
                self._last_tilt_t = max(self._last_tilt_t, t)
        self._at_home = at_home
        return out

    def _tilt_readings(self, t0: float, t1: float) -> list[TiltReading]:
        """Every step in [t0, t1), plus a heartbeat whenever a publish period passes without one."""
        period = 1.0 / self.config.tilt.publish_rate_hz
        steps = self._step_times(t0, t1)
        out: list[TiltReading] = []
        last, i = self._last_tilt_t, 0
        while True:
            due = last + period
            if i < len(steps) and steps[i] <= due + 1e-9:
                t = float(steps[i])
                i += 1
            elif due < t1 - 1e-9:
                t = due
            else:
                break
            out.append(TiltReading(t, *self.tilt.state_at(t)))
            last = t
        self._last_tilt_t = last
        return out

    def _step_times(self, t0: float, t1: float) -> list[float]:
        """The stepper's step times in [t0, t1) (s): :meth:`NoddingTilt.step_times_between`,
        for a healthy mount in scalar arithmetic (the same operations on the same doubles, without
        numpy's per-call cost on the one or no step of a control period)."""
        tilt = self.tilt
        if type(tilt) is not NoddingTilt or not tilt.config.enabled:
            return [float(t) for t in tilt.step_times_between(t0, t1)]
        first, dt = tilt.first_step_s, tilt.step_interval
        k0 = max(math.ceil((t0 - first) / dt - 1e-9), 0)
        k1 = max(math.ceil((t1 - first) / dt - 1e-9), 0)
        return [first + j * dt for j in range(k0, k1)]

    def pose_at(self, times: np.ndarray) -> np.ndarray:
        """True planar poses (N, 3) = (x, y, yaw) at mission times (N,) within the kept segments."""
        return self.body_pose_at(times)[:, :3]

    def body_pose_at(self, times: np.ndarray) -> np.ndarray:
        """True poses (N, 6) = (x, y, yaw, z, roll, pitch) of base_link in the world (m, rad) at
        mission times (N,) s within the kept segments."""
        return np.column_stack(self._poses_at(times))

    def _poses_at(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x, y, yaw, z, roll, pitch), each (N,), of base_link at mission times (N,) s (m, rad);
        on a level stretch (every kept segment with roll = pitch = 0) roll and pitch are zeros."""
        seg = np.array(self._segments).T  # (12, S): one row per field of the segments
        t0 = seg[0]
        idx = np.clip(np.searchsorted(t0, times, side="right") - 1, 0, len(t0) - 1)
        dt = times - t0[idx]
        x, y, yaw = integrate_arc_batch(
            seg[1][idx], seg[2][idx], seg[3][idx], seg[4][idx], seg[5][idx], dt
        )
        f = np.clip(dt / self.dt, 0.0, 1.0)
        z0 = seg[6][idx]
        z = z0 + (seg[9][idx] - z0) * f
        if not (seg[7:9].any() or seg[10:12].any()):
            zero = np.zeros_like(z)
            return x, y, yaw, z, zero, zero
        roll0, pitch0 = seg[7][idx], seg[8][idx]
        roll = roll0 + (seg[10][idx] - roll0) * f
        pitch = pitch0 + (seg[11][idx] - pitch0) * f
        return x, y, yaw, z, roll, pitch

    def _scans_until(self, t_now: float) -> list[ScanReading]:
        cfg = self.config.lidar
        out: list[ScanReading] = []
        while (self._next_scan + 1) * cfg.scan_time <= t_now + 1e-12:
            t_scan = self._next_scan * cfg.scan_time
            self._next_scan += 1
            if self.faults is not None and self.faults.lidar_silent(t_scan, t_scan + cfg.scan_time):
                continue
            out.append(self._make_scan(t_scan))
        # keep only the motion that future scans can still need
        horizon = self._next_scan * cfg.scan_time - 2 * self.dt
        while len(self._segments) > 2 and self._segments[1][0] <= horizon:
            self._segments.popleft()
        return out

    def _make_scan(self, t_scan: float) -> ScanReading:
        cfg = self.config.lidar
        times = t_scan + self._beam_offsets
        poses = np.column_stack(self._poses_at(times))
        tilts = self.tilt.angle_at(times)
        beams = self._beams.lookup(tilts)  # whole steps: gathered, not recomputed (same bits)
        if beams is None:
            o_b, d_b = laser_rays_in_base(self.lidar.bearings, tilts, self.config.tilt)
            body: np.ndarray | None = (
                body_hit_distance(
                    o_b, d_b, self.config.robot.body_radius, self.config.robot.body_height
                )
                if cfg.see_robot_body
                else None
            )
        else:
            o_b, d_b, body = beams
        o_w, d_w = base_to_world(poses, o_b, d_b)
        ranges = self.lidar.measure(self.world, o_w, d_w, body if cfg.see_robot_body else None)
        intensities = np.where(np.isfinite(ranges), 47.0, 0.0).astype(np.float32)
        return ScanReading(
            t=t_scan,
            ranges=ranges,
            intensities=intensities,
            angle_min=self.lidar.angle_min,
            angle_increment=self.lidar.angle_increment,
            time_increment=cfg.time_increment,
            scan_time=cfg.scan_time,
            range_min=cfg.range_min,
            range_max=cfg.range_max,
        )
