"""Reading a run folder back: rows, the bus's own angle, RMSE, and the plots.

Everything here works from the files alone, so it runs at the end of a run, after a SIGKILL,
or on a run folder copied elsewhere. A torn last CSV line (the kill came mid-write) is skipped
and counted, never raised.

The bus angle is the steering angle the car reported (SteerReport1 for dbw), decoded from
``bus.log`` with the same validator and field rules as live, then filtered and smoothed with
past and future samples (:class:`~invehicle.sync.OfflineTrack`), and read at each frame's
capture time. In a replay that is the recorded human's angle, so the RMSE figures are the
model's open-loop error; in closed loop the wheel follows the commands, so they measure
tracking, not the model.
"""

from __future__ import annotations

import csv
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..sync import OfflineTrack
from ..vehicle.profile import VehicleProfile
from ..vehicle.stream import StateStream, decode_log

__all__ = ["Table", "read_table", "bus_angles", "angle_vs_bus", "plot_angles"]

log = logging.getLogger(__name__)


@dataclass
class Table:
    """Columns of a run-folder CSV as float arrays (NaN where empty); ``torn`` rows skipped."""

    columns: dict[str, np.ndarray] = field(default_factory=dict)
    text: dict[str, list[str]] = field(default_factory=dict)
    rows: int = 0
    torn: int = 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def read_table(path: str | Path, text_columns: tuple[str, ...] = ()) -> Table:
    """A CSV written by the run folder; rows with the wrong field count are counted torn."""
    table = Table()
    path = Path(path)
    if not path.is_file():
        return table
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return table
        data: list[list[str]] = []
        for row in reader:
            if len(row) != len(header):
                table.torn += 1
                continue
            data.append(row)
    table.rows = len(data)
    for i, name in enumerate(header):
        cells = [row[i] for row in data]
        if name in text_columns:
            table.text[name] = cells
        else:
            table.columns[name] = np.array([_number(c) for c in cells], dtype=float)
    return table


def _number(cell: str) -> float:
    try:
        return float(cell) if cell else math.nan
    except ValueError:
        return math.nan


def bus_angles(run_dir: str | Path, profile: VehicleProfile) -> tuple[np.ndarray, np.ndarray,
                                                                        OfflineTrack | None]:
    """Raw (t, angle rad) samples the bus carried, and the smoothed track over them."""
    stream = StateStream(profile, channels=None)
    updates, times, angles = [], [], []
    path = Path(run_dir) / "bus.log"
    if not path.is_file():
        return np.array([]), np.array([]), None
    for msg, _verdict, fields in decode_log(path, stream):
        if not msg.is_rx:
            continue  # our own commands
        for update in fields:
            if update.field == "angle":  # the track needs nothing else (and smooths faster)
                updates.append(update)
                times.append(update.t)
                angles.append(update.value)
    track = OfflineTrack.from_updates(updates) if len(times) >= 2 else None
    return np.asarray(times), np.asarray(angles), track


def angle_vs_bus(run_dir: str | Path, profile: VehicleProfile) -> dict:
    """RMSE (rad) of the prediction and of the engaged command against the bus angle at each
    frame's capture time, with the all-zero baseline over the same frames."""
    frames = read_table(Path(run_dir) / "frames.csv")
    _, _, track = bus_angles(run_dir, profile)
    if track is None or not frames.rows:
        return {"frames": 0, "note": "no bus angle or no frames"}
    t = frames["t_frame"]
    truth = np.array([_angle(track, x) for x in t])
    pred = frames["pred_angle"]
    cmd = np.radians(frames["cmd_angle_deg"])
    engaged = frames["cmd_enable"] == 1
    out = {"frames": int(np.isfinite(truth).sum()), "torn_rows": frames.torn}
    out["prediction"] = _rmse(pred, truth, np.isfinite(pred))
    out["command_engaged"] = _rmse(cmd, truth, engaged & np.isfinite(cmd))
    out["zero_baseline"] = _rmse(np.zeros_like(truth), truth, np.isfinite(pred))
    return out


def _angle(track: OfflineTrack, t: float) -> float:
    if not math.isfinite(t):
        return math.nan
    state = track.state_at(t)
    return math.nan if state is None else state.angle


def _rmse(values: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> dict:
    ok = mask & np.isfinite(truth) & np.isfinite(values)
    if not ok.any():
        return {"n": 0, "rmse_rad": None, "rmse_deg": None}
    rmse = float(np.sqrt(np.mean((values[ok] - truth[ok]) ** 2)))
    return {"n": int(ok.sum()), "rmse_rad": round(rmse, 5), "rmse_deg": round(math.degrees(rmse), 3)}


def plot_angles(run_dir: str | Path, out: str | Path, profile: VehicleProfile,
                title: str = "") -> Path:
    """Commanded vs measured steering-wheel angle over time, engaged stretches shaded."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    run_dir, out = Path(run_dir), Path(out)
    cmds = read_table(run_dir / "commands.csv")
    frames = read_table(run_dir / "frames.csv")
    t_bus, a_bus, _ = bus_angles(run_dir, profile)
    t0 = _first(cmds, t_bus)
    fig = Figure(figsize=(11, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    if len(t_bus):
        ax.plot(t_bus - t0, np.degrees(a_bus), color="0.35", lw=1.0, label="measured (bus)")
    if frames.rows and "pred_angle" in frames.columns:
        ax.plot(frames["t_frame"] - t0, np.degrees(frames["pred_angle"]), ".", ms=1.5,
                color="tab:blue", alpha=0.5, label="model prediction")
    if cmds.rows:
        t, on = cmds["t_sent"] - t0, cmds["enable"] == 1
        ax.plot(t, np.where(on, cmds["angle_deg"], np.nan), color="tab:red", lw=1.2,
                zorder=3, label="commanded (enable=1; shaded: engaged)")
        _shade(ax, t, on)
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("steering-wheel angle (deg)")
    ax.set_title(title or f"{run_dir.name}: commanded vs measured angle")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    return out


def _first(cmds: Table, t_bus: np.ndarray) -> float:
    starts = [float(np.nanmin(cmds["t_sent"]))] if cmds.rows else []
    starts += [float(t_bus.min())] if len(t_bus) else []
    return min(starts) if starts else 0.0


def _shade(ax, t: np.ndarray, on: np.ndarray) -> None:
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[start], t[stop - 1], color="tab:green", alpha=0.08, lw=0)
