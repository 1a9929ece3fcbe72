"""Both emulators and their shared physics, run in real time in one thread."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from muqi_graph.config import MuqiConfig
from muqi_graph.mission.emulate.core import EmulatedMuqi
from muqi_graph.mission.emulate.faults import FaultPlan
from muqi_graph.mission.emulate.kobuki_emulator import KobukiEmulator
from muqi_graph.mission.emulate.lidar_emulator import RPLidarEmulator
from muqi_graph.mission.emulate.pty_port import PtyPort
from muqi_graph.sim.world import World

TICK_S = 0.002  # loop period of the emulator thread


class EmulatorSet:
    """An emulated muqi: ``folder/lidar`` and ``folder/base`` are links to its two ptys.

    Args:
        config: resolved configuration (robot, odometry noise, lidar, tilt, seed).
        world: the simulated world.
        folder: where the links go (created).
        faults: what to inject.
    """

    def __init__(
        self, config: MuqiConfig, world: World, folder: str | Path, faults: FaultPlan | None = None
    ) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.faults = faults or FaultPlan()
        self.core = EmulatedMuqi(config, world)
        self.lidar_port = PtyPort(self.folder / "lidar")
        self.base_port = PtyPort(self.folder / "base")
        self.lidar = RPLidarEmulator(self.core, self.lidar_port, self.faults)
        self.base = KobukiEmulator(self.core, self.base_port, self.faults)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0_monotonic = 0.0
        self.error: BaseException | None = None

    @property
    def lidar_path(self) -> str:
        """Path of the lidar's pty link."""
        return str(self.folder / "lidar")

    @property
    def base_path(self) -> str:
        """Path of the base's pty link."""
        return str(self.folder / "base")

    def now(self) -> float:
        """Emulator time, s since :meth:`start`."""
        return time.monotonic() - self.t0_monotonic

    def step(self, now: float) -> None:
        """Advance the emulated robot to ``now`` (s) and serve both devices."""
        with self.core.lock:
            self.core.advance_to(now)
            self.base.pump(now)
            self.lidar.pump(now)

    def run(self, duration: float | None = None) -> None:
        """Serve until :meth:`stop` (or ``duration`` s)."""
        if self._thread is None or threading.current_thread() is not self._thread:
            self.t0_monotonic = self.core.t0_monotonic = time.monotonic()
        try:
            while not self._stop.is_set():
                now = self.now()
                if duration is not None and now >= duration:
                    break
                self.step(now)
                time.sleep(TICK_S)
        except BaseException as exc:  # surfaced to the owner of the thread
            self.error = exc
            raise

    def start(self) -> EmulatorSet:
        """Run in a background thread."""
        self.t0_monotonic = self.core.t0_monotonic = time.monotonic()
        self._thread = threading.Thread(target=self.run, name="muqi-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close both ports."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.lidar_port.close()
        self.base_port.close()

    def write_truth(self, path: str | Path) -> Path:
        """The true trajectory as TUM text (host monotonic time, x y z qx qy qz qw), for
        evaluation."""
        import math

        path = Path(path)
        lines = []
        for g in list(self.core.truth):
            lines.append(
                f"{self.t0_monotonic + g.t:.6f} {g.x:.6f} {g.y:.6f} {g.z:.6f} 0 0 "
                f"{math.sin(g.yaw / 2):.9f} {math.cos(g.yaw / 2):.9f}"
            )
        path.write_text("\n".join(lines) + "\n")
        return path

    def summary(self) -> dict:
        """JSON-ready counts of what happened: requests, frames, commands, collisions, dropped
        bytes."""
        return {
            "lidar_requests": [f"0x{c:02X}" for c in self.lidar.requests],
            "base_frames": self.base.frames_sent,
            "base_commands": len(self.base.commands),
            "collisions": self.core.collisions,
            "lidar_dropped_bytes": self.lidar_port.dropped_bytes,
            "base_dropped_bytes": self.base_port.dropped_bytes,
        }

    def summary_json(self) -> str:
        """The :meth:`summary` as JSON text."""
        return json.dumps(self.summary())
