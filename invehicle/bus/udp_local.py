"""python-can's ``udp_multicast`` bus, kept on one host unless a LAN interface is named.

Why this exists: python-can's :class:`~can.interfaces.udp_multicast.UdpMulticastBus` binds its
socket to ``("", port)``, joins the group with ``INADDR_ANY`` (the kernel picks the default
interface) and sends through the default route. Every frame therefore leaves the host as a
multicast datagram on the local segment, and any host on that segment can inject frames, a
steering report included, into the bus the runtime listens to. python-can offers no option to
choose the interface or the bound address, and it creates the socket inside its constructor,
so we build the socket ourselves (written by hand: no library does this) and hand it to
python-can's own send/receive/timestamp code, which we keep.

The socket this module makes:

- sends only through the chosen interface: ``IP_MULTICAST_IF`` 127.0.0.1 by default
  (``IPV6_MULTICAST_IF`` = ``lo`` for an IPv6 group), with a TTL/hop limit of 0 on loopback
  so that even a changed route cannot carry a datagram off the host;
- is a member of the group on that interface only, with ``IP_MULTICAST_ALL`` off, so that
  the kernel does not hand it datagrams for the group that arrived on other interfaces;
- is bound to the group address, not to ``""``: a unicast datagram sent to the port (from
  this host or another) is not delivered to it.

``iface=ADDRESS`` (an IPv4 address of one of this host's interfaces, or an interface name
for IPv6) is the explicit opt-in to a real LAN, for HIL across machines: the bus is then
readable and writable by every host on that segment (docs/bus.md).
"""

from __future__ import annotations

import ipaddress
import socket
import struct
from typing import Any

import can
from can.interfaces.udp_multicast.bus import (
    SO_TIMESTAMPNS,
    GeneralPurposeUdpMulticastBus,
    UdpMulticastBus,
)

from ..errors import ConfigError

__all__ = ["HostLocalUdpMulticastBus", "LOOPBACK_V4", "LOOPBACK_V6", "UDP_OPTIONS",
           "check_udp_options"]

LOOPBACK_V4 = "127.0.0.1"
LOOPBACK_V6 = "lo"
# Linux values; Python's socket module exports neither.
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)
IPV6_MULTICAST_ALL = getattr(socket, "IPV6_MULTICAST_ALL", 29)
DEFAULT_PORT = 43113  # python-can's default, so a plain python-can peer on this host interoperates
# Keyword options the bus takes (python-can's, less receive_own_messages, plus ours).
UDP_OPTIONS = ("port", "hop_limit", "fd", "iface", "can_filters", "rcvbuf")


def check_udp_options(group: str | None, options: dict[str, object]) -> None:
    """Refuse, in one line, what python-can would accept silently or fail on obscurely."""
    if not group:
        raise ConfigError("udp_multicast needs a group: udp_multicast:239.74.163.2 "
                          "(python-can's default IPv6 group would be joined otherwise)")
    try:
        address = ipaddress.ip_address(group)
    except ValueError:
        raise ConfigError(f"udp_multicast: {group!r} is not an IP address "
                          "(a multicast group such as 239.74.163.2)") from None
    if not address.is_multicast:
        raise ConfigError(f"udp_multicast: {group} is not a multicast group "
                          "(IPv4 224.0.0.0/4 or IPv6 ff00::/8)")
    unknown = sorted(set(options) - set(UDP_OPTIONS))
    if unknown:
        raise ConfigError(f"udp_multicast: unknown option {', '.join(unknown)} "
                          f"(valid: {', '.join(UDP_OPTIONS)})")
    port = options.get("port", DEFAULT_PORT)
    if not _is_int(port) or not 1 <= port <= 65535:  # type: ignore[operator]
        raise ConfigError(f"udp_multicast: port must be 1..65535, got {port!r}")
    if "hop_limit" in options:
        hop = options["hop_limit"]
        if "iface" not in options:
            raise ConfigError("udp_multicast: hop_limit only applies with iface=ADDRESS "
                              "(a host-local bus never leaves the host)")
        if not _is_int(hop) or not 0 <= hop <= 255:  # type: ignore[operator]
            raise ConfigError(f"udp_multicast: hop_limit must be 0..255, got {hop!r}")
    if "fd" in options and not isinstance(options["fd"], bool):
        raise ConfigError(f"udp_multicast: fd must be true or false, got {options['fd']!r}")
    if "iface" in options and (not isinstance(options["iface"], str) or not options["iface"]):
        raise ConfigError(f"udp_multicast: iface must be an interface address, "
                          f"got {options['iface']!r}")


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


class _HostLocalSocket(GeneralPurposeUdpMulticastBus):
    """python-can's socket handler with our socket: see the module docstring for why."""

    def __init__(self, group: str, port: int, hop_limit: int, iface: str | None) -> None:
        self.iface = iface
        self._errors: list[str] = []
        try:
            super().__init__(group, port, hop_limit)
        except can.CanInitializationError as exc:  # python-can logs the cause, we report it
            cause = "; ".join(self._errors) or str(exc)
            raise can.CanInitializationError(
                f"cannot open {group} port {port} on {self._where()}: {cause}"
                + self._hint()) from None

    def _where(self) -> str:
        return self.iface or (LOOPBACK_V6 if ":" in self.group else LOOPBACK_V4)

    def _hint(self) -> str:
        if self.iface or ":" not in self.group:
            return ""
        return ("; IPv6 multicast on loopback needs: sudo ip link set lo multicast on && "
                "sudo ip -6 route add multicast ff00::/8 dev lo table local")

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        sock = socket.socket(address_family, socket.SOCK_DGRAM)
        try:
            self._configure(sock, address_family)
        except OSError as error:
            sock.close()
            self._errors.append(error.strerror or str(error))
            raise
        return sock

    def _configure(self, sock: socket.socket, family: socket.AddressFamily) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
        except OSError:
            self.timestamp_nanosecond = False  # python-can then uses SIOCGSTAMP
        group = socket.inet_pton(family, self.group)
        if family == socket.AF_INET:
            local = socket.inet_aton(self.iface or LOOPBACK_V4)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, local)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL,
                            struct.pack("@I", self.hop_limit))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
            sock.bind((self.group, self.port))
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, group + local)
        else:
            index = socket.if_nametoindex(self.iface or LOOPBACK_V6)
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF,
                            struct.pack("@I", index))
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS,
                            struct.pack("@i", self.hop_limit))
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            sock.setsockopt(socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL, 0)
            sock.bind((self.group, self.port, 0, index))
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP,
                            group + struct.pack("@I", index))
            # A route lookup now, so that a host whose loopback has no IPv6 multicast route
            # fails here in one line rather than on the first send.
            with socket.socket(family, socket.SOCK_DGRAM) as probe:
                probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF,
                                 struct.pack("@I", index))
                probe.connect((self.group, self.port, 0, index))


class HostLocalUdpMulticastBus(UdpMulticastBus):
    """A ``udp_multicast`` bus that stays on this host unless ``iface`` names a LAN interface.

    Same wire format as python-can's (msgpack), so python-can peers on this host that also
    use loopback interoperate. ``iface``: the IPv4 address of the interface to use (or an
    interface name for an IPv6 group); None keeps the bus on loopback.
    """

    def __init__(self, channel: str, port: int = DEFAULT_PORT, hop_limit: int | None = None,
                 fd: bool = True, iface: str | None = None, **kwargs: Any) -> None:
        from can.interfaces.udp_multicast.utils import is_msgpack_installed

        is_msgpack_installed()
        # UdpMulticastBus.__init__ would open python-can's LAN-wide socket first; skip it and
        # set the two attributes it sets (python-can 4.x), with our socket handler.
        can.BusABC.__init__(self, channel, **kwargs)
        self.iface = iface
        hops = (1 if iface else 0) if hop_limit is None else hop_limit
        try:
            self._multicast = _HostLocalSocket(channel, port, hops, iface)
        except can.CanInitializationError:
            self._is_shutdown = True  # nothing is open: no "not properly shut down" warning
            raise
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
