"""Particle filter of the vehicle state (eq. 17-20) in log space.

Particles are states (M, 12) of ``offboard.model.dynamics``; log-weights (M,). Propagation runs
the model over the actual elapsed time between samples in steps of dt_s (plus one shorter step
for the remainder), so irregular and sparse telemetry is handled.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from offboard.config import FilterParams
from offboard.estimation.resampling import ess, normalized_weights, resampler, scheme_draws
from offboard.interfaces import Observation
from offboard.model import dynamics
from offboard.model.params import VehicleParams
from offboard.model.rotations import wrap_angle


class ParticleFilter:
    """Bootstrap particle filter over the paper's model.

    Attributes: ``particles`` (M, 12), ``logw`` (M,), ``t_s`` time of the last sample (s).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        params: FilterParams,
        dt_s: float,
        rng: np.random.Generator,
        particles: int | None = None,
        backend: str = "numpy",
    ) -> None:
        self.vehicle = vehicle
        self.backend = backend
        self._steppers: dict[float, dynamics.Stepper] = {}
        self.params = params
        self.dt_s = dt_s
        self.rng = rng
        self.m = particles or params.particles
        self._process_std = np.sqrt(np.asarray(params.process_var, dtype=float))
        self._has_process_noise = bool(np.any(self._process_std > 0))
        self._ones = np.ones(dynamics.NX)
        self._resample = resampler(params.resampling)
        self._dt_consts: np.ndarray | None = None  # (1, N_CONSTS): one model step of dt_s
        self._stream = None  # the numba backend's normal draws (pcg64_kernel) on rng
        if backend == "numba":
            # Compiled (or loaded from numba's cache) now, when the controller is built, never
            # at the first update in flight.
            from offboard.estimation import update_kernel  # noqa: F401
            from offboard.model.pcg64_kernel import Pcg64Stream

            self._stream = Pcg64Stream.for_generator(rng)

            consts = self._stepper(self.dt_s).kernel_consts
            assert consts is not None
            self._dt_consts = consts[None, :]
        inv_var = 1.0 / np.concatenate([params.position_var, params.attitude_var, params.rate_var])
        vel_inv_var = (
            np.full(3, 1.0 / params.velocity_std_m_s**2)
            if params.velocity_std_m_s > 0
            else np.ones(3)
        )
        # 1 / the variances of the observation vector (12,), without and with the velocity term.
        self._inv_var = (
            np.concatenate([inv_var, np.ones(3)]),
            np.concatenate([inv_var, vel_inv_var]),
        )
        # The kernel's flags vector (update_kernel.FLAG_*) by its seven booleans.
        self._flags: dict[tuple[bool, ...], np.ndarray] = {}
        self.particles = np.zeros((self.m, dynamics.NX))
        self.logw = np.full(self.m, -math.log(self.m))
        self.t_s: float | None = None
        self.ess = float(self.m)
        self.resample_count = 0
        self.reinit_count = 0

    @property
    def initialized(self) -> bool:
        return self.t_s is not None

    def initialize(self, obs: Observation, vel_ned_m_s: np.ndarray | None = None) -> None:
        """Spread particles around the measurement (uniform weights)."""
        p = self.params
        m = self.m
        x = np.zeros((m, dynamics.NX))
        x[:, dynamics.POS] = obs.pos_ned_m + self._normal(p.init_pos_std_m, (m, 3))
        v0 = np.zeros(3) if vel_ned_m_s is None else vel_ned_m_s
        x[:, dynamics.VEL] = v0 + self._normal(p.init_vel_std_m_s, (m, 3))
        att = np.zeros(3) if obs.euler_rad is None else obs.euler_rad
        x[:, dynamics.ATT] = att + self._normal(p.init_att_std_rad, (m, 3))
        rates = np.zeros(3) if obs.rates_frd_rad_s is None else obs.rates_frd_rad_s
        x[:, dynamics.RATE] = rates + self._normal(p.init_rate_std_rad_s, (m, 3))
        self.particles = x
        self.logw = np.full(m, -math.log(m))
        self.ess = float(m)
        self.t_s = obs.t_s

    def predict(
        self, u: np.ndarray, elapsed_s: float, accel_ned_m_s2: np.ndarray | None = None
    ) -> None:
        """Eq. 17: propagate every particle over elapsed_s with the applied input u (4,), plus
        a known extra acceleration (3,) m/s^2 NED when given (a disturbance estimate)."""
        if elapsed_s <= 0.0:
            return
        ut = np.array(np.broadcast_to(u, (self.m, dynamics.NU)).T, dtype=float, order="C")
        xt = np.ascontiguousarray(self.particles.T)
        for h in self._step_sizes(elapsed_s):
            noise = self._process_noise(accel_ned_m_s2)
            nt = None if noise is None else np.ascontiguousarray(noise.T)
            xt = self._stepper(h)(xt, ut, nt)
        self.particles = xt.T

    def _step_sizes(self, elapsed_s: float) -> list[float]:
        """The model steps (s) predict takes over elapsed_s > 0: whole dt_s, then the rest."""
        n_full = int(elapsed_s / self.dt_s + 1e-9)
        rest = elapsed_s - n_full * self.dt_s
        return [self.dt_s] * n_full + ([rest] if rest > 1e-9 else [])

    def _stepper(self, h_s: float) -> dynamics.Stepper:
        """The particle step of size h_s on this filter's backend (one per step size)."""
        s = self._steppers.get(h_s)
        if s is None:
            s = self._steppers[h_s] = dynamics.Stepper(self.vehicle, h_s, self.backend)
        return s

    def _process_noise(self, accel_ned_m_s2: np.ndarray | None = None) -> np.ndarray | None:
        noise = None
        if self._has_process_noise:
            noise = self._standard_normal((self.m, 6), self._process_std)
        if accel_ned_m_s2 is not None:
            if noise is None:
                noise = np.zeros((self.m, 6))
            noise[:, :3] += accel_ned_m_s2
        return noise

    def _standard_normal(self, shape: tuple[int, ...], std: np.ndarray | None = None) -> np.ndarray:
        """rng.standard_normal(shape) (* std) for shape (M, K), std (K,); on the numba backend
        the inline draws on self.rng (``pcg64_kernel``: numpy's numbers but in the
        ziggurat's rare paths, the same on every CPU)."""
        if self._stream is not None:
            return self._stream.normals(shape, std)
        z = self.rng.standard_normal(shape)
        return z if std is None else z * std

    def _normal(self, std: float, shape: tuple[int, ...]) -> np.ndarray:
        """rng.normal(0.0, std, shape), on the numba backend from the inline draws."""
        if self._stream is not None:
            return 0.0 + std * self._stream.normals(shape)
        return self.rng.normal(0.0, std, shape)

    def log_likelihood(self, obs: Observation) -> np.ndarray:
        """log h(y | x^(m)) (M,) up to a constant: Gaussian in position, attitude, rates, and
        in the reported velocity when ``filter.velocity_std_m_s`` > 0."""
        return self._log_likelihood(obs, self._position_chi2(obs))

    def _velocity_measured(self, obs: Observation) -> np.ndarray | None:
        """The reported velocity (3,) m/s NED when the filter weighs it: the term is on
        (velocity_std_m_s > 0) and the sample carries a finite velocity; else None."""
        v = obs.vel_ned_m_s
        if self.params.velocity_std_m_s <= 0.0 or v is None:
            return None
        v = np.asarray(v, dtype=float)
        return v if v.shape == (3,) and bool(np.all(np.isfinite(v))) else None

    def _position_chi2(self, obs: Observation) -> np.ndarray:
        """Squared Mahalanobis distance (M,) of each particle's position from the measurement."""
        r = self.particles[:, dynamics.POS] - obs.pos_ned_m
        return (r * r) @ (1.0 / np.asarray(self.params.position_var))

    def _log_likelihood(self, obs: Observation, pos_chi2: np.ndarray) -> np.ndarray:
        p = self.params
        x = self.particles
        ll = -0.5 * pos_chi2
        if obs.euler_rad is not None:
            ra = wrap_angle(x[:, dynamics.ATT] - obs.euler_rad)
            ll -= 0.5 * (ra * ra) @ (1.0 / np.asarray(p.attitude_var))
        if obs.rates_frd_rad_s is not None:
            rr = x[:, dynamics.RATE] - obs.rates_frd_rad_s
            ll -= 0.5 * (rr * rr) @ (1.0 / np.asarray(p.rate_var))
        vel = self._velocity_measured(obs)
        if vel is not None:
            rv = x[:, dynamics.VEL] - vel
            ll -= 0.5 * (rv * rv) @ np.full(3, 1.0 / p.velocity_std_m_s**2)
        return ll

    def update(self, obs: Observation) -> float:
        """Eq. 18-20: weigh by the likelihood, normalize, resample if N_eff < N_T. Returns N_eff.

        When even the closest particle is more than ``reinit_sigma`` standard deviations from the
        measured position, the cloud has lost the vehicle (weights cannot bring it back: all
        particles are equally wrong); it is re-initialized at the measurement, keeping the
        estimated velocity, and counted in ``reinit_count``.
        """
        weighed = self._weigh_kernel(obs) if self.backend == "numba" else self._weigh(obs)
        if weighed is None:
            vel = self.estimate()[dynamics.VEL]
            self.reinit_count += 1
            self.initialize(obs, vel if np.all(np.isfinite(vel)) else None)
            return self.ess
        self.logw, w, self.ess = weighed
        self.t_s = obs.t_s
        if self.ess < self.params.resample_threshold * self.m:
            self._resample_regularized(w)
        return self.ess

    def advance(
        self,
        segments: Sequence[tuple[np.ndarray, float]],
        obs: Observation,
        accel_ned_m_s2: np.ndarray | None = None,
        want_prior: bool = False,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """One filter step of an initialized filter: ``predict`` over each (input (4,),
        duration s) of segments with accel_ned_m_s2, then ``update`` with obs. Returns the
        weighted-mean velocity (3,) m/s NED before the update (when want_prior, and None when
        the update re-initialized the cloud) and ``estimate()`` (12,) after it.

        The numpy backend makes exactly those calls (the reference); the numba backend makes
        one compiled call for the predict and the weighing
        (``update_kernel.predict_weigh_drawn_into``) and, when it resamples, one for the draws:
        the same numbers as the separate kernel calls, bit for bit, and the reference's within
        tests/reference_tolerance.py's CHAIN_TOL."""
        if self.backend == "numba":
            return self._advance_kernel(segments, obs, accel_ned_m_s2, want_prior)
        return self._advance_numpy(segments, obs, accel_ned_m_s2, want_prior)

    def _advance_numpy(
        self,
        segments: Sequence[tuple[np.ndarray, float]],
        obs: Observation,
        accel_ned_m_s2: np.ndarray | None,
        want_prior: bool,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """``advance`` as the separate calls (the reference)."""
        for u, h in segments:
            self.predict(u, h, accel_ned_m_s2)
        v_prior = self.estimate()[dynamics.VEL] if want_prior else None
        reinits = self.reinit_count
        self.update(obs)
        if self.reinit_count != reinits:
            v_prior = None
        return v_prior, self.estimate()

    def _advance_kernel(
        self,
        segments: Sequence[tuple[np.ndarray, float]],
        obs: Observation,
        accel_ned_m_s2: np.ndarray | None,
        want_prior: bool,
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """``advance`` on the numba backend (see there)."""
        from offboard.estimation import update_kernel

        m = self.m
        consts, inputs = self._model_steps(segments)
        vel = self._velocity_measured(obs)
        x = self.particles
        # predict leaves the particles F-ordered (numpy's sums follow the layout) unless no
        # segment has a positive duration: then they are left as they are.
        moved = any(h > 0.0 for _, h in segments)
        if not (moved or x.flags.c_contiguous or x.flags.f_contiguous):
            return self._advance_numpy(segments, obs, accel_ned_m_s2, want_prior)
        f_order = m > 1 if moved else bool(x.flags.f_contiguous and not x.flags.c_contiguous)
        noisy = self._has_process_noise
        pushed = accel_ned_m_s2 is not None
        key = (obs.euler_rad is not None, obs.rates_frd_rad_s is not None, vel is not None,
               noisy, pushed, want_prior, f_order)  # fmt: skip
        flags = self._flags.get(key)
        if flags is None:
            flags = self._flags[key] = np.array(key, np.int64)
        y = np.zeros(12)
        y[:3] = obs.pos_ned_m
        if key[0]:
            y[3:6] = obs.euler_rad
        if key[1]:
            y[6:9] = obs.rates_frd_rad_s
        if vel is not None:
            y[9:12] = vel
        accel = np.ascontiguousarray(accel_ned_m_s2, dtype=float) if pushed else self._ones[:3]
        xt = np.ascontiguousarray(x.T)
        out = np.empty((dynamics.NX, m))
        new_logw = np.empty(m)
        w = np.empty(m)
        w_prior = np.empty(m)
        w_post = np.empty(m)
        z = self._standard_normal((consts.shape[0] if noisy else 0, m, 6))
        n_eff = update_kernel.predict_weigh_drawn_into(
            z, xt, consts, inputs, self._process_std, accel,
            np.ascontiguousarray(self.logw, dtype=float), y, self._inv_var[vel is not None],
            flags, float(self.params.reinit_sigma**2), out, new_logw, w, w_prior, w_post,
        )  # fmt: skip
        if moved:
            self.particles = out.T
        if n_eff < 0.0:  # lost: ``update``'s re-initialization
            v = self.estimate()[dynamics.VEL]
            self.reinit_count += 1
            self.initialize(obs, v if np.all(np.isfinite(v)) else None)
            return None, self.estimate()
        x = self.particles
        v_prior = self._mean(w_prior, x)[dynamics.VEL] if want_prior else None
        self.logw, self.ess = new_logw, float(n_eff)
        self.t_s = obs.t_s
        if self.ess < self.params.resample_threshold * m:
            self._resample_regularized(w)
            return v_prior, self.estimate()
        return v_prior, self._mean(w_post, x)

    def _model_steps(
        self, segments: Sequence[tuple[np.ndarray, float]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The model steps ``predict`` takes over segments: their kernel constants
        (S, N_CONSTS) and inputs (S, 4), C-contiguous."""
        if len(segments) == 1:
            u, h = segments[0]
            if h > 0.0 and self._step_sizes(h) == [self.dt_s]:
                assert self._dt_consts is not None
                return self._dt_consts, np.array(u, dtype=float).reshape(1, dynamics.NU)
        consts: list[np.ndarray] = []
        inputs: list[np.ndarray] = []
        for u, h in segments:
            if h <= 0.0:
                continue
            for size in self._step_sizes(h):
                k = self._stepper(size).kernel_consts
                assert k is not None
                consts.append(k)
                inputs.append(u)
        if not consts:
            from offboard.model.kernel import N_CONSTS

            return np.empty((0, N_CONSTS)), np.empty((0, dynamics.NU))
        return np.array(consts), np.array(inputs, dtype=float).reshape(-1, dynamics.NU)

    def _weigh(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Eq. 18-20 on numpy: (new log-weights (M,), normalized weights (M,), N_eff), or None
        when the cloud has lost the vehicle (see ``update``)."""
        chi2 = self._position_chi2(obs)
        lost = not np.isfinite(chi2).any() or np.nanmin(chi2) > self.params.reinit_sigma**2
        ll = self._log_likelihood(obs, chi2)
        logw = self.logw + ll
        if lost or not np.any(np.isfinite(logw)):
            return None
        logw[~np.isfinite(logw)] = -np.inf
        w = normalized_weights(logw)
        return np.log(np.maximum(w, 1e-300)), w, ess(w)

    def _weigh_kernel(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, float] | None:
        """``_weigh`` in one compiled call (offboard.estimation.update_kernel), within STEP_TOL
        of the reference (tests/reference_tolerance.py); the kernel is told the layout."""
        x = self.particles
        if not (x.flags.c_contiguous or x.flags.f_contiguous):
            return self._weigh(obs)
        from offboard.estimation import update_kernel

        p = self.params
        vel = self._velocity_measured(obs)
        has = np.array(
            [obs.euler_rad is not None, obs.rates_frd_rad_s is not None, vel is not None],
            np.int64,
        )
        y = np.zeros(12)
        y[:3] = obs.pos_ned_m
        if obs.euler_rad is not None:
            y[3:6] = obs.euler_rad
        if obs.rates_frd_rad_s is not None:
            y[6:9] = obs.rates_frd_rad_s
        vel_inv_var = np.ones(3)
        if vel is not None:
            y[9:12] = vel
            vel_inv_var = np.full(3, 1.0 / p.velocity_std_m_s**2)
        inv_var = np.concatenate(
            [1.0 / np.concatenate([p.position_var, p.attitude_var, p.rate_var]), vel_inv_var]
        )
        logw = np.empty(self.m)
        w = np.empty(self.m)
        n_eff = update_kernel.weigh_into(
            np.ascontiguousarray(x.T),
            bool(x.flags.f_contiguous and not x.flags.c_contiguous),
            np.ascontiguousarray(self.logw, dtype=float),
            y,
            inv_var,
            has,
            float(p.reinit_sigma**2),
            logw,
            w,
        )
        return None if n_eff < 0.0 else (logw, w, float(n_eff))

    def _ancestors(self, w: np.ndarray) -> np.ndarray:
        """Resampling indices (M,) of normalized weights w by the configured scheme (numpy)."""
        return self._resample(w, self.rng)

    def _resample_regularized(self, w: np.ndarray) -> None:
        """Resample, then move copies apart with the Liu-West kernel: shrink towards the weighted
        mean by a and add N(0, (1 - a^2) V) through V's symmetric square root, which keeps the
        weighted mean and covariance V while giving duplicated particles distinct states
        (against sample impoverishment)."""
        h2 = self.params.regularization**2
        if self.backend == "numba":
            x = self._resampled_kernel(w, h2)
        else:
            x = self.particles
            mean = w @ x
            d = x - mean
            cov = (d * w[:, None]).T @ d
            idx = self._ancestors(w)
            x = x[idx]
            if h2 > 0.0:
                vals, vecs = np.linalg.eigh(cov)
                root = (vecs * np.sqrt(np.maximum(vals, 0.0))) @ vecs.T
                a = math.sqrt(1.0 - h2)
                x = a * x + (1.0 - a) * mean
                x += math.sqrt(h2) * (self._standard_normal(x.shape) @ root.T)
        self.particles = x
        self.logw = np.full(self.m, -math.log(self.m))
        self.resample_count += 1

    def _resampled_kernel(self, w: np.ndarray, h2: float) -> np.ndarray:
        """``_resample_regularized``'s particles on the numba backend: the moments and the
        covariance's square root (``update_kernel.liu_west_into``), the uniforms of the scheme,
        the gather and shrink, then the normals and the jitter, all compiled."""
        from offboard.estimation import update_kernel

        m = self.m
        xt = np.ascontiguousarray(self.particles.T)
        w = np.ascontiguousarray(w, dtype=float)
        mean = np.zeros(dynamics.NX)
        root = np.zeros((dynamics.NX, dynamics.NX))
        regularized = h2 > 0.0 and update_kernel.liu_west_into(w, xt, mean, root)
        scheme = self.params.resampling
        draws = scheme_draws(scheme, self.rng, m)
        out = np.empty((m, dynamics.NX))
        a = math.sqrt(1.0 - h2)
        code = update_kernel.SCHEME_CODES[scheme]
        update_kernel.resample_shrink_drawn_into(code, draws, w, xt, mean, a, regularized, out)
        if h2 > 0.0:  # the normals are drawn whether or not the covariance was finite
            z = self._standard_normal((m, dynamics.NX))
            if regularized:
                update_kernel.jitter_into(out, z, root, math.sqrt(h2))
        return out

    def weights(self) -> np.ndarray:
        """Normalized weights (M,)."""
        return weights_of(self.logw, self.backend)

    def estimate(self) -> np.ndarray:
        """Weighted mean state (12,); angles averaged on the circle."""
        return self._mean(self.weights(), self.particles)

    def _mean(self, w: np.ndarray, x: np.ndarray) -> np.ndarray:
        return mean_state(w, x, self.backend)


def weights_of(logw: np.ndarray, backend: str) -> np.ndarray:
    """Normalized weights (M,) of log-weights (M,) on the backend (compiled on "numba")."""
    if backend != "numba":
        return normalized_weights(logw)
    from offboard.estimation import update_kernel

    w = np.empty(logw.shape[0])
    update_kernel.normalized_weights_into(np.ascontiguousarray(logw, dtype=float), w)
    return w


def mean_state(w: np.ndarray, x: np.ndarray, backend: str) -> np.ndarray:
    """The mean state (12,) of particles x (M, 12) under normalized weights w (M,), angles on
    the circle, on the backend (compiled on "numba": ``update_kernel.mean_state_into``)."""
    if backend != "numba":
        return _mean_state(w, x)
    from offboard.estimation import update_kernel

    out = np.empty(dynamics.NX)
    update_kernel.mean_state_into(
        np.ascontiguousarray(w, dtype=float), np.ascontiguousarray(x.T, dtype=float), out
    )
    return out


def _mean_state(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The mean state (12,) of particles x (M, 12) under normalized weights w (M,); angles
    averaged on the circle."""
    mean = w @ x
    ang = x[:, dynamics.ATT]
    mean[dynamics.ATT] = np.arctan2(w @ np.sin(ang), w @ np.cos(ang))
    return mean
