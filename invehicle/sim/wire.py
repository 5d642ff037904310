"""An in-process CAN bus for the lock-step evaluator: two ends of one wire, no sockets.

The lock-step loop (:mod:`invehicle.sim.lockstep`) runs the plant and the runtime's decision
path in one process, each talking to python-can's :class:`can.BusABC` interface as it does on a
real bus: the plant and the commander call ``send``, the plant drains with ``recv``. A frame
sent on one end is queued on the other with a receive timestamp of its send time plus a fixed
``delay_s`` (what the kernel stamps on socketcan or udp_multicast), so the kit's 100 ms timeout
and the reader's freshness checks see the same timing every run, never the wall clock.

Neither end receives its own frames (like socketcan without loopback). ``tap`` sees every frame
on the wire in send order, as received, which is what a logger on the car's bus records (the
recorded drive's ``can.log``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import can

__all__ = ["BUS_DELAY_S", "Wire", "WireEnd"]

BUS_DELAY_S = 0.0005  # send to receive timestamp: the 0.4-0.8 ms the recorder measured on the bus


class WireEnd(can.BusABC):
    """One participant's side of a :class:`Wire`."""

    def __init__(self, wire: Wire, name: str) -> None:
        super().__init__(channel=name)
        self.wire, self.name = wire, name
        self.channel_info = f"lock-step wire ({name})"
        self.inbox: deque[can.Message] = deque()
        self.peer: WireEnd | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:  # noqa: ARG002
        if self.peer is None:
            raise can.CanOperationError(f"{self.channel_info}: not connected")
        self.wire.deliver(msg, self.peer)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:  # noqa: ARG002
        return (self.inbox.popleft() if self.inbox else None), False

    def pending(self) -> list[can.Message]:
        """Take every frame waiting here, oldest first (the runtime's reader is fed this way,
        as a Notifier thread would feed it)."""
        out = list(self.inbox)
        self.inbox.clear()
        return out


class Wire:
    """Two connected :class:`WireEnd`s; see the module docstring."""

    def __init__(self, delay_s: float = BUS_DELAY_S, channel: str = "can0",
                 tap: Callable[[can.Message], None] | None = None) -> None:
        self.delay_s, self.channel, self.tap = delay_s, channel, tap
        self.plant = WireEnd(self, "plant")
        self.runtime = WireEnd(self, "runtime")
        self.plant.peer, self.runtime.peer = self.runtime, self.plant
        self.frames = 0

    def deliver(self, msg: can.Message, to: WireEnd) -> None:
        received = can.Message(timestamp=msg.timestamp + self.delay_s,
                               arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id, data=bytes(msg.data),
                               dlc=msg.dlc, channel=self.channel, is_rx=True)
        to.inbox.append(received)
        self.frames += 1
        if self.tap is not None:
            self.tap(received)

    def shutdown(self) -> None:
        self.plant.shutdown()
        self.runtime.shutdown()
