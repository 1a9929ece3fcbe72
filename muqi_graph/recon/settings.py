"""Settings of the reconstruction (beams + trajectory -> surveyor's cloud, mesh and plan).

Nested in the root configuration as ``recon``. Units are SI (m, s); angles in degrees only where
the field name ends in ``_deg``. The defaults are physical, not fitted to a ground truth:

* the range-noise model is the RPLidar A2's (0.5 % of range up to 3 m, 1 % beyond; the same
  figures as ``lidar`` in the simulator), and every beam is weighted by the inverse of its
  variance in the voxel means and surface fits;
* the voxel (1.5 cm) is a few times below the noise of a beam at 3 m (1.5 cm) and of the
  features a surveyor wants (10 cm pipes, 8 cm cable trays), so the grid does not blur them;
* the local surface fit (``smooth_radius`` 6 cm) averages the ~50-500 beams around each voxel
  down to millimetres of noise while staying below the curvature of a 10 cm pipe; it only
  projects where the neighbourhood is flat: the beams' rms distance to the plane may exceed their
  range noise by at most 5 mm (``smooth_max_residual``, the noise of one beam at 1 m), so edges,
  corners and pipes keep their raw, unbiased voxel means instead of being pulled onto a plane
  fitted across the corner (figures: docs/decisions/bounded-reconstruction-memory.md).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class ReconConfig(BaseModel):
    """Voxel fusion, cleaning, normals, meshing and the 2D plan."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    # -- fusion ----------------------------------------------------------------------------
    voxel_size: float = Field(
        0.015,
        gt=0,
        description="edge of the fusion voxel, m; one output point per occupied voxel",
    )
    range_noise_near: float = Field(
        0.005, ge=0, description="range std / range below the knee (RPLidar A2); weights 1/sigma^2"
    )
    range_noise_far: float = Field(0.01, ge=0, description="range std / range above the knee")
    range_noise_knee: float = Field(3.0, gt=0, description="m")
    range_noise_floor: float = Field(
        0.001, gt=0, description="smallest range std used for weights, m (keeps close beams finite)"
    )
    min_range: float = Field(0.15, ge=0, description="beams shorter than this are dropped, m")
    max_range: float = Field(6.0, gt=0, description="beams longer than this are dropped, m")
    chunk_beams: int = Field(
        2_000_000, ge=1000, description="beams placed and fused per chunk (bounds peak memory)"
    )

    # -- robot body ------------------------------------------------------------------------
    body_filter: bool = Field(
        True,
        description="drop beams that end on the robot itself (in base_link at the beam's time)",
    )
    body_radius: float = Field(
        0.177, ge=0, description="radius of the body cylinder about base_link's z axis, m"
    )
    body_height: float = Field(0.12, ge=0, description="top of the body above base_link, m")
    body_bottom: float = Field(-0.05, description="bottom of the body cylinder in base_link, m")
    body_margin: float = Field(
        0.01,
        ge=0,
        description="grow the cylinder by this for the noise of close beams (sigma ~1 mm at "
        "0.2 m), m",
    )
    extra_body_boxes: list[tuple[float, float, float, float, float, float]] = Field(
        default_factory=list,
        description="more self-hit boxes in base_link: (xmin, ymin, zmin, xmax, ymax, zmax), m",
    )

    # -- cleaning --------------------------------------------------------------------------
    min_voxel_count: int = Field(1, ge=1, description="voxels with fewer beams are dropped")
    statistical_outlier: bool = Field(
        False,
        description="open3d statistical outlier removal; off by default: judging by neighbour "
        "distance, it removes the real but sparse far ceilings of a nodding lidar",
    )
    statistical_neighbors: int = Field(20, ge=2, description="neighbours of the statistical filter")
    statistical_std_ratio: float = Field(
        3.0, gt=0, description="drop points whose mean neighbour distance is > mean + ratio * std"
    )
    radius_outlier: bool = Field(
        True, description="radius outlier removal (open3d's remove_radius_outlier rule)"
    )
    radius_outlier_radius: float = Field(
        0.10,
        gt=0,
        description="m: the A2's 1 deg beam spacing at 5.7 m, so a point on a "
        "single scan line at the range limit still has its two scan neighbours",
    )
    radius_outlier_min_points: int = Field(
        3,
        ge=1,
        description="a point is kept when more than this many points (itself included) lie "
        "within the radius (open3d's rule: 3 = the point and 3 others)",
    )
    cluster_filter: bool = Field(
        True, description="drop small isolated clusters (26-connectivity on a coarse grid)"
    )
    cluster_cell: float = Field(0.10, gt=0, description="cell of the connectivity grid, m")
    cluster_min_points: int = Field(200, ge=1, description="clusters with fewer voxels are dropped")

    # -- surface fit / normals ---------------------------------------------------------------
    smooth: bool = Field(
        True, description="project each voxel mean onto the weighted plane of the beams around it"
    )
    smooth_radius: float = Field(
        0.06, gt=0, description="half-size of the neighbourhood of the plane fit, m"
    )
    smooth_max_residual: float = Field(
        0.005,
        gt=0,
        description="project only where the beams' rms distance to the fitted plane, beyond "
        "their range noise, is below this (not at edges, corners, pipes), m",
    )
    smooth_noise_allowance: float = Field(
        2.0,
        ge=0,
        description="the beams' variance about the plane may exceed their range noise by this "
        "many of its own standard deviations (noise^2 sqrt(2 / N) for N beams) before "
        "smooth_max_residual applies (0: none; with far, noisy beams the scatter alone exceeds "
        "the residual)",
    )
    smooth_iterations: int = Field(
        2, ge=1, le=10, description="plane fits per voxel, each at the previous projection"
    )
    smooth_min_beams: int = Field(
        10, ge=3, description="fewer beams in the neighbourhood: no projection"
    )
    smooth_scales: list[float] = Field(
        default_factory=lambda: [1.0, 2.0],
        min_length=1,
        description="neighbourhoods tried, in units of smooth_radius, smallest first: the next "
        "where a fit is not accepted or not precise enough (smooth_target_std)",
    )
    smooth_target_std: float = Field(
        0.003,
        gt=0,
        description="a fit whose plane is known to within this std (from the beams' range noise "
        "and count) is final; else the next, wider neighbourhood is tried, m",
    )
    normals: str = Field(
        "moments",
        pattern="^(moments|open3d)$",
        description="moments: weighted PCA of the beams (the plane fit); open3d: "
        "estimate_normals on the voxel cloud",
    )
    normal_neighbors: int = Field(30, ge=3, description="k of open3d's normal estimation")

    # -- tiles and memory --------------------------------------------------------------------
    tile_size: float = Field(
        20.0,
        ge=0,
        description="surface fit, normals and outlier filter per xy tile of this edge, m, each "
        "with its halo and freed before the next; 0 = one piece",
    )
    tile_margin: float = Field(
        0.5,
        ge=0.35,
        description="halo of every tile, m: the plane fit reaches ~0.25 m and the radius "
        "filter 0.1 m beyond a voxel, so the core's voxels come out as without tiles",
    )
    tile_max_voxels: int = Field(
        1_000_000,
        ge=1000,
        description="a tile whose halo holds more voxels is split in four (down to 2 x "
        "tile_margin), so a tile's work stays bounded where laps pile up",
    )
    memory_budget_mb: float = Field(
        0.0,
        ge=0,
        description="peak memory beyond the mission's beams, MB: caps the voxels per tile and "
        "refuses when the site's voxels alone cannot fit; 0 = no budget",
    )

    # -- mesh ------------------------------------------------------------------------------
    mesh: bool = Field(True, description="build a mesh")
    mesh_method: str = Field(
        "sdf",
        pattern="^(sdf|poisson|ball_pivoting)$",
        description="sdf: the cloud's oriented points splatted as a signed distance onto a sparse "
        "grid, surface nets (muqi_graph/recon/mesh.py); screened Poisson; or ball pivoting",
    )
    mesh_resolution: float = Field(
        0.03,
        gt=0,
        description="mesh cell, m: the sdf grid's cell; Poisson's finest cell (sets the octree "
        "depth from the cloud's extent)",
    )
    mesh_kernel_cells: int = Field(
        2,
        ge=1,
        le=4,
        description="sdf: each point's tent reaches this many cells, so the surface bridges "
        "gaps between scan lines up to about twice this many cells and stays within it of the "
        "cloud",
    )
    poisson_max_depth: int = Field(
        11, ge=5, le=14, description="upper bound of the Poisson octree depth"
    )
    mesh_tile_size: float = Field(
        20.0,
        ge=0,
        description="Poisson per xy tile of this edge, m (bounds the octree by the tile, not the "
        "site); 0 = one piece",
    )
    mesh_tile_overlap: float = Field(
        1.0, ge=0, description="points from this far around a tile join its Poisson solve, m"
    )
    poisson_scale: float = Field(1.1, gt=1.0, description="Poisson bounding-cube scale")
    density_trim_quantile: float = Field(
        0.02,
        ge=0,
        lt=1,
        description="drop mesh vertices whose Poisson density is below this quantile",
    )
    support_distance: float = Field(
        0.04,
        gt=0,
        description="drop mesh vertices farther than this from the cloud (unsupported surface), "
        "m; it trades the mesh's completeness for its error tails (figures: docs/hardening.md, "
        "Reconstruction speed; Poisson was run with 5 cm)",
    )
    min_component_fraction: float = Field(
        0.01,
        ge=0,
        le=1,
        description="keep connected mesh components with at least this fraction of the triangles",
    )
    ball_radii: tuple[float, ...] = Field((0.02, 0.04, 0.08), description="ball pivoting radii, m")

    # -- plan ------------------------------------------------------------------------------
    plan_height: float = Field(
        1.0,
        description="height of the horizontal slice above the floor (z = 0 of the cloud's "
        "frame), m",
    )
    plan_thickness: float = Field(
        0.10, gt=0, description="full thickness of the slice (1.0 m +- 5 cm), m"
    )
    plan_resolution: float = Field(
        0.05, gt=0, description="m per pixel of the plan (map_server resolution)"
    )
    plan_floor_max_z: float = Field(
        0.10,
        gt=0,
        description="points below this height are floor; a seen floor cell is free in the plan, m",
    )
    plan_margin: float = Field(
        0.5, ge=0, description="border around the cloud's extent in the plan, m"
    )
    plan_occupied_thresh: float = Field(0.65, gt=0, lt=1, description="map_server occupied_thresh")
    plan_free_thresh: float = Field(0.196, gt=0, lt=1, description="map_server free_thresh")

    @model_validator(mode="after")
    def _check(self) -> ReconConfig:
        if self.min_range >= self.max_range:
            raise ValueError("recon.min_range must be below recon.max_range")
        if self.plan_free_thresh >= self.plan_occupied_thresh:
            raise ValueError("recon.plan_free_thresh must be below recon.plan_occupied_thresh")
        if self.tile_size and self.tile_margin * 2 >= self.tile_size:
            raise ValueError("recon.tile_margin must be below half of recon.tile_size")
        if any(b <= a for a, b in zip(self.smooth_scales, self.smooth_scales[1:])) or (
            self.smooth_scales[0] <= 0
        ):
            raise ValueError("recon.smooth_scales must be positive and increasing")
        # a plane fit reaches 2.5 cells of smooth_radius * scale / 1.5 beyond its voxel
        reach = 2.5 / 1.5 * self.smooth_radius * self.smooth_scales[-1] + self.radius_outlier_radius
        if self.tile_size and self.tile_margin < reach:
            raise ValueError(
                f"recon.tile_margin must cover the widest plane fit and the radius filter "
                f"({reach:.2f} m with these smooth_radius, smooth_scales, radius_outlier_radius)"
            )
        if self.body_bottom >= self.body_height:
            raise ValueError("recon.body_bottom must be below recon.body_height")
        return self

    def range_sigma(self, r):  # noqa: ANN001, ANN201 - numpy in, numpy out
        """Range std (m) of beams of range ``r`` (m) under the noise model."""
        import numpy as np

        r = np.asarray(r, dtype=np.float64)
        s = np.where(
            r <= self.range_noise_knee, self.range_noise_near * r, self.range_noise_far * r
        )
        return np.maximum(s, self.range_noise_floor)


# Memory model of the tiled reconstruction, bytes (measured with bench/recon_memory.py; see
# docs/decisions/bounded-reconstruction-memory.md).
# the fused grid: keys, count, weight, m1 (3), m2 (6), origin sum (3), 8 B each
GRID_BYTES_PER_VOXEL = 120
POINT_BYTES = 80  # one output point: xyz, normal, sensor (float64), count (int32)
# working set of one tile per halo voxel (bench/recon_tile_memory.py measured 494 B)
TILE_BYTES_PER_VOXEL = 800
BASE_MB = 300.0  # interpreter, numpy, open3d, numba


def tile_max_voxels(cfg: ReconConfig, voxels: int) -> int:
    """Most voxels a tile's halo may hold: ``tile_max_voxels``, or fewer under ``memory_budget_mb``.

    Raises:
        ConfigError: even a tile of no voxels would not fit beside the grid of ``voxels``.
    """
    from muqi_graph.errors import ConfigError

    if cfg.memory_budget_mb <= 0:
        return cfg.tile_max_voxels
    fixed = BASE_MB * 2**20 + voxels * (GRID_BYTES_PER_VOXEL + POINT_BYTES)
    room = cfg.memory_budget_mb * 2**20 - fixed
    if room < 1000 * TILE_BYTES_PER_VOXEL:
        raise ConfigError(
            f"recon.memory_budget_mb {cfg.memory_budget_mb:g}: the site's {voxels} voxels need "
            f"{fixed / 2**20:.0f} MB before any tile ({BASE_MB:g} MB + "
            f"{GRID_BYTES_PER_VOXEL + POINT_BYTES} B per voxel); raise the budget or coarsen "
            "recon.voxel_size"
        )
    return int(min(cfg.tile_max_voxels, room // TILE_BYTES_PER_VOXEL))
