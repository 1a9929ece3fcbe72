"""bench/readme_results.py and bench/thesis.py on a temporary README, a temporary docs/results.md
and a small fake results folder."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from bench import readme_results, thesis

ROOT = Path(__file__).resolve().parents[1]

README = """# project

intro with a number 42.

## Results

Before the table: 3 cores.

<!-- results:begin -->
| old | table |
|---|---|
| x | 1.0 |
<!-- results:end -->

After the table, 7 gaps.

## Other section

untouched 99.
"""


def _write(d: Path, name: str, figures: dict, wrapped: bool = True) -> None:
    payload = (
        {
            "bench": name,
            "date": "2026-01-02",
            "revision": "abc1234",
            "machine": {"host": "fakehost", "cpu": "FakeCPU", "cores": 3},
            "figures": figures,
        }
        if wrapped
        else figures
    )
    (d / name).write_text(json.dumps(payload))


@pytest.fixture
def fake(tmp_path: Path) -> tuple[Path, Path]:
    res = tmp_path / "results"
    res.mkdir()
    _write(
        res,
        "polar_fig41.json",
        {"settle_s": 12.345, "final_error_m": 0.0234, "final_heading_error_deg": 0.77},
    )
    _write(
        res,
        "recon_box.json",
        {
            "walls": {
                n: {"cloud_mean_m": c + 0.0011, "cloud_sd_m": 0.0017}
                for n, c in (("x-", -0.44), ("x+", 0.44), ("y-", -0.255), ("y+", 0.255))
            }
        },
    )
    # a mission lacking loops_false and the speed figures
    _write(
        res,
        "backend_accuracy.json",
        {
            "missions": [
                {
                    "mission": "basement",
                    "ate_wheel_m": 0.5123,
                    "ate_kiss_m": 0.0271,
                    "ate_optimized_m": 0.0199,
                    "scan_ate_m": 0.0188,
                    "scan_ate_percent_path": 0.0217,
                    "path_m": 86.6,
                    "loop_candidates": 13,
                    "loops_accepted": 11,
                }
            ]
        },
    )
    _write(
        res,
        "pf_mit_csail.json",
        {
            "command": "python bench/pf_mit_csail.py",
            "wall_s": 311.2,
            "data_s": 424.0,
            "x_real_time": 1.36,
            "update_ms_median": 55.5,
        },
        wrapped=False,
    )
    readme = tmp_path / "README.md"
    readme.write_text(README)
    return readme, res


@pytest.fixture
def full(tmp_path: Path) -> Path:
    """A docs/results.md with its markers."""
    path = tmp_path / "results.md"
    path.write_text(README)
    return path


def _numbers_in_json(obj: object) -> list[float]:
    """Every numeric value, and every number written in a key or string, of a JSON document."""
    out: list[float] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += [float(x) for x in re.findall(r"\d+(?:\.\d+)?", str(k))]
            out += _numbers_in_json(v)
    elif isinstance(obj, list):
        for v in obj:
            out += _numbers_in_json(v)
    elif isinstance(obj, bool):
        pass
    elif isinstance(obj, int | float):
        out.append(float(obj))
    elif isinstance(obj, str):
        out += [float(x) for x in re.findall(r"\d+(?:\.\d+)?", obj)]
    return out


def _recorded(text: str, values: list[float]) -> bool:
    """``text`` (a printed number) is some JSON value, as is or scaled by 100 / 1000, rounded as printed."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    x = float(text)
    return any(
        abs(round(v * s, decimals) - x) < 10**-decimals / 2 + 1e-9
        for v in values
        for s in (1, 100, 1000)
    )


def test_only_the_marked_region_changes(fake: tuple[Path, Path]) -> None:
    readme, res = fake
    assert readme_results.rewrite(readme, res)
    new = readme.read_text()
    b, e = readme_results.BEGIN, readme_results.END
    assert new.split(b)[0] == README.split(b)[0]
    assert new.split(e)[1] == README.split(e)[1]
    assert "| old | table |" not in new
    assert not readme_results.rewrite(readme, res)  # a second run changes nothing


def test_every_number_comes_from_the_results(fake: tuple[Path, Path]) -> None:
    readme, res = fake
    readme_results.rewrite(readme, res)
    region = readme.read_text().split(readme_results.BEGIN)[1].split(readme_results.END)[0]
    values = [v for p in res.glob("*.json") for v in _numbers_in_json(json.loads(p.read_text()))]
    rows = [
        ln
        for ln in region.splitlines()
        if ln.startswith("| ") and not ln.startswith(("| what", "|---"))
    ]
    assert rows
    checked = 0
    for ln in rows:
        figure = ln.split(" | ")[1]  # the figure column
        for num in re.findall(r"(?<![\w.])[-+]?\d+(?:\.\d+)?", figure):
            assert _recorded(num, values), f"{num} in {figure!r} is in no results file"
            checked += 1
    assert checked >= 15
    # the fake values are there, converted as labelled
    assert "settles in 12.35 s; final error 2.34 cm, 0.77 deg" in region
    assert "x- -0.4389 m sd 1.7 mm" in region
    assert "wheel odometry 51.23 cm, KISS-ICP 2.71 cm, optimised graph 1.99 cm" in region
    assert "`polar_fig41.json` @ abc1234 (fakehost, 2026-01-02)" in region
    assert "`pf_mit_csail.json` @ revision not recorded (machine not recorded)" in region
    # the command the file records, as run from the repository root
    assert "`.venv/bin/python -m bench.pf_mit_csail`" in region
    # a field the file lacks, and files that are missing
    assert "0 false" not in region and "not in results false" in region
    assert "| driver CPU | not measured | no `driver_cpu.json` |" in region
    assert "`fakehost`: FakeCPU, 3 cores" in region


def test_markers_missing_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="README.md: needs exactly one"):
        readme_results.splice("no markers here", "x")
    with pytest.raises(ValueError, match="comes before"):
        readme_results.splice(f"{readme_results.END} {readme_results.BEGIN}", "x")


def test_thesis_table_says_what_is_not_measured(fake: tuple[Path, Path]) -> None:
    _readme, res = fake
    rows = {r["scenario"]: r for r in thesis.assemble(res)}
    assert rows["polar"]["ours"].startswith("settles in 12.35 s; final error 2.34 cm")
    assert rows["polar"]["source"] == "`polar_fig41.json` @ abc1234 (fakehost, 2026-01-02)"
    assert "-0.4389 m sd 1.7 mm" in rows["box"]["ours"]
    for name in ("potential_field", "corridor", "basement_map", "basement_exploration"):
        assert rows[name]["ours"].startswith("not measured"), name
        assert rows[name]["source"] is None
    md = thesis.markdown(list(rows.values()))
    assert md.count("\n") == len(rows) + 2


def test_check_mode_reports_a_stale_region(
    fake: tuple[Path, Path],
    full: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--check`` looks at both files: the full table and the README's headline rows."""
    readme, res = fake
    argv = [
        "readme_results.py",
        "--readme",
        str(readme),
        "--full",
        str(full),
        "--results",
        str(res),
        "--check",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    assert (
        readme_results.main() == 1 and readme.read_text() == README and full.read_text() == README
    )  # nothing written
    readme_results.rewrite(readme, res, headline_only=True)
    assert readme_results.main() == 1  # the full table is still stale
    readme_results.rewrite(full, res)
    assert readme_results.main() == 0
    _write(
        res,
        "polar_fig41.json",
        {"settle_s": 13.0, "final_error_m": 0.0234, "final_heading_error_deg": 0.77},
    )
    assert readme_results.main() == 1  # a full-table row changed
    readme_results.rewrite(full, res)
    assert (
        readme_results.main() == 0
    )  # the polar row is not a headline: the README is still current
    _write(res, "sim_speed-basement.json", {"realtime_factor_process_median": 40.0})
    assert readme_results.main() == 1  # a headline row changed: both are stale
    readme.write_text("no markers\n")
    assert readme_results.main() == 2
    assert "needs exactly one" in capsys.readouterr().err


def test_without_check_both_files_are_written(
    fake: tuple[Path, Path], full: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    readme, res = fake
    argv = [
        "readme_results.py",
        "--readme",
        str(readme),
        "--full",
        str(full),
        "--results",
        str(res),
    ]
    monkeypatch.setattr(sys, "argv", argv)
    assert readme_results.main() == 0
    short, long = (p.read_text().split(readme_results.BEGIN)[1] for p in (readme, full))
    assert "polar controller" in long and "polar controller" not in short
    assert (
        "back end, `basement`: sweep-pose ATE" in short
        and "back end, `basement`: sweep-pose ATE" in long
    )
    monkeypatch.setattr(sys, "argv", argv + ["--check"])
    assert readme_results.main() == 0


def test_the_short_table_is_the_headline_rows_of_the_full_one(fake: tuple[Path, Path]) -> None:
    _readme, res = fake
    long, all_rows = readme_results.table(res)
    short, shown = readme_results.table(res, headline_only=True)
    assert shown and len(shown) < len(all_rows)
    assert shown == [r for r in all_rows if r["headline"]]
    body = [ln for ln in short.splitlines() if ln.startswith("| ") and not ln.startswith("| what")]
    assert body and all(ln in long.splitlines() for ln in body)  # the same row text in both
    assert "| simulator speed | not measured |" in short  # a headline source whose file is missing
    assert "docs/results.md" in short and "docs/results.md" not in long


def test_commands_are_relative_to_the_repository() -> None:
    p = readme_results.portable
    assert (
        p("bench/suite.py --scaling basement,mine --keep /tmp/eval5/full")
        == ".venv/bin/python -m bench.suite --scaling basement,mine --keep DIR"
    )
    assert p("python bench/pf_mit_csail.py") == ".venv/bin/python -m bench.pf_mit_csail"
    assert (
        p(
            "nice -n 5 .venv/bin/python bench/loop_registration.py --bag basement=/tmp/s4/demo2/mission"
        )
        == "nice -n 5 .venv/bin/python -m bench.loop_registration --bag basement=BAG"
    )
    assert (
        p(f"bench/x.py --results {ROOT}/bench/results --log /work/shared/a.clf", root=ROOT)
        == ".venv/bin/python -m bench.x --results bench/results --log LOG"
    )
    # as bench.common records them: outside the repository only the name, inside it relative
    assert (
        p(
            ".venv/bin/python -m bench.loop_registration --bag mine-laps-900=mine-900 "
            "--keep full --out bench --name laps",
            root=ROOT,
        )
        == ".venv/bin/python -m bench.loop_registration --bag mine-laps-900=BAG "
        "--keep DIR --out bench --name laps"
    )


def test_the_real_tables_print_no_absolute_paths() -> None:
    """On the repository's own results: no /work/... or /tmp/... in either table, and every headline row
    of README.md is a row of docs/results.md."""
    res = ROOT / "bench" / "results"
    long, all_rows = readme_results.table(res)
    short, shown = readme_results.table(res, headline_only=True)
    for md in (long, short):
        assert not re.search(r"(?<![\w.])/(?:work|tmp|home|root)\b", md), re.findall(
            r"\S*/(?:work|tmp)\S*", md
        )
    assert 8 <= len(shown) <= 12
    assert all(r in all_rows for r in shown)


def test_suite_rows_show_aligned_map_pf_and_scaling(fake: tuple[Path, Path]) -> None:
    """The suite's rows: both map placements (or why the aligned one is missing), PF ms per update,
    the scaling ratios, and scaling missions that did not run; every number from the file."""
    readme, res = fake
    why = "the trajectory spans 0.000 m across its main direction (52 associated poses; a rigid fit needs 0.2 m)"
    box = {
        "mission": "box",
        "ate_m": 0.0018,
        "c2m_rms_m": 0.0029,
        "completeness_5cm": 0.9217,
        "c2m_rms_aligned_m": None,
        "completeness_5cm_aligned": None,
        "not_computed": {"map aligned to the ground truth": why},
        "backend_s": 0.6,
        "recon_s": 1.0,
        "total_s_per_mission_min": 1.6,
        "peak_memory_mb": 392.5,
        "pf_update_ms_median": 301.2,
        "pf_update_ms_p95": 402.7,
        "pf_update_cpu_ms_median": 105.4,
        "pf_update_cpu_ms_p95": 119.6,
        "pf_updates": 3,
        "pf_pose_rmse_m": 0.0412,
    }
    mine = box | {
        "mission": "mine",
        "ate_m": 0.0508,
        "c2m_rms_m": 0.113,
        "completeness_5cm": 0.3257,
        "c2m_rms_aligned_m": 0.0412,
        "completeness_5cm_aligned": 0.8123,
        "not_computed": {},
    }
    mine.pop("pf_update_ms_median")
    scaling = {
        "mine": {
            "2x": {
                "factor": 2,
                "total_s_ratio": 2.13,
                "backend_s_ratio": 2.41,
                "recon_s_ratio": 1.96,
                "process_cpu_s_ratio": 2.27,
                "peak_memory_mb_ratio": 1.52,
                "ate_m": 0.061,
                "ate_1x_m": 0.0508,
            }
        }
    }
    _write(
        res,
        "2026-01-02-fakehost.json",
        {
            "mode": "full",
            "missions": [box, mine],
            "scaling": scaling,
            "scaling_planned": ["mine", "basement"],
        },
    )
    readme_results.rewrite(readme, res)
    region = readme.read_text().split(readme_results.BEGIN)[1].split(readme_results.END)[0]
    assert f"aligned map not computed: {why}" in region
    assert (
        "placed by T_world_odom: cloud-to-mesh RMS 11.30 cm, completeness (5 cm) 32.6 %; aligned by the "
        "trajectory's SE(3) fit to the ground truth: cloud-to-mesh RMS 4.12 cm, completeness 81.2 %; online PF "
        "replayed on the bag: pose error RMSE 4.12 cm" in region
    )
    assert (
        "PF 105 ms CPU per update (p95 120 ms; wall 301 ms, p95 403 ms), one core, 3 updates"
        in region
    )
    assert (
        "2x: time 2.13 × (back end 2.41 ×, recon 1.96 ×; CPU 2.27 ×), peak memory 1.52 ×, ATE 6.10 cm; "
        "4x: not measured (the run stopped first)" in region
    )
    assert "against 1× (ATE 5.08 cm)" in region
    assert "| suite scaling, `basement` | not measured (the run stopped first) |" in region
    values = _numbers_in_json(json.loads((res / "2026-01-02-fakehost.json").read_text()))
    for ln in region.splitlines():
        if ln.startswith("| suite"):
            for num in re.findall(r"(?<![\w.])[-+]?\d+(?:\.\d+)?", ln.split(" | ")[1]):
                assert _recorded(num, values), f"{num} in {ln!r} is in no results file"
