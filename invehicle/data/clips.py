"""Contiguous labelled frame sequences and the clip batches cut from them.

A :class:`Sequence` is one gap-free run of frames (already cropped/resized for a model) with its
``(speed, torque, angle)`` labels in SI units (NaN = not labelled). Every data source (Udacity
layout, drive folders) produces sequences; everything downstream (splits, the paper's data
reductions, mirroring, training batches, evaluation) works on sequences, so time order is never
lost and nothing is ever shuffled across a train/validation boundary.
"""

from __future__ import annotations

import glob
import importlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import DataError

__all__ = ["Sequence", "ClipBatch", "SOURCES", "load_data", "split_sequences", "split_timeline",
           "select_frames", "temporal_subsample", "salient_only", "mirrored", "clip_streams", "split_at_gaps"]

log = logging.getLogger(__name__)

# Data spec scheme -> "module:function" returning list[Sequence]; imported on use.
SOURCES = {
    "udacity": "invehicle.data.udacity:load_udacity",
    "drive": "invehicle.data.drives:load_drive",
    "expert": "invehicle.data.drives:load_expert_drive",  # a drive with expert.csv labels
}


@dataclass(frozen=True)
class Sequence:
    """``frames`` uint8 [N, H, W, 3]; ``labels`` float64 [N, 3] (speed, torque, angle) SI.

    ``camera_only``: the labels are a human's angles with no vehicle bus behind them (HMB_3),
    so at evaluation time no label may be fed to a model (autoregressive feedback only).

    ``feedback``: the measured state [N, 3] a model with measured feedback is fed, where it is
    not the label itself. With expert labels (``drive`` data loaded with ``labels="expert"``)
    the label is what the expert would have steered, while the car fed back what the wheel
    really did; feeding the expert's angle back would teach the network to copy its input.
    None: the labels are the measured state (the usual case).
    """

    name: str
    frames: np.ndarray
    labels: np.ndarray
    times_ns: np.ndarray
    camera_only: bool = False
    frames_dir: Path | None = None  # where <times_ns>.jpg lives (overlays need the originals)
    feedback: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def fed_back(self) -> np.ndarray:
        """What a measured-feedback model is fed: ``feedback``, or the labels."""
        return self.labels if self.feedback is None else self.feedback

    def rows(self, index) -> Sequence:
        """The frames, labels, times and feedback at ``index`` (a slice or an index array)."""
        return replace(self, frames=self.frames[index], labels=self.labels[index],
                       times_ns=self.times_ns[index],
                       feedback=None if self.feedback is None else self.feedback[index])

    def part(self, start: int, stop: int, suffix: str = "") -> Sequence:
        return replace(self.rows(slice(start, stop)), name=self.name + suffix)


@dataclass(frozen=True)
class ClipBatch:
    """``frames`` uint8 [B, T, H, W, 3]; ``labels`` [B, T, 3] SI; ``reset[b]``: new run;
    ``feedback`` [B, T, 3]: what measured feedback feeds back (the labels unless the
    sequences carry their own, see :class:`Sequence`)."""

    frames: np.ndarray
    labels: np.ndarray
    reset: np.ndarray
    feedback: np.ndarray | None = None


def load_data(spec: str, preprocess) -> list[Sequence]:
    """``udacity:DIR``, ``drive:DIR`` or ``expert:DIR`` (a drive labelled with its expert.csv;
    DIR may be a glob); a bare DIR is recognised by its files (drive.toml -> drive, labels.csv
    -> udacity)."""
    scheme, sep, rest = spec.partition(":")
    if not sep or scheme not in SOURCES:
        scheme, rest = _guess_scheme(spec), spec
    paths = sorted(glob.glob(rest)) if any(c in rest for c in "*?[") else [rest]
    if not paths:
        raise DataError(f"data {spec!r}: no folder matches")
    module, func = SOURCES[scheme].split(":")
    loader = getattr(importlib.import_module(module), func)
    out: list[Sequence] = []
    for path in paths:
        out.extend(loader(Path(path), preprocess))
    if not out:
        raise DataError(f"data {spec!r}: no usable frames")
    return out


def _guess_scheme(spec: str) -> str:
    root = Path(spec)
    if (root / "drive.toml").is_file():
        return "drive"
    if (root / "labels.csv").is_file():
        return "udacity"
    raise DataError(f"data {spec!r}: expected udacity:DIR or drive:DIR (or a folder holding "
                    "labels.csv or drive.toml)")


def split_at_gaps(times_ns: np.ndarray, tolerance: float = 1.5) -> list[tuple[int, int]]:
    """[start, stop) index runs without a frame interval above ``tolerance`` x the median."""
    if len(times_ns) < 2:
        return [(0, len(times_ns))] if len(times_ns) else []
    dt = np.diff(times_ns.astype(np.int64))
    limit = tolerance * float(np.median(dt))
    cuts = np.flatnonzero((dt > limit) | (dt <= 0)) + 1
    bounds = [0, *cuts.tolist(), len(times_ns)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def split_sequences(seqs: list[Sequence], val_fraction: float, chunks: int = 1
                    ) -> tuple[list[Sequence], list[Sequence]]:
    """Hold out the last ``val_fraction`` of each of ``chunks`` equal time blocks per sequence.

    Both sides are contiguous runs in time; no frame crosses the split. ``chunks=1`` is "train
    on the first part, validate on the rest" (the HMB_3 protocol).
    """
    if not 0.0 <= val_fraction < 1.0 or chunks < 1:
        raise DataError("validation split: fraction must be in [0, 1) and chunks >= 1")
    train, val = [], []
    for seq in seqs:
        edges = np.linspace(0, len(seq), chunks + 1).astype(int)
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            cut = a + int((b - a) * (1.0 - val_fraction) + 1e-9)
            if cut > a:
                train.append(seq.part(a, cut, f"[{i}]train" if chunks > 1 else ""))
            if b > cut:
                val.append(seq.part(cut, b, f"[{i}]val" if chunks > 1 else ":val"))
    return train, val


def split_timeline(seqs: list[Sequence], fractions: tuple[float, ...],
                   suffixes: tuple[str, ...]) -> list[list[Sequence]]:
    """Cut the data's whole timeline into consecutive parts holding ``fractions`` of its frames.

    Unlike :func:`split_sequences`, which holds out the end of every sequence, each part here
    is one block of time across all sequences (ordered by their first frame), so a later part
    lies wholly after an earlier one: a test part at the end of a drive is never interleaved
    with training frames. A sequence that straddles a cut is split there; ``suffixes`` name
    the pieces (``""`` for the first part keeps training names unchanged).
    """
    if len(fractions) != len(suffixes) or not fractions:
        raise DataError("timeline split: one suffix per part")
    if any(f < 0 for f in fractions) or abs(sum(fractions) - 1.0) > 1e-9 or fractions[0] <= 0:
        raise DataError(f"timeline split: fractions {fractions} must be >= 0, sum to 1, and "
                        "leave frames in the first part")
    ordered = sorted(seqs, key=lambda s: int(s.times_ns[0]) if len(s) else 0)
    total = sum(len(s) for s in ordered)
    # cuts rounded down, as split_sequences does: HMB_3's training part stays its 2,161 frames
    bounds = [int(total * c + 1e-9) for c in np.cumsum(fractions)[:-1]] + [total]
    parts: list[list[Sequence]] = [[] for _ in fractions]
    start = 0  # global index of the current sequence's first frame
    for seq in ordered:
        for k, hi_global in enumerate(bounds):
            a = max(0, (bounds[k - 1] if k else 0) - start)
            b = min(len(seq), hi_global - start)
            if b > a:
                parts[k].append(seq.part(a, b, suffixes[k]))
        start += len(seq)
    return parts


def select_frames(seqs: list[Sequence], start: int | None, stop: int | None) -> list[Sequence]:
    """Index slice [start, stop) of every sequence (eval --frames)."""
    return [s.part(*slice(start, stop).indices(len(s))[:2]) for s in seqs
            if len(range(*slice(start, stop).indices(len(s))))]


def temporal_subsample(seqs: list[Sequence], every: int) -> list[Sequence]:
    """Keep every ``every``-th frame (the paper's "temporal 1/4 subsampling" is every=4)."""
    if every <= 1:
        return seqs
    return [s.rows(slice(None, None, every)) for s in seqs]


def salient_only(seqs: list[Sequence], threshold_rad: float, neighbours: int,
                 min_frames: int) -> list[Sequence]:
    """Frames with |angle| >= threshold and their ``neighbours`` on each side, as runs.

    Runs shorter than ``min_frames`` (a model's receptive field) cannot make a clip; they are
    dropped and counted in the log.
    """
    out, dropped = [], 0
    for seq in seqs:
        hit = np.abs(np.nan_to_num(seq.labels[:, 2])) >= threshold_rad
        keep = np.convolve(hit.astype(int), np.ones(2 * neighbours + 1, int), "same") > 0
        edges = np.flatnonzero(np.diff(np.r_[0, keep.astype(int), 0]))
        for i, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
            if b - a >= min_frames:
                out.append(seq.part(a, b, f"[salient{i}]"))
            else:
                dropped += b - a
    log.info("salient frames: kept %d runs, dropped %d frames in runs shorter than %d",
             len(out), dropped, min_frames)
    return out


def mirrored(seq: Sequence) -> Sequence:
    """Left-right mirror: flipped frames, negated angle and torque (speed unchanged)."""
    def flip(values: np.ndarray | None) -> np.ndarray | None:
        if values is None:
            return None
        out = values.copy()
        out[:, 1:] *= -1.0
        return out

    return replace(seq, name=seq.name + "[mirror]", frames=np.ascontiguousarray(
        seq.frames[:, :, ::-1]), labels=flip(seq.labels), feedback=flip(seq.feedback))


def _windows(n: int, clip: int, stride: int, offset: int) -> list[int]:
    return list(range(offset, n - clip + 1, stride))


def clip_streams(seqs: list[Sequence], clip: int, receptive: int, batch: int, run_windows: int,
                 rng: np.random.Generator) -> Iterator[ClipBatch]:
    """Batches of ``batch`` parallel streams of consecutive clips, for truncated BPTT.

    Each sequence is cut into clips of ``clip`` frames that overlap by ``receptive - 1`` frames,
    so their predicted frames tile the sequence (random start offset per call). Consecutive
    clips are grouped into runs of ``run_windows``; runs are shuffled and dealt to the streams.
    Within a run the recurrent state is carried from clip to clip; ``reset`` marks a run's first
    clip. Streams are cut to the shortest one (the few clips left over differ every epoch).
    """
    stride = clip - receptive + 1
    per_seq = [_windows(len(seq), clip, stride, int(rng.integers(0, stride))) for seq in seqs]
    # shorter runs when there are few clips, so that every stream gets some
    run_windows = max(1, min(run_windows, sum(map(len, per_seq)) // batch))
    runs: list[tuple[int, list[int]]] = []
    for i, starts in enumerate(per_seq):
        runs += [(i, starts[j:j + run_windows]) for j in range(0, len(starts), run_windows)]
    order = rng.permutation(len(runs))
    streams: list[list[tuple[int, int, bool]]] = [[] for _ in range(batch)]
    for r in order:
        seq_i, starts = runs[r]
        target = min(range(batch), key=lambda b: len(streams[b]))
        streams[target] += [(seq_i, s, j == 0) for j, s in enumerate(starts)]
    steps = min(len(s) for s in streams)
    for t in range(steps):
        items = [streams[b][t] for b in range(batch)]
        frames = np.stack([seqs[i].frames[s:s + clip] for i, s, _ in items])
        labels = np.stack([seqs[i].labels[s:s + clip] for i, s, _ in items])
        fed = (None if all(seqs[i].feedback is None for i, _, _ in items) else
               np.stack([seqs[i].fed_back[s:s + clip] for i, s, _ in items]))
        yield ClipBatch(frames, labels, np.array([r for _, _, r in items]), fed)
