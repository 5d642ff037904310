"""What the simulated car says on the bus: SteerReport1 and VehicleVelocity signal values.

Generation (a human driving, the kit idle) and the plant (the kit possibly engaged) build their
reports here, so both speak exactly like the drive-by-wire kit of dbc/dbw.dbc; frames are then
encoded through the project's own :class:`~invehicle.bus.codec.FrameEncoder` (rolling counter
and CRC filled in by the codec, never by hand).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["KitStatus", "steer_report", "vehicle_velocity", "quantise"]


@dataclass(frozen=True)
class KitStatus:
    """The kit's state bits as SteerReport1 reports them."""

    enabled: bool = False
    override: bool = False  # the human overrode (took over) and still has the wheel
    timeout: bool = False
    bad_crc: bool = False
    bad_rc: bool = False
    command_deg: float | None = None  # the angle command being followed, if any
    limiting_rate: bool = False
    limiting_value: bool = False


def quantise(value: float, step: float) -> float:
    """Round to the DBC's resolution (so encode never meets a value between raw steps)."""
    return round(value / step) * step


def steer_report(angle_deg: float, torque_nm: float, kit: KitStatus) -> dict[str, float]:
    """SteerReport1 signals: angle and driver torque as the sensors read them, and the flags."""
    signals: dict[str, float] = {
        "ANGLE": quantise(min(max(angle_deg, -819.0), 819.0), 0.1),
        "TORQUE": quantise(min(max(torque_nm, -8.0), 7.9375), 0.0625),
        "LIMITING_VALUE": int(kit.limiting_value), "LIMITING_RATE": int(kit.limiting_rate),
        "EXTERNAL_CONTROL": 0, "OVERRIDE_ACTIVE": int(kit.override), "OVERRIDE_OTHER": 0,
        "OVERRIDE_LATCHED": int(kit.override), "READY": 1, "ENABLED": int(kit.enabled),
        "FAULT": 0, "TIMEOUT": int(kit.timeout), "BAD_CRC": int(kit.bad_crc),
        "BAD_RC": int(kit.bad_rc),
    }
    if kit.command_deg is None:
        signals["CMD_TYPE"] = 0
    else:
        signals["CMD_TYPE"] = 2
        signals["CMD_ANGLE"] = quantise(min(max(kit.command_deg, -819.0), 819.0), 0.1)
    return signals


def vehicle_velocity(speed_ms: float, wobble: float = 0.0) -> dict[str, float]:
    """VehicleVelocity: brake-module and propulsion-module speeds (km/h), forward."""
    kmh = speed_ms * 3.6
    return {"VEH_VEL_BRK": quantise(kmh, 0.01),
            "VEH_VEL_PRPL": quantise(max(kmh + wobble, 0.0), 0.01),
            "DIR_SRC": 0 if math.isclose(kmh, 0.0) else 1}
