"""The stub vehicle on a simulated clock: physics + inner loops + autopilot + sensors + streams.

No sockets and no wall clock: ``handle(msg)`` takes a decoded MAVLink message and returns the
replies; ``step()`` advances one physics step (integer microseconds) and returns the messages due
then. The server owns the wire and decides when to call ``step``.

The autopilot is a personality: PX4's commander (``sitl_stub.autopilot``) or ArduCopter's
(``sitl_stub.ardupilot``); the vehicle does what both share: every COMMAND_LONG / COMMAND_INT
answered by exactly one COMMAND_ACK (NaN in an optional param = its default; NaN/inf/out of
range where used = DENIED; unknown = UNSUPPORTED; a handler bug = FAILED), PING, the parameter
protocol over the personality's table, message intervals (SET/GET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM), requested messages, and STATUSTEXT for the autopilot's news.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard.config import Config
from offboard.protocol import ids, type_mask
from offboard.protocol.dialect import mavlink as mavlink2
from sitl_stub import autopilot as ap
from sitl_stub import fast_step
from sitl_stub.ardupilot import ArduCopter, CopterParams
from sitl_stub.fast_step import (
    IO_GROUND,
    IO_MODE,
    IO_THRUST,
    IO_YAW,
    MODE_ATTITUDE,
    MODE_OFF,
    MODE_RATES,
    CompiledStep,
    unsupported_reason,
)
from sitl_stub.flight import PositionController, RatePID, attitude_rates
from sitl_stub.params import param_name
from sitl_stub.physics import Plant, _euler, mix_prioritized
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
GLOBAL_POSITION_INT = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
GPS_RAW_INT = mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT
MSG_PING = mavlink2.MAVLINK_MSG_ID_PING
MSG_SET_MODE = mavlink2.MAVLINK_MSG_ID_SET_MODE
MSG_PARAM_REQUEST_LIST = mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
MSG_PARAM_REQUEST_READ = mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ
MSG_PARAM_SET = mavlink2.MAVLINK_MSG_ID_PARAM_SET
MSG_REQUEST_DATA_STREAM = mavlink2.MAVLINK_MSG_ID_REQUEST_DATA_STREAM
# Send order within one step: the position last, so that it closes a telemetry frame.
STREAM_ORDER = (
    HEARTBEAT,
    SYS_STATUS,
    SYSTEM_TIME,
    EXTENDED_SYS_STATE,
    HOME_POSITION,
    AUTOPILOT_VERSION,
    GPS_RAW_INT,
    GLOBAL_POSITION_INT,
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
# The vehicle's own commands (both personalities) and the params each reads (ap.CommandRule).
VEHICLE_COMMANDS: dict[int, ap.CommandRule] = {
    CMD_SET_MESSAGE_INTERVAL: ((0, 1), {}),
    CMD_GET_MESSAGE_INTERVAL: ((0,), {}),
    CMD_REQUEST_MESSAGE: ((0,), {}),
    CMD_REQUEST_AUTOPILOT_CAPABILITIES: ((), {}),
    CMD_GET_HOME_POSITION: ((), {}),
}
MAX_MESSAGE_ID = (1 << 24) - 1  # MAVLink 2 message ids are 24 bits
MAX_INTERVAL_US = (1 << 31) - 1  # MESSAGE_INTERVAL.interval_us is int32
# REQUEST_DATA_STREAM (MAV_DATA_STREAM) -> the streams of it the vehicle has
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT),
    mavlink2.MAV_DATA_STREAM_POSITION: (LOCAL_POSITION_NED, GLOBAL_POSITION_INT),
    mavlink2.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mavlink2.MAV_DATA_STREAM_RAW_CONTROLLER: (ATTITUDE_TARGET,),
}
DATA_STREAMS[mavlink2.MAV_DATA_STREAM_ALL] = tuple(
    m for ms in list(DATA_STREAMS.values()) for m in ms
)
PREARM_CHECK = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
EARTH_RADIUS_M = 6_378_137.0
AUTOPILOTS = ("px4", "ardupilot")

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
ARDUCOPTER_VERSION = (4 << 24) | (6 << 16) | (2 << 8) | 255  # V4.6.2 release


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
    personality: str = "px4"  # or "ardupilot" (sitl-stub --autopilot)
    copter: CopterParams = field(default_factory=CopterParams)
    initial_params: tuple[tuple[str, float], ...] = ()  # PARAM_SETs applied at start
    home_lat_deg: float = 47.397742  # PX4 SITL default home
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    idle_thrust: float = 0.05  # armed on the ground outside OFFBOARD
    kernel: bool = True  # the compiled physics step where numba is installed (sitl_stub.fast_step)


def frame_us(rate_hz: float) -> int:
    return max(1, round(1e6 / rate_hz))


class Vehicle:
    """One quadcopter on the simulated clock ``t_us`` (starts at 0, on the ground, disarmed)."""

    def __init__(
        self,
        opts: VehicleOptions,
        env_rng: np.random.Generator,
        sensor_rng: np.random.Generator,
        defer_kernel: bool = False,
    ) -> None:
        """defer_kernel: load the compiled step on a thread (fast_step.prepare) and take it up
        at the first physics step (the server: its first HEARTBEAT need not wait for it)."""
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
        self.autopilot: ap.Autopilot | ArduCopter
        if opts.personality == "ardupilot":
            opts.copter.hover_thrust = self.p.hover_thrust
            self.autopilot = ArduCopter(opts.copter, self.p.gravity_m_s2)
            self.version = ARDUCOPTER_VERSION
        elif opts.personality == "px4":
            opts.autopilot.hover_thrust = self.p.hover_thrust
            self.autopilot = ap.Autopilot(opts.autopilot)
            self.version = PX4_VERSION
        else:
            raise ValueError(f"unknown autopilot {opts.personality!r} (use px4 or ardupilot)")
        self.commands = {**VEHICLE_COMMANDS, **self.autopilot.COMMANDS}
        for name, value in opts.initial_params:
            _msg, reason = self.autopilot.params.set(name, value)
            if reason is not None:
                raise ValueError(f"parameter {name}={value:g}: {reason.replace('_', ' ')}")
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
        # The compiled physics step (_control + Plant.step, within rounding), where it can run.
        self._fast: CompiledStep | None = None
        self.physics_backend = "numpy"
        self.physics_backend_note: str | None = "not asked for (--no-kernel)"
        self._kernel_pending = opts.kernel and defer_kernel
        if self._kernel_pending:
            fast_step.prepare()
        elif opts.kernel:
            self._take_kernel(unsupported_reason())
        self._update_autopilot()
        self.autopilot.changed = False

    def _take_kernel(self, why_not: str | None) -> None:
        """Run the compiled step from now on (before the first physics step), or say why not."""
        self._kernel_pending = False
        if why_not is None and self.rate_pid.kd.any():
            why_not = "the rate loop has a D term, which the kernel does not have"
        self.physics_backend = "numba" if why_not is None else "numpy"
        self.physics_backend_note = why_not
        if why_not is None:
            assert self.t_us == 0, "the compiled step is taken up before the first step"
            self._fast = CompiledStep(self.p, self.rate_pid, self.dt_s, self.att_gain)
            self._fast.rates_sp[:] = self.rates_sp
            self._fast.rotor_cmd[:] = self._rotor_cmd
            self.rates_sp = self._fast.rates_sp
            self._rotor_cmd = self._fast.rotor_cmd
            kn = fast_step.load()
            self._fast.io[kn.IO_INTEGRAL : kn.IO_INTEGRAL + 3] = self.rate_pid.integral
            self._load_disturbance()

    def take_kernel(self) -> None:
        """A deferred compiled step (defer_kernel): wait for it to be loaded and take it up;
        called by the first physics step, or by whoever wants to know the backend sooner."""
        if self._kernel_pending:
            self._take_kernel(fast_step.ready())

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
            GLOBAL_POSITION_INT: 200_000,
            GPS_RAW_INT: 1_000_000,
        }

    # ---- the clock ----------------------------------------------------------------------
    def start(self) -> list[mavlink2.MAVLink_message]:
        """Messages due at t = 0 (call once before the first step); t = 0 is a frame boundary."""
        out = self._emit()
        self._frame_boundary()
        return out

    def step(self) -> tuple[list[mavlink2.MAVLink_message], bool]:
        """Advance one physics step -> (messages due at the new time, frame boundary reached)."""
        if self._kernel_pending:
            self.take_kernel()
        if self.t_us >= self.next_env_us:
            self.env.advance()
            self.next_env_us += self.env_us
            if self._fast is not None:
                self._load_disturbance()
        self._physics()
        self.t_us += self.tick_us
        self._update_autopilot()
        return self._emit(), self._frame_boundary()

    def _physics(self) -> None:
        """The inner loops and the plant over one physics step (compiled where it can run)."""
        if self._fast is not None:
            self._control_compiled(self._fast)
        else:
            self._control()
            self.plant.step(self.dt_s, self._rotor_cmd, self.env.current)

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
        if self._fast is not None and self.t_us > 0:  # the kernel's yaw
            yaw = float(self._fast.io[IO_YAW])
        else:
            yaw = _euler(*pl.s[6:10].tolist())[2]  # float(pl.euler_rad[2]), without the array
        s = pl.s
        self.autopilot.update(self.t_us, pl.on_ground, s[0:3].copy(), yaw, s[3:6].copy())

    def _load_disturbance(self) -> None:
        """The environment's current disturbance into the compiled step's inputs."""
        assert self._fast is not None
        d = self.env.current
        self._fast.wind[:] = d.wind_ned_m_s
        self._fast.accel[:] = d.accel_ned_m_s2
        self._fast.ang[:] = d.ang_accel_frd_rad_s2

    def quiet_steps(self, limit_us: int) -> int:
        """How many physics steps from now ``run_quiet`` may take at once: steps known to end
        before limit_us with nothing to send, no frame boundary, no disturbance drawn after the
        first, no timer of the autopilot running out and a demand the kernel flies alone
        (rates, attitude, off, idle). 0 without the compiled step."""
        a = self.autopilot
        if self._kernel_pending:
            self.take_kernel()
        if self._fast is None or a.changed or a.texts:
            return 0
        t0, tick = self.t_us, self.tick_us
        end_us = min(limit_us, self.next_frame_us, self.streams.earliest_us)
        n = (end_us - 1 - t0) // tick  # steps k with t0 + k tick < end_us
        env_us = self.next_env_us
        if t0 >= env_us:  # the first step draws it
            env_us += self.env_us
            if t0 >= env_us:
                return 0
        n = min(n, (env_us - 1 - t0) // tick + 1)  # no draw before steps 2..n
        if n <= 0 or not a.steady_through(t0 + n * tick):
            return 0
        return n if a.demand().kind in ("rates", "attitude", "off", "idle") else 0

    def run_quiet(self, n: int) -> int:
        """Up to n steps that ``quiet_steps`` allowed, in one compiled call: each as ``step``
        would take it (which would return no message and no frame boundary). Stops early
        after the landed state changed. -> the steps taken."""
        fast = self._fast
        assert fast is not None and n >= 1
        if self.t_us >= self.next_env_us:
            self.env.advance()
            self.next_env_us += self.env_us
            self._load_disturbance()
        thrust = self._demand_inputs(fast)
        pl = self.plant
        fast.io[IO_GROUND] = 1.0 if pl.on_ground else 0.0
        done = int(fast.kernel(pl.s, fast.io, fast.k, n))
        pl.on_ground = fast.io[IO_GROUND] != 0.0
        self.thrust_cmd = float(thrust)
        self.t_us += done * self.tick_us
        self._update_autopilot()
        return done

    def _control_compiled(self, fast: CompiledStep) -> None:
        """_control and Plant.step in one compiled call (sitl_stub.physics_kernel): the demand
        and the position loop here, the rest there."""
        thrust = self._demand_inputs(fast)
        pl = self.plant
        fast.io[IO_GROUND] = 1.0 if pl.on_ground else 0.0
        fast.kernel(pl.s, fast.io, fast.k, 1)
        pl.on_ground = fast.io[IO_GROUND] != 0.0
        self.thrust_cmd = float(thrust)

    def _demand_inputs(self, fast: CompiledStep) -> float:
        """The autopilot's demand into the kernel's inputs (the position loop run here for
        hold and land) -> the thrust asked for."""
        d = self.autopilot.demand()
        pl = self.plant
        io = fast.io
        kind = d.kind
        self.q_sp = None
        if kind == "rates":
            assert d.rates_frd_rad_s is not None
            thrust = d.thrust
            io[IO_MODE] = MODE_RATES
            fast.rates_in[:] = d.rates_frd_rad_s
        elif kind == "attitude":
            assert d.q_wxyz is not None
            thrust = d.thrust
            self.q_sp = d.q_wxyz
            io[IO_MODE] = MODE_ATTITUDE
            fast.q_in[:] = d.q_wxyz
        elif kind == "off":
            self.pos_ctrl.reset()
            thrust = 0.0
            io[IO_MODE] = MODE_OFF
        elif kind == "idle":
            self.pos_ctrl.reset()
            thrust = self.opts.idle_thrust
            io[IO_MODE] = MODE_RATES
            fast.rates_in[:] = 0.0
        else:  # hold / land
            assert d.pos_sp_ned_m is not None
            descend = self.opts.autopilot.land_speed_m_s if d.kind == "land" else None
            thrust, self.q_sp = self.pos_ctrl.update(
                d.pos_sp_ned_m, pl.pos_ned_m, pl.vel_ned_m_s, d.yaw_sp_rad, self.dt_s, descend
            )
            io[IO_MODE] = MODE_ATTITUDE
            fast.q_in[:] = self.q_sp
        io[IO_THRUST] = thrust
        return thrust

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
        if mid in (ids.MSG_COMMAND_LONG, ids.MSG_COMMAND_INT):
            try:
                return self._command_message(msg)
            except Exception:  # a bug: still exactly one ACK, and the vehicle lives on
                ack = mavlink2.MAVLink_command_ack_message(
                    msg.command, ap.FAILED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
                return [ack], "handler_error"
        if mid == MSG_PING:
            return self._ping(msg)
        if mid in (MSG_PARAM_REQUEST_LIST, MSG_PARAM_REQUEST_READ, MSG_PARAM_SET):
            return self._param(msg)
        if mid == MSG_SET_MODE:
            return self._set_mode_message(msg)
        if mid == MSG_REQUEST_DATA_STREAM:
            return [], self._request_data_stream(msg)
        if mid == ids.MSG_TIMESYNC and msg.tc1 == 0:
            return [mavlink2.MAVLink_timesync_message(self.t_us * 1000, msg.ts1)], None
        return [], None

    def _command_message(
        self, msg: mavlink2.MAVLink_message
    ) -> tuple[list[mavlink2.MAVLink_message], str | None]:
        mid = msg.get_msgId()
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

    def _ping(self, msg: mavlink2.MAVLink_message) -> tuple[list[mavlink2.MAVLink_message], None]:
        """MAVLink's ping protocol: a request (target 0/0) is answered with the same seq and
        time_usec, addressed to the sender; a PING addressed to us is an answer: ignored."""
        if msg.target_system != 0 or msg.target_component != 0:
            return [], None
        reply = mavlink2.MAVLink_ping_message(
            msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [reply], None

    def _param(
        self, msg: mavlink2.MAVLink_message
    ) -> tuple[list[mavlink2.MAVLink_message], str | None]:
        params = self.autopilot.params
        mid = msg.get_msgId()
        if mid == MSG_PARAM_REQUEST_LIST:
            return params.all_messages(), None
        name = param_name(msg.param_id)
        if mid == MSG_PARAM_REQUEST_READ:
            reply = params.read(name, int(msg.param_index))
            return ([reply], None) if reply is not None else ([], "unknown_param")
        value, reason = params.set(name, float(msg.param_value))
        if reason is None:
            self._say(f"Parameter {name} = {params.value(name):g}")
        return ([value] if value is not None else []), reason

    def _set_mode_message(
        self, msg: mavlink2.MAVLink_message
    ) -> tuple[list[mavlink2.MAVLink_message], str | None]:
        command, result = self.autopilot.on_set_mode_message(
            int(msg.base_mode), int(msg.custom_mode), self.t_us
        )
        ack = mavlink2.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [ack, *self._news()], None

    def _request_data_stream(self, msg: mavlink2.MAVLink_message) -> str | None:
        """REQUEST_DATA_STREAM: start (rate Hz > 0) or stop the stream group's messages."""
        group = DATA_STREAMS.get(int(msg.req_stream_id))
        if group is None:
            return "unknown_stream"
        defaults = self.default_intervals()
        for mid in group:
            if msg.start_stop == 0 or msg.req_message_rate == 0:
                self.streams.set(mid, -1, self.t_us, defaults)
            else:
                self.streams.set(mid, 1e6 / msg.req_message_rate, self.t_us, defaults)
        return None

    def _say(self, text: str, severity: int = ap.SEVERITY_INFO) -> None:
        self.autopilot.texts.append((severity, text))

    def _news(self) -> list[mavlink2.MAVLink_message]:
        """A HEARTBEAT if the mode or arming changed, and the autopilot's STATUSTEXTs."""
        out = []
        a = self.autopilot
        if a.changed:
            a.changed = False
            out.append(self.heartbeat())
        for severity, text in a.texts:
            out.append(mavlink2.MAVLink_statustext_message(severity, text.encode()[:50]))
        a.texts.clear()
        return out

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

        rule = self.commands.get(command)
        if rule is None:
            return [ack(ap.UNSUPPORTED)], None
        required, optional = rule
        if not all(math.isfinite(params[i]) for i in required):
            return [ack(ap.DENIED)], "non_finite"
        p = list(params)
        for i, default in optional.items():
            if math.isnan(p[i]):
                p[i] = default  # MAVLink: NaN = "use the default"
            elif not math.isfinite(p[i]):
                return [ack(ap.DENIED)], "non_finite"
        params = tuple(p)
        extra: list[mavlink2.MAVLink_message] = []
        result: int | None
        if command == CMD_SET_MESSAGE_INTERVAL:
            mid_f, iv_f = params[0], params[1]
            if not _is_id(mid_f, MAX_MESSAGE_ID) or iv_f > MAX_INTERVAL_US:
                result = ap.DENIED
            else:
                result = self.streams.set(int(mid_f), iv_f, self.t_us, self.default_intervals())
        elif command == CMD_GET_MESSAGE_INTERVAL:
            mid = int(params[0]) if _is_id(params[0], 0xFFFF) else -1  # message_id is uint16
            if mid < 0:
                pass
            elif mid in self.streams.intervals:
                iv = self.streams.intervals[mid]
                iv_us = -1 if iv is None else iv
                extra.append(mavlink2.MAVLink_message_interval_message(mid, iv_us))
            else:
                extra.append(mavlink2.MAVLink_message_interval_message(mid, 0))
            result = ap.ACCEPTED if mid >= 0 else ap.DENIED
        elif command in (
            CMD_REQUEST_MESSAGE,
            CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            CMD_GET_HOME_POSITION,
        ):
            mid = {
                CMD_REQUEST_MESSAGE: int(params[0]) if _is_id(params[0], MAX_MESSAGE_ID) else -1,
                CMD_REQUEST_AUTOPILOT_CAPABILITIES: AUTOPILOT_VERSION,
                CMD_GET_HOME_POSITION: HOME_POSITION,
            }[command]
            built = self.build(mid) if mid >= 0 else None
            result = ap.DENIED if built is None else ap.ACCEPTED
            if built is not None:
                extra.append(built)
        else:
            result = self.autopilot.on_command(command, params, self.t_us)
            if result is None:  # pragma: no cover - COMMANDS and the autopilot agree
                result = ap.UNSUPPORTED
        return [ack(result), *extra, *self._news()], None

    # ---- outgoing -----------------------------------------------------------------------
    def _emit(self) -> list[mavlink2.MAVLink_message]:
        a = self.autopilot
        if not (a.changed or a.texts) and self.t_us < self.streams.earliest_us:
            return []  # nothing to tell, no stream due (most physics steps)
        out = self._news()  # mode/arming changed: tell at once, as well as at 1 Hz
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
        if self.autopilot.landing:
            return ids.LANDED_STATE_LANDING
        return ids.LANDED_STATE_IN_AIR

    def heartbeat(self) -> mavlink2.MAVLink_message:
        a = self.autopilot
        return mavlink2.MAVLink_heartbeat_message(
            ids.TYPE_QUADROTOR,
            a.AUTOPILOT_TYPE,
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
            mask = self.sp_type_mask if self.autopilot.flying_external else 0
            return mavlink2.MAVLink_attitude_target_message(
                t_ms, mask, list(q), *self.rates_sp, self.thrust_cmd
            )
        if mid == SYS_STATUS:
            health = _SENSORS | (PREARM_CHECK if self.autopilot.prearm_ok(self.t_us) else 0)
            present = _SENSORS | PREARM_CHECK
            return mavlink2.MAVLink_sys_status_message(
                present, present, health, 200, 16200, -1, 100, 0, 0, 0, 0, 0, 0
            )
        if mid == GLOBAL_POSITION_INT:
            lat, lon, alt_mm = self.global_position()
            v = pl.vel_ned_m_s
            yaw_cdeg = round(math.degrees(float(pl.euler_rad[2])) % 360.0 * 100) % 36000
            return mavlink2.MAVLink_global_position_int_message(
                t_ms,
                lat,
                lon,
                alt_mm,
                round(-float(pl.pos_ned_m[2]) * 1000),
                *(_i16(x * 100) for x in v),
                yaw_cdeg,
            )
        if mid == GPS_RAW_INT:
            lat, lon, alt_mm = self.global_position()
            v = pl.vel_ned_m_s
            speed = float(np.hypot(v[0], v[1]))
            cog = round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100) % 36000
            return mavlink2.MAVLink_gps_raw_int_message(
                self.t_us, 3, lat, lon, alt_mm, 80, 120, min(65534, round(speed * 100)), cog, 12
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
                | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            )
            return mavlink2.MAVLink_autopilot_version_message(
                caps, self.version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18
            )
        return None

    def global_position(self) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt AMSL mm) of the true position: home + local NED, flat."""
        o = self.opts
        n, e, d = (float(x) for x in self.plant.pos_ned_m)
        lat = o.home_lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = o.home_lon_deg + math.degrees(
            e / (EARTH_RADIUS_M * math.cos(math.radians(o.home_lat_deg)))
        )
        return round(lat * 1e7), round(lon * 1e7), round((o.home_alt_m - d) * 1000)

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
        self.earliest_us = 0  # no stream is due before this (due() runs every physics step)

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
        self.earliest_us = 0
        return ap.ACCEPTED

    def due(self, now_us: int) -> list[int]:
        if now_us < self.earliest_us:
            return []
        out = []
        earliest = None
        for mid in STREAM_ORDER:
            iv = self.intervals.get(mid)
            if iv is None:
                continue
            if now_us >= self.next_due[mid]:
                out.append(mid)
                nxt = self.next_due[mid] + iv
                self.next_due[mid] = nxt if nxt > now_us else (now_us // iv + 1) * iv
            if earliest is None or self.next_due[mid] < earliest:
                earliest = self.next_due[mid]
        # streams outside STREAM_ORDER are never due: only the ordered ones bound the wait
        self.earliest_us = now_us + 1 if earliest is None else earliest
        return out


def _is_id(x: float, highest: int) -> bool:
    """x is a whole number in 0..highest (a message id given as a float param)."""
    return 0 <= x <= highest and x == int(x)


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
