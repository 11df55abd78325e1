"""Flights of ``offboard fly`` against the stub in subprocesses, for the link tests: a fly
whose output lines are read in the background, and the stub beside it."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import TracebackType

ENV = {**os.environ, "MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}


class Fly:
    """``offboard fly --target 20,0,-5 --connect udpin:127.0.0.1:PORT --log LOG`` plus ``args``;
    stdout and stderr lines collected in ``lines`` as they come. A context manager: leaving it
    kills what still runs."""

    def __init__(self, port: int, log: Path, *args: str) -> None:
        url = f"udpin:127.0.0.1:{port}"
        cmd = [sys.executable, "-m", "offboard", "fly", "--target", "20,0,-5", "--connect", url,
               "--log", str(log), "--connect-timeout", "30", *args]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
            text=True, env=ENV,
        )  # fmt: skip
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        for stream in (self.proc.stdout, self.proc.stderr):
            threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:  # type: ignore[no-untyped-def]
        for line in stream:
            self.lines.append(line)
            self._q.put(line)

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def wait_line(self, word: str, timeout_s: float) -> None:
        """Until a line containing ``word``; AssertionError with the output if none comes."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                if word in self._q.get(timeout=0.1):
                    return
            except queue.Empty:
                continue
        raise AssertionError(f"no '{word}' within {timeout_s:g} s: {self.text[-2000:]}")

    def __enter__(self) -> Fly:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


def stub(*args: str) -> subprocess.Popen[bytes]:
    """``sitl-stub`` with ``args``, its output discarded."""
    return subprocess.Popen(
        [sys.executable, "-m", "sitl_stub", *args], stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=ENV,
    )  # fmt: skip


def stop(proc: subprocess.Popen[bytes] | None) -> None:
    """Terminate a stub (if started) and reap it."""
    if proc is not None:
        proc.terminate()
        proc.wait(20)
