"""PX4's Position (POSCTL) and Altitude (ALTCTL) modes flown with MANUAL_CONTROL sticks, and
PX4's manual-control-loss failsafe.

Sticks (MANUAL_CONTROL, PX4's convention): ``x`` pitch (forward +), ``y`` roll (right +),
``r`` yaw (clockwise +), each -1000..1000; ``z`` throttle 0..1000 with 500 centred. Each axis
is normalised to -1..1 and shaped by PX4's deadzone MPC_HOLD_DZ: within it the axis is 0, beyond
it rescaled linearly to reach 1 at full deflection (PX4 with MPC_XY_MAN_EXPO = MPC_Z_MAN_EXPO =
MPC_YAW_EXPO = 0: no exponential curve here).

* POSCTL: the pitch/roll sticks ask for a horizontal velocity in the heading frame, up to
  MPC_VEL_MANUAL; throttle for a climb up to MPC_Z_VEL_MAX_UP or a descent up to
  MPC_Z_VEL_MAX_DN; yaw for a yaw rate up to MPC_MAN_Y_MAX (deg/s). With a stick centred the
  vehicle brakes and holds where it stopped: the horizontal point is locked once the speed is
  below MPC_HOLD_MAX_XY (as PX4's FlightTaskManualPosition), the altitude once the vertical
  speed is below ``HOLD_MAX_Z`` (m/s).
* ALTCTL: vertical and yaw as POSCTL (altitude held with the throttle centred). Horizontally PX4
  maps the sticks to a tilt; here, a deliberate simplification, they ask for a horizontal
  velocity (as in POSCTL) and there is no position hold: with the sticks centred the velocity
  setpoint is zero and the point follows the vehicle, so it drifts with what the velocity loop
  does not reject, as a PX4 vehicle in Altitude mode does.

The control law tracks a point with a speed limit; a velocity is asked for by a point
``LEAD_M`` ahead in the commanded direction and the limit at the commanded speed, so the law
flies exactly the stick's velocity (its position gain times the lead is above any limit).

Manual-control loss (PX4's commander): in POSCTL or ALTCTL, no MANUAL_CONTROL for COM_RC_LOSS_T
(s) is a loss: STATUSTEXT CRITICAL "Manual control lost", the vehicle holds (AUTO.LOITER) for
COM_FAIL_ACT_T (s), then takes the action NAV_RCL_ACT says (PX4's INT32: 1 Hold, 2 Return
(AUTO.RTL, PX4's default), 3 Land; PX4's 5 Terminate and 6 Disarm are not offered). Sticks back
during the hold: the mode is resumed. COM_RCL_EXCEPT and COM_RC_IN_MODE are not parameters here
(the ground station's joystick is the only manual source).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.modes import ACCEPTED, DENIED, FlightState, Outcome, Status
from hil.wire import mavlink2

__all__ = ["ManualControl", "Sticks", "deadzone", "manual_heartbeat", "sticks_of"]

log = logging.getLogger(__name__)

POSCTL = "posctl"
ALTCTL = "altctl"
MAIN_MODES = {POSCTL: 3, ALTCTL: 2}  # PX4 custom main modes
LEAD_M = 50.0  # point ahead in a commanded direction (law: 0.6 (m/s)/m x 50 m > 20 m/s)
LEAD_Z_M = 20.0  # vertically (law: 1.2 (m/s)/m x 20 m > 8 m/s)
HOLD_MAX_Z = 0.3  # m/s: below this vertical speed the altitude is locked on a centred throttle


@dataclass(frozen=True, slots=True)
class Sticks:
    """Normalised sticks: ``pitch`` (forward +), ``roll`` (right +), ``throttle`` (up +),
    ``yaw`` (clockwise +), each in -1..1 (0 centred)."""

    pitch: float = 0.0
    roll: float = 0.0
    throttle: float = 0.0
    yaw: float = 0.0


def deadzone(value: float, dz: float) -> float:
    """PX4's stick deadzone: 0 within ``dz`` of centre, rescaled linearly to reach +-1 at full
    deflection beyond it; ``value`` clipped to -1..1 (``dz`` in 0..1)."""
    v = min(1.0, max(-1.0, value))
    if abs(v) <= dz:
        return 0.0
    return math.copysign((abs(v) - dz) / (1.0 - dz), v) if dz < 1.0 else 0.0


def sticks_of(msg: object, dz: float) -> Sticks | None:
    """The shaped sticks of a MANUAL_CONTROL (PX4's convention: x, y, r -1000..1000, z 0..1000
    with 500 centred), or None if a field is out of range."""
    x, y, z, r = (float(getattr(msg, f)) for f in ("x", "y", "z", "r"))
    if not all(-1000.0 <= v <= 1000.0 for v in (x, y, r)) or not 0.0 <= z <= 1000.0:
        return None
    return Sticks(deadzone(x / 1000.0, dz), deadzone(y / 1000.0, dz),
                  deadzone((z - 500.0) / 500.0, dz), deadzone(r / 1000.0, dz))  # fmt: skip


@dataclass
class ManualControl:
    """Manual modes of a :class:`FlightStateMachine` (``sm``); ``say(severity, text)`` sends a
    STATUSTEXT. Times ``now`` are the ground links' clock (s), as COM_DL_LOSS_T's."""

    sm: object
    say: Callable[[int, str], None]
    sticks: Sticks | None = None
    last_input: float | None = None
    lost_at: float | None = None  # loss detected (hold before the failsafe action)
    _lost_mode: str | None = None
    _last_sim: float | None = None
    _xy_locked: bool = True
    _z_locked: bool = True
    _now: float | None = None  # the last ``now`` seen

    # ------------------------------------------------------------------ inputs

    def on_input(self, msg: object, now: float) -> None:
        """A MANUAL_CONTROL addressed to us."""
        sticks = sticks_of(msg, self.sm.params.get("MPC_HOLD_DZ"))
        if sticks is None:
            log.warning("MANUAL_CONTROL out of range ignored")
            return
        self.sticks = sticks
        self.last_input = now
        self._now = now

    def has_input(self, now: float) -> bool:
        """Manual control is present: a MANUAL_CONTROL within COM_RC_LOSS_T."""
        return (self.last_input is not None
                and now - self.last_input < self.sm.params.get("COM_RC_LOSS_T"))  # fmt: skip

    def select(self, mode: str, status: Status) -> Outcome:
        """DO_SET_MODE to POSCTL or ALTCTL (``mode`` "posctl" or "altctl"): in the air, with
        manual control present (as of the last control step or input)."""
        sm, now = self.sm, self._now
        if not sm.state.in_air:
            return Outcome(DENIED, f"{mode.upper()}: take off first (not flying)")
        if status.pos_ned is None:
            return Outcome(DENIED, f"{mode.upper()}: no position estimate")
        if now is None or not self.has_input(now):
            return Outcome(DENIED, f"{mode.upper()}: no manual control (MANUAL_CONTROL)")
        sm.start_manual(mode, status)
        self.lost_at, self._lost_mode = None, None
        self._xy_locked = self._z_locked = False  # brake first, then lock
        self._last_sim = status.time_s
        return Outcome(ACCEPTED)

    # ------------------------------------------------------------------ every control step

    def update(self, status: Status, now: float) -> None:
        """Loss failsafe, then move the point from the sticks (in POSCTL or ALTCTL)."""
        sm, p = self.sm, self.sm.params
        self._now = now
        if self.lost_at is not None:
            self._while_lost(status, now)
            return
        if sm.manual is not None and getattr(sm, "offboard", False):
            sm.manual = None  # OFFBOARD was selected over it
        mode = sm.manual
        if mode is None:
            self._last_sim = None
            return
        if not self.has_input(now):
            silence = math.inf if self.last_input is None else now - self.last_input
            self.lost_at, self._lost_mode = now, mode
            sm.hold(status)
            sm.failsafe = "manual control lost"
            text = f"Manual control lost ({silence:.1f} s): hold, then {self._action()[0]}"
            log.warning(text)
            self.say(mavlink2.MAV_SEVERITY_CRITICAL, text)
            return
        if status.pos_ned is None:
            return
        dt = 0.0 if self._last_sim is None else max(0.0, status.time_s - self._last_sim)
        self._last_sim = status.time_s
        s = self.sticks or Sticks()
        pos = np.asarray(status.pos_ned, dtype=float)
        vel = np.zeros(3) if status.vel_ned is None else np.asarray(status.vel_ned, dtype=float)
        point = sm.point
        yaw = math.remainder(sm.yaw_setpoint + s.yaw * math.radians(p.get("MPC_MAN_Y_MAX")) * dt,
                             math.tau)  # fmt: skip
        # horizontal: stick velocity in the heading frame
        v_max = p.get("MPC_VEL_MANUAL")
        fwd, right = s.pitch, s.roll
        mag = min(1.0, math.hypot(fwd, right))
        speed = v_max
        if mag > 0.0:
            c, si = math.cos(yaw), math.sin(yaw)
            dn, de = (c * fwd - si * right) / math.hypot(fwd, right), \
                     (si * fwd + c * right) / math.hypot(fwd, right)  # fmt: skip
            point[0], point[1] = pos[0] + LEAD_M * dn, pos[1] + LEAD_M * de
            speed = mag * v_max
            self._xy_locked = False
        elif mode == ALTCTL or not self._xy_locked:
            point[0], point[1] = pos[0], pos[1]  # zero velocity setpoint: brake
            if mode == POSCTL and math.hypot(vel[0], vel[1]) < p.get("MPC_HOLD_MAX_XY"):
                self._xy_locked = True  # hold here from now on
        # vertical: throttle climb/descent rate
        up, down = p.get("MPC_Z_VEL_MAX_UP"), p.get("MPC_Z_VEL_MAX_DN")
        if s.throttle != 0.0:
            point[2] = pos[2] - math.copysign(LEAD_Z_M, s.throttle)
            if s.throttle > 0.0:
                up = s.throttle * up
            else:
                down = -s.throttle * down
            self._z_locked = False
        elif not self._z_locked:
            point[2] = pos[2]
            if abs(vel[2]) < HOLD_MAX_Z:
                self._z_locked = True
        sm.set_manual_point(point, yaw, speed, up, down)

    def _while_lost(self, status: Status, now: float) -> None:
        sm, p = self.sm, self.sm.params
        if sm.state is not FlightState.HOVER or sm.failsafe != "manual control lost":
            self.lost_at, self._lost_mode = None, None  # another mode was chosen meanwhile
            return
        if self.has_input(now):
            mode, self.lost_at, self._lost_mode = self._lost_mode, None, None
            sm.failsafe = None
            sm.start_manual(mode, status)
            self._xy_locked = self._z_locked = True
            self._last_sim = status.time_s
            self.say(mavlink2.MAV_SEVERITY_NOTICE, f"Manual control regained: {mode.upper()}")
            return
        if now - self.lost_at >= p.get("COM_FAIL_ACT_T"):
            self.lost_at, self._lost_mode = None, None
            action, start = self._action()
            out = start(status)
            text = f"Failsafe: manual control lost, {action}" if out.accepted else \
                f"Failsafe: manual control lost, {action} refused: {out.reason}"  # fmt: skip
            log.warning(text)
            self.say(mavlink2.MAV_SEVERITY_CRITICAL, text)
            if out.accepted:
                sm.failsafe = "manual control lost"


    def _action(self) -> tuple[str, Callable[[Status], Outcome]]:
        """NAV_RCL_ACT's name and the state machine's call that starts it."""
        sm = self.sm
        return {1: ("Hold", sm.hold), 2: ("Return", sm.return_to_launch),
                3: ("Land", sm.land)}[sm.params.get("NAV_RCL_ACT")]  # fmt: skip


def heartbeat_modes(mode: str, armed: bool) -> tuple[int, int]:
    """(base_mode, custom_mode) of PX4's HEARTBEAT in POSCTL or ALTCTL."""
    m = mavlink2
    flags = (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
             | m.MAV_MODE_FLAG_STABILIZE_ENABLED)  # fmt: skip
    if mode == POSCTL:
        flags |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return flags, MAIN_MODES[mode] << 16


def manual_heartbeat(sm: object, ready: bool) -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT in POSCTL or ALTCTL (``sm.manual``), so MAVSDK's flight_mode() reads
    POSCTL / ALTCTL and QGroundControl "Position" / "Altitude"."""
    from hil.autopilot import heartbeat as hb  # (heartbeat imports the state machine too)

    base, custom = heartbeat_modes(sm.manual, sm.armed)
    return mavlink2.MAVLink_heartbeat_message(
        hb.MAV_TYPE, mavlink2.MAV_AUTOPILOT_PX4, base, custom,
        hb.system_status(sm.state, ready, sm.failsafe), 3,
    )
