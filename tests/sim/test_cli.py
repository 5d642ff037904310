"""`invehicle sim ...` argument handling: one-line errors, never tracebacks; and the bench."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _sim(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "invehicle.cli", "sim", *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, words", [
    (["generate", "-o", "X", "--minutes", "1", "--seed", "1", "--size", "640"], "WxH"),
    (["generate", "-o", "X", "--minutes", "0", "--seed", "1"], "positive"),
    (["generate", "-o", "X", "--minutes", "1", "--seed", "-3"], "seed"),
    (["run", "--bus", "nosuchbus:x", "--seed", "1"], "unknown python-can interface"),
    (["run", "--bus", "virtual:x", "--seed", "1", "--camera-out", "tcp://1.2.3.4:5"],
     "expected zmq:ENDPOINT"),
    (["controller", "--bus", "virtual:x", "--seed", "1", "--truth", "zmq:udp://x"],
     "endpoint must be"),
])
def test_bad_arguments_are_one_line_errors(args, words, tmp_path):
    result = _sim(*args)
    assert result.returncode == 2
    assert words in result.stderr
    assert "Traceback" not in result.stderr


def test_generate_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "junk.txt").write_text("x")
    result = _sim("generate", "-o", str(tmp_path), "--minutes", "0.05", "--seed", "1", "-q")
    assert result.returncode == 2
    assert "not empty" in result.stderr and "Traceback" not in result.stderr


def test_generate_command_line(tmp_path):
    out = tmp_path / "drive"
    result = _sim("generate", "-o", str(out), "--minutes", "0.05", "--seed", "4",
                  "--size", "160x120", "-q")
    assert result.returncode == 0, result.stderr
    assert "60 frames" in result.stderr
    assert len(list((out / "frames").glob("*.jpg"))) == 60
    assert "--seed 4" in (out / "drive.toml").read_text()


@pytest.mark.slow
def test_bench_reports_realtime_ratios_as_json():
    result = subprocess.run(
        [sys.executable, str(REPO / "tools/bench/sim.py"), "--frames", "20", "--repeats", "1",
         "--generate-s", "2", "--json"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    last = json.loads(result.stdout.strip().splitlines()[-1])
    for key in ("realtime_ratio_640x480", "realtime_ratio_320x240", "generate_fps_640x480"):
        assert last[key] > 0
    assert last["baseline_fps"] == 20.0
    assert "x real time" in result.stdout


def _instructions(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "tools/bench/render_instructions.py"),
                           *args], capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("args, words", [
    (("--frames", "0"), "--frames must be"),
    (("--sizes", "320by240"), "not WIDTHxHEIGHT"),
    (("--sizes", "8x8"), "16..4096"),
    (("--baseline-package", "no_such_package_here"), "--baseline-package"),
])
def test_instruction_bench_refuses_bad_arguments_in_one_line(args, words):
    result = _instructions(*args)
    if "valgrind is not installed" in result.stderr:
        pytest.skip("valgrind is not installed")
    assert result.returncode == 2
    assert words in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_instruction_bench_counts_a_frame_against_a_baseline():
    """Two renderers that are the same code count the same instructions per frame."""
    import shutil

    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed")
    result = _instructions("--frames", "2", "--sizes", "160x120", "--baseline-package",
                           "invehicle", "--json")
    assert result.returncode == 0, result.stderr
    row = json.loads(result.stdout.strip().splitlines()[-1])["rows"]["160x120"]
    assert row["invehicle"] > 1e6  # a frame is millions of instructions, not set-up noise
    assert abs(row["ratio"] - 1.0) < 0.002  # exact with ASLR off; setarch may be missing
    assert "old / now" in result.stdout
