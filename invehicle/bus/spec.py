"""Open any python-can bus from one spec string.

``INTERFACE:CHANNEL[,key=value...]``, e.g. ``socketcan:vcan0`` (the default),
``udp_multicast:239.74.163.2``, ``virtual:sim``, ``pcan:PCAN_USBBUS1,bitrate=500000``. The
interface part is any python-can interface name, so every backend python-can has works without
code here; options are passed to python-can as keyword arguments. ``config`` (or an empty spec)
defers to python-can's own configuration: the ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``
environment variables and ``~/.canrc``; ``config:SECTION`` picks a section of that file.

``udp_multicast`` buses are opened through :mod:`invehicle.bus.udp_local`, which keeps them on
this host (loopback only, bound to the group); ``iface=ADDRESS`` is the explicit opt-in to a
LAN. That holds for a ``config`` spec that resolves to udp_multicast too.

One more option is ours, not python-can's: ``rcvbuf=BYTES`` sizes the kernel receive buffer of a
socket-based bus. python-can's ``udp_multicast`` drops datagrams as soon as the receiver falls
behind the kernel's default buffer (about 200 KiB, a few dozen milliseconds at full bus load),
so for that interface we ask for :data:`UDP_DEFAULT_RCVBUF` unless told otherwise
(``rcvbuf=0`` keeps the kernel default).
"""

from __future__ import annotations

import ast
import errno
import importlib
import inspect
import logging
import socket
import textwrap
import uuid
from dataclasses import dataclass, field

import can

from ..errors import BusError, ConfigError
from .udp_local import HostLocalUdpMulticastBus, check_udp_options

__all__ = ["DEFAULT_BUS", "BusSpec", "parse_bus_spec", "open_bus", "VCAN_HOWTO", "private_udp_spec",
           "UDP_DEFAULT_RCVBUF", "set_receive_buffer", "receive_buffer_size",
           "check_bus_options"]

log = logging.getLogger(__name__)

DEFAULT_BUS = "socketcan:vcan0"
VCAN_HOWTO = ("sudo modprobe vcan && sudo ip link add dev {ch} type vcan && "
              "sudo ip link set up {ch}")
UDP_DEFAULT_RCVBUF = 8 * 1024 * 1024  # bytes: ~1 s of 7,407 frames/s at ~1 KiB kernel cost each
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux; Python does not export it
_LOCAL_OPTIONS = ("rcvbuf", "iface")


@dataclass(frozen=True)
class BusSpec:
    """A parsed spec: python-can interface, channel and keyword options."""

    interface: str | None  # None: python-can's configuration decides
    channel: str | None
    options: dict[str, object] = field(default_factory=dict)
    context: str | None = None  # section of python-can's config file (``config:SECTION``)

    def __str__(self) -> str:
        if self.interface is None:
            return "config" + (f":{self.context}" if self.context else "")
        opts = "".join(f",{k}={v}" for k, v in self.options.items())
        return f"{self.interface}:{self.channel or ''}{opts}"

    def with_channel(self, channel: str) -> BusSpec:
        """The same interface and options on another channel (``replay --map``)."""
        return BusSpec(self.interface, channel, dict(self.options), self.context)


def parse_bus_spec(spec: str | None) -> BusSpec:
    """Split a spec string; raises ConfigError naming what is wrong."""
    text = "" if spec is None else spec.strip()
    interface, sep, rest = text.partition(":")
    if interface in ("", "config"):
        return BusSpec(None, None, context=rest.strip() or None)
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise ConfigError(f"bus spec {spec!r}: unknown python-can interface {interface!r} "
                          f"(known: {known}, or 'config')")
    channel, *pairs = rest.split(",") if sep else [""]
    options: dict[str, object] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"bus spec {spec!r}: option {pair!r} is not key=value")
        options[key.strip()] = _number_or_text(value.strip())
    rcvbuf = options.get("rcvbuf")
    if rcvbuf is not None and (not isinstance(rcvbuf, int) or isinstance(rcvbuf, bool)
                               or rcvbuf < 0):
        raise ConfigError(f"bus spec {spec!r}: rcvbuf must be a byte count >= 0, got {rcvbuf!r}")
    return BusSpec(interface, channel.strip() or None, options)


def private_udp_spec(tag: int | None = None) -> str:
    """A host-local udp_multicast group and port of the caller's own (no cross-talk).

    The one place the demo, the tests and the benches get a multicast bus from, so none of
    them can name an ``iface`` and put its traffic on the network. ``tag`` picks the group
    deterministically; None draws a random one.
    """
    tag = uuid.uuid4().int if tag is None else tag
    group = f"239.74.{tag % 250 + 1}.{(tag >> 8) % 250 + 1}"
    port = 20000 + (tag >> 16) % 30000
    return f"udp_multicast:{group},port={port}"


def open_bus(spec: str | BusSpec | None = DEFAULT_BUS, **kwargs: object) -> can.BusABC:
    """Open the bus ``spec`` names; a failure is a BusError with one line saying what to do.

    ``kwargs`` are extra python-can options (they win over the spec's).
    """
    parsed = spec if isinstance(spec, BusSpec) else parse_bus_spec(spec)
    options = {**parsed.options, **kwargs}
    interface, channel = parsed.interface, parsed.channel
    if interface is None:
        interface, channel, options = _resolve_config(parsed, options)
    rcvbuf = options.pop("rcvbuf", None)
    if interface == "udp_multicast":
        try:
            check_udp_options(channel, {**options, **({"rcvbuf": rcvbuf} if rcvbuf else {})})
        except ConfigError as exc:
            raise BusError(f"{parsed}: {exc}") from None
        if rcvbuf is None:
            rcvbuf = UDP_DEFAULT_RCVBUF
    elif "iface" in options:
        raise BusError(f"{parsed}: iface= applies to udp_multicast only")
    check_bus_options(BusSpec(interface, channel, options, parsed.context))
    try:
        if interface == "udp_multicast":
            bus: can.BusABC = HostLocalUdpMulticastBus(str(channel), **options)
        elif interface is None:  # python-can reads env / ~/.canrc itself
            bus = can.Bus(context=parsed.context, **options)
        else:
            bus = can.Bus(interface=interface, channel=channel, **options)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise BusError(_explain(parsed, exc)) from exc
    if rcvbuf:
        try:
            set_receive_buffer(bus, int(rcvbuf))
        except BusError as exc:
            bus.shutdown()
            raise BusError(f"{parsed}: {exc}") from exc
    return bus


def check_bus_options(spec: BusSpec) -> None:
    """Refuse spec options that python-can's interface class does not take.

    python-can passes every keyword down to ``BusABC.__init__``, which ignores what it does
    not know, so ``socketcan:vcan0,bogus_kw=1`` or ``virtual:x,fd=maybe`` would open a bus
    that silently lacks what was asked. The valid names are read from the interface class
    (its ``__init__`` parameters, and the ``kwargs.get("name")`` keys its code reads); where
    its code uses the keywords in a way that cannot be read off (passes them on to another
    function), nothing is refused. ``udp_multicast`` options are checked by udp_local, and a
    ``config`` spec is python-can's own business. A ConfigError lists the valid options.
    """
    if spec.interface in (None, "udp_multicast"):
        return
    valid = _interface_options(spec.interface)
    if valid is None:
        return
    for key, value in spec.options.items():
        if key in _LOCAL_OPTIONS:
            continue
        if key not in valid:
            names = ", ".join(sorted(k for k in valid if not k.startswith("_"))) or "none"
            raise ConfigError(f"bus spec {spec}: python-can's {spec.interface} interface has no "
                              f"option {key!r} (it takes: {names})")
        kind = valid[key]
        if kind is bool and not (isinstance(value, bool) or value in (0, 1)):
            raise ConfigError(f"bus spec {spec}: {key} must be true or false, got {value!r}")
        if kind in (int, float) and (isinstance(value, bool) or not isinstance(
                value, (int,) if kind is int else (int, float))):
            raise ConfigError(f"bus spec {spec}: {key} must be a{'n integer' if kind is int else ' number'}, "
                              f"got {value!r}")


def _interface_options(interface: str) -> dict[str, type | None] | None:
    """Option name -> bool/int/float (or None: any) for a python-can interface; None when
    its options cannot be known from its code."""
    try:
        module, name = can.interfaces.BACKENDS[interface]
        cls = getattr(importlib.import_module(module), name)
    except Exception:  # a backend whose driver package is missing: can.Bus will say so
        return None
    valid: dict[str, type | None] = {}
    for klass in cls.__mro__:
        init = vars(klass).get("__init__")
        if init is None:
            continue
        try:
            params = list(inspect.signature(init).parameters.values())[1:]
        except (TypeError, ValueError):
            return None
        for p in params:
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) or p.name == "channel":
                continue
            valid.setdefault(p.name, _option_type(p))
        if klass is can.BusABC:
            break
        keywords = next((p.name for p in params if p.kind is p.VAR_KEYWORD), None)
        if keywords is not None:
            read = _keys_read(init, keywords)
            if read is None:
                return None
            for key in read:
                valid.setdefault(key, None)
    return valid


def _keys_read(init, keywords: str) -> set[str] | None:
    """The names an ``__init__`` reads from its ``**keywords`` dict (``kw.get("x")``,
    ``kw["x"]``, ``"x" in kw``), if that is all it does besides handing them to the base
    class's ``__init__``; None when it uses them any other way."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(init)))
    except (OSError, TypeError, SyntaxError):
        return None
    read: set[str] = set()
    understood: set[int] = set()  # ids of the Name nodes accounted for

    def is_kw(node: ast.AST) -> bool:
        return isinstance(node, ast.Name) and node.id == keywords

    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            if isinstance(func, ast.Attribute) and is_kw(func.value):
                if func.attr in ("get", "pop", "setdefault") and node.args and \
                        isinstance(node.args[0], ast.Constant):
                    read.add(str(node.args[0].value))
                    understood.add(id(func.value))
                elif func.attr == "update":  # adds options for the base class
                    understood.add(id(func.value))
            forwards = [k for k in node.keywords if k.arg is None and is_kw(k.value)]
            if forwards and isinstance(func, ast.Attribute) and func.attr == "__init__":
                understood.update(id(k.value) for k in forwards)
        elif isinstance(node, ast.Subscript) and is_kw(node.value) and \
                isinstance(node.slice, ast.Constant):
            read.add(str(node.slice.value))
            understood.add(id(node.value))
        elif isinstance(node, ast.Compare) and len(node.comparators) == 1 and \
                is_kw(node.comparators[0]) and isinstance(node.left, ast.Constant) and \
                isinstance(node.ops[0], (ast.In, ast.NotIn)):
            read.add(str(node.left.value))
            understood.add(id(node.comparators[0]))
    for node in ast.walk(tree):
        if is_kw(node) and id(node) not in understood:
            return None
    return read


def _option_type(param: inspect.Parameter) -> type | None:
    for candidate in (param.annotation, type(param.default)):
        if candidate in (bool, int, float):
            return candidate
    return None


def _resolve_config(parsed: BusSpec, options: dict[str, object]
                    ) -> tuple[str | None, str | None, dict[str, object]]:
    """What python-can's configuration names, so a udp_multicast there is host-local too."""
    try:
        config = dict(can.util.load_config(context=parsed.context))
    except (can.CanError, ValueError, OSError, KeyError):
        return None, None, options  # can.Bus reports it, with _explain's advice
    interface = config.pop("interface", None)
    if interface != "udp_multicast":
        return None, None, options
    channel = config.pop("channel", None)
    config.pop("context", None)
    config.pop("auto_reset", None)
    config = {k: _number_or_text(v) if isinstance(v, str) else v for k, v in config.items()}
    return "udp_multicast", None if channel is None else str(channel), {**config, **options}


def set_receive_buffer(bus: can.BusABC, size: int) -> int:
    """Ask the kernel for a ``size``-byte receive buffer on ``bus``'s socket; returns what it gave.

    Works on any bus with a socket behind ``fileno()`` (udp_multicast, socketcan). As root,
    SO_RCVBUFFORCE passes the ``net.core.rmem_max`` cap; otherwise the kernel clamps silently,
    so a short buffer is logged with the sysctl that raises the cap.
    """
    try:
        fd = bus.fileno()
    except NotImplementedError:
        fd = -1
    if fd < 0:
        raise BusError(f"rcvbuf: the {type(bus).__name__} interface has no socket to size")
    # fromfd() duplicates the descriptor: options set on the copy apply to python-can's socket,
    # and closing the copy leaves python-can's open.
    with socket.fromfd(fd, socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, size)
        except OSError:  # not root (EPERM): the plain option, capped by net.core.rmem_max
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2  # kernel doubles it
    if got < size:
        log.warning("receive buffer is %d bytes, asked for %d; raise the cap with: "
                    "sudo sysctl -w net.core.rmem_max=%d", got, size, size)
    return got


def receive_buffer_size(bus: can.BusABC) -> int:
    """The kernel receive buffer of ``bus``'s socket in bytes (as the kernel accounts it)."""
    with socket.fromfd(bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as sock:
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _explain(spec: BusSpec, exc: Exception) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    cause = exc.__cause__ or (None if exc.__suppress_context__ else exc.__context__)
    if cause is not None and str(cause) and str(cause) not in text:
        text = f"{text} ({' '.join(str(cause).split())})"
    if spec.interface == "socketcan":
        ch = spec.channel or "vcan0"
        code = getattr(exc, "errno", None) or getattr(cause, "errno", None)
        if code in (errno.ENODEV, errno.ENXIO) or "No such device" in text:
            return (f"{spec}: no CAN interface {ch!r}; create it with: "
                    f"{VCAN_HOWTO.format(ch=ch)}")
        if code == errno.EAFNOSUPPORT or "Address family not supported" in text:
            return (f"{spec}: this kernel has no SocketCAN support ({text}); use a kernel with "
                    f"the vcan module ({VCAN_HOWTO.format(ch=ch)}) or another bus, e.g. "
                    f"--bus udp_multicast:239.74.163.2")
    if spec.interface == "udp_multicast":
        if "msgpack" in text:
            return f"{spec}: the udp_multicast interface needs msgpack: pip install msgpack"
        if "iface" in spec.options:
            return (f"{spec}: {text} (iface= must be the address of one of this host's "
                    f"interfaces, one with MULTICAST in 'ip link')")
    if spec.interface is None:
        return (f"{spec}: python-can's configuration names no usable bus ({text}); set "
                f"CAN_INTERFACE and CAN_CHANNEL, write ~/.canrc, or pass --bus INTERFACE:CHANNEL")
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
