from pathlib import Path

import pytest
import yaml

from muqi_graph.config import MuqiConfig, load_config, noise_free
from muqi_graph.errors import ConfigError


def test_defaults_are_the_thesis_hardware() -> None:
    c = MuqiConfig()
    assert c.robot.wheel_radius == 0.035 and c.robot.wheel_separation == 0.230
    assert c.lidar.beams_per_turn == 360 and c.lidar.rate_hz == 10.0
    assert (c.lidar.range_min, c.lidar.range_max) == (0.15, 6.0)
    assert (c.tilt.min_deg, c.tilt.max_deg, c.tilt.step_deg) == (-88.0, 88.0, 1.0)
    assert c.tilt.publish_rate_hz >= 50
    assert c.controller.cruise_speed == 0.1


def test_dump_round_trips(tmp_path: Path) -> None:
    c = load_config(overrides={"sim": {"seed": 7}})
    p = tmp_path / "c.yaml"
    p.write_text(c.to_yaml())
    assert load_config(p) == c


def test_partial_file_keeps_other_defaults(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("lidar:\n  rate_hz: 5\n")
    c = load_config(p)
    assert c.lidar.rate_hz == 5 and c.lidar.beams_per_turn == 360 and c.robot == MuqiConfig().robot


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("lidar:\n  rate_hz: -1\n", r"c.yaml: field lidar.rate_hz"),
        ("lidar:\n  colour: red\n", r"field lidar.colour: Extra inputs"),
        ("lidar: [1, 2\n", r"not valid YAML"),
        ("- 1\n- 2\n", r"expected a mapping"),
        ("lidar:\n  range_min: 7\n", r"range_min must be below"),
    ],
)
def test_bad_config_is_one_clear_line(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as err:
        load_config(p)
    assert "\n" not in str(err.value)


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


def test_yaml_is_loaded_safely(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("sim: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


def test_noise_free_switches_every_error_off() -> None:
    c = noise_free(MuqiConfig())
    o, lid = c.odometry, c.lidar
    assert (o.left_radius_error, o.right_radius_error, o.separation_error, o.slip_std) == (
        0,
        0,
        0,
        0,
    )
    assert (lid.range_noise_near, lid.range_noise_far, lid.random_dropout, lid.grazing_dropout) == (
        0,
        0,
        0,
        0,
    )
    assert yaml.safe_load(c.to_yaml())["odometry"]["quantize_encoders"] is False
