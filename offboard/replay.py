"""``offboard replay``: run the controller over a recorded tlog; reproduce our own flights exactly.

The tlog is indexed by the fast scanner (``offboard.link.tlog_scan``); the records of the chosen
autopilot (and every HEARTBEAT) are decoded and fed, in order, to the same
``TelemetryAssembler`` as ``offboard fly``, and the observations it makes (recorded
LOCAL_POSITION_NED with the latest ATTITUDE, vehicle times from time_boot_ms) go to the same
controller and the same ``convert.finalize_command``. On a log written by ``offboard fly`` the
configuration, seed and target come from the log (``run.json`` beside it, else the banner
STATUSTEXT), the controller runs on the samples fly answered, and each recomputed command is
compared with the recorded SET_ATTITUDE_TARGET bit for bit (float32, as on the wire).

A run.json that is there but cannot be used (not a regular file, not JSON, a field of the wrong
type or range, a config that is refused, or a controller too big for the memory limit) is "no
setup recorded": one warning line says why, and the seed and target come from the banner (else
the flags and defaults). Memory is bounded before it is used: the file's size before it is read,
the samples counted by the scan before any is decoded (``offboard.resources``).

Pure parts (``scan_tlog``, ``flight_samples``, ``replay_samples``) take bytes and messages and
return data; ``run`` does the files, the terminal and the exit code.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import math
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard import resources
from offboard.config import (
    Config,
    ConfigError,
    config_from_record,
    load_config,
    with_overrides,
)
from offboard.flight.provenance import RunRecord, RunRecordError, banner_version, parse_banner
from offboard.flight.step import step_on_wire
from offboard.interfaces import Command, Observation
from offboard.link import convert, tlog_scan
from offboard.link.telemetry import TelemetryAssembler
from offboard.link.tlog import FlightSample, decoder, pair_samples
from offboard.protocol.tlog import choose_autopilot

EXIT_OK = 0
EXIT_MISMATCH = 1  # a recomputed command differs from the recorded one (or outputs not written)
EXIT_BAD_INPUT = 2
NOT_A_TLOG_GARBAGE_FRACTION = 0.5  # more of the file than this unreadable: not a tlog

CSV_COLUMNS = (
    "t_s", "t_unix_s",
    "meas_n_m", "meas_e_m", "meas_d_m",
    "meas_roll_rad", "meas_pitch_rad", "meas_yaw_rad",
    "est_n_m", "est_e_m", "est_d_m",
    "est_vel_n_m_s", "est_vel_e_m_s", "est_vel_d_m_s",
    "ess", "stepped",
    "thrust", "p_rad_s", "q_rad_s", "r_rad_s",
    "rec_thrust", "rec_p_rad_s", "rec_q_rad_s", "rec_r_rad_s",
    "match",
)  # fmt: skip


class ReplayInputError(Exception):
    """A file that cannot be replayed (missing, empty, not a tlog, no positions): exit 2."""


# --- scanning ------------------------------------------------------------------------------------


@dataclass
class Scan:
    """A scanned tlog: its index, its summary and the scan throughput."""

    index: tlog_scan.TlogIndex
    summary: tlog_scan.ScanSummary
    elapsed_s: float

    @property
    def messages_per_s(self) -> float:
        return self.index.count / self.elapsed_s if self.elapsed_s > 0 else float("inf")


def read_tlog_bytes(path: Path) -> bytes:
    """The file's bytes; ReplayInputError (one line) when it is not a regular file (a FIFO,
    /dev/zero, a directory), cannot be read, is empty, or is too large to scan within the
    memory limit (``offboard.resources.read_tlog_input``; ``choose_system`` checks the rows of
    the replay once the scan has counted them)."""
    try:
        data = resources.read_tlog_input(path)
    except (resources.InputFileError, resources.ResourceLimitError) as exc:
        raise ReplayInputError(str(exc)) from None
    if not data:
        raise ReplayInputError(f"{path}: empty file")
    return data


def scan_tlog(data: bytes, name: str = "tlog", system_id: int | None = None) -> Scan:
    """Index and summarize tlog bytes, with warnings for what was skipped.

    ReplayInputError when nothing (or too little) in the bytes reads as tlog records.
    """
    t0 = time.perf_counter()
    ix = tlog_scan.scan_bytes(data)
    summary = tlog_scan.summarize(ix, system_id)
    elapsed = time.perf_counter() - t0
    if ix.count == 0 or not ix.good.any():
        raise ReplayInputError(
            f"{name}: not a tlog (no MAVLink records found in {len(data)} bytes)"
        )
    if ix.garbage_bytes > NOT_A_TLOG_GARBAGE_FRACTION * len(data):
        raise ReplayInputError(
            f"{name}: not a tlog ({ix.garbage_bytes} of {len(data)} bytes are not records of "
            "an 8-byte timestamp and a MAVLink packet)"
        )
    w = summary.warnings
    if ix.truncated_bytes:
        w.append(f"the last record is cut short: {ix.truncated_bytes} bytes at the end skipped")
    if ix.garbage_bytes:
        w.append(
            f"{ix.garbage_bytes} bytes of garbage in {ix.garbage_runs} stretch(es) "
            "skipped (resynchronized on the next record)"
        )
    if summary.bad_crc:
        ids = sorted({int(i) for i in ix.msgid[ix.known & ~ix.crc_ok]})
        w.append(
            f"{summary.bad_crc} packets with a bad CRC skipped (message ids "
            f"{', '.join(map(str, ids[:8]))}{', ...' if len(ids) > 8 else ''}; "
            "corrupted, or another dialect)"
        )
    if summary.unknown_ids:
        ids = sorted({int(i) for i in ix.msgid[~ix.known]})
        w.append(
            f"{summary.unknown_ids} packets with message ids unknown to the dialect "
            f"skipped ({', '.join(map(str, ids[:8]))}{', ...' if len(ids) > 8 else ''})"
        )
    return Scan(ix, summary, elapsed)


def choose_system(scan: Scan, system_id: int | None, name: str = "tlog") -> int:
    """The autopilot to replay (``offboard.protocol.tlog.choose_autopilot``), which must send
    LOCAL_POSITION_NED. ReplayInputError (naming what the log has) when there is none, or
    (one line naming the flag) when the replay of its samples would exceed the memory limit."""
    sysid = _choose_system(scan, system_id, name)
    samples = next(
        a.position_samples for a in tlog_scan.autopilots(scan.index) if a.system_id == sysid
    )
    try:
        resources.check_memory(
            resources.replay_rows_bytes(samples) + resources.tlog_bytes(len(scan.index.data)),
            f"replaying {samples} position samples of {name}",
        )
    except resources.ResourceLimitError as exc:
        raise ReplayInputError(str(exc)) from None
    return sysid


def _choose_system(scan: Scan, system_id: int | None, name: str) -> int:
    aps = tlog_scan.autopilots(scan.index)
    chosen = choose_autopilot(aps, system_id)
    if system_id is not None:
        if chosen is None:
            have = ", ".join(str(a.system_id) for a in aps) or "none"
            raise ReplayInputError(
                f"{name}: no autopilot with system id {system_id} "
                f"(autopilot systems in the log: {have})"
            )
        if not chosen.position_samples:
            raise ReplayInputError(
                f"{name}: system {system_id} sends no LOCAL_POSITION_NED; "
                f"it sends {_types_of(scan, system_id)}"
            )
        return system_id
    if chosen is not None and chosen.position_samples:
        return chosen.system_id
    has = ", ".join(f"{k} {v}" for k, v in scan.summary.by_type.items())
    what = "no autopilot HEARTBEAT and " if not aps else ""
    raise ReplayInputError(f"{name}: {what}no LOCAL_POSITION_NED to replay; the log has: {has}")


def _types_of(scan: Scan, sysid: int) -> str:
    ix = scan.index
    ids, counts = np.unique(ix.msgid[ix.good & (ix.sysid == sysid)], return_counts=True)
    pairs = sorted(zip(ids, counts, strict=True), key=lambda p: -p[1])
    return ", ".join(f"{tlog_scan.type_name(i)} {int(c)}" for i, c in pairs) or "nothing"


# --- decoding and pairing ------------------------------------------------------------------------


def decode_messages(
    ix: tlog_scan.TlogIndex, system_id: int, own: tuple[int, int]
) -> Iterator[tuple[float, Any]]:
    """(record Unix time s, message) for the records that matter, in file order: everything
    from the chosen system, every HEARTBEAT (the assembler picks its autopilot from them) and
    everything from us. The assembler ignores all other systems' messages, so this is what it
    sees in ``offboard fly``."""
    mav = decoder()
    keep = ix.good & (
        (ix.sysid == system_id)
        | (ix.msgid == tlog_scan.MSG_HEARTBEAT)
        | ((ix.sysid == own[0]) & (ix.compid == own[1]))
    )
    for k in np.flatnonzero(keep):
        try:
            msg = mav.decode(bytearray(ix.packet(int(k))))
        except Exception:  # a packet pymavlink cannot unpack despite its CRC
            continue
        if msg is not None:
            yield float(ix.t_us[k]) / 1e6, msg


@dataclass
class FlightLog:
    """The telemetry samples of a log and what our fly did with each."""

    samples: list[FlightSample]
    own_commands: int  # type_mask-128 SET_ATTITUDE_TARGETs from us
    own_setpoints: int  # all SET_ATTITUDE_TARGETs from us
    banner: str | None  # our STATUSTEXT banner, when fly wrote one
    vehicle: Any | None  # telemetry.VehicleState
    assembler: TelemetryAssembler


def flight_samples(
    messages: Iterable[tuple[float, Any]], system_id: int | None, own: tuple[int, int]
) -> FlightLog:
    """Samples from the message sequence, each paired with our command that answered it, by
    ``offboard.link.tlog.pair_samples`` (the rule fly's logs are read with, docs/flying.md); also
    counts our setpoints and finds our banner."""
    counts = {"commands": 0, "setpoints": 0}
    banner: list[str] = []

    def on_own(msg: Any) -> None:
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            counts["setpoints"] += 1
            counts["commands"] += msg.type_mask == convert.TYPE_MASK_RATES
        elif kind == "STATUSTEXT" and not banner:
            text = convert.text_of(msg.text)
            if parse_banner(text) is not None:
                banner.append(text)

    samples, asm = pair_samples(messages, own, system_id, on_own)
    return FlightLog(
        samples,
        counts["commands"],
        counts["setpoints"],
        banner[0] if banner else None,
        asm.vehicle,
        asm,
    )


# --- where config, seed and target come from ----------------------------------------------------


@dataclass
class Setup:
    """The controller's arguments and where each came from."""

    cfg: Config
    seed: int
    target_ned_m: tuple[float, float, float] | None  # None: hold the first sample's position
    origin: str  # "run.json", "banner", "flags/defaults"
    own: tuple[int, int]
    notes: list[str] = field(default_factory=list)
    # Fields of run.json's platform record that differ here ('numpy 2.4.6 -> 2.3.0'): then the
    # commands need not be bit-identical and a mismatch is a note, not an error.
    platform_differences: list[str] = field(default_factory=list)


def build_setup(run: dict[str, Any] | None, banner: str | None, args: argparse.Namespace) -> Setup:
    """Config, seed and target: flags override the log, the log overrides the defaults."""
    notes: list[str] = []
    origin = "flags/defaults"
    cfg = Config()
    seed = 0
    target: tuple[float, float, float] | None = None
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    unusable: str | None = None
    if run is not None:
        try:
            rec = RunRecord.from_json(run, own)
            cfg, seed, target = rec.config, rec.seed, rec.target_ned_m
            own = (rec.source_system, rec.source_component)
            origin = "run.json"
        except RunRecordError as exc:  # treated as no setup recorded, said in one line
            unusable = " ".join(str(exc).split())
            run = None
    parsed = parse_banner(banner) if run is None and banner is not None else None
    if parsed is not None and banner is not None:
        seed, target = parsed
        origin = "banner"
        cfg = config_from_record({}, banner_version(banner))  # the defaults of its version
    if unusable is not None:
        rest = (
            "seed and target from its banner"
            if parsed is not None
            else "seed and target from flags/defaults"
        )
        notes.append(
            f"run.json beside the log is unusable ({unusable}): no setup recorded; "
            f"{rest}, configuration from --config or the defaults"
        )
    elif parsed is not None:
        notes.append(
            "no run.json beside the log: seed and target from its banner, "
            "configuration from --config or the defaults"
        )
    try:
        if args.config:
            cfg = load_config(args.config)
            if origin != "flags/defaults":
                notes.append(f"--config {args.config} replaces the flight's configuration")
        if args.particles is not None:
            cfg = with_overrides(cfg, **{"filter.particles": args.particles})
            if origin != "flags/defaults":
                notes.append("--particles replaces the flight's particle count")
        controller = getattr(args, "controller", None)
        if controller is not None:
            if origin != "flags/defaults" and controller != cfg.controller:
                notes.append(
                    f"--controller {controller} replaces the flight's "
                    f"{cfg.controller}: its commands are not expected to match"
                )
            cfg = with_overrides(cfg, controller=controller)
    except ConfigError as exc:
        from offboard.cli import UsageError

        raise UsageError(str(exc)) from None
    platform_differences: list[str] = []
    if run is not None:
        from offboard.platform_info import fingerprint, fingerprint_differences

        recorded = run.get("platform")
        platform_differences = fingerprint_differences(
            recorded if isinstance(recorded, dict) else {}, fingerprint(cfg.backend, cfg.controller)
        )
    if args.seed is not None:
        if origin != "flags/defaults" and args.seed != seed:
            notes.append(f"--seed {args.seed} replaces the flight's seed {seed}")
        seed = args.seed
    if args.target is not None:
        target = args.target  # parse_vec3 made it three finite floats
    return Setup(cfg, seed, target, origin, own, notes, platform_differences)


# --- the replay itself (pure: samples in, rows out) ---------------------------------------------


@dataclass
class Row:
    """One position sample and what the replayed controller made of it."""

    sample: FlightSample
    ran: bool  # the controller ran on this sample
    estimate: np.ndarray | None = None  # (12,) mean state after the update
    ess: float | None = None
    computed: Command | None = None  # as sent (float32 fields)
    match: bool | None = None  # computed == recorded, when both exist


@dataclass
class ReplayOutcome:
    rows: list[Row]
    compared: int = 0
    matched: int = 0
    first_mismatch: dict[str, Any] | None = None
    steps: int = 0
    step_ms: list[float] = field(default_factory=list)
    controller_errors: int = 0
    filter_resets: int = 0
    nan_commands: int = 0
    # Largest |computed - recorded| over the compared commands: thrust (0..1), rates rad/s.
    max_deviation: dict[str, float] = field(
        default_factory=lambda: {"thrust": 0.0, "rates_rad_s": 0.0}
    )


def _cmd_json(c: Command) -> dict[str, float]:
    p, q, r = (float(x) for x in c.rates_frd_rad_s)
    return {
        "t_s": float(c.t_s),
        "thrust": float(c.thrust),
        "p_rad_s": p,
        "q_rad_s": q,
        "r_rad_s": r,
    }


def same_command(a: Command, b: Command) -> bool:
    """Bit-for-bit equal fields (both as read back from the wire)."""
    return (
        a.t_s == b.t_s
        and a.thrust == b.thrust
        and bool(np.array_equal(np.asarray(a.rates_frd_rad_s), np.asarray(b.rates_frd_rad_s)))
    )


def replay_samples(
    samples: list[FlightSample],
    cfg: Config,
    target_ned_m: tuple[float, float, float],
    seed: int,
    only_controlled: bool,
    progress: Any | None = None,
) -> ReplayOutcome:
    """Run a fresh controller over the samples in order, as fly did.

    only_controlled: run it only on the samples fly answered (a fly log), else on all of them.
    Each command goes through ``convert.finalize_command`` and ``convert.as_sent`` exactly as
    in fly, then is compared with the recorded one when there is one.
    """
    from offboard.controller import make_controller

    ctrl = make_controller(cfg, np.asarray(target_ned_m, dtype=float), seed)
    max_rate = cfg.vehicle.max_rate_rad_s
    out = ReplayOutcome(rows=[])
    for i, s in enumerate(samples):
        if progress is not None:
            progress(i, len(samples))
        if only_controlled and not s.controlled:
            out.rows.append(Row(s, ran=False))
            continue
        obs: Observation = s.obs
        step = step_on_wire(ctrl, obs, max_rate)
        out.controller_errors += step.error is not None
        out.step_ms.append(step.step_ms)
        out.nan_commands += step.nonfinite
        sent = convert.as_sent(step.command)
        row = Row(s, ran=True, estimate=ctrl.estimate(), ess=float(ctrl.ess), computed=sent)
        out.steps += 1
        if s.recorded is not None:
            row.match = same_command(sent, s.recorded)
            dev = out.max_deviation
            dev["thrust"] = max(dev["thrust"], abs(float(sent.thrust) - float(s.recorded.thrust)))
            dr = np.abs(np.asarray(sent.rates_frd_rad_s, dtype=float) - s.recorded.rates_frd_rad_s)
            dev["rates_rad_s"] = max(dev["rates_rad_s"], float(np.max(dr)))
            out.compared += 1
            out.matched += row.match
            if not row.match and out.first_mismatch is None:
                out.first_mismatch = {
                    "index": out.compared - 1,
                    "row": i,
                    "t_s": float(obs.t_s),
                    "computed": _cmd_json(sent),
                    "recorded": _cmd_json(s.recorded),
                }
        out.rows.append(row)
    if progress is not None:
        progress(len(samples), len(samples))
    out.filter_resets = ctrl.filter_resets
    return out


# --- outputs -------------------------------------------------------------------------------------


def _f(x: float | None) -> str:
    return "" if x is None or not math.isfinite(x) else repr(float(x))


def csv_rows(rows: list[Row]) -> Iterator[list[str]]:
    for row in rows:
        o: Observation = row.sample.obs
        e = row.estimate
        euler = o.euler_rad if o.euler_rad is not None else (None, None, None)
        est = (e[0], e[1], e[2], e[3], e[4], e[5]) if e is not None else (None,) * 6
        c, r = row.computed, row.sample.recorded
        cc = (c.thrust, *c.rates_frd_rad_s) if c is not None else (None,) * 4
        rc = (r.thrust, *r.rates_frd_rad_s) if r is not None else (None,) * 4
        yield [
            _f(o.t_s),
            _f(row.sample.t_unix_s),
            *(_f(v) for v in o.pos_ned_m),
            *(_f(v) for v in euler),
            *(_f(v) for v in est),
            _f(row.ess),
            "1" if row.ran else "0",
            *(_f(v) for v in cc),
            *(_f(v) for v in rc),
            "" if row.match is None else ("1" if row.match else "0"),
        ]


def write_csv(path: Path, rows: list[Row]) -> int:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        n = 0
        for r in csv_rows(rows):
            w.writerow(r)
            n += 1
    return n


def default_out_dir(path: Path, base: Path = Path("runs")) -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    out = base / f"replay-{path.stem}-{stamp}"
    n = 1
    while out.exists():
        n += 1
        out = base / f"replay-{path.stem}-{stamp}-{n}"
    return out


def base_report(scan: Scan) -> dict[str, Any]:
    """The JSON keys every replay reports (the contract), from the scan alone."""
    s = scan.summary
    return {
        "messages": s.messages,
        "by_type": s.by_type,
        "bad_data": s.bad_data,
        "position_samples": s.position_samples,
        "rows_written": 0,
        "span_s": s.span_s,
        "commands_compared": 0,
        "commands_matched": 0,
        "first_mismatch": None,
        "warnings": list(s.warnings),
        "messages_per_s": round(scan.messages_per_s, 1),
        "scan": {
            k: v
            for k, v in s.to_json().items()
            if k
            not in ("messages", "by_type", "bad_data", "position_samples", "span_s", "warnings")
        },
    }
