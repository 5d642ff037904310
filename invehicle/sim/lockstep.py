"""The lock-step closed-loop evaluator (``invehicle sim drive``): the world, the kit and the
runtime's decision path in one process, tick by tick in simulated time, as fast as the CPU goes.

Why: the bus loop (``invehicle demo``: plant and runtime as processes over a real bus) is the
honest test, but it runs in real time, one seed a minute, and its score moves with the machine's
load. Choosing and training models (DAgger) needs many seeded runs that repeat to the bit. This
loop keeps every piece that decides the score and drops only the processes, sockets and the
wall clock:

* the plant is :class:`~invehicle.sim.plant.Plant` itself (``Plant.tick``): the kit's SteerCmd
  rules (CRC, rolling counter, 100 ms timeout, engage states), the takeover rule (1 m off
  centre, or a kit timeout, while engaged: the human takes over for 6 s) and the scorecard
  (:class:`~invehicle.sim.report.RunLog`);
* the bus is a :class:`~invehicle.sim.wire.Wire` (python-can's BusABC, no sockets): the frames
  are encoded by the plant's FrameEncoder and decoded, checked and turned into field updates by
  the runtime's own :class:`~invehicle.vehicle.live.VehicleReader`;
* the runtime is :class:`~invehicle.sim.stepped.SteppedRuntime`: the same estimator, aligner,
  predictor, safety state machine and limits (``calib/safety.toml``, auto-engage) and
  :class:`~invehicle.control.commander.Commander` as ``invehicle run``, without threads;
* the camera: each frame is rendered (:class:`~invehicle.sim.render.Renderer`) at the demo's
  320x240, JPEG-encoded at the calibrated quality and decoded, as the camera stream does.

Timing model (simulated time: Unix-epoch seconds from the seed's ``epoch_base``, ``T0``):

* plant tick ``k`` at ``T0 + k * 10 ms``: the kit judges the commands received so far, the car
  moves, SteerReport1 (every tick) and VehicleVelocity (every second tick) go out, and reach the
  reader :data:`~invehicle.sim.wire.BUS_DELAY_S` later;
* every fifth tick (20 FPS) a frame is captured at the tick time, aligned with the Kalman state
  of samples up to then, and stepped through the model;
* its prediction reaches the safety inputs ``model_latency_s`` after capture (default 0: the
  next command tick carries it, the runtime's typical case, since capture to prediction is
  shorter than a command period), and stays until the next one;
* the commander ticks at ``T0 + 5 ms + j * 20 ms`` (50 Hz, between two plant ticks): safety
  step, SteerCmd, which the kit judges at the next plant tick. Frames (50 ms) and commands
  (20 ms) are both on exact grids, so a frame waits 5 or 15 ms for its command.

Nothing reads the wall clock (it is only measured for the ``timing`` entry of the result),
torch runs single-threaded and the renderer is a pure function of the frame's state, so a
seed, a checkpoint and these options always give the same result.

Mixing in the expert (``beta``, for DAgger): time is cut into windows of ``beta_window_s``;
in each, with probability ``beta`` (drawn from the seed), the expert's command is posted instead
of the model's prediction, for every frame of the window. The model still sees every frame, so
its recurrent state follows the drive.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera.calib import CameraCalib, load_camera_calib
from ..camera.frame import Frame
from ..control.limits import load_safety_config
from ..control.safety import Safety
from ..errors import ConfigError, DataError
from ..vehicle.profile import load_profile
from .controller import MODES
from .expert import Expert, ExpertPredictor, MixedPredictor
from .generate import FRAME_EVERY, epoch_base
from .plant import Plant, PlantConfig
from .report import RunLog
from .stepped import SteppedRuntime
from .wire import Wire
from .world import SIM_DT, Truth

__all__ = ["COMMAND_PHASE_S", "MAX_LATENCY_S", "LockstepConfig", "Lockstep", "run_lockstep",
           "score_distance"]

COMMAND_PHASE_S = 0.005  # the commander's grid against the plant's (between two plant ticks)
MAX_LATENCY_S = 0.045  # under one frame period: the runtime's newest-wins mailbox is not modelled
_BLANK = np.zeros((1, 1, 3), np.uint8)  # the image a controller is handed when none is rendered


@dataclass(frozen=True)
class LockstepConfig:
    """One seed's run. Exactly one of ``checkpoint`` and ``controller`` (reference|zigzag)."""

    seed: int
    duration_s: float = 60.0
    checkpoint: str | None = None
    controller: str | None = None
    predictor: str = "streaming"
    size: tuple[int, int] = (320, 240)
    model_latency_s: float = 0.0
    beta: float = 0.0
    beta_window_s: float = 1.0
    safety: str | None = None  # calib/safety.toml by default
    record: str | None = None  # a new drive folder of what was driven
    run_folder: str | None = None  # the runtime's run folder (frames.csv, commands.csv, bus.log)
    command: str = ""  # the command line, for provenance

    def check(self) -> None:
        """Every option in range, or one line of ConfigError."""
        if (self.checkpoint is None) == (self.controller is None):
            raise ConfigError("give exactly one of --checkpoint PATH and --controller "
                              f"{'|'.join(MODES)}")
        if self.controller is not None and self.controller not in MODES:
            raise ConfigError(f"--controller {self.controller!r}: expected one of "
                              f"{', '.join(MODES)}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        if not 0 < self.duration_s <= 36000:
            raise ConfigError(f"--duration must be in (0, 36000] s, got {self.duration_s:g}")
        if not 0.0 <= self.model_latency_s <= MAX_LATENCY_S:
            raise ConfigError(f"--model-latency must be 0..{MAX_LATENCY_S * 1e3:g} ms, got "
                              f"{self.model_latency_s * 1e3:g}")
        if not 0.0 <= self.beta <= 1.0:
            raise ConfigError(f"--beta must be a probability 0..1, got {self.beta:g}")
        if self.beta > 0 and self.checkpoint is None:
            raise ConfigError("--beta mixes the expert into a model's driving: it needs "
                              "--checkpoint")
        if not self.beta_window_s > 0:
            raise ConfigError(f"--beta-window must be positive, got {self.beta_window_s:g}")

    @property
    def policy(self) -> str:
        return "model" if self.checkpoint is not None else "controller"


def score_distance(distance_m: float, interventions: int) -> dict:
    """Mean distance between interventions (km) and interventions per 10 km; None for a
    distance between interventions that were never made (no intervention)."""
    km = distance_m / 1000.0
    return {"km_per_intervention": round(km / interventions, 3) if interventions else None,
            "interventions_per_10km": round(10.0 * interventions / km, 3) if km > 0 else None}


class Lockstep:
    """One seed's lock-step run; see the module docstring. ``predictor``: a ready Predictor
    to use instead of opening ``cfg.checkpoint`` (tests)."""

    def __init__(self, cfg: LockstepConfig, predictor=None) -> None:
        cfg.check()
        self.cfg = cfg
        self.calib = _calib(cfg.size)
        self.base = float(epoch_base(cfg.seed))
        self.now = self.base
        profile = load_profile("dbw")
        safety_cfg = load_safety_config(cfg.safety, auto_engage=True)
        self.period = safety_cfg.command_period_s
        self.recorder = None
        self.wire = Wire(tap=self._tap)
        plant_cfg = PlantConfig(seed=cfg.seed, duration_s=cfg.duration_s, calib=self.calib,
                                scheduling="lock-step (simulated time)")
        self.plant = Plant(plant_cfg, self.wire.plant, clock=lambda: self.now)
        self.world = self.plant.world
        self.expert = Expert(self.world)
        if predictor is None:
            predictor = _predictor(cfg, self.world)
        self.controller = predictor if isinstance(predictor, ExpertPredictor) else None
        self.mixer = None
        if self.controller is None and cfg.beta > 0:
            predictor = self.mixer = MixedPredictor(predictor)
        folder = None
        if cfg.run_folder is not None:
            from ..runtime.runfolder import RunFolder

            folder = RunFolder(cfg.run_folder, channel=(profile.channels or ["can0"])[0])
        self.runtime = SteppedRuntime(profile, self.wire.runtime, predictor,
                                      Safety(safety_cfg, profile.override_torque),
                                      camera_offset_s=self.calib.camera_to_can_offset_s,
                                      folder=folder)
        if cfg.record is not None:
            from .recorder import DriveRecorder

            self.recorder = DriveRecorder(cfg.record, self.world, self.calib)
        self.renderer = None
        if self.controller is None or self.recorder is not None:
            from .render import Renderer

            self.renderer = Renderer(self.world.scene, self.calib)
        self._rng = np.random.default_rng([cfg.seed, 41])
        self._window, self._window_expert = -1, False
        self._pending: deque[_Capture] = deque()
        self.counts = {"frames": 0, "expert_frames": 0, "windows": 0, "expert_windows": 0}
        self.path: dict[str, list[float]] = {"t": [], "x": [], "y": [], "s": []}
        self._scored_from_m: float | None = None

    def _tap(self, msg) -> None:
        if self.recorder is not None:
            self.recorder.bus(msg)

    # -- the loop ----------------------------------------------------------------------------
    def run(self, progress: Callable[[float], None] | None = None) -> dict:
        """Drive ``duration_s``; ``progress(1.0)`` is called every simulated second."""
        cfg, base, world = self.cfg, self.base, self.world
        wall0 = time.perf_counter()
        runlog = RunLog(started=base)
        self.runtime.start_stepped(base)
        ticks = int(round(cfg.duration_s / SIM_DT))
        j = 0
        try:
            for k in range(ticks):
                now = self.now = base + k * SIM_DT
                self.plant.tick(k, now, runlog)
                for msg in self.wire.runtime.pending():
                    self.runtime.receive(msg)
                truth = world.truth()
                if self._scored_from_m is None and runlog.first_engaged is not None:
                    self._scored_from_m = world.vehicle.distance
                if self.recorder is not None:
                    self.recorder.pose(now, truth)
                if k % 10 == 0:
                    for key, value in (("t", now - base), ("x", truth.x), ("y", truth.y),
                                       ("s", truth.s)):
                        self.path[key].append(value)
                if k % FRAME_EVERY == 0:
                    self._capture(k // FRAME_EVERY, now, truth)
                end_of_tick = now + SIM_DT - 1e-6
                while True:  # frames and command ticks before the next plant tick, in order
                    c = base + COMMAND_PHASE_S + j * self.period
                    due = self._pending[0].due if self._pending else math.inf
                    if min(c, due) >= end_of_tick:
                        break
                    if due <= c:
                        self._process(self._pending.popleft())
                    else:
                        self.runtime.tick(c)
                        j += 1
                if progress is not None and k % 100 == 99:
                    progress(1.0)
        finally:
            end = self.now = base + ticks * SIM_DT
            summary = self.runtime.close(end)
            self.wire.shutdown()
        report = self.plant.report(runlog, end)
        result = self._result(report, summary)
        if self.recorder is not None:
            result["record"] = str(self.recorder.close(self._provenance(), self._sim_table()))
        wall = time.perf_counter() - wall0
        result["timing"] = {"wall_s": round(wall, 2), "sim_s": cfg.duration_s,
                            "x_real_time": round(cfg.duration_s / max(wall, 1e-9), 2)}
        return result

    def _capture(self, index: int, now: float, truth: Truth) -> None:
        """The camera frame of this tick: rendered, JPEG-encoded and decoded (as the camera
        stream does), queued for the runtime ``model_latency_s`` later."""
        capture_ns = int(round(now * 1e9))
        jpeg, image = None, _BLANK
        if self.renderer is not None:
            rendered = self.renderer.render(self.world.frame_state(index))
            ok, buf = cv2.imencode(".jpg", rendered,
                                   [cv2.IMWRITE_JPEG_QUALITY, self.calib.jpeg_quality])
            if not ok:
                raise DataError("JPEG encoding failed")
            jpeg = buf.tobytes()
            image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        self.counts["frames"] += 1
        self._pending.append(_Capture(now + self.cfg.model_latency_s,
                                      Frame(capture_ns, image, index, "sim"), jpeg, now, truth,
                                      self.expert.angle_deg(truth), self._expert_window(now),
                                      self.plant.kit.engaged))

    def _process(self, cap: _Capture) -> None:
        """The runtime's camera and model work on one frame, at its due time."""
        if self.controller is not None:
            self.controller.observe(cap.truth)
        if self.mixer is not None:
            self.mixer.use_expert(math.radians(cap.expert_deg) if cap.expert else None)
        self.runtime.step_frame(cap.frame, cap.due)
        policy = self.cfg.policy
        if self.mixer is not None and self.mixer.last_source == "expert":
            policy = "expert"
            self.counts["expert_frames"] += 1
        if self.recorder is not None and cap.jpeg is not None:
            self.recorder.frame(cap.frame.capture_ns, cap.jpeg, cap.t - self.base, cap.truth,
                                cap.expert_deg, policy, cap.engaged)

    def _expert_window(self, now: float) -> bool:
        """Whether the expert steers the window ``now`` falls in (``beta``, drawn per window
        from the seed, in window order)."""
        if self.cfg.beta <= 0:
            return False
        window = int((now - self.base) // self.cfg.beta_window_s)
        while self._window < window:
            self._window += 1
            self._window_expert = bool(self._rng.random() < self.cfg.beta)
            self.counts["windows"] += 1
            self.counts["expert_windows"] += int(self._window_expert)
        return self._window_expert

    # -- the result --------------------------------------------------------------------------
    def _result(self, report: dict, summary: dict) -> dict:
        scored = (self.world.vehicle.distance - self._scored_from_m
                  if self._scored_from_m is not None else 0.0)
        report.pop("bus_log", None)
        report.update({
            "policy": self.cfg.policy, "checkpoint": self.cfg.checkpoint,
            "controller": self.cfg.controller,
            "scored_distance_m": round(scored, 2),
            **score_distance(scored, report["interventions"]),
            "lockstep": {"model_latency_ms": self.cfg.model_latency_s * 1e3,
                         "command_phase_ms": COMMAND_PHASE_S * 1e3,
                         "beta": self.cfg.beta, "beta_window_s": self.cfg.beta_window_s,
                         "wire_frames": self.wire.frames, **self.counts},
            "runtime": {k: summary.get(k) for k in (
                "engaged_s", "engaged_pct", "transitions", "faults", "latency_p50_ms",
                "latency_p99_ms", "frames_dropped", "e2e_rejections", "frames", "sync",
                "estimator", "tx_refused", "failure")},
        })
        report["runtime"]["reader"] = {k: summary["reader"][k] for k in ("accepted", "rejected")}
        report["runtime"]["commander"] = {k: summary["commander"][k]
                                          for k in ("ticks", "sent", "tick_errors")}
        report["plant"]["frames_published"] = self.counts["frames"]
        return report

    def _provenance(self) -> dict:
        cfg = self.cfg
        out = {"command": cfg.command, "seed": cfg.seed, "duration_s": cfg.duration_s,
               "size": f"{self.calib.width}x{self.calib.height}", "labels": ["expert"],
               "lockstep": True, "policy": cfg.policy, "beta": cfg.beta,
               "beta_window_s": cfg.beta_window_s, "model_latency_s": cfg.model_latency_s}
        if cfg.checkpoint is not None:
            from ..runtime.predictor import file_sha256

            out.update(checkpoint=str(Path(cfg.checkpoint).resolve()),
                       checkpoint_sha256=file_sha256(cfg.checkpoint))
        else:
            out["controller"] = cfg.controller
        return out

    def _sim_table(self) -> dict:
        return {"epoch_base_s": epoch_base(self.cfg.seed), "lockstep": {
            k: v for k, v in asdict(self.cfg).items() if v is not None and k != "command"}}


@dataclass(frozen=True)
class _Capture:
    """A captured frame waiting for the runtime, with what was true at its capture."""

    due: float
    frame: Frame
    jpeg: bytes | None
    t: float
    truth: Truth
    expert_deg: float
    expert: bool  # the expert's window (beta)
    engaged: bool  # the kit steered at capture


def _calib(size: tuple[int, int] | None) -> CameraCalib:
    calib = load_camera_calib()
    return calib.scaled(*size) if size else calib


def _predictor(cfg: LockstepConfig, world):
    if cfg.controller is not None:
        return ExpertPredictor(Expert(world, cfg.controller))
    from ..runtime.predictor import load_predictor

    return load_predictor(cfg.checkpoint, cfg.predictor, threads=1)


def run_lockstep(cfg: LockstepConfig, progress: Callable[[float], None] | None = None) -> dict:
    """One seed's result (see :class:`Lockstep`); the entry point of worker processes."""
    return Lockstep(cfg).run(progress)
