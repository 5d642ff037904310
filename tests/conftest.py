"""Fixtures shared by every test folder: where the real data is, and skipping without it."""

from __future__ import annotations

from pathlib import Path

import pytest

from invehicle.paths import project_root, shared_data_dir

REPO = project_root()


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


def _shared(name: str) -> Path:
    path = shared_data_dir() / name
    if not path.exists():
        pytest.skip(f"real data {path} is absent (it lives in ../shared/data beside the checkout)")
    return path


@pytest.fixture(scope="session")
def rav4_dir() -> Path:
    """../shared/data/comma2k19-rav4: one minute of real Toyota CAN traffic and its DBC."""
    return _shared("comma2k19-rav4")


@pytest.fixture(scope="session")
def rav4_log(rav4_dir: Path) -> Path:
    return rav4_dir / "can.log.gz"


@pytest.fixture(scope="session")
def hmb3_dir() -> Path:
    """../shared/data/udacity-hmb3: 3,930 real frames (320x240) with steering angles."""
    return _shared("udacity-hmb3")
