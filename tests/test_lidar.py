import numpy as np
import pytest

from muqi_graph.hardware.settings import LidarConfig, TiltConfig
from muqi_graph.sim.lidar import RPLidarSim, body_hit_distance, laser_rays_in_base
from muqi_graph.sim.world import load_world


@pytest.fixture(scope="module")
def box():
    return load_world("box")


def rays_to_wall(n: int, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """n identical rays from the box centre straight at a wall ``distance`` away (+x)."""
    origins = np.tile([0.44 - distance, 0.0, 0.3], (n, 1))
    dirs = np.tile([1.0, 0.0, 0.0], (n, 1))
    return origins, dirs


def test_range_noise_grows_with_range_as_configured(box) -> None:
    cfg = LidarConfig(random_dropout=0.0)
    lidar = RPLidarSim(cfg, np.random.default_rng(0))
    o, d = rays_to_wall(20000, 0.4)
    r = lidar.measure(box, o, d).astype(np.float64)
    assert abs(r.mean() - 0.4) < 3 * 0.002 / np.sqrt(len(r)) + 1e-6
    assert abs(r.std() - cfg.range_noise_near * 0.4) < 0.05 * cfg.range_noise_near * 0.4


def test_invalid_returns_follow_rep117(box) -> None:
    lidar = RPLidarSim(
        LidarConfig(range_noise_near=0, range_noise_far=0, random_dropout=0),
        np.random.default_rng(0),
    )
    o, d = rays_to_wall(1, 0.1)  # closer than range_min 0.15
    assert lidar.measure(box, o, d)[0] == -np.inf
    far = load_world("corridor")
    o = np.array([[0.0, 0.0, 1.0]])
    d = np.array([[1.0, 0.0, 0.0]])  # the far end wall is 19 m away: beyond 6 m
    assert far.cast(o, d)[0][0] > 6.0
    assert lidar.measure(far, o, d)[0] == np.inf


def test_grazing_returns_drop_out() -> None:
    import trimesh

    from muqi_graph.sim.world import World

    cube = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    room = World(
        "cube", np.asarray(cube.vertices), np.asarray(cube.faces, dtype=np.int32), (0.0, 0.0, 0.0)
    )
    lidar = RPLidarSim(
        LidarConfig(random_dropout=0.0, grazing_dropout=1.0), np.random.default_rng(0)
    )
    n = 4000
    o = np.tile([0.0, 0.0, -9.8], (n, 1))  # 0.2 m above the floor at z = -10
    down = np.deg2rad(3.0)  # 3 degrees below horizontal: hits the floor 3.8 m away, grazing
    grazing = np.tile([np.cos(down), 0.0, -np.sin(down)], (n, 1))
    frontal = np.tile([0.0, 0.0, -1.0], (n, 1))
    assert np.all(np.isfinite(room.cast(o, grazing)[0]))
    lost_grazing = np.mean(~np.isfinite(lidar.measure(room, o, grazing)))
    lost_frontal = np.mean(~np.isfinite(lidar.measure(room, o, frontal)))
    # cos(incidence) = sin(3 deg) = 0.052: dropout probability 1 - 0.052 / 0.17 = 0.69
    assert lost_frontal == 0.0 and abs(lost_grazing - (1 - np.sin(down) / 0.17)) < 0.03


def test_beams_pointing_down_hit_the_robot_body() -> None:
    tilt = TiltConfig()
    bearings = np.array([0.0, np.pi])
    o, d = laser_rays_in_base(bearings, np.deg2rad(np.array([88.0, 88.0])), tilt)
    # tilted +88 deg about y: bearing 0 points nearly straight down onto the body's top
    dist = body_hit_distance(o, d, radius=0.177, height=0.12)
    assert np.isfinite(dist[0]) and abs(o[0, 2] + dist[0] * d[0, 2] - 0.12) < 1e-12
    assert not np.isfinite(dist[1])  # bearing pi points up


def test_level_beam_geometry_matches_the_thesis_transform() -> None:
    tilt = TiltConfig(motor_offset=(0.1, 0.0, 0.25), laser_offset=0.04)
    o, d = laser_rays_in_base(np.array([0.3]), np.array([0.5]), tilt)
    # T = T_base_motor R_y(phi) T_z(d): origin and direction by explicit matrices
    c, s = np.cos(0.5), np.sin(0.5)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    assert np.allclose(o[0], np.array([0.1, 0.0, 0.25]) + Ry @ [0, 0, 0.04])
    assert np.allclose(d[0], Ry @ [np.cos(0.3), np.sin(0.3), 0.0])
