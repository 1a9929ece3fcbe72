"""The simulated base on uneven ground (sim/terrain.py): it rests on the floor under its wheels
and casters, steps and drop-offs stop it, odometry measures along the slope, the lidar rides on
the tilted body, and a level floor gives exactly the planar model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from muqi_graph.config import MuqiConfig, noise_free
from muqi_graph.hardware.interface import (
    EventReading,
    GroundTruthReading,
    OdomReading,
    Reading,
    ScanReading,
)
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.terrain import Terrain, base_to_world, fan_clearance, floor_heights
from muqi_graph.sim.world import World

WALL_X = 7.0  # the enclosure's far wall, m


def profile_world(profile: list[tuple[float, float]], name: str = "test") -> World:
    """A floor strip (y in [-2, 2]) along the (x, z) polyline ``profile`` (a vertical drop where
    two points share x), inside a closed box x in [-3, 7], y in [-3, 3], z in [-1, 3]."""
    verts: list[tuple[float, float, float]] = []
    tris: list[tuple[int, int, int]] = []
    for (x0, z0), (x1, z1) in zip(profile[:-1], profile[1:], strict=True):
        k = len(verts)
        verts += [(x0, -2.0, z0), (x1, -2.0, z1), (x1, 2.0, z1), (x0, 2.0, z0)]
        tris += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
    lo, hi = np.array([-3.0, -3.0, -1.0]), np.array([WALL_X, 3.0, 3.0])
    k = len(verts)
    corners = [(a, b, c) for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]
    verts += corners
    for f in [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]:
        tris += [(k + f[0], k + f[1], k + f[2]), (k + f[0], k + f[2], k + f[3])]
    return World(
        name=name,
        vertices=np.array(verts, dtype=np.float64),
        triangles=np.array(tris, dtype=np.int32),
        start_pose=(-1.5, 0.0, 0.0),
    )


def ramp_world(angle_deg: float) -> World:
    """Level to x = 0, a ramp of ``angle_deg`` up to x = 2, level again beyond."""
    top = 2.0 * math.tan(math.radians(angle_deg))
    return profile_world([(-3.0, 0.0), (0.0, 0.0), (2.0, top), (WALL_X, top)])


def step_world(height: float) -> World:
    """A vertical step of ``height`` m (negative: down) at x = 0."""
    return profile_world([(-3.0, 0.0), (0.0, 0.0), (0.0, height), (WALL_X, height)])


def drive(
    world: World, seconds: float, v: float = 0.2, config: MuqiConfig | None = None
) -> tuple[SimulatedRobot, list[Reading]]:
    robot = SimulatedRobot(config or noise_free(MuqiConfig()), world)
    robot.command(v, 0.0)
    readings: list[Reading] = []
    while robot.now() < seconds - 1e-9 and not robot.stopped():
        readings.extend(robot.spin())
    return robot, readings


def truth(readings: list[Reading]) -> np.ndarray:
    """(N, 6) x, y, yaw, z, roll, pitch of the ground-truth readings."""
    return np.array(
        [
            (r.x, r.y, r.yaw, r.z, r.roll, r.pitch)
            for r in readings
            if isinstance(r, GroundTruthReading)
        ]
    )


def collisions(readings: list[Reading]) -> list[EventReading]:
    return [r for r in readings if isinstance(r, EventReading) and r.kind == "collision"]


@pytest.mark.parametrize("angle", [8.0, 15.0])
def test_on_a_ramp_the_pitch_is_the_ramp_angle_and_z_follows_the_floor(angle: float) -> None:
    world = ramp_world(angle)
    _, readings = drive(world, 25.0)
    gt = truth(readings)
    assert not collisions(readings)
    assert gt[-1, 0] > 2.5  # climbed the whole ramp
    tan = math.tan(math.radians(angle))
    on = (gt[:, 0] > 0.2) & (gt[:, 0] < 1.8)  # every contact on the ramp
    assert on.sum() > 50
    assert np.degrees(np.abs(-gt[on, 5] - math.radians(angle))).max() < 0.2  # nose up: < 0
    assert np.abs(gt[on, 3] - gt[on, 0] * tan).max() < 1e-6
    assert np.abs(gt[on, 4]).max() < 1e-9
    level = gt[:, 0] < -0.2
    assert np.all(gt[level, 3] == 0.0) and np.all(gt[level, 5] == 0.0)
    top = gt[:, 0] > 2.2
    assert np.allclose(gt[top, 3], 2.0 * tan, atol=1e-9) and np.all(np.abs(gt[top, 5]) < 1e-9)


def test_the_horizontal_speed_on_a_slope_is_v_cos_slope() -> None:
    world = ramp_world(15.0)
    _, readings = drive(world, 25.0, v=0.1)
    gt = truth(readings)
    on = np.flatnonzero((gt[:, 0] > 0.3) & (gt[:, 0] < 1.7))
    dx = np.diff(gt[on, 0])
    assert np.allclose(dx, 0.1 * 0.02 * math.cos(math.radians(15.0)), rtol=1e-6)


def test_odometry_measures_the_distance_along_the_slope() -> None:
    world = ramp_world(15.0)
    _, readings = drive(world, 20.0)
    gt = truth(readings)
    odom = np.array([(r.x, r.y) for r in readings if isinstance(r, OdomReading)])
    d_odom = np.sum(np.hypot(*np.diff(odom, axis=0).T))
    d_3d = np.sum(np.linalg.norm(np.diff(gt[:, [0, 1, 3]], axis=0), axis=1))
    d_plan = np.sum(np.hypot(*np.diff(gt[:, :2], axis=0).T))
    assert d_3d > d_plan + 0.05  # the ramp is in the run: its length differs from the plan's
    assert abs(d_odom - d_3d) < 2e-3 * d_3d


@pytest.mark.parametrize(("height", "stops"), [(0.03, True), (0.01, False), (-0.03, True)])
def test_a_step_up_or_down_beyond_12_mm_stops_the_base(height: float, stops: bool) -> None:
    robot, readings = drive(step_world(height), 15.0)
    hits = collisions(readings)
    gt = truth(readings)
    if stops:
        # as at a wall: blocked, it creeps on at the ramped-up speed until blocked again
        assert hits and {h.data["cause"] for h in hits} == {"step" if height > 0 else "drop-off"}
        assert robot.stopped()
        # stopped with its front caster (x + 0.115) at the edge
        assert -0.13 < gt[-1, 0] <= -0.115
        assert np.all(gt[:, 3] == 0.0)
    else:
        assert not hits and gt[-1, 0] > 1.0
        assert gt[-1, 3] == pytest.approx(height)


def test_a_drop_off_ahead_stops_the_base() -> None:
    # the floor ends at x = 0: below it the box's bottom, 1 m down
    robot, readings = drive(profile_world([(-3.0, 0.0), (0.0, 0.0)]), 15.0)
    hits = collisions(readings)
    assert hits and {h.data["cause"] for h in hits} == {"drop-off"} and robot.stopped()
    assert -0.13 < truth(readings)[-1, 0] <= -0.115


def test_a_slope_steeper_than_the_limit_stops_the_base() -> None:
    _, readings = drive(ramp_world(30.0), 15.0)
    assert collisions(readings)
    assert truth(readings)[-1, 0] < 0.5


def test_floor_heights_are_the_planes_exactly() -> None:
    world = ramp_world(10.0)
    xy = np.array([[-1.0, 0.3], [0.5, -0.7], [1.5, 1.2], [4.0, 0.0]])
    z = floor_heights(world, xy, 2.0)
    expect = np.clip(xy[:, 0], 0.0, 2.0) * math.tan(math.radians(10.0))
    assert np.abs(z - expect).max() < 1e-12
    assert z[0] == 0.0
    assert floor_heights(world, np.array([[20.0, 0.0]]), 2.0)[0] == -np.inf


def test_base_to_world_is_the_full_pose_and_exactly_planar_when_level() -> None:
    rng = np.random.default_rng(0)
    n = 50
    pose = np.column_stack(
        [
            rng.uniform(-5, 5, n),
            rng.uniform(-5, 5, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-1, 1, n),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(-0.3, 0.3, n),
        ]
    )
    o_b = rng.normal(size=(n, 3))
    d_b = rng.normal(size=(n, 3))
    d_b /= np.linalg.norm(d_b, axis=1, keepdims=True)
    o_w, d_w = base_to_world(pose, o_b, d_b)
    R = Rotation.from_euler("ZYX", pose[:, [2, 5, 4]]).as_matrix()
    assert np.allclose(o_w, pose[:, [0, 1, 3]] + np.einsum("nij,nj->ni", R, o_b), atol=1e-12)
    assert np.allclose(d_w, np.einsum("nij,nj->ni", R, d_b), atol=1e-12)
    pose[:, 4:] = 0.0
    o_w, d_w = base_to_world(pose, o_b, d_b)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    # the planar transform as the simulator wrote it before the terrain: equal bit for bit
    assert np.array_equal(o_w[:, 0], pose[:, 0] + c * o_b[:, 0] - s * o_b[:, 1])
    assert np.array_equal(o_w[:, 1], pose[:, 1] + s * o_b[:, 0] + c * o_b[:, 1])
    assert np.array_equal(o_w[:, 2], pose[:, 3] + o_b[:, 2])
    assert np.array_equal(
        d_w[:, :2], np.column_stack([c * d_b[:, 0] - s * d_b[:, 1], s * d_b[:, 0] + c * d_b[:, 1]])
    )


def test_a_level_beam_of_the_pitched_body_hits_the_wall_at_the_expected_range() -> None:
    angle = 12.0
    cfg = noise_free(MuqiConfig())
    cfg = cfg.model_copy(
        update={
            "tilt": cfg.tilt.model_copy(update={"enabled": False}),
            "lidar": cfg.lidar.model_copy(update={"range_max": 12.0}),
        }
    )
    robot, readings = drive(ramp_world(angle), 14.0, v=0.2, config=cfg)
    gt_t = np.array([r.t for r in readings if isinstance(r, GroundTruthReading)])
    gt = truth(readings)
    i = int(np.argmin(np.abs(robot.lidar.bearings)))  # bearing 0: straight ahead
    h = cfg.tilt.motor_offset[2] + cfg.tilt.laser_offset  # the laser on base_link's z axis
    checked = 0
    for r in readings:
        if not isinstance(r, ScanReading):
            continue
        x = float(np.interp(r.t + i * r.time_increment, gt_t, gt[:, 0]))
        if not 0.3 < x < 1.5:  # the whole base on the ramp
            continue
        pitch = -math.radians(angle)
        # the laser's origin is h up the tilted body's z axis; its level beam rises at the angle
        expected = (WALL_X - (x + h * math.sin(pitch))) / math.cos(pitch)
        assert float(r.ranges[i]) == pytest.approx(expected, abs=2e-4)
        checked += 1
    assert checked >= 20


def test_a_level_floor_gives_exactly_the_planar_model() -> None:
    world = profile_world([(-3.0, 0.0), (WALL_X, 0.0)])
    cfg = MuqiConfig()
    terrain = Terrain(world, cfg.robot, cfg.sim.terrain)
    s = terrain.stance(0.3, -0.2, 0.7, 0.0)
    assert (s.z, s.roll, s.pitch) == (0.0, 0.0, 0.0)
    assert math.copysign(1.0, s.z) == 1.0 and math.copysign(1.0, s.pitch) == 1.0
    heights = np.array([0.05, 0.12, 0.2, 0.3, 0.45])
    assert fan_clearance(world, (0.3, -0.2, 0.0), np.eye(3), heights) == (
        world.horizontal_clearance(0.3, -0.2, heights)
    )

    def run(enabled: bool) -> tuple[list[np.ndarray], np.ndarray]:
        c = cfg.model_copy(
            update={
                "sim": cfg.sim.model_copy(
                    update={"terrain": cfg.sim.terrain.model_copy(update={"enabled": enabled})}
                )
            }
        )
        robot = SimulatedRobot(c, world)
        out: list[Reading] = []
        for k in range(300):
            robot.command(0.3, 0.8 * math.sin(0.02 * k))
            out.extend(robot.spin())
        return [r.ranges for r in out if isinstance(r, ScanReading)], truth(out)

    scans_t, gt_t = run(True)
    scans_f, gt_f = run(False)
    assert len(scans_t) == 60 and all(
        np.array_equal(a, b) for a, b in zip(scans_t, scans_f, strict=True)
    )
    assert np.array_equal(gt_t, gt_f) and np.all(gt_t[:, 3:] == 0.0)


@pytest.mark.parametrize("angle", [0.0, 8.0])
def test_the_recorded_odom_origin_is_at_the_start_stance(tmp_path, angle: float) -> None:
    """mission_start's T_world_odom z is base_link's height at the start: the floor under the
    wheels on a slope, exactly world.floor_z on a level floor."""
    import json

    from muqi_graph.io.bag import iter_messages
    from muqi_graph.io.ros_messages import deserialize
    from muqi_graph.mission.simulate import run_mission

    rise = math.tan(math.radians(angle))
    # the start (x = -1.5) is 1 m up a slope that begins at x = -2.5
    world = profile_world([(-3.0, 0.0), (-2.5, 0.0), (0.0, 2.5 * rise), (WALL_X, 2.5 * rise)])
    cfg = noise_free(MuqiConfig())
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"duration_s": 0.2})})
    run_mission(cfg, world, [], tmp_path / "bag")
    start = next(
        json.loads(deserialize(m.raw, m.msgtype).data)
        for m in iter_messages(tmp_path / "bag", ["/muqi/events"])
    )
    assert start["kind"] == "mission_start"
    z = start["T_world_odom"]["z"]
    if angle == 0.0:
        assert z == world.floor_z == 0.0
    else:
        assert z == pytest.approx(1.0 * rise, abs=1e-9) and z != world.floor_z


@pytest.mark.parametrize("angle", [8.0, 15.0])
def test_driving_down_a_ramp_is_not_a_collision(angle: float) -> None:
    """The collision fan lies in the body's plane for any heading (it once ignored the heading:
    facing downhill, its rays dipped into the ramp and stopped the base)."""
    world = ramp_world(angle)
    world.start_pose = (5.0, 0.0, math.pi)  # on the upper level, facing down the ramp
    world.floor_z = 2.0 * math.tan(math.radians(angle))  # the start's floor
    _, readings = drive(world, 30.0)
    gt = truth(readings)
    assert not collisions(readings)
    assert gt[-1, 0] < -0.5  # came all the way down
    on = (gt[:, 0] > 0.2) & (gt[:, 0] < 1.8)
    assert np.degrees(np.abs(gt[on, 5] - math.radians(angle))).max() < 0.2  # nose down: > 0


def test_the_flat_built_in_worlds_skip_the_contact_rays_and_the_ramp_does_not() -> None:
    # a level floor gives exactly the planar model (the test above), so the flat built-in worlds
    # need no terrain; the ramp and every mesh file keep it
    from muqi_graph.sim.world import builtin_world
    from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES

    cfg = MuqiConfig()
    for name in BUILTIN_WORLD_NAMES:
        world = builtin_world(name)
        assert world.flat_floor
        assert SimulatedRobot(cfg, world).terrain is None
    ramp = builtin_world("ramp")
    assert not ramp.flat_floor
    assert SimulatedRobot(cfg, ramp).terrain is not None
    assert not profile_world([(-3.0, 0.0), (WALL_X, 0.0)]).flat_floor
