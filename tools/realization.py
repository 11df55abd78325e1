"""Does a change of the improved planner's math make any benchmark figure worse? Fly both on
the same seeds and compare them seed by seed.

    python tools/realization.py [--seeds 40] [--jobs 2] [--out docs]
    python tools/realization.py --base base.toml --candidate cand.toml --out /tmp/r
    python tools/realization.py --render-only      # rewrite realization.md from its JSON

A change that keeps the controller bit-identical to itself (the compiled kernel against the
numpy reference) changes no figure. A change of the math, even by one ulp (libm's sin/cos
against the polynomial ones of ``improved.rollout_trig = "poly"``), makes every flight a
different realization: the particle filter's resampling and the planner's weights turn a last-bit
difference into a different flight within seconds. Then each figure of docs/benchmarks.md moves
by chance, either way, and "no figure gets worse" can only be asked of the distribution: is the
candidate worse than the base beyond what the seeds can tell apart?

Both configurations fly every scenario of docs/benchmarks.md (``offboard.sim.scenarios``) on
seeds 0..N-1 (the same truth, noise, gusts and losses per seed). Per scenario and figure:
the means, the mean of the paired differences (candidate - base) with its 95 % bootstrap
interval, the two-sided Wilcoxon signed-rank p-value (``offboard.stats``), and for "reached" the
exact McNemar test on the seeds where only one of the two reached. A figure is **worse** when
its difference points the bad way (higher, or fewer reached) and its p-value stays below 0.05
after the Benjamini-Hochberg correction over all the tests of the run (scipy's
``false_discovery_control``); uncorrected p < 0.05 the bad way is listed too, as a warning.
The step time is wall clock, so it is shown but not judged.

Defaults: base = ``[improved] rollout_trig = "libm"`` (the realization of docs/benchmarks.md up
to offboard 0.1), candidate = the shipped defaults (``Config()``).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from offboard import stats
from offboard.compare import FIGURE_LABELS, FIGURES, Executor, Flight, run_flights
from offboard.config import Config, config_to_dict, load_config, with_overrides
from offboard.sim.scenarios import SCENARIOS

JUDGED = tuple(f for f in FIGURES if f != "controller_step_ms")
"""The figures a verdict is given for (controller_step_ms is wall clock: shown only)."""
LABELS = {"reached": "reached", **FIGURE_LABELS}
DEFAULT_BASE = {"improved.rollout_trig": "libm"}
CONTROLLER = "improved"


def mcnemar(base: list[bool], candidate: list[bool]) -> dict[str, Any]:
    """Exact McNemar test of paired reached flags: {base_only, candidate_only, p_value}."""
    from scipy import stats as sps

    if len(base) != len(candidate):
        raise ValueError(f"paired flags need equal lengths, got {len(base)} and {len(candidate)}")
    b_only = sum(1 for a, c in zip(base, candidate, strict=True) if a and not c)
    c_only = sum(1 for a, c in zip(base, candidate, strict=True) if c and not a)
    n = b_only + c_only
    p = 1.0 if n == 0 else float(sps.binomtest(c_only, n, 0.5).pvalue)
    return {"base_only": b_only, "candidate_only": c_only, "p_value": p}


def compare_figure(base: list[float], candidate: list[float]) -> dict[str, Any]:
    """Paired comparison of one figure over the seeds (candidate - base): the means, the mean
    difference with its 95 % bootstrap interval, and the Wilcoxon signed-rank p-value."""
    a = np.asarray(base, dtype=float)
    b = np.asarray(candidate, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"paired figures need equal non-empty 1-D shapes: {a.shape}, {b.shape}")
    d = b - a
    test = stats.paired_wilcoxon(b, a)
    return {
        "base_mean": float(np.mean(a)),
        "candidate_mean": float(np.mean(b)),
        "mean_difference": float(np.mean(d)),
        "difference_interval": stats.mean_interval(d),
        "p_value": test.p_value,
        "nonzero": test.nonzero,
    }


def compare_runs(
    base: dict[str, list[dict[str, Any]]], candidate: dict[str, list[dict[str, Any]]]
) -> dict[str, dict[str, dict[str, Any]]]:
    """{scenario: {figure: comparison}} of two per-seed tables ({scenario: [figures per seed]},
    the same seeds in the same order), "reached" included; every comparison carries
    ``worse_uncorrected`` and, after the Benjamini-Hochberg correction over all of them,
    ``q_value`` and ``worse``."""
    from scipy import stats as sps

    out: dict[str, dict[str, dict[str, Any]]] = {}
    for sc, rows_a in base.items():
        rows_b = candidate[sc]
        if [r["seed"] for r in rows_a] != [r["seed"] for r in rows_b]:
            raise ValueError(f"{sc}: the two runs were not flown on the same seeds")
        figs: dict[str, dict[str, Any]] = {}
        r = mcnemar([bool(x["reached"]) for x in rows_a], [bool(x["reached"]) for x in rows_b])
        r["bad_way"] = r["base_only"] > r["candidate_only"]
        figs["reached"] = r
        for f in FIGURES:
            c = compare_figure([x[f] for x in rows_a], [x[f] for x in rows_b])
            c["bad_way"] = c["mean_difference"] > 0.0
            figs[f] = c
        out[sc] = figs
    judged = [(sc, f) for sc in out for f in ("reached", *JUDGED)]
    p = np.array([out[sc][f]["p_value"] for sc, f in judged], dtype=float)
    q = sps.false_discovery_control(p) if p.size else p
    for (sc, f), qv in zip(judged, q, strict=True):
        c = out[sc][f]
        c["q_value"] = float(qv)
        c["worse_uncorrected"] = bool(c["bad_way"] and c["p_value"] < stats.SIGNIFICANCE)
        c["worse"] = bool(c["bad_way"] and qv < stats.SIGNIFICANCE)
    return out


def verdict(comparison: dict[str, dict[str, dict[str, Any]]]) -> dict[str, list[str]]:
    """{"worse": ["scenario: figure", ...], "worse_uncorrected": [...], "better": [...]}; better:
    the good way with corrected p < 0.05 (the step time excluded from all three)."""
    out: dict[str, list[str]] = {"worse": [], "worse_uncorrected": [], "better": []}
    for sc, figs in comparison.items():
        for f in ("reached", *JUDGED):
            c = figs[f]
            name = f"{sc}: {LABELS[f]}"
            if c["worse"]:
                out["worse"].append(name)
            elif c["worse_uncorrected"]:
                out["worse_uncorrected"].append(name)
            if not c["bad_way"] and c["q_value"] < stats.SIGNIFICANCE and _moved(c):
                out["better"].append(name)
    return out


def _moved(c: dict[str, Any]) -> bool:
    if "base_only" in c:
        return bool(c["candidate_only"] > c["base_only"])
    return bool(c["mean_difference"] < 0.0)


def _cfg(path: str | None, default: dict[str, Any]) -> Config:
    return load_config(path) if path else with_overrides(Config(), **default)


def fly(args: argparse.Namespace) -> dict[str, Any]:
    """Fly both configurations; the JSON of the run."""
    base, cand = _cfg(args.base, DEFAULT_BASE), _cfg(args.candidate, {})
    seeds = list(range(args.seeds))
    scenarios = list(SCENARIOS.values())
    executor = Executor(jobs=args.jobs, scheduler=args.scheduler)
    # The two configurations' flights of a seed side by side in one pool, so that the step
    # time (wall clock) of both meets the same load.
    tasks = [(cfg, Flight(CONTROLLER, sc, seed), None)
             for sc in scenarios for seed in seeds for cfg in (base, cand)]  # fmt: skip
    t0 = time.perf_counter()
    figures = run_flights(tasks, executor)
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {"base": {}, "candidate": {}}
    for (cfg, flight, _), fig in zip(tasks, figures, strict=True):
        row = {"seed": flight.seed, **{k: v for k, v in fig.items() if k != "path_ned_m"}}
        side = runs["base" if cfg is base else "candidate"]
        side.setdefault(flight.scenario.name, []).append(row)
    wall_s = time.perf_counter() - t0
    comparison = compare_runs(runs["base"], runs["candidate"])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"  # fmt: skip
    return {
        "controller": CONTROLLER,
        "seeds": seeds,
        "base": _differences(config_to_dict(base), config_to_dict(Config())),
        "candidate": _differences(config_to_dict(cand), config_to_dict(Config())),
        "per_seed": runs,
        "comparison": comparison,
        "verdict": verdict(comparison),
        "wall_s": round(wall_s, 1),
        "executor": executor.describe(),
        "commit": commit,
    }


def _differences(cfg: dict[str, Any], default: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """The dotted keys where cfg departs from the defaults."""
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            out.update(_differences(v, default.get(k, {}), f"{prefix}{k}."))
        elif default.get(k) != v:
            out[f"{prefix}{k}"] = v
    return out


def _cell(c: dict[str, Any], figure: str) -> str:
    if figure == "reached":
        return (f"base only {c['base_only']}, candidate only {c['candidate_only']}; "
                f"p = {c['p_value']:.2g}{_mark(c)}")  # fmt: skip
    iv = c["difference_interval"]
    ivs = f" [{_g(iv[0])}, {_g(iv[1])}]" if iv else ""
    return (f"{_g(c['base_mean'])} -> {_g(c['candidate_mean'])}: {c['mean_difference']:+.3g}"
            f"{ivs}, p = {c['p_value']:.2g}{_mark(c)}")  # fmt: skip


def _mark(c: dict[str, Any]) -> str:
    if c.get("worse"):
        return " **worse**"
    if c.get("worse_uncorrected"):
        return " (worse uncorrected)"
    return ""


def _g(v: float) -> str:
    return f"{v:.3g}" if math.isfinite(v) and abs(v) < 100 else f"{v:.0f}"


def _setting(d: dict[str, Any]) -> str:
    return ", ".join(f"`{k} = {json.dumps(v)}`" for k, v in d.items()) or "the defaults"


def summary_lines(data: dict[str, Any]) -> list[str]:
    """The verdict in a few lines (also docs/benchmarks.md's section)."""
    v, n = data["verdict"], len(data["seeds"])
    judged = ("reached", *JUDGED)
    tests = sum(1 for figs in data["comparison"].values() for f in figs if f in judged)
    lines = [
        f"{data['controller']} with {_setting(data['candidate'])} (candidate) against "
        f"{_setting(data['base'])} (base), {n} seeds per scenario, {tests} paired tests:",
        "",
        "- worse (Benjamini-Hochberg q < 0.05): "
        + (", ".join(v["worse"]) if v["worse"] else "none") + ".",
        "- worse before the correction (p < 0.05): "
        + (", ".join(v["worse_uncorrected"]) if v["worse_uncorrected"] else "none") + ".",
        "- better (q < 0.05): " + (", ".join(v["better"]) if v["better"] else "none") + ".",
    ]  # fmt: skip
    return lines


def render(data: dict[str, Any]) -> str:
    """realization.md from the run's JSON."""
    seeds = data["seeds"]
    lines = [
        "# A change of the planner's math, judged seed by seed",
        "",
        f"Generated by `python tools/realization.py --seeds {len(seeds)}` at commit "
        f"`{data['commit']}`; {data['wall_s']:.0f} s of flights on {data['executor']}. Do not "
        "edit by hand: rerun it. How and why: the docstring of tools/realization.py.",
        "",
    ]
    lines += summary_lines(data)
    lines += ["", "Per scenario: base mean -> candidate mean: mean difference (candidate - base) "
              "[95 % bootstrap interval], Wilcoxon p; reached: the seeds where only one of the "
              "two reached, exact McNemar p. The step time is wall clock on a shared machine: "
              "shown, not judged.", ""]  # fmt: skip
    figures = ("reached", *FIGURES)
    for sc, figs in data["comparison"].items():
        lines += [f"## `{sc}`", "", "| figure | comparison |", "|---|---|"]
        lines += [f"| {LABELS[f]} | {_cell(figs[f], f)} |" for f in figures]
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scheduler", metavar="tcp://HOST:8786", help="fly on a dask cluster")
    ap.add_argument(
        "--base",
        metavar="FILE.toml",
        help='the base configuration (default: [improved] rollout_trig = "libm")',
    )
    ap.add_argument(
        "--candidate",
        metavar="FILE.toml",
        help="the candidate configuration (default: the shipped defaults)",
    )
    ap.add_argument("--out", default="docs", help="directory of realization.md (default docs)")
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="fly nothing: rewrite realization.md from realization.json",
    )
    args = ap.parse_args()  # fmt: skip
    if args.seeds < 2:
        ap.error("--seeds: need at least 2 for a paired test")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "realization.json"
    if args.render_only:
        data = json.loads(path.read_text(encoding="utf-8"))
    else:
        data = fly(args)
        path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    (out / "realization.md").write_text(render(data), encoding="utf-8")
    print("\n".join(summary_lines(data)))
    print(f"wrote {out / 'realization.md'} ({data['wall_s']:.0f} s of flights)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
