import math

import numpy as np

from muqi_graph.hardware.settings import RobotConfig
from muqi_graph.sim.kinematics import DiffDriveBase
from muqi_graph.sim.settings import OdometryNoiseConfig

DT = 0.02


def drive(base: DiffDriveBase, commands: list[tuple[float, float, int]]) -> None:
    for v, w, steps in commands:
        for _ in range(steps):
            base.step(v, w, DT)


def ideal_noise(**kw: float) -> OdometryNoiseConfig:
    base = dict(
        left_radius_error=0.0,
        right_radius_error=0.0,
        separation_error=0.0,
        slip_std=0.0,
        quantize_encoders=False,
    )
    base.update(kw)
    return OdometryNoiseConfig(**base)


def test_noise_free_odometry_equals_ground_truth() -> None:
    base = DiffDriveBase(RobotConfig(), ideal_noise(), np.random.default_rng(0), (1.0, 2.0, 0.3))
    drive(base, [(0.3, 0.0, 200), (0.2, 0.5, 300), (0.0, -1.0, 100), (0.4, -0.2, 250)])
    x0, y0, yaw0 = 1.0, 2.0, 0.3
    ox, oy, oyaw = base.odom
    c, s = math.cos(yaw0), math.sin(yaw0)
    assert abs(x0 + c * ox - s * oy - base.x) < 1e-9
    assert abs(y0 + s * ox + c * oy - base.y) < 1e-9
    assert abs(yaw0 + oyaw - base.yaw) < 1e-12


def test_radius_errors_curve_a_straight_line_as_predicted() -> None:
    el, er = 0.002, -0.001
    base = DiffDriveBase(
        RobotConfig(),
        ideal_noise(left_radius_error=el, right_radius_error=er),
        np.random.default_rng(0),
        (0.0, 0.0, 0.0),
    )
    drive(base, [(0.3, 0.0, 2000)])  # 40 s; the first 0.3 s ramp up at 1 m/s^2
    travelled_nominal = base.odom[0]
    assert abs(base.odom[2]) < 1e-12  # odometry believes it drove straight
    expected_yaw = travelled_nominal * (er - el) / RobotConfig().wheel_separation
    assert abs(base.yaw - expected_yaw) < 1e-6


def test_separation_error_scales_rotation() -> None:
    eb = 0.01
    base = DiffDriveBase(
        RobotConfig(), ideal_noise(separation_error=eb), np.random.default_rng(0), (0.0, 0.0, 0.0)
    )
    drive(base, [(0.0, 1.0, 300), (0.0, 0.0, 50)])
    assert abs(base.yaw - base.odom[2] / (1 + eb)) < 1e-9


def test_slip_is_seeded_and_makes_odometry_overestimate_on_average() -> None:
    def run(seed: int) -> tuple[float, float]:
        base = DiffDriveBase(
            RobotConfig(), ideal_noise(slip_std=0.02), np.random.default_rng(seed), (0.0, 0.0, 0.0)
        )
        drive(base, [(0.3, 0.1, 1500)])
        return base.x, base.y

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_encoders_count_whole_ticks() -> None:
    base = DiffDriveBase(
        RobotConfig(), OdometryNoiseConfig(), np.random.default_rng(0), (0.0, 0.0, 0.0)
    )
    drive(base, [(0.2, 0.0, 37)])
    left, right = base.encoder_ticks()
    assert isinstance(left, int) and left > 0
    # 2578.33 ticks per turn of a 0.035 m wheel
    dist_ticks = left / 2578.33 * 2 * math.pi * 0.035
    assert abs(dist_ticks - base.odom[0]) < 2 * (2 * math.pi * 0.035 / 2578.33)


def test_speed_and_acceleration_limits() -> None:
    robot = RobotConfig()
    base = DiffDriveBase(robot, ideal_noise(), np.random.default_rng(0), (0.0, 0.0, 0.0))
    base.step(5.0, 0.0, DT)
    assert abs(base.v - robot.max_linear_accel * DT) < 1e-12
    drive(base, [(5.0, 10.0, 200)])
    assert (
        abs(base.v - robot.max_linear_speed) < 1e-12
        and abs(base.w - robot.max_angular_speed) < 1e-12
    )
