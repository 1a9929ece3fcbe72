"""Pose-graph optimisation with GTSAM: a thin adapter, numpy in and numpy out.

This is the only module of the package that imports ``gtsam``. Poses follow the package
conventions: SE(2) as (3,) ``(x, y, theta)`` in m, m, rad; SE(3) as (4, 4) ``T_world_body``.
Edge information matrices are in g2o order (see :mod:`muqi_graph.io.g2o`); they are permuted here
into GTSAM's tangent order where the two differ:

* Pose2: (x, y, theta) in both, no permutation.
* Pose3: g2o uses (translation, rotation), GTSAM's tangent is (rotation, translation), so the
  (6, 6) information is permuted with the index order ``(3, 4, 5, 0, 1, 2)``. The rotation block is
  taken as information on the rotation vector (rad), as GTSAM's own g2o reader does. (Strictly,
  g2o's EDGE_SE3:QUAT error uses the quaternion's vector part, about half the angle; files written
  by g2o itself therefore carry rotation information four times what a rotation-vector error
  implies. We follow the common practice and do not rescale.)

Vertex ids are used directly as GTSAM keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

import gtsam
import numpy as np

from muqi_graph.errors import EstimationError, InputError
from muqi_graph.io.g2o import Edge, PoseGraph

RobustKernel = Literal["none", "huber", "cauchy"]

#: sigma (m and rad) of the priors that fix the gauge; tight enough to hold, loose enough for
#: Cholesky
_GAUGE_SIGMA = 1e-6
_GAUGE_TILT_SIGMA = 1.0  # rad: the gauge's tilt left free (``gauge_tilt_free``)
#: g2o (tx, ty, tz, rx, ry, rz) -> GTSAM Pose3 tangent (rx, ry, rz, tx, ty, tz)
_G2O_TO_GTSAM_SE3 = np.array([3, 4, 5, 0, 1, 2])


@dataclass
class OptimizeResult:
    """Outcome of :func:`optimize_graph`.

    ``poses``: vertex id -> optimised pose, same kinds and ids (and order) as the input graph; SE(2)
    angles come back wrapped into (-pi, pi]. ``initial_error`` / ``final_error``: GTSAM's
    ``graph.error`` (0.5 * sum of squared whitened residuals, robust kernels and priors included) at
    the initial guess and at the result. ``iterations``: Levenberg-Marquardt iterations done.
    ``converged``: the relative or absolute error decrease fell below its tolerance before
    ``max_iterations`` (False also when the error became non-finite).
    """

    poses: dict[int, np.ndarray]
    initial_error: float
    final_error: float
    iterations: int
    converged: bool


# ------------------------------------------------------------------------------ conversions


def _to_gtsam(kind: str, pose: np.ndarray) -> gtsam.Pose2 | gtsam.Pose3:
    """GTSAM pose of a (3,) SE(2) ``(x, y, theta)`` or a (4, 4) rigid transform."""
    p = np.asarray(pose, dtype=float)
    if kind == "SE2":
        return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))
    return gtsam.Pose3(gtsam.Rot3(p[:3, :3]), p[:3, 3].copy())


def _from_gtsam(kind: str, pose: gtsam.Pose2 | gtsam.Pose3) -> np.ndarray:
    """(3,) ``(x, y, theta)`` of a Pose2 (``kind`` "SE2") or (4, 4) matrix of a Pose3."""
    if isinstance(pose, gtsam.Pose2):
        return np.array([pose.x(), pose.y(), pose.theta()])
    return np.array(pose.matrix(), dtype=float)


def _gtsam_information(kind: str, information: np.ndarray) -> np.ndarray:
    """Edge information in GTSAM's tangent order (see the module docstring)."""
    info = np.asarray(information, dtype=float)
    if kind == "SE3":
        info = info[np.ix_(_G2O_TO_GTSAM_SE3, _G2O_TO_GTSAM_SE3)]
    return 0.5 * (info + info.T)


def _values(kind: str, poses: dict[int, np.ndarray]) -> gtsam.Values:
    values = gtsam.Values()
    for vid, pose in poses.items():
        values.insert(int(vid), _to_gtsam(kind, pose))
    return values


def _between_factor(kind: str, edge: Edge, model: gtsam.noiseModel.Base) -> gtsam.NonlinearFactor:
    meas = _to_gtsam(kind, edge.measurement)
    if isinstance(meas, gtsam.Pose2):
        return gtsam.BetweenFactorPose2(int(edge.i), int(edge.j), meas, model)
    return gtsam.BetweenFactorPose3(int(edge.i), int(edge.j), meas, model)


def _check_graph(graph: PoseGraph, poses: dict[int, np.ndarray]) -> None:
    """Raise InputError for a graph (e.g. read from g2o) that cannot be optimised as given."""
    if graph.kind not in ("SE2", "SE3"):
        raise InputError(f"unknown graph kind {graph.kind!r}")
    if not poses:
        raise InputError("the graph has no poses")
    shape = (3,) if graph.kind == "SE2" else (4, 4)
    for vid, pose in poses.items():
        if np.shape(pose) != shape:
            raise InputError(
                f"vertex {vid}: pose shape {np.shape(pose)}, expected {shape} for {graph.kind}"
            )
    n = 3 if graph.kind == "SE2" else 6
    for k, e in enumerate(graph.edges):
        if e.i not in poses or e.j not in poses:
            raise InputError(f"edge {k} ({e.i} -> {e.j}) refers to a vertex without a pose")
        if np.shape(e.measurement) != shape or np.shape(e.information) != (n, n):
            raise InputError(
                f"edge {k} ({e.i} -> {e.j}): wrong measurement or information shape for "
                f"{graph.kind}"
            )
    if graph.edges:
        info = np.stack([np.asarray(e.information, dtype=float) for e in graph.edges])
        scale = np.abs(info).max(axis=(1, 2))
        asym = np.abs(info - info.transpose(0, 2, 1)).max(axis=(1, 2))
        ok = np.isfinite(info).all(axis=(1, 2)) & (asym <= 1e-9 * scale)
        ok[ok] = np.linalg.eigvalsh(info[ok])[:, 0] > 0.0
        if not ok.all():
            k = int(np.flatnonzero(~ok)[0])
            e = graph.edges[k]
            raise InputError(
                f"edge {k} ({e.i} -> {e.j}): information is not symmetric positive definite"
            )
    for vid in graph.fixed:
        if vid not in poses:
            raise InputError(f"fixed vertex {vid} has no pose")


def _anchors(graph: PoseGraph, priors: set[int] | frozenset[int] = frozenset()) -> list[int]:
    """Vertices that get a gauge prior: the fixed ones, plus the lowest id of every connected
    component that holds no fixed vertex and none of ``priors`` (the vertices with a pose prior;
    so disconnected pieces cannot drift)."""
    parent = {v: v for v in graph.poses}

    def root(v: int) -> int:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for e in graph.edges:
        a, b = root(e.i), root(e.j)
        if a != b:
            parent[max(a, b)] = min(a, b)
    held = {root(v) for v in graph.fixed} | {root(v) for v in priors}
    lowest: dict[int, int] = {}
    for v in graph.poses:
        r = root(v)
        if r not in held and (r not in lowest or v < lowest[r]):
            lowest[r] = v
    return sorted(set(graph.fixed) | set(lowest.values()))


# ------------------------------------------------------------------------------ optimisation


def _robust_model(
    kernel: RobustKernel, k: float, gaussian: gtsam.noiseModel.Base
) -> gtsam.noiseModel.Base:
    if kernel == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), gaussian)
    if kernel == "cauchy":
        return gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Cauchy.Create(k), gaussian
        )
    return gaussian


def optimize_graph(
    graph: PoseGraph,
    *,
    robust_kernel: RobustKernel = "huber",
    robust_k: float = 1.345,
    loop_kernel_only: bool = True,
    max_iterations: int = 100,
    relative_error_tol: float = 1e-5,
    ground_prior_sigma_rad: float | None = None,
    position_priors: list[tuple[int, np.ndarray, np.ndarray]] | None = None,
    position_prior_sigma: float = 0.01,
    attitude_priors: list[tuple[int, np.ndarray, float]] | None = None,
    gauge_tilt_free: bool = False,
    pose_priors: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> OptimizeResult:
    """Optimise ``graph`` with Levenberg-Marquardt, starting from ``graph.poses``.

    Every edge becomes a ``BetweenFactorPose2`` / ``BetweenFactorPose3`` with a Gaussian noise
    model from its information. ``robust_kernel`` ("huber", "cauchy" or "none") with parameter
    ``robust_k`` (in whitened units, i.e. sigmas) wraps the edges marked ``robust`` when
    ``loop_kernel_only``, otherwise every edge. The gauge is fixed by tight priors (sigma 1e-6) at
    the initial poses of ``graph.fixed``; when none is fixed, on the lowest id (and on the lowest id
    of any connected component without a fixed vertex).

    ``ground_prior_sigma_rad`` (SE(3) only; SE(2) graphs are planar already and ignore it): adds to
    every pose a GTSAM ``AttitudeFactorPose3`` that keeps the body +Z axis along world +Z with that
    sigma (rad) on each of the two tilt directions, i.e. roll and pitch near 0, while yaw, x, y and
    z stay free. It needs no mean pose, so it does not depend on the initial estimate.

    ``attitude_priors`` (SE(3) only): (vertex id, direction (3,) in the vertex's body frame,
    sigma rad), each a GTSAM ``AttitudeFactorPose3`` that holds that body direction along world
    +Z with the sigma on each of the two tilt directions: a per-pose roll/pitch prior (the body's
    +Z for a level floor, the accelerometer's up for gravity; ``backend/floor_prior.py``). Given
    with ``ground_prior_sigma_rad``, both apply.

    ``position_priors`` (SE(3) only): (vertex id, position (3,) m, lever arm (3,) m in the
    vertex's body frame), each a GTSAM ``GPSFactorArm``: the point ``T_vertex * arm`` is at the
    position, ``position_prior_sigma`` (m) per axis (survey control, ``backend/control.py``). With
    them only ``graph.fixed`` is held: the priors fix the gauge (3 or more not on a line).

    ``gauge_tilt_free`` (SE(3) with attitude priors only): the gauge priors hold position and
    yaw but leave the two tilt directions (body x, y rotations) to the attitude priors: a base
    that starts tilted on uneven ground, its planar odometry's first pose level, is not held
    level.

    ``pose_priors`` (SE(2) only): vertex id -> (pose (3,), information (3, 3) in the pose's
    frame), each a GTSAM ``PriorFactorPose2`` holding the vertex about that pose (not robust); the
    gauge priors then go only to the fixed vertices and to the connected components without a
    prior.

    Stops after ``max_iterations`` or when the relative error decrease drops below
    ``relative_error_tol`` (or the absolute one below GTSAM's default 1e-5).

    Raises:
        ValueError: bad arguments (a programming error; the settings are validated before).
        InputError: a malformed or inconsistent graph (e.g. from a g2o file).
        EstimationError: GTSAM gave up on the optimisation (e.g. an indeterminant system).
    """
    if robust_kernel not in ("none", "huber", "cauchy"):
        raise ValueError(
            f"robust_kernel must be 'none', 'huber' or 'cauchy', got {robust_kernel!r}"
        )
    if not robust_k > 0:
        raise ValueError(f"robust_k must be positive, got {robust_k}")
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations}")
    if not relative_error_tol >= 0:
        raise ValueError(f"relative_error_tol must not be negative, got {relative_error_tol}")
    if ground_prior_sigma_rad is not None and not ground_prior_sigma_rad > 0:
        raise ValueError(f"ground_prior_sigma_rad must be positive, got {ground_prior_sigma_rad}")
    _check_graph(graph, graph.poses)
    kind = graph.kind

    fg = gtsam.NonlinearFactorGraph()
    for e in graph.edges:
        model: gtsam.noiseModel.Base = gtsam.noiseModel.Gaussian.Information(
            _gtsam_information(kind, e.information)
        )
        if e.robust or not loop_kernel_only:
            model = _robust_model(robust_kernel, robust_k, model)
        fg.add(_between_factor(kind, e, model))

    dim = 3 if kind == "SE2" else 6
    gauge: gtsam.noiseModel.Base = gtsam.noiseModel.Isotropic.Sigma(dim, _GAUGE_SIGMA)
    if gauge_tilt_free and kind == "SE3" and attitude_priors:
        # Pose3's tangent: rotation (x, y, z) first, then translation
        free = np.array([_GAUGE_TILT_SIGMA, _GAUGE_TILT_SIGMA] + [_GAUGE_SIGMA] * 4)
        gauge = gtsam.noiseModel.Diagonal.Sigmas(free)
    if pose_priors and kind != "SE2":
        raise ValueError("pose priors need an SE2 graph")
    for vid, (pose, info) in (pose_priors or {}).items():
        if vid not in graph.poses:
            raise ValueError(f"pose prior on vertex {vid}, which has no pose")
        noise = gtsam.noiseModel.Gaussian.Information(_gtsam_information(kind, info))
        fg.add(gtsam.PriorFactorPose2(int(vid), cast(gtsam.Pose2, _to_gtsam(kind, pose)), noise))
    anchored = sorted(graph.fixed) if position_priors else _anchors(graph, set(pose_priors or {}))
    for vid in anchored:
        held = _to_gtsam(kind, graph.poses[vid])
        if isinstance(held, gtsam.Pose2):
            fg.add(gtsam.PriorFactorPose2(int(vid), held, gauge))
        else:
            fg.add(gtsam.PriorFactorPose3(int(vid), held, gauge))
    if position_priors:
        if kind != "SE3":
            raise ValueError("position priors need an SE3 graph")
        if not position_prior_sigma > 0:
            raise ValueError(f"position_prior_sigma must be positive, got {position_prior_sigma}")
        at = gtsam.noiseModel.Isotropic.Sigma(3, float(position_prior_sigma))
        for vid, xyz, arm in position_priors:
            if vid not in graph.poses:
                raise ValueError(f"position prior on vertex {vid}, which has no pose")
            if np.shape(xyz) != (3,) or np.shape(arm) != (3,):
                raise ValueError(
                    f"position prior on vertex {vid}: position and lever arm must be (3,)"
                )
            fg.add(
                gtsam.GPSFactorArm(
                    int(vid), np.asarray(xyz, dtype=float), np.asarray(arm, dtype=float), at
                )
            )

    if ground_prior_sigma_rad is not None and kind == "SE3":
        up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
        tilt = gtsam.noiseModel.Isotropic.Sigma(2, float(ground_prior_sigma_rad))
        for vid in graph.poses:
            fg.add(gtsam.AttitudeFactorPose3(int(vid), up, tilt, up))

    if attitude_priors and kind == "SE3":
        nav_up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
        for vid, body_up, sigma in attitude_priors:
            if vid not in graph.poses:
                raise ValueError(f"attitude prior on vertex {vid}, which has no pose")
            if np.shape(body_up) != (3,) or not sigma > 0:
                raise ValueError(
                    f"attitude prior on vertex {vid}: direction must be (3,), sigma positive"
                )
            model_up = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma))
            b = gtsam.Unit3(np.asarray(body_up, dtype=float))
            fg.add(gtsam.AttitudeFactorPose3(int(vid), nav_up, model_up, b))

    initial = _values(kind, graph.poses)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(float(relative_error_tol))
    optimizer = gtsam.LevenbergMarquardtOptimizer(fg, initial, params)

    initial_error = float(fg.error(initial))
    previous = initial_error
    converged = False
    # the same loop as gtsam's optimize(), written out so that we know why it stopped
    while optimizer.iterations() < max_iterations:
        try:
            optimizer.iterate()
        except RuntimeError as exc:
            raise EstimationError(f"pose-graph optimisation failed: {exc}") from exc
        current = float(optimizer.error())
        if not np.isfinite(current):
            break
        if gtsam.checkConvergence(params, previous, current):
            converged = True
            break
        previous = current

    result = optimizer.values()
    get = result.atPose2 if kind == "SE2" else result.atPose3
    poses = {vid: _from_gtsam(kind, get(int(vid))) for vid in graph.poses}
    return OptimizeResult(
        poses=poses,
        initial_error=initial_error,
        final_error=float(fg.error(result)),
        iterations=int(optimizer.iterations()),
        converged=converged,
    )


def chi2_per_edge(graph: PoseGraph, poses: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """(E,) squared whitened residual ``r^T Omega r`` of every edge of ``graph`` at ``poses``.

    ``poses`` defaults to ``graph.poses``; same kinds as the graph. Plain Gaussian models, no robust
    kernel, so a consistent edge averages about its dimension (3 for SE(2), 6 for SE(3)). Entries
    follow ``graph.edges``.
    """
    poses = graph.poses if poses is None else poses
    _check_graph(graph, poses)
    kind = graph.kind
    values = _values(kind, {v: poses[v] for v in {x for e in graph.edges for x in (e.i, e.j)}})
    out = np.empty(len(graph.edges))
    for k, e in enumerate(graph.edges):
        model = gtsam.noiseModel.Gaussian.Information(_gtsam_information(kind, e.information))
        out[k] = 2.0 * _between_factor(kind, e, model).error(values)
    return out
