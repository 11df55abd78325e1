"""Sec. III of the paper read literally: PF-MPC over u = [a; alpha] on the linear model.

The filter (steps 1-1 to 1-3) and the planner (steps 2-1 to 3, eqs. 21-29) run on
``offboard.model.paper_linear`` in the paper's frame (x forward, z up; y stays 0 because the
paper's Sigma entries on y are 0). The open choices of the paper are fields of
``PaperLiteralConfig``, so each reading can be measured (``tools/paper_fig4.py``):

- ``horizon_resample_threshold``: N-bar_T / M of step 2-4 (0: never resample in the horizon,
  1: resample at every step of it);
- ``terminal``: the (1 - lambda) term of eq. 29, ``"position"`` ||r - z_{k+N_P}|| or
  ``"state"`` ||[r; 0] - [z; v]_{k+N_P}|| (the velocity counts too);
- ``input_var_unit``: what the numbers of Sigma_u are, ``"step"`` a variance per step of
  Delta, ``"second"`` a variance per second (per step: Sigma_u Delta), ``"std"`` a standard
  deviation per step;
- ``reference_ts_m``: T_s of eq. 27 (a length: it divides x - y_x);
- ``clamp_behind_start``: eq. 27 behind the measured position as printed (False: the curve
  falls exponentially, so backing away and diving tracks it) or held at y_z there.

Not on the hot path of the flying controllers: this is a research mode.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.config import ConfigError
from offboard.estimation.resampling import ess, normalized_weights, systematic
from offboard.model.paper_linear import NU, NX, POS, VEL, LinearModel

Vec6 = tuple[float, float, float, float, float, float]
INPUT_VAR_UNITS = ("step", "second", "std")
TERMINALS = ("position", "state")
MAX_EXPONENT = 700.0  # eq. 27 far behind the start: exp() capped below float64 overflow


@dataclass(frozen=True)
class PaperLiteralConfig:
    """The paper's numbers (sec. IV-A) and the readings of its open choices.

    Variances are over [a_x, a_y, a_z, alpha_x, alpha_y, alpha_z] (Sigma_u, Sigma_v: (m/s^2)^2,
    (rad/s^2)^2) and over [x, y, z, theta_x, theta_y, theta_z] (Sigma_w: m^2, rad^2; only the
    position is measured, the point-mass truth has no attitude). Thresholds are fractions of M.
    """

    dt_s: float = 0.01
    particles: int = 20
    horizon: int = 40
    input_var: Vec6 = (10.5, 0.0, 10.5, 0.0, 6.0, 0.0)
    input_var_unit: str = "step"
    process_var: Vec6 = (0.03, 0.0, 0.03, 0.0, 0.0, 0.0)
    measurement_var: Vec6 = (0.001, 0.0, 0.001, 0.0, 0.0, 0.0)
    resample_threshold: float = 0.5
    horizon_resample_threshold: float = 0.5
    lam: float = 0.46
    sigma_d2: float = 0.03
    reference_ts_m: float = 3.0
    terminal: str = "position"
    horizon_process_noise: bool = True  # xi in eq. 23
    # eq. 27 behind the start (x < y_x) as printed (the curve dives exponentially) or flat there
    clamp_behind_start: bool = False

    def __post_init__(self) -> None:
        if self.input_var_unit not in INPUT_VAR_UNITS:
            raise ConfigError(
                f"input_var_unit must be one of {', '.join(INPUT_VAR_UNITS)}, "
                f"got {self.input_var_unit!r}"
            )
        if self.terminal not in TERMINALS:
            raise ConfigError(
                f"terminal must be one of {', '.join(TERMINALS)}, got {self.terminal!r}"
            )
        for name in ("dt_s", "sigma_d2", "reference_ts_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number, got {v}")
        if self.particles < 1 or self.horizon < 1:
            raise ConfigError("particles and horizon must be positive integers")
        for name in ("resample_threshold", "horizon_resample_threshold", "lam"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"{name} must be within 0..1, got {v}")
        for name in ("input_var", "process_var", "measurement_var"):
            v = getattr(self, name)
            if len(v) != 6 or not all(math.isfinite(x) and x >= 0 for x in v):
                raise ConfigError(f"{name} must be 6 non-negative numbers, got {list(v)}")

    def input_std_per_step(self) -> np.ndarray:
        """The standard deviation (6,) of one random-walk step v of eqs. 21-22."""
        var = np.asarray(self.input_var, dtype=float)
        if self.input_var_unit == "std":
            return var
        if self.input_var_unit == "second":
            return np.sqrt(var * self.dt_s)
        return np.sqrt(var)


def literal_config_from_dict(data: dict[str, Any]) -> PaperLiteralConfig:
    """A PaperLiteralConfig from a TOML table; ConfigError naming an unknown key or bad value."""
    known = {f.name: f for f in dataclasses.fields(PaperLiteralConfig)}
    out: dict[str, Any] = {}
    for key, raw in data.items():
        if key not in known:
            raise ConfigError(f"unknown key {key!r} (known: {', '.join(known)})")
        default = getattr(PaperLiteralConfig(), key)
        try:
            if isinstance(default, tuple):
                out[key] = tuple(float(x) for x in raw)
            elif isinstance(default, bool):
                if not isinstance(raw, bool):
                    raise TypeError
                out[key] = raw
            elif isinstance(default, int):
                if isinstance(raw, bool) or int(raw) != raw:
                    raise TypeError
                out[key] = int(raw)
            else:
                out[key] = type(default)(raw)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected {type(default).__name__}, got {raw!r}") from None
    return PaperLiteralConfig(**out)


def load_literal_config(path: str | Path) -> PaperLiteralConfig:
    """The config of a TOML file (keys at top level, or in a [paper_literal] table)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if set(data) == {"paper_literal"} and isinstance(data["paper_literal"], dict):
        data = data["paper_literal"]
    return literal_config_from_dict(data)


@dataclass
class LiteralPlan:
    """One planning step: paths (N_P + 1, M, 12) and inputs (N_P + 1, M, 6) of the surviving
    lines (ancestry followed through resampling inside the horizon), cost (M,), best slot."""

    states: np.ndarray
    inputs: np.ndarray
    cost: np.ndarray
    best: int
    resamples: int


@dataclass
class PaperLiteralController:
    """The filter and planner of sec. III on the linear model, in the paper's frame.

    ``update(t_s, y_m)`` takes a measured position (3,) m (x forward, y, z up) and returns the
    input u = [a; alpha] (6,) to apply until the next sample.
    """

    cfg: PaperLiteralConfig
    target_m: np.ndarray  # r (3,), paper frame
    rng: np.random.Generator
    model: LinearModel = field(init=False)
    particles: np.ndarray = field(init=False)  # (M, 12)
    logw: np.ndarray = field(init=False)  # (M,)
    u_last: np.ndarray = field(init=False)  # (6,)
    started: bool = field(default=False, init=False)
    filter_resamples: int = field(default=0, init=False)
    horizon_resamples: int = field(default=0, init=False)
    last_plan: LiteralPlan | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        c = self.cfg
        self.model = LinearModel(c.dt_s)
        self.particles = np.zeros((c.particles, NX))
        self.logw = np.full(c.particles, -math.log(c.particles))
        self.u_last = np.zeros(NU)
        self._v_std = self.cfg.input_std_per_step()
        self._xi_std = np.sqrt(np.asarray(c.process_var, dtype=float))
        r = np.asarray(c.measurement_var, dtype=float)[:3]
        self._meas_axes = r > 0
        self._meas_var = r[self._meas_axes]

    # --- filter (steps 1-1 to 1-3) ---

    def _init(self, y: np.ndarray) -> None:
        m = self.cfg.particles
        std = np.sqrt(np.asarray(self.cfg.measurement_var, dtype=float)[:3])
        self.particles[:] = 0.0
        self.particles[:, POS] = y + self.rng.standard_normal((m, 3)) * std
        self.started = True

    def _filter(self, y: np.ndarray) -> None:
        m = self.cfg.particles
        xi = self.rng.standard_normal((m, NU)) * self._xi_std
        self.particles = self.model.step(self.particles, self.u_last + xi)  # eq. 17
        e = (y - self.particles[:, POS])[:, self._meas_axes]
        self.logw = self.logw - 0.5 * np.sum(e * e / self._meas_var, axis=1)  # eq. 18
        w = normalized_weights(self.logw)  # eq. 19
        self.logw = np.log(np.maximum(w, 1e-300))
        if ess(w) < self.cfg.resample_threshold * m:  # eq. 20, step 1-3
            idx = systematic(w, self.rng)
            self.particles = self.particles[idx]
            self.logw = np.full(m, -math.log(m))
            self.filter_resamples += 1

    def estimate(self) -> np.ndarray:
        """The weighted mean state (12,)."""
        return np.asarray(normalized_weights(self.logw) @ self.particles)

    # --- planner (steps 2-1 to 3) ---

    def distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """d of eq. 28 for states x (M, 12) given the measurement y (3,): |z - s(x)|, eq. 27
        as printed (no cap on T_s; behind the start only with clamp_behind_start)."""
        r = self.target_m
        ahead = x[:, 0] - y[0]
        if self.cfg.clamp_behind_start:
            ahead = np.maximum(ahead, 0.0)
        arg = np.minimum(-ahead / self.cfg.reference_ts_m, MAX_EXPONENT)
        s = (r[2] - y[2]) * (1.0 - np.exp(arg)) + y[2]
        return np.asarray(np.abs(x[:, 2] - s))

    def plan(self, y: np.ndarray) -> LiteralPlan:
        c = self.cfg
        m, n = c.particles, c.horizon
        states = np.empty((n + 1, m, NX))
        inputs = np.empty((n + 1, m, NU))
        xb = self.particles.copy()
        lw = self.logw.copy()
        u = self.u_last + self.rng.standard_normal((m, NU)) * self._v_std  # eq. 21
        states[0], inputs[0] = xb, u
        dsum = self.distance(xb, y)  # i = 0 of eq. 29
        resamples = 0
        for j in range(1, n + 1):
            xi = (
                self.rng.standard_normal((m, NU)) * self._xi_std if c.horizon_process_noise else 0.0
            )
            xb = self.model.step(xb, u + xi)  # eq. 23 with u_{k+j-1}
            d = self.distance(xb, y)
            dsum = dsum + d
            lw = lw - d / (2.0 * c.sigma_d2)  # eq. 24
            w = normalized_weights(lw)  # eq. 25
            lw = np.log(np.maximum(w, 1e-300))
            u = u + self.rng.standard_normal((m, NU)) * self._v_std  # eq. 22: u_{k+j}
            states[j], inputs[j] = xb, u
            if ess(w) < c.horizon_resample_threshold * m:  # step 2-4
                idx = systematic(w, self.rng)
                xb, u, dsum = xb[idx], u[idx], dsum[idx]
                states[: j + 1], inputs[: j + 1] = states[: j + 1, idx], inputs[: j + 1, idx]
                lw = np.full(m, -math.log(m))
                resamples += 1
        if c.terminal == "state":
            err = np.concatenate([self.target_m - xb[:, POS], -xb[:, VEL]], axis=1)
        else:
            err = self.target_m - xb[:, POS]
        cost = c.lam * dsum + (1.0 - c.lam) * np.linalg.norm(err, axis=1)  # eq. 29
        best = int(np.argmin(cost))
        self.horizon_resamples += resamples
        return LiteralPlan(states, inputs, cost, best, resamples)

    def update(self, y_m: np.ndarray) -> np.ndarray:
        """One sample: filter, plan, and the input (6,) of the chosen line (its first one)."""
        y = np.asarray(y_m, dtype=float)
        if not self.started:
            self._init(y)
        else:
            self._filter(y)
        plan = self.plan(y)
        self.last_plan = plan
        self.u_last = plan.inputs[0, plan.best].copy()
        return self.u_last.copy()
