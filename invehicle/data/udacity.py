"""The Udacity layout: ``DIR/frames/<frame_id>.jpg`` + ``DIR/labels.csv``.

``labels.csv`` has a header with ``frame_id`` and ``steering_angle`` (steering-wheel angle in
radians, positive = left) and optionally ``speed`` (m/s) and ``torque``; frame_id is the capture
time in Unix-epoch nanoseconds. HMB_3 (../shared/data/udacity-hmb3) has no speed or torque: those
columns become NaN and are masked out of the loss. DIR may hold any contiguous part of a drive;
rows without a frame file and malformed rows are counted and logged, never silently used. A
value outside its physical range (invehicle/data/quality.py) makes its row malformed, and more
than 1% malformed rows refuse the file.
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path

import numpy as np

from ..errors import DataError
from .clips import Sequence
from .images import build_sequences
from .quality import check_share, label_problem

__all__ = ["load_udacity", "read_labels"]

log = logging.getLogger(__name__)
_COLUMNS = {"speed": 0, "torque": 1, "steering_angle": 2}


def read_labels(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """(frame_ids int64 [N], labels [N, 3] (speed, torque, angle), rejected row count)."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise DataError(f"{path}: label file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: unreadable label file ({exc})") from exc
    if not rows or "frame_id" not in rows[0] or "steering_angle" not in rows[0]:
        raise DataError(f"{path}: expected a header with frame_id,steering_angle")
    header = rows[0]
    cols = {name: header.index(name) for name in _COLUMNS if name in header}
    id_col = header.index("frame_id")
    ids, labels, rejected = [], [], 0
    first_problem = ""
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue  # a blank line (often the last one) is no row
        try:
            frame_id = int(row[id_col])
            if not 0 <= frame_id < 2**63:
                raise ValueError(f"frame_id {frame_id} is not a time in ns")
            values = [math.nan] * 3
            for name, j in cols.items():
                values[_COLUMNS[name]] = float(row[j])
            if not math.isfinite(values[2]):
                raise ValueError("angle not finite")
            problem = next(filter(None, (label_problem(f, v) for f, v in
                                         zip(("speed", "torque", "angle"), values,
                                             strict=True))), None)
            if problem:
                raise ValueError(problem)
        except (ValueError, IndexError) as exc:
            rejected += 1
            first_problem = first_problem or f"line {line}: {exc}"
            continue
        ids.append(frame_id)
        labels.append(values)
    if not ids:
        raise DataError(f"{path}: no valid label rows ({rejected} rejected"
                        f"{'; first ' + first_problem if first_problem else ''})")
    check_share(f"{path}", f"label rows are malformed or implausible (first {first_problem})",
                rejected, rejected + len(ids))
    order = np.argsort(np.asarray(ids), kind="stable")
    return np.asarray(ids, np.int64)[order], np.asarray(labels, np.float64)[order], rejected


def load_udacity(root: Path, preprocess) -> list[Sequence]:
    """Sequences of ``root`` (frames with a label, split at gaps and unreadable frames)."""
    frames_dir = root / "frames"
    if not frames_dir.is_dir():
        raise DataError(f"{root}: no frames/ folder (Udacity layout: frames/ + labels.csv)")
    ids, labels, rejected = read_labels(root / "labels.csv")
    _, first = np.unique(ids, return_index=True)
    duplicates = len(ids) - len(first)
    ids, labels = ids[first], labels[first]
    present = np.array([(frames_dir / f"{i}.jpg").is_file() for i in ids])
    if rejected or duplicates or not present.all():
        log.warning("%s: rejected %d malformed label rows, %d duplicate ids, %d rows without a "
                    "frame file", root, rejected, duplicates, int((~present).sum()))
    ids, labels = ids[present], labels[present]
    if len(ids) == 0:
        raise DataError(f"{root}: no label row has a frame file in frames/")
    paths = [frames_dir / f"{i}.jpg" for i in ids]
    return build_sequences(root.name, paths, labels, ids, preprocess, camera_only=True)
