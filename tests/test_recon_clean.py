"""Body-hit removal, surface fit, outlier and cluster filters."""

from __future__ import annotations

import numpy as np

from muqi_graph.backend.ingest import PoseStream
from muqi_graph.recon.clean import body_mask, cluster_mask, fit_surface, smallest_eigen
from muqi_graph.recon.fusion import fuse_points
from muqi_graph.recon.settings import ReconConfig


def _moving_poses() -> PoseStream:
    t = np.linspace(0, 10, 501)
    yaw = 0.3 * t
    xyz = np.stack([0.5 * t, 0.2 * np.sin(t), np.zeros_like(t)], axis=1)
    quat = np.stack([np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    return PoseStream(t, xyz, quat, "odom")


def test_body_hits_removed_exactly_inside_cylinder() -> None:
    rng = np.random.default_rng(0)
    poses = _moving_poses()
    n = 20000
    t = rng.uniform(0, 10, n)
    pb = np.stack(
        [rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.2, 0.4, n)], axis=1
    )
    cfg = ReconConfig(body_margin=0.0, body_bottom=-0.1)
    inside = (pb[:, 0] ** 2 + pb[:, 1] ** 2 <= 0.177**2) & (pb[:, 2] <= 0.12) & (pb[:, 2] >= -0.1)
    # keep clear of the boundary by 1e-9 m so interpolation round-off cannot flip a point
    r = np.hypot(pb[:, 0], pb[:, 1])
    clear = (
        (np.abs(r - 0.177) > 1e-6)
        & (np.abs(pb[:, 2] - 0.12) > 1e-6)
        & (np.abs(pb[:, 2] + 0.1) > 1e-6)
    )
    t, pb, inside = t[clear], pb[clear], inside[clear]
    # to odom at each point's own time (same interpolation as the trajectory)
    from muqi_graph.backend.beams import interpolate_poses

    R, p = interpolate_poses(poses, t)
    pw = np.einsum("pij,pj->pi", R, pb) + p
    mask = body_mask(pw, t, poses, cfg)
    assert inside.sum() > 1000
    assert np.array_equal(mask, inside)
    assert not body_mask(pw, t, poses, ReconConfig(body_filter=False)).any()


def test_smallest_eigen_matches_numpy() -> None:
    rng = np.random.default_rng(2)
    A = rng.normal(size=(500, 3, 3))
    C = A @ A.transpose(0, 2, 1)
    C[:5] = np.diag([1e-7, 1e-3, 2e-3])
    lam, vec = smallest_eigen(C)
    e, v = np.linalg.eigh(C)
    assert np.allclose(lam, e[:, 0], atol=1e-10)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", vec, v[:, :, 0])), 1.0, atol=1e-8)


def test_surface_fit_averages_range_noise_on_a_plane() -> None:
    rng = np.random.default_rng(3)
    n = 200000
    xy = rng.uniform(0, 2, size=(n, 2))
    sensor = np.array([1.0, 1.0, 2.0])
    p = np.column_stack([xy, np.zeros(n)])
    d = p - sensor
    rng_ = np.linalg.norm(d, axis=1)
    sigma = 0.01 * rng_
    noisy = sensor + d * ((rng_ + rng.normal(size=n) * sigma) / rng_)[:, None]
    cfg = ReconConfig()
    g = fuse_points(noisy, np.tile(sensor, (n, 1)), 1 / sigma**2, np.zeros(3), cfg.voxel_size)
    raw = np.sqrt(np.mean(g.means[:, 2] ** 2))
    fit = fit_surface(g, cfg)
    inner = np.all((fit.points[:, :2] > 0.2) & (fit.points[:, :2] < 1.8), axis=1)
    after = np.sqrt(np.mean(fit.points[inner, 2] ** 2))
    assert raw > 0.01
    assert after < 0.003
    assert fit.projected[inner].mean() > 0.95
    assert np.all(fit.normals[inner, 2] > 0.99)  # toward the sensor above


def test_small_isolated_clusters_removed() -> None:
    rng = np.random.default_rng(4)
    big = rng.uniform(0, 1, size=(5000, 3)) * [1, 1, 0.01]
    small = rng.uniform(0, 0.02, size=(20, 3)) + [3, 3, 3]
    keep = cluster_mask(np.vstack([big, small]), ReconConfig(cluster_min_points=100))
    assert keep[:5000].all() and not keep[5000:].any()
