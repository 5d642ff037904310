"""Every bad input to run, replay DRIVE and demo is one line and exit status 2 (subprocesses).

No marker: these do not drive anything; they sit with the HIL tests because they test the
same commands' front doors.
"""

from __future__ import annotations

import subprocess

import pytest

from .helpers import cli


def _run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(cli(*args), capture_output=True, text=True, timeout=120, cwd=cwd)


def _one_line_error(proc: subprocess.CompletedProcess, text: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert text in lines[0], lines[0]


@pytest.mark.parametrize(("args", "text"), [
    (("--camera", "zmq:tcp://127.0.0.1:1", "--checkpoint", "/nonexistent.pt"),
     "checkpoint not found"),
    (("--camera", "webcam:0", "--checkpoint", "x.pt"), "expected SCHEME:TARGET"),
    (("--camera", "zmq:tcp://127.0.0.1:1", "--checkpoint", "x.pt", "--bus", "nosuch:x"),
     "unknown python-can interface"),
    (("--camera", "zmq:tcp://127.0.0.1:1", "--checkpoint", "x.pt", "--vehicle", "nosuch"),
     "nosuch"),
])
def test_run_rejects_bad_inputs_in_one_line(args, text):
    _one_line_error(_run("run", *args), text)


def test_run_rejects_a_file_that_is_not_a_checkpoint(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    _one_line_error(_run("run", "--camera", "zmq:tcp://127.0.0.1:1", "--checkpoint", str(junk),
                         "--bus", "virtual:x"), "not a readable PyTorch checkpoint")


def test_replay_of_a_drive_needs_a_camera_stream(tmp_path):
    _one_line_error(_run("replay", str(tmp_path), "--bus", "virtual:x"), "--camera-out")


def test_demo_without_the_released_model_says_so(tmp_path):
    proc = subprocess.run(cli("demo"), capture_output=True, text=True, timeout=120,
                          env={"INVEHICLE_HOME": str(tmp_path), "PATH": "/usr/bin:/bin"})
    _one_line_error(proc, "deep_steering_sim.pt: checkpoint not found")
