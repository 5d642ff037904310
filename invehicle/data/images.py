"""Read frame files into model-ready arrays, counting (never hiding) unreadable ones.

A JPEG cut short decodes in OpenCV to an image grey below the cut, without an error; frames are
therefore checked for a complete JPEG first (:func:`invehicle.camera.folder.decode_jpeg`). A few
unreadable frames split a sequence; more than 1% refuse the data set
(invehicle/data/quality.py).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence as Seq
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..camera.folder import decode_jpeg
from ..errors import DataError
from .clips import Sequence, split_at_gaps
from .quality import check_share

__all__ = ["read_frames", "build_sequences"]

log = logging.getLogger(__name__)


def _read(path: Path, preprocess) -> np.ndarray | None:
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    image = decode_jpeg(data) if Path(path).suffix.lower() in (".jpg", ".jpeg") else \
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return None
    try:
        return preprocess.apply(image)
    except DataError:  # e.g. a 1-pixel image: counted as unreadable like a corrupt file
        return None


def read_frames(paths: Seq[Path], preprocess, desc: str = "frames"
                ) -> tuple[np.ndarray, np.ndarray]:
    """Decode and preprocess ``paths`` (2 threads: cv2 releases the GIL while decoding).

    Returns (frames uint8 [N, h, w, 3] with zeros where unreadable, ok mask [N]).
    """
    out = np.zeros((len(paths), preprocess.height, preprocess.width, 3), np.uint8)
    ok = np.zeros(len(paths), bool)
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = pool.map(lambda p: _read(p, preprocess), paths)
        for i, image in enumerate(tqdm(results, total=len(paths), desc=desc, unit="frame",
                                       leave=False, disable=True if len(paths) < 500 else None)):
            if image is not None:
                out[i], ok[i] = image, True
    return out, ok


def build_sequences(name: str, paths: Seq[Path], labels: np.ndarray, times_ns: np.ndarray,
                    preprocess, camera_only: bool = False) -> list[Sequence]:
    """Sequences of readable, time-contiguous frames; unreadable frames split a sequence."""
    frames, ok = read_frames(paths, preprocess, desc=name)
    if (~ok).any():
        first = paths[int(np.flatnonzero(~ok)[0])]
        check_share(name, f"frames are unreadable or truncated (first {first})",
                    int((~ok).sum()), len(paths))
        log.warning("%s: %d unreadable frame(s) skipped (the drive is split there), first %s",
                    name, int((~ok).sum()), first)
    seqs: list[Sequence] = []
    runs = split_at_gaps(times_ns)
    for a, b in runs:
        good = np.r_[False, ok[a:b], False].astype(int)
        edges = np.flatnonzero(np.diff(good))
        for s, e in zip(edges[::2] + a, edges[1::2] + a, strict=True):
            seqs.append(Sequence(name if len(seqs) == 0 else f"{name}#{len(seqs)}",
                                 frames[s:e], labels[s:e], times_ns[s:e], camera_only,
                                 Path(paths[s]).parent))
    if len(runs) > 1:
        log.warning("%s: %d gap(s) in frame times; split into %d sequences", name,
                    len(runs) - 1, len(seqs))
    return seqs
