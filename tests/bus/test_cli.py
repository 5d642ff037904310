"""The bus commands as a user runs them: dump, decode, record, replay, demo (subprocesses)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.logio import LogReader
from invehicle.bus.spec import open_bus

from .helpers import EXCERPT

CANDUMP = re.compile(r"^\((\d+\.\d{6})\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]*)( T)?  (.*)$")


def invehicle(*args: str, env: dict | None = None, timeout: float = 120,
              check: bool = False) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "invehicle.cli", *args], capture_output=True,
                          text=True, timeout=timeout, check=check,
                          env={**os.environ, **(env or {})})


def test_dump_log_prints_candump_lines_signals_and_verdicts():
    proc = invehicle("dump", "--log", str(EXCERPT), "--vehicle", "toyota_rav4",
                     "--message", "STEERING_LKA", "--id", "25", check=True)
    lines = proc.stdout.splitlines()
    assert len(lines) == 400 + 332
    parsed = [CANDUMP.match(line) for line in lines]
    assert all(parsed), [line for line, m in zip(lines, parsed, strict=True) if not m][:3]
    lka = [m for m in parsed if m.group(3) == "2E4"]
    assert all(m.group(5) == " T" for m in lka)  # sent by the device
    verdicts = [m.group(6).rsplit("  ", 1)[1] for m in lka]
    assert verdicts.count("ok") == 398
    assert sum(v.startswith("bad_counter (reordered") for v in verdicts) == 2
    angle = next(m.group(6) for m in parsed if m.group(3) == "025")
    assert re.match(r"STEER_ANGLE_SENSOR STEER_ANGLE=\S+ deg STEER_FRACTION=\S+ deg "
                    r"STEER_RATE=\S+ deg/s  ok$", angle)
    assert "9036 frames, 732 shown; accepted 3061 frames" in proc.stderr
    assert "bad_counter 2" in proc.stderr and "anomalies: reordered 2" in proc.stderr


def test_dump_shows_why_a_frame_failed(tmp_path):
    log = tmp_path / "bad.log"
    log.write_text("(1.000000) can0 2E4#BE000000A8 T\n(1.010000) can0 7FF#00\n"
                   "(1.020000) can0 2E4#BE0000 T\n")
    proc = invehicle("dump", "--log", str(log), "--vehicle", "toyota_rav4", check=True)
    out = proc.stdout.splitlines()
    assert out[0].endswith("STEERING_LKA SET_ME_1=1 COUNTER=31 STEER_REQUEST=0 "
                           "STEER_TORQUE_CMD=0 LKA_STATE=0 CHECKSUM=168  bad_crc")
    assert out[1].endswith("7FF#00  unknown_id")
    assert out[2].endswith("bad_dlc (3 bytes, DBC says 5)")


def test_dump_live_bus_reads_for_a_duration(dbw, mcast_group):
    dump = subprocess.Popen([sys.executable, "-m", "invehicle.cli", "dump", "--bus",
                             mcast_group, "--duration", "4", "--message", "VehicleVelocity"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    encoder = FrameEncoder(dbw.codec())
    filler = FrameEncoder(dbw.codec())
    sent = 0
    with open_bus(mcast_group) as bus:
        # send until dump ends by its own --duration, however long it took to start (a loaded
        # machine starts python slowly): the cap only stops a dump that never ends
        cap = time.monotonic() + 120
        while time.monotonic() < cap and dump.poll() is None:
            bus.send(encoder.frame("VehicleVelocity", {"VEH_VEL_BRK": 36.0,
                                                       "VEH_VEL_PRPL": (sent % 30000) / 100,
                                                       "DIR_SRC": 0}))
            sent += 1
            bus.send(filler.frame("SteerCmd", {"CMD_ANGLE": 1.0, "CMD_TYPE": 2, "ENABLE": 0,
                                               "CLEAR": 0, "IGNORE": 0, "RATE_LIMIT": 0,
                                               "ACCEL_LIMIT": 0}))
            time.sleep(0.02)
        ended_by_itself = dump.poll() is not None
    out, err = dump.communicate(timeout=30)
    assert dump.returncode == 0 and ended_by_itself, err
    lines = out.splitlines()
    assert all(CANDUMP.match(line) for line in lines)
    assert all(" 107#" in line and "VEH_VEL_BRK=36.0 km/h" in line and line.endswith("  ok")
               for line in lines)
    assert "rejected: none" in err
    # it read for its duration: several frames, and every one sent between its first and its
    # last (a sequence number in VEH_VEL_PRPL), none lost; how many is a count of time
    seq = [round(float(re.search(r"VEH_VEL_PRPL=(\S+)", line)[1]) * 100) for line in lines]
    assert len(seq) >= 2 and seq == list(range(seq[0], seq[0] + len(seq))), (seq[:20], err)


def test_dump_and_decode_errors_are_one_line(tmp_path):
    cases = [
        (("dump", "--log", str(tmp_path / "absent.log")), "log file not found"),
        (("dump", "--log", str(EXCERPT), "--vehicle", "toyota_rav4", "--message", "STEERING"),
         "not in the profile's DBC"),
        (("dump", "--log", str(EXCERPT), "--follow"), "--follow and --duration read a live"),
        (("dump", "--bus", "nocan:0"), "unknown python-can interface"),
        (("dump", "--bus", "socketcan:vcan_absent7", "--duration", "1"),
         "vcan_absent7"),
        (("decode", str(EXCERPT), "--vehicle", "lincoln"), "'lincoln' not found"),
        (("decode", str(tmp_path)), "log file not found"),
    ]
    for args, text in cases:
        proc = invehicle(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"invehicle {args[0]}: error: "), \
            proc.stderr
        assert text in lines[0], lines[0]
    proc = invehicle("dump", "--log", str(EXCERPT), "--id", "xyz")
    assert proc.returncode == 2 and "not a hex frame ID" in proc.stderr


def test_dump_path_imports_neither_torch_nor_cv2():
    """The vcan VM emulates the CPU ~15x slower: dump must not pay for torch or OpenCV."""
    code = ("import sys; from invehicle.cli import main; "
            f"main(['dump', '--log', {str(EXCERPT)!r}, '--count', '1']); "
            "heavy = sorted(m for m in ('torch', 'cv2', 'onnxruntime', 'matplotlib') "
            "if m in sys.modules); print('HEAVY', heavy)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=True)
    assert "HEAVY []" in proc.stdout, proc.stdout


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_record_stops_cleanly_on_sigint_and_sigterm_with_a_valid_file(dbw, mcast_group, tmp_path,
                                                                      suffix):
    out = tmp_path / f"rec{suffix}"
    sig = signal.SIGINT if suffix == ".blf" else signal.SIGTERM
    rec = subprocess.Popen([sys.executable, "-m", "invehicle.cli", "record", "--bus",
                            mcast_group, "-o", str(out)], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not out.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    encoder = FrameEncoder(dbw.codec())
    with open_bus(mcast_group) as bus:
        for k in range(200):
            bus.send(encoder.frame("VehicleVelocity", {"VEH_VEL_BRK": k / 10, "VEH_VEL_PRPL": 0,
                                                       "DIR_SRC": 0}))
    time.sleep(0.5)
    rec.send_signal(sig)
    _, err = rec.communicate(timeout=30)
    assert rec.returncode == 0, err
    assert re.search(r"recorded 200 frames in [\d.]+ s to ", err), err
    reader = LogReader(out)
    got = list(reader)
    assert reader.problems == [] and len(got) == 200
    speeds = [dbw.db.decode_message(m.arbitration_id, bytes(m.data))["VEH_VEL_BRK"] for m in got]
    assert speeds == pytest.approx([k / 10 for k in range(200)])


def test_record_count_and_refusals(mcast_group, tmp_path):
    proc = invehicle("record", "--bus", mcast_group, "-o", str(tmp_path / "x.txt"))
    assert proc.returncode == 2 and "cannot write '.txt'" in proc.stderr
    proc = invehicle("record", "--bus", mcast_group, "-o", str(tmp_path / "x.log"),
                     "--duration", "0.5")
    assert proc.returncode == 0 and "recorded 0 frames" in proc.stderr
    assert (tmp_path / "x.log").read_text() == ""


def test_replay_command_plays_a_log_and_refuses_folders(tmp_path):
    short = tmp_path / "short.log"
    short.write_text("".join(f"({100 + k * 0.01:.6f}) can0 100#{k:02X}\n" for k in range(50)))
    proc = invehicle("replay", str(short), "--bus", "virtual:nobody", "--speed", "5", "-q")
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"replayed 50 frames in 0\.\d+ s \(1 pass\(es\), speed 5\)", proc.stderr)
    drive = tmp_path / "drive1"
    drive.mkdir()
    (drive / "drive.toml").write_text("")
    proc = invehicle("replay", str(drive), "--bus", "virtual:x")
    assert proc.returncode == 2
    assert "is a directory" in proc.stderr and str(drive / "can.log") in proc.stderr
    for args, text in (((str(short), "--map", "can0"), "BUSCHANNEL=LOGCHANNEL"),
                       ((str(short), "--speed", "0"), "must be positive"),
                       ((str(tmp_path / "none.log"),), "log file not found")):
        proc = invehicle("replay", *args, "--bus", "virtual:x")
        assert proc.returncode == 2 and text in proc.stderr, proc.stderr


def test_demo_summarises_the_real_log_even_without_shared_data():
    proc = invehicle("demo", "--log-summary", env={"INVEHICLE_SHARED_DATA": "/nonexistent"},
                     check=True)
    out = proc.stdout
    assert "tests/fixtures/rav4/can.log.gz: 9,036 frames over 4.0 s" in out
    assert re.search(r"STEERING_LKA\s+0x2E4\s+\d+\.\d Hz\s+398 frames", out)
    assert re.search(r"angle\s+[-+]\d+\.\d+ \.\.\s+[-+]\d+\.\d+ rad\s+332 updates", out)
    assert re.search(r"speed\s+\+\d+\.\d+ \.\.\s+\+\d+\.\d+ m/s\s+331 updates", out)
    assert "bad_counter          2" in out and out.count("reordered (counter") == 2


def test_import_errors_name_the_right_fix():
    """A missing third-party package names its pip distribution; a failed import inside
    invehicle itself (a circular import, a broken install) must not tell the user to
    'pip install invehicle.x', which does not exist."""
    from invehicle.cli import _import_problem

    missing = ModuleNotFoundError("No module named 'cv2'", name="cv2")
    assert _import_problem(missing).endswith("pip install opencv-python-headless")
    ours = ImportError("cannot import name 'X' from partially initialized module",
                       name="invehicle.sim.driver")
    line = _import_problem(ours)
    assert "pip install" not in line and "invehicle.sim.driver" in line and "bug" in line
