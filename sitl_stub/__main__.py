"""The ``sitl-stub`` command (also ``python -m sitl_stub``): a PX4-like stub vehicle over UDP."""

from __future__ import annotations

import argparse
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
from sitl_stub.autopilot import AutopilotParams
from sitl_stub.mavlink import key_from_passphrase
from sitl_stub.server import ConnectError, Server, ServerOptions, parse_connect, print_line
from sitl_stub.vehicle import VehicleOptions

PROG = "sitl-stub"


def _connect(text: str) -> str:
    try:
        parse_connect(text)
    except ConnectError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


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
        default="udpout:127.0.0.1:14540",
        metavar="URL",
        help="udpout:HOST:PORT (send there, default udpout:127.0.0.1:14540) or "
        "udpin:HOST:PORT (listen, answer whoever talks; port 0 = any free port)",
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
        ),
    )
    sopts = ServerOptions(
        connect=args.connect,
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


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.replay is not None:
        from sitl_stub.replay import run_replay

        return run_replay(
            args.replay, args.connect, args.speed or 1.0, args.system, args.json, print_line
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
