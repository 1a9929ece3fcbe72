"""COLLADA worlds with their unit scale, worlds composed of tiles, end caps, the ramp world and
the floor under a point (muqi_graph.sim.world, muqi_graph.sim.tiles, the ramp in sim.worlds)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from muqi_graph.errors import WorldError
from muqi_graph.sim.world import CAP_MARGIN, load_world

ROOT = Path(__file__).resolve().parents[1]
SUBT = ROOT.parent / "shared" / "data" / "worlds" / "subt"
CAVES = ("cave_straight_80m.dae", "cave_L_20m.dae", "cave_3way_20m.dae")
needs_subt = pytest.mark.skipif(
    not SUBT.is_dir(), reason=f"the SubT models are not here ({SUBT} is absent)"
)


def tube_dae(path: Path, length: float = 10.0, meter: str | None = "1") -> Path:
    """A COLLADA drift open at both ends: a square tube 2 x 2 m along x, floor z = 0, written in
    the file's unit (``meter`` m per unit) with ``<unit meter>`` declared (None: not declared)."""
    scale = 1.0 if meter is None else 1.0 / float(meter)
    h = 1.0
    xs = (0.0, length)
    v = []
    for x in xs:
        v += [(x, -h, 0.0), (x, h, 0.0), (x, h, 2 * h), (x, -h, 2 * h)]
    v = np.asarray(v) * scale
    f = []
    for k in range(4):  # four sides, each a quad between the two end rings
        a, b = k, (k + 1) % 4
        f += [(a, b, 4 + b), (a, 4 + b, 4 + a)]
    m = trimesh.Trimesh(v, f, process=False)
    m.export(path)
    text = path.read_text()
    if meter is not None:  # trimesh writes no unit; declare it as Blender or FBX do
        text = text.replace("<asset>", f'<asset><unit meter="{meter}" name="u"/>', 1)
    path.write_text(text)
    return path


def box_ply(path: Path, lo=(0.0, -1.0, 0.0), hi=(6.0, 1.0, 2.0)) -> Path:
    m = trimesh.creation.box(bounds=np.array([lo, hi], dtype=float))
    m.export(path)
    return path


# -- COLLADA and units ---------------------------------------------------------------------------


def test_dae_unit_from_the_file_and_override(tmp_path: Path) -> None:
    cm = tube_dae(tmp_path / "tube_cm.dae", meter="0.01")
    w = load_world(str(cm))  # auto: centimetres from <unit meter="0.01">, applied once
    lo, hi = w.bounds()
    assert np.allclose(hi - lo, (10.0, 2.0, 2.0), atol=1e-6)
    assert w.floor_z == pytest.approx(0.0, abs=1e-5)
    # --units overrides the file: taken as metres, it is 100 times larger
    w_m = load_world(str(cm), units="m", start_pose=(500.0, 0.0, 0.0))
    assert (w_m.bounds()[1] - w_m.bounds()[0])[0] == pytest.approx(1000.0, rel=1e-6)
    plain = tube_dae(tmp_path / "tube.dae", meter=None)  # no unit declared: metres
    assert (load_world(str(plain)).bounds()[1] - load_world(str(plain)).bounds()[0])[
        0
    ] == pytest.approx(10.0, abs=1e-6)


def test_open_tube_gets_end_caps_outside_the_sensor_range(tmp_path: Path) -> None:
    w = load_world(str(tube_dae(tmp_path / "tube.dae")))
    assert w.cap_mask is not None and int(w.cap_mask.sum()) == 12
    assert w.escape_fraction() == 0.0
    # caps are far outside: a ray out through the open end travels past the lidar's range
    x, y, _ = w.start_pose
    d, _ = w.cast(np.array([[x, y, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert d[0] >= CAP_MARGIN
    # not surface: the saved ground truth and the bounds leave them out, no floor on them
    v, t = w.surface()
    assert len(t) == 8 and np.allclose(w.bounds()[1], (10.0, 1.0, 2.0))
    assert math.isnan(w.floor_height_at(30.0, 0.0))
    w.save(tmp_path / "truth.ply")
    assert len(trimesh.load(tmp_path / "truth.ply").faces) == 8


def test_open_floor_still_refused(tmp_path: Path) -> None:
    # open above: the escaping rays leave through the top, so no caps, and the closure check fails
    floor = trimesh.Trimesh(
        [(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)], [(0, 1, 2), (0, 2, 3)]
    )
    floor.export(tmp_path / "floor.dae")
    with pytest.raises(WorldError, match="not closed enough"):
        load_world(str(tmp_path / "floor.dae"), start_pose=(0.0, 0.0, 0.0))


def test_bad_dae_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "junk.dae"
    p.write_text("<COLLADA><broken")
    with pytest.raises(WorldError, match="junk.dae") as err:
        load_world(str(p))
    assert "\n" not in str(err.value)


@needs_subt
@pytest.mark.parametrize("name", [*CAVES, "tunnel_tile_1.dae"])
def test_subt_models_load_with_a_start_on_the_floor(name: str) -> None:
    w = load_world(str(SUBT / name))
    lo, hi = w.bounds()
    size = hi - lo
    assert size.max() < 81.0 and size[2] < 6.0  # metres: the tunnel tile is ~20 m, not 2000 m
    if name == "tunnel_tile_1.dae":
        assert size[0] == pytest.approx(20.1, abs=0.2) and size[1] == pytest.approx(20.1, abs=0.2)
    x, y, _ = w.start_pose
    assert w.floor_z == pytest.approx(w.floor_height_at(x, y))
    assert lo[2] - 1e-6 <= w.floor_z < lo[2] + 1.0  # the main floor, not a roof or a beam
    assert w.horizontal_clearance(x, y, np.array([0.1, 0.3, 0.5])) >= 0.5
    assert w.escape_fraction() <= 0.01


# -- compositions -------------------------------------------------------------------------------


def _yaml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_composition_is_the_union_at_the_poses(tmp_path: Path) -> None:
    tube_dae(tmp_path / "tube.dae", length=10.0)
    y = _yaml(
        tmp_path / "two.yaml",
        "tiles:\n"
        "  - {mesh: tube.dae, pose: [0, 0, 0, 0]}\n"
        "  - {mesh: tube.dae, pose: [20, 0, 0.5, 90]}\n"  # yawed: along y, raised 0.5 m
        "start: [5, 0, 0]\n"
        "route: [[5.25, 0], [8, 0], [5, 0]]\n",
    )
    w = load_world(str(y))
    one = load_world(str(tmp_path / "tube.dae"))
    n1 = len(one.surface()[1])
    v, t = w.surface()
    assert len(t) == 2 * n1
    second = v[np.unique(t[n1:])]
    assert np.allclose(second.min(axis=0), (19.0, 0.0, 0.5), atol=1e-9)
    assert np.allclose(second.max(axis=0), (21.0, 10.0, 2.5), atol=1e-9)
    assert w.start_pose == (5.0, 0.0, 0.0) and w.route[-1] == (5.0, 0.0)
    assert w.floor_height_at(20.0, 5.0) == pytest.approx(0.5, abs=1e-5)
    assert w.escape_fraction() == 0.0 and w.cap_mask is not None  # auto: open ends capped


def test_composition_cap_ends_false_refused_when_open(tmp_path: Path) -> None:
    tube_dae(tmp_path / "tube.dae", length=6.0)
    y = _yaml(
        tmp_path / "c.yaml", "tiles:\n  - {mesh: tube.dae, pose: [0, 0, 0, 0]}\ncap_ends: false\n"
    )
    with pytest.raises(WorldError, match="not closed enough"):
        load_world(str(y))


def test_composition_default_start_is_on_a_free_floor(tmp_path: Path) -> None:
    box_ply(tmp_path / "room.ply", lo=(0.0, -1.0, 0.0), hi=(6.0, 1.0, 2.0))
    y = _yaml(tmp_path / "r.yaml", "tiles:\n  - {mesh: room.ply, pose: [10, 0, 1.0, 0]}\n")
    w = load_world(str(y))
    assert w.start_pose[:2] == pytest.approx((13.0, 0.0))
    assert w.floor_z == pytest.approx(1.0, abs=1e-5)
    assert w.cap_mask is None  # closed: no caps


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("tiles:\n  - {mesh: nothere.ply, pose: [0, 0, 0, 0]}\n", r"tiles\[0\]\.mesh: .*not found"),
        ("tiles:\n  - {mesh: room.ply, pose: [0, 0, 0]}\n", r"tiles\[0\]\.pose: expected"),
        ("tiles:\n  - {mesh: room.ply, pose: [0, 0, 0, x]}\n", r"tiles\[0\]\.pose: expected"),
        ("tiles:\n  - {mesh: room.ply, pose: [0, 0, 0, 0], units: ft}\n", r"units: unknown"),
        ("tiles:\n  - {mesh: room.ply, pos: [0, 0, 0, 0]}\n", r"unknown key\(s\) pos"),
        ("tiles: []\n", "tiles: expected a non-empty list"),
        ("tiles:\n  - {mesh: room.ply, pose: [0, 0, 0, 0]}\nstart: [1, 2]\n", "start: expected"),
        ("tiles:\n  - {mesh: room.ply, pose: [0, 0, 0, 0]}\ncap_ends: maybe\n", "cap_ends"),
        ("tiles: [\n", "not valid YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
    ],
)
def test_bad_composition_is_one_clear_line(tmp_path: Path, text: str, match: str) -> None:
    box_ply(tmp_path / "room.ply")
    y = _yaml(tmp_path / "bad.yaml", text)
    with pytest.raises(WorldError, match=match) as err:
        load_world(str(y))
    assert "\n" not in str(err.value) and "bad.yaml" in str(err.value)


@needs_subt
def test_the_composed_cave() -> None:
    w = load_world(str(ROOT / "data" / "worlds" / "subt_cave_150m.yaml"))
    assert w.escape_fraction() == 0.0 and w.cap_mask is not None
    route = np.array([w.start_pose[:2], *w.route])
    length = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())
    assert length >= 150.0
    # the route runs on the floor all the way: floor found, headroom, clear of the walls
    s = np.concatenate(
        [a + np.linspace(0, 1, 40)[:, None] * (b - a) for a, b in zip(route[:-1], route[1:])]
    )
    z = w.floor_heights(s + 0.013)  # off the seam planes, where a vertical ray grazes edges
    assert np.isfinite(z).all()
    assert all(
        w.horizontal_clearance(x, y, np.array([0.3]) + zz - w.floor_z) >= 0.5
        for (x, y), zz in zip(s[::4], z[::4])
    )
    # the joins are open: along the drift across each seam, at 1 m above the floor
    for (x, y), d in (((0.0, 35.0), (0, 1)), ((-20.0, -35.0), (0, -1)), ((-5.0, 50.0), (-1, 0))):
        dist, _ = w.cast(np.array([[x, y, w.floor_height_at(x, y) + 1.0]]), np.array([[*d, 0.0]]))
        assert dist[0] > 10.0


# -- the ramp and the floor under a point ---------------------------------------------------


def test_ramp_floor_heights() -> None:
    w = load_world("ramp")
    d = w.dimensions
    tan8 = math.tan(math.radians(8.0))
    assert d["ramp_rise"] / d["ramp_length"] == pytest.approx(tan8)
    assert w.floor_z == 0.0 and w.start_pose[:2] == (2.0, 0.0)
    xy = np.array([[2.0, 0.0], [9.0, 1.5], [12.0, 0.0], [17.0, -1.0], [23.0, 1.0], [30.0, 0.0]])
    truth = np.clip((xy[:, 0] - d["ramp_x0"]) * tan8, 0.0, d["upper_floor_z"])
    assert np.allclose(w.floor_heights(xy), truth, atol=1e-4)
    assert np.allclose(w.floor_heights(xy, z_from=truth + 0.5), truth, atol=1e-4)
    assert np.isnan(w.floor_heights(np.array([[40.0, 0.0], [5.0, 3.0]]))).all()  # outside
    assert w.floor_height_at(31.0, 0.0) == pytest.approx(d["upper_floor_z"], abs=1e-4)
    # the roof follows the floor: 3 m above it everywhere
    up, _ = w.cast(np.column_stack([xy, truth + 0.01]), np.tile([0.0, 0.0, 1.0], (len(xy), 1)))
    assert np.allclose(up + 0.01, d["drift_height"], atol=1e-4)
    assert w.escape_fraction() == 0.0
    assert w.route[-1] == (2.0, 0.0) and max(p[0] for p in w.route) > d["ramp_x1"]


def test_floor_below_a_beam_is_the_floor() -> None:
    w = load_world("basement")  # beams under the ceiling of room A, a drum in room B
    assert w.floor_height_at(1.0, 0.5) == pytest.approx(0.0, abs=1e-5)  # under a beam
    assert w.floor_height_at(10.4, 1.0) == pytest.approx(0.9, abs=1e-4)  # the drum's top


@needs_subt
def test_simulate_in_a_subt_tile(tmp_path: Path) -> None:
    out = tmp_path / "bag"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "simulate",
            "--world",
            str(SUBT / "cave_L_20m.dae"),
            "--duration",
            "30",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / "metadata.yaml").exists()
