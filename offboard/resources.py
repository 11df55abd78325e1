"""Bounded resources: memory estimated before it is allocated, input files that are files.

One memory limit for every command (``memory_limit_bytes``): ``--max-memory-gb`` (which sets
``OFFBOARD_MAX_MEMORY_GB`` for this process and its workers), else that variable, else half
the machine's RAM (``/proc/meminfo`` MemTotal, else ``os.sysconf``). The estimates are linear
models fitted with tracemalloc (peak Python/numpy allocations, bytes) and rounded up:

- ``controller_bytes(cfg)``: the filter's particles (M, 12) and their scratch, plus the
  planner's rollouts (N_P + 1, 12, M) with their inputs, noise and ancestry (paper, improved;
  the PID plans nothing). Measured 360 (paper), 263 (improved) bytes per particle-step and 628
  bytes per filter particle; the model says 360, 264 and 640.
- ``simulate_bytes(cfg, duration_s)``: the controller plus the time series a headless flight
  records (36 float64 per truth step of dt_s, the step time of each controller run and the
  summary's copies: 386 bytes a step measured, 416 assumed) and 0.5 MB that any flight takes.
- ``tlog_bytes(size, decode)``: scanning a tlog of ``size`` bytes (the bytes themselves, the
  record walk and the index: 5.1 bytes per file byte measured on flights, 9.7 on a log of
  nothing but the smallest LOCAL_POSITION_NED records; 16 assumed), or decoding every message
  of it into pymavlink objects (``offboard identify``; 64 assumed).
- ``replay_rows_bytes(samples)``: what a replay keeps per position sample (the sample, its
  observation, the estimate, the command and the CSV row: 3.2 kB measured, 4 kB assumed),
  checked once the scan has counted the samples, before any is decoded.

``check_memory`` refuses above the limit with a ``ResourceLimitError`` (a ``ConfigError``, so
every command reports it as one line and exit 2) that names the figure and the flag lifting it.
``Config`` calls it for the controller on construction, so every command that builds a
controller (simulate, replay, fly, demo, compare, tune, bench, identify) is covered there.

``read_input_bytes`` reads a file input (tlog, TOML, run.json) only when it is a regular file
(a FIFO, a device such as /dev/zero, a directory or a socket is refused without blocking) and
no larger than a bound; ``InputFileError`` carries the one-line reason.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path
from typing import TYPE_CHECKING

from offboard.config import ConfigError

if TYPE_CHECKING:
    from offboard.config import Config

GB = 1e9
ENV_MAX_MEMORY_GB = "OFFBOARD_MAX_MEMORY_GB"
FLAG_MAX_MEMORY_GB = "--max-memory-gb"
DEFAULT_RAM_FRACTION = 0.5
MAX_MEMORY_GB_CEILING = 1e6
"""The largest limit accepted (1 PB): estimates stay far inside int64 below it."""

FILTER_FLOATS_PER_PARTICLE = 80
PLANNER_FLOATS_PER_PARTICLE_STEP = {"paper": 45, "improved": 33, "pid": 0}
IMPROVED_COMPILED_FLOATS_PER_PARTICLE_STEP = (9, 20)
"""The improved planner on the compiled backend, without and with improved.process_noise: it
costs its rollouts without storing their states (12 floats per particle step, allocated only
when a plan's states are read: ``offboard.control.plan.LazyStates``); measured 7.3-7.9 and
16.7-19.7 with tracemalloc (M = 200-4000, N_P = 10-40)."""
SIMULATE_BYTES_PER_STEP = 8 * 48  # the 36 series of SimResult and the summary's copies
SIMULATE_BYTES_PER_CONTROL_STEP = 32  # one Python float in a list
SIMULATE_FIXED_BYTES = 2**19
SCAN_BYTES_PER_FILE_BYTE = 16
DECODE_BYTES_PER_FILE_BYTE = 64
REPLAY_BYTES_PER_SAMPLE = 4096
MAX_TEXT_INPUT_BYTES = 16 * 2**20
"""TOML and run.json files larger than this (16 MiB) are refused: ours are a few kB."""


class ResourceLimitError(ConfigError):
    """A run whose estimated memory exceeds the limit; the message names both and the flag."""


class InputFileError(ValueError):
    """A file input that cannot be used (missing, not a regular file, too large, unreadable)."""


_machine_bytes: int | None = None


def machine_memory_bytes() -> int:
    """This machine's RAM, bytes (/proc/meminfo MemTotal, else os.sysconf; 0 if unknown)."""
    global _machine_bytes
    if _machine_bytes is None:
        _machine_bytes = _read_machine_memory()
    return _machine_bytes


def _read_machine_memory() -> int:
    try:
        with open("/proc/meminfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (OSError, ValueError, AttributeError):
        return 0


def parse_memory_gb(text: str) -> float:
    """A memory limit in GB (1e9 bytes): a finite number in (0, 1e6]; ValueError otherwise."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"expected a number of GB, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= MAX_MEMORY_GB_CEILING):
        raise ValueError(f"expected a number of GB in (0, {MAX_MEMORY_GB_CEILING:g}], got {text!r}")
    return value


def set_memory_limit_gb(gb: float) -> None:
    """Set the limit of this process and of the processes it starts (--max-memory-gb)."""
    os.environ[ENV_MAX_MEMORY_GB] = repr(parse_memory_gb(repr(gb)))


def memory_limit_bytes() -> tuple[float, str]:
    """(limit in bytes, where it comes from, worded for an error message)."""
    text = os.environ.get(ENV_MAX_MEMORY_GB)
    if text:
        try:
            return parse_memory_gb(text) * GB, f"{ENV_MAX_MEMORY_GB}={text}"
        except ValueError:
            pass  # a bad value falls back to the default (the flag checks its own)
    ram = machine_memory_bytes()
    if ram <= 0:
        return 8 * GB, "the default 8 GB (this machine's RAM is unknown)"
    return DEFAULT_RAM_FRACTION * ram, f"half this machine's {ram / GB:.1f} GB"


def controller_bytes(cfg: Config) -> int:
    """Peak memory of the controller of ``cfg``, bytes: the filter's M particles and the
    planner's rollouts of M particles over N_P + 1 steps (none for the PID)."""
    m = int(cfg.filter.particles)
    n = int(cfg.planner.horizon)
    per_step = PLANNER_FLOATS_PER_PARTICLE_STEP.get(cfg.controller, 45)
    if cfg.controller == "improved" and _compiled(cfg.backend):
        per_step = IMPROVED_COMPILED_FLOATS_PER_PARTICLE_STEP[int(cfg.improved.process_noise)]
    return 8 * m * (FILTER_FLOATS_PER_PARTICLE + per_step * (n + 1))


def _compiled(backend: str) -> bool:
    """Whether a controller of ``backend`` runs the compiled kernel here."""
    from offboard.model.kernel_support import effective_backend

    return effective_backend(backend) == "numba"


def simulate_steps(cfg: Config, duration_s: float) -> int:
    """Truth steps of dt_s a headless flight of duration_s takes (``round``, as simulate)."""
    return round(duration_s / cfg.dt_s) if math.isfinite(duration_s / cfg.dt_s) else 2**63


def simulate_bytes(cfg: Config, duration_s: float) -> int:
    """Peak memory of ``offboard.simulate.simulate`` for ``duration_s`` s, bytes."""
    steps = simulate_steps(cfg, duration_s)
    series = steps * (SIMULATE_BYTES_PER_STEP + SIMULATE_BYTES_PER_CONTROL_STEP)
    return controller_bytes(cfg) + series + SIMULATE_FIXED_BYTES


def tlog_bytes(file_size: int, decode: bool = False) -> int:
    """Peak memory of scanning (decode False) or decoding every message of a tlog of
    ``file_size`` bytes."""
    per = DECODE_BYTES_PER_FILE_BYTE if decode else SCAN_BYTES_PER_FILE_BYTE
    return per * int(file_size)


def replay_rows_bytes(samples: int) -> int:
    """What a replay of ``samples`` position samples keeps besides the scan, bytes."""
    return REPLAY_BYTES_PER_SAMPLE * int(samples)


def check_memory(need_bytes: int, what: str, remedy: str = "") -> None:
    """ResourceLimitError when ``need_bytes`` exceeds the limit; ``what`` says what needs it,
    e.g. "the improved controller with filter.particles = 10000000", ``remedy`` what else
    would help ("lower filter.particles")."""
    limit, source = memory_limit_bytes()
    if need_bytes <= limit:
        return
    raise ResourceLimitError(
        f"{what} needs about {_gb(need_bytes)} of memory, over the limit of {_gb(limit)} "
        f"({source}); {remedy + ', or ' if remedy else ''}raise the limit with "
        f"{FLAG_MAX_MEMORY_GB} GB"
    )


def check_controller(cfg: Config) -> None:
    """ResourceLimitError when the controller of ``cfg`` would not fit (see check_memory)."""
    sizes = f"filter.particles = {cfg.filter.particles}"
    lower = "lower filter.particles"
    if PLANNER_FLOATS_PER_PARTICLE_STEP.get(cfg.controller, 1):
        sizes += f", planner.horizon = {cfg.planner.horizon}"
        lower += " or planner.horizon"
    check_memory(controller_bytes(cfg), f"the {cfg.controller} controller with {sizes}", lower)


def _gb(n: float) -> str:
    if n >= 1e6 * GB:
        return f"{n / GB:.3g} GB"
    return f"{n / GB:.1f} GB" if n >= 0.1 * GB else f"{n / GB:.3f} GB"


# --- file inputs ---------------------------------------------------------------------------------

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def file_kind(mode: int) -> str:
    """What a non-regular file is, in words ("a FIFO (named pipe)")."""
    return next((word for test, word in _KINDS if test(mode)), "not a regular file")


def read_input_bytes(path: str | Path, what: str, max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file no larger than ``max_bytes``; InputFileError otherwise.

    Opened without blocking (a FIFO would block an ordinary open) and checked with fstat, so a
    symlink to /dev/zero or a FIFO is refused before anything is read. ``what`` names the
    input in the message ("tlog", "config file").
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise InputFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputFileError(f"{p}: is a directory, not a {what}") from None
    except OSError as exc:
        raise InputFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(f"{p}: is {file_kind(st.st_mode)}, not a {what}")
        if max_bytes is not None and st.st_size > max_bytes:
            raise InputFileError(
                f"{p}: {st.st_size} bytes, larger than the {max_bytes} bytes a {what} may have"
            )
        # read(n) allocates n bytes first: ask for the size (+1: a file that grows while it
        # is read is cut there, and then refused if that passes the bound)
        limit = st.st_size if max_bytes is None else min(st.st_size, max_bytes)
        with os.fdopen(fd, "rb", closefd=True) as fh:
            fd = -1
            data = fh.read(limit + 1)
    except OSError as exc:
        raise InputFileError(f"{p}: cannot read: {exc.strerror or exc}") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if max_bytes is not None and len(data) > max_bytes:
        raise InputFileError(f"{p}: larger than the {max_bytes} bytes a {what} may have")
    return data


def input_size(path: str | Path) -> int | None:
    """The size of a regular file, bytes; None when it is not one (or cannot be stat'ed)."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_size if stat.S_ISREG(st.st_mode) else None


def read_tlog_input(path: str | Path, decode: bool = False, what: str = "tlog file") -> bytes:
    """A tlog's bytes: InputFileError as ``read_input_bytes``, and ResourceLimitError when
    scanning it (or, decode True, decoding all its messages) would exceed the memory limit:
    its size is checked before anything is read."""
    size = input_size(path)
    if size is not None:
        check_memory(
            tlog_bytes(size, decode),
            f"{'decoding' if decode else 'scanning'} {path} ({size / GB:.3g} GB)",
        )
    return read_input_bytes(path, what)
