"""The explorer: frontier (or the thesis' random) goals on the PF map, driven by the navigator.

It drives home at the end.

The closed loop, one control period at a time, against any
:class:`~muqi_graph.hardware.interface.RobotInterface` (simulated or real)::

    readings -> OnlineSlam (PF SLAM) -> explorer (goal, A*/visibility waypoints)
             -> navigator (potential field step -> polar controller) -> watchdog -> robot

States: ``startup`` (stand still ``startup_s`` for a first map) -> ``explore`` (goal after goal)
-> ``return`` (no reachable frontier left, or the time budget is spent: drive to the start pose
(0, 0, 0) of the map frame) -> ``done`` (stopped there).

The return also starts early when the mission's hard end (``max_duration_s``) minus the estimated
way home is reached: ``RETURN_TIME_FACTOR`` times the geodesic cost home from where the current
goal was chosen, at ``speed_open``, so a long mine level still ends at home.

Goal choice every time the navigator finishes, gives up, or (frontier strategy) the goal stopped
being a frontier: ``frontier``: the best-scored reachable frontier cell (:mod:`.frontier`);
``random``: a random reachable known-free cell (thesis 3.3). The route to the goal is the geodesic
(Dijkstra) path reduced to line-of-sight waypoints (the visibility idea of thesis 2.3.2); the
potential field drives between them. Goals that ended blocked, or were reached while their
frontier persisted, are excluded within ``0.5 m`` afterwards.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from muqi_graph.config import MuqiConfig
from muqi_graph.frontend.monitor import MissionMonitor
from muqi_graph.frontend.nav.frontier import (
    Frontiers,
    Geodesic,
    find_frontiers,
    geodesic,
    random_goal,
)
from muqi_graph.frontend.nav.grid_plan import PlanGrid, path_waypoints
from muqi_graph.frontend.nav.navigator import Navigator
from muqi_graph.frontend.nav.potential_field import Obstacles
from muqi_graph.frontend.nav.terrain_guard import TerrainGuard
from muqi_graph.frontend.nav.watchdog import SafetyWatchdog, points_in_base
from muqi_graph.frontend.pf.online import OnlineSlam, terrain_limits
from muqi_graph.hardware.interface import OdomReading, Reading, RobotInterface

EXCLUDE_RADIUS = 0.5  # m around a failed or exhausted goal
# the way home takes this times its geodesic cost at the open speed (slowdowns near walls, turns)
RETURN_TIME_FACTOR = 1.5
# below this odometry distance from the start, an empty first map waits for a whole nod (m)
FIRST_NOD_DISTANCE = 1.0


class ExplorerHooks:
    """Callbacks of the loop (all optional): what a recorder or a bench wants to see."""

    def reading(self, reading: Reading) -> None:
        """Called with every reading the robot delivered, before the SLAM sees it."""

    def command(self, t: float, v: float, w: float) -> None:
        """Called with every command sent at mission time ``t`` (s): ``v`` m/s, ``w`` rad/s."""

    def scan_update(self, t: float, slam: OnlineSlam) -> None:
        """Called after the SLAM integrated a scan at mission time ``t`` (s)."""

    def map_update(self, t: float, slam: OnlineSlam) -> None:
        """Called every ``nav.map_period_s`` (mission time ``t``, s) with the SLAM and its map."""

    def event(self, t: float, kind: str, data: dict) -> None:
        """Called with a mission event ``kind`` (goal, blocked, return, ...) and its JSON data."""


@dataclass
class ExplorationResult:
    """What the exploration did (map frame, SI units)."""

    end_reason: str
    duration_s: float
    odom_distance_m: float
    goals: int
    goals_blocked: int
    local_minima: int
    watchdog_scan_timeouts: int
    watchdog_proximity_stops: int
    returned_home: bool
    final_pose_map: tuple[float, float, float]
    known_area_m2: float
    explore_end_s: float
    timeline: list[tuple[float, float, float]] = field(
        default_factory=list
    )  # (t, known m^2, odom distance m)
    sensor_stops: dict[str, int] = field(
        default_factory=dict
    )  # stop episodes of the tilt monitor, by reason
    loop_closures: int = (
        0  # online loop closures that corrected the map (frontend/pf/loop_closure.py)
    )


class Explorer:
    """Runs the closed loop.

    ``cfg.nav`` selects the strategy and budgets; ``seed`` the random goals.

    Args:
        config: resolved configuration.
        max_duration_s: hard end of the mission (mission time, s), whatever the state.
        hooks: callbacks (recording, benches); default none.
    """

    def __init__(
        self, config: MuqiConfig, max_duration_s: float, hooks: ExplorerHooks | None = None
    ) -> None:
        self.config = config
        self.cfg = config.nav
        self.max_duration_s = max_duration_s
        self.hooks = hooks or ExplorerHooks()
        self.slam = OnlineSlam(config)
        self.nav = Navigator(self.cfg, config.controller, config.robot)
        self.watchdog = SafetyWatchdog(
            self.cfg.scan_timeout_s, config.robot.body_radius + self.cfg.footprint_margin
        )
        self.terrain_guard = (
            TerrainGuard(
                config.robot.body_radius,
                terrain_limits(config).min_range,
                self.cfg.terrain_guard_ahead,
                self.cfg.terrain_guard_radius,
                self.cfg.terrain_guard_slope_deg,
                self.cfg.terrain_guard_inliers,
                config.tilt.cycle_s if config.tilt.enabled else 0.0,
            )
            if self.cfg.terrain_guard and self.cfg.traversability
            else None
        )
        # a stalled nodding mount stops the robot as on a route mission (the watchdog above owns the
        # scan timeout, so the monitor's is off): driving on would leave a hole in the 3D survey
        nodding = config.tilt.enabled and config.controller.stop_on_sensor_fault
        self.monitor = MissionMonitor(
            math.inf, config.controller.tilt_timeout_s if nodding else None
        )
        self.rng = np.random.default_rng(config.sim.seed)
        self.state = "startup"
        self.goal: tuple[float, float] | None = None
        self.excluded: list[tuple[float, float]] = []
        self.goals = 0
        self.goals_blocked = 0
        self._last_plan = -math.inf
        self._last_map = -math.inf
        self._random_stale = 0
        self._known_at_goal = 0.0
        self._return_estimate_s = 0.0  # time home from where the current goal was chosen, s
        self.explore_end_s = math.nan
        self._odom_prev: tuple[float, float] | None = None
        self.odom_distance = 0.0
        self.timeline: list[tuple[float, float, float]] = []
        self._map_revision = 0  # the slam's map revision the goals and route were planned in
        self._last_control_t = 0.0  # mission time of the last control step, s

    # -- decisions ---------------------------------------------------------------------------
    def _excluded_mask(self, grid: PlanGrid) -> np.ndarray | None:
        if not self.excluded:
            return None
        H, W = grid.shape
        xs, ys = grid.center(np.arange(H)[:, None], np.arange(W)[None, :])
        m = np.zeros((H, W), bool)
        for ex, ey in self.excluded:
            m |= (xs - ex) ** 2 + (ys - ey) ** 2 < EXCLUDE_RADIUS**2
        return m

    def _frontiers(self, grid: PlanGrid, pose) -> tuple[Frontiers, Geodesic] | None:
        s = grid.nearest_traversable(pose[0], pose[1], 0.8) or grid.nearest_traversable(
            pose[0], pose[1], 2.0
        )
        if s is None:
            return None
        geo = geodesic(grid, s)
        return find_frontiers(grid, geo, self.cfg, self._excluded_mask(grid)), geo

    def _choose(self, t: float, pose) -> None:
        """Pick the next goal and route, or switch to ``return``."""
        grid = self.slam.plan_grid(t, 0.0)
        found = self._frontiers(grid, pose)
        if found is None or not len(found[0]):
            # no frontier in the occupancy map: a space wider than the lidar's range has walls
            # nowhere in the band; the traversability grid's known floor has its frontier
            floor_grid = self.slam.floor_plan_grid(t)
            floor_found = self._frontiers(floor_grid, pose)
            if floor_found is not None and len(floor_found[0]):
                grid, found = floor_grid, floor_found
        self._last_plan = t
        if (found is None or not len(found[0])) and self._first_nod_pending(t):
            # a first map from less than a whole nod: in a space wider than the lidar's range it
            # holds no wall and only part of the floor; wait for the rest before going home
            self.nav.stop()
            return
        if found is None:
            # no traversable cell near the robot (a first map too small, or a space narrower than
            # the inflated robot): nothing can be planned; go home
            self._start_return(t, pose, "no traversable space around the robot")
            return
        fr, geo = found
        if not len(fr):
            self._start_return(t, pose, "no reachable frontier left")
            return
        if self.cfg.strategy == "frontier":
            cell = fr.best()
        else:
            cell = random_goal(grid, geo, self.cfg, self.rng)
            if cell is None:
                cell = fr.best()
        assert cell is not None  # fr holds at least one frontier cell
        path = geo.path_to(cell)
        if path is None:
            self._start_return(t, pose, "no path")
            return
        home = grid.nearest_traversable(0.0, 0.0, 0.8)
        if home is not None and np.isfinite(geo.dist[home]):
            # the robot's way home from here (the factor covers the next goal's few metres farther)
            self._return_estimate_s = (
                RETURN_TIME_FACTOR * float(geo.dist[home]) / self.cfg.speed_open
            )
            if t + self._return_estimate_s >= self.max_duration_s:
                self._start_return(t, pose, "time budget spent (the way home needs the rest)")
                return
        wps = path_waypoints(grid, path, self.cfg.waypoint_spacing)
        if not wps:
            cx, cy = grid.center(*cell)
            self.excluded.append((float(cx), float(cy)))
            return
        self.goal = wps[-1]
        self.goals += 1
        self._known_at_goal = self._known_area()
        self.nav.set_route(wps)
        self.hooks.event(
            t,
            "explore_goal",
            {
                "x": round(self.goal[0], 3),
                "y": round(self.goal[1], 3),
                "strategy": self.cfg.strategy,
                "frontier_cells": len(fr),
            },
        )

    def _first_nod_pending(self, t: float) -> bool:
        """True while the robot, not yet 1 m from where it started, has seen less than one whole
        nod cycle (the tilt from one end to the other and back) since the startup."""
        tilt = self.config.tilt
        if not tilt.enabled or self.odom_distance >= FIRST_NOD_DISTANCE:
            return False
        return t < self.cfg.startup_s + tilt.cycle_s

    def _goal_still_frontier(self, t: float, pose) -> bool:
        grid = self.slam.plan_grid(t)
        if self.goal is None:
            return False
        r, c = grid.cell_of(*self.goal)
        if not grid.inside(r, c):
            return True
        ra, rb = max(r - 1, 0), min(r + 2, grid.shape[0])
        ca, cb = max(c - 1, 0), min(c + 2, grid.shape[1])
        return bool((~grid.known[ra:rb, ca:cb]).any()) and bool(grid.traversable[r, c])

    def _start_return(self, t: float, pose, why: str) -> None:
        if (
            self.state != "return"
        ):  # a replan home (blocked on the way) does not end exploration again
            self.explore_end_s = t
            self.hooks.event(t, "explore_end", {"reason": why})
        self.state = "return"
        grid = self.slam.plan_grid(t, 0.0)
        s = grid.nearest_traversable(pose[0], pose[1], 0.8)
        g = grid.nearest_traversable(0.0, 0.0, 0.8)
        wps: list[tuple[float, float]] = []
        if s is not None and g is not None:
            geo = geodesic(grid, s)
            path = geo.path_to(g)
            if path is not None:
                wps = path_waypoints(grid, path, self.cfg.waypoint_spacing)
        self.nav.set_route(wps + [(0.0, 0.0)], final_yaw=0.0)
        self._return_reason = why

    def _after_loop_closure(self, t: float, pose) -> None:
        """A loop closure moved the map and the pose: goals, exclusions and the route were in the
        old map; choose again (exploring) or plan home again (returning)."""
        self._map_revision = self.slam.map_revision
        ev = self.slam.last_loop
        if ev is not None:
            self.hooks.event(
                t,
                "loop_closure",
                {
                    "scan": ev.scan,
                    "old_scan": ev.old_scan,
                    "score": round(ev.score, 3),
                    "dx": round(float(ev.correction[0]), 3),
                    "dy": round(float(ev.correction[1]), 3),
                    "dyaw_deg": round(math.degrees(float(ev.correction[2])), 2),
                },
            )
        self.excluded.clear()
        if self.state == "explore":
            self._choose(t, pose)
        elif self.state == "return":
            self._start_return(t, pose, self._return_reason)

    @property
    def loop_closures(self) -> int:
        """Online loop closures that corrected the map so far (the SLAM's map revision)."""
        return self.slam.map_revision

    def _known_area(self) -> float:
        lo, _, _ = self.slam.dense_map()
        return float((lo != 0).sum()) * self.slam.cfg.cell**2

    # -- the loop ----------------------------------------------------------------------------
    def run(
        self, robot: RobotInterface, progress: Callable[[float, float, float], None] | None = None
    ) -> ExplorationResult:
        """Explore with ``robot`` until the mission is done or ``max_duration_s`` is reached.

        Args:
            robot: the robot (simulated or real) to read and command.
            progress: optional callback every ``map_period_s``: mission time s, known area m^2,
                odometry distance m.
        """
        cfg = self.cfg
        reason = "max duration reached"
        self._return_reason = ""
        new_scan = False
        obstacles = Obstacles([])
        scan_obstacles = np.zeros((0, 2))  # band endpoints of the last revolutions, map frame
        near_obstacles = np.zeros((0, 2))  # ... near the robot, remembered longer (the watchdog's)
        terrain = np.zeros((0, 2))  # traversability obstacles and drops near the robot, map frame
        while robot.now() < self.max_duration_s - 1e-9:
            t = robot.now()
            if robot.stopped():
                reason = "robot stopped"
                break
            pose = self.slam.pose()
            if new_scan:
                new_scan = False
                scan_obstacles = self.slam.scan_points_map()
                near_obstacles = self.slam.near_points_map()
                # low rocks, steps and drop-offs the height band does not see
                terrain = self.slam.terrain_obstacles_map(
                    pose[0], pose[1], cfg.obstacle_radius, self.slam.plan_grid(t)
                )
                if self.slam.map_revision != self._map_revision:
                    self._after_loop_closure(t, pose)
                if self.state == "startup" and t >= cfg.startup_s:
                    self.state = "explore"
                if self.state == "explore":
                    if t >= cfg.time_budget_s:
                        self._start_return(t, pose, "time budget spent")
                    elif t + self._return_estimate_s >= self.max_duration_s:
                        self._start_return(
                            t, pose, "time budget spent (the way home needs the rest)"
                        )
                    elif self.nav.done or self.nav.blocked:
                        if self.nav.blocked:
                            self.goals_blocked += 1
                            if self.goal is not None:
                                self.excluded.append(self.goal)
                        elif self.goal is not None and self._goal_still_frontier(t, pose):
                            self.excluded.append(
                                self.goal
                            )  # reached, and it stays a frontier: seen all there is
                        self._choose(t, pose)
                    elif t - self._last_plan >= cfg.replan_period_s:
                        if self.cfg.strategy == "frontier" and not self._goal_still_frontier(
                            t, pose
                        ):
                            self._choose(t, pose)
                        elif self.cfg.strategy == "random":
                            found = self._frontiers(self.slam.plan_grid(t), pose)
                            self._last_plan = t
                            if found is not None and not len(found[0]):
                                self._start_return(t, pose, "no reachable frontier left")
                if self.state == "return" and self.nav.blocked:
                    # replan home from here
                    self._start_return(t, pose, self._return_reason)
                if self.state in ("explore", "return"):
                    grid = self.slam.plan_grid(t)
                    scan = scan_obstacles
                    near = _map_obstacles_near(grid, pose, cfg.obstacle_radius)
                    sc = (
                        scan[
                            np.hypot(scan[:, 0] - pose[0], scan[:, 1] - pose[1])
                            < cfg.obstacle_radius
                        ]
                        if len(scan)
                        else scan
                    )
                    obstacles = Obstacles([np.vstack([near, sc, terrain])])
                    self.nav.update(t, pose, obstacles, grid)
                if self.state == "return" and self.nav.done:
                    self.state = "done"
                    reason = f"returned home ({self._return_reason})"
            if self.state == "done":
                robot.command(0.0, 0.0)
                self.hooks.command(t, 0.0, 0.0)
                for reading in robot.spin():
                    self.hooks.reading(reading)
                    self.slam.feed(reading)
                break
            v, w = self.nav.command(pose) if self.state in ("explore", "return") else (0.0, 0.0)
            if self.terrain_guard is not None:
                v, w, _ = self.terrain_guard.filter(t, v, w, pose, self.slam.trav)
                if self.terrain_guard.waiting(t):
                    # waiting for the nod to show the floor is no local minimum
                    self.nav.hold(t - self._last_control_t)
            self._last_control_t = t
            guard = np.vstack([scan_obstacles, near_obstacles, terrain])
            pts = points_in_base(guard, pose) if len(guard) else None
            v, w, _ = self.watchdog.filter(
                t, self.slam.last_scan_t if self.slam.last_scan is not None else 0.0, v, w, pts
            )
            v, w, transitions = self.monitor.filter(t, v, w)
            for tr in transitions:
                self.hooks.event(tr.t, tr.kind, {"reason": tr.reason})
            robot.command(v, w)
            self.hooks.command(t, v, w)
            for reading in robot.spin():
                self.hooks.reading(reading)
                self.monitor.observe(reading)
                if isinstance(reading, OdomReading):
                    if self._odom_prev is not None:
                        self.odom_distance += math.hypot(
                            reading.x - self._odom_prev[0], reading.y - self._odom_prev[1]
                        )
                    self._odom_prev = (reading.x, reading.y)
                if self.slam.feed(reading):
                    new_scan = (
                        True  # a navigation step per revolution, whether or not the PF used it
                    )
                    if self.slam.last_used:
                        self.hooks.scan_update(reading.t, self.slam)
            tn = robot.now()
            if tn - self._last_map >= cfg.map_period_s:
                self._last_map = tn
                self.hooks.map_update(tn, self.slam)
                known = self._known_area()
                self.timeline.append((tn, known, self.odom_distance))
                if progress is not None:
                    progress(tn, known, self.odom_distance)
        if math.isnan(self.explore_end_s):
            self.explore_end_s = robot.now()
        return ExplorationResult(
            end_reason=reason,
            duration_s=robot.now(),
            odom_distance_m=self.odom_distance,
            goals=self.goals,
            goals_blocked=self.goals_blocked,
            local_minima=self.nav.status.local_minima,
            watchdog_scan_timeouts=self.watchdog.scan_timeouts,
            watchdog_proximity_stops=self.watchdog.proximity_stops,
            returned_home=self.state == "done",
            final_pose_map=self.slam.pose(),
            known_area_m2=self._known_area(),
            explore_end_s=self.explore_end_s,
            timeline=self.timeline,
            sensor_stops=dict(self.monitor.stops),
            loop_closures=self.loop_closures,
        )


def _map_obstacles_near(grid: PlanGrid, pose, radius: float) -> np.ndarray:
    """Centres (M, 2) of the grid's occupied cells within ``radius`` m of the pose, map frame, m.

    ``pose`` is (x, y, ...); only the window around the pose is searched, not the whole grid.
    """
    r0, c0 = grid.cell_of(pose[0], pose[1])
    k = int(math.ceil(radius / grid.cell)) + 1
    ra, rb = max(r0 - k, 0), min(r0 + k + 1, grid.shape[0])
    ca, cb = max(c0 - k, 0), min(c0 + k + 1, grid.shape[1])
    if ra >= rb or ca >= cb:
        return np.zeros((0, 2))
    rr, cc = np.nonzero(grid.occupied[ra:rb, ca:cb])
    mx, my = grid.center(rr + ra, cc + ca)
    mp = np.column_stack([mx, my]).reshape(-1, 2)
    return mp[np.hypot(mp[:, 0] - pose[0], mp[:, 1] - pose[1]) < radius]
