"""tools/realization.py's verdict on made-up per-seed figures, against answers worked by hand."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest
from tool_modules import load_tool

from offboard.compare import FIGURES


def _load() -> ModuleType:
    return load_tool("realization")


tool = _load()
SEEDS = list(range(10))


def _rows(shift: dict[str, list[float]] | None = None, reached: list[bool] | None = None) -> list:
    rows: list[dict[str, Any]] = []
    for s in SEEDS:
        row: dict[str, Any] = {"seed": s, "reached": True if reached is None else reached[s]}
        for f in FIGURES:
            row[f] = 1.0 + 0.1 * s + (shift or {}).get(f, [0.0] * len(SEEDS))[s]
        rows.append(row)
    return rows


def test_mcnemar_counts_the_discordant_seeds() -> None:
    r = tool.mcnemar([True] * 5, [True, True, False, False, False])
    assert (r["base_only"], r["candidate_only"]) == (3, 0)
    assert r["p_value"] == pytest.approx(0.25)  # 2 * (1/2)^3
    assert tool.mcnemar([True, False], [True, False])["p_value"] == 1.0


def test_compare_figure_gives_the_paired_difference() -> None:
    base = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    cand = [b + k for b, k in zip(base, range(1, 9), strict=True)]
    c = tool.compare_figure(base, cand)
    assert c["mean_difference"] == pytest.approx(4.5)
    assert c["candidate_mean"] - c["base_mean"] == pytest.approx(4.5)
    assert c["p_value"] == pytest.approx(2 / 2**8)  # exact: every difference positive
    low, high = c["difference_interval"]
    assert low < 4.5 < high
    with pytest.raises(ValueError, match="equal non-empty"):
        tool.compare_figure([1.0], [1.0, 2.0])


def test_a_figure_higher_on_every_seed_is_worse_after_the_correction() -> None:
    base = {"paper": _rows(), "wind": _rows()}
    worse = [float(k) for k in range(1, 11)]
    cand = {"paper": _rows({"rms_path_error_m": worse}), "wind": _rows()}
    comp = tool.compare_runs(base, cand)
    c = comp["paper"]["rms_path_error_m"]
    assert c["p_value"] == pytest.approx(2 / 2**10)
    n_tests = 2 * (1 + len(tool.JUDGED))
    assert c["q_value"] == pytest.approx(min(1.0, c["p_value"] * n_tests))
    assert c["worse"] and c["worse_uncorrected"]
    v = tool.verdict(comp)
    assert v == {"worse": ["paper: RMS path error m"], "worse_uncorrected": [], "better": []}


def test_lower_is_better_and_the_step_time_is_not_judged() -> None:
    down = [-float(k) for k in range(1, 11)]
    base = {"paper": _rows()}
    cand = {"paper": _rows({"final_distance_m": down, "controller_step_ms": [9.0] * 10})}
    v = tool.verdict(tool.compare_runs(base, cand))
    assert v == {"worse": [], "worse_uncorrected": [], "better": ["paper: final distance m"]}


def test_fewer_seeds_reached_points_the_bad_way() -> None:
    reached = [True] * 10
    lost = [s >= 7 for s in SEEDS]  # 7 seeds lost by the candidate
    comp = tool.compare_runs({"wind": _rows(reached=reached)}, {"wind": _rows(reached=lost)})
    r = comp["wind"]["reached"]
    assert (r["base_only"], r["candidate_only"]) == (7, 0)
    assert r["bad_way"] and r["p_value"] == pytest.approx(2 / 2**7)
    assert tool.verdict(comp)["worse_uncorrected"] == ["wind: reached"]  # q = p * 7 > 0.05


def test_different_seeds_are_refused() -> None:
    other = _rows()
    other[0]["seed"] = 99
    with pytest.raises(ValueError, match="same seeds"):
        tool.compare_runs({"paper": _rows()}, {"paper": other})


def test_render_names_every_scenario_and_the_verdict() -> None:
    base = {"paper": _rows(), "far": _rows()}
    comp = tool.compare_runs(base, base)
    data = {"controller": "improved", "seeds": SEEDS, "base": {"improved.rollout_trig": "libm"},
            "candidate": {}, "comparison": comp, "verdict": tool.verdict(comp), "wall_s": 1.0,
            "executor": "this process", "commit": "abc"}  # fmt: skip
    md = tool.render(data)
    assert "## `paper`" in md and "## `far`" in md
    assert "- worse (Benjamini-Hochberg q < 0.05): none." in md
    assert '`improved.rollout_trig = "libm"` (base)' in md
