"""Hostile inputs: memory budget refused up front, no name from a file escapes its folder, YAML
only through safe loading, no pickle or eval anywhere on inputs."""

from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

import pytest
import trimesh

from muqi_graph.backend.ingest import read_mission
from muqi_graph.config import load_config
from muqi_graph.errors import BagError, ConfigError, WorldError
from muqi_graph.io.bag import iter_messages
from muqi_graph.io.limits import bag_memory_estimate, mesh_memory_estimate
from muqi_graph.sim.world import load_world

ROOT = Path(__file__).resolve().parents[1]


def room(tmp_path: Path, suffix: str) -> Path:
    m = trimesh.creation.box(extents=(4.0, 3.0, 2.5))
    m.apply_translation((0.0, 0.0, 1.25))
    p = tmp_path / f"room{suffix}"
    m.export(p)
    return p


def test_ply_header_declaring_billions_of_vertices_is_refused_before_parsing(
    tmp_path: Path,
) -> None:
    p = tmp_path / "hostile.ply"
    p.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 4000000000\n"
        b"property list uchar int vertex_indices\nend_header\n" + b"\x00" * 64
    )
    with pytest.raises(
        WorldError,
        match=r"hostile\.ply: reading it needs about \d+ MB \(header declares "
        r"2000000000 vertices, 4000000000 faces\), over the memory budget of 8192 MB",
    ):
        load_world(str(p), memory_budget_mb=8192)


def test_binary_stl_declaring_too_many_facets_is_refused(tmp_path: Path) -> None:
    p = room(tmp_path, ".stl")
    data = bytearray(p.read_bytes())
    data[80:84] = struct.pack("<I", 3_000_000_000)
    p.write_bytes(bytes(data))
    with pytest.raises(WorldError, match="binary STL declares 3000000000 facets"):
        load_world(str(p), memory_budget_mb=8192)


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj"])
def test_real_meshes_fit_a_normal_budget_and_not_a_tiny_one(tmp_path: Path, suffix: str) -> None:
    p = room(tmp_path, suffix)
    need, _ = mesh_memory_estimate(p)
    assert 0 < need < 1e6
    load_world(str(p), memory_budget_mb=1.0)
    with pytest.raises(WorldError, match="limits.memory_budget_mb"):
        load_world(str(p), memory_budget_mb=need / 2 / 2**20)


def test_bag_over_budget_is_refused_up_front(corridor_bag) -> None:
    bag, summary = corridor_bag
    need, how = bag_memory_estimate(bag)
    assert f"{sum(summary.messages.values())} messages" in how
    read_mission(bag, memory_budget_mb=need / 2**20 * 2)
    with pytest.raises(
        BagError, match=rf"{re.escape(str(bag))}: reading it needs about .* over the memory budget"
    ):
        read_mission(bag, memory_budget_mb=need / 2**20 / 2)


def test_budget_comes_from_the_config_in_the_cli(corridor_bag, tmp_path: Path, capsys) -> None:
    from cli.main import main

    bag, _ = corridor_bag
    cfg = tmp_path / "tight.yaml"
    cfg.write_text("limits:\n  memory_budget_mb: 0.01\n")
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(cfg), "process", str(bag), "-o", str(tmp_path / "run"), "--no-recon"])
    err = capsys.readouterr().err
    assert (
        exc.value.code == 3 and err.count("\n") == 1 and "over the memory budget of 0.01 MB" in err
    )
    assert not (tmp_path / "run").exists()


def test_bag_metadata_cannot_point_outside_the_bag(corridor_bag, tmp_path: Path) -> None:
    """rosbags keeps only the file name of metadata's relative_file_paths: '../' and absolute
    paths do not leave the bag folder."""
    bag, _ = corridor_bag
    copy = tmp_path / "bag"
    shutil.copytree(bag, copy)
    meta = copy / "metadata.yaml"
    (mcap,) = copy.glob("*.mcap")
    outside = tmp_path / "outside.mcap"
    shutil.copy(mcap, outside)
    meta.write_text(meta.read_text().replace(f"- {mcap.name}", "- ../outside.mcap"))
    with pytest.raises(BagError, match=f"{re.escape(str(copy))}: cannot open bag"):
        list(iter_messages(copy))


def test_yaml_is_loaded_safely(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    p = tmp_path / "evil.yaml"
    p.write_text(f"sim: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ConfigError, match="evil.yaml: not valid YAML"):
        load_config(p)
    assert not marker.exists()


def test_no_pickle_eval_or_unsafe_yaml_in_the_code() -> None:
    """Nothing that runs code from data: checked on every source file of the package and CLI."""
    forbidden = re.compile(
        r"\b(pickle|cPickle|marshal|shelve|dill)\b|\beval\(|\bexec\(|yaml\.load\(|"
        r"yaml\.unsafe_load|yaml\.full_load|allow_pickle\s*=\s*True|np\.load\(|numpy\.load\("
    )
    hits = [
        f"{f.relative_to(ROOT)}:{n}: {line.strip()}"
        for d in ("muqi_graph", "cli")
        for f in sorted((ROOT / d).rglob("*.py"))
        for n, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1)
        if forbidden.search(line)
    ]
    assert not hits, hits
