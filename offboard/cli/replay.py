"""``offboard replay``: run the controller over a recorded tlog; reproduce our own flights exactly.

The command-line side: flags, the words on the terminal, the exit code. The work itself is in
``offboard.replay``.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offboard.cli.args import (
    JSON_HELP,
    UsageError,
    add_profile_argument,
    count,
    parse_vec3,
    resolve_profile,
    seed,
    write_json_output,
)
from offboard.cli.progress import ProgressBar
from offboard.config import CONTROLLERS
from offboard.flight.provenance import RunRecord, RunRecordError, find_run_json, run_json_applies
from offboard.flight.summary import summarize_flight
from offboard.link import convert
from offboard.plots.output import plot_replay
from offboard.replay import (
    EXIT_BAD_INPUT,
    EXIT_MISMATCH,
    EXIT_OK,
    FlightLog,
    ReplayInputError,
    ReplayOutcome,
    Setup,
    base_report,
    build_setup,
    choose_system,
    decode_messages,
    default_out_dir,
    flight_samples,
    read_tlog_bytes,
    replay_samples,
    scan_tlog,
    write_csv,
)
from offboard.replay_compare import (
    ChannelDeviation,
    PredictedPaths,
    command_deviation,
    predict_paths,
    recorded_setup,
    setup_changes,
    what_if_lines,
)


def add_arguments(p: argparse.ArgumentParser) -> None:

    p.add_argument("file", metavar="FILE.tlog", help="telemetry log to replay")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write DIR/replay.csv (and the --plot PNGs); default runs/replay-<name>-<UTC>",
    )
    p.add_argument("--json", metavar="PATH|-", help=JSON_HELP)
    p.add_argument(
        "--plot",
        action="store_true",
        help="write DIR/replay_flight.png and DIR/replay_commands.png (needs matplotlib)",
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="controller configuration (default: the flight's, else the defaults)",
    )
    add_profile_argument(p)
    p.add_argument(
        "--seed", type=seed, metavar="INT", help="controller seed (default: the flight's, else 0)"
    )
    p.add_argument("--particles", type=count, metavar="M", help="particles M")
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        help="what the controller would have done with another policy: paper, "
        "improved or pid (default: the flight's, else improved)",
    )
    p.add_argument(
        "--target",
        type=parse_vec3,
        metavar="N,E,D",
        help="target, local NED m (default: the flight's, else hold the first sample)",
    )
    p.add_argument(
        "--system",
        type=int,
        metavar="ID",
        help="autopilot system id to replay (default: the first autopilot that "
        "sends LOCAL_POSITION_NED)",
    )
    p.add_argument(
        "--summary-only",
        action="store_true",
        help="only scan: counts, rates, gaps, bad data, span, MAVLink versions",
    )
    p.add_argument(
        "--no-predict",
        action="store_true",
        help="a what-if replay (a setup other than the flight's) skips the predicted paths",
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors and warnings")


def _say(args: argparse.Namespace, text: str) -> None:
    if not getattr(args, "quiet", False):
        sys.stdout.write(text + "\n")
        sys.stdout.flush()


def _warn(text: str) -> None:
    sys.stderr.write(f"offboard replay: warning: {text}\n")


def _print_scan(args: argparse.Namespace, name: str, report: dict[str, Any]) -> None:
    sc = report["scan"]
    versions = ", ".join(f"v{k} {v}" for k, v in sc["mavlink_versions"].items())
    _say(
        args,
        f"{name}: {report['messages']} messages over {report['span_s']:.1f} s "
        f"({versions}; {sc['signed']} signed); bad data {report['bad_data']} "
        f"(bad CRC {sc['bad_crc']}, unknown id {sc['unknown_ids']}), garbage "
        f"{sc['garbage_bytes']} bytes, truncated {sc['truncated_bytes']} bytes; "
        f"scanned at {report['messages_per_s']:.0f} messages/s",
    )
    _say(args, "  by system: " + ", ".join(f"{k} {v}" for k, v in sc["by_system"].items()))
    top = list(report["by_type"].items())[:12]
    _say(
        args,
        "  by type: "
        + ", ".join(f"{k} {v}" for k, v in top)
        + (", ..." if len(report["by_type"]) > 12 else ""),
    )
    for a in sc["autopilots"]:
        _say(
            args,
            f"  autopilot system {a['system_id']} (autopilot {a['autopilot']}, type "
            f"{a['type']}): {a['position_samples']} LOCAL_POSITION_NED",
        )
    if sc["largest_gaps"]:
        _say(
            args,
            "  largest gaps: "
            + ", ".join(f"{g['gap_s']:.3f} s at {g['after_s']:.1f} s" for g in sc["largest_gaps"]),
        )
    if sc["position_gaps"]:
        _say(
            args,
            "  largest LOCAL_POSITION_NED gaps: "
            + ", ".join(f"{g['gap_s']:.3f} s at {g['after_s']:.1f} s" for g in sc["position_gaps"]),
        )


def run(args: argparse.Namespace) -> int:

    if getattr(args, "profile", None):
        if args.config:
            raise UsageError("give --profile or --config to replay, not both")
        args.config = str(resolve_profile(args.profile))
    if args.system is not None and not 1 <= args.system <= 255:
        raise UsageError(f"--system must be within 1..255, got {args.system}")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
    path = Path(args.file)
    try:
        data = read_tlog_bytes(path)
        scan = scan_tlog(data, str(path), args.system)
    except ReplayInputError as exc:
        sys.stderr.write(f"offboard replay: error: {exc}\n")
        return EXIT_BAD_INPUT
    report = base_report(scan)
    for w in report["warnings"]:
        _warn(w)
    if args.summary_only:
        _print_scan(args, str(path), report)
        return _finish(args, report, EXIT_OK)
    try:
        sysid = choose_system(scan, args.system, str(path))
    except ReplayInputError as exc:
        sys.stderr.write(f"offboard replay: error: {exc}\n")
        if args.json:
            report["error"] = str(exc)
            _finish(args, report, EXIT_BAD_INPUT)
        return EXIT_BAD_INPUT
    run_rec = find_run_json(path)
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    if run_rec is not None:
        with contextlib.suppress(RunRecordError):  # build_setup says why it is unusable
            rec = RunRecord.from_json(run_rec, own)
            own = (rec.source_system, rec.source_component)
    log = flight_samples(decode_messages(scan.index, sysid, own), sysid, own)
    if run_rec is not None and not run_json_applies(run_rec, path, log.banner):
        run_rec = None
    setup = build_setup(run_rec, log.banner, args)
    ours = log.own_setpoints > 0
    samples = log.samples
    if not samples:
        asm = log.assembler
        msg = (
            f"{path}: system {sysid} sends LOCAL_POSITION_NED but none is a usable sample "
            f"(non-finite {asm.bad_samples}, not newer {asm.skipped_samples})"
        )
        sys.stderr.write(f"offboard replay: error: {msg}\n")
        return EXIT_BAD_INPUT
    if ours and not any(s.controlled for s in samples):
        msg = (
            f"{path}: {log.own_setpoints} setpoints from us but the controller answered no "
            "sample in OFFBOARD (the vehicle was lost or never switched): nothing to replay"
        )
        sys.stderr.write(f"offboard replay: error: {msg}\n")
        if args.json:
            report["error"] = msg
            _finish(args, report, EXIT_BAD_INPUT)
        return EXIT_BAD_INPUT
    n, e, d = setup.target_ned_m or (float(x) for x in samples[0].obs.pos_ned_m)
    target = (n, e, d)
    warnings = report["warnings"]
    warnings.extend(setup.notes)
    if ours and setup.origin == "flags/defaults":
        warnings.append(
            "the log has commands from us but no run.json or banner: config and "
            "seed from flags/defaults, the commands may differ"
        )
    if log.assembler.skipped_samples:
        warnings.append(
            f"{log.assembler.skipped_samples} LOCAL_POSITION_NED not newer than "
            "the previous one skipped (duplicates, or time_boot_ms went back)"
        )
    no_att = sum(1 for s in samples if s.obs.euler_rad is None)
    if no_att:
        warnings.append(
            f"{no_att} of {len(samples)} samples have no ATTITUDE within "
            f"{log.assembler.max_attitude_age_s:g} s: position only"
        )
    if log.assembler.bad_samples:
        warnings.append(
            f"{log.assembler.bad_samples} LOCAL_POSITION_NED with a non-finite position skipped"
        )
    for w in warnings[len(scan.summary.warnings) :]:
        _warn(w)
    bar = ProgressBar("offboard replay", "samples", args.quiet)
    outcome = replay_samples(
        samples,
        setup.cfg,
        target,
        setup.seed,
        only_controlled=ours,
        progress=bar,
    )
    bar.close()
    if outcome.filter_resets:
        w = (
            f"filter re-initialized {outcome.filter_resets} times (gaps longer than "
            f"max_gap_s = {setup.cfg.filter.max_gap_s:g} s)"
        )
        warnings.append(w)
        _warn(w)
    what_if = _what_if(args, run_rec, log, setup, samples, target, outcome, ours)
    out_dir = Path(args.out) if args.out else default_out_dir(path)
    code = EXIT_OK
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        rows_written = write_csv(out_dir / "replay.csv", outcome.rows)
    except OSError as exc:
        sys.stderr.write(
            f"offboard replay: error: cannot write {out_dir}/replay.csv: {exc.strerror or exc}\n"
        )
        return EXIT_MISMATCH
    plot_note = plot_replay(out_dir, outcome.rows, target, setup.cfg, path) if args.plot else None
    report.update(_outcome_report(outcome, log, setup, sysid, target, rows_written, out_dir, ours))
    report["position_samples"] = len(samples)
    report.update(what_if.to_json())
    _print_result(args, path, report, outcome)
    for line in what_if.lines():
        _say(args, line)
    if plot_note:
        _say(args, plot_note)
    if what_if.changes:
        pass  # a what-if: the commands are not expected to match, nothing to judge
    elif outcome.first_mismatch is not None and setup.platform_differences:
        dev = outcome.max_deviation
        _say(
            args,
            f"note: {outcome.compared - outcome.matched} commands differ from the recording, "
            f"largest deviation thrust {dev['thrust']:.3g}, rates {dev['rates_rad_s']:.3g} "
            f"rad/s: the flight was recorded on another platform "
            f"({'; '.join(setup.platform_differences)}), so bit-equality is not expected",
        )
    elif outcome.first_mismatch is not None:
        fm = outcome.first_mismatch
        sys.stderr.write(
            f"offboard replay: error: command {fm['index']} (t {fm['t_s']:.3f} s) "
            f"differs: computed {fm['computed']} recorded {fm['recorded']}\n"
        )
        code = EXIT_MISMATCH
    return _finish(args, report, code)


@dataclass
class WhatIf:
    """The what-if account of a replay: empty ``changes`` when the setup is the recorded one."""

    changes: list[str]
    deviation: dict[str, ChannelDeviation]
    paths: PredictedPaths | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "what_if": bool(self.changes),
            "what_if_changes": self.changes,
            "command_deviation": {k: d.to_json() for k, d in self.deviation.items()},
            "predicted_paths": self.paths.to_json() if self.paths is not None else None,
        }

    def lines(self) -> list[str]:
        return what_if_lines(self.changes, self.deviation, self.paths) if self.changes else []


def _what_if(
    args: argparse.Namespace,
    run_rec: dict[str, Any] | None,
    log: FlightLog,
    setup: Setup,
    samples: list[Any],
    target: tuple[float, float, float],
    outcome: ReplayOutcome,
    ours: bool,
) -> WhatIf:
    """Whether the replay changes the recorded setup, the per-channel command deviation, and
    (for a what-if, unless --no-predict) both setups' predicted paths on the model."""
    pairs = [
        (r.computed, r.sample.recorded)
        for r in outcome.rows
        if r.computed is not None and r.sample.recorded is not None
    ]
    computed = np.array([[c.thrust, *c.rates_frd_rad_s] for c, _ in pairs], dtype=float)
    recorded = np.array([[c.thrust, *c.rates_frd_rad_s] for _, c in pairs], dtype=float)
    deviation = command_deviation(computed, recorded)
    rec = recorded_setup(run_rec, log.banner, setup.own)
    changes = setup_changes(rec, setup.cfg, setup.seed, target) if ours else []
    if not changes or getattr(args, "no_predict", False):
        return WhatIf(changes, deviation)
    ran = [s for s in samples if s.controlled] or list(samples)
    start = tuple(float(x) for x in ran[0].obs.pos_ned_m)
    span = float(ran[-1].obs.t_s - ran[0].obs.t_s)
    paths = predict_paths(
        rec.cfg if rec.cfg is not None else setup.cfg,
        rec.seed if rec.seed is not None else setup.seed,
        rec.target_ned_m if rec.target_ned_m is not None else target,
        setup.cfg,
        setup.seed,
        target,
        (start[0], start[1], start[2]),
        span,
    )
    return WhatIf(changes, deviation, paths)


def _outcome_report(
    o: ReplayOutcome,
    log: FlightLog,
    setup: Setup,
    sysid: int,
    target: tuple[float, ...],
    rows_written: int,
    out_dir: Path,
    ours: bool,
) -> dict[str, Any]:
    from offboard.metrics import percentiles_ms

    v = log.vehicle
    ran = [r for r in o.rows if r.ran and r.computed is not None]
    flight = summarize_flight(
        [r.sample.obs.t_s for r in ran],
        np.array([r.sample.obs.pos_ned_m for r in ran], dtype=float).reshape(len(ran), 3),
        [r.computed.thrust for r in ran if r.computed is not None],
        (float(target[0]), float(target[1]), float(target[2])),
        dt_s=setup.cfg.dt_s,
        t0_s=None,
        step_ms=o.step_ms,
        nan_commands=o.nan_commands,
        seed=setup.seed,
        cfg=setup.cfg,
    )
    return {
        "rows_written": rows_written,
        "commands_compared": o.compared,
        "commands_matched": o.matched,
        "first_mismatch": o.first_mismatch,
        "max_deviation": o.max_deviation,
        "platform_differences": setup.platform_differences,
        "system_id": sysid,
        "autopilot": v.autopilot_name if v is not None else None,
        "own_log": ours,
        "setup_from": setup.origin,
        "seed": setup.seed,
        "target_ned_m": [float(x) for x in target],
        "particles": setup.cfg.filter.particles,
        "controller": setup.cfg.controller,
        "controller_steps": o.steps,
        "controlled_samples": sum(1 for s in log.samples if s.controlled),
        "recorded_setpoints": log.own_setpoints,
        "filter_resets": o.filter_resets,
        "nan_commands": o.nan_commands,
        "controller_errors": o.controller_errors,
        "controller_step_ms": percentiles_ms(np.asarray(o.step_ms)),
        "out_dir": str(out_dir),
        "flight": flight.to_json(),
    }


def _print_result(
    args: argparse.Namespace, path: Path, r: dict[str, Any], o: ReplayOutcome
) -> None:
    step = r["controller_step_ms"]
    _say(
        args,
        f"{path}: system {r['system_id']} ({r['autopilot']}), {r['position_samples']} "
        f"position samples, {r['controller_steps']} controller steps (seed {r['seed']}, "
        f"M={r['particles']}, {r['controller']}, setup from {r['setup_from']}); step "
        f"p50 {step['p50']:.1f} ms p99 {step['p99']:.1f} ms; scan "
        f"{r['messages_per_s']:.0f} messages/s",
    )
    if r["own_log"]:
        verdict = "all match" if r["commands_matched"] == r["commands_compared"] else "MISMATCH"
        if r.get("what_if"):
            verdict = "a what-if: not expected to match"
        _say(
            args,
            f"commands: {r['commands_matched']} of {r['commands_compared']} recomputed "
            f"commands equal the recorded ones ({verdict})",
        )
    _say(args, f"wrote {r['rows_written']} rows to {Path(r['out_dir']) / 'replay.csv'}")


def _finish(args: argparse.Namespace, report: dict[str, Any], code: int) -> int:
    if args.json:
        try:
            write_json_output(args, report)
        except OSError as exc:
            sys.stderr.write(
                f"offboard replay: error: cannot write {args.json}: {exc.strerror or exc}\n"
            )
            return code or EXIT_MISMATCH
    return code
