"""The numba cache directory follows the package source (muqi_graph/_numba_cache.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import muqi_graph
from muqi_graph._numba_cache import source_hash


def test_source_hash_changes_with_any_file(tmp_path: Path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    h0 = source_hash(tmp_path)
    assert source_hash(tmp_path) == h0
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")  # a helper in another file
    assert source_hash(tmp_path) != h0


def test_importing_the_package_first_sets_a_per_source_cache_dir():
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run(
        [sys.executable, "-c", "import muqi_graph, os; print(os.environ['NUMBA_CACHE_DIR'])"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    ).stdout.strip()
    assert out.endswith(source_hash(Path(muqi_graph.__file__).resolve().parent))
