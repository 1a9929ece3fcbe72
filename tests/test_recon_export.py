"""Every export re-opens with open3d / trimesh / laspy with the same count and bounds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from muqi_graph.recon.export import (
    read_cloud_ply,
    read_mesh_ply,
    write_cloud_ply,
    write_las,
    write_mesh_ply,
    write_mesh_trimesh,
)
from muqi_graph.recon.outputs import write_outputs
from muqi_graph.recon.pipeline import ReconResult

FAR = np.array([500000.123, 7000000.456, 1234.789])


def _cloud(n: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    pts = FAR + np.round(rng.uniform(-5, 5, size=(n, 3)), 3)  # whole millimetres
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return pts, nrm, rng.integers(1, 100, n)


def _mesh() -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2, radius=2.0)
    return np.asarray(m.vertices) + FAR, np.asarray(m.faces, dtype=np.int32)


def test_cloud_ply_float64_survives_to_the_millimetre(tmp_path: Path) -> None:
    import open3d as o3d

    pts, nrm, cnt = _cloud()
    path = tmp_path / "cloud.ply"
    write_cloud_ply(path, pts, nrm, cnt)
    head = path.read_bytes()[:400].decode("ascii", "replace")
    assert (
        "format binary_little_endian 1.0" in head
        and "property double x" in head
        and "property uint count" in head
    )
    p2, n2, c2 = read_cloud_ply(path)
    assert np.array_equal(p2, pts) and np.array_equal(c2, cnt)
    assert np.allclose(n2, nrm, atol=1e-6)
    pc = o3d.io.read_point_cloud(str(path))
    q = np.asarray(pc.points)
    assert len(q) == len(pts)
    assert np.abs(q - pts).max() < 0.001
    assert np.allclose(q.min(axis=0), pts.min(axis=0), atol=1e-6) and np.allclose(
        q.max(axis=0), pts.max(axis=0), atol=1e-6
    )


def test_mesh_ply_obj_stl(tmp_path: Path) -> None:
    import open3d as o3d
    import trimesh

    v, t = _mesh()
    write_mesh_ply(tmp_path / "mesh.ply", v, t)
    v2, t2 = read_mesh_ply(tmp_path / "mesh.ply")
    assert np.array_equal(v2, v) and np.array_equal(t2, t)
    om = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert len(om.triangles) == len(t) and np.abs(np.asarray(om.vertices) - v).max() < 1e-6
    write_mesh_trimesh(tmp_path / "mesh.obj", v, t, "obj")
    m = trimesh.load(str(tmp_path / "mesh.obj"), process=False, force="mesh")
    assert len(m.faces) == len(t) and np.abs(np.asarray(m.vertices) - v).max() < 1e-6
    write_mesh_trimesh(tmp_path / "mesh.stl", v, t, "stl")
    m = trimesh.load(str(tmp_path / "mesh.stl"), process=False, force="mesh")
    assert len(m.faces) == len(t)
    assert np.allclose(
        m.bounds, [v.min(axis=0), v.max(axis=0)], atol=0.1
    )  # STL is float32 by definition


def test_las_mm_precision(tmp_path: Path) -> None:
    import laspy

    pts, _, cnt = _cloud()
    write_las(tmp_path / "cloud.las", pts, cnt)
    las = laspy.read(str(tmp_path / "cloud.las"))
    assert str(las.header.version) == "1.4" and las.header.point_format.id == 6
    assert len(las.points) == len(pts)
    assert np.allclose(las.header.scales, 0.001)
    xyz = np.stack([las.x, las.y, las.z], axis=1)
    assert np.abs(xyz - pts).max() < 0.0006
    assert np.array_equal(np.asarray(las.count), cnt)
    assert np.allclose(las.header.mins, pts.min(axis=0), atol=0.001)


def test_write_outputs_every_format(tmp_path: Path) -> None:
    pts, nrm, cnt = _cloud()
    pts = pts - FAR + [0, 0, 1.0]  # a cloud around the plan height
    v, t = _mesh()
    r = ReconResult(pts, nrm, cnt, pts, v, t, "odom", {"points": len(pts)}, {"fusion": 0.1})
    written = write_outputs(r, tmp_path / "run", ("ply", "las", "obj", "stl", "plan"))
    names = sorted(p.name for ps in written.values() for p in ps)
    assert names == sorted(
        [
            "cloud.ply",
            "mesh.ply",
            "cloud.las",
            "mesh.obj",
            "mesh.stl",
            "plan.pgm",
            "plan.yaml",
            "plan.png",
        ]
    )
    assert (tmp_path / "run" / "recon.json").is_file()
    assert not [p for p in (tmp_path / "run").iterdir() if ".tmp-" in p.name]
    from muqi_graph.errors import InputError

    with pytest.raises(InputError):
        write_outputs(r, tmp_path / "run", ("xyz",))
