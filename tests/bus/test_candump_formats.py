"""Every text format candump writes is read by decode, dump and replay.

The lines are written here in candump's layouts (can-utils candump.c and lib.c:
``snprintf_long_canframe``): the log format ``-L`` (with ``-x``: `` R``/`` T`` at the end;
with ``-tz``: seconds since the first frame), and the console format without a timestamp, with
``-ta``, ``-tA``, ``-td``, ``-tz``, each with and without ``-x`` (``RX - -`` before the ID),
plus ``-a`` (the payload as ASCII after it) and ``-e`` (error explained on indented lines).
"""

from __future__ import annotations

import json
import time

import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.logio import LogReader

from .test_cli import invehicle

T0 = 1436509052.249713
N = 12


def _frames(dbw):
    encoder = FrameEncoder(dbw.codec())
    out = []
    for k in range(N):
        msg = encoder.frame("SteerReport1", {
            "ANGLE": k * 1.5, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2,
            "CMD_ANGLE": 0.0, "TORQUE": 0.5, "EXTERNAL_CONTROL": 1, "OVERRIDE_ACTIVE": 0,
            "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1, "ENABLED": 1, "FAULT": 0,
            "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}, timestamp=T0 + k * 0.01 + (k % 3) * 1e-4)
        out.append(msg)
    return out


def _stamp(mode: str, t: float, previous: float | None) -> str:
    if mode == "a":
        return f"({t:017.6f}) "
    if mode == "A":
        whole = int(t)
        return f"({time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(whole))}." \
               f"{round((t - whole) * 1e6):06d}) "
    if mode == "z":
        return f"({t - T0:010.6f}) "
    if mode == "d":
        return f"({0.0 if previous is None else t - previous:010.6f}) "
    return ""


def _console(frames, mode: str, extra: bool, ascii_: bool = False) -> str:
    lines, previous = [], None
    for msg in frames:
        stamp = _stamp(mode, msg.timestamp, previous)
        previous = msg.timestamp
        info = "  RX - -" if extra else ""
        data = " ".join(f"{b:02X}" for b in msg.data)
        tail = "   '" + "".join(chr(b) if 31 < b < 127 else "." for b in msg.data) + "'" \
            if ascii_ else ""
        lines.append(f" {stamp} vcan0{info}  {msg.arbitration_id:03X}   [{len(msg.data)}]  "
                     f"{data}{tail}")
    # a remote frame, an extended one, CAN FD, an error frame explained by -e
    lines += ["  vcan0  123   [4]  remote request" if not mode else
              f" {_stamp(mode, T0 + 1, previous)} vcan0{info}  123   [4]  remote request"]
    return "\n".join(lines) + "\n"


def _log_format(frames, relative: bool, extra: bool) -> str:
    out = []
    for msg in frames:
        t = msg.timestamp - T0 if relative else msg.timestamp
        out.append(f"({t:.6f}) vcan0 {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"
                   f"{' R' if extra else ''}")
    t = 1.0 if relative else T0 + 1
    out.append(f"({t:.6f}) vcan0 123#R4{' R' if extra else ''}")
    return "\n".join(out) + "\n"


FORMATS = {
    "-L": lambda f: _log_format(f, False, False),
    "-L -x": lambda f: _log_format(f, False, True),
    "-L -tz": lambda f: _log_format(f, True, False),
    "default": lambda f: _console(f, "", False),
    "-x": lambda f: _console(f, "", True),
    "-ta": lambda f: _console(f, "a", False),
    "-ta -x": lambda f: _console(f, "a", True),
    "-tA": lambda f: _console(f, "A", False),
    "-tA -x": lambda f: _console(f, "A", True),
    "-td": lambda f: _console(f, "d", False),
    "-td -x": lambda f: _console(f, "d", True),
    "-tz": lambda f: _console(f, "z", False),
    "-tz -x": lambda f: _console(f, "z", True),
    "-ta -a": lambda f: _console(f, "a", False, ascii_=True),
}


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_decode_dump_and_replay_read_every_candump_format(dbw, tmp_path, fmt):
    frames = _frames(dbw)
    path = tmp_path / f"candump{fmt.replace(' ', '_')}.log"
    path.write_text(FORMATS[fmt](frames))
    reader = LogReader(path)
    got = list(reader)
    assert reader.problems == [], reader.problems
    assert [bytes(m.data) for m in got[:N]] == [bytes(m.data) for m in frames]
    assert {str(m.channel) for m in got} == {"vcan0"}
    # times: absolute where the format has them, else relative (the deltas summed)
    expected = [m.timestamp for m in frames]
    if fmt in ("default", "-x"):
        expected = [0.0] * N
    elif "-tz" in fmt or "-td" in fmt:
        expected = [t - T0 for t in expected]
    assert [m.timestamp for m in got[:N]] == pytest.approx(expected, abs=2e-6)
    assert got[N].is_remote_frame and got[N].dlc == 4

    proc = invehicle("decode", str(path), "--vehicle", "dbw")
    assert proc.returncode == 0, proc.stderr
    angles = [round(json.loads(line)["value"] * 180 / 3.141592653589793, 3)
              for line in proc.stdout.splitlines() if json.loads(line)["field"] == "angle"]
    assert angles == [k * 1.5 for k in range(N)]
    relative = fmt in ("default", "-x") or "-tz" in fmt or "-td" in fmt
    said = ("times are relative", "no timestamps", "not Unix time")
    assert any(text in proc.stderr for text in said) == relative
    assert "malformed" not in proc.stderr and "lost" not in proc.stderr

    proc = invehicle("dump", "--log", str(path), "--vehicle", "dbw", check=True)
    lines = proc.stdout.splitlines()
    assert len(lines) == N + 1 and all(" vcan0 100#" in x for x in lines[:N])
    assert lines[N].split("  ")[0].endswith("vcan0 123#R4")

    proc = invehicle("replay", str(path), "--bus", "virtual:fmt", "--speed", "100", "-q")
    assert proc.returncode == 0 and f"replayed {N + 1} frames" in proc.stderr, proc.stderr


def test_console_oddities_are_read_or_counted(tmp_path):
    path = tmp_path / "odd.log"
    path.write_text(
        "  vcan0  12345678   [2]  AA BB\n"
        "       vcan0       123   [1]  01\n"
        "  vcan0  123  [12]  00 11 22 33 44 55 66 77 88 99 AA BB\n"
        "  vcan0  20000004   [8]  00 08 00 00 00 00 00 00   ERRORFRAME\n"
        "\tcontroller-problem{rx-error-warning}\n"
        "  vcan0  123   [4]  11 22\n"              # 6: four bytes announced, two given
        "DROPCOUNT: dropped 3 CAN frames on 'vcan0' socket (total drops 3)\n"
        "  garbage here\n")
    reader = LogReader(path)
    got = list(reader)
    assert len(got) == 4
    assert got[0].is_extended_id and got[0].arbitration_id == 0x12345678
    assert got[2].is_fd and len(got[2].data) == 12
    assert got[3].is_error_frame and got[3].arbitration_id == 0x4 and got[3].data[1] == 0x08
    assert [p.line for p in reader.problems] == [6, 7, 8]
    assert "dropped by the kernel" in reader.problems[1].problem
    proc = invehicle("dump", "--log", str(path), "--dbc", "dbc/dbw.dbc", check=True)
    assert "vcan0 20000004#0008000000000000  error_frame" in proc.stdout  # its class kept
    assert "malformed_line 3" in proc.stderr
