"""Regenerate the results tables of docs/results.md (all rows) and README.md (the headline rows).

Both come from the latest bench/results/*.json through the same row definitions below: one row
per claim with the figure as recorded (units converted for reading: m -> cm or mm, fractions ->
%, nothing else computed), the results file with the revision and machine it came from, and the
command that produces it. A row flagged ``headline=True`` is also in README.md's short table. A
missing results file reads "not measured"; a field a file lacks reads "not in results". Only the
text between ``<!-- results:begin -->`` and ``<!-- results:end -->`` of each file is rewritten,
atomically and only when it changed. Commands are printed as run from the repository root: paths
inside it relative, paths outside it (the bags and folders of one run) as a placeholder.

    .venv/bin/python -m bench.readme_results [--full docs/results.md] [--readme README.md]
                                             [--results bench/results] [--check]

``--check`` writes nothing and exits 1 when a region is out of date (2: a file or marker missing).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from bench.results_files import NOT_IN_RESULTS, NOT_MEASURED, Results, dig, load

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
ROOT = Path(__file__).resolve().parents[1]
PY = ".venv/bin/python"
FULL = ROOT / "docs" / "results.md"  # every row
README = ROOT / "README.md"  # the headline rows


class Row(NamedTuple):
    """One claim: its label, the figure as text, and whether README.md's short table shows it."""

    claim: str
    figure: str
    headline: bool = False


Rows = list[Row]


# -- formatting: every number printed is a JSON value, at most scaled by 100 or 1000 ---------------
def _num(v: Any, fmt: str, unit: str, scale: float = 1.0) -> str:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return NOT_IN_RESULTS
    return f"{v * scale:{fmt}} {unit}".rstrip()


def cm(v: Any) -> str:
    return _num(v, ".2f", "cm", 100)


def mm(v: Any) -> str:
    return _num(v, ".1f", "mm", 1000)


def pct(v: Any, fmt: str = ".1f") -> str:
    """A fraction (0..1) as %."""
    return _num(v, fmt, "%", 100)


def val(v: Any, fmt: str = ".2f", unit: str = "") -> str:
    return _num(v, fmt, unit)


def count(v: Any) -> str:
    return str(v) if isinstance(v, int) and not isinstance(v, bool) else NOT_IN_RESULTS


# -- one function per results file: figures -> rows ------------------------------------------------
def sim_speed(f: dict) -> Rows:
    return [
        Row(
            "simulator, basement mission, whole `muqi simulate` process",
            f"{val(f.get('realtime_factor_process_median'), '.1f', '×')} real time (median of runs; mission loop alone "
            f"{val(f.get('realtime_factor_loop_median'), '.1f', '×')}); bag {val(f.get('bag_mb'), '.2f', 'MB')} "
            f"({val(f.get('bag_mb_per_min'), '.2f', 'MB/min')}); peak {val(f.get('peak_rss_mb_children'), '.0f', 'MB')}",
            headline=True,
        )
    ]


def polar(f: dict) -> Rows:
    return [
        Row(
            "polar controller, origin → (3 m, 3 m, 90°) (thesis Fig. 4.1)",
            f"settles in {val(f.get('settle_s'), '.2f', 's')}; final error {cm(f.get('final_error_m'))}, "
            f"{val(f.get('final_heading_error_deg'), '.2f', 'deg')}",
        )
    ]


def potential(f: dict) -> Rows:
    reached = f.get("reached")
    r = NOT_IN_RESULTS if reached is None else ("goal reached" if reached else "goal NOT reached")
    return [
        Row(
            "potential field, start → goal round three obstacles (thesis Fig. 3.10)",
            f"{r} in {count(f.get('steps'))} steps, final error {cm(f.get('final_error_m'))}; path "
            f"{val(f.get('path_length_m'), '.2f', 'm')} (straight line {val(f.get('straight_line_m'), '.2f', 'm')}); "
            f"min clearance {val(f.get('min_clearance_m'), '.2f', 'm')}",
        )
    ]


def backend(f: dict) -> Rows:
    rows: Rows = []
    for m in f.get("missions") or []:
        name = m.get("mission", "?")
        rows.append(
            Row(
                f"back end, `{name}`: sweep-pose ATE RMSE after a rigid fit; loops",
                f"wheel odometry {cm(m.get('ate_wheel_m'))}, KISS-ICP {cm(m.get('ate_kiss_m'))}, optimised graph "
                f"{cm(m.get('ate_optimized_m'))}; per-scan {cm(m.get('scan_ate_m'))} "
                f"({val(m.get('scan_ate_percent_path'), '.3f', '%')} of {val(m.get('path_m'), '.1f', 'm')}); loops "
                f"{count(m.get('loops_accepted'))} accepted of {count(m.get('loop_candidates'))} candidates, "
                f"{count(m.get('loops_false'))} false",
                headline=name == "basement",
            )
        )
        stages = ", ".join(
            f"{k} {val(v, '.1f', 's')}" for k, v in (m.get("timings_s") or {}).items()
        )
        rows.append(
            Row(
                f"back end, `{name}`: speed and memory",
                f"whole `muqi process` {val(m.get('backend_process_s'), '.1f', 's')} for "
                f"{val(m.get('sim_s'), '.0f', 's')} of mission ({stages or NOT_IN_RESULTS}); "
                f"peak {val(m.get('peak_memory_mb'), '.0f', 'MB')}",
                headline=name == "basement",
            )
        )
    if "scaling_time_ratio" in f:
        ratios = ", ".join(f"{k} {val(v, '.2f', '×')}" for k, v in f["scaling_time_ratio"].items())
        rows.append(Row("back end, time growth against the 5-minute basement", ratios))
    else:
        rows.append(Row("back end, time growth against the 5-minute basement", NOT_IN_RESULTS))
    return rows or [Row("back end", NOT_IN_RESULTS)]


def graph_real(f: dict) -> Rows:
    rows: Rows = []
    for g in f.get("graphs") or []:
        rows.append(
            Row(
                f"`muqi graph optimize` on the real graph `{g.get('graph')}` ({g.get('kind')}, "
                f"{count(g.get('poses'))} poses)",
                f"error {val(g.get('initial_error'), '.6g')} -> {val(g.get('final_error'), '.6g')} in "
                f"{count(g.get('iterations'))} iterations, {val(g.get('optimize_s'), '.2f', 's')}",
            )
        )
    return rows or [Row("graph optimize on the real graphs", NOT_IN_RESULTS)]


def deskew(f: dict) -> Rows:
    runs = f.get("runs") or []

    def ate(sweeps: str, kiss: bool) -> str:
        for r in runs:
            if (
                r.get("sweeps") == sweeps
                and r.get("kiss_deskew") is kiss
                and r.get("odometry_prior") is True
            ):
                return cm(r.get("ate_rmse_first_m"))
        return NOT_IN_RESULTS

    return [
        Row(
            "deskew, basement, KISS-ICP sweep ATE (first pose aligned, wheel-odometry prior)",
            f"ours per beam {ate('per_beam', False)}; one pose per scan {ate('none', False)}; KISS-ICP's own deskew on "
            f"top of that {ate('none', True)}, on raw points {ate('raw', True)}; no compensation {ate('raw', False)}; "
            f"wheel odometry "
            f"{cm(dig(f, 'wheel_odometry', 'ate_rmse_first_m'))}",
        )
    ]


def recon(f: dict) -> Rows:
    rows: Rows = []
    for name, m in (f.get("missions") or {}).items():
        traj = m.get("trajectory")
        how = (
            "ground-truth poses"
            if traj == "ground_truth"
            else "the optimised trajectory"
            if traj
            else NOT_IN_RESULTS
        )
        if name == "mine_slow":
            how += ", surveyed at 0.1 m/s"
        at = (
            f"; measured at {m['revision']}" if m.get("revision") else ""
        )  # missions not rerun keep their own
        resolvable = (
            f" ({pct(m['completeness_resolvable'])} of what was seen from within "
            f"{val(m.get('resolvable_range_m'), '.2f', 'm')})"
            if "completeness_resolvable" in m
            else ""
        )
        rows.append(
            Row(
                f"reconstruction, `{name}` ({how}) against the world mesh",
                f"cloud-to-mesh RMS {cm(m.get('rms_m'))}, p95 {cm(m.get('p95_m'))}; completeness (5 cm) "
                f"{pct(m.get('completeness'))}{resolvable}; mesh-to-truth p95 {cm(m.get('mesh_p95_m'))}; fusion "
                f"{val(m.get('t_fusion_s'), '.1f', 's')}, cleaning {val(m.get('t_clean_s'), '.1f', 's')}, mesh "
                f"{val(m.get('t_mesh_s'), '.1f', 's')}; peak {val(m.get('rss_peak_mb'), '.0f', 'MB')}{at}",
                headline=name == "basement",
            )
        )
        plan = m.get("plan_dimensions")
        if plan:
            dims = ", ".join(
                f"{d['name']} {cm(d.get('error_m')) if d.get('error_m') is not None else 'not seen'}"
                for d in plan
            )
            rows.append(
                Row(
                    f"plan slice of `{name}` at {val(plan[0].get('slice_height_m'), 'g', 'm')}: dimension errors "
                    "(thesis: 5 cm, 0.455 %)",
                    dims + at,
                    headline=name == "basement",
                )
            )
    g = f.get("growth_5_to_20_min")
    if isinstance(g, dict):
        rows.append(
            Row(
                "reconstruction growth, basement 20 min against 5 min",
                f"beams {val(g.get('beams'), '.2f', '×')}, time {val(g.get('t_total_s'), '.2f', '×')}, peak memory "
                f"{val(g.get('rss_peak_mb'), '.2f', '×')}",
            )
        )
    return rows or [Row("reconstruction", NOT_IN_RESULTS)]


def box(f: dict) -> Rows:
    walls = f.get("walls") or {}
    parts = []
    for name in ("x-", "x+", "y-", "y+"):
        w = walls.get(name) or {}
        parts.append(
            f"{name} {val(w.get('cloud_mean_m'), '.4f', 'm')} sd {mm(w.get('cloud_sd_m'))}"
        )
    return [
        Row(
            "thesis box, static nodding, fused-cloud walls (thesis: −0.439/0.445/−0.253/0.248 m, sd 8/11/3/3 mm)",
            "; ".join(parts),
        )
    ]


def survey(f: dict) -> Rows:
    """The survey deliverables on the mine against the true mesh (issue 21's bars)."""
    s, o, c = (f.get(k) or {} for k in ("sections", "overbreak", "change"))
    verdicts = f.get("verdicts") or {}
    met = sum(1 for v in verdicts.values() if v is True)
    seeds = f.get("seeds") or {"A": 0, "B": 1}
    return [
        Row(
            "survey deliverables, mine network (`muqi survey`), against the true mesh, surveys of "
            f"seeds {seeds.get('A')} / {seeds.get('B')}",
            f"sections at 1 m: area error median {pct(s.get('area_error_median'), '.2f')}, p95 "
            f"{pct(s.get('area_error_p95'), '.2f')}, width {cm(s.get('width_error_median_m'))}, "
            f"height {cm(s.get('height_error_median_m'))}; volume by sections "
            f"{pct(s.get('volume_error'), '.2f')} off; overbreak per wall (nominal 0.2 m; true "
            f"mesh {val(o.get('true_overbreak_median_left_m'), '.3f', 'm')} / "
            f"{val(o.get('true_overbreak_median_right_m'), '.3f', 'm')}) "
            f"{val(o.get('overbreak_median_left_m'), '.3f', 'm')} / "
            f"{val(o.get('overbreak_median_right_m'), '.3f', 'm')}, m3 "
            f"{pct(o.get('overbreak_m3_error'), '.2f')} off; M3C2 on the moved wall (-5 cm) "
            f"{cm(c.get('moved_wall_median_m'))}, elsewhere within 2 cm "
            f"{pct(c.get('stable_share_within_2cm'))}; face advance (2 m, "
            f"{val(f.get('true_advance_m3'), '.1f', 'm3')}) {val(c.get('advance_m'), '.2f', 'm')}, "
            f"{val(c.get('advance_m3'), '.1f', 'm3')}; {met} of {len(verdicts)} bars met"
            + (
                " (missed: " + ", ".join(k for k, v in verdicts.items() if v is not True) + ")"
                if met < len(verdicts)
                else ""
            ),
        )
    ]


def corridor(f: dict) -> Rows:
    rows: Rows = []
    for name, m in (f.get("mounts") or {}).items():
        planes = {p["plane"]: p for p in m.get("planes", [])}
        walls = ", ".join(
            f"{k[5:]} {mm(planes[k].get('error_m'))} sd {mm(planes[k].get('sd_m'))}"
            for k in ("wall y-", "wall y+")
            if k in planes
        )
        rows.append(
            Row(
                f"corridor, static nodding, `{name}` mount (thesis Figs. 4.12-4.13: walls and columns, no ceiling)",
                f"wall errors {walls or NOT_IN_RESULTS}; width error {mm(m.get('corridor_width_error_m'))}; column faces "
                f"seen {count(m.get('columns_seen'))} of {count(m.get('columns_in_range'))}; ceiling "
                f"{'seen' if m.get('ceiling_seen') else 'not seen' if 'ceiling_seen' in m else NOT_IN_RESULTS}",
            )
        )
    return rows or [Row("corridor, static nodding", NOT_IN_RESULTS)]


def pf_csail(f: dict) -> Rows:
    pf, odo = (
        dig(f, "proxy_endpoint_consistency_pf", "within_0.10m"),
        dig(f, "proxy_endpoint_consistency_odometry", "within_0.10m"),
    )
    ends = (
        f"scan endpoints within 0.10 m of an occupied cell {pct(pf)} (raw odometry {pct(odo)})"
        if pf is not None or odo is not None
        else f"endpoint consistency {NOT_IN_RESULTS}"
    )
    return [
        Row(
            "2D PF SLAM on `mit-csail.clf`",
            f"{val(f.get('wall_s'), '.0f', 's')} wall for {val(f.get('data_s'), '.0f', 's')} of data "
            f"({val(f.get('x_real_time'), '.2f', '×')} real time), update median {val(f.get('update_ms_median'), '.0f', 'ms')}; "
            f"{ends}; peak {val(f.get('peak_rss_mb'), '.0f', 'MB')}",
            headline=True,
        )
    ]


def slam2d_real(f: dict) -> Rows:
    rows: Rows = []
    for key, entry in (f.get("spread") or {}).items():
        log, backend = key.split("/")
        seeds = sorted({r["seed"] for r in f.get("rows", []) if r["log"] == log})
        ref = entry.get("published_m")
        who = "gmapping" if backend == "pf" else "Cartographer"
        score = (
            f"relation error over seeds {seeds}: median {val(entry['median_trans_mean_m'], '.3f', 'm')}, "
            f"worst {val(entry['worst_trans_mean_m'], '.3f', 'm')}"
            + (f" (published {who} {ref[0]:.3f} m)" if ref else "")
            if "median_trans_mean_m" in entry
            else "relations held back"
        )
        mine = [r for r in f.get("rows", []) if r["log"] == log and r["backend"] == backend]
        checks = [r.get("loop_check") or r for r in mine]  # pf: its loop check; graph: its loops
        flagged = [r["seed"] for r, c in zip(mine, checks, strict=True) if c.get("likely_broken")]
        if backend == "pf":
            yes, no = (
                f"seeds {flagged} say their map is likely broken",
                "no seed says its map is likely broken",
            )
        else:
            yes = f"on seeds {flagged} its loops moved the filter's trajectory past the bar"
            no = "on no seed did its loops move the filter's trajectory past the bar"
        said = ""
        if checks and "likely_broken" in checks[0]:
            said = "; " + (yes if flagged else no)
        rows.append(
            Row(
                f"`muqi slam2d --backend {backend}` on {log}",
                f"{score}; {val(entry.get('worst_x_real_time_cpu'), '.1f', '×')} real time "
                f"(CPU, one thread) at worst{said}",
                headline=log == "aces",
            )
        )
    return rows


def explore(f: dict) -> Rows:
    rows: Rows = []
    for r in f.get("runs") or []:
        rows.append(
            Row(
                f"exploration, `{r.get('world')}`, {r.get('strategy')} goals, {r.get('scan_mode')} scans, seed {r.get('seed')}",
                f"coverage {val(r.get('coverage_pct'), '.1f', '%')} in {val(r.get('sim_time_s'), '.0f', 's')}, "
                f"{val(r.get('distance_m'), '.1f', 'm')}, {count(r.get('collisions'))} collisions, home error "
                f"{cm(r.get('home_error_m'))}; PF RMSE {cm(r.get('pf_rmse_m'))}, max {cm(r.get('pf_max_m'))}; "
                f"occupied precision {val(r.get('occupied_precision'), '.3f')}, recall {val(r.get('occupied_recall'), '.3f')}; "
                f"end: {r.get('end_reason', NOT_IN_RESULTS)}"
                + (
                    f"; {count(r.get('loop_closures'))} online loop closures"
                    if "loop_closures" in r
                    else ""
                )
                + (
                    f"; map aligned to the truth: coverage {val(dig(r, 'aligned', 'coverage_pct'), '.1f', '%')}, occupied "
                    f"precision {val(dig(r, 'aligned', 'occupied_precision'), '.3f')}"
                    if "aligned" in r
                    else ""
                ),
                headline=r.get("strategy") == "frontier" and r.get("seed") == 0,
            )
        )
    return rows or [Row("exploration", NOT_IN_RESULTS)]


def explore_seeds(f: dict) -> Rows:
    sm = f.get("summary") or {}
    met = sm.get("bar_met") or {}
    label = f"exploration, `{f.get('world')}`, {f.get('strategy')} goals, seeds {f.get('seeds')}"
    if f.get("overrides"):
        label += f", with {json.dumps(f['overrides'], separators=(',', ':'))}"
    return [
        Row(
            label,
            f"every bar met in {count(sm.get('all_bars_met'))} of {count(sm.get('runs'))} runs (per bar: "
            + ", ".join(f"{k} {v}" for k, v in met.items())
            + f"); PF RMSE median {val(sm.get('pf_rmse_cm_median'), '.1f', 'cm')}, "
            f"max median {val(sm.get('pf_max_cm_median'), '.1f', 'cm')} / worst {val(sm.get('pf_max_cm_worst'), '.1f', 'cm')}; "
            f"occupied precision median {val(sm.get('precision_median'), '.3f')} / worst {val(sm.get('precision_worst'), '.3f')}, "
            f"recall median {val(sm.get('recall_median'), '.3f')} / worst {val(sm.get('recall_worst'), '.3f')}",
            headline=not f.get("overrides"),
        )
    ]


def mine_seeds(f: dict) -> Rows:
    """One row per seed of the mine survey end to end, and the count over seeds."""
    rows: Rows = []

    def placement(m: dict) -> str:
        return (
            f"RMS {cm(m.get('rms_m'))}, {pct(m.get('completeness_5cm'))} within 5 cm, mesh p95 "
            f"{cm(m.get('mesh_p95_m'))}"
        )

    for r in f.get("rows") or []:
        graph = (
            placement(r["control_graph"])
            + f" (unaligned APE {cm(r.get('control_graph_ape_unaligned_m'))})"
            if "control_graph" in r
            else r.get("control_graph_not_computed", NOT_IN_RESULTS)
        )
        rows.append(
            Row(
                f"mine survey end to end, seed {r.get('seed')}: the cloud placed by the start pose / by "
                f"{r.get('control_stations')} control stations rigidly (`muqi export --control`) / the same "
                "stations in the pose graph (`muqi process --control`) / by the trajectory's fit to the truth "
                "(bars: RMS 1.5 cm, 95 %, p95 5 cm)",
                f"placed {placement(r.get('placed') or {})}; control "
                f"{placement(r['control']) if 'control' in r else r.get('control_not_computed', NOT_IN_RESULTS)}; "
                f"stations in the graph {graph}; aligned "
                f"{placement(r.get('aligned') or {})}; map "
                f"heading {val(r.get('map_heading_off_deg'), '+.3f', 'deg')} off; APE {cm(r.get('ape_rmse_m'))} "
                f"(unaligned {cm(r.get('ape_unaligned_rmse_m'))}); {count(r.get('loops_accepted'))} loops, "
                f"{count(r.get('loops_false'))} false"
                + (
                    "; run folder reused (`--reuse`): simulated and processed by an earlier run of the bench "
                    "(the control-graph run made anew)"
                    if r.get("reused_run")
                    else ""
                ),
            )
        )
    sm = f.get("summary") or {}
    seeds = f.get("rows") or []

    def each(key: str, fig: Callable[[Any], str]) -> str:
        return " / ".join(fig(dig(r, *key.split("."))) for r in seeds) or NOT_IN_RESULTS

    bars = f.get("bars") or {}
    rows.insert(
        0,
        Row(
            f"mine survey end to end (`muqi simulate --world mine`, `muqi process --control`, `muqi evaluate run`), seeds "
            f"{f.get('seeds')}",
            f"{val(dig(seeds, 0, 'path_length_m'), '.1f', 'm')} route; APE {each('ape_rmse_m', cm)}; the cloud with "
            f"{count(f.get('control_stations'))} control stations in the pose graph against the world mesh: RMS "
            f"{each('control_graph.rms_m', cm)}, within 5 cm {each('control_graph.completeness_5cm', pct)}; every bar (RMS "
            f"{cm(bars.get('rms_m'))}, {pct(bars.get('completeness_5cm'), '.0f')} within 5 cm, mesh p95 "
            f"{cm(bars.get('mesh_p95_m'))}) met on {count(dig(sm, 'control_graph', 'all'))} of {count(sm.get('runs'))} "
            f"seeds (placed by the start pose alone: {count(dig(sm, 'placed', 'all'))} of {count(sm.get('runs'))})",
            headline=True,
        ),
    )
    rows.append(
        Row(
            f"mine survey end to end, seeds {f.get('seeds')}: runs meeting every reconstruction bar",
            f"placed {count(dig(sm, 'placed', 'all'))} of {count(sm.get('runs'))} (RMS {count(dig(sm, 'placed', 'rms'))}); "
            f"control {count(dig(sm, 'control', 'all'))} of {count(sm.get('runs'))} (RMS {count(dig(sm, 'control', 'rms'))}); "
            f"stations in the graph {count(dig(sm, 'control_graph', 'all'))} of {count(sm.get('runs'))} "
            f"(RMS {count(dig(sm, 'control_graph', 'rms'))}); "
            f"aligned {count(dig(sm, 'aligned', 'all'))} of {count(sm.get('runs'))} (RMS {count(dig(sm, 'aligned', 'rms'))})",
        )
    )
    return rows


def driver_cpu(f: dict) -> Rows:
    return [
        Row(
            "hardware drivers' CPU per second of data (share of one core)",
            f"lidar express {pct(dig(f, 'lidar_express', 'cpu_s_per_data_s'), '.2f')}, lidar standard "
            f"{pct(dig(f, 'lidar_standard', 'cpu_s_per_data_s'), '.2f')}, base {pct(dig(f, 'base', 'cpu_s_per_data_s'), '.2f')}; "
            f"all drivers {pct(f.get('drivers_total_cpu_s_per_s'), '.2f')} ({val(f.get('ratio_drivers_to_simulator'), '.2f', '×')} "
            f"the simulator's)",
        )
    ]


def kill(f: dict) -> Rows:
    return [
        Row(
            "recorder killed at random moments",
            f"{count(f.get('kills'))} kills: {count(f.get('recovered'))} recovered ({count(f.get('repaired'))} by repair), "
            f"{count(f.get('not_recoverable'))} not recoverable, {count(f.get('killed_before_the_first_flush'))} before the "
            f"first flush; loss max {val(f.get('max_loss_s'), '.2f', 's')}, mean {val(f.get('mean_loss_s'), '.2f', 's')}; "
            f"{count(f.get('messages_differing_from_the_uninterrupted_run'))} messages differ from the uninterrupted run",
        )
    ]


def fuzz(f: dict) -> Rows:
    readers = f.get("readers") or {}
    parts = [f"{k} {count(r.get('cases'))}/{count(r.get('failures'))}" for k, r in readers.items()]
    return [
        Row(
            "fuzzed readers: cases / failures (a failure = anything but a clean error or a good read)",
            ", ".join(parts) or NOT_IN_RESULTS,
        )
    ]


def loop_registration(f: dict) -> Rows:
    rows: Rows = []
    for r in f.get("runs") or []:
        parts = []
        for method in ("point_to_plane", "gicp"):
            m = r.get(method) or {}
            parts.append(
                f"{method}: {count(m.get('accepted'))} accepted, {count(m.get('false'))} false, largest error "
                f"{cm(m.get('max_error_constrained_m'))}, sweep ATE {cm(m.get('sweep_ate_optimized_m'))}"
            )
        kiss = (r.get("point_to_plane") or {}).get("sweep_ate_kiss_icp_m")
        rows.append(
            Row(
                f"loop registration, `{r.get('bag', '?')}` (KISS-ICP alone {cm(kiss)})",
                "; ".join(parts),
            )
        )
    return rows or [Row("loop registration", NOT_IN_RESULTS)]


def faults(f: dict) -> Rows:
    parts = []
    for name, r in (f.get("faults") or {}).items():
        parts.append(
            f"{name}: {'completed' if r.get('completed') else 'NOT completed'}, graph ATE "
            f"{cm(r.get('sweep_ate_optimized_m'))}, degraded marks {len(r.get('degraded_segments') or [])}"
        )
    return [
        Row(
            f"simulated faults, `{f.get('world', '?')}` mission", "; ".join(parts) or NOT_IN_RESULTS
        )
    ]


def suite(f: dict) -> Rows:
    rows: Rows = []
    for m in f.get("missions") or []:
        name = m.get("mission")
        if m.get("c2m_rms_aligned_m") is not None:
            aligned = (
                f"; aligned by the trajectory's SE(3) fit to the ground truth: cloud-to-mesh RMS "
                f"{cm(m.get('c2m_rms_aligned_m'))}, completeness {pct(m.get('completeness_5cm_aligned'))}"
            )
        elif "c2m_rms_aligned_m" in m:  # the suite ran the alignment, which was refused: say why
            why = (m.get("not_computed") or {}).get(
                "map aligned to the ground truth", NOT_IN_RESULTS
            )
            aligned = f"; aligned map not computed: {why}"
        else:
            aligned = ""
        rows.append(
            Row(
                f"suite ({f.get('mode', '?')}), `{name}` end to end: accuracy",
                f"ATE {cm(m.get('ate_m'))}; cloud placed by T_world_odom: cloud-to-mesh RMS {cm(m.get('c2m_rms_m'))}, "
                f"completeness (5 cm) {pct(m.get('completeness_5cm'))}{aligned}"
                + (
                    f"; online PF replayed on the bag: pose error RMSE {cm(m.get('pf_pose_rmse_m'))}"
                    if "pf_pose_rmse_m" in m
                    else ""
                ),
            )
        )
        pf = (
            f"; PF {val(m.get('pf_update_cpu_ms_median'), '.0f', 'ms')} CPU per update (p95 "
            f"{val(m.get('pf_update_cpu_ms_p95'), '.0f', 'ms')}; wall {val(m.get('pf_update_ms_median'), '.0f', 'ms')}, "
            f"p95 {val(m.get('pf_update_ms_p95'), '.0f', 'ms')}), one core, {count(m.get('pf_updates'))} updates"
            if "pf_update_ms_median" in m
            else ""
        )
        rows.append(
            Row(
                f"suite ({f.get('mode', '?')}), `{name}` end to end: speed",
                f"back end {val(m.get('backend_s'), '.1f', 's')}, recon "
                f"{val(m.get('recon_s'), '.1f', 's')}; {val(m.get('total_s_per_mission_min'), '.1f', 's')} per mission "
                f"minute; peak {val(m.get('peak_memory_mb'), '.0f', 'MB')}{pf}",
            )
        )
    for name, sc in (f.get("scaling") or {}).items():
        parts = [
            f"{k}: time {val(v.get('total_s_ratio'), '.2f', '×')} (back end {val(v.get('backend_s_ratio'), '.2f', '×')}, "
            f"recon {val(v.get('recon_s_ratio'), '.2f', '×')}; CPU {val(v.get('process_cpu_s_ratio'), '.2f', '×')}), peak memory {val(v.get('peak_memory_mb_ratio'), '.2f', '×')}, "
            f"ATE {cm(v.get('ate_m'))}"
            for k, v in sc.items()
        ]
        parts += [
            f"{k}: {NOT_MEASURED} (the run stopped first)"
            for k in f.get("scales", ("2x", "4x"))
            if k not in sc
        ]
        first = next(iter(sc.values()), {})
        rows.append(
            Row(
                f"suite scaling, `{name}` at 2× and 4× the mission length against 1× (ATE {cm(first.get('ate_1x_m'))})",
                "; ".join(parts),
            )
        )
    planned = [n for n in f.get("scaling_planned") or [] if n not in (f.get("scaling") or {})]
    if planned:
        rows.append(
            Row(
                "suite scaling, " + ", ".join(f"`{n}`" for n in planned),
                NOT_MEASURED + " (the run stopped first)",
            )
        )
    return rows or [Row("suite", NOT_IN_RESULTS)]


@dataclass(frozen=True)
class Source:
    """A results file (or a glob of which the latest is taken), its rows, the command that writes it."""

    pattern: str
    rows: Callable[[dict], Rows]
    command: str
    what: str  # the claim shown when the file is missing
    headline: bool = False  # that "not measured" row is in README.md's short table too


def bench(name: str, args: str = "", nice: bool = False) -> str:
    """The command line that runs ``bench/NAME.py`` from the repository root."""
    return f"{'nice -n 10 ' if nice else ''}{PY} -m bench.{name}{' ' + args if args else ''}"


SOURCES: tuple[Source, ...] = (
    Source(
        "sim_speed-basement.json", sim_speed, bench("sim_speed"), "simulator speed", headline=True
    ),
    Source("polar_fig41.json", polar, bench("polar_fig41"), "polar controller (thesis Fig. 4.1)"),
    Source(
        "potential_field_fig310.json",
        potential,
        bench("potential_field_fig310"),
        "potential field (thesis Fig. 3.10)",
    ),
    Source(
        "backend_accuracy.json",
        backend,
        bench("backend_accuracy"),
        "back-end accuracy",
        headline=True,
    ),
    Source("graph_real.json", graph_real, bench("graph_real"), "graph optimize on the real graphs"),
    Source("deskew_compare.json", deskew, bench("deskew_compare"), "deskew comparison"),
    Source(
        "recon_accuracy.json",
        recon,
        bench("recon_accuracy"),
        "reconstruction accuracy",
        headline=True,
    ),
    Source(
        "mine_seeds.json",
        mine_seeds,
        bench("mine_seeds", "--jobs 2"),
        "mine survey end to end, many seeds",
        headline=True,
    ),
    Source("survey.json", survey, bench("survey"), "survey deliverables, mine", headline=True),
    Source(
        "survey_seed2.json",
        survey,
        bench("survey", "--seed 2"),
        "survey deliverables, mine, seeds 2/3",
        headline=True,
    ),
    Source("recon_box.json", box, bench("recon_box"), "thesis box"),
    Source("corridor_static.json", corridor, bench("corridor_static"), "corridor, static nodding"),
    Source(
        "pf_mit_csail.json",
        pf_csail,
        bench("pf_mit_csail"),
        "2D PF SLAM on mit-csail",
        headline=True,
    ),
    Source(
        "slam2d_real.json",
        slam2d_real,
        bench("slam2d_real", "--jobs 2"),
        "2D SLAM on the real logs",
        headline=True,
    ),
    Source(
        "explore_accuracy.json",
        explore,
        bench("explore_accuracy"),
        "exploration, basement",
        headline=True,
    ),
    Source(
        "explore_seeds.json",
        explore_seeds,
        bench("explore_seeds"),
        "exploration, basement, many seeds",
        headline=True,
    ),
    Source(
        "explore_seeds_former_model.json",
        explore_seeds,
        bench(
            "explore_seeds",
            "--name explore_seeds_former_model "
            '--over \'{"nav":{"pf_odometry_alphas":[0.0025,0.0004,0.0009,0.0004],"pf_min_motion_std":null,'
            '"pf_estimate":"best_weight"}}\'',
        ),
        "exploration, basement, many seeds, former motion model",
    ),
    Source(
        "explore_accuracy_mine.json",
        explore,
        bench(
            "explore_accuracy", "--worlds mine --strategies frontier --name explore_accuracy_mine"
        ),
        "exploration, mine",
        headline=True,
    ),
    Source("driver_cpu.json", driver_cpu, bench("driver_cpu"), "driver CPU"),
    Source("kill_recorder.json", kill, bench("kill_recorder"), "killed recorder"),
    Source("fuzz_full.json", fuzz, bench("fuzz_full"), "fuzzed readers"),
    Source(
        "loop_registration.json",
        loop_registration,
        bench("loop_registration", "--bag basement=BAG --bag mine=BAG", nice=True),
        "loop registration",
    ),
    Source(
        "loop_registration_laps.json",
        loop_registration,
        bench(
            "loop_registration",
            "--bag mine-laps-900=BAG --bag mine-laps-1800=BAG --name loop_registration_laps",
            nice=True,
        ),
        "loop registration, repeated mine laps",
    ),
    Source("faults-basement.json", faults, bench("faults", "--duration 300"), "simulated faults"),
    Source("????-??-??-*.json", suite, bench("suite", nice=True), "benchmark suite"),
)

# what an absolute path outside the repository becomes in a printed command, by the option before it
PLACEHOLDERS = {"bag": "BAG", "keep": "DIR", "log": "LOG", "out": "OUT", "results": "DIR"}
_BENCH_SCRIPT = re.compile(
    r"^(?P<nice>nice -n \d+ )?(?:(?:\S*/)?python3?\s+)?bench/(?P<name>\w+)\.py(?P<args>\s.*)?$"
)
_ABSOLUTE = re.compile(
    r"(?P<opt>--(?P<name>[\w-]+)[ =](?:[\w.-]+=)?)?(?P<path>(?<![\w.])/[^\s'\"`]+)"
)
# a path option's value that is a bare name: how bench.common records a path outside the repo
_NAME_ONLY = re.compile(
    r"(?P<opt>--(?P<name>[\w-]+)[ =](?:[\w.-]+=)?)(?P<value>[^\s/'\"`]+)(?=\s|$)"
)


def portable(command: str, root: Path = ROOT) -> str:
    """``command`` as run from the repository root: a bench script as ``.venv/bin/python -m bench.NAME``,
    paths inside the repository relative, paths outside it (one run's bags and folders) a placeholder:
    absolute ones, and the bare names a results file records for them (``--bag mine=mine-900``)."""
    m = _BENCH_SCRIPT.match(command.strip())
    if m:
        command = f"{m['nice'] or ''}{PY} -m bench.{m['name']}{m['args'] or ''}"

    def path(p: re.Match) -> str:
        text = p["path"]
        try:
            rel = Path(text).resolve().relative_to(root.resolve())
        except ValueError:
            return (p["opt"] or "") + PLACEHOLDERS.get(p["name"] or "", "PATH")
        return (p["opt"] or "") + (str(rel) if str(rel) != "." else ".")

    def name_only(p: re.Match) -> str:
        if p["name"] in PLACEHOLDERS and not (root / p["value"]).exists():
            return p["opt"] + PLACEHOLDERS[p["name"]]
        return p[0]

    return _NAME_ONLY.sub(name_only, _ABSOLUTE.sub(path, command))


def _latest(results_dir: Path, pattern: str) -> Path | None:
    """The file itself, or for a glob the newest by name (dates first), a full run before a quick one."""
    if "*" not in pattern and "?" not in pattern:
        p = results_dir / pattern
        return p if p.exists() else None
    found = sorted(
        results_dir.glob(pattern),
        key=lambda p: (p.name[:10], not p.stem.endswith("-quick"), p.name),
    )
    return found[-1] if found else None


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def rows(results_dir: Path) -> list[dict[str, Any]]:
    """Every row of the full table, in order: claim, figure, from, command, headline, and host/cpu."""
    out: list[dict[str, Any]] = []
    for s in SOURCES:
        path = _latest(results_dir, s.pattern)
        r: Results | None = load(path) if path is not None else None
        if r is None:
            out.append(
                {
                    "claim": s.what,
                    "figure": NOT_MEASURED,
                    "from": f"no `{s.pattern}`",
                    "command": s.command,
                    "headline": s.headline,
                    "machine": None,
                }
            )
            continue
        # sessions run on different machines under one host name: keep every CPU seen
        machine = (
            (
                r.host,
                f"{r.cpu or 'CPU not recorded'}, {r.cores} cores" if r.cores else (r.cpu or ""),
            )
            if r.host
            else None
        )
        recorded = r.figures.get("command")  # some benches record the command they ran
        command = portable(recorded) if isinstance(recorded, str) and recorded else s.command
        for row in s.rows(r.figures):
            out.append(
                {
                    "claim": row.claim,
                    "figure": row.figure,
                    "from": r.source,
                    "command": command,
                    "headline": row.headline,
                    "machine": machine,
                }
            )
    return out


def table(results_dir: Path, headline_only: bool = False) -> tuple[str, list[dict[str, Any]]]:
    """The markdown of a region (between the markers) and its rows: all of them (docs/results.md), or
    only the headline rows (README.md)."""
    shown = [r for r in rows(results_dir) if r["headline"] or not headline_only]
    machines: dict[str, set[str]] = {}
    for r in shown:
        if r["machine"]:
            machines.setdefault(r["machine"][0], set()).add(r["machine"][1])
    which = "the headline rows of docs/results.md" if headline_only else "one row per claim"
    lines = [
        f"<!-- generated by `{PY} -m bench.readme_results` from bench/results/*.json ({which}): edit the "
        "benches, not this table -->",
        "",
        "| what | figure | from (file @ revision (machine, date)) | command |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {_cell(r['claim'])} | {_cell(r['figure'])} | {r['from']} | `{_cell(r['command'])}` |"
        for r in shown
    ]
    if machines:
        lines += [
            "",
            "Machines: "
            + "; ".join(
                f"`{h}`: {' or '.join(sorted(d))} (the file's `machine` says which)"
                for h, d in sorted(machines.items())
            )
            + ".",
        ]
    return "\n".join(lines), shown


def splice(text: str, region: str, name: str = "README.md") -> str:
    """``text`` with everything between the markers replaced by ``region``.

    Raises:
        ValueError: the markers are missing, repeated or out of order.
    """
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise ValueError(f"{name}: needs exactly one '{BEGIN}' and one '{END}' marker")
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    if b < a:
        raise ValueError(f"{name}: '{END}' comes before '{BEGIN}'")
    return text[:a] + "\n" + region + "\n" + text[b:]


def rewrite(target: Path, results_dir: Path, headline_only: bool = False) -> bool:
    """Regenerate ``target``'s region from ``results_dir`` (all rows, or only the headline rows); True
    when it changed (written atomically)."""
    from muqi_graph.io.atomic import atomic_path

    old = target.read_text()
    new = splice(old, table(results_dir, headline_only)[0], target.name)
    if new == old:
        return False
    with atomic_path(target) as tmp:
        tmp.write_text(new)
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--full",
        type=Path,
        default=FULL,
        help="the file that gets every row (default docs/results.md)",
    )
    ap.add_argument(
        "--readme",
        type=Path,
        default=README,
        help="the file that gets the headline rows (default README.md)",
    )
    ap.add_argument("--results", type=Path, default=ROOT / "bench" / "results")
    ap.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 when a region is out of date"
    )
    args = ap.parse_args()
    targets = ((args.full, False), (args.readme, True))
    stale = []
    try:
        for target, headline_only in targets:
            text = target.read_text()
            region, _ = table(args.results, headline_only)
            if splice(text, region, str(target)) != text:
                stale.append(target)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        for target, _ in targets:
            print(
                f"{target}: results region is out of date"
                if target in stale
                else f"{target}: up to date",
                file=sys.stderr,
            )
        return 1 if stale else 0
    for target, headline_only in targets:
        changed = rewrite(target, args.results, headline_only)
        print(f"{target}: {'rewritten' if changed else 'already up to date'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
