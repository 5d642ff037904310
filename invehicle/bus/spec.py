"""Open any python-can bus from one spec string.

``INTERFACE:CHANNEL[,key=value...]``, e.g. ``socketcan:vcan0`` (the default),
``udp_multicast:239.74.163.2``, ``virtual:sim``, ``pcan:PCAN_USBBUS1,bitrate=500000``. The
interface part is any python-can interface name, so every backend python-can has works without
code here. ``config`` (or an empty spec) defers to python-can's own configuration: the
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE`` environment variables and ``~/.canrc``.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass, field

import can

from ..errors import BusError, ConfigError

__all__ = ["DEFAULT_BUS", "BusSpec", "parse_bus_spec", "open_bus", "VCAN_HOWTO"]

DEFAULT_BUS = "socketcan:vcan0"
VCAN_HOWTO = ("sudo modprobe vcan && sudo ip link add dev {ch} type vcan && "
              "sudo ip link set up {ch}")


@dataclass(frozen=True)
class BusSpec:
    interface: str | None  # None: python-can's configuration decides
    channel: str | None
    options: dict[str, object] = field(default_factory=dict)

    def __str__(self) -> str:
        if self.interface is None:
            return "config"
        opts = "".join(f",{k}={v}" for k, v in self.options.items())
        return f"{self.interface}:{self.channel or ''}{opts}"


def parse_bus_spec(spec: str | None) -> BusSpec:
    """Split a spec string; raises ConfigError naming what is wrong."""
    if spec is None or spec.strip() in ("", "config"):
        return BusSpec(None, None)
    interface, sep, rest = spec.strip().partition(":")
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise ConfigError(f"bus spec {spec!r}: unknown python-can interface {interface!r} "
                          f"(known: {known})")
    channel, *pairs = rest.split(",") if sep else [""]
    options: dict[str, object] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key:
            raise ConfigError(f"bus spec {spec!r}: option {pair!r} is not key=value")
        options[key.strip()] = _number_or_text(value.strip())
    return BusSpec(interface, channel or None, options)


def open_bus(spec: str | BusSpec | None = DEFAULT_BUS, **kwargs: object) -> can.BusABC:
    """Open the bus ``spec`` names; a failure is a BusError with one line saying what to do."""
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    options = {**parsed.options, **kwargs}
    try:
        if parsed.interface is None:
            return can.Bus(**options)  # python-can reads env / ~/.canrc itself
        return can.Bus(interface=parsed.interface, channel=parsed.channel, **options)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise BusError(_explain(parsed, exc)) from exc


def _explain(spec: BusSpec, exc: Exception) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    if spec.interface == "socketcan":
        ch = spec.channel or "vcan0"
        code = getattr(exc, "errno", None) or getattr(exc.__cause__, "errno", None)
        if code in (errno.ENODEV, errno.ENXIO) or "No such device" in text:
            return (f"{spec}: no CAN interface {ch!r}; create it with: "
                    f"{VCAN_HOWTO.format(ch=ch)}")
        if code == errno.EAFNOSUPPORT or "Address family not supported" in text:
            return (f"{spec}: this kernel has no SocketCAN support ({text}); use a kernel with "
                    f"the vcan module ({VCAN_HOWTO.format(ch=ch)}) or another bus, e.g. "
                    f"--bus udp_multicast:239.74.163.2")
    if spec.interface == "udp_multicast" and "msgpack" in text:
        return f"{spec}: the udp_multicast interface needs msgpack: pip install msgpack"
    return f"{spec}: cannot open bus: {text}"


def _number_or_text(value: str) -> object:
    for cast in (int, float):
        try:
            return cast(value)
        except ValueError:
            pass
    if value.lower() in ("true", "false"):
        return value.lower() == "true"
    return value
