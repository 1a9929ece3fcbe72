"""The IMU's axes turned into base_link's by /tf_static (backend/ingest.py)."""

from __future__ import annotations

import numpy as np

from muqi_graph.backend.ingest import imu_mounting, static_chain
from muqi_graph.geometry import matrix_from_quat, transform


def _rot_x(deg: float) -> np.ndarray:
    h = np.deg2rad(deg) / 2
    return matrix_from_quat(np.sin(h), 0.0, 0.0, np.cos(h))


def test_a_chain_of_static_transforms_is_followed_either_way() -> None:
    static = {
        ("base_link", "mount"): transform(_rot_x(90.0), (0.1, 0.0, 0.2)),
        ("imu_link", "mount"): transform(np.eye(3), (0.0, 0.05, 0.0)),  # stated the other way
    }
    T = static_chain(static, "base_link", "imu_link")
    assert T is not None
    expected = static[("base_link", "mount")] @ np.linalg.inv(static[("imu_link", "mount")])
    assert np.allclose(T, expected)
    assert static_chain(static, "base_link", "nowhere") is None
    assert np.allclose(static_chain(static, "mount", "mount"), np.eye(4))  # type: ignore[arg-type]


def test_an_imu_mounted_on_its_side_gives_the_yaw_rate_about_base_links_z() -> None:
    # the IMU's y axis points up: a yaw of the base is a rate about the IMU's y
    static = {("base_link", "imu_link"): transform(_rot_x(90.0), (0.0, 0.0, 0.1))}
    notes: list[str] = []
    R = imu_mounting(static, "base_link", "imu_link", "/imu", notes)
    rate_in_imu = np.array([0.0, 0.5, 0.0])
    assert np.allclose(R @ rate_in_imu, [0.0, 0.0, 0.5])
    assert notes == ["/imu: rates turned from imu_link into base_link (/tf_static)"]


def test_an_imu_frame_without_a_chain_is_taken_as_base_link_and_said() -> None:
    notes: list[str] = []
    assert np.array_equal(imu_mounting({}, "base_link", "imu_link", "/imu", notes), np.eye(3))
    assert "is not joined to base_link by /tf_static" in notes[0]
    assert np.array_equal(imu_mounting({}, "base_link", "base_link", "/imu", []), np.eye(3))
    assert np.array_equal(imu_mounting({}, "base_link", "", "/imu", []), np.eye(3))


def test_a_leading_slash_names_the_same_frame() -> None:
    # ROS 1 bags often write "/imu_link" in the messages and "imu_link" in /tf_static
    static = {("base_link", "imu_link"): transform(_rot_x(90.0), (0.0, 0.0, 0.1))}
    notes: list[str] = []
    R = imu_mounting(static, "base_link", "/imu_link", "/imu", notes)
    assert np.allclose(R, _rot_x(90.0))
    assert "rates turned from /imu_link" in notes[0]
    assert np.array_equal(imu_mounting({}, "base_link", "/base_link", "/imu", []), np.eye(3))
    slashed = {("/base_link", "/imu_link"): static[("base_link", "imu_link")]}
    T = static_chain(slashed, "base_link", "imu_link")
    assert T is not None and np.allclose(T, static[("base_link", "imu_link")])


def _rig_bag(path, imu_frame: str, tf_child: str):  # noqa: ANN001, ANN202
    """2 s of a rig with scans, odometry, an IMU in ``imu_frame`` turning 0.5 rad/s about its own
    y axis (up: mounted on its side) and /tf_static base_link -> ``tf_child`` (that mounting)."""
    from muqi_graph.io import ros_messages as rm
    from muqi_graph.io.bag import BagWriter

    w = BagWriter(path)
    for topic, ty in (
        ("/scan", rm.LASER_SCAN),
        ("/odom", rm.ODOMETRY),
        ("/imu", rm.IMU),
        ("/tf_static", rm.TF_MESSAGE),
    ):
        w.add_topic(topic, ty)
    t0 = 1_000_000_000
    h = np.deg2rad(90.0) / 2
    mount = rm.transform_stamped(
        t0, "base_link", tf_child, (0.0, 0.0, 0.1), (np.sin(h), 0, 0, np.cos(h))
    )
    w.write("/tf_static", t0, rm.tf_message([mount]))
    for i in range(40):  # 20 Hz
        t = t0 + i * 50_000_000
        w.write("/imu", t, rm.imu(t, imu_frame, (0, 0, 0, 1), (0.0, 0.5, 0.0), (0.0, 0.0, 9.81)))
        w.write(
            "/odom", t, rm.odometry(t, "odom", "base_link", (0.01 * i, 0, 0), (0, 0, 0, 1), 0, 0)
        )
        if i % 4 == 0:
            r = np.full(180, 3.0, dtype=np.float32)
            w.write("/scan", t, rm.laser_scan(t, "laser", -1.57, 0.0175, 0, 0.2, 0.1, 8, r, r))
    return w.close()


def test_read_mission_turns_the_rates_of_an_imu_on_its_side_into_base_link(tmp_path) -> None:  # noqa: ANN001
    from muqi_graph.backend.ingest import read_mission

    for name, imu_frame, tf_child in (
        ("plain", "imu_link", "imu_link"),
        ("slashed", "/imu_link", "imu_link"),  # ROS 1 style in the messages only
    ):
        mission = read_mission(_rig_bag(tmp_path / name, imu_frame, tf_child))
        assert mission.imu is not None
        assert np.allclose(mission.imu.gyro, [0.0, 0.0, 0.5], atol=1e-9), name
        assert any("rates turned from" in n for n in mission.notes), mission.notes
    # without the mounting the rates stay as measured, and the summary says why
    mission = read_mission(_rig_bag(tmp_path / "unjoined", "imu_link", "elsewhere"))
    assert mission.imu is not None and np.allclose(mission.imu.gyro, [0.0, 0.5, 0.0])
    assert any("is not joined to base_link" in n for n in mission.notes)
