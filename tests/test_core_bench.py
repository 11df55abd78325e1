"""offboard bench writes its contract (figures are printed, never asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_helpers import offboard


def test_bench_json_contract(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b.json"
    r = offboard(capsys, "bench", "--quick", "--particles", "20,100", "--json", str(out))
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert set(doc["controller_step_ms"]) == {"20", "100"}
    for name in ("paper", "improved", "pid"):
        for m in ("20", "100"):
            fig = doc["by_controller"][name][m]
            assert fig["p50"] > 0 and fig["p99"] >= fig["p50"]
    assert doc["controller"] == "improved" and doc["horizon"] == 40
    assert "M=   20" in r.stdout


def test_bench_bad_particles_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    r = offboard(capsys, "bench", "--particles", "twenty")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_bench_times_the_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('[latency]\nmode = "off"\n[improved]\nrollout_trig = "poly"\n')
    out = tmp_path / "b.json"
    r = offboard(capsys, "bench", "--quick", "--particles", "20", "--controller", "improved",
                 "--config", str(cfg), "--json", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert doc["config_file"] == str(cfg) and set(doc["by_controller"]) == {"improved"}


def test_bench_unknown_config_key_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[improved]\nrollout_trick = 1\n")
    r = offboard(capsys, "bench", "--quick", "--particles", "20", "--config", str(cfg))
    assert r.returncode == 2 and "rollout_trick" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
