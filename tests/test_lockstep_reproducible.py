"""In lockstep the same seed flies the same flight: byte-identical truth.csv, the same commands.

The session's timers (setpoint lead, ACK timeouts, keep-alive) run on the vehicle's clock in
lockstep (``offboard.flight.clock``), and a command of a pass reaches the vehicle before the
setpoint that advances its clock, so wall-clock speed cannot change what happens at which frame.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from offboard.link.tlog import iter_messages

pytestmark = pytest.mark.slow


def _demo(log: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-m", "offboard", "demo", "--seed", "3", "--duration", "3", "--log",
         str(log), "--quiet"],
        capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]


def _commands(tlog: Path) -> list[tuple[int, int, float, float, float, float]]:
    return [
        (m.time_boot_ms, m.type_mask, m.thrust, m.body_roll_rate, m.body_pitch_rate,
         m.body_yaw_rate)
        for _, m in iter_messages(tlog)
        if m.get_type() == "SET_ATTITUDE_TARGET"
    ]  # fmt: skip


def test_two_lockstep_demos_with_one_seed_are_identical(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    _demo(a)
    _demo(b)
    truth = [hashlib.sha256((d / "truth.csv").read_bytes()).hexdigest() for d in (a, b)]
    assert truth[0] == truth[1]
    cmds_a, cmds_b = _commands(a / "offboard.tlog"), _commands(b / "offboard.tlog")
    assert len(cmds_a) > 300
    assert cmds_a == cmds_b
