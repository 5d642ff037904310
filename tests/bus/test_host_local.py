"""udp_multicast buses stay on this host: loopback interface, loopback membership, group bind.

The sockets are opened from ``udp_multicast:`` specs through ``open_bus``, as every command
does, and checked with the kernel's own views: getsockopt, /proc/net/igmp, /proc/net/dev.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from invehicle.bus.spec import open_bus, parse_bus_spec, private_udp_spec
from invehicle.camera.stream import FramePublisher, parse_stream_spec
from invehicle.errors import BusError, ConfigError
from invehicle.sim.truth import TruthPublisher

from .helpers import report

PEER = Path(__file__).with_name("fullload_peer.py")


def _group_and_port(spec: str) -> tuple[str, int]:
    parsed = parse_bus_spec(spec)
    return str(parsed.channel), int(parsed.options["port"])  # type: ignore[arg-type]


def _igmp_memberships() -> dict[str, set[str]]:
    """Device name -> IPv4 groups it is a member of, from /proc/net/igmp."""
    members: dict[str, set[str]] = {}
    device = None
    for line in Path("/proc/net/igmp").read_text().splitlines()[1:]:
        if not line.startswith(("\t", " ")):  # "Idx Device : Count Querier"
            device = line.split()[1]
            members.setdefault(device, set())
        elif device is not None and line.split():
            group = int(line.split()[0], 16)  # host-order hex of a network-order address
            members[device].add(socket.inet_ntoa(struct.pack("<I", group)))
    return members


def _tx_packets() -> dict[str, int]:
    counts = {}
    for line in Path("/proc/net/dev").read_text().splitlines()[2:]:
        name, _, rest = line.partition(":")
        counts[name.strip()] = int(rest.split()[9])
    return counts


def _non_loopback_ipv4() -> str | None:
    """An IPv4 address of one of this host's non-loopback interfaces, or None."""
    try:
        out = subprocess.run(["ip", "-4", "-o", "addr", "show"], capture_output=True,
                             text=True, timeout=10).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None
    for line in out.splitlines():
        fields = line.split()
        if len(fields) > 3 and fields[1] != "lo":
            return fields[3].split("/")[0]
    return None


def test_sender_sends_through_loopback_only_with_ttl_zero():
    spec = private_udp_spec()
    with open_bus(spec) as bus:
        with socket.fromfd(bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as sock:
            iface = sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)
            ttl = sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)
            bound = sock.getsockname()
    assert socket.inet_ntoa(iface) == "127.0.0.1"
    assert ttl == 0
    assert bound == _group_and_port(spec)  # bound to the group, not to ""


def test_receiver_is_a_member_of_the_group_on_loopback_only():
    spec = private_udp_spec()
    group, _ = _group_and_port(spec)
    before = _igmp_memberships()
    assert not any(group in groups for groups in before.values())
    with open_bus(spec):
        during = _igmp_memberships()
    assert group in during.get("lo", set()), during
    assert [dev for dev, groups in during.items() if group in groups] == ["lo"]
    assert not any(group in groups for groups in _igmp_memberships().values())


def test_a_unicast_datagram_to_the_port_is_not_received_as_a_frame():
    spec = private_udp_spec()
    group, port = _group_and_port(spec)
    frame = can.Message(arbitration_id=0x66, data=b"\x01\x02\x03", is_extended_id=False)
    sources = ["127.0.0.1"] + ([lan] if (lan := _non_loopback_ipv4()) else [])
    with open_bus(spec) as rx, open_bus(spec) as tx:
        for address in sources:  # from this host's own addresses to itself: nothing leaves
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plain:
                plain.bind((address, 0))
                plain.sendto(pack_message(frame), (address, port))
        assert rx.recv(0.5) is None
        tx.send(can.Message(arbitration_id=0x67, data=b"\x09", is_extended_id=False))
        got = rx.recv(2.0)  # and the same receiver does hear the group
    assert got is not None and got.arbitration_id == 0x67
    report(f"host-local: unicast to {group} port {port} from {', '.join(sources)} not received")


@pytest.mark.hil
def test_full_rate_between_processes_leaves_no_trace_on_other_interfaces():
    spec = private_udp_spec()
    frames, rate = 20_000, 7407.0
    seconds = round(frames / rate + 0.05, 2)  # whole 1 ms batches: a little over 20,000
    receiver = subprocess.Popen([sys.executable, str(PEER), "receive", "--bus", spec,
                                 "--timeout", str(seconds * 4 + 60)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert receiver.stdout.readline().strip() == "READY", receiver.stderr.read()
        before = _tx_packets()
        t0 = time.monotonic()
        sender = subprocess.run([sys.executable, str(PEER), "send", "--bus", spec,
                                 "--seconds", f"{seconds:.4f}", "--rate", str(rate)],
                                capture_output=True, text=True, timeout=seconds * 4 + 60)
        after = _tx_packets()
        wall = time.monotonic() - t0
        out, err = receiver.communicate(timeout=seconds * 4 + 60)
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    assert sender.returncode == 0, sender.stderr
    sent, got = json.loads(sender.stdout.splitlines()[-1]), json.loads(out.splitlines()[-1])
    grown = {dev: after[dev] - before.get(dev, 0) for dev in after if dev != "lo"}
    report(f"host-local: {sent['total']} frames in {wall:.1f} s; TX packets grew by {grown} on "
           f"the other interfaces, {after.get('lo', 0) - before.get('lo', 0)} on lo")
    assert sent["total"] >= frames
    assert got["lost"] == {"report": 0, "velocity": 0, "filler": 0}, got
    # a leak puts every frame on an interface (>= the 20,000 frames sent); 2,000 is the margin
    # the issue allows for unrelated traffic during the few seconds of the run
    assert all(n < 2000 for n in grown.values()), (grown, sent["total"])
    assert after.get("lo", 0) - before.get("lo", 0) >= sent["total"]


@pytest.mark.parametrize("spec, message", [
    ("udp_multicast:", "needs a group"),
    ("udp_multicast:239.1.1.1,bogus_kw=1", "unknown option bogus_kw (valid: port"),
    ("udp_multicast:239.1.1.1,fd=maybe", "fd must be true or false"),
    ("udp_multicast:239.1.1.1,hop_limit=4", "hop_limit only applies with iface"),
    ("udp_multicast:239.1.1.1,iface=127.0.0.1,hop_limit=abc", "hop_limit must be 0..255"),
    ("udp_multicast:239.1.1.1,port=0", "port must be 1..65535"),
    ("udp_multicast:10.0.0.1", "not a multicast group"),
    ("virtual:x,iface=127.0.0.1", "iface= applies to udp_multicast only"),
])
def test_bad_udp_options_are_one_line_errors(spec, message):
    with pytest.raises((ConfigError, BusError), match=message.replace("(", r"\(")) as err:
        open_bus(spec)
    assert "\n" not in str(err.value)


def test_iface_names_the_interface_and_a_foreign_address_is_refused():
    group, port = _group_and_port(private_udp_spec())
    # loopback named explicitly: the opt-in path, without putting anything on a network
    with open_bus(f"udp_multicast:{group},port={port},iface=127.0.0.1,hop_limit=3") as bus:
        with socket.fromfd(bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as sock:
            assert socket.inet_ntoa(
                sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)) == "127.0.0.1"
            assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 3
    with pytest.raises(BusError, match="iface= must be the address of one of this host's"):
        open_bus(f"udp_multicast:{group},port={port},iface=192.0.2.254")  # TEST-NET-1


def test_a_config_spec_that_names_udp_multicast_is_host_local(monkeypatch, tmp_path):
    spec = private_udp_spec()
    group, port = _group_and_port(spec)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    (tmp_path / ".canrc").write_text(
        f"[default]\ninterface = udp_multicast\nchannel = {group}\nport = {port}\n")
    with open_bus("config") as bus:
        assert type(bus).__name__ == "HostLocalUdpMulticastBus"
        with socket.fromfd(bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM) as sock:
            assert sock.getsockname() == (group, port)


@pytest.mark.parametrize("endpoint", ["tcp://*:5599", "tcp://0.0.0.0:5599",
                                      "tcp://192.0.2.7:5599", "tcp://eth0:5599"])
def test_stream_publishers_refuse_to_bind_beyond_loopback(endpoint):
    for publisher, what in ((FramePublisher, "camera stream"), (TruthPublisher, "truth stream")):
        with pytest.raises(ConfigError, match=f"{what} zmq:.*lets other hosts connect"):
            publisher(f"zmq:{endpoint}")
    assert parse_stream_spec(f"zmq:{endpoint},lan=true").lan  # the explicit opt-in parses


@pytest.mark.parametrize("endpoint", ["tcp://127.0.0.1:*", "tcp://localhost:*",
                                      f"ipc:///tmp/invehicle-host-local-{os.getpid()}.sock"])
def test_stream_publishers_bind_on_loopback_and_ipc(endpoint):
    pytest.importorskip("zmq")
    FramePublisher(f"zmq:{endpoint}").close()
    assert parse_stream_spec(f"zmq:{endpoint}").is_host_local()
