"""A drive folder of what the lock-step evaluator drove (``sim drive --record``), for DAgger.

The same format as ``sim generate`` (:mod:`invehicle.data.drive`), so every drive loader and
``invehicle replay`` take it unchanged:

    DRIVE/drive.toml   vehicle dbw, source "sim", the camera calibration, provenance (the
                       command, seed, duration, model or controller, beta) and a [sim] table
                       (world parameters, the human's habits, what steered)
    DRIVE/can.log      every frame on the wire as a logger on the car's bus would receive it
                       (candump -L, can0): SteerReport1, VehicleVelocity and the runtime's
                       SteerCmd, with their simulated receive times
    DRIVE/frames/      <capture_ns>.jpg: the very JPEG bytes the runtime decoded
    DRIVE/pose.csv     ground truth at 100 Hz (``sim generate``'s columns), times on the bus clock
    DRIVE/expert.csv   the expert's command at each frame's capture time, beside the wheel
                       angle, whose command the runtime was given and whether the kit steered
                       (:mod:`invehicle.sim.expert`)
    DRIVE/map.png      the road and the driven path

The labels a learner wants in DAgger are the expert's (expert.csv), at states the learner's
own policy reached (frames and can.log); can.log's angle is what the car actually did.
"""

from __future__ import annotations

import csv
from pathlib import Path

import can
import numpy as np

from ..bus.logio import log_writer
from ..camera.calib import CameraCalib
from ..data.drive import write_drive_toml
from ..errors import DataError
from .expert import ExpertLabelWriter
from .generate import POSE_HEADER, driver_table, pose_row
from .sheets import write_map
from .world import Truth, World

__all__ = ["DriveRecorder"]


class DriveRecorder:
    """Writes one drive folder; ``root`` must be new or empty (:meth:`close` finishes it)."""

    def __init__(self, root: str | Path, world: World, calib: CameraCalib) -> None:
        root = Path(root)
        if root.exists() and any(root.iterdir()):
            raise DataError(f"{root}: exists and is not empty; choose a new --record folder")
        (root / "frames").mkdir(parents=True, exist_ok=True)
        self.root, self.world, self.calib = root, world, calib
        self._bus = log_writer(root / "can.log")
        self._pose_fh = open(root / "pose.csv", "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._pose = csv.writer(self._pose_fh)
        self._pose.writerow(POSE_HEADER)
        self.labels = ExpertLabelWriter(root)
        self.frames = 0
        self.can_frames = 0
        self._path: list[tuple[float, float]] = []

    def bus(self, msg: can.Message) -> None:
        """A frame on the wire (the wire's tap)."""
        self._bus.on_message_received(msg)
        self.can_frames += 1

    def pose(self, t: float, truth: Truth) -> None:
        self._pose.writerow(pose_row(t, truth))

    def frame(self, capture_ns: int, jpeg: bytes, t_s: float, truth: Truth, expert_deg: float,
              policy: str, engaged: bool) -> None:
        (self.root / "frames" / f"{capture_ns}.jpg").write_bytes(jpeg)
        self.labels.add(capture_ns, t_s, truth.wheel_deg, expert_deg, policy, engaged)
        self._path.append((truth.x, truth.y))
        self.frames += 1

    def close(self, provenance: dict, sim: dict) -> Path:
        """Close every file, write drive.toml (``provenance``, ``sim`` added to [sim]) and
        map.png; returns the folder."""
        self._bus.stop()
        self._pose_fh.close()
        self.labels.close()
        write_drive_toml(self.root, vehicle="dbw", calib=self.calib, source="sim",
                         provenance=provenance,
                         extra={"sim": {**self.world.scene.params(), "frames": self.frames,
                                        **sim, "driver": driver_table(self.world)}})
        xy = np.array(self._path) if self._path else np.zeros((0, 2))
        write_map(self.root / "map.png", self.world.scene, xy[:, 0], xy[:, 1], self.world.s)
        return self.root
