"""The simulated car as a bus participant (``invehicle sim run``), in real time.

Every 10 ms on the wall clock the plant reads what arrived on the bus, lets the kit judge each
SteerCmd (:mod:`invehicle.sim.kit`), moves the car one tick (the kit's actuator steers while
engaged, otherwise the simulated human), and sends SteerReport1 (100 Hz) and VehicleVelocity
(50 Hz) through the project's FrameEncoder, with Unix-epoch timestamps. Every fifth tick it
renders the camera frame and publishes it, with its capture time, on the camera stream; each
tick it publishes ground truth on the truth stream (for the reference controller only).

Interventions, as PilotNet counts them: while the kit is engaged, if the vehicle centre is more
than 1 m from the lane centre, or the kit times the commands out (no valid SteerCmd for
100 ms), the human takes over for 6 s (a torque spike above the 2 Nm override threshold, then
their own steering; OVERRIDE_ACTIVE=1) and one intervention is counted. Afterwards the kit
re-engages on the next valid command with ENABLE=1.

If the plant itself cannot run for more than 50 ms (an overloaded machine), it does not race
to catch up: like a HIL simulator overrun, simulated time stops for the car and for the kit's
clocks alike, so a controller is not blamed for the simulator's freeze; each such pause is
counted (``plant.stalls``, ``plant.stalled_s``) and left out of the scored time. A controller
that stalls while the plant runs on time does time out.

At the end (``duration_s`` reached, or :meth:`Plant.stop` from a SIGINT/SIGTERM handler) the
report (:mod:`invehicle.sim.report`) is returned and written as JSON, and the bus traffic the
plant saw and sent is in ``bus_log`` (candump -L: ``R`` received, ``T`` sent).
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from ..bus.codec import FrameEncoder
from ..bus.logio import log_writer
from ..bus.txguard import TxGuard
from ..camera.calib import CameraCalib
from ..camera.frame import Frame
from ..camera.stream import FramePublisher
from ..vehicle.profile import load_profile
from .busframes import steer_report, vehicle_velocity
from .kit import Kit
from .render import Renderer
from .report import OFF_CENTRE_M, TAKEOVER_S, RunLog
from .truth import TruthPublisher
from .world import SIM_DT, World

__all__ = ["PlantConfig", "Plant"]

log = logging.getLogger(__name__)

_STEER_CMD_ID = 0x210
# The rates the plant can stream at (every 5th, 10th or 20th 100 Hz tick); 20 FPS is what the
# models were trained on.
CAMERA_FPS = (20, 10, 5)
_STALL_S = 0.05  # the plant itself could not run for this long: simulated time pauses


@dataclass(frozen=True)
class PlantConfig:
    seed: int
    duration_s: float
    calib: CameraCalib
    bus_log: Path | None = None
    report: Path | None = None
    channel: str = "can0"
    scheduling: str = "normal"  # what the OS granted (see invehicle/realtime.py)
    # Below 20 FPS only where the CPU cannot render and infer at the camera's own rate (the
    # emulated vcan guest): the frames are the same, taken less often.
    camera_fps: int = 20

    def __post_init__(self) -> None:
        if self.camera_fps not in CAMERA_FPS:
            raise ValueError(f"camera_fps must be one of {CAMERA_FPS}, not {self.camera_fps}")

    @property
    def frame_every(self) -> int:
        """Ticks (100 Hz) between two camera frames."""
        return round(1.0 / (self.camera_fps * SIM_DT))


class Plant:
    """One real-time run of the world on ``bus``; camera and truth publishers are optional.

    ``clock`` stamps the frames the plant sends (Unix-epoch s). :meth:`run` paces the ticks on
    the wall clock; the lock-step evaluator (:mod:`invehicle.sim.lockstep`) instead calls
    :meth:`tick` itself with simulated times and hands in a simulated clock, so both loops
    share one implementation of the kit, the takeover rule and the report.
    """

    def __init__(self, cfg: PlantConfig, bus: can.BusABC, camera: FramePublisher | None = None,
                 truth: TruthPublisher | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.cfg, self.bus, self.camera, self.truth = cfg, bus, camera, truth
        self.clock = clock
        self.world = World(cfg.seed, cfg.duration_s)
        profile = load_profile("dbw")
        # the car's own reports, nothing else (a steering command from the plant is a bug)
        self.bus = TxGuard(bus, [profile.frame_key("SteerReport1"),
                                 profile.frame_key("VehicleVelocity")], "invehicle sim run")
        self.encoder = FrameEncoder(profile.codec(), channel=cfg.channel)
        self.kit = Kit(profile.codec())
        self.renderer = Renderer(self.world.scene, cfg.calib) if camera is not None else None
        self.override_torque = profile.override_torque or 2.0
        self._stop = False
        self.stalled_s = 0.0
        self.max_lag_s = 0.0
        self._takeover_requested = False
        self.counts = {"frames_published": 0, "late_ticks": 0, "stalls": 0, "send_errors": 0,
                       "rx_frames": 0, "rx_echo": 0, "rx_other_ids": 0}
        # udp_multicast loops our own frames back on this host: recognise them by content
        self._sent: deque[tuple[int, bytes]] = deque(maxlen=64)
        self._writer = log_writer(cfg.bus_log) if cfg.bus_log else None

    def stop(self) -> None:
        """Ask the loop to finish after the current tick (safe from a signal handler)."""
        self._stop = True

    def request_takeover(self) -> None:
        """The human grabs the wheel at the next tick, as in an off-centre intervention (torque
        spike above the override threshold, OVERRIDE_ACTIVE for 6 s), counted with reason
        "driver" if the kit was engaged. For fault tests (``sim run``: SIGUSR1); safe from a
        signal handler."""
        self._takeover_requested = True

    def run(self) -> dict:
        start = time.time()
        runlog = RunLog(started=start)
        next_tick, k = start, 0
        try:
            while not self._stop and k * SIM_DT < self.cfg.duration_s:
                now = time.time()
                if now < next_tick:
                    time.sleep(next_tick - now)
                    now = time.time()
                lag = now - next_tick
                self.max_lag_s = max(self.max_lag_s, lag)
                if lag > _STALL_S:
                    self._pause(lag, runlog)
                    next_tick = now
                elif lag > SIM_DT:
                    self.counts["late_ticks"] += 1
                self.tick(k, now, runlog)
                k += 1
                next_tick += SIM_DT
        finally:
            # What arrived after the last tick is judged too: a plant that is stopped while
            # frames wait in its socket (a starved one reads in bursts) would otherwise
            # never count commands that were on the bus, and its report would say the kit
            # received fewer than were sent.
            self._drain()
            if self._writer is not None:
                self._writer.stop()
        report = self.report(runlog, time.time())
        if self.cfg.report is not None:
            Path(self.cfg.report).write_text(json.dumps(report, indent=2) + "\n")
        return report

    def _pause(self, span: float, runlog: RunLog) -> None:
        """The plant itself could not run for ``span`` s (an overloaded machine): like a HIL
        simulator overrun, simulated time stops for the car and for the kit's clocks alike
        (a controller is not blamed for the simulator's freeze), and the pause is counted
        and left out of the scored time."""
        self.counts["stalls"] += 1
        self.stalled_s += span
        self.kit.pause(span)
        runlog.pause(span)
        log.info("plant stalled for %.0f ms: simulated time paused", span * 1e3)

    # --- one tick ---------------------------------------------------------------------------
    def tick(self, k: int, now: float, runlog: RunLog) -> None:
        """Tick ``k`` at ``now``: judge the commands that arrived, apply the takeover rule,
        move the car, score, and send the reports (and the frame, every fifth tick)."""
        self._drain()
        kit, world = self.kit, self.world
        kit.update(now)
        for event in kit.take_events():
            self._take_over(event.t, event.kind, runlog)
        if self._takeover_requested:
            self._takeover_requested = False
            if kit.engaged:
                self._take_over(now, "driver", runlog)
        truth = world.truth()
        if kit.engaged and abs(truth.offset) > OFF_CENTRE_M:
            self._take_over(now, "off_centre", runlog)
        world.step(kit.actuator_command())
        truth = world.truth()
        runlog.tick(now, truth.offset, kit.engaged)
        col = world.vehicle.column
        status = kit.status(col.limiting_rate, col.limiting_value)
        self._send("SteerReport1", steer_report(truth.wheel_deg, truth.torque, status))
        if k % 2 == 0:
            self._send("VehicleVelocity", vehicle_velocity(truth.speed))
        if self.truth is not None:
            self.truth.publish(self._truth_record(now, truth))
        every = self.cfg.frame_every
        if k % every == 0 and self.camera is not None and self.renderer is not None:
            state = world.frame_state(k // every)
            image = self.renderer.render(state)
            self.camera.publish(Frame(int(now * 1e9), image, k // every, "sim"))
            self.counts["frames_published"] += 1

    def _drain(self) -> None:
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                log.warning("bus receive failed: %s", exc)
                return
            if msg is None:
                return
            if (msg.arbitration_id, bytes(msg.data or b"")) in self._sent:
                self.counts["rx_echo"] += 1
                continue
            self.counts["rx_frames"] += 1
            self._log(msg, rx=True)
            if msg.arbitration_id == _STEER_CMD_ID and not msg.is_extended_id:
                self.kit.receive(msg)
            else:
                self.counts["rx_other_ids"] += 1

    def _take_over(self, t: float, reason: str, runlog: RunLog) -> None:
        truth = self.world.truth()
        runlog.intervene(t, reason, truth.offset)
        log.info("intervention (%s) at offset %+.2f m", reason, truth.offset)
        self.kit.override(t, TAKEOVER_S)
        # the grab is well above the kit's override threshold, as a real takeover is
        self.world.take_over(direction=-truth.offset, torque_nm=self.override_torque + 1.2)

    def _send(self, name: str, signals: dict) -> None:
        msg = self.encoder.frame(name, signals, self.clock())
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.counts["send_errors"] += 1
            if self.counts["send_errors"] <= 3:
                log.warning("bus send failed: %s", exc)
            return
        self._sent.append((msg.arbitration_id, bytes(msg.data)))
        self._log(msg, rx=False)

    def _log(self, msg: can.Message, rx: bool) -> None:
        if self._writer is None:
            return
        copy = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, data=msg.data,
                           is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                           channel=self.cfg.channel, is_rx=rx, dlc=msg.dlc)
        self._writer.on_message_received(copy)

    def _truth_record(self, now: float, truth) -> dict:
        return {"t": now, "x": truth.x, "y": truth.y, "yaw": truth.yaw, "speed": truth.speed,
                "s": truth.s, "offset": truth.offset, "wheel_deg": truth.wheel_deg,
                "engaged": self.kit.engaged, "seed": self.cfg.seed,
                "duration_s": self.cfg.duration_s, "road": self.world.scene.road.digest()}

    def report(self, runlog: RunLog, now: float) -> dict:
        """The run's report at ``now``: the scorecard, the kit's and plant's counters."""
        out = runlog.summary(now)
        out.update({
            "seed": self.cfg.seed, "distance_m": round(self.world.vehicle.distance, 2),
            "time_s": out["duration_s"],
            "kit": {k: int(v) for k, v in sorted(self.kit.counts.items())},
            "max_command_gap_s": round(self.kit.max_gap_s, 4),
            "bad_crc": int(self.kit.counts.get("bad_crc", 0)),
            "bad_rc": int(self.kit.counts.get("bad_rc", 0)),
            "timeouts": int(self.kit.counts.get("timeouts", 0)),
            "plant": {**self.counts, "stalled_s": round(self.stalled_s, 3),
                      "max_tick_lag_ms": round(self.max_lag_s * 1e3, 1)},
            "bus_log": None if self.cfg.bus_log is None else str(self.cfg.bus_log),
            "camera": f"{self.cfg.calib.width}x{self.cfg.calib.height}",
            "camera_fps": self.cfg.camera_fps,
            "scheduling": self.cfg.scheduling,
            "road": self.world.scene.params(),
        })
        return out
