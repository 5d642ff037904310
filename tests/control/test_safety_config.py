"""calib/safety.toml loading: every key is required, typed and checked, one line per error."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from invehicle.control.limits import SteeringLimits, load_safety_config
from invehicle.errors import ConfigError

SAFETY = Path(__file__).resolve().parents[2] / "calib" / "safety.toml"


def variant(tmp_path: Path, old: str, new: str) -> Path:
    text = SAFETY.read_text()
    assert old in text, old
    path = tmp_path / "safety.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(("old", "new", "message"), [
    ("max_angle_deg = 450.0", "max_angle_deg = -1.0", r"limits.max_angle_deg: expected a positive"),
    ("max_angle_deg = 450.0", "max_angle_deg = true", "expected a positive number, got True"),
    ("max_angle_deg = 450.0", "max_angle_deg = nan", "got nan"),
    ("max_angle_deg = 450.0", "max_angle_deg = '450'", "got '450'"),
    ("max_angle_deg = 450.0", "", "limits.max_angle_deg: missing"),
    ("max_angle_deg = 450.0", "max_angle_deg = 450.0\nmax_torque = 3", "limits.max_torque: unknown"),
    ("[vehicle]", "[wheels]", "wheels: unknown table"),
    ("e2e_failures = 5", "e2e_failures = 2.5", "faults.e2e_failures: expected a whole number"),
    ("e2e_failures = 5", "e2e_failures = true", "expected a whole number >= 1, got True"),
    ("e2e_failures = 5", "e2e_failures = 0", "expected a whole number >= 1, got 0"),
    ("auto_engage = false", "auto_engage = 1", "command.auto_engage: expected true or false"),
    ("model_output_max_deg = 500.0", "model_output_max_deg = 400.0",
     "model_output_max_deg must be >= max_angle_deg"),
    ("[limits]", "[limits\n", "invalid TOML"),
])
def test_bad_values_are_one_line_errors(tmp_path: Path, old: str, new: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        load_safety_config(variant(tmp_path, old, new))
    assert "\n" not in str(info.value).split(": invalid TOML")[0]


def test_missing_table_and_file(tmp_path: Path) -> None:
    text = SAFETY.read_text()
    start = text.index("[timeouts]")
    path = tmp_path / "s.toml"
    path.write_text(text[:start] + text[text.index("[faults]"):])
    with pytest.raises(ConfigError, match="timeouts: missing table"):
        load_safety_config(path)
    with pytest.raises(ConfigError, match="safety configuration not found"):
        load_safety_config(tmp_path / "none.toml")


def test_units_and_overrides() -> None:
    cfg = load_safety_config()
    assert cfg.command_period_s == pytest.approx(0.02) and cfg.state_timeout_s == pytest.approx(0.1)
    sim = load_safety_config(auto_engage=True, recover_hold_s=0.2)
    assert sim.auto_engage is True and sim.recover_hold_s == 0.2
    with pytest.raises(ConfigError, match="safety override 'speed'"):
        load_safety_config(speed=3)
    with pytest.raises(ConfigError, match="override auto_engage: expected true or false"):
        load_safety_config(auto_engage="yes")


def test_bicycle_model_numbers() -> None:
    lim = SteeringLimits()
    # a_lat = v^2 tan(delta) / L  ->  at 20 m/s: delta = atan(2.85 * 3.6 / 400)
    assert lim.max_angle_at(20.0) == pytest.approx(14.8 * math.degrees(math.atan(0.02565)))
    assert lim.max_angle_at(0.0) == 450.0 and lim.max_angle_at(4.0) == 450.0
    assert lim.max_angle_at(5.0) < 450.0
    assert lim.limit(30.0, 0.0, 0.0, 0.02) == pytest.approx(4.0)
    assert lim.limit(30.0, 0.0, 0.0, -1.0) == 0.0  # time going backwards moves nothing
