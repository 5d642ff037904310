"""Pictures of a drive for people: a contact sheet of frames and a top-down map.

The contact sheet is a grid of frames taken evenly over the drive, each captioned with its
time, speed and steering angle; the map draws the road (edges, tunnels) and the driven path
with matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from .scene import Scene

__all__ = ["sheet_indices", "TunnelMoments", "contact_sheet", "write_map"]


def sheet_indices(n_frames: int, count: int = 16) -> list[int]:
    """``count`` frame indices spread evenly over a drive of ``n_frames`` (first and last in)."""
    if n_frames <= 0:
        return []
    if n_frames <= count:
        return list(range(n_frames))
    return sorted({int(round(i * (n_frames - 1) / (count - 1))) for i in range(count)})


class TunnelMoments:
    """Moments worth a look besides the evenly spaced frames: approaching, inside and
    leaving the first tunnel, and passing under the first underpass (where exposure and
    lighting change fastest); whichever of them the drive reaches."""

    def __init__(self, scene: Scene) -> None:
        marks: list[float] = []
        tunnels = [t for t in scene.tunnels if t.kind == "tunnel"][:1]
        unders = [t for t in scene.tunnels if t.kind == "underpass"][:1]
        for t in tunnels:
            marks += [t.s0 - 35.0, t.s0 + 40.0, t.s1 - 20.0, t.s1 + 12.0]
        for t in unders:
            marks += [t.s0 - 30.0, t.s0 + 4.0]
        self.marks = sorted(m for m in marks if m > 0)
        self.next = 0

    def due(self, s_cam: float) -> bool:
        """True once for each mark, at the first frame whose camera has passed it."""
        if self.next < len(self.marks) and s_cam >= self.marks[self.next]:
            while self.next < len(self.marks) and s_cam >= self.marks[self.next]:
                self.next += 1
            return True
        return False


def contact_sheet(tiles: Sequence[tuple[np.ndarray, str]], columns: int = 4,
                  tile_width: int = 320) -> np.ndarray:
    """A BGR grid of ``(image, caption)`` tiles, each scaled to ``tile_width``."""
    if not tiles:
        return np.zeros((1, 1, 3), np.uint8)
    h0, w0 = tiles[0][0].shape[:2]
    tile_h = int(round(h0 * tile_width / w0))
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.full((rows * (tile_h + 2) + 2, columns * (tile_width + 2) + 2, 3), 24, np.uint8)
    for k, (image, caption) in enumerate(tiles):
        tile = cv2.resize(image, (tile_width, tile_h), interpolation=cv2.INTER_AREA)
        cv2.rectangle(tile, (0, tile_h - 18), (tile_width, tile_h), (0, 0, 0), -1)
        cv2.putText(tile, caption, (5, tile_h - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (235, 235, 235), 1, cv2.LINE_AA)
        r, c = divmod(k, columns)
        y, x = 2 + r * (tile_h + 2), 2 + c * (tile_width + 2)
        sheet[y:y + tile_h, x:x + tile_width] = tile
    return sheet


def write_map(path: Path, scene: Scene, path_x: np.ndarray, path_y: np.ndarray,
              s_end: float) -> None:
    """Top-down map up to arc length ``s_end``: road edges (grey), tunnels and underpasses
    (black), the driven path (red), its start (green). Uses matplotlib's object API with the
    Agg canvas, so no global pyplot state is touched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    road, lay = scene.road, scene.layout
    end = min(road.length, s_end + 100.0)
    s = road.s[road.s <= end]
    fig = Figure(figsize=(8, 8), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for d in (lay.right_edge, lay.left_edge):
        x, y = road.to_world(s, np.full_like(s, d))
        ax.plot(x, y, color="0.55", linewidth=0.8)
    labelled: set[str] = set()
    for tunnel in scene.tunnels:
        if tunnel.s0 > end:
            continue
        ts = np.linspace(tunnel.s0, tunnel.s1, 20)
        x, y = road.to_world(ts, np.zeros_like(ts))
        ax.plot(x, y, color="black" if tunnel.kind == "tunnel" else "tab:blue", linewidth=4,
                solid_capstyle="butt", label=None if tunnel.kind in labelled else tunnel.kind)
        labelled.add(tunnel.kind)
    ax.plot(path_x, path_y, color="tab:red", linewidth=1.0, label="driven path")
    if len(path_x):
        ax.plot(path_x[0], path_y[0], "o", color="tab:green", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"seed {scene.seed}: {lay.lanes_ours}+{lay.lanes_oncoming} lanes, "
                 f"{len([t for t in scene.tunnels if t.s0 < end])} tunnels/underpasses")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
