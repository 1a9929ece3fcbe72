"""Reading any bag with a configured topic and type mapping."""

from pathlib import Path

import numpy as np
import pytest

from muqi_graph.backend.ingest import extrinsics, read_mission
from muqi_graph.backend.settings import IngestConfig, SweepConfig
from muqi_graph.errors import BagError
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import BagWriter, iter_messages


def rewrite(src: Path, dst: Path, transform) -> Path:  # noqa: ANN001
    """Copy a bag message by message; ``transform(topic, type, t_ns, msg)`` returns
    [(topic, type, msg), ...] to write instead."""
    w = BagWriter(dst)
    declared: set[str] = set()
    for m in iter_messages(src):
        for topic, msgtype, msg in transform(m.topic, m.msgtype, m.log_time_ns, m.decode()):
            if topic not in declared:
                w.add_topic(topic, msgtype)
                declared.add(topic)
            w.write(topic, m.log_time_ns, msg)
    w.close()
    return dst


def test_ros1_sqlite3_and_single_mcap_read_the_same(corridor_bag, tmp_path: Path) -> None:
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    bag, _ = corridor_bag
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ros1 = tmp_path / "mission.bag"
    db3 = tmp_path / "mission_db3"
    convert([bag], ros1, "mcap", 8, None, "file", ts, None, [], [], [], [])
    convert([bag], db3, "sqlite3", 8, None, "file", ts, None, [], [], [], [])
    (single,) = list(bag.glob("*.mcap"))
    ref = read_mission(bag)
    for other in (ros1, db3, single):
        m = read_mission(other)
        assert np.array_equal(m.scans.ranges, ref.scans.ranges, equal_nan=True)
        assert np.allclose(m.scans.t, ref.scans.t) and np.allclose(m.tilt, ref.tilt)
        assert np.allclose(m.odom.xyz, ref.odom.xyz) and m.static_tf.keys() == ref.static_tf.keys()


def test_int32_servo_degrees(corridor_bag, tmp_path: Path) -> None:
    bag, _ = corridor_bag

    def to_servo(topic, msgtype, t_ns, msg):  # noqa: ANN001, ANN202
        if topic == "/tilt":
            return [
                (
                    "/servo_angle",
                    rm.INT32,
                    rm.typestore().types[rm.INT32](data=int(round(np.degrees(msg.position[0])))),
                )
            ]
        return [(topic, msgtype, msg)]

    servo = rewrite(bag, tmp_path / "servo", to_servo)
    ref = read_mission(bag)
    m = read_mission(servo, IngestConfig(tilt_topic="/servo_angle"))
    assert len(m.tilt) == len(ref.tilt)
    assert np.allclose(m.tilt, np.deg2rad(np.round(np.degrees(ref.tilt))))
    with pytest.raises(
        BagError, match="/servo_angle: type std_msgs/msg/Int32 does not match tilt_type joint_state"
    ):
        read_mission(servo, IngestConfig(tilt_topic="/servo_angle", tilt_type="joint_state"))


def test_float64_degrees(corridor_bag, tmp_path: Path) -> None:
    bag, _ = corridor_bag

    def to_float(topic, msgtype, t_ns, msg):  # noqa: ANN001, ANN202
        if topic == "/tilt":
            return [
                (
                    "/tilt_deg",
                    rm.FLOAT64,
                    rm.typestore().types[rm.FLOAT64](data=float(np.degrees(msg.position[0]))),
                )
            ]
        return [(topic, msgtype, msg)]

    m = read_mission(
        rewrite(bag, tmp_path / "f", to_float),
        IngestConfig(tilt_topic="/tilt_deg", tilt_units="deg"),
    )
    assert np.allclose(m.tilt, read_mission(bag).tilt)


def test_odometry_from_tf(corridor_bag) -> None:
    bag, _ = corridor_bag
    ref = read_mission(bag)
    m = read_mission(bag, IngestConfig(odom_topic="/tf"))
    assert np.allclose(m.odom.xyz, ref.odom.xyz) and np.allclose(m.odom.quat, ref.odom.quat)


def test_no_tilt_source_is_2d_mode(corridor_bag) -> None:
    bag, _ = corridor_bag
    m = read_mission(bag, IngestConfig(tilt_topic=None))
    assert len(m.tilt) == 0 and any("2D mode" in n for n in m.notes)
    m = read_mission(bag, IngestConfig(tilt_topic="/not_there"))
    assert any("/not_there not in the bag" in n for n in m.notes)


@pytest.mark.parametrize(
    ("cfg", "match"),
    [
        (IngestConfig(scan_topic="/laser"), r"topic /laser: not in the bag"),
        (
            IngestConfig(scan_topic="/odom"),
            r"topic /odom: type nav_msgs/msg/Odometry, expected sensor_msgs/msg/LaserScan",
        ),
        (
            IngestConfig(tilt_topic="/cmd_vel"),
            r"topic /cmd_vel: unsupported tilt type geometry_msgs/msg/Twist",
        ),
        (IngestConfig(odom_topic="/wheels"), r"topic /wheels: not in the bag"),
    ],
)
def test_bad_mapping_names_the_topic(corridor_bag, cfg: IngestConfig, match: str) -> None:
    bag, _ = corridor_bag
    with pytest.raises(BagError, match=match):
        read_mission(bag, cfg)


def test_duplicate_and_unsorted_stamps_are_counted_skips(corridor_bag, tmp_path: Path) -> None:
    bag, _ = corridor_bag
    state = {"n": 0}

    def shuffle(topic, msgtype, t_ns, msg):  # noqa: ANN001, ANN202
        if topic == "/odom":
            state["n"] += 1
            if state["n"] % 50 == 0:
                return [(topic, msgtype, msg), (topic, msgtype, msg)]  # a duplicate
        return [(topic, msgtype, msg)]

    m = read_mission(rewrite(bag, tmp_path / "dup", shuffle))
    assert m.skipped["odometry: duplicate, unsorted or non-finite stamps"] == state["n"] // 50
    assert np.all(np.diff(m.odom.t) > 0)


def test_extrinsics_from_tf_static_else_config(corridor_bag, tmp_path: Path) -> None:
    bag, _ = corridor_bag
    T, d, src = extrinsics(read_mission(bag), SweepConfig())
    assert (
        src == "/tf_static" and np.allclose(T[:3, 3], (0.0, 0.0, 0.25)) and d == pytest.approx(0.04)
    )

    def drop_static(topic, msgtype, t_ns, msg):  # noqa: ANN001, ANN202
        return [] if topic == "/tf_static" else [(topic, msgtype, msg)]

    m = read_mission(rewrite(bag, tmp_path / "nostatic", drop_static))
    T, d, src = extrinsics(m, SweepConfig(motor_offset=(0.1, 0.0, 0.3), laser_offset=0.05))
    assert src.startswith("config") and np.allclose(T[:3, 3], (0.1, 0.0, 0.3)) and d == 0.05
