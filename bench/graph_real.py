"""`muqi graph optimize`'s core on the real pose graphs in ../shared/data/real/ (manhattan, killian).

For each graph: poses, edges, GTSAM error at the initial guess and at the result, LM iterations,
whether it converged, and the wall time of the optimisation (reading and writing excluded).
Writes bench/results/graph_real.json.

    .venv/bin/python -m bench.graph_real [--data ../shared/data/real]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from bench.common import SHARED, write_results


def main() -> None:
    from muqi_graph.io.g2o import read_g2o
    from muqi_graph.solver.pose_graph import optimize_graph

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=SHARED / "data" / "real")
    args = ap.parse_args()
    rows = []
    for name in ("manhattan", "killian"):
        path = args.data / f"{name}.g2o"
        if not path.exists():
            print(f"{name}: {path} not found, skipped")
            continue
        g = read_g2o(path)
        t0 = time.perf_counter()
        res = optimize_graph(g, robust_kernel="none", loop_kernel_only=False, max_iterations=100)
        wall = time.perf_counter() - t0
        row = {
            "graph": name,
            "kind": g.kind,
            "poses": len(g.poses),
            "edges": len(g.edges),
            "initial_error": res.initial_error,
            "final_error": res.final_error,
            "iterations": res.iterations,
            "converged": res.converged,
            "optimize_s": wall,
        }
        rows.append(row)
        print(
            f"{name:10s} {g.kind} {len(g.poses)} poses {len(g.edges)} edges: error {res.initial_error:.6g} -> "
            f"{res.final_error:.6g} in {res.iterations} iterations ({'converged' if res.converged else 'not converged'}), "
            f"{wall:.2f} s",
            flush=True,
        )
    print("->", write_results("graph_real", {"graphs": rows}))


if __name__ == "__main__":
    main()
