"""Issue 24's acceptance bench, foreign recordings: missions without wheel odometry, a mount to
calibrate, a static recording; every stage a ``muqi`` command in its own process, as a user runs it.

On the default configuration (no tuning), for each seed (``--seeds``, default 0):

1. **Without wheel odometry.** The 5-minute basement mission (``muqi simulate -o BAG --seed S``:
   basement, its survey route, 300 s) processed (``muqi process X -o RUN``) (a) as recorded,
   (b) with ``/odom`` and ``/tf`` dropped (``muqi bag filter BAG -o X --drop /odom,/tf``), (c) with
   ``/odom``, ``/tf`` and ``/imu`` dropped. Figures: the sweep ATE (SE(3)-aligned,
   ``RUN/metrics.json`` ``accuracy.sweep_ate_optimized.rmse``) and the cloud-to-mesh RMS as placed
   by the bag's ``T_world_odom`` (``muqi evaluate map RUN/cloud.ply basement --bag BAG --json``,
   ``cloud_to_mesh.rms_m``; BAG, the original, gives the placement and the ground truth for every
   case). Targets: (b) sweep ATE <= 2 cm, (c) <= 5 cm, (b)'s cloud RMS <= 1.5 x (a)'s.
2. **Calibration.** The same bag with the tilt 40 ms late and no ``/tf_static``
   (``muqi bag filter BAG -o L --delay /tilt:0.04 --drop /tf_static``), calibrated from a wrong
   config (``sweeps: {laser_offset: 0.0}``: ``muqi --config wrong.yaml calibrate L -o calib.yaml
   --json``), then ``muqi --config calib.yaml process L -o RUN`` and its cloud RMS as above.
   Targets: laser_offset 0.040 m +- 3 mm, tilt_lag_s 0.040 s +- 5 ms, cloud RMS within 10 % of
   case (a)'s (the correct processing of the original bag; at most 1.10 x). And the servo case:
   ``muqi bag filter BAG -o I --tilt-as-int32 /tilt --tilt-zero-deg 90 --tilt-rate 6``, then
   ``muqi calibrate I -o calib_int.yaml --json``: tilt_zero_deg within 0.5 deg of 90.
3. **Static.** 60 s of the robot standing at the basement's start pose, nodding. ``muqi simulate``
   has no standing option for a world with a route, so the bench gives it a route of one waypoint
   at the start pose (reached at once) and ``sim: {stop_at_route_end: false}`` (simulation only):
   ``muqi --config stand.yaml simulate --world basement --route stand.yaml --start X Y YAW
   --duration 60 --seed S -o ST``; then ``--drop /odom,/tf``, ``muqi process`` and
   ``muqi evaluate map ... --bag ST --json -o EVAL``. Target: every wall within 1 cm RMS.
   The per-wall RMS is ``muqi evaluate map``'s ``planes`` (the cloud's points grouped by the
   plane of their nearest true triangle, ``eval/map_metrics.py``; walls with at least 500 points):
   the bench checks the worst wall's (``worst_wall_rms_m``) against 1 cm and reports every wall,
   the overall RMS as placed and the dimension checks.

Commands run under ``nice`` from the repository root; each one's stdout and stderr are kept in
``WORK/logs/``. A failing command is reported with its error line (the stages that need its
output are skipped, the rest run). Prints a table with pass/fail per target (and the spread over
the seeds when there are several); writes ``bench/results/foreign_bags.json`` (atomically).

    .venv/bin/python -m bench.foreign_bags [--seeds 0,1] [--work DIR] [--keep] [--reuse] [--duration 300]
        [--static-duration 60]

``--work`` (default a new temporary folder) holds the bags and run folders; it is removed at the
end unless ``--keep`` (with a given ``--work`` only what the bench wrote there is removed).
``--reuse`` skips a command whose output is already in the work folder (after a ``--keep`` run).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import (
    Runner,
    StageFailed,
    bench_command,
    json_out,
    repo_path,
    write_results,
)

NAME = "foreign_bags"
WORLD = "basement"
LASER_OFFSET_TRUE = 0.040  # m, the simulated mount's d (the default config's)
TILT_LAG_TRUE = 0.040  # s, the --delay given to /tilt
TARGETS = {
    "b_sweep_ate_m": 0.02,
    "c_sweep_ate_m": 0.05,
    "b_cloud_rms_over_a": 1.5,
    "calib_laser_offset_tol_m": 0.003,
    "calib_tilt_lag_tol_s": 0.005,
    "calib_cloud_rms_over_a": 1.10,
    "int32_zero_tol_deg": 0.5,
    "static_wall_rms_m": 0.01,
}
CASES = {
    "a": ("as recorded", None),
    "b": ("no /odom, /tf", "/odom,/tf"),
    "c": ("no /odom, /tf, /imu", "/odom,/tf,/imu"),
}


def _process_and_evaluate(
    r: Runner,
    bag: Path,
    run: Path,
    truth_bag: Path,
    label: str,
    config: Path | None = None,
    eval_out: Path | None = None,
) -> dict[str, Any]:
    """``muqi [--config C] process BAG -o RUN`` and ``muqi evaluate map RUN/cloud.ply basement
    --bag TRUTH --json [-o EVAL_OUT]``: the figures of the run."""
    pre = ["--config", str(config)] if config is not None else []
    t0 = time.perf_counter()
    out = r.muqi([*pre, "process", str(bag), "-o", str(run), "--force"], f"process-{label}", run)
    wall = time.perf_counter() - t0
    m = json.loads((run / "metrics.json").read_text())
    acc = m.get("accuracy") if isinstance(m.get("accuracy"), dict) else {}
    ev = json_out(
        r.muqi(
            ["evaluate", "map", str(run / "cloud.ply"), WORLD, "--bag", str(truth_bag), "--json"]
            + (["-o", str(eval_out)] if eval_out is not None else []),
            f"evaluate-{label}",
        )
    )
    c = ev["cloud_to_mesh"]
    return {
        "bag": bag,
        "run": run,
        "process_wall_s": round(wall, 1),
        "summary_notes": [
            ln.split(None, 1)[1] for ln in out.splitlines() if ln.startswith("note ")
        ],
        "ingest_notes": m.get("ingest_notes"),
        "sweeps": m.get("sweeps"),
        "loops_accepted": m.get("loops_accepted"),
        "loop_candidates": m.get("loop_candidates"),
        "loops_true": acc.get("loops_true"),
        "loops_false": acc.get("loops_false"),
        "sweep_ate_m": (acc.get("sweep_ate_optimized") or {}).get("rmse"),
        "sweep_ate_kiss_icp_m": (acc.get("sweep_ate_kiss_icp") or {}).get("rmse"),
        "scan_ate_m": (acc.get("scan_ate_optimized") or {}).get("rmse"),
        "path_length_gt_m": acc.get("ground_truth_path_length_m"),
        "timings_s": m.get("timings_s"),
        "placement": ev.get("placement"),
        "cloud_points": ev.get("points"),
        "cloud_rms_m": c["rms_m"],
        "cloud_p95_m": c["p95_m"],
        "worst_wall_rms_m": ev.get("worst_wall_rms_m"),
        "walls": [
            {k: pl.get(k) for k in ("normal", "offset_m", "points", "rms_m")}
            for pl in ev.get("planes", [])
            if pl.get("kind") == "wall"
        ],
        "completeness": ev.get("completeness"),
        "dimensions": [
            {k: d.get(k) for k in ("name", "nominal_m", "measured_m", "error_m", "why")}
            for d in ev.get("dimensions", [])
        ],
    }


def _seed(r: Runner, seed: int, duration: float, static_duration: float) -> dict[str, Any]:
    """All the stages for one seed; a failed command is recorded and the stages after it that
    need its output are skipped."""
    w = r.work / f"seed{seed}"
    w.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"errors": []}

    def attempt(key: str, fn: Any) -> Any:
        try:
            return fn()
        except StageFailed as exc:
            res["errors"].append({"stage": key, "error": str(exc)})
            res[key] = {"failed": str(exc)}
            return None

    bag = w / "mission"
    print(f"seed {seed}: the {WORLD} mission", flush=True)
    sim = attempt(
        "mission",
        lambda: json_out(
            r.muqi(
                [
                    "simulate",
                    "-o",
                    str(bag),
                    "--seed",
                    str(seed),
                    "--duration",
                    f"{duration:g}",
                    "--json",
                    "--force",
                ],
                f"s{seed}-simulate",
                bag,
            )
            or "{}"
        ),
    )
    if sim is not None:
        res["mission"] = {
            k: sim.get(k)
            for k in ("world", "seed", "duration_s", "distance_m", "end_reason", "route_completed")
        }
        # 1. with and without wheel odometry and IMU
        cases: dict[str, Any] = {}
        for key, (label, drop) in CASES.items():
            src = bag if drop is None else w / f"bag_{key}"

            def case(src: Path = src, drop: str | None = drop, key: str = key) -> dict[str, Any]:
                if drop is not None:
                    r.muqi(
                        ["bag", "filter", str(bag), "-o", str(src), "--drop", drop, "--force"],
                        f"s{seed}-filter-{key}",
                        src,
                    )
                return _process_and_evaluate(r, src, w / f"run_{key}", bag, f"s{seed}-{key}")

            fig = attempt(f"case_{key}", case)
            cases[key] = (fig if fig is not None else res.pop(f"case_{key}")) | {
                "label": label,
                "dropped": drop,
            }
        res["cases"] = cases
        # 2. calibration: tilt 40 ms late, no /tf_static, a config with d = 0
        lag = w / "bag_lag"
        wrong = w / "wrong.yaml"
        wrong.write_text("sweeps: {laser_offset: 0.0}\n")
        calib = w / "calib.yaml"

        def calibration() -> dict[str, Any]:
            r.muqi(
                [
                    "bag",
                    "filter",
                    str(bag),
                    "-o",
                    str(lag),
                    "--delay",
                    "/tilt:0.04",
                    "--drop",
                    "/tf_static",
                    "--force",
                ],
                f"s{seed}-filter-lag",
                lag,
            )
            cal = json_out(
                r.muqi(
                    [
                        "--config",
                        str(wrong),
                        "calibrate",
                        str(lag),
                        "-o",
                        str(calib),
                        "--json",
                        "--force",
                    ],
                    f"s{seed}-calibrate-lag",
                )
            )
            e = cal["estimates"]
            out: dict[str, Any] = {
                "bag": lag,
                "config_in": "sweeps: {laser_offset: 0.0}",
                "estimates": e,
                "tilt_sign": cal.get("tilt_sign"),
                "plane_rms_mm": cal.get("plane_rms_mm"),
                "notes": cal.get("notes"),
                "laser_offset_m": e["laser_offset"]["value"],
                "laser_offset_sigma_m": e["laser_offset"]["sigma"],
                "tilt_lag_s": e["tilt_lag_s"]["value"],
                "tilt_lag_sigma_s": e["tilt_lag_s"]["sigma"],
                "tilt_zero_deg": e["tilt_zero_deg"]["value"],
            }
            try:
                out["run"] = _process_and_evaluate(
                    r, lag, w / "run_lag", bag, f"s{seed}-lag", calib
                )
            except StageFailed as exc:
                res["errors"].append({"stage": "calibration_process", "error": str(exc)})
                out["run"] = {"failed": str(exc)}
            return out

        cal = attempt("calibration", calibration)
        if cal is not None:
            res["calibration"] = cal
        intb = w / "bag_int32"

        def int32() -> dict[str, Any]:
            r.muqi(
                [
                    "bag",
                    "filter",
                    str(bag),
                    "-o",
                    str(intb),
                    "--tilt-as-int32",
                    "/tilt",
                    "--tilt-zero-deg",
                    "90",
                    "--tilt-rate",
                    "6",
                    "--force",
                ],
                f"s{seed}-filter-int32",
                intb,
            )
            cal = json_out(
                r.muqi(
                    [
                        "calibrate",
                        str(intb),
                        "-o",
                        str(w / "calib_int32.yaml"),
                        "--json",
                        "--force",
                    ],
                    f"s{seed}-calibrate-int32",
                )
            )
            e = cal["estimates"]
            return {
                "bag": intb,
                "estimates": e,
                "tilt_interpolation": cal.get("tilt_interpolation"),
                "notes": cal.get("notes"),
                "tilt_zero_deg": e["tilt_zero_deg"]["value"],
                "tilt_zero_sigma_deg": e["tilt_zero_deg"]["sigma"],
                "tilt_lag_s": e["tilt_lag_s"]["value"],
            }

        i32 = attempt("int32", int32)
        if i32 is not None:
            res["int32"] = i32
    # 3. standing still, nodding, no wheel odometry
    st = attempt("static", lambda: _static(r, w, seed, static_duration))
    if st is not None:
        res["static"] = st
    return res


def _static(r: Runner, w: Path, seed: int, duration: float) -> dict[str, Any]:
    """Simulate the robot standing at the world's start pose, drop /odom and /tf, process, evaluate."""
    from muqi_graph.sim.world import builtin_world

    x, y, yaw = builtin_world(WORLD).start_pose
    route = w / "stand_route.yaml"
    route.write_text(f"waypoints:\n  - [{x}, {y}, {math.degrees(yaw)}]\n")
    sim_cfg = w / "stand_sim.yaml"
    sim_cfg.write_text("sim: {stop_at_route_end: false}\n")
    bag, drop = w / "static", w / "static_no_odom"
    sim = json_out(
        r.muqi(
            [
                "--config",
                str(sim_cfg),
                "simulate",
                "--world",
                WORLD,
                "--route",
                str(route),
                "--start",
                f"{x}",
                f"{y}",
                f"{math.degrees(yaw)}",
                "--duration",
                f"{duration:g}",
                "--seed",
                str(seed),
                "-o",
                str(bag),
                "--json",
                "--force",
            ],
            f"s{seed}-simulate-static",
            bag,
        )
        or "{}"
    )
    r.muqi(
        ["bag", "filter", str(bag), "-o", str(drop), "--drop", "/odom,/tf", "--force"],
        f"s{seed}-filter-static",
        drop,
    )
    # -o: the per-wall residual histograms (the command's only per-wall output)
    ev_dir = w / "run_static" / "eval_map"
    fig = _process_and_evaluate(r, drop, w / "run_static", bag, f"s{seed}-static", eval_out=ev_dir)
    return fig | {
        "stand_pose": [x, y, math.degrees(yaw)],
        "duration_s": sim.get("duration_s"),
        "distance_m": sim.get("distance_m"),
        "walls_hist": ev_dir / "walls_hist.png",
    }


def _get(d: dict[str, Any], *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _checks(s: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets of one seed: name, value, target text, ok (None: not measured)."""
    T = TARGETS
    a_rms = _get(s, "cases", "a", "cloud_rms_m")
    b_rms = _get(s, "cases", "b", "cloud_rms_m")
    b_ate = _get(s, "cases", "b", "sweep_ate_m")
    c_ate = _get(s, "cases", "c", "sweep_ate_m")
    d = _get(s, "calibration", "laser_offset_m")
    lag = _get(s, "calibration", "tilt_lag_s")
    l_rms = _get(s, "calibration", "run", "cloud_rms_m")
    z = _get(s, "int32", "tilt_zero_deg")
    st = _get(s, "static", "worst_wall_rms_m")

    def ratio(x: Any, y: Any) -> float | None:
        return None if x is None or y is None or y == 0 else x / y

    def row(name: str, value: Any, shown: str, target: str, ok: Any) -> dict[str, Any]:
        return {
            "target": name,
            "value": value,
            "shown": shown if value is not None else "not measured",
            "wanted": target,
            "ok": None if value is None else bool(ok),
        }

    rb, rl = ratio(b_rms, a_rms), ratio(l_rms, a_rms)
    return [
        row(
            "(b) no /odom,/tf: sweep ATE",
            b_ate,
            f"{100 * (b_ate or 0):.2f} cm",
            "<= 2 cm",
            b_ate is not None and b_ate <= T["b_sweep_ate_m"],
        ),
        row(
            "(c) no /odom,/tf,/imu: sweep ATE",
            c_ate,
            f"{100 * (c_ate or 0):.2f} cm",
            "<= 5 cm",
            c_ate is not None and c_ate <= T["c_sweep_ate_m"],
        ),
        row(
            "(b) cloud RMS / (a) cloud RMS",
            rb,
            f"{rb or 0:.2f} x",
            "<= 1.5 x",
            rb is not None and rb <= T["b_cloud_rms_over_a"],
        ),
        row(
            "calibrated laser_offset",
            d,
            f"{1000 * (d or 0):.1f} mm",
            "40 +- 3 mm",
            d is not None and abs(d - LASER_OFFSET_TRUE) <= T["calib_laser_offset_tol_m"],
        ),
        row(
            "calibrated tilt_lag_s",
            lag,
            f"{1000 * (lag or 0):.1f} ms",
            "40 +- 5 ms",
            lag is not None and abs(lag - TILT_LAG_TRUE) <= T["calib_tilt_lag_tol_s"],
        ),
        row(
            "calibrated run cloud RMS / (a)",
            rl,
            f"{rl or 0:.3f} x",
            "<= 1.10 x",
            rl is not None and rl <= T["calib_cloud_rms_over_a"],
        ),
        row(
            "Int32 tilt zero",
            z,
            f"{z or 0:.3f} deg",
            "90 +- 0.5 deg",
            z is not None and abs(z - 90.0) <= T["int32_zero_tol_deg"],
        ),
        row(
            "static, no /odom,/tf: the worst wall's RMS",
            st,
            f"{100 * (st or 0):.2f} cm",
            "<= 1 cm",
            st is not None and st <= T["static_wall_rms_m"],
        ),
    ]


def _cm(x: Any, digits: int = 2) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f}"


def _print_seed(seed: int, s: dict[str, Any]) -> None:
    print(f"\n=== seed {seed} ===")
    m = s.get("mission") or {}
    if m:
        print(
            f"mission: {m.get('world')} {m.get('duration_s', 0):.1f} s, "
            f"{m.get('distance_m', 0):.2f} m driven, {m.get('end_reason')}"
        )
    print(
        f"{'case':24s} {'sweep ATE cm':>12s} {'scan ATE cm':>11s} {'cloud RMS cm':>12s} "
        f"{'p95 cm':>7s} {'loops (true/false)':>19s} {'process s':>9s}"
    )
    rows = [(f"({k}) {v.get('label', '')}", v) for k, v in (s.get("cases") or {}).items()]
    if isinstance(s.get("calibration"), dict) and "run" in s["calibration"]:
        rows.append(("lag bag, calib.yaml", s["calibration"]["run"]))
    if isinstance(s.get("static"), dict):
        rows.append(("static, no /odom,/tf *", s["static"]))
    for label, v in rows:
        if "failed" in v:
            print(f"{label:24s} FAILED: {v['failed']}")
            continue
        loops = f"{v.get('loops_accepted')}/{v.get('loop_candidates')} ({v.get('loops_true')}/{v.get('loops_false')})"
        print(
            f"{label:24s} {_cm(v.get('sweep_ate_m')):>12s} {_cm(v.get('scan_ate_m')):>11s} "
            f"{_cm(v.get('cloud_rms_m')):>12s} {_cm(v.get('cloud_p95_m')):>7s} {loops:>19s} "
            f"{v.get('process_wall_s', 0):9.0f}"
        )
    if isinstance(s.get("static"), dict):
        print(
            "* standing still: the SE(3) fit behind its ATE figures is degenerate (a point); "
            "not a target"
        )
    c = s.get("calibration") or {}
    if "estimates" in c:
        e = c["estimates"]
        print(
            "calibrate (lag bag, d = 0 config): "
            f"laser_offset {1000 * c['laser_offset_m']:.1f} +- {1000 * c['laser_offset_sigma_m']:.1f} mm, "
            f"tilt_lag {1000 * c['tilt_lag_s']:.1f} +- {1000 * c['tilt_lag_sigma_s']:.1f} ms, "
            f"tilt_zero {e['tilt_zero_deg']['value']:.3f} deg, plane RMS "
            f"{(c.get('plane_rms_mm') or {}).get('config', float('nan')):.1f} -> "
            f"{(c.get('plane_rms_mm') or {}).get('calibrated', float('nan')):.1f} mm"
        )
    elif "failed" in c:
        print(f"calibrate (lag bag): FAILED: {c['failed']}")
    i = s.get("int32") or {}
    if "estimates" in i:
        print(
            f"calibrate (Int32 tilt, 6 Hz): tilt_zero {i['tilt_zero_deg']:.3f} +- "
            f"{i['tilt_zero_sigma_deg']:.3f} deg, tilt_lag {1000 * i['tilt_lag_s']:.1f} ms, "
            f"interpolation {i.get('tilt_interpolation')}"
        )
    elif "failed" in i:
        print(f"calibrate (Int32 tilt): FAILED: {i['failed']}")
    st = s.get("static") or {}
    if "cloud_rms_m" in st:
        print(
            f"static: {st.get('duration_s')} s standing at {st['stand_pose']}, "
            f"{st.get('distance_m')} m driven; cloud RMS {_cm(st['cloud_rms_m'])} cm"
        )
        for wl in st.get("walls", []):
            n = ", ".join(f"{x:+.2f}" for x in wl["normal"])
            print(
                f"    wall n=({n}) offset {wl['offset_m']:+.2f} m: {wl['points']} points, "
                f"RMS {_cm(wl['rms_m'])} cm"
            )
        for d in st.get("dimensions", []):
            err = "not seen" if d.get("error_m") is None else f"error {100 * d['error_m']:+.2f} cm"
            print(f"    {d['name']:16s} nominal {d['nominal_m']:.3f} m  {err}")
    print("targets:")
    for t in s["checks"]:
        verdict = {True: "PASS", False: "FAIL", None: "n/a "}[t["ok"]]
        print(f"  {verdict}  {t['target']:60s} {t['shown']:>12s}  (wanted {t['wanted']})")
    for e in s.get("errors", []):
        print(f"  error in {e['stage']}: {e['error']}")


def _spread(per_seed: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Per target: median, best and worst over the seeds that measured it."""
    out: dict[str, Any] = {}
    names = [t["target"] for t in next(iter(per_seed.values()))["checks"]]
    for n in names:
        vals = [
            t["value"]
            for s in per_seed.values()
            for t in s["checks"]
            if t["target"] == n and t["value"] is not None
        ]
        oks = [
            t["ok"]
            for s in per_seed.values()
            for t in s["checks"]
            if t["target"] == n and t["ok"] is not None
        ]
        if vals:
            out[n] = {
                "median": statistics.median(vals),
                "min": min(vals),
                "max": max(vals),
                "seeds": len(vals),
                "passed": sum(oks),
            }
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0", help="comma-separated simulation seeds (default 0)")
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a new temp)")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    ap.add_argument(
        "--reuse", action="store_true", help="skip commands whose output is in the work folder"
    )
    ap.add_argument(
        "--duration", type=float, default=300.0, help="the mission's length, s (default 300)"
    )
    ap.add_argument(
        "--static-duration", type=float, default=60.0, help="static recording, s (default 60)"
    )
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    if not seeds:
        raise SystemExit("foreign_bags: --seeds: no seed given")
    created = args.work is None
    work = Path(tempfile.mkdtemp(prefix="muqi-foreign-")) if created else args.work.resolve()
    before = set(work.iterdir()) if work.exists() else set()
    work.mkdir(parents=True, exist_ok=True)
    print(f"work folder {work}", flush=True)
    r = Runner(work, args.reuse)
    t0 = time.perf_counter()
    per_seed: dict[str, dict[str, Any]] = {}
    try:
        for seed in seeds:
            s = _seed(r, seed, args.duration, args.static_duration)
            s["checks"] = _checks(s)
            per_seed[str(seed)] = s
        for seed in seeds:
            _print_seed(seed, per_seed[str(seed)])
        spread = _spread(per_seed) if len(seeds) > 1 else {}
        if spread:
            print(f"\n=== spread over seeds {','.join(map(str, seeds))} ===")
            for n, v in spread.items():
                print(
                    f"  {n:60s} median {v['median']:.4g}  min {v['min']:.4g}  max {v['max']:.4g}"
                    f"  passed {v['passed']} of {v['seeds']}"
                )
        wall = time.perf_counter() - t0
        figures = {
            "command": bench_command(NAME),
            "world": WORLD,
            "seeds": seeds,
            "mission_duration_s": args.duration,
            "static_duration_s": args.static_duration,
            "configuration": "default (no tuning); the calibration case starts from "
            "sweeps: {laser_offset: 0.0} and processes with the calibrated config",
            "cloud_rms_definition": "muqi evaluate map RUN/cloud.ply basement --bag BAG: "
            "cloud_to_mesh.rms_m, placed by the bag's T_world_odom",
            "sweep_ate_definition": "RUN/metrics.json accuracy.sweep_ate_optimized.rmse (SE(3))",
            "targets": TARGETS | {"laser_offset_true_m": LASER_OFFSET_TRUE},
            "per_seed": per_seed,
            "spread": spread,
            "commands": r.commands,
            "work": repo_path(work) if args.keep else None,
            "wall_s": round(wall, 1),
        }
        path = write_results(NAME, figures)
        print(f"\n{wall / 60:.1f} min; wrote {repo_path(path)}")
        errors = [e for s in per_seed.values() for e in s.get("errors", [])]
        return 1 if errors else 0
    finally:
        if args.keep:
            print(f"kept {work}")
        elif created:
            shutil.rmtree(work, ignore_errors=True)
        else:
            for p in set(work.iterdir()) - before:
                if p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                else:
                    p.unlink()


if __name__ == "__main__":
    sys.exit(main())
