"""The plan's PGM and YAML are what map_server reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from muqi_graph.recon.plan import FREE, OCCUPIED, UNKNOWN, make_plan, write_plan
from muqi_graph.recon.settings import ReconConfig


def _room() -> np.ndarray:
    """Floor 0 < x < 4, 0 < y < 3 (z = 0) and walls around it, 0 to 2 m high, 1 cm spacing."""
    g = np.arange(0, 4.0, 0.02)
    h = np.arange(0, 3.0, 0.02)
    fx, fy = np.meshgrid(g, h)
    floor = np.column_stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)])
    z = np.arange(0, 2.0, 0.02)
    walls = []
    for x in (0.0, 4.0):
        yy, zz = np.meshgrid(h, z)
        walls.append(np.column_stack([np.full(yy.size, x), yy.ravel(), zz.ravel()]))
    for y in (0.0, 3.0):
        xx, zz = np.meshgrid(g, z)
        walls.append(np.column_stack([xx.ravel(), np.full(xx.size, y), zz.ravel()]))
    return np.vstack([floor] + walls)


def test_pgm_yaml_as_map_server_reads_them(tmp_path: Path) -> None:
    cfg = ReconConfig()
    plan = make_plan(_room(), cfg)
    pgm, yml, png = write_plan(tmp_path / "plan.pgm", plan, cfg)
    data = pgm.read_bytes()
    # header: P5, width height, maxval 255 (comments allowed), then W*H bytes
    tokens = [
        t for line in data.split(b"\n")[:4] if not line.startswith(b"#") for t in line.split()
    ]
    assert tokens[0] == b"P5" and int(tokens[3]) == 255
    w, h = int(tokens[1]), int(tokens[2])
    assert (h, w) == plan.image.shape
    assert data.endswith(plan.image.tobytes()) and len(data) - len(plan.image.tobytes()) < 64
    meta = yaml.safe_load(yml.read_text())
    assert set(meta) == {
        "image",
        "mode",
        "resolution",
        "origin",
        "negate",
        "occupied_thresh",
        "free_thresh",
    }
    assert meta["image"] == "plan.pgm" and (tmp_path / meta["image"]).is_file()
    assert (
        meta["resolution"] == cfg.plan_resolution
        and meta["negate"] == 0
        and len(meta["origin"]) == 3
    )
    # map_server's trinary rule: p = (255 - v) / 255; occupied if p > occ, free if p < free
    p = (255 - plan.image.astype(float)) / 255
    occ = p > meta["occupied_thresh"]
    free = p < meta["free_thresh"]
    assert np.array_equal(occ, plan.image == OCCUPIED) and np.array_equal(free, plan.image == FREE)
    assert np.all((plan.image == UNKNOWN) == (~occ & ~free))
    # a wall point is occupied, the room's middle free, outside unknown; origin = lower-left corner
    assert plan.image[plan.cell_of(0.0, 1.5)] == OCCUPIED
    assert plan.image[plan.cell_of(2.0, 1.5)] == FREE
    assert plan.image[plan.cell_of(-0.3, 1.5)] == UNKNOWN
    ox, oy = meta["origin"][:2]
    assert plan.cell_of(ox + 0.01, oy + 0.01) == (h - 1, 0)
    assert np.array_equal(np.asarray(Image.open(png)), plan.image)
    assert np.array_equal(np.asarray(Image.open(pgm)), plan.image)
