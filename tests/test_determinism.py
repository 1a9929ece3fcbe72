"""Same seed -> identical bag content and identical run outputs (hashes; only creation times,
wall-clock timings, memory figures and the input's path may differ)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from muqi_graph.backend.pipeline import process_mission
from muqi_graph.io.bag import iter_messages
from muqi_graph.mission.simulate import run_mission
from muqi_graph.report.run_folder import write_run
from muqi_graph.sim.world import load_world

from .conftest import short_config

# metrics.json fields that measure the machine, not the result
VOLATILE = {"timings_s", "peak_memory_mb", "bag"}


def payload_digest(bag: Path) -> str:
    """sha256 over every message's topic, log time and payload, in log-time order."""
    h = hashlib.sha256()
    for m in iter_messages(bag):
        h.update(m.topic.encode())
        h.update(m.log_time_ns.to_bytes(8, "little"))
        h.update(m.raw)
    return h.hexdigest()


def run_digests(run: Path) -> dict[str, str]:
    out = {}
    for f in sorted(run.iterdir()):
        data = f.read_bytes()
        if f.name == "metrics.json":
            m = json.loads(data)
            data = json.dumps(
                {k: v for k, v in m.items() if k not in VOLATILE}, sort_keys=True
            ).encode()
        out[f.name] = hashlib.sha256(data).hexdigest()
    return out


def test_same_seed_same_bag_and_same_run_outputs(tmp_path: Path) -> None:
    world = load_world("corridor")
    cfg = short_config(20.0, seed=7)
    bags, runs = [], []
    for k in range(2):
        bag = tmp_path / f"bag{k}"
        run_mission(cfg, world, None, bag)
        bags.append(payload_digest(bag))
        result = process_mission(str(bag), cfg)
        write_run(result, cfg, tmp_path / f"run{k}")
        runs.append(run_digests(tmp_path / f"run{k}"))
    assert bags[0] == bags[1]
    assert set(runs[0]) >= {
        "trajectory_tum.txt",
        "graph.g2o",
        "loops.csv",
        "metrics.json",
        "poses_kitti.txt",
    }
    assert runs[0] == runs[1]
    other = tmp_path / "other"
    run_mission(short_config(20.0, seed=8), world, None, other)
    assert payload_digest(other) != bags[0]  # the digest does see a different seed
