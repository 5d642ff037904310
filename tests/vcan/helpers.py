"""Guest-side helpers of the vcan tests: start bus processes, know when they listen, compare logs.

A process "listens" once its raw CAN socket is bound to the interface, which the kernel shows in
``/proc/net/can/rcvlist_*`` (one line per receive filter, the socket in the ``userdata``
column). Waiting for that instead of sleeping makes the tests independent of how slowly the
emulated guest starts Python: frames sent before the socket exists would be lost; frames sent
after it is bound queue in the socket even if the process has not called recv yet.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from invehicle.bus.logio import LogReader

__all__ = ["raw_sockets", "Proc", "spawn", "start_listening", "invehicle", "run", "Frame", "read_frames", "in_stamp_order",
           "frame_keys", "first_mismatch", "timing", "timing_text", "SOCKET_WAIT_S",
           "CLOCK_EPS_S", "replay_summary", "check_player_timing", "check_within_lifetime",
           "Ticks", "commander_ticks", "check_commander_gaps", "cantools_line",
           "cantools_signals", "DEADLINE_ENV", "TEST_TIMEOUT_S", "patience_s"]

# A Python CLI starts in 5-30 s in the emulated guest on a quiet host; with the VM at nice 19
# beside the host's own tests it took more than 180 s on CI (2026-12-17, three CLIs started
# together). SOCKET_WAIT_S is the least wait; patience_s() stretches it as far as the guest
# test's own timeout and the group's deadline allow, since slowness is the host's load, not a
# defect. A process that dies is reported at once.
SOCKET_WAIT_S = 180.0
DEADLINE_ENV = "INVEHICLE_VCAN_DEADLINE"  # Unix epoch when the VM is killed, set by conftest
TEST_TIMEOUT_S = int(os.environ.get("INVEHICLE_VCAN_TEST_TIMEOUT", "900"))  # per guest test
_RESERVE_S = 240.0  # what the group's later tests need after a wait, at least
_RCVLISTS = Path("/proc/net/can")
# Slack between two readings of the guest's clocks taken on either side of one system call (a
# kernel receive timestamp, CLOCK_REALTIME, and a process's own clock around the send), and for
# the microseconds the logs keep: the clocks' bookkeeping, not a tolerance for load. Timing is
# otherwise judged only against what the same run measured (see check_player_timing and
# check_commander_gaps); the absolute figures are reported, and docs/vcan.md lists them.
CLOCK_EPS_S = 0.002


def one_cpu(cmd: list[str]) -> list[str]:
    """``cmd`` pinned to the guest's first CPU, as a sender standing in for one CAN controller.

    vcan queues a frame on the backlog of the CPU that sent it. At full load that CPU's softirq
    work can wait in its ksoftirqd while the scheduler moves the sender to the other CPU, whose
    backlog is then served first: a reader sees a frame after a newer one of the same ID and
    rightly rejects it as ``stale``. That is the likely cause (not reproduced) of the one
    SteerReport1 the full-load test lost in CI on 2026-12-22. A real controller's driver
    delivers from one queue, so one CPU is the bus the tests stand for.
    """
    return ["taskset", "-c", "0", *cmd]


def patience_s(least: float) -> float:
    """How long a guest test may wait for a process to start or finish: ``least`` s, or more
    while the test's own timeout and the VM group's deadline leave room (a backstop against a
    hang, not a speed requirement)."""
    longest = 0.75 * TEST_TIMEOUT_S
    deadline = os.environ.get(DEADLINE_ENV)
    if deadline:
        longest = min(longest, float(deadline) - time.time() - _RESERVE_S)
    return max(least, longest)


def raw_sockets(iface: str) -> set[str]:
    """Sockets with a receive filter on ``iface`` right now (kernel ``userdata`` ids)."""
    found: set[str] = set()
    for path in _RCVLISTS.glob("rcvlist_*"):
        for line in path.read_text().splitlines():
            cols = line.split()
            if len(cols) >= 5 and cols[0] == iface:
                found.add(cols[4])
    return found


@dataclass
class Proc:
    """A started process with its output files; stopped only by its own PID."""

    name: str
    popen: subprocess.Popen
    stdout: Path
    stderr: Path
    started: float

    def wait(self, timeout: float) -> int:
        """Exit status; a process still running after ``timeout`` s is stopped and reported."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.name} did not finish within {timeout:.0f} s; "
                                 f"stderr: {self.err()[-2000:]}") from None

    def feed(self, data: bytes) -> threading.Thread:
        """Write ``data`` to the process's stdin pipe and close it, from a thread (a full pipe
        must not block the test while the process is still starting)."""
        assert self.popen.stdin is not None, f"{self.name} was not started with pipe=True"

        def write() -> None:
            with self.popen.stdin:
                self.popen.stdin.write(data)
        thread = threading.Thread(target=write, name=f"feed-{self.name}", daemon=True)
        thread.start()
        return thread

    def stop(self) -> None:
        """SIGTERM (candump and invehicle record then flush their files), SIGKILL if ignored."""
        if self.popen.poll() is None:
            if self.popen.stdin is not None:
                self.popen.stdin.close()
            os.kill(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.kill(self.popen.pid, signal.SIGKILL)
                self.popen.wait()

    def out(self) -> str:
        return self.stdout.read_text(errors="replace")

    def err(self) -> str:
        return self.stderr.read_text(errors="replace")


def spawn(name: str, cmd: list[str], folder: Path, stdin: Path | None = None,
          pipe: bool = False) -> Proc:
    """Start ``cmd`` with its output in ``folder``: stdout in ``name`` if it has a suffix
    (``candump.log``: readable as a log), else ``name.out``; stderr in ``<stem>.err``.

    ``stdin``: a file to read; ``pipe``: a pipe instead, to feed later with :meth:`Proc.feed`
    (so a slow-starting reader can start before its input exists).
    """
    out = folder / (name if "." in name else f"{name}.out")
    err = folder / f"{out.stem}.err"
    with open(out, "w") as fo, open(err, "w") as fe, \
            (open(stdin) if stdin else open(os.devnull)) as fi:
        popen = subprocess.Popen(cmd, stdout=fo, stderr=fe,
                                 stdin=subprocess.PIPE if pipe else fi)
    return Proc(out.stem, popen, out, err, time.monotonic())


def start_listening(procs: Sequence[tuple[str, list[str]]], iface: str,
                    folder: Path) -> list[Proc]:
    """Start every command, then wait until each has bound one more raw socket on ``iface``.

    Started together, so their (slow, emulated) start-ups overlap on the guest's vCPUs.
    """
    before = raw_sockets(iface)
    started = [spawn(name, cmd, folder) for name, cmd in procs]
    wait = patience_s(SOCKET_WAIT_S)
    t0 = time.monotonic()
    deadline = t0 + wait
    while len(raw_sockets(iface) - before) < len(started):
        dead = [p for p in started if p.popen.poll() is not None]
        if dead or time.monotonic() > deadline:
            for p in started:
                p.stop()
            what = (f"{dead[0].name} exited {dead[0].popen.returncode}: {dead[0].err()[-2000:]}"
                    if dead else f"not listening on {iface} after {wait:.0f} s")
            raise AssertionError(f"starting {[p.name for p in started]}: {what}")
        time.sleep(0.1)
    print(f"{[p.name for p in started]} listening on {iface} after "
          f"{time.monotonic() - t0:.1f} s (waited up to {wait:.0f} s)")
    return started


def invehicle(*args: str) -> list[str]:
    """The ``invehicle`` command of this venv (the console script users run)."""
    return [str(Path(sys.executable).parent / "invehicle"), *args]


def run(cmd: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    """Run to completion; a non-zero exit fails the test with the command's stderr."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}: {proc.stderr[-3000:]}"
    return proc


@dataclass(frozen=True)
class Frame:
    """One frame as read back from a log: what must survive any tool unchanged."""

    t: float
    channel: str
    can_id: int
    extended: bool
    remote: bool
    dlc: int
    data: bytes


def read_frames(path: Path | str) -> list[Frame]:
    """Every frame of a log through the project's LogReader; a bad line fails the test.

    Cached per file and modification time: several tests compare against the same capture,
    and parsing costs ~0.3 ms a frame in the emulated guest.
    """
    stat = Path(path).stat()
    return list(_read_frames(str(path), stat.st_mtime_ns, stat.st_size))


def in_stamp_order(frames: Iterable[Frame]) -> list[Frame]:
    """``frames`` sorted by their kernel receive stamps (stable: equal stamps keep their order).

    Why: a socket may be handed a frame after the one sent next. The guest has two CPUs and
    vcan passes each frame on through the backlog of the CPU that sent it, so a frame sent
    just before the sender moved to the other CPU can arrive late (one of 5,589 state frames
    in a fresh-clone run on 2026-12-25, handed over 11 ms late). The kernel stamps each
    frame as it is queued, in the order sent, so by those stamps the order is the sender's.
    """
    return sorted(frames, key=lambda f: f.t)


@functools.lru_cache(maxsize=16)
def _read_frames(path: str, _mtime_ns: int, _size: int) -> tuple[Frame, ...]:
    reader = LogReader(path)
    frames = [Frame(m.timestamp, str(m.channel), m.arbitration_id, m.is_extended_id,
                    m.is_remote_frame, m.dlc, bytes(m.data)) for m in reader]
    assert reader.problem_count == 0, [str(p) for p in reader.problems[:5]]
    return tuple(frames)


def frame_keys(frames: Sequence[Frame]) -> list[tuple[int, bool, bool, int, bytes]]:
    """What exact frame equality compares: ID, format, remote flag, DLC and payload, in order."""
    return [(f.can_id, f.extended, f.remote, f.dlc, f.data) for f in frames]


def first_mismatch(sent: Sequence[Frame], got: Sequence[Frame]) -> str:
    """'' when both carry the same frames in the same order, else where they part (short).

    A plain ``==`` assertion would make pytest diff two lists of ~20,000 frames, which takes
    minutes in the emulated guest.
    """
    a, b = frame_keys(sent), frame_keys(got)
    if a == b:
        return ""
    i = next((k for k, (x, y) in enumerate(zip(a, b, strict=False)) if x != y),
             min(len(a), len(b)))
    return (f"{len(a)} frames vs {len(b)}; first difference at frame {i}: "
            f"{a[i] if i < len(a) else None} vs {b[i] if i < len(b) else None}")


def timing(sent: Sequence[Frame], got: Sequence[Frame], speed: float = 1.0) -> dict[str, float]:
    """How the received timeline follows the logged one played at ``speed`` (seconds).

    A frame's offset is its receive time minus its log time / speed, less the median offset:
    the constant latency (start-up, the first frame's own delay) is taken out, what remains is
    how early (negative) or late each frame was against the typical one. ``drift`` is the
    drift: the median offset of the last 5% of frames less that of the first 5% (a median, so
    one frame held up by the host does not count as drift); ``p50``/``p99``/``max`` describe
    |offset|; ``end`` is the last frame's raw offset: how much longer (positive) the received
    timeline is than the logged one played at ``speed``.
    """
    assert len(sent) == len(got) and sent
    t0, r0 = sent[0].t, got[0].t
    raw = [(g.t - r0) - (s.t - t0) / speed for s, g in zip(sent, got, strict=True)]
    typical = statistics.median(raw)
    offsets = [o - typical for o in raw]
    edge = max(1, len(offsets) // 20)
    magnitude = sorted(abs(o) for o in offsets)
    return {"drift": statistics.median(offsets[-edge:]) - statistics.median(offsets[:edge]),
            "p50": statistics.median(magnitude),
            "p99": magnitude[int(0.99 * (len(magnitude) - 1))], "max": magnitude[-1],
            "end": raw[-1], "log_span": sent[-1].t - t0, "bus_span": got[-1].t - r0}


def timing_text(t: dict[str, float]) -> str:
    """One line of :func:`timing`'s figures in ms, for the summary."""
    return (f"drift {t['drift'] * 1e3:+.1f} ms, |offset| p50 {t['p50'] * 1e3:.1f} ms, "
            f"p99 {t['p99'] * 1e3:.1f} ms, max {t['max'] * 1e3:.1f} ms")


_REPLAYED = re.compile(r"replayed (?P<sent>\d+) frames .*; end error (?P<end>[-+]?[\d.]+) ms, "
                       r"max lateness (?P<late>[-+]?[\d.]+) ms")


def replay_summary(stderr: str) -> dict[str, float]:
    """``invehicle replay``'s own account of its timing (its last stderr line): frames sent,
    the last frame's lateness (``end_error_s``) and the largest (``max_late_s``), in seconds."""
    match = _REPLAYED.search(stderr)
    assert match, f"no summary line from invehicle replay: {stderr[-2000:]}"
    return {"sent": int(match["sent"]), "end_error_s": float(match["end"]) / 1e3,
            "max_late_s": float(match["late"]) / 1e3}


def check_player_timing(player: str, t: dict[str, float], max_late_s: float,
                        end_error_s: float) -> None:
    """Fail unless the received timeline is what the player's own lateness explains.

    The player sends frame k at its absolute deadline ``start + (ts_k - ts_0) / speed`` or
    later, ``late_k`` late, and measures that (``max_late_s``: the largest; ``end_error_s``:
    the last frame's). The kernel stamps the receive time inside the player's send call, so
    frame k's receive time less its deadline lies in ``[0, late_k]``: whatever the load,
    every offset of :func:`timing` from the median, and so the drift, is within
    ``max_late_s``, and the last frame's raw offset within ``[-max_late_s, end_error_s]``.
    A player whose schedule is not the log's (a wrong speed, sleeps that add up), which
    under-reports its lateness, or a capture whose times are not the bus's, fails here; a
    player that is merely late, because the guest was starved, does not.
    """
    eps = CLOCK_EPS_S
    assert t["max"] <= max_late_s + eps, (
        f"{player}: a frame {t['max']:.3f} s off the logged timeline, more than its own "
        f"largest lateness {max_late_s:.3f} s explains: {t}")
    assert abs(t["drift"]) <= max_late_s + eps, (
        f"{player}: drift {t['drift']:+.3f} s beyond its largest lateness {max_late_s:.3f} s: {t}")
    assert -max_late_s - eps <= t["end"] <= end_error_s + eps, (
        f"{player}: the received timeline ends {t['end']:+.3f} s off the logged one; its own "
        f"end error is {end_error_s:+.3f} s (largest lateness {max_late_s:.3f} s): {t}")


def check_within_lifetime(player: str, t: dict[str, float], lifetime_s: float) -> None:
    """Fail unless the captured timeline fits in the player's lifetime (start to exit, timed
    around it): the receive times are the kernel's, taken while the player sent. For a player
    that reports no lateness of its own (canplayer), this is what the run can check of its
    timing; the offsets are reported."""
    assert 0.0 <= t["bus_span"] <= lifetime_s + CLOCK_EPS_S, (
        f"{player}: the capture spans {t['bus_span']:.3f} s, but the player ran only "
        f"{lifetime_s:.3f} s: {t}")


@dataclass(frozen=True)
class Ticks:
    """The commander's own record of its ticks (a run folder's commands.csv), in order.

    ``t``: the CAN clock when the tick read its inputs (before the send); ``t_sent``: after the
    send; ``lateness``: how late the tick woke after it was due (s); ``sent``: the frame went
    out; ``early``: how far before its grid time the tick was due (a fresh prediction brought
    it forward; negative: held after it for an expected prediction); ``shift``: how far the
    phase lock moved its grid time from one period after the last. The last row is
    ``Commander.stop``'s final ENABLE=0, not a tick.
    """

    t: list[float]
    t_sent: list[float]
    lateness: list[float]
    sent: list[bool]
    enable: list[int]
    early: list[float] | None = None  # None: all on the grid
    shift: list[float] | None = None  # None: the grid never moved

    def __post_init__(self) -> None:
        for name in ("early", "shift"):  # frozen: set once, here
            if getattr(self, name) is None:
                object.__setattr__(self, name, [0.0] * len(self.t))


def commander_ticks(run_dir: Path) -> Ticks:
    from invehicle.runtime.report import read_table

    table = read_table(Path(run_dir) / "commands.csv")
    assert table.rows and table.torn == 0, f"{run_dir}/commands.csv: {table.rows} rows, " \
                                           f"{table.torn} torn"
    return Ticks([float(x) for x in table["t"]], [float(x) for x in table["t_sent"]],
                 [float(x) / 1e3 for x in table["lateness_ms"]],
                 [bool(x) for x in table["sent"]], [int(x) for x in table["enable"]],
                 [float(x) / 1e3 for x in table["early_ms"]],
                 [float(x) / 1e3 for x in table["shift_ms"]])


def check_commander_gaps(bus_t: Sequence[float], ticks: Ticks, period: float) -> dict[str, float]:
    """Fail unless every command on the bus, and every gap between two, is what the
    commander's own record of the same run explains; returns figures for the summary.

    ``bus_t``: kernel receive times of every command the commander sent, in order (one per
    ``ticks`` row that was sent). Each must lie in its tick's ``[t, t_sent]`` (the kernel
    stamps the frame inside the send). Tick k's grid time is one period plus the lock's
    ``shift_k`` after tick k-1's (a late tick restarts the grid from itself); tick k-1 began
    no sooner than ``early_(k-1)`` before its grid time and tick k no later than its own
    lateness after its grid time; whatever held tick k up between waking and reading the
    clock also delays tick k+1 (due at most ``period + shift_(k+1) + early_k`` after tick k
    began), so ``t_k - t_(k-1) <= 2 * period + lateness_k + lateness_(k+1) - (t_sent_k - t_k)
    + early_(k-1) + early_k + shift_k + shift_(k+1)``, at any load. A tick held past its grid
    time (negative ``early``) was due that much later: ``held = max(-early, 0)`` of ticks k
    and k+1 is added, and ``early`` counts only where positive (``|early_k|`` for tick k).
    The last tick has no
    tick after it to show its delay between waking and reading the clock, so its gap is
    bounded by ``period + lateness_k + worst + early_(k-1) + shift_k + held_k`` (the delay taken as
    no longer than the worst lateness the commander measured; its send time is not
    subtracted, since a send that outlasts the stop leaves no later tick to absorb it). The
    final row (stop's ENABLE=0) has no next tick either: the two delays stop cannot time
    (waking the thread, joining it) are each taken as no longer than that worst lateness, the
    next tick's move as no larger than the largest of the run, and a hold in progress as the
    longest a hold can be, half a period. A commander that went
    silent without its own lateness showing it (a hung or dead thread, frames the kernel never
    carried) fails.
    """
    sent = [k for k, ok in enumerate(ticks.sent) if ok]
    assert len(bus_t) == len(sent), f"{len(bus_t)} commands on the bus, {len(sent)} sent"
    eps = CLOCK_EPS_S
    for i, k in enumerate(sent):
        assert ticks.t[k] - eps <= bus_t[i] <= ticks.t_sent[k] + eps, (
            f"command {i} on the bus at {bus_t[i]:.6f} outside its tick's "
            f"[{ticks.t[k]:.6f}, {ticks.t_sent[k]:.6f}]")
    n = len(ticks.t)
    late, worst = ticks.lateness, max(ticks.lateness)
    early = [max(e, 0.0) for e in ticks.early]
    held = [max(-e, 0.0) for e in ticks.early]
    shift = ticks.shift
    excess, tightest = -float("inf"), 0
    for k in range(1, n):
        moved = early[k - 1] + shift[k] + held[k]
        if k < n - 2:  # a tick: the tick after it shows what held this one up
            after = late[k + 1]
            bound = (2 * period + late[k] + after - (ticks.t_sent[k] - ticks.t[k])
                     + moved + early[k] + shift[k + 1] + held[k + 1])
        elif k == n - 2:  # the last tick: no tick after it, so its delay is taken as <= worst
            after = worst
            bound = period + late[k] + worst + moved
        else:  # stop's final frame
            after = worst
            bound = 2.5 * period + 2 * worst + early[k - 1] + max(max(shift), 0.0)
        gap = ticks.t[k] - ticks.t[k - 1]
        if gap - bound > excess:
            excess, tightest = gap - bound, k
        assert gap <= bound + eps, (
            f"the commander was silent {gap:.3f} s before row {k} of {n}; its own record "
            f"explains {bound:.3f} s (lateness {late[k]:.3f} s, then {after:.3f} s)")
    gaps = [b - a for a, b in zip(bus_t, bus_t[1:], strict=False)]
    return {"max_gap_s": max(gaps) if gaps else 0.0, "max_lateness_s": worst,
            "margin_s": -excess, "tightest_row": tightest, "rows": n}


_CANTOOLS = re.compile(r"^\((?P<t>[\d.]+)\)\s+\S+\s+(?P<wire>\S+)(?:\s+[RT])?\s+::\s+"
                       r"(?P<name>\w+)\((?P<sigs>.*)\)$")


def cantools_line(line: str) -> re.Match | None:
    """One line of ``cantools decode --single-line``: t, wire (ID#DATA), name and sigs."""
    return _CANTOOLS.match(line)


def cantools_signals(text: str) -> dict[str, float]:
    """``ANGLE: 1.5 deg, RC: 2`` (``--no-decode-choices``) -> {"ANGLE": 1.5, "RC": 2.0}."""
    out = {}
    for item in text.split(", "):
        name, _, value = item.partition(": ")
        out[name] = float(value.split()[0])
    return out
