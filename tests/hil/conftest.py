"""Fixtures of the HIL tests: the model that drives, and the measurements' summary lines.

The model is the released one (models/deep_steering_sim.pt) when it exists. Until the model
work releases it, a stand-in is trained here, once per session, with the real tools: a
30-second generated drive (``invehicle sim generate``, seed 1001) and two epochs of
``invehicle train --preset cpu --feedback measured``. It steers badly, which these tests do
not judge: they test the runtime around it (timing, faults, files), not the model.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from invehicle.paths import models_dir

from .helpers import cli

RELEASED = models_dir() / "deep_steering_sim.pt"
LINES: list[str] = []


def pytest_terminal_summary(terminalreporter) -> None:
    if LINES:
        terminalreporter.section("HIL measurements")
        for line in LINES:
            terminalreporter.write_line(line)


def note(line: str) -> None:
    """A line for the terminal summary (fault latencies, what the model was)."""
    LINES.append(line)
    print(line)


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory) -> Path:
    if RELEASED.is_file():
        note(f"model: released {RELEASED}")
        return RELEASED
    tmp = tmp_path_factory.mktemp("standin")
    drive, out = tmp / "drive", tmp / "train"
    for cmd in (cli("sim", "generate", "-o", str(drive), "--minutes", "0.5", "--seed", "1001",
                    "--size", "320x240", "-q"),
                cli("train", "--data", f"drive:{drive}", "-o", str(out), "--preset", "cpu",
                    "--feedback", "measured", "--epochs", "2", "--threads", "1")):
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stderr[-3000:]
    note(f"model: {RELEASED.name} not released yet; stand-in trained for these tests "
         f"(30 s drive, 2 epochs, cpu preset)")
    return out / "best.pt"
