"""The stub's ArduCopter personality (``sitl-stub --autopilot ardupilot``): modes, arming, guided
attitude targets and GUID_TIMEOUT, without I/O.

The same interface as the PX4 commander (``sitl_stub.autopilot.Autopilot``), the behaviour of
ArduCopter 4.x as seen on the wire (the reference is the real SITL in ``../shared/sitl``):

- HEARTBEAT: MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the mode number (STABILIZE 0, ALT_HOLD
  2, GUIDED 4, LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17, GUIDED_NOGPS 20); it boots
  disarmed in STABILIZE.
- Modes by MAV_CMD_DO_SET_MODE (param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 the
  mode) or SET_MODE (ACKed as command 11); a mode it cannot enter is FAILED, as ArduPilot
  answers. No RC: STABILIZE / ALT_HOLD / POSHOLD / LOITER / BRAKE hold where they are (the
  sticks centred); RTL flies home at its altitude, then lands; LAND lands and disarms.
- Arming: pre-arm checks passed (``prearm_s`` after boot), landed, a mode that allows arming
  (not LAND, RTL, BRAKE); refusals are FAILED with a "PreArm:"/"Arm:" STATUSTEXT. Disarming in
  the air needs param2 = 21196.
- GUIDED and GUIDED_NOGPS fly SET_ATTITUDE_TARGET. Thrust: GUID_OPTIONS bit 3 set, it is
  thrust (0..1 of the maximum); clear, it is a climb rate: 0.5 holds the altitude, 1 climbs at
  WPNAV_SPEED_UP, 0 descends at WPNAV_SPEED_DN, flown by a vertical-speed loop around
  MOT_THST_HOVER. Without a new target for GUID_TIMEOUT the vehicle levels and holds its
  altitude (climb rate 0) until one comes (counted as a failsafe, the mode stays).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from offboard.protocol import ids, modes
from offboard.protocol.modes import CopterMode as Mode
from sitl_stub import autopilot as ap
from sitl_stub.params import INT32, Parameters, ParamSpec

ACCEPTED, DENIED, FAILED = ap.ACCEPTED, ap.DENIED, ap.FAILED
CMD_SET_MODE_MESSAGE = ids.mavlink.MAVLINK_MSG_ID_SET_MODE  # 11: ArduPilot ACKs SET_MODE so
ARM_FORCE_MAGIC = ids.ARM_FORCE_MAGIC  # 21196
ARM_FORCE_CHECKS_MAGIC = 2989  # ArduPilot: arm without the pre-arm checks

COMMANDS: dict[int, ap.CommandRule] = {
    ap.CMD_COMPONENT_ARM_DISARM: ((0,), {1: 0.0}),
    ap.CMD_DO_SET_MODE: ((0, 1), {}),
    ap.CMD_NAV_LAND: ((), {}),
    ap.CMD_NAV_LOITER_UNLIM: ((), {}),
    ids.mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: ((), {}),
}
"""ArduCopter's commands the stub handles and the params each reads (see ap.CommandRule)."""

GUIDED_MODES = (Mode.GUIDED, Mode.GUIDED_NOGPS)
HOLD_MODES = (Mode.STABILIZE, Mode.ALT_HOLD, Mode.LOITER, Mode.POSHOLD, Mode.BRAKE)
SETTABLE = (*HOLD_MODES, *GUIDED_MODES, Mode.RTL, Mode.LAND)
NOT_ARMABLE = (Mode.LAND, Mode.RTL, Mode.BRAKE)
CLIMB_GAIN_1_S = 3.0  # vertical-speed error -> acceleration (climb-rate guided thrust)
CLIMB_I_1_S = 0.5  # its integral (normalized thrust per m/s per s), as ArduPilot's VEL_Z PID
CLIMB_I_MAX = 0.3


@dataclass
class CopterParams:
    """ArduCopter's tunables the stub has (parameter names and units in brackets)."""

    guid_options: int = 0  # [GUID_OPTIONS] bit 3: SET_ATTITUDE_TARGET thrust is thrust
    guid_timeout_s: float = 3.0  # [GUID_TIMEOUT] s
    hover_thrust: float = 0.5  # [MOT_THST_HOVER] the climb-rate loop's feed-forward
    land_speed_m_s: float = 0.5  # [LAND_SPEED] cm/s
    speed_up_m_s: float = 2.5  # [WPNAV_SPEED_UP] cm/s
    speed_down_m_s: float = 1.5  # [WPNAV_SPEED_DN] cm/s
    land_disarm_s: float = 0.0  # landed in LAND -> disarmed at once (as the real SITL does)
    prearm_s: float = 0.0  # pre-arm checks pass this long after boot


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("GUID_OPTIONS", "guid_options", INT32, lo=0, hi=65535),
    ParamSpec("GUID_TIMEOUT", "guid_timeout_s", lo=0.1, hi=5.0),
    ParamSpec("LAND_SPEED", "land_speed_m_s", lo=30.0, hi=200.0, scale=0.01),
    ParamSpec("MOT_THST_HOVER", "hover_thrust", lo=0.125, hi=0.6875),
    ParamSpec("WPNAV_SPEED_DN", "speed_down_m_s", lo=10.0, hi=500.0, scale=0.01),
    ParamSpec("WPNAV_SPEED_UP", "speed_up_m_s", lo=10.0, hi=1000.0, scale=0.01),
)


class ArduCopter:
    """ArduCopter's mode and arming logic; the same interface as ``ap.Autopilot``."""

    AUTOPILOT_TYPE = ids.AUTOPILOT_ARDUPILOTMEGA
    NAME = "ArduCopter"
    COMMANDS = COMMANDS

    def __init__(self, params: CopterParams | None = None, gravity_m_s2: float = 9.81) -> None:
        self.p = params or CopterParams()
        self.params = Parameters(PARAM_SPECS, self.p)
        self.gravity_m_s2 = gravity_m_s2
        self.armed = False
        self.mode: int = Mode.STABILIZE
        self.failsafe: str | None = None  # None | 'guid_timeout'
        self.counters = ap.Counters()
        self.texts: list[tuple[int, str]] = []
        self.changed = False
        self._sp_times: deque[int] = deque()
        self._last_sp: ap.Setpoint | None = None
        self._landed = True
        self._landed_since_us: int | None = None
        self._pos = np.zeros(3)
        self._vel = np.zeros(3)
        self._yaw = 0.0
        self._hold_pos = np.zeros(3)
        self._hold_yaw = 0.0
        self._rtl_landing = False
        self._now_us = 0
        self._climb_int = 0.0

    # ---- what the HEARTBEAT shows ---------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        return int(self.mode)

    @property
    def base_mode(self) -> int:
        flags = ap.FLAG_CUSTOM | ap.FLAG_MANUAL_INPUT | ap.FLAG_STABILIZE
        if self.mode in (*GUIDED_MODES, Mode.RTL, Mode.AUTO):
            flags |= ap.FLAG_GUIDED
        if self.armed:
            flags |= ap.FLAG_ARMED
        return flags

    @property
    def system_status(self) -> int:
        return ap.STATE_ACTIVE if self.armed else ap.STATE_STANDBY

    @property
    def mode_name(self) -> str:
        return modes.copter_mode_name(self.mode)

    @property
    def flying_external(self) -> bool:
        return self.mode in GUIDED_MODES

    @property
    def landing(self) -> bool:
        return self.mode == Mode.LAND or (self.mode == Mode.RTL and self._rtl_landing)

    @property
    def last_setpoint(self) -> ap.Setpoint | None:
        return self._last_sp

    def prearm_ok(self, now_us: int) -> bool:
        return now_us >= round(self.p.prearm_s * 1e6)

    def offboard_alive(self, now_us: int) -> bool:
        """A target newer than GUID_TIMEOUT (ArduCopter needs no stream before the switch)."""
        sp = self._last_sp
        return sp is not None and now_us - sp.t_us <= round(self.p.guid_timeout_s * 1e6)

    # ---- inputs ---------------------------------------------------------------------------
    def on_setpoint(self, sp: ap.Setpoint) -> None:
        self.counters.setpoints_valid += 1
        self._last_sp = sp
        if self.flying_external and self.armed:
            self.counters.setpoints_applied += 1
        if self.failsafe == "guid_timeout":
            self.failsafe = None

    def on_command(self, command: int, params: tuple[float, ...], now_us: int) -> int | None:
        """An ArduCopter command -> MAV_RESULT, or None if not one of its own."""
        self._now_us = now_us
        name = {
            ap.CMD_COMPONENT_ARM_DISARM: "arm_disarm",
            ap.CMD_DO_SET_MODE: "set_mode",
            ap.CMD_NAV_LAND: "land",
            ap.CMD_NAV_LOITER_UNLIM: "loiter",
            ids.mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "rtl",
        }.get(command)
        if name is None:
            return None
        self.counters.commands[name] = self.counters.commands.get(name, 0) + 1
        if command == ap.CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(params[0], params[1])
        if command == ap.CMD_DO_SET_MODE:
            return self._set_mode(params[0], params[1])
        target = {"land": Mode.LAND, "loiter": Mode.LOITER, "rtl": Mode.RTL}[name]
        return ACCEPTED if self._enter(target) else FAILED

    def on_set_mode_message(self, base_mode: int, custom: int, now_us: int) -> tuple[int, int]:
        """SET_MODE (message 11) -> (11, MAV_RESULT): ArduPilot ACKs it as command 11."""
        self._now_us = now_us
        return CMD_SET_MODE_MESSAGE, self._set_mode(float(base_mode), float(custom))

    def update(
        self,
        now_us: int,
        landed: bool,
        pos_ned_m: np.ndarray,
        yaw_rad: float,
        vel_ned_m_s: np.ndarray | None = None,
    ) -> None:
        """Advance the timers: GUID_TIMEOUT, RTL's landing, landing -> disarm."""
        self._landed = landed
        self._pos = pos_ned_m
        self._yaw = yaw_rad
        if vel_ned_m_s is not None:
            self._vel = vel_ned_m_s
        dt_s = (now_us - self._now_us) / 1e6
        self._now_us = now_us
        climb = self._climb_setpoint()
        if climb is None or not self.armed or landed:
            self._climb_int = 0.0
        else:
            err_up = climb + float(self._vel[2])
            self._climb_int = float(
                np.clip(self._climb_int + CLIMB_I_1_S * err_up * dt_s, -CLIMB_I_MAX, CLIMB_I_MAX)
            )
        if self.armed and self.flying_external and self._last_sp is not None:
            if not self.offboard_alive(now_us) and self.failsafe is None:
                self.failsafe = "guid_timeout"
                self.counters.failsafes += 1
                self._say("Guided: attitude target timed out, levelling", ap.SEVERITY_WARNING)
        if self.mode == Mode.RTL and not self._rtl_landing:
            if float(np.linalg.norm(self._pos[:2])) < 0.5:
                self._rtl_landing = True
        if self.armed and self.landing and landed:
            if self._landed_since_us is None:
                self._landed_since_us = now_us
            elif now_us - self._landed_since_us >= round(self.p.land_disarm_s * 1e6):
                self._disarm()
        else:
            self._landed_since_us = None

    def steady_through(self, t_us: int) -> bool:
        """As ``Autopilot.steady_through``: only disarmed outside RTL here (armed, the climb
        integrator and the guided timeout run at every step)."""
        return not self.armed and self.mode != Mode.RTL

    def demand(self) -> ap.Demand:
        if not self.armed:
            return ap.Demand("off")
        sp = self._last_sp
        if self.flying_external and sp is not None:
            if self.failsafe == "guid_timeout":
                level = np.array([math.cos(self._yaw / 2), 0.0, 0.0, math.sin(self._yaw / 2)])
                return ap.Demand("attitude", thrust=self._climb_thrust(0.0), q_wxyz=level)
            thrust = sp.thrust
            if not self.p.guid_options & modes.GUID_OPTIONS_REAL_THRUST:
                thrust = self._climb_thrust(self._climb_rate(sp.thrust))
            if sp.q_wxyz is not None:
                return ap.Demand("attitude", thrust=thrust, q_wxyz=sp.q_wxyz)
            return ap.Demand("rates", thrust=thrust, rates_frd_rad_s=sp.rates_frd_rad_s)
        if self._landed and not self.landing:
            return ap.Demand("idle")
        if self.landing:
            return ap.Demand("land", pos_sp_ned_m=self._hold_pos.copy(), yaw_sp_rad=self._hold_yaw)
        pos = self._hold_pos.copy()
        if self.mode == Mode.RTL:
            pos[:2] = 0.0
        return ap.Demand("hold", pos_sp_ned_m=pos, yaw_sp_rad=self._hold_yaw)

    # ---- internals ------------------------------------------------------------------------
    def _climb_setpoint(self) -> float | None:
        """The climb rate (m/s up) the guided mode flies now, None if it flies thrust."""
        sp = self._last_sp
        if not self.flying_external or sp is None:
            return None
        if self.failsafe == "guid_timeout":
            return 0.0
        if self.p.guid_options & modes.GUID_OPTIONS_REAL_THRUST:
            return None
        return self._climb_rate(sp.thrust)

    def _climb_rate(self, thrust: float) -> float:
        """Guided thrust field read as a climb rate (m/s, up): 0.5 holds."""
        c = (thrust - 0.5) * 2.0
        return c * (self.p.speed_up_m_s if c > 0 else self.p.speed_down_m_s)

    def _climb_thrust(self, climb_m_s: float) -> float:
        """Normalized thrust for a climb rate (m/s up), vertical-speed loop around hover."""
        err_up = climb_m_s - (-float(self._vel[2]))
        acc_up = CLIMB_GAIN_1_S * err_up
        thrust = self.p.hover_thrust * (1.0 + acc_up / self.gravity_m_s2) + self._climb_int
        return float(np.clip(thrust, 0.0, 1.0))

    def _say(self, text: str, severity: int = ap.SEVERITY_INFO) -> None:
        self.texts.append((severity, text))

    def _enter(self, mode: int) -> bool:
        if mode not in SETTABLE:
            return False
        if mode != self.mode:
            self._hold_pos = np.array(self._pos, dtype=float)
            self._hold_yaw = self._yaw
            self._rtl_landing = False
            self.mode = mode
            self._say(f"Mode {self.mode_name}")
        self.failsafe = None
        self.changed = True
        return True

    def _set_mode(self, base: float, mode_f: float) -> int:
        if not (math.isfinite(base) and math.isfinite(mode_f)):
            return DENIED
        if not 0 <= base <= 255 or mode_f != round(mode_f) or not 0 <= mode_f <= 255:
            return DENIED
        if not int(base) & ap.FLAG_CUSTOM:
            return FAILED
        return ACCEPTED if self._enter(int(mode_f)) else FAILED

    def _disarm(self) -> None:
        self.armed = False
        self.failsafe = None
        self._landed_since_us = None
        self.changed = True
        self._say("Disarming motors")

    def _refuse(self, text: str) -> int:
        self._say(text, ap.SEVERITY_CRITICAL)
        return FAILED

    def _arm_disarm(self, p1: float, p2: float) -> int:
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return DENIED
        force = round(p2) == ARM_FORCE_MAGIC if abs(p2) < 1e9 else False
        skip_checks = force or (round(p2) == ARM_FORCE_CHECKS_MAGIC if abs(p2) < 1e9 else False)
        if p1 == 1.0:
            if self.armed:
                return ACCEPTED
            if not skip_checks and not self.prearm_ok(self._now_us):
                return self._refuse("PreArm: checks not passed yet")
            if self.mode in NOT_ARMABLE:
                return self._refuse("Arm: Mode not armable")
            if not self._landed and not force:
                return self._refuse("Arm: not landed")
            self.armed = True
            self._hold_pos = np.array(self._pos, dtype=float)
            self._hold_yaw = self._yaw
            self.changed = True
            self._say("Arming motors")
            return ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return ACCEPTED
            if not self._landed and not force:
                return self._refuse("Disarm: in flight")
            self._disarm()
            return ACCEPTED
        return DENIED
