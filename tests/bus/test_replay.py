"""Replay: absolute deadlines (no drift), routing by channel, loops, and a real timed run."""

from __future__ import annotations

import gzip
import itertools
import signal
import subprocess
import sys
import time

import can
import pytest

from invehicle.bus.logio import LogReader
from invehicle.bus.replay import LogPlayer, parse_channel_maps
from invehicle.bus.spec import open_bus
from invehicle.errors import ConfigError

from .helpers import EXCERPT, report


class SleepyClock:
    """A clock whose every sleep oversleeps by ``overshoot`` s: the worst case for drift."""

    def __init__(self, overshoot: float) -> None:
        self.t = 0.0
        self.overshoot = overshoot

    def __call__(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds + self.overshoot


class ListBus(can.BusABC):
    """A minimal in-process bus that keeps what it is sent (for routing checks)."""

    def __init__(self, clock=None) -> None:
        super().__init__(channel="list")
        self.sent: list[tuple[float, can.Message]] = []
        self.clock = clock or time.perf_counter

    def send(self, msg, timeout=None) -> None:
        self.sent.append((self.clock(), msg))

    def _recv_internal(self, timeout):
        return None, False


def _frames(n: int, period: float, channel: str = "can0") -> list[can.Message]:
    return [can.Message(timestamp=50.0 + k * period, arbitration_id=0x100, data=bytes([k % 256]),
                        is_extended_id=False, channel=channel) for k in range(n)]


def test_deadlines_are_absolute_so_oversleeping_never_accumulates():
    clock = SleepyClock(overshoot=0.001)  # each sleep 1 ms late
    bus = ListBus(clock)
    frames = _frames(2000, period=0.01)  # 20 s of log
    player = LogPlayer(lambda: frames, bus=bus, speed=1.0, clock=clock, sleep=clock.sleep)
    stats = player.run()
    assert stats.sent == 2000
    # accumulated sleeps would end 2 s late; absolute deadlines end one overshoot late
    assert stats.end_error_s == pytest.approx(0.001)
    assert stats.max_late_s == pytest.approx(0.001)
    assert stats.wall_s == pytest.approx(19.99 + 0.001)
    sent_at = [t for t, _ in bus.sent]
    assert sent_at[1000] == pytest.approx(10.0 + 0.001)


def test_speed_scales_the_schedule():
    clock = SleepyClock(overshoot=0.0)
    player = LogPlayer(lambda: _frames(101, 0.01), bus=ListBus(clock), speed=4.0, clock=clock,
                       sleep=clock.sleep)
    assert player.run().wall_s == pytest.approx(1.0 / 4)


def test_loop_continues_the_schedule_across_passes():
    clock = SleepyClock(overshoot=0.0)
    bus = ListBus(clock)
    player = LogPlayer(lambda: _frames(10, 0.01), bus=bus, loop=True, clock=clock,
                       sleep=clock.sleep)

    def stop_after_three_passes(stats):
        if stats.sent >= 30:
            player.stop()
    stats = player.run(on_sent=stop_after_three_passes, every=1)
    assert stats.sent == 30 and stats.passes == 3
    times = [t for t, _ in bus.sent]
    assert times[10] == pytest.approx(times[9]) and times[29] == pytest.approx(0.27)


def test_channel_maps_route_like_canplayer_and_drop_unmapped_channels():
    a, b = ListBus(), ListBus()
    frames = _frames(5, 0.001, "can0") + _frames(3, 0.001, "can1") + _frames(2, 0.001, "can2")
    frames.sort(key=lambda m: m.timestamp)
    player = LogPlayer(lambda: frames, routes={"can0": a, "can1": b}, speed=100)
    stats = player.run()
    assert (len(a.sent), len(b.sent), stats.skipped, stats.sent) == (5, 3, 2, 8)
    assert all(m.channel is None for _, m in a.sent)  # never addressed to the logged interface
    assert parse_channel_maps(["vcan0=can0", "vcan1=can1"]) == {"can0": "vcan0",
                                                                "can1": "vcan1"}


@pytest.mark.parametrize("bad", ["vcan0", "=can0", "vcan0=", "a=can0,b=can0"])
def test_bad_maps_are_config_errors(bad):
    with pytest.raises(ConfigError, match="--map"):
        parse_channel_maps(bad.split(","))


def test_player_refuses_bad_arguments():
    with pytest.raises(ConfigError, match="speed"):
        LogPlayer(list, bus=ListBus(), speed=0)
    with pytest.raises(ConfigError, match="either one bus or a route map"):
        LogPlayer(list)


def _window(path, seconds: float):
    """The first ``seconds`` of ``path``'s can0 frames."""
    start = None
    for msg in LogReader(path):
        if msg.channel != "can0":
            continue
        start = msg.timestamp if start is None else start
        if msg.timestamp - start >= seconds:
            return
        yield msg


@pytest.mark.slow
def test_timed_replay_of_the_real_log_is_drift_free_and_lossless(real_log, mcast_group,
                                                                  tmp_path):
    """20 s of real can0 traffic (4 s for the excerpt) at speed 4 over udp_multicast, recorded
    by ``invehicle record`` in another process; the receiver's own timestamps show the drift."""
    seconds = 4.0 if real_log == EXCERPT else 20.0
    speed = 4.0
    out = tmp_path / "received.log"
    recorder = subprocess.Popen([sys.executable, "-m", "invehicle.cli", "record", "--bus",
                                 mcast_group, "-o", str(out)],
                                stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not out.exists() and time.monotonic() < deadline:  # file appears once bus is open
            time.sleep(0.05)
        assert out.exists(), "recorder did not start"
        time.sleep(0.2)
        bus = open_bus(mcast_group)
        try:
            player = LogPlayer(lambda: _window(real_log, seconds), bus=bus, speed=speed)
            stats = player.run()
        finally:
            bus.shutdown()
        time.sleep(0.5)
    finally:
        recorder.send_signal(signal.SIGTERM)
        _, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    expected = list(_window(real_log, seconds))
    received = list(LogReader(out))
    assert stats.sent == len(expected) == len(received), err
    assert [(m.arbitration_id, bytes(m.data)) for m in received] == \
        [(m.arbitration_id, bytes(m.data)) for m in expected]
    log_span = (expected[-1].timestamp - expected[0].timestamp) / speed
    rx_span = received[-1].timestamp - received[0].timestamp
    report(f"replay drift: {len(expected)} frames, {log_span:.3f} s of log at speed {speed:g}: "
           f"receiver span error {(rx_span - log_span) * 1e3:+.2f} ms, player end error "
           f"{stats.end_error_s * 1e3:+.2f} ms, mean lateness {stats.mean_late_s * 1e3:.3f} ms, "
           f"max {stats.max_late_s * 1e3:.2f} ms, {stats.late_frames} frames > 1 ms late")
    # Lateness is scheduling delay on a (possibly busy) 2-core machine, not drift, and the
    # player measures it: frame k leaves at its absolute deadline plus late_k, and the kernel
    # stamps its receive time inside that send (loopback), so the receiver's span differs from
    # the log's by the last frame's lateness less the first's, whatever the load. Drift (a
    # schedule that is not the log's, sleeps that add up) or a player that under-reports its
    # lateness fails; a late one does not.
    eps = 0.002  # the clocks' bookkeeping: monotonic vs the kernel's receive time, microseconds
    assert -stats.max_late_s - eps <= rx_span - log_span <= stats.end_error_s + eps, (
        rx_span - log_span, stats.as_dict())
    assert 0.0 <= stats.end_error_s <= stats.max_late_s and stats.mean_late_s <= stats.max_late_s
    assert stats.wall_s == pytest.approx(log_span + stats.end_error_s, abs=1e-6)  # absolute deadlines


def test_loop_over_a_real_file_reopens_it(tmp_path):
    path = tmp_path / "short.log"
    with gzip.open(EXCERPT, "rt") as fh:
        path.write_text("".join(itertools.islice(fh, 50)))
    bus = ListBus()
    opened = []

    def source():
        opened.append(LogReader(path))
        return opened[-1]
    player = LogPlayer(source, bus=bus, speed=1000, loop=True)
    player.run(on_sent=lambda s: s.sent >= 120 and player.stop(), every=1)
    assert len(opened) == 3 and len(bus.sent) == 120
