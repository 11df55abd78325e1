"""Records on a crash (issue 12, item 8, the tlog half): a kill -9 loses at most ~50 ms of tlog.

The writer's flush policy is tested with an injected clock (what is on disk after each write
and poll); one coarse end-to-end check kills a real ``offboard fly`` with SIGKILL mid-flight and
compares the tlog's last record stamp with the wall time of the kill.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from flights import Fly, stop, stub

from offboard.demo import free_udp_port
from offboard.protocol import tlog as tlog_format
from offboard.protocol.tlog import FLUSH_S, TlogWriter

PACKET = bytes([0xFD, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0xAA, 0xBB])  # 12 bytes, empty payload
RECORD = tlog_format.STAMP_LEN + len(PACKET)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def on_disk(path: Path) -> int:
    """Whole records another process would read now."""
    return path.stat().st_size // RECORD


def test_a_record_reaches_the_os_within_flush_s_of_being_written(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "a.tlog"
    w = TlogWriter(path, clock=clock)
    written_at: list[float] = []
    for _ in range(2000):  # 2 s of records every 1 ms
        w.write_us(int(clock.t * 1e6), PACKET)
        written_at.append(clock.t)
        # every record written flush_s ago or earlier is on disk
        due = sum(1 for t in written_at if clock.t - t >= FLUSH_S)
        assert on_disk(path) >= due
        clock.t += 0.001
    w.close()
    assert on_disk(path) == 2000


def test_flushes_are_per_interval_not_per_record(tmp_path: Path) -> None:
    clock = FakeClock()
    w = TlogWriter(tmp_path / "a.tlog", clock=clock)
    for _ in range(1000):  # 1 s at 1 kHz
        w.write_us(0, PACKET)
        clock.t += 0.001
    # one flush per FLUSH_S (+1 for the interval boundary), not 1000
    assert w.flushes <= int(1.0 / FLUSH_S) + 1
    assert w.flushes >= int(1.0 / FLUSH_S) - 1
    w.close()


def test_poll_flushes_a_record_left_alone(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "a.tlog"
    w = TlogWriter(path, clock=clock)
    w.write_us(0, PACKET)  # and then nothing more is written (the link went quiet)
    clock.t += FLUSH_S / 2
    w.poll()
    assert w.unflushed  # not due yet: no flush per poll either
    clock.t += FLUSH_S
    w.poll()
    assert not w.unflushed and on_disk(path) == 1
    w.close()


def test_flush_s_none_flushes_only_when_asked(tmp_path: Path) -> None:
    clock = FakeClock()
    path = tmp_path / "a.tlog"
    w = TlogWriter(path, flush_s=None, clock=clock)
    for _ in range(10):
        w.write_us(0, PACKET)
        clock.t += 1.0
        w.poll()
    assert w.flushes == 0
    w.flush()
    assert on_disk(path) == 10
    w.close()


@pytest.mark.slow  # real time: the stub free-runs on the wall clock
def test_kill_9_mid_flight_loses_less_than_a_quarter_second_of_tlog(tmp_path: Path) -> None:
    """Coarse on purpose (a shared machine may not schedule the killed process for a while):
    before issue 12 the loss was up to 0.25 s."""
    port = free_udp_port()
    log = tmp_path / "log"
    vehicle = None
    with Fly(port, log, "--duration", "60") as fly:
        try:
            vehicle = stub("--connect", f"udpout:127.0.0.1:{port}")
            fly.wait_line("armed", 120)
            time.sleep(1.0)  # flying
            killed_at = time.time()
            os.kill(fly.proc.pid, signal.SIGKILL)
            fly.proc.wait(10)
        finally:
            stop(vehicle)
    records = list(tlog_format.read_records(log / "offboard.tlog"))
    assert len(records) > 100
    lost_s = killed_at - records[-1].t_s
    assert -0.01 < lost_s < 0.25, f"the tlog ends {lost_s * 1e3:.0f} ms before the kill"
