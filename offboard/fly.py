"""``offboard fly``: take a vehicle into offboard control and fly the PF-MPC core to a target.

The live loop: connection -> session (handshake, failsafes) -> controller -> connection. On each
new LOCAL_POSITION_NED sample (with the latest ATTITUDE) the controller runs and its command goes
out at once; the session keeps the setpoint stream above 20 Hz when telemetry is late. Vehicle
time comes from the telemetry (time_boot_ms), so replaying ``DIR/offboard.tlog`` through
``offboard.link.telemetry`` and the same controller reproduces the commands.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import copy
import dataclasses
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.config import config_to_dict, to_toml, with_overrides
from offboard.flight import collector
from offboard.flight.clock import SessionClock

# FlyOptions, DEFAULT_URL, default_log_dir and Output live in import-light modules (the demo
# starts its stub before it imports this one); they are still importable from here.
from offboard.flight.options import DEFAULT_URL as DEFAULT_URL
from offboard.flight.options import FlyOptions, default_log_dir
from offboard.flight.outcome import (
    EXIT_INTERRUPTED,
    Level,
    exit_code,
    failsafe_text,
    reason_text,
    render,
)
from offboard.flight.provenance import RUN_JSON, RunRecord, write_json
from offboard.flight.step import WireStep, step_on_wire
from offboard.flight.summary import (
    FlightStats,
    LogHistogram,
    PeriodCounter,
    controller_counters,
    latency_figures,
)
from offboard.flight.terminal import Output
from offboard.interfaces import CommandSource, Observation
from offboard.link import convert
from offboard.link.connection import Connection, LinkError
from offboard.link.events import ControllerFailed, Event, HoverParam
from offboard.link.phases import Phase
from offboard.link.session import Output as SessionOutput
from offboard.link.session import Session, SessionSettings
from offboard.link.tlog import TlogWriter
from offboard.metrics import percentiles_ms
from offboard.platform_info import backend_fallback

EXIT_IO = 1
EXIT_TOO_SLOW = 2  # the controller's step is slower than the control period: not flown
MAX_BATCH = 500  # messages drained per pass at most
WARMUP_UNTIMED = 3  # first steps of the copy not timed (numba's cache load, first-call costs)
WARMUP_STEPS = 100  # controller steps timed (on a copy) before asking for OFFBOARD
WARMUP_OBVIOUSLY_SLOW = 100  # an untimed step this many periods long (both clocks) is timed
WARMUP_SLOW_STOP = 2  # stop timing once this many overran: the p99 of 100 is over already
DURATION_WALL_SLACK_S = 1.0  # --duration: the session clock may run this far past it at most
GIL_SWITCH_INTERVAL_S = 0.0005  # while the controller steps in a worker thread (real time)
TRACE_POINTS = 4096  # points the flight's trace (for the demo's plot) keeps at most


class Trace:
    """Rows of ``columns`` floats per controlled step in one preallocated (points, columns)
    array, decimated: when full, every other row is dropped and the stride doubles (fixed
    memory, the whole flight at an even spacing). The flight's trace is (t s, pos NED m (3),
    thrust)."""

    def __init__(self, points: int = TRACE_POINTS, columns: int = 5) -> None:
        self.points = points
        self.stride = 1
        self._n = 0  # steps offered
        self._rows = np.empty((points, columns))
        self._used = 0

    def add(self, t_s: float, pos_ned_m: np.ndarray, thrust: float) -> None:
        """One step of the flight's trace."""
        self.add_row((t_s, *np.asarray(pos_ned_m, dtype=float).reshape(3), thrust))

    def add_row(self, values: Sequence[float]) -> None:
        if self._n % self.stride == 0:
            self._rows[self._used] = values
            self._used += 1
            if self._used == self.points:
                half = self._rows[::2].copy()
                self._used = half.shape[0]
                self._rows[: self._used] = half
                self.stride *= 2
        self._n += 1

    @property
    def rows(self) -> np.ndarray:
        """(n, columns); the flight's: t_s, north, east, down, thrust."""
        return self._rows[: self._used]


@dataclass
class FlightRecord:
    """What the summary is computed from, in bounded memory (issue 12: the per-step lists grew
    ~270 bytes a step): streaming figures (``stats``, histograms, counters), the last
    HOVER_ESTIMATE_TAIL_S of disturbance and tilt in ``stats.tail``, and a decimated ``trace``
    for plots (``t_s``, ``pos_ned_m``, ``thrust`` read it).

    ``stats`` runs on the flight clock: vehicle time with its jumps removed (telemetry's
    ``vehicle_time_s``), so a spoofed or jumping time_boot_ms cannot stretch the figures.
    """

    stats: FlightStats
    trace: Trace = field(default_factory=Trace)
    latency_ms: LogHistogram = field(default_factory=LogHistogram)
    skipped: int = 0  # samples not answered because a newer one had arrived already
    samples_in_control: int = 0  # every sample while in control, and their span:
    sample_first_t_s: float | None = None
    sample_last_t_s: float | None = None
    warmup_step_ms: dict[str, float | None] | None = None  # the step timed before OFFBOARD
    warmup_steps: int = 0
    warmup_too_slow: bool = False
    last_thrust: float = float("nan")  # of the last step, for the progress line
    last_step_ms: float = float("nan")
    last_latency_ms: float = float("nan")
    # Per controlled step, decimated like ``trace``: received (perf s), the newest vehicle
    # time seen by then (s), the controller's modelled sample-to-command latency (s), for
    # summary.latency_figures; and the last step's modelled latency.
    latency_trace: Trace = field(default_factory=lambda: Trace(columns=4))
    last_command_latency_s: float | None = None
    controller: object = None  # the last step's, for its counters in the summary

    @property
    def t_s(self) -> list[float]:
        return self.trace.rows[:, 0].tolist()

    @property
    def pos_ned_m(self) -> list[np.ndarray]:
        return list(self.trace.rows[:, 1:4].copy())

    @property
    def thrust(self) -> list[float]:
        return self.trace.rows[:, 4].tolist()

    @property
    def steps(self) -> int:
        return self.stats.steps

    def sample(self, t_s: float) -> None:
        """A sample arrived while in control (vehicle time with jumps removed, s)."""
        self.samples_in_control += 1
        if self.sample_first_t_s is None:
            self.sample_first_t_s = t_s
        self.sample_last_t_s = t_s

    @property
    def sample_rate_hz(self) -> float | None:
        first, last = self.sample_first_t_s, self.sample_last_t_s
        if self.samples_in_control < 2 or first is None or last is None or last <= first:
            return None
        return (self.samples_in_control - 1) / (last - first)


@dataclass
class FlightResult:
    exit_code: int
    summary: dict[str, Any]
    log_dir: Path | None
    record: FlightRecord | None = None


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
    """Control periods between the first and last controlled sample that got no command
    (summary.PeriodCounter: a period made up by an early sample is not missed)."""
    periods = PeriodCounter(period_s)
    for t in t_s:
        periods.add(t)
    return periods.missed


def summarize(
    rec: FlightRecord,
    session: Session,
    opts: FlyOptions,
    period_s: float,
) -> dict[str, Any]:
    """The --json summary (keys as ``offboard simulate`` plus the live-link ones).

    Consistent by construction: times on the flight clock (jumps removed), ``flown_s`` from
    OFFBOARD to the last step on it, ``deadline_misses`` the control periods in that span with
    no step (so steps + misses <= flown_s / period + 1), ``reached`` the final stay's.
    """
    st = rec.stats
    n = st.steps
    hover_est, hover_from = hover_thrust_estimate(
        rec, opts.cfg.vehicle.hover_thrust, opts.cfg.vehicle.gravity_m_s2
    )
    t0 = session.offboard_flight_t_s if session.offboard_flight_t_s is not None else st.first_t_s
    v = session.vehicle
    tel = session.telemetry
    flown = float(st.last_t_s - t0) if n and st.last_t_s is not None and t0 is not None else 0.0
    link = {
        "commands_sent": session.counters.setpoints,
        "loop_latency_ms": rec.latency_ms.percentiles_ms(),
        "deadline_misses": st.periods.missed,
        "telemetry_rate_asked_hz": 1.0 / period_s,
        "telemetry_rate_hz": _rounded(rec.sample_rate_hz),
        "attitude_rate_hz": _rounded(tel.attitude_rate_hz),
        "hover_thrust_model": _rounded(opts.cfg.vehicle.hover_thrust, 4),
        "hover_thrust_vehicle_param": session.vehicle_hover_thrust,
        "hover_thrust_estimate": _rounded(hover_est, 4),
        "hover_thrust_estimate_from": hover_from,
        "failsafe": failsafe_text(session.failsafe),
        "flown_s": max(0.0, flown),
        "exit_code": exit_code(session.outcome),
        "reason": reason_text(session),
        "autopilot": v.autopilot_name if v is not None else None,
        "telemetry_samples": tel.samples,
        "skipped_samples": rec.skipped,
        "keepalive_resends": session.counters.keepalive_resends,
        "stale_hovers": session.counters.stale_hovers,
        "doubted_heartbeats": session.counters.doubted_heartbeats,
        "bad_packets": session.counters.bad_packets,
        "bad_signatures": session.counters.bad_signatures,
        "replayed_signatures": session.counters.replayed_signatures,
        "stale_signatures": session.counters.stale_signatures,
        **_latency_figures(rec),
        "clock_jumps": tel.clock_jumps,
        "clock_jump_samples": tel.jump_samples,
        "warmup_step_ms": rec.warmup_step_ms,
        **controller_counters(rec.controller),
    }
    return st.summary(t0, opts.seed, opts.cfg, extra=link).to_json()


HOVER_ESTIMATE_TAIL_S = 5.0  # the in-flight hover estimate averages the last seconds


def hover_thrust_estimate(
    rec: FlightRecord, model_hover: float, gravity_m_s2: float
) -> tuple[float | None, str | None]:
    """The hover thrust the flight shows, normalized 0..1, and how it was estimated.

    With a disturbance observer (the improved controller): the model's hover thrust times
    (1 + d_down / g), d_down its estimated unmodelled downward acceleration, m/s^2, averaged over
    the last HOVER_ESTIMATE_TAIL_S of the flight. Without one: the mean of thrust * cos(roll)
    cos(pitch) over the same stretch (the vertical thrust that, on average, held altitude).
    ``rec.stats.tail`` holds (t, thrust, d_down, tilt_cos) rows of that stretch.
    """
    tail = list(rec.stats.tail)
    if not tail:
        return None, None
    rows = np.asarray(tail, dtype=float).reshape(len(tail), -1)
    thrust, d, c = rows[:, 1], rows[:, 2], rows[:, 3]
    if np.any(d != 0.0) and np.all(np.isfinite(d)):
        return float(model_hover * (1.0 + np.mean(d) / gravity_m_s2)), "disturbance observer"
    vertical = thrust * c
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
    # The start (the controller's build, its kernels, the logs, the link) runs with the
    # garbage collector off, and what it made is frozen for the flight (flight.collector).
    with collector.paused():
        factory = opts.controller_factory
        if factory is None:
            from offboard.controller import make_controller

            factory = make_controller
        controller = factory(cfg, np.asarray(opts.target_ned_m, dtype=float), opts.seed)
        if getattr(controller, "backend", None) == "numpy":  # ours, on the numpy reference
            fallback = backend_fallback(cfg.backend, cfg.controller)
            if fallback is not None:
                out.warning(fallback)  # and run.json's platform record says it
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
            control_rate_hz=rate_hz,
            connect_timeout_s=opts.connect_timeout_s,
            land=opts.land,
            lockstep=opts.lockstep,
        )
        session = Session(
            hover_thrust,
            settings,
            system_id=opts.system_id,
            signing=opts.key is not None,
            banner=provenance.banner(),
        )
        rec = FlightRecord(FlightStats(opts.target_ned_m, period_s, HOVER_ESTIMATE_TAIL_S))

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

    def on_events(events: list[Event]) -> CommandSource | None:
        """The vehicle's hover parameter: logged; the prior when no profile gave one (a new
        controller, before any controlled sample); a warning when far from the profile's."""
        nonlocal cfg
        for ev in events:
            if not isinstance(ev, HoverParam):
                continue
            record["vehicle_hover_param"] = {"name": ev.name, "value": ev.value}
            if not opts.thrust_scale_given and rec.steps == 0:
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

    out.line(f"waiting for a vehicle on {conn.url} (logs in {log_dir})")
    reason: str | None = None  # instead of the session's
    try:
        with _Interrupts() as interrupts:
            _loop(
                conn,
                session,
                controller,
                opts,
                out,
                rec,
                interrupts,
                max_rate,
                period_s,
                on_events,
                rebuild=lambda: factory(cfg, np.asarray(opts.target_ned_m, dtype=float), opts.seed),
            )
        finished = exit_code(session.outcome)
        code = finished if finished is not None else EXIT_IO
    except ControllerTooSlowError as exc:
        out.error(str(exc))
        code = EXIT_TOO_SLOW
        reason = str(exc)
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
        collector.thawed()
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


class StepRunner:
    """Runs the controller's step: inline (lockstep: the vehicle waits for each answer, so the
    flight is the same on every run) or in one worker thread (real time), so that a step that
    overruns never stops the I/O loop and the session's keep-alive (the last safe command, or a
    level hover, at >= 20 Hz). The particle kernels are numba ``nogil`` and numpy releases the
    GIL in its array loops, so the worker computes while the loop sends."""

    def __init__(self, threaded: bool) -> None:
        self._pool = (
            concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="controller")
            if threaded
            else None
        )
        self._pending: concurrent.futures.Future[WireStep] | None = None
        self._inline: WireStep | None = None

    @property
    def busy(self) -> bool:
        return self._pending is not None or self._inline is not None

    def submit(self, controller: CommandSource, obs: Observation, max_rate: Any) -> None:
        if self._pool is None:
            self._inline = step_on_wire(controller, obs, max_rate)
        else:
            self._pending = self._pool.submit(step_on_wire, controller, obs, max_rate)

    def done(self) -> WireStep | None:
        """The finished step, once (None: none, or still running)."""
        if self._inline is not None:
            step, self._inline = self._inline, None
            return step
        f = self._pending
        if f is None or not f.done():
            return None
        self._pending = None
        return f.result()  # step_on_wire catches the controller's exceptions

    def wait(self, timeout_s: float) -> None:
        if self._pending is not None:
            concurrent.futures.wait([self._pending], timeout=timeout_s)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


def _warmup_copy(
    controller: CommandSource, factory: Callable[[], CommandSource] | None
) -> CommandSource | None:
    """A controller to time (the flown one must not see these steps: replay would differ);
    None when it can be neither copied nor rebuilt."""
    try:
        return copy.deepcopy(controller)
    except Exception:  # a controller that cannot be copied: build another of the same config
        pass
    try:
        return factory() if factory is not None else None
    except Exception:
        return None


@dataclass(frozen=True)
class Warmup:
    """The controller's step timed before OFFBOARD: ``steps`` timed, wall and CPU (the stepping
    thread's) percentiles {p50, p99}, ms."""

    steps: int
    wall_ms: dict[str, float | None]
    cpu_ms: dict[str, float | None]


def _warmup(trial: CommandSource, obs: Observation, max_rate: Any, period_s: float) -> Warmup:
    """Step ``trial`` WARMUP_UNTIMED + up to WARMUP_STEPS times on obs (its time advanced one
    period a step) and time the last ones (wall and this thread's CPU time), in the thread that
    calls it (the figures too: numpy's first percentile costs ~0.1 s). Stops early once
    WARMUP_SLOW_STOP steps overran the period on both clocks (the p99 is over already).

    Both clocks: a loaded machine stretches the wall time of a cheap step now and then (the
    thread is descheduled), not its CPU time; a step that is too expensive overruns on both."""
    wall: list[float] = []
    cpu: list[float] = []
    slow = 0
    period_ms = period_s * 1e3
    for k in range(WARMUP_UNTIMED + WARMUP_STEPS):
        o = dataclasses.replace(obs, t_s=obs.t_s + k * period_s)
        c0 = time.thread_time()
        step = step_on_wire(trial, o, max_rate)
        cpu_ms = (time.thread_time() - c0) * 1e3
        obviously_slow = min(step.step_ms, cpu_ms) > WARMUP_OBVIOUSLY_SLOW * period_ms
        if k < WARMUP_UNTIMED and not obviously_slow:
            continue
        wall.append(step.step_ms)
        cpu.append(cpu_ms)
        slow += step.step_ms > period_ms and cpu_ms > period_ms
        if slow >= WARMUP_SLOW_STOP:
            break
    return Warmup(len(wall), percentiles_ms(np.asarray(wall)), percentiles_ms(np.asarray(cpu)))


def _judge_warmup(w: Warmup, period_s: float, rec: FlightRecord) -> None:
    """The timed steps' figures into rec; too slow when the p99 is over the period on both the
    wall and the CPU clock."""
    rec.warmup_step_ms = {**w.wall_ms, "cpu_p50": w.cpu_ms["p50"], "cpu_p99": w.cpu_ms["p99"]}
    rec.warmup_steps = w.steps
    period_ms = period_s * 1e3
    p99, cpu_p99 = w.wall_ms["p99"] or 0.0, w.cpu_ms["p99"] or 0.0
    rec.warmup_too_slow = p99 > period_ms and cpu_p99 > period_ms


def _too_slow_text(rec: FlightRecord, period_s: float, kernels: bool) -> str:
    """The refusal's line; kernels: whether the step runs the compiled kernels."""
    from offboard.platform_info import software_fma_note

    w = rec.warmup_step_ms or {}
    note = software_fma_note() if kernels else None
    return (
        f"the controller's step takes p99 {w.get('p99') or 0.0:.1f} ms (CPU "
        f"{w.get('cpu_p99') or 0.0:.1f} ms, p50 {w.get('p50') or 0.0:.1f} ms, over "
        f"{rec.warmup_steps} steps timed before OFFBOARD), more than the control period "
        f"{period_s * 1e3:.1f} ms: not flying (fewer --particles, a shorter --horizon or a "
        "lower --control-rate" + (f"; {note}" if note else "") + ")"
    )


def _time_a_copy(
    controller: CommandSource,
    rebuild: Callable[[], CommandSource] | None,
    obs: Observation,
    max_rate: Any,
    period_s: float,
) -> Warmup:
    """_warmup on a copy of the controller (not timed, Warmup(0, ...), when there is none)."""
    trial = _warmup_copy(controller, rebuild)
    if trial is None:
        return Warmup(0, {}, {})
    return _warmup(trial, obs, max_rate, period_s)


class ControllerTooSlowError(Exception):
    """The step timed before OFFBOARD is slower than the control period (exit 2)."""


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
    rebuild: Callable[[], CommandSource] | None = None,
) -> None:
    """Receive, control, send, until the session is finished.

    Each pass drains what has arrived and feeds every message to the session in order. When in
    control, the controller steps on the newest new sample while it is free (inline in
    lockstep, in a worker thread in real time: ``StepRunner``); its command goes out first in
    the session's output of the pass it finished in. Samples that arrived while it was busy,
    but the newest, are skipped, not queued: they are counted, and the tlog shows which samples
    were answered (docs/flying.md). Meanwhile the session's keep-alive resends the last command.

    In real time, before OFFBOARD, on the first sample, a copy of the controller is timed over
    WARMUP_STEPS steps; when their p99 exceeds the control period the flight is not flown
    (ControllerTooSlowError). In lockstep nothing is timed: the vehicle waits for each answer,
    so a step slower than the period slows the flight down, not the control.
    """
    perf = time.perf_counter
    clock = SessionClock(opts.lockstep, time.monotonic(), stall_s=opts.lockstep_stall_s)
    runner = StepRunner(threaded=not opts.lockstep)
    tel = session.telemetry

    def mono() -> float:
        return clock.now(time.monotonic())

    def flight_t(obs: Observation) -> float:
        vt = tel.vehicle_time_s
        return vt if vt is not None else obs.t_s

    session.hold_offboard = not opts.lockstep  # real time: until the step has been timed
    warmup: concurrent.futures.Future[Warmup] | None = None
    session.start(mono())
    next_progress: float | None = None
    stop_asked = 0
    waiting: tuple[Observation, float, float] | None = None  # a sample for the busy controller
    stepping: tuple[Observation, float, float] | None = None  # (obs, flight t, arrival perf)
    t0 = 0.0
    warm_pool: concurrent.futures.ThreadPoolExecutor | None = None
    # A worker holding the GIL (the controller's Python and small-array numpy parts) hands it
    # back to the I/O loop after the switch interval, at every socket call of the loop (the
    # convoy effect): 5 ms by default, up to ~80 ms a pass measured; 0.5 ms keeps the stream.
    switch_interval_s = sys.getswitchinterval()
    if not opts.lockstep:
        sys.setswitchinterval(min(switch_interval_s, GIL_SWITCH_INTERVAL_S))
    try:
        while not session.finished:
            if interrupts.count > stop_asked:
                stop_asked = interrupts.count
                out.line("interrupted: leaving offboard (Ctrl-C again to abort at once)")
                session.stop(mono(), interrupted=True)
            newest: Observation | None = None
            newest_t = 0.0
            arrived = 0.0
            newest_in_control = False
            for _ in range(MAX_BATCH):
                msg = conn.receive()
                if msg is None:
                    break
                obs = session.receive(msg, mono())
                if obs is not None:
                    clock.sample(obs.t_s, time.monotonic())
                    # Whether a sample is controlled is decided as it arrives (a HEARTBEAT later
                    # in the same pass must not change it), which is the rule replay applies.
                    in_control = session.controlling
                    t_obs = flight_t(obs)
                    if in_control:
                        rec.sample(t_obs)
                    if newest is not None and in_control:
                        rec.skipped += 1
                    newest, newest_t = obs, t_obs
                    arrived, newest_in_control = perf(), in_control
            now = mono()
            # --- the step timed before OFFBOARD (on a copy), once, on the first sample
            # (real time only), in a worker: a big controller takes a while to copy too
            if (
                newest is not None
                and warmup is None
                and session.hold_offboard
                and session.streaming
            ):
                warm_pool = concurrent.futures.ThreadPoolExecutor(1)
                warmup = warm_pool.submit(
                    _time_a_copy, controller, rebuild, newest, max_rate, period_s
                )
            if session.hold_offboard and warmup is not None:
                timed: Warmup | None = None
                if warmup.done():
                    try:
                        timed = warmup.result()
                    except Exception:  # could not be timed: fly as before the check existed
                        timed = Warmup(0, {}, {})
                if timed is not None and not timed.steps:
                    session.hold_offboard = False
                elif timed is not None:
                    _judge_warmup(timed, period_s, rec)
                    if rec.warmup_too_slow:
                        session.stop(now)
                        kernels = getattr(controller, "backend", None) == "numba"
                        raise ControllerTooSlowError(_too_slow_text(rec, period_s, kernels))
                    session.hold_offboard = False
            # --- the controller: the newest controlled sample goes to it when it is free
            controlled = newest is not None and newest_in_control and session.controlling
            if newest is not None and controlled:
                if waiting is not None:
                    rec.skipped += 1  # a newer one came while the controller was busy
                waiting = (newest, newest_t, arrived)
            elif newest is not None:
                session.answer(newest, now)
            if waiting is not None and not runner.busy and session.controlling:
                stepping, waiting = waiting, None
                runner.submit(controller, stepping[0], max_rate)
            step = runner.done()
            answered: tuple[Observation, float, float] | None = None
            if step is not None and stepping is not None:
                answered, stepping = stepping, None
                if session.controlling:
                    _record(
                        session, controller, answered[0], answered[1], step, rec, now, answered[2]
                    )
                    t0 = (
                        session.offboard_flight_t_s
                        if session.offboard_flight_t_s is not None
                        else answered[1]
                    )
                    if opts.duration_s is not None and _duration_passed(
                        answered[1] - t0, session, now, opts.duration_s
                    ):
                        session.stop(now)
                else:
                    answered = None
            # In lockstep the session acts only at samples (or when the vehicle is silent):
            # what it sends then reaches the vehicle at the same frame on every run. Before the
            # first sample the vehicle's clock has not started (it starts on our first packet):
            # the session answers its HEARTBEAT at once, else the vehicle waits for a stall.
            if (
                newest is not None
                or not opts.lockstep
                or session.phase == Phase.CONNECTING
                or not clock.started
                or clock.stalled(time.monotonic())
            ):
                output = session.poll(mono(), keepalive=clock.started or not opts.lockstep)
            else:
                output = SessionOutput([], [])
            for m in output.messages:
                conn.send(m)
            if answered is not None:
                rec.last_latency_ms = (perf() - answered[2]) * 1e3
                rec.latency_ms.add(rec.last_latency_ms)
            _print_events(out, output.events)
            if on_events is not None and output.events:
                replaced = on_events(output.events)
                if replaced is not None:
                    controller = replaced
            if answered is not None:
                obs_done = answered[0]
                if next_progress is None:
                    next_progress = obs_done.t_s
                if obs_done.t_s >= next_progress:
                    next_progress = obs_done.t_s + opts.progress_period_s
                    _progress(out, obs_done, opts, rec, answered[1] - t0)
            # In lockstep a sample's answer has just gone out and the vehicle's next frame
            # cannot be there yet: wait for it rather than ask the socket once more first.
            answered_in_lockstep = opts.lockstep and newest is not None and bool(output.messages)
            if (newest is None or answered_in_lockstep) and not session.finished:
                if runner.busy:
                    runner.wait(0.002)
                    conn.wait(0.0)
                else:
                    conn.wait(0.005)
    finally:
        sys.setswitchinterval(switch_interval_s)
        runner.close()
        if warm_pool is not None:
            warm_pool.shutdown(wait=False, cancel_futures=True)
    output = session.poll(mono())
    for m in output.messages:
        conn.send(m)
    _print_events(out, output.events)


def _duration_passed(flown_s: float, session: Session, now: float, duration_s: float) -> bool:
    """--duration on both clocks: the flight clock (vehicle time, jumps removed) says it has
    passed and the session's clock agrees within DURATION_WALL_SLACK_S, or the session's clock
    is DURATION_WALL_SLACK_S past it (a vehicle clock that stalls cannot hold the flight)."""
    since = session.offboard_at
    wall_s = now - since if since is not None else flown_s
    if flown_s >= duration_s - 1e-9 and wall_s >= duration_s - DURATION_WALL_SLACK_S:
        return True
    return wall_s >= duration_s + DURATION_WALL_SLACK_S


def _record(
    session: Session,
    controller: CommandSource,
    obs: Observation,
    flight_t_s: float,
    step: WireStep,
    rec: FlightRecord,
    now: float,
    received_s: float,
) -> None:
    """A finished step: its command leaves with the session's next poll; the record counts it.
    received_s: when its sample arrived (perf counter s)."""
    if step.error is not None:
        session.note(ControllerFailed(type(step.error).__name__, str(step.error)))
    session.command(step.command, now)
    dist = getattr(controller, "disturbance_estimate", None)
    d_down = float(np.asarray(dist)[2]) if dist is not None else 0.0
    e = obs.euler_rad
    tilt = float(np.cos(e[0]) * np.cos(e[1])) if e is not None else float("nan")
    rec.stats.add(
        flight_t_s,
        obs.pos_ned_m,
        step.command.thrust,
        step.step_ms,
        step.nonfinite,
        tail=(d_down, tilt),
    )
    rec.trace.add(obs.t_s, obs.pos_ned_m, step.command.thrust)
    rec.last_thrust, rec.last_step_ms = step.command.thrust, step.step_ms
    latency_s = float(getattr(controller, "latency_s", 0.0))
    rec.latency_trace.add_row((obs.t_s, received_s, _vehicle_now_t_s(session, obs.t_s), latency_s))
    rec.last_command_latency_s = latency_s
    rec.controller = controller


def _latency_figures(rec: FlightRecord) -> dict[str, Any]:
    """summary.latency_figures over the decimated per-step rows; the last step's latency."""
    t, rx, now, lat = rec.latency_trace.rows.T
    figures = latency_figures(t, rx, now, lat)
    if rec.last_command_latency_s is not None:
        figures["command_latency_s"] = round(rec.last_command_latency_s, 3)
    return figures


def _vehicle_now_t_s(session: Session, sample_t_s: float) -> float:
    """The newest vehicle time (s) the link has shown: the sample's or the latest ATTITUDE's."""
    att = session.telemetry.attitude
    t_att = float(att.time_boot_ms) / 1000.0 if att is not None else sample_t_s
    return max(sample_t_s, t_att)


def _progress(
    out: Output, obs: Observation, opts: FlyOptions, rec: FlightRecord, flown_s: float
) -> None:
    d = float(np.linalg.norm(obs.pos_ned_m - np.asarray(opts.target_ned_m)))
    out.progress(
        f"  t {flown_s:6.1f} s  distance {d:7.2f} m  thrust {rec.last_thrust:.3f}  "
        f"step {rec.last_step_ms:5.1f} ms  loop {rec.last_latency_ms:5.1f} ms"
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
