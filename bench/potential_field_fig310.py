"""The thesis' Fig. 3.10: the artificial potential field from q0 = (2, 18) to q_goal = (10, 4).

The thesis places "three obstacles at different positions of the workspace" but its text gives
neither their positions nor sizes, and the figure is missing from the text we have. The layout
used here is therefore our own choice, stated in the results file: three round obstacles, two
of them near the straight line from start to goal so that the path has to bend around them:

    A: centre (4.6, 14.0), radius 1.0      B: centre (7.4, 9.0), radius 1.2
    C: centre (12.0, 11.0), radius 1.0     (workspace 0..20 x 0..20, units as the thesis: m)

Each obstacle is its own point set (outline sampled every 5 cm), so the repulsive fields add up
as in Fig. 3.10b. Gains: zeta = 1, eta = 40, Q* = 1.5 m, step 0.25 m (the thesis tunes its gains
by trial and error and does not print them). The robot is a point (no orientation), as in the
thesis' simulation. Writes a three-panel plot like Fig. 3.10 ((a) attractive, (b) repulsive,
(c) total field with the path) to bench/results/potential_field_fig310.png and the figures to
bench/results/potential_field_fig310.json.

    .venv/bin/python -m bench.potential_field_fig310
"""

from __future__ import annotations

import numpy as np

from bench.common import RESULTS, write_results
from muqi_graph.frontend.nav.potential_field import (
    Obstacles,
    attractive_gradient,
    circle_points,
    descend,
    repulsive_gradient,
)
from muqi_graph.frontend.nav.settings import NavConfig

START = (2.0, 18.0)
GOAL = (10.0, 4.0)
CIRCLES = [((4.6, 14.0), 1.0), ((7.4, 9.0), 1.2), ((12.0, 11.0), 1.0)]


def signed_clearance(p: np.ndarray) -> np.ndarray:
    """Distance (m) of points (K, 2) to the nearest obstacle edge; negative inside an obstacle."""
    return np.min([np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - r for c, r in CIRCLES], axis=0)


def main() -> None:
    cfg = NavConfig(zeta=1.0, eta=40.0, q_star=1.5, step=0.25)
    obstacles = Obstacles([circle_points(c, r) for c, r in CIRCLES])
    path = descend(START, GOAL, obstacles, cfg, tolerance=0.05, max_steps=400)
    end_err = float(np.hypot(path[-1, 0] - GOAL[0], path[-1, 1] - GOAL[1]))
    reached = end_err <= 0.05
    clear = signed_clearance(path)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    straight = float(np.hypot(GOAL[0] - START[0], GOAL[1] - START[1]))
    # does the path actually bend around the obstacles? the straight line would cut A and B
    line = np.linspace(START, GOAL, 400)
    line_min_clear = float(signed_clearance(line).min())

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = np.linspace(0.25, 19.75, 40)
    X, Y = np.meshgrid(g, g)
    Q = np.column_stack([X.ravel(), Y.ravel()])
    fa = -attractive_gradient(Q, np.array(GOAL), cfg.zeta)
    fr = -repulsive_gradient(Q, obstacles, cfg.eta, cfg.q_star)
    inside = np.zeros(len(Q), bool)
    for c, r in CIRCLES:
        inside |= np.hypot(Q[:, 0] - c[0], Q[:, 1] - c[1]) < r
    fig, ax = plt.subplots(1, 3, figsize=(15, 5.2))
    for a, f, title in zip(
        ax, (fa, fr, fa + fr), ("(a) attraction", "(b) repulsion", "(c) navigation (total)")
    ):
        n = np.linalg.norm(f, axis=1)
        u = np.where(n[:, None] > 0, f / np.maximum(n, 1e-12)[:, None], 0.0)
        u[inside] = 0.0
        a.quiver(
            Q[:, 0],
            Q[:, 1],
            u[:, 0],
            u[:, 1],
            np.log10(np.maximum(n, 1e-6)),
            cmap="viridis",
            scale=45,
            width=0.003,
        )
        for c, r in CIRCLES:
            a.add_patch(plt.Circle(c, r, color="tab:red", alpha=0.8))
            a.add_patch(plt.Circle(c, r + cfg.q_star, color="tab:red", fill=False, ls=":", lw=0.8))
        a.plot(*START, "ks", ms=7)
        a.plot(*GOAL, "k*", ms=12)
        if title.startswith("(c)") or title.startswith("(a)"):
            a.plot(path[:, 0], path[:, 1], "o", color="white", mec="k", mew=0.4, ms=3.5)
        a.set_xlim(0, 20)
        a.set_ylim(0, 20)
        a.set_aspect("equal")
        a.set_title(title)
    fig.suptitle(
        f"Potential field (thesis Fig. 3.10): start {START}, goal {GOAL}; "
        f"{'reached' if reached else 'NOT reached'} in {len(path) - 1} steps, path {length:.2f} m, "
        f"min clearance {clear.min():.2f} m"
    )
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    png = RESULTS / "potential_field_fig310.png"
    fig.savefig(png, dpi=80)
    figures = {
        "start": START,
        "goal": GOAL,
        "reached": bool(reached),
        "final_error_m": end_err,
        "steps": len(path) - 1,
        "path_length_m": length,
        "straight_line_m": straight,
        "min_clearance_m": float(clear.min()),
        "straight_line_min_clearance_m": line_min_clear,
        "obstacles": [{"center": c, "radius": r} for c, r in CIRCLES],
        "obstacle_layout_source": "chosen here: the thesis text gives no positions (figure not in the text)",
        "gains": {"zeta": cfg.zeta, "eta": cfg.eta, "q_star": cfg.q_star, "step": cfg.step},
        "plot": png.name,
    }
    path_json = write_results("potential_field_fig310", figures)
    print(
        f"goal {'reached' if reached else 'NOT reached'}: {len(path) - 1} steps, final error {end_err:.3f} m, "
        f"path {length:.2f} m (straight line {straight:.2f} m, which would pass {line_min_clear:.2f} m from an obstacle "
        f"edge; negative = through it), min clearance of the path {clear.min():.2f} m -> {path_json}, {png}"
    )


if __name__ == "__main__":
    main()
