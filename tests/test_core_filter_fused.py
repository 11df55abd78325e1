"""The filter step in one compiled call (``ParticleFilter.advance`` on the numba backend:
``update_kernel.predict_weigh_drawn_into`` and, when it resamples,
``resample_shrink_drawn_into``) against the same step as separate calls, on both backends.

- Against the separate calls on the numba backend (``predict`` / ``estimate`` / ``update`` /
  ``estimate``, each a kernel): bit-identical particles, log-weights, N_eff, velocity before
  the update and estimate after it, the same resamplings and re-initializations and the
  Generator left in the same state (kernel against kernel: the same numbers by construction).
- Against the numpy reference (the same separate calls on numpy, libm and BLAS): within
  ``reference_tolerance.CHAIN_TOL`` over the 14 steps (a singular cloud's Liu-West root
  aside, ``SINGULAR_ROOT_TOL``); the discrete outcomes (resamplings, re-initializations, the
  draws taken, the particles' layout) equal, as they are for these seeds.
- Flights with latency and the reported velocity: the first 0.5 s of commands within
  CHAIN_TOL of numpy's; after that the two are two realizations of one controller.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from reference_tolerance import CHAIN_TOL, assert_close

from offboard.config import Config
from offboard.estimation.particle_filter import ParticleFilter
from offboard.interfaces import Observation
from offboard.model import dynamics, kernel_support

pytestmark = pytest.mark.skipif(
    kernel_support.unsupported_reason() is not None,
    reason=f"no compiled kernels here: {kernel_support.unsupported_reason()}",
)

CFG = Config()
V = CFG.vehicle

SINGULAR_ROOT_TOL = 1e-6
"""numpy against the kernels for a cloud of M <= 12 particles resampled with the Liu-West
kernel: the weighted covariance (12, 12) is singular, and the square root of its rounding-level
eigenvalues (numpy's eigh against the kernel's Jacobi sweeps, both clamped at 0) is of the
order sqrt(eps) ~ 1.5e-8 of the cloud's spread, not eps: a square root is not Lipschitz at 0.
Measured: 5.2e-8 (M = 3, 14 steps, mostly the log-weights after the jitter)."""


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
    """The numpy reference, the fused numba step and the separate numba calls through the same
    random steps; returns (resamplings, re-inits)."""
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
        for backend in ("numpy", "numba", "numba")
    ]
    ref, fused, calls = pfs
    singular = regularization > 0.0 and m <= dynamics.NX
    tol = SINGULAR_ROOT_TOL if singular else CHAIN_TOL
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
            elif pf is calls:  # predict, estimate, update, estimate: each its own kernel
                got.append(pf._advance_numpy(segments, obs, accel, want_prior=k % 3 != 0))
            else:
                got.append(pf.advance(segments, obs, accel, want_prior=k % 3 != 0))
        (vr, mr), (vf, mf), (vc, mc) = got
        # The fused kernel against the separate kernels: the same numbers, bit for bit.
        assert _same(vf, vc) and _same(mf, mc), k
        assert _same(fused.particles, calls.particles) and _same(fused.logw, calls.logw), k
        assert fused.ess == calls.ess and fused.t_s == calls.t_s, k
        assert fused.rng.bit_generator.state == calls.rng.bit_generator.state, k
        assert fused.particles.flags.f_contiguous == calls.particles.flags.f_contiguous, k
        assert (fused.resample_count, fused.reinit_count) == (
            calls.resample_count,
            calls.reinit_count,
        ), k
        # The kernels against the numpy reference: within rounding over the chain of steps.
        assert (vr is None) == (vf is None), k  # re-initialized in the same step
        if vr is not None:
            assert_close(vr, vf, tol, f"velocity before the update, step {k}")
        assert_close(mr, mf, tol, f"estimate, step {k}")
        assert_close(ref.particles, fused.particles, tol, f"particles, step {k}")
        assert_close(ref.logw, fused.logw, tol, f"log-weights, step {k}")
        assert_close(ref.ess, fused.ess, tol, f"N_eff, step {k}")
        assert ref.t_s == fused.t_s, k
        # Discrete outcomes, equal for these seeds: no N_eff near the resampling threshold, no
        # closest particle near reinit_sigma, so the same resamplings and re-initializations;
        # the same draws taken (the inline PCG64 consumes numpy's 64-bit draws one for one,
        # ziggurat rejections included), so the same Generator state; the particles keep the
        # layout the planners were written against.
        assert ref.rng.bit_generator.state == fused.rng.bit_generator.state, k
        assert ref.particles.flags.f_contiguous == fused.particles.flags.f_contiguous, k
        assert (ref.resample_count, ref.reinit_count) == (
            fused.resample_count,
            fused.reinit_count,
        ), k
    return fused.resample_count, fused.reinit_count


@pytest.mark.parametrize("m", (1, 20, 1000))
@pytest.mark.parametrize("velocity_std_m_s", [0.0, 0.2])  # 0: the reported velocity unweighed
@pytest.mark.parametrize("latency", [False, True])  # True: several segments, remainder steps
def test_fused_filter_step_equals_the_separate_calls(
    m: int, velocity_std_m_s: float, latency: bool
) -> None:
    resamples, reinits = _run(m, velocity_std_m_s, latency, push=True)
    assert reinits >= 1  # the far sample
    assert m == 1 or resamples > 0  # one particle never resamples


@pytest.mark.parametrize("m", (20, 1000))  # 20: a full-rank cloud of few particles
@pytest.mark.parametrize("resampling", ["systematic", "stratified", "multinomial"])
@pytest.mark.parametrize("regularization", [0.0, 0.2])
def test_fused_resampling_equals_the_separate_calls(
    m: int, resampling: str, regularization: float
) -> None:
    resamples, _ = _run(m, 0.0, False, push=False, resampling=resampling,
                        regularization=regularization)  # fmt: skip
    assert resamples > 0


@pytest.mark.parametrize("m", (3, 300))  # 3: a singular cloud (SINGULAR_ROOT_TOL)
def test_fused_step_without_process_noise_equals_the_separate_calls(m: int) -> None:
    """No process noise: nothing drawn in the predict; pushed by the disturbance or not."""
    for push in (False, True):
        _run(m, 0.2, True, push=push, process_var=(0.0,) * 6)


def test_the_fused_functions_never_compile_after_import() -> None:
    """Each kernel the filter calls has its one explicit signature after flights of both
    PF-MPC controllers."""
    from offboard.config import with_overrides
    from offboard.estimation import update_kernel
    from offboard.simulate import simulate

    for controller in ("improved", "paper"):
        cfg = with_overrides(CFG, controller=controller, **{"filter.particles": 30})
        simulate(cfg, (2.0, 0.0, -2.0), seed=1, duration_s=0.5)
    for fn in (
        update_kernel.predict_weigh_drawn_into,
        update_kernel.resample_shrink_drawn_into,
        update_kernel.weigh_into,
        update_kernel.liu_west_into,
        update_kernel.jitter_into,
        update_kernel.mean_state_into,
        update_kernel.normalized_weights_into,
    ):
        assert len(fn.signatures) == 1, fn


@pytest.mark.parametrize("controller", ["improved", "paper"])
def test_flights_with_latency_and_velocity_agree_with_numpy(controller: str) -> None:
    """A 1.5 s simulate with a fixed 50 ms latency (the filter predicts over several commands
    per sample) and the reported velocity weighed: numba's first 0.5 s of commands and N_eff
    within CHAIN_TOL of numpy's (measured: 1.8e-12 and 2.7e-12, improved). Later the planner's
    sampling and the filter's resampling turn the rounding differences into other draws'
    outcomes (beyond 1e-9 from about 0.8 s on): two realizations of one controller, both
    flying and resampling (reference_tolerance's docstring)."""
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
        runs.append(simulate(cfg, seed=4, duration_s=1.5))
    a, b = runs
    first = round(0.5 / CFG.dt_s)
    assert a.commands.shape == b.commands.shape and a.ess.shape == b.ess.shape
    assert_close(a.commands[:first], b.commands[:first], CHAIN_TOL, "commands, first 0.5 s")
    assert_close(a.ess[:first], b.ess[:first], CHAIN_TOL, "N_eff, first 0.5 s")
    for run in runs:
        assert np.all(np.isfinite(run.commands)) and run.summary["nan_commands"] == 0
        assert run.summary["states_finite"] and run.summary["filter_resamples"] > 0
