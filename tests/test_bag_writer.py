"""BagWriter's direct MCAP path writes the very bytes rosbags' own Writer.write does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from muqi_graph.io import cdr
from muqi_graph.io import ros_messages as rm
from muqi_graph.io.bag import BagWriter, iter_messages


def _write(out: Path, direct: bool) -> BagWriter:
    """A bag of 3 topics, out-of-order log times, memoryview data, explicit flushes and more
    than one 1 MiB chunk; through the direct path or (``direct=False``) through rosbags."""
    w = BagWriter(out)
    if not direct:
        w._mcap = None
    else:
        assert w._mcap is not None, "the direct MCAP path is not in use"
    w.add_topic("/cmd_vel", rm.TWIST)
    w.add_topic("/tilt", rm.JOINT_STATE)
    w.add_topic("/blob", rm.STRING)
    rng = np.random.default_rng(3)
    for i in range(3000):
        t = 1_000_000_000 + i * 20_000_000 + int(rng.integers(-5_000_000, 5_000_000))
        w.write_raw("/cmd_vel", t, cdr.twist(float(rng.normal()), float(rng.normal())))
        w.write_raw(
            "/tilt", t + 7, memoryview(cdr.joint_state_single(t, "tilt_joint", 0.1 * i, 0.3))
        )
        if i % 10 == 0:
            w.write("/blob", t + 11, rm.string("x" * int(rng.integers(1, 20000))))
        if i % 1000 == 999:
            w.flush()
    return w


def test_the_direct_mcap_path_writes_the_same_bag_as_rosbags(tmp_path: Path) -> None:
    # the same bag name in both (the MCAP file holds metadata.yaml, which names its file)
    a, b = _write(tmp_path / "direct" / "bag", True), _write(tmp_path / "rosbags" / "bag", False)
    assert a.message_count == b.message_count == 3000 * 2 + 300
    assert len(a._mcap.chunks) > 3  # the 3 flushes and at least one 1 MiB chunk
    a.close()
    b.close()
    for name in ("bag.mcap", "metadata.yaml"):
        da = (tmp_path / "direct" / "bag" / name).read_bytes()
        assert da == (tmp_path / "rosbags" / "bag" / name).read_bytes(), name
    got = [(m.topic, m.log_time_ns, m.raw) for m in iter_messages(tmp_path / "direct" / "bag")]
    want = [(m.topic, m.log_time_ns, m.raw) for m in iter_messages(tmp_path / "rosbags" / "bag")]
    assert got == want and len(got) == 6300


def test_a_closed_writer_refuses_more_messages(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "bag")
    w.add_topic("/cmd_vel", rm.TWIST)
    w.write_raw("/cmd_vel", 5, cdr.twist(0.1, 0.0))
    w.close()
    with pytest.raises(Exception, match="not opened|closed"):
        w.write_raw("/cmd_vel", 6, cdr.twist(0.1, 0.0))
