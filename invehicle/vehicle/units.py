"""Units of profile fields and their conversion to SI (angle rad, speed m/s, torque Nm).

DBCs spell units as their authors please: ``deg``, ``degrees``, ``°``, ``°Grad`` (German),
``kph``, ``km/h``, ``MPH``, ``N.m``. :func:`canonical` maps the common spellings onto one name
per unit, case- and space-insensitively, so a profile needs no edited DBC; a unit it does not
know is refused with the list, and the profile can then state ``unit`` or ``scale`` itself.
Each field has a dimension: an angle cannot be read in km/h, and a wheel speed in rpm needs
the tyre, so it needs ``scale`` (m/s per DBC unit).
"""

from __future__ import annotations

import math
import re

__all__ = ["TO_SI", "FIELD_SI", "canonical", "si_unit", "to_si_factor", "known_units"]

# canonical unit -> (SI unit, factor). "raw": no physical unit known (the DBC's own numbers).
TO_SI: dict[str, tuple[str, float]] = {
    "rad": ("rad", 1.0),
    "deg": ("rad", math.pi / 180.0),
    "m/s": ("m/s", 1.0),
    "km/h": ("m/s", 1.0 / 3.6),
    "mph": ("m/s", 0.44704),
    "Nm": ("Nm", 1.0),
    "Ncm": ("Nm", 0.01),
    "dNm": ("Nm", 0.1),
    "rpm": ("rad/s", 2.0 * math.pi / 60.0),
    "rad/s": ("rad/s", 1.0),
    "raw": ("raw", 1.0),
}

# the SI unit each vehicle-state field is kept in ("raw" allowed for torque only: Toyota's
# driver torque has no physical unit in its DBC)
FIELD_SI: dict[str, tuple[str, ...]] = {
    "angle": ("rad",),
    "speed": ("m/s",),
    "torque": ("Nm", "raw"),
}

_SPELLINGS: dict[str, str] = {
    "rad": "rad", "radian": "rad", "radians": "rad",
    "deg": "deg", "degree": "deg", "degrees": "deg", "°": "deg", "grad": "deg", "°grad": "deg",
    "degs": "deg", "deg.": "deg", "º": "deg",
    "m/s": "m/s", "mps": "m/s", "m/sec": "m/s",
    "km/h": "km/h", "kph": "km/h", "kmh": "km/h", "km/hr": "km/h", "kmph": "km/h",
    "kilometers/hour": "km/h", "unit_kilometerperhour": "km/h",
    "mph": "mph", "mi/h": "mph", "miles/hour": "mph",
    "nm": "Nm", "n.m": "Nm", "n*m": "Nm", "n·m": "Nm", "n-m": "Nm", "newtonmeter": "Nm",
    "unit_newtometer": "Nm", "ncm": "Ncm", "dnm": "dNm",
    "rpm": "rpm", "1/min": "rpm", "u/min": "rpm", "upm": "rpm", "umin": "rpm", "r/min": "rpm",
    "rad/s": "rad/s",
    "raw": "raw",
}


def canonical(unit: str | None) -> str | None:
    """The canonical name of ``unit`` (``"Degrees"`` -> ``"deg"``), or None if unknown."""
    if unit is None:
        return None
    key = re.sub(r"\s+", "", unit).lower()
    return _SPELLINGS.get(key)


def known_units() -> str:
    """The canonical units, for error messages."""
    return ", ".join(TO_SI)


def si_unit(unit: str) -> str:
    return TO_SI[unit][0]


def to_si_factor(unit: str) -> float:
    return TO_SI[unit][1]
