"""Fit the controller model's vehicle parameters to a recorded flight (``offboard identify``).

The data: every telemetry sample of a tlog (LOCAL_POSITION_NED with the latest ATTITUDE) and
the command in force at it: ours (the SET_ATTITUDE_TARGET that answered it, as ``offboard fly``
records it) or, for any other tlog, the autopilot's ATTITUDE_TARGET (thrust and body rates).

The model (that of ``offboard.model.dynamics`` reduced to what the commands drive):

- rate loop per axis i: d omega_i / dt = (u_i(t - L) - omega_i) / tau_i (rad/s, body FRD);
- translation: dv/dt = -(g / h) thrust(t - L) z_b + g e_d - k v (NED, m/s^2), where h is the
  hover thrust (normalized thrust that holds the vehicle), z_b the body z axis in NED from the
  measured attitude, k = (k_h, k_h, k_v) the linear drag over the mass, 1/s;
- L the latency from command to response, s (one value for every channel).

It is simulated from the measured state over windows of ``window_s`` (multiple shooting: each
window starts at the measured rates and velocity, so a model error cannot accumulate beyond a
window) and ``scipy.optimize.least_squares`` fits (h, tau_x, tau_y, tau_z, k_h, k_v, L). Each
value comes with a standard deviation from the Jacobian at the solution, cov = s^2 (J^T J)^-1
with s^2 the weighted residual variance, and each channel with its residual RMS.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.config import Config, config_to_dict, to_toml
from offboard.interfaces import Command, CommandSource, Observation

PARAMS = (
    "hover_thrust",
    "tau_roll_s",
    "tau_pitch_s",
    "tau_yaw_s",
    "drag_h_1_s",
    "drag_v_1_s",
    "latency_s",
)
UNITS = ("", "s", "s", "s", "1/s", "1/s", "s")
LOWER = np.array([0.05, 0.005, 0.005, 0.005, 0.0, 0.0, 0.0])
UPPER = np.array([0.95, 1.0, 1.0, 2.0, 10.0, 10.0, 0.3])
CHANNELS = ("roll_rate", "pitch_rate", "yaw_rate", "vel_n", "vel_e", "vel_d")
CHANNEL_UNITS = ("rad/s", "rad/s", "rad/s", "m/s", "m/s", "m/s")
GRAVITY_M_S2 = 9.807


class IdentifyError(ValueError):
    """A log that cannot be fitted; the message says why in one line."""


@dataclass(frozen=True)
class FlightData:
    """Samples of one flight, each of length T (sample times increasing).

    t_s (T,) vehicle s; rates_frd_rad_s (T, 3) measured; vel_ned_m_s (T, 3); euler_rad (T, 3);
    cmd_thrust (T,) 0..1 and cmd_rates_frd_rad_s (T, 3): the command in force from each sample
    on. source: "ours" (our SET_ATTITUDE_TARGET) or "attitude_target" (the autopilot's).
    """

    t_s: np.ndarray
    rates_frd_rad_s: np.ndarray
    vel_ned_m_s: np.ndarray
    euler_rad: np.ndarray
    cmd_thrust: np.ndarray
    cmd_rates_frd_rad_s: np.ndarray
    source: str
    pos_ned_m: np.ndarray | None = None  # (T, 3) m, to leave out the time on the ground


@dataclass(frozen=True)
class Fit:
    """The fitted values, their standard deviations (same order as PARAMS) and the residual RMS
    per channel (CHANNELS, in CHANNEL_UNITS)."""

    values: dict[str, float]
    std: dict[str, float]
    residual_rms: dict[str, float]
    samples: int
    windows: int
    source: str
    success: bool
    message: str
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "parameters": {
                k: {"value": self.values[k], "std": self.std[k], "unit": u}
                for k, u in zip(PARAMS, UNITS, strict=True)
            },
            "residual_rms": {
                c: {"value": self.residual_rms[c], "unit": u}
                for c, u in zip(CHANNELS, CHANNEL_UNITS, strict=True)
            },
            "samples": self.samples,
            "windows": self.windows,
            "source": self.source,
            "success": self.success,
            "message": self.message,
            **self.extra,
        }


def flight_data(path: str | Path, system_id: int | None = None) -> FlightData:
    """The samples of a tlog with their commands: ours where we controlled it, else the
    autopilot's ATTITUDE_TARGET. IdentifyError when neither gives enough samples."""
    from offboard.link import convert
    from offboard.link.tlog import iter_messages, pair_samples

    targets: list[tuple[int, float, np.ndarray]] = []

    messages = list(iter_messages(path))
    samples, asm = pair_samples(
        messages, (convert.OWN_SYSTEM_ID, convert.OWN_COMPONENT_ID), system_id
    )
    ours = [s for s in samples if s.controlled and s.obs.euler_rad is not None]
    if len(ours) >= 50:
        obs = [s.obs for s in ours]
        cmds = [s.recorded for s in ours if s.recorded is not None]
        thrust = np.asarray([c.thrust for c in cmds], dtype=np.float64)
        rates = np.asarray([c.rates_frd_rad_s for c in cmds], dtype=np.float64)
        return _data(obs, thrust, rates, "ours")
    v = asm.vehicle
    if v is None:
        raise IdentifyError(f"{path}: no autopilot HEARTBEAT")
    for _, m in messages:
        if m.get_type() == "ATTITUDE_TARGET" and m.get_srcSystem() == v.system_id:
            r = np.array([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], dtype=float)
            if math.isfinite(m.thrust) and np.all(np.isfinite(r)):
                targets.append((int(m.time_boot_ms), float(m.thrust), r))
    obs_all = [s.obs for s in samples if s.obs.euler_rad is not None]
    if len(targets) < 10 or len(obs_all) < 50:
        raise IdentifyError(
            f"{path}: needs LOCAL_POSITION_NED + ATTITUDE and commands (ours, or the "
            f"autopilot's ATTITUDE_TARGET): {len(ours)} controlled samples, "
            f"{len(targets)} ATTITUDE_TARGET, {len(obs_all)} samples with attitude"
        )
    tt = np.array([t for t, _, _ in targets], dtype=float) * 1e-3
    ts = np.array([o.t_s for o in obs_all])
    # The target in force at each sample: the latest one not after it (zero-order hold).
    k = np.clip(np.searchsorted(tt, ts, side="right") - 1, 0, len(targets) - 1)
    keep = ts >= tt[0]
    obs_kept = [o for o, ok in zip(obs_all, keep, strict=True) if ok]
    thrust = np.array([targets[i][1] for i in k[keep]])
    rates = np.array([targets[i][2] for i in k[keep]])
    return _data(obs_kept, thrust, rates, "attitude_target")


def _data(obs: list[Observation], thrust: np.ndarray, rates: np.ndarray, source: str) -> FlightData:
    def vec(name: str) -> np.ndarray:
        return np.array([np.asarray(getattr(o, name), dtype=float) for o in obs])

    vel = np.array(
        [o.vel_ned_m_s if o.vel_ned_m_s is not None else np.full(3, np.nan) for o in obs]
    )
    rates_meas = np.array(
        [o.rates_frd_rad_s if o.rates_frd_rad_s is not None else np.full(3, np.nan) for o in obs]
    )
    return FlightData(
        t_s=vec("t_s").reshape(-1),
        rates_frd_rad_s=rates_meas,
        vel_ned_m_s=vel,
        euler_rad=vec("euler_rad"),
        cmd_thrust=np.asarray(thrust, dtype=float),
        cmd_rates_frd_rad_s=np.asarray(rates, dtype=float).reshape(-1, 3),
        source=source,
        pos_ned_m=vec("pos_ned_m"),
    )


def body_z_ned(euler_rad: np.ndarray) -> np.ndarray:
    """Body z axis in NED (T, 3) from ZYX Euler angles (T, 3) rad: the third column of R."""
    r, p, y = euler_rad[:, 0], euler_rad[:, 1], euler_rad[:, 2]
    sr, cr, sp, cp, sy, cy = np.sin(r), np.cos(r), np.sin(p), np.cos(p), np.sin(y), np.cos(y)
    return np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)


@dataclass(frozen=True)
class _Windows:
    """Window starts (W,) and steps per window n: sample k of window w is start[w] + k."""

    start: np.ndarray
    n: int


def _windows(t_s: np.ndarray, window_s: float, ok: np.ndarray) -> _Windows:
    dt = np.diff(t_s)
    med = float(np.median(dt)) if dt.size else 0.0
    if med <= 0:
        raise IdentifyError("sample times do not increase")
    n = max(3, round(window_s / med) + 1)
    starts = []
    gap = np.concatenate([dt > 3.0 * med, [False]])
    i = 0
    while i + n <= t_s.size:
        seg = slice(i, i + n)
        if ok[seg].all() and not gap[i : i + n - 1].any():
            starts.append(i)
            i += n - 1
        else:
            i += 1
    if not starts:
        raise IdentifyError(f"no stretch of {window_s:g} s without gaps or missing fields")
    return _Windows(np.asarray(starts), n)


LIFTOFF_CLIMB_M = 0.3


def _airborne(d: FlightData) -> np.ndarray:
    """(T,) False before the vehicle first moves LIFTOFF_CLIMB_M away from its first altitude:
    a flight that starts on the ground has thrust that accelerates nothing until it lifts off."""
    n = d.t_s.size
    pos = d.pos_ned_m
    if pos is None:
        return np.ones(n, dtype=bool)
    moved = np.abs(pos[:, 2] - pos[0, 2]) > LIFTOFF_CLIMB_M
    out = np.ones(n, dtype=bool)
    if moved.any():
        out[: int(np.argmax(moved))] = False
    return out


class _Model:
    """Residuals of the windowed simulation for a parameter vector (PARAMS order)."""

    def __init__(self, d: FlightData, window_s: float, gravity_m_s2: float) -> None:
        self.d = d
        self.g = gravity_m_s2
        ok = np.all(np.isfinite(d.rates_frd_rad_s), axis=1) & np.all(
            np.isfinite(d.vel_ned_m_s), axis=1
        )
        ok &= _airborne(d)
        self.win = _windows(d.t_s, window_s, ok)
        idx = self.win.start[:, None] + np.arange(self.win.n)[None, :]  # (W, n)
        self.idx = idx
        self.t = d.t_s[idx]
        self.dt = np.diff(self.t, axis=1)  # (W, n-1)
        self.zb = body_z_ned(d.euler_rad)[idx]  # (W, n, 3)
        self.rate_meas = d.rates_frd_rad_s[idx]
        self.vel_meas = d.vel_ned_m_s[idx]
        rate_scale = np.std(self.rate_meas.reshape(-1, 3), axis=0)
        vel_scale = np.std(np.diff(self.vel_meas, axis=1).reshape(-1, 3), axis=0) * self.win.n
        self.scale = np.concatenate(
            [np.maximum(rate_scale, 1e-3), np.maximum(vel_scale, 1e-3)]
        )  # (6,) per channel

    def _cmd(self, latency_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The commands at t - L on the window grid: (thrust (W, n), rates (W, n, 3))."""
        d = self.d
        ts = self.t - latency_s
        thrust = np.interp(ts, d.t_s, d.cmd_thrust)
        rates = np.stack([np.interp(ts, d.t_s, d.cmd_rates_frd_rad_s[:, i]) for i in range(3)], 2)
        return thrust, rates

    def simulate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Simulated (rates (W, n, 3), velocities (W, n, 3)) from each window's first sample."""
        h, tau, kh, kv, lat = x[0], x[1:4], x[4], x[5], x[6]
        thrust, rates_cmd = self._cmd(lat)
        k = np.array([kh, kh, kv])
        n = self.win.n
        om = np.empty_like(self.rate_meas)
        vel = np.empty_like(self.vel_meas)
        om[:, 0] = self.rate_meas[:, 0]
        vel[:, 0] = self.vel_meas[:, 0]
        g_over_h = self.g / h
        ez = np.array([0.0, 0.0, self.g])
        for j in range(n - 1):
            dt = self.dt[:, j : j + 1]
            lag = 1.0 - np.exp(-dt / tau)
            # Rates: exact first order over the step for the command held over it.
            om[:, j + 1] = om[:, j] + (rates_cmd[:, j] - om[:, j]) * lag
            # Velocity: trapezoid of the acceleration at both ends (measured attitude).
            a0 = -g_over_h * thrust[:, j : j + 1] * self.zb[:, j] + ez - k * vel[:, j]
            v_pred = vel[:, j] + a0 * dt
            a1 = -g_over_h * thrust[:, j : j + 1] * self.zb[:, j + 1] + ez - k * v_pred
            vel[:, j + 1] = vel[:, j] + 0.5 * (a0 + a1) * dt
        return om, vel

    def errors(self, x: np.ndarray) -> np.ndarray:
        """(W, n-1, 6): simulated minus measured, rates then velocities, per channel units."""
        om, vel = self.simulate(x)
        e = np.concatenate([om - self.rate_meas, vel - self.vel_meas], axis=2)
        return e[:, 1:]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return (self.errors(x) / self.scale).reshape(-1)


def identify(
    d: FlightData,
    window_s: float = 0.5,
    gravity_m_s2: float = GRAVITY_M_S2,
    x0: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Fit:
    """Least-squares fit of PARAMS to the flight; see the module docstring.

    progress(done, total): model evaluations against the budget (scipy's default of 100 per
    parameter for each start); each finished start completes its share."""
    from scipy.optimize import least_squares

    if d.t_s.size < 50:
        raise IdentifyError(f"only {d.t_s.size} samples: need at least 50")
    model = _Model(d, window_s, gravity_m_s2)
    start = np.array([0.5, 0.05, 0.05, 0.1, 0.5, 0.5, 0.02]) if x0 is None else np.asarray(x0)
    # Hover thrust: the mean commanded thrust is a good start (the vehicle roughly held).
    if x0 is None:
        start[0] = float(np.clip(np.mean(d.cmd_thrust), LOWER[0] + 0.01, UPPER[0] - 0.01))
    best = None
    starts = (start[6],) if x0 is not None else (0.0, 0.03, 0.08)
    budget = 100 * start.size  # least_squares' max_nfev for "trf" when none is given
    for i, lat0 in enumerate(starts):
        s = start.copy()
        s[6] = lat0
        calls = [0]

        def residuals(x: np.ndarray, i: int = i, calls: list[int] = calls) -> np.ndarray:
            calls[0] += 1
            if progress is not None:
                progress(i * budget + min(calls[0], budget - 1), len(starts) * budget)
            return model.residuals(x)

        res = least_squares(residuals, s, bounds=(LOWER, UPPER), x_scale="jac")
        if progress is not None:
            progress((i + 1) * budget, len(starts) * budget)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    x = best.x
    r = best.fun
    dof = max(1, r.size - x.size)
    s2 = float(r @ r) / dof
    jac = best.jac
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(x.size, np.inf)
    err = model.errors(x).reshape(-1, 6)
    rms = np.sqrt(np.mean(err**2, axis=0))
    return Fit(
        values={k: float(v) for k, v in zip(PARAMS, x, strict=True)},
        std={k: float(v) for k, v in zip(PARAMS, std, strict=True)},
        residual_rms={c: float(v) for c, v in zip(CHANNELS, rms, strict=True)},
        samples=int(model.idx.size),
        windows=int(model.win.start.size),
        source=d.source,
        success=bool(best.success),
        message=str(best.message),
        extra={"window_s": window_s, "t_span_s": float(d.t_s[-1] - d.t_s[0])},
    )


def profile_config(base: Config, fit: Fit) -> Config:
    """``base`` with the fitted vehicle: hover thrust (via the thrust constant), the rate-loop
    time constant and the drag K = k m. The model has one time constant and no latency, so its
    first-order loop carries both: the mean of roll and pitch plus the latency (on real
    autopilots this flew better than the time constant alone, docs/controllers.md)."""
    from offboard.model.params import thrust_coeff_for_hover

    v = base.vehicle
    val = fit.values
    m = v.mass_kg
    vehicle = dataclasses.replace(
        v,
        thrust_coeff_n_s2=thrust_coeff_for_hover(
            m, v.gravity_m_s2, v.max_rotor_speed_rad_s, val["hover_thrust"]
        ),
        rate_time_constant_s=0.5 * (val["tau_roll_s"] + val["tau_pitch_s"]) + val["latency_s"],
        drag_n_s_m=(val["drag_h_1_s"] * m, val["drag_h_1_s"] * m, val["drag_v_1_s"] * m),
    )
    return dataclasses.replace(base, vehicle=vehicle)


def profile_toml(cfg: Config, fit: Fit, origin: str) -> str:
    """A profile file: the header says where it comes from and the fit; [vehicle] gives
    hover_thrust (not thrust_coeff_n_s2), so that a changed mass keeps the measured hover."""
    lines = [f"# Identified by `offboard identify` from {origin}"]
    lines.append(f"# {fit.samples} samples in {fit.windows} windows, commands: {fit.source}")
    for k, u in zip(PARAMS, UNITS, strict=True):
        lines.append(f"#   {k} = {fit.values[k]:.4g} +- {fit.std[k]:.2g} {u}".rstrip())
    rms = ", ".join(f"{c} {fit.residual_rms[c]:.3g}" for c in CHANNELS)
    lines.append(f"# residual RMS: {rms}")
    lines.append(
        "# rate_time_constant_s = mean(tau_roll_s, tau_pitch_s) + latency_s: the model has no "
        "latency"
    )
    body = to_toml(cfg)
    hover = fit.values["hover_thrust"]
    out = []
    section = ""
    for line in body.splitlines():
        if line.startswith("["):
            section = line
        if section == "[vehicle]" and line.startswith("thrust_coeff_n_s2 ="):
            out.append(f"hover_thrust = {hover!r}")
            continue
        out.append(line)
    return "\n".join(lines) + "\n" + "\n".join(out) + "\n"


def compare_rows(fit: Fit, cfg: Config) -> list[tuple[str, float, float, float]]:
    """(name, profile value, identified value, std) for the parameters a profile holds."""
    v = cfg.vehicle
    m = v.mass_kg
    f, s = fit.values, fit.std
    return [
        ("hover_thrust", v.hover_thrust, f["hover_thrust"], s["hover_thrust"]),
        ("rate_time_constant_s (roll)", v.rate_time_constant_s, f["tau_roll_s"], s["tau_roll_s"]),
        (
            "rate_time_constant_s (pitch)",
            v.rate_time_constant_s,
            f["tau_pitch_s"],
            s["tau_pitch_s"],
        ),
        ("rate_time_constant_s (yaw)", v.rate_time_constant_s, f["tau_yaw_s"], s["tau_yaw_s"]),
        ("drag K/m horizontal 1/s", v.drag_n_s_m[0] / m, f["drag_h_1_s"], s["drag_h_1_s"]),
        ("drag K/m vertical 1/s", v.drag_n_s_m[2] / m, f["drag_v_1_s"], s["drag_v_1_s"]),
        ("latency_s", math.nan, f["latency_s"], s["latency_s"]),
    ]


def config_json(cfg: Config) -> dict[str, Any]:
    return config_to_dict(cfg)


class Excitation:
    """A CommandSource for identification flights: ``base``'s command (a PID holding the
    target) plus doublets on thrust and on each body rate in turn, so that every channel is
    excited while the vehicle stays near the target.

    Every ``period_s`` of vehicle time one channel (thrust, p, q, r cyclically) gets +a for
    half a period and -a for the other half, a = ``amplitude`` (thrust, p, q, r); between the
    doublets ``quiet_s`` of the base command alone. Deterministic: no randomness.
    """

    def __init__(
        self,
        base: CommandSource,
        max_rate_rad_s: tuple[float, float, float],
        amplitude: tuple[float, float, float, float] | None = None,
        period_s: float = 0.6,
        quiet_s: float = 1.0,
    ) -> None:
        self.base = base
        rates = np.asarray(max_rate_rad_s, dtype=float)
        if amplitude is None:
            amplitude = (0.08, 0.6 * rates[0], 0.6 * rates[1], 0.6 * rates[2])
        self.amplitude = np.asarray(amplitude, dtype=float)
        self.period_s = float(period_s)
        self.quiet_s = float(quiet_s)
        self.t0: float | None = None

    def offset(self, t_s: float) -> np.ndarray:
        """(4,) the excitation added at vehicle time t_s: [thrust, p, q, r]."""
        if self.t0 is None:
            self.t0 = t_s
        cycle = self.period_s + self.quiet_s
        k, phase = divmod(t_s - self.t0, cycle)
        out = np.zeros(4)
        if phase < self.period_s:
            ch = int(k) % 4
            out[ch] = self.amplitude[ch] * (1.0 if phase < 0.5 * self.period_s else -1.0)
        return out

    def update(self, obs: Observation) -> Command:
        cmd = self.base.update(obs)
        off = self.offset(obs.t_s)
        return Command(cmd.t_s, cmd.thrust + off[0], np.asarray(cmd.rates_frd_rad_s) + off[1:])

    def hover_command(self, t_s: float) -> Command:
        return self.base.hover_command(t_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.base, name)
