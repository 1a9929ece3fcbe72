"""One basement exploration run of bench/explore_accuracy.py with configuration overrides (JSON).

    .venv/bin/python -m bench.explore_variant '{"nav": {"hit_sigma_ref": 0.005, "free_noise_margin": 2}}' [frontier|random] [seed]

Prints the overrides and the run's coverage, collisions, home error, simulated time, PF error and
occupied-cell precision / recall (the figures of explore_accuracy.py); writes nothing.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from bench import explore_accuracy as EA


def main() -> None:
    extra = json.loads(sys.argv[1])
    with tempfile.TemporaryDirectory() as tmp:
        r = EA.run(
            "basement",
            sys.argv[2] if len(sys.argv) > 2 else "frontier",
            None,
            int(sys.argv[3]) if len(sys.argv) > 3 else 0,
            Path(tmp),
            overrides=extra,
        )
    print(
        sys.argv[1],
        {
            k: r[k]
            for k in (
                "coverage_pct",
                "collisions",
                "home_error_m",
                "sim_time_s",
                "pf_rmse_m",
                "pf_max_m",
                "occupied_precision",
                "occupied_precision_10cm",
                "occupied_recall",
                "occupied_cells",
            )
        },
    )


if __name__ == "__main__":
    main()
