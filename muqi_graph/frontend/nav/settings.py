"""Settings of the online navigation: potential field, planner, explorer, watchdog, virtual scan.

Units are SI, angles in rad unless the name ends in ``_deg``. Nested in the root configuration as
``MuqiConfig.nav``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class NavConfig(BaseModel):
    """Online navigation: potential field, planner, explorer, watchdog, virtual scan, loops."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    # -- potential field (thesis 2.3.1, eqs. 2.3-2.7) ---------------------------------------------
    zeta: float = Field(1.0, gt=0, description="attractive gain: U_att = 1/2 zeta d^2")
    eta: float = Field(0.05, gt=0, description="repulsive gain: U_rep = 1/2 eta (1/D - 1/Q*)^2")
    q_star: float = Field(0.45, gt=0, description="Q*: obstacles farther than this do not repel, m")
    step: float = Field(
        0.3, gt=0, description="length of one field step = distance of the intermediate goal, m"
    )
    obstacle_radius: float = Field(
        3.0, gt=0, description="scan and map obstacles within this of the robot are used, m"
    )

    # -- speeds (thesis 3.3: 0.3 m/s in the open, 0.05 m/s near obstacles) -------------------------
    speed_open: float = Field(
        0.3, gt=0, description="speed limit when the nearest obstacle is beyond slow_far, m/s"
    )
    speed_near: float = Field(
        0.05, gt=0, description="speed limit when the nearest obstacle is within slow_near, m/s"
    )
    slow_far: float = Field(
        0.55,
        gt=0,
        description=(
            "obstacle distance from the robot centre above which the robot drives at speed_open, m"
        ),
    )
    slow_near: float = Field(
        0.30, gt=0, description="... and below which at speed_near (linear between), m"
    )

    # -- local minima (Koren & Borenstein 1991) ----------------------------------------------------
    stall_window_s: float = Field(
        4.0,
        gt=0,
        description=(
            "a local minimum: the distance to the waypoint shrank by less than stall_progress in "
            "this time, s"
        ),
    )
    stall_progress: float = Field(0.05, gt=0, description="m")
    min_gradient: float = Field(
        1e-3, gt=0, description="... or |grad U| below this far from the waypoint"
    )
    escape_lookahead: float = Field(
        0.5, gt=0, description="carrot distance along the A* escape path, m"
    )

    # -- grid planning -----------------------------------------------------------------------------
    plan_free_threshold: float = Field(
        0.5,
        gt=0,
        lt=1,
        description=(
            "a known map cell with occupancy probability below this is free for planning (the PF's "
            "map_server threshold 0.196 needs ~4 free passes)"
        ),
    )
    inflation: float = Field(
        0.25,
        gt=0,
        description="obstacles are grown by this for planning (robot radius + margin), m",
    )
    plan_cell: float = Field(
        0.10, gt=0, description="cell of the planning grid (the PF map downsampled), m"
    )
    waypoint_spacing: float = Field(
        3.2,
        gt=0,
        description=(
            "largest distance between two waypoints of a route (line-of-sight shortcuts of the "
            "planned path), m"
        ),
    )
    waypoint_tolerance: float = Field(
        0.25, gt=0, description="a pass-through waypoint counts as reached within this, m"
    )
    goal_tolerance: float = Field(0.05, gt=0, description="the final return-to-start goal, m")

    # -- explorer ----------------------------------------------------------------------------------
    strategy: Literal["frontier", "random"] = Field(
        "frontier",
        description=(
            "frontier: best frontier by gain and distance; random: the thesis' random goals in "
            "known free space"
        ),
    )
    time_budget_s: float = Field(
        3000.0,
        gt=0,
        description=(
            "exploration ends and the robot returns home after this much mission time (earlier when"
            " no reachable frontier is left), s"
        ),
    )
    return_allowance_s: float = Field(
        120.0,
        gt=0,
        description=(
            "mission time allowed after the budget to drive home; the mission ends at budget + "
            "this, s"
        ),
    )
    replan_period_s: float = Field(
        2.0, gt=0, description="re-select the goal at most this often, s"
    )
    min_frontier_cells: int = Field(
        4, ge=1, description="smaller frontier clusters (planning cells) are ignored"
    )
    gain_radius: float = Field(
        2.0,
        gt=0,
        description="expected information: unknown area within this of the frontier goal, m",
    )
    distance_weight: float = Field(
        1.0, ge=0, description="score = gain (m^2) - distance_weight * path length (m)"
    )
    random_min_distance: float = Field(
        1.0, ge=0, description="random goals at least this far from the robot, m"
    )
    startup_s: float = Field(
        2.0, ge=0, description="stand still this long at the start to build a first map, s"
    )

    # -- safety watchdog ---------------------------------------------------------------------------
    scan_timeout_s: float = Field(
        0.5, gt=0, description="stop when no scan arrived for this long, s"
    )
    footprint_margin: float = Field(
        0.04, ge=0, description="stop when an obstacle is within body radius + this, m"
    )

    # -- virtual horizontal scan for the PF (from the nodding lidar) -------------------------------
    scan_mode: Literal["band", "thesis"] = Field(
        "band",
        description=(
            "band: beams of every tilted scan whose 3D endpoint lies in the height band; thesis: "
            "only scans taken with |tilt| < thesis_max_tilt_deg"
        ),
    )
    band_min: float = Field(0.10, description="lowest endpoint height above the floor used, m")
    band_max: float = Field(
        0.60,
        description=(
            "highest endpoint height above the floor used, m: what the robot can hit "
            "(robot.collision_max_height 0.45 m) with a margin"
        ),
    )
    free_band_max: float = Field(
        0.60,
        description=(
            "free space is traced only along beams whose endpoint is at most this high (a ray to a "
            "higher endpoint may pass over a low obstacle), m"
        ),
    )
    thesis_max_tilt_deg: float = Field(
        2.0, gt=0, description="scan_mode thesis: largest |tilt| of a beam, deg"
    )
    match_max_tilt_deg: float = Field(
        90.0,
        gt=0,
        le=90,
        description=(
            "band mode: revolutions whose median |tilt| exceeds this are not filter updates (the "
            "pose there comes from odometry); 90: every revolution may be one"
        ),
    )
    pf_match_between_updates: bool = Field(
        False,
        description=(
            "online PF: match the scans between updates too; off (as slam2d, which bridges the "
            "odometry onto the next update afterwards): the pose between updates is the last "
            "update composed with odometry"
        ),
    )
    pf_match_prior: bool = Field(
        True,
        description=(
            "online PF: the matcher maximizes likelihood times the odometry motion model "
            "(pf.match_prior); directions the scan cannot fix stay at odometry"
        ),
    )
    pf_odometry_alphas: tuple[float, float, float, float] | None = Field(
        (0.0001, 0.0001, 0.0001, 0.0001),
        description=(
            "online PF: the motion model's (alpha1, alpha2, alpha3, alpha4) (pf.alpha*), of the "
            "order of a Kobuki's wheel errors; None: the pf section's"
        ),
    )
    pf_min_motion_std: tuple[float, float] | None = Field(
        (0.002, 0.001),
        description=(
            "online PF: floors of the motion model's translation (m) and rotation (rad) stds per "
            "update (pf.min_trans_std, pf.min_rot_std); None: the pf section's"
        ),
    )
    pf_particles: int = Field(
        30,
        ge=1,
        le=10000,
        description=(
            "online PF: number of particles (pf.particles, 60 offline): 30 keep an update within "
            "the control loop's budget (docs/exploration.md)"
        ),
    )
    pf_proposal_covariance: Literal["grid", "laplace"] = Field(
        "grid",
        description=(
            "online PF: the proposal's covariance (pf.proposal_covariance, laplace offline; "
            "docs/decisions/pf-proposal.md): grid, as every exploration figure was measured"
        ),
    )
    pf_estimate: Literal["best_weight", "medoid"] = Field(
        "medoid",
        description=(
            "online PF: the particle reported and planned on (pf.estimate): medoid, the one nearest"
            " the weighted mean; best_weight, the highest weight (gmapping)"
        ),
    )
    pf_stationary_start_every: int = Field(
        5,
        ge=0,
        description=(
            "online PF: standing at the start, every this many virtual scans go into the first map "
            "at the start pose (pf.stationary_start_every); 0: the first only"
        ),
    )
    merge_revolutions: int = Field(
        5,
        ge=1,
        le=20,
        description=(
            "the virtual scan given to the PF merges this many latest revolutions (moved into the "
            "newest one's base frame by odometry)"
        ),
    )
    watchdog_revolutions: int = Field(
        200,
        ge=1,
        le=1000,
        description=(
            "the watchdog also checks the band endpoints within watchdog_memory_radius of this many"
            " latest revolutions (200: 20 s at 10 Hz, over one nod cycle)"
        ),
    )
    watchdog_memory_radius: float = Field(0.5, gt=0, description="m")
    obstacle_revolutions: int = Field(
        20,
        ge=1,
        le=100,
        description=(
            "the potential field and the watchdog see the band endpoints of this many latest "
            "revolutions (20: 2 s at 10 Hz), in both scan modes"
        ),
    )
    hit_sigma_ref: float = Field(
        0.0075,
        ge=0,
        description=(
            "online PF map: a hit adds l_occ * min(1, hit_sigma_ref / sigma(r)), sigma(r) the "
            "lidar's range noise std at the measured range; 0: l_occ, m"
        ),
    )
    free_noise_margin: float = Field(
        0.0,
        ge=0,
        description=(
            "online PF map: free space is traced along a beam up to this many range-noise stds "
            "short of its endpoint; 0 (default): up to the endpoint's cell"
        ),
    )
    no_return_free_range: float = Field(
        0.0,
        ge=0,
        description=(
            "band mode: a beam without a return is free along its ray up to this far (in the free "
            "band, within its neighbours' returns); 0: off (default), m"
        ),
    )
    min_horizontal_range: float = Field(
        0.25,
        ge=0,
        description=(
            "endpoints closer than this to the robot centre are dropped from the PF's scan (own "
            "body), m"
        ),
    )
    obstacle_min_range: float = Field(
        0.19,
        ge=0,
        description=(
            "... and from the obstacles the safety watchdog sees: just outside the body "
            "(robot.body_radius 0.177 m), m"
        ),
    )

    # -- traversability from the nodding lidar's 3D points (frontend/nav/traversability.py) -------
    traversability: bool = Field(
        True,
        description=(
            "keep a floor-height grid from every revolution's 3D points: steps, slopes, rough "
            "ground and drop-offs become obstacles; its known floor is free space for planning"
        ),
    )
    trav_cell: float = Field(0.10, gt=0, description="cell of the traversability grid, m")
    trav_max_step: float = Field(
        0.012, gt=0, description="highest step the base climbs (Kobuki data sheet: 12 mm), m"
    )
    trav_max_slope_deg: float = Field(
        15.0, gt=0, lt=90, description="steepest slope the base drives, deg"
    )
    trav_max_roughness: float = Field(
        0.015, gt=0, description="largest std of a cell's point heights on drivable ground, m"
    )
    trav_min_points: int = Field(3, ge=1, description="points a traversability cell needs")
    trav_max_range: float = Field(
        4.0, gt=0, description="points farther than this horizontally are not binned, m"
    )
    trav_drop_range: float = Field(
        3.0,
        gt=0,
        description="rays going below the floor are drop-off evidence within this distance, m",
    )
    trav_wall_margin: float = Field(
        0.15,
        ge=0,
        description=(
            "traversability obstacles this close to an occupied map cell are left to the "
            "occupancy map (a wall's foot would thicken it), m"
        ),
    )
    trav_floor_deadband: float = Field(
        0.02,
        ge=0,
        description=(
            "the height band follows the floor near the robot where it lies more than this off "
            "the base's plane, m"
        ),
    )

    terrain_guard: bool = Field(
        True,
        description=(
            "on uneven ground, stop forward motion while the floor just ahead is unseen "
            "(frontend/nav/terrain_guard.py); needs traversability"
        ),
    )
    terrain_guard_ahead: float = Field(
        0.3, gt=0, description="length of the corridor ahead that must be seen floor, m"
    )
    terrain_guard_radius: float = Field(
        2.0, gt=0, description="the known floor within this decides whether ground is uneven, m"
    )
    terrain_guard_slope_deg: float = Field(
        2.0, gt=0, description="... that floor is level where its plane slopes less, deg"
    )
    terrain_guard_inliers: float = Field(
        0.8,
        gt=0,
        le=1,
        description="... and where at least this share of its cells lie within 2 cm of the plane",
    )

    # -- online loop closure (frontend/pf/loop_closure.py) ----------------------------------------
    loop_closure: bool = Field(
        True,
        description=(
            "online PF: detect loops on the best particle's path, optimise it as a pose graph and "
            "rebuild the map"
        ),
    )
    loop_min_travel: float = Field(
        20.0, gt=0, description="nodes at least this much path ago are loop candidates, m"
    )
    loop_check_every: float = Field(
        1.0,
        gt=0,
        description=(
            "look for a loop at most once per this much odometry (straight-line displacement since "
            "the last look), m"
        ),
    )
    loop_search_radius: float = Field(
        5.0,
        gt=0,
        description=(
            "an old node within this of the current pose triggers a search; the search window's "
            "half size, m"
        ),
    )
    loop_search_angle_deg: float = Field(
        15.0, gt=0, le=45, description="half width of the searched heading window, deg"
    )
    loop_submap_radius: float = Field(
        12.0, gt=0, description="old nodes within this of the current pose make the submap, m"
    )
    loop_query_travel: float = Field(
        5.0, gt=0, description="the query: hits of the nodes of the last this much path, m"
    )
    loop_match_range: float = Field(
        8.0, gt=0, description="query points farther than this from the robot are not matched, m"
    )
    loop_min_score: float = Field(
        0.45,
        gt=0,
        lt=1,
        description=(
            "a match is accepted when the query points' mean likelihood in the submap is at least "
            "this (likelihood sigma 5 cm)"
        ),
    )
    loop_max_ambiguity: float = Field(
        0.85,
        gt=0,
        le=1,
        description=(
            "... and no pose farther than loop_ambiguity_distance from it scores more than this "
            "fraction of it (coarse search): a drift matches itself shifted"
        ),
    )
    loop_ambiguity_distance: float = Field(1.0, gt=0, description="m")
    loop_min_correction: float = Field(
        0.05,
        ge=0,
        description=(
            "a match that moves the pose less than this and turns it less than "
            "loop_min_correction_deg is consistent: no edge, no rebuild, m"
        ),
    )
    loop_min_correction_deg: float = Field(0.3, ge=0, description="deg")

    # -- outputs -----------------------------------------------------------------------------------
    map_period_s: float = Field(1.0, gt=0, description="/map is published this often, s")
