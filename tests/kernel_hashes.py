"""The numba backend's numbers over a fixed set of inputs, as sha256 hashes (issue 23, item 4b).

``compute()`` runs the compiled kernels on seeded inputs: the model step (M = 1 and M = 1000,
no noise, full noise, one pushed column, angles up to the pitch limit), the improved
planner's rollout and MPPI average, the elementary functions, the inline normals, the filter's
update, estimate and regularized resampling, and 150 steps of each controller (paper,
improved, pid) on synthetic telemetry, and a headless flight in gusty wind with lost samples
(``offboard.simulate``: the truth, its noise and the commands). The hashes are committed in
tests/fixtures/kernel_hashes.json; tests/test_kernel_hashes.py compares them on whatever CPU
target numba compiles for. To check another machine (an ARM one, say):

    pip install -e ".[dev]" && pytest tests/test_kernel_hashes.py
    NUMBA_CPU_NAME=generic pytest tests/test_kernel_hashes.py   # the lowest target of that arch

``python tests/kernel_hashes.py --write`` rewrites the file after an intended change of the
numbers (and bump ``offboard.model.kernel_support.NUMERICS`` then).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

HASHES = Path(__file__).resolve().parent / "fixtures" / "kernel_hashes.json"
KEYS = ("elementary", "normals", "model_step", "rollout", "filter", "paper", "improved", "pid",
        "simulate")  # fmt: skip


def _digest(*arrays: object) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
    return h.hexdigest()


def _states(rng: np.random.Generator, m: int) -> np.ndarray:
    """(12, M): positions +-50 m, velocities +-8 m/s, angles to the pitch limit, rates +-6."""
    x = np.empty((12, m))
    x[0:3] = rng.uniform(-50, 50, (3, m))
    x[3:6] = rng.uniform(-8, 8, (3, m))
    x[6:9] = rng.uniform(-1.57, 1.57, (3, m))
    x[9:12] = rng.uniform(-6, 6, (3, m))
    return x


def _normals(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normals from the kernels' own PCG64 + ziggurat (numpy's tail takes libm's log)."""
    from offboard.model import pcg64_kernel

    return pcg64_kernel.Pcg64Stream(np.random.default_rng(seed)).normals(shape)


def _simplex(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n,) positive weights summing to 1 (rng.dirichlet's gamma draws take libm's log)."""
    u = rng.uniform(0.01, 1.0, n)
    return u / math.fsum(u.tolist())


def compute() -> dict[str, str]:
    """The hash of each group of outputs (KEYS)."""
    from offboard.config import Config
    from offboard.controller import make_controller
    from offboard.estimation import update_kernel
    from offboard.interfaces import Observation
    from offboard.model import kernel, pcg64_kernel
    from offboard.model import scalar_kernel as sk
    from offboard.model.dynamics import Stepper
    from offboard.model.params import VehicleParams

    rng = np.random.default_rng(20261225)
    out: dict[str, str] = {}
    x = np.concatenate([rng.uniform(-745, 709, 5000), rng.uniform(-40, 40, 5000)])
    ex, lg = np.empty_like(x), np.empty_like(x)
    kernel.exp_into(x, ex)
    kernel.log_into(np.abs(x), lg)
    angles = np.ascontiguousarray(_states(rng, 4000))
    mean = np.empty(12)
    update_kernel.mean_state_into(_simplex(rng, 4000), angles, mean)
    out["elementary"] = _digest(ex, lg, mean)
    stream = pcg64_kernel.Pcg64Stream(np.random.default_rng(7))
    out["normals"] = _digest(stream.normals((200_000,)))

    p = VehicleParams()
    step = Stepper(p, 0.01, "numba")
    consts = step.kernel_consts
    assert consts is not None
    res = []
    for m in (1, 1000):
        xt = np.ascontiguousarray(_states(rng, m))
        ut = np.ascontiguousarray(
            np.vstack([rng.uniform(0, 1, (1, m)), rng.uniform(-3, 3, (3, m))])
        )
        full = _normals(m, (6, m))
        column = _normals(m + 1, (6, 1))
        for mode, noise in ((kernel.NOISE_NONE, kernel.EMPTY_NOISE), (kernel.NOISE_FULL, full),
                            (kernel.NOISE_COLUMN, column)):  # fmt: skip
            o = np.empty((12, m))
            kernel.step_into(xt, ut, noise, mode, consts, o)
            res.append(o)
    out["model_step"] = _digest(*res)

    m, n = 500, 40
    xt = np.ascontiguousarray(_states(rng, m) * 0.2)
    inputs = np.ascontiguousarray(rng.uniform(0.2, 0.8, (n, 4, m)))
    ref = kernel.pack_reference(np.zeros(3), np.array([20.0, 0.0, -5.0]), 3.0, np.array([1.0, 0.0]))
    states = np.empty((n + 1, 12, m))
    cost = np.empty(m)
    consts_05 = Stepper(p, 0.05, "numba").kernel_consts
    kernel.rollout_into(xt, inputs, kernel.EMPTY_NOISE3, kernel.NOISE_NONE, consts_05, ref, 0.5,
                        states, cost)  # fmt: skip
    seq = np.empty((n, 4))
    kernel.mppi_sequence_into(-cost / 0.3, inputs, seq)
    out["rollout"] = _digest(states, cost, seq)

    xt = np.ascontiguousarray(_states(rng, 300) * 0.1)
    w = _simplex(rng, 300)
    mean, root = np.empty(12), np.empty((12, 12))
    update_kernel.liu_west_into(w, xt, mean, root)
    jit = np.zeros((300, 12))
    update_kernel.jitter_into(jit, _normals(2, (300, 12)), root, 0.1)
    out["filter"] = _digest(mean, root, jit)

    for controller in ("paper", "improved", "pid"):
        cfg = Config(controller=controller, backend="numba")
        ctl = make_controller(cfg, np.array([20.0, 0.0, -5.0]), seed=3)
        noise = _normals(11, (150, 9))
        cmds = []
        for k in range(150):
            t = 0.01 * k
            pos = np.array([0.5 * t * t, 0.1 * t, -t]) + 0.05 * noise[k, 0:3]
            euler = np.array([0.02 * sk.sin(t), 0.1 * t, 0.0]) + 0.01 * noise[k, 3:6]
            rates = 0.05 * noise[k, 6:9]
            c = ctl.update(Observation(t, pos, euler, rates))
            cmds.append([c.thrust, *c.rates_frd_rad_s])
        out[controller] = _digest(np.array(cmds), ctl.filter.particles, ctl.estimate())

    from offboard.sim.world import World
    from offboard.simulate import simulate

    world = World(wind_ned_m_s=(2.0, 1.0, 0.0), gust_std_m_s=(0.8, 0.8, 0.2), telemetry_loss=0.1)
    sim = simulate(Config(backend="numba"), seed=5, duration_s=3.0, world=world)
    out["simulate"] = _digest(sim.true_state, sim.commands, sim.wind_ned_m_s, sim.est_ned_m)
    return out


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit(f"usage: python {sys.argv[0]} --write")
    from offboard.model.kernel_support import NUMERICS

    stored = json.loads(HASHES.read_text()) if HASHES.exists() else {}
    stored.update(compute())
    stored["numerics"] = NUMERICS
    HASHES.write_text(json.dumps(dict(sorted(stored.items())), indent=2) + "\n")
    print(f"wrote {HASHES}")
