"""PX4's OFFBOARD mode (custom main mode 6): setpoints from SET_POSITION_TARGET_LOCAL_NED and
SET_POSITION_TARGET_GLOBAL_INT move the state machine's hold point.

* Setpoints: per axis a position (type_mask bit clear for x/y/z) is the hold point's
  coordinate; otherwise a velocity (vx/vy/vz bit clear) integrates into it at each control step
  (the law has no velocity path: it holds a point, so a velocity setpoint is a point moving at
  that velocity); an axis with neither keeps its coordinate. Yaw (bit 1024 clear) in rad, else
  yaw rate (bit 2048 clear) integrates into the yaw setpoint. Acceleration and force setpoints
  are refused (the law cannot track them). LOCAL_NED frame (1) only for the local message;
  GLOBAL_INT (5, altitude AMSL) and GLOBAL_RELATIVE_ALT_INT (6, above home) for the global one.
  A used field that is not finite refuses the whole setpoint.
* Entering (DO_SET_MODE main 6) is refused, as PX4's commander refuses it, unless a setpoint
  arrived within COM_OF_LOSS_T; in the air only (PX4 also lets a vehicle arm in OFFBOARD on the
  ground; here a take-off comes first).
* Loss: no setpoint for COM_OF_LOSS_T while in OFFBOARD -> COM_OBL_RC_ACT's action with a
  CRITICAL STATUSTEXT "failsafe: offboard lost". PX4's values: 0 Position, 1 Altitude,
  2 Manual (without sticks each holds the current point here, as PX4 falls back to Hold
  without manual control), 3 Return, 4 Land, 5 Hold; 6 Terminate and 7 Disarm are not offered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.modes import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    FlightStateMachine,
    Outcome,
    Status,
)
from hil.wire import mavlink2

__all__ = ["OFFBOARD_MESSAGES", "Offboard", "Setpoint", "parse_setpoint"]

M = mavlink2
OFFBOARD_MESSAGES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")

IGNORE_POS = (1, 2, 4)
IGNORE_VEL = (8, 16, 32)
IGNORE_ACC = 64 | 128 | 256
FORCE = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
MAX_SPEED_M_S = 20.0  # a velocity setpoint faster than this is refused
GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
RETURN_ACTION, LAND_ACTION = 3, 4


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One offboard setpoint, NED: per axis a position (m) or None, a velocity (m/s) or None;
    yaw (rad) or None, yaw rate (rad/s) or None."""

    pos: tuple[float | None, float | None, float | None]
    vel: tuple[float | None, float | None, float | None]
    yaw: float | None
    yaw_rate: float | None


def parse_setpoint(msg: Any, to_ned: Any = None, home: tuple[float, float] | None = None):
    """A :class:`Setpoint` of a SET_POSITION_TARGET_* message, or a reason (str) it is refused.

    ``to_ned(lat, lon) -> (n, e) | None`` and ``home`` = (home down NED m, home altitude AMSL m)
    are needed for the global message only."""
    mask = int(msg.type_mask)
    kind = msg.get_type()
    if mask & FORCE or (~mask) & IGNORE_ACC:
        return "acceleration/force setpoints not supported"
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            return f"frame {msg.coordinate_frame} not supported (LOCAL_NED 1 only)"
        raw = (msg.x, msg.y, msg.z)
    else:
        if msg.coordinate_frame not in GLOBAL_FRAMES:
            return f"frame {msg.coordinate_frame} not supported (GLOBAL_INT 5 or 6)"
        raw = (None, None, None)
        if not mask & 1 or not mask & 2:
            if mask & 1 or mask & 2:
                return "latitude and longitude must both be given"
            if to_ned is None:
                return "no position reference yet"
            lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return "latitude/longitude out of range"
            ne = to_ned(lat, lon)
            if ne is None:
                return "no position reference yet"
            raw = (ne[0], ne[1], None)
        if not mask & 4:
            if home is None:
                return "no home yet"
            if not math.isfinite(msg.alt):
                return "setpoint alt not finite"
            above = msg.alt - home[1] if msg.coordinate_frame == M.MAV_FRAME_GLOBAL_INT else msg.alt
            raw = (raw[0], raw[1], home[0] - above)
    pos = tuple(None if mask & bit else float(v) for bit, v in zip(IGNORE_POS, raw, strict=True))
    vel = tuple(
        None if mask & bit else float(v)
        for bit, v in zip(IGNORE_VEL, (msg.vx, msg.vy, msg.vz), strict=True)
    )
    yaw = None if mask & IGNORE_YAW else float(msg.yaw)
    yaw_rate = None if mask & IGNORE_YAW_RATE else float(msg.yaw_rate)
    used = [v for v in (*pos, *vel, yaw, yaw_rate) if v is not None]
    if not all(math.isfinite(v) for v in used):
        return "setpoint has a field that is not finite"
    if any(v is not None and abs(v) > MAX_SPEED_M_S for v in vel):
        return f"velocity setpoint above {MAX_SPEED_M_S:g} m/s"
    return Setpoint(pos, vel, yaw, yaw_rate)  # type: ignore[arg-type]


class Offboard:
    """OFFBOARD mode of one state machine: keeps the last setpoint and when it came (the
    state machine's clock, s), moves the hold point, runs the loss failsafe."""

    def __init__(self, sm: FlightStateMachine) -> None:
        self.sm = sm
        self.setpoint: Setpoint | None = None
        self.received_at: float | None = None
        self._last_t: float | None = None

    @property
    def active(self) -> bool:
        """OFFBOARD is the mode now."""
        return self.sm.offboard

    def receive(self, setpoint: Setpoint, t: float) -> None:
        """A new setpoint at time ``t`` (s); in OFFBOARD its positions apply at once."""
        self.setpoint = setpoint
        self.received_at = t
        if self.active:
            self._apply(setpoint, 0.0)

    def fresh(self, t: float) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T of ``t``."""
        if self.received_at is None:
            return False
        return t - self.received_at <= self.sm.params.get("COM_OF_LOSS_T")

    def start(self, status: Status) -> Outcome:
        """DO_SET_MODE OFFBOARD: refused without a recent setpoint (as PX4) or on the ground."""
        if not self.fresh(status.time_s):
            return Outcome(DENIED, "Switching to Offboard is currently not available: "
                                   "no offboard setpoints")  # fmt: skip
        if status.pos_ned is None:
            return Outcome(TEMPORARILY_REJECTED, "no position estimate")
        out = self.sm.enter_offboard(status)
        if out.result == ACCEPTED:
            self._last_t = status.time_s
            self._apply(self.setpoint, 0.0)
        return out

    def update(self, status: Status) -> str | None:
        """Advance one control step: integrate velocities, check the loss; returns the failsafe
        STATUSTEXT when it fires."""
        t = status.time_s
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        if not self.active:
            return None
        if not self.fresh(t) or status.pos_ned is None:
            return self._lost(status)
        self._apply(self.setpoint, dt)
        return None

    def _apply(self, sp: Setpoint | None, dt: float) -> None:
        if sp is None:
            return
        point = self.sm.point
        for i in range(3):
            if sp.pos[i] is not None:
                point[i] = sp.pos[i]
            elif sp.vel[i] is not None:
                point[i] += sp.vel[i] * dt
        yaw = self.sm.yaw_setpoint
        if sp.yaw is not None:
            yaw = sp.yaw
        elif sp.yaw_rate is not None:
            yaw += sp.yaw_rate * dt
        # never below the ground under home
        point[2] = min(point[2], float(self.sm.home_ned[2]))
        self.sm.set_offboard_point(point, math.remainder(yaw, math.tau))

    def _lost(self, status: Status) -> str:
        silence = math.inf if self.received_at is None else status.time_s - self.received_at
        action = int(self.sm.params.get("COM_OBL_RC_ACT"))
        self.sm.offboard = False
        if status.pos_ned is None or action == LAND_ACTION:
            here = self.sm.point if status.pos_ned is None else np.asarray(status.pos_ned)
            self.sm.land(status, (float(here[0]), float(here[1])))
            what = "landing"
        elif action == RETURN_ACTION and self.sm.return_to_launch(status).accepted:
            what = "returning"
        else:
            self.sm.hold(status)
            self.sm.set_offboard_point(np.array(status.pos_ned, dtype=float), status.yaw)
            what = "holding"
        return f"failsafe: offboard lost for {silence:.2f} s, {what}"
