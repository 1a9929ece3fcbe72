"""SIGKILL a recording at a random wall-clock moment and check what survives.

Shared by ``tests/test_recorder.py`` (one kill) and ``bench/kill_recorder.py`` (20 seeded kills).
The recorder runs in a child process that writes the mission time it has reached into a small
file after every control step; the parent kills it after a chosen delay, wherever it is (inside
a write, a chunk flush or the bag's close), then recovers the bag and compares every recovered
message with the same mission run to the end.
"""

from __future__ import annotations

import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import os, struct, sys
from muqi_graph.config import load_config
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.world import load_world
fd = os.open(sys.argv[2], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
def progress(t):
    os.pwrite(fd, struct.pack("<d", t), 0)
cfg = load_config(overrides={"sim": {"duration_s": float(sys.argv[3]), "seed": int(sys.argv[4])}})
world = load_world("corridor")
run_mission(cfg, world, None, sys.argv[1], progress=progress)
"""


@dataclass
class KillResult:
    """One kill: when (wall delay after the mission started, mission time reached) and what the
    bag kept (messages, the last one's log time, loss = reached - last, both s from the start)."""

    delay_s: float
    reached_s: float
    finished_first: bool
    state: str  # "complete bag", "repaired", "not recoverable: ..."
    messages: int
    last_s: float
    loss_s: float
    mismatched: int  # recovered messages that differ from the uninterrupted run


def _start(out: Path, clock: Path, duration_s: float, seed: int) -> subprocess.Popen:
    """Start the recording child; returns once it has done its first control step."""
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(out), str(clock), str(duration_s), str(seed)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    while proc.poll() is None and not (clock.exists() and clock.stat().st_size == 8):
        time.sleep(0.002)
    return proc


def reference_run(
    folder: Path, duration_s: float, seed: int
) -> tuple[dict[tuple[str, int], bytes], float]:
    """The same mission recorded to the end by the same child process: (topic, log ns) ->
    payload, and the wall time (s) from its first control step to its exit."""
    from muqi_graph.io.bag import iter_messages

    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "reference"
    proc = _start(out, folder / "reference-clock", duration_s, seed)
    t0 = time.perf_counter()
    if proc.wait() != 0:
        raise RuntimeError(f"reference recording failed: {proc.stderr.read().decode()[-500:]}")
    wall = time.perf_counter() - t0
    return {(m.topic, m.log_time_ns): m.raw for m in iter_messages(out)}, wall


def kill_once(
    folder: Path,
    delay_s: float,
    duration_s: float,
    seed: int,
    reference: dict[tuple[str, int], bytes],
    repair_with_cli: bool = False,
    flush_interval_s: float = 1.0,
    at_s: float | None = None,
) -> KillResult:
    """Start a recording, SIGKILL it ``delay_s`` after its first control step (or, with ``at_s``,
    as soon as it reports mission time ``at_s``: the child runs on between its report and the
    signal, so the kill still lands anywhere inside a step), recover it."""
    from muqi_graph.io.bag import iter_messages, open_bag, partial_path
    from muqi_graph.io.bag_repair import repair_bag

    folder.mkdir(parents=True, exist_ok=True)
    out, clock = folder / "mission", folder / "clock"
    proc = _start(out, clock, duration_s, seed)
    try:
        time.sleep(delay_s)
        while (
            at_s is not None
            and proc.poll() is None
            and struct.unpack("<d", clock.read_bytes())[0] < at_s
        ):
            time.sleep(0.0005)
        finished = proc.poll() is not None
        if not finished:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    if finished and proc.returncode != 0:
        raise RuntimeError(f"recording failed on its own: {proc.stderr.read().decode()[-500:]}")
    (reached,) = struct.unpack("<d", clock.read_bytes())
    bag = out
    state = "complete bag"
    if not out.exists():
        rep = folder / "repaired"
        try:
            if repair_with_cli:
                r = subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "cli.main",
                        "bag",
                        "repair",
                        str(partial_path(out)),
                        "-o",
                        str(rep),
                    ],
                    cwd=ROOT,
                    capture_output=True,
                    text=True,
                )
                if r.returncode != 0:
                    raise RuntimeError(r.stderr.strip())
            else:
                repair_bag(partial_path(out), rep)
        except Exception as exc:  # noqa: BLE001 - reported as a figure, not raised
            if reached < flush_interval_s and "nothing recoverable" in str(exc):
                # killed before the first chunk flush: nothing was on disk yet, the loss is all
                # of the (under one second) mission
                return KillResult(
                    delay_s, reached, finished, "nothing flushed yet", 0, 0.0, reached, 0
                )
            return KillResult(
                delay_s,
                reached,
                finished,
                f"not recoverable: {exc}",
                0,
                float("nan"),
                float("nan"),
                0,
            )
        bag, state = rep, "repaired"
    with open_bag(bag) as reader:
        start = reader.start_time
    got = [(m.topic, m.log_time_ns, m.raw) for m in iter_messages(bag)]
    last = (max(t for _, t, _ in got) - start) / 1e9
    # events are left out of the comparison: a killed run's last ones differ by design (no mission_end)
    mismatched = sum(
        1 for topic, t, raw in got if topic != "/muqi/events" and reference.get((topic, t)) != raw
    )
    shutil.rmtree(folder, ignore_errors=True)
    return KillResult(delay_s, reached, finished, state, len(got), last, reached - last, mismatched)
