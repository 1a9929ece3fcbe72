"""The thesis' corridor experiment (Figs. 4.12-4.13): 70 s of static nodding in a building corridor.

The thesis set the nodding lidar down, still, in the middle of a corridor (its Fig. 4.12 shows a
red frame; the text gives no coordinates) and mapped walls and columns for 70 s with an older
+-15 deg servo mount; its Fig. 4.13 shows the walls and the columns and no ceiling. It gives no
numbers. Here the robot stands still at the middle of the built-in ``corridor`` world,
(9.0 m, 0.0 m, 0 deg): half-way along the 20 m corridor, on its axis, between the column on the -y
wall at x = 7.5 and the one on the +y wall at x = 9.5. Two mounts are simulated (seed 0, default
noise): ``thesis_servo`` (tilt -15..+15 deg, the thesis' older mount) and ``default`` (the
project's -88..+88 deg stepper). Beams are placed with the ground-truth trajectory (the robot
stands still) and reconstructed with the default :class:`ReconConfig`.

Plane checks, in the style of ``muqi_graph/eval/dimensions.py`` (world frame, metres): for each
plane, the cloud points within ``BAND`` of its nominal coordinate inside the plane's plain region;
measured position = median coordinate; error = measured - nominal; sd = standard deviation.

* walls ``y-`` / ``y+`` (y = -1.0 / +1.0), x within 5 m of the robot, z in [0.1, 2.5], the
  columns' x slabs (+-0.1 m) left out; ``corridor_width`` = measured y+ - measured y-;
* the corridor-facing face of every column within 6 m of the robot
  (y = +-(1.0 - protrusion), x inside the column's 0.30 m less 3 cm each side); a column is
  "not seen" with fewer than ``MIN_POINTS`` points;
* the ceiling (z = 2.6) is reported as seen or not (the thesis' map has none).

Per-plane histograms to bench/results/corridor_static_walls.png; figures to
bench/results/corridor_static.json.

    .venv/bin/python -m bench.corridor_static [--bags /tmp/recon] [--duration 70]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from bench.common import RESULTS, repo_path, write_results

POSITION = (9.0, 0.0, 0.0)  # x m, y m, yaw deg (world frame): the corridor's middle, on its axis
MOUNTS = {"thesis_servo": (-15.0, 15.0), "default": (-88.0, 88.0)}  # tilt min, max deg
BAND = 0.05  # m: points this close to a nominal plane belong to it (columns protrude >= 0.15 m)
MIN_POINTS = 30
WALL_REACH = 5.0  # m along x from the robot for the wall checks
COLUMN_REACH = 6.0  # m: the A2's range


def simulate(bag: Path, tilt: tuple[float, float], duration: float) -> None:
    """Record ``duration`` s of static nodding at POSITION (seed 0) into ``bag``."""
    from muqi_graph.config import MuqiConfig
    from muqi_graph.mission.simulate import run_mission
    from muqi_graph.sim.world import load_world

    cfg = MuqiConfig().model_copy(deep=True)
    cfg.world.name = "corridor"
    cfg.tilt.min_deg, cfg.tilt.max_deg = tilt
    cfg.sim.duration_s = duration
    x, y, yaw = POSITION
    world = load_world("corridor", start_pose=(x, y, math.radians(yaw)))
    run_mission(cfg, world, [], bag, overwrite=True)


def planes(dims: dict) -> list[dict]:
    """The plane checks: name, axis (0/1/2), nominal coordinate, region {axis: (min, max)}, exclude."""
    from muqi_graph.sim.worlds import _CORRIDOR_COLUMNS  # the generator's column table

    hw, h, cs = dims["corridor_width"] / 2, dims["ceiling_height"], dims["column_size"]
    x0 = POSITION[0]
    cols = [(xc - cs / 2 - 0.1, xc + cs / 2 + 0.1) for xc, _s, _p in _CORRIDOR_COLUMNS]
    wall_region = {0: (x0 - WALL_REACH, x0 + WALL_REACH), 2: (0.1, h - 0.1)}
    out = [
        {"name": "wall y-", "axis": 1, "coord": -hw, "region": wall_region, "exclude": cols},
        {"name": "wall y+", "axis": 1, "coord": hw, "region": wall_region, "exclude": cols},
    ]
    for xc, side, p in _CORRIDOR_COLUMNS:
        if abs(xc - x0) > COLUMN_REACH:
            continue
        out.append(
            {
                "name": f"column x={xc:g} ({'+' if side > 0 else '-'}y, {p:.2f} m)",
                "axis": 1,
                "coord": side * (hw - p),
                "region": {0: (xc - cs / 2 + 0.03, xc + cs / 2 - 0.03), 2: (0.1, h - 0.1)},
                "exclude": [],
            }
        )
    out.append(
        {
            "name": "ceiling",
            "axis": 2,
            "coord": h,
            "region": {0: (x0 - WALL_REACH, x0 + WALL_REACH), 1: (-hw + 0.3, hw - 0.3)},
            "exclude": [],
        }
    )
    return out


def residuals(points: np.ndarray, plane: dict) -> np.ndarray:
    """Coordinate minus nominal of the points (P, 3) of ``plane``'s region within BAND of it, m."""
    ax = plane["axis"]
    keep = np.abs(points[:, ax] - plane["coord"]) <= BAND
    for o, (a, b) in plane["region"].items():
        keep &= (points[:, o] >= a) & (points[:, o] <= b)
    for a, b in plane["exclude"]:
        keep &= ~((points[:, 0] >= a) & (points[:, 0] <= b))
    return points[keep, ax] - plane["coord"]


def measure(points: np.ndarray, dims: dict) -> tuple[list[dict], dict[str, np.ndarray]]:
    rows, res = [], {}
    for pl in planes(dims):
        r = residuals(points, pl)
        res[pl["name"]] = r
        row = {"plane": pl["name"], "nominal_m": pl["coord"], "points": int(len(r))}
        if len(r) < MIN_POINTS:
            row |= {
                "measured_m": None,
                "error_m": None,
                "sd_m": None,
                "why": f"fewer than {MIN_POINTS} points",
            }
        else:
            row |= {
                "measured_m": pl["coord"] + float(np.median(r)),
                "error_m": float(np.median(r)),
                "sd_m": float(r.std()),
            }
        rows.append(row)
    return rows, res


def run_mount(name: str, bag: Path, dims: dict) -> tuple[dict, dict[str, np.ndarray]]:
    from muqi_graph.backend.ingest import read_mission
    from muqi_graph.recon import ReconConfig, reconstruct_scans

    m = read_mission(bag)
    T = m.static_tf[("base_link", "tilt_motor")]
    d = float(m.static_tf[("tilt_link", "laser")][2, 3])
    r = reconstruct_scans(m.scans, m.ground_truth, m.tilt_t, m.tilt, T, d, ReconConfig())
    pts = r.points
    gt0 = m.ground_truth.xyz[0]
    if (
        np.hypot(gt0[0] - POSITION[0], gt0[1] - POSITION[1]) > 0.05
    ):  # odom frame: shift to the world
        pts = pts + np.array([POSITION[0], POSITION[1], 0.0])
    rows, res = measure(pts, dims)
    by = {rw["plane"]: rw for rw in rows}
    lo, hi = by["wall y-"], by["wall y+"]
    width = (
        None
        if lo["measured_m"] is None or hi["measured_m"] is None
        else hi["measured_m"] - lo["measured_m"]
    )
    cols = [rw for rw in rows if rw["plane"].startswith("column")]
    fig = {
        "tilt_deg": list(MOUNTS[name]),
        "bag": repo_path(bag),
        "duration_s": float(m.scans.t[-1] - m.scans.t[0]),
        "beams": int(r.stats["beams_in"]),
        "points": int(len(pts)),
        "planes": rows,
        "corridor_width_m": width,
        "corridor_width_error_m": None if width is None else width - dims["corridor_width"],
        "columns_seen": sum(c["measured_m"] is not None for c in cols),
        "columns_in_range": len(cols),
        "ceiling_seen": by["ceiling"]["measured_m"] is not None,
    }
    return fig, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bags", type=Path, default=Path("/tmp/recon"))
    ap.add_argument("--duration", type=float, default=70.0, help="s of static nodding (thesis: 70)")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from muqi_graph.sim.worlds import build_world

    dims = build_world("corridor").dimensions
    figures: dict = {
        "position": list(POSITION),
        "duration_s": args.duration,
        "mounts": {},
        "thesis": "Figs. 4.12-4.13: walls and columns mapped, no ceiling (+-15 deg servo); no numbers",
    }
    all_res = {}
    for name, tilt in MOUNTS.items():
        bag = args.bags / f"corridor_static_{name}"
        if not bag.exists():
            simulate(bag, tilt, args.duration)
        fig, res = run_mount(name, bag, dims)
        figures["mounts"][name] = fig
        all_res[name] = res
        print(f"== mount {name} (tilt {tilt[0]:+.0f}..{tilt[1]:+.0f} deg), {fig['points']} points")
        print(
            f"   {'plane':28s} {'nominal':>8s} {'measured':>9s} {'error mm':>9s} {'sd mm':>6s} {'n':>6s}"
        )
        for rw in fig["planes"]:
            if rw["measured_m"] is None:
                print(
                    f"   {rw['plane']:28s} {rw['nominal_m']:8.3f} {'not seen':>9s} {'':>9s} {'':>6s} {rw['points']:6d}"
                )
            else:
                print(
                    f"   {rw['plane']:28s} {rw['nominal_m']:8.3f} {rw['measured_m']:9.4f} {rw['error_m'] * 1000:9.2f} "
                    f"{rw['sd_m'] * 1000:6.2f} {rw['points']:6d}"
                )
        w = fig["corridor_width_m"]
        wtxt = (
            "not measured"
            if w is None
            else f"{w:.4f} m (error {fig['corridor_width_error_m'] * 1000:+.2f} mm)"
        )
        print(
            f"   corridor width {wtxt}; "
            f"columns seen {fig['columns_seen']} of {fig['columns_in_range']} in range; ceiling seen: {fig['ceiling_seen']}"
        )
    names = [pl["name"] for pl in planes(dims) if pl["name"] != "ceiling"]
    f, axes = plt.subplots(
        len(MOUNTS), len(names), figsize=(2.6 * len(names), 2.8 * len(MOUNTS)), squeeze=False
    )
    for i, mount in enumerate(MOUNTS):
        for j, pname in enumerate(names):
            ax, v = axes[i, j], all_res[mount][pname]
            if len(v):
                ax.hist(v * 1000, bins=40, range=(-BAND * 1000, BAND * 1000), color=f"C{i}")
                ax.axvline(float(np.median(v)) * 1000, color="r", ls="--", lw=1)
            ax.axvline(0, color="k", lw=1)
            ax.set_title(
                f"{pname}\n{mount}: n = {len(v)}"
                + (f", sd {v.std() * 1000:.1f} mm" if len(v) else ""),
                fontsize=7,
            )
            ax.set_xlabel("residual (mm)", fontsize=7)
            ax.tick_params(labelsize=6)
    f.suptitle(
        f"Corridor, static nodding {args.duration:g} s at x = {POSITION[0]:g} m (cf. thesis Figs. 4.12-4.13): "
        "residuals of wall and column-face points",
        fontsize=9,
    )
    f.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / "corridor_static_walls.png"
    f.savefig(png, dpi=90)
    figures["plot"] = png.name
    print(f"wrote {png} and {write_results('corridor_static', figures)}")


if __name__ == "__main__":
    main()
