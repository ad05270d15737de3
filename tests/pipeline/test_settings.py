"""Settings files (TOML and the older JSON) and ``exocross config``."""

import dataclasses
import json
import re
import sys
from pathlib import Path

import pytest

from exocross.control import ExoConfig
from exocross.pipeline import PerceptionConfig
from exocross.pipeline.cli import main
from exocross.pipeline.errors import ConfigError
from exocross.pipeline.settings import defaults_toml, read_settings, settings_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]


def _setting_names(config, prefix: str = "") -> set[str]:
    names = set()
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        names |= (_setting_names(value, f"{prefix}{f.name}.") if dataclasses.is_dataclass(value)
                  else {prefix + f.name})
    return names


def test_printed_defaults_are_every_setting_and_read_back_as_the_defaults(capsys):
    """exocross config --print-defaults: valid TOML naming every setting of perception and the exoskeleton
    (an unset optional one commented out), with a doc comment, that reads back as the defaults."""
    assert main(["config", "--print-defaults"]) == 0
    text = capsys.readouterr().out
    assert text == defaults_toml()
    settings = settings_from_dict(tomllib.loads(text))
    assert settings.perception == PerceptionConfig() and settings.exo == ExoConfig()
    table, listed = "", set()
    for line in text.splitlines():
        if match := re.fullmatch(r"\[([\w.]+)\]", line):
            table = match.group(1) + "."
        elif match := re.match(r"(?:# )?(\w+) = ", line):
            listed.add(table + match.group(1))
            assert "  # " in line, line  # the one-line doc
    expected = _setting_names(PerceptionConfig()) | {f"exo.{n}" for n in _setting_names(ExoConfig())}
    assert listed == expected


def test_a_toml_file_sets_what_it_names(tmp_path):
    """A TOML file changes the settings it names, nested tables included, and keeps the rest; the same
    settings as JSON give the same result; lists become tuples, integers floats."""
    data = {"max_range_m": 2, "ground": {"mount_pitch_deg": 50.0}, "tracking": {"turn_deg": 40.0},
            "exo": {"crossing": {"affected_side": "right"}, "joint_control": {"kp_nm_per_rad": [1500, 900.0]}}}
    toml = tmp_path / "exo.toml"
    toml.write_text('max_range_m = 2\n[ground]\nmount_pitch_deg = 50.0\n[tracking]\nturn_deg = 40.0\n'
                    '[exo.crossing]\naffected_side = "right"\n[exo.joint_control]\nkp_nm_per_rad = [1500, 900.0]\n')
    settings = read_settings(toml)
    assert settings.perception.max_range_m == 2.0 and isinstance(settings.perception.max_range_m, float)
    assert settings.perception.ground.mount_pitch_deg == 50.0 and settings.perception.tracking.turn_deg == 40.0
    assert settings.perception.ground.self_zone_m == PerceptionConfig().ground.self_zone_m
    assert settings.exo.crossing.affected_side == "right" and settings.exo.crossing.abled_side == "left"
    assert settings.exo.joint_control.kp_nm_per_rad == (1500.0, 900.0)
    assert settings.exo.gait == ExoConfig().gait
    as_json = tmp_path / "exo.json"
    as_json.write_text(json.dumps(data))
    assert read_settings(as_json) == settings
    assert PerceptionConfig.from_file(toml) == settings.perception
    assert read_settings(_write(tmp_path, "plain.toml", "[ground]\nself_zone_m = 0.3\n")).exo is None


def test_the_docs_example_is_a_valid_file(tmp_path):
    """The TOML example of docs/config.md reads."""
    example = re.search(r"```toml\n(.*?)```", (ROOT / "docs" / "config.md").read_text(), re.S).group(1)
    settings = read_settings(_write(tmp_path, "example.toml", example))
    assert settings.perception.similarity.color_threshold == 0.4 and settings.exo.crossing.affected_side == "right"


def _write(tmp_path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("max_range = 3.0\n", "unknown setting max_range"),
    ("[ground]\nself_zone = 0.3\n", "unknown setting ground.self_zone"),
    ("[ground]\nself_zone_m = \"wide\"\n", "ground.self_zone_m: expected float, got 'wide'"),
    ("graphs = 1\n", "graphs: expected bool, got 1"),
    ("[similarity]\nmax_candidates = 2.5\n", "similarity.max_candidates: expected int"),
    ("[tracking]\nturn_deg = 0.0\n", "tracking.turn_deg: out of range"),
    ("ground = 3\n", "ground: expected a table"),
    ("[exo.leg]\nthigh_length_m = -0.4\n", "exo.leg.thigh_length_m: out of range"),
    ("[exo.crossing]\naffected_side = \"up\"\n", "exo.crossing.affected_side"),
    ("[exo.joint_control]\nkp_nm_per_rad = [1.0]\n", "exo.joint_control.kp_nm_per_rad: expected"),
    ("max_range_m = \n", "not a valid TOML settings file"),
])
def test_exception_bad_settings(tmp_path, capsys, text, message):
    """A bad file is a ConfigError naming the file and the setting, and exit 2 with that one line from
    exocross config --check and from any command's --config."""
    path = _write(tmp_path, "bad.toml", text)
    with pytest.raises(ConfigError, match=re.escape(f"{path}: {message}")):
        read_settings(path)
    assert main(["config", "--check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"exocross: error: {path}: ") and message in err and err.count("\n") == 1
    assert main(["run", "demo", "--config", str(path)]) == 2


def test_config_check_accepts_a_good_file(tmp_path, capsys):
    """exocross config --check says a valid file is valid, exit 0; a missing file is exit 2."""
    path = _write(tmp_path, "good.toml", "[ground]\nmount_pitch_deg = 50.0\n[exo.gait]\nstep_duration_s = 1.0\n")
    assert main(["config", "--check", str(path)]) == 0
    assert "valid" in capsys.readouterr().err
    assert main(["config", "--check", str(tmp_path / "missing.toml")]) == 2
    assert "no such file" in capsys.readouterr().err
