"""Tune the cascaded PID baseline's gains: a thin wrapper of ``offboard tune --controller pid``.

    python tools/tune_pid.py [--seeds 3] [--first-seed 100] [--jobs 2] [--out pid.toml] [...]

Any flag of ``offboard tune`` passes through (``offboard tune --help``); the defaults are the
scenarios `paper`, `wind` and `mismatch` on tuning seeds 100-102, which the benchmark (seeds
0-9) never flies, and the profile goes to pid_profile.toml unless --out says otherwise.
The earlier grid search this script ran (48 candidates, docs/controllers.md "How it was tuned")
is replaced by the command's differential evolution over the same gains.
"""

from __future__ import annotations

import sys

from offboard.cli import main as offboard_main


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if "--out" not in args:
        args += ["--out", "pid_profile.toml"]
    return offboard_main(["tune", "--controller", "pid", *args])


if __name__ == "__main__":
    sys.exit(main())
