"""``offboard fly``: take a vehicle into offboard control and fly the PF-MPC core to a target.

The live loop: connection -> session (handshake, failsafes) -> controller -> connection. On each
new LOCAL_POSITION_NED sample (with the latest ATTITUDE) the controller runs and its command goes
out at once; the session keeps the setpoint stream above 20 Hz when telemetry is late. Vehicle
time comes from the telemetry (time_boot_ms), so replaying ``DIR/offboard.tlog`` through
``offboard.link.telemetry`` and the same controller reproduces the commands.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from offboard import __version__
from offboard.config import CONTROLLERS, Config, config_to_dict, to_toml
from offboard.flight.outcome import (
    EXIT_INTERRUPTED,
    Level,
    exit_code,
    failsafe_text,
    reason_text,
    render,
)
from offboard.interfaces import Command, Observation
from offboard.link import convert
from offboard.link.connection import Connection, LinkError, normalize_url, signing_key
from offboard.link.events import ControllerFailed, Event
from offboard.link.session import Session, SessionSettings
from offboard.link.tlog import TlogWriter
from offboard.metrics import percentiles_ms, target_stay

DEFAULT_URL = "udpin:0.0.0.0:14540"
PAPER_TARGET_NED_M = (20.0, 0.0, -5.0)
EXIT_IO = 1
REACH_RADIUS_M = 0.5
REACH_HOLD_S = 1.0
MAX_BATCH = 500  # messages drained per pass at most


@dataclass
class FlyOptions:
    """Everything one flight needs (the CLI flags, parsed)."""

    cfg: Config
    url: str = DEFAULT_URL
    target_ned_m: tuple[float, float, float] = PAPER_TARGET_NED_M
    seed: int = 0
    duration_s: float | None = None
    log_dir: Path | None = None  # None: runs/<UTC timestamp>/
    json_path: Path | None = None
    land: bool = False
    key: bytes | None = None
    connect_timeout_s: float = 10.0
    control_rate_hz: float | None = None  # None: 1 / cfg.dt_s
    system_id: int | None = None
    verbosity: int = 1  # 0 quiet, 1 normal, 2 verbose
    controller_factory: Callable[[Config, np.ndarray, int], Any] | None = None
    progress_period_s: float = 1.0  # vehicle seconds between progress lines


@dataclass
class FlightRecord:
    """Per controlled sample: what the summary is computed from."""

    t_s: list[float] = field(default_factory=list)
    pos_ned_m: list[np.ndarray] = field(default_factory=list)
    thrust: list[float] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    nan_commands: int = 0
    skipped: int = 0  # samples not answered because a newer one had arrived already


@dataclass
class FlightResult:
    exit_code: int
    summary: dict[str, Any]
    log_dir: Path | None
    record: FlightRecord | None = None


class Output:
    """Human output: phase lines and the summary on stdout; warnings and errors on stderr."""

    def __init__(
        self,
        verbosity: int = 1,
        out: TextIO | None = None,
        err: TextIO | None = None,
        prefix: str = "offboard fly",
    ) -> None:
        self.verbosity = verbosity
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.prefix = prefix
        self._progress_open = False
        self.tty = bool(getattr(self.out, "isatty", lambda: False)())

    def _end_progress(self) -> None:
        if self._progress_open:
            self.out.write("\n")
            self._progress_open = False

    def line(self, text: str, level: int = 1) -> None:
        if self.verbosity >= level:
            self._end_progress()
            self.out.write(text + "\n")
            self.out.flush()

    def progress(self, text: str) -> None:
        if self.verbosity < 1:
            return
        if self.tty:
            self.out.write("\r" + text + "   ")
            self._progress_open = True
        else:
            self.out.write(text + "\n")
        self.out.flush()

    def warning(self, text: str) -> None:
        if self.verbosity >= 1:
            self._end_progress()
            self.err.write(f"{self.prefix}: warning: {text}\n")
            self.err.flush()

    def error(self, text: str) -> None:
        self._end_progress()
        self.err.write(f"{self.prefix}: error: {text}\n")
        self.err.flush()


def default_log_dir(base: Path = Path("runs")) -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    path = base / stamp
    n = 1
    while path.exists():
        n += 1
        path = base / f"{stamp}-{n}"
    return path


def run_record(opts: FlyOptions, rate_hz: float) -> dict[str, Any]:
    """What run.json holds before the flight: enough to rebuild the controller exactly."""
    return {
        "program": "offboard fly",
        "version": __version__,
        "controller": "offboard.controller.make_controller",
        "seed": opts.seed,
        "target_ned_m": [float(x) for x in opts.target_ned_m],
        "config": config_to_dict(opts.cfg),
        "control_rate_hz": rate_hz,
        "connect": opts.url,
        "source_system": convert.OWN_SYSTEM_ID,
        "source_component": convert.OWN_COMPONENT_ID,
        "duration_s": opts.duration_s,
        "land": opts.land,
        "signed": opts.key is not None,
        "tlog": "offboard.tlog",
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def deadline_misses(t_s: list[float], period_s: float) -> int:
    """Control periods between the first and last controlled sample that got no command."""
    if not t_s:
        return 0
    idx = np.round((np.asarray(t_s) - t_s[0]) / period_s).astype(np.int64)
    return int(idx[-1] + 1 - np.unique(idx).size)


def summarize(
    rec: FlightRecord,
    session: Session,
    opts: FlyOptions,
    period_s: float,
) -> dict[str, Any]:
    """The --json summary (keys as ``offboard simulate`` plus the live-link ones)."""
    target = np.asarray(opts.target_ned_m, dtype=float)
    t = np.asarray(rec.t_s, dtype=float)
    n = t.size
    dist = np.linalg.norm(np.asarray(rec.pos_ned_m) - target, axis=1) if n else np.zeros(0)
    reached, t_enter = (
        target_stay(t, dist, REACH_RADIUS_M, REACH_HOLD_S, period_s) if n else (False, None)
    )
    t0 = session.offboard_t_s if session.offboard_t_s is not None else (t[0] if n else None)
    v = session.vehicle
    return {
        "reached": bool(reached),
        "time_to_target_s": (float(t_enter - t0) if reached and t0 is not None else None),
        "final_distance_m": float(dist[-1]) if n else None,
        "max_thrust": float(max(rec.thrust)) if n else None,
        "min_thrust": float(min(rec.thrust)) if n else None,
        "nan_commands": rec.nan_commands,
        "seed": opts.seed,
        "steps": n,
        "controller_step_ms": percentiles_ms(np.asarray(rec.step_ms)),
        "commands_sent": session.counters.setpoints,
        "loop_latency_ms": percentiles_ms(np.asarray(rec.latency_ms)),
        "deadline_misses": deadline_misses(rec.t_s, period_s),
        "failsafe": failsafe_text(session.failsafe),
        "target_ned_m": [float(x) for x in target],
        "flown_s": float(t[-1] - t0) if n and t0 is not None else 0.0,
        "exit_code": exit_code(session.outcome),
        "reason": reason_text(session),
        "autopilot": v.autopilot_name if v is not None else None,
        "particles": opts.cfg.filter.particles,
        "horizon": opts.cfg.planner.horizon,
        "telemetry_samples": session.telemetry.samples,
        "skipped_samples": rec.skipped,
        "keepalive_resends": session.counters.keepalive_resends,
        "stale_hovers": session.counters.stale_hovers,
        "bad_packets": session.counters.bad_packets,
    }


class _Interrupts:
    """SIGINT/SIGTERM: the first asks for a clean exit, the second aborts at once."""

    def __init__(self) -> None:
        self.count = 0
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Interrupts:
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def fly(opts: FlyOptions, out: Output | None = None) -> FlightResult:
    """Fly one flight; returns the exit code, the summary and where the logs are."""
    out = out or Output(opts.verbosity)
    cfg = opts.cfg
    rate_hz = opts.control_rate_hz or 1.0 / cfg.dt_s
    period_s = 1.0 / rate_hz
    factory = opts.controller_factory
    if factory is None:
        from offboard.controller import make_controller

        factory = make_controller
    controller = factory(cfg, np.asarray(opts.target_ned_m, dtype=float), opts.seed)
    hover_thrust = controller.hover_command(0.0).thrust
    max_rate = cfg.vehicle.max_rate_rad_s

    log_dir = opts.log_dir or default_log_dir()
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
        record = run_record(opts, rate_hz)
        _write_json(log_dir / "run.json", record)
        (log_dir / "config.toml").write_text(to_toml(cfg), encoding="utf-8")
        tlog = TlogWriter(log_dir / "offboard.tlog")
    except OSError as exc:
        out.error(f"cannot write the logs in {log_dir}: {exc.strerror or exc}")
        return FlightResult(EXIT_IO, {}, None)

    settings = SessionSettings(
        control_rate_hz=rate_hz, connect_timeout_s=opts.connect_timeout_s, land=opts.land
    )
    tgt = ",".join(f"{x:g}" for x in opts.target_ned_m)
    session = Session(
        hover_thrust,
        settings,
        system_id=opts.system_id,
        signing=opts.key is not None,
        banner=f"offboard {__version__} seed={opts.seed} target={tgt}",
    )
    rec = FlightRecord()
    try:
        conn = Connection(opts.url, key=opts.key, tlog=tlog)
    except LinkError as exc:
        tlog.close()
        out.error(str(exc))
        return FlightResult(EXIT_IO, {}, log_dir)
    out.line(f"waiting for a vehicle on {conn.url} (logs in {log_dir})")
    reason: str | None = None  # instead of the session's
    try:
        with _Interrupts() as interrupts:
            _loop(conn, session, controller, opts, out, rec, interrupts, max_rate, period_s)
        finished = exit_code(session.outcome)
        code = finished if finished is not None else EXIT_IO
    except KeyboardInterrupt:
        code = EXIT_INTERRUPTED
        reason = reason_text(session) or "interrupted twice: stopped at once"
    except LinkError as exc:
        out.error(str(exc))
        code = EXIT_IO
        reason = str(exc)
    finally:
        conn.close()
        tlog.close()
    summary = summarize(rec, session, opts, period_s)
    summary["exit_code"] = code
    if reason is not None:
        summary["reason"] = reason
    summary["log_dir"] = str(log_dir)
    record["summary"] = summary
    record["vehicle"] = _vehicle_record(session)
    try:
        _write_json(log_dir / "run.json", record)
        if opts.json_path:
            _write_json(opts.json_path, summary)
    except OSError as exc:
        out.error(f"cannot write the summary: {exc.strerror or exc}")
        code = code or EXIT_IO
    _print_summary(out, summary, code)
    return FlightResult(code, summary, log_dir, rec)


def _vehicle_record(session: Session) -> dict[str, Any] | None:
    v = session.vehicle
    if v is None:
        return None
    return {
        "system_id": v.system_id,
        "component_id": v.component_id,
        "autopilot": v.autopilot_name,
        "offboard_t_s": session.offboard_t_s,
    }


def _loop(
    conn: Connection,
    session: Session,
    controller: Any,
    opts: FlyOptions,
    out: Output,
    rec: FlightRecord,
    interrupts: _Interrupts,
    max_rate: Any,
    period_s: float,
) -> None:
    """Receive, control, send, until the session is finished.

    Each pass drains what has arrived and feeds every message to the session in order; the
    controller then runs on the newest new sample of the pass (when in control) and its command
    goes out first in the session's output of the same pass. Older samples of the same pass
    (the controller fell behind) are skipped, not queued: they are counted, and the tlog shows
    which samples were answered (docs/flying.md).
    """
    perf = time.perf_counter
    mono = time.monotonic
    session.start(mono())
    next_progress: float | None = None
    stop_asked = 0
    while not session.finished:
        if interrupts.count > stop_asked:
            stop_asked = interrupts.count
            out.line("interrupted: leaving offboard (Ctrl-C again to abort at once)")
            session.stop(mono(), interrupted=True)
        newest: Observation | None = None
        arrived = 0.0
        newest_in_control = False
        for _ in range(MAX_BATCH):
            msg = conn.receive()
            if msg is None:
                break
            obs = session.receive(msg, mono())
            if obs is not None:
                if newest is not None and session.controlling:
                    rec.skipped += 1
                # Whether a sample is controlled is decided as it arrives (a HEARTBEAT later in
                # the same pass must not change it), which is the rule replay applies.
                newest, arrived, newest_in_control = obs, perf(), session.controlling
        now = mono()
        controlled = newest is not None and newest_in_control and session.controlling
        if newest is not None:
            if controlled:
                _control(session, controller, newest, rec, max_rate, now)
                t0 = session.offboard_t_s if session.offboard_t_s is not None else newest.t_s
                if opts.duration_s is not None and newest.t_s - t0 >= opts.duration_s - 1e-9:
                    session.stop(now)
            else:
                session.answer(newest, now)
        output = session.poll(mono())
        for m in output.messages:
            conn.send(m)
        if controlled:
            rec.latency_ms.append((perf() - arrived) * 1e3)
        _print_events(out, output.events)
        if newest is not None and controlled:
            if next_progress is None:
                next_progress = newest.t_s
            if newest.t_s >= next_progress:
                next_progress = newest.t_s + opts.progress_period_s
                _progress(out, newest, opts, rec, t0)
        if newest is None and not session.finished:
            conn.wait(0.005)
    output = session.poll(mono())
    for m in output.messages:
        conn.send(m)
    _print_events(out, output.events)


def _control(
    session: Session,
    controller: Any,
    obs: Observation,
    rec: FlightRecord,
    max_rate: Any,
    now: float,
) -> None:
    """Run the controller on obs; its command leaves with the session's next poll."""
    t0 = time.perf_counter()
    try:
        cmd = controller.update(obs)
    except Exception as exc:
        session.note(ControllerFailed(type(exc).__name__, str(exc)))
        cmd = Command(obs.t_s, float("nan"), np.zeros(3))
    t1 = time.perf_counter()
    final, bad = convert.finalize_command(cmd, controller.hover_command(obs.t_s), max_rate, obs.t_s)
    session.command(final, now)
    rec.t_s.append(obs.t_s)
    rec.pos_ned_m.append(obs.pos_ned_m)
    rec.thrust.append(final.thrust)
    rec.step_ms.append((t1 - t0) * 1e3)
    if bad:
        rec.nan_commands += 1


def _progress(
    out: Output, obs: Observation, opts: FlyOptions, rec: FlightRecord, t0: float
) -> None:
    d = float(np.linalg.norm(obs.pos_ned_m - np.asarray(opts.target_ned_m)))
    out.progress(
        f"  t {obs.t_s - t0:6.1f} s  distance {d:7.2f} m  thrust {rec.thrust[-1]:.3f}  "
        f"step {rec.step_ms[-1]:5.1f} ms  loop {rec.latency_ms[-1]:5.1f} ms"
    )


def _print_events(out: Output, events: list[Event]) -> None:
    for event in events:
        line = render(event)
        if line is None:
            continue
        if line.level == Level.PHASE:
            out.line(line.text)
        elif line.level == Level.WARNING:
            out.warning(line.text)
        elif line.level == Level.ERROR:
            out.error(line.text)
        else:
            out.line(line.text, level=2)


def _print_summary(out: Output, s: dict[str, Any], code: int) -> None:
    if not s:
        return
    if s.get("steps"):
        tt = s["time_to_target_s"]
        reach = f"reached the target at {tt:.2f} s" if s["reached"] else "did NOT reach the target"
        lat, step = s["loop_latency_ms"], s["controller_step_ms"]
        out.line(
            f"summary: {reach}; final distance {s['final_distance_m']:.2f} m after "
            f"{s['flown_s']:.1f} s; thrust {s['min_thrust']:.3f}..{s['max_thrust']:.3f}; "
            f"{s['steps']} controller steps, {s['commands_sent']} setpoints sent; "
            f"step p50 {step['p50']:.1f} ms p99 {step['p99']:.1f} ms; loop p50 {lat['p50']:.1f} ms "
            f"p99 {lat['p99']:.1f} ms; deadline misses {s['deadline_misses']}; "
            f"non-finite commands {s['nan_commands']}"
        )
    if s.get("failsafe"):
        out.line(f"failsafe: {s['failsafe']}")
    out.line(f"exit {code}; logs in {s.get('log_dir')}")


# --- CLI -----------------------------------------------------------------------------------------


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Flags that fly and demo share."""
    from offboard.cli import positive_float, positive_int

    p.add_argument("--seed", type=int, default=0, help="seed of the controller (default 0)")
    p.add_argument("--particles", type=positive_int, metavar="M", help="particles M (default 20)")
    p.add_argument("--horizon", type=positive_int, metavar="N_P", help="horizon N_P (default 40)")
    p.add_argument("--config", metavar="FILE.toml", help="controller configuration file")
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
        help="paper (PF-MPC as written), improved (the default) or pid (cascaded baseline)",
    )
    p.add_argument("--log", metavar="DIR", help="log directory (default runs/<timestamp>/)")
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p.add_argument("--land", action="store_true", help="land and disarm at the end")
    p.add_argument(
        "--control-rate",
        type=positive_float,
        metavar="HZ",
        help="telemetry rate asked of the vehicle (default 1/dt_s = 100 Hz)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quiet", action="store_true", help="print nothing but errors")
    g.add_argument("--verbose", action="store_true", help="also print vehicle messages and retries")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from offboard.cli import parse_vec3, positive_float

    p.add_argument(
        "--connect",
        default=DEFAULT_URL,
        metavar="URL",
        help=f"pymavlink or MAVSDK-style connection (default {DEFAULT_URL})",
    )
    p.add_argument(
        "--target",
        type=parse_vec3,
        default=PAPER_TARGET_NED_M,
        metavar="N,E,D",
        help="target in local NED metres (default the paper's 20,0,-5)",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="vehicle seconds to fly from entering offboard (default: until Ctrl-C)",
    )
    p.add_argument(
        "--connect-timeout",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the autopilot's heartbeat (default 10)",
    )
    p.add_argument(
        "--system-id",
        type=int,
        metavar="ID",
        help="fly this autopilot system id (default: the first autopilot heard)",
    )
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key, 32 raw bytes")
    p.add_argument(
        "--signing-passphrase",
        metavar="TEXT",
        help="MAVLink 2 signing key as SHA-256 of TEXT (as MAVProxy)",
    )
    add_common_arguments(p)


def options_from_args(args: argparse.Namespace) -> FlyOptions:
    """FlyOptions from parsed flags; UsageError for a bad value."""
    from offboard.cli import UsageError
    from offboard.simulate import config_from_args

    cfg = config_from_args(args)
    url = getattr(args, "connect", DEFAULT_URL)
    try:
        normalize_url(url)
        key = signing_key(
            getattr(args, "signing_key", None), getattr(args, "signing_passphrase", None)
        )
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    sysid = getattr(args, "system_id", None)
    if sysid is not None and not 1 <= sysid <= 255:
        raise UsageError(f"--system-id must be within 1..255, got {sysid}")
    if args.seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
    return FlyOptions(
        cfg=cfg,
        url=url,
        target_ned_m=tuple(getattr(args, "target", PAPER_TARGET_NED_M)),  # type: ignore[arg-type]
        seed=args.seed,
        duration_s=getattr(args, "duration", None),
        log_dir=Path(args.log) if args.log else None,
        json_path=Path(args.json) if args.json else None,
        land=args.land,
        key=key,
        connect_timeout_s=getattr(args, "connect_timeout", 10.0),
        control_rate_hz=args.control_rate,
        system_id=sysid,
        verbosity=0 if args.quiet else (2 if args.verbose else 1),
    )


def run(args: argparse.Namespace) -> int:
    opts = options_from_args(args)
    return fly(opts).exit_code
