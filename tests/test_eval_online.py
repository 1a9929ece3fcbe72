"""Online-side figures (muqi_graph/eval/online.py) and the PF replay (muqi_graph/eval/pf_replay.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from muqi_graph.eval.online import (
    coverage_curve,
    evaluate_online,
    reachable_floor,
    section_segments,
)
from muqi_graph.eval.sources import read_bag_truth


def _box_world(lx: float, ly: float, h: float = 2.5) -> SimpleNamespace:
    import trimesh

    m = trimesh.creation.box(extents=(lx, ly, h))
    v = np.asarray(m.vertices) + (lx / 2, ly / 2, h / 2)  # interior x 0..lx, y 0..ly, floor z = 0
    return SimpleNamespace(
        vertices=v, triangles=np.asarray(m.faces), floor_z=0.0, start_pose=(1.0, 1.0, 0.0)
    )


def test_sections_and_reachable_floor_of_a_box_room() -> None:
    w = _box_world(4.0, 2.0)
    segs = section_segments(w.vertices, w.triangles, 0.2)
    assert len(segs) == 8  # two triangles per wall
    assert np.sum(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)) == pytest.approx(12.0)
    mask, x0, y0 = reachable_floor(w, 0.18)
    area = mask.sum() * 0.05**2
    assert area == pytest.approx((4 - 0.36) * (2 - 0.36), rel=0.08)  # cells 5 cm: the edge rounds


def _grid(
    width: int, height: int, res: float, ox: float, oy: float, data: np.ndarray
) -> SimpleNamespace:
    info = SimpleNamespace(
        width=width,
        height=height,
        resolution=res,
        origin=SimpleNamespace(position=SimpleNamespace(x=ox, y=oy)),
    )
    return SimpleNamespace(info=info, data=data.ravel())


def test_coverage_of_half_the_floor_through_T_world_odom() -> None:
    """Reachable floor x 0..0.5, y 0..0.5 (world); odom = world shifted 0.5 m in x; the map knows
    x < -0.25 in odom = x < 0.25 in the world: half the floor, 0.125 m2 known."""
    reach = (np.ones((10, 10), bool), 0.0, 0.0)
    T = np.eye(4)
    T[0, 3] = 0.5
    d = np.full((10, 10), -1, np.int8)
    d[:, :5] = 0
    empty = np.full((10, 10), -1, np.int8)
    curve = coverage_curve(
        [
            (10.0, _grid(10, 10, 0.05, -0.5, 0.0, empty)),
            (12.0, _grid(10, 10, 0.05, -0.5, 0.0, empty)),
            (20.0, _grid(10, 10, 0.05, -0.5, 0.0, d)),
        ],
        10.0,
        reach,
        T,
    )
    np.testing.assert_allclose(
        curve, [[0.0, 0.0, 0.0], [10.0, 0.125, 0.5]]
    )  # 12 s: under 5 s after the first
    assert np.isnan(coverage_curve([(0.0, _grid(10, 10, 0.05, 0, 0, d))], 0.0, None, None)[0, 2])


@pytest.fixture(scope="module")
def explore_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12 s frontier exploration of the corridor (as tests/test_explore.py runs it)."""
    from cli.main import main

    out = tmp_path_factory.mktemp("explore") / "mission.mcap"
    with pytest.raises(SystemExit) as exc:
        main(["explore", "--world", "corridor", "-o", str(out), "--time-budget", "12", "--quiet"])
        raise SystemExit(0)
    assert int(exc.value.code or 0) == 0
    return out


@pytest.mark.slow  # a 12 s exploration (about 11 s of CPU)
def test_online_figures_of_an_exploration(explore_bag: Path) -> None:
    from muqi_graph.io.bag import iter_messages

    truth = read_bag_truth(explore_bag)
    ev = evaluate_online(explore_bag, truth)
    f = ev.figures
    assert ev.not_computed == {}
    n_pose = sum(1 for _ in iter_messages(explore_bag, ["/pf/pose"]))
    assert (
        n_pose - 2 <= f["pf_error"]["count"] <= n_pose and n_pose > 10
    )  # inside the ground truth's span
    assert f["pf_error"]["rmse_m"] < 0.15
    assert (
        f["collisions"]["count"]
        == truth.mission_end()["collisions"]
        == len(f["collisions"]["events"])
    )
    c = f["coverage"]
    assert 0.0 < c["final_fraction"] <= 1.0 and c["reachable_floor_m2"] > 5.0
    assert np.all(
        np.diff(ev.curve[:, 2]) >= -0.02
    )  # the PF map grows (a resampling may shrink it a little)
    assert c["final_known_area_m2"] == pytest.approx(truth.mission_end()["known_area_m2"], abs=0.5)
    assert f["exploration"]["goals"] >= 1
    # without ground truth: the PF error cannot be computed and says why; coverage and collisions still are
    ev = evaluate_online(explore_bag, dataclasses.replace(truth, trajectory=None))
    assert "no ground truth" in ev.not_computed["PF pose error"] and "coverage" in ev.figures
    # no built-in world named: the known area only
    ev = evaluate_online(explore_bag, dataclasses.replace(truth, world="elsewhere.ply"))
    assert "no built-in world" in ev.not_computed["coverage of the reachable floor"]
    assert (
        ev.figures["coverage"]["final_fraction"] != ev.figures["coverage"]["final_fraction"]
    )  # NaN


def test_online_figures_of_a_survey_bag_say_what_is_missing(corridor_bag) -> None:  # noqa: ANN001
    bag, summary = corridor_bag
    ev = evaluate_online(bag, read_bag_truth(bag))
    assert set(ev.not_computed) == {"coverage over time", "PF pose error"}
    assert "no /map" in ev.not_computed["coverage over time"]
    assert ev.figures["collisions"]["count"] == summary.collisions


def test_pf_replay_times_updates_and_tracks_the_ground_truth(corridor_bag) -> None:  # noqa: ANN001
    from muqi_graph.eval.pf_replay import replay_pf

    bag, _ = corridor_bag
    a = replay_pf(bag)
    f = a.figures
    assert (
        f["updates"] >= 3 and f["update_ms"]["count"] == f["updates"] == f["update_cpu_ms"]["count"]
    )
    assert f["scan_ms"]["count"] == f["revolutions"] > 50
    assert f["pose_error"]["rmse_m"] < 0.1
    b = replay_pf(bag, max_s=4.0)
    assert b.revolutions < a.revolutions and b.mission_s <= 4.0 + 0.11
    np.testing.assert_array_equal(a.poses[: len(b.poses)], b.poses)  # same seed, same poses


def test_cli_evaluate_pf(corridor_bag, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    from click.testing import CliRunner

    from cli.main import cli, main

    bag, _ = corridor_bag
    r = CliRunner().invoke(cli, ["evaluate", "pf", str(bag), "--warmup-s", "2", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["warmup_s"] == 2.0 and d["updates"] >= 3
    r = CliRunner().invoke(cli, ["evaluate", "pf", str(bag), "--max-s", "3", "--warmup-s", "0"])
    assert r.exit_code == 0 and "update, CPU" in r.output and "PF pose vs ground truth" in r.output
    cfg = tmp_path / "ten.yaml"
    cfg.write_text("pf:\n  particles: 10\n")  # --config reaches the replayed filter
    r = CliRunner().invoke(
        cli,
        [
            "--config",
            str(cfg),
            "evaluate",
            "pf",
            str(bag),
            "--max-s",
            "2",
            "--warmup-s",
            "0",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["particles"] == 10
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "pf", str(tmp_path / "nothing.mcap")])
    assert exc.value.code != 0 and "not found" in capsys.readouterr().err
