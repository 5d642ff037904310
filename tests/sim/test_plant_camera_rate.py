"""The plant's camera rate (``sim run --camera-fps``): frames on the simulated 100 Hz ticks.

In process, on a python-can virtual bus, with the simulated clock handed to ``Plant.tick`` as the
lock-step evaluator does: what is judged holds at any speed.
"""

from __future__ import annotations

from itertools import pairwise

import can
import pytest

from invehicle.camera.calib import load_camera_calib
from invehicle.sim.plant import CAMERA_FPS, Plant, PlantConfig
from invehicle.sim.report import RunLog
from invehicle.sim.world import SIM_DT


class _Frames:
    """Keeps what the plant publishes (a FramePublisher's place)."""

    def __init__(self) -> None:
        self.frames = []

    def publish(self, frame) -> None:
        self.frames.append(frame)


@pytest.mark.parametrize("fps", CAMERA_FPS)
def test_the_plant_streams_at_its_camera_rate_with_consecutive_numbers(fps: int) -> None:
    bus = can.Bus(interface="virtual", channel=f"camera-rate-{fps}")
    try:
        calib = load_camera_calib().scaled(64, 48)
        camera = _Frames()
        plant = Plant(PlantConfig(seed=3, duration_s=5.0, calib=calib, camera_fps=fps), bus,
                      camera=camera, clock=lambda: t)
        runlog = RunLog(started=0.0)
        ticks = 200  # 2 s of simulated time
        for k in range(ticks):
            t = 1000.0 + k * SIM_DT
            plant.tick(k, t, runlog)
    finally:
        bus.shutdown()
    frames = camera.frames
    assert len(frames) == ticks * SIM_DT * fps  # 40, 20 or 10 frames
    assert [f.seq for f in frames] == list(range(len(frames)))
    gaps = {round((b.capture_ns - a.capture_ns) / 1e9, 6) for a, b in pairwise(frames)}
    assert gaps == {round(1.0 / fps, 6)}
    assert all(f.image.shape == (48, 64, 3) for f in frames)
    assert plant.report(runlog, 1002.0)["camera_fps"] == fps


@pytest.mark.parametrize("fps", [0, 7, 25, 100])
def test_a_camera_rate_that_is_not_a_whole_number_of_ticks_is_refused(fps: int) -> None:
    with pytest.raises(ValueError, match="camera_fps"):
        PlantConfig(seed=1, duration_s=1.0, calib=load_camera_calib(), camera_fps=fps)
