"""Steering limits and watchdog timings from calib/safety.toml.

The angle limit depends on speed through the kinematic bicycle model: lateral acceleration
``a = v^2 tan(delta) / L``, so keeping ``a <= a_max`` means a road-wheel angle of at most
``atan(L a_max / v^2)`` and a steering-wheel angle of ``ratio`` times that, never more than the
absolute ``max_angle_deg``. At 25 m/s that is about 14 deg of steering wheel, at 10 m/s 87 deg;
below about 4 m/s the absolute limit takes over.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..paths import calib_dir

__all__ = ["SteeringLimits", "SafetyConfig", "load_safety_config"]


@dataclass(frozen=True)
class SteeringLimits:
    """Angle, rate and lateral-acceleration limits (steering-wheel deg, deg/s, m/s^2, m)."""

    max_angle_deg: float = 450.0
    max_rate_deg_s: float = 200.0
    max_lateral_accel: float = 3.6
    model_output_max_deg: float = 500.0
    wheelbase_m: float = 2.85
    steering_ratio: float = 14.8

    def max_angle_at(self, speed: float) -> float:
        """Largest steering-wheel angle (deg) allowed at ``speed`` (m/s, either direction).

        An unknown (non-finite) speed allows nothing: deny by default.
        """
        if not math.isfinite(speed):
            return 0.0
        road = math.atan2(self.wheelbase_m * self.max_lateral_accel, speed * speed)
        return min(self.max_angle_deg, self.steering_ratio * math.degrees(road))

    def limit(self, target_deg: float, previous_deg: float, speed: float, dt: float) -> float:
        """``target_deg`` moved at most ``max_rate * dt`` from ``previous_deg``, then clamped to
        the speed-dependent maximum. The absolute cap wins over the rate limit (it can only
        pull the command towards zero)."""
        step = self.max_rate_deg_s * max(dt, 0.0)
        rated = min(max(target_deg, previous_deg - step), previous_deg + step)
        cap = self.max_angle_at(speed)
        return min(max(rated, -cap), cap)


@dataclass(frozen=True)
class SafetyConfig:
    """Everything the safety layer and commander are configured with (seconds, counts)."""

    limits: SteeringLimits
    state_timeout_s: float = 0.100
    camera_timeout_s: float = 0.150
    prediction_timeout_s: float = 0.150
    e2e_failure_limit: int = 5
    bus_error_hold_s: float = 0.5
    recover_hold_s: float = 0.5
    command_period_s: float = 0.020
    auto_engage: bool = False


# TOML table -> key -> (SafetyConfig/SteeringLimits attribute, factor to SI)
_SCHEMA: dict[str, dict[str, tuple[str, float]]] = {
    "limits": {"max_angle_deg": ("max_angle_deg", 1.0), "max_rate_deg_s": ("max_rate_deg_s", 1.0),
               "max_lateral_accel": ("max_lateral_accel", 1.0),
               "model_output_max_deg": ("model_output_max_deg", 1.0)},
    "vehicle": {"wheelbase_m": ("wheelbase_m", 1.0), "steering_ratio": ("steering_ratio", 1.0)},
    "timeouts": {"state_ms": ("state_timeout_s", 1e-3), "camera_ms": ("camera_timeout_s", 1e-3),
                 "prediction_ms": ("prediction_timeout_s", 1e-3)},
    "faults": {"e2e_failures": ("e2e_failure_limit", 1.0),
               "bus_error_hold_ms": ("bus_error_hold_s", 1e-3),
               "recover_hold_ms": ("recover_hold_s", 1e-3)},
    "command": {"period_ms": ("command_period_s", 1e-3), "auto_engage": ("auto_engage", 1.0)},
}
_LIMIT_KEYS = {"max_angle_deg", "max_rate_deg_s", "max_lateral_accel", "model_output_max_deg",
               "wheelbase_m", "steering_ratio"}


def load_safety_config(path: str | Path | None = None, **overrides: Any) -> SafetyConfig:
    """Read calib/safety.toml (or ``path``); every key is required and checked.

    ``overrides`` replace values by attribute name after loading (e.g. ``auto_engage=True``
    for the simulator), and are checked the same way.
    """
    where = Path(path) if path is not None else calib_dir() / "safety.toml"
    try:
        raw = tomllib.loads(where.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{where}: safety configuration not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: invalid TOML: {exc}") from exc
    values = _read(where, raw)
    for name, value in overrides.items():
        if name not in values:
            raise ConfigError(f"safety override {name!r}: unknown (known: {sorted(values)})")
        values[name] = _check(f"override {name}", name, value, 1.0)
    limits = SteeringLimits(**{k: values.pop(k) for k in _LIMIT_KEYS})
    if limits.model_output_max_deg < limits.max_angle_deg:
        raise ConfigError(f"{where}: limits.model_output_max_deg must be >= max_angle_deg")
    return SafetyConfig(limits=limits, **values)


def _read(where: Path, raw: dict[str, Any]) -> dict[str, Any]:
    for table in raw:
        if table not in _SCHEMA:
            raise ConfigError(f"{where}: {table}: unknown table (known: {', '.join(_SCHEMA)})")
    values: dict[str, Any] = {}
    for table, keys in _SCHEMA.items():
        section = raw.get(table)
        if not isinstance(section, dict):
            raise ConfigError(f"{where}: {table}: missing table")
        for key in section:
            if key not in keys:
                raise ConfigError(f"{where}: {table}.{key}: unknown key "
                                  f"(known: {', '.join(keys)})")
        for key, (name, factor) in keys.items():
            if key not in section:
                raise ConfigError(f"{where}: {table}.{key}: missing")
            values[name] = _check(f"{where}: {table}.{key}", name, section[key], factor)
    return values


def _check(where: str, name: str, value: Any, factor: float) -> Any:
    if name == "auto_engage":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if name == "e2e_failure_limit":
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{where}: expected a whole number >= 1, got {value!r}")
        return value
    if (not isinstance(value, (int, float)) or isinstance(value, bool)
            or not math.isfinite(value) or value <= 0):
        raise ConfigError(f"{where}: expected a positive number, got {value!r}")
    return float(value) * factor
