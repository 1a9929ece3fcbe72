"""Acceptance: with all noise off, every valid beam of a recording, placed with the recorded tilt,
odometry and /tf_static extrinsics, lies on a box wall (or on the robot's own body) within 1 mm.
This proves per-beam timing end to end: simulator -> bag -> offline beam placement."""

from pathlib import Path

import numpy as np

from muqi_graph.backend.beams import interpolate_poses, place_beams
from muqi_graph.backend.ingest import read_mission
from muqi_graph.geometry import planar_pose

TOL = 1e-3  # m
BOX = dict(x=0.44, y=0.255, z_top=0.60)
BODY_R, BODY_H = 0.177, 0.12


def residuals(bag: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """Distance of each placed beam to the nearest true surface; also which are body hits."""
    m = read_mission(bag)
    T_base_motor = m.static_tf[("base_link", "tilt_motor")]
    d = m.static_tf[("tilt_link", "laser")][2, 3]
    start = next(e for e in m.events if e["kind"] == "mission_start")["start_pose"]
    T_world_odom = planar_pose(*start)
    beams = place_beams(m.scans, m.odom, m.tilt_t, m.tilt, T_base_motor, d)
    p = beams.points @ T_world_odom[:3, :3].T + T_world_odom[:3, 3]
    to_box = np.min(
        np.abs(
            np.stack(
                [
                    p[:, 0] - BOX["x"],
                    p[:, 0] + BOX["x"],
                    p[:, 1] - BOX["y"],
                    p[:, 1] + BOX["y"],
                    p[:, 2],
                    p[:, 2] - BOX["z_top"],
                ],
                axis=1,
            )
        ),
        axis=1,
    )
    R, t = interpolate_poses(m.odom, beams.t)
    pb = np.einsum("pji,pj->pi", R, beams.points - t)  # back into base_link at each beam's time
    radial = np.hypot(pb[:, 0], pb[:, 1])
    to_top = np.where(radial <= BODY_R + TOL, np.abs(pb[:, 2] - BODY_H), np.inf)
    to_side = np.where(pb[:, 2] <= BODY_H + TOL, np.abs(radial - BODY_R), np.inf)
    to_body = np.minimum(to_top, to_side)
    return np.minimum(to_box, to_body), to_body < TOL, len(m.scans.t)


def test_static_nodding_beams_lie_on_the_box(box_static_bag) -> None:
    bag, summary = box_static_bag
    err, on_body, n_scans = residuals(bag)
    assert n_scans == 120 and len(err) > 30000
    assert err.max() < TOL
    assert 0 < on_body.mean() < 0.5  # the body is seen at steep tilts, the walls everywhere else


def test_beams_lie_on_the_box_while_driving_and_nodding(box_drive_bag) -> None:
    bag, summary = box_drive_bag
    assert summary.route_completed and summary.collisions == 0 and summary.distance_m > 0.5
    err, _, _ = residuals(bag)
    assert err.max() < TOL


def test_a_single_pose_per_scan_would_not_pass(box_drive_bag) -> None:
    """The check has teeth: placing each scan with the pose and tilt of its first beam (as the
    thesis did) breaks the 1 mm bound while the robot moves and the lidar nods."""
    bag, _ = box_drive_bag
    m = read_mission(bag)
    m.scans.time_increment = 0.0  # every beam at its scan's stamp
    T_base_motor = m.static_tf[("base_link", "tilt_motor")]
    beams = place_beams(
        m.scans, m.odom, m.tilt_t, m.tilt, T_base_motor, m.static_tf[("tilt_link", "laser")][2, 3]
    )
    p = beams.points
    to_box = np.min(
        np.abs(
            np.stack(
                [
                    p[:, 0] - 0.44,
                    p[:, 0] + 0.44,
                    p[:, 1] - 0.255,
                    p[:, 1] + 0.255,
                    p[:, 2],
                    p[:, 2] - 0.6,
                ],
                axis=1,
            )
        ),
        axis=1,
    )
    assert np.percentile(to_box, 99) > 5 * TOL
