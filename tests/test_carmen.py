"""CARMEN log reader: valid messages, malformed lines skipped and counted with line numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.errors import InputError
from muqi_graph.io.carmen import read_carmen


def flaser(n=5, t=1.0, r=1.0, pose=(1.0, 2.0, 0.5)):
    rs = " ".join(f"{r:.2f}" for _ in range(n))
    p = " ".join(f"{v}" for v in pose)
    return f"FLASER {n} {rs} {p} {p} {t:.6f} host {t - 0.5:.6f}"


def robotlaser(n=4, t=1.0):
    rs = " ".join("2.00" for _ in range(n))
    return (
        f"ROBOTLASER1 0 -1.5708 3.1416 {3.1416 / (n - 1):.6f} 30.0 0.01 0 {n} {rs} 0 "
        f"0.1 0.0 0.0 0.0 0.0 0.0 0.3 0.1 0.5 0.2 0.0 {t:.6f} host {t:.6f}"
    )


def test_valid_messages(tmp_path):
    lines = [
        "# comment",
        flaser(t=1.0),
        "ODOM 1 2 0.5 0.1 0.0 0.0 1.05 host 0.5",
        flaser(t=1.2),
        "PARAM robot_x 1",
        "",
    ]
    p = tmp_path / "a.clf"
    p.write_text("\n".join(lines) + "\n")
    log = read_carmen(p)
    assert len(log.scans) == 2 and log.scans.n_beams == 5
    assert log.skips.n_skipped == 0 and log.skips.ignored["PARAM"] == 1
    assert log.scans.line.tolist() == [2, 4]
    np.testing.assert_allclose(log.scans.angles(0)[[0, -1]], [-math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(log.scans.odom_pose[0], [1, 2, 0.5])
    assert log.odom.pose.shape == (1, 3) and log.odom.t[0] == pytest.approx(1.05)
    assert log.duration == pytest.approx(0.2)


def test_robotlaser1(tmp_path):
    p = tmp_path / "b.clf"
    p.write_text(robotlaser(t=3.0) + "\n")
    log = read_carmen(p)
    s = log.scans
    assert len(s) == 1 and s.n_beams == 4 and s.max_range[0] == 30.0
    assert s.laser_pose[0, 0] == pytest.approx(0.1) and s.odom_pose[0, 0] == 0.0
    np.testing.assert_allclose(s.laser_offset(0), [0.1, 0, 0], atol=1e-12)


def test_malformed_lines_skipped_with_line_numbers(tmp_path):
    good = [flaser(t=1.0 + 0.1 * i) for i in range(4)]
    lines = [
        good[0],  # 1 ok
        flaser(t=1.05)[:40],  # 2 truncated
        flaser(t=1.06).replace("1.00", "1.o0", 1),  # 3 garbled number
        flaser(n=6, t=1.07),  # 4 beam count differs from the log
        flaser(t=1.08).replace("FLASER 5", "FLASER 7"),  # 5 num does not match the values
        flaser(t=1.09).replace("1.00", "nan", 1),  # 6 NaN
        flaser(t=1.095).replace("1.00", "inf", 1),  # 7 inf
        good[2],  # 8 ok (t=1.2)
        good[1],  # 9 time going backwards (t=1.1)
        "ODOM 1 2",  # 10 truncated odometry
        "FLASER",  # 11 no beam count
        good[3],  # 12 ok
    ]
    p = tmp_path / "bad.clf"
    p.write_text("\n".join(lines) + "\n")
    log = read_carmen(p)
    assert log.scans.line.tolist() == [1, 8, 12]
    skipped = dict(log.skips.skipped)
    assert sorted(skipped) == [2, 3, 4, 5, 6, 7, 9, 10, 11]
    assert "garbled" in skipped[3] and "non-finite" in skipped[6] and "non-finite" in skipped[7]
    assert "backwards" in skipped[9] and "beam count" in skipped[4]
    summ = log.skips.summary()
    assert summ["skipped"] == 9
    assert sum(v["count"] for v in summ["by_reason"].values()) == 9


def test_missing_and_empty(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_carmen(tmp_path / "nope.clf")
    e = tmp_path / "empty.clf"
    e.write_text("")
    with pytest.raises(InputError, match="empty"):
        read_carmen(e)
    only_bad = tmp_path / "bad.clf"
    only_bad.write_text("FLASER 3 1 2\n")
    with pytest.raises(InputError, match="no valid laser scan.*line 1"):
        read_carmen(only_bad)


def test_binary_garbage_does_not_crash(tmp_path):
    p = tmp_path / "g.clf"
    p.write_bytes(
        flaser().encode() + b"\n\xff\xfe\x00garbage 1 2 3\n" + flaser(t=2.0).encode() + b"\n"
    )
    log = read_carmen(p)
    assert len(log.scans) == 2
