"""The particle filter's choices that keep the online pose: the best particle after resampling,
the first map from every scan taken before the robot moves, the motion prior in the matcher."""

from __future__ import annotations

import numpy as np
import pytest

from muqi_graph.frontend.pf.filter import ParticleFilter
from muqi_graph.frontend.pf.settings import PFConfig
from muqi_graph.frontend.pf.synthetic import make_run
from muqi_graph.io.carmen import LaserScans


@pytest.fixture(scope="module")
def synth():
    return make_run(seed=1)


def with_stationary_start(scans: LaserScans, k: int, n: int, rng) -> LaserScans:
    """The first scan repeated k times (same odometry, fresh range noise, later times), then n more."""
    idx = np.concatenate([np.zeros(k, int), np.arange(1, n + 1)])
    out = {f: getattr(scans, f)[idx].copy() for f in scans.__dataclass_fields__ if f != "kind"}
    out["kind"] = [scans.kind[i] for i in idx]
    out["t"] = scans.t[0] + 0.2 * np.arange(len(idx))
    out["logger_t"] = out["t"].copy()
    out["ranges"][1:k] += rng.normal(0, 0.01, out["ranges"][1:k].shape).astype(np.float32)
    return LaserScans(**out)


def test_best_particle_after_resampling_is_the_lineage_with_the_highest_summed_weight(synth):
    pf = ParticleFilter(PFConfig(particles=4), synth.scans)
    pf.logw = np.array([-1.0, 0.0, -0.5, -3.0])
    pf.logw_total = np.array([0.0, -9.0, -1.0, 0.0])
    assert pf.best() == 1  # distinct weights: the highest weight
    pf.logw = np.zeros(4)  # all equal (after resampling): the best path
    pf.logw_total = np.array([-2.0, -0.5, 0.0, -7.0])
    assert pf.best() == 2


def test_medoid_is_the_particle_at_the_centre_of_the_weighted_spread(synth):
    pf = ParticleFilter(PFConfig(particles=5, estimate="medoid"), synth.scans)
    # a spread along x (a drift's axis) with the highest weight at its edge; y and yaw vary less
    # and each direction counts by the set's spread along it (Mahalanobis)
    pf.poses = np.array(
        [[0.10, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.05, 0.0, 0.0], [-0.10, 0.0, 0.0]]
    )
    pf.poses[:, 1] = [0.002, -0.002, 0.0, 0.001, -0.001]
    pf.poses[:, 2] = [0.001, -0.001, 0.0, -0.001, 0.001]
    pf.logw = np.log(np.array([0.3, 0.2, 0.2, 0.15, 0.15]))
    pf.logw_total = np.zeros(5)
    assert pf.best_weight() == 0
    assert pf.best() == pf.medoid() == 2
    # headings are compared on the circle: a spread across +-pi is one spread about pi
    pf.poses[:, 0] = [0.0, 0.0, 0.0, 0.0, 0.0]
    pf.poses[:, 1] = [0.0, 0.0, 0.0, 0.0, 0.0]
    pf.poses[:, 2] = [np.pi - 0.02, np.pi - 0.01, -np.pi + 0.001, -np.pi + 0.01, -np.pi + 0.02]
    pf.logw = np.zeros(5)
    assert pf.medoid() == 2
    # every particle at one pose (the start): the highest weight, as best_weight picks
    pf.poses[:] = 0.0
    pf.logw_total = np.array([-1.0, -2.0, 0.0, -3.0, -4.0])
    assert pf.medoid() == pf.best_weight() == 2


def test_scans_before_the_first_motion_build_the_first_map(synth):
    rng = np.random.default_rng(0)
    scans = with_stationary_start(synth.scans, 10, 30, rng)
    runs = {}
    for every in (0, 3):
        pf = ParticleFilter(PFConfig(particles=3, seed=0, stationary_start_every=every), scans)
        for i in range(10):
            assert pf.step(i) is (i == 0)  # standing still: no filter update, the pose stays
        assert np.all(pf.poses == scans.odom_pose[0])
        lo, _, _, _ = pf.maps.dense(0)
        runs[every] = (lo, pf)
        for p in range(1, 3):  # the first map is shared by every particle
            np.testing.assert_array_equal(pf.maps.dense(p)[0], lo)
    lo0, lo3 = runs[0][0], runs[3][0]
    # scans 3, 6, 9 went into the map too: the walls are more certain, no cell less
    assert (lo3 > 0).sum() >= (lo0 > 0).sum()
    assert lo3.max() > lo0.max()
    # once it moves the filter updates as before
    pf = runs[3][1]
    assert any(pf.step(i) for i in range(10, 20))


def _local_error(poses: np.ndarray, truth: np.ndarray, k: int = 10) -> float:
    """Mean translational error (m) of the relative motion over k scans."""
    from muqi_graph.geometry import relative_planar

    d = [
        relative_planar(poses[i], poses[i + k]) - relative_planar(truth[i], truth[i + k])
        for i in range(len(poses) - k)
    ]
    return float(np.mean(np.hypot(*np.array(d)[:, :2].T)))


def test_trajectory_at_the_match_reports_the_matches_and_leaves_the_filter_alone(synth):
    runs = {}
    for tp in ("sample", "match"):
        pf = ParticleFilter(PFConfig(particles=4, seed=2, trajectory_pose=tp), synth.scans)
        runs[tp] = (pf, pf.run())
    (pf_s, res_s), (pf_m, res_m) = runs["sample"], runs["match"]
    # the filter itself is the same: same particles, same sampled path of the best one
    np.testing.assert_array_equal(pf_s.poses, pf_m.poses)
    assert res_s.best == res_m.best
    upd, sampled = pf_m.path_of(res_m.best)
    _, matched = pf_m.path_of(res_m.best, reported=True)
    np.testing.assert_allclose(res_s.poses[upd], sampled, atol=1e-9)
    np.testing.assert_allclose(res_m.poses[upd[1:]], matched[1:], atol=1e-9)
    # the matches are not the samples (the proposal's draws), but near them (its spread)
    gap = np.hypot(*(matched[1:] - sampled[1:])[:, :2].T)
    assert gap.max() > 1e-4 and np.median(gap) < 0.03


def test_the_trajectory_at_the_matches_is_locally_more_precise_than_at_the_samples(synth):
    pf = ParticleFilter(PFConfig(particles=8, seed=3, match_between_updates=False), synth.scans)
    pf.run()
    errs = {}
    for pose in ("sample", "match"):
        pf.cfg.trajectory_pose = pose
        errs[pose] = _local_error(pf.result().poses, synth.truth)
    # the proposal's draws add their noise to every sampled pose; the matches do not carry it
    assert errs["match"] < 0.95 * errs["sample"], errs


def test_bridged_odometry_ends_at_the_next_update_and_follows_the_truth_better():
    # odometry whose heading drifts 0.02 rad per scan (as a real robot's does in a fast turn):
    # composed forward from an update it drifts until the next one, then jumps to it
    run = make_run(seed=1, odom_heading_drift=0.02)
    cfg = PFConfig(
        particles=8,
        seed=3,
        match_between_updates=False,
        trajectory_pose="match",
        linear_update=0.6,
        angular_update=0.3,
    )
    pf = ParticleFilter(cfg, run.scans)
    pf.run()
    res = {}
    for mode in ("forward", "bridged"):
        pf.cfg.between_odometry = mode
        res[mode] = pf.result()
    upd, reported = pf.path_of(res["bridged"].best, reported=True)
    assert len(upd) > 5 and np.mean(np.diff(upd) > 2) > 0.5  # scans between the updates
    for r in res.values():  # both end exactly on the reported update poses
        np.testing.assert_allclose(r.poses[upd], reported, atol=1e-9)

    def jump_at_updates(poses):
        """Largest gap (m) at an update between its pose and the scan before composed with the
        odometry step."""
        from muqi_graph.geometry import compose_planar, relative_planar

        o = run.scans.odom_pose
        return max(
            float(
                np.hypot(
                    *(compose_planar(poses[j - 1], relative_planar(o[j - 1], o[j])) - poses[j])[:2]
                )
            )
            for j in upd[1:]
        )

    # measured: 0.020 m against 0.047 m (what is left is the last step's share of the gap)
    assert jump_at_updates(res["bridged"].poses) < 0.6 * jump_at_updates(res["forward"].poses)
    err = {m: _local_error(r.poses, run.truth, k=3) for m, r in res.items()}  # 0.010 vs 0.023 m
    assert err["bridged"] < 0.9 * err["forward"], err
