"""Live plotting of an exploration: the PF map, the path and the robot, as PNG frames or a window.

:class:`LivePlot` is an :class:`~muqi_graph.frontend.nav.explorer.ExplorerHooks`: every
``period_s`` of mission time (on the explorer's map updates) it renders the best particle's map
(map_server colours: black occupied, white free, grey unknown), the PF path so far (red) and the
robot (blue dot), and writes ``frame_NNNNN.png`` (NNNNN = mission time in tenths of a second)
into ``folder`` (whole files only, :func:`~muqi_graph.io.atomic.atomic_path`), and/or draws the
same image in a matplotlib window. Frames are drawn with Pillow (fast enough for a frame every
few seconds of a long mission); the window uses matplotlib's interactive mode.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from muqi_graph.errors import OutputError
from muqi_graph.frontend.nav.explorer import ExplorerHooks
from muqi_graph.frontend.pf.run import map_image
from muqi_graph.io.atomic import atomic_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from muqi_graph.frontend.pf.online import OnlineSlam


class LivePlot(ExplorerHooks):
    """Args:
    folder: where the PNG frames go (created); None: no frames.
    window: also show a matplotlib window (the caller checks that a display exists).
    period_s: mission time between frames, s.
    scale: pixels per map cell in the frames.
    """

    def __init__(
        self, folder: Path | None, window: bool = False, period_s: float = 5.0, scale: int = 2
    ) -> None:
        self.folder = None if folder is None else Path(folder)
        self.window = window
        self.period_s = period_s
        self.scale = scale
        self.frames: list[Path] = []
        self._last = -math.inf
        self._path: list[tuple[float, float]] = []
        self._fig: Figure | None = None
        if self.folder is not None:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise OutputError(
                    f"{self.folder}: cannot create the plot folder: {exc.strerror or exc}"
                ) from None

    def scan_update(self, t: float, slam: OnlineSlam) -> None:
        """Append the SLAM's pose (x, y) m, map frame, to the drawn path."""
        x, y, _ = slam.pose()
        self._path.append((x, y))

    def map_update(self, t: float, slam: OnlineSlam) -> None:
        """Render a frame (file and/or window) when ``period_s`` has passed since the last one."""
        if t - self._last < self.period_s:
            return
        self._last = t
        img = self.render(slam)
        if self.folder is not None:
            self._write(t, img)
        if self.window:
            self._show(t, img)

    def render(self, slam: OnlineSlam) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of the map with the path and the robot, row 0 = top."""
        from PIL import Image, ImageDraw

        cfg = slam.cfg
        gray, ox, oy = map_image(SimpleNamespace(maps=slam.pf.maps, best=slam.pf.best()), cfg)
        H, W = gray.shape
        s = self.scale
        im = Image.fromarray(gray).convert("RGB").resize((W * s, H * s), Image.Resampling.NEAREST)
        draw = ImageDraw.Draw(im)

        def px(x: float, y: float) -> tuple[float, float]:
            return (x - ox) / cfg.cell * s, (H - (y - oy) / cfg.cell) * s

        if len(self._path) >= 2:
            draw.line([px(x, y) for x, y in self._path], fill=(220, 30, 30), width=max(1, s // 2))
        x, y, yaw = slam.pose()
        cx, cy = px(x, y)
        r = 0.18 / cfg.cell * s
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], outline=(30, 60, 220), width=max(1, s // 2))
        draw.line(
            [(cx, cy), (cx + r * 1.6 * math.cos(yaw), cy - r * 1.6 * math.sin(yaw))],
            fill=(30, 60, 220),
            width=max(1, s // 2),
        )
        return np.asarray(im)

    def _write(self, t: float, img: np.ndarray) -> None:
        from PIL import Image

        assert self.folder is not None  # frames are written only with a folder
        path = self.folder / f"frame_{int(round(t * 10)):05d}.png"
        try:
            with atomic_path(path) as tmp:
                Image.fromarray(img).save(tmp, format="PNG")
        except OSError as exc:
            raise OutputError(f"{path}: cannot write the frame: {exc.strerror or exc}") from None
        self.frames.append(path)

    def _show(self, t: float, img: np.ndarray) -> None:
        import matplotlib.pyplot as plt

        if self._fig is None:
            plt.ion()
            self._fig, ax = plt.subplots(figsize=(7, 7))
            ax.set_axis_off()
            self._im = ax.imshow(img)
        else:
            self._im.set_data(img)
            self._im.set_extent((-0.5, img.shape[1] - 0.5, img.shape[0] - 0.5, -0.5))
        self._fig.axes[0].set_title(f"mission time {t:.0f} s")
        self._fig.canvas.draw_idle()
        plt.pause(0.001)
