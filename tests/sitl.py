"""Real autopilot SITLs for tests and benchmarks: PX4 SIH and ArduCopter SITL from ../shared/sitl.

Each ``Px4Sih`` / ``ArduCopterSitl`` starts its autopilot in its own process group, in a work
folder of its own, on free loopback ports, waits (bounded) until it is ready and is stopped by
PID (``os.killpg`` of its group) at ``stop()``. The SITL folder is ``$OFFBOARD_SITL_DIR`` or
``../shared/sitl`` relative to the repository root; ``sitl_dir()`` is None when it is absent,
and ``skip_reason()`` gives the one-line reason a test is skipped with.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SITL_ENV = "OFFBOARD_SITL_DIR"
PX4_READY_TEXT = "Ready for takeoff"
PX4_READY_TIMEOUT_S = 60.0
ARDUCOPTER_READY_TIMEOUT_S = 20.0


def sitl_dir() -> Path | None:
    """The folder with px4-sih/ and arducopter/, or None."""
    env = os.environ.get(SITL_ENV)
    root = Path(env) if env else REPO.parent / "shared" / "sitl"
    return root if root.is_dir() else None


def px4_run_sh() -> Path | None:
    root = sitl_dir()
    p = None if root is None else root / "px4-sih" / "run.sh"
    return p if p is not None and p.is_file() else None


def arducopter_run_sh() -> Path | None:
    root = sitl_dir()
    p = None if root is None else root / "arducopter" / "run.sh"
    return p if p is not None and p.is_file() else None


def skip_reason(kind: str) -> str | None:
    """Why a SITL test of ``kind`` ("px4" or "arducopter") cannot run here, or None."""
    run = px4_run_sh() if kind == "px4" else arducopter_run_sh()
    if run is None:
        where = os.environ.get(SITL_ENV) or str(REPO.parent / "shared" / "sitl")
        return f"no {kind} SITL in {where} (set {SITL_ENV} to its folder)"
    return None


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port (UDP by default) nobody uses right now."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _px4_instance_free(n: int) -> bool:
    """No PX4 server answers on instance n's socket (a stale socket file is not a server)."""
    sock_path = f"/tmp/px4-sock-{n}"
    if not Path(sock_path).exists():
        return True
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        try:
            s.connect(sock_path)
        except OSError:
            return True
    return False


class _Sitl:
    """A SITL process in its own process group, its output in WORKDIR/sitl.log."""

    name = "sitl"

    def __init__(self, workdir: Path) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.workdir / "sitl.log"
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""

    def _spawn(self, cmd: list[str], env: dict[str, str]) -> None:
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                cmd,
                cwd=self.workdir,
                env={**os.environ, **env},
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: killpg reaches only it
            )

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = 8) -> str:
        return " | ".join(self.log_text().strip().splitlines()[-n:])

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT then SIGKILL to its process group, by PID; returns its exit code."""
        proc = self.proc
        if proc is None:
            return None
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 5.0)):
            if proc.poll() is not None:
                break
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(wait_s)
        return proc.poll()

    def __enter__(self) -> _Sitl:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Px4Sih(_Sitl):
    """PX4 SITL with SIH (airframe sihsim_quadx): ``url`` is ours to listen on (udpin)."""

    name = "px4"

    def __init__(self, workdir: Path, speed_factor: float | None = None) -> None:
        super().__init__(workdir)
        run = px4_run_sh()
        if run is None:
            raise RuntimeError(skip_reason("px4"))
        self.instance = next(n for n in range(1, 64) if _px4_instance_free(n))
        self.system_id = self.instance + 1
        self.port = free_port()  # PX4 sends here: we listen
        self.px4_port = free_port()  # PX4 listens here
        self.url = f"udpin:127.0.0.1:{self.port}"
        env = {
            "PX4_INSTANCE": str(self.instance),
            "PX4_OFFBOARD_PORT_REMOTE": str(self.port),
            "PX4_OFFBOARD_PORT_LOCAL": str(self.px4_port),
        }
        if speed_factor is not None:
            env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
        self._spawn([str(run), str(self.workdir / "px4")], env)

    def wait_ready(self, timeout_s: float = PX4_READY_TIMEOUT_S) -> None:
        """Until its output says it is ready for takeoff; RuntimeError with its tail else."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if PX4_READY_TEXT in self.log_text():
                return
            if not self.alive():
                raise RuntimeError(f"PX4 SIH exited at start: {self.tail()}")
            time.sleep(0.25)
        raise RuntimeError(f"PX4 SIH not ready after {timeout_s:g} s: {self.tail()}")


class ArduCopterSitl(_Sitl):
    """ArduCopter SITL sending UDP to ``port`` (``url`` udpin) or, with tcp=True, listening on
    TCP (``url`` tcp:127.0.0.1:PORT). ``params`` are written into an extra defaults file
    (e.g. GUID_OPTIONS = 8), read after the shared copter.parm."""

    name = "arducopter"

    def __init__(
        self,
        workdir: Path,
        params: dict[str, float] | None = None,
        tcp: bool = False,
        speedup: float | None = None,
    ) -> None:
        super().__init__(workdir)
        run = arducopter_run_sh()
        if run is None:
            raise RuntimeError(skip_reason("arducopter"))
        base = run.parent / "copter.parm"
        extra = self.workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v:g}\n" for k, v in (params or {}).items()))
        # -I N shifts all its ports by 10 N: pick N so that its TCP ports are free.
        self.instance = 1 + (os.getpid() + int(time.time() * 10)) % 200
        args = ["--defaults", f"{base},{extra}", f"-I{self.instance}"]
        if tcp:
            self.port = 5760 + 10 * self.instance
            self.url = f"tcp:127.0.0.1:{self.port}"
        else:
            self.port = free_port()
            self.url = f"udpin:127.0.0.1:{self.port}"
            args += ["--serial0", f"udpclient:127.0.0.1:{self.port}"]
        if speedup is not None:
            args += ["--speedup", f"{speedup:g}"]
        self._spawn([str(run), str(self.workdir / "apm"), *args], {})

    def wait_ready(self, timeout_s: float = ARDUCOPTER_READY_TIMEOUT_S) -> None:
        """Until the process runs (it has no ready line: the flight waits for its pre-arm
        checks itself)."""
        end = time.monotonic() + min(timeout_s, 2.0)
        while time.monotonic() < end:
            if not self.alive():
                raise RuntimeError(f"ArduCopter SITL exited at start: {self.tail()}")
            time.sleep(0.2)


def fly_args(url: str, profile: str, target: str, log: Path, duration_s: float) -> list[str]:
    """The ``offboard fly`` arguments of the SITL tests: the pid controller to ``target``."""
    return ["fly", "--connect", url, "--profile", profile, "--controller", "pid",
            "--target", target, "--duration", f"{duration_s:g}", "--connect-timeout", "30",
            "--log", str(log)]  # fmt: skip


def fly_process(url: str, profile: str, log: Path, target: str) -> subprocess.Popen[str]:
    """``offboard fly`` with the pid controller in its own process group, output piped."""
    cmd = [sys.executable, "-m", "offboard", *fly_args(url, profile, target, log, 60)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        start_new_session=True,
    )  # fmt: skip


def wait_for_line(proc: subprocess.Popen[str], text: str, timeout_s: float) -> list[str]:
    """The process's output lines up to the first containing ``text``; AssertionError if it
    does not come within timeout_s."""
    assert proc.stdout is not None
    lines: list[str] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"no '{text}' within {timeout_s:g} s: {''.join(lines)[-2000:]}")


def assert_replay_reproduces(tlog: Path, out_dir: Path, min_commands: int) -> None:
    """``offboard replay`` of our own SITL flight: exit 0, every one of at least min_commands
    recomputed commands equal to the recorded one."""
    import json

    from offboard.cli import main

    out = out_dir / "replay.json"
    code = main(["replay", str(tlog), "--out", str(out_dir), "--json", str(out), "--quiet"])
    r = json.loads(out.read_text())
    assert code == 0
    assert r["commands_compared"] > min_commands
    assert r["commands_matched"] == r["commands_compared"]
