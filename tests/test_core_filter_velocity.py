"""The reported velocity in the particle filter's likelihood (``filter.velocity_std_m_s``):
known answers, off by default, samples without a finite velocity weighed as without the term,
and the compiled weighing with the term on within ``reference_tolerance.STEP_TOL`` of numpy's
(the same lost / not-lost decision, NaN and infinities in the same places).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from reference_tolerance import STEP_TOL, assert_close

from offboard.config import Config, ConfigError, FilterParams, config_from_dict
from offboard.estimation.particle_filter import ParticleFilter
from offboard.interfaces import Observation
from offboard.model import dynamics, kernel_support

CFG = Config()
V = CFG.vehicle


def _filter(params: FilterParams, m: int, backend: str = "numpy") -> ParticleFilter:
    return ParticleFilter(V, params, CFG.dt_s, np.random.default_rng(0), m, backend)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


def _two_particles(std: float, vel_reported: np.ndarray) -> ParticleFilter:
    """Two particles at the same position, attitude and rates: the first at the reported
    velocity, the second 1 std off it along down."""
    pf = _filter(dataclasses.replace(CFG.filter, velocity_std_m_s=std), 2)
    x = np.zeros((2, dynamics.NX))
    x[:, dynamics.VEL] = vel_reported
    x[1, dynamics.VEL.start + 2] += std
    pf.particles = x
    pf.logw = np.full(2, -math.log(2))
    return pf


@pytest.mark.parametrize("std", [0.1, 0.25, 1.0])
def test_a_particle_at_the_reported_velocity_outweighs_one_std_off_by_exp_half(std: float) -> None:
    vel = np.array([1.0, -0.5, 0.3])
    pf = _two_particles(std, vel)
    obs = Observation(t_s=0.0, pos_ned_m=np.zeros(3), vel_ned_m_s=vel)
    ll = pf.log_likelihood(obs)
    assert ll[0] == pytest.approx(0.0, abs=1e-12)
    assert ll[0] - ll[1] == pytest.approx(0.5, rel=1e-12)
    weighed = pf._weigh(obs)
    assert weighed is not None
    w = weighed[1]
    assert w[1] / w[0] == pytest.approx(math.exp(-0.5), rel=1e-12)


@pytest.mark.parametrize(
    "vel",
    [None, np.array([np.nan, 0.0, 0.0]), np.array([0.0, np.inf, 0.0])],
    ids=["absent", "nan", "inf"],
)
def test_a_sample_without_finite_velocity_is_weighed_as_without_the_term(
    vel: np.ndarray | None,
) -> None:
    pf = _two_particles(0.2, np.zeros(3))
    plain = _filter(CFG.filter, 2)
    plain.particles, plain.logw = pf.particles.copy(), pf.logw.copy()
    obs = Observation(t_s=0.0, pos_ned_m=np.array([0.01, 0.0, 0.0]), vel_ned_m_s=vel)
    assert _same(pf.log_likelihood(obs), plain.log_likelihood(obs))


def test_off_by_default_the_reported_velocity_changes_nothing() -> None:
    assert FilterParams().velocity_std_m_s == 0.0
    rng = np.random.default_rng(3)
    pf = _filter(CFG.filter, 50)
    pf.particles = rng.normal(0.0, 0.3, (50, dynamics.NX))
    base = Observation(t_s=0.0, pos_ned_m=rng.normal(0.0, 0.05, 3))
    with_vel = dataclasses.replace(base, vel_ned_m_s=np.array([3.0, -2.0, 1.0]))
    assert _same(pf.log_likelihood(base), pf.log_likelihood(with_vel))


def test_the_velocity_term_pulls_the_estimate_to_the_reported_velocity() -> None:
    """Particles spread in velocity around 0 at the measured position: weighed by a reported
    1 m/s down, the weighted mean moves towards it, and the closer the tighter the std."""
    rng = np.random.default_rng(5)
    x = np.zeros((400, dynamics.NX))
    x[:, dynamics.VEL] = rng.normal(0.0, 1.0, (400, 3))
    obs = Observation(t_s=0.0, pos_ned_m=np.zeros(3), vel_ned_m_s=np.array([0.0, 0.0, 1.0]))
    down = []
    for std in (0.0, 1.0, 0.3):
        pf = _filter(dataclasses.replace(CFG.filter, velocity_std_m_s=std), 400)
        pf.particles, pf.logw = x.copy(), np.full(400, -math.log(400))
        weighed = pf._weigh(obs)
        assert weighed is not None
        down.append(float(weighed[1] @ x[:, dynamics.VEL.start + 2]))
    assert abs(down[0]) < 0.15  # unweighted in velocity: the cloud's own mean
    assert down[0] < down[1] < down[2] < 1.0
    assert down[2] > 0.8


@pytest.mark.skipif(
    kernel_support.unsupported_reason() is not None,
    reason=f"no compiled kernels here: {kernel_support.unsupported_reason()}",
)
@pytest.mark.parametrize("m", (1, 2, 5, 20, 1003))
@pytest.mark.parametrize("layout", ["C", "F"])
def test_compiled_weighing_with_velocity_agrees_with_numpy(m: int, layout: str) -> None:
    """One weighing (one call) within STEP_TOL: the weights and N_eff of their values
    (measured: 4 and 8 ulp), the log-weights of the terms each is computed from: a log-weight
    is (prior log-weight + log-likelihood) minus their maximum and the log of the sum, with
    terms down to -1e2 here, so its rounding is that of the terms (measured: 2 ulp of them;
    35 ulp of a log-weight of -3.5 from terms of -137)."""
    params = dataclasses.replace(CFG.filter, velocity_std_m_s=0.15)
    rng = np.random.default_rng(70 + m)
    pfs = [_filter(params, m, backend) for backend in ("numpy", "numba")]
    for trial in range(7):
        x = rng.normal(0.0, 0.05, (m, dynamics.NX))
        x[:, dynamics.VEL] = rng.normal(0.0, 0.5, (m, 3))
        x[:, 6:9] += rng.choice([0.0, 6.0, -7.0], (m, 3))
        if trial == 3 and m > 2:
            x[0, 3] = np.nan
            x[1, 5] = np.inf
        x = np.ascontiguousarray(x) if layout == "C" else np.asfortranarray(x)
        logw = rng.normal(0.0, 1.0, m)
        vel: np.ndarray | None = rng.normal(0.0, 0.5, 3)
        if trial == 5:
            vel = None
        elif trial == 6:
            vel = np.array([0.1, np.nan, 0.0])
        obs = Observation(
            t_s=0.1,
            pos_ned_m=rng.normal(0.0, 0.05, 3),
            euler_rad=None if trial == 1 else rng.normal(0.0, 0.02, 3),
            rates_frd_rad_s=None if trial == 2 else rng.normal(0.0, 0.02, 3),
            vel_ned_m_s=vel,
        )
        got = []
        for pf in pfs:
            pf.particles, pf.logw = x, logw.copy()
            got.append(pf._weigh_kernel(obs) if pf.backend == "numba" else pf._weigh(obs))
        a, b = got
        assert (a is None) == (b is None), trial  # lost in both or in neither
        if a is not None and b is not None:
            terms = pfs[0].log_likelihood(obs) + logw
            scale = np.where(np.isfinite(terms), np.maximum(np.abs(terms), 1.0), 1.0)
            # each log-weight / its terms' size: assert_close's max(|.|, 1) is then that size
            assert_close(a[0] / scale, b[0] / scale, STEP_TOL, f"log-weights, trial {trial}")
            assert_close(a[1], b[1], STEP_TOL, f"weights, trial {trial}")
            assert_close(a[2], b[2], STEP_TOL, f"N_eff, trial {trial}")


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf])
def test_a_bad_velocity_std_is_a_one_line_error_naming_the_key(bad: float) -> None:
    with pytest.raises(ConfigError, match=r"filter\.velocity_std_m_s") as err:
        config_from_dict({"filter": {"velocity_std_m_s": bad}})
    assert "\n" not in str(err.value)
