"""Our hand-written CDR encoders must give rosbags' bytes exactly."""

import numpy as np
import pytest

from muqi_graph.io import cdr
from muqi_graph.io import ros_messages as rm

STAMPS = [0, 1, 999_999_999, 1_767_225_600_123_456_789]


@pytest.mark.parametrize("t_ns", STAMPS)
@pytest.mark.parametrize(
    ("frame", "child"), [("odom", "base_link"), ("world", "base_link"), ("a", "bcd")]
)
def test_odometry(t_ns: int, frame: str, child: str) -> None:
    pc = tuple(float(v) for v in np.arange(36) * 0.5)
    tc = tuple(float(v) for v in np.arange(36) * -0.25)
    msg = rm.odometry(t_ns, frame, child, (1.5, -2.0, 0.1), (0.0, 0.0, 0.6, 0.8), 0.3, -0.7)
    msg.pose.covariance = np.array(pc)
    msg.twist.covariance = np.array(tc)
    assert cdr.odometry(
        t_ns, frame, child, (1.5, -2.0, 0.1), (0.0, 0.0, 0.6, 0.8), 0.3, -0.7, pc, tc
    ) == bytes(rm.serialize(msg))


@pytest.mark.parametrize("t_ns", STAMPS)
@pytest.mark.parametrize(("parent", "child"), [("odom", "base_link"), ("map", "odom"), ("x", "yy")])
def test_tf(t_ns: int, parent: str, child: str) -> None:
    msg = rm.tf_message(
        [rm.transform_stamped(t_ns, parent, child, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3, 0.9))]
    )
    assert cdr.tf_single(t_ns, parent, child, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3, 0.9)) == bytes(
        rm.serialize(msg)
    )


@pytest.mark.parametrize("name", ["tilt_joint", "a", "ab", "abc", "abcd", "servo"])
def test_joint_state(name: str) -> None:
    msg = rm.joint_state(123_456_789_012, [name], [0.25], [-0.5])
    assert cdr.joint_state_single(123_456_789_012, name, 0.25, -0.5) == bytes(rm.serialize(msg))


def test_twist() -> None:
    assert cdr.twist(0.3, -1.2) == bytes(rm.serialize(rm.twist(0.3, -1.2)))


@pytest.mark.parametrize("t_ns", STAMPS)
@pytest.mark.parametrize("frame", ["laser", "a", "ab", "abc", "laser_link"])
@pytest.mark.parametrize("n", [0, 1, 360])
def test_laser_scan(t_ns: int, frame: str, n: int) -> None:
    rng = np.random.default_rng(n)
    ranges = rng.uniform(0.1, 12.0, n).astype(np.float32)
    ranges[::7] = np.inf
    intensities = np.where(np.isfinite(ranges), 47.0, 0.0).astype(np.float32)
    a0, da = -3.1, 2 * np.pi / 360
    msg = rm.laser_scan(t_ns, frame, a0, da, 1 / 3600, 0.1, 0.15, 12.0, ranges, intensities)
    meta = (a0, a0 + (n - 1) * da, da, 1 / 3600, 0.1, 0.15, 12.0)
    assert cdr.laser_scan(t_ns, frame, meta, ranges, intensities) == bytes(rm.serialize(msg))
