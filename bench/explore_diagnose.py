"""Where does the PF pose error of an exploration grow? One run, every filter update against the truth.

    .venv/bin/python -m bench.explore_diagnose [--world basement] [--strategy frontier] [--seed 1]
                                               [--over '{"pf": {...}}'] [--top 15] [--budget S]

For every filter update of the online PF (``OnlineSlam``) it records, against the simulator's
ground truth at the scan's reference time (map frame = start pose):

- the odometry increment since the last update and its error against the true increment
  (position, heading);
- per particle: the error of the prediction (prior pose composed with odometry), of the scan
  match, of the drawn pose; whether the match was accepted; the weight increment;
- N_eff and whether the filter resampled; the reported (best) particle's error after the update.

Prints the updates where the best particle's error grew the most, and a summary (RMSE / max of
the best particle at the updates, how often the best particle was not the one closest to the
truth). Writes the table to ``bench/results/<name>.json`` (``--name``, default
``explore_diagnose_<world>_<strategy>_s<seed>``) via ``write_results``.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import explore_accuracy as EA
from bench.common import write_results
from muqi_graph.frontend.pf import online
from muqi_graph.geometry import relative_planar as relative


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", default="basement")
    ap.add_argument("--strategy", default="frontier")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--budget", type=float, default=None)
    ap.add_argument("--allowance", type=float, default=None)
    ap.add_argument("--over", default="{}", help="configuration overrides, JSON")
    ap.add_argument("--top", type=int, default=15)
    ap.add_argument("--name", default=None)
    args = ap.parse_args()
    extra = json.loads(args.over)
    rows: list[dict] = []
    base_step = online.OnlineParticleFilter.step

    def step(self, i):
        prev = self.last_update
        was = base_step(self, i)
        if was and prev is not None and hasattr(self, "last_new"):
            rows.append(
                dict(
                    i=i,
                    t=float(self.scans.t[i]),
                    t_prev=float(self.scans.t[prev]),
                    o0=self.scans.odom_pose[prev].copy(),
                    o1=self.scans.odom_pose[i].copy(),
                    prior=self.last_prior.copy(),
                    match=self.last_match.copy(),
                    matched=self.last_matched.copy(),
                    new=self.last_new.copy(),
                    inc=self.last_inc.copy(),
                    neff=self.neff[-1],
                    resampled=self.last_resampled,
                    best=self.best(),
                    best_pose=self.poses[self.best()].copy(),
                    npts=len(self.scans.points[i]),
                )
            )
        return was

    online.OnlineParticleFilter.step = step
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res, gt = run_capture(args, Path(tmp), extra)
    wall = time.perf_counter() - t0
    world = EA.load_world(args.world)
    sx, sy, syaw = world.start_pose
    gxy = EA.world_to_map(world.start_pose, gt[:, 1:3])
    gyaw = np.unwrap(gt[:, 3]) - syaw

    def truth(t):
        return np.array(
            [
                np.interp(t, gt[:, 0], gxy[:, 0]),
                np.interp(t, gt[:, 0], gxy[:, 1]),
                float(_wrap(np.interp(t, gt[:, 0], gyaw))),
            ]
        )

    table = []
    for r in rows:
        T0, T1 = truth(r["t_prev"]), truth(r["t"])
        d_true = relative(T0, T1)
        d_odo = relative(r["o0"], r["o1"])
        odo_err = relative(d_true, d_odo)
        pred = np.array([_compose(p, d_odo) for p in r["prior"]])

        def perr(P, T1=T1):
            return np.hypot(P[:, 0] - T1[0], P[:, 1] - T1[1])

        def yerr(P, T1=T1):
            return np.abs(_wrap(P[:, 2] - T1[2]))

        e_prior = np.hypot(r["prior"][:, 0] - T0[0], r["prior"][:, 1] - T0[1])
        e_pred, e_match, e_new = perr(pred), perr(r["match"]), perr(r["new"])
        e_best = float(math.hypot(r["best_pose"][0] - T1[0], r["best_pose"][1] - T1[1]))
        table.append(
            dict(
                i=r["i"],
                t=round(r["t"], 2),
                x=float(T1[0]),
                y=float(T1[1]),
                npts=r["npts"],
                odo_step_m=float(np.hypot(*d_odo[:2])),
                odo_step_deg=float(np.degrees(d_odo[2])),
                odo_err_cm=float(100 * np.hypot(*odo_err[:2])),
                odo_err_deg=float(np.degrees(odo_err[2])),
                prior_err_cm_mean=float(100 * e_prior.mean()),
                pred_err_cm_mean=float(100 * e_pred.mean()),
                match_err_cm_mean=float(100 * e_match.mean()),
                match_err_cm_min=float(100 * e_match.min()),
                match_err_cm_max=float(100 * e_match.max()),
                match_yaw_err_deg_mean=float(np.degrees(yerr(r["match"]).mean())),
                new_err_cm_mean=float(100 * e_new.mean()),
                new_err_cm_min=float(100 * e_new.min()),
                best_yaw_err_deg=float(np.degrees(abs(_wrap(r["best_pose"][2] - T1[2])))),
                matched_frac=float(r["matched"].mean()),
                neff=float(r["neff"]),
                resampled=bool(r["resampled"]),
                best_err_cm=100 * e_best,
                best_is_closest=bool(e_new[int(np.argmax(r["inc"]))] <= e_new.min() + 1e-9),
                inc_spread=float(r["inc"].max() - r["inc"].min()),
                # match correction along / across the direction of travel (robot frame), and truth's
                corr_along_cm=float(100 * _along(r["match"], pred)[0].mean()),
                corr_across_cm=float(100 * _along(r["match"], pred)[1].mean()),
            )
        )
    e = np.array([row["best_err_cm"] for row in table])
    grow = np.diff(np.concatenate([[0.0], e]))
    order = np.argsort(-grow)[: args.top]
    cols = [
        "i",
        "t",
        "npts",
        "odo_step_m",
        "odo_err_cm",
        "odo_err_deg",
        "pred_err_cm_mean",
        "match_err_cm_mean",
        "match_err_cm_min",
        "match_yaw_err_deg_mean",
        "new_err_cm_mean",
        "matched_frac",
        "neff",
        "resampled",
        "best_err_cm",
        "best_yaw_err_deg",
        "corr_along_cm",
        "corr_across_cm",
    ]
    print("largest growths of the best particle's error at an update:")
    print(" ".join(f"{c[:10]:>10s}" for c in cols))
    for k in sorted(order):
        print(" ".join(f"{_fmt(table[k][c]):>10s}" for c in cols))
    summary = {
        k: res[k]
        for k in (
            "coverage_pct",
            "collisions",
            "home_error_m",
            "sim_time_s",
            "pf_rmse_m",
            "pf_max_m",
            "occupied_precision",
            "occupied_recall",
            "pf_updates",
        )
    }
    summary.update(
        updates=len(table),
        best_err_rmse_cm=float(np.sqrt(np.mean(e**2))),
        best_err_max_cm=float(e.max()),
        resamplings=int(sum(r["resampled"] for r in table)),
        best_not_closest=int(sum(not r["best_is_closest"] for r in table)),
        matched_frac_mean=float(np.mean([r["matched_frac"] for r in table])),
        neff_min=float(min(r["neff"] for r in table)),
        wall_s=wall,
        overrides=extra,
    )
    print(json.dumps(summary, indent=None, default=float))
    name = args.name or f"explore_diagnose_{args.world}_{args.strategy}_s{args.seed}"
    path = write_results(name, {"summary": summary, "updates": table})
    print(f"-> {path}")


def run_capture(args, tmp: Path, extra: dict):
    gt_rows = []
    orig_run = EA.run_exploration

    def wrapped(*a, **k):
        summary, explorer, tap = orig_run(*a, **k)
        gt_rows.extend((g.t, g.x, g.y, g.yaw) for g in tap.gt)
        return summary, explorer, tap

    EA.run_exploration = wrapped
    res = EA.run(
        args.world,
        args.strategy,
        args.budget,
        args.seed,
        tmp,
        "band",
        args.allowance,
        overrides=extra,
    )
    print(
        f"coverage {res['coverage_pct']:.1f} %, collisions {res['collisions']}, home {res['home_error_m']:.3f} m, "
        f"sim {res['sim_time_s']:.0f} s, PF RMSE {100 * res['pf_rmse_m']:.1f} cm max {100 * res['pf_max_m']:.1f} cm, "
        f"precision {res['occupied_precision']:.3f} recall {res['occupied_recall']:.3f}",
        flush=True,
    )
    return res, np.array(gt_rows)


def _compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def _along(match: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Match minus prediction in each prediction's robot frame: (along x, across y), m."""
    d = match[:, :2] - pred[:, :2]
    c, s = np.cos(pred[:, 2]), np.sin(pred[:, 2])
    return c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "Y" if v else "."
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


if __name__ == "__main__":
    main()
