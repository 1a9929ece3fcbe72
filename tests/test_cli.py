"""The `muqi` command: a smoke test per verb, and bad input as one line with a non-zero exit."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cli.main import main


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(argv)
        raise SystemExit(0)
    out = capsys.readouterr()
    return int(exc.value.code or 0), out.out, out.err


def test_config_dump_prints_the_defaults(capsys) -> None:
    code, out, _ = run(["config", "dump"], capsys)
    assert code == 0
    data = yaml.safe_load(out)
    assert data["lidar"]["beams_per_turn"] == 360 and data["tilt"]["max_deg"] == 88.0


def test_world_list_and_export(tmp_path: Path, capsys) -> None:
    code, out, _ = run(["world", "list"], capsys)
    assert code == 0
    assert [line.split()[0] for line in out.splitlines()] == [
        "box",
        "corridor",
        "basement",
        "mine",
        "ramp",
    ]
    ramp = tmp_path / "ramp.ply"
    code, out, _ = run(["world", "export", "ramp", "-o", str(ramp)], capsys)
    assert code == 0 and ramp.exists()
    mesh = tmp_path / "basement.ply"
    code, out, _ = run(["world", "export", "basement", "-o", str(mesh)], capsys)
    assert code == 0 and mesh.exists()
    code, _, err = run(["world", "export", "basement", "-o", str(mesh)], capsys)
    assert code == 4 and "exists already" in err


def test_simulate_then_bag_info(tmp_path: Path, capsys) -> None:
    bag = tmp_path / "mission"
    code, out, _ = run(
        [
            "simulate",
            "--world",
            "corridor",
            "--duration",
            "3",
            "--seed",
            "5",
            "-o",
            str(bag),
            "--json",
        ],
        capsys,
    )
    assert code == 0
    summary = json.loads(out)
    assert (
        summary["seed"] == 5
        and summary["duration_s"] == pytest.approx(3.0)
        and summary["messages"]["/scan"] == 30
    )
    code, out, _ = run(["bag", "info", str(bag)], capsys)
    assert code == 0 and "READY for 3D processing" in out and "/scan" in out
    code, out, _ = run(["bag", "info", str(bag), "--json"], capsys)
    info = json.loads(out)
    assert info["mapping"]["tilt"] == "/tilt" and info["mapping"]["mode"] == "3D"
    # our own bag: the proposal is our topics, and the command names them
    assert info["proposal"]["command"] == (
        f"muqi process {bag} -o runs/mission --scan-topic /scan --tilt-topic /tilt "
        "--tilt-joint tilt_joint --odom-topic /odom"
    )
    tilt = info["candidates"]["tilt"][0]
    assert tilt["joint"] == "tilt_joint" and tilt["units"] == "rad"
    assert -1.6 < tilt["joints"]["tilt_joint"][0] < -0.5 and tilt["joints"]["tilt_joint"][1] <= 0.01
    assert [c["topic"] for c in info["candidates"]["odometry"]] == ["/odom", "/tf"]
    code, out, _ = run(["bag", "info", str(bag), "--odom-topic", "NONE", "--json"], capsys)
    info = json.loads(out)
    assert code == 0 and info["mapping"]["odometry"] is None
    assert info["proposal"]["command"].endswith("--odom-topic none")
    assert info["verdict"] == (
        "READY for 3D processing (no wheel odometry: KISS-ICP's own prediction)"
    )
    # an existing output is not overwritten without --force
    code, _, err = run(
        ["simulate", "--world", "corridor", "--duration", "1", "-o", str(bag)], capsys
    )
    assert code != 0 and "exists already" in err


def test_config_file_is_used(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("lidar:\n  beams_per_turn: 180\n")
    bag = tmp_path / "m"
    code, out, _ = run(
        [
            "--config",
            str(cfg),
            "simulate",
            "--world",
            "box",
            "--duration",
            "1",
            "-o",
            str(bag),
            "--json",
        ],
        capsys,
    )
    assert code == 0
    assert yaml.safe_load((bag / "config.yaml").read_text())["lidar"]["beams_per_turn"] == 180


@pytest.mark.parametrize(
    ("args", "needle", "code"),
    [
        (["simulate", "--world", "atlantis", "-o", "{tmp}/x"], "unknown world 'atlantis'", 3),
        (["simulate", "--world", "{tmp}/missing.ply", "-o", "{tmp}/x"], "world file not found", 3),
        (["simulate", "--world", "{tmp}/broken.ply", "-o", "{tmp}/x"], "broken.ply", 3),
        (
            ["simulate", "--world", "box", "--route", "{tmp}/bad_route.yaml", "-o", "{tmp}/x"],
            "waypoint 1",
            3,
        ),
        (
            ["simulate", "--world", "box", "--route", "{tmp}/nope.yaml", "-o", "{tmp}/x"],
            "route file not found",
            3,
        ),
        (["simulate", "--world", "box", "--duration", "-5", "-o", "{tmp}/x"], "sim.duration_s", 6),
        (["bag", "info", "{tmp}/no_bag"], "bag not found", 3),
        (["--config", "{tmp}/nope.yaml", "config", "dump"], "config file not found", 6),
    ],
)
def test_bad_input_is_one_line_and_non_zero(
    tmp_path: Path, capsys, args: list[str], needle: str, code: int
) -> None:
    (tmp_path / "broken.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n"
    )
    (tmp_path / "bad_route.yaml").write_text("waypoints:\n  - [0, 0]\n  - [1, 'far']\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    got, out, err = run(argv, capsys)
    assert got == code
    assert needle in err
    assert len(err.strip().splitlines()) == 1 and err.startswith("muqi: error:")
    assert "Traceback" not in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.partial").exists()


def test_real_process_exit_and_debug_traceback(tmp_path: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "cli.main",
        "simulate",
        "--world",
        "atlantis",
        "-o",
        str(tmp_path / "x"),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1]
    )
    assert proc.returncode == 3 and proc.stderr.strip() == (
        "muqi: error: unknown world 'atlantis'; built-in worlds: box, corridor, basement, mine, ramp, or give a mesh file"
    )
    proc = subprocess.run(
        [*cmd[:3], "--debug", *cmd[3:]],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_bag_repair_verb(tmp_path: Path, capsys) -> None:
    from muqi_graph.io import ros_messages as rm
    from muqi_graph.io.bag import BagWriter

    w = BagWriter(tmp_path / "rec")
    w.add_topic("/muqi/events", rm.STRING)
    for i in range(5):
        w.write("/muqi/events", 1_000_000_000 * (i + 1), rm.string(f"event {i}"))
    w.flush()  # as the recorder does every second; then the process "dies" without close()
    code, out, _ = run(["bag", "repair", str(tmp_path / "rec.partial")], capsys)
    assert code == 0 and "5 messages" in out
    code, out, _ = run(["bag", "info", str(tmp_path / "rec")], capsys)
    assert code == 7 and "NOT READY" in out  # no scans: a clear verdict and its own exit code


def test_exit_codes_have_one_meaning_each() -> None:
    from muqi_graph import errors

    codes = [c.value for c in errors.ExitCode]
    assert len(codes) == len(set(codes))
    classes = [
        c for c in vars(errors).values() if isinstance(c, type) and issubclass(c, errors.MuqiError)
    ]
    assert {c.exit_code for c in classes} <= set(codes) - {
        errors.ExitCode.USAGE,
        errors.ExitCode.INTERNAL,
    }


def test_a_usage_error_is_click_s_code_2_and_a_config_error_is_6(tmp_path: Path, capsys) -> None:
    got, _, _ = run(["simulate", "--no-such-option"], capsys)
    assert got == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("lidar:\n  rate_hz: -1\n")
    got, _, err = run(["--config", str(bad), "config", "dump"], capsys)
    assert got == 6 and "lidar.rate_hz" in err
