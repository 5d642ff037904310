"""The expert label file of a drive, ``DRIVE/expert.csv``: what the expert would have steered.

Written by the simulator (``sim generate --labels expert``, ``sim drive --record``; the expert
itself is :mod:`invehicle.sim.expert`) and read by the training data loader
(:mod:`invehicle.data.drives`), so the format lives here, below both. One row per frame
(:data:`LABEL_COLUMNS`): ``capture_ns`` (the frame's file name), ``t_s`` (since the drive's
first tick), ``wheel_deg`` (the steering wheel at capture, whoever steered),
``expert_angle_deg`` (the expert's steering-wheel command, + left), ``policy`` (whose command
the runtime was given for this frame: ``human`` in a generated drive, ``model``, ``expert``
or ``controller`` in a recorded one) and ``engaged`` (1 if the kit steered at capture).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError

__all__ = ["LABEL_FILE", "LABEL_COLUMNS", "ExpertLabelWriter", "ExpertLabels",
           "read_expert_labels"]

LABEL_FILE = "expert.csv"
LABEL_COLUMNS = ("capture_ns", "t_s", "wheel_deg", "expert_angle_deg", "policy", "engaged")


class ExpertLabelWriter:
    """Writes ``DRIVE/expert.csv`` row by row (see the module docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.path = Path(root) / LABEL_FILE
        self._fh = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._csv = csv.writer(self._fh)
        self._csv.writerow(LABEL_COLUMNS)
        self.rows = 0

    def add(self, capture_ns: int, t_s: float, wheel_deg: float, expert_deg: float,
            policy: str, engaged: bool) -> None:
        self._csv.writerow([capture_ns, f"{t_s:.3f}", f"{wheel_deg:.3f}", f"{expert_deg:.3f}",
                            policy, int(engaged)])
        self.rows += 1

    def close(self) -> None:
        self._fh.close()


@dataclass(frozen=True)
class ExpertLabels:
    """The columns of an ``expert.csv``; angles in degrees (steering wheel, + left)."""

    times_ns: np.ndarray
    t_s: np.ndarray
    wheel_deg: np.ndarray
    expert_deg: np.ndarray
    policy: list[str]
    engaged: np.ndarray

    def __len__(self) -> int:
        return len(self.times_ns)

    @property
    def expert_rad(self) -> np.ndarray:
        """The labels in the training data's unit (rad, like the CAN angle field)."""
        return np.radians(self.expert_deg)


def read_expert_labels(root: str | Path) -> ExpertLabels:
    """The expert labels of the drive at ``root``; one line naming the file and row if bad."""
    path = Path(root) / LABEL_FILE
    if not path.is_file():
        raise DataError(f"{root}: no {LABEL_FILE} (generate with --labels expert, or record "
                        "with sim drive --record)")
    cols: dict[str, list] = {c: [] for c in LABEL_COLUMNS}
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        if tuple(next(reader, ())) != LABEL_COLUMNS:
            raise DataError(f"{path}: header must be {','.join(LABEL_COLUMNS)}")
        for line, row in enumerate(reader, start=2):
            if len(row) != len(LABEL_COLUMNS):
                raise DataError(f"{path}:{line}: expected {len(LABEL_COLUMNS)} fields")
            try:
                cols["capture_ns"].append(int(row[0]))
                for name, cell in zip(LABEL_COLUMNS[1:4], row[1:4], strict=True):
                    cols[name].append(float(cell))
                cols["engaged"].append(int(row[5]))
            except ValueError as exc:
                raise DataError(f"{path}:{line}: {exc}") from None
            cols["policy"].append(row[4])
    return ExpertLabels(np.asarray(cols["capture_ns"], np.int64), np.asarray(cols["t_s"]),
                        np.asarray(cols["wheel_deg"]), np.asarray(cols["expert_angle_deg"]),
                        cols["policy"], np.asarray(cols["engaged"], bool))
