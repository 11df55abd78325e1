"""tools/cpu_targets.py's report on made-up figures, and its refusal of a bad target."""

from __future__ import annotations

import pytest
from tool_modules import load_tool

ct = load_tool("cpu_targets")


def test_the_table_has_a_row_per_target_controller_and_m() -> None:
    fig = {"p50": 0.2, "p99": 0.41, "cpu_p50": 0.19, "numpy_p50": 4.0}
    results = {
        "host": {
            "fingerprint": {"numba_cpu": "znver5"},
            "bench": {"improved": {"20": fig}},
            "demo_wall_s": [3.01, 2.97],
            "hashes_differ": [],
        },
        "generic": {
            "fingerprint": {"numba_cpu": "generic"},
            "bench": {"pid": {"20": {**fig, "numpy_p50": None}}},
            "demo_wall_s": [4.5],
            "hashes_differ": ["rollout"],
        },
    }
    text = ct.table(results, ["20", "1000"])
    assert "| host | znver5 | improved | 20 | 0.20 | 0.41 | 0.19 | 4.00 |" in text
    assert "| generic | generic | pid | 20 | 0.20 | 0.41 | 0.19 | - |" in text
    assert "| host | 3.01, 2.97 | all equal |" in text
    assert "| generic | 4.50 | differ: ['rollout'] |" in text
    assert "| 1000 |" not in text  # no figures at M = 1000: no row


def test_an_unknown_target_is_one_line_and_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        ct.main(["--targets", "host,arm64"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unknown target 'arm64'" in err and "Traceback" not in err
