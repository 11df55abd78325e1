"""What one ``offboard fly`` flight is asked to do (``FlyOptions``, the CLI flags parsed) and
where its logs go by default. Import-light (no link, no controller): ``offboard demo`` reads its
options and starts the stub vehicle before it imports what the flight needs."""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from offboard.config import PAPER_TARGET_NED_M, Config
from offboard.interfaces import CommandSource

DEFAULT_URL = "udpin:0.0.0.0:14540"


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


def default_log_dir(base: Path = Path("runs")) -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    path = base / stamp
    n = 1
    while path.exists():
        n += 1
        path = base / f"{stamp}-{n}"
    return path
