"""The thesis' Fig. 4.1: the polar controller from the origin to (3 m, 3 m, 90 deg), no obstacles.

Runs the default configuration on the simulated Kobuki (noise off, as the thesis' Gazebo run),
prints settling time and final errors beside the thesis' figure (< 20 s), writes the time series
plot (x, v, theta, w over time, like the thesis' four panels) to bench/results/polar_fig41.png
and the figures to bench/results/polar_fig41.json.

    .venv/bin/python -m bench.polar_fig41
"""

from __future__ import annotations

import math

import numpy as np

from bench.common import RESULTS, write_results
from muqi_graph.config import MuqiConfig, noise_free
from muqi_graph.frontend.polar import RouteFollower
from muqi_graph.io.route import Waypoint
from muqi_graph.sim.kinematics import DiffDriveBase


def main() -> None:
    cfg = noise_free(
        MuqiConfig.model_validate({"controller": {"cruise_speed": 0.3}})
    )  # the thesis' speed
    base = DiffDriveBase(cfg.robot, cfg.odometry, np.random.default_rng(0), (0.0, 0.0, 0.0))
    follower = RouteFollower([Waypoint(3.0, 3.0, math.pi / 2)], cfg.controller, cfg.robot)
    dt = 1.0 / cfg.sim.control_rate_hz
    rows = []
    t = 0.0
    settle_t = float("nan")
    while t < 30.0:  # keep running after settling to show it stays put
        v, w = follower.command(base.odom)
        base.step(v, w, dt)
        t += dt
        rows.append((t, base.x, base.y, base.yaw, base.v, base.w))
        if follower.done and math.isnan(settle_t):
            settle_t = t
    data = np.array(rows)
    err = math.hypot(base.x - 3.0, base.y - 3.0)
    herr = abs(math.degrees(base.yaw - math.pi / 2))
    overshoot = max(0.0, math.degrees(data[:, 3].max() - math.pi / 2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    panels = [
        (1, "x (m)", 3.0),
        (4, "v (m/s)", None),
        (3, "theta (deg)", 90.0),
        (5, "w (rad/s)", None),
    ]
    for a, (col, label, goal) in zip(ax.ravel(), panels):
        y = np.degrees(data[:, col]) if "deg" in label else data[:, col]
        a.plot(data[:, 0], y)
        if goal is not None:
            a.axhline(goal, color="k", ls="--", lw=0.8)
        a.axvline(settle_t, color="r", ls=":", lw=0.8)
        a.set_ylabel(label)
        a.grid(alpha=0.3)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    fig.suptitle(
        f"Polar controller to (3 m, 3 m, 90 deg): settled at {settle_t:.1f} s, "
        f"error {err * 100:.2f} cm / {herr:.2f} deg (thesis Fig. 4.1: < 20 s)"
    )
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / "polar_fig41.png"
    fig.savefig(png, dpi=90)
    figures = {
        "settle_s": settle_t,
        "final_error_m": err,
        "final_heading_error_deg": herr,
        "heading_overshoot_deg": overshoot,
        "thesis_settle_s": "< 20",
        "gains": cfg.controller.model_dump(),
        "plot": png.name,
    }
    path = write_results("polar_fig41", figures)
    print(
        f"settled in {settle_t:.2f} s (thesis: < 20 s); final error {err * 100:.2f} cm, {herr:.2f} deg; "
        f"heading overshoot {overshoot:.1f} deg -> {path}, {png}"
    )


if __name__ == "__main__":
    main()
