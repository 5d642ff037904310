"""Generate a drive in the product's drive format from a seed (``invehicle sim generate``).

    DRIVE/drive.toml         vehicle "dbw", camera calibration, provenance, [sim] parameters
    DRIVE/can.log            candump -L on can0: SteerReport1 100 Hz, VehicleVelocity 50 Hz
    DRIVE/frames/<ns>.jpg    20 FPS camera frames, capture time in the file name
    DRIVE/pose.csv           ground truth at 100 Hz
    DRIVE/expert.csv         with ``labels="expert"``: the reference controller's command at
                             each frame's capture time, beside the human's angle
                             (:mod:`invehicle.sim.expert`)
    DRIVE/contact_sheet.png  16 frames over the drive; DRIVE/map.png the road from above

With ``view_offset_m`` the frames are rendered from a camera wandering off the car's path
and the expert labels that displaced pose (:mod:`invehicle.sim.viewpoint`: recovery views
with corrective labels); can.log and pose.csv stay the car's, byte for byte.

Determinism: the world, the CAN jitter and the sensor noise all come from the seed, frames are
encoded with cv2.imencode at the calibrated quality, and CAN times sit on a fixed epoch
(2026-01-01 UTC plus one hour per seed, modulo 8,000), so the same seed gives byte-identical
can.log, frames and pose.csv (drive.toml holds a creation time and is not part of that).
Rendering can run in worker processes (``jobs``): it is a pure function of each frame's state,
so the output does not depend on the number of workers.
"""

from __future__ import annotations

import csv
import heapq
import logging
import multiprocessing as mp
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import cv2
import numpy as np

from ..bus.codec import FrameEncoder
from ..bus.logio import log_writer
from ..camera.calib import CameraCalib
from ..data.drive import write_drive_toml
from ..errors import ConfigError, DataError
from ..vehicle.profile import load_profile
from .busframes import KitStatus, steer_report, vehicle_velocity
from .render import FrameState, Renderer
from .sheets import TunnelMoments, contact_sheet, sheet_indices, write_map
from .viewpoint import ViewWander
from .world import SIM_DT, Truth, World

__all__ = ["EPOCH_2026", "FRAME_EVERY", "LABELS", "POSE_HEADER", "driver_table", "epoch_base",
           "pose_row", "GenerateResult", "generate_drive"]

log = logging.getLogger(__name__)

EPOCH_2026 = 1767225600  # 2026-01-01T00:00:00Z
FRAME_EVERY = 5  # ticks per camera frame: 20 FPS at 100 Hz
POSE_HEADER = ["t", "x_m", "y_m", "yaw_rad", "speed_ms", "wheel_deg", "offset_m",
               "curvature_1pm", "torque_nm", "s_m"]


LABELS = ("expert",)  # extra label files a drive can get (``sim generate --labels``)


def pose_row(t: float, truth: Truth) -> list[str]:
    """One pose.csv row (:data:`POSE_HEADER`) for ``truth`` at Unix time ``t``."""
    return [f"{t:.6f}", f"{truth.x:.4f}", f"{truth.y:.4f}", f"{truth.yaw:.6f}",
            f"{truth.speed:.4f}", f"{truth.wheel_deg:.3f}", f"{truth.offset:.4f}",
            f"{truth.curvature:.6f}", f"{truth.torque:.4f}", f"{truth.s:.3f}"]


def epoch_base(seed: int) -> int:
    """The drive's start on the Unix clock: a fixed 2026 date plus one hour per seed."""
    return EPOCH_2026 + (seed % 8000) * 3600


@dataclass(frozen=True)
class GenerateResult:
    root: Path
    frames: int
    can_frames: int
    sim_seconds: float
    wall_seconds: float

    @property
    def frames_per_s(self) -> float:
        return self.frames / max(self.wall_seconds, 1e-9)

    @property
    def realtime_ratio(self) -> float:
        return self.sim_seconds / max(self.wall_seconds, 1e-9)


class _CanLog:
    """Writes frames in time order although jitter makes them arrive slightly out of order."""

    def __init__(self, path: Path, rng: np.random.Generator) -> None:
        self.writer = log_writer(path)
        self.rng = rng
        self.heap: list[tuple[float, int, can.Message]] = []
        self.count = 0

    def jitter(self) -> float:
        """Transmit-time jitter: +-0.4 ms around the schedule, sometimes 1-4 ms late."""
        j = float(np.clip(self.rng.normal(0.0, 120e-6), -400e-6, 400e-6))
        if self.rng.random() < 0.004:
            j += float(self.rng.uniform(1e-3, 4e-3))
        return j

    def add(self, msg: can.Message) -> None:
        msg.is_rx = True  # the log is what a logger on the car's bus received
        heapq.heappush(self.heap, (msg.timestamp, self.count, msg))
        self.count += 1

    def flush(self, before: float) -> None:
        while self.heap and self.heap[0][0] < before:
            self.writer.on_message_received(heapq.heappop(self.heap)[2])

    def close(self) -> None:
        self.flush(float("inf"))
        self.writer.stop()


# --- rendering, in this process or in workers ------------------------------------------------
_WORKER: tuple[Renderer, int] | None = None


def _init_worker(seed: int, duration_s: float, calib: CameraCalib) -> None:
    global _WORKER
    cv2.setNumThreads(1)
    _WORKER = (Renderer(World(seed, duration_s).scene, calib), calib.jpeg_quality)


def _render_jpeg(state: FrameState) -> bytes:
    if _WORKER is None:
        raise RuntimeError("render worker not initialised")
    renderer, quality = _WORKER
    image = renderer.render(state)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise DataError("JPEG encoding failed")
    return buf.tobytes()


def generate_drive(root: str | Path, *, minutes: float, seed: int, calib: CameraCalib,
                   jobs: int = 1, progress: bool = True, command: str = "",
                   labels: tuple[str, ...] = (),
                   view_offset_m: float | None = None) -> GenerateResult:
    """Write a drive of ``minutes`` for ``seed`` into ``root`` (which must not hold a drive).

    ``labels``: extra label files (:data:`LABELS`); ``"expert"`` writes expert.csv. They are
    computed beside the drive and change nothing else in it (same bytes with or without).
    ``view_offset_m``: render from a camera up to that far off the car's path (needs the
    expert labels, which are then the displaced pose's; see the module docstring).
    """
    root = Path(root)
    if minutes <= 0 or minutes > 600:
        raise ConfigError(f"--minutes must be in (0, 600], got {minutes}")
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    for name in labels:
        if name not in LABELS:
            raise ConfigError(f"--labels {name!r}: expected one of {', '.join(LABELS)}")
    wander = None
    if view_offset_m is not None:
        if "expert" not in labels:
            raise ConfigError("--view-offset needs --labels expert: the displaced views are "
                              "only worth their corrective labels")
        try:
            wander = ViewWander(seed, view_offset_m)
        except ValueError as exc:
            raise ConfigError(f"--view-offset: {exc}") from None
    if root.exists() and any(root.iterdir()):
        raise DataError(f"{root}: exists and is not empty; choose a new -o folder")
    frames_dir = root / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    duration = minutes * 60.0
    started = time.perf_counter()
    world = World(seed, duration)
    job = _Job(root, world, calib, seed, duration, progress, expert="expert" in labels,
               wander=wander)
    if jobs == 1:
        _init_worker_local(world, calib)
        job.run(None)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(jobs, initializer=_init_worker, initargs=(seed, duration, calib)) as pool:
            job.run(pool)
    write_drive_toml(
        root, vehicle="dbw", calib=calib, source="sim",
        provenance={"command": command, "seed": seed, "minutes": minutes,
                    "size": f"{calib.width}x{calib.height}",
                    **({"labels": list(labels)} if labels else {}),
                    **({"view_offset_m": view_offset_m} if wander is not None else {})},
        extra={"sim": {**world.scene.params(), "frames": job.frames,
                       "epoch_base_s": epoch_base(seed), "driver": driver_table(world)}},
    )
    job.pictures()
    wall = time.perf_counter() - started
    return GenerateResult(root, job.frames, job.can_frames, duration, wall)


def _init_worker_local(world: World, calib: CameraCalib) -> None:
    global _WORKER
    _WORKER = (Renderer(world.scene, calib), calib.jpeg_quality)


def driver_table(world: World) -> dict:
    """The drive's human, for drive.toml's [sim.driver] (what habits the labels came from)."""
    t = world.driver.t
    return {k: round(float(v), 4) for k, v in vars(t).items()}


class _Job:
    """The tick loop: world, CAN, pose and frames of one generated drive."""

    CHUNK = 48  # frames simulated ahead while workers render the previous chunk

    def __init__(self, root: Path, world: World, calib: CameraCalib, seed: int,
                 duration: float, progress: bool, expert: bool = False,
                 wander: ViewWander | None = None) -> None:
        self.root, self.world, self.calib, self.seed = root, world, calib, seed
        self.wander = wander
        self.expert = None
        if expert:  # imported here: a drive without expert labels never builds the controller
            from .expert import Expert, ExpertLabelWriter

            self.expert = (Expert(world), ExpertLabelWriter(root))
        self.ticks = int(round(duration / SIM_DT))
        self.n_frames = (self.ticks + FRAME_EVERY - 1) // FRAME_EVERY
        self.base = float(epoch_base(seed))
        self.encoder = FrameEncoder(load_profile("dbw").codec(), channel="can0")
        self.sheet_at = set(sheet_indices(self.n_frames, 12))
        self.moments = TunnelMoments(world.scene)
        self.sheet: list[tuple[np.ndarray, str]] = []
        self.progress = progress
        self.frames = 0
        self.can_frames = 0
        self.path_xy: list[tuple[float, float]] = []
        self._captions: dict[int, str] = {}

    def run(self, pool) -> None:
        from tqdm import tqdm

        rng = np.random.default_rng([self.seed, 30])
        canlog = _CanLog(self.root / "can.log", rng)
        bar = tqdm(total=self.n_frames, unit="frame", file=sys.stderr, disable=not self.progress,
                   desc="sim generate")
        with open(self.root / "pose.csv", "w", newline="") as fh:
            pose = csv.writer(fh)
            pose.writerow(POSE_HEADER)
            pending = None
            chunk: list[tuple[int, FrameState]] = []
            for k in range(self.ticks):
                state = self._tick(k, canlog, pose, rng)
                if state is not None:
                    chunk.append(state)
                if len(chunk) == self.CHUNK or (k == self.ticks - 1 and chunk):
                    if pool is None:
                        self._write(chunk, [_render_jpeg(s) for _, s in chunk], bar)
                    else:
                        if pending is not None:
                            self._write(pending[0], pending[1].get(), bar)
                        pending = (chunk, pool.map_async(_render_jpeg, [s for _, s in chunk]))
                    chunk = []
            if pending is not None:
                self._write(pending[0], pending[1].get(), bar)
        canlog.close()
        if self.expert is not None:
            self.expert[1].close()
        bar.close()
        self.can_frames = canlog.count

    def _tick(self, k: int, canlog: _CanLog, pose, rng) -> tuple[int, FrameState] | None:
        world = self.world
        world.step()
        truth = world.truth()
        t = self.base + truth.t
        pose.writerow(pose_row(t, truth))
        report = steer_report(truth.wheel_deg + float(rng.normal(0.0, 0.04)), truth.torque,
                              KitStatus())
        canlog.add(self.encoder.frame("SteerReport1", report, t + canlog.jitter()))
        if k % 2 == 0:
            vel = vehicle_velocity(truth.speed, float(rng.normal(0.0, 0.03)))
            canlog.add(self.encoder.frame("VehicleVelocity", vel, t + 0.0013 + canlog.jitter()))
        canlog.flush(t - 0.02)
        if k % FRAME_EVERY:
            return None
        index = k // FRAME_EVERY
        self.path_xy.append((truth.x, truth.y))
        capture_ns = int(round((t + float(rng.uniform(-2e-4, 2e-4))) * 1e9))
        if self.expert is not None:  # the expert's command for the state at this capture
            expert, labels = self.expert
            seen = truth if self.wander is None else self.wander.truth(truth)
            labels.add(capture_ns, truth.t, truth.wheel_deg, expert.angle_deg(seen), "human",
                       False)
        if self.moments.due(truth.s + world.vehicle.p.wheelbase_m):
            self.sheet_at.add(index)
        if index in self.sheet_at:
            self._captions[index] = (f"{truth.t:6.1f} s  {truth.speed * 3.6:4.0f} km/h  "
                                     f"{truth.wheel_deg:+6.1f} deg")
        state = world.frame_state(index)
        return capture_ns, state if self.wander is None else self.wander.frame_state(state)

    def _write(self, chunk, results, bar) -> None:
        for (capture_ns, state), jpeg in zip(chunk, results, strict=True):
            (self.root / "frames" / f"{capture_ns}.jpg").write_bytes(jpeg)
            if state.index in self.sheet_at:
                image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
                self.sheet.append((image, self._captions[state.index]))
            self.frames += 1
        bar.update(len(chunk))

    def pictures(self) -> None:
        cv2.imwrite(str(self.root / "contact_sheet.png"), contact_sheet(self.sheet, columns=4))
        xy = np.array(self.path_xy) if self.path_xy else np.zeros((0, 2))
        write_map(self.root / "map.png", self.world.scene, xy[:, 0], xy[:, 1], self.world.s)
        for line in (f"{self.frames} frames", f"{self.can_frames} CAN frames"):
            log.info("%s: %s", self.root, line)
