"""The particle filter (eq. 17-20) on a linear-Gaussian special case against a Kalman filter."""

from __future__ import annotations

import dataclasses

import numpy as np

from offboard.config import FilterParams
from offboard.estimation.particle_filter import ParticleFilter
from offboard.interfaces import Observation
from offboard.model import dynamics
from offboard.model.params import VehicleParams

P = VehicleParams()
DT = 0.01
SIGMA_A = 0.5  # m/s^2 per step
R_POS = 0.02**2  # m^2


def _kalman_axis(
    ys: np.ndarray, ts: np.ndarray, p0: float, v0_var: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact KF for one axis [p, v] with the filter's discretization (full steps + remainder)."""
    k = P.drag_n_s_m[0] / P.mass_kg
    mean = np.array([ys[0], 0.0])
    cov = np.diag([p0, v0_var])
    for i in range(1, len(ys)):
        elapsed = ts[i] - ts[i - 1]
        n = int(elapsed / DT + 1e-9)
        steps = [DT] * n + ([elapsed - n * DT] if elapsed - n * DT > 1e-9 else [])
        for h in steps:
            # Eq. 15 on this axis: p += h v + h^2/2 a, v += h a with a = -k v + xi.
            a = np.array([[1 - 0.5 * h * h * k, h], [0.0, 1 - h * k]])
            a[0, 1] = h - 0.5 * h * h * k
            a[0, 0] = 1.0
            g = np.array([0.5 * h * h, h])
            mean = a @ mean
            cov = a @ cov @ a.T + SIGMA_A**2 * np.outer(g, g)
        s = cov[0, 0] + R_POS
        gain = cov[:, 0] / s
        mean = mean + gain * (ys[i] - mean[0])
        cov = cov - np.outer(gain, cov[0, :])
    return mean, cov


def test_particle_filter_matches_kalman_filter_on_level_hover() -> None:
    # Level attitude, zero rates, hover thrust and no angular noise: the model is linear in
    # position and velocity (a = -K/m v + xi), position is measured with Gaussian noise, so the
    # Kalman filter gives the exact posterior the particle filter must approximate.
    params = dataclasses.replace(
        FilterParams(),
        particles=50000,
        process_var=(SIGMA_A**2, SIGMA_A**2, SIGMA_A**2, 0.0, 0.0, 0.0),
        position_var=(R_POS, R_POS, R_POS),
        init_pos_std_m=0.05,
        init_vel_std_m_s=0.2,
        init_att_std_rad=0.0,
        init_rate_std_rad_s=0.0,
    )
    rng = np.random.default_rng(21)
    pf = ParticleFilter(P, params, DT, rng)
    truth_rng = np.random.default_rng(22)
    # Irregular sampling: a 0.15 s gap and 0.013 / 0.027 s intervals (remainder steps).
    gaps = [0.01] * 20 + [0.15] + [0.01] * 10 + [0.013, 0.027] + [0.01] * 10
    ts = np.concatenate([[0.0], np.cumsum(gaps)])
    true_pos = 0.3 * np.sin(ts)[:, None] * np.array([1.0, -0.5, 0.2])
    ys = true_pos + truth_rng.normal(0, np.sqrt(R_POS), true_pos.shape)
    u = dynamics.hover_input(P)[0]
    for i, (t, y) in enumerate(zip(ts, ys, strict=True)):
        obs = Observation(float(t), y)
        if i == 0:
            pf.initialize(obs)
        else:
            pf.predict(u, t - ts[i - 1])
            pf.update(obs)
    w = pf.weights()
    est = pf.particles
    assert np.abs(est[:, 6:12]).max() < 1e-12  # the special case really stayed linear
    for axis in range(3):
        kf_mean, kf_cov = _kalman_axis(ys[:, axis], ts, 0.05**2, 0.2**2)
        for comp, col in ((0, axis), (1, 3 + axis)):
            pf_mean = float(w @ est[:, col])
            pf_var = float(w @ (est[:, col] - pf_mean) ** 2)
            sd = np.sqrt(kf_cov[comp, comp])
            # The update after the gap keeps a few per cent of the particles: over seeds 21-26
            # the worst of the six means was 0.18-0.56 sd off (the Liu-West jitter through the
            # eigenvector root and through the symmetric root alike); 0.75 sd and 35 % on the
            # variance still fail for a wrong likelihood, propagation or resampling (errors of
            # several sd).
            assert abs(pf_mean - kf_mean[comp]) < 0.75 * sd, (axis, comp, pf_mean, kf_mean[comp])
            ratio = pf_var / kf_cov[comp, comp]
            assert abs(ratio - 1) < 0.35, (axis, comp, ratio)


def test_filter_resamples_only_below_threshold_and_survives_impossible_data() -> None:
    rng = np.random.default_rng(1)
    pf = ParticleFilter(P, FilterParams(particles=50), DT, rng)
    pf.initialize(Observation(0.0, np.zeros(3), np.zeros(3), np.zeros(3)))
    pf.predict(dynamics.hover_input(P)[0], DT)
    before = pf.resample_count
    pf.update(Observation(DT, np.zeros(3)))
    if pf.ess >= 0.5 * 50:
        assert pf.resample_count == before
    # A sample 1 km away: no particle can explain it, so the filter starts again at the data
    # instead of keeping a cloud that weights can no longer move.
    pf.predict(dynamics.hover_input(P)[0], DT)
    pf.update(Observation(2 * DT, np.array([1000.0, 0.0, 0.0])))
    assert pf.reinit_count == 1
    w = pf.weights()
    assert np.all(np.isfinite(w)) and abs(w.sum() - 1) < 1e-12
    assert abs(pf.estimate()[0] - 1000.0) < 0.1
