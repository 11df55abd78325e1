"""The ``sitl-stub`` command (also ``python -m sitl_stub``): a PX4-like (or, with
``--autopilot ardupilot``, ArduCopter-like) stub vehicle over UDP."""

from __future__ import annotations

import argparse
import copy
import sys
from collections.abc import Sequence
from pathlib import Path

from offboard.cli.args import (
    OneLineParser,
    integer,
    non_negative_float,
    parse_vec3,
    positive_float,
    probability,
)
from offboard.config import Config, ConfigError, load_config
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


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog=PROG,
        description="A PX4-like stub quadcopter (the paper's dynamics) "
        "speaking MAVLink 2 over UDP, for testing offboard controllers without PX4.",
    )
    positive, prob, nonneg = positive_float, probability, non_negative_float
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
    p.add_argument(
        "--home",
        type=_home,
        default=(47.397742, 8.545594, 488.0),
        metavar="LAT,LON,ALT",
        help="home (deg, deg, m AMSL) of HOME_POSITION / GLOBAL_POSITION_INT "
        "(default PX4 SITL's 47.397742,8.545594,488)",
    )
    p.add_argument(
        "--prearm-s",
        type=non_negative_float,
        default=0.0,
        metavar="S",
        help="pre-arm checks pass this long after boot (SYS_STATUS health bit; 0)",
    )
    p.add_argument(
        "--rate-hz",
        type=positive,
        default=100.0,
        metavar="HZ",
        help="LOCAL_POSITION_NED and ATTITUDE rate, and the lockstep frame (100)",
    )
    p.add_argument(
        "--physics-hz",
        type=positive,
        default=1000.0,
        metavar="HZ",
        help="RK4 integration rate (1000)",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE.toml",
        help="offboard config: [vehicle] = the TRUE parameters, [noise] = default noise",
    )
    p.add_argument(
        "--seed", type=integer, default=0, metavar="INT", help="seed of all randomness (0)"
    )
    p.add_argument("--no-noise", action="store_true", help="no process and no measurement noise")
    p.add_argument("--no-process-noise", action="store_true", help="no process noise")
    p.add_argument("--no-measurement-noise", action="store_true", help="no measurement noise")
    p.add_argument(
        "--wind",
        type=parse_vec3,
        default=(0.0, 0.0, 0.0),
        metavar="N,E,D",
        help="steady wind, m/s NED",
    )
    p.add_argument(
        "--gust",
        type=nonneg,
        default=0.0,
        metavar="M_S",
        help="gust standard deviation, m/s (Gauss-Markov, 2 s)",
    )
    p.add_argument("--drop", type=prob, default=0.0, metavar="P", help="packet loss probability")
    p.add_argument(
        "--latency-ms",
        type=nonneg,
        default=0.0,
        metavar="MS",
        help="one-way link latency each way, ms (simulated time)",
    )
    p.add_argument(
        "--duplicate", type=prob, default=0.0, metavar="P", help="packet duplication probability"
    )
    p.add_argument(
        "--offboard-loss-timeout",
        type=positive,
        default=1.0,
        metavar="S",
        help="no valid setpoint this long in OFFBOARD -> failsafe (1.0, COM_OF_LOSS_T)",
    )
    p.add_argument(
        "--failsafe-hold-s",
        type=nonneg,
        default=3.0,
        metavar="S",
        help="failsafe: hold this long, then land and disarm (3.0)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="simulated time advances one telemetry period per answering setpoint",
    )
    p.add_argument(
        "--lockstep-timeout-s",
        type=positive,
        default=0.5,
        metavar="S",
        help="lockstep: wall time to wait for an answer before free-running (0.5)",
    )
    p.add_argument("--duration", type=positive, metavar="S", help="end after S simulated seconds")
    p.add_argument(
        "--log", type=Path, metavar="DIR", help="write DIR/vehicle.tlog and DIR/truth.csv"
    )
    p.add_argument("--json", type=Path, metavar="PATH", help="write counters as JSON on exit")
    p.add_argument(
        "--replay",
        type=Path,
        metavar="FILE.tlog",
        help="play this tlog's vehicle telemetry at the recorded timing instead of "
        "flying (commands are ACKed, setpoints only counted)",
    )
    p.add_argument(
        "--speed", type=positive, metavar="X", help="--replay: play X times faster (default 1)"
    )
    p.add_argument(
        "--system",
        type=integer,
        metavar="ID",
        help="--replay: the system to play (default: the first autopilot that "
        "sends LOCAL_POSITION_NED)",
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
    if args.rate_hz > args.physics_hz:
        raise ValueError(f"--rate-hz {args.rate_hz:g} exceeds --physics-hz {args.physics_hz:g}")
    key = None
    if args.signing_key is not None:
        try:
            key = args.signing_key.read_bytes()
        except OSError as exc:
            raise ValueError(
                f"cannot read signing key {args.signing_key}: {exc.strerror}"
            ) from None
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
    )
    _check_params(vopts, args.param)
    connects = args.connect or [DEFAULT_CONNECT]
    sopts = ServerOptions(
        connect=connects[0],
        gcs=tuple(connects[1:]) + tuple(args.gcs),
        lockstep=args.lockstep,
        lockstep_timeout_s=args.lockstep_timeout_s,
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
    args = build_parser().parse_args(argv)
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
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        return 2
    try:
        server = Server(vopts, sopts)
    except (ConnectError, OSError) as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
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
