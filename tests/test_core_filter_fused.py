"""The filter step in one compiled call (``ParticleFilter.advance`` on the numba backend:
``update_kernel.predict_weigh_into`` / ``predict_weigh_drawn_into`` and the resampling's
``resample_shrink_into`` / ``resample_shrink_drawn_into``) against the numpy reference, which
makes the separate ``predict`` / ``estimate`` / ``update`` / ``estimate`` calls: bit-identical
particles, log-weights, N_eff, velocity before the update and estimate after it, the same
resamplings and re-initializations, and the Generator left in the same state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from offboard.config import Config
from offboard.estimation import particle_filter
from offboard.estimation.particle_filter import ParticleFilter
from offboard.interfaces import Observation
from offboard.model import kernel_support

pytestmark = pytest.mark.skipif(
    kernel_support.unsupported_reason() is not None,
    reason=f"kernel not bit-exact here: {kernel_support.unsupported_reason()}",
)

CFG = Config()
V = CFG.vehicle


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Bit-identical (NaN payloads and the sign of zero included), or both None."""
    if a is None or b is None:
        return a is None and b is None
    a = np.ascontiguousarray(a, dtype=float)
    b = np.ascontiguousarray(b, dtype=float)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))


def _segments(rng: np.random.Generator, latency: bool, dt_s: float) -> list:
    """What the controller predicts over: one (input, elapsed) without latency; with it,
    several commands of irregular durations (remainder steps, a zero-length one)."""
    u = np.array([rng.uniform(0.3, 0.7), *rng.normal(0.0, 0.3, 3)])
    if not latency:
        return [(u, dt_s * float(rng.choice([1.0, 1.0, 2.0, 0.37, 2.5])))]
    out = []
    for _ in range(int(rng.integers(1, 4))):
        h = float(rng.choice([dt_s, 0.0043, 1.6 * dt_s, 0.0]))
        out.append((np.array([rng.uniform(0.3, 0.7), *rng.normal(0.0, 0.3, 3)]), h))
    return out


def _run(
    m: int,
    velocity_std_m_s: float,
    latency: bool,
    push: bool,
    resampling: str = "systematic",
    regularization: float = CFG.filter.regularization,
    process_var: tuple[float, float, float, float, float, float] | None = None,
    steps: int = 14,
) -> tuple[int, int]:
    """Both backends through the same random steps; returns (resamplings, re-inits)."""
    params = dataclasses.replace(
        CFG.filter,
        particles=m,
        velocity_std_m_s=velocity_std_m_s,
        resampling=resampling,
        regularization=regularization,
        process_var=process_var if process_var is not None else CFG.filter.process_var,
    )
    pfs = [
        ParticleFilter(V, params, CFG.dt_s, np.random.default_rng(7 + m), m, backend)
        for backend in ("numpy", "numba")
    ]
    rng = np.random.default_rng(100 + m)
    t = 0.0
    for k in range(steps):
        segments = _segments(rng, latency, CFG.dt_s)
        t += sum(h for _, h in segments) + 1e-6
        far = 50.0 if k == 9 else 0.0  # the cloud loses the vehicle: re-initialized
        obs = Observation(
            t_s=t,
            pos_ned_m=rng.normal(far, 0.05, 3),
            euler_rad=None if k == 4 else rng.normal(0.0, 0.02, 3),
            rates_frd_rad_s=None if k == 5 else rng.normal(0.0, 0.02, 3),
            vel_ned_m_s=None if k == 6 else rng.normal(0.0, 0.2, 3),
        )
        accel = rng.normal(0.0, 0.3, 3) if push else None
        got: list[tuple[np.ndarray | None, np.ndarray]] = []
        for pf in pfs:
            if not pf.initialized:
                pf.initialize(obs)
                got.append((None, pf.estimate()))
            else:
                got.append(pf.advance(segments, obs, accel, want_prior=k % 3 != 0))
        (va, ma), (vb, mb) = got
        a, b = pfs
        assert _same(va, vb) and _same(ma, mb), k
        assert _same(a.particles, b.particles) and _same(a.logw, b.logw), k
        assert a.ess == b.ess and a.t_s == b.t_s, k
        assert a.rng.bit_generator.state == b.rng.bit_generator.state, k
        # The particles keep the layout the planners were written against.
        assert a.particles.flags.f_contiguous == b.particles.flags.f_contiguous, k
        assert a.resample_count == b.resample_count and a.reinit_count == b.reinit_count, k
    return pfs[1].resample_count, pfs[1].reinit_count


@pytest.mark.parametrize("m", (1, 20, 1000))
@pytest.mark.parametrize("velocity_std_m_s", [0.0, 0.2])  # 0: the reported velocity unweighed
@pytest.mark.parametrize("latency", [False, True])  # True: several segments, remainder steps
def test_fused_filter_step_is_bit_identical(m: int, velocity_std_m_s: float, latency: bool) -> None:
    resamples, reinits = _run(m, velocity_std_m_s, latency, push=True)
    assert reinits >= 1  # the far sample
    assert m == 1 or resamples > 0  # one particle never resamples


@pytest.mark.parametrize("m", (20, 1000))  # the draws numpy's, then numba's (DRAWN_BY_NUMPY_MAX)
@pytest.mark.parametrize("resampling", ["systematic", "stratified", "multinomial"])
@pytest.mark.parametrize("regularization", [0.0, 0.2])
def test_fused_resampling_is_bit_identical(m: int, resampling: str, regularization: float) -> None:
    resamples, _ = _run(m, 0.0, False, push=False, resampling=resampling,
                        regularization=regularization)  # fmt: skip
    assert resamples > 0


@pytest.mark.parametrize("m", (3, 300))
def test_fused_step_without_process_noise_is_bit_identical(m: int) -> None:
    """No process noise: nothing drawn in the predict; pushed by the disturbance or not."""
    for push in (False, True):
        _run(m, 0.2, True, push=push, process_var=(0.0,) * 6)


def test_both_ways_of_drawing_are_exercised() -> None:
    """20 particles draw their predict noise with numpy, 1000 with numba's Generator."""
    assert 20 * 6 <= particle_filter.DRAWN_BY_NUMPY_MAX < 1000 * 6
    assert 20 * 12 <= particle_filter.DRAWN_BY_NUMPY_MAX < 1000 * 12


def test_the_fused_functions_never_compile_after_import() -> None:
    """Each has its one explicit signature after flights of both PF-MPC controllers."""
    from offboard.config import with_overrides
    from offboard.estimation import update_kernel
    from offboard.simulate import simulate

    for controller in ("improved", "paper"):
        cfg = with_overrides(CFG, controller=controller, **{"filter.particles": 30})
        simulate(cfg, (2.0, 0.0, -2.0), seed=1, duration_s=0.5)
    for fn in (
        update_kernel.predict_weigh_into,
        update_kernel.predict_weigh_drawn_into,
        update_kernel.resample_shrink_into,
        update_kernel.resample_shrink_drawn_into,
        update_kernel.resample_into,
    ):
        assert len(fn.signatures) == 1, fn


@pytest.mark.parametrize("controller", ["improved", "paper"])
def test_flights_with_latency_and_velocity_fly_the_same_commands(controller: str) -> None:
    """A 4 s simulate with a fixed 50 ms latency (the filter predicts over several commands
    per sample) and the reported velocity weighed: numba's commands equal numpy's."""
    from offboard.config import with_overrides
    from offboard.simulate import simulate

    runs = []
    for backend in ("numpy", "numba"):
        cfg = with_overrides(
            CFG,
            controller=controller,
            backend=backend,
            **{"latency.mode": "fixed", "latency.latency_s": 0.05, "filter.velocity_std_m_s": 0.2},
        )
        runs.append(simulate(cfg, seed=4, duration_s=4.0))
    a, b = runs
    assert _same(a.commands, b.commands) and _same(a.ess, b.ess)
    assert a.summary["filter_resamples"] == b.summary["filter_resamples"] > 0
