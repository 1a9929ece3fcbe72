"""2D plan: a horizontal slice of the cloud as an occupancy image (PNG, and PGM + YAML for
map_server).

Cells (``plan_resolution``) holding a cloud point within ``plan_height +- plan_thickness / 2`` are
occupied; cells whose floor was seen (a point below ``plan_floor_max_z``) and that are not
occupied are free; the rest is unknown. Heights are z of the cloud's frame, whose z = 0 is the
floor the robot drove on (odom and the simulator's world frame both are).

The PGM is what ROS map_server (``nav2_map_server``, ``map_server`` of ROS 1) reads with
``negate: 0``: it computes ``p = (255 - value) / 255`` and calls a cell occupied when
``p > occupied_thresh`` and free when ``p < free_thresh``. We write occupied = 0 (p = 1),
free = 254 (p = 0.004) and unknown = 205 (p = 0.196, between the default thresholds 0.196 and
0.65). Row 0 of the image is the top (largest y); ``origin`` is the lower-left corner of the
lower-left pixel, ``[x, y, yaw]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from muqi_graph.io.atomic import atomic_path
from muqi_graph.recon.settings import ReconConfig

OCCUPIED, FREE, UNKNOWN = 0, 254, 205


@dataclass
class Plan:
    """``image`` (H, W) uint8 (row 0 = top), ``origin`` (x, y) m of the lower-left corner,
    ``resolution`` m/pixel."""

    image: np.ndarray
    origin: tuple[float, float]
    resolution: float

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the pixel holding world point (x, y)."""
        col = int(np.floor((x - self.origin[0]) / self.resolution))
        row = self.image.shape[0] - 1 - int(np.floor((y - self.origin[1]) / self.resolution))
        return row, col


def make_plan(points: np.ndarray, cfg: ReconConfig | None = None) -> Plan:
    """Rasterise the slice of ``points`` (P, 3) at ``cfg.plan_height``."""
    cfg = cfg or ReconConfig()
    res = cfg.plan_resolution
    z = points[:, 2]
    sl = np.abs(z - cfg.plan_height) <= cfg.plan_thickness / 2
    fl = z <= cfg.plan_floor_max_z
    used = points[sl | fl, :2]
    if len(used) == 0:
        used = points[:, :2] if len(points) else np.zeros((1, 2))
    lo = np.floor((used.min(axis=0) - cfg.plan_margin) / res) * res
    hi = used.max(axis=0) + cfg.plan_margin
    w, h = (np.ceil((hi - lo) / res).astype(int) + 1).tolist()
    img = np.full((h, w), UNKNOWN, dtype=np.uint8)

    def cells(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.floor((p[:, :2] - lo) / res).astype(int)
        c[:, 0] = np.clip(c[:, 0], 0, w - 1)
        c[:, 1] = np.clip(c[:, 1], 0, h - 1)
        return h - 1 - c[:, 1], c[:, 0]

    img[cells(points[fl])] = FREE
    img[cells(points[sl])] = OCCUPIED
    return Plan(img, (float(lo[0]), float(lo[1])), float(res))


def write_pgm(path: str | Path, image: np.ndarray) -> None:
    """Binary PGM (P5, maxval 255)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(f"P5\n# muqi_graph plan\n{image.shape[1]} {image.shape[0]}\n255\n".encode("ascii"))
        f.write(np.ascontiguousarray(image, dtype=np.uint8).tobytes())


def map_yaml(image_name: str, plan: Plan, cfg: ReconConfig) -> str:
    """map_server YAML text for ``image_name`` (relative to the YAML's folder)."""
    return (
        f"image: {image_name}\n"
        f"mode: trinary\n"
        f"resolution: {plan.resolution:.6f}\n"
        f"origin: [{plan.origin[0]:.6f}, {plan.origin[1]:.6f}, 0.0]\n"
        f"negate: 0\n"
        f"occupied_thresh: {cfg.plan_occupied_thresh}\n"
        f"free_thresh: {cfg.plan_free_thresh}\n"
    )


def write_plan(pgm_path: str | Path, plan: Plan, cfg: ReconConfig | None = None) -> list[Path]:
    """Write ``X.pgm``, ``X.yaml`` (map_server) and ``X.png`` (same pixels); returns the paths."""
    from PIL import Image

    cfg = cfg or ReconConfig()
    pgm = Path(pgm_path).with_suffix(".pgm")
    yml, png = pgm.with_suffix(".yaml"), pgm.with_suffix(".png")
    write_pgm(pgm, plan.image)
    with atomic_path(yml) as tmp:
        tmp.write_text(map_yaml(pgm.name, plan, cfg), encoding="ascii")
    with atomic_path(png) as tmp:
        Image.fromarray(plan.image, mode="L").save(tmp, format="PNG")
    return [pgm, yml, png]
