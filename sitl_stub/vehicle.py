"""The stub vehicle on a simulated clock: physics + inner loops + autopilot + sensors + streams.

No sockets and no wall clock: ``handle(msg)`` takes a decoded MAVLink message and returns the
replies; ``step()`` advances one physics step (integer microseconds) and returns the messages due
then. The server owns the wire and decides when to call ``step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard.config import Config
from offboard.protocol import ids, type_mask
from offboard.protocol.dialect import mavlink as mavlink2
from sitl_stub import autopilot as ap
from sitl_stub.flight import PositionController, RatePID, attitude_rates
from sitl_stub.physics import Plant, mix_prioritized
from sitl_stub.sensors import Environment, Sensors

SYSTEM_ID = 1
COMPONENT_ID = 1

# Message ids the vehicle can stream or send on request.
HEARTBEAT = ids.MSG_HEARTBEAT
SYS_STATUS = ids.MSG_SYS_STATUS
SYSTEM_TIME = ids.MSG_SYSTEM_TIME
ATTITUDE = ids.MSG_ATTITUDE
ATTITUDE_QUATERNION = ids.MSG_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = ids.MSG_LOCAL_POSITION_NED
ATTITUDE_TARGET = ids.MSG_ATTITUDE_TARGET
AUTOPILOT_VERSION = ids.MSG_AUTOPILOT_VERSION
HOME_POSITION = ids.MSG_HOME_POSITION
MESSAGE_INTERVAL = ids.MSG_MESSAGE_INTERVAL
EXTENDED_SYS_STATE = ids.MSG_EXTENDED_SYS_STATE
# Send order within one step: the position last, so that it closes a telemetry frame.
STREAM_ORDER = (
    HEARTBEAT,
    SYS_STATUS,
    SYSTEM_TIME,
    EXTENDED_SYS_STATE,
    HOME_POSITION,
    AUTOPILOT_VERSION,
    ATTITUDE_TARGET,
    ATTITUDE_QUATERNION,
    ATTITUDE,
    LOCAL_POSITION_NED,
)

CMD_GET_HOME_POSITION = ids.CMD_GET_HOME_POSITION
CMD_GET_MESSAGE_INTERVAL = ids.CMD_GET_MESSAGE_INTERVAL
CMD_SET_MESSAGE_INTERVAL = ids.CMD_SET_MESSAGE_INTERVAL
CMD_REQUEST_MESSAGE = ids.CMD_REQUEST_MESSAGE
CMD_REQUEST_AUTOPILOT_CAPABILITIES = ids.CMD_REQUEST_AUTOPILOT_CAPABILITIES
# Parameters (0-based) each handled command reads; they must be finite.
USED_PARAMS: dict[int, tuple[int, ...]] = {
    ap.CMD_COMPONENT_ARM_DISARM: (0, 1),
    ap.CMD_DO_SET_MODE: (0, 1, 2),
    ap.CMD_NAV_LAND: (),
    ap.CMD_NAV_LOITER_UNLIM: (),
    CMD_SET_MESSAGE_INTERVAL: (0, 1),
    CMD_GET_MESSAGE_INTERVAL: (0,),
    CMD_REQUEST_MESSAGE: (0,),
    CMD_REQUEST_AUTOPILOT_CAPABILITIES: (0,),
    CMD_GET_HOME_POSITION: (),
}

TRUTH_COLUMNS = (
    "t_s,pos_n_m,pos_e_m,pos_d_m,vel_n_m_s,vel_e_m_s,vel_d_m_s,roll_rad,pitch_rad,yaw_rad,"
    "thrust_cmd,mode,armed,rate_p_rad_s,rate_q_rad_s,rate_r_rad_s,landed,failsafe"
).split(",")


_SENSORS = (
    1
    | 2
    | 4
    | 8
    | 32  # gyro, accel, mag, baro, GPS
    | 1024
    | 2048
    | 4096
    | 8192
    | 16384
    | 32768  # rate, attitude, yaw, z, xy control, motors
    | (1 << 21)
    | (1 << 25)  # AHRS, battery
)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0 release


@dataclass
class VehicleOptions:
    """Everything that defines the simulated vehicle and its world (all SI)."""

    config: Config = field(default_factory=Config)  # vehicle = true params, noise = defaults
    rate_hz: float = 100.0  # LOCAL_POSITION_NED / ATTITUDE rate and the telemetry frame
    physics_hz: float = 1000.0
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_m_s: float = 0.0
    process_noise: bool = True
    measurement_noise: bool = True
    autopilot: ap.AutopilotParams = field(default_factory=ap.AutopilotParams)
    home_lat_deg: float = 47.397742  # PX4 SITL default home
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    idle_thrust: float = 0.05  # armed on the ground outside OFFBOARD


def frame_us(rate_hz: float) -> int:
    return max(1, round(1e6 / rate_hz))


class Vehicle:
    """One quadcopter on the simulated clock ``t_us`` (starts at 0, on the ground, disarmed)."""

    def __init__(
        self, opts: VehicleOptions, env_rng: np.random.Generator, sensor_rng: np.random.Generator
    ) -> None:
        self.opts = opts
        cfg = opts.config
        self.p = cfg.vehicle
        self.t_us = 0
        self.tick_us = frame_us(opts.physics_hz)
        self.dt_s = self.tick_us / 1e6
        self.frame_us = frame_us(opts.rate_hz)
        self.next_frame_us = 0
        self.plant = Plant(self.p)
        self.rate_pid = RatePID(self.p)
        self.pos_ctrl = PositionController(self.p)
        self.autopilot = ap.Autopilot(opts.autopilot)
        process_var = cfg.noise.process_var if opts.process_noise else (0.0,) * 6
        meas_var = cfg.noise.measurement_var if opts.measurement_noise else (0.0,) * 6
        self.env_us = frame_us(1.0 / cfg.dt_s)
        self.next_env_us = 0
        self.env = Environment(env_rng, process_var, cfg.dt_s, opts.wind_ned_m_s, opts.gust_m_s)
        self.sensors = Sensors(sensor_rng, meas_var)
        self.streams = Streams(self.default_intervals(), self.tick_us)
        self.max_rate = np.asarray(self.p.max_rate_rad_s, dtype=float)
        self.att_gain = np.full(3, 4.0)
        # What the inner loops were last asked for (ATTITUDE_TARGET, truth.csv).
        self.thrust_cmd = 0.0
        self.rates_sp = np.zeros(3)
        self.q_sp: np.ndarray | None = None
        self.sp_type_mask = 0
        self._rotor_cmd = np.zeros(4)
        self._update_autopilot()
        self.autopilot.changed = False

    def default_intervals(self) -> dict[int, int | None]:
        f = self.frame_us
        return {
            HEARTBEAT: 1_000_000,
            SYS_STATUS: 1_000_000,
            SYSTEM_TIME: None,
            ATTITUDE: f,
            ATTITUDE_QUATERNION: None,
            LOCAL_POSITION_NED: f,
            ATTITUDE_TARGET: 100_000,
            AUTOPILOT_VERSION: None,
            HOME_POSITION: 2_000_000,
            EXTENDED_SYS_STATE: 500_000,
        }

    # ---- the clock ----------------------------------------------------------------------
    def start(self) -> list[mavlink2.MAVLink_message]:
        """Messages due at t = 0 (call once before the first step); t = 0 is a frame boundary."""
        out = self._emit()
        self._frame_boundary()
        return out

    def step(self) -> tuple[list[mavlink2.MAVLink_message], bool]:
        """Advance one physics step -> (messages due at the new time, frame boundary reached)."""
        if self.t_us >= self.next_env_us:
            self.env.advance()
            self.next_env_us += self.env_us
        self._control()
        self.plant.step(self.dt_s, self._rotor_cmd, self.env.current)
        self.t_us += self.tick_us
        self._update_autopilot()
        return self._emit(), self._frame_boundary()

    def next_event_us(self) -> int:
        """Simulated time of the next message or frame (when a real-time pacer must wake)."""
        due = [
            self.streams.next_due[m] for m, iv in self.streams.intervals.items() if iv is not None
        ]
        return min([self.next_frame_us, *due])

    def _frame_boundary(self) -> bool:
        if self.t_us >= self.next_frame_us:
            while self.next_frame_us <= self.t_us:
                self.next_frame_us += self.frame_us
            return True
        return False

    def _update_autopilot(self) -> None:
        pl = self.plant
        self.autopilot.update(self.t_us, pl.on_ground, pl.pos_ned_m, float(pl.euler_rad[2]))

    def _control(self) -> None:
        """Inner loops for the autopilot's demand -> rotor speed command."""
        d = self.autopilot.demand()
        pl = self.plant
        q = pl.quat_wxyz
        self.q_sp = None
        if d.kind == "off":
            self.rate_pid.reset()
            self.pos_ctrl.reset()
            self.thrust_cmd = 0.0
            self.rates_sp = np.zeros(3)
            self._rotor_cmd = np.zeros(4)
            return
        if d.kind == "idle":
            self.pos_ctrl.reset()
            thrust, rates_sp = self.opts.idle_thrust, np.zeros(3)
        elif d.kind == "rates":
            assert d.rates_frd_rad_s is not None
            thrust, rates_sp = d.thrust, np.clip(d.rates_frd_rad_s, -self.max_rate, self.max_rate)
        elif d.kind == "attitude":
            assert d.q_wxyz is not None
            thrust = d.thrust
            self.q_sp = d.q_wxyz
            rates_sp = attitude_rates(d.q_wxyz, q, self.att_gain, self.max_rate)
        else:  # hold / land
            assert d.pos_sp_ned_m is not None
            descend = self.opts.autopilot.land_speed_m_s if d.kind == "land" else None
            thrust, self.q_sp = self.pos_ctrl.update(
                d.pos_sp_ned_m, pl.pos_ned_m, pl.vel_ned_m_s, d.yaw_sp_rad, self.dt_s, descend
            )
            rates_sp = attitude_rates(self.q_sp, q, self.att_gain, self.max_rate)
        if pl.on_ground:
            self.rate_pid.reset()
        torque = self.rate_pid.torque(rates_sp, pl.s[10:13], self.dt_s)
        wrench = np.array([thrust * self.p.max_thrust_n, torque[0], torque[1], torque[2]])
        self._rotor_cmd = np.sqrt(mix_prioritized(wrench, self.p))
        self.thrust_cmd = float(thrust)
        self.rates_sp = rates_sp

    # ---- incoming -----------------------------------------------------------------------
    def handle(
        self, msg: mavlink2.MAVLink_message
    ) -> tuple[list[mavlink2.MAVLink_message], str | None]:
        """A decoded message -> (replies, rejection reason or None if accepted)."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (SYSTEM_ID, COMPONENT_ID):
            return [], "own_echo"
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, SYSTEM_ID):
            return [], "other_target"
        comp = getattr(msg, "target_component", None)
        if comp is not None and comp not in (0, COMPONENT_ID):
            return [], "other_target"
        mid = msg.get_msgId()
        if mid == ids.MSG_SET_ATTITUDE_TARGET:
            return [], self._setpoint(msg)
        if mid == ids.MSG_COMMAND_LONG:
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )
            return self._command(msg, msg.command, params)
        if mid == ids.MSG_COMMAND_INT:
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                float(msg.x),
                float(msg.y),
                msg.z,
            )
            return self._command(msg, msg.command, params)
        if mid == ids.MSG_TIMESYNC and msg.tc1 == 0:
            return [mavlink2.MAVLink_timesync_message(self.t_us * 1000, msg.ts1)], None
        return [], None

    def _setpoint(self, msg: mavlink2.MAVLink_message) -> str | None:
        mask = int(msg.type_mask)
        if mask & type_mask.IGNORE_THRUST:
            return "thrust_ignored"  # no thrust: not a usable setpoint, not proof of life
        use_q = not mask & type_mask.IGNORE_ATTITUDE
        values = [msg.thrust, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]
        if use_q:
            values += list(msg.q)
        if not all(math.isfinite(v) for v in values):
            return "non_finite"
        if not 0.0 <= msg.thrust <= 1.0:
            return "thrust_out_of_range"
        if use_q:
            q = np.asarray(msg.q, dtype=float)
            n = float(np.linalg.norm(q))
            if not 0.5 <= n <= 1.5:
                return "bad_quaternion"
            sp = ap.Setpoint(self.t_us, float(msg.thrust), mask, q_wxyz=q / n)
        else:
            rates = np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
            for i, bit in enumerate(type_mask.IGNORE_RATES):
                if mask & bit:
                    rates[i] = 0.0
            sp = ap.Setpoint(
                self.t_us,
                float(msg.thrust),
                mask,
                rates_frd_rad_s=np.clip(rates, -self.max_rate, self.max_rate),
            )
        self.autopilot.on_setpoint(sp)
        self.sp_type_mask = mask
        return None

    def _command(
        self, msg: mavlink2.MAVLink_message, command: int, params: tuple[float, ...]
    ) -> tuple[list[mavlink2.MAVLink_message], str | None]:
        def ack(result: int) -> mavlink2.MAVLink_message:
            return mavlink2.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )

        used = USED_PARAMS.get(command)
        if used is None:
            return [ack(ap.UNSUPPORTED)], None
        if not all(math.isfinite(params[i]) for i in used):
            return [ack(ap.DENIED)], "non_finite"
        extra: list[mavlink2.MAVLink_message] = []
        result: int | None
        if command == CMD_SET_MESSAGE_INTERVAL:
            result = self.streams.set(
                int(params[0]), params[1], self.t_us, self.default_intervals()
            )
        elif command == CMD_GET_MESSAGE_INTERVAL:
            mid = int(params[0])
            if mid in self.streams.intervals:
                iv = self.streams.intervals[mid]
                iv_us = -1 if iv is None else iv
                extra.append(mavlink2.MAVLink_message_interval_message(mid, iv_us))
            else:
                extra.append(mavlink2.MAVLink_message_interval_message(mid, 0))
            result = ap.ACCEPTED
        elif command in (
            CMD_REQUEST_MESSAGE,
            CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            CMD_GET_HOME_POSITION,
        ):
            mid = {
                CMD_REQUEST_MESSAGE: int(params[0]),
                CMD_REQUEST_AUTOPILOT_CAPABILITIES: AUTOPILOT_VERSION,
                CMD_GET_HOME_POSITION: HOME_POSITION,
            }[command]
            built = self.build(mid)
            result = ap.DENIED if built is None else ap.ACCEPTED
            if built is not None:
                extra.append(built)
        else:
            result = self.autopilot.on_command(command, params, self.t_us)
            if result is None:  # pragma: no cover - USED_PARAMS and the autopilot agree
                result = ap.UNSUPPORTED
        replies = [ack(result), *extra]
        if self.autopilot.changed:
            self.autopilot.changed = False
            replies.append(self.heartbeat())
        return replies, None

    # ---- outgoing -----------------------------------------------------------------------
    def _emit(self) -> list[mavlink2.MAVLink_message]:
        out = []
        if self.autopilot.changed:  # mode/arming changed: tell at once, as well as at 1 Hz
            self.autopilot.changed = False
            out.append(self.heartbeat())
        for mid in self.streams.due(self.t_us):
            built = self.build(mid)
            if built is not None:
                out.append(built)
        return out

    @property
    def time_boot_ms(self) -> int:
        return (self.t_us // 1000) & 0xFFFFFFFF

    def landed_state(self) -> int:
        if self.plant.on_ground:
            return ids.LANDED_STATE_ON_GROUND
        a = self.autopilot
        if a.main == ap.Main.AUTO and a.sub == ap.Sub.LAND:
            return ids.LANDED_STATE_LANDING
        return ids.LANDED_STATE_IN_AIR

    def heartbeat(self) -> mavlink2.MAVLink_message:
        a = self.autopilot
        return mavlink2.MAVLink_heartbeat_message(
            ids.TYPE_QUADROTOR,
            ids.AUTOPILOT_PX4,
            a.base_mode,
            a.custom_mode,
            a.system_status,
            3,
        )

    def build(self, mid: int) -> mavlink2.MAVLink_message | None:
        """The message with id ``mid`` as of now, or None if the vehicle does not produce it."""
        pl = self.plant
        t_ms = self.time_boot_ms
        if mid == HEARTBEAT:
            return self.heartbeat()
        if mid == LOCAL_POSITION_NED:
            pos = self.sensors.position(pl.pos_ned_m)
            v = pl.vel_ned_m_s
            return mavlink2.MAVLink_local_position_ned_message(t_ms, *pos, *v)
        if mid == ATTITUDE:
            e = self.sensors.attitude(pl.euler_rad)
            return mavlink2.MAVLink_attitude_message(t_ms, *e, *pl.rates_frd_rad_s)
        if mid == ATTITUDE_QUATERNION:
            return mavlink2.MAVLink_attitude_quaternion_message(
                t_ms, *pl.quat_wxyz, *pl.rates_frd_rad_s, [0.0] * 4
            )
        if mid == ATTITUDE_TARGET:
            q = self.q_sp if self.q_sp is not None else pl.quat_wxyz
            mask = self.sp_type_mask if self.autopilot.main == ap.Main.OFFBOARD else 0
            return mavlink2.MAVLink_attitude_target_message(
                t_ms, mask, list(q), *self.rates_sp, self.thrust_cmd
            )
        if mid == SYS_STATUS:
            return mavlink2.MAVLink_sys_status_message(
                _SENSORS, _SENSORS, _SENSORS, 200, 16200, -1, 100, 0, 0, 0, 0, 0, 0
            )
        if mid == SYSTEM_TIME:
            return mavlink2.MAVLink_system_time_message(0, t_ms)
        if mid == EXTENDED_SYS_STATE:
            return mavlink2.MAVLink_extended_sys_state_message(0, self.landed_state())
        if mid == HOME_POSITION:
            o = self.opts
            return mavlink2.MAVLink_home_position_message(
                round(o.home_lat_deg * 1e7),
                round(o.home_lon_deg * 1e7),
                round(o.home_alt_m * 1000),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                self.t_us,
            )
        if mid == AUTOPILOT_VERSION:
            caps = (
                mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            )
            return mavlink2.MAVLink_autopilot_version_message(
                caps, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18
            )
        return None

    def truth_row(self) -> list[str]:
        """One truth.csv row (strings, TRUTH_COLUMNS order) for now."""
        pl = self.plant
        a = self.autopilot
        nums = [self.t_us / 1e6, *pl.pos_ned_m, *pl.vel_ned_m_s, *pl.euler_rad, self.thrust_cmd]
        rates = pl.rates_frd_rad_s
        return (
            [f"{self.t_us / 1e6:.6f}"]
            + [f"{v:.9g}" for v in nums[1:]]
            + [a.mode_name, str(int(a.armed))]
            + [f"{v:.9g}" for v in rates]
            + [str(int(pl.on_ground)), a.failsafe or ""]
        )


class Streams:
    """Message intervals (MAV_CMD_SET_MESSAGE_INTERVAL) and what is due when (integer us)."""

    def __init__(self, defaults: dict[int, int | None], min_interval_us: int) -> None:
        self.intervals: dict[int, int | None] = dict(defaults)
        self.min_interval_us = min_interval_us
        self.next_due: dict[int, int] = {m: 0 for m in defaults}

    def set(
        self, mid: int, interval_us: float, now_us: int, defaults: dict[int, int | None]
    ) -> int:
        """param2 semantics: -1 stop, 0 default, > 0 interval in us. -> MAV_RESULT."""
        if mid not in self.intervals:
            return ap.DENIED
        if interval_us == -1:
            self.intervals[mid] = None
            return ap.ACCEPTED
        if interval_us == 0:
            iv = defaults[mid]
        elif interval_us > 0:
            iv = max(self.min_interval_us, round(interval_us))
        else:
            return ap.DENIED
        self.intervals[mid] = iv
        if iv is not None:
            # the next multiple of iv after now (a frame due now has gone out already)
            self.next_due[mid] = (now_us // iv + 1) * iv
        return ap.ACCEPTED

    def due(self, now_us: int) -> list[int]:
        out = []
        for mid in STREAM_ORDER:
            iv = self.intervals.get(mid)
            if iv is None or now_us < self.next_due[mid]:
                continue
            out.append(mid)
            nxt = self.next_due[mid] + iv
            self.next_due[mid] = nxt if nxt > now_us else (now_us // iv + 1) * iv
        return out
