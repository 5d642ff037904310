"""Reference controllers that steer the plant over the bus (``invehicle sim controller``).

They prove the loop, not a model: the ``reference`` controller reads the plant's ground-truth
pose (truth stream), rebuilds the road from the same seed (and checks the plant's road digest
against its own), and sends SteerCmd angle commands from pure pursuit on the lane centre at
50 Hz, ENABLE=1, through the project's FrameEncoder (rolling counter and CRC). ``zigzag``
adds a large sinusoid to the same command, so the car weaves out of its lane: the plant must
count interventions. Nothing is sent before the first truth record (it cannot steer blind);
the controller ends after ``duration_s``, on :meth:`Controller.stop`, or once the truth stream
has been silent for ``idle_exit_s`` after it started (the plant has finished).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import can

from ..bus.codec import FrameEncoder
from ..bus.txguard import TxGuard
from ..errors import ConfigError
from ..vehicle.profile import load_profile
from .driver import pursuit_deg
from .kit import COMMAND_TIMEOUT_S
from .road import Road
from .scene import build_road
from .truth import TruthSubscriber
from .vehicle import VehicleParams
from .world import road_length_for

__all__ = ["ControllerConfig", "Controller", "MODES"]

log = logging.getLogger(__name__)

MODES = ("reference", "zigzag")


@dataclass(frozen=True)
class ControllerConfig:
    seed: int
    mode: str = "reference"
    rate_hz: float = 50.0
    duration_s: float = 3600.0
    lookahead_s: float = 0.9
    min_lookahead_m: float = 6.0
    zigzag_deg: float = 80.0
    zigzag_period_s: float = 4.0
    idle_exit_s: float = 2.0


class Controller:
    def __init__(self, cfg: ControllerConfig, bus: can.BusABC, truth: TruthSubscriber) -> None:
        if cfg.mode not in MODES:
            raise ConfigError(f"controller mode must be one of {MODES}, got {cfg.mode!r}")
        if not 1.0 <= cfg.rate_hz <= 200.0:
            raise ConfigError(f"controller rate must be 1..200 Hz, got {cfg.rate_hz}")
        self.cfg, self.bus, self.truth = cfg, bus, truth
        profile = load_profile("dbw")
        if profile.command is None:
            raise ConfigError("vehicle profile dbw has no [command]")
        self.command = profile.command
        self.bus = TxGuard(bus, profile.command_keys(), "invehicle sim controller")
        self.encoder = FrameEncoder(profile.codec(), channel="can0")
        self.vehicle = VehicleParams()
        self.road: Road | None = None
        self.lane = 0.0
        self._stop = False
        # late_sends: gaps between two sends longer than the kit's timeout. The controller sends
        # on its own clock whatever it hears, so such a gap means this process could not run
        # (a starved machine): a timeout it causes is the machine's, not the steering's.
        self.counts = {"sent": 0, "send_errors": 0, "truth_records": 0, "late_sends": 0}
        self.max_send_gap_s = 0.0
        self._last_send = 0.0

    def stop(self) -> None:
        self._stop = True

    def run(self) -> dict:
        period = 1.0 / self.cfg.rate_hz
        start = time.time()
        next_tick = start
        record, last_seen = None, time.monotonic()
        while not self._stop and time.time() - start < self.cfg.duration_s:
            fresh = self.truth.read(timeout=max(0.0, next_tick - time.time()))
            if fresh is not None:
                record, last_seen = fresh, time.monotonic()
                self.counts["truth_records"] += 1
                if self.road is None:
                    self.prepare(fresh)
            elif record is not None and time.monotonic() - last_seen > self.cfg.idle_exit_s:
                log.info("truth stream silent for %.1f s: the plant has finished",
                         self.cfg.idle_exit_s)
                break
            now = time.time()
            if now < next_tick:
                continue
            if record is not None:
                self._send(self.angle(record, now - start))
            next_tick = max(next_tick + period, now - period)
        return {"mode": self.cfg.mode, "seed": self.cfg.seed, **self.counts,
                "max_send_gap_s": round(self.max_send_gap_s, 4)}

    def prepare(self, record: dict) -> None:
        """Rebuild the plant's road from the first truth record (checks seed and digest)."""
        if int(record.get("seed", -1)) != self.cfg.seed:
            raise ConfigError(f"the plant runs seed {record.get('seed')}, the controller was "
                              f"given --seed {self.cfg.seed}")
        road = build_road(self.cfg.seed, road_length_for(float(record["duration_s"])))
        if road.digest() != record.get("road"):
            raise ConfigError(f"road mismatch: plant {record.get('road')}, rebuilt "
                              f"{road.digest()} (different invehicle versions?)")
        self.road, self.lane = road, road.layout.ego_offset

    def angle(self, record: dict, t: float) -> float:
        """Steering-wheel angle command (deg, + left) for one truth record."""
        if self.road is None:
            return 0.0
        speed = float(record["speed"])
        ld = max(self.cfg.min_lookahead_m, self.cfg.lookahead_s * speed)
        angle = pursuit_deg(self.road, float(record["x"]), float(record["y"]),
                            float(record["yaw"]), float(record["s"]), self.lane, ld,
                            self.vehicle.wheelbase_m, self.vehicle.steer_ratio)
        if self.cfg.mode == "zigzag":
            angle += self.cfg.zigzag_deg * math.sin(2.0 * math.pi * t / self.cfg.zigzag_period_s)
        return angle

    def _send(self, angle: float) -> None:
        signals = dict(self.command.fixed)
        signals[self.command.value_signal] = round(min(max(angle, -3276.0), 3276.0), 1)
        signals[self.command.enable_signal] = 1
        now = time.time()
        msg = self.encoder.frame(self.command.message, signals, now)
        if self._last_send:
            gap = now - self._last_send
            self.max_send_gap_s = max(self.max_send_gap_s, gap)
            if gap > COMMAND_TIMEOUT_S:
                self.counts["late_sends"] += 1
        self._last_send = now
        try:
            self.bus.send(msg)
            self.counts["sent"] += 1
        except can.CanError as exc:
            self.counts["send_errors"] += 1
            if self.counts["send_errors"] <= 3:
                log.warning("bus send failed: %s", exc)
