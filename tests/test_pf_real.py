"""Particle filter on a prefix of the real MIT CSAIL CARMEN log (skipped without /work/shared)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from muqi_graph.frontend.pf.filter import ParticleFilter
from muqi_graph.frontend.pf.settings import PFConfig
from muqi_graph.io.carmen import LaserScans, read_carmen

LOG = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "mit-csail.clf"
pytestmark = pytest.mark.skipif(
    not LOG.exists(), reason=f"{LOG} is absent (shared data not mounted)"
)


def prefix(scans: LaserScans, n: int) -> LaserScans:
    return LaserScans(
        **{
            k: (getattr(scans, k)[:n] if k != "kind" else scans.kind[:n])
            for k in scans.__dataclass_fields__
        }
    )


def endpoint_fraction(res, scans, i, cfg, tol_cells=1):
    """Fraction of scan i's end points (placed with the result's pose) within tol cells of an
    occupied cell of the final map."""
    x, y, th = res.poses[i]
    r = scans.ranges[i].astype(float)
    a = scans.angles(i)
    ok = r < cfg.max_range_used
    ex, ey = x + r[ok] * np.cos(th + a[ok]), y + r[ok] * np.sin(th + a[ok])
    best = np.full(ex.shape, -np.inf, np.float32)
    for dx in range(-tol_cells, tol_cells + 1):
        for dy in range(-tol_cells, tol_cells + 1):
            best = np.maximum(
                best, res.maps.logodds_at(res.best, ex + dx * cfg.cell, ey + dy * cfg.cell)
            )
    return float((best > 0).mean())


def check_sane(res, scans, cfg):
    n = len(scans)
    assert res.poses.shape == (n, 3) and np.all(np.isfinite(res.poses))
    # consecutive poses move like the odometry does (no jumps): the log moves <= ~0.5 m per scan
    step = np.linalg.norm(np.diff(res.poses[:, :2], axis=0), axis=1)
    ostep = np.linalg.norm(np.diff(scans.odom_pose[:, :2], axis=0), axis=1)
    assert np.all(np.abs(step - ostep) < 0.15)
    # the scans agree with the map built from all of them: end points of scans spread over the
    # prefix lie on occupied cells of the final map (a mis-registered scan would not)
    fr = [endpoint_fraction(res, scans, i, cfg) for i in np.linspace(0, n - 1, 8).astype(int)]
    assert min(fr) > 0.75, fr
    assert np.mean(fr) > 0.85, fr


def test_real_prefix_short():
    scans = prefix(read_carmen(LOG).scans, 100)
    cfg = PFConfig(particles=5)
    res = ParticleFilter(cfg, scans).run()
    check_sane(res, scans, cfg)


@pytest.mark.slow
def test_real_prefix_300_default_particles():
    scans = prefix(read_carmen(LOG).scans, 300)
    cfg = PFConfig()
    res = ParticleFilter(cfg, scans).run()
    check_sane(res, scans, cfg)
    # tiles are shared copy-on-write: over these 300 scans (a handful of resamplings; the proposal
    # with the motion prior keeps N_eff high, so lineages live long) at least a fifth of the tile
    # references are shared ones (570 tiles for 810 references when measured)
    refs = sum(int((res.maps.table[p] >= 0).sum()) for p in range(res.maps.P))
    assert res.stats["tiles_in_use"] <= 0.8 * refs
    assert math.isfinite(res.stats["update_ms_median"])
