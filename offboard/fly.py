"""``offboard fly``: take a vehicle into offboard control and fly the PF-MPC core to a target.

The live loop: connection -> session (handshake, failsafes) -> controller -> connection. On each
new LOCAL_POSITION_NED sample (with the latest ATTITUDE) the controller runs and its command goes
out at once; the session keeps the setpoint stream above 20 Hz when telemetry is late. Vehicle
time comes from the telemetry (time_boot_ms), so replaying ``DIR/offboard.tlog`` through
``offboard.link.telemetry`` and the same controller reproduces the commands.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from offboard.config import PAPER_TARGET_NED_M, Config, config_to_dict, to_toml, with_overrides
from offboard.flight.clock import SessionClock
from offboard.flight.outcome import (
    EXIT_INTERRUPTED,
    Level,
    exit_code,
    failsafe_text,
    reason_text,
    render,
)
from offboard.flight.provenance import RUN_JSON, RunRecord, write_json
from offboard.flight.step import step_on_wire
from offboard.flight.summary import latency_figures, summarize_flight
from offboard.interfaces import CommandSource, Observation
from offboard.link import convert
from offboard.link.connection import Connection, LinkError
from offboard.link.events import ControllerFailed, Event, HoverParam
from offboard.link.phases import Phase
from offboard.link.session import Output as SessionOutput
from offboard.link.session import Session, SessionSettings
from offboard.link.tlog import TlogWriter
from offboard.metrics import percentiles_ms

DEFAULT_URL = "udpin:0.0.0.0:14540"
EXIT_IO = 1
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
    controller_factory: Callable[[Config, np.ndarray, int], CommandSource] | None = None
    progress_period_s: float = 1.0  # vehicle seconds between progress lines
    lockstep: bool = False  # the vehicle is a lockstep simulator: timers on its clock
    lockstep_stall_s: float = 2.0  # lockstep: wall s without telemetry before the wall drives
    # --profile/--config set the hover thrust; if not, the autopilot's hover parameter is used.
    thrust_scale_given: bool = True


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
    sample_t_s: list[float] = field(default_factory=list)  # every sample while in control
    # The controller's disturbance estimate, down component m/s^2 (NED), per controlled sample.
    disturbance_down_m_s2: list[float] = field(default_factory=list)
    tilt_cos: list[float] = field(default_factory=list)  # cos(roll) cos(pitch) per sample
    # Per controlled sample: received (monotonic s), the newest vehicle time seen by then (s),
    # the controller's modelled sample-to-command latency (s): summary.latency_figures.
    received_s: list[float] = field(default_factory=list)
    vehicle_now_t_s: list[float] = field(default_factory=list)
    command_latency_s: list[float] = field(default_factory=list)


def sample_rate_hz(t_s: list[float]) -> float | None:
    """Samples per second of vehicle time over t_s (s, increasing); None below 2 samples."""
    if len(t_s) < 2 or t_s[-1] <= t_s[0]:
        return None
    return (len(t_s) - 1) / (t_s[-1] - t_s[0])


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


def run_record(opts: FlyOptions, rate_hz: float) -> RunRecord:
    """What run.json holds before the flight: enough to rebuild the controller exactly."""
    return RunRecord(
        seed=opts.seed,
        target_ned_m=opts.target_ned_m,
        config=opts.cfg,
        source_system=convert.OWN_SYSTEM_ID,
        source_component=convert.OWN_COMPONENT_ID,
        control_rate_hz=rate_hz,
        connect=opts.url,
        duration_s=opts.duration_s,
        land=opts.land,
        signed=opts.key is not None,
    )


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
    n = len(rec.t_s)
    hover_est, hover_from = hover_thrust_estimate(
        rec, opts.cfg.vehicle.hover_thrust, opts.cfg.vehicle.gravity_m_s2
    )
    t0 = session.offboard_t_s if session.offboard_t_s is not None else (rec.t_s[0] if n else None)
    v = session.vehicle
    link = {
        "commands_sent": session.counters.setpoints,
        "loop_latency_ms": percentiles_ms(np.asarray(rec.latency_ms)),
        "deadline_misses": deadline_misses(rec.t_s, period_s),
        "telemetry_rate_asked_hz": 1.0 / period_s,
        "telemetry_rate_hz": _rounded(sample_rate_hz(rec.sample_t_s)),
        "attitude_rate_hz": _rounded(session.telemetry.attitude_rate_hz),
        "hover_thrust_model": _rounded(opts.cfg.vehicle.hover_thrust, 4),
        "hover_thrust_vehicle_param": session.vehicle_hover_thrust,
        "hover_thrust_estimate": _rounded(hover_est, 4),
        "hover_thrust_estimate_from": hover_from,
        "failsafe": failsafe_text(session.failsafe),
        "flown_s": float(rec.t_s[-1] - t0) if n and t0 is not None else 0.0,
        "exit_code": exit_code(session.outcome),
        "reason": reason_text(session),
        "autopilot": v.autopilot_name if v is not None else None,
        "telemetry_samples": session.telemetry.samples,
        "skipped_samples": rec.skipped,
        "keepalive_resends": session.counters.keepalive_resends,
        "stale_hovers": session.counters.stale_hovers,
        "bad_packets": session.counters.bad_packets,
        "bad_signatures": session.counters.bad_signatures,
        "replayed_signatures": session.counters.replayed_signatures,
        **latency_figures(rec.t_s, rec.received_s, rec.vehicle_now_t_s, rec.command_latency_s),
    }
    return summarize_flight(
        rec.t_s,
        np.asarray(rec.pos_ned_m, dtype=float).reshape(n, 3),
        rec.thrust,
        opts.target_ned_m,
        dt_s=period_s,
        t0_s=t0,
        step_ms=rec.step_ms,
        nan_commands=rec.nan_commands,
        seed=opts.seed,
        cfg=opts.cfg,
        extra=link,
    ).to_json()


HOVER_ESTIMATE_TAIL_S = 5.0  # the in-flight hover estimate averages the last seconds


def hover_thrust_estimate(
    rec: FlightRecord, model_hover: float, gravity_m_s2: float
) -> tuple[float | None, str | None]:
    """The hover thrust the flight shows, normalized 0..1, and how it was estimated.

    With a disturbance observer (the improved controller): the model's hover thrust times
    (1 + d_down / g), d_down its estimated unmodelled downward acceleration, m/s^2, averaged over
    the last HOVER_ESTIMATE_TAIL_S of the flight. Without one: the mean of thrust * cos(roll)
    cos(pitch) over the same stretch (the vertical thrust that, on average, held altitude).
    """
    if not rec.t_s:
        return None, None
    t = np.asarray(rec.t_s)
    tail = t >= t[-1] - HOVER_ESTIMATE_TAIL_S
    d = np.asarray(rec.disturbance_down_m_s2, dtype=float)
    if d.size == t.size and np.any(d[tail] != 0.0) and np.all(np.isfinite(d[tail])):
        return float(model_hover * (1.0 + np.mean(d[tail]) / gravity_m_s2)), "disturbance observer"
    c = np.asarray(rec.tilt_cos, dtype=float)
    if c.size == t.size:
        vertical = np.asarray(rec.thrust, dtype=float)[tail] * c[tail]
        ok = np.isfinite(vertical)
        if ok.any():
            return float(np.mean(vertical[ok])), "mean vertical thrust"
    return None, None


def _rounded(x: float | None, digits: int = 2) -> float | None:
    return None if x is None else round(float(x), digits)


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
    rate_hz = opts.control_rate_hz or cfg.link.telemetry_rate_hz or 1.0 / cfg.dt_s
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
        provenance = run_record(opts, rate_hz)
        record = provenance.to_json()
        write_json(log_dir / RUN_JSON, record)
        (log_dir / "config.toml").write_text(to_toml(cfg), encoding="utf-8")
        tlog = TlogWriter(log_dir / "offboard.tlog")
    except OSError as exc:
        out.error(f"cannot write the logs in {log_dir}: {exc.strerror or exc}")
        return FlightResult(EXIT_IO, {}, None)

    settings = SessionSettings(
        control_rate_hz=rate_hz, connect_timeout_s=opts.connect_timeout_s, land=opts.land
    )
    session = Session(
        hover_thrust,
        settings,
        system_id=opts.system_id,
        signing=opts.key is not None,
        banner=provenance.banner(),
    )
    rec = FlightRecord()

    def on_events(events: list[Event]) -> CommandSource | None:
        """The vehicle's hover parameter: logged; the prior when no profile gave one (a new
        controller, before any controlled sample); a warning when far from the profile's."""
        nonlocal cfg
        for ev in events:
            if not isinstance(ev, HoverParam):
                continue
            record["vehicle_hover_param"] = {"name": ev.name, "value": ev.value}
            if not opts.thrust_scale_given and not rec.t_s:
                cfg = with_overrides(cfg, **{"vehicle.hover_thrust": ev.value})
                opts.cfg = cfg
                record["config"] = config_to_dict(cfg)
                record["hover_thrust_from"] = ev.name
                session.hover_thrust = cfg.vehicle.hover_thrust
                with contextlib.suppress(OSError):
                    write_json(log_dir / RUN_JSON, record)
                    (log_dir / "config.toml").write_text(to_toml(cfg), encoding="utf-8")
                out.line(
                    f"hover thrust {cfg.vehicle.hover_thrust:.3f} from the vehicle's {ev.name} "
                    "(no --profile/--config gave one)"
                )
                return factory(cfg, np.asarray(opts.target_ned_m, dtype=float), opts.seed)
            delta = abs(ev.value - cfg.vehicle.hover_thrust)
            if delta > cfg.link.hover_warn_delta:
                out.warning(
                    f"the vehicle's {ev.name} = {ev.value:.3f} differs from the profile's "
                    f"hover_thrust {cfg.vehicle.hover_thrust:.3f} by {delta:.3f} "
                    f"(> {cfg.link.hover_warn_delta:g}); flying the profile's (the summary "
                    "reports the hover thrust the flight shows)"
                )
        return None

    try:
        conn = Connection(
            opts.url,
            key=opts.key,
            tlog=tlog,
            vehicle=lambda: session.vehicle,
            on_warning=out.warning,
        )
    except LinkError as exc:
        tlog.close()
        out.error(str(exc))
        return FlightResult(EXIT_IO, {}, log_dir)
    out.line(f"waiting for a vehicle on {conn.url} (logs in {log_dir})")
    reason: str | None = None  # instead of the session's
    try:
        with _Interrupts() as interrupts:
            _loop(
                conn, session, controller, opts, out, rec, interrupts, max_rate, period_s, on_events
            )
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
        write_json(log_dir / RUN_JSON, record)
        if opts.json_path:
            write_json(opts.json_path, summary)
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
    controller: CommandSource,
    opts: FlyOptions,
    out: Output,
    rec: FlightRecord,
    interrupts: _Interrupts,
    max_rate: Any,
    period_s: float,
    on_events: Callable[[list[Event]], CommandSource | None] | None = None,
) -> None:
    """Receive, control, send, until the session is finished.

    Each pass drains what has arrived and feeds every message to the session in order; the
    controller then runs on the newest new sample of the pass (when in control) and its command
    goes out first in the session's output of the same pass. Older samples of the same pass
    (the controller fell behind) are skipped, not queued: they are counted, and the tlog shows
    which samples were answered (docs/flying.md).
    """
    perf = time.perf_counter
    clock = SessionClock(opts.lockstep, time.monotonic(), stall_s=opts.lockstep_stall_s)

    def mono() -> float:
        return clock.now(time.monotonic())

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
        received = 0.0
        for _ in range(MAX_BATCH):
            msg = conn.receive()
            if msg is None:
                break
            obs = session.receive(msg, mono())
            if obs is not None:
                clock.sample(obs.t_s, time.monotonic())
                if session.controlling:
                    rec.sample_t_s.append(obs.t_s)
                if newest is not None and session.controlling:
                    rec.skipped += 1
                # Whether a sample is controlled is decided as it arrives (a HEARTBEAT later in
                # the same pass must not change it), which is the rule replay applies.
                newest, arrived, newest_in_control = obs, perf(), session.controlling
                received = time.monotonic()
        now = mono()
        controlled = newest is not None and newest_in_control and session.controlling
        if newest is not None:
            if controlled:
                _control(session, controller, newest, rec, max_rate, now)
                rec.received_s.append(received)
                rec.vehicle_now_t_s.append(_vehicle_now_t_s(session, newest.t_s))
                t0 = session.offboard_t_s if session.offboard_t_s is not None else newest.t_s
                if opts.duration_s is not None and newest.t_s - t0 >= opts.duration_s - 1e-9:
                    session.stop(now)
            else:
                session.answer(newest, now)
        # In lockstep the session acts only at samples (or when the vehicle is silent): what it
        # sends then reaches the vehicle at the same frame on every run.
        if (
            newest is not None
            or not opts.lockstep
            or session.phase == Phase.CONNECTING
            or clock.stalled(time.monotonic())
        ):
            output = session.poll(mono())
        else:
            output = SessionOutput([], [])
        for m in output.messages:
            conn.send(m)
        if controlled:
            rec.latency_ms.append((perf() - arrived) * 1e3)
        _print_events(out, output.events)
        if on_events is not None and output.events:
            replaced = on_events(output.events)
            if replaced is not None:
                controller = replaced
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
    controller: CommandSource,
    obs: Observation,
    rec: FlightRecord,
    max_rate: Any,
    now: float,
) -> None:
    """Run the controller on obs; its command leaves with the session's next poll."""
    step = step_on_wire(controller, obs, max_rate)
    if step.error is not None:
        session.note(ControllerFailed(type(step.error).__name__, str(step.error)))
    session.command(step.command, now)
    rec.t_s.append(obs.t_s)
    rec.pos_ned_m.append(obs.pos_ned_m)
    rec.thrust.append(step.command.thrust)
    rec.step_ms.append(step.step_ms)
    rec.command_latency_s.append(float(getattr(controller, "latency_s", 0.0)))
    dist = getattr(controller, "disturbance_estimate", None)
    rec.disturbance_down_m_s2.append(float(np.asarray(dist)[2]) if dist is not None else 0.0)
    e = obs.euler_rad
    rec.tilt_cos.append(float(np.cos(e[0]) * np.cos(e[1])) if e is not None else float("nan"))
    if step.nonfinite:
        rec.nan_commands += 1


def _vehicle_now_t_s(session: Session, sample_t_s: float) -> float:
    """The newest vehicle time (s) the link has shown: the sample's or the latest ATTITUDE's."""
    att = session.telemetry.attitude
    t_att = float(att.time_boot_ms) / 1000.0 if att is not None else sample_t_s
    return max(sample_t_s, t_att)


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
