"""``offboard demo``: fly the paper's scenario against the bundled stub vehicle, no set-up needed.

Starts ``python -m sitl_stub`` on a free loopback UDP port (lockstep by default), flies from the
origin to (20, 0, -5) NED with the paper's parameters through the same code as ``offboard
fly``, stops the vehicle and prints the summary and where the logs are. ``--plot`` writes a PNG
when matplotlib is installed.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from offboard.fly import (
    FlightResult,
    FlyOptions,
)

EXIT_STUB = 1
LOCKSTEP_PATIENCE_S = 5.0  # wall s the stub (and our session clock) wait before running alone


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


def plot_flight(result: FlightResult, opts: FlyOptions, path: Path) -> str | None:
    """Write a PNG of the flight; returns None, or why it was not written."""
    from offboard import plotting

    plt = plotting.pyplot()
    if plt is None:
        return f"{plotting.MISSING}: no plot written"
    rec = result.record
    if rec is None or not rec.t_s:
        return "nothing was flown: no plot written"
    t = np.asarray(rec.t_s) - rec.t_s[0]
    pos = np.asarray(rec.pos_ned_m)
    target = np.asarray(opts.target_ned_m)
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].plot(pos[:, 0], -pos[:, 2], label="reported position")
    ax[0].plot(target[0], -target[2], "r*", ms=14, label="target")
    ax[0].set(xlabel="north [m]", ylabel="altitude -d [m]", title="trajectory")
    ax[0].legend()
    ax[1].plot(t, np.linalg.norm(pos - target, axis=1))
    ax[1].axhline(0.5, color="r", ls=":", label="0.5 m")
    ax[1].set(
        xlabel="vehicle time since control start [s]",
        ylabel="distance [m]",
        title="distance to target",
        yscale="log",
    )
    ax[1].legend()
    ax[2].plot(t, rec.thrust)
    ax[2].set(
        xlabel="vehicle time since control start [s]",
        ylabel="thrust 0..1",
        title="commanded thrust",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return None
