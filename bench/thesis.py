"""The thesis' experiments as named scenarios: the thesis' figure beside ours, from the results files.

Scenarios (thesis: /work/shared/docs/thesis-digest.md, "Results to beat"):

* ``polar``: polar controller, origin -> (3 m, 3 m, 90 deg), Fig. 4.1 (``polar_fig41.json``);
* ``potential_field``: start (2, 18), goal (10, 4), three obstacles, Fig. 3.10
  (``potential_field_fig310.json``);
* ``box``: 40 s static nodding in the box, Figs. 4.9-4.11 (``recon_box.json``);
* ``corridor``: 70 s static nodding in a corridor, Figs. 4.12-4.13 (``corridor_static.json``);
* ``basement_map``: the basement's 3D map and its plan slice, Figs. 4.16-4.18
  (``recon_accuracy.json``, mission ``basement``);
* ``basement_exploration``: the autonomous basement mission, Figs. 4.15 (``explore_accuracy.json``).

Without ``--run`` the table is assembled from the latest results files (each row says which file
and revision its figure comes from; "not measured" where the file is missing). With ``--run`` the
cheap scenarios (polar, potential field, box, corridor) are run first, one process each, under
``nice``. Writes bench/results/thesis.json and bench/results/thesis.md and prints the table.

    .venv/bin/python -m bench.thesis [--run] [--results DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.common import RESULTS, write_results
from bench.results_files import NOT_IN_RESULTS, NOT_MEASURED, Results, dig, load

BENCH = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Scenario:
    """A thesis experiment: where our figure is and how it is made."""

    name: str
    thesis_figure: str  # the thesis' figure number and number(s), quoted from the digest
    results_file: str
    command: str
    ours: Callable[[dict[str, Any]], str]  # figures -> our figure(s) as text
    cheap: bool = False  # run by --run


def _cm(v: float | None) -> str:
    return NOT_IN_RESULTS if v is None else f"{v * 100:.2f} cm"


def _polar(f: dict) -> str:
    s, e, h, o = (
        f.get(k)
        for k in ("settle_s", "final_error_m", "final_heading_error_deg", "heading_overshoot_deg")
    )
    if s is None or e is None:
        return NOT_IN_RESULTS
    out = f"settles in {s:.2f} s; final error {_cm(e)}"
    if h is not None:
        out += f", {h:.2f} deg"
    if o is not None:
        out += f"; heading overshoot {o:.2f} deg"
    return out


def _potential(f: dict) -> str:
    if f.get("reached") is None:
        return NOT_IN_RESULTS
    out = f"goal {'reached' if f['reached'] else 'NOT reached'}"
    if f.get("steps") is not None:
        out += f" in {f['steps']} steps"
    if f.get("final_error_m") is not None:
        out += f", final error {_cm(f['final_error_m'])}"
    if f.get("path_length_m") is not None and f.get("straight_line_m") is not None:
        out += f"; path {f['path_length_m']:.2f} m (straight line {f['straight_line_m']:.2f} m)"
    if f.get("min_clearance_m") is not None:
        out += f"; min clearance {f['min_clearance_m']:.2f} m"
    if f.get("obstacle_layout_source"):
        out += f"; obstacle layout {f['obstacle_layout_source']}"
    return out


def _box(f: dict) -> str:
    walls = f.get("walls")
    if not isinstance(walls, dict) or not walls:
        return NOT_IN_RESULTS
    parts = []
    for name in ("x-", "x+", "y-", "y+"):
        w = walls.get(name, {})
        if w.get("cloud_mean_m") is None:
            parts.append(f"{name} {NOT_IN_RESULTS}")
            continue
        txt = f"{name} {w['cloud_mean_m']:.4f} m sd {w['cloud_sd_m'] * 1000:.1f} mm"
        if w.get("raw_mean_m") is not None:
            txt += f" (raw beams {w['raw_mean_m']:.4f} m sd {w['raw_sd_m'] * 1000:.1f} mm)"
        parts.append(txt)
    return "fused cloud: " + "; ".join(parts)


def _corridor(f: dict) -> str:
    mounts = f.get("mounts")
    if not isinstance(mounts, dict) or not mounts:
        return NOT_IN_RESULTS
    parts = []
    for name, m in mounts.items():
        walls = [
            p
            for p in m.get("planes", [])
            if p["plane"].startswith("wall") and p.get("error_m") is not None
        ]
        cols = [
            p
            for p in m.get("planes", [])
            if p["plane"].startswith("column") and p.get("error_m") is not None
        ]
        tilt = m.get("tilt_deg", ["?", "?"])
        txt = f"{name} mount ({tilt[0]:+g}..{tilt[1]:+g} deg): "
        if walls:
            txt += "walls " + ", ".join(
                f"{p['plane'][5:]} {p['error_m'] * 1000:+.1f} mm sd {p['sd_m'] * 1000:.1f} mm"
                for p in walls
            )
        w = m.get("corridor_width_error_m")
        if w is not None:
            txt += f", width error {w * 1000:+.2f} mm"
        txt += f"; {m.get('columns_seen', '?')} of {m.get('columns_in_range', '?')} column faces in range seen"
        if cols:
            txt += f" (errors {min(p['error_m'] for p in cols) * 1000:+.1f} to {max(p['error_m'] for p in cols) * 1000:+.1f} mm)"
        txt += f"; ceiling {'seen' if m.get('ceiling_seen') else 'not seen'}"
        parts.append(txt)
    pos = f.get("position")
    where = (
        f"at ({pos[0]:g} m, {pos[1]:g} m), {f.get('duration_s', float('nan')):g} s: " if pos else ""
    )
    return where + "; ".join(parts)


def _basement_map(f: dict) -> str:
    b = dig(f, "missions", "basement")
    if not isinstance(b, dict):
        return NOT_IN_RESULTS
    plan = [r for r in b.get("plan_dimensions") or [] if r.get("error_m") is not None]
    if plan:
        worst = max(plan, key=lambda r: abs(r["error_m"]))
        worst_rel = max(plan, key=lambda r: abs(r["error_m"]) / r["nominal_m"])
        txt = (
            f"plan slice at {worst.get('slice_height_m', float('nan')):g} m: largest error "
            f"{abs(worst['error_m']) * 100:.2f} cm ({worst['name']}, {worst['nominal_m']:g} m), largest relative "
            f"{abs(worst_rel['error_m']) / worst_rel['nominal_m'] * 100:.3f} % ({worst_rel['name']}), "
            f"{len(plan)} dimensions"
        )
    else:
        txt = f"plan slice: {NOT_IN_RESULTS}"
    if b.get("rms_m") is not None:
        txt += f"; cloud-to-mesh RMS {_cm(b['rms_m'])}"
    if b.get("completeness") is not None:
        txt += f", completeness (5 cm) {b['completeness'] * 100:.1f} %"
    traj = b.get("trajectory")
    if traj is not None:
        txt += "; beams placed with " + (
            "the ground truth"
            if traj == "ground_truth"
            else f"the run's optimised trajectory ({traj})"
        )
    return txt


def _basement_exploration(f: dict) -> str:
    runs = f.get("runs")
    if not isinstance(runs, list) or not runs:
        return NOT_IN_RESULTS
    parts = []
    for r in runs:
        if r.get("world") != "basement":
            continue
        parts.append(
            f"{r.get('strategy')}/{r.get('scan_mode')}: coverage {r.get('coverage_pct', float('nan')):.1f} % "
            f"in {r.get('sim_time_s', float('nan')):.0f} s, {r.get('distance_m', float('nan')):.1f} m, "
            f"{r.get('collisions')} collisions, home error {_cm(r.get('home_error_m'))}, "
            f"PF RMSE {_cm(r.get('pf_rmse_m'))}"
        )
    return "; ".join(parts) or NOT_IN_RESULTS


PY = ".venv/bin/python"
SCENARIOS: tuple[Scenario, ...] = (
    Scenario(
        "polar",
        "Fig. 4.1: origin to (3 m, 3 m, 90 deg) in under 20 s, some orientation overshoot",
        "polar_fig41.json",
        f"{PY} -m bench.polar_fig41",
        _polar,
        cheap=True,
    ),
    Scenario(
        "potential_field",
        "Fig. 3.10: start (2, 18) to goal (10, 4) round three obstacles (a figure, "
        "no numbers; obstacle positions not in the text)",
        "potential_field_fig310.json",
        f"{PY} -m bench.potential_field_fig310",
        _potential,
        cheap=True,
    ),
    Scenario(
        "box",
        "Figs. 4.9-4.11: walls x = -0.44/+0.44, y = -0.255/+0.255 m measured at "
        "-0.439/0.445/-0.253/0.248 m, sd 8/11/3/3 mm (40 s static nodding)",
        "recon_box.json",
        f"{PY} -m bench.recon_box",
        _box,
        cheap=True,
    ),
    Scenario(
        "corridor",
        "Figs. 4.12-4.13: 70 s static nodding (+-15 deg servo) in the middle of a corridor: "
        "walls and columns mapped, no ceiling; no numbers",
        "corridor_static.json",
        f"{PY} -m bench.corridor_static",
        _corridor,
        cheap=True,
    ),
    Scenario(
        "basement_map",
        "Figs. 4.16-4.18: plan slice against the real dimensions: 5 cm absolute, "
        "0.455 % relative (cloud cleaned by hand)",
        "recon_accuracy.json",
        f"{PY} -m bench.recon_accuracy --only basement --run basement=RUN",
        _basement_map,
    ),
    Scenario(
        "basement_exploration",
        "Fig. 4.15: 5 min autonomous mission at 0.05-0.3 m/s, random goals in "
        "free space, gmapping 2D map; no accuracy figure",
        "explore_accuracy.json",
        f"{PY} -m bench.explore_accuracy --thesis-mode",
        _basement_exploration,
    ),
)


def assemble(results_dir: Path) -> list[dict[str, Any]]:
    """One row per scenario: thesis figure, ours (or "not measured"), source, command."""
    rows = []
    for s in SCENARIOS:
        r: Results | None = load(results_dir / s.results_file)
        row: dict[str, Any] = {
            "scenario": s.name,
            "thesis": s.thesis_figure,
            "command": s.command,
            "results_file": s.results_file,
        }
        if r is None:
            row |= {
                "ours": f"{NOT_MEASURED} (no {s.results_file})",
                "source": None,
                "revision": None,
                "machine": None,
            }
        else:
            row |= {
                "ours": s.ours(r.figures),
                "source": r.source,
                "revision": r.revision or None,
                "machine": r.host or None,
                "date": r.date or None,
            }
        rows.append(row)
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    def cell(text: str) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = ["| scenario | thesis | ours | from | command |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {cell(r['thesis'])} | {cell(r['ours'])} | {r['source'] or '-'} | "
            f"`{cell(r['command'])}` |"
        )
    return "\n".join(lines) + "\n"


def run_cheap() -> list[str]:
    """Run the cheap scenarios' benches (one process each, nice 10); the names of those that failed."""
    root = BENCH.parent
    failed = []
    for s in SCENARIOS:
        if not s.cheap:
            continue
        module = s.command.split()[2]  # ".venv/bin/python -m bench.NAME"
        print(f"running {module} ...", flush=True)
        p = subprocess.run(
            ["nice", "-n", "10", sys.executable, "-m", module],
            cwd=root,
            capture_output=True,
            text=True,
        )
        tail = (p.stdout.strip().splitlines() or [""])[-1]
        print(
            f"  {tail}"
            if p.returncode == 0
            else f"  FAILED (exit {p.returncode}): {p.stderr.strip()[-400:]}"
        )
        if p.returncode != 0:
            failed.append(s.name)
    return failed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="store_true", help="run the cheap scenarios first")
    ap.add_argument(
        "--results",
        type=Path,
        default=RESULTS,
        help="results folder to read (default bench/results)",
    )
    args = ap.parse_args()
    failed = run_cheap() if args.run else []
    rows = assemble(args.results)
    md = markdown(rows)
    print(md, end="")
    path = write_results("thesis", {"scenarios": rows, "ran": bool(args.run), "failed": failed})
    (RESULTS / "thesis.md").write_text(
        "# The thesis' experiments beside ours\n\n"
        "Generated by `.venv/bin/python -m bench.thesis` from bench/results/*.json.\n\n" + md
    )
    print(f"wrote {path} and {RESULTS / 'thesis.md'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
