"""``offboard demo``: fly the paper's scenario against the bundled stub vehicle, no set-up needed.

Starts ``python -m sitl_stub`` on a free loopback UDP port (lockstep by default), flies from the
origin to (20, 0, -5) NED with the paper's parameters through the same code as ``offboard
fly``, stops the vehicle and prints the summary and where the logs are. ``--plot`` draws the
run folder (``offboard.plots``) when matplotlib is installed.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
from pathlib import Path

EXIT_STUB = 1
LOCKSTEP_PATIENCE_S = 5.0  # wall s the stub (and our session clock) wait before running alone
# wall s the lockstep stub waits for our first packet: it starts before the controller is built
# (a first build compiles the kernel: many seconds), and its clock must not start without us
LOCKSTEP_START_PATIENCE_S = 60.0


def free_udp_port() -> int:
    """A loopback UDP port nobody uses right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stub_command(
    port: int, seed: int, log_dir: Path, lockstep: bool, extra: list[str] | None = None
) -> list[str]:
    """The command line of the stub vehicle sending to 127.0.0.1:port."""
    cmd = [
        sys.executable,
        "-m",
        "sitl_stub",
        "--connect",
        f"udpout:127.0.0.1:{port}",
        "--seed",
        str(seed),
        "--log",
        str(log_dir),
        "--json",
        str(log_dir / "vehicle.json"),
    ]
    if lockstep:
        # a loaded machine may pause either program for a while: the stub then waits for our
        # answer instead of free-running, so the same seed flies the same flight
        cmd += ["--lockstep", "--lockstep-timeout-s", str(LOCKSTEP_PATIENCE_S)]
        cmd += ["--lockstep-start-timeout-s", str(LOCKSTEP_START_PATIENCE_S)]
    return cmd + list(extra or [])


def start_stub(cmd: list[str], log_path: Path) -> subprocess.Popen:
    """Start the stub in its own session (so a Ctrl-C reaches only us: we land it first)."""
    with open(log_path, "wb") as fh:
        return subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )


def stop_stub(proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
    """SIGINT (records flushed), then SIGKILL if it does not end; returns its exit code."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
    return proc.returncode


def tail(path: Path, lines: int = 5) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])
