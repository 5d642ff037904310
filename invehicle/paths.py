"""Where the project's data folders (dbc/, calib/, models/) are.

They live beside the package in the checkout (the Makefile installs it editable), so the
default is the package's parent folder; ``INVEHICLE_HOME`` points elsewhere for other layouts.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["project_root", "dbc_dir", "calib_dir", "models_dir", "shared_data_dir"]


def project_root() -> Path:
    env = os.environ.get("INVEHICLE_HOME")
    return Path(env) if env else Path(__file__).resolve().parent.parent


def dbc_dir() -> Path:
    return project_root() / "dbc"


def calib_dir() -> Path:
    return project_root() / "calib"


def models_dir() -> Path:
    return project_root() / "models"


def shared_data_dir() -> Path:
    """``../shared/data`` beside the checkout (read-only real data; may be absent)."""
    env = os.environ.get("INVEHICLE_SHARED_DATA")
    return Path(env) if env else project_root().parent / "shared" / "data"
