"""Loop registration: point-to-plane ICP (the default) against generalized ICP, on the same bags.

For each bag the back end runs up to KISS-ICP once (``prepare_mission``), then the loop closures
and the graph twice (``finish_mission``) with ``loops.registration`` = ``gicp`` and
``point_to_plane``: the same candidates and acceptance rules, only the registration differs.
Printed and written to ``bench/results/<name>.json``: candidates, accepted, true and false loops
(``muqi_graph/eval/backend_metrics.py``), the median and largest error of the accepted loops
against the ground truth (translation, and in the directions the loop constrains), the sweep ATE
of the optimised graph and KISS-ICP's, and the loop stage's time.

Bags (seed 0, default survey speed): the basement lap the demo records (``muqi demo -o DIR``:
``DIR/mission``) and the default mine route (``muqi simulate --world mine --duration 2400``):

    nice -n 10 .venv/bin/python -m bench.loop_registration --bag basement=/tmp/demo/mission \\
        --bag mine=/tmp/muqi-recon/mine
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench.common import bench_command, repo_path, write_results
from bench.loop_closures import figures
from muqi_graph.backend.pipeline import finish_mission, prepare_mission
from muqi_graph.config import MuqiConfig
from muqi_graph.eval.backend_metrics import loop_truth

METHODS = ("gicp", "point_to_plane")


def loop_errors(result) -> dict[str, float | None]:
    """Median and max error (m; deg) of the accepted loops against the ground truth."""
    errs = [e for lp, e in zip(result.loops, loop_truth(result)) if lp.accepted and e is not None]
    if not errs:
        return {
            "median_error_m": None,
            "max_error_m": None,
            "max_error_constrained_m": None,
            "max_error_deg": None,
        }
    a = np.array(errs)
    return {
        "median_error_m": float(np.median(a[:, 0])),
        "max_error_m": float(a[:, 0].max()),
        "max_error_constrained_m": float(a[:, 2].max()),
        "max_error_deg": float(a[:, 1].max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", action="append", required=True, help="NAME=PATH of a bag (repeat)")
    ap.add_argument(
        "--name", default="loop_registration", help="results file bench/results/NAME.json"
    )
    args = ap.parse_args()
    runs = []
    path_out = None
    for spec in args.bag:
        name, _, path = spec.partition("=")
        if not path or not Path(path).exists():
            raise SystemExit(f"--bag {spec}: expected NAME=PATH of an existing bag")
        prep = prepare_mission(path, MuqiConfig())
        row: dict = {"bag": name, "path": repo_path(path), "sweeps": len(prep.sweeps)}
        for method in METHODS:
            cfg = MuqiConfig()
            cfg.loops = cfg.loops.model_copy(update={"registration": method})
            t0 = time.perf_counter()
            result = finish_mission(prep, cfg)
            f = figures(result) | loop_errors(result) | {"finish_wall_s": time.perf_counter() - t0}
            row[method] = f
            med = "-" if f["median_error_m"] is None else f"{100 * f['median_error_m']:.1f}"
            mx = (
                "-"
                if f["max_error_constrained_m"] is None
                else f"{100 * f['max_error_constrained_m']:.1f}"
            )
            print(
                f"{name:10s} {method:15s} candidates {f['candidates']:4d}  accepted {f['accepted']:3d}  true {f['true']}  "
                f"false {f['false']} (any direction {f['false_any_direction']})  loop error median {med} cm, "
                f"max constrained {mx} cm  sweep ATE {100 * f['sweep_ate_optimized_m']:.2f} cm "
                f"(KISS-ICP {100 * f['sweep_ate_kiss_icp_m']:.2f})  loops stage {f['loops_stage_s']:.1f} s",
                flush=True,
            )
        runs.append(row)
        path_out = write_results(
            args.name,
            {
                "command": bench_command("loop_registration"),
                "default": MuqiConfig().loops.registration,
                "note": "timings on a shared 2-core machine",
                "runs": runs,
            },
        )
    print(f"wrote {path_out}")


if __name__ == "__main__":
    main()
