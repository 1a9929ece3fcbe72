"""PNG plots of evaluations (matplotlib, Agg backend: no display needed).

Every function writes one PNG atomically and returns its path. Units: m, s, deg.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from muqi_graph.io.atomic import atomic_path


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig: Any, path: str | Path) -> Path:
    """Write ``fig`` as a PNG atomically and close it."""
    plt = pyplot()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def plot_trajectories(
    path: str | Path,
    ref_xy: np.ndarray | None,
    est_xy: np.ndarray,
    title: str = "trajectory",
    loops: list[tuple[np.ndarray, np.ndarray, bool | None]] | None = None,
    background: tuple[np.ndarray, tuple[float, float, float, float]] | None = None,
) -> Path:
    """Top view of the estimate (and reference) x-y (m); ``loops``: (xy_i, xy_j, true? or None)
    segments; ``background``: (image, (x0, x1, y0, y1)) drawn below, e.g. the plan slice."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 6))
    if background is not None:
        img, ext = background
        ax.imshow(img, cmap="gray", extent=ext, origin="upper", vmin=0, vmax=255, alpha=0.6)
    if ref_xy is not None:
        ax.plot(ref_xy[:, 0], ref_xy[:, 1], "k-", lw=1.2, label="ground truth")
    ax.plot(est_xy[:, 0], est_xy[:, 1], "-", color="tab:blue", lw=1.0, label="estimate")
    labelled: set[str] = set()
    for a, b, ok in loops or []:  # ok: True / False against ground truth, None when unknown
        name = {True: "true loop", False: "false loop", None: "accepted loop"}[ok]
        ax.plot(
            [a[0], b[0]],
            [a[1], b[1]],
            "-",
            color={True: "tab:green", False: "tab:red", None: "tab:orange"}[ok],
            lw=1.5,
            label=None if name in labelled else name,
        )
        labelled.add(name)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return save_png(fig, path)


def plot_series(path: str | Path, t: np.ndarray, v: np.ndarray, ylabel: str, title: str) -> Path:
    """A value over time (s)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(t - t[0], v, "-", lw=1.0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return save_png(fig, path)


def plot_histogram(
    path: str | Path, values: dict[str, np.ndarray], xlabel: str, title: str, bins: int = 50
) -> Path:
    """Histograms of one or more error vectors (one colour each)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    allv = (
        np.concatenate([np.asarray(v, float) for v in values.values()]) if values else np.zeros(0)
    )
    if allv.size:
        edges = np.linspace(0.0, float(np.percentile(allv, 99.5)) or 1e-3, bins + 1)
        for name, v in values.items():
            ax.hist(np.clip(v, 0, edges[-1]), bins=edges, alpha=0.6, label=f"{name} ({len(v)})")
        ax.legend(fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return save_png(fig, path)


def trajectory_plots(res: Any, out: str | Path, prefix: str = "") -> list[Path]:
    """The plots of a :class:`muqi_graph.eval.ape_rpe.TrajectoryEvaluation`: top view, APE over
    time, RPE histogram. Returns the written paths."""
    out = Path(out)
    u = res.rpe_unit
    return [
        plot_trajectories(
            out / f"{prefix}trajectory.png",
            res.ref.xyz[:, :2],
            res.est.xyz[:, :2],
            f"estimate vs ground truth (align {res.align})",
        ),
        plot_series(
            out / f"{prefix}ape.png",
            res.ref.t,
            res.ape,
            "APE [m]",
            f"APE, rmse {np.sqrt(np.mean(res.ape**2)):.4f} m",
        ),
        plot_histogram(
            out / f"{prefix}rpe_hist.png",
            {f"per {res.rpe_delta:g} {u}": res.rpe_trans},
            "RPE translation [m]",
            f"RPE per {res.rpe_delta:g} {u}",
        ),
    ]


def plot_wall_histograms(path: str | Path, residuals: dict[str, np.ndarray]) -> Path:
    """One small histogram per wall plane of the cloud's residuals (coordinate - nominal, cm)."""
    plt = pyplot()
    n = max(1, len(residuals))
    cols = 2
    rows = (n + 1) // 2
    fig, axes = plt.subplots(rows, cols, figsize=(8, 2.2 * rows), squeeze=False)
    for ax, (name, r) in zip(axes.ravel(), residuals.items()):
        if len(r):
            ax.hist(np.asarray(r) * 100, bins=40, range=(-8, 8), color="tab:blue")
            ax.axvline(float(np.median(r)) * 100, color="tab:red", lw=1)
        else:
            ax.text(0.5, 0.5, "not seen", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(
            f"{name}  ({len(r)} pts, median "
            f"{np.median(r) * 100 if len(r) else float('nan'):+.2f} cm)",
            fontsize=8,
        )
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(residuals) :]:
        ax.axis("off")
    fig.supxlabel("residual to the nominal plane [cm]", fontsize=9)
    fig.tight_layout()
    return save_png(fig, path)


def map_plots(map_eval: Any, walls: dict[str, np.ndarray], out: str | Path) -> list[Path]:
    """Error histograms of a :class:`muqi_graph.eval.map_metrics.MapEvaluation` and the walls."""
    out = Path(out)
    h = {"cloud to truth": map_eval.c2m}
    if map_eval.mesh_to_truth is not None:
        h["mesh to truth"] = map_eval.mesh_to_truth
    paths = [
        plot_histogram(out / "c2m_hist.png", h, "distance to the true surface [m]", "map error")
    ]
    if walls:
        paths.append(plot_wall_histograms(out / "walls_hist.png", walls))
    return paths


def plot_timings(
    path: str | Path, timings: dict[str, float], title: str = "time per stage"
) -> Path:
    """Horizontal bars of seconds per stage."""
    plt = pyplot()
    names = list(timings)
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(names) + 1.2))
    ax.barh(names, [timings[k] for k in names], color="tab:blue")
    for k, name in enumerate(names):
        ax.text(timings[name], k, f" {timings[name]:.2f} s", va="center", fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("wall time [s]")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    return save_png(fig, path)


def coverage_plot(path: str | Path, curve: np.ndarray) -> Path:
    """Known area (m2) and known fraction of the reachable floor (%) over time: ``curve`` (N, 3) of
    (t s, m2, fraction or NaN) from :func:`muqi_graph.eval.online.coverage_curve`."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(curve[:, 0], curve[:, 1], color="tab:blue")
    ax.set_xlabel("mission time [s]")
    ax.set_ylabel("known area [m²]", color="tab:blue")
    if np.isfinite(curve[:, 2]).any():
        ax2 = ax.twinx()
        ax2.plot(curve[:, 0], 100 * curve[:, 2], color="tab:green")
        ax2.set_ylabel("reachable floor known [%]", color="tab:green")
        ax2.set_ylim(0, 105)
    ax.set_title("exploration coverage over time")
    ax.grid(alpha=0.3)
    return save_png(fig, path)
