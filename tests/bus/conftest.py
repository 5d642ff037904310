"""Fixtures for the bus-layer tests: profiles, the real Toyota logs, multicast groups.

Real-log tests run on two logs: the 4-second excerpt vendored in tests/fixtures/rav4 (always
there) and the full minute in ../shared/data (skipped with a reason when absent).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from invehicle.bus.spec import private_udp_spec
from invehicle.vehicle.profile import VehicleProfile, load_profile

from .helpers import EXCERPT, FULL, REPORT


def pytest_terminal_summary(terminalreporter) -> None:
    if REPORT:
        terminalreporter.section("bus measurements")
        for line in REPORT:
            terminalreporter.write_line(line)


@pytest.fixture(scope="session")
def dbw() -> VehicleProfile:
    return load_profile("dbw")


@pytest.fixture(scope="session")
def rav4() -> VehicleProfile:
    return load_profile("toyota_rav4")


@pytest.fixture(scope="session", params=["excerpt", "full"])
def real_log(request) -> Path:
    """The vendored 4 s excerpt, then the full minute (skipped without ../shared/data)."""
    if request.param == "excerpt":
        return EXCERPT
    if not FULL.is_file():
        pytest.skip(f"real data {FULL} is absent (it lives in ../shared/data beside the checkout)")
    return FULL


@pytest.fixture()
def mcast_group() -> str:
    """A udp_multicast spec unique to this test: its own group and port, no cross-talk."""
    return private_udp_spec()
