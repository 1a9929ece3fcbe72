"""Loop closures before and after the degenerate-aware and pairwise-consistency checks.

For each bag: the back end up to KISS-ICP once (``prepare_mission``), then the rest twice on the
same odometry (``finish_mission``):

* ``after``: the default configuration (``loops.degenerate_axis = "loosen"``,
  ``loops.pairwise_consistency = True``);
* ``before``: the earlier acceptance rule (``degenerate_axis = "refuse"``, no pairwise
  consistency), judged on the *same* candidates and GICP registrations as ``after``
  (``finish_mission(..., registrations=after.loops)``: registration does not depend on these
  settings, so this is what the earlier code accepted, without paying for registration twice).

Printed and written to ``bench/results/<name>.json``: candidates, accepted, true and false
accepted loops (false: wrong by more than 10 cm in a direction the loop constrains, or by more
than 2 deg; ``false_any_direction`` counts the full translation error, see
``muqi_graph/eval/backend_metrics.py``), accepted loops with a weak axis, loops refused as
pairwise inconsistent, and the sweep ATE (RMSE, SE(3)-aligned) of the optimised graph.

Bags (``muqi simulate``, seed 0): ``--world mine --laps 30 --duration 900`` (and ``1800``), the
default ``--world mine`` route, ``--world basement --duration 300``.

    nice -n 10 .venv/bin/python -m bench.loop_closures --bag mine-900=/tmp/soak6/bags/mine-900 \\
        --bag mine-1800=/tmp/soak6/bags/mine-1800 --bag basement-300=/tmp/soak6/bags/basement-300 \\
        --bag mine=/tmp/recon/mine
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from bench.common import bench_command, repo_path, write_results
from muqi_graph.backend.pipeline import ProcessResult, finish_mission, prepare_mission
from muqi_graph.config import MuqiConfig
from muqi_graph.eval.backend_metrics import backend_metrics


def figures(result: ProcessResult) -> dict[str, Any]:
    m = backend_metrics(result)
    acc = m["accuracy"] if isinstance(m["accuracy"], dict) else {}
    accepted = [lp for lp in result.loops if lp.accepted]
    return {
        "candidates": m["loop_candidates"],
        "accepted": m["loops_accepted"],
        "true": acc.get("loops_true"),
        "false": acc.get("loops_false"),
        "false_any_direction": acc.get("loops_false_any_direction"),
        "accepted_with_weak_axis": sum(
            1 for lp in accepted if lp.details.get("weak_axis", 0.0) > 0
        ),
        "refused_pairwise_inconsistent": sum(
            1 for lp in result.loops if lp.reason.startswith("pairwise")
        ),
        "sweep_ate_optimized_m": acc.get("sweep_ate_optimized", {}).get("rmse"),
        "sweep_ate_kiss_icp_m": acc.get("sweep_ate_kiss_icp", {}).get("rmse"),
        "loops_stage_s": result.timings.get("loops"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", action="append", required=True, help="NAME=PATH of a bag (repeat)")
    ap.add_argument("--name", default="loop_closures", help="results file bench/results/NAME.json")
    ap.add_argument(
        "--weak-constraint",
        default="",
        help="comma-separated other values of loops.weak_constraint "
        "to judge the same registrations with (sensitivity), e.g. 0.09,0.15",
    )
    args = ap.parse_args()
    after_cfg = MuqiConfig()
    before_cfg = MuqiConfig()
    before_cfg.loops = before_cfg.loops.model_copy(
        update={"degenerate_axis": "refuse", "pairwise_consistency": False}
    )
    runs = []
    for spec in args.bag:
        name, _, path = spec.partition("=")
        if not path or not Path(path).exists():
            raise SystemExit(f"--bag {spec}: expected NAME=PATH of an existing bag")
        t0 = time.perf_counter()
        prep = prepare_mission(path, after_cfg)
        after = finish_mission(prep, after_cfg)
        before = finish_mission(prep, before_cfg, registrations=after.loops)
        row = {
            "bag": name,
            "path": repo_path(path),
            "sweeps": len(prep.sweeps),
            "before": figures(before),
            "after": figures(after),
        }
        for w in [float(v) for v in args.weak_constraint.split(",") if v.strip()]:
            cfg = MuqiConfig()
            cfg.loops = cfg.loops.model_copy(update={"weak_constraint": w})
            row[f"weak_constraint={w}"] = figures(
                finish_mission(prep, cfg, registrations=after.loops)
            )
        row["wall_s"] = time.perf_counter() - t0
        runs.append(row)
        for k in [
            k for k in row if k == "before" or k == "after" or k.startswith("weak_constraint=")
        ]:
            f = row[k]
            print(
                f"{name:14s} {k:22s} candidates {f['candidates']:4d}  accepted {f['accepted']:3d}  true {f['true']}  "
                f"false {f['false']} (any direction {f['false_any_direction']})  weak-axis {f['accepted_with_weak_axis']}  "
                f"pairwise-refused {f['refused_pairwise_inconsistent']}  sweep ATE {100 * f['sweep_ate_optimized_m']:.2f} cm",
                flush=True,
            )
        path_out = write_results(
            args.name,
            {
                "command": bench_command("loop_closures"),
                "default_weak_constraint": after_cfg.loops.weak_constraint,
                "note": "timings on a shared, loaded 2-core machine",
                "runs": runs,
            },
        )
    print(f"wrote {path_out}")


if __name__ == "__main__":
    main()
