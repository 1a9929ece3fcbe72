"""Loop truth in the directions a loop constrains (eval/backend_metrics.py, eval/run_eval.py)."""

from __future__ import annotations

import numpy as np

from muqi_graph.eval.backend_metrics import LOOP_TRUE_M, constrained_error, is_true_loop
from muqi_graph.eval.run_eval import loop_figures


def _info(sigmas: list[float]) -> np.ndarray:
    return np.diag(1.0 / np.asarray(sigmas) ** 2)


def test_error_along_a_loose_axis_not_counted() -> None:
    e = np.array([0.6, 0.03, -0.01])  # slid 0.6 m along x
    loose_x = _info([10.0, 0.02, 0.02, 0.004, 0.004, 0.004])
    full = _info([0.02, 0.02, 0.02, 0.004, 0.004, 0.004])
    assert abs(constrained_error(e, loose_x) - np.hypot(0.03, 0.01)) < 1e-9
    assert abs(constrained_error(e, full) - np.linalg.norm(e)) < 1e-9
    # a rotated loose axis: only the component across it counts
    c, s = np.cos(0.5), np.sin(0.5)
    R = np.eye(6)
    R[:2, :2] = [[c, -s], [s, c]]
    info = R @ loose_x @ R.T  # loose along (c, s, 0)
    e2 = 0.8 * np.array([c, s, 0.0]) + 0.05 * np.array([-s, c, 0.0])
    assert abs(constrained_error(e2, info) - 0.05) < 1e-9
    assert is_true_loop((0.8, 0.5, 0.05)) and not is_true_loop((0.8, 0.5, LOOP_TRUE_M + 0.01))
    assert not is_true_loop((0.05, 2.5, 0.05)) and not is_true_loop(None)


def test_loop_figures_use_the_constrained_error_when_written() -> None:
    rows = [
        {
            "accepted": "1",
            "truth_error_m": "0.60",
            "truth_error_deg": "0.3",
            "truth_error_constrained_m": "0.02",
        },
        {
            "accepted": "1",
            "truth_error_m": "0.30",
            "truth_error_deg": "0.3",
            "truth_error_constrained_m": "0.30",
        },
        {"accepted": "1", "truth_error_m": "0.05", "truth_error_deg": "0.3"},
    ]  # an older loops.csv row
    f = loop_figures(rows)
    assert f["accepted"] == 3 and f["true_accepted"] == 2 and f["false_accepted"] == 1
