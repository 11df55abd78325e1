"""PX4-like commander logic without I/O: modes, arming, offboard proof of life, failsafe.

The autopilot is fed already-validated setpoints and commands with the simulated time ``now_us``
(integer microseconds) and the vehicle's landed state and position; it answers with MAV_RESULT
codes and says what the flight controller should fly (a ``Demand``). It knows nothing of
sockets or the wall clock; its MAVLink names and PX4 modes come from ``offboard.protocol``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from offboard.protocol import ids, modes
from offboard.protocol.modes import Px4Main as Main
from offboard.protocol.modes import Px4Sub as Sub
from sitl_stub.params import INT32, Parameters, ParamSpec

# MAV_RESULT
ACCEPTED = ids.RESULT_ACCEPTED
TEMPORARILY_REJECTED = ids.RESULT_TEMPORARILY_REJECTED
DENIED = ids.RESULT_DENIED
UNSUPPORTED = ids.RESULT_UNSUPPORTED
FAILED = ids.RESULT_FAILED
# MAV_STATE
STATE_STANDBY, STATE_ACTIVE, STATE_CRITICAL = (
    ids.STATE_STANDBY,
    ids.STATE_ACTIVE,
    ids.STATE_CRITICAL,
)
# MAV_MODE_FLAG
FLAG_CUSTOM = ids.FLAG_CUSTOM_MODE
FLAG_AUTO = ids.FLAG_AUTO
FLAG_GUIDED = ids.FLAG_GUIDED
FLAG_STABILIZE = ids.FLAG_STABILIZE
FLAG_MANUAL_INPUT = ids.FLAG_MANUAL_INPUT
FLAG_ARMED = ids.FLAG_SAFETY_ARMED
# MAV_CMD
CMD_NAV_LOITER_UNLIM = ids.CMD_NAV_LOITER_UNLIM
CMD_NAV_LAND = ids.CMD_NAV_LAND
CMD_DO_SET_MODE = ids.CMD_DO_SET_MODE
CMD_COMPONENT_ARM_DISARM = ids.CMD_COMPONENT_ARM_DISARM
FORCE_MAGIC = ids.ARM_FORCE_MAGIC

custom_mode = modes.px4_custom_mode
mode_name = modes.px4_mode_name

# MAV_SEVERITY of the STATUSTEXTs the autopilots send
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_INFO = 6

NAN_DEFAULT = 0.0
CommandRule = tuple[tuple[int, ...], dict[int, float]]
"""(params it uses that must be finite, {optional param: its default when NaN}), 0-based.

MAVLink's rule: NaN in a param means "default"; in a required one, and inf or an
out-of-range value anywhere it is used, the command is DENIED. Params not listed are unused:
any value is accepted and ignored."""

COMMANDS: dict[int, CommandRule] = {
    CMD_COMPONENT_ARM_DISARM: ((0,), {1: 0.0}),
    CMD_DO_SET_MODE: ((0, 1), {2: 0.0}),
    CMD_NAV_LAND: ((), {}),
    CMD_NAV_LOITER_UNLIM: ((), {}),
}
"""The PX4 commander's commands and the params each reads."""


@dataclass(frozen=True)
class Setpoint:
    """A validated SET_ATTITUDE_TARGET.

    thrust: collective 0..1. rates_frd_rad_s (3,) for body-rate setpoints, else None.
    q_wxyz (4,) unit quaternion NED->FRD for attitude setpoints, else None. t_us: receive time.
    """

    t_us: int
    thrust: float
    type_mask: int
    rates_frd_rad_s: np.ndarray | None = None
    q_wxyz: np.ndarray | None = None


@dataclass(frozen=True)
class Demand:
    """What the flight controller flies now.

    kind: 'off' (motors stopped), 'idle' (armed, on the ground), 'rates', 'attitude', 'hold',
    'land'. Fields used by each kind: thrust + rates / thrust + q / pos_sp_ned_m + yaw_sp_rad.
    """

    kind: str
    thrust: float = 0.0
    rates_frd_rad_s: np.ndarray | None = None
    q_wxyz: np.ndarray | None = None
    pos_sp_ned_m: np.ndarray | None = None
    yaw_sp_rad: float = 0.0


@dataclass
class AutopilotParams:
    """Commander timings (PX4 parameter names in brackets; PARAM_SET changes them)."""

    offboard_loss_timeout_s: float = 1.0  # [COM_OF_LOSS_T]
    proof_of_life_window_s: float = 1.0
    proof_of_life_min_count: int = 2  # >= 2 Hz over the window
    failsafe_hold_s: float = 3.0  # hold, then land [COM_FAIL_ACT_T]
    land_disarm_s: float = 0.5  # landed this long in a landing mode -> disarm [COM_DISARM_LAND]
    land_speed_m_s: float = 0.7  # [MPC_LAND_SPEED]
    offboard_loss_action: int = 0  # [COM_OBL_RC_ACT] 4 (Land): land at once; else hold, land
    hover_thrust: float = 0.5  # [MPC_THR_HOVER] the vehicle's (read only: set from its model)
    prearm_s: float = 0.0  # pre-arm checks pass this long after boot (health bit, arming)


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_DISARM_LAND", "land_disarm_s", lo=0.0, hi=20.0),
    ParamSpec("COM_FAIL_ACT_T", "failsafe_hold_s", lo=0.0, hi=25.0),
    ParamSpec("COM_OBL_RC_ACT", "offboard_loss_action", INT32, lo=0, hi=7),
    ParamSpec("COM_OF_LOSS_T", "offboard_loss_timeout_s", lo=0.0, hi=60.0),
    ParamSpec("MPC_LAND_SPEED", "land_speed_m_s", lo=0.1, hi=5.0),
    ParamSpec("MPC_THR_HOVER", "hover_thrust", lo=0.1, hi=0.8, readonly=True),
)
"""PX4's names for the stub commander's tunables (sorted, as PX4 lists them)."""
OBL_LAND = 4


@dataclass
class Counters:
    setpoints_valid: int = 0
    setpoints_applied: int = 0
    failsafes: int = 0
    commands: dict[str, int] = field(default_factory=dict)


class Autopilot:
    """The commander state machine. Starts disarmed, landed, in AUTO.LOITER (PX4's Hold)."""

    AUTOPILOT_TYPE = ids.AUTOPILOT_PX4
    NAME = "PX4"
    COMMANDS = COMMANDS

    def __init__(self, params: AutopilotParams | None = None) -> None:
        self.p = params or AutopilotParams()
        self.params = Parameters(PARAM_SPECS, self.p)
        self.texts: list[tuple[int, str]] = []  # STATUSTEXTs to send: (MAV_SEVERITY, text)
        self.armed = False
        self.main: int = Main.AUTO
        self.sub: int = Sub.LOITER
        self.failsafe: str | None = None  # None | 'hold' | 'land'
        self.counters = Counters()
        self._sp_times: deque[int] = deque()
        self._last_sp: Setpoint | None = None
        self._last_valid_us: int | None = None
        self._failsafe_start_us = 0
        self._landed_since_us: int | None = None
        self._landed = True
        self._pos = np.zeros(3)
        self._yaw = 0.0
        self._hold_pos = np.zeros(3)
        self._hold_yaw = 0.0
        self._now_us = 0
        self.changed = False  # set when mode/arming/status changed (for an immediate HEARTBEAT)

    # ---- what the HEARTBEAT shows ---------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        return custom_mode(self.main, self.sub if self.main == Main.AUTO else 0)

    @property
    def base_mode(self) -> int:
        flags = FLAG_CUSTOM
        if self.main in (Main.AUTO, Main.OFFBOARD):
            flags |= FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE
        elif self.main in (Main.POSCTL, Main.ALTCTL, Main.STABILIZED):
            flags |= FLAG_MANUAL_INPUT | FLAG_STABILIZE
        else:
            flags |= FLAG_MANUAL_INPUT
        if self.armed:
            flags |= FLAG_ARMED
        return flags

    @property
    def system_status(self) -> int:
        if self.failsafe is not None:
            return STATE_CRITICAL
        return STATE_ACTIVE if self.armed else STATE_STANDBY

    @property
    def mode_name(self) -> str:
        return mode_name(self.main, self.sub)

    @property
    def flying_external(self) -> bool:
        """In the mode that flies SET_ATTITUDE_TARGET (OFFBOARD)."""
        return self.main == Main.OFFBOARD

    @property
    def landing(self) -> bool:
        return self.main == Main.AUTO and self.sub == Sub.LAND

    def prearm_ok(self, now_us: int) -> bool:
        """Pre-arm checks pass (SYS_STATUS health bit MAV_SYS_STATUS_PREARM_CHECK)."""
        return now_us >= _us(self.p.prearm_s)

    def on_set_mode_message(self, base_mode: int, custom: int, now_us: int) -> tuple[int, int]:
        """SET_MODE (message 11) -> (command id of the ACK, MAV_RESULT): PX4 turns it into
        DO_SET_MODE and answers as for that command."""
        main, sub = modes.px4_mode(custom)
        result = self.on_command(CMD_DO_SET_MODE, (float(base_mode), main, sub), now_us)
        return CMD_DO_SET_MODE, DENIED if result is None else result

    def _say(self, text: str, severity: int = SEVERITY_INFO) -> None:
        self.texts.append((severity, text))

    @property
    def last_setpoint(self) -> Setpoint | None:
        return self._last_sp

    def offboard_alive(self, now_us: int) -> bool:
        """Proof of life: a stream of at least min_count per window over the last window.

        With the defaults (2 in 1 s): at least 2 valid setpoints in the last second, none of the
        gaps between them (nor the time since the last) longer than 0.5 s.
        """
        self._prune(now_us)
        if len(self._sp_times) < self.p.proof_of_life_min_count or self._stream_lost(now_us):
            return False
        max_gap = _us(self.p.proof_of_life_window_s) // self.p.proof_of_life_min_count
        prev = self._sp_times[0]
        for t in self._sp_times:
            if t - prev > max_gap:
                return False
            prev = t
        return now_us - prev <= max_gap

    # ---- inputs ---------------------------------------------------------------------------
    def on_setpoint(self, sp: Setpoint) -> None:
        """A valid setpoint arrived (any mode: the stream is what proves life)."""
        self.counters.setpoints_valid += 1
        self._sp_times.append(sp.t_us)
        self._prune(sp.t_us)
        self._last_sp = sp
        self._last_valid_us = sp.t_us
        if self.main == Main.OFFBOARD and self.armed:
            self.counters.setpoints_applied += 1

    def on_command(self, command: int, params: tuple[float, ...], now_us: int) -> int | None:
        """Handle an autopilot COMMAND_LONG/INT; -> MAV_RESULT, or None if not ours.

        params: param1..param7 (NaN allowed where unused).
        """
        self._now_us = now_us
        name = {
            CMD_COMPONENT_ARM_DISARM: "arm_disarm",
            CMD_DO_SET_MODE: "set_mode",
            CMD_NAV_LAND: "land",
            CMD_NAV_LOITER_UNLIM: "loiter",
        }.get(command)
        if name is None:
            return None
        self.counters.commands[name] = self.counters.commands.get(name, 0) + 1
        if command == CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(params[0], params[1], now_us)
        if command == CMD_DO_SET_MODE:
            return self._set_mode(params[0], params[1], params[2], now_us)
        if command == CMD_NAV_LAND:
            if not self.armed:
                return DENIED
            self._enter(Main.AUTO, Sub.LAND)
            return ACCEPTED
        self._enter(Main.AUTO, Sub.LOITER)
        return ACCEPTED

    def update(
        self,
        now_us: int,
        landed: bool,
        pos_ned_m: np.ndarray,
        yaw_rad: float,
        vel_ned_m_s: np.ndarray | None = None,
    ) -> None:
        """Advance the timers: offboard loss, failsafe hold -> land, landing -> disarm."""
        self._now_us = now_us
        self._landed = landed
        self._pos = pos_ned_m
        self._yaw = yaw_rad
        if self.main == Main.OFFBOARD and self._stream_lost(now_us):
            if self.armed:
                self.counters.failsafes += 1
                self.failsafe = "hold"
                self._failsafe_start_us = now_us
                self._enter(Main.AUTO, Sub.LOITER, keep_failsafe=True)
                self._say("Failsafe: no offboard setpoints, holding", SEVERITY_CRITICAL)
                if landed or self.p.offboard_loss_action == OBL_LAND:
                    self.failsafe = "land"
                    self._enter(Main.AUTO, Sub.LAND, keep_failsafe=True)
            else:
                self._enter(Main.AUTO, Sub.LOITER)
        held_us = now_us - self._failsafe_start_us
        if self.failsafe == "hold" and held_us >= _us(self.p.failsafe_hold_s):
            self.failsafe = "land"
            self._enter(Main.AUTO, Sub.LAND, keep_failsafe=True)
        landing = self.main == Main.AUTO and self.sub == Sub.LAND
        if self.armed and landing and landed:
            if self._landed_since_us is None:
                self._landed_since_us = now_us
            elif now_us - self._landed_since_us >= _us(self.p.land_disarm_s):
                self._disarm()
        else:
            self._landed_since_us = None

    def steady_through(self, t_us: int) -> bool:
        """Would ``update`` at every physics step from now to t_us, the landed state unchanged,
        change nothing but the inputs it keeps (time, landed, position, yaw), and ``demand``
        stay what it is? (No timer of the commander runs out by then; its conditions only
        become true with time, so the last step decides.) Conservative: False when unsure."""
        if self.failsafe == "hold" or (self.main == Main.AUTO and self.sub == Sub.LAND):
            return False  # the hold and landing timers run
        return not (self.main == Main.OFFBOARD and self._stream_lost(t_us))

    def demand(self) -> Demand:
        """What to fly now, from the mode, the arming state and the latest setpoint."""
        if not self.armed:
            return Demand("off")
        if self.main == Main.OFFBOARD and self._last_sp is not None:
            sp = self._last_sp
            if sp.q_wxyz is not None:
                return Demand("attitude", thrust=sp.thrust, q_wxyz=sp.q_wxyz)
            return Demand("rates", thrust=sp.thrust, rates_frd_rad_s=sp.rates_frd_rad_s)
        if self._landed and not (self.main == Main.AUTO and self.sub == Sub.LAND):
            return Demand("idle")
        kind = "land" if (self.main == Main.AUTO and self.sub == Sub.LAND) else "hold"
        return Demand(kind, pos_sp_ned_m=self._hold_pos.copy(), yaw_sp_rad=self._hold_yaw)

    # ---- internals ------------------------------------------------------------------------
    def _prune(self, now_us: int) -> None:
        window = _us(self.p.proof_of_life_window_s)
        while self._sp_times and self._sp_times[0] <= now_us - window:
            self._sp_times.popleft()

    def _stream_lost(self, now_us: int) -> bool:
        if self._last_valid_us is None:
            return True
        return now_us - self._last_valid_us > _us(self.p.offboard_loss_timeout_s)

    def _enter(self, main: int, sub: int = 0, keep_failsafe: bool = False) -> None:
        if not keep_failsafe:
            self.failsafe = None
        if (main, sub) != (self.main, self.sub):
            if main != Main.OFFBOARD:
                self._hold_pos = np.array(self._pos, dtype=float)
                self._hold_yaw = self._yaw
            self.main, self.sub = main, (sub if main == Main.AUTO else 0)
            self._say(f"Mode: {self.mode_name}")
        self.changed = True

    def _disarm(self) -> None:
        self.armed = False
        self.failsafe = None
        self._landed_since_us = None
        self.changed = True
        self._say("Disarmed")

    def _deny_arming(self, why: str, result: int = DENIED) -> int:
        self._say(f"Arming denied: {why}", SEVERITY_CRITICAL)
        return result

    def _arm_disarm(self, p1: float, p2: float, now_us: int) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return DENIED
        force = round(p2) == FORCE_MAGIC
        if p1 == 1.0:
            if self.armed:
                return ACCEPTED
            if not self._landed and not force:
                return self._deny_arming("not landed")
            if self.main == Main.AUTO and self.sub == Sub.LAND:
                return self._deny_arming("landing")
            if self.main == Main.OFFBOARD and not self.offboard_alive(now_us):
                return self._deny_arming("no offboard signal", TEMPORARILY_REJECTED)
            if self.main in (Main.MANUAL, Main.ACRO, Main.STABILIZED):
                return self._deny_arming("manual control lost")
            if not self.prearm_ok(now_us) and not force:
                return self._deny_arming("preflight checks not passed", TEMPORARILY_REJECTED)
            self.armed = True
            self._hold_pos = np.array(self._pos, dtype=float)
            self._hold_yaw = self._yaw
            self.changed = True
            self._say("Armed by external command")
            return ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return ACCEPTED
            if not self._landed and not force:
                return DENIED
            self._disarm()
            return ACCEPTED
        return DENIED

    def _set_mode(self, base: float, main_f: float, sub_f: float, now_us: int) -> int:
        if not all(math.isfinite(v) for v in (base, main_f, sub_f)):
            return DENIED
        if not int(base) & FLAG_CUSTOM:
            return DENIED
        main, sub = int(main_f), int(sub_f)
        if main == Main.OFFBOARD:
            if not self.offboard_alive(now_us):
                return TEMPORARILY_REJECTED
            self._enter(Main.OFFBOARD)
            return ACCEPTED
        if main == Main.AUTO:
            if sub not in (Sub.LOITER, Sub.LAND):
                return DENIED
            if sub == Sub.LAND and not self.armed:
                self._enter(Main.AUTO, Sub.LAND)
                return ACCEPTED
            self._enter(Main.AUTO, sub)
            return ACCEPTED
        if main in (Main.POSCTL, Main.ALTCTL):
            self._enter(main)
            return ACCEPTED
        # MANUAL, STABILIZED, ACRO need a manual control input the stub does not have.
        return DENIED


def _us(seconds: float) -> int:
    return round(seconds * 1e6)
