"""The 2D chain gives the same bits whichever SIMD kernels numpy picks (muqi_graph/libm.py)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from muqi_graph import libm

ROOT = Path(__file__).resolve().parents[1]
ACES = ROOT.parent / "shared" / "data" / "real" / "freiburg-benchmark"
ACES_BAG = ACES / "aces.bag"
# numpy's AVX-512 kernels (its arctan2, exp and log differ from the C library's there)
AVX512_KERNELS = "X86_V4 AVX512_ICL"


def test_libm_is_the_c_library_element_by_element() -> None:
    rng = np.random.default_rng(4)
    y, x = rng.uniform(-40, 40, (2, 3000))
    want = np.array([math.atan2(a, b) for a, b in zip(y, x)])
    assert np.array_equal(libm.atan2(y, x), want)
    assert np.array_equal(libm.atan2(y[::-3], x[::-3]), want[::-3])  # strided input
    assert libm.atan2(y.reshape(30, 100), 1.0).shape == (30, 100)  # broadcast
    assert np.array_equal(libm.exp(y), np.array([math.exp(v) for v in y]))
    assert libm.exp(np.float64(0.0)).shape == () and float(libm.exp(0.0)) == 1.0


def _has_avx512_kernels() -> bool:
    try:  # numpy's own table of the CPU features it dispatches on (private, numpy 2)
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:
        return False
    return bool(__cpu_features__.get("AVX512F"))


_CHAIN = """
import hashlib, sys
import numpy as np
from muqi_graph.frontend.graph2d import Graph2D
from muqi_graph.frontend.pf.filter import ParticleFilter
from muqi_graph.frontend.pf.run import read_log
from muqi_graph.frontend.pf.settings import PFConfig
from tests.test_pf_real import prefix
log, _ = read_log(sys.argv[1])
scans = prefix(log.scans, 700)
cfg = PFConfig(particles=8, seed=1)
pf = ParticleFilter(cfg, scans).run()
g = Graph2D(cfg.graph, scans, pf.poses).run()
for a in (scans.odom_pose, pf.poses, g.poses):
    print(hashlib.md5(np.ascontiguousarray(a).tobytes()).hexdigest())
"""


@pytest.mark.skipif(not ACES_BAG.exists(), reason=f"{ACES_BAG} is absent (shared data)")
@pytest.mark.skipif(
    not _has_avx512_kernels(), reason="this CPU has no AVX-512: numpy has no other kernels to pick"
)
def test_aces_prefix_reads_filters_and_optimises_alike_with_and_without_avx512() -> None:
    def run(env_extra: dict[str, str]) -> list[str]:
        env = {**os.environ, "NUMBA_NUM_THREADS": "1", **env_extra}
        out = subprocess.run(
            [sys.executable, "-c", _CHAIN, str(ACES_BAG)],
            cwd=ROOT,  # tests.test_pf_real's prefix, importable from the repository's root
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.split()

    native = run({})
    without = run({"NPY_DISABLE_CPU_FEATURES": AVX512_KERNELS})
    assert len(native) == 3
    assert native == without, "odometry, filter and graph poses (md5) differ"
