"""Unit conversion of profile fields to SI (angle rad, speed m/s, torque Nm)."""

from __future__ import annotations

import math

__all__ = ["TO_SI", "si_unit", "to_si_factor"]

# unit as written in a DBC or profile -> (SI unit, factor). "raw": no physical unit known.
TO_SI: dict[str, tuple[str, float]] = {
    "rad": ("rad", 1.0),
    "deg": ("rad", math.pi / 180.0),
    "m/s": ("m/s", 1.0),
    "km/h": ("m/s", 1.0 / 3.6),
    "kph": ("m/s", 1.0 / 3.6),
    "mph": ("m/s", 0.44704),
    "Nm": ("Nm", 1.0),
    "raw": ("raw", 1.0),
}


def si_unit(unit: str) -> str:
    return TO_SI[unit][0]


def to_si_factor(unit: str) -> float:
    return TO_SI[unit][1]
