"""Fixtures of the commander's tests."""

from __future__ import annotations

import uuid

import can
import pytest


@pytest.fixture
def buses():
    """A sending and a receiving end of one private python-can virtual channel."""
    channel = f"cmd-{uuid.uuid4().hex[:8]}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()
