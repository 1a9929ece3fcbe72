"""Online-side figures (muqi_graph/eval/online.py) and the PF replay (muqi_graph/eval/pf_replay.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from muqi_graph.eval.online import (
    FLOOR_CELL,
    coverage_curve,
    evaluate_online,
    reachable_floor,
    section_segments,
    traversable_floor,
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


RADIUS, HEADROOM, STEP = 0.18, 0.45, 0.012  # the default robot's and simulator's


def _cells_at(mask_x0_y0: tuple[np.ndarray, float, float], xy: list[tuple[float, float]]) -> list:
    mask, x0, y0 = mask_x0_y0
    return [bool(mask[int((y - y0) // FLOOR_CELL), int((x - x0) // FLOOR_CELL)]) for x, y in xy]


def test_traversable_floor_of_the_ramp_covers_both_levels() -> None:
    from muqi_graph.sim.world import builtin_world

    w = builtin_world("ramp")
    d = w.dimensions
    reach = traversable_floor(w, RADIUS, HEADROOM, STEP)
    area = reach[0].sum() * FLOOR_CELL**2
    # the whole drift less the collision radius along its walls and ends
    true = (d["total_length"] - 2 * RADIUS) * (d["drift_width"] - 2 * RADIUS)
    assert area == pytest.approx(true, rel=0.03)
    assert _cells_at(reach, [(5.0, 0.0), (17.0, 1.0), (30.0, -1.0)]) == [True] * 3
    # the same ramp at 20 deg (z stretched): only the lower level, up to the foot of the slope
    steep = builtin_world("ramp")
    k = np.tan(np.radians(20.0)) / np.tan(np.radians(8.0))
    steep.vertices[:, 2] *= k
    from muqi_graph.sim.world import World

    steep = World("steep", steep.vertices, steep.triangles, steep.start_pose)
    reach = traversable_floor(steep, RADIUS, HEADROOM, STEP)
    assert _cells_at(reach, [(5.0, 0.0), (17.0, 1.0), (30.0, -1.0)]) == [True, False, False]
    mask, x0, _ = reach
    x_max = x0 + (np.nonzero(mask.any(axis=0))[0].max() + 1) * FLOOR_CELL
    assert d["ramp_x0"] - RADIUS - 2 * FLOOR_CELL <= x_max <= d["ramp_x0"] + 0.1


@pytest.mark.parametrize(("rise", "crossed"), [(0.006, True), (0.05, False)])
def test_traversable_floor_stops_at_a_step(rise: float, crossed: bool) -> None:
    """A 4 x 2 m room whose floor rises by ``rise`` at x = 2: a step under the simulator's 12 mm
    is driven over, a 5 cm one is not (the far side is not connected to the start)."""
    from muqi_graph.sim.world import World
    from muqi_graph.sim.worlds import _box_shell

    v, t = _box_shell([(0, 2, 0, 2, 0, 2.5), (2, 4, 0, 2, rise, 2.5)], [])
    w = World("step", v, t, (1.0, 1.0, 0.0))
    reach = traversable_floor(w, RADIUS, HEADROOM, STEP)
    assert _cells_at(reach, [(1.0, 1.0), (3.0, 1.0)]) == [True, crossed]
    area = reach[0].sum() * FLOOR_CELL**2
    # not crossed: the step is a wall at x = 2 (its cells on both sides fail)
    free_x = 4.0 if crossed else 2.0 - FLOOR_CELL
    assert area == pytest.approx((free_x - 2 * RADIUS) * (2.0 - 2 * RADIUS), rel=0.05)


def test_traversable_floor_needs_headroom() -> None:
    """A beam 0.3 m above the floor across the room: the robot (0.45 m) cannot pass under it."""
    from muqi_graph.sim.world import World
    from muqi_graph.sim.worlds import _box_shell

    v, t = _box_shell([(0, 4, 0, 2, 0, 2.5)], [(1.9, 2.1, 0, 2, 0.3, 2.5)])
    reach = traversable_floor(World("beam", v, t, (1.0, 1.0, 0.0)), RADIUS, HEADROOM, STEP)
    assert _cells_at(reach, [(1.0, 1.0), (3.0, 1.0)]) == [True, False]


@pytest.mark.parametrize("name", ["corridor", "basement"])
def test_traversable_floor_of_a_flat_world_is_its_reachable_floor(name: str) -> None:
    """On one flat floor the two definitions agree (walls as the sections at robot height cut
    them; the columns and the drum as steps)."""
    from muqi_graph.sim.world import builtin_world

    w = builtin_world(name)
    a = reachable_floor(w, RADIUS)[0].sum() * FLOOR_CELL**2
    b = traversable_floor(w, RADIUS, HEADROOM, STEP)[0].sum() * FLOOR_CELL**2
    assert b == pytest.approx(a, rel=0.05)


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
    # a world that is neither built in nor found: the known area only
    ev = evaluate_online(explore_bag, dataclasses.replace(truth, world="elsewhere.ply"))
    assert (
        "no built-in world and no file found" in ev.not_computed["coverage of the reachable floor"]
    )
    assert (
        ev.figures["coverage"]["final_fraction"] != ev.figures["coverage"]["final_fraction"]
    )  # NaN


@pytest.mark.slow  # the 12 s exploration above
def test_evaluate_explore_on_the_corridor_as_a_mesh_file(explore_bag: Path, tmp_path: Path) -> None:
    """The same exploration against the corridor as a mesh file (the traversable floor, from its
    floor heights) and as the built-in world (its sections): nearly the same share of the floor."""
    from click.testing import CliRunner

    from cli.evaluate_cmd import evaluate_explore
    from muqi_graph.sim.world import builtin_world

    mesh = tmp_path / "corridor.ply"
    builtin_world("corridor").save(mesh)
    truth = read_bag_truth(explore_bag)
    flat = evaluate_online(explore_bag, truth).figures["coverage"]
    ev = evaluate_online(explore_bag, dataclasses.replace(truth, world=str(mesh)))
    c = ev.figures["coverage"]
    assert flat["floor"] == "flat sections" and c["floor"] == "traversable floor (floor heights)"
    assert c["final_fraction"] == pytest.approx(flat["final_fraction"], abs=0.04)
    assert c["reachable_floor_m2"] == pytest.approx(flat["reachable_floor_m2"], rel=0.05)
    out = tmp_path / "eval"
    r = CliRunner().invoke(
        evaluate_explore, [str(explore_bag), "--world", str(mesh), "-o", str(out), "--json"]
    )
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["coverage"]["final_fraction"] == pytest.approx(c["final_fraction"])
    assert json.loads((out / "evaluation.json").read_text())["world"] == str(mesh)
    r = CliRunner().invoke(evaluate_explore, [str(explore_bag)])
    assert r.exit_code == 0 and "floor observed" in r.output and "flat sections" in r.output
    r = CliRunner().invoke(evaluate_explore, [str(tmp_path / "none.mcap")])
    assert r.exit_code != 0 and "not found" in str(r.exception)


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
    cfg.write_text("nav:\n  pf_particles: 10\n")  # --config reaches the replayed online filter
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
