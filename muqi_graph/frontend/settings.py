"""Settings of the online side's route follower (polar controller) and mission recorder."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from muqi_graph.hardware.settings import Section


class ControllerConfig(Section):
    """Siegwart polar controller: v = k_rho rho, w = k_alpha alpha + k_beta beta; thesis 2.2.2."""

    k_rho: float = Field(1.0, gt=0)
    k_alpha: float = Field(3.0, gt=0)
    k_beta: float = Field(-1.5, lt=0)
    cruise_speed: float = Field(
        0.1,
        gt=0,
        description="speed limit on a survey route, m/s; 0.1 so the nodding lidar samples a "
        "drift's walls densely (the thesis drove at 0.3; see bench/recon_accuracy.py)",
    )
    waypoint_tolerance: float = Field(
        0.15, gt=0, description="distance at which a pass-through waypoint counts as reached, m"
    )
    goal_tolerance: float = Field(0.01, gt=0, description="final position tolerance, m")
    heading_tolerance_deg: float = Field(1.0, gt=0, description="final heading tolerance, deg")
    pose_source: Literal["ground_truth", "odometry"] = Field(
        "ground_truth",
        description="what the route follower steers on in simulation: ground_truth (stands in "
        "for the PF SLAM's pose) or odometry (blind on the wheels, drifts into walls)",
    )
    stop_on_sensor_fault: bool = Field(
        True,
        description="stop while the lidar is silent or the nodding mount is "
        "stalled, go on when it is back (frontend/monitor.py)",
    )
    scan_timeout_s: float = Field(
        0.5, gt=0, description="longest gap between scans before the robot stops, s"
    )
    tilt_timeout_s: float = Field(
        0.5,
        gt=0,
        description="longest time without a tilt step while nodding before the robot stops, s",
    )


class RecorderConfig(Section):
    """Mission bag: ROS 2, MCAP storage, standard message types (design.md)."""

    odom_rate_hz: float = Field(
        50.0, gt=0, description="wheel odometry and odom->base_link tf (Kobuki feedback rate)"
    )
    ground_truth_rate_hz: float = Field(50.0, gt=0)
    flush_interval_s: float = Field(
        1.0,
        gt=0,
        description="mission seconds between chunk flushes; a killed recording loses at most this",
    )
    scan_topic: str = "/scan"
    tilt_topic: str = "/tilt"
    odom_topic: str = "/odom"
    cmd_vel_topic: str = "/cmd_vel"
    ground_truth_topic: str = "/ground_truth/odom"
    events_topic: str = "/muqi/events"
    record_ground_truth: bool = True
    start_time_ns: int = Field(
        1_767_225_600_000_000_000,
        ge=0,
        description="stamp of mission time 0 in the bag, ns since the epoch (fixed so the same "
        "seed gives the same bag)",
    )
