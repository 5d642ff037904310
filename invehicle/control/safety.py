"""The safety layer: engage state machine, input watchdogs and the command it allows.

Deny by default: the command is enable=0 unless the state is ENGAGED, and ENGAGED is reached
only from READY (every check passing for ``recover_hold_s``) on an engage request, or at once
with ``auto_engage`` (simulation and demo). One call per command period computes everything::

    DISENGAGED --all checks pass for recover_hold_s--> READY --engage--> ENGAGED
    READY/ENGAGED --any check fails--> FAULT --all checks pass--> DISENGAGED
    READY/ENGAGED --driver override only, or a disengage request--> DISENGAGED

A driver override (torque above the profile's threshold, or the kit's override flag) is the
driver taking the wheel, not a fault, so it disengages rather than faults; it still needs the
hold time and a new engage before steering resumes. A disengage request also disarms
``auto_engage`` until the next engage request.

Pure logic: time is passed in (CAN clock, Unix-epoch s), nothing sleeps or reads a clock, so
every reason and every limit is testable at exact instants. Every age goes through
:func:`~invehicle.timecheck.age_s`: a time that is missing, not finite or from the future is
infinitely old, so a watchdog can only fail closed.

The commander reports its own failures (an exception while encoding or sending) through
:meth:`Safety.fault`: a FAULT at once, held like a bus error, so a tick that cannot build its
frame can never leave steering engaged. Thread-safe where it must be:
``request_engage``/``request_disengage`` may come from any thread; ``step`` runs on the
commander's.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from ..timecheck import age_s
from ..vehicle.state import VehicleState
from .limits import SafetyConfig

__all__ = ["EngageState", "Check", "OVERRIDES", "SafetyInputs", "SteerCommand", "Transition",
           "Safety"]

log = logging.getLogger(__name__)


class EngageState(StrEnum):
    DISENGAGED = "disengaged"
    READY = "ready"
    ENGAGED = "engaged"
    FAULT = "fault"


class Check(StrEnum):
    """Why steering is not allowed; the values appear in logs, frames.csv and transitions."""

    STATE_STALE = "state_stale"  # vehicle state missing, older than the timeout, or not finite
    CAMERA_TIMEOUT = "camera_timeout"  # no camera frame for camera_timeout_s
    PREDICTION_TIMEOUT = "prediction_timeout"  # no fresh model prediction
    MODEL_OUTPUT_INVALID = "model_output_invalid"  # NaN or inf from the model
    MODEL_OUTPUT_RANGE = "model_output_range"  # beyond model_output_max_deg
    DRIVER_TORQUE = "driver_torque"  # driver torque above the profile's threshold
    DRIVER_OVERRIDE = "driver_override"  # the kit's override flag
    KIT_FAULT = "kit_fault"  # the kit reports a fault
    E2E_FAILURES = "e2e_failures"  # too many consecutive CRC/counter failures
    BUS_ERROR = "bus_error"  # the bus failed (send error, reader error) recently
    COMMANDER_ERROR = "commander_error"  # the commander could not build or send a command


OVERRIDES = frozenset({Check.DRIVER_TORQUE, Check.DRIVER_OVERRIDE})


@dataclass(frozen=True)
class SafetyInputs:
    """What the safety layer looks at, as of one instant (CAN clock, s; angles rad).

    ``state``: the estimate at (about) now; ``driver_torque``: the latest raw measurement in
    the profile's unit (not the filtered one: a gated spike must still count as an override);
    ``frame_t``: capture time of the last camera frame; ``prediction_t``: capture time of the
    frame the last prediction was made for; ``e2e_failure_run``: the longest current run of
    consecutive E2E failures over the vehicle's messages; ``e2e_window_failures``: the most
    E2E failures of one message among its last ``e2e_window`` frames (so a pattern of four
    bad frames and one good one cannot hide under the consecutive limit); ``bus_error_t``:
    last bus error; ``reader_t``: when the bus reader posted its latest field (the board's
    clock at posting; kept for the run's record of how late a reader fact reached a tick, not
    looked at by any check).
    """

    state: VehicleState | None = None
    driver_torque: float | None = None
    override_flag: bool = False
    kit_fault: bool = False
    frame_t: float | None = None
    prediction_t: float | None = None
    prediction_angle: float | None = None
    e2e_failure_run: int = 0
    e2e_window_failures: int = 0
    bus_error_t: float | None = None
    reader_t: float | None = None


@dataclass(frozen=True)
class SteerCommand:
    """What to send now: ``enable`` and the steering-wheel angle (deg), with why."""

    t: float
    enable: bool
    angle_deg: float
    state: EngageState
    failed: tuple[str, ...]  # the checks failing now (empty when all pass)
    target_deg: float | None  # the model's request before limits (None if none)


@dataclass(frozen=True)
class Transition:
    t: float
    from_state: EngageState
    to_state: EngageState
    reason: str

    def as_dict(self) -> dict:
        return {"t": self.t, "from": self.from_state.value, "to": self.to_state.value,
                "reason": self.reason}


class Safety:
    """The engage state machine and command limiter; see the module docstring."""

    def __init__(self, config: SafetyConfig, override_torque: float | None) -> None:
        self.config = config
        self.limits = config.limits
        self.override_torque = override_torque
        self.state = EngageState.DISENGAGED
        self.transitions: list[Transition] = []
        self.listeners: list[Callable[[Transition], None]] = []
        self.denied = 0  # engage requests refused (not READY)
        self._lock = threading.Lock()
        self._request: str | None = None
        self._armed = config.auto_engage
        self._clear_since: float | None = None
        self._last: SteerCommand | None = None
        self._shut = False
        self._fault_t: float | None = None  # last commander fault (held like a bus error)
        self._fault_reason = ""

    # -- operator ----------------------------------------------------------------------------
    def request_engage(self) -> None:
        """Ask to engage at the next step; honoured only in READY (else refused and logged)."""
        with self._lock:
            self._request = "engage"

    def request_disengage(self) -> None:
        """Ask to disengage at the next step; also disarms auto-engage."""
        with self._lock:
            self._request = "disengage"

    def fault(self, now: float, reason: str) -> None:
        """The commander failed (``reason``): FAULT now, and every check fails for
        ``bus_error_hold_s`` after the last such report. Called on the commander's thread."""
        self._fault_t, self._fault_reason = now, reason
        if self.state is not EngageState.FAULT and not self._shut:
            self._clear_since = None
            self._go(now, EngageState.FAULT, f"{Check.COMMANDER_ERROR.value}: {reason}")

    # -- checks ------------------------------------------------------------------------------
    def check(self, now: float, inp: SafetyInputs) -> list[tuple[Check, str]]:
        """Every failing check with a short detail, in a fixed order."""
        cfg, out = self.config, []
        out += self._check_state(now, inp.state)
        if not age_s(now, inp.frame_t) <= cfg.camera_timeout_s:
            out.append((Check.CAMERA_TIMEOUT, _age("frame", now, inp.frame_t)))
        if not age_s(now, inp.prediction_t) <= cfg.prediction_timeout_s:
            out.append((Check.PREDICTION_TIMEOUT, _age("prediction", now, inp.prediction_t)))
        out += self._check_prediction(inp.prediction_angle)
        thr = self.override_torque
        if inp.driver_torque is not None and thr is not None and not abs(inp.driver_torque) <= thr:
            out.append((Check.DRIVER_TORQUE, f"torque {inp.driver_torque:.3g} > {thr:g}"))
        if inp.override_flag:
            out.append((Check.DRIVER_OVERRIDE, "kit reports override"))
        if inp.kit_fault:
            out.append((Check.KIT_FAULT, "kit reports a fault"))
        if inp.e2e_failure_run >= cfg.e2e_failure_limit:
            out.append((Check.E2E_FAILURES, f"{inp.e2e_failure_run} consecutive"))
        elif inp.e2e_window_failures >= cfg.e2e_window_failures:
            out.append((Check.E2E_FAILURES, f"{inp.e2e_window_failures} of the last "
                                            f"{cfg.e2e_window} frames"))
        if _held(now, inp.bus_error_t, cfg.bus_error_hold_s):
            out.append((Check.BUS_ERROR, _age("bus error", now, inp.bus_error_t)))
        if _held(now, self._fault_t, cfg.bus_error_hold_s):
            out.append((Check.COMMANDER_ERROR, self._fault_reason))
        return out

    def _check_state(self, now: float, state: VehicleState | None) -> list[tuple[Check, str]]:
        if state is None:
            return [(Check.STATE_STALE, "no vehicle state")]
        if not (math.isfinite(state.angle) and math.isfinite(state.speed)):
            return [(Check.STATE_STALE, "vehicle state not finite")]
        # a field's last sample time, on the CAN clock: state.t - its age at state.t
        ages = {f: age_s(now, state.t - a) for f, a in state.age.items()}
        if not state.age:
            ages = {"state": age_s(now, state.t)}
        stale = [f for f, a in ages.items() if not a <= self.config.state_timeout_s]
        if stale:
            worst = max(stale, key=lambda f: ages[f])
            detail = ("missing, not finite or from the future" if ages[worst] == math.inf
                      else f"{ages[worst] * 1e3:.0f} ms old")
            return [(Check.STATE_STALE, f"{worst} {detail}")]
        return []

    def _check_prediction(self, angle: float | None) -> list[tuple[Check, str]]:
        if angle is None:
            return []
        if not math.isfinite(angle):
            return [(Check.MODEL_OUTPUT_INVALID, f"prediction {angle!r}")]
        if abs(angle) > math.radians(self.limits.model_output_max_deg):  # in the input's unit
            return [(Check.MODEL_OUTPUT_RANGE, f"prediction {math.degrees(angle):.1f} deg")]
        return []

    def would_disengage(self, now: float, inp: SafetyInputs) -> bool:
        """Whether a step at ``now`` with ``inp`` would end the engagement (a check failing,
        or a disengage request waiting), without taking that step: the commander asks this
        between ticks when its last tick went out early, so that a fault still reaches the
        bus within one period of the command before it."""
        if self.state is not EngageState.ENGAGED or self._shut:
            return False
        with self._lock:
            if self._request == "disengage":
                return True
        return bool(self.check(now, inp))

    # -- the step ----------------------------------------------------------------------------
    def step(self, now: float, inp: SafetyInputs) -> SteerCommand:
        """Run the checks, advance the state machine and return the command to send now."""
        failed = [] if self._shut else self.check(now, inp)
        with self._lock:
            request, self._request = self._request, None
        if not self._shut:
            self._advance(now, failed, request)
        command = self._command(now, inp, tuple(c.value for c, _ in failed))
        self._last = command
        return command

    def _advance(self, now: float, failed: list[tuple[Check, str]], request: str | None) -> None:
        if failed:
            self._clear_since = None
        elif self._clear_since is None:
            self._clear_since = now
        if request == "engage":
            self._armed = self.config.auto_engage
        elif request == "disengage":
            self._armed = False
        state = self.state
        if state in (EngageState.READY, EngageState.ENGAGED):
            self._from_active(now, failed, request)
        elif state is EngageState.FAULT and not failed:
            self._go(now, EngageState.DISENGAGED, "faults cleared")
        elif (state is EngageState.DISENGAGED and self._clear_since is not None
              and now - self._clear_since >= self.config.recover_hold_s):
            self._go(now, EngageState.READY, "all inputs fresh and valid")
        if request == "engage" and self.state is not EngageState.ENGAGED:
            self.denied += 1
            log.warning("safety: engage refused in %s%s", self.state.value,
                        f" ({_reasons(failed)})" if failed else "")

    def _from_active(self, now: float, failed: list[tuple[Check, str]], request: str | None) -> None:
        if failed:
            overrides_only = all(check in OVERRIDES for check, _ in failed)
            target = EngageState.DISENGAGED if overrides_only else EngageState.FAULT
            self._go(now, target, _reasons(failed))
        elif request == "disengage":
            self._go(now, EngageState.DISENGAGED, "disengage requested")
        elif self.state is EngageState.READY and (request == "engage" or self._armed):
            self._go(now, EngageState.ENGAGED,
                     "engage requested" if request == "engage" else "auto-engage")

    def _go(self, now: float, to: EngageState, reason: str) -> None:
        transition = Transition(now, self.state, to, reason)
        self.state = to
        with self._lock:
            self.transitions.append(transition)
        level = logging.WARNING if to is EngageState.FAULT else logging.INFO
        log.log(level, "safety: %s -> %s at %.3f: %s", transition.from_state.value, to.value,
                now, reason)
        for listener in list(self.listeners):
            listener(transition)

    def _command(self, now: float, inp: SafetyInputs, failed: tuple[str, ...]) -> SteerCommand:
        target = None
        if inp.prediction_angle is not None and math.isfinite(inp.prediction_angle):
            target = math.degrees(inp.prediction_angle)
        measured = _measured_deg(inp.state, self.limits.max_angle_deg)
        if self.state is not EngageState.ENGAGED or target is None or inp.state is None:
            return SteerCommand(now, False, measured, self.state, failed, target)
        last = self._last
        period = self.config.command_period_s
        if last is not None and last.enable:
            previous, dt = last.angle_deg, min(now - last.t, period)
        else:  # just engaged: start from where the wheel is
            previous, dt = measured, period
        angle = self.limits.limit(target, previous, inp.state.speed, dt)
        return SteerCommand(now, True, angle, self.state, failed, target)

    def shutdown(self, now: float, inputs: SafetyInputs | None = None) -> SteerCommand:
        """Disengage for good (the runtime is stopping); returns the enable=0 command."""
        if self.state is not EngageState.DISENGAGED:
            self._go(now, EngageState.DISENGAGED, "shutdown")
        self._shut = True
        return self.step(now, inputs or SafetyInputs())

    def transitions_copy(self) -> list[Transition]:
        with self._lock:
            return list(self.transitions)


def _measured_deg(state: VehicleState | None, cap: float) -> float:
    """The wheel's angle (deg) to send with enable=0 (the kit ignores it; a smooth engage
    starts from it); 0 when unknown."""
    if state is None or not math.isfinite(state.angle):
        return 0.0
    return min(max(math.degrees(state.angle), -cap), cap)


def _held(now: float, t: float | None, hold: float) -> bool:
    """Whether an event at ``t`` still holds its fault at ``now``; one whose time is not
    finite, or lies ahead of ``now``, holds (fail closed)."""
    return t is not None and not now - t >= hold


def _age(what: str, now: float, t: float | None) -> str:
    if t is None:
        return f"no {what} yet"
    age = age_s(now, t)
    if age == math.inf:
        return f"{what} time {t!r} is not finite or from the future"
    return f"{what} {age * 1e3:.0f} ms old"


def _reasons(failed: list[tuple[Check, str]]) -> str:
    return "; ".join(f"{check.value}: {detail}" for check, detail in failed)
