"""The drive-by-wire kit's acceptance of SteerCmd (0x210), as the real kit does it.

A command is applied only if it has the DBC's length, its CRC-8 (J1850 over the big-endian ID
and bytes 0..6) matches, its 4-bit rolling counter differs from the previous accepted one
(after a timeout any value is accepted again), and it is an angle command. A rejected command
is ignored and flagged in SteerReport1 (BAD_CRC / BAD_RC) until the next good one. No valid
command for 100 ms is a timeout: the TIMEOUT flag is set and the kit disengages, handing the
car back to the human; a gap longer than the timeout *between* two commands is one too, even
if the plant only notices it afterwards (times are the frames' receive timestamps).

States: ``idle`` (READY, not following), ``engaged`` (ENABLED: the actuator follows the last
valid command), ``override`` (the human has taken over; OVERRIDE_ACTIVE until it ends). A
valid command with ENABLE=1 engages an idle kit; ENABLE=0 disengages it (not a fault).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import can

from ..bus.codec import MessageCodec, checksum_of
from ..bus.counter import CounterVerdict, RollingCounter
from .busframes import KitStatus
from .world import KitCommand

__all__ = ["Kit", "KitEvent", "DEFAULT_RATE_DPS", "DEFAULT_ACCEL_DPS2"]

DEFAULT_RATE_DPS = 500.0  # RATE_LIMIT = 0
DEFAULT_ACCEL_DPS2 = 4000.0  # ACCEL_LIMIT = 0
_UNLIMITED_RATE_DPS = 2000.0  # RATE_LIMIT = 255: the motor's own limit
_UNLIMITED_ACCEL_DPS2 = 20000.0


@dataclass(frozen=True)
class KitEvent:
    """Something the supervisor must know: a timeout while engaged (time, kind)."""

    t: float
    kind: str


COMMAND_TIMEOUT_S = 0.1  # no valid SteerCmd for this long: the kit times out and disengages


class Kit:
    """SteerCmd acceptance and the kit's engage state; times are Unix-epoch seconds."""

    def __init__(self, codec: MessageCodec, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self.codec = codec
        self.spec = codec.spec("SteerCmd")
        self.timeout_s = timeout_s
        self.counter = RollingCounter(self.spec.counter_bits, "changed", timeout_s)
        self.counts: Counter = Counter()
        self.state = "idle"
        self.override_until = 0.0
        self.command: KitCommand | None = None
        self.enable_requested = False
        self.last_valid_t: float | None = None
        self.bad_crc = self.bad_rc = False
        self.timed_out = False
        self.events: list[KitEvent] = []
        self.max_gap_s = 0.0  # longest time between two valid commands (diagnostics)

    # --- commands ---------------------------------------------------------------------------
    def receive(self, msg: can.Message) -> bool:
        """Check one SteerCmd frame; True if it was accepted (and applied)."""
        t = msg.timestamp
        data = bytes(msg.data or b"")
        if msg.is_error_frame or msg.is_remote_frame or len(data) != self.spec.length:
            return self._reject("bad_dlc")
        if data[self.spec.checksum_byte] != checksum_of(self.spec, data):
            self.bad_crc = True
            return self._reject("bad_crc")
        try:
            signals = self.spec.message.decode(data, decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types; a bad frame is counted, never raised
            return self._reject("decode_error")
        verdict = self.counter.check(int(signals["RC"]), t)
        if verdict is CounterVerdict.REPEATED:
            self.bad_rc = True
            return self._reject("bad_rc")
        if int(signals["CMD_TYPE"]) != 2:  # this kit model follows angle commands only
            return self._reject("unsupported_cmd_type")
        self._accept(t, signals)
        return True

    def _reject(self, reason: str) -> bool:
        self.counts[reason] += 1
        return False

    def _accept(self, t: float, signals: dict) -> None:
        if (self.last_valid_t is not None and not self.timed_out
                and t - self.last_valid_t > self.timeout_s):
            self._timeout(self.last_valid_t + self.timeout_s)  # a gap seen only afterwards
        self.counts["valid"] += 1
        if self.last_valid_t is not None:
            self.max_gap_s = max(self.max_gap_s, t - self.last_valid_t)
        self.last_valid_t = t
        self.bad_crc = self.bad_rc = False
        self.timed_out = False
        self.command = KitCommand(float(signals["CMD_ANGLE"]), _rate(signals["RATE_LIMIT"]),
                                  _accel(signals["ACCEL_LIMIT"]))
        self.enable_requested = bool(signals["ENABLE"])
        if not self.enable_requested and self.state == "engaged":
            self.state = "idle"
            self.counts["disengaged_by_command"] += 1
        elif self.enable_requested and self.state == "idle":
            self.state = "engaged"
            self.counts["engagements"] += 1

    # --- time -------------------------------------------------------------------------------
    def update(self, now: float) -> None:
        """Advance the kit's clock to ``now`` (timeouts, the end of an override)."""
        if self.last_valid_t is not None and not self.timed_out \
                and now - self.last_valid_t > self.timeout_s:
            self._timeout(self.last_valid_t + self.timeout_s)
        if self.state == "override" and now >= self.override_until:
            self.state = "idle"

    def _timeout(self, t: float) -> None:
        self.timed_out = True
        self.counts["timeouts"] += 1
        if self.state == "engaged":
            self.state = "idle"
            self.events.append(KitEvent(t, "timeout"))
        self.counter.reset()

    def pause(self, span_s: float) -> None:
        """Simulated time stood still for ``span_s`` (the simulator stalled): the kit's clocks
        (command freshness, the end of an override) move on by the same span."""
        if self.last_valid_t is not None:
            self.last_valid_t += span_s
        if self.state == "override":
            self.override_until += span_s

    def override(self, now: float, duration_s: float) -> None:
        """The human takes the wheel until ``now + duration_s``."""
        self.state = "override"
        self.override_until = now + duration_s

    def take_events(self) -> list[KitEvent]:
        events, self.events = self.events, []
        return events

    # --- what the car does and reports --------------------------------------------------------
    @property
    def engaged(self) -> bool:
        return self.state == "engaged"

    def actuator_command(self) -> KitCommand | None:
        """What the actuator follows this tick (None: the human steers)."""
        return self.command if self.engaged else None

    def status(self, limiting_rate: bool = False, limiting_value: bool = False) -> KitStatus:
        return KitStatus(
            enabled=self.engaged, override=self.state == "override", timeout=self.timed_out,
            bad_crc=self.bad_crc, bad_rc=self.bad_rc,
            command_deg=self.command.angle_deg if self.engaged and self.command else None,
            limiting_rate=limiting_rate and self.engaged,
            limiting_value=limiting_value and self.engaged,
        )


def _rate(value: float) -> float:
    """RATE_LIMIT (deg/s, 4 per bit): 0 = the kit's default, 1020 (raw 255) = no limit."""
    if value <= 0:
        return DEFAULT_RATE_DPS
    return _UNLIMITED_RATE_DPS if value >= 1020 else float(value)


def _accel(value: float) -> float:
    """ACCEL_LIMIT (deg/s^2, 100 per bit): 0 = default, 25500 (raw 255) = no limit."""
    if value <= 0:
        return DEFAULT_ACCEL_DPS2
    return _UNLIMITED_ACCEL_DPS2 if value >= 25500 else float(value)
