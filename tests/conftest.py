"""Shared fixtures: short simulated missions recorded once per test session."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from muqi_graph.config import MuqiConfig, load_config, noise_free
from muqi_graph.io.route import Waypoint
from muqi_graph.mission.simulate import MissionSummary, run_mission
from muqi_graph.sim.world import load_world

SHARED = Path(__file__).resolve().parents[2] / "shared"


TEST_CRUISE_SPEED = 0.3
"""m/s: short test missions drive routes at the thesis' speed, so that seconds of simulation cover
metres (the survey default, ``controller.cruise_speed``, is slower; tests/test_config.py)."""


def short_config(duration: float = 10.0, seed: int = 0, **sections: dict) -> MuqiConfig:
    """Default config with a short duration, routes at ``TEST_CRUISE_SPEED`` (and optional section
    overrides)."""
    overrides: dict = {
        "sim": {"duration_s": duration, "seed": seed},
        "controller": {"cruise_speed": TEST_CRUISE_SPEED},
    }
    for k, v in sections.items():
        overrides.setdefault(k, {}).update(v)
    return load_config(overrides=overrides)


# a drive inside the thesis box: forward, back, and a quarter turn while the lidar nods
BOX_ROUTE = [
    Waypoint(0.24, 0.0),
    Waypoint(-0.24, 0.0),
    Waypoint(0.1, 0.0),
    Waypoint(0.0, 0.0, 1.5708),
]


@pytest.fixture(scope="session")
def box_static_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MissionSummary]:
    """Noise-free static nodding in the box, 12 s (more than one full nod)."""
    cfg = noise_free(short_config(12.0))
    out = tmp_path_factory.mktemp("box_static") / "bag"
    return out, run_mission(cfg, load_world("box"), [], out)


@pytest.fixture(scope="session")
def box_drive_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MissionSummary]:
    """Noise-free drive in the box while the tilt sweeps."""
    cfg = noise_free(
        short_config(30.0, tilt={"speed_deg_s": 40.0}, controller={"waypoint_tolerance": 0.02})
    )
    out = tmp_path_factory.mktemp("box_drive") / "bag"
    return out, run_mission(cfg, load_world("box"), BOX_ROUTE, out)


@pytest.fixture(scope="session")
def corridor_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MissionSummary]:
    """Default noise, 8 s along the corridor."""
    out = tmp_path_factory.mktemp("corridor") / "bag"
    return out, run_mission(short_config(8.0), load_world("corridor"), None, out)


def simulated_sweeps(cfg: MuqiConfig, world: str, out: Path) -> tuple[Any, list[Any]]:
    """Simulate ``world`` (a built-in name) with ``cfg`` into the bag folder ``out``; its mission
    (``backend.ingest.MissionData``) and its sweeps, assembled as ``muqi process`` does."""
    from muqi_graph.backend.ingest import read_mission
    from muqi_graph.backend.sweeps import assemble_sweeps

    run_mission(cfg, load_world(world), None, out)
    m = read_mission(out)
    T_bm = m.static_tf[("base_link", "tilt_motor")]
    d = m.static_tf[("tilt_link", "laser")][2, 3]
    sweeps, _ = assemble_sweeps(m, T_bm, d, cfg.sweeps)
    return m, sweeps
