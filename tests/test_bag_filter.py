"""`muqi bag filter`: another rig's bag made from one of ours, and `muqi bag info`'s proposal on it.

The error cases run through :func:`cli.main.main` (what the `muqi` command runs), not click's
CliRunner on the group: the one-line message and the exit code of a MuqiError are main's work,
which invoking the group directly would bypass.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from muqi_graph.backend.bag_info import bag_info
from muqi_graph.backend.ingest import read_mission
from muqi_graph.backend.settings import IngestConfig
from muqi_graph.errors import BagError, ExitCode
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import iter_messages
from muqi_graph.io.bag_filter import FilterSpec, filter_bag

TILT_DELAY_NS = 40_000_000
SCAN_DELAY_NS = 25_000_000


def run(argv: list[str], capsys) -> tuple[int, str, str]:  # noqa: ANN001
    with pytest.raises(SystemExit) as exc:
        main(argv)
        raise SystemExit(0)
    out = capsys.readouterr()
    return int(exc.value.code or 0), out.out, out.err


def digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


FOREIGN_ARGS = [
    "--drop",
    "/odom,/tf",
    "--delay",
    f"/tilt:{TILT_DELAY_NS / 1e9}",
    "--delay",
    f"/scan:{SCAN_DELAY_NS / 1e9}",
    "--tilt-as-int32",
    "/tilt",
    "--tilt-rate",
    "6",
    "--zero-time-increment",
    "/scan",
]


@pytest.fixture(scope="module")
def foreign(corridor_bag, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(our corridor bag, the same as a hobby rig: no odometry, Int32 servo at 6 Hz about 90,
    tilt 40 ms late, scans 25 ms late, no per-beam timing)."""
    bag, _ = corridor_bag
    before = digest(bag)
    out = tmp_path_factory.mktemp("foreign") / "hobby"
    with pytest.raises(SystemExit) as exc:
        main(["bag", "filter", str(bag), "-o", str(out), *FOREIGN_ARGS])
        raise SystemExit(0)
    assert exc.value.code in (0, None)
    assert digest(bag) == before  # the input is never modified
    return bag, out


def by_topic(bag: Path, topic: str) -> list:
    return list(iter_messages(bag, [topic]))


def test_dropped_topics_are_gone_and_the_rest_is_kept(foreign) -> None:
    src, out = foreign
    types = {m.topic: m.msgtype for m in iter_messages(out)}
    assert "/odom" not in types and "/tf" not in types
    assert types["/tilt"] == rm.INT32 and types["/scan"] == rm.LASER_SCAN
    for topic in ("/tf_static", "/cmd_vel", "/ground_truth/odom", "/muqi/events"):
        a, b = by_topic(src, topic), by_topic(out, topic)
        assert [(m.log_time_ns, m.raw) for m in a] == [(m.log_time_ns, m.raw) for m in b], topic
    assert not out.with_name(out.name + ".partial").exists()


def test_int32_tilt_is_whole_degrees_about_90_at_6_hz(foreign) -> None:
    src, out = foreign
    joint = {m.log_time_ns: m.decode() for m in by_topic(src, "/tilt")}
    ints = by_topic(out, "/tilt")
    values = [m.decode().data for m in ints]
    assert all(isinstance(v, int) for v in values)
    assert all(2 <= v <= 178 for v in values) and min(values) < 60 and max(values) == 90
    for m, v in zip(ints, values, strict=True):  # each one the delayed JointState, rounded
        js = joint[m.log_time_ns - TILT_DELAY_NS]
        assert v == math.floor(math.degrees(js.position[0]) + 90 + 0.5)
    t = np.array([m.log_time_ns for m in ints]) / 1e9
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert rate == pytest.approx(6.0, abs=0.2)
    assert np.diff(t).min() > 1 / 6 - 0.03  # thinned evenly, not in bursts
    assert len(joint) > 5 * len(ints)


def test_delays_shift_header_stamps_and_log_times_exactly(foreign) -> None:
    src, out = foreign
    a, b = by_topic(src, "/scan"), by_topic(out, "/scan")
    assert len(a) == len(b) > 50
    for ma, mb in zip(a, b, strict=True):
        sa, sb = ma.decode(), mb.decode()
        assert mb.log_time_ns - ma.log_time_ns == SCAN_DELAY_NS
        assert rm.stamp_ns(sb.header.stamp) - rm.stamp_ns(sa.header.stamp) == SCAN_DELAY_NS
        assert sb.time_increment == 0.0 and sa.time_increment > 0
        assert np.array_equal(sb.ranges, sa.ranges, equal_nan=True)
    times = [m.log_time_ns for m in iter_messages(out)]
    assert times == sorted(times)  # written in the order of the new log times


def test_bag_info_proposes_the_int32_tilt_and_no_odometry(foreign, capsys) -> None:
    _, out = foreign
    info = bag_info(out)
    tilt = info.candidates["tilt"][0]
    assert (tilt.topic, tilt.msgtype, tilt.units, tilt.zero_deg) == ("/tilt", rm.INT32, "deg", 90)
    assert tilt.rate_hz == pytest.approx(6.0, abs=0.2)
    assert 2 <= tilt.value_min < 60 and tilt.value_max == 90
    assert info.candidates["odometry"] == [] and info.proposal.odom_topic is None
    assert info.mapping.mode == "3D" and info.mapping.tilt_kind == "Int32 (deg)"
    assert "--tilt-topic /tilt --tilt-units deg --odom-topic none" in info.proposal.command
    assert any("zero looks like 90 deg" in n and "muqi calibrate" in n for n in info.proposal.notes)
    assert (
        info.verdict.startswith("READY for 3D processing") and "no wheel odometry" in info.verdict
    )
    code, text, _ = run(["bag", "info", str(out), "--json"], capsys)
    data = json.loads(text)
    assert code == 0 and data["proposal"]["command"] == info.proposal.command
    assert data["proposal"]["args"][:3] == ["muqi", "process", str(out)]
    assert data["candidates"]["scan"][0]["detail"].endswith("(beams placed at the scan stamp)")
    code, text, _ = run(["bag", "info", str(out)], capsys)
    assert code == 0 and f"proposal   {info.proposal.command}" in text


def test_servo_topic_named_otherwise_is_found_and_read(corridor_bag, tmp_path: Path) -> None:
    """An Int32 /lidar_servo_angle (zero at 0) was ignored as a tilt ("2D only"): now proposed,
    and the ingest reads it as the JointState rounded to degrees."""
    bag, _ = corridor_bag
    out = filter_bag(
        bag,
        tmp_path / "servo",
        FilterSpec(
            tilt_as_int32="/tilt",
            tilt_zero_deg=0.0,
            tilt_topic_out="/lidar_servo_angle",
            zero_time_increment=("/scan",),
        ),
    )
    assert out.counts["/lidar_servo_angle"] == len(by_topic(bag, "/tilt"))
    assert "/tilt" not in out.topics and out.tilt_range_deg is not None
    assert out.tilt_range_deg[0] < -60 and out.tilt_range_deg[1] == 0
    info = bag_info(tmp_path / "servo")
    assert info.mapping.tilt == "/lidar_servo_angle" and info.mapping.mode == "3D"
    assert info.proposal.tilt_topic == "/lidar_servo_angle" and info.proposal.tilt_units == "deg"
    assert info.proposal.odom_topic == "/odom" and info.candidates["tilt"][0].zero_deg is None
    assert "--tilt-topic /lidar_servo_angle --tilt-units deg --odom-topic /odom" in (
        info.proposal.command or ""
    )
    assert info.verdict == "READY for 3D processing with the proposed options"
    assert not any("2D only" in p for p in info.problems)
    ref = read_mission(bag)
    m = read_mission(tmp_path / "servo", IngestConfig(tilt_topic="/lidar_servo_angle"))
    assert len(m.tilt) == len(ref.tilt)
    assert np.allclose(m.tilt, np.deg2rad(np.floor(np.degrees(ref.tilt) + 0.5)))
    # no per-beam timing: the beams are spread over the revolution by angle, as they were taken
    assert m.scans.time_increment > 0
    assert np.isclose(m.scans.time_increment, ref.scans.time_increment, rtol=0.02)
    assert any("beams spread over the revolution" in n for n in m.notes)
    instant = IngestConfig(tilt_topic="/lidar_servo_angle", zero_time_increment="instant")
    m = read_mission(tmp_path / "servo", instant)
    assert m.scans.time_increment == 0.0
    assert any("every beam placed at its scan's stamp" in n for n in m.notes)


def test_ros1_input_gives_the_same_bag(corridor_bag, foreign, tmp_path: Path, capsys) -> None:
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    bag, out = corridor_bag[0], foreign[1]
    ros1 = tmp_path / "mission.bag"
    ts = get_typestore(Stores.ROS2_HUMBLE)
    convert([bag], ros1, "mcap", 8, None, "file", ts, None, [], [], [], [])
    code, _, err = run(
        ["bag", "filter", str(ros1), "-o", str(tmp_path / "f1"), *FOREIGN_ARGS], capsys
    )
    assert code == 0, err
    for topic in ("/tilt", "/scan"):
        a = [(m.log_time_ns, m.decode()) for m in by_topic(out, topic)]
        b = [(m.log_time_ns, m.decode()) for m in by_topic(tmp_path / "f1", topic)]
        assert [t for t, _ in a] == [t for t, _ in b]
        if topic == "/tilt":
            assert [m.data for _, m in a] == [m.data for _, m in b]
        else:
            assert [rm.stamp_ns(m.header.stamp) for _, m in a] == [
                rm.stamp_ns(m.header.stamp) for _, m in b
            ]


def test_a_failure_while_writing_leaves_nothing(corridor_bag, tmp_path: Path) -> None:
    bag, _ = corridor_bag
    out = tmp_path / "x"
    with pytest.raises(BagError, match="joint wrist is in no message"):
        filter_bag(bag, out, FilterSpec(tilt_as_int32="/tilt", tilt_joint="wrist"))
    assert not out.exists() and not (tmp_path / "x.partial").exists()


@pytest.mark.parametrize(
    ("args", "needle", "code"),
    [
        (["--drop", "/odom,/nope"], "--drop /nope: no such topic in the bag", ExitCode.INPUT),
        (["--delay", "/nope:0.1"], "--delay /nope: no such topic", ExitCode.INPUT),
        (["--delay", "/tilt"], "--delay /tilt: expected TOPIC:SECONDS", ExitCode.INPUT),
        (["--delay", "/tilt:soon"], "expected TOPIC:SECONDS", ExitCode.INPUT),
        (["--drop", "/tilt", "--delay", "/tilt:0.1"], "also dropped", ExitCode.INPUT),
        (
            ["--tilt-as-int32", "/scan"],
            "--tilt-as-int32 /scan: type sensor_msgs/msg/LaserScan, expected "
            "sensor_msgs/msg/JointState",
            ExitCode.INPUT,
        ),
        (["--tilt-rate", "6"], "need --tilt-as-int32", ExitCode.INPUT),
        (["--tilt-as-int32", "/tilt", "--tilt-rate", "0"], "positive rate", ExitCode.INPUT),
        (
            ["--tilt-as-int32", "/tilt", "--tilt-topic-out", "/odom"],
            "--tilt-topic-out /odom: already a topic",
            ExitCode.INPUT,
        ),
        (
            ["--zero-time-increment", "/odom"],
            "--zero-time-increment /odom: type nav_msgs/msg/Odometry, expected",
            ExitCode.INPUT,
        ),
        (["--drop", "/scan", "-o", "{tmp}/x.bag"], "reads as a file", ExitCode.OUTPUT),
        (["-o", "{tmp}/exists"], "exists already; use --force", ExitCode.OUTPUT),
        (["-o", "{bag}", "--force"], "lies inside the input bag", ExitCode.OUTPUT),
        (["-o", "{bag}/inside", "--force"], "lies inside the input bag", ExitCode.OUTPUT),
    ],
)
def test_bad_options_are_one_line_and_non_zero(
    corridor_bag, tmp_path: Path, capsys, args: list[str], needle: str, code: int
) -> None:
    bag, _ = corridor_bag
    before = digest(bag)
    (tmp_path / "exists").mkdir()
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{bag}", str(bag)) for a in args]
    if "-o" not in argv:
        argv += ["-o", str(tmp_path / "x")]
    got, out, err = run(["bag", "filter", str(bag), *argv], capsys)
    assert got == code, err
    assert needle in err and err.startswith("muqi: error:")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.partial").exists()
    assert list((tmp_path / "exists").iterdir()) == []  # not replaced
    assert digest(bag) == before


def imu_msg(t_ns: int):  # noqa: ANN201
    ts = rm.typestore().types
    v = ts["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81)
    return ts["sensor_msgs/msg/Imu"](
        header=rm.header(t_ns, "imu_link"),
        orientation=ts["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=v,
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=v,
        linear_acceleration_covariance=np.zeros(9),
    )


def other_rig(path: Path, with_scans: bool = True) -> Path:
    """10 s of another rig: scans on /laser, a Float64 /nod_angle in degrees 70..110, a Float32
    /servo_rad in radians, JointState wheels and lidar_joint, /wheel/odometry, an IMU."""
    from muqi_graph.io.bag import BagWriter

    w = BagWriter(path)
    f64, f32 = rm.typestore().types[rm.FLOAT64], rm.typestore().types[rm.FLOAT32]
    topics = {
        "/nod_angle": rm.FLOAT64,
        "/servo_rad": rm.FLOAT32,
        "/joint_states": rm.JOINT_STATE,
        "/wheel/odometry": rm.ODOMETRY,
        "/imu/data": "sensor_msgs/msg/Imu",
    }
    if with_scans:
        topics["/laser"] = rm.LASER_SCAN
    for t, ty in topics.items():
        w.add_topic(t, ty)
    t0 = 1_000_000_000
    for i in range(200):  # 20 Hz
        t = t0 + i * 50_000_000
        phase = math.sin(2 * math.pi * i / 80)
        w.write("/nod_angle", t, f64(data=90.0 + 20.0 * phase))
        if i % 2 == 0:
            w.write("/servo_rad", t, f32(data=0.5 * phase))
            w.write(
                "/joint_states",
                t,
                rm.joint_state(t, ["wheel_left", "lidar_joint"], [0.3 * i, 0.8 * phase], [0, 0]),
            )
            xyz = (0.01 * i, 0.0, 0.0)
            w.write("/wheel/odometry", t, rm.odometry(t, "odom", "base", xyz, (0, 0, 0, 1), 0, 0))
        w.write("/imu/data", t, imu_msg(t))
        if with_scans and i % 4 == 0:
            r = np.full(180, 3.0, dtype=np.float32)
            w.write("/laser", t, rm.laser_scan(t, "laser", -1.57, 0.0175, 0, 0.2, 0.1, 8, r, r))
    return w.close()


def test_bag_info_ranks_candidates_of_another_rig(tmp_path: Path, capsys) -> None:
    bag = other_rig(tmp_path / "rig")
    info = bag_info(bag)
    tilt = info.candidates["tilt"]
    assert [c.topic for c in tilt] == ["/nod_angle", "/servo_rad", "/joint_states"]
    nod, servo, joints = tilt
    assert (nod.units, nod.zero_deg) == ("deg", 90.0)
    assert nod.value_min == pytest.approx(70.0) and nod.value_max == pytest.approx(110.0)
    assert servo.units == "rad" and servo.value_max == pytest.approx(0.5)
    assert joints.joint == "lidar_joint" and joints.joints["wheel_left"][1] == pytest.approx(59.4)
    assert nod.rate_hz == pytest.approx(20.0) and servo.rate_hz == pytest.approx(10.0)
    assert [c.topic for c in info.candidates["odometry"]] == ["/wheel/odometry"]
    assert info.candidates["odometry"][0].frames == "odom -> base"
    assert [c.topic for c in info.candidates["imu"]] == ["/imu/data"]
    assert info.candidates["imu"][0].frames == "imu_link"
    p = info.proposal
    assert p.command == (
        f"muqi process {bag} -o runs/rig --scan-topic /laser --tilt-topic /nod_angle "
        "--tilt-units deg --odom-topic /wheel/odometry"
    )
    assert any("zero looks like 90 deg" in n for n in p.notes)
    assert any("IMU on /imu/data" in n for n in p.notes)
    assert info.verdict == "READY for 3D processing with the proposed options"
    assert any("pass --scan-topic /laser" in x for x in info.problems)
    assert any("pass --odom-topic /wheel/odometry" in x for x in info.problems)
    # told which tilt to use, it uses that one (its joint found by its motion)
    info = bag_info(bag, IngestConfig(tilt_topic="/joint_states"))
    assert info.mapping.tilt_kind == "JointState:lidar_joint (rad)"
    assert info.proposal.tilt_joint == "lidar_joint"
    assert "--tilt-topic /joint_states --tilt-joint lidar_joint" in (info.proposal.command or "")
    assert any("pass --tilt-joint lidar_joint" in x for x in info.problems)
    # 2D when told so
    code, out, _ = run(["bag", "info", str(bag), "--tilt-topic", "none", "--json"], capsys)
    data = json.loads(out)
    assert code == 0 and data["proposal"]["command"] == (
        f"muqi slam2d {bag} -o runs/rig --scan-topic /laser --odom-topic /wheel/odometry"
    )
    assert "--tilt-topic none --odom-topic /wheel/odometry" in data["proposal"]["process_command"]
    assert (
        data["verdict"] == "READY for 2D processing only (no tilt source) with the proposed options"
    )


def test_bag_info_without_scans_is_not_ready(tmp_path: Path, capsys) -> None:
    bag = other_rig(tmp_path / "noscan", with_scans=False)
    code, out, _ = run(["bag", "info", str(bag), "--json"], capsys)
    data = json.loads(out)
    assert code == ExitCode.BAG_NOT_READY
    assert data["verdict"] == "NOT READY: no sensor_msgs/LaserScan topic"
    assert data["proposal"]["command"] is None and data["proposal"]["tilt_topic"] == "/nod_angle"
    code, out, _ = run(["bag", "info", str(bag)], capsys)
    assert code == ExitCode.BAG_NOT_READY and "proposal   (none" in out


def test_a_full_disk_is_one_output_error_and_leaves_nothing(
    corridor_bag, tmp_path: Path, monkeypatch
) -> None:
    import errno

    from muqi_graph.errors import OutputError
    from muqi_graph.io.bag import BagWriter

    class FullDisk:
        def __init__(self, f) -> None:  # noqa: ANN001
            self._f = f

        def write(self, b) -> int:  # noqa: ANN001
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name: str):  # noqa: ANN204
            return getattr(self._f, name)

    real_init = BagWriter.__init__

    def init(self, *a, **k) -> None:  # noqa: ANN001
        real_init(self, *a, **k)
        self._writer.storage.bio = FullDisk(self._writer.storage.bio)

    monkeypatch.setattr(BagWriter, "__init__", init)
    out = tmp_path / "full"
    with pytest.raises(OutputError) as exc:
        filter_bag(corridor_bag[0], out, FilterSpec(drop=("/odom",)))
    assert (
        str(exc.value)
        == f"{out}: cannot write the bag (No space left on device); nothing was written"
    )
    assert not out.exists() and not (tmp_path / "full.partial").exists()
