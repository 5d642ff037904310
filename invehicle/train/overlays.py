"""Saliency overlays on the original frames: PNG per frame, a captioned grid, an optional MP4."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
from torch import nn

from ..data.clips import Sequence
from ..errors import DataError
from ..model.saliency import overlay, saliency_for_frame
from ..model.streaming import preprocess_of
from ..outputs import atomic_path, check_output

__all__ = ["frame_overlay", "overlay_paths", "write_overlays", "write_video"]

log = logging.getLogger(__name__)


def _original(seq: Sequence, index: int) -> np.ndarray:
    if seq.frames_dir is None:
        raise DataError(f"{seq.name}: original frames are not on disk")
    path = seq.frames_dir / f"{int(seq.times_ns[index])}.jpg"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: unreadable frame")
    return image


def frame_overlay(model: nn.Module, seq: Sequence, index: int) -> np.ndarray:
    """Overlay for frame ``index`` of ``seq``: its receptive field of earlier frames, and up to
    one training clip of them for Deep Steering's ConvLSTM (the history a clip gives it)."""
    context = getattr(model.config, "receptive_frames", 1)
    if not context - 1 <= index < len(seq):
        raise DataError(f"saliency: frame {index} needs {context - 1} earlier frames in "
                        f"{seq.name} ({len(seq)} frames)")
    history = max(context, getattr(model.config, "clip_frames", 1)) if context > 1 else 1
    mask = saliency_for_frame(model, seq.frames[max(0, index - history + 1):index + 1])
    return overlay(_original(seq, index), mask, preprocess_of(model))


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
    cv2.rectangle(out, (0, 0), (w + 10, h + 10), (0, 0, 0), -1)
    cv2.putText(out, text, (5, h + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def _imwrite(path: Path, image: np.ndarray, force: bool) -> None:
    with atomic_path(path, force=force) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise DataError(f"{path}: OpenCV cannot write it")


def overlay_paths(seq: Sequence, indices: list[int], out_dir: Path) -> list[Path]:
    """Where :func:`write_overlays` puts the PNG of each frame."""
    return [out_dir / f"saliency_{int(seq.times_ns[i])}.png" for i in indices
            if 0 <= i < len(seq)]


def write_overlays(model: nn.Module, seq: Sequence, indices: list[int], out_dir: Path,
                   grid: Path | None = None, force: bool = False) -> list[Path]:
    """One PNG per frame in ``out_dir``; ``grid``: frames side by side with their overlays.

    Every file is checked first (an existing one needs ``force``) and written atomically.
    """
    for path in overlay_paths(seq, indices, out_dir) + ([grid] if grid is not None else []):
        check_output(path, option="saliency output", force=force)
    out_dir.mkdir(parents=True, exist_ok=True)
    written, rows = [], []
    for i in indices:
        over = frame_overlay(model, seq, i)
        path = out_dir / f"saliency_{int(seq.times_ns[i])}.png"
        _imwrite(path, over, force)
        written.append(path)
        angle = seq.labels[i, 2]
        where = f"{seq.name} frame {i}"
        text = f"{where}, angle {angle:+.3f} rad" if np.isfinite(angle) else where
        rows.append(np.hstack([_caption(_original(seq, i), text), over]))
    if grid is not None and rows:
        _imwrite(grid, np.vstack(rows), force)
        written.append(grid)
    return written


def write_video(model: nn.Module, seq: Sequence, start: int, stop: int, path: Path,
                fps: float = 20.0, force: bool = False) -> Path:
    """Overlays of frames [start, stop) as an MP4 (cv2.VideoWriter, mp4v), written atomically."""
    context = getattr(model.config, "receptive_frames", 1)
    start = max(start, context - 1)
    if stop <= start or start >= len(seq):
        raise DataError(f"saliency: empty video range {start}:{stop} ({len(seq)} frames)")
    check_output(path, option="--mp4", force=force)
    first = frame_overlay(model, seq, start)
    with atomic_path(path, force=force) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                 (first.shape[1], first.shape[0]))
        if not writer.isOpened():
            raise DataError(f"{path}: OpenCV cannot write MP4 here")
        try:
            writer.write(first)
            for i in range(start + 1, min(stop, len(seq))):
                writer.write(frame_overlay(model, seq, i))
        finally:
            writer.release()
    return path
