"""calib/safety.toml loading: every key is required (but ``command.early_ms`` and
``command.hold_ms``, which older files do not have), typed and checked, one line per error."""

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
    ("max_angle_deg = 450.0", "max_angle_deg = -1.0",
     r"limits.max_angle_deg: expected a number 1..540, got -1.0"),
    ("max_angle_deg = 450.0", "max_angle_deg = true", "expected a number 1..540, got True"),
    # upper bounds: values that load as numbers but switch a protection off
    ("max_angle_deg = 450.0", "max_angle_deg = 5000.0", "limits.max_angle_deg: .* got 5000.0"),
    ("max_angle_deg = 450.0", "max_angle_deg = 1e300", "limits.max_angle_deg: .* got 1e.300"),
    ("steering_ratio = 14.8", "steering_ratio = 100", "vehicle.steering_ratio: .*8..30, got 100"),
    ("state_ms = 100", "state_ms = inf", "timeouts.state_ms: .* got inf"),
    ("camera_ms = 150", "camera_ms = 1e300", "timeouts.camera_ms: .*20..1000"),
    ("prediction_ms = 150", "prediction_ms = 1e-9", "timeouts.prediction_ms"),
    ("period_ms = 20", "period_ms = 1e-9", "command.period_ms: .*5..50"),
    ("period_ms = 20", "period_ms = 1e9", "command.period_ms: .*5..50"),
    ("e2e_failures = 5", "e2e_failures = 1000000000", "faults.e2e_failures: .*1..100"),
    ("e2e_window_failures = 10", "e2e_window_failures = 60",
     "e2e_window_failures must be <= faults.e2e_window"),
    ("bus_error_hold_ms = 500", "bus_error_hold_ms = inf", "faults.bus_error_hold_ms"),
    ("max_angle_deg = 450.0", "max_angle_deg = nan", "got nan"),
    ("max_angle_deg = 450.0", "max_angle_deg = '450'", "got '450'"),
    ("max_angle_deg = 450.0", "", "limits.max_angle_deg: missing"),
    ("max_angle_deg = 450.0", "max_angle_deg = 450.0\nmax_torque = 3", "limits.max_torque: unknown"),
    ("[vehicle]", "[wheels]", "wheels: unknown table"),
    ("e2e_failures = 5", "e2e_failures = 2.5", "faults.e2e_failures: expected a whole number"),
    ("e2e_failures = 5", "e2e_failures = true", "expected a whole number 1..100, got True"),
    ("e2e_failures = 5", "e2e_failures = 0", "expected a whole number 1..100, got 0"),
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
    with pytest.raises(ConfigError, match="override command_period_s: .*5..50"):
        load_safety_config(command_period_s=1e-9)  # checked in the file's unit (ms)


def test_bicycle_model_numbers() -> None:
    lim = SteeringLimits()
    # a_lat = v^2 tan(delta) / L  ->  at 20 m/s: delta = atan(2.85 * 3.6 / 400)
    assert lim.max_angle_at(20.0) == pytest.approx(14.8 * math.degrees(math.atan(0.02565)))
    assert lim.max_angle_at(0.0) == 450.0 and lim.max_angle_at(4.0) == 450.0
    assert lim.max_angle_at(5.0) < 450.0
    assert lim.limit(30.0, 0.0, 0.0, 0.02) == pytest.approx(4.0)
    assert lim.limit(30.0, 0.0, 0.0, -1.0) == 0.0  # time going backwards moves nothing


def test_early_ticks_default_to_half_the_period_and_are_bounded(tmp_path: Path) -> None:
    cfg = load_safety_config(SAFETY)
    assert cfg.command_early_s is None and cfg.early_s == pytest.approx(0.010)
    fast = load_safety_config(variant(tmp_path, "period_ms = 20", "period_ms = 10"))
    assert fast.early_s == pytest.approx(0.005)  # the default follows the period
    on_grid = load_safety_config(variant(tmp_path, "period_ms = 20", "period_ms = 20\nearly_ms = 0"))
    assert on_grid.early_s == 0.0
    some = load_safety_config(variant(tmp_path, "period_ms = 20", "period_ms = 20\nearly_ms = 4"))
    assert some.early_s == pytest.approx(0.004)
    _command_table_fails(tmp_path, (
        ("early_ms = 11", r"command.early_ms must be at most half of command.period_ms \(10\)"),
        ("early_ms = -1", r"command.early_ms: expected a number 0..25, got -1"),
        ("early_ms = nan", r"command.early_ms: expected a number 0..25, got nan"),
        ("early_ms = true", r"command.early_ms: expected a number 0..25, got True")))


def _command_table_fails(tmp_path: Path, cases) -> None:
    """Each (lines added to [command], one-line error) is refused with that error."""
    for text, message in cases:
        path = variant(tmp_path, "period_ms = 20", f"period_ms = 20\n{text}")
        with pytest.raises(ConfigError, match=message):
            load_safety_config(path)


def test_holds_default_to_early_ms_and_are_bounded_by_it(tmp_path: Path) -> None:
    cfg = load_safety_config(SAFETY)
    assert cfg.command_hold_s is None and cfg.hold_s == cfg.early_s == pytest.approx(0.010)
    fast = load_safety_config(variant(tmp_path, "period_ms = 20", "period_ms = 10"))
    assert fast.hold_s == pytest.approx(0.005)  # follows early_ms, which follows the period
    on_grid = load_safety_config(variant(tmp_path, "period_ms = 20", "period_ms = 20\nearly_ms = 0"))
    assert on_grid.hold_s == 0.0  # early_ms = 0 still means every command on the grid
    none = load_safety_config(variant(tmp_path, "period_ms = 20", "period_ms = 20\nhold_ms = 0"))
    assert none.hold_s == 0.0 and none.early_s == pytest.approx(0.010)
    some = load_safety_config(variant(tmp_path, "period_ms = 20",
                                      "period_ms = 20\nearly_ms = 6\nhold_ms = 4"))
    assert (some.early_s, some.hold_s) == (pytest.approx(0.006), pytest.approx(0.004))
    _command_table_fails(tmp_path, (
        ("hold_ms = 11", r"command.hold_ms must be at most command.early_ms \(10\)"),
        ("early_ms = 4\nhold_ms = 5", r"command.hold_ms must be at most command.early_ms \(4\)"),
        ("hold_ms = -1", r"command.hold_ms: expected a number 0..25, got -1"),
        ("hold_ms = nan", r"command.hold_ms: expected a number 0..25, got nan"),
        ("hold_ms = \"5\"", r"command.hold_ms: expected a number 0..25, got '5'")))
