"""Benchmark on real autopilot SITLs: ``offboard fly`` on PX4 SIH and ArduCopter SITL.

    python tools/real_autopilots.py [--runs 3] [--autopilots px4,arducopter]
        [--controllers improved,pid] [--out docs/real_autopilots.md] [--work DIR]
    python tools/real_autopilots.py --render RESULTS.json [--out docs/real_autopilots.md]

Boots each SITL once (tests/sitl.py: own process group, free ports, killed by PID), then per
controller, target and run: a pid leg back to the start point (0, 0, -3) that is not measured,
then the measured flight ``offboard fly --profile P --controller C --target T --duration D``
with D = 15 s for 5,0,-3 and 25 s for 20,0,-5 (the issue's limits). It writes the "Real
autopilots" section into --out: per run time to target, final distance, saturated fraction
(commands at a thrust or rate limit), loop latency, deadline misses against the autopilot's own
telemetry rate, achieved telemetry rate; the path plots beside it; and the profile ``offboard
identify`` fits to the first measured flight of each autopilot against the hand-written one.

Real time on a machine shared with others: the figures carry that noise (the section says so).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

import sitl  # noqa: E402  (tests/sitl.py: the SITL launchers)

from offboard.cli import main as offboard_main  # noqa: E402

PROFILES = {"px4": "px4-sih-quadx", "arducopter": "arducopter-sitl"}
TARGETS = {"5,0,-3": 15.0, "20,0,-5": 25.0}  # target -> duration (the limit to reach), s
START = "0,0,-3"


def fly(
    url: str,
    profile: str,
    controller: str,
    target: str,
    duration_s: float,
    log: Path,
    quiet: bool = True,
) -> dict[str, Any]:
    """One ``offboard fly``; its summary (exit_code inside)."""
    argv = [
        "fly",
        "--connect",
        url,
        "--profile",
        profile,
        "--controller",
        controller,
        "--target",
        target,
        "--duration",
        f"{duration_s:g}",
        "--connect-timeout",
        "30",
        "--log",
        str(log),
    ]
    if quiet:
        argv.append("--quiet")
    code = offboard_main(argv)
    run = json.loads((log / "run.json").read_text())
    s = dict(run.get("summary") or {})
    s["exit_code"] = code
    s.update(flight_figures(log, run))
    return s


def flight_figures(log: Path, run: dict[str, Any]) -> dict[str, Any]:
    """Saturated fraction and the path, from the tlog's controlled samples."""
    from offboard.config import config_from_dict
    from offboard.link.tlog import read_flight

    cfg = config_from_dict(run["config"])
    lim = np.asarray(cfg.vehicle.max_rate_rad_s)
    S = [s for s in read_flight(log / "offboard.tlog") if s.controlled and s.recorded is not None]
    if not S:
        return {"saturated_fraction": None, "path": []}
    cmds = [s.recorded for s in S if s.recorded is not None]
    th = np.array([c.thrust for c in cmds])
    rates = np.array([c.rates_frd_rad_s for c in cmds])
    sat = (th <= 1e-3) | (th >= 1 - 1e-3) | np.any(np.abs(rates) >= lim * (1 - 1e-6), axis=1)
    t0 = S[0].obs.t_s
    path = [[round(s.obs.t_s - t0, 3), *(round(float(x), 3) for x in s.obs.pos_ned_m)] for s in S]
    return {"saturated_fraction": float(np.mean(sat)), "path": path}


def load_average() -> str:
    """The 1, 5 and 15 min load averages (``uptime``'s figures) as "a b c"."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "-"


def step_cpu_ms(log: Path) -> dict[str, Any]:
    """Replay the flight's controller on its own samples and time each step with the thread's
    CPU time as well as the wall clock: the step's own cost, without the descheduling a shared
    machine adds to the wall time. ``matched`` = commands reproduced of ``compared``."""
    from offboard.config import config_from_dict
    from offboard.controller import make_controller
    from offboard.flight.step import step_on_wire
    from offboard.link import convert
    from offboard.link.tlog import read_flight
    from offboard.replay import same_command

    run = json.loads((log / "run.json").read_text())
    cfg = config_from_dict(run["config"])
    target = np.asarray(run["target_ned_m"], dtype=float)
    ctrl = make_controller(cfg, target, int(run.get("seed", 0)))
    cpu, wall, matched, compared = [], [], 0, 0
    for s in read_flight(log / "offboard.tlog"):
        if not s.controlled:
            continue
        c0, w0 = time.thread_time(), time.perf_counter()
        step = step_on_wire(ctrl, s.obs, cfg.vehicle.max_rate_rad_s)
        cpu.append((time.thread_time() - c0) * 1e3)
        wall.append((time.perf_counter() - w0) * 1e3)
        if s.recorded is not None:
            compared += 1
            matched += same_command(convert.as_sent(step.command), s.recorded)
    if not cpu:
        return {"cpu_p50": None, "cpu_p99": None, "matched": 0, "compared": 0}
    return {
        "cpu_p50": float(np.percentile(cpu, 50)),
        "cpu_p99": float(np.percentile(cpu, 99)),
        "wall_p99": float(np.percentile(wall, 99)),
        "matched": matched,
        "compared": compared,
    }


def boot(kind: str, work: Path, speed: float | None) -> sitl.Px4Sih | sitl.ArduCopterSitl:
    v: sitl.Px4Sih | sitl.ArduCopterSitl
    if kind == "px4":
        v = sitl.Px4Sih(work, speed_factor=speed)
    else:
        # PILOT_SPEED_DN 10 cm/s: between legs the vehicle waits in LOITER, where SITL's
        # throttle input (stick down) would sink it at 2.5 m/s towards the ground.
        params: dict[str, float] = {"GUID_OPTIONS": 8, "ATC_ANGLE_BOOST": 0, "PILOT_SPEED_DN": 10}
        v = sitl.ArduCopterSitl(work, params=params, tcp=True)
    v.wait_ready()
    return v


def run_autopilot(kind: str, args: argparse.Namespace, work: Path) -> dict[str, Any]:
    profile = PROFILES[kind]
    vehicle = boot(kind, work / kind / "sitl", args.px4_speed if kind == "px4" else None)
    results: list[dict[str, Any]] = []
    ident: dict[str, Any] | None = None
    try:
        # The first leg takes off (and on ArduCopter waits for its pre-arm checks).
        fly(vehicle.url, profile, "pid", START, 15.0, work / kind / "takeoff")
        for controller in args.controllers:
            for target, limit_s in TARGETS.items():
                for i in range(args.runs):
                    back = work / kind / f"back-{controller}-{target}-{i}"
                    fly(vehicle.url, profile, "pid", START, 12.0, back)
                    log = work / kind / f"{controller}-{target.replace(',', '_')}-{i}"
                    t = time.monotonic()
                    load_before = load_average()
                    s = fly(vehicle.url, profile, controller, target, limit_s, log)
                    s.update(
                        controller=controller,
                        target=target,
                        run=i,
                        log=str(log),
                        wall_s=round(time.monotonic() - t, 1),
                        limit_s=limit_s,
                        load=f"{load_before} / {load_average()}",
                    )
                    results.append(s)
                    print(f"{kind} {controller} {target} run {i}: " + line(s), flush=True)
                    if ident is None:
                        ident = identify(log, profile)
    finally:
        vehicle.stop()
    # After the SITL stopped, so that the replays take no CPU from a real-time flight.
    for s in results:
        s["step_cpu_ms"] = step_cpu_ms(Path(s["log"]))
    return {"kind": kind, "profile": profile, "runs": results, "identify": ident}


def identify(log: Path, profile: str) -> dict[str, Any]:
    from offboard.cli.args import config_from_args
    from offboard.identify import compare_rows
    from offboard.identify import flight_data as fd
    from offboard.identify import identify as fit_flight

    fit = fit_flight(fd(log / "offboard.tlog"))
    cfg = config_from_args(
        argparse.Namespace(
            profile=profile, config=None, particles=None, horizon=None, controller=None
        )
    )
    rows = [
        {"name": n, "profile": a, "identified": b, "std": s}
        for n, a, b, s in compare_rows(fit, cfg)
    ]
    return {"flight": str(log), "rows": rows, "rms": fit.residual_rms, "samples": fit.samples}


def line(s: dict[str, Any]) -> str:
    tt = s.get("time_to_target_s")
    lat = (s.get("loop_latency_ms") or {}).get("p99")
    return (
        f"reached {s.get('reached')} in {tt if tt is None else round(tt, 2)} s, "
        f"final {fmt(s.get('final_distance_m'))} m, sat {fmt(s.get('saturated_fraction'), 3)}, "
        f"loop p99 {fmt(lat)} ms, misses {s.get('deadline_misses')}, "
        f"telemetry {fmt(s.get('telemetry_rate_hz'), 1)} Hz, exit {s.get('exit_code')}"
    )


def fmt(x: Any, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}f}"


def plot(result: dict[str, Any], out_dir: Path) -> list[Path]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    pngs = []
    for target in TARGETS:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        tgt = [float(x) for x in target.split(",")]
        for s in result["runs"]:
            if s["target"] != target or not s.get("path"):
                continue
            p = np.array(s["path"])
            style = "-" if s["controller"] == "improved" else "--"
            d = np.linalg.norm(p[:, 1:] - np.array(tgt), axis=1)
            ax1.plot(p[:, 0], -p[:, 3], style, lw=0.8, label=f"{s['controller']} #{s['run']}")
            ax2.plot(p[:, 0], d, style, lw=0.8)
        ax1.axhline(-tgt[2], color="k", lw=0.5)
        ax1.set_ylabel("altitude (-D), m")
        ax1.legend(fontsize=7, ncol=3)
        ax2.axhline(0.5, color="k", lw=0.5)
        ax2.set_ylabel("distance to target, m")
        ax2.set_xlabel("time since offboard, s")
        ax1.set_title(f"{result['kind']} ({result['profile']}): to {target}")
        fig.tight_layout()
        png = out_dir / f"real_{result['kind']}_{target.replace(',', '_').replace('-', 'm')}.png"
        fig.savefig(png, dpi=80)
        plt.close(fig)
        pngs.append(png)
    return pngs


def markdown(results: list[dict[str, Any]], out: Path, pngs: list[Path], note: str) -> str:
    lines = [
        "# Real autopilots",
        "",
        f"Generated by `python tools/real_autopilots.py` on {note}. Each run starts from a "
        "hover at 0,0,-3 (an unmeasured pid leg); reached = ended within 0.5 m after a stay of at "
        "least 1 s (the summary's rule), within the limit (15 s for 5,0,-3, 25 s for "
        "20,0,-5). Saturated = commands at a thrust or rate limit. Deadline misses count "
        "control periods of the autopilot's telemetry rate "
        "(the profile's `link.telemetry_rate_hz`) without a command (an empty period made up "
        "by an earlier period's second sample is not missed: PX4 SIH stamps its samples on a "
        "4 ms grid; docs/flying.md). Real time on a machine "
        "shared with other people's tests: latency and misses carry that load. Start alt = "
        "the altitude the measured leg started from; step p99 = the controller step's wall "
        "time; latency = the sample-to-command latency the controller measured and modelled "
        "at the end of the flight (`command_latency_s`, docs/controllers.md); step CPU p99 = "
        "the same step's thread CPU time, from a replay of the flight after the SITL stopped "
        "(every command reproduced unless said below); load = the 1/5/15 min load averages "
        "before and after the flight.",
        "",
    ]
    for r in results:
        lines += [
            f"## {r['kind']} (`--profile {r['profile']}`)",
            "",
            "| controller | target | run | start alt m | reached | time to target s "
            "| final distance m | saturated | loop p99 ms | step p99 ms | step CPU p99 ms "
            "| latency s | deadline misses | telemetry Hz | non-finite | load before / after |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for s in r["runs"]:
            lat = (s.get("loop_latency_ms") or {}).get("p99")
            step = (s.get("controller_step_ms") or {}).get("p99")
            path = s.get("path") or []
            start_alt = -path[0][3] if path else None
            lines.append(
                f"| {s['controller']} | {s['target']} | {s['run']} | {fmt(start_alt)} | "
                f"{s.get('reached')} | "
                f"{fmt(s.get('time_to_target_s'))} | {fmt(s.get('final_distance_m'))} | "
                f"{fmt(s.get('saturated_fraction'), 3)} | {fmt(lat)} | {fmt(step)} | "
                f"{fmt((s.get('step_cpu_ms') or {}).get('cpu_p99'))} | "
                f"{fmt(s.get('command_latency_s'))} | "
                f"{s.get('deadline_misses')} | {fmt(s.get('telemetry_rate_hz'), 1)} | "
                f"{s.get('nan_commands')} | {s.get('load', '-')} |"
            )
        lines.append("")
        for c in sorted({s["controller"] for s in r["runs"]}):
            for t in TARGETS:
                runs = [s for s in r["runs"] if s["controller"] == c and s["target"] == t]
                ok = sum(
                    1
                    for s in runs
                    if s.get("reached") and (s.get("time_to_target_s") or 1e9) <= TARGETS[t]
                )
                lines.append(f"- {c} to {t}: reached on {ok} of {len(runs)} runs")
        bad = [
            f"{s['controller']} {s['target']} #{s['run']}: {c['matched']} of {c['compared']}"
            for s in r["runs"]
            if (c := s.get("step_cpu_ms")) and c.get("matched") != c.get("compared")
        ]
        if bad:
            lines.append("- replay did not reproduce every command: " + "; ".join(bad))
        lines.append("")
        for png in pngs:
            if f"real_{r['kind']}_" in png.name:
                lines.append(f"![{png.stem}]({png.relative_to(out.parent)})")
        lines.append("")
        ident = r.get("identify")
        if ident:
            lines += [
                f"Identified from `{Path(ident['flight']).name}` ({ident['samples']} "
                "samples) against the hand-written profile:",
                "",
                "| parameter | profile | identified | std |",
                "|---|---|---|---|",
            ]
            for row in ident["rows"]:
                lines.append(
                    f"| {row['name']} | {fmt(row['profile'], 4)} | {fmt(row['identified'], 4)} "
                    f"| {fmt(row['std'], 4)} |"
                )
            rms = ", ".join(f"{k} {v:.3f}" for k, v in ident["rms"].items())
            lines += ["", f"Residual RMS (rad/s, m/s): {rms}", ""]
    return "\n".join(lines) + "\n"


def cell_summary(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures docs/benchmarks.md shows per autopilot, controller and target (no paths):
    what ``benchmarks_section`` renders; written to docs/real_autopilots.json."""
    out: dict[str, Any] = {}
    for r in results:
        cells: dict[str, Any] = {}
        for c in sorted({s["controller"] for s in r["runs"]}):
            for t, limit in TARGETS.items():
                runs = [s for s in r["runs"] if s["controller"] == c and s["target"] == t]
                if not runs:
                    continue

                def values(get: Any, runs: list[dict[str, Any]] = runs) -> list[float]:
                    return [float(v) for s in runs if (v := get(s)) is not None]

                cells[f"{c} {t}"] = {
                    "runs": len(runs),
                    "reached": sum(
                        1
                        for s in runs
                        if s.get("reached") and (s.get("time_to_target_s") or 1e9) <= limit
                    ),
                    "time_to_target_s": values(lambda s: s.get("time_to_target_s")),
                    "final_distance_m": values(lambda s: s.get("final_distance_m")),
                    "saturated_fraction": values(lambda s: s.get("saturated_fraction")),
                    "loop_p99_ms": values(lambda s: (s.get("loop_latency_ms") or {}).get("p99")),
                    "step_cpu_p99_ms": values(
                        lambda s: (s.get("step_cpu_ms") or {}).get("cpu_p99")
                    ),
                    "latency_s": values(lambda s: s.get("command_latency_s")),
                    "deadline_misses": values(lambda s: s.get("deadline_misses")),
                    "nan_commands": sum(int(s.get("nan_commands") or 0) for s in runs),
                    "load_1min": values(lambda s: float(str(s.get("load", "nan")).split()[0])),
                }
        out[r["kind"]] = {"profile": r["profile"], "cells": cells}
    return out


def _span(xs: list[float], digits: int = 1) -> str:
    xs = [x for x in xs if math.isfinite(x)]
    if not xs:
        return "-"
    lo, hi = min(xs), max(xs)
    return (
        f"{lo:.{digits}f}"
        if round(lo, digits) == round(hi, digits)
        else (f"{lo:.{digits}f}-{hi:.{digits}f}")
    )


def benchmarks_section(summary: dict[str, Any], note: str) -> list[str]:
    """The "Real autopilots" section of docs/benchmarks.md (markdown lines, its heading first)
    from ``cell_summary``'s figures."""
    lines = [
        "## Real autopilots",
        "",
        "Generated by `python tools/real_autopilots.py` (real time; per run tables, path plots "
        "and the identify comparison in docs/real_autopilots.md; what the logs say in "
        f'docs/controllers.md, "Real autopilots"). {note}. Reached = ended within 0.5 m '
        "after a stay of at least 1 s, within 15 s (5,0,-3) or 25 s (20,0,-5), from a hover at "
        "0,0,-3. Cells: reached of runs, time to target; final distance; loop latency p99; the "
        "step's CPU time p99 (replayed); load average (1 min) during the runs, 2 cores shared.",
        "",
        "| autopilot | cell | reached | time to target s | final m | saturated "
        "| loop p99 ms | step CPU p99 ms | latency s | misses | non-finite | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for kind, r in summary.items():
        for name, c in r["cells"].items():
            lines.append(
                f"| {kind} | {name} | {c['reached']}/{c['runs']} | "
                f"{_span(c['time_to_target_s'])} | {_span(c['final_distance_m'], 2)} | "
                f"{_span(c['saturated_fraction'], 3)} | {_span(c['loop_p99_ms'])} | "
                f"{_span(c['step_cpu_p99_ms'], 2)} | {_span(c['latency_s'], 2)} | "
                f"{_span(c['deadline_misses'], 0)} | {c['nan_commands']} | "
                f"{_span(c['load_1min'])} |"
            )
    lines.append("")
    return lines


def write_benchmarks_section(path: Path, lines: list[str]) -> None:
    """Replace the "## Real autopilots" section of docs/benchmarks.md (up to the next "## ")
    with ``lines``; append it when the file has none."""
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    head, mark, rest = text.partition("\n## Real autopilots\n")
    section = "\n".join(lines)
    if not mark:
        path.write_text(text.rstrip("\n") + "\n\n" + section + "\n", encoding="utf-8")
        return
    nxt = rest.find("\n## ")
    tail = rest[nxt + 1 :] if nxt >= 0 else ""
    path.write_text(head + "\n" + section + "\n" + tail, encoding="utf-8")


def publish(results: list[dict[str, Any]], out: Path, note: str) -> int:
    """Write --out (tables, plots), docs/real_autopilots.json and docs/benchmarks.md's section."""
    pngs = [png for r in results for png in plot(r, out.parent)]
    out.write_text(markdown(results, out, pngs, note), encoding="utf-8")
    summary = cell_summary(results)
    (out.parent / "real_autopilots.json").write_text(
        json.dumps({"note": note, "cells": summary}, indent=1) + "\n", encoding="utf-8"
    )
    write_benchmarks_section(out.parent / "benchmarks.md", benchmarks_section(summary, note))
    print(f"wrote {out}, {len(pngs)} plots, real_autopilots.json and benchmarks.md's section")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--autopilots", default="px4,arducopter")
    p.add_argument("--controllers", default="improved,pid")
    p.add_argument("--out", default=str(REPO / "docs" / "real_autopilots.md"))
    p.add_argument("--work", default=None, help="work folder (default runs/real-<UTC>)")
    p.add_argument("--px4-speed", type=float, default=None, help="PX4_SIM_SPEED_FACTOR")
    p.add_argument(
        "--reuse",
        metavar="RESULTS.json",
        help="keep the results of the autopilots not flown now from an earlier run's results.json",
    )
    p.add_argument(
        "--render",
        metavar="RESULTS.json",
        help="fly nothing: write --out (tables and plots) from an earlier run's results.json",
    )
    args = p.parse_args()
    if args.render:
        results = json.loads(Path(args.render).read_text())
        flown = _dt.datetime.fromtimestamp(Path(args.render).stat().st_mtime, _dt.UTC)
        note = f"{flown:%Y%m%d-%H%M%S} UTC (rendered from {Path(args.render).name})"
        return publish(results, Path(args.out), note)
    args.controllers = args.controllers.split(",")
    kinds = args.autopilots.split(",")
    for k in kinds:
        why = sitl.skip_reason(k)
        if why:
            print(f"real_autopilots: {why}", file=sys.stderr)
            return 2
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    work = Path(args.work) if args.work else REPO / "runs" / f"real-{stamp}"
    work.mkdir(parents=True, exist_ok=True)
    results = [run_autopilot(k, args, work) for k in kinds]
    if args.reuse:
        earlier = json.loads(Path(args.reuse).read_text())
        results = [r for r in earlier if r["kind"] not in kinds] + results
    out = Path(args.out)
    (work / "results.json").write_text(json.dumps(results, indent=1, default=str) + "\n")
    note = f"{stamp} UTC, {args.runs} runs per controller and target"
    if args.reuse:
        note += f" (the autopilots other than {', '.join(kinds)} from {args.reuse})"
    print(f"raw results in {work / 'results.json'}")
    return publish(results, out, note)


if __name__ == "__main__":
    sys.exit(main())
