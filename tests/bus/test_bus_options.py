"""Bus options python-can would silently ignore are refused, with the valid ones listed."""

from __future__ import annotations

import pytest

from invehicle.bus.spec import _interface_options, check_bus_options, open_bus, parse_bus_spec
from invehicle.errors import ConfigError


def test_valid_options_are_read_from_the_interface_class():
    socketcan = _interface_options("socketcan")
    assert {"fd", "receive_own_messages", "local_loopback"} <= set(socketcan)
    assert socketcan["fd"] is bool
    virtual = _interface_options("virtual")
    assert virtual["rx_queue_size"] is int and "bogus" not in virtual


def test_an_interface_whose_options_cannot_be_read_off_is_passed_as_given():
    """kvaser hands its keywords on (its options are documented, not declared)."""
    assert _interface_options("kvaser") is None
    check_bus_options(parse_bus_spec("kvaser:0,bitrate=500000,anything=1"))


@pytest.mark.parametrize("spec, words", [
    ("socketcan:vcan0,bogus_kw=1", "has no option 'bogus_kw' (it takes: "),
    ("virtual:x,fd=maybe", "has no option 'fd'"),
    ("virtual:x,receive_own_messages=maybe", "must be true or false"),
    ("socketcan:vcan0,fd=2", "must be true or false"),
    ("virtual:x,rx_queue_size=1.5", "must be an integer"),
])
def test_unknown_or_mistyped_options_are_refused(spec, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(")) as info:
        check_bus_options(parse_bus_spec(spec))
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigError):
        open_bus(spec)  # before python-can sees them


def test_good_options_and_ours_pass():
    for spec in ("virtual:x,receive_own_messages=true,rx_queue_size=10", "socketcan:vcan0,fd=1",
                 "socketcan:vcan0,fd=true,rcvbuf=1000", "config", "pcan:PCAN_USBBUS1,bitrate=500000"):
        check_bus_options(parse_bus_spec(spec))
    with open_bus("virtual:opts,receive_own_messages=true") as bus:
        assert bus is not None
