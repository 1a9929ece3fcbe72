"""Working set of one reconstruction tile, bytes per halo voxel (the constant of the memory budget).

A synthetic room (tests/test_recon_tiles.py ``_room``: floor, two walls, a pipe, 5 mm range noise)
is fused into a grid and saved; a fresh process loads the grid, warms numba and open3d, and runs
what one tile runs (``grid.subset``, :func:`fit_surface`, :func:`outlier_mask`) on the whole grid
as one tile. The rise of the peak resident memory (``ru_maxrss`` and a 5 ms ``/proc`` sampler)
over the memory before, divided by the voxels, is the per-voxel working set that
``muqi_graph.recon.settings.TILE_BYTES_PER_VOXEL`` must cover.

    nice -n 10 .venv/bin/python -m bench.recon_tile_memory [--beams 6000000]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import ROOT, bench_command, write_results


def make(path: Path, beams: int) -> None:
    from muqi_graph.recon.fusion import fuse_points, grid_origin
    from tests.test_recon_tiles import _room

    (pts, org, _), _ = _room(n=beams)
    g = fuse_points(pts, org, np.ones(len(pts)), grid_origin(pts, 0.015), 0.015)
    np.savez(
        path,
        origin=g.origin,
        keys=g.keys,
        count=g.count,
        weight=g.weight,
        m1=g.m1,
        m2=g.m2,
        origin_sum=g.origin_sum,
    )


def measure(path: Path) -> dict:
    import gc

    from bench.soak import RssSampler
    from muqi_graph.recon.clean import fit_surface, outlier_mask
    from muqi_graph.recon.fusion import VoxelGrid
    from muqi_graph.recon.settings import TILE_BYTES_PER_VOXEL, ReconConfig

    z = np.load(path)
    g = VoxelGrid(
        z["origin"], 0.015, z["keys"], z["count"], z["weight"], z["m1"], z["m2"], z["origin_sum"]
    )
    cfg = ReconConfig()
    fit_surface(g.subset(np.arange(1000)), cfg)
    outlier_mask(np.random.default_rng(0).random((100, 3)), cfg)
    gc.collect()
    time.sleep(0.2)
    with RssSampler(0.005) as s:
        s.set("base")
        time.sleep(0.1)
        base = s.rss_mb()
        s.set("tile")
        sub = g.subset(np.arange(len(g)))
        fit = fit_surface(sub, cfg)
        outlier_mask(fit.points, cfg)
        s.set("end")
    peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, s.peaks["tile"])
    return {
        "voxels": len(g),
        "base_mb": base,
        "peak_mb": peak,
        "bytes_per_halo_voxel": (peak - base) * 2**20 / len(g),
        "model_bytes_per_halo_voxel": TILE_BYTES_PER_VOXEL,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beams", type=int, default=6_000_000)
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--make", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.make:
        make(args.make, args.beams)
        return
    if args.child:
        print(json.dumps(measure(args.child)))
        return
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "grid.npz"
        # each step in its own small process: a child forked from a big parent inherits its peak (ru_maxrss)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "bench.recon_tile_memory",
                "--make",
                str(path),
                "--beams",
                str(args.beams),
            ],
            check=True,
            cwd=ROOT,
        )
        out = subprocess.run(
            [sys.executable, "-m", "bench.recon_tile_memory", "--child", str(path)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        )
    r = json.loads(out.stdout.splitlines()[-1])
    print(
        f"{r['voxels']} voxels in one tile: memory {r['base_mb']:.0f} -> {r['peak_mb']:.0f} MB, "
        f"{r['bytes_per_halo_voxel']:.0f} B per halo voxel (model {r['model_bytes_per_halo_voxel']} B)"
    )
    print(
        f"wrote {write_results('recon_tile_memory', {'command': bench_command('recon_tile_memory'), **r})}"
    )


if __name__ == "__main__":
    main()
