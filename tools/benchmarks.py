"""Write docs/benchmarks.md (+ docs/benchmarks.json, docs/img/*.png) from a fresh run of
``offboard compare`` and ``offboard bench``: anyone can repeat it.

    pip install -e ".[plot]"          # matplotlib, for the figures (the tables need nothing)
    python tools/benchmarks.py [--seeds 10] [--jobs 2] [--scheduler tcp://HOST:8786] [--out docs]
    python tools/benchmarks.py --render-only      # rewrite benchmarks.md from benchmarks.json

Takes about 20 minutes with 2 jobs on a 2-core machine: 10 seeds x 3 controllers x 5 scenarios,
then 10 seeds x 4 ablations of the improved planner x 3 scenarios, then the step timings.
Every mean carries its 95 % bootstrap interval, every reached fraction its Wilson interval, and
the controllers are compared seed by seed (Wilcoxon signed-rank, ``offboard.stats``). The
figures of ``tools/scaling.py`` (docs/scaling.json), when present, are shown too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from offboard import plotting, stats
from offboard.bench import time_controller_step
from offboard.compare import (
    FIGURE_LABELS,
    FIGURES,
    PAIRED_FIGURES,
    Executor,
    plot_paths,
    run_comparison,
)
from offboard.config import CONTROLLERS, Config, with_overrides
from offboard.sim.scenarios import SCENARIOS
from offboard.simulate import simulate

FIG4_STEPS = (10, 100, 200)
# Each change of the improved PF-MPC taken away alone (docs/controllers.md).
ABLATIONS: dict[str, dict[str, Any]] = {
    "without warm start": {"improved.warm_start": False},
    "without averaging (best sequence)": {"improved.averaging": False},
    "white input noise": {"improved.noise_smoothing": 0.0},
    "without disturbance observer": {"improved.disturbance_time_constant_s": 0.0},
}
ABLATION_SCENARIOS = ("paper", "wind", "mismatch")
ABLATION_FIGURES = (
    "time_to_target_s",
    "rms_path_error_m",
    "final_distance_m",
    "saturated_fraction",
    "input_total_variation",
)
BENCH_PARTICLES = (20, 100, 1000)
LABELS = FIGURE_LABELS


def fig4(cfg: Config, controller: str, path: Path, seed: int = 0) -> None:
    """The paper's Fig. 4: at k = 10, 100, 200 the vehicle's path so far with the particles'
    predicted trajectories, and the inputs so far with the particles' input sequences."""
    plt = plotting.pyplot()
    assert plt is not None, "fig4 needs matplotlib"
    c = with_overrides(cfg, controller=controller)
    sc = SCENARIOS["paper"]
    r = simulate(c, sc.target_ned_m, seed=seed, duration_s=sc.duration_s, keep_plans=FIG4_STEPS)
    step = c.improved.step_s if controller == "improved" else c.dt_s
    fig, ax = plt.subplots(len(FIG4_STEPS), 2, figsize=(12, 3.2 * len(FIG4_STEPS)))
    for row, k in enumerate(FIG4_STEPS):
        plan = r.plans[k]
        t0 = r.t_s[k]
        traj = plan.trajectories()  # (M, N_P + 1, 3)
        th = t0 + step * np.arange(traj.shape[1])
        a = ax[row, 0]
        for m in range(traj.shape[0]):
            a.plot(th, traj[m, :, 0], color="tab:blue", alpha=0.25, lw=0.8)
            a.plot(th, -traj[m, :, 2], color="tab:orange", alpha=0.25, lw=0.8)
        a.plot(r.t_s[: k + 1], r.true_ned_m[: k + 1, 0], color="tab:blue", lw=2, label="north x")
        a.plot(r.t_s[: k + 1], -r.true_ned_m[: k + 1, 2], color="tab:orange", lw=2,
               label="altitude -d")  # fmt: skip
        a.set(xlabel="time s", ylabel="m", title=f"({'ace'[row]}) state, k = {k} "
              f"({controller}; thin: predicted particles)")  # fmt: skip
        a.legend(fontsize=8, loc="upper left")
        b = ax[row, 1]
        seq = plan.input_sequences()  # (N_P, M, 4)
        ti = t0 + step * np.arange(seq.shape[0])
        for m in range(seq.shape[1]):
            b.plot(ti, seq[:, m, 0], color="tab:green", alpha=0.25, lw=0.8)
            b.plot(ti, seq[:, m, 2], color="tab:red", alpha=0.25, lw=0.8)
        b.plot(r.t_s[: k + 1], r.commands[: k + 1, 0], color="tab:green", lw=2, label="thrust")
        b.plot(r.t_s[: k + 1], r.commands[: k + 1, 2], color="tab:red", lw=2,
               label="pitch rate q rad/s")  # fmt: skip
        b.set(xlabel="time s", title=f"({'bdf'[row]}) input, k = {k}")
        b.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def bench(cfg: Config) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for c in CONTROLLERS:
        out[c] = {}
        for m in BENCH_PARTICLES:
            reps = 300 if m <= 100 else 100
            out[c][str(m)] = time_controller_step(with_overrides(cfg, controller=c), m, reps)
    return out


def timed_bench(cfg: Config) -> dict[str, Any]:
    """The step timings with the machine's 1-minute load average before and after them."""
    before = os.getloadavg()[0]
    timings = bench(cfg)
    return {"bench_controller_step_ms": timings,
            "bench_load": [round(before, 2), round(os.getloadavg()[0], 2)]}  # fmt: skip


def table(results: dict[str, dict[str, Any]], scenario: str) -> list[str]:
    cols = ["reached", *(LABELS[f] for f in FIGURES)]
    lines = ["| controller | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for c, by_s in results.items():
        r = by_s[scenario]
        cells = [f"{r['reached_fraction']:.0%}" + _interval_pct(r.get("reached_interval"))]
        for f in FIGURES:
            cells.append(
                f"{_fmt(r[f]['mean'])}{_interval(r[f].get('interval'))} / {_fmt(r[f]['worst'])}"
            )
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return lines


def _interval(iv: list[float] | None) -> str:
    return f" [{_fmt(iv[0])}, {_fmt(iv[1])}]" if iv else ""


def _interval_pct(iv: list[float] | None) -> str:
    return f" [{iv[0]:.0%}, {iv[1]:.0%}]" if iv else ""


def paired_table(paired: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """One row per scenario and controller pair: median difference A - B and p per figure."""
    cols = [f"{LABELS[f]}: median A - B, p" for f in PAIRED_FIGURES]
    lines = ["| scenario | A vs B | " + " | ".join(cols) + " |", "|---" * (len(cols) + 2) + "|"]
    for sc, pairs in paired.items():
        for pair, by_fig in pairs.items():
            cells = []
            for f in PAIRED_FIGURES:
                t = by_fig[f]
                mark = " **significant**" if t["significant"] else ""
                if t["nonzero"] == 0:
                    cells.append("equal on every seed")
                else:
                    cells.append(f"{t['median_difference']:+.3g}, p = {t['p_value']:.2g}{mark}")
            lines.append(f"| `{sc}` | {pair} | " + " | ".join(cells) + " |")
    return lines


def significant_lines(paired: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """The significant differences in words: which controller is lower, by how much."""
    out = []
    for sc, pairs in paired.items():
        for pair, by_fig in pairs.items():
            a, b = pair.split(" vs ")
            for f, t in by_fig.items():
                if t["significant"]:
                    lower, higher = (a, b) if t["median_difference"] < 0 else (b, a)
                    out.append(f"- `{sc}`: {lower} has the lower {LABELS[f]} than {higher} "
                               f"(median difference {abs(t['median_difference']):.3g}, "
                               f"p = {t['p_value']:.2g}).")  # fmt: skip
    return out


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def losses(
    results: dict[str, dict[str, Any]],
    ours: str = "improved",
    paired: dict[str, dict[str, dict[str, Any]]] | None = None,
) -> list[str]:
    """Every scenario and figure where another controller's mean beats ours by > 5 % (with the
    paired test's p-value where there is one)."""
    out = []
    for sc, r in results[ours].items():
        if r["reached_fraction"] < 1.0:
            out.append(f"- `{sc}`: {ours} reached on {r['reached_fraction']:.0%} of the seeds.")
        for other, by_s in results.items():
            if other == ours:
                continue
            o = by_s[sc]
            if o["reached_fraction"] > r["reached_fraction"]:
                theirs_r, mine_r = o["reached_fraction"], r["reached_fraction"]
                out.append(f"- `{sc}`: {other} reached more often "
                           f"({theirs_r:.0%} vs {mine_r:.0%}).")  # fmt: skip
            for f in FIGURES:
                mine, theirs = r[f]["mean"], o[f]["mean"]
                if theirs < 0.95 * mine and mine - theirs > 1e-3:
                    out.append(f"- `{sc}`: {other} has the lower {LABELS[f]} "
                               f"({_fmt(theirs)} vs {_fmt(mine)})"
                               f"{_p_note(paired, sc, ours, other, f)}.")  # fmt: skip
    return out


def _p_note(paired: dict[str, dict[str, dict[str, Any]]] | None, sc: str, a: str, b: str,
            figure: str) -> str:  # fmt: skip
    pairs = (paired or {}).get(sc, {})
    t = (pairs.get(f"{a} vs {b}") or pairs.get(f"{b} vs {a}") or {}).get(figure)
    if t is None:
        return ""
    return f", p = {t['p_value']:.2g}" + (
        ", significant" if t["significant"] else ", not significant"
    )


def goals(results: dict[str, dict[str, Any]]) -> list[str]:
    out = []
    for sc in ABLATION_SCENARIOS:
        if sc not in results.get("improved", {}):
            continue
        r = results["improved"][sc]
        checks = [
            (r["reached_fraction"] == 1.0, f"reached on {r['reached_fraction']:.0%} of the seeds"),
        ]
        if "paper" in results:
            p = results["paper"][sc]["rms_path_error_m"]["mean"]
            mine = r["rms_path_error_m"]["mean"]
            checks.append((mine < p, f"RMS path error {_fmt(mine)} m vs paper {_fmt(p)} m"))
        if "pid" in results:
            q = results["pid"][sc]["saturated_fraction"]["mean"]
            mine = r["saturated_fraction"]["mean"]
            checks.append((mine <= q, f"saturated {_fmt(mine)} vs pid {_fmt(q)}"))
        for ok, text in checks:
            out.append(f"- `{sc}`: {'met' if ok else 'NOT met'}: {text}.")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--scheduler", metavar="tcp://HOST:8786", help="fly on a dask cluster")
    ap.add_argument("--out", default="docs", help="directory of benchmarks.md (default docs)")
    ap.add_argument("--render-only", action="store_true",
                    help="fly nothing: rewrite benchmarks.md from benchmarks.json")  # fmt: skip
    ap.add_argument("--bench-only", action="store_true",
                    help="fly nothing: time the controller step again (in a quiet minute) into "
                    "benchmarks.json, then rewrite benchmarks.md")  # fmt: skip
    args = ap.parse_args()
    out = Path(args.out)
    img = out / "img"
    if args.render_only or args.bench_only:
        data = json.loads((out / "benchmarks.json").read_text(encoding="utf-8"))
        figures = existing_figures(out, data["seeds"])
        if args.bench_only:
            data.update(timed_bench(Config()))
            (out / "benchmarks.json").write_text(json.dumps(data, indent=1) + "\n", "utf-8")
    else:
        data, figures = fly_all(args, img)
        (out / "benchmarks.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    md = render(data, figures, load_scaling(out / "scaling.json"),
                load_real_autopilots(out / "real_autopilots.json"),
                load_realization(out / "realization.json"))  # fmt: skip
    (out / "benchmarks.md").write_text(md, encoding="utf-8")
    print(f"wrote {out / 'benchmarks.md'} ({data['compare_wall_s']:.0f} s of flights)")
    return 0


def fly_all(args: argparse.Namespace, img: Path) -> tuple[dict[str, Any], list[tuple[str, str]]]:
    """Fly the comparison, the ablations and the step timings; (benchmarks.json, figures)."""
    img.mkdir(parents=True, exist_ok=True)
    cfg = Config()
    seeds = list(range(args.seeds))
    scenarios = list(SCENARIOS.values())
    executor = Executor(jobs=args.jobs, scheduler=args.scheduler)
    t0 = time.perf_counter()
    comp = run_comparison(cfg, list(CONTROLLERS), scenarios, seeds, executor, keep_paths=True)
    results = comp.results
    ablation = {"improved (all changes)": {n: results["improved"][n] for n in ABLATION_SCENARIOS}}
    for name, over in ABLATIONS.items():
        res = run_comparison(
            with_overrides(cfg, **over),
            ["improved"],
            [SCENARIOS[n] for n in ABLATION_SCENARIOS],
            seeds,
            executor,
        )
        ablation[name] = res.results["improved"]
    compare_s = time.perf_counter() - t0
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"  # fmt: skip
    data = {"seeds": seeds, "results": results, "paired_tests": comp.paired,
            "per_seed": comp.per_seed, "ablation": ablation,
            **timed_bench(cfg), "executor": executor.describe(),
            "commit": commit, "compare_wall_s": round(compare_s, 1),
            "platform": platform_line()}  # fmt: skip
    figures = []
    if plotting.pyplot() is not None:
        for c in ("paper", "improved"):
            fig4(cfg, c, img / f"fig4_{c}.png")
            figures.append((f"Fig. 4 reproduction, {c} planner (seed 0)", f"img/fig4_{c}.png"))
        for p in plot_paths(img, cfg, scenarios, comp.paths, seeds[0]):
            figures.append((f"paths in `{p.stem[6:]}` (seed {seeds[0]})", f"img/{p.name}"))
    return data, figures


def existing_figures(out: Path, seeds: list[int]) -> list[tuple[str, str]]:
    figures = []
    for c in ("paper", "improved"):
        if (out / "img" / f"fig4_{c}.png").exists():
            figures.append((f"Fig. 4 reproduction, {c} planner (seed 0)", f"img/fig4_{c}.png"))
    for name in SCENARIOS:
        if (out / "img" / f"paths_{name}.png").exists():
            figures.append((f"paths in `{name}` (seed {seeds[0]})", f"img/paths_{name}.png"))
    return figures


def platform_line() -> str:
    return (f"{platform.platform()} ({os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"numpy {np.__version__})")  # fmt: skip


def load_scaling(path: Path) -> dict[str, Any] | None:
    """tools/scaling.py's figures, or None when it has not been run."""
    try:
        return dict(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError):
        return None


def load_real_autopilots(path: Path) -> dict[str, Any] | None:
    """docs/real_autopilots.json, the summary tools/real_autopilots.py writes, or None."""
    if not path.exists():
        return None
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def real_autopilots_section(data: dict[str, Any] | None) -> list[str]:
    """The "Real autopilots" section: the SITL flights are not flown here (they need the SITLs
    and real time); their last summary, from tools/real_autopilots.py's real_autopilots.json."""
    if data is None:
        return ["## Real autopilots", "",
                "Not run: `python tools/real_autopilots.py` flies PX4 SIH and ArduCopter SITL "
                "and writes this section.", ""]  # fmt: skip
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from real_autopilots import benchmarks_section

    lines: list[str] = benchmarks_section(data["cells"], data["note"])
    return lines


def load_realization(path: Path) -> dict[str, Any] | None:
    """docs/realization.json, the paired comparison tools/realization.py writes, or None."""
    if not path.exists():
        return None
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def realization_section(data: dict[str, Any] | None) -> list[str]:
    """The "A change of the math" section: tools/realization.py's verdict on the improved
    planner's last change of realization (the trig of its rollout), seed by seed."""
    if data is None:
        return []
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from realization import summary_lines

    return ["## A change of the planner's math, judged seed by seed", "",
            "A change of the math, even by one ulp (libm's sin and cos against the polynomial "
            "ones of `improved.rollout_trig`), makes every flight another realization, so each "
            "figure above moves by chance, either way. tools/realization.py flies the two "
            "configurations on more seeds and tests each figure seed by seed "
            f"(docs/realization.md, {data['wall_s']:.0f} s of flights):", "",
            *summary_lines(data), ""]  # fmt: skip


def render(data: dict[str, Any], figures: list[tuple[str, str]],
           scaling: dict[str, Any] | None = None,
           real_autopilots: dict[str, Any] | None = None,
           realization: dict[str, Any] | None = None) -> str:  # fmt: skip
    results, ablation = data["results"], data["ablation"]
    timings, seeds = data["bench_controller_step_ms"], data["seeds"]
    commit, compare_s = data["commit"], data["compare_wall_s"]
    paired = data.get("paired_tests", {})
    cfg = Config()
    lines = [
        "# Benchmarks: paper PF-MPC, improved PF-MPC and the cascaded PID",
        "",
        f"Generated by `python tools/benchmarks.py --seeds {len(seeds)}` at commit `{commit}` "
        f"on {data.get('platform') or platform_line()}; {compare_s:.0f} s of flights on "
        f"{data.get('executor', 'a process pool')}. Do not edit by hand: rerun it.",
        "",
        f"Seeds {seeds[0]}..{seeds[-1]} ({len(seeds)}), the same for every controller (same "
        "truth, noise, gusts and lost samples per seed). M = "
        f"{cfg.filter.particles} particles, N_P = {cfg.planner.horizon}, dt = {cfg.dt_s} s. "
        "Reached: within 0.5 m of the target for at least 1 s; a seed that never reached counts "
        "the scenario's duration as its time to target. Each cell is mean [95 % interval] / worst "
        "(the largest value) over the seeds: the interval of a mean is a bootstrap (BCa, "
        f"{stats.BOOTSTRAP_RESAMPLES} resamples, seeded) interval, that of reached a Wilson score "
        "interval (with 10 seeds, 100 % reached still only bounds the true rate above 72 %). "
        "Path error is the distance of the true position from the "
        "eq. 27 curve from start to target (it does not reward progress: a vehicle that stays "
        "on the curve near the start scores well); saturated: commands with the thrust or a "
        "rate at its limit (within 1 % of its range); input TV: sum of |change| of (thrust, p, q, "
        "r) between commands, per second; step ms: the controller's mean update time in that "
        "flight (wall clock, noisy).",
        "",
        "The raw figures are in `benchmarks.json`; `offboard compare --seeds "
        f"{len(seeds)} --json PATH` gives the same flights.",
        "",
    ]
    for sc in SCENARIOS.values():
        if sc.name not in next(iter(results.values())):
            continue
        lines += [f"## `{sc.name}`: {sc.description} ({sc.duration_s:.0f} s)", ""]
        lines += table(results, sc.name)
        lines.append("")
    if paired:
        lines += ["## Which differences are significant", "",
                  "Every pair of controllers flown on the same seeds, per scenario: the median "
                  "over the seeds of the difference A - B (negative: A is lower, i.e. better) and "
                  "the two-sided p-value of the Wilcoxon signed-rank test (exact while no two "
                  f"differences tie; with {len(seeds)} seeds its smallest possible value is "
                  f"2/2^{len(seeds)} = {2 / 2 ** len(seeds):.2g}). **significant**: "
                  f"p < {stats.SIGNIFICANCE}, uncorrected for the "
                  f"{sum(len(v) * len(PAIRED_FIGURES) for v in paired.values())} tests "
                  "(at that level about 1 in 20 tests of equal controllers would be called "
                  "significant by chance).", ""]  # fmt: skip
        lines += paired_table(paired)
        lines += ["", "In words:", ""]
        lines += significant_lines(paired) or ["- no difference is significant."]
        lines.append("")
    lines += ["## The issue's goals", "",
              "On `paper`, `wind` and `mismatch`, the improved PF-MPC should reach the target on "
              "every seed, with a lower RMS path error than `paper` and no more saturation than "
              "`pid` (checked from the tables above):", ""]  # fmt: skip
    lines += goals(results)
    lines.append("")
    lines += ["## Ablation: the improved PF-MPC with one change taken away", "",
              "Same seeds; mean over them of: reached, "
              + ", ".join(LABELS[f] for f in ABLATION_FIGURES) + ".", ""]  # fmt: skip
    for n in ABLATION_SCENARIOS:
        cols = ["reached", *(LABELS[f] for f in ABLATION_FIGURES)]
        lines += [f"`{n}`:", "", "| variant | " + " | ".join(cols) + " |",
                  "|---" * (len(cols) + 1) + "|"]  # fmt: skip
        for variant, by_s in ablation.items():
            r = by_s[n]
            cells = [f"{r['reached_fraction']:.0%}",
                     *(_fmt(r[f]["mean"]) for f in ABLATION_FIGURES)]  # fmt: skip
            lines.append(f"| {variant} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Controller step time (`offboard bench`)", "",
              "p50 / p99 ms of one full update (filter + policy) on this machine"
              + _load_words(data.get("bench_load")) + ":", "",
              "| controller | " + " | ".join(f"M = {m}" for m in BENCH_PARTICLES) + " |",
              "|---" * (len(BENCH_PARTICLES) + 1) + "|"]  # fmt: skip
    for c, by_m in timings.items():
        lines.append(f"| {c} | " + " | ".join(
            f"{by_m[str(m)]['p50']:.2f} / {by_m[str(m)]['p99']:.2f}" for m in BENCH_PARTICLES
        ) + " |")  # fmt: skip
    lines += ["", "## Where PF-MPC loses", "",
              "Every scenario and figure where another controller's mean is more than 5 % "
              "better than the improved PF-MPC's (computed from the table above):", ""]  # fmt: skip
    lines += losses(results, paired=paired) or ["- nowhere."]
    lines += ["", "See docs/controllers.md for what each controller does, why the paper's "
              "planner as written does not reach the target, and these losses in words.",
              ""]  # fmt: skip
    lines += scaling_section(scaling)
    lines += real_autopilots_section(real_autopilots)
    lines += realization_section(realization)
    if figures:
        lines += ["## Figures", ""]
        for title, rel in figures:
            lines += [f"### {title}", "", f"![{title}]({rel})", ""]
    else:
        lines += ["(matplotlib was not installed: no figures.)", ""]
    lines += ["## Measured by hand", "",
              "The rounds of work on the compiled kernel, the lockstep demo and `offboard "
              "compare`, with the load of the machine at the time: docs/performance.md.",
              ""]  # fmt: skip
    return "\n".join(lines)


def _load_words(load: list[float] | None) -> str:
    if not load:
        return ""
    cores = os.cpu_count() or 1
    return f" (1-minute load average {load[0]:g} before, {load[1]:g} after, on {cores} cores)"


def scaling_section(scaling: dict[str, Any] | None) -> list[str]:
    """The figures of tools/scaling.py (docs/scaling.json): executors for a small sweep and the
    throughput of 1 and 2 dask workers."""
    lines = ["## Executors and scaling (`tools/scaling.py`)", ""]
    if scaling is None:
        return [*lines, "(not measured: run `python tools/scaling.py`.)", ""]
    small = scaling.get("small")
    if small:
        lines += [f"Small sweep ({small['flights']} flights: {small['what']}), wall clock "
                  "including starting the workers, every executor in one run of the script "
                  f"(machine {scaling.get('machine', '')}):", "",
                  "| executor | wall s |", "|---|---|"]  # fmt: skip
        for name, wall in small["wall_s"].items():
            lines.append(f"| {name} | {wall:.2f} |")
        lines += ["", small["verdict"], ""]
    big = scaling.get("throughput")
    if big:
        lines += [f"{big['flights']} flights ({big['what']}) on a dask LocalCluster on loopback "
                  f"(one thread per worker), {scaling.get('platform', '')}:", "",
                  "| workers | wall s | flights/s |", "|---|---|---|"]  # fmt: skip
        for n, row in big["workers"].items():
            lines.append(f"| {n} | {row['wall_s']:.1f} | {row['flights_per_s']:.2f} |")
        lines += ["", f"Throughput ratio 2 workers / 1 worker: {big['ratio']:.2f}. This machine "
                  f"has {scaling.get('cpus', '?')} cores, shared with other work while this ran, "
                  "so 2 bounds the ratio, and other people's jobs took part of the second core "
                  "(a ratio below 2 measures that as much as dask); more hosts: docs/sweeps.md.",
                  ""]  # fmt: skip
    return lines


if __name__ == "__main__":
    sys.exit(main())
