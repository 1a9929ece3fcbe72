"""Particle filter on a synthetic room (known walls, analytic scans + noise, drifting odometry)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from cli.slam2d_cmd import slam2d
from muqi_graph.errors import OutputError
from muqi_graph.frontend.pf.filter import ParticleFilter
from muqi_graph.frontend.pf.run import map_image
from muqi_graph.frontend.pf.settings import PFConfig
from muqi_graph.frontend.pf.synthetic import make_run, point_wall_distance, write_clf
from muqi_graph.io.trajectory import read_tum


@pytest.fixture(scope="module")
def synth():
    return make_run(seed=0)


@pytest.fixture(scope="module")
def synth_result(synth):
    cfg = PFConfig(particles=8, seed=3)
    return cfg, ParticleFilter(cfg, synth.scans).run()


def test_trajectory_much_better_than_odometry(synth, synth_result):
    _, res = synth_result
    e_pf = np.linalg.norm(res.poses[:, :2] - synth.truth[:, :2], axis=1)
    e_od = np.linalg.norm(synth.scans.odom_pose[:, :2] - synth.truth[:, :2], axis=1)
    rmse_pf = np.sqrt((e_pf**2).mean())
    rmse_od = np.sqrt((e_od**2).mean())
    assert rmse_od > 1.0  # the odometry really drifts
    assert rmse_pf < 0.1 * rmse_od and rmse_pf < 0.12
    dyaw = np.angle(np.exp(1j * (res.poses[:, 2] - synth.truth[:, 2])))
    assert np.degrees(np.abs(dyaw)).max() < 2.5
    assert res.stats["updates"] > 50 and len(res.poses) == len(synth.scans)


def test_occupied_cells_on_true_walls(synth_result):
    cfg, res = synth_result
    img, ox, oy = map_image(res, cfg)
    rows, cols = np.nonzero(img == 0)
    assert rows.size > 500
    H = img.shape[0]
    pts = np.column_stack([ox + (cols + 0.5) * cfg.cell, oy + (H - 1 - rows + 0.5) * cfg.cell])
    d = point_wall_distance(pts)
    assert (d < 0.1).mean() > 0.9
    assert np.median(d) < 0.05


def test_memory_shared_between_particles(synth_result):
    _, res = synth_result
    m = res.maps
    # no more tiles than the particles reference (copy-on-write never leaks one); in this small room
    # every particle writes into every tile after the last resampling, so few stay shared (the
    # sharing over a large area is checked on the real log, test_pf_real)
    one_map_tiles = int((m.table[res.best] >= 0).sum())
    refs = sum(int((m.table[p] >= 0).sum()) for p in range(m.P))
    assert m.tiles_in_use <= refs
    m.resample(np.full(m.P, res.best))  # all particles take the best map: one map's tiles remain
    assert m.tiles_in_use == one_map_tiles


def test_deterministic_and_cli_outputs(tmp_path, synth):
    short = make_run(seed=1)
    n = 60
    s = short.scans
    sub = type(s)(
        **{k: (getattr(s, k)[:n] if k != "kind" else s.kind[:n]) for k in s.__dataclass_fields__}
    )
    log = tmp_path / "synth.clf"
    write_clf(log, sub)
    runner = CliRunner()
    outs = []
    for k in range(2):
        out = tmp_path / f"out{k}"
        r = runner.invoke(
            slam2d, [str(log), "-o", str(out), "--particles", "4", "--seed", "5", "--quiet"]
        )
        assert r.exit_code == 0, r.output
        outs.append(out)
    a, b = (o / "trajectory.tum" for o in outs)
    assert a.read_bytes() == b.read_bytes()
    assert (outs[0] / "map.pgm").read_bytes() == (outs[1] / "map.pgm").read_bytes()
    t, xyz, _ = read_tum(a)
    assert len(t) == n
    np.testing.assert_allclose(t, sub.t, atol=1e-6)
    summ = json.loads((outs[0] / "summary.json").read_text())
    assert summ["scans"] == n and summ["skipped_lines"]["skipped"] == 0 and summ["particles"] == 4
    yaml_txt = (outs[0] / "map.yaml").read_text()
    assert "image: map.pgm" in yaml_txt and "resolution: 0.05" in yaml_txt
    # map.png: the map (as map.pgm) with the health strips under it, one value per update
    from PIL import Image

    series = summ["health"]["series"]
    assert len(series["t_s"]) == len(series["neff"]) == summ["updates"] - 1
    assert len(series["matched_fraction"]) == len(series["beams_on_walls"]) == len(series["t_s"])
    assert len(series["step_t_s"]) == len(series["step_vs_odometry_m"]) == summ["updates"] - 1
    assert (
        all(0 <= v <= 1 for v in series["beams_on_walls"]) and max(series["beams_on_walls"]) > 0.5
    )
    assert all(0 < v <= 4 for v in series["neff"])
    pgm_h = int((outs[0] / "map.pgm").read_bytes().split(b"\n")[2].split()[1])
    png = np.asarray(Image.open(outs[0] / "map.png"))
    assert png.shape[0] > pgm_h and png.shape[2] == 3
    # without --force the existing outputs are kept
    r = runner.invoke(slam2d, [str(log), "-o", str(outs[0]), "--quiet"])
    assert isinstance(r.exception, OutputError)
    # another seed gives another (valid) run
    r = runner.invoke(
        slam2d, [str(log), "-o", str(tmp_path / "o3"), "--particles", "4", "--seed", "6", "--quiet"]
    )
    assert r.exit_code == 0


def test_beams_are_chosen_by_bearing_spacing_not_by_count():
    """A 0.5 deg lidar is matched and traced on beams as far apart in bearing as a 1 deg one: the
    same number of matching beams and traced rays, so a finer lidar does not cost twice as much."""
    fine = ParticleFilter(PFConfig(particles=1), make_run(seed=0, n_beams=361).scans)
    coarse = ParticleFilter(PFConfig(particles=1), make_run(seed=0, n_beams=181).scans)
    b_fine, b_coarse = fine._beams(0), coarse._beams(0)
    assert abs(b_fine["n_fine"] - b_coarse["n_fine"]) <= 1
    assert abs(int(b_fine["trace"].sum()) - int(b_coarse["trace"].sum())) <= 1
    # beams 3 deg apart: 181 beams over 180 deg give about 61
    assert 55 <= b_coarse["n_fine"] <= 62
