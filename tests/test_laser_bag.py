"""A 2D laser log read from a ROS bag (LaserScan + Odometry or /tf + /tf_static) as a CARMEN log."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.errors import BagError
from muqi_graph.frontend.pf.synthetic import make_run
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import BagWriter, is_bag
from muqi_graph.io.laser_bag import read_laser_bag

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "freiburg-benchmark"
MOUNT = (0.12, -0.03, 0.05)  # laser in base_link: x, y (m), yaw (rad)


def _quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def write_bag(
    out: Path,
    n: int = 40,
    odom: str = "topic",
    range_max: float = 25.0,
    bad: bool = False,
    mount_topic: str = "/tf_static",
) -> tuple:
    """A ROS 2 bag of the synthetic block run: /scan at 5 Hz, odometry at twice that rate
    (every scan's pose half-way between two messages), the laser mounted at MOUNT."""
    run = make_run(seed=3, n_beams=91)
    s = run.scans
    ranges = s.ranges[:n].copy()
    ranges[ranges >= range_max] = np.inf  # no return: the driver says inf (REP-117)
    ranges[2, 10:20] = np.inf
    ranges[0, :3] = np.nan
    ranges[1, 5] = 0.01  # below range_min
    w = BagWriter(out)
    w.add_topic("/scan", rm.LASER_SCAN)
    w.add_topic("/tf_static", rm.TF_MESSAGE)
    w.add_topic(
        "/odom" if odom == "topic" else "/tf", rm.ODOMETRY if odom == "topic" else rm.TF_MESSAGE
    )
    if mount_topic == "/tf" and odom == "topic":
        w.add_topic("/tf", rm.TF_MESSAGE)
    t0 = int(s.t[0] * 1e9)
    w.write(
        mount_topic,
        t0,
        rm.tf_message(
            [
                rm.transform_stamped(
                    t0, "base_link", "laser", (MOUNT[0], MOUNT[1], 0.2), _quat(MOUNT[2])
                )
            ]
        ),
    )
    # odometry messages at every scan's time and half-way to the next one
    t_od = np.arange(2 * n - 1) * 0.5 * (s.t[1] - s.t[0]) + s.t[0]
    pose = np.empty((len(t_od), 3))
    pose[0::2] = s.odom_pose[:n]
    mid = 0.5 * (s.odom_pose[: n - 1] + s.odom_pose[1:n])
    pose[1::2] = mid
    for tk, p in zip(t_od, pose):
        tn = int(round(tk * 1e9))
        if odom == "topic":
            w.write(
                "/odom",
                tn,
                rm.odometry(tn, "odom", "base_link", (p[0], p[1], 0.0), _quat(p[2]), 0.0, 0.0),
            )
        else:
            w.write(
                "/tf",
                tn,
                rm.tf_message(
                    [rm.transform_stamped(tn, "odom", "base_link", (p[0], p[1], 0.0), _quat(p[2]))]
                ),
            )
    for i in range(n):
        tn = int(round(s.t[i] * 1e9))
        beams = ranges[i]
        stamp = tn
        if bad and i == 3:
            beams = beams[:-1]  # a scan of another beam count
        if bad and i == 5:
            stamp = int(round(s.t[2] * 1e9))  # a header stamp earlier than the scan before
        w.write(
            "/scan",
            tn,
            rm.laser_scan(
                stamp,
                "laser",
                s.start_angle[i],
                s.resolution[i],
                0.0,
                0.0,
                0.05,
                range_max,
                beams,
                np.zeros(0),
            ),
        )
    w.close()
    return s, ranges


@pytest.mark.parametrize("odom", ["topic", "tf"])
def test_scans_odometry_and_mounting_come_from_the_messages(tmp_path: Path, odom: str) -> None:
    s, ranges = write_bag(tmp_path / "run", odom=odom)
    log, geometry = read_laser_bag(
        tmp_path / "run", odom_topic="/odom" if odom == "topic" else "/tf"
    )
    n = len(ranges)
    assert len(log.scans) == n and log.skips.n_skipped == 0
    assert geometry.n_beams == 91 and geometry.range_max == 25.0 and geometry.frame_id == "laser"
    np.testing.assert_allclose(log.scans.t, s.t[:n], atol=1e-6)
    np.testing.assert_allclose(log.scans.odom_pose[:, :2], s.odom_pose[:n, :2], atol=1e-6)
    dyaw = np.angle(np.exp(1j * (log.scans.odom_pose[:, 2] - s.odom_pose[:n, 2])))
    assert np.abs(dyaw).max() < 1e-6
    np.testing.assert_allclose(log.scans.laser_offset(7), MOUNT, atol=1e-6)
    np.testing.assert_allclose(log.scans.angles(0), s.angles(0), atol=1e-6)
    r = log.scans.ranges
    assert np.isnan(r[0, :3]).all() and np.isnan(r[1, 5])  # NaN and below range_min: no reading
    no_return = np.isinf(ranges)
    assert no_return.any() and (r[no_return] == 25.0).all()  # inf: no return within range_max
    assert (log.scans.max_range == 25.0).all()
    finite = np.isfinite(ranges) & (ranges >= 0.05)
    np.testing.assert_allclose(r[finite], ranges[finite])


def test_the_mounting_from_tf_when_tf_static_lacks_it(tmp_path: Path) -> None:
    write_bag(tmp_path / "run", n=5, mount_topic="/tf")
    log, geometry = read_laser_bag(tmp_path / "run")
    np.testing.assert_allclose(log.scans.laser_offset(2), MOUNT, atol=1e-6)
    assert geometry.mount_source == "/tf base_link -> laser"


def test_missing_or_wrong_topics_are_named(tmp_path: Path) -> None:
    write_bag(tmp_path / "run", n=5)
    with pytest.raises(
        BagError, match=r"scan topic /laser: not in the bag \(.*LaserScan topics: /scan\)"
    ):
        read_laser_bag(tmp_path / "run", scan_topic="/laser")
    with pytest.raises(
        BagError, match="odometry topic /scan: is sensor_msgs/msg/LaserScan, not nav_msgs"
    ):
        read_laser_bag(tmp_path / "run", odom_topic="/scan")


def test_bad_scans_are_skipped_and_counted(tmp_path: Path) -> None:
    write_bag(tmp_path / "run", n=8, bad=True)
    log, _ = read_laser_bag(tmp_path / "run")
    assert len(log.scans) == 6
    assert log.skips.by_reason() == {
        "wrong beam count": [4],
        "stamp not after the scan before": [6],
    }
    assert "90, the first scan has 91" in log.skips.skipped[0][1]


def test_bag_info_proposes_slam2d_for_a_planar_lidar_and_it_runs(tmp_path: Path) -> None:
    """A bag without a tilt source: `muqi bag info` proposes `muqi slam2d`, and that exact
    command maps the bag."""
    import shlex

    from click.testing import CliRunner

    from cli.main import cli
    from muqi_graph.backend.bag_info import bag_info

    write_bag(tmp_path / "run", n=30)
    p = bag_info(tmp_path / "run").proposal
    assert p.args[:2] == ["muqi", "slam2d"] and p.command is not None
    assert "--tilt-topic none" in (p.process_command or "")
    args = shlex.split(p.command)[1:]
    args[args.index("-o") + 1] = str(tmp_path / "map")
    r = CliRunner().invoke(cli, [*args, "--particles", "4", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "map" / "trajectory.tum").exists() and (
        tmp_path / "map" / "map.pgm"
    ).exists()


def test_bag_paths_are_told_from_carmen_logs(tmp_path: Path) -> None:
    write_bag(tmp_path / "run", n=3)
    assert is_bag(tmp_path / "run") and is_bag(tmp_path / "x.bag")
    assert not is_bag(tmp_path / "x.clf")


@pytest.mark.skipif(
    not (SHARED / "aces.bag").exists(), reason="../shared/data/real/freiburg-benchmark is absent"
)
def test_real_ros1_bag_aces() -> None:
    log, geometry = read_laser_bag(SHARED / "aces.bag")
    assert len(log.scans) == 7374 and log.skips.n_skipped == 0
    assert geometry.n_beams == 180 and geometry.range_max == 50.0
    assert geometry.range_min == pytest.approx(0.3)
    assert 1360 < log.duration < 1370


def test_slam2d_maps_a_bag(tmp_path: Path) -> None:
    """``muqi slam2d BAG``: one pose per scan at its header stamp; the scan's fields and the
    mounting said in the summary."""
    import json

    from click.testing import CliRunner

    from cli.slam2d_cmd import slam2d
    from muqi_graph.io.trajectory import read_tum

    s, ranges = write_bag(tmp_path / "run", n=30)
    r = CliRunner().invoke(
        slam2d, [str(tmp_path / "run"), "-o", str(tmp_path / "out"), "--particles", "4"]
    )
    assert r.exit_code == 0, r.output
    assert "91 beams" in r.output and "/tf_static base_link -> laser" in r.output
    t, xyz, _ = read_tum(tmp_path / "out" / "trajectory.tum")
    np.testing.assert_allclose(t, s.t[:30], atol=1e-6)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["scan"]["range_max"] == 25.0 and summary["odometry"] == "/odom"
    health = summary["health"]
    assert 0 <= health["poor_match_share"] <= 1 and health["largest_step_vs_odometry_m"] >= 0
    assert "health" in r.output
    r = CliRunner().invoke(
        slam2d, [str(tmp_path / "run"), "-o", str(tmp_path / "o2"), "--odom-topic", "/wheels"]
    )
    assert r.exit_code != 0 and "odometry topic /wheels: not in the bag" in str(r.exception)
