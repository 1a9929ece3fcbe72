"""Autonomous exploration over many seeds: how often the basement bars of issue 7 are met.

The online PF in closed loop is chaotic: a different seed (sensor noise, particle draws) gives a
different path, and one run says little about the next. This runs ``bench/explore_accuracy.run``
(frontier strategy, default configuration unless ``--over``) for every seed of ``--seeds`` and
counts the runs that meet each bar (``explore_accuracy.BASEMENT_BARS``: coverage >= 95 %, 0
collisions, home within 0.2 m, under 600 s, PF RMSE <= 5 cm and max <= 10 cm, occupied precision
and recall >= 0.9) and all of them.

Writes bench/results/<name>.json (default ``explore_seeds``).

    .venv/bin/python -m bench.explore_seeds [--world basement] [--seeds 0-23] [--over '{"nav": {...}}'] [--name NAME]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from bench import explore_accuracy as EA
from bench.common import write_results

KEPT = (
    "seed",
    "coverage_pct",
    "collisions",
    "home_error_m",
    "sim_time_s",
    "pf_rmse_m",
    "pf_max_m",
    "occupied_precision",
    "occupied_recall",
    "loop_closures",
)


def seed_range(text: str) -> list[int]:
    """'0-23' or '0,3,5' -> seeds."""
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", default="basement")
    ap.add_argument("--seeds", default="0-23")
    ap.add_argument(
        "--over",
        default="{}",
        help="configuration overrides by section, JSON (recorded in the results file)",
    )
    ap.add_argument("--name", default="explore_seeds")
    args = ap.parse_args()
    overrides = json.loads(args.over)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seed_range(args.seeds):
            r = EA.run(args.world, "frontier", None, seed, Path(tmp), overrides=overrides)
            row = {k: r[k] for k in KEPT}
            row["met"] = EA.bars_met(r)
            row["all_met"] = all(row["met"].values())
            rows.append(row)
            failed = [n for n, ok in row["met"].items() if not ok]
            print(
                f"seed {seed:3d}: coverage {r['coverage_pct']:.1f} %, collisions {r['collisions']}, "
                f"home {100 * r['home_error_m']:.1f} cm, {r['sim_time_s']:.0f} s, PF RMSE {100 * r['pf_rmse_m']:.1f} cm "
                f"max {100 * r['pf_max_m']:.1f} cm, precision {r['occupied_precision']:.3f} recall "
                f"{r['occupied_recall']:.3f}: {'all bars met' if not failed else 'fails ' + ', '.join(failed)}",
                flush=True,
            )
    n = len(rows)
    met = {name: sum(row["met"][name] for row in rows) for name in EA.BASEMENT_BARS}
    summary = {
        "runs": n,
        "all_bars_met": sum(row["all_met"] for row in rows),
        "bar_met": met,
        "pf_rmse_cm_median": 100 * statistics.median(row["pf_rmse_m"] for row in rows),
        "pf_max_cm_median": 100 * statistics.median(row["pf_max_m"] for row in rows),
        "pf_max_cm_worst": 100 * max(row["pf_max_m"] for row in rows),
        "precision_median": statistics.median(row["occupied_precision"] for row in rows),
        "precision_worst": min(row["occupied_precision"] for row in rows),
        "recall_median": statistics.median(row["occupied_recall"] for row in rows),
        "recall_worst": min(row["occupied_recall"] for row in rows),
    }
    print(
        f"{args.world}, {n} seeds: every bar met in {summary['all_bars_met']}; per bar: "
        + ", ".join(f"{k} {v}" for k, v in met.items())
        + f"; PF RMSE median {summary['pf_rmse_cm_median']:.1f} cm, max median {summary['pf_max_cm_median']:.1f} / "
        f"worst {summary['pf_max_cm_worst']:.1f} cm; precision median {summary['precision_median']:.3f} / worst "
        f"{summary['precision_worst']:.3f}, recall median {summary['recall_median']:.3f} / worst {summary['recall_worst']:.3f}"
    )
    path = write_results(
        args.name,
        {
            "world": args.world,
            "strategy": "frontier",
            "seeds": args.seeds,
            "overrides": overrides,
            "summary": summary,
            "rows": rows,
        },
    )
    print(f"-> {path}")


if __name__ == "__main__":
    main()
