"""A whole basement mission twice: straight from the simulator, and through the emulated RPLidar
A2 and Kobuki over pseudo-terminals with the real drivers (`muqi record`'s code path). Both bags
are processed offline (`muqi process BAG -o RUN --no-recon`) and their per-scan ATE is computed
the same way (se3 alignment, ground truth interpolated at the scan stamps).

By default the lidar emulator sees the host's mock mount where its steps really put it (both run
in this process); ``--scheduled-tilt`` makes it follow the nodding schedule instead, as
`muqi emulate` in a process of its own must. Both missions steer on wheel odometry (``controller.pose_source: odometry``), as the real robot
does, with the default sensor and odometry noise. The emulated mission runs in real time.

``--explore`` runs an autonomous exploration instead (`muqi explore` straight from the simulator;
`muqi record --explore`'s code, :func:`muqi_graph.mission.explore_robot.explore_mission`, through the
emulators), both steering on the PF pose. ``--diagnose`` traces the lidar emulator's true sample
times, tilts and poses and compares them beam by beam with the emulated bag (turn stamp and
time_increment errors, beams given the wrong tilt by the tilt stream, odometry stamp errors, the
emulator's write delays), then processes ablation copies of the bag: true scan stamps, true
odometry stamps, both. The emulated mission runs in real time, so the machine's load shows in it.

    .venv/bin/python -m bench.emulated_mission [--duration 300] [--world basement] [--exact-wheels]
        [--explore [--time-budget S]] [--diagnose] [--no-sim]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import ROOT, write_results
from muqi_graph.config import load_config
from muqi_graph.drivers.robot import HardwareRobot
from muqi_graph.eval.trajectory import ate
from muqi_graph.io.bag import iter_messages
from muqi_graph.io.route import (
    Waypoint,
    to_odom_frame,
)
from muqi_graph.mission.emulate.runner import EmulatorSet
from muqi_graph.mission.explore_robot import explore_mission
from muqi_graph.mission.record import record_mission
from muqi_graph.sim.world import load_world


def process(bag: Path, run: Path, cfg_file: Path) -> None:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "--config",
            str(cfg_file),
            "process",
            str(bag),
            "-o",
            str(run),
            "--no-recon",
            "--force",
        ],
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
    )


def lag_scan(run: Path, truth_t: np.ndarray, truth_xyz: np.ndarray, start_ns: int) -> dict:
    """ATE of the per-scan trajectory against the truth shifted by -30..30 ms: a timing error
    between the trajectory and the truth shows as a minimum away from 0."""
    lags = np.arange(-30, 31, 2) * 1e-3
    rmse = [scan_ate(run, truth_t + lag, truth_xyz, start_ns)["rmse"] for lag in lags]
    i = int(np.argmin(rmse))
    return {
        "best_lag_ms": 1e3 * float(lags[i]),
        "rmse_at_best": float(rmse[i]),
        "rmse_at_0": float(rmse[len(lags) // 2]),
    }


def scan_ate(run: Path, truth_t: np.ndarray, truth_xyz: np.ndarray, start_ns: int) -> dict:
    tum = np.loadtxt(run / "trajectory_tum.txt")
    t = tum[:, 0] - start_ns / 1e9
    keep = (t >= truth_t[0]) & (t <= truth_t[-1])
    ref = np.stack([np.interp(t[keep], truth_t, truth_xyz[:, i]) for i in range(3)], axis=1)
    res = ate(tum[keep, 1:4], ref, "se3").to_dict()
    length = float(np.sum(np.linalg.norm(np.diff(truth_xyz[:, :2], axis=0), axis=1)))
    res["path_m"] = length
    res["percent_of_path"] = 100 * res["rmse"] / length if length > 0 else float("nan")
    return res


# -- diagnosis (--diagnose): the emulator's true sample times, tilts and poses against the bag ---


def _stamp_s(header, start_ns: int) -> float:
    return (header.stamp.sec * 10**9 + header.stamp.nanosec - start_ns) / 1e9


def _set_stamp(header, t: float, start_ns: int) -> None:
    ns = start_ns + int(round(t * 1e9))
    header.stamp.sec, header.stamp.nanosec = ns // 10**9, ns % 10**9


def _trace_arrays(core, offset: float) -> dict:
    """The lidar emulator's samples in mission time: times, bearings, tilts, poses (N, 3)."""
    tr = core.trace or []
    return {
        "t": np.concatenate([a[0] for a in tr]) + offset,
        "bearing": np.concatenate([a[1] for a in tr]),
        "tilt": np.concatenate([a[2] for a in tr]),
        "pose": np.concatenate([a[3] for a in tr]),
    }


def _exact_poses(core, world, times_emu: np.ndarray) -> np.ndarray:
    """True planar poses at emulator times from the physics' step record (exact arcs)."""
    from muqi_graph.geometry import integrate_arc_batch

    tr = core.truth
    sx, sy, syaw = world.start_pose
    t_end = np.array([0.0] + [g.t for g in tr])
    x = np.array([sx] + [g.x for g in tr])
    y = np.array([sy] + [g.y for g in tr])
    yaw = np.array([syaw] + [g.yaw for g in tr])
    v = np.array([g.v for g in tr] + [tr[-1].v])
    w = np.array([g.w for g in tr] + [tr[-1].w])
    i = np.clip(np.searchsorted(t_end, times_emu, side="right") - 1, 0, len(t_end) - 1)
    # step i+1 runs from t_end[i] with the speeds stored with its end (truth[i]) -> v[i]
    px, py, pyaw = integrate_arc_batch(x[i], y[i], yaw[i], v[i], w[i], times_emu - t_end[i])
    return np.stack([px, py, pyaw], axis=1)


def _percentiles(write_log: list | None) -> dict | None:
    """How long after its last sample's time the lidar emulator wrote each chunk (ms)."""
    if not write_log:
        return None
    d = 1e3 * np.array([w - s for w, s in write_log])
    return {
        "min": float(d.min()),
        "p5": float(np.percentile(d, 5)),
        "median": float(np.median(d)),
        "p95": float(np.percentile(d, 95)),
        "max": float(d.max()),
    }


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def diagnose(
    core,
    world,
    cfg,
    bag: Path,
    offset: float,
    start_ns: int,
    save: Path | None = None,
    write_log: list | None = None,
) -> tuple[dict, dict]:
    """Per-beam comparison of the bag with the emulator's truth. Returns (figures, true_turns)
    where true_turns maps a bag scan's index to its true (start, time_increment)."""
    from muqi_graph.backend.beams import tilt_hold

    tr = _trace_arrays(core, offset)
    n = cfg.lidar.beams_per_turn
    dt_true = 1.0 / (cfg.lidar.rate_hz * n)
    starts = np.nonzero(tr["bearing"] == 0.0)[0]
    st_t = tr["t"][starts]
    tilt_msgs = [m.decode() for m in iter_messages(bag, ["/tilt"])]
    tilt_t = np.array([_stamp_s(m.header, start_ns) for m in tilt_msgs])
    tilt_a = np.array([m.position[0] for m in tilt_msgs])
    order = np.argsort(tilt_t, kind="stable")
    tilt_t, tilt_a = tilt_t[order], tilt_a[order]
    e_start, e_inc, e_beam, tilt_err, unmatched = [], [], [], [], 0
    true_turns: dict[int, tuple[float, float]] = {}
    for k, m in enumerate(iter_messages(bag, ["/scan"])):
        msg = m.decode()
        s = _stamp_s(msg.header, start_ns)
        i = int(np.clip(np.searchsorted(st_t, s), 1, len(st_t) - 1))
        i = i if abs(st_t[i] - s) < abs(st_t[i - 1] - s) else i - 1
        j0 = starts[i]
        if abs(st_t[i] - s) > 0.5 / cfg.lidar.rate_hz or j0 + n > len(tr["t"]):
            unmatched += 1
            continue
        t_true = tr["t"][j0 : j0 + n]
        if abs((t_true[-1] - t_true[0]) - (n - 1) * dt_true) > 1e-6:
            unmatched += 1  # a restart inside the turn
            continue
        true_turns[k] = (float(t_true[0]), dt_true)
        t_bag = s + np.arange(n) * msg.time_increment
        e_start.append(s - t_true[0])
        e_inc.append(msg.time_increment - dt_true)
        e_beam.append(t_bag - t_true)
        tilt_err.append(tilt_hold(tilt_t, tilt_a, t_bag) - tr["tilt"][j0 : j0 + n])
    e_start_a, e_beam_a, tilt_a_err = (
        np.array(e_start),
        np.concatenate(e_beam),
        np.concatenate(tilt_err),
    )
    if (
        save is not None
    ):  # per matched scan: bag stamp, its error, its beams' tilt errors (for plots)
        np.savez_compressed(
            save,
            scan_t=np.array([true_turns[k][0] for k in sorted(true_turns)]),
            stamp_error=e_start_a,
            tilt_error=np.stack(tilt_err),
        )
    exact = _exact_poses(core, world, tr["t"] - offset)
    d_pos = np.linalg.norm(tr["pose"][:, :2] - exact[:, :2], axis=1)
    d_yaw = np.abs(np.remainder(tr["pose"][:, 2] - exact[:, 2] + np.pi, 2 * np.pi) - np.pi)
    # odometry stamps: the Kobuki emulator's frames are on its 20 ms grid of emulator time
    odom_t = np.array(
        [_stamp_s(m.decode().header, start_ns) for m in iter_messages(bag, ["/odom"])]
    )
    grid = np.round((odom_t - offset) / 0.02) * 0.02 + offset
    figures = {
        "scans_matched": len(e_start),
        "scans_unmatched": unmatched,
        "scan_stamp_error_ms": {
            "mean": 1e3 * float(np.mean(e_start_a)),
            "std": 1e3 * float(np.std(e_start_a)),
            "rms": 1e3 * _rms(e_start_a),
            "max_abs": 1e3 * float(np.max(np.abs(e_start_a))),
        },
        "time_increment_error_rel_rms": _rms(np.array(e_inc)) / dt_true,
        "beam_time_error_ms": {
            "rms": 1e3 * _rms(e_beam_a),
            "max_abs": 1e3 * float(np.max(np.abs(e_beam_a))),
        },
        "beam_tilt": {
            "wrong_fraction": float(np.mean(np.abs(tilt_a_err) > 1e-6)),
            "rms_deg": float(np.degrees(_rms(tilt_a_err))),
            "max_abs_deg": float(np.degrees(np.max(np.abs(tilt_a_err)))),
        },
        "beam_pose_vs_physics": {
            "pos_rms_mm": 1e3 * _rms(d_pos),
            "pos_max_mm": 1e3 * float(np.max(d_pos)),
            "yaw_rms_mrad": 1e3 * _rms(d_yaw),
            "yaw_max_mrad": 1e3 * float(np.max(d_yaw)),
        },
        "lidar_emulator_write_delay_ms": _percentiles(write_log),
        "odom_stamp_error_ms": {
            "mean": 1e3 * float(np.mean(odom_t - grid)),
            "rms": 1e3 * _rms(odom_t - grid),
            "max_abs": 1e3 * float(np.max(np.abs(odom_t - grid))),
        },
    }
    return figures, true_turns


def true_tilt_stamps(
    bag: Path, start_ns: int, mount_t: np.ndarray, mount_a: np.ndarray
) -> tuple[dict, dict]:
    """For every /tilt message that reports a new angle (a step), the time the mount really made
    that step (the nearest mount step to that angle). Returns ({message index: true time}, errors)."""
    out: dict[int, float] = {}
    errs = []
    prev = None
    for k, m in enumerate(iter_messages(bag, ["/tilt"])):
        msg = m.decode()
        a = float(msg.position[0])
        if prev is not None and a != prev:
            s = _stamp_s(msg.header, start_ns)
            cand = np.nonzero(np.abs(mount_a - a) < 1e-9)[0]
            if cand.size:
                j = cand[np.argmin(np.abs(mount_t[cand] - s))]
                if abs(mount_t[j] - s) < 0.05:
                    out[k] = float(mount_t[j])
                    errs.append(s - mount_t[j])
        prev = a
    e = np.array(errs) if errs else np.zeros(1)
    return out, {
        "steps": len(errs),
        "mean_ms": 1e3 * float(np.mean(e)),
        "rms_ms": 1e3 * _rms(e),
        "max_abs_ms": 1e3 * float(np.max(np.abs(e))),
    }


def restamped_bag(
    bag: Path,
    out: Path,
    start_ns: int,
    offset: float,
    true_turns: dict | None,
    snap_odom: bool,
    tilt_times: dict | None = None,
) -> Path:
    """A copy of ``bag`` with the scans' stamps and time_increment replaced by the emulator's true
    ones (``true_turns``; unmatched scans dropped) and/or the odometry stamps snapped to the Kobuki
    emulator's 20 ms frame grid (``snap_odom``). Everything else is copied byte for byte."""
    from muqi_graph.io import ros_messages as rm
    from muqi_graph.io.bag import BagWriter, open_bag

    writer = BagWriter(out, overwrite=True)
    with open_bag(bag) as reader:
        for c in reader.connections:
            writer.add_topic(c.topic, c.msgtype)
    k = -1
    k_tilt = -1
    for m in iter_messages(bag):
        raw = m.raw
        if m.topic == "/tilt":
            k_tilt += 1
            if tilt_times is not None and k_tilt in tilt_times:
                msg = m.decode()
                _set_stamp(msg.header, tilt_times[k_tilt], start_ns)
                raw = rm.serialize(msg)
        elif m.topic == "/scan":
            k += 1
            if true_turns is not None:
                if k not in true_turns:
                    continue
                msg = m.decode()
                t0, inc = true_turns[k]
                _set_stamp(msg.header, t0, start_ns)
                msg.time_increment = inc
                raw = rm.serialize(msg)
        elif snap_odom and m.topic in ("/odom", "/tf"):
            msg = m.decode()
            headers = [msg.header] if m.topic == "/odom" else [tf.header for tf in msg.transforms]
            for h in headers:
                s = _stamp_s(h, start_ns)
                _set_stamp(h, float(np.round((s - offset) / 0.02) * 0.02 + offset), start_ns)
            raw = rm.serialize(msg)
        writer.write_raw(m.topic, m.log_time_ns, raw)
    cfg_text = (bag / "config.yaml").read_text() if (bag / "config.yaml").exists() else None
    return writer.close({"config.yaml": cfg_text} if cfg_text else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--world", default="basement")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--exact-wheels",
        action="store_true",
        help="no odometry errors (systematic, slip), so steering on odometry completes the route; lidar noise stays",
    )
    ap.add_argument(
        "--scheduled-tilt",
        action="store_true",
        help="the lidar emulator follows the nodding schedule (as `muqi emulate` in its own process "
        "does) instead of the host's mock mount's actual steps",
    )
    ap.add_argument(
        "--diagnose",
        action="store_true",
        help="trace the lidar emulator's true sample times, tilts and poses; compare them per beam with "
        "the bag, and process ablation bags (true scan stamps; and true odometry stamps)",
    )
    ap.add_argument(
        "--no-sim", action="store_true", help="skip the mission straight from the simulator"
    )
    ap.add_argument(
        "--explore",
        action="store_true",
        help="an autonomous exploration (`muqi explore` / `muqi record --explore`) instead of the route",
    )
    ap.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="--explore: nav.time_budget_s (default: config's)",
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="muqi-emubench-"))
    cfg_file = tmp / "config.yaml"
    text = f"world:\n  name: {args.world}\nsim:\n  seed: {args.seed}\n"
    if not args.explore:
        text += "controller:\n  pose_source: odometry\n"  # the route follower steers on odometry, as on the robot
    elif args.time_budget is not None:
        text += f"nav:\n  time_budget_s: {args.time_budget}\n"
    if args.exact_wheels:
        text += (
            "odometry:\n  left_radius_error: 0.0\n  right_radius_error: 0.0\n  separation_error: 0.0\n"
            "  slip_std: 0.0\n"
        )
    cfg_file.write_text(text)
    cfg = load_config(cfg_file)
    world = load_world(args.world, seed=cfg.world.seed)
    start_ns = cfg.recorder.start_time_ns
    figures: dict = {
        "world": args.world,
        "duration_limit_s": args.duration,
        "mode": "explore" if args.explore else "route",
        "steering": "PF SLAM (explorer)" if args.explore else "odometry",
        "exact_wheels": args.exact_wheels,
        "lidar_emulator_tilt": "schedule" if args.scheduled_tilt else "host mock mount's steps",
    }

    # 1. straight from the simulator
    sim_bag = tmp / "sim_bag"
    if not args.no_sim:
        run_simulator(args, cfg_file, sim_bag, tmp, start_ns, figures)

    # 2. through the emulators and the drivers, in real time
    emulated(args, cfg, cfg_file, world, tmp, start_ns, figures)
    figures["folder"] = str(tmp)
    name = (
        f"emulated_mission-{args.world}"
        + ("-explore" if args.explore else "")
        + ("-exact-wheels" if args.exact_wheels else "")
        + ("-scheduled-tilt" if args.scheduled_tilt else "")
        + ("-diagnose" if args.diagnose else "")
        + (f"-seed{args.seed}" if args.seed else "")
        + ("-emulated-only" if args.no_sim else "")
        + (f"-{args.duration:g}s" if args.duration != 300.0 and not args.explore else "")
    )
    path = write_results(name, figures)
    print(f"results: {path}")


def run_simulator(
    args, cfg_file: Path, sim_bag: Path, tmp: Path, start_ns: int, figures: dict
) -> None:
    cmd = (
        ["explore", "--world", args.world, "--quiet"]
        if args.explore
        else ["simulate", "--world", args.world, "--duration", str(args.duration)]
    )
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "--config",
            str(cfg_file),
            *cmd,
            "-o",
            str(sim_bag),
            "--json",
        ],
        check=True,
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    gt = [m.decode() for m in iter_messages(sim_bag, ["/ground_truth/odom"])]
    gt_t = np.array(
        [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec - start_ns) / 1e9 for m in gt]
    )
    gt_xyz = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in gt]
    )
    process(sim_bag, tmp / "sim_run", cfg_file)
    sim_metrics = json.loads((tmp / "sim_run" / "metrics.json").read_text())
    figures["simulator"] = {
        "mission_s": float(gt_t[-1]),
        "scan_ate": scan_ate(tmp / "sim_run", gt_t, gt_xyz, start_ns),
        "lag_scan": lag_scan(tmp / "sim_run", gt_t, gt_xyz, start_ns),
        "metrics_json_scan_ate_optimized": sim_metrics.get("accuracy", sim_metrics).get(
            "scan_ate_optimized"
        ),
    }
    if args.explore:
        sim = json.loads(done.stdout)
        figures["simulator"].update(
            {
                k: sim[k]
                for k in (
                    "end_reason",
                    "explore_end_s",
                    "distance_m",
                    "collisions",
                    "returned_home",
                    "home_error_m",
                    "goals",
                    "known_area_m2",
                    "pf_updates",
                    "wall_time_s",
                )
            }
        )
    figures["sim_end_reason"] = json.loads(
        json.dumps([m.decode().data for m in iter_messages(sim_bag, ["/muqi/events"])][-1])
    )
    print("simulator:", json.dumps(figures["simulator"]))


def emulated(args, cfg, cfg_file: Path, world, tmp: Path, start_ns: int, figures: dict) -> None:
    emu = EmulatorSet(cfg, world, tmp / "emu")
    if args.diagnose:
        emu.core.trace = []
    emu.start()
    route = to_odom_frame([Waypoint(x, y) for x, y in world.route], world.start_pose)
    wall0 = time.perf_counter()
    try:
        listener = None
        if not args.scheduled_tilt:
            emu.core.couple_mount()
            listener = emu.core.mount_step
        robot = HardwareRobot(cfg, emu.lidar_path, emu.base_path, "mock", mount_listener=listener)
        if args.explore:
            summary = explore_mission(
                cfg,
                robot,
                tmp / "emu_bag",
                max_duration_s=min(
                    args.duration, cfg.nav.time_budget_s + cfg.nav.return_allowance_s
                ),
            )
        else:
            summary = record_mission(cfg, robot, route, tmp / "emu_bag", duration_s=args.duration)
    finally:
        emu.stop()
    wall = time.perf_counter() - wall0
    # emulator truth (its own clock) -> mission time of the recording
    offset = emu.t0_monotonic - robot.mission_start_monotonic
    tr = emu.core.truth
    tr_t = np.array([g.t for g in tr]) + offset
    tr_xyz = np.array([[g.x, g.y, g.z] for g in tr])
    process(tmp / "emu_bag", tmp / "emu_run", cfg_file)
    figures["emulated"] = {
        "mission_s": summary.duration_s,
        "wall_s": wall,
        "end_reason": summary.end_reason,
        "lidar_restarts": summary.lidar_restarts,
        "lidar_resyncs": summary.lidar_resyncs,
        "events": summary.events,
        "messages": summary.messages,
        "collisions": emu.core.collisions,
        "scan_ate": scan_ate(tmp / "emu_run", tr_t, tr_xyz, start_ns),
    }
    if args.explore:
        x0, y0, _ = world.start_pose
        figures["emulated"].update(
            {
                "explore_end_s": summary.explore_end_s,
                "returned_home": summary.returned_home,
                "goals": summary.goals,
                "known_area_m2": summary.known_area_m2,
                "pf_updates": summary.pf_updates,
                "distance_m": float(np.sum(np.linalg.norm(np.diff(tr_xyz[:, :2], axis=0), axis=1))),
                "home_error_m": float(np.hypot(tr_xyz[-1, 0] - x0, tr_xyz[-1, 1] - y0)),
            }
        )
    print("emulated:", json.dumps(figures["emulated"]))
    if not args.diagnose:
        return
    np.savez_compressed(
        tmp / "truth.npz",
        t=tr_t,
        xyz=tr_xyz,
        mount_t=np.asarray(emu.core._mount_t) + offset,
        mount_a=np.asarray(emu.core._mount_a),
    )
    figures["emulated"]["lag_scan"] = lag_scan(tmp / "emu_run", tr_t, tr_xyz, start_ns)
    print("lag scan:", json.dumps(figures["emulated"]["lag_scan"]))
    diag, true_turns = diagnose(
        emu.core,
        world,
        cfg,
        tmp / "emu_bag",
        offset,
        start_ns,
        tmp / "diagnosis.npz",
        emu.lidar.write_log,
    )
    print("diagnosis:", json.dumps(diag))
    tilt_times, diag["tilt_step_stamp_error"] = true_tilt_stamps(
        tmp / "emu_bag",
        start_ns,
        np.asarray(emu.core._mount_t) + offset,
        np.asarray(emu.core._mount_a),
    )
    print("tilt step stamps:", json.dumps(diag["tilt_step_stamp_error"]))
    ablations = {}
    for label, turns, snap, tilts in (
        ("true_scan_stamps", true_turns, False, None),
        ("true_scan_and_odom_stamps", true_turns, True, None),
        ("true_scan_odom_and_tilt_stamps", true_turns, True, tilt_times),
    ):
        bag = restamped_bag(
            tmp / "emu_bag", tmp / f"bag_{label}", start_ns, offset, turns, snap, tilts
        )
        process(bag, tmp / f"run_{label}", cfg_file)
        ablations[label] = scan_ate(tmp / f"run_{label}", tr_t, tr_xyz, start_ns)
        print(f"ablation {label}:", json.dumps(ablations[label]))
    figures["diagnosis"] = diag
    figures["ablations_scan_ate"] = ablations


if __name__ == "__main__":
    main()
