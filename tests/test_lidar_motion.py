"""A mission without wheel odometry: the bag read without it, and the lidar's own motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from muqi_graph.backend.ingest import PoseStream, read_mission
from muqi_graph.backend.lidar_motion import estimate_spread, stood_still, voxel_keep
from muqi_graph.backend.pipeline import process_mission
from muqi_graph.backend.settings import IngestConfig, LidarMotionConfig
from muqi_graph.config import MuqiConfig
from muqi_graph.errors import BagError
from muqi_graph.eval.backend_metrics import backend_metrics
from muqi_graph.geometry import se3_exp, se3_log
from muqi_graph.io.bag_filter import FilterSpec, filter_bag


def test_se3_exp_and_log_are_inverse() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        xi = np.concatenate([rng.normal(0, 1.0, 3), rng.normal(0, 0.8, 3)])
        T = se3_exp(xi)
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.allclose(se3_log(T), xi, atol=1e-9)
    assert np.allclose(se3_exp(np.zeros(6)), np.eye(4))


def test_voxel_keep_keeps_one_point_per_cell() -> None:
    pts = np.array([[0.01, 0.01, 0.0], [0.02, 0.03, 0.0], [0.12, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    assert voxel_keep(pts, 0.1).tolist() == [0, 2, 3]


@pytest.fixture(scope="module")
def no_odometry_bag(corridor_bag, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("no_odom") / "bag"
    filter_bag(corridor_bag[0], out, FilterSpec(drop=("/odom", "/tf")))
    return out


def test_a_bag_without_odometry_is_read_without_it(no_odometry_bag: Path) -> None:
    m = read_mission(no_odometry_bag)
    assert not m.wheel_odometry
    assert any("no wheel odometry (/odom not in the bag)" in n for n in m.notes)
    # the placeholder stands still over the whole mission
    assert m.odom.t[0] == m.scans.t[0] and m.odom.t[-1] >= m.scans.t[-1]
    assert np.allclose(m.odom.xyz, 0.0)
    assert m.imu is not None and m.imu.topic == "/imu" and len(m.imu.t) > 100


def test_odometry_none_is_read_without_it_even_where_the_bag_has_it(corridor_bag) -> None:
    m = read_mission(corridor_bag[0], IngestConfig(odom_topic=None))
    assert not m.wheel_odometry
    assert any("ingest.odom_topic is none" in n for n in m.notes)


def test_a_misnamed_odometry_topic_is_an_error_naming_the_bags(corridor_bag) -> None:
    with pytest.raises(BagError, match=r"topic /wheels: not in the bag \(Odometry topics: /odom\)"):
        read_mission(corridor_bag[0], IngestConfig(odom_topic="/wheels"))


def test_a_configured_imu_topic_that_is_missing_is_an_error(corridor_bag) -> None:
    with pytest.raises(BagError, match=r"topic /imu2: not in the bag, expected sensor_msgs"):
        read_mission(corridor_bag[0], IngestConfig(imu_topic="/imu2"))


@pytest.fixture(scope="module")
def basement_without_wheels(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """90 s of the basement survey at the survey speed (0.1 m/s), /odom and /tf dropped."""
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world
    from tests.conftest import short_config

    tmp = tmp_path_factory.mktemp("basement_no_odom")
    run_mission(
        short_config(90.0, controller={"cruise_speed": 0.1}),
        load_world("basement"),
        None,
        tmp / "bag",
    )
    filter_bag(tmp / "bag", tmp / "foreign", FilterSpec(drop=("/odom", "/tf")))
    return tmp / "foreign"


@pytest.mark.slow
def test_the_lidar_and_the_gyro_follow_the_base_without_wheels(
    basement_without_wheels: Path,
) -> None:
    result = process_mission(str(basement_without_wheels), MuqiConfig())
    acc = backend_metrics(result)["accuracy"]
    assert result.mission.imu is not None
    assert not result.mission.wheel_odometry
    assert not result.mission.standing
    # measured 0.026 m (9 m of path, seed 0); standing still would be metres
    assert acc["sweep_ate_optimized"]["rmse"] < 0.15


def test_a_missing_imu_topic_on_the_command_line_is_one_line(
    corridor_bag, tmp_path, capsys
) -> None:
    from tests.test_process_cli import run

    out = tmp_path / "run"
    cmd = ["process", str(corridor_bag[0]), "-o", str(out), "--imu-topic", "/nope", "--no-recon"]
    code, _, err = run(cmd, capsys)
    assert code == 3 and "topic /nope: not in the bag" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def _turning_gyro() -> PoseStream:
    """A rotation stream: yaw 0 until 4 s, then a quarter turn by 6 s, held to 10 s."""
    t = np.linspace(0.0, 10.0, 201)
    yaw = np.clip((t - 4.0) / 2.0, 0.0, 1.0) * np.pi / 2
    q = np.c_[np.zeros((len(t), 2)), np.sin(yaw / 2), np.cos(yaw / 2)]
    return PoseStream(t, np.zeros((len(t), 3)), q, "odom")


def test_the_prediction_drives_forward_through_the_gyros_turn() -> None:
    from types import SimpleNamespace

    from muqi_graph.backend.lidar_motion import _predict, _velocity

    sweep = SimpleNamespace(t_start=0.0, t_end=10.0)
    gyro = _turning_gyro()
    velocity = np.r_[0.2, 0.0, 0.0, 0.0, 0.0, 0.0]  # 0.2 m/s forward in base_link
    knots = _predict(np.eye(4), velocity, sweep, 10, gyro)  # type: ignore[arg-type]
    # 4 s along x, the turn's 2 s on a quarter circle, 4 s along y
    assert np.allclose(knots[4][:3, 3], [0.8, 0.0, 0.0], atol=1e-6)
    arc = 0.4 * 2 / np.pi  # the quarter circle's radius: 0.4 m of arc
    assert np.allclose(knots[10][:3, 3], [0.8 + arc, arc + 0.8, 0.0], atol=2e-3)
    # without the gyro the same velocity is the correction's own twist: straight on
    straight = _predict(np.eye(4), velocity, sweep, 10)  # type: ignore[arg-type]
    assert np.allclose(straight[10][:3, 3], [2.0, 0.0, 0.0], atol=1e-9)
    # and the velocity read back from the knots is the one they were made with
    assert np.allclose(_velocity(knots, sweep, gyro), velocity, atol=1e-3)  # type: ignore[arg-type]


def test_the_share_on_the_map_counts_points_within_five_cm_of_its_planes() -> None:
    from muqi_graph.backend.lidar_motion import LocalMap, _on_map

    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, (4000, 2)), np.zeros(4000)]
    local = LocalMap(voxel=0.05, radius=10.0)
    local.add(floor, np.zeros(3))
    on = np.c_[rng.uniform(-1, 1, (200, 2)), np.full(200, 0.02)]
    assert _on_map(on, local) == 1.0
    off = on + [0.0, 0.0, 0.08]  # 10 cm above the floor: near it, not on it
    assert _on_map(off, local) == 0.0
    assert _on_map(np.vstack([on, off]), local) == 0.5


def _sweeps_without_wheels(bag: Path, tmp: Path | None = None, tilt: bool = True) -> list:
    from muqi_graph.backend.ingest import extrinsics
    from muqi_graph.backend.sweeps import assemble_sweeps

    cfg = MuqiConfig()
    if tmp is not None and not (tmp / "foreign").exists():
        filter_bag(bag, tmp / "foreign", FilterSpec(drop=("/odom", "/tf")))
    if tmp is not None:
        bag = tmp / "foreign"
    mission = read_mission(bag, IngestConfig() if tilt else IngestConfig(tilt_topic=None))
    T_base_motor, laser_offset, _ = extrinsics(mission, cfg.sweeps, cfg.ingest.base_frame)
    return assemble_sweeps(mission, T_base_motor, laser_offset, cfg.sweeps)[0]


def test_a_rig_stood_when_no_sweep_fits_better_elsewhere(tmp_path: Path) -> None:
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world
    from tests.conftest import short_config

    run_mission(short_config(25.0), load_world("basement"), [], tmp_path / "bag")
    cfg = LidarMotionConfig()
    sweeps = _sweeps_without_wheels(tmp_path / "bag", tmp_path)
    stood, reach, turn = stood_still(sweeps, cfg)
    assert len(sweeps) >= 3
    assert stood and reach < 0.02 and turn < 0.2
    assert not stood_still(sweeps, cfg.model_copy(update={"standing_radius_m": 0.0}))[0]
    # taken as a 2D lidar, every surface of the map faces up or down: a fit cannot move in the
    # scan plane, so standing cannot be told from driving
    flat = _sweeps_without_wheels(tmp_path / "bag", tmp_path, tilt=False)
    assert len(flat) >= 3 and not stood_still(flat, cfg)[0]


def test_the_estimates_spread_is_from_its_mean_and_its_first_heading() -> None:
    t = np.arange(5, dtype=float)
    xyz = np.c_[[0.0, 0.02, -0.02, 0.0, 0.0], np.zeros((5, 2))]
    yaw = np.radians([0.0, 0.5, 1.0, 0.5, 0.0])
    q = np.c_[np.zeros((5, 2)), np.sin(yaw / 2), np.cos(yaw / 2)]
    reach, turn = estimate_spread(PoseStream(t, xyz, q, "odom"))
    assert reach == pytest.approx(0.02) and turn == pytest.approx(1.0)


def test_a_rig_that_drove_did_not_stand(basement_without_wheels: Path) -> None:
    stood, reach, _ = stood_still(
        _sweeps_without_wheels(basement_without_wheels), LidarMotionConfig()
    )
    assert not stood and reach > 0.08


@pytest.mark.parametrize("drop", [("/odom", "/tf"), ("/odom", "/tf", "/imu")])
def test_a_standing_rig_without_wheels_is_held_at_one_pose(tmp_path: Path, drop) -> None:
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world
    from tests.conftest import short_config

    run_mission(short_config(25.0), load_world("basement"), [], tmp_path / "bag")
    filter_bag(tmp_path / "bag", tmp_path / "foreign", FilterSpec(drop=drop))
    result = process_mission(str(tmp_path / "foreign"), MuqiConfig())
    assert result.mission.standing
    assert any("stood still" in note for note in result.mission.notes)
    metrics = backend_metrics(result)
    assert metrics["standing"] and not metrics["wheel_odometry"]
    # measured 0.0000 m with and without the IMU; the lidar's own estimate of the same rig
    # wanders 1-4 cm with the IMU, metres without
    assert metrics["accuracy"]["sweep_ate_optimized"]["rmse"] < 0.003
