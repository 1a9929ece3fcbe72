"""Recording an exploration: the mission recorder plus the PF SLAM's outputs.

On top of :class:`~muqi_graph.frontend.recorder.MissionRecorder`'s topics: ``/map``
(nav_msgs/OccupancyGrid, frame ``map``, every ``nav.map_period_s``; -1 unknown, 0 free, 100
occupied, values in between from the log-odds), ``/pf/pose``
(geometry_msgs/PoseWithCovarianceStamped, frame ``map``, at every scan the filter used, with the
particles' covariance), and ``map -> odom`` on ``/tf`` at the same instants.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from muqi_graph.config import MuqiConfig
from muqi_graph.frontend.nav.explorer import ExplorerHooks
from muqi_graph.frontend.pf.online import OnlineSlam
from muqi_graph.frontend.recorder import FRAME_ODOM, TF_TOPIC, MissionRecorder
from muqi_graph.geometry import quat_from_yaw
from muqi_graph.hardware.interface import Reading
from muqi_graph.io import cdr
from muqi_graph.io import ros_messages as rm

FRAME_MAP = "map"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"


def occupancy_values(lo: np.ndarray) -> np.ndarray:
    """int8 OccupancyGrid data of a log-odds grid (rows = y): -1 unknown, else round(100 p)."""
    p = 1.0 - 1.0 / (1.0 + np.exp(np.clip(lo, -60.0, 60.0).astype(np.float32)))
    out = np.rint(100.0 * p).astype(np.int8)
    out[lo == 0] = -1
    return out


class ExplorationRecorder(MissionRecorder, ExplorerHooks):
    """Mission recorder that is also the explorer's hooks."""

    def __init__(
        self,
        config: MuqiConfig,
        out: str | Path,
        *,
        overwrite: bool = False,
        map_topic: str = "/map",
        pose_topic: str = "/pf/pose",
    ) -> None:
        super().__init__(config, out, overwrite=overwrite)
        self.map_topic = map_topic
        self.pose_topic = pose_topic
        self.writer.add_topic(map_topic, OCCUPANCY_GRID)
        self.writer.add_topic(pose_topic, POSE_COV)

    # -- ExplorerHooks -------------------------------------------------------------------------
    def reading(self, reading: Reading) -> None:
        """Record every robot reading on its topic, as a route mission does."""
        self.record(reading)

    def command(
        self, t: float, v: float, w: float
    ) -> None:  # same signature as MissionRecorder.command
        """Record the command sent at ``t`` (``v`` m/s, ``w`` rad/s) on the command topic."""
        super().command(t, v, w)

    def event(self, t: float, kind: str, data: dict | None = None) -> None:
        """Record an explorer event (goal, loop closure, stop, ...) as JSON on the events topic."""
        super().event(t, kind, data)

    def scan_update(self, t: float, slam: OnlineSlam) -> None:
        """Write the PF pose with its covariance (frame map) and ``map -> odom`` on /tf at ``t``."""
        x, y, yaw = slam.pose()
        cov = slam.covariance()
        c36 = np.zeros(36)
        c36[[0, 1, 6, 7]] = cov[:2, :2].ravel()
        c36[35] = cov[2, 2]
        c36[5] = c36[30] = cov[0, 2]
        c36[11] = c36[31] = cov[1, 2]
        ts = rm._t
        stamp = self.ns(t)
        q = quat_from_yaw(yaw)
        pose = ts("geometry_msgs/msg/Pose")(
            position=ts("geometry_msgs/msg/Point")(x=x, y=y, z=0.0),
            orientation=ts("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        msg = ts(POSE_COV)(
            header=rm.header(stamp, FRAME_MAP),
            pose=ts("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=c36),
        )
        self._write(self.pose_topic, t, msg)
        mx, my, myaw = (float(v) for v in slam.T_map_odom)
        self._write_raw(
            TF_TOPIC,
            t,
            cdr.tf_single(stamp, FRAME_MAP, FRAME_ODOM, (mx, my, 0.0), quat_from_yaw(myaw)),
        )

    def map_update(self, t: float, slam: OnlineSlam) -> None:
        """Write the best particle's map as an OccupancyGrid (frame map) at mission time ``t``."""
        lo, x0, y0 = slam.dense_map()
        ts = rm._t
        stamp = self.ns(t)
        H, W = lo.shape
        info = ts("nav_msgs/msg/MapMetaData")(
            map_load_time=rm.stamp(stamp),
            resolution=float(slam.cfg.cell),
            width=int(W),
            height=int(H),
            origin=ts("geometry_msgs/msg/Pose")(
                position=ts("geometry_msgs/msg/Point")(x=float(x0), y=float(y0), z=0.0),
                orientation=ts("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        msg = ts(OCCUPANCY_GRID)(
            header=rm.header(stamp, FRAME_MAP), info=info, data=occupancy_values(lo).ravel()
        )
        self._write(self.map_topic, t, msg)
