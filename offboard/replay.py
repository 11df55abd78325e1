"""``offboard replay``: run the controller over a recorded tlog; reproduce our own flights exactly.

The tlog is indexed by the fast scanner (``offboard.link.tlog_scan``); the records of the chosen
autopilot (and every HEARTBEAT) are decoded and fed, in order, to the same
``TelemetryAssembler`` as ``offboard fly``, and the observations it makes (recorded
LOCAL_POSITION_NED with the latest ATTITUDE, vehicle times from time_boot_ms) go to the same
controller and the same ``convert.finalize_command``. On a log written by ``offboard fly`` the
configuration, seed and target come from the log (``run.json`` beside it, else the banner
STATUSTEXT), the controller runs on the samples fly answered, and each recomputed command is
compared with the recorded SET_ATTITUDE_TARGET bit for bit (float32, as on the wire).

Pure parts (``scan_tlog``, ``flight_samples``, ``replay_samples``) take bytes and messages and
return data; ``run`` does the files, the terminal and the exit code.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import re
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from offboard.config import (
    CONTROLLERS,
    Config,
    ConfigError,
    config_from_dict,
    load_config,
    with_overrides,
)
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

_BANNER = re.compile(r"^offboard \S+ seed=(-?\d+) target=([-+0-9.eE]+),([-+0-9.eE]+),([-+0-9.eE]+)")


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
    """The file's bytes; ReplayInputError (one line) when it cannot be read or is empty."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ReplayInputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ReplayInputError(f"{path}: is a directory, not a tlog file") from None
    except OSError as exc:
        raise ReplayInputError(f"{path}: cannot read: {exc.strerror or exc}") from None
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
    LOCAL_POSITION_NED. ReplayInputError (naming what the log has) when there is none."""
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
            if _BANNER.match(text):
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


def find_run_record(path: Path) -> dict[str, Any] | None:
    """``run.json`` of ``offboard fly`` beside the tlog, else None (see ``run_record_applies``)."""
    rp = path.parent / "run.json"
    try:
        run = json.loads(rp.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(run, dict) or run.get("program") != "offboard fly":
        return None
    return run


def run_record_applies(run: dict[str, Any], path: Path, banner: str | None) -> bool:
    """run.json describes this log: it names the file, or the log's banner has its seed and
    target (the stub's own vehicle.tlog of the same flight, say)."""
    if run.get("tlog") == path.name:
        return True
    parsed = parse_banner(banner) if banner else None
    if parsed is None:
        return False
    try:
        return parsed == (int(run["seed"]), tuple(float(x) for x in run["target_ned_m"]))
    except (KeyError, TypeError, ValueError):
        return False


def parse_banner(text: str) -> tuple[int, tuple[float, float, float]] | None:
    m = _BANNER.match(text)
    if m is None:
        return None
    try:
        tgt = tuple(float(x) for x in m.group(2, 3, 4))
    except ValueError:
        return None
    return int(m.group(1)), tgt  # type: ignore[return-value]


def build_setup(run: dict[str, Any] | None, banner: str | None, args: argparse.Namespace) -> Setup:
    """Config, seed and target: flags override the log, the log overrides the defaults."""
    notes: list[str] = []
    origin = "flags/defaults"
    cfg = Config()
    seed = 0
    target: tuple[float, float, float] | None = None
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    if run is not None:
        try:
            cfg = config_from_dict(run.get("config") or {})
            seed = int(run["seed"])
            target = tuple(float(x) for x in run["target_ned_m"])  # type: ignore[assignment]
            own = (int(run.get("source_system", own[0])), int(run.get("source_component", own[1])))
            origin = "run.json"
        except (ConfigError, KeyError, TypeError, ValueError) as exc:
            notes.append(f"run.json beside the log is unusable ({exc}); using the banner/flags")
            run = None
    if run is None and banner is not None:
        parsed = parse_banner(banner)
        if parsed is not None:
            seed, target = parsed
            origin = "banner"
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
    if args.seed is not None:
        if origin != "flags/defaults" and args.seed != seed:
            notes.append(f"--seed {args.seed} replaces the flight's seed {seed}")
        seed = args.seed
    if args.target is not None:
        target = tuple(args.target)  # type: ignore[assignment]
    return Setup(cfg, seed, target, origin, own, notes)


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
    perf = time.perf_counter
    for i, s in enumerate(samples):
        if progress is not None:
            progress(i, len(samples))
        if only_controlled and not s.controlled:
            out.rows.append(Row(s, ran=False))
            continue
        obs: Observation = s.obs
        t0 = perf()
        try:
            cmd = ctrl.update(obs)
        except Exception:  # as fly: an exception becomes the hover command
            out.controller_errors += 1
            cmd = Command(obs.t_s, float("nan"), np.zeros(3))
        out.step_ms.append((perf() - t0) * 1e3)
        final, bad = convert.finalize_command(cmd, ctrl.hover_command(obs.t_s), max_rate, obs.t_s)
        out.nan_commands += bad
        sent = convert.as_sent(final)
        row = Row(s, ran=True, estimate=ctrl.estimate(), ess=float(ctrl.filter.ess), computed=sent)
        out.steps += 1
        if s.recorded is not None:
            row.match = same_command(sent, s.recorded)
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


def write_plot(path: Path, rows: list[Row], target: tuple[float, float, float]) -> str | None:
    """A PNG of the trajectory and the commands over time; None, or why it was not written."""
    from offboard import plotting

    plt = plotting.pyplot()
    if plt is None:
        return f"{plotting.MISSING}: no plot written"
    t = np.array([r.sample.obs.t_s for r in rows])
    meas = np.array([r.sample.obs.pos_ned_m for r in rows])
    ran = [r for r in rows if r.ran]
    fig, ax = plt.subplots(3, 1, figsize=(9, 10), constrained_layout=True)
    ax[0].plot(meas[:, 1], meas[:, 0], ".", ms=2, label="measured")
    if ran:
        est = np.array([r.estimate[:3] for r in ran])
        ax[0].plot(est[:, 1], est[:, 0], "-", lw=1, label="estimated")
    ax[0].plot([target[1]], [target[0]], "x", label="target")
    ax[0].set(xlabel="east, m", ylabel="north, m", title="trajectory (NED)")
    ax[0].legend()
    ax[1].plot(t, -meas[:, 2], ".", ms=2, label="measured altitude (-D)")
    ax[1].set(xlabel="vehicle time, s", ylabel="m")
    ax[1].legend()
    if ran:
        tc = np.array([r.sample.obs.t_s for r in ran])
        cmd = np.array([[r.computed.thrust, *r.computed.rates_frd_rad_s] for r in ran])
        for j, name in enumerate(("thrust", "p rad/s", "q rad/s", "r rad/s")):
            ax[2].plot(tc, cmd[:, j], lw=1, label=name)
        rec = [r for r in ran if r.sample.recorded is not None]
        if rec:
            ax[2].plot(
                [r.sample.obs.t_s for r in rec],
                [r.sample.recorded.thrust for r in rec],
                ".",
                ms=2,
                label="recorded thrust",
            )
    ax[2].set(xlabel="vehicle time, s", title="commands")
    ax[2].legend()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return None


class Progress:
    """A progress bar on stderr, only when stderr is a terminal."""

    def __init__(self, label: str, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stderr
        self.label = label
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        pct = int(100 * done / total)
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4)
        self.stream.write(f"\r{self.label} [{bar:<25}] {pct:3d}% ({done}/{total})")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()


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


# --- CLI -----------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    from offboard.cli import parse_vec3, positive_int

    p.add_argument("file", metavar="FILE.tlog", help="telemetry log to replay")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write DIR/replay.csv (and DIR/replay.png); default runs/replay-<name>-<UTC>",
    )
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p.add_argument("--plot", action="store_true", help="write DIR/replay.png (needs matplotlib)")
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="controller configuration (default: the flight's, else the defaults)",
    )
    p.add_argument(
        "--seed", type=int, metavar="INT", help="controller seed (default: the flight's, else 0)"
    )
    p.add_argument("--particles", type=positive_int, metavar="M", help="particles M")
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


def _write_json(path: str, report: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")


def run(args: argparse.Namespace) -> int:
    from offboard.cli import UsageError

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
    run_rec = find_run_record(path)
    own = (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID)
    if run_rec is not None:
        own = (
            int(run_rec.get("source_system", own[0])),
            int(run_rec.get("source_component", own[1])),
        )
    log = flight_samples(decode_messages(scan.index, sysid, own), sysid, own)
    if run_rec is not None and not run_record_applies(run_rec, path, log.banner):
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
    target = setup.target_ned_m or tuple(float(x) for x in samples[0].obs.pos_ned_m)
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
    outcome = replay_samples(
        samples,
        setup.cfg,
        target,
        setup.seed,
        only_controlled=ours,
        progress=Progress("offboard replay"),
    )
    if outcome.filter_resets:
        w = (
            f"filter re-initialized {outcome.filter_resets} times (gaps longer than "
            f"max_gap_s = {setup.cfg.filter.max_gap_s:g} s)"
        )
        warnings.append(w)
        _warn(w)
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
    plot_note = None
    if args.plot:
        try:
            plot_note = write_plot(out_dir / "replay.png", outcome.rows, target)
        except OSError as exc:
            plot_note = f"cannot write the plot: {exc.strerror or exc}"
    report.update(_outcome_report(outcome, log, setup, sysid, target, rows_written, out_dir, ours))
    report["position_samples"] = len(samples)
    _print_result(args, path, report, outcome)
    if plot_note:
        _say(args, f"plot: {plot_note}")
    elif args.plot:
        _say(args, f"plot: {out_dir / 'replay.png'}")
    if outcome.first_mismatch is not None:
        fm = outcome.first_mismatch
        sys.stderr.write(
            f"offboard replay: error: command {fm['index']} (t {fm['t_s']:.3f} s) "
            f"differs: computed {fm['computed']} recorded {fm['recorded']}\n"
        )
        code = EXIT_MISMATCH
    return _finish(args, report, code)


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
    return {
        "rows_written": rows_written,
        "commands_compared": o.compared,
        "commands_matched": o.matched,
        "first_mismatch": o.first_mismatch,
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
        _say(
            args,
            f"commands: {r['commands_matched']} of {r['commands_compared']} recomputed "
            f"commands equal the recorded ones ({verdict})",
        )
    _say(args, f"wrote {r['rows_written']} rows to {Path(r['out_dir']) / 'replay.csv'}")


def _finish(args: argparse.Namespace, report: dict[str, Any], code: int) -> int:
    if args.json:
        try:
            _write_json(args.json, report)
        except OSError as exc:
            sys.stderr.write(
                f"offboard replay: error: cannot write {args.json}: {exc.strerror or exc}\n"
            )
            return code or EXIT_MISMATCH
    return code
