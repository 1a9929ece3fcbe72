"""``map.png`` of ``muqi slam2d``: the map with the filter's health over time under it.

The map is the map_server image of ``map.pgm`` (row 0 = top = highest y). Under it, four strips
share one time axis (s from the first scan): N_eff, the share of particles whose match held, the
share of the favoured particle's beams near a wall, and the reported path's step against the
odometry since the update before (m); ``series`` is the filter's ``health["series"]``. Where a
run is likely broken, a red ring on the map (at ``mark_px``: column, row) and a red line across
the strips (at ``mark_t`` s) say where and when.

Drawn with Pillow rather than matplotlib: the front end stays below the plotting layers, and a
few polylines need no more.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from PIL import Image, ImageDraw

STRIP_H = 56  # px per strip
MIN_WIDTH = 720  # px: the strips stay readable under a small map
MARGIN = 8  # px
RED = (200, 30, 30)
LINE = (30, 60, 150)
GRID = (200, 200, 200)

# (series key, its times' key, label, fixed upper bound or None: the series' own maximum)
STRIPS = (
    ("neff", "t_s", "N_eff", None),
    ("matched_fraction", "t_s", "particles whose match held", 1.0),
    ("beams_on_walls", "t_s", "beams near a wall, favoured particle", 1.0),
    ("step_vs_odometry_m", "step_t_s", "step against odometry, m", None),
)


def _strip(
    draw: Any,
    top: int,
    width: int,
    t: np.ndarray,
    v: np.ndarray,
    label: str,
    hi: float | None,
    span: float,
) -> None:
    """One strip at pixel row ``top``: the values ``v`` over times ``t`` (s) on [0, span]."""
    x0, x1 = MARGIN, width - MARGIN
    y0, y1 = top + 14, top + STRIP_H - 4  # plot area below the label
    upper = float(hi if hi is not None else max(float(np.max(v)) if len(v) else 1.0, 1e-6))
    draw.rectangle([x0, y0, x1, y1], outline=GRID)
    draw.text((x0, top), f"{label} (0 to {upper:.3g})", fill=(0, 0, 0))
    if len(v) == 0:
        return
    xs = x0 + (x1 - x0) * np.clip(np.asarray(t, float) / max(span, 1e-9), 0.0, 1.0)
    ys = y1 - (y1 - y0) * np.clip(np.asarray(v, float) / upper, 0.0, 1.0)
    pts = list(zip(xs.tolist(), ys.tolist(), strict=True))
    if len(pts) == 1:
        draw.point(pts, fill=LINE)
    else:
        draw.line(pts, fill=LINE, width=1)


def map_sheet(
    img: np.ndarray,
    series: dict | None,
    span: float,
    mark_px: tuple[float, float] | None = None,
    mark_t: float | None = None,
) -> np.ndarray:
    """The map image ``img`` (H, W) uint8 with the health strips of ``series`` under it, over
    ``span`` s: (H + 4 * STRIP_H + 14, max(W, MIN_WIDTH), 3) uint8 RGB (just the map, in RGB,
    without ``series``)."""
    h, w = img.shape
    width = max(w, MIN_WIDTH)
    n = len(STRIPS) if series else 0
    sheet = Image.new("RGB", (width, h + n * STRIP_H + (14 if n else 0)), (255, 255, 255))
    sheet.paste(Image.fromarray(img).convert("RGB"), (0, 0))
    draw = ImageDraw.Draw(sheet)
    if mark_px is not None:
        c, r = mark_px
        rad = max(8, min(h, w) // 30)
        draw.ellipse([c - rad, r - rad, c + rad, r + rad], outline=RED, width=3)
    if not series:
        return np.asarray(sheet)
    for k, (key, t_key, label, hi) in enumerate(STRIPS):
        t, v = np.asarray(series[t_key], float), np.asarray(series[key], float)
        _strip(draw, h + k * STRIP_H, width, t, v, label, hi, span)
    bottom = h + n * STRIP_H
    draw.text((MARGIN, bottom), "0 s", fill=(0, 0, 0))
    draw.text((width - MARGIN - 60, bottom), f"{span:.0f} s", fill=(0, 0, 0))
    if mark_t is not None:
        x = MARGIN + (width - 2 * MARGIN) * min(max(mark_t / max(span, 1e-9), 0.0), 1.0)
        draw.line([(x, h), (x, bottom)], fill=RED, width=2)
    return np.asarray(sheet)
