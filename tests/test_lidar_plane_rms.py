"""Per-plane RMS of a cloud against a true mesh (eval/map_metrics.py), for the standing rig's
"every wall within 1 cm" (docs/foreign-bags.md)."""

from __future__ import annotations

import numpy as np

from muqi_graph.eval.map_metrics import MeshScene, evaluate_map, plane_rms, triangle_planes


def _box(lx: float, ly: float, lz: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed box [0, lx] x [0, ly] x [0, lz]: 8 vertices, 12 triangles."""
    v = np.array([[x, y, z] for x in (0, lx) for y in (0, ly) for z in (0, lz)], dtype=float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tri = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.asarray(tri)


def test_a_box_has_six_planes() -> None:
    label, normals, offsets = triangle_planes(*_box(5.0, 4.0, 2.5))
    assert len(normals) == 6 and sorted(np.bincount(label).tolist()) == [2] * 6
    assert np.allclose(np.sort(np.abs(offsets)), [0, 0, 0, 2.5, 4.0, 5.0])


def test_each_wall_gets_its_own_rms() -> None:
    rng = np.random.default_rng(0)
    v, tri = _box(5.0, 4.0, 2.5)
    scene = MeshScene(v, tri)
    n = 2000
    y, z = rng.uniform(0.5, 3.5, n), rng.uniform(0.5, 2.0, n)
    x, z2 = rng.uniform(0.5, 4.5, n), rng.uniform(0.5, 2.0, n)
    west = np.c_[rng.normal(0.0, 0.003, n), y, z]  # x = 0, 3 mm
    east = np.c_[5.0 + rng.normal(0.0, 0.02, n), y, z]  # x = 5, 2 cm
    south = np.c_[x, rng.normal(0.0, 0.005, n), z2]  # y = 0, 5 mm
    floor = np.c_[x, y, rng.normal(0.0, 0.001, n)]
    pts = np.concatenate([west, east, south, floor])
    planes = plane_rms(pts, scene, min_points=500)
    assert len(planes) == 4
    by = {
        (p["kind"], round(abs(p["offset_m"]), 1), int(np.argmax(np.abs(p["normal"])))): p
        for p in planes
    }
    assert abs(by[("wall", 0.0, 0)]["rms_m"] - 0.003) < 0.0005
    assert abs(by[("wall", 5.0, 0)]["rms_m"] - 0.02) < 0.002
    assert abs(by[("wall", 0.0, 1)]["rms_m"] - 0.005) < 0.0007
    assert by[("floor", 0.0, 2)]["points"] == n
    fig = evaluate_map(pts, scene, samples=2000).figures
    assert abs(fig["worst_wall_rms_m"] - 0.02) < 0.002
    # too few points on a plane: not reported
    assert plane_rms(west[:100], scene, min_points=500) == []


def test_a_rock_surface_stops_at_the_plane_cap() -> None:
    # a rough height field: every triangle its own plane; the search stops at max_planes and
    # leaves the rest unlabelled (the mine's rough truth ran 18 min and more without the cap)
    rng = np.random.default_rng(1)
    n = 60
    gx, gy = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.c_[gx.ravel() * 0.1, gy.ravel() * 0.1, rng.normal(0, 0.05, n * n)]
    i = (gy[:-1, :-1] * n + gx[:-1, :-1]).astype(int).ravel()
    tri = np.concatenate([np.c_[i, i + 1, i + n + 1], np.c_[i, i + n + 1, i + n]])
    label, normals, _ = triangle_planes(v, tri, max_planes=50)
    assert len(normals) == 50
    assert (label == -1).sum() > len(tri) // 2
    assert set(np.unique(label[label >= 0])) == set(range(50))
    # the cap keeps the first planes as they are without it
    full, _, _ = triangle_planes(v, tri, max_planes=100000)
    assert np.array_equal(label[label >= 0], full[label >= 0])
