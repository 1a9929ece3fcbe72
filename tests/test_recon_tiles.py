"""Tiled reconstruction: xy tiles with halos give the untiled cloud, once per voxel; the memory budget."""

from __future__ import annotations

import numpy as np
import pytest

from muqi_graph.backend.ingest import PoseStream
from muqi_graph.errors import ConfigError
from muqi_graph.recon.pipeline import reconstruct
from muqi_graph.recon.settings import (
    BASE_MB,
    GRID_BYTES_PER_VOXEL,
    POINT_BYTES,
    TILE_BYTES_PER_VOXEL,
    ReconConfig,
)
from muqi_graph.recon.tiles import xy_tiles


def _room(
    seed: int = 0, n: int = 300_000
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], PoseStream]:
    """Beams of a 6 x 4 m room (floor, two walls, a 10 cm pipe), 5 mm range noise, and outliers.

    Sensors along y = 2 at 0.3 m height; each beam's end point is the surface point moved along
    the ray by its noise.
    """
    rng = np.random.default_rng(seed)
    k = n // 4
    floor = np.column_stack([rng.uniform(0, 6, k), rng.uniform(0, 4, k), np.zeros(k)])
    wall_a = np.column_stack([rng.uniform(0, 6, k), np.zeros(k), rng.uniform(0, 2, k)])
    wall_b = np.column_stack([np.full(k, 6.0), rng.uniform(0, 4, k), rng.uniform(0, 2, k)])
    a = rng.uniform(0, 2 * np.pi, k)
    pipe = np.column_stack([rng.uniform(0, 6, k), 3.5 + 0.05 * np.cos(a), 1.5 + 0.05 * np.sin(a)])
    pts = np.concatenate([floor, wall_a, wall_b, pipe])
    sx = rng.uniform(0.5, 5.5, len(pts))
    origins = np.column_stack([sx, np.full(len(pts), 2.0), np.full(len(pts), 0.3)])
    ray = pts - origins
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    pts = pts + ray * rng.normal(0, 0.005, (len(pts), 1))
    stray = np.column_stack(
        [rng.uniform(0, 6, 300), rng.uniform(0, 4, 300), rng.uniform(0.2, 1.8, 300)]
    )
    pts = np.concatenate([pts, stray])
    origins = np.concatenate([origins, origins[:300]])
    t = np.linspace(0, 10, len(pts))
    pt = np.linspace(0, 10, 11)
    poses = PoseStream(
        pt,
        np.column_stack([np.linspace(0.5, 5.5, 11), np.full(11, 2.0), np.zeros(11)]),
        np.tile([0.0, 0.0, 0.0, 1.0], (11, 1)),
        "odom",
    )
    return (pts, origins, t), poses


def _sorted(r) -> np.ndarray:  # noqa: ANN001
    rows = np.column_stack([r.points, r.normals, r.counts, r.sensors])
    return rows[np.lexsort(rows[:, ::-1].T)]


def test_tiles_cover_every_voxel_once_and_halos_hold_the_margin() -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(-3, 7, (20000, 2))
    tiles = list(xy_tiles(xy, 2.0, 0.5, max_voxels=900, min_size=0.6))
    owner = np.concatenate([t.halo[t.core] for t in tiles])
    assert len(owner) == len(xy) and len(np.unique(owner)) == len(xy)
    assert any(t.hi[0] - t.lo[0] < 2.0 for t in tiles)  # dense tiles were split
    for t in tiles:
        near = np.nonzero(np.all(xy >= t.lo - 0.5, axis=1) & np.all(xy < t.hi + 0.5, axis=1))[0]
        assert np.array_equal(np.sort(t.halo), near)
        assert len(t.halo) <= 900 or t.hi[0] - t.lo[0] < 1.2


def test_tiled_cloud_equals_the_untiled_one_with_no_duplicates_at_seams() -> None:
    beams, poses = _room(n=80_000)
    base = ReconConfig(mesh=False, body_filter=False, cluster_min_points=20)
    whole = reconstruct(beams, poses, base.model_copy(update={"tile_size": 0.0}))
    tiled = reconstruct(
        beams, poses, base.model_copy(update={"tile_size": 2.0, "tile_margin": 0.5})
    )
    assert tiled.stats["tiles"] >= 6 and whole.stats["tiles"] == 1
    assert whole.stats["voxels_outlier"] > 0 and whole.stats["voxels_projected"] > 0
    # the same voxels, each once, at the same positions with the same normals - at the seams too
    assert len(tiled.points) == len(whole.points)
    assert len(np.unique(tiled.points, axis=0)) == len(tiled.points)
    a, b = _sorted(whole), _sorted(tiled)
    assert np.allclose(a, b, rtol=0, atol=1e-9)
    for k in ("voxels", "voxels_projected", "voxels_outlier", "voxels_cluster", "points"):
        assert tiled.stats[k] == whole.stats[k], k
    # a seam (x = 2) runs through the floor, a wall and the pipe
    seam = np.abs(tiled.points[:, 0] - 2.0) < 0.05
    assert seam.sum() > 100


def test_a_too_small_tile_margin_is_refused() -> None:
    with pytest.raises(ValueError, match="tile_margin"):
        ReconConfig(tile_size=0.8, tile_margin=0.5)


def test_memory_budget_splits_dense_tiles_and_gives_the_same_cloud() -> None:
    beams, poses = _room(seed=2, n=80_000)
    base = ReconConfig(mesh=False, body_filter=False, cluster_min_points=20, tile_size=6.0)
    free = reconstruct(beams, poses, base)
    voxels = free.stats["voxels"]
    room = 20000  # voxels per tile halo
    budget = (
        BASE_MB
        + (voxels * (GRID_BYTES_PER_VOXEL + POINT_BYTES) + room * TILE_BYTES_PER_VOXEL) / 2**20
    )
    tight = reconstruct(beams, poses, base.model_copy(update={"memory_budget_mb": budget}))
    assert tight.stats["tiles"] > free.stats["tiles"]
    assert tight.stats["tile_largest_voxels"] <= room
    assert np.allclose(_sorted(free), _sorted(tight), rtol=0, atol=1e-9)


def test_memory_budget_below_the_site_is_refused_with_the_reason() -> None:
    beams, poses = _room(seed=3, n=40_000)
    stages: list[str] = []
    cfg = ReconConfig(mesh=False, body_filter=False, memory_budget_mb=303, chunk_beams=5000)
    with pytest.raises(
        ConfigError, match=r"recon.memory_budget_mb 303: the site's \d+ voxels need"
    ):
        reconstruct(beams, poses, cfg, progress=lambda stage, done, total: stages.append(stage))
    assert "surface" not in stages  # refused during fusion, as soon as the grid outgrew the budget
    assert 0 < stages.count("fusion") < len(beams[0]) // 5000


def test_memory_budget_too_small_for_the_densest_tile_is_refused() -> None:
    beams, poses = _room(seed=4, n=60_000)
    cfg = ReconConfig(mesh=False, body_filter=False, tile_size=4.0)
    voxels = reconstruct(beams, poses, cfg).stats["voxels"]
    budget = (
        BASE_MB
        + (voxels * (GRID_BYTES_PER_VOXEL + POINT_BYTES) + 1100 * TILE_BYTES_PER_VOXEL) / 2**20
    )
    with pytest.raises(ConfigError, match="densest .* tile holds"):
        reconstruct(beams, poses, cfg.model_copy(update={"memory_budget_mb": budget}))


def test_dense_tiles_are_split_at_tile_max_voxels_without_a_budget() -> None:
    beams, poses = _room(seed=5, n=60_000)
    base = ReconConfig(mesh=False, body_filter=False, cluster_min_points=20, tile_size=6.0)
    one = reconstruct(beams, poses, base.model_copy(update={"tile_max_voxels": 10**9}))
    split = reconstruct(beams, poses, base.model_copy(update={"tile_max_voxels": 15000}))
    assert split.stats["tiles"] > one.stats["tiles"] and split.stats["tile_largest_voxels"] <= 15000
    assert np.allclose(_sorted(one), _sorted(split), rtol=0, atol=1e-9)


def test_process_refuses_a_budget_below_the_site_in_one_line(
    corridor_bag, tmp_path, capsys
) -> None:
    from .test_cli import run

    bag, _ = corridor_bag
    conf = tmp_path / "budget.yaml"
    conf.write_text("recon: {memory_budget_mb: 300.5}\n")
    out = tmp_path / "run"
    code, _, err = run(["--config", str(conf), "process", str(bag), "-o", str(out)], capsys)
    assert code != 0
    lines = [ln for ln in err.strip().splitlines() if "recon.memory_budget_mb" in ln]
    assert len(lines) == 1 and "voxels need" in lines[0] and "Traceback" not in err
    assert not out.exists()
