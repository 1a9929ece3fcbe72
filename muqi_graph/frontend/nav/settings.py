"""Settings of the online navigation: potential field, planner, explorer, watchdog, virtual scan.

Units are SI, angles in rad unless the name ends in ``_deg``. Nested in the root configuration as
``MuqiConfig.nav``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class NavConfig(BaseModel):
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

    # -- speeds (thesis 3.3: 0.3 m/s in the open, 0.05 m/s near obstacles) --------------------------
    speed_open: float = Field(
        0.3, gt=0, description="speed limit when the nearest obstacle is beyond slow_far, m/s"
    )
    speed_near: float = Field(
        0.05, gt=0, description="speed limit when the nearest obstacle is within slow_near, m/s"
    )
    slow_far: float = Field(
        0.55,
        gt=0,
        description="obstacle distance from the robot centre above which the robot drives at speed_open, m",
    )
    slow_near: float = Field(
        0.30, gt=0, description="... and below which at speed_near (linear between), m"
    )

    # -- local minima (Koren & Borenstein 1991) ------------------------------------------------------
    stall_window_s: float = Field(
        4.0,
        gt=0,
        description="a local minimum: the distance to the waypoint shrank by less than stall_progress in this time, s",
    )
    stall_progress: float = Field(0.05, gt=0, description="m")
    min_gradient: float = Field(
        1e-3, gt=0, description="... or |grad U| below this far from the waypoint"
    )
    escape_lookahead: float = Field(
        0.5, gt=0, description="carrot distance along the A* escape path, m"
    )

    # -- grid planning -------------------------------------------------------------------------------
    plan_free_threshold: float = Field(
        0.5,
        gt=0,
        lt=1,
        description="a known map cell with occupancy probability below this is free for planning (the PF's map_server threshold 0.196 needs ~4 free passes)",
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
        description="largest distance between two waypoints of a route (line-of-sight shortcuts of the planned path), m",
    )
    waypoint_tolerance: float = Field(
        0.25, gt=0, description="a pass-through waypoint counts as reached within this, m"
    )
    goal_tolerance: float = Field(0.05, gt=0, description="the final return-to-start goal, m")

    # -- explorer ------------------------------------------------------------------------------------
    strategy: Literal["frontier", "random"] = Field(
        "frontier",
        description="frontier: best frontier by gain and distance; random: the thesis' random goals in known free space",
    )
    time_budget_s: float = Field(
        3000.0,
        gt=0,
        description="exploration ends and the robot returns home after this much mission time, s (it ends earlier when no reachable frontier is left: the basement in about 1-2 minutes, or when the mission's hard end (budget + return allowance) minus the estimated way home from the next goal is reached). 50 minutes: in the mine, with 1800 s one drift or dead end was still unexplored when the robot had to turn home (seeds 0 and 1), with 3000 s the PF map held every drift and dead end (seed 0, bench/explore_accuracy.py --worlds mine; the 1800 s runs were made with a stale numba cache, README). Before the online loop closure the PF lost its way in long missions and the default was 540 s (1800 s: 1 collision, stopped 13.9 m from home)",
    )
    return_allowance_s: float = Field(
        120.0,
        gt=0,
        description="mission time allowed after the budget to drive home; the mission ends at budget + this, s",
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

    # -- safety watchdog -----------------------------------------------------------------------------
    scan_timeout_s: float = Field(
        0.5, gt=0, description="stop when no scan arrived for this long, s"
    )
    footprint_margin: float = Field(
        0.04, ge=0, description="stop when an obstacle is within body radius + this, m"
    )

    # -- virtual horizontal scan for the PF (from the nodding lidar) ----------------------------------
    scan_mode: Literal["band", "thesis"] = Field(
        "band",
        description="band: beams of every tilted scan whose 3D endpoint lies in the height band; thesis: only scans taken with |tilt| < thesis_max_tilt_deg",
    )
    band_min: float = Field(0.10, description="lowest endpoint height above the floor used, m")
    band_max: float = Field(
        0.60,
        description="highest endpoint height above the floor used, m: what the robot can hit (robot.collision_max_height 0.45 m) with a margin, the free band's top (free_band_max). A thin slice about the laser (0.29 m) sees a wall whose profile changes with height (rough rock, leaning or arched walls) at nearly one position in every revolution; 1.90 (below door lintels, ceiling beams, trays) mixed heights: in the mine's first 150 s the PF RMSE was 29.4 cm with 1.90 and 7.2 cm with 0.60, occupied precision 0.31 and 0.85 (bench/explore_diagnose.py --world mine --seed 0 --budget 150 [--over '{\"nav\": {\"band_max\": 1.9}}'])",
    )
    free_band_max: float = Field(
        0.60,
        description="free space is traced only along beams whose endpoint is at most this high (a ray to a higher endpoint may pass over a low obstacle), m",
    )
    thesis_max_tilt_deg: float = Field(
        2.0, gt=0, description="scan_mode thesis: largest |tilt| of a beam, deg"
    )
    match_max_tilt_deg: float = Field(
        90.0,
        gt=0,
        le=90,
        description="band mode: revolutions whose median |tilt| exceeds this are not filter updates; the pose there is the last update composed with odometry. Default 90: every revolution may be one. A steeply tilted revolution keeps mostly the beams along the tilt axis (the side walls), so alone it cannot fix the position along the direction of travel; with the motion prior in the matcher (pf_match_prior) the match stays at the odometry there, and updates every linear_update keep the map current (with 30 deg, the nod left 1.5 m without an update and the next match slid 15 cm)",
    )
    pf_match_between_updates: bool = Field(
        False,
        description="online PF: match the scans between updates too (slam2d's default); off, the pose between updates is the last update composed with odometry (single matches of tilted virtual scans were less accurate than odometry over the short time between updates)",
    )
    pf_match_prior: bool = Field(
        True,
        description="online PF: the scan matcher maximizes likelihood times the odometry motion model (pf.match_prior), so a match along a direction the scan cannot fix (a drift's axis, a steeply tilted revolution that sees only the side walls) stays at the odometry prediction instead of sliding",
    )
    pf_odometry_alphas: tuple[float, float, float, float] | None = Field(
        (0.0001, 0.0001, 0.0001, 0.0001),
        description="online PF: the motion model's (alpha1, alpha2, alpha3, alpha4) (pf.alpha*: rot from rot rad^2/rad^2, rot from trans rad^2/m^2, trans from trans m^2/m^2, trans from rot m^2/rad^2), i.e. stds of 1 % of a rotation, 0.01 rad per m, 1 % of a distance and 1 cm per rad: of the order of the simulated Kobuki's wheel errors (turning in place its heading erred 0.4-0.7 % of the turn, driving straight up to 0.4 deg per 0.3 m update, typically 0.1 deg; bench/explore_diagnose.py) and of a calibrated Kobuki on a hard floor. Where the scans cannot fix the heading or the position along a drift (a nodding lidar's steep revolutions keep only the beams along its tilt axis, which hit the side walls beside the robot: the heading is seen only in the low-tilt part of each nod) the particles spread as the motion model says; with the former 5 % / 0.02 rad/m / 3 % / 2 cm/rad they spread several times wider than the odometry erred and the map was built by a particle 5-15 cm off (basement frontier, seeds 0-23, throwaway script around bench/explore_accuracy.run, with pf_estimate medoid: 14 of 24 runs met every bar, against 8 of 24 with the former model and best_weight). The pf section's defaults (22 % of a distance) are for the CARMEN logs. None: the pf section's",
    )
    pf_min_motion_std: tuple[float, float] | None = Field(
        (0.002, 0.001),
        description="online PF: floors of the motion model's translation (m) and rotation (rad) stds per filter update (pf.min_trans_std, pf.min_rot_std; their defaults 5 mm / 3 mrad are for the CARMEN logs): a floor adds its noise at every update whatever the motion, and the online PF updates every 0.3 m or 8.6 deg; None: the pf section's",
    )
    pf_estimate: Literal["best_weight", "medoid"] = Field(
        "medoid",
        description="online PF: the particle whose pose and map are reported and planned on (pf.estimate): medoid, the one nearest the particles' weighted mean; best_weight, the highest weight (gmapping). Where the scans cannot tell the particles apart their weights differ by noise and the highest is any particle of the spread (basement replays of 6 mission bags, tight motion model: PF RMSE 2.7 cm, max 5.8 cm mean / 8.0 cm worst with best_weight; the particle nearest the weighted mean 2.2 / 4.2 / 5.2 cm)",
    )
    pf_stationary_start_every: int = Field(
        5,
        ge=0,
        description="online PF: while the robot stands at the start (startup_s) every this many virtual scans go into the first map at the exact start pose (pf.stationary_start_every; 5 = merge_revolutions: each revolution about once): a first map from the whole first nod, not one revolution, anchors the heading of everything mapped later; 0: the first scan only",
    )
    merge_revolutions: int = Field(
        5,
        ge=1,
        le=20,
        description="the virtual scan given to the PF merges this many latest revolutions (moved into the newest one's base frame by odometry): one tilted revolution alone holds few beams that fix the position along the direction of travel",
    )
    watchdog_revolutions: int = Field(
        200,
        ge=1,
        le=1000,
        description="the watchdog also checks the band endpoints within watchdog_memory_radius of this many latest revolutions (20 s at 10 Hz, more than one nod cycle: 17.6 s at +-88 deg and 20 deg/s): a wall closer than 0.3 m ahead is in the height band only while the tilt is between about -38 and +52 deg, so for up to 5 s per cycle no revolution sees it; with 2 s of memory the stopped robot was let go and drove into it (mine 3000 s run; tests/test_explore.py::test_watchdog_keeps_a_wall_stopped_while_standing_at_it)",
    )
    watchdog_memory_radius: float = Field(0.5, gt=0, description="m")
    obstacle_revolutions: int = Field(
        20,
        ge=1,
        le=100,
        description="the potential field and the watchdog see the band endpoints of this many latest revolutions (2 s at 10 Hz: one nod step sees only part of the surroundings), in both scan modes",
    )
    hit_sigma_ref: float = Field(
        0.0075,
        ge=0,
        description="online PF map: a hit adds l_occ * min(1, hit_sigma_ref / sigma(r)), sigma(r) the lidar's range noise std at the beam's measured range (lidar.range_noise_*): far, noisy returns scatter over several cells behind and in front of a wall and would each mark one occupied (thick walls), near ones count fully; 0: every hit adds l_occ (smaller values, e.g. 0.005 or 0.0035, made walls thinner still but some basement runs lost the pose), m",
    )
    free_noise_margin: float = Field(
        0.0,
        ge=0,
        description="online PF map: free space is traced along a beam up to this many range-noise stds (lidar.range_noise_*) short of its endpoint, so a noisy return that overshoots a wall does not erase it; 0 (default): up to the endpoint's cell",
    )
    no_return_free_range: float = Field(
        0.0,
        ge=0,
        description="off by default: in the mine, 4 m let the robot explore faster (34.0 % against 28.0 % in the 540 s budget) but it collided twice and ended 9 m from home, against 0 collisions and home within 2 cm without (bench/explore_accuracy.py --worlds mine). Band mode: a beam without a return (+inf) is free along its ray up to this far, while the ray stays in the free height band (band_min .. free_band_max) and no farther than the returns of its neighbouring beams (virtual_scan.no_return_lengths); a long drift is otherwise known only where beams ended on its walls, a wedge a few metres long ahead of the robot. Below range_max: a lost return near grazing incidence must not trace far through a wall; 0: off, m",
    )
    min_horizontal_range: float = Field(
        0.25,
        ge=0,
        description="endpoints closer than this to the robot centre are dropped from the PF's scan (own body), m",
    )
    obstacle_min_range: float = Field(
        0.19,
        ge=0,
        description="... and from the obstacles the safety watchdog sees (the potential field's stop at min_horizontal_range as the PF's): just outside the body (robot.body_radius 0.177 m). The watchdog stops at body_radius + footprint_margin (0.217 m); with the PF's 0.25 m it saw a wall that close only in older revolutions' endpoints, and in a 3000 s mine run the robot drove into a side wall (2 collisions, bench/explore_accuracy.py --worlds mine --budget 3000), m",
    )

    # -- online loop closure (frontend/pf/loop_closure.py) ----------------------------------------
    loop_closure: bool = Field(
        True,
        description="online PF: detect loops on the best particle's path, optimise it as a pose graph and rebuild the map (the filter alone closes a loop only when a particle carries the right hypothesis)",
    )
    loop_min_travel: float = Field(
        20.0, gt=0, description="nodes at least this much path ago are loop candidates, m"
    )
    loop_check_every: float = Field(
        1.0,
        gt=0,
        description="look for a loop at most once per this much odometry (straight-line displacement since the last look), m",
    )
    loop_search_radius: float = Field(
        5.0,
        gt=0,
        description="an old node within this of the current pose triggers a search; the search window's half size, m. In the mine the pose was up to 4.5 m and 10 deg off where the robot re-entered a drift it had mapped 700 s before; with 3 m / 8 deg that return was not closed and the drift was mapped twice (seed 0, 1800 s: 64.3 % against 81.6 % with 5 m / 15 deg, throwaway runs of explore_accuracy.run with a stale numba cache, README)",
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
        description="a match is accepted when the query points' mean likelihood in the submap is at least this (likelihood sigma 5 cm)",
    )
    loop_max_ambiguity: float = Field(
        0.85,
        gt=0,
        le=1,
        description="... and no pose farther than loop_ambiguity_distance from it scores more than this fraction of it (coarse search): a straight drift matches itself shifted along its axis",
    )
    loop_ambiguity_distance: float = Field(1.0, gt=0, description="m")
    loop_min_correction: float = Field(
        0.05,
        ge=0,
        description="a match that moves the pose less than this and turns it less than loop_min_correction_deg is consistent: no edge, no rebuild, m",
    )
    loop_min_correction_deg: float = Field(0.3, ge=0, description="deg")

    # -- outputs -------------------------------------------------------------------------------------
    map_period_s: float = Field(1.0, gt=0, description="/map is published this often, s")
