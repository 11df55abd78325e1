"""Configuration: frozen dataclasses with the paper's values as defaults, loadable from TOML.

A TOML file mirrors the dataclasses: top-level ``dt_s``, ``controller`` and ``backend``, and the
tables ``[vehicle]``, ``[noise]``, ``[filter]``, ``[planner]``, ``[improved]``, ``[pid]``,
``[link]`` and ``[latency]``. Any key may be left out (the default stays); an unknown key is an
error that names it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.model.params import VehicleParams, thrust_coeff_for_hover

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]

RESAMPLING_SCHEMES = ("systematic", "stratified", "multinomial")
CONTROLLERS = ("paper", "improved", "pid")
BACKENDS = ("numba", "numpy")
LATENCY_MODES = ("off", "fixed", "measured")
"""How the controller treats the latency from a sample to the command that answers it acting."""
"""Array backends of the particle step: the compiled kernel, or the numpy reference."""
PAPER_TARGET_NED_M = (20.0, 0.0, -5.0)
"""The paper's target (20, 0, 5) z-up, in local NED m."""
REACH_RADIUS_M = 0.5
REACH_HOLD_S = 1.0
"""A flight reached its target when it came within REACH_RADIUS_M and stayed REACH_HOLD_S."""


class ConfigError(ValueError):
    """A configuration value or file that cannot be used; the message names the key."""


@dataclass(frozen=True)
class NoiseParams:
    """The paper's noise of the simulated world (truth), sec. IV-A.

    process_var: Sigma_v, variances of the system noise xi on [a_n, a_e, a_d] (m/s^2)^2 and
    [alpha_x, alpha_y, alpha_z] (rad/s^2)^2, per step of dt_s.
    measurement_var: Sigma_w, variances of the measurement noise eta on position [n, e, d] m^2
    and attitude [roll, pitch, yaw] rad^2.
    The paper's planar values (x, z non-zero) are extended to the east axis, see docs/paper.md.
    """

    process_var: Vec6 = (0.03, 0.03, 0.03, 0.0, 0.0, 0.0)
    measurement_var: Vec6 = (0.001, 0.001, 0.001, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class FilterParams:
    """Particle filter (eq. 17-20)."""

    particles: int = 20  # M
    resample_threshold: float = 0.5  # N_T as a fraction of M
    resampling: str = "systematic"
    # The filter's own model of the noise; defaults follow Sigma_v, Sigma_w plus what the paper
    # leaves at zero (angular process noise, attitude and rate measurement), see docs/paper.md.
    process_var: Vec6 = (10.0, 10.0, 10.0, 30.0, 30.0, 30.0)
    position_var: Vec3 = (0.001, 0.001, 0.001)  # m^2
    attitude_var: Vec3 = (1e-3, 1e-3, 1e-3)  # rad^2, used when the attitude is measured
    rate_var: Vec3 = (1e-2, 1e-2, 1e-2)  # (rad/s)^2, used when body rates are measured
    init_pos_std_m: float = 0.03
    init_vel_std_m_s: float = 0.1
    init_att_std_rad: float = 0.02
    init_rate_std_rad_s: float = 0.02
    max_gap_s: float = 5.0  # a longer gap between samples re-initializes the filter
    regularization: float = 0.2  # Liu-West kernel width h after resampling (0: plain bootstrap)
    reinit_sigma: float = 30.0  # re-initialize when every particle is this many sigma off
    # Std (m/s, each NED axis) of the reported velocity (LOCAL_POSITION_NED vx, vy, vz) as a
    # measurement of the particles' velocity; 0: not used (the paper's filter: position and
    # attitude only). A sample without a finite reported velocity is weighed without it.
    velocity_std_m_s: float = 0.0


@dataclass(frozen=True)
class PlannerParams:
    """PF-MPC planner (eq. 21-29)."""

    horizon: int = 40  # N_P
    # Sigma_u over the paper's input [a_x, a_y, a_z, alpha_x, alpha_y, alpha_z]; mapped onto
    # (thrust, p, q, r) as documented in docs/paper.md.
    input_var: Vec6 = (10.5, 10.5, 10.5, 6.0, 6.0, 0.0)
    lam: float = 0.46  # lambda of eq. 29
    sigma_d2: float = 0.03  # sigma_d^2 of eq. 28
    reference_ts_m: float = 3.0  # T_s of eq. 27, metres of horizontal progress
    # T_s is shortened to this fraction of the horizontal distance to the target when that
    # distance is short, so that vertical targets have a reference (inf: the paper's eq. 27).
    reference_ts_max_fraction: float = 1.0 / 3.0
    # Closer than this horizontally, the reference is the target point itself (0: never).
    reference_min_horizontal_m: float = 1.0
    resample_threshold: float = 0.5  # N-bar_T as a fraction of M
    resampling: str = "systematic"
    process_noise: bool = True  # eq. 23 predicts with the system noise xi


@dataclass(frozen=True)
class ImprovedParams:
    """The improved PF-MPC (docs/controllers.md): same filter, cost of eq. 29, but a longer
    prediction step, smooth noise around the previous plan shifted in time, and the inputs
    averaged with weights exp(-cost / temperature) instead of taking one particle."""

    step_s: float = 0.05  # prediction step; horizon = planner.horizon * step_s
    temperature: float = 0.3  # in units of the eq. 29 cost
    # Cost units per m/s of each rollout's speed at the end of the horizon, added to eq. 29
    # for the weights only (0: eq. 29 alone, the paper's cost; docs/controllers.md).
    terminal_speed_weight: float = 0.0
    noise_std: tuple[float, float, float, float] = (0.05, 0.2, 0.2, 0.02)  # thrust, p, q, r
    noise_smoothing: float = 0.9  # AR(1) coefficient of the noise along the horizon
    process_noise: bool = False  # roll out with xi (eq. 23); off: the filter cloud carries it
    # Offset-free MPC: an unmodelled acceleration estimated from the filter (0: off), its cap.
    disturbance_time_constant_s: float = 1.0
    disturbance_max_m_s2: float = 8.0
    warm_start: bool = True  # perturb the previous plan shifted in time (off: hover)
    averaging: bool = True  # MPPI average of the sequences (off: the lowest-cost sequence)
    # sin/cos of the rollouts' model step on the numpy backend (offboard.model.dynamics.TRIGS):
    # "poly" (rotations.sincos, within 1 ulp of libm's) or "libm" (np.sin; what flights recorded
    # before offboard 0.2.0 ran: DEFAULT_CHANGES). The numba kernels use fma_kernel.sincos for
    # both: there the key changes nothing.
    rollout_trig: str = "poly"


@dataclass(frozen=True)
class PidParams:
    """Cascaded PID baseline (docs/controllers.md): position -> velocity -> acceleration ->
    attitude and collective thrust -> body rates, as PX4's multicopter position and attitude
    controllers; PX4 parameter names, and PX4's default where ours differs, in the comments.
    Gains per axis (north/east, down). Defaults tuned by tools/tune_pid.py on seeds 100-102."""

    pos_gain: tuple[float, float] = (0.6, 1.0)  # 1/s, MPC_XY_P (PX4 0.95), MPC_Z_P (1.0)
    vel_max_m_s: float = 3.0  # horizontal speed limit, MPC_XY_VEL_MAX
    vel_up_max_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    vel_down_max_m_s: float = 1.0  # MPC_Z_VEL_MAX_DN
    vel_p: tuple[float, float] = (5.0, 6.0)  # 1/s, MPC_XY_VEL_P_ACC (1.8), MPC_Z_VEL_P_ACC (4)
    vel_i: tuple[float, float] = (2.0, 2.0)  # 1/s^2, MPC_XY_VEL_I_ACC (0.4), MPC_Z_VEL_I_ACC (2)
    vel_d: tuple[float, float] = (0.2, 0.0)  # -, MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC
    vel_d_time_constant_s: float = 0.1  # low-pass of the velocity derivative
    integrator_limit_m_s2: float = 8.0  # per axis, anti-windup (the wind needs 7)
    drag_feedforward: bool = True  # add the model's drag K v / m to the acceleration setpoint
    tilt_max_rad: float = 0.785  # MPC_TILTMAX_AIR (45 deg)
    thrust_min: float = 0.12  # MPC_THR_MIN
    thrust_max: float = 1.0  # MPC_THR_MAX
    att_gain: tuple[float, float, float] = (3.0, 3.0, 1.5)  # 1/s, MC_ROLL_P, MC_PITCH_P (6.5),
    # MC_YAW_P (2.8): PX4's gains saturate this airframe's 0.4 rad/s rate limits
    yaw_rad: float = 0.0  # heading held, rad


@dataclass(frozen=True)
class LinkParams:
    """What ``offboard fly`` asks of the autopilot's link (docs/flying.md)."""

    # LOCAL_POSITION_NED and ATTITUDE rate asked with SET_MESSAGE_INTERVAL, Hz (0: 1 / dt_s).
    telemetry_rate_hz: float = 0.0
    # Warn when the autopilot's hover parameter (MPC_THR_HOVER, MOT_THST_HOVER) differs from
    # vehicle.hover_thrust by more than this (normalized thrust).
    hover_warn_delta: float = 0.05


@dataclass(frozen=True)
class LatencyParams:
    """The latency from a telemetry sample's time (time_boot_ms) to the moment the command
    answering it acts on the vehicle: downlink, our step, uplink and the autopilot's own delay
    (docs/controllers.md, "Latency"). The controller predicts its estimate over this latency
    with the commands already sent, and the filter applies each command that much later.

    mode: "off" (none modelled), "fixed" (latency_s), "measured" (estimated in flight from the
    body-rate response to the commands sent, latency_s its prior until window_s of data).
    Estimates below min_s count as no latency, so a link without latency flies as with "off".
    """

    mode: str = "measured"
    latency_s: float = 0.0  # s, the fixed value or the measured mode's prior
    max_s: float = 0.3  # s, the longest latency considered
    min_s: float = 0.03  # s, shorter estimates are treated as 0
    window_s: float = 2.0  # s, forgetting time constant of the measured estimate


@dataclass(frozen=True)
class Config:
    """Everything the controller and the headless simulation need."""

    dt_s: float = 0.01  # Delta, the model's sampling time
    controller: str = "improved"  # "paper" (sec. III as written), "improved" or "pid"
    # "numba": the compiled particle step (offboard/model/kernel.py); "numpy": the reference.
    # Bit-identical commands either way; pid flies no particle step and never loads numba.
    backend: str = "numba"
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    filter: FilterParams = field(default_factory=FilterParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    improved: ImprovedParams = field(default_factory=ImprovedParams)
    pid: PidParams = field(default_factory=PidParams)
    link: LinkParams = field(default_factory=LinkParams)
    latency: LatencyParams = field(default_factory=LatencyParams)

    def __post_init__(self) -> None:
        _check_positive("dt_s", self.dt_s)
        _check_latency(self.latency)
        rate = self.link.telemetry_rate_hz
        if not (math.isfinite(rate) and rate >= 0):
            raise ConfigError(
                f"link.telemetry_rate_hz must be a non-negative number (0: 1 / dt_s), got {rate}"
            )
        if not (math.isfinite(self.link.hover_warn_delta) and self.link.hover_warn_delta >= 0):
            raise ConfigError(
                "link.hover_warn_delta must be a non-negative number, "
                f"got {self.link.hover_warn_delta}"
            )
        if self.controller not in CONTROLLERS:
            raise ConfigError(
                f"controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}"
            )
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        im = self.improved
        _check_positive("improved.step_s", im.step_s)
        if im.rollout_trig not in ("libm", "poly"):
            raise ConfigError(
                f"improved.rollout_trig must be one of libm, poly, got {im.rollout_trig!r}"
            )
        _check_positive("improved.temperature", im.temperature)
        if not (math.isfinite(im.terminal_speed_weight) and im.terminal_speed_weight >= 0):
            raise ConfigError(
                "improved.terminal_speed_weight must be a non-negative number (cost units per "
                f"m/s, 0: eq. 29 alone), got {im.terminal_speed_weight}"
            )
        _check_positive("improved.disturbance_max_m_s2", im.disturbance_max_m_s2)
        if not (
            math.isfinite(im.disturbance_time_constant_s) and im.disturbance_time_constant_s >= 0
        ):
            raise ConfigError(
                "improved.disturbance_time_constant_s must be a non-negative "
                f"number (0: off), got {im.disturbance_time_constant_s}"
            )
        if not 0.0 <= im.noise_smoothing < 1.0:
            raise ConfigError(
                f"improved.noise_smoothing must be within [0, 1), got {im.noise_smoothing}"
            )
        if not all(math.isfinite(v) and v >= 0 for v in im.noise_std):
            raise ConfigError(
                f"improved.noise_std must be non-negative numbers, got {im.noise_std}"
            )
        _check_pid(self.pid)
        f, pl = self.filter, self.planner
        if f.particles < 1:
            raise ConfigError(f"filter.particles must be at least 1, got {f.particles}")
        if pl.horizon < 1:
            raise ConfigError(f"planner.horizon must be at least 1, got {pl.horizon}")
        from offboard import resources  # imports this module: loaded only once Config is used

        resources.check_controller(self)  # refuse a controller that would not fit in memory
        for name, scheme in (
            ("filter.resampling", f.resampling),
            ("planner.resampling", pl.resampling),
        ):
            if scheme not in RESAMPLING_SCHEMES:
                raise ConfigError(
                    f"{name} must be one of {', '.join(RESAMPLING_SCHEMES)}, got {scheme!r}"
                )
        for name, value in (
            ("filter.resample_threshold", f.resample_threshold),
            ("planner.resample_threshold", pl.resample_threshold),
            ("planner.lam", pl.lam),
        ):
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name} must be within [0, 1], got {value}")
        _check_positive("planner.sigma_d2", pl.sigma_d2)
        _check_positive("planner.reference_ts_m", pl.reference_ts_m)
        _check_positive(
            "planner.reference_ts_max_fraction", pl.reference_ts_max_fraction, allow_inf=True
        )
        _check_positive("filter.max_gap_s", f.max_gap_s, allow_inf=True)
        _check_positive("filter.reinit_sigma", f.reinit_sigma, allow_inf=True)
        if not (math.isfinite(f.velocity_std_m_s) and f.velocity_std_m_s >= 0):
            raise ConfigError(
                f"filter.velocity_std_m_s must be a non-negative number (m/s, 0: not used), "
                f"got {f.velocity_std_m_s}"
            )
        if not 0.0 <= f.regularization < 1.0:
            raise ConfigError(
                f"filter.regularization must be within [0, 1), got {f.regularization}"
            )
        for name, values in (
            ("noise.process_var", self.noise.process_var),
            ("noise.measurement_var", self.noise.measurement_var),
            ("filter.process_var", f.process_var),
            ("planner.input_var", pl.input_var),
        ):
            if not all(math.isfinite(v) and v >= 0 for v in values):
                raise ConfigError(f"{name} must be non-negative numbers, got {values}")
        for name, triple in (
            ("filter.position_var", f.position_var),
            ("filter.attitude_var", f.attitude_var),
            ("filter.rate_var", f.rate_var),
        ):
            if not all(math.isfinite(v) and v > 0 for v in triple):
                raise ConfigError(f"{name} must be positive numbers, got {triple}")


def _check_latency(lat: LatencyParams) -> None:
    if lat.mode not in LATENCY_MODES:
        raise ConfigError(
            f"latency.mode must be one of {', '.join(LATENCY_MODES)}, got {lat.mode!r}"
        )
    for name in ("latency_s", "min_s"):
        value = getattr(lat, name)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"latency.{name} must be a non-negative number (s), got {value}")
    _check_positive("latency.max_s", lat.max_s)
    _check_positive("latency.window_s", lat.window_s)
    if lat.max_s > 2.0:
        raise ConfigError(f"latency.max_s must be at most 2 s, got {lat.max_s}")
    if lat.latency_s > lat.max_s:
        raise ConfigError(
            f"latency.latency_s ({lat.latency_s}) must not exceed latency.max_s ({lat.max_s})"
        )


def _check_pid(pid: PidParams) -> None:
    for name in ("pos_gain", "vel_p", "vel_i", "vel_d", "att_gain"):
        values = getattr(pid, name)
        if not all(math.isfinite(v) and v >= 0 for v in values):
            raise ConfigError(f"pid.{name} must be non-negative numbers, got {values}")
    for name in (
        "vel_max_m_s",
        "vel_up_max_m_s",
        "vel_down_max_m_s",
        "vel_d_time_constant_s",
        "integrator_limit_m_s2",
    ):
        _check_positive(f"pid.{name}", getattr(pid, name))
    if not 0.0 < pid.tilt_max_rad < 0.5 * math.pi:
        raise ConfigError(f"pid.tilt_max_rad must be within (0, pi/2), got {pid.tilt_max_rad}")
    if not 0.0 <= pid.thrust_min < pid.thrust_max <= 1.0:
        raise ConfigError(
            f"pid.thrust_min and pid.thrust_max must satisfy 0 <= min < max <= 1, "
            f"got {pid.thrust_min}, {pid.thrust_max}"
        )
    if not math.isfinite(pid.yaw_rad):
        raise ConfigError(f"pid.yaw_rad must be a number, got {pid.yaw_rad}")


def _check_positive(name: str, value: float, allow_inf: bool = False) -> None:
    ok = value > 0 and (math.isfinite(value) or (allow_inf and value == math.inf))
    if not ok:
        raise ConfigError(f"{name} must be a positive number, got {value}")


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file as nested dicts; raises ConfigError with a one-line reason.

    The file must be a regular file (not a FIFO, device or directory) of at most
    ``resources.MAX_TEXT_INPUT_BYTES``; a document nested too deeply for the parser is refused.
    """
    from offboard import resources

    p = Path(path)
    if not os.path.lexists(p):
        raise ConfigError(f"config file not found: {p}")
    try:
        raw = resources.read_input_bytes(p, "config file", resources.MAX_TEXT_INPUT_BYTES)
    except resources.InputFileError as exc:
        raise ConfigError(f"config file {exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"cannot read config file {p}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"config file {p} is not valid TOML: nested too deeply") from None
    return data


def load_config(path: str | Path, base: Config | None = None) -> Config:
    """Read a TOML file into a Config over ``base`` (default: the paper's); raises ConfigError
    with a one-line reason."""
    return config_from_dict(read_toml(path), base)


def config_from_dict(data: dict[str, Any], base: Config | None = None) -> Config:
    """Build a Config from nested dicts (as TOML gives), over ``base`` (default: the paper's).

    ``[vehicle] hover_thrust`` (normalized 0..1) is an input, not a field: it sets
    ``vehicle.thrust_coeff_n_s2`` = m g / (4 hover s_max^2) from the mass, gravity and maximum
    rotor speed of the same table (or of ``base``); giving both keys is an error.
    """
    base = base or Config()
    vehicle = data.get("vehicle") if isinstance(data, dict) else None
    if isinstance(vehicle, dict) and "hover_thrust" in vehicle:
        data = {**data, "vehicle": _hover_to_thrust_coeff(vehicle, base.vehicle)}
    return _build(Config, data, base, "")


DEFAULT_CHANGES: tuple[tuple[str, str, Any], ...] = (("0.2.0", "improved.rollout_trig", "libm"),)
"""(version, key, old value): from that version of offboard on, the key's default is today's;
a flight recorded by an older version ran the old value."""


def _version_tuple(version: str) -> tuple[int, ...] | None:
    parts = version.split(".")
    return tuple(int(p) for p in parts) if all(p.isdigit() for p in parts) else None


def config_from_record(data: dict[str, Any], version: str | None = None) -> Config:
    """config_from_dict for the configuration a flight recorded (run.json, or ``{}`` for a log
    with only its banner) by offboard ``version`` (None: unknown): a key the record lacks takes
    the value it had when the flight flew, the old value of DEFAULT_CHANGES where the version
    predates the change or is unknown, so a replay runs what flew."""
    if not isinstance(data, dict):
        return config_from_dict(data)
    recorded = _version_tuple(version) if version is not None else None
    data = dict(data)
    for since, dotted, old in DEFAULT_CHANGES:
        changed = _version_tuple(since)
        if recorded is not None and changed is not None and recorded >= changed:
            continue
        section, key = dotted.split(".")
        table = data.get(section, {})
        if isinstance(table, dict) and key not in table:
            data[section] = {**table, key: old}
    return config_from_dict(data)


def gives_hover_thrust(data: dict[str, Any]) -> bool:
    """Whether a TOML table sets the model's thrust scale ([vehicle] hover_thrust or
    thrust_coeff_n_s2)."""
    vehicle = data.get("vehicle")
    return isinstance(vehicle, dict) and bool({"hover_thrust", "thrust_coeff_n_s2"} & set(vehicle))


def _hover_to_thrust_coeff(vehicle: dict[str, Any], base: VehicleParams) -> dict[str, Any]:
    if "thrust_coeff_n_s2" in vehicle:
        raise ConfigError(
            "give vehicle.hover_thrust or vehicle.thrust_coeff_n_s2, not both "
            "(hover_thrust determines the thrust constant)"
        )
    out = dict(vehicle)
    hover = _coerce("vehicle.hover_thrust", float, out.pop("hover_thrust"))
    known = {"mass_kg", "gravity_m_s2", "max_rotor_speed_rad_s"}
    vals = {k: _coerce(f"vehicle.{k}", float, out.get(k, getattr(base, k))) for k in known}
    try:
        out["thrust_coeff_n_s2"] = thrust_coeff_for_hover(
            vals["mass_kg"], vals["gravity_m_s2"], vals["max_rotor_speed_rad_s"], hover
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return out


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """The inverse of config_from_dict: nested dicts of plain values (TOML/JSON-ready)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = config_to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def to_toml(cfg: Config) -> str:
    """Serialize a Config as TOML that load_config reads back to an equal Config."""
    data = config_to_dict(cfg)
    lines = [f"{k} = {_toml_value(data.pop(k))}" for k in ("dt_s", "controller", "backend")]
    for section, values in data.items():
        lines.append(f"\n[{section}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in values.items())
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    return str(v)


def _build(cls: type, data: Any, base: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            where = f" in [{prefix.rstrip('.')}]" if prefix else ""
            raise ConfigError(f"unknown config key '{prefix}{key}'{where}")
    changes: dict[str, Any] = {}
    for key, raw in data.items():
        name = prefix + key
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _build(type(current), raw, current, name + ".")
        else:
            changes[key] = _coerce(name, hints[key], raw)
    try:
        return dataclasses.replace(base, **changes)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from None


def _coerce(name: str, hint: Any, raw: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(raw, list | tuple) or len(raw) != len(args):
            raise ConfigError(f"{name} must be a list of {len(args)} numbers, got {raw!r}")
        return tuple(
            _coerce(f"{name}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, raw, strict=True))
        )
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{name}: unsupported type")
    if hint is bool:
        if not isinstance(raw, bool):
            raise ConfigError(f"{name} must be true or false, got {raw!r}")
        return raw
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(f"{name} must be an integer, got {raw!r}")
        return raw
    if hint is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ConfigError(f"{name} must be a number, got {raw!r}")
        value = float(raw)
        if math.isnan(value):
            raise ConfigError(f"{name} must be a number, got nan")
        return value
    if hint is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{name} must be a string, got {raw!r}")
        return raw
    raise ConfigError(f"{name}: unsupported type {hint}")


def with_overrides(cfg: Config, **paths: Any) -> Config:
    """Replace dotted keys, e.g. with_overrides(cfg, **{"filter.particles": 100})."""
    data: dict[str, Any] = {}
    for path, value in paths.items():
        node = data
        parts = path.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = list(value) if isinstance(value, tuple) else value
    return config_from_dict(data, cfg)
