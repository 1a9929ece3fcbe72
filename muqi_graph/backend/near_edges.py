"""Near edges: each sweep registered to the sweeps just after its successor, for the planar motion.

KISS-ICP links consecutive sweeps and loops link places revisited after ``cfg.min_travel``;
between the two, sweep ``i`` and sweeps ``i + 2 .. i + cfg.near_span`` still overlap almost
wholly. Registered as a loop is verified (:func:`~muqi_graph.backend.loops.register_pairs`, the
same checks), each pair is a second, independent measurement of the steps it spans, so the
heading's random walk between two loops grows more slowly and a drift's sideways placement with
it. Only x, y and heading (sweep j's frame) are kept: these pairs chain tightly over the whole
mission, and a small pitch bias shared by the registrations would add up along them to a climb
the floor prior cannot hold (docs/results.md, "Near edges"); z, roll and pitch stay with KISS-ICP,
the loops and the ground prior. Off by default (``cfg.near_span`` 1): they help the mine and
hurt the ramp's placement.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from muqi_graph.backend.loops import LoopCandidate, LoopResult, register_pairs
from muqi_graph.backend.settings import LoopConfig
from muqi_graph.backend.sweeps import Sweep
from muqi_graph.geometry import invert

FREE_SIGMA = 10.0  # m and rad: added std of z, roll and pitch ("no information", still positive)
# the registrations' information is divided by this much: a near edge shares its sweeps (and their
# deskew errors) with KISS-ICP's edges and with the other near edges of those sweeps, so counted as
# independent they outweigh the loops (docs/results.md, "Near edges")
INFORMATION_SCALE = 0.1
PLANAR_AXES = (0, 1, 5)  # x, y, yaw in g2o order (translation x, y, z, rotation x, y, z)
NEAR_SOURCE = "near"  # LoopCandidate.source of a near pair


def near_candidates(
    n: int, poses: list[np.ndarray], span: int, doubtful: set[int] | None = None
) -> list[LoopCandidate]:
    """Pairs (i, i + g) for g = 2 .. ``span`` among ``n`` sweeps, neither in ``doubtful``, with
    the initial guess ``poses[i]^-1 poses[j]`` ((4, 4) each, the trajectory estimate)."""
    skip = doubtful or set()
    return [
        LoopCandidate(i, i + g, NEAR_SOURCE, invert(poses[i]) @ poses[i + g])
        for i in range(n)
        for g in range(2, span + 1)
        if i + g < n and i not in skip and i + g not in skip
    ]


def planar_information(info: np.ndarray) -> np.ndarray:
    """(6, 6) information (g2o order) keeping only its marginal on x, y and yaw: z, roll and pitch
    get ``FREE_SIGMA`` of added std (their own information and their coupling to the rest go)."""
    cov = np.linalg.inv(np.asarray(info, dtype=float) + 1e-12 * np.eye(6))
    for a in set(range(6)) - set(PLANAR_AXES):
        cov[a, :] = 0.0
        cov[:, a] = 0.0
        cov[a, a] = FREE_SIGMA**2
    out = np.linalg.inv(cov)
    return 0.5 * (out + out.T)


def _near_pairs(
    n: int, poses: list[np.ndarray], cfg: LoopConfig, doubtful: set[int] | None
) -> list[LoopCandidate]:
    """:func:`near_candidates` of ``cfg.near_span``; none when it is below 2 or loops are off."""
    if not cfg.enabled or cfg.near_span < 2:
        return []
    return near_candidates(n, poses, cfg.near_span, doubtful)


def _planar(results: list[LoopResult]) -> list[LoopResult]:
    """Near pairs' registrations, the accepted ones' information made planar and scaled."""
    for r in results:
        if r.accepted:
            r.information = INFORMATION_SCALE * planar_information(r.information)
    return results


def detect_near_edges(
    sweeps: list[Sweep],
    poses: list[np.ndarray],
    cfg: LoopConfig,
    progress: Callable[[int, int], None] | None = None,
    doubtful: set[int] | None = None,
) -> list[LoopResult]:
    """Every near pair's registration (``LoopResult``, as ``loops`` lists its candidates; the
    accepted ones with planar information times ``INFORMATION_SCALE``); none when
    ``cfg.near_span`` < 2 or loops are off."""
    cands = _near_pairs(len(sweeps), poses, cfg, doubtful)
    return _planar(register_pairs(sweeps, poses, cands, cfg, progress)) if cands else []


def register_with_loops(
    sweeps: list[Sweep],
    poses: list[np.ndarray],
    loop_candidates: list[LoopCandidate],
    cfg: LoopConfig,
    progress: Callable[[int, int], None] | None = None,
    doubtful: set[int] | None = None,
) -> tuple[list[LoopResult], list[LoopResult]]:
    """The loop candidates' registrations (in their order, to be judged) and the near pairs', as
    :func:`detect_near_edges` gives them: registered in one pass in order of j, so that a sweep's
    submap is built once for its loops and its near pairs."""
    near = _near_pairs(len(sweeps), poses, cfg, doubtful)
    # a stable sort: the loop candidates (in order of j already) keep their order
    merged = sorted(list(loop_candidates) + near, key=lambda c: c.j)
    results = register_pairs(sweeps, poses, merged, cfg, progress)
    loops = [r for r in results if r.candidate.source != NEAR_SOURCE]
    return loops, _planar([r for r in results if r.candidate.source == NEAR_SOURCE])
