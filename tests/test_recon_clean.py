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


def _noisy_plane(p: np.ndarray, sensor: np.ndarray, rng: np.random.Generator, cfg: ReconConfig):
    """Points ``p`` (N, 3) of a true surface seen from ``sensor`` (3,) with a range noise of 1 % of
    the range, fused into ``cfg``'s voxels with inverse-variance weights."""
    d = p - sensor
    r = np.linalg.norm(d, axis=1)
    sigma = 0.01 * r
    noisy = sensor + d * ((r + rng.normal(size=len(p)) * sigma) / r)[:, None]
    return fuse_points(
        noisy, np.tile(sensor, (len(p), 1)), 1 / sigma**2, np.zeros(3), cfg.voxel_size
    )


def test_surface_fit_averages_range_noise_on_a_plane() -> None:
    rng = np.random.default_rng(3)
    n = 200000
    xy = rng.uniform(0, 2, size=(n, 2))
    cfg = ReconConfig()
    g = _noisy_plane(np.column_stack([xy, np.zeros(n)]), np.array([1.0, 1.0, 2.0]), rng, cfg)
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


def test_beams_in_base_are_the_placed_beams_brought_back() -> None:
    from muqi_graph.backend.beams import place_beams
    from muqi_graph.backend.ingest import ScanArrays
    from muqi_graph.recon.clean import beams_in_base, points_in_base

    rng = np.random.default_rng(3)
    k, n = 40, 120
    scans = ScanArrays(
        t=np.arange(k) * 0.1,
        ranges=rng.uniform(0.1, 5.0, (k, n)).astype(np.float32),
        angle_min=-np.pi,
        angle_increment=2 * np.pi / n,
        time_increment=0.1 / n,
        range_min=0.15,
        range_max=6.0,
        frame_id="laser",
    )
    scans.ranges[3, 5] = np.nan  # invalid beams are skipped by both
    poses = _moving_poses()
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]
    T[:3, 3] = [0.1, 0.0, 0.25]
    tilt_t = np.linspace(0.0, 4.0, 300)
    tilt = 0.6 * np.sin(tilt_t)
    for tt, tl in ((tilt_t, tilt), (None, None)):
        b = place_beams(scans, poses, tt, tl, T, 0.05, np.arange(5, 30))
        got = beams_in_base(scans, tt, tl, T, 0.05, b)
        assert got.shape == b.points.shape and len(got) > 2000
        assert np.allclose(got, points_in_base(b.points, b.t, poses), atol=1e-12)


def test_body_reach_bounds_every_body_point() -> None:
    from muqi_graph.recon.clean import body_mask_base, body_reach

    cfg = ReconConfig(extra_body_boxes=[(-0.5, -0.1, 0.0, -0.2, 0.1, 0.4)])
    rng = np.random.default_rng(4)
    pb = rng.uniform(-0.7, 0.7, (200000, 3))
    inside = body_mask_base(pb, cfg)
    assert inside.sum() > 1000
    d = np.linalg.norm(pb[inside], axis=1)
    assert d.max() <= body_reach(cfg)
    # and the bound is tight to a few centimetres (the box's far corner)
    assert body_reach(cfg) - d.max() < 0.05
    assert np.isclose(body_reach(ReconConfig()), np.hypot(0.187, 0.13))


def test_far_noisy_beams_are_fitted_over_a_wider_neighbourhood() -> None:
    # a wall 4.3 m from the sensor (range noise 4.3 cm), 1000 beams per square metre: the
    # smallest neighbourhood's plane is known to a centimetre or worse
    rng = np.random.default_rng(5)
    n = 4000
    yz = rng.uniform(0, 2, size=(n, 2))
    cfg = ReconConfig()
    g = _noisy_plane(np.column_stack([np.zeros(n), yz]), np.array([-4.3, 1.0, 1.0]), rng, cfg)

    def rms(update: dict) -> tuple[float, float]:
        fit = fit_surface(g, cfg.model_copy(update=update))
        inner = np.all((fit.points[:, 1:] > 0.3) & (fit.points[:, 1:] < 1.7), axis=1)
        return float(np.sqrt(np.mean(fit.points[inner, 0] ** 2))), float(fit.projected.mean())

    wide, wide_projected = rms({})
    # measured 0.51 cm; the former rule (a wider fit only where the narrow one was refused, the
    # residual test without the noise's own scatter) 1.46 cm; the raw voxels 4.3 cm
    former, former_projected = rms({"smooth_noise_allowance": 0.0, "smooth_target_std": 10.0})
    strict, _ = rms({"smooth_noise_allowance": 0.0})
    assert wide < 0.008 and wide < 0.5 * former
    # the residual test alone, under 4 cm of noise, refuses planes for the noise's own scatter
    assert wide < strict and wide_projected > former_projected
