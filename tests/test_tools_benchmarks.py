"""The report logic of tools/benchmarks.py on made-up results: what it calls met and lost."""

from __future__ import annotations

from types import ModuleType

from tool_modules import load_tool

from offboard.compare import FIGURES


def _load() -> ModuleType:
    return load_tool("benchmarks")


def _result(reached: float, **means: float) -> dict:
    r: dict = {"reached_fraction": reached}
    for f in FIGURES:
        v = means.get(f, 1.0)
        r[f] = {"mean": v, "worst": v}
    return r


def _results(improved_wind_reached: float) -> dict:
    scen = ("paper", "wind", "mismatch")
    return {
        "paper": {s: _result(0.0, rms_path_error_m=10.0, saturated_fraction=0.4) for s in scen},
        "improved": {s: _result(improved_wind_reached if s == "wind" else 1.0,
                                rms_path_error_m=0.3, saturated_fraction=0.1,
                                input_total_variation=10.0) for s in scen},
        "pid": {s: _result(1.0, rms_path_error_m=1.0, saturated_fraction=0.3,
                           input_total_variation=4.0) for s in scen},
    }  # fmt: skip


def test_goals_are_met_only_when_every_seed_reaches() -> None:
    bm = _load()
    assert all(": met:" in line for line in bm.goals(_results(1.0)))
    lines = bm.goals(_results(0.9))
    not_met = [x for x in lines if "NOT met" in x]
    assert not_met == ["- `wind`: NOT met: reached on 90% of the seeds."]


def test_losses_list_every_figure_another_controller_wins() -> None:
    bm = _load()
    lost = bm.losses(_results(0.9))
    assert "- `wind`: improved reached on 90% of the seeds." in lost
    assert "- `wind`: pid reached more often (100% vs 90%)." in lost
    assert "- `paper`: pid has the lower input TV /s (4 vs 10)." in lost
    assert not any("RMS path error" in x for x in lost)  # improved's is the lowest


def _paired(p_value: float, median: float) -> dict:
    t = {"statistic": 0.0, "p_value": p_value, "pairs": 10, "nonzero": 10,
         "median_difference": median, "significant": p_value < 0.05}  # fmt: skip
    return {"wind": {"improved vs pid": {"time_to_target_s": t, "rms_path_error_m": t}}}


def test_significant_differences_say_which_controller_is_lower() -> None:
    bm = _load()
    lines = bm.significant_lines(_paired(0.002, -5.9))
    assert lines[0] == ("- `wind`: improved has the lower time to target s than pid "
                        "(median difference 5.9, p = 0.002).")  # fmt: skip
    assert bm.significant_lines(_paired(0.3, -5.9)) == []
    rows = bm.paired_table(_paired(0.002, -5.9))
    assert rows[2] == ("| `wind` | improved vs pid | -5.9, p = 0.002 **significant** "
                       "| -5.9, p = 0.002 **significant** |")  # fmt: skip


def test_losses_carry_the_paired_p_value() -> None:
    bm = _load()
    res = _results(1.0)
    for s in res["pid"].values():
        s["time_to_target_s"] = {"mean": 0.5, "worst": 0.5}
    lost = bm.losses({"improved": {"wind": res["improved"]["wind"]},
                      "pid": {"wind": res["pid"]["wind"]}}, paired=_paired(0.3, 0.5))  # fmt: skip
    assert (
        "- `wind`: pid has the lower time to target s (0.5 vs 1), p = 0.3, not significant." in lost
    )


def test_realization_section_carries_the_verdict() -> None:
    mod = _load()
    assert mod.realization_section(None) == []
    verdict = {"worse": [], "worse_uncorrected": ["paper: step ms"], "better": []}
    data = {"controller": "improved", "seeds": list(range(40)), "wall_s": 300.0,
            "base": {"improved.rollout_trig": "libm"}, "candidate": {},
            "comparison": {"paper": {}}, "verdict": verdict}  # fmt: skip
    text = "\n".join(mod.realization_section(data))
    assert "docs/realization.md, 300 s of flights" in text
    assert "- worse (Benjamini-Hochberg q < 0.05): none." in text
    assert "- worse before the correction (p < 0.05): paper: step ms." in text
