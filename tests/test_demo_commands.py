"""``offboard demo`` flies the same flight as before the demo was made quicker (issue 13, item 6).

The lockstep demo is deterministic for a seed (tests/test_lockstep_reproducible.py compares two
runs with each other). This compares one with the flights recorded by the code before its start,
loop and end were reworked for speed (commit 0adc93e): the setpoints the controller sent (their
SET_ATTITUDE_TARGET fields, in order, from offboard.tlog) and the stub's truth.csv, as sha256
digests (``tools/demo_timeline.py`` prints the same ones for a full demo). A change that alters
the controller's or the stub's numbers on purpose records them again and says so: recorded
again for issue 23 (the kernels' own elementary functions, numerics fma-2), the same under
``NUMBA_CPU_NAME=generic`` and on a cold kernel cache (the lockstep stub compiles its kernel
before its first physics step instead of flying the reference meanwhile).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from offboard.cli import main
from offboard.link.tlog import iter_messages

RECORDED = {
    # seed: (setpoints, truth.csv), 3 s of flight from entering offboard
    3: ("cc7ea29221f22ae8", "0df103a19b5e8c5a"),
    7: ("f6016607c0904723", "bbe6af519ff72489"),
}


def _setpoints_digest(tlog: Path) -> tuple[str, int]:
    h = hashlib.sha256()
    n = 0
    for _, m in iter_messages(tlog):
        if m.get_type() == "SET_ATTITUDE_TARGET":
            fields = (m.time_boot_ms, m.type_mask, m.thrust, m.body_roll_rate)
            h.update(repr((*fields, m.body_pitch_rate, m.body_yaw_rate)).encode())
            n += 1
    return h.hexdigest()[:16], n


@pytest.mark.parametrize("seed", sorted(RECORDED))
def test_the_demo_flies_the_recorded_flight(seed: int, tmp_path: Path, capsys) -> None:
    log = tmp_path / "run"
    argv = ["demo", "--seed", str(seed), "--duration", "3", "--quiet", "--log", str(log)]
    assert main(argv) == 0, capsys.readouterr().err
    setpoints, count = _setpoints_digest(log / "offboard.tlog")
    truth = hashlib.sha256((log / "truth.csv").read_bytes()).hexdigest()[:16]
    assert count > 300  # the handshake's setpoints and 3 s of 100 Hz control
    assert (setpoints, truth) == RECORDED[seed]
    assert capsys.readouterr().out == ""  # --quiet: nothing but errors, and there were none


def test_the_lockstep_demo_lands_with_land(tmp_path: Path, capsys) -> None:
    """--land in lockstep: our samples are answered while the vehicle lands by itself, so its
    clock keeps going (it stood still before, and the flight ended 'vehicle went silent')."""
    log = tmp_path / "run"
    argv = ["demo", "--seed", "5", "--duration", "5", "--land", "--log", str(log)]
    assert main(argv) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "landed and disarmed" in out and "went silent" not in out
