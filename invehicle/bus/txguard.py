"""The frames a transmitting path may put on the bus: an allow-list in front of ``send``.

Each sender of the project declares what it transmits: the runtime and ``sim controller`` the
profile's command message, the plant the vehicle's reports, ``replay`` whatever its log holds
except the command message (unless asked). A frame outside the list never reaches the bus: it
is refused with a ``can.CanOperationError`` (python-can's own "the send failed" error, which
every sender already treats as a failed send) and counted. So a bug or a hostile log cannot
make any of these paths command the steering, and a runtime that tried to send a foreign ID
would see a bus error and disengage.

Why a wrapper and not python-can's filters: those filter what a bus *receives*; python-can has
nothing for what it sends (written by hand, for that reason).
"""

from __future__ import annotations

import threading
from collections.abc import Iterable

import can

__all__ = ["TxGuard", "frame_key"]


def frame_key(msg: can.Message) -> tuple[int, bool]:
    return msg.arbitration_id, bool(msg.is_extended_id)


class TxGuard:
    """``send`` for ``bus``, refusing every frame whose ID is not in ``allowed``.

    ``allowed``: (arbitration ID, is_extended) pairs. ``who`` names the sender in the error.
    Everything but ``send`` is passed to the bus as it is, so the guard can stand where a bus
    is expected by a sender (the commander, the plant, the log player).
    """

    def __init__(self, bus: can.BusABC, allowed: Iterable[tuple[int, bool]], who: str) -> None:
        self.bus = bus
        self.allowed = frozenset(allowed)
        self.who = who
        self.refused = 0
        self._lock = threading.Lock()

    def may_send(self, msg: can.Message) -> bool:
        return frame_key(msg) in self.allowed

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.may_send(msg):
            with self._lock:
                self.refused += 1
            ident = f"0x{msg.arbitration_id:0{8 if msg.is_extended_id else 3}X}"
            raise can.CanOperationError(f"{self.who} may not transmit {ident} (allowed: "
                                        f"{', '.join(f'0x{i:X}' for i, _ in sorted(self.allowed))})")
        self.bus.send(msg, timeout=timeout)

    def __getattr__(self, name: str):
        return getattr(self.bus, name)
