"""A short static nodding mission in the thesis box reconstructs its walls within a few mm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from muqi_graph.backend.ingest import read_mission
from muqi_graph.mission.simulate import run_mission
from muqi_graph.recon import ReconConfig, reconstruct_scans, write_outputs
from muqi_graph.recon.export import read_cloud_ply
from muqi_graph.recon.walls import wall_stats
from muqi_graph.sim.world import load_world
from tests.conftest import short_config


@pytest.fixture(scope="module")
def box_noisy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Default sensor noise, static in the box, one full nod at 60 deg/s (6 s)."""
    out = tmp_path_factory.mktemp("recon_box") / "bag"
    run_mission(short_config(6.0, tilt={"speed_deg_s": 60.0}), load_world("box"), [], out)
    return out


def test_box_walls_within_a_few_mm(box_noisy: Path, tmp_path: Path) -> None:
    m = read_mission(box_noisy)
    T = m.static_tf[("base_link", "tilt_motor")]
    d = float(m.static_tf[("tilt_link", "laser")][2, 3])
    r = reconstruct_scans(m.scans, m.ground_truth, m.tilt_t, m.tilt, T, d, ReconConfig())
    assert r.stats["beams_body"] > 0  # the nodding lidar sees the robot's deck
    # no point left on the robot body (inside the radius, below its top)
    assert not np.any(
        (np.hypot(r.points[:, 0], r.points[:, 1]) < 0.17)
        & (r.points[:, 2] < 0.11)
        & (r.points[:, 2] > 0.01)
    )
    stats = wall_stats(r.points)
    for name, s in stats.items():
        assert s["n"] > 200, name
        assert abs(s["mean"] - s["true"]) < 0.003, (name, s)
        assert s["sd"] < 0.004, (name, s)
    assert len(r.mesh_triangles) > 1000
    write_outputs(r, tmp_path / "run", ("ply",))
    pts, nrm, cnt = read_cloud_ply(tmp_path / "run" / "cloud.ply")
    assert len(pts) == len(r.points) and cnt.sum() == r.counts.sum()
    # normals point into the box (toward the sensor)
    on_xp = np.abs(pts[:, 0] - 0.44) < 0.01
    assert np.median(nrm[on_xp, 0]) < -0.9


def test_scans_path_drops_the_same_body_hits_as_placed_beams(box_noisy: Path) -> None:
    """reconstruct_scans tests the body in base_link from the scan geometry (short beams only);
    reconstruct from the trajectory: the same beams dropped, the same cloud."""
    from muqi_graph.backend.beams import place_beams
    from muqi_graph.recon import reconstruct

    m = read_mission(box_noisy)
    T = m.static_tf[("base_link", "tilt_motor")]
    d = float(m.static_tf[("tilt_link", "laser")][2, 3])
    cfg = ReconConfig(mesh=False)
    a = reconstruct_scans(m.scans, m.ground_truth, m.tilt_t, m.tilt, T, d, cfg)
    b = reconstruct(
        place_beams(m.scans, m.ground_truth, m.tilt_t, m.tilt, T, d), m.ground_truth, cfg
    )
    assert a.stats["beams_body"] > 1000
    assert a.stats["beams_body"] == b.stats["beams_body"]
    assert np.array_equal(a.points, b.points) and np.array_equal(a.normals, b.normals)
