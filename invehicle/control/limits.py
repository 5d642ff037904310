"""Steering limits and watchdog timings from calib/safety.toml.

The angle limit depends on speed through the kinematic bicycle model: lateral acceleration
``a = v^2 tan(delta) / L``, so keeping ``a <= a_max`` means a road-wheel angle of at most
``atan(L a_max / v^2)`` and a steering-wheel angle of ``ratio`` times that, never more than the
absolute ``max_angle_deg``. At 25 m/s that is about 14 deg of steering wheel, at 10 m/s 87 deg;
below about 4 m/s the absolute limit takes over.

The rate limit always holds. When the speed cap drops below the current command (the car sped
up, or the speed measurement jumped), the command ramps down to the cap at the rate limit
rather than jumping to it: a jump is a steering jerk the driver feels and the kit may fault on,
exactly what the rate limit exists to prevent, whereas the excess over the cap lasts at most
``|angle| / max_rate`` (2.25 s from full lock at the defaults) and shrinks every tick. A
disengage would not help: the kit then releases the wheel at once, which is a jump too.

Every number in the file has a physical range (:data:`RANGES`); a value outside it is refused
in one line naming the key, so a typo like ``max_angle_deg = 4500`` cannot load.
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
        """``target_deg`` moved at most ``max_rate * dt`` from ``previous_deg`` and kept within
        the speed-dependent cap; when the cap lies further from ``previous_deg`` than one
        rate step, the command heads for the cap at the rate limit (see the module docstring).
        """
        step = self.max_rate_deg_s * min(max(dt, 0.0), 1.0)
        cap = self.max_angle_at(speed)
        capped = min(max(target_deg, -cap), cap)
        return min(max(capped, previous_deg - step), previous_deg + step)


@dataclass(frozen=True)
class SafetyConfig:
    """Everything the safety layer and commander are configured with (seconds, counts)."""

    limits: SteeringLimits
    state_timeout_s: float = 0.100
    camera_timeout_s: float = 0.150
    prediction_timeout_s: float = 0.150
    e2e_failure_limit: int = 5
    e2e_window: int = 50
    e2e_window_failures: int = 10
    bus_error_hold_s: float = 0.5
    recover_hold_s: float = 0.5
    command_period_s: float = 0.020
    auto_engage: bool = False
    command_early_s: float | None = None  # None: half the period (see ``early_s``)
    command_hold_s: float | None = None  # None: as early_s (see ``hold_s``)

    @property
    def early_s(self) -> float:
        """How far before its grid time a tick may go out for a fresh prediction (s).

        Half the period unless the file says otherwise: then every 20 ms slot of the grid
        still carries exactly one command, consecutive commands are 10-30 ms apart, and the
        camera's 50 ms frames (2.5 periods) no longer make every other prediction wait half a
        period for its tick (docs/runtime.md). 0 keeps each command on the grid."""
        if self.command_early_s is None:
            return self.command_period_s / 2
        return self.command_early_s

    @property
    def hold_s(self) -> float:
        """How long past its grid time a tick may wait for a prediction the camera's rhythm
        says is due (s): ``early_s`` unless the file says otherwise, never more (a longer
        hold could bring the tick after it closer than ``period - early_s``). With both at
        half the period every instant is in some tick's reach, and the phase lock can give
        both frames of each 100 ms 5 ms of jitter to spare on either side (docs/runtime.md).
        0 sends a tick that found nothing fresh at its grid time."""
        if self.command_hold_s is None:
            return self.early_s
        return self.command_hold_s


# TOML table -> key -> (SafetyConfig/SteeringLimits attribute, factor to SI)
_SCHEMA: dict[str, dict[str, tuple[str, float]]] = {
    "limits": {"max_angle_deg": ("max_angle_deg", 1.0), "max_rate_deg_s": ("max_rate_deg_s", 1.0),
               "max_lateral_accel": ("max_lateral_accel", 1.0),
               "model_output_max_deg": ("model_output_max_deg", 1.0)},
    "vehicle": {"wheelbase_m": ("wheelbase_m", 1.0), "steering_ratio": ("steering_ratio", 1.0)},
    "timeouts": {"state_ms": ("state_timeout_s", 1e-3), "camera_ms": ("camera_timeout_s", 1e-3),
                 "prediction_ms": ("prediction_timeout_s", 1e-3)},
    "faults": {"e2e_failures": ("e2e_failure_limit", 1.0),
               "e2e_window": ("e2e_window", 1.0),
               "e2e_window_failures": ("e2e_window_failures", 1.0),
               "bus_error_hold_ms": ("bus_error_hold_s", 1e-3),
               "recover_hold_ms": ("recover_hold_s", 1e-3)},
    "command": {"period_ms": ("command_period_s", 1e-3), "auto_engage": ("auto_engage", 1.0),
                "early_ms": ("command_early_s", 1e-3), "hold_ms": ("command_hold_s", 1e-3)},
}
# Keys a file may leave out (their SafetyConfig default applies): files written before the
# key existed keep loading, with the behaviour the key's docstring gives.
_OPTIONAL = frozenset({"early_ms", "hold_ms"})
# Physical range of every value, in the file's units (inclusive). Why these bounds:
# steering wheels turn at most ~3 turns lock to lock (540 deg a side; model output a little
# more), a human hand moves a wheel at up to ~1,000 deg/s, road cars stay below 10 m/s^2 of
# lateral acceleration; wheelbases of cars to heavy trucks are 1.5-8 m and steering ratios
# 8-30. Timeouts shorter than one CAN period or longer than a second are mistakes; the
# command period must leave the kit's 100 ms timeout several frames.
RANGES: dict[str, tuple[float, float]] = {
    "max_angle_deg": (1.0, 540.0), "max_rate_deg_s": (1.0, 1000.0),
    "max_lateral_accel": (0.1, 10.0), "model_output_max_deg": (1.0, 720.0),
    "wheelbase_m": (1.5, 8.0), "steering_ratio": (8.0, 30.0),
    "state_ms": (10.0, 1000.0), "camera_ms": (20.0, 1000.0), "prediction_ms": (20.0, 1000.0),
    "e2e_failures": (1, 100), "e2e_window": (2, 1000), "e2e_window_failures": (1, 1000),
    "bus_error_hold_ms": (10.0, 60000.0), "recover_hold_ms": (0.0, 60000.0),
    "period_ms": (5.0, 50.0), "early_ms": (0.0, 25.0), "hold_ms": (0.0, 25.0),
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
        key, factor = _ATTR[name]
        in_file_units = (value / factor if isinstance(value, (int, float))
                         and not isinstance(value, bool) and factor != 1.0 else value)
        values[name] = _check(f"override {name}", key, in_file_units, factor)
    limits = SteeringLimits(**{k: values.pop(k) for k in _LIMIT_KEYS})
    if limits.model_output_max_deg < limits.max_angle_deg:
        raise ConfigError(f"{where}: limits.model_output_max_deg must be >= max_angle_deg")
    if values["e2e_window_failures"] > values["e2e_window"]:
        raise ConfigError(f"{where}: faults.e2e_window_failures must be <= faults.e2e_window")
    early = values.get("command_early_s")
    if early is not None and early > values["command_period_s"] / 2 + 1e-12:
        # further forward, two commands could be less than half a period apart
        raise ConfigError(f"{where}: command.early_ms must be at most half of "
                          f"command.period_ms ({values['command_period_s'] * 500:g})")
    hold = values.get("command_hold_s")
    reach = values["command_period_s"] / 2 if early is None else early
    if hold is not None and hold > reach + 1e-12:
        raise ConfigError(f"{where}: command.hold_ms must be at most command.early_ms "
                          f"({reach * 1e3:g})")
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
                if key in _OPTIONAL:
                    values[name] = None
                    continue
                raise ConfigError(f"{where}: {table}.{key}: missing")
            values[name] = _check(f"{where}: {table}.{key}", key, section[key], factor)
    return values


_WHOLE = ("e2e_failures", "e2e_window", "e2e_window_failures")
_ATTR = {name: (key, factor) for keys in _SCHEMA.values()
         for key, (name, factor) in keys.items()}


def _check(where: str, key: str, value: Any, factor: float) -> Any:
    """``value`` of the file's ``key`` (or an override's attribute name), range-checked."""
    if key == "auto_engage":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    low, high = RANGES[key]
    if key in _WHOLE:
        if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
            raise ConfigError(f"{where}: expected a whole number {low:g}..{high:g}, "
                              f"got {value!r}")
        return value
    if (not isinstance(value, (int, float)) or isinstance(value, bool)
            or not math.isfinite(value) or not low <= value <= high):
        raise ConfigError(f"{where}: expected a number {low:g}..{high:g}, got {value!r}")
    return float(value) * factor
