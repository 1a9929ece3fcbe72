"""`muqi batch`: missions on a Dask LocalCluster give the run folders `muqi process` gives, one
by one; a bad mission is a failed row, never the end of the batch."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.batch_cmd import SUMMARY_NAME, batch, plan_runs, process_one, run_fingerprint, run_name
from cli.main import _Context
from muqi_graph.errors import InputError, OutputError
from muqi_graph.mission.simulate import run_mission
from muqi_graph.sim.world import load_world

from .conftest import short_config
from .test_cli import run


@pytest.fixture(scope="module")
def box_bags(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two short box missions (12 s, seeds 0 and 1), as `muqi simulate --world box` records."""
    root = tmp_path_factory.mktemp("batch_bags")
    bags = []
    for seed in (0, 1):
        out = root / f"box_s{seed}"
        run_mission(short_config(12.0, seed=seed), load_world("box"), None, out)
        bags.append(out)
    return bags


def _batch(args: list[str]) -> tuple[int, str, str]:
    res = CliRunner().invoke(batch, args, obj=_Context(False, None), catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


def _summary(runs: Path) -> dict[str, dict[str, str]]:
    with (runs / SUMMARY_NAME).open() as f:
        return {run_name(Path(r["bag"])): r for r in csv.DictReader(f)}


def _check_batch(
    box_bags: list[Path], tmp_path: Path, capsys, monkeypatch, extra: list[str]
) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_text("not a bag\n")
    missing = tmp_path / "nowhere"
    runs = tmp_path / "RUNS"
    code, out, err = _batch(
        [*map(str, box_bags), str(bad), str(missing), "-o", str(runs), "--workers", "2", *extra]
    )
    assert code == 1, (out, err)
    # one progress line per mission, the last one counts both failures
    progress = [line for line in err.splitlines() if line.startswith("[")]
    assert len(progress) == 4 and progress[-1].startswith("[4/4]") and "2 failed" in progress[-1]
    rows = _summary(runs)
    assert set(rows) == {"box_s0", "box_s1", "x", "nowhere"}
    assert rows["x"]["status"] == "failed" and "x.mcap" in rows["x"]["error"]
    assert rows["nowhere"]["status"] == "failed" and "not found" in rows["nowhere"]["error"]
    assert not (runs / "x").exists() and not (runs / "nowhere").exists()
    assert "failed x:" in out and "batch wall time" in out
    for bag in box_bags:
        row = rows[bag.name]
        assert row["status"] == "ok" and row["error"] == ""
        # the same mission through `muqi process`, in this process, the bag named relative to
        # the working folder (the batch hands its workers absolute paths): the same run folder
        seq = tmp_path / "seq" / bag.name
        monkeypatch.chdir(bag.parent)
        code, _, perr = run(["process", bag.name, "-o", str(seq), *extra], capsys)
        assert code == 0, perr
        got, want = run_fingerprint(runs / bag.name), run_fingerprint(seq)
        assert "metrics.json" in got and got == want
        metrics = json.loads((seq / "metrics.json").read_text())
        assert int(row["scans"]) == metrics["scans"] and int(row["sweeps"]) == metrics["sweeps"]
        ate = 100 * metrics["accuracy"]["scan_ate_optimized"]["rmse"]
        assert float(row["ate_cm"]) == pytest.approx(ate, rel=1e-3)
        if "recon" in metrics:
            assert int(row["points"]) == metrics["recon"]["points"] > 0
            assert int(row["triangles"]) == metrics["recon"]["mesh_triangles"] > 0
        else:
            assert row["points"] == "" and row["triangles"] == ""
    # the two seeds are different missions: identity above is not trivially true
    assert run_fingerprint(runs / "box_s0") != run_fingerprint(runs / "box_s1")


def test_batch_no_recon_matches_process_and_isolates_failures(
    box_bags: list[Path], tmp_path: Path, capsys, monkeypatch
) -> None:
    _check_batch(box_bags, tmp_path, capsys, monkeypatch, ["--no-recon"])


@pytest.mark.slow
def test_batch_with_recon_matches_process(
    box_bags: list[Path], tmp_path: Path, capsys, monkeypatch
) -> None:
    _check_batch(box_bags, tmp_path, capsys, monkeypatch, [])


def test_duplicate_and_existing_run_folders_are_refused_before_any_work(tmp_path: Path) -> None:
    runs = tmp_path / "RUNS"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    with pytest.raises(InputError, match="both would write the run folder"):
        plan_runs([tmp_path / "a" / "m.mcap", tmp_path / "b" / "m"], runs, force=False)
    assert not runs.exists()
    (runs / "m").mkdir(parents=True)
    with pytest.raises(OutputError, match="exists already"):
        plan_runs([tmp_path / "m.mcap"], runs, force=False)
    assert plan_runs([tmp_path / "m.mcap"], runs, force=True) == [(tmp_path / "m.mcap", runs / "m")]
    # through the command: the one-line error, no cluster started, no summary written
    res = CliRunner().invoke(
        batch, [str(tmp_path / "a" / "m.mcap"), str(tmp_path / "m"), "-o", str(runs)], obj=None
    )
    assert isinstance(res.exception, InputError) and not (runs / SUMMARY_NAME).exists()


def test_worker_function_returns_failures_as_rows(tmp_path: Path) -> None:
    row = process_one(str(tmp_path / "gone"), str(tmp_path / "run"), None, False, False)
    assert row["status"] == "failed" and "bag not found" in row["error"]
    assert row["scans"] == "" and row["wall_s"] >= 0.0 and not (tmp_path / "run").exists()


def test_batch_on_an_existing_scheduler(tmp_path: Path) -> None:
    from distributed import LocalCluster

    runs = tmp_path / "RUNS"
    with LocalCluster(
        n_workers=1, processes=False, dashboard_address=None, scheduler_kwargs={"dashboard": False}
    ) as cluster:
        code, out, err = _batch(
            [str(tmp_path / "gone.mcap"), "-o", str(runs), "--scheduler", cluster.scheduler_address]
        )
    assert code == 1 and "[1/1] gone: FAILED" in err
    assert _summary(runs)["gone"]["status"] == "failed"


@pytest.mark.slow  # waits out the 10 s connection timeout
def test_unreachable_scheduler_is_one_input_error(tmp_path: Path) -> None:
    res = CliRunner().invoke(
        batch, ["x.mcap", "-o", str(tmp_path / "R"), "--scheduler", "tcp://127.0.0.1:9"], obj=None
    )
    assert isinstance(res.exception, InputError) and "cannot connect" in str(res.exception)
