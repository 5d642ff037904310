"""The run folder: everything one ``invehicle run`` saw and did, written so a kill loses little.

    runs/<UTC time>-<vehicle>/
      run.toml           command line, profile, checkpoint hash, calibration as loaded (once)
      bus.log            candump -L: every frame received (R) and every command sent (T)
      frames.csv         one row per camera frame (:data:`FRAME_COLUMNS`)
      commands.csv       one row per commander tick (:data:`COMMAND_COLUMNS`)
      transitions.jsonl  one engage-state transition per line, flushed at once
      summary.json       counts and figures, replaced atomically every second and at exit

One writer thread owns every file; the other threads hand it rows through an unbounded
``queue.SimpleQueue`` (rows are small, and a producer must never block on disk). Files are
append-only and flushed every ``flush_s`` (0.5 s), so after SIGKILL every file holds all but
the last half second or so of rows and at most one torn last line; ``summary.json`` is written
to a temporary file and renamed, so it is always a whole JSON document at most ``summary_s``
old. The OS keeps flushed data across a killed process; ``fsync`` (power loss) is not asked for.

A run folder belongs to one run: an existing folder that holds anything is refused, never
reused (opening its files for writing would empty an earlier run's records).
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import tomli_w

from ..bus.logio import log_writer
from ..errors import DataError

__all__ = ["FRAME_COLUMNS", "COMMAND_COLUMNS", "RunFolder", "new_run_dir", "write_json_atomic"]

log = logging.getLogger(__name__)

FRAME_COLUMNS = (
    "capture_ns", "seq", "t_frame", "t_received", "t_aligned", "t_model_start", "t_predicted",
    "state_angle", "state_rate", "state_speed", "state_accel", "state_torque",
    "state_age_max_ms", "pred_angle", "pred_speed", "pred_torque", "ready",
    "cmd_t", "cmd_enable", "cmd_angle_deg", "cmd_target_deg", "engage_state",
    "lat_receive_ms", "lat_align_ms", "lat_queue_ms", "lat_model_ms", "lat_to_prediction_ms",
    "lat_tick_ms",
    "lat_total_ms", "flags", "lat_share_ms",
)
COMMAND_COLUMNS = (
    "t", "t_sent", "enable", "angle_deg", "target_deg", "state", "failed", "lateness_ms",
    "sent", "prediction_t", "reader_t", "early_ms", "shift_ms", "trigger",
)
_STOP = object()


def new_run_dir(base: str | Path, vehicle: str, now: float | None = None) -> Path:
    """``base/<UTC time>-<vehicle>``, made now; a suffix keeps two runs in one second apart."""
    stamp = _dt.datetime.fromtimestamp(now or time.time(), _dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    base = Path(base)
    for k in range(1, 100):
        path = base / (f"{stamp}-{vehicle}" + (f"-{k}" if k > 1 else ""))
        try:
            path.mkdir(parents=True, exist_ok=False)
            return path
        except FileExistsError:
            continue
        except OSError as exc:
            raise DataError(f"run folder {path}: cannot create it: {exc}") from exc
    raise DataError(f"run folder {base}: too many runs named {stamp}-{vehicle}")


def _claim(root: Path) -> None:
    """Make ``root`` the new run's folder: absent or empty, never an earlier run's."""
    if root.exists() or root.is_symlink():
        if not root.is_dir():
            raise DataError(f"run folder {root}: exists and is not a folder")
        if any(root.iterdir()):
            raise DataError(f"run folder {root}: exists and is not empty; a run folder is "
                            "never reused (choose a new --out, or leave it out for a new one)")
        return
    try:
        root.mkdir(parents=True)
    except OSError as exc:
        raise DataError(f"run folder {root}: cannot create it: {exc.strerror or exc}") from exc


def write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` as JSON through a temporary file and a rename (never half a file)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_clean(data), indent=2, sort_keys=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _clean(value: Any) -> Any:
    """JSON has no NaN/inf: they become null (a summary must parse everywhere)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class _BusLogListener(can.Listener):
    """Hands received frames to the writer (on the Notifier thread: one queue put each).

    ``sent`` holds the (ID, data) of recent commands: buses that loop a sender's own frames
    back (udp_multicast) would otherwise log every command twice, once as received.
    """

    def __init__(self, folder: RunFolder) -> None:
        self.folder = folder

    def on_message_received(self, msg: can.Message) -> None:
        self.folder.received(msg)


class RunFolder:
    """The writer thread and its files; see the module docstring.

    ``summary``: a callable returning the current summary dict, called on the writer thread
    every ``summary_s``; ``channel``: the channel name written into bus.log (the profile's
    vehicle bus, so the log decodes like a recording).
    """

    def __init__(self, root: str | Path, *, summary: Callable[[], dict] | None = None,
                 channel: str = "can0", flush_s: float = 0.5, summary_s: float = 1.0) -> None:
        self.root = Path(root)
        _claim(self.root)
        self.summary_fn = summary
        self.channel = channel
        self.flush_s, self.summary_s = flush_s, summary_s
        self.counts = {"frames": 0, "commands": 0, "transitions": 0, "bus_rx": 0, "bus_tx": 0,
                       "bus_echo": 0, "summary_writes": 0, "summary_errors": 0}
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._sent_lock = threading.Lock()
        self._sent: dict[tuple[int, bytes], int] = {}
        self._thread: threading.Thread | None = None
        self._files: dict[str, Any] = {}
        self._csv: dict[str, Any] = {}
        self._bus_writer: can.Listener | None = None
        self.listener = _BusLogListener(self)

    @property
    def summary_path(self) -> Path:
        return self.root / "summary.json"

    # -- producers (any thread) --------------------------------------------------------------
    def frame(self, row: dict) -> None:
        self._queue.put(("frame", row))

    def command(self, row: dict, msg: can.Message | None) -> None:
        if msg is not None:
            key = (msg.arbitration_id, bytes(msg.data))
            with self._sent_lock:
                self._sent[key] = self._sent.get(key, 0) + 1
                if len(self._sent) > 256:  # echoes come within milliseconds
                    self._sent.pop(next(iter(self._sent)))
        self._queue.put(("command", (row, msg)))

    def transition(self, record: dict) -> None:
        self._queue.put(("transition", record))

    def received(self, msg: can.Message) -> None:
        key = (msg.arbitration_id, bytes(msg.data or b""))
        with self._sent_lock:
            left = self._sent.get(key, 0)
            if left:
                self._sent[key] = left - 1
        if left:
            self._queue.put(("echo", None))
        else:
            self._queue.put(("rx", msg))

    def write_run_toml(self, info: dict) -> Path:
        path = self.root / "run.toml"
        path.write_text(tomli_w.dumps(_toml_safe(info)), encoding="utf-8")
        return path

    # -- the writer thread -------------------------------------------------------------------
    def start(self) -> RunFolder:
        if self._thread is not None:
            raise RuntimeError("run folder already started")
        self._open()
        self._thread = threading.Thread(target=self._run, name="run-writer", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued and close every file (the summary stays writable)."""
        if self._thread is not None:
            self._queue.put((_STOP, None))
            self._thread.join(timeout)
            self._thread = None
        self.summary_fn = None
        for fh in self._files.values():
            fh.close()
        if self._bus_writer is not None:
            self._bus_writer.stop()
        self._files.clear()

    def _open(self) -> None:
        for name, columns in (("frames", FRAME_COLUMNS), ("commands", COMMAND_COLUMNS)):
            fh = open(self.root / f"{name}.csv", "w", newline="", encoding="utf-8")  # noqa: SIM115
            self._files[name] = fh
            self._csv[name] = csv.writer(fh)
            self._csv[name].writerow(columns)
        self._files["transitions"] = open(self.root / "transitions.jsonl", "w",  # noqa: SIM115
                                          encoding="utf-8")
        self._bus_writer = log_writer(self.root / "bus.log")

    def _run(self) -> None:
        next_flush = next_summary = time.monotonic()
        while True:
            try:
                kind, item = self._queue.get(timeout=0.1)
            except queue.Empty:
                kind, item = None, None
            if kind is _STOP:
                self._drain()
                self._flush()
                return
            if kind is not None:
                self._handle(kind, item)
            now = time.monotonic()
            if now >= next_flush:
                self._flush()
                next_flush = now + self.flush_s
            if now >= next_summary and self.summary_fn is not None:
                self._periodic_summary()
                next_summary = now + self.summary_s

    def _drain(self) -> None:
        while True:
            try:
                kind, item = self._queue.get_nowait()
            except queue.Empty:
                return
            if kind is not _STOP:
                self._handle(kind, item)

    def _handle(self, kind: str, item: Any) -> None:
        try:
            getattr(self, f"_write_{kind}")(item)
        except (OSError, ValueError) as exc:  # a full disk: say so, keep the car safe
            self.counts.setdefault("write_errors", 0)
            self.counts["write_errors"] += 1
            if self.counts["write_errors"] <= 3:
                log.error("run folder %s: cannot write %s: %s", self.root, kind, exc)

    def _write_frame(self, row: dict) -> None:
        self._csv["frames"].writerow([_cell(row.get(c)) for c in FRAME_COLUMNS])
        self.counts["frames"] += 1

    def _write_command(self, item: tuple[dict, can.Message | None]) -> None:
        row, msg = item
        self._csv["commands"].writerow([_cell(row.get(c)) for c in COMMAND_COLUMNS])
        self.counts["commands"] += 1
        if msg is not None:
            self._log_frame(msg, rx=False)
            self.counts["bus_tx"] += 1

    def _write_transition(self, record: dict) -> None:
        fh = self._files["transitions"]
        fh.write(json.dumps(_clean(record)) + "\n")
        fh.flush()  # rare and the most important: at once
        self.counts["transitions"] += 1

    def _write_rx(self, msg: can.Message) -> None:
        self._log_frame(msg, rx=True)
        self.counts["bus_rx"] += 1

    def _write_echo(self, _item: None) -> None:
        self.counts["bus_echo"] += 1

    def _log_frame(self, msg: can.Message, rx: bool) -> None:
        copy = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, data=msg.data,
                           is_remote_frame=msg.is_remote_frame,
                           is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
                           channel=self.channel, is_rx=rx, dlc=msg.dlc)
        if self._bus_writer is not None:
            self._bus_writer.on_message_received(copy)

    def _flush(self) -> None:
        for fh in self._files.values():
            fh.flush()
        file = getattr(self._bus_writer, "file", None)
        if file is not None:
            file.flush()

    def _periodic_summary(self) -> None:
        try:
            self._write_summary(self.summary_fn())  # type: ignore[misc]
        except Exception:  # a racing counter must not stop the writer; next second retries
            self.counts["summary_errors"] += 1
            if self.counts["summary_errors"] <= 3:
                log.exception("run folder: periodic summary failed")

    def write_summary(self, summary: dict) -> None:
        """Replace summary.json now (after :meth:`close`: the final one)."""
        self._write_summary(summary)

    def _write_summary(self, summary: dict) -> None:
        write_json_atomic(self.summary_path, {**summary, "run_folder": self.writer_stats()})
        self.counts["summary_writes"] += 1

    def writer_stats(self) -> dict:
        return {"path": str(self.root), **self.counts}


def _cell(value: Any) -> Any:
    """One CSV cell: empty for None, 0/1 for bools, timestamps with microseconds."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)  # nan, inf, -inf: what csv readers and numpy parse back
        return f"{value:.6f}" if abs(value) >= 1e5 else f"{value:.6g}"
    return value


def _toml_safe(value: Any) -> Any:
    """TOML has no null: drop None values, stringify what it cannot hold."""
    if isinstance(value, dict):
        return {str(k): _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_toml_safe(v) for v in value if v is not None]
    if isinstance(value, (str, int, float, bool)):
        return value
    return str(value)
