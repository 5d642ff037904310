"""A run folder belongs to one run: an earlier run's folder is refused, never reopened (its
files would be truncated: transitions.jsonl was emptied by ``run --out`` on an old folder)."""

from __future__ import annotations

import pytest

from invehicle.errors import DataError
from invehicle.runtime.runfolder import RunFolder


def test_a_used_run_folder_is_refused_and_left_as_it_was(tmp_path):
    old = tmp_path / "run"
    old.mkdir()
    (old / "transitions.jsonl").write_text('{"to": "engaged"}\n')
    with pytest.raises(DataError, match="not empty; a run folder is never reused"):
        RunFolder(old)
    assert (old / "transitions.jsonl").read_text() == '{"to": "engaged"}\n'


def test_a_file_is_no_run_folder_and_an_empty_folder_is_taken(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(DataError, match="not a folder"):
        RunFolder(tmp_path / "f")
    (tmp_path / "empty").mkdir()
    folder = RunFolder(tmp_path / "empty").start()
    folder.close()
    assert (tmp_path / "empty" / "transitions.jsonl").exists()
    RunFolder(tmp_path / "new" / "deeper")  # made with its parents
    assert (tmp_path / "new" / "deeper").is_dir()
