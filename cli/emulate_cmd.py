"""``muqi emulate``: an emulated muqi (RPLidar A2 + Kobuki on pseudo-terminals) in a simulated
world."""

from __future__ import annotations

import json
import math
import signal
import sys
from pathlib import Path

import click


@click.command()
@click.option(
    "--world",
    "world_name",
    default="basement",
    show_default=True,
    help="Built-in world or mesh file.",
)
@click.option(
    "--seed",
    type=int,
    default=None,
    help="Seed of the simulation's random choices (default from config).",
)
@click.option("--ideal", is_flag=True, help="Switch off every sensor and odometry error.")
@click.option(
    "--dir",
    "folder",
    type=click.Path(path_type=Path),
    default=Path("/tmp/muqi-emulator"),
    show_default=True,
    help="Folder for the links 'lidar' and 'base' to the two pseudo-terminals.",
)
@click.option(
    "--faults",
    "faults_path",
    type=click.Path(path_type=Path),
    default=None,
    help="YAML fault plan (keys of FaultPlan, times in s since start).",
)
@click.option(
    "--duration",
    type=float,
    default=None,
    help="Stop after this many seconds (default: until Ctrl-C).",
)
@click.option(
    "--truth",
    type=click.Path(path_type=Path),
    default=None,
    help="Write the true trajectory here on exit (TUM, host monotonic time).",
)
@click.pass_obj
def emulate(
    obj,
    world_name: str,
    seed: int | None,
    ideal: bool,
    folder: Path,
    faults_path: Path | None,
    duration: float | None,
    truth: Path | None,
) -> None:
    """Run a simulated muqi whose lidar and base speak their real serial protocols on ptys;
    point `muqi record --lidar DIR/lidar --base DIR/base --tilt mock` at it."""
    from cli.main import _load_config
    from muqi_graph.config import noise_free
    from muqi_graph.errors import ConfigError
    from muqi_graph.io.yaml_file import read_yaml
    from muqi_graph.mission.emulate.faults import FaultPlan
    from muqi_graph.mission.emulate.runner import EmulatorSet
    from muqi_graph.sim.world import load_world

    overrides: dict = {"world": {"name": world_name}}
    if seed is not None:
        overrides["sim"] = {"seed": seed}
    cfg = _load_config(obj, overrides)
    if ideal:
        cfg = noise_free(cfg)
    faults = FaultPlan()
    if faults_path is not None:
        from pydantic import ValidationError

        data = read_yaml(faults_path, "fault plan", ConfigError) or {}
        try:
            faults = FaultPlan.model_validate(data)
        except ValidationError as err:
            first = err.errors()[0]
            raise ConfigError(
                f"{faults_path}: field {'.'.join(map(str, first['loc']))}: {first['msg']}"
            ) from None
    sp = cfg.world.start_pose
    world = load_world(
        cfg.world.name,
        units=cfg.world.units,
        seed=cfg.world.seed,
        start_pose=None if sp is None else (sp[0], sp[1], math.radians(sp[2])),
    )
    emu = EmulatorSet(cfg, world, folder, faults)
    click.echo(
        f"lidar  {emu.lidar_path} -> {emu.lidar_port.slave_name}  (RPLidar A2, "
        f"{cfg.lidar.rate_hz:g} Hz, "
        f"{cfg.lidar.beams_per_turn} samples/turn)"
    )
    click.echo(f"base   {emu.base_path} -> {emu.base_port.slave_name}  (Kobuki, 50 Hz feedback)")
    click.echo(f"world  {world.name}; Ctrl-C to stop", nl=True)
    sys.stdout.flush()
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    try:
        emu.run(duration)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        if truth is not None:
            emu.write_truth(truth)
    click.echo(json.dumps(emu.summary()))
