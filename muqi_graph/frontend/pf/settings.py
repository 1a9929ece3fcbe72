"""Settings of the 2D Rao-Blackwellized particle filter SLAM (:class:`PFConfig`).

Units are SI, angles in rad. The update triggers (``linear_update`` / ``angular_update``) are
tighter than gmapping's 1.0 m / 0.5 rad so that more scans become filter updates while 30
particles stay within the real-time budget (figures: docs/exploration.md). A scan in between is
given the last update's reported pose (``trajectory_pose``, the particle's scan match) composed
with the odometry since, bridged to end at the next update's pose (``between_odometry``); or,
``match_between_updates``, matched once against the map of the then best particle, which costs
one particle's matching and is locally less precise (docs/decisions/pf-proposal.md).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class Graph2DConfig(BaseModel):
    """The 2D pose-graph back end of ``muqi slam2d --backend graph`` (:mod:`..graph2d`)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    keyframe_distance: float = Field(0.5, gt=0, description="a keyframe after this travel, m")
    keyframe_angle: float = Field(0.35, gt=0, description="... or this turn, rad")
    max_range: float = Field(30.0, gt=0, description="scan end points used up to this range, m")
    thin_cell: float = Field(0.1, gt=0, description="one point per square of this side, m")
    submap_keyframes: int = Field(
        5, ge=0, description="a reference field holds this many keyframes each side of its own"
    )
    query_keyframes: int = Field(
        2, ge=0, description="a query holds this many keyframes each side of its own"
    )
    submap_radius: float = Field(
        15.0, gt=0, description="reference and query points within this of their keyframe, m"
    )
    query_radius: float = Field(
        12.0, gt=0, description="query points within this of their keyframe (< submap_radius), m"
    )
    min_points: int = Field(30, ge=1, description="fewer points: no match tried")
    min_overlap: float = Field(
        0.5,
        gt=0,
        le=1,
        description="a pose scores only if this share of the query lands where the reference saw",
    )
    loop_min_path: float = Field(
        10.0, gt=0, description="a loop joins keyframes at least this far apart along the path, m"
    )
    loop_radius: float = Field(
        4.0, gt=0, description="... and at most this far apart by the current estimate, m"
    )
    candidate_stride: int = Field(1, ge=1, description="verify every k-th candidate")
    search_xy: float = Field(2.0, gt=0, description="half width of the match window, m")
    search_angle: float = Field(0.35, gt=0, description="half width of the match window, rad")
    coarse_step_xy: float = Field(0.1, gt=0, description="coarse grid of the window, m")
    coarse_step_angle: float = Field(0.0175, gt=0, description="coarse grid of the window, rad")
    field_cell: float = Field(0.05, gt=0, description="likelihood field cell, m")
    field_sigma: float = Field(0.15, gt=0, description="likelihood field std, m")
    min_score: float = Field(
        0.55, gt=0, le=1, description="a loop's mean field value at its best pose at least this"
    )
    max_spread: float = Field(
        0.15,
        gt=0,
        description="a loop's score peak is at most this wide in its narrowest direction, m",
    )
    free_spread: float = Field(
        0.4,
        gt=0,
        description="a direction of a loop's peak wider than this is left unconstrained, m",
    )
    spread_tau: float = Field(
        0.02, gt=0, description="the peak's shape: window weights exp((score - best) / this)"
    )
    odom_sigma_xy: float = Field(0.02, gt=0, description="keyframe-to-keyframe std, m")
    odom_sigma_xy_per_m: float = Field(0.05, ge=0, description="... plus this per m travelled")
    odom_sigma_angle: float = Field(0.005, gt=0, description="keyframe-to-keyframe std, rad")
    odom_sigma_angle_per_rad: float = Field(0.05, ge=0, description="... plus this per rad")
    loop_sigma_xy: float = Field(0.05, gt=0, description="added to a loop's std from its peak, m")
    loop_sigma_angle: float = Field(
        0.01, gt=0, description="added to a loop's std from its peak, rad"
    )
    robust_k: float = Field(1.0, gt=0, description="Cauchy kernel width on the loops, sigmas")
    rounds: int = Field(
        4,
        ge=1,
        description="search-and-optimise rounds at most; they stop after one that found no loop",
    )
    check_pairs: int = Field(
        40,
        ge=0,
        description="--backend pf: this many of the loop candidates that the filter's trajectory "
        "implies, evenly along the log, are verified and solved to check its map (0: no check)",
    )
    broken_correction_m: float = Field(
        1.0,
        gt=0,
        description="loops that would move the filter's trajectory this far (after a rigid fit) "
        "mean that its map is likely inconsistent there (the summary says so)",
    )
    # -- sub-cell refinement (point-to-line ICP, muqi_graph.frontend.scan_refine) ---------------
    refine: bool = Field(
        True,
        description="tie keyframes by ICP of their scans and match every scan against its "
        "keyframes after the graph (else: the filter's relative poses, interpolated scans)",
    )
    loop_icp_span: int = Field(
        1,
        ge=-1,
        description="a loop's pose refined by ICP of its later keyframe's scan onto the earlier "
        "keyframe and this many on each side of it (-1: the correlative match's pose)",
    )
    icp_span: int = Field(
        0, ge=0, description="each keyframe is tied by ICP to this many keyframes after it"
    )
    refine_keyframes: bool = Field(
        True,
        description="a local bundle of the keyframes (ICP to the next bundle_span, the raw "
        "odometry, a prior at the graph pose) before the other scans are matched",
    )
    bundle_span: int = Field(
        2,
        ge=1,
        description="in the local bundle, each keyframe is tied by ICP to this many after it",
    )
    bundle_prior_xy: float = Field(
        0.02, gt=0, description="the bundle holds each keyframe about its graph pose: std, m"
    )
    bundle_prior_angle: float = Field(0.005, gt=0, description="... and rad")
    bundle_odom_xy: float = Field(
        0.01, gt=0, description="raw odometry between consecutive keyframes: std, m, ..."
    )
    bundle_odom_xy_per_m: float = Field(0.02, ge=0, description="... plus this per m travelled")
    bundle_odom_angle: float = Field(0.005, gt=0, description="... and rad ...")
    bundle_odom_angle_per_rad: float = Field(0.02, ge=0, description="... plus this per rad turned")
    scan_prior_xy: float = Field(
        0.02, gt=0, description="a non-keyframe scan's ICP prior about its odometry guess: std, m"
    )
    scan_prior_angle: float = Field(0.01, gt=0, description="... and rad")
    scan_chain: bool = Field(
        True,
        description="after the scans' matches, every scan smoothed along the log: the raw odometry "
        "between consecutive scans (robust), each match's pose and information, the keyframes",
    )
    chain_odom_xy: float = Field(
        0.005, gt=0, description="the chain's odometry between consecutive scans: std, m, ..."
    )
    chain_odom_xy_per_m: float = Field(0.02, ge=0, description="... plus this per m travelled")
    chain_odom_angle: float = Field(0.005, gt=0, description="... and rad ...")
    chain_odom_angle_per_rad: float = Field(0.02, ge=0, description="... plus this per rad turned")
    chain_robust_k: float = Field(
        2.0, gt=0, description="Cauchy kernel width on the chain's odometry, sigmas"
    )
    chain_keyframe_xy: float = Field(
        0.005, gt=0, description="the chain holds each keyframe about its bundle pose: std, m"
    )
    chain_keyframe_angle: float = Field(0.002, gt=0, description="... and rad")
    chain_match_gain: float = Field(
        4.0,
        gt=0,
        description="the chain holds a matched scan with its ICP edge's information (inverse "
        "of icp_cov_scale x the Gauss-Newton covariance + the floors) times this",
    )
    chain_scan_span: int = Field(
        3,
        ge=0,
        description="the chain ties each scan by ICP to this many scans after it (robust; 0: none)",
    )
    chain_scan_gain: float = Field(
        2.0, gt=0, description="... with that ICP edge's information times this"
    )
    icp_max_range: float = Field(30.0, gt=0, description="ICP uses end points up to this, m")
    icp_min_inliers: float = Field(
        0.3, ge=0, le=1, description="an ICP match needs this share of its points on a line"
    )
    icp_max_shift: float = Field(
        0.3, gt=0, description="an ICP match moving the guess further than this is refused, m"
    )
    icp_cov_scale: float = Field(
        4.0, gt=0, description="an ICP edge's covariance: its Gauss-Newton one times this ..."
    )
    icp_floor_xy: float = Field(0.005, gt=0, description="... plus this std squared, m")
    icp_floor_angle: float = Field(0.001, gt=0, description="... and this one, rad")


class PFConfig(BaseModel):
    """Particle filter, motion model, update triggers, map, scan matcher and proposal settings."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    # -- filter -----------------------------------------------------------------------------
    particles: int = Field(
        60,
        ge=1,
        le=10000,
        description="number of particles (the online PF's: nav.pf_particles)",
    )
    seed: int = Field(0, description="random seed (same seed -> identical outputs)")
    resample_threshold: float = Field(
        0.5, gt=0, le=1, description="resample when N_eff < this * particles"
    )
    estimate: Literal["best_weight", "medoid"] = Field(
        "best_weight",
        description="the reported particle (pose and map): best_weight, the highest weight "
        "(gmapping); medoid, the one nearest the weighted mean (ParticleFilter.medoid)",
    )
    weight_gain: float = Field(
        0.05,
        gt=0,
        le=1,
        description="log-likelihoods are multiplied by this before weighting "
        "(beams are not independent; gmapping tempers the same way)",
    )

    # -- motion model (Thrun, Probabilistic Robotics, table 5.6, variance form) ------------------
    alpha1: float = Field(0.05, ge=0, description="rotation noise from rotation (rad^2/rad^2)")
    alpha2: float = Field(0.01, ge=0, description="rotation noise from translation (rad^2/m^2)")
    alpha3: float = Field(0.05, ge=0, description="translation noise from translation (m^2/m^2)")
    alpha4: float = Field(0.01, ge=0, description="translation noise from rotation (m^2/rad^2)")
    min_trans_std: float = Field(
        0.005, ge=0, description="floor of the translation noise std per update, m"
    )
    min_rot_std: float = Field(
        0.003, ge=0, description="floor of each rotation noise std per update, rad"
    )

    # -- update triggers -------------------------------------------------------------------
    linear_update: float = Field(
        0.3, ge=0, description="update when the robot moved this far since the last update, m"
    )
    angular_update: float = Field(0.15, ge=0, description="... or turned this much, rad")
    temporal_update: float = Field(-1.0, description="... or this much time passed, s (<= 0: off)")

    stationary_start_every: int = Field(
        0,
        ge=0,
        description="while the robot has not moved since the first scan, "
        "every this many scans go into the first map, shared by "
        "all particles (0: only the first scan)",
    )
    match_between_updates: bool = Field(
        False,
        description="scan-match the scans between updates against the best particle's map "
        "(else: the update's reported pose and the odometry since) for the trajectory "
        "(off: locally more precise; docs/decisions/pf-proposal.md)",
    )
    between_odometry: Literal["forward", "bridged"] = Field(
        "bridged",
        description="a scan between updates without a match: forward, the last update's "
        "reported pose and the odometry since; bridged, that corrected to end at the next "
        "update's reported pose, the correction spread over the scans by the odometry's "
        "rotation (heading) and path length (position) since the last update (offline: the "
        "next update is known; the tail after the last update stays forward)",
    )

    # -- map ---------------------------------------------------------------------------------
    cell: float = Field(0.05, gt=0, description="grid cell size, m")
    max_range_used: float = Field(
        30.0, gt=0, description="beams longer than this are not inserted, m"
    )
    free_beam_step: int = Field(
        2,
        ge=1,
        description="trace free space along every k-th point of an online virtual scan "
        "(endpoints: every point; a log's scans use free_beam_spacing_deg)",
    )
    free_beam_spacing_deg: float = Field(
        2.0,
        gt=0,
        description="a log's scans: trace free space along beams this far apart in bearing, deg "
        "(every k-th beam, k from the scan's angular resolution; endpoints: every beam)",
    )
    l_occ: float = Field(0.85, gt=0, description="log-odds added to a hit cell")
    l_free: float = Field(-0.4, lt=0, description="log-odds added to a traversed cell")
    l_min: float = Field(-4.0, description="log-odds clamp, low")
    l_max: float = Field(4.0, description="log-odds clamp, high")

    # -- scan matcher ------------------------------------------------------------------------
    match_beam_step: int = Field(
        3,
        ge=1,
        description="use every k-th point of an online virtual scan for matching and weights "
        "(a log's scans use match_beam_spacing_deg)",
    )
    match_beam_spacing_deg: float = Field(
        3.0,
        gt=0,
        description="a log's scans: match and weigh beams this far apart in bearing, deg (every "
        "k-th beam, k from the scan's angular resolution: a 0.5 deg lidar costs what a 1 deg "
        "one does)",
    )
    match_max_range: float = Field(
        20.0, gt=0, description="beams longer than this are not matched, m"
    )
    match_min_range: float = Field(0.05, ge=0, description="shorter beams are ignored, m")
    sigma: float = Field(
        0.05, gt=0, description="std of the endpoint-to-wall distance in the likelihood field, m"
    )
    window: int = Field(
        1, ge=0, le=4, description="cells searched around each endpoint (fine pass)"
    )
    coarse_window: int = Field(2, ge=0, le=6, description="cells searched in the coarse pass")
    coarse_skip_fraction: float = Field(
        0.8,
        ge=0,
        le=1,
        description="skip the coarse pass when this fraction of the beams is already "
        "near a wall at the odometry prediction",
    )
    step_linear: float = Field(0.05, gt=0, description="initial hill-climbing step, m")
    step_angular: float = Field(0.05, gt=0, description="initial hill-climbing step, rad")
    refinements: int = Field(
        4,
        ge=1,
        le=20,
        description="step halvings of the fine pass (it starts at half the steps; the coarse "
        "pass: 2, from twice the steps)",
    )
    match_fine_levels: int = Field(
        1,
        ge=0,
        le=20,
        description="the last this many step levels of the fine pass score every matching beam, "
        "earlier ones every 2nd (matcher.py); >= refinements: all levels all beams",
    )
    match_prior: bool = Field(
        True,
        description="the update's matcher maximizes likelihood times the motion model (the "
        "improved proposal's target): a direction the scan cannot fix stays at odometry",
    )
    min_match_fraction: float = Field(
        0.25,
        ge=0,
        le=1,
        description="a match is accepted when this fraction of the beams lie "
        "near a wall; otherwise the motion model is the proposal",
    )

    # -- improved proposal (Grisetti et al. 2007) ----------------------------------------------
    proposal_delta_linear: float = Field(
        0.02, gt=0, description="spacing of the sample points around the match, m"
    )
    proposal_delta_angular: float = Field(
        0.01, gt=0, description="spacing of the sample points around the match, rad"
    )
    proposal_covariance: Literal["grid", "laplace"] = Field(
        "laplace",
        description="the proposal's covariance: grid, the weighted spread of the 3 x 3 x 3 sample "
        "grid (truncated by its extent, one spacing each way); laplace, the inverse of the "
        "likelihood's curvature fitted on that grid plus the motion model's information "
        "(wider: copies of a particle keep room to differ; docs/decisions/pf-proposal.md)",
    )
    trajectory_pose: Literal["sample", "match"] = Field(
        "match",
        description="the reported pose of an update scan: sample, the particle's pose drawn from "
        "the proposal; match, its scan match (the proposal's mode; the motion sample where the "
        "match was refused): the trajectory without the proposal's sampling noise, the filter "
        "unchanged (docs/decisions/pf-proposal.md)",
    )
    proposal_min_std_linear: float = Field(0.002, ge=0, description="floor of the proposal std, m")
    proposal_min_std_angular: float = Field(
        0.001, ge=0, description="floor of the proposal std, rad"
    )

    # -- outputs -------------------------------------------------------------------------------
    smooth_scan_span: int = Field(
        1,
        ge=0,
        description="--backend pf: the filter's per-scan trajectory smoothed by the graph's "
        "chain (graph.chain_*: the odometry, each scan's ICP onto this many scans after it), "
        "each scan held about the filter's pose (0: the filter's poses as they are)",
    )
    smooth_hold_xy: float = Field(
        0.03, gt=0, description="... the hold about the filter's pose: std, m"
    )
    smooth_hold_angle: float = Field(0.02, gt=0, description="... and rad")
    smooth_relative_error_tol: float = Field(
        1e-3,
        gt=0,
        lt=1,
        description="... its solve stops when an iteration lowers the error by less than this "
        "fraction (docs/decisions/pf-proposal.md)",
    )
    map_margin: float = Field(
        1.0, ge=0, description="margin around the known area in the written map, m"
    )
    occupied_threshold: float = Field(0.65, gt=0, lt=1, description="map_server occupied_thresh")
    free_threshold: float = Field(0.196, gt=0, lt=1, description="map_server free_thresh")

    graph: Graph2DConfig = Field(
        default_factory=Graph2DConfig, description="the graph back end (slam2d --backend graph)"
    )
