"""Survey control in the pose graph: stations where the robot stood, surveyed in the mine grid.

A station (``georeference.ControlStations``: name, stamp on the bag's clock, grid coordinates of
``base_link``'s origin then) becomes a Pose3 vertex at its stamp, tied to the sweep whose reference
time is nearest by the wheel-odometry increment between the two times (``wheel_information``),
with a position prior (GTSAM ``GPSFactor``) at its grid coordinates, sigma
``GraphConfig.control_sigma_m``. The solved sweep graph is first moved into the grid by the rigid
fit of the stations' positions in it (``georeference.fit_control``: at least 4, not on a line, not
tilting the map, none further than ``GraphConfig.control_max_residual_m`` from it: a wrong
coordinate or stamp is named before it can bend the network), then optimised again with no vertex fixed: the stations hold the position and
heading, the ground prior the roll and pitch. Unlike a rigid tie of the finished map
(``muqi export --control``), this bends the network where its heading wandered between loops.

After the adjustment a station still further than that from its surveyed position is refused by
name too. Frames: the poses returned
are ``T_grid_base``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from muqi_graph.backend.ingest import MissionData
from muqi_graph.backend.sweeps import Sweep, pose_at
from muqi_graph.config import GraphConfig
from muqi_graph.errors import InputError
from muqi_graph.geometry import invert
from muqi_graph.io.g2o import Edge, PoseGraph
from muqi_graph.recon.georeference import ControlPoints, ControlStations, fit_control


@dataclass
class ControlAdjustment:
    """The sweep poses in the grid (``T_grid_base``, (4, 4) each), the residual of every station
    (m) after the adjustment, the rigid fit's RMS before it (m), the graph's error after it."""

    poses: list[np.ndarray]
    residuals_m: np.ndarray
    rigid_fit_rms_m: float
    final_error: float

    def report(self, stations: ControlStations) -> dict[str, Any]:
        return {"control": stations.source, "stations": len(stations.names),
                "residuals_m": dict(zip(stations.names, map(float, self.residuals_m))),
                "rigid_fit_rms_m": self.rigid_fit_rms_m}


def adjust_to_control(graph: PoseGraph, solved: list[np.ndarray], sweeps: list[Sweep], mission: MissionData,
                      stations: ControlStations, cfg: GraphConfig) -> ControlAdjustment:
    """Re-solve the sweep graph ``graph`` (solution ``solved``, odom frame) with the stations.

    Raises:
        InputError: a station outside the mission's time, the rigid fit's refusals (too few
            stations, on a line, tilting the map), a station off its surveyed position after
            the adjustment.
    """
    from muqi_graph.backend.graph import optimize_graph
    from muqi_graph.backend.pipeline import wheel_information

    t0 = mission.t0_ns / 1e9
    t = stations.stamps - t0
    lo, hi = float(mission.odom.t[0]), float(mission.odom.t[-1])
    for name, ti in zip(stations.names, t):
        if not lo <= ti <= hi:
            raise InputError(f"{stations.source}: station {name!r} at {ti + t0:.3f} s is outside the mission's "
                             f"odometry ({lo + t0:.3f} to {hi + t0:.3f} s)")
    t_ref = np.array([s.t_ref for s in sweeps])
    nearest = np.abs(t_ref[None, :] - t[:, None]).argmin(axis=1)
    ties = [invert(pose_at(mission.odom, float(t_ref[k]))) @ pose_at(mission.odom, float(ti)) for k, ti in zip(nearest, t)]
    in_solution = np.array([(solved[k] @ T)[:3, 3] for k, T in zip(nearest, ties)])
    # the rigid fit's checks catch a wrong coordinate before the stations can bend the network to it
    # (mine seeds 0-2, 4 stations: fit RMS 0.8-1.9 cm, well inside the limit, bent seed 2 included)
    fit = fit_control(ControlPoints(stations.source, stations.names, in_solution, stations.grid_xyz),
                      max_residual_m=cfg.control_max_residual_m)
    n = len(sweeps)
    poses = {k: fit.T_grid_map @ P for k, P in enumerate(solved)}
    edges = list(graph.edges)
    priors: dict[int, np.ndarray] = {}
    for i, (k, T) in enumerate(zip(nearest, ties)):
        poses[n + i] = poses[int(k)] @ T
        edges.append(Edge(int(k), n + i, T, wheel_information(T, cfg)))
        priors[n + i] = stations.grid_xyz[i]
    res = optimize_graph(PoseGraph("SE3", poses, edges, set()), robust_kernel=cfg.robust_kernel,
                         max_iterations=cfg.max_iterations,
                         ground_prior_sigma_rad=None if cfg.ground_prior_sigma_deg is None
                         else float(np.deg2rad(cfg.ground_prior_sigma_deg)),
                         position_priors=priors, position_prior_sigma=cfg.control_sigma_m)
    residuals = np.array([np.linalg.norm(res.poses[n + i][:3, 3] - stations.grid_xyz[i]) for i in range(len(t))])
    worst = int(np.argmax(residuals))
    if residuals[worst] > cfg.control_max_residual_m:
        raise InputError(f"{stations.source}: station {stations.names[worst]!r} is {residuals[worst]:.3f} m from its "
                         f"surveyed position after the adjustment (more than {cfg.control_max_residual_m:g} m): a wrong "
                         "coordinate or stamp?")
    return ControlAdjustment([res.poses[k] for k in range(n)], residuals, fit.rms_m, res.final_error)
