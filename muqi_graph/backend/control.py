"""Survey control in the pose graph: stations where the robot stood, surveyed in the mine grid.

A station (``georeference.ControlStations``: name, stamp on the bag's clock, grid coordinates of
``base_link``'s origin then) becomes a position prior on the sweep whose reference time is
nearest: a GTSAM ``GPSFactorArm`` whose lever arm is where the wheel odometry puts the robot at
the station's moment in that sweep's frame (the same increment that places the beams,
``pipeline.trajectory_at``), sigma ``GraphConfig.control_sigma_m`` per axis. The solved sweep graph
is first moved into the grid by the rigid fit of the stations' positions in it
(``georeference.fit_control``: at least 4, not on a line, not tilting the map, none further than
``GraphConfig.control_rigid_max_residual_m`` from the fit: a gross blunder -- a wrong station, a
coordinate off by metres -- is named there; the limit is loose because a network whose heading
wandered between loops misses a rigid fit by decimetres, which is what the adjustment is for),
then optimised again with no vertex fixed: the stations hold position and heading, the ground
prior roll and pitch, and the network bends between them (unlike a rigid tie of the finished map,
``muqi export --control``). A wrong coordinate below that limit is not detected: the network bends
to it.

The residual of a station is the adjusted trajectory's position at its moment against its
surveyed position. Frames: the poses returned are ``T_grid_base``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from muqi_graph.backend.georeference import ControlPoints, ControlStations, fit_control
from muqi_graph.backend.ingest import MissionData
from muqi_graph.backend.settings import GraphConfig
from muqi_graph.backend.sweeps import Sweep, pose_at
from muqi_graph.errors import InputError
from muqi_graph.geometry import invert
from muqi_graph.io.g2o import PoseGraph


@dataclass
class ControlAdjustment:
    """The sweep poses in the grid (``T_grid_base``, (4, 4) each), the residual of every station
    (m, the adjusted trajectory at its moment), the rigid fit's RMS before it (m), the graph's
    error after it."""

    poses: list[np.ndarray]
    residuals_m: np.ndarray
    rigid_fit_rms_m: float
    final_error: float

    def report(self, stations: ControlStations) -> dict[str, Any]:
        """The adjustment for ``metrics.json``: stations, their residuals (m), fit RMS, error."""
        return {
            "control": stations.source,
            "stations": len(stations.names),
            "residuals_m": dict(zip(stations.names, map(float, self.residuals_m))),
            "rigid_fit_rms_m": self.rigid_fit_rms_m,
            "graph_error_final": self.final_error,
            "graph_g2o": "graph.g2o holds the adjusted sweep poses but not the control priors",
        }


def adjust_to_control(
    graph: PoseGraph,
    solved: list[np.ndarray],
    sweeps: list[Sweep],
    mission: MissionData,
    stations: ControlStations,
    cfg: GraphConfig,
    attitude: Any = None,
) -> ControlAdjustment:
    """Re-solve the sweep graph ``graph`` (solution ``solved``, odom frame) with the stations.

    ``attitude``: the per-sweep roll/pitch priors of the solution without control
    (``floor_prior.AttitudePriors``; the grid is level, so they hold there too); None: the
    constant ground prior of ``cfg``.

    Raises:
        InputError: a station outside the mission's time, the rigid fit's refusals (too few
            stations, on a line, tilting the map, a gross blunder).
    """
    from muqi_graph.backend.pipeline import solve_graph, trajectory_at

    t0 = mission.t0_ns / 1e9
    t = stations.stamps - t0
    lo, hi = float(mission.odom.t[0]), float(mission.odom.t[-1])
    for name, ti in zip(stations.names, t):
        if not lo <= ti <= hi:
            raise InputError(
                f"{stations.source}: station {name!r} at {ti + t0:.3f} s is outside the mission's "
                f"odometry ({lo + t0:.3f} to {hi + t0:.3f} s)"
            )
    t_ref = np.array([s.t_ref for s in sweeps])
    nearest = np.abs(t_ref[None, :] - t[:, None]).argmin(axis=1)
    arms = [
        (invert(pose_at(mission.odom, float(t_ref[k]))) @ pose_at(mission.odom, float(ti)))[:3, 3]
        for k, ti in zip(nearest, t)
    ]
    in_solution = np.array(
        [solved[k][:3, :3] @ arm + solved[k][:3, 3] for k, arm in zip(nearest, arms)]
    )
    fit = fit_control(
        ControlPoints(stations.source, stations.names, in_solution, stations.grid_xyz),
        max_residual_m=cfg.control_rigid_max_residual_m,
        what="station",
        blunder="coordinate or stamp",
    )
    poses = {k: fit.T_grid_map @ P for k, P in enumerate(solved)}
    arm_priors = [(int(k), stations.grid_xyz[i], arms[i]) for i, k in enumerate(nearest)]
    res = solve_graph(
        PoseGraph("SE3", poses, list(graph.edges), set()),
        cfg,
        attitude,
        position_priors=arm_priors,
        position_prior_sigma=cfg.control_sigma_m,
    )
    adjusted = [res.poses[k] for k in range(len(sweeps))]
    at = trajectory_at(t, sweeps, adjusted, mission.odom, "grid").xyz
    residuals = np.linalg.norm(at - stations.grid_xyz, axis=1)
    return ControlAdjustment(adjusted, residuals, fit.rms_m, res.final_error)
