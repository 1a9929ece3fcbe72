"""Driver CPU per second of data: parsing and converting the RPLidar A2 and Kobuki byte streams,
against the simulator's direct path (SimulatedRobot.spin, which casts the same beams).

The byte streams are made once up front with the protocol encoders from a static robot in the
basement (the bytes a real A2 at 10 Hz x 360 samples/turn and a Kobuki at 50 Hz would send);
the timed part is what the drivers do with them on the robot: StreamParser + capsule/node
decoding + TurnAssembler (lidar), FrameParser + sub-payload decoding + TickOdometry (base), fed
in 20 ms reads. CPU time by time.process_time, on this machine (see machine in the results).

    .venv/bin/python -m bench.driver_cpu [--seconds 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bench.common import write_results
from muqi_graph.config import load_config
from muqi_graph.drivers.kobuki import protocol as kp
from muqi_graph.drivers.kobuki.odometry import TickOdometry
from muqi_graph.drivers.rplidar import protocol as p
from muqi_graph.drivers.rplidar.parser import CapsuleEvent, Nodes, StreamParser
from muqi_graph.drivers.rplidar.turns import TurnAssembler
from muqi_graph.sim.simulated_robot import SimulatedRobot
from muqi_graph.sim.world import load_world

READ_S = 0.02


def lidar_stream(cfg, ranges_turn: np.ndarray, seconds: float, mode: str) -> list[bytes]:
    """Reads (one per 20 ms) of a lidar scanning for ``seconds``."""
    n = cfg.lidar.beams_per_turn
    per_s = int(cfg.lidar.rate_hz * n)
    total = int(seconds * per_s)
    k = np.arange(total)
    angle = (k % n) * 360.0 / n
    mm = np.where(np.isfinite(ranges_turn[k % n]), np.rint(ranges_turn[k % n] * 1000), 0)
    if mode == "express":
        desc = p.encode_descriptor(p.CAPSULE_LEN, 1, p.ANS_MEASUREMENT_CAPSULED)
        caps = [
            p.encode_capsule(angle[i], i == 0, mm[i : i + 32], np.zeros(32, dtype=np.int64))
            for i in range(0, total - 31, 32)
        ]
        data = desc + b"".join(caps)
    else:
        desc = p.encode_descriptor(p.NODE_LEN, 1, p.ANS_MEASUREMENT)
        data = desc + b"".join(p.encode_node(i % n == 0, 47, angle[i], mm[i]) for i in range(total))
    bytes_per_read = int(len(data) / seconds * READ_S)
    return [data[i : i + bytes_per_read] for i in range(0, len(data), bytes_per_read)]


def time_lidar(cfg, reads: list[bytes], mode: str) -> tuple[float, int]:
    ps = StreamParser()
    ps.expect(p.CMD_EXPRESS_SCAN if mode == "express" else p.CMD_SCAN)
    asm = TurnAssembler(
        cfg.lidar.beams_per_turn, cfg.lidar.range_min, cfg.lidar.range_max, 1 / cfg.lidar.rate_hz
    )
    prev = None
    turns = 0
    c0 = time.process_time()
    for i, chunk in enumerate(reads):
        t = i * READ_S
        for ev in ps.feed(chunk, t):
            if isinstance(ev, Nodes):
                turns += len(asm.add(ev.nodes[:, 2], ev.nodes[:, 3], ev.nodes[:, 1], t))
            elif isinstance(ev, CapsuleEvent):
                if prev is not None:
                    a, d = p.capsule_samples(prev[0], ev.capsule.start_angle_q6)
                    turns += len(asm.add(a, d, np.where(d > 0, 47.0, 0.0), prev[1]))
                prev = (ev.capsule, t)
    return time.process_time() - c0, turns


def time_base(cfg, seconds: float) -> tuple[float, int]:
    frames = []
    for i in range(int(seconds / 0.02)):
        basic = kp.BasicSensorData(
            i * 20 & 0xFFFF,
            0,
            0,
            0,
            (65000 + 3 * i) & 0xFFFF,
            (65000 + 4 * i) & 0xFFFF,
            0,
            0,
            0,
            0,
            160,
            0,
        )
        frames.append(kp.encode_frame(kp.encode_basic(basic) + kp.encode_inertia(0.001 * i, 0.05)))
    fp = kp.FrameParser()
    odo = TickOdometry(cfg.robot)
    n = 0
    c0 = time.process_time()
    for f in frames:
        for payload in fp.feed(f):
            basic = None
            for sid, body in kp.split_subpayloads(payload):
                if sid == kp.ID_BASIC_SENSOR:
                    basic = kp.decode_basic(body)
                elif sid == kp.ID_INERTIA:
                    kp.decode_inertia(body)
            if basic is not None:
                odo.update(basic.timestamp_ms, basic.left_encoder, basic.right_encoder)
                n += 1
    return time.process_time() - c0, n


def time_sim(cfg, world, seconds: float) -> float:
    robot = SimulatedRobot(cfg, world)
    c0 = time.process_time()
    while robot.now() < seconds - 1e-9:
        robot.command(0.0, 0.0)
        robot.spin()
    return time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    cfg = load_config()
    world = load_world("basement")
    robot = SimulatedRobot(cfg, world)
    ranges = None
    while ranges is None:
        for r in robot.spin():
            if hasattr(r, "ranges"):
                ranges = np.asarray(r.ranges)
    figures: dict = {
        "data_seconds": args.seconds,
        "beams_per_turn": cfg.lidar.beams_per_turn,
        "rate_hz": cfg.lidar.rate_hz,
    }
    for mode in ("express", "standard"):
        reads = lidar_stream(cfg, ranges, args.seconds, mode)
        cpu, turns = time_lidar(cfg, reads, mode)
        figures[f"lidar_{mode}"] = {
            "cpu_s_per_data_s": cpu / args.seconds,
            "turns": turns,
            "bytes_per_s": sum(map(len, reads)) / args.seconds,
        }
    cpu, frames = time_base(cfg, args.seconds)
    figures["base"] = {"cpu_s_per_data_s": cpu / args.seconds, "frames": frames}
    sim = time_sim(cfg, world, min(args.seconds, 30.0))
    figures["simulator_direct"] = {"cpu_s_per_mission_s": sim / min(args.seconds, 30.0)}
    drivers = figures["lidar_express"]["cpu_s_per_data_s"] + figures["base"]["cpu_s_per_data_s"]
    figures["drivers_total_cpu_s_per_s"] = drivers
    figures["ratio_drivers_to_simulator"] = (
        drivers / figures["simulator_direct"]["cpu_s_per_mission_s"]
    )
    for k, v in figures.items():
        print(f"{k:32s} {v}")
    print(f"results: {write_results('driver_cpu', figures)}")


if __name__ == "__main__":
    main()
