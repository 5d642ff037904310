"""Bus specs: parsing, opening real python-can buses, one-line errors, the udp receive buffer."""

from __future__ import annotations

import gc
import logging
import socket

import can
import pytest

from invehicle.bus.spec import (
    DEFAULT_BUS,
    UDP_DEFAULT_RCVBUF,
    BusSpec,
    open_bus,
    parse_bus_spec,
    receive_buffer_size,
    set_receive_buffer,
)
from invehicle.errors import BusError, ConfigError


@pytest.mark.parametrize("text, interface, channel, options", [
    ("socketcan:vcan0", "socketcan", "vcan0", {}),
    ("udp_multicast:239.74.163.2", "udp_multicast", "239.74.163.2", {}),
    ("udp_multicast:239.74.163.2,port=45000,rcvbuf=1048576", "udp_multicast",
     "239.74.163.2", {"port": 45000, "rcvbuf": 1048576}),
    ("udp_multicast:ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", "udp_multicast",
     "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", {}),
    ("virtual:sim", "virtual", "sim", {}),
    ("virtual", "virtual", None, {}),
    ("pcan:PCAN_USBBUS1,bitrate=500000,fd=false", "pcan", "PCAN_USBBUS1",
     {"bitrate": 500000, "fd": False}),
    ("slcan:/dev/ttyACM0,tty_baudrate=115200,sleep_after_open=0.5", "slcan", "/dev/ttyACM0",
     {"tty_baudrate": 115200, "sleep_after_open": 0.5}),
])
def test_parse(text, interface, channel, options):
    spec = parse_bus_spec(text)
    assert (spec.interface, spec.channel, spec.options) == (interface, channel, options)
    assert parse_bus_spec(str(spec)) == spec  # str() round trips


def test_default_and_config_specs():
    assert parse_bus_spec(DEFAULT_BUS) == BusSpec("socketcan", "vcan0")
    assert parse_bus_spec(None) == parse_bus_spec("") == parse_bus_spec("config") == \
        BusSpec(None, None)
    assert parse_bus_spec("config:bench").context == "bench"


@pytest.mark.parametrize("text, problem", [
    ("nocan:0", "unknown python-can interface 'nocan'"),
    ("virtual:x,bitrate", "option 'bitrate' is not key=value"),
    ("virtual:x,=3", "is not key=value"),
    ("udp_multicast:239.1.1.1,rcvbuf=big", "rcvbuf must be a byte count"),
    ("udp_multicast:239.1.1.1,rcvbuf=-5", "rcvbuf must be a byte count"),
])
def test_bad_specs_are_one_line_config_errors(text, problem):
    with pytest.raises(ConfigError) as err:
        parse_bus_spec(text)
    assert problem in str(err.value) and "\n" not in str(err.value)


def test_python_can_config_conventions_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from_env")
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc of the user's in the way
    bus = open_bus("config")
    try:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus)
        assert bus.channel_info == "Virtual bus channel from_env"
    finally:
        bus.shutdown()


def test_python_can_config_file_section(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = a\n"
                                     "[bench]\ninterface = virtual\nchannel = b\n")
    for spec, channel in (("config", "a"), ("config:bench", "b")):
        bus = open_bus(spec)
        try:
            assert bus.channel_info.endswith(f" {channel}")
        finally:
            bus.shutdown()


def test_virtual_bus_carries_frames():
    with open_bus("virtual:spec_test") as rx, open_bus("virtual:spec_test") as tx:
        tx.send(can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False))
        msg = rx.recv(1.0)
    assert msg is not None and msg.arbitration_id == 0x100 and bytes(msg.data) == b"\x01\x02"


def test_udp_multicast_between_two_buses_with_a_large_receive_buffer(mcast_group):
    rx = open_bus(mcast_group)
    tx = open_bus(mcast_group)
    try:
        # the kernel reports twice what was set (its bookkeeping); never less than asked
        assert receive_buffer_size(rx) >= UDP_DEFAULT_RCVBUF
        tx.send(can.Message(arbitration_id=0x107, data=bytes(8), is_extended_id=False))
        msg = rx.recv(2.0)
    finally:
        rx.shutdown()
        tx.shutdown()
    assert msg is not None and msg.arbitration_id == 0x107


def test_rcvbuf_option_and_zero_keeps_the_kernel_default(mcast_group):
    small = open_bus(f"{mcast_group},rcvbuf=262144")
    default = open_bus(f"{mcast_group},rcvbuf=0")
    try:
        assert receive_buffer_size(small) >= 262144
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plain:
            kernel_default = plain.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert receive_buffer_size(default) == kernel_default
    finally:
        small.shutdown()
        default.shutdown()


def test_rcvbuf_on_a_bus_without_a_socket_is_a_bus_error():
    with pytest.raises(BusError, match="rcvbuf: the VirtualBus interface has no socket"):
        open_bus("virtual:x,rcvbuf=1000")
    with open_bus("virtual:y") as bus, pytest.raises(BusError):
        set_receive_buffer(bus, 1000)


def test_missing_socketcan_is_one_line_telling_how_to_create_vcan0():
    try:
        bus = open_bus("socketcan:vcan_absent9")
    except BusError as err:
        message = str(err)
        assert "\n" not in message
        assert "ip link add dev vcan_absent9 type vcan" in message
    else:  # a kernel that has SocketCAN and, oddly, that interface
        bus.shutdown()
        pytest.skip("socketcan:vcan_absent9 exists here")


@pytest.mark.parametrize("spec", ["udp_multicast:not_an_address",
                                  "udp_multicast:10.0.0.1",  # not a multicast group
                                  "udp_multicast:239.1.1.1,port=99999"])
def test_a_bus_python_can_cannot_open_is_one_line_bus_error(spec, caplog):
    with pytest.raises(BusError) as err:
        open_bus(spec)
    assert str(err.value).startswith(f"{spec}: ")
    assert "\n" not in str(err.value)
    del err
    with caplog.at_level(logging.WARNING, logger="can.bus"):
        gc.collect()  # python-can's half-built bus warns from __del__; keep that here


def test_config_without_any_configuration_explains_what_to_set(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    if any(p.exists() for p in (tmp_path / "can.ini",)):
        pytest.skip("a can.ini is present")
    try:
        bus = open_bus("config")
    except BusError as err:
        assert "CAN_INTERFACE" in str(err)
    else:
        bus.shutdown()
        pytest.skip("a system-wide python-can configuration (/etc/can.conf) exists here")
