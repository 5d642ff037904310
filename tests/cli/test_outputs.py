"""invehicle/outputs.py: an output never replaces an input, an earlier file (without force),
or anything at all when the command fails half way."""

from __future__ import annotations

import os

import pytest

from invehicle.errors import ConfigError
from invehicle.outputs import atomic_open, atomic_path, check_output, check_output_folder


def test_an_output_that_is_an_input_is_refused_by_any_name(tmp_path):
    source = tmp_path / "in.log"
    source.write_text("frames")
    (tmp_path / "link.log").hardlink_to(source)
    (tmp_path / "sym.log").symlink_to(source)
    (tmp_path / "sub").mkdir()
    for name in ("in.log", "link.log", "sym.log", "sub/../in.log"):
        with pytest.raises(ConfigError, match="is also an input"):
            check_output(tmp_path / name, option="-o", inputs=[source], force=True)
    assert source.read_text() == "frames"


@pytest.mark.parametrize("setup, match", [
    ("file", "exists; pass --force to replace it"),
    ("folder", "is a folder"),
    ("below_a_file", "is a file, not a folder"),
])
def test_existing_files_folders_and_paths_below_a_file_are_refused(tmp_path, setup, match):
    out = tmp_path / "out.json"
    if setup == "file":
        out.write_text("earlier")
    elif setup == "folder":
        out.mkdir()
    else:
        (tmp_path / "f").write_text("x")
        out = tmp_path / "f" / "out.json"
    with pytest.raises(ConfigError, match=match) as info:
        check_output(out, option="--stats")
    assert "\n" not in str(info.value) and "--stats" in str(info.value)
    if setup == "file":
        assert check_output(out, option="--stats", force=True) == out
        with pytest.raises(ConfigError, match="choose another name"):
            check_output(out, option="-o", force_option=None)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "report.md"
    out.write_text("earlier")
    with pytest.raises(RuntimeError), atomic_open(out, force=True) as fh:
        fh.write("half a report")
        raise RuntimeError("the command failed")
    assert out.read_text() == "earlier"
    assert os.listdir(tmp_path) == ["report.md"]


def test_a_complete_write_replaces_only_with_force(tmp_path):
    out = tmp_path / "a.log.gz"
    with atomic_path(out) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".log.gz")  # suffixes kept
        tmp.write_bytes(b"new")
    assert out.read_bytes() == b"new"
    with pytest.raises(ConfigError, match="appeared while"), atomic_path(out) as tmp:
        tmp.write_bytes(b"newer")  # without force, an existing file is never replaced
    assert out.read_bytes() == b"new"
    with atomic_path(out, force=True) as tmp:
        tmp.write_bytes(b"newer")
    assert out.read_bytes() == b"newer" and os.listdir(tmp_path) == ["a.log.gz"]


def test_output_folders_must_be_new_or_empty(tmp_path):
    assert check_output_folder(tmp_path / "new", option="--out") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    check_output_folder(tmp_path / "empty", option="--out")
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "transitions.jsonl").write_text("{}\n")
    with pytest.raises(ConfigError, match="not empty"):
        check_output_folder(tmp_path / "used", option="--out")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        check_output_folder(tmp_path / "file", option="--out")
