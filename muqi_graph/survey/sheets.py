"""Section sheets: PNG pages of section outlines in a grid (matplotlib, Agg backend), each panel
in section coordinates (u right, v up, m; the same extent on every panel) at equal aspect with a
1 m grid, labelled with drift, chainage and area, the station origin marked by a red cross; an
optional design ring per station drawn dashed."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from muqi_graph.errors import InputError, OutputError
from muqi_graph.io.atomic import atomic_path

if TYPE_CHECKING:
    from muqi_graph.survey.sections import Section


def sheet_paths(path_png: str | Path, n: int) -> list[Path]:
    """``sections.png`` -> ``sections_01.png`` ... ``sections_NN.png`` (n sheets)."""
    p = Path(path_png)
    width = max(2, len(str(n)))
    return [p.with_name(f"{p.stem}_{i + 1:0{width}d}{p.suffix or '.png'}") for i in range(n)]


def write_section_sheets(
    path_png: str | Path,
    sections: list[Section],
    *,
    per_sheet: int = 12,
    design_rings: Mapping[int, np.ndarray] | None = None,
    dpi: int = 100,
) -> list[Path]:
    """Write sheets of ``per_sheet`` section panels each; returns the files written.

    Args:
        path_png: e.g. ``survey/sections.png``: sheets go to ``sections_01.png``, ... (atomic).
        sections: drawn in the given order; incomplete ones get an empty panel marked so.
        per_sheet: panels per sheet (a near-square grid).
        design_rings: station index -> (Q, 2) design outline in section coordinates (dashed).
        dpi: resolution of the PNGs.

    Raises:
        InputError: ``per_sheet`` < 1.
        OutputError: a sheet cannot be written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    if per_sheet < 1:
        raise InputError(f"sheets: per_sheet must be >= 1, got {per_sheet}")
    if not sections:
        return []
    n_sheets = (len(sections) + per_sheet - 1) // per_sheet
    paths = sheet_paths(path_png, n_sheets)
    ncol = int(np.ceil(np.sqrt(per_sheet)))
    nrow = int(np.ceil(per_sheet / ncol))
    rings = [s.ring for s in sections if s.complete and len(s.ring)]
    if rings:
        allr = np.concatenate(rings)
        lo = np.floor(allr.min(axis=0)) - 1.0
        hi = np.ceil(allr.max(axis=0)) + 1.0
    else:
        lo, hi = np.array([-3.0, -1.0]), np.array([3.0, 5.0])
    size = hi - lo
    pw, ph = size[0], size[1] + 1.0  # panel in metres, 1 m for the label
    # one Axes per sheet, panels placed by offset: 20 separate Axes cost seconds per sheet
    for i, out in enumerate(paths):
        chunk = sections[i * per_sheet : (i + 1) * per_sheet]
        fig = plt.figure(figsize=(2.2 * ncol * pw / ph, 2.2 * nrow))
        ax = fig.add_axes((0.01, 0.01, 0.98, 0.98))
        grid, frames, lines, dashed = [], [], [], []
        for n, s in enumerate(chunk):
            ox = (n % ncol) * pw - lo[0]
            oy = -(n // ncol) * ph - lo[1] - ph
            x0, y0 = ox + lo[0], oy + lo[1]
            for gx in np.arange(lo[0], hi[0] + 0.5):
                grid.append([(ox + gx, y0), (ox + gx, oy + hi[1])])
            for gy in np.arange(lo[1], hi[1] + 0.5):
                grid.append([(x0, oy + gy), (ox + hi[0], oy + gy)])
            frames.append(
                [(x0, y0), (ox + hi[0], y0), (ox + hi[0], y0 + ph), (x0, y0 + ph), (x0, y0)]
            )
            if s.complete and len(s.ring):
                r = np.vstack([s.ring, s.ring[:1]])
                lines.append(r + (ox, oy))
                label = f"drift {s.drift}  ch {s.chainage:.1f} m  {s.area:.2f} m2"
            else:
                label = f"drift {s.drift}  ch {s.chainage:.1f} m  incomplete"
            if design_rings is not None and s.station in design_rings:
                d = np.asarray(design_rings[s.station], dtype=np.float64)
                dashed.append(np.vstack([d, d[:1]]) + (ox, oy))
            ax.plot([ox], [oy], "r+", ms=4)
            ax.text(x0 + 0.2, oy + hi[1] + 0.5, label, fontsize=6, va="center")
        ax.add_collection(LineCollection(grid, colors="0.85", linewidths=0.3))
        ax.add_collection(LineCollection(frames, colors="0.4", linewidths=0.6))
        ax.add_collection(LineCollection(lines, colors="k", linewidths=0.8))
        if dashed:
            ax.add_collection(
                LineCollection(dashed, colors="b", linewidths=0.7, linestyles="dashed")
            )
        ax.set_xlim(-0.1, ncol * pw + 0.1)
        ax.set_ylim(-nrow * ph - 0.1, 0.1)
        ax.set_aspect("equal")
        ax.axis("off")
        try:
            with atomic_path(out) as tmp:
                fig.savefig(tmp, dpi=dpi, format="png")
        except OSError as exc:
            raise OutputError(f"{out}: cannot write section sheet: {exc}") from None
        finally:
            plt.close(fig)
    return paths
