"""The ``sitl-stub`` command (also ``python -m sitl_stub``): a PX4-like (or, with
``--autopilot ardupilot``, ArduCopter-like) stub vehicle over UDP."""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from offboard import resources
from offboard.cli.args import (
    OneLineParser,
    integer,
    non_negative_float,
    parse_vec3,
    positive_float,
    probability,
)
from offboard.config import Config, ConfigError, load_config
from offboard.entry import guarded, memory_gb, one_line
from offboard.flight import collector
from sitl_stub import ardupilot, autopilot
from sitl_stub.ardupilot import CopterParams
from sitl_stub.autopilot import AutopilotParams
from sitl_stub.mavlink import key_from_passphrase
from sitl_stub.params import Parameters
from sitl_stub.server import ConnectError, Server, ServerOptions, parse_connect, print_line
from sitl_stub.vehicle import AUTOPILOTS, VehicleOptions

DEFAULT_CONNECT = "udpout:127.0.0.1:14540"

PROG = "sitl-stub"


def _connect(text: str) -> str:
    try:
        parse_connect(text)
    except ConnectError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip().upper(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad value in {text!r}") from None


def _home(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected LAT,LON,ALT (deg, deg, m), got {text!r}"
        ) from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -1000 <= alt <= 10000):
        raise argparse.ArgumentTypeError(f"home {text!r} is out of range")
    return lat, lon, alt


def _knobs() -> tuple[tuple[str, Callable[[str], Any], Any, str, str], ...]:
    """The stub's numeric knobs: (flag, argparse type, default, metavar, help)."""
    positive, prob, nonneg = positive_float, probability, non_negative_float
    return (
        (
            "--home",
            _home,
            (47.397742, 8.545594, 488.0),
            "LAT,LON,ALT",
            "home (deg, deg, m AMSL) of HOME_POSITION / GLOBAL_POSITION_INT "
            "(default PX4 SITL's 47.397742,8.545594,488)",
        ),
        (
            "--prearm-s",
            non_negative_float,
            0.0,
            "S",
            "pre-arm checks pass this long after boot (SYS_STATUS health bit; 0)",
        ),
        (
            "--rate-hz",
            positive,
            100.0,
            "HZ",
            "LOCAL_POSITION_NED and ATTITUDE rate, and the lockstep frame (100)",
        ),
        ("--physics-hz", positive, 1000.0, "HZ", "RK4 integration rate (1000)"),
        ("--seed", integer, 0, "INT", "seed of all randomness (0)"),
        ("--wind", parse_vec3, (0.0, 0.0, 0.0), "N,E,D", "steady wind, m/s NED"),
        ("--gust", nonneg, 0.0, "M_S", "gust standard deviation, m/s (Gauss-Markov, 2 s)"),
        ("--drop", prob, 0.0, "P", "packet loss probability"),
        ("--latency-ms", nonneg, 0.0, "MS", "one-way link latency each way, ms (simulated time)"),
        ("--duplicate", prob, 0.0, "P", "packet duplication probability"),
        (
            "--offboard-loss-timeout",
            positive,
            1.0,
            "S",
            "no valid setpoint this long in OFFBOARD -> failsafe (1.0, COM_OF_LOSS_T)",
        ),
        (
            "--failsafe-hold-s",
            nonneg,
            3.0,
            "S",
            "failsafe: hold this long, then land and disarm (3.0)",
        ),
        (
            "--lockstep-timeout-s",
            positive,
            0.5,
            "S",
            "lockstep: wall time to wait for an answer before free-running (0.5)",
        ),
        (
            "--lockstep-start-timeout-s",
            positive,
            3.0,
            "S",
            "lockstep: wall time to wait for a first packet before running alone (3.0)",
        ),
        (
            "--lockstep-pause-s",
            nonneg,
            30.0,
            "S",
            "lockstep: once a controller has answered, S simulated seconds without an answer "
            "pause the clock until a peer sends again (the controller is gone; 0: never; 30)",
        ),
    )


def _options() -> tuple[tuple[str, Callable[[str], Any], str, str], ...]:
    """The stub's optional values without a default: (flag, argparse type, metavar, help)."""
    positive = positive_float
    return (
        (
            "--config",
            Path,
            "FILE.toml",
            "offboard config: [vehicle] = the TRUE parameters, [noise] = default noise",
        ),
        ("--duration", positive, "S", "end after S simulated seconds"),
        ("--log", Path, "DIR", "write DIR/vehicle.tlog and DIR/truth.csv"),
        ("--json", Path, "PATH", "write counters as JSON on exit"),
        (
            "--replay",
            Path,
            "FILE.tlog",
            "play this tlog's vehicle telemetry at the recorded timing instead of "
            "flying (commands are ACKed, setpoints only counted)",
        ),
        ("--speed", positive, "X", "--replay: play X times faster (default 1)"),
        (
            "--system",
            integer,
            "ID",
            "--replay: the system to play (default: the first autopilot that "
            "sends LOCAL_POSITION_NED)",
        ),
    )


def _switches() -> tuple[tuple[str, str], ...]:
    """The stub's on/off flags: (flag, help)."""
    return (
        ("--no-noise", "no process and no measurement noise"),
        ("--no-process-noise", "no process noise"),
        ("--no-measurement-noise", "no measurement noise"),
        ("--lockstep", "simulated time advances one telemetry period per answering setpoint"),
        (
            "--no-kernel",
            "run the readable reference physics step instead of the compiled one (the same "
            "numbers, slower; also SITL_STUB_KERNEL=0)",
        ),
    )


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog=PROG,
        description="A PX4-like stub quadcopter (the paper's dynamics) "
        "speaking MAVLink 2 over UDP, for testing offboard controllers without PX4.",
    )
    p.add_argument(
        "--connect",
        type=_connect,
        action="append",
        metavar="URL",
        help="udpout:HOST:PORT (send there, default udpout:127.0.0.1:14540) or "
        "udpin:HOST:PORT (listen, answer whoever talks; port 0 = any free port); the "
        "URL grammar of offboard fly, UDP forms; repeat for more outputs",
    )
    p.add_argument(
        "--gcs",
        type=_connect,
        action="append",
        default=[],
        metavar="URL",
        help="one more output with the same telemetry, e.g. a ground station on "
        "udpout:127.0.0.1:14550 (repeatable; commands are taken from any peer)",
    )
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOTS,
        default="px4",
        help="personality on the wire: px4 (default) or ardupilot (ArduCopter modes, "
        "GUID_OPTIONS thrust semantics, GUID_TIMEOUT)",
    )
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a parameter of the personality at start, as PARAM_SET would "
        "(e.g. GUID_OPTIONS=8); repeatable",
    )
    for flag, kind, default, metavar, text in _knobs():
        p.add_argument(flag, type=kind, default=default, metavar=metavar, help=text)
    for flag, kind, metavar, text in _options():
        p.add_argument(flag, type=kind, metavar=metavar, help=text)
    for flag, text in _switches():
        p.add_argument(flag, action="store_true", help=text)
    p.add_argument(
        resources.FLAG_MAX_MEMORY_GB,
        type=memory_gb,
        metavar="GB",
        help="refuse a --replay log or --config whose estimated memory exceeds GB "
        f"(default: half this machine's RAM, or ${resources.ENV_MAX_MEMORY_GB})",
    )
    sign = p.add_mutually_exclusive_group()
    sign.add_argument(
        "--signing-key", type=Path, metavar="FILE", help="MAVLink 2 signing key file (32 raw bytes)"
    )
    sign.add_argument(
        "--signing-passphrase", metavar="TEXT", help="MAVLink 2 signing, key = SHA-256 of TEXT"
    )
    return p


def options_from_args(args: argparse.Namespace) -> tuple[VehicleOptions, ServerOptions]:
    cfg = Config()
    if args.config is not None:
        cfg = load_config(args.config)
    if args.seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.rate_hz > args.physics_hz:
        raise ValueError(f"--rate-hz {args.rate_hz:g} exceeds --physics-hz {args.physics_hz:g}")
    key = None
    if args.signing_key is not None:
        try:  # a regular file (a FIFO would block), read no further than 33 bytes
            key = resources.read_input_bytes(args.signing_key, "signing key file", 1024)
        except resources.InputFileError as exc:
            raise ValueError(f"cannot read signing key {exc}") from None
        if len(key) != 32:
            raise ValueError(f"signing key {args.signing_key} must be 32 bytes, got {len(key)}")
    elif args.signing_passphrase is not None:
        key = key_from_passphrase(args.signing_passphrase)
    vopts = VehicleOptions(
        config=cfg,
        rate_hz=args.rate_hz,
        physics_hz=args.physics_hz,
        wind_ned_m_s=args.wind,
        gust_m_s=args.gust,
        process_noise=not (args.no_noise or args.no_process_noise),
        measurement_noise=not (args.no_noise or args.no_measurement_noise),
        autopilot=AutopilotParams(
            offboard_loss_timeout_s=args.offboard_loss_timeout,
            failsafe_hold_s=args.failsafe_hold_s,
            prearm_s=args.prearm_s,
        ),
        personality=args.autopilot,
        copter=CopterParams(prearm_s=args.prearm_s),
        home_lat_deg=args.home[0],
        home_lon_deg=args.home[1],
        home_alt_m=args.home[2],
        kernel=not args.no_kernel,
    )
    _check_params(vopts, args.param)
    connects = args.connect or [DEFAULT_CONNECT]
    sopts = ServerOptions(
        connect=connects[0],
        gcs=tuple(connects[1:]) + tuple(args.gcs),
        lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout_s,
        lockstep_start_timeout_s=args.lockstep_start_timeout_s,
        lockstep_pause_s=args.lockstep_pause_s or None,
        duration_s=args.duration,
        log_dir=args.log,
        json_path=args.json,
        signing_key=key,
        seed=args.seed,
        drop=args.drop,
        latency_ms=args.latency_ms,
        duplicate=args.duplicate,
    )
    return vopts, sopts


def _check_params(vopts: VehicleOptions, sets: list[tuple[str, float]]) -> None:
    """--param NAME=VALUE: checked against the personality's table (ValueError naming a bad
    one) on a copy of its settings; the vehicle applies them at start (initial_params)."""
    is_copter = vopts.personality == "ardupilot"
    specs = ardupilot.PARAM_SPECS if is_copter else autopilot.PARAM_SPECS
    table = Parameters(specs, copy.copy(vopts.copter if is_copter else vopts.autopilot))
    for name, value in sets:
        _msg, reason = table.set(name, value)
        if reason == "unknown_param":
            names = ", ".join(s.name for s in specs)
            raise ValueError(f"--param {name}: no such {vopts.personality} parameter ({names})")
        if reason is not None:
            raise ValueError(f"--param {name}={value:g}: refused ({reason.replace('_', ' ')})")
    vopts.initial_params = tuple(sets)


def main(argv: Sequence[str] | None = None) -> int:
    """The entry point: exit 0 done, 1 socket or run-time problem, 2 bad input, 70 a bug
    (one line, ``offboard.entry.internal_error``), 130 interrupted; argv None: this process's
    command line, and the process exits next (its objects frozen: offboard.flight.collector)."""
    code = guarded(PROG, _main, argv)
    if argv is None:
        collector.before_exit()
    return code


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.max_memory_gb is not None:
        resources.set_memory_limit_gb(args.max_memory_gb)
    if args.replay is not None:
        from sitl_stub.replay import run_replay

        connect = (args.connect or [DEFAULT_CONNECT])[0]
        return run_replay(
            args.replay, connect, args.speed or 1.0, args.system, args.json, print_line
        )
    if args.speed is not None or args.system is not None:
        sys.stderr.write(f"{PROG}: error: --speed and --system need --replay FILE.tlog\n")
        return 2
    try:
        vopts, sopts = options_from_args(args)
    except (ConfigError, ValueError) as exc:
        sys.stderr.write(f"{PROG}: error: {one_line(exc)}\n")
        return 2
    try:
        server = Server(vopts, sopts)
    except (ConnectError, OSError) as exc:
        sys.stderr.write(f"{PROG}: error: {one_line(exc)}\n")
        return 1
    print_line(server.describe())
    try:
        return server.run()
    except KeyboardInterrupt:  # a second Ctrl-C during shutdown
        server.finish()
        return 130
    except Exception as exc:  # a bug, not an input: one line, records already flushed
        sys.stderr.write(f"{PROG}: internal error: {type(exc).__name__}: {exc}\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
