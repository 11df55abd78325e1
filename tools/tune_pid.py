"""Grid search of the cascaded PID baseline's gains, on tuning seeds the comparison never uses.

    python tools/tune_pid.py [--seeds 3] [--first-seed 100] [--jobs 2] [--json PATH]

Starts from PX4's multicopter defaults (noted beside offboard.config.PidParams, whose defaults
are this search's winner) and searches the gains that matter on this airframe: the attitude gain
(its rate limits are 0.4 rad/s, far below PX4's 220 deg/s, so PX4's 6.5 1/s saturates them), the
velocity P gain (the paper's drag is large), the velocity I gain, the position gain and the speed
limit. An earlier, coarser grid showed that an integrator cap of 3 m/s^2 cannot hold the wind
(it needs 7) and that I gains below 2 1/s^2 leave the wind's offset for most of the flight.
Scored on the `paper`, `wind` and `mismatch` scenarios: time to target (a miss counts the
duration) + 2 x RMS path error + 10 x saturated fraction, averaged over seeds and scenarios.
Prints every candidate, best last; about 8 minutes with 3 seeds.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from offboard.compare import run_comparison
from offboard.config import Config, with_overrides
from offboard.sim.scenarios import SCENARIOS

GRID = {
    "pid.att_gain": [(1.0, 1.0, 1.0), (2.0, 2.0, 1.0), (3.0, 3.0, 1.5)],
    "pid.vel_p": [(3.0, 4.0), (5.0, 6.0)],
    "pid.vel_i": [(2.0, 2.0), (4.0, 2.0)],
    "pid.pos_gain": [(0.6, 1.0), (0.95, 1.0)],
    "pid.vel_max_m_s": [3.0, 5.0],
}
FIXED = {"pid.integrator_limit_m_s2": 8.0}  # the wind needs 7 m/s^2 against the paper's drag
SCENARIO_NAMES = ("paper", "wind", "mismatch")


def score(results: dict) -> float:
    return float(np.mean([
        r["time_to_target_s"]["mean"] + 2.0 * r["rms_path_error_m"]["mean"]
        + 10.0 * r["saturated_fraction"]["mean"]
        for r in results.values()
    ]))  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write every candidate and its score")
    args = ap.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    scenarios = [SCENARIOS[n] for n in SCENARIO_NAMES]
    rows = []
    for values in itertools.product(*GRID.values()):
        over = dict(zip(GRID, values, strict=True))
        cfg = with_overrides(Config(), controller="pid", **FIXED, **over)
        res, _ = run_comparison(cfg, ["pid"], scenarios, seeds, jobs=args.jobs)
        s = score(res["pid"])
        reached = {n: r["reached_fraction"] for n, r in res["pid"].items()}
        rows.append({"overrides": over, "score": s, "reached": reached, "results": res["pid"]})
        print(f"{s:7.2f} {reached} {over}", flush=True)
    rows.sort(key=lambda r: r["score"])
    print("best:", rows[0]["score"], rows[0]["overrides"])
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
