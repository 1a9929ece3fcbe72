"""Survey control in the pose graph (``backend/control.py``): a network solved in the odometry frame
is put into the grid by its stations, a bent network is straightened between them, and unusable
stations are refused by name."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from muqi_graph.backend.control import adjust_to_control
from muqi_graph.backend.georeference import ControlStations
from muqi_graph.backend.ingest import PoseStream
from muqi_graph.backend.pipeline import between_information, trajectory_at
from muqi_graph.backend.settings import GraphConfig
from muqi_graph.backend.sweeps import pose_at
from muqi_graph.errors import InputError
from muqi_graph.geometry import invert, planar_pose, quats_from_matrices
from muqi_graph.io.g2o import Edge, PoseGraph

T0_NS = 1_700_000_000 * 10**9
T_WORLD_ODOM = planar_pose(523410.0, 8841020.0, np.deg2rad(37.0), -312.0)


def _loop() -> list[np.ndarray]:
    """40 true poses (world frame) round a 20 m x 10 m rectangle, one per second."""
    corners = [(0, 0), (20, 0), (20, 10), (0, 10), (0, 0)]
    poses = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:]):
        n = 13 if y0 == y1 else 7
        for s in np.linspace(0, 1, n, endpoint=False):
            poses.append(
                planar_pose(x0 + s * (x1 - x0), y0 + s * (y1 - y0), np.arctan2(y1 - y0, x1 - x0))
            )
    return [T_WORLD_ODOM @ P for P in poses[:40]]


def _setup(bend_rad: float = 0.0) -> tuple:
    truth = _loop()
    odom_truth = [invert(T_WORLD_ODOM) @ P for P in truth]
    # the solution in the odometry frame; bent: every pose turned by bend_rad per second about the start
    solved = [planar_pose(0, 0, bend_rad * k) @ P for k, P in enumerate(odom_truth)]
    edges = [
        Edge(
            k,
            k + 1,
            invert(solved[k]) @ solved[k + 1],
            between_information(None, 0.02, np.deg2rad(0.5)),
        )
        for k in range(len(solved) - 1)
    ]
    graph = PoseGraph("SE3", dict(enumerate(solved)), edges, {0})
    sweeps = [
        SimpleNamespace(t_ref=float(k), T_odom_ref=P) for k, P in enumerate(solved)
    ]  # odometry = the solution
    arr = np.array(solved)
    mission = SimpleNamespace(
        t0_ns=T0_NS,
        odom=PoseStream(
            np.arange(len(solved), dtype=float),
            arr[:, :3, 3],
            quats_from_matrices(arr[:, :3, :3]),
            "odom",
        ),
    )
    return truth, solved, graph, sweeps, mission


def _stations(
    truth: list[np.ndarray],
    which: tuple[float, ...] = (2.4, 14.6, 22.3, 33.7),
    shift: dict | None = None,
) -> ControlStations:
    """Stations between sweeps (so each is tied to its sweep by a real wheel increment), at the
    true positions (world frame, interpolated as the odometry is) plus ``shift`` (index -> (3,))."""
    arr = np.array(truth)
    world = PoseStream(
        np.arange(len(truth), dtype=float),
        arr[:, :3, 3],
        quats_from_matrices(arr[:, :3, :3]),
        "world",
    )
    grid = np.array([pose_at(world, t)[:3, 3] for t in which])
    for i, d in (shift or {}).items():
        grid[i] += d
    return ControlStations(
        "stations.csv",
        tuple(f"S{i + 1}" for i in range(len(which))),
        T0_NS / 1e9 + np.array(which, dtype=float),
        grid,
    )


def test_a_consistent_network_lands_on_the_grid() -> None:
    truth, solved, graph, sweeps, mission = _setup()
    stations = _stations(truth)
    adj = adjust_to_control(graph, solved, sweeps, mission, stations, GraphConfig())
    err = [np.linalg.norm(a[:3, 3] - t[:3, 3]) for a, t in zip(adj.poses, truth)]
    assert max(err) < 1e-3 and adj.residuals_m.max() < 1e-3
    # the trajectory the beams are placed with passes through the stations at their moments
    at = trajectory_at(stations.stamps - T0_NS / 1e9, sweeps, adj.poses, mission.odom, "grid").xyz
    assert np.abs(at - stations.grid_xyz).max() < 1e-3


def test_a_bent_network_is_straightened_between_stations() -> None:
    truth, solved, graph, sweeps, mission = _setup(bend_rad=np.deg2rad(0.05))  # 2 deg over the loop
    from muqi_graph.geometry import umeyama_rigid

    odom_xyz = np.array([P[:3, 3] for P in solved])
    R, t = umeyama_rigid(odom_xyz, np.array([P[:3, 3] for P in truth]))
    rigid = max(np.linalg.norm(R @ p + t - q[:3, 3]) for p, q in zip(odom_xyz, truth))
    adj = adjust_to_control(graph, solved, sweeps, mission, _stations(truth), GraphConfig())
    adjusted = max(np.linalg.norm(a[:3, 3] - q[:3, 3]) for a, q in zip(adj.poses, truth))
    assert (
        rigid > 0.05 and adjusted < 0.75 * rigid
    )  # the best rigid tie misses by more than the adjustment
    assert adj.residuals_m.max() < 0.01  # and the adjusted trajectory passes the stations


@pytest.mark.parametrize("case", ["blunder", "outside", "three"])
def test_unusable_stations_are_refused_by_name(case: str) -> None:
    truth, solved, graph, sweeps, mission = _setup()
    if case == "blunder":
        # a gross blunder, a coordinate off by metres, is named; smaller ones bend the network undetected
        stations = _stations(truth, shift={2: np.array([0.0, 6.0, 0.0])})
        expected = "station 'S3' is [0-9.]+ m from the fit.* a wrong coordinate or stamp"
    elif case == "outside":
        stations = _stations(truth)
        stations = ControlStations(
            stations.source,
            stations.names,
            stations.stamps + np.array([0, 0, 0, 12.0]),
            stations.grid_xyz,
        )
        expected = "station 'S4' at .* is outside the mission"
    else:
        stations = _stations(truth, which=(2.4, 14.6, 22.3))
        expected = "3 station"
    with pytest.raises(InputError, match=expected):
        adjust_to_control(graph, solved, sweeps, mission, stations, GraphConfig())
