"""Disk full while recording: the mission stops the robot and ends with a clear OutputError, and
the bag written so far is a partial that `muqi bag repair` recovers, losing at most the last
flush interval (1 s). Two ways to fill the disk: a real 256 KiB tmpfs (needs root to mount;
skipped otherwise) and ENOSPC injected into the bag file's writes (always)."""

from __future__ import annotations

import errno
import subprocess
from pathlib import Path

import pytest

from muqi_graph.errors import OutputError
from muqi_graph.io.bag import BagWriter, open_bag, partial_path
from muqi_graph.io.bag_repair import repair_bag
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import load_world

from .conftest import short_config


class _FullDisk:
    """A file object that fails with ENOSPC once ``limit`` bytes have been written."""

    def __init__(self, f, limit: int) -> None:  # noqa: ANN001
        self._f, self._left = f, limit

    def write(self, b) -> int:  # noqa: ANN001
        n = len(b)
        if n > self._left:
            self._f.write(bytes(b)[: self._left])  # a real disk takes what fits, then fails
            self._left = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self._left -= n
        return self._f.write(b)

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self._f, name)


@pytest.fixture
def tmpfs(tmp_path: Path):
    disk = tmp_path / "disk"
    disk.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], capture_output=True
    )
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (not root?): {proc.stderr.decode().strip()}")
    try:
        yield disk
    finally:
        # fails (busy) if a writer left its file open: that is a bug, so check it
        umount = subprocess.run(["umount", str(disk)], capture_output=True)
        if umount.returncode != 0:
            subprocess.run(["umount", "-l", str(disk)], check=False)
        assert umount.returncode == 0, (
            f"tmpfs still busy after the mission: {umount.stderr.decode().strip()}"
        )


def _mission_until_full(out: Path, monkeypatch) -> tuple[OutputError, float, list]:
    commands: list[tuple[float, float]] = []
    real_command = SimulatedRobot.command

    def command(self, v: float, w: float) -> None:  # noqa: ANN001
        commands.append((v, w))
        real_command(self, v, w)

    monkeypatch.setattr(SimulatedRobot, "command", command)
    reached = [0.0]
    with pytest.raises(OutputError) as exc:
        run_mission(
            short_config(60.0),
            load_world("corridor"),
            None,
            out,
            progress=lambda t: reached.__setitem__(0, t),
        )
    return exc.value, reached[0], commands


def _check_recovered(out: Path, failed_at: float, tmp_path: Path) -> float:
    partial = partial_path(out)
    assert partial.exists() and not out.exists()
    rep = tmp_path / "repaired"
    repair_bag(partial, rep)
    with open_bag(rep) as reader:
        last = (max(t for _, t, _ in reader.messages()) - reader.start_time) / 1e9
        topics = {c.topic for c in reader.connections}
    assert "/scan" in topics and "/odom" in topics
    assert failed_at - last <= 1.0 + 0.1  # the flush interval, a scan and a step
    return last


def test_real_disk_full_on_a_tmpfs(tmpfs: Path, tmp_path: Path, monkeypatch) -> None:
    out = tmpfs / "mission"
    err, failed_at, commands = _mission_until_full(out, monkeypatch)
    msg = str(err)
    assert "\n" not in msg and str(out) in msg and "No space left on device" in msg
    assert f"muqi bag repair {partial_path(out)}" in msg
    assert 2.0 < failed_at < 60.0 and commands[-1] == (0.0, 0.0)  # the robot was stopped
    _check_recovered(out, failed_at, tmp_path)


def test_injected_enospc(tmp_path: Path, monkeypatch) -> None:
    real_init = BagWriter.__init__

    def init(self, *a, **k) -> None:  # noqa: ANN001
        real_init(self, *a, **k)
        self._writer.storage.bio = _FullDisk(self._writer.storage.bio, 300_000)

    monkeypatch.setattr(BagWriter, "__init__", init)
    out = tmp_path / "mission"
    err, failed_at, commands = _mission_until_full(out, monkeypatch)
    assert "No space left on device" in str(err) and commands[-1] == (0.0, 0.0)
    monkeypatch.setattr(BagWriter, "__init__", real_init)
    _check_recovered(out, failed_at, tmp_path)


def test_cli_disk_full_is_one_line_exit_4(tmpfs: Path, capsys) -> None:
    from cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--world", "corridor", "--duration", "60", "-o", str(tmpfs / "m")])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("muqi")]
    assert exc.value.code == 4 and len(lines) == 1 and "No space left on device" in lines[0]
    assert "Traceback" not in err
