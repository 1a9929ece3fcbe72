"""bench/suite.py's pure parts: scaled mission arguments, scaling ratios, the markdown tables."""

from __future__ import annotations

import pytest

from bench import suite


def test_scaled_arguments_multiply_laps_and_duration() -> None:
    assert suite.scaled(["--laps", "2", "--duration", "300"], 4) == [
        "--laps",
        "8",
        "--duration",
        "1200",
    ]
    assert suite.scaled(["--duration", "700"], 2) == ["--duration", "1400", "--laps", "2"]


def _row(**kw: float) -> dict:
    r = {
        "mission": "m",
        "mission_s": 60.0,
        "backend_s": 2.0,
        "recon_s": 6.0,
        "process_wall_s": 10.0,
        "process_cpu_s": 9.0,
        "peak_memory_mb": 400.0,
        "ate_m": 0.01,
        "c2m_rms_aligned_m": 0.02,
    }
    return r | kw


def test_ratios_against_the_1x_mission() -> None:
    r = suite.ratios(
        _row(),
        _row(
            mission_s=120.0,
            backend_s=5.0,
            recon_s=11.0,
            process_cpu_s=18.0,
            peak_memory_mb=600.0,
            ate_m=0.015,
        ),
        2,
    )
    assert r["factor"] == 2 and r["mission_s_ratio"] == 2.0
    assert r["backend_s_ratio"] == 2.5 and r["recon_s_ratio"] == pytest.approx(11 / 6)
    assert (
        r["total_s_ratio"] == 2.0
        and r["process_cpu_s_ratio"] == 2.0
        and r["peak_memory_mb_ratio"] == 1.5
    )
    assert (r["ate_1x_m"], r["ate_m"]) == (0.01, 0.015)
    md = suite.table([], {"m": {"2x": r}})
    assert "| m | 2x | 2.00 | 2.50 | 1.83 | 2.00 | 2.00 | 1.50 | 1.00 -> 1.50 |" in md
