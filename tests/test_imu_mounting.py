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
