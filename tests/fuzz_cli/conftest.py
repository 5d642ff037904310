"""The world of good inputs the CLI fuzz cases spoil (built once per session)."""

from __future__ import annotations

import pytest

from .world import World, build_world


@pytest.fixture(scope="session")
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    return build_world(tmp_path_factory.mktemp("fuzz_world"))


@pytest.fixture()
def case_dir(tmp_path_factory: pytest.TempPathFactory):
    """A fresh folder per case, removed afterwards (pytest's tmp_path keeps every one and
    costs more than most of these cases)."""
    import shutil
    import tempfile
    from pathlib import Path

    base = tmp_path_factory.getbasetemp() / "cases"
    base.mkdir(exist_ok=True)
    path = Path(tempfile.mkdtemp(dir=base))
    yield path
    shutil.rmtree(path, ignore_errors=True)
