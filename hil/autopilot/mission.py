"""Missions: the MAVLink mission protocol as PX4 speaks it, and the executor that flies them.

Protocol (:class:`MissionManager`, wall clock, answers on the link a request came from):

==========================  =====================================================================
from the ground station     answer
==========================  =====================================================================
MISSION_COUNT n             MISSION_REQUEST_INT 0 .. n-1 (re-sent after ``RETRY_S``; the upload is
                            abandoned after ``TIMEOUT_S`` of silence), then MISSION_ACK. The new
                            mission replaces the old one only when every item is accepted.
                            n = 0 clears; n > ``MAX_ITEMS``: NO_SPACE; fence/rally: n = 0
                            accepted, else UNSUPPORTED
MISSION_ITEM_INT / _ITEM    checked (:func:`check_item`); a refused item ends the upload with its
                            MISSION_ACK result and a STATUSTEXT naming the item
MISSION_REQUEST_LIST        MISSION_COUNT (0 for fence and rally)
MISSION_REQUEST_INT / _REQ  MISSION_ITEM_INT / MISSION_ITEM (the legacy pair, for old tools)
MISSION_CLEAR_ALL           MISSION_ACK ACCEPTED (a mission being flown is paused: Hold)
MISSION_SET_CURRENT         MISSION_CURRENT (an invalid seq: STATUSTEXT, current unchanged)
==========================  =====================================================================

MISSION_CURRENT goes to every ground station at 1 Hz and at each change; MISSION_ITEM_REACHED
when an item is done. Commands (COMMAND_ACK by the autopilot): DO_SET_MODE AUTO.MISSION (176,
param1 bit 1, param2 4, param3 4) and MISSION_START (300) start or resume the mission;
DO_SET_MISSION_CURRENT (224) sets the current item; DO_CHANGE_SPEED (178, MAVSDK's
set_current_speed) the speed of the mission being flown, by its item's rules (DENIED outside a
mission: nothing else cruises here). Pausing is PX4's Hold (AUTO.LOITER, handled
by the state machine).

Items and the MISSION_ACK result of a refusal (``Refusal``):

====================  ===========================================================================
item                  parameters (MAVLink units), refused with
====================  ===========================================================================
16 NAV_WAYPOINT       param1 hold time s (0..3600, else INVALID_PARAM1), param2 acceptance radius
                      m (0/NaN: NAV_ACC_RAD; 0..100, else INVALID_PARAM2), param4 yaw
                      deg (NaN: keep)
19 NAV_LOITER_TIME    param1 time s (INVALID_PARAM1)
93 NAV_DELAY          param1 s: hold where the vehicle is (MAVSDK's loiter time); time of day
                      (param1 -1) not supported (INVALID_PARAM1); any frame
21 NAV_LAND           fly to x/y at the current altitude, land (x = y = 0: here)
20 NAV_RTL            fly to home at the current altitude, land
22 NAV_TAKEOFF        z altitude (NaN: MIS_TAKEOFF_ALT); from the ground, take off; x = y = 0: here
178 DO_CHANGE_SPEED   param1 speed type 0 air / 1 ground (else INVALID_PARAM1), param2 m/s: -1 or
                      NaN keep, -2 default, else 0 < v <= ``MAX_SPEED_M_S`` (40 km/h, the
                      paper's helicopter mode) or INVALID_PARAM2
any other command     UNSUPPORTED
====================  ===========================================================================

Frames of positional items: GLOBAL (0) and GLOBAL_INT (5) altitude above mean sea level,
GLOBAL_RELATIVE_ALT (3) and GLOBAL_RELATIVE_ALT_INT (6) altitude above home; any other frame
UNSUPPORTED_FRAME. Latitude out of range, or a point farther than ``MAX_DISTANCE_M`` from home:
INVALID_PARAM5_X; longitude: INVALID_PARAM6_Y; altitude not finite or outside ``MIN_ALT_M`` ..
``MAX_ALT_M`` above home: INVALID_PARAM7. Positions are converted to NED about the flight
controller's origin (:func:`plant.geodesy.geodetic_to_ned`) when the item is flown.

Execution (:class:`MissionExecutor`, simulation time, called at every control step): the hold
point of the control law moves along each leg at the commanded speed (default
``DEFAULT_SPEED_M_S``), never more than a look-ahead in front of the vehicle. Speeds above
``FLOWN_SPEED_MAX_M_S`` (3 m/s, the horizontal speed the control law follows; offline, the law
loses the vehicle when its position error grows quickly at 2 m/s or more) are accepted up to 40
km/h but flown at 3 m/s, with a STATUSTEXT saying so. An item is reached
within its acceptance radius (horizontally) and NAV_MC_ALT_RAD, then held for its
hold time, then MISSION_ITEM_REACHED. From the ground the mission takes off first (to the first
item's altitude, at least MIS_TAKEOFF_ALT, or as its NAV_TAKEOFF says). It lands at NAV_LAND /
NAV_RTL or after the last item; the state machine then disarms by itself. An item with
``autocontinue`` 0 is held until the current item is set again.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol

import numpy as np

from controller.modes import (
    DEFAULT_MAX_SPEED,
    FlightState,
    FlightStateMachine,
    Status,
)
from hil.autopilot.commands import CommandReply
from hil.autopilot.heartbeat import Px4AutoMode, Px4MainMode
from hil.autopilot.telemetry import statustexts
from hil.wire import mavlink2
from plant.geodesy import Home, geodetic_to_ned

__all__ = [
    "MAX_SPEED_M_S",
    "MISSION_MESSAGES",
    "MissionExecutor",
    "MissionManager",
    "Refusal",
    "WireItem",
    "check_item",
    "statustexts",
]

log = logging.getLogger(__name__)
M = mavlink2

MAX_SPEED_M_S = 40.0 / 3.6  # the paper's helicopter mode: up to 40 km/h
DEFAULT_SPEED_M_S = 2.5  # cruise speed until a DO_CHANGE_SPEED
FLOWN_SPEED_MAX_M_S = DEFAULT_MAX_SPEED  # what the control law follows (3 m/s): faster is capped
DEFAULT_ACCEPTANCE_M = 1.5  # NAV_ACC_RAD's default: the acceptance radius when an item gives none
VERTICAL_ACCEPTANCE_M = 0.8  # NAV_MC_ALT_RAD's default (PX4's)
MIN_ALT_M, MAX_ALT_M = 0.5, 120.0  # item altitude above home
MAX_DISTANCE_M = 1000.0  # item farther than this from home: refused
MAX_HOLD_S = 3600.0
MAX_ITEMS = 500
RETRY_S = 0.5  # upload: re-request an item after this silence (wall clock)
TIMEOUT_S = 5.0  # upload: abandon after this silence
CURRENT_PERIOD_S = 1.0  # MISSION_CURRENT rate (wall clock)
LOOKAHEAD_S, LOOKAHEAD_M = 2.5, 1.0  # the hold point runs at most v * 2.5 s + 1 m ahead

NAV_COMMANDS = (
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_TAKEOFF,
)  # fmt: skip
MISSION_MESSAGES = (  # handled by MissionManager.handle (all carry target_system/component)
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_ACK",
)  # fmt: skip
SUPPORTED_COMMANDS = (*NAV_COMMANDS, M.MAV_CMD_NAV_DELAY, M.MAV_CMD_DO_CHANGE_SPEED)
RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
MSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES = RELATIVE_FRAMES + MSL_FRAMES
INVALID_PARAM = {
    1: M.MAV_MISSION_INVALID_PARAM1, 2: M.MAV_MISSION_INVALID_PARAM2,
    4: M.MAV_MISSION_INVALID_PARAM4, 5: M.MAV_MISSION_INVALID_PARAM5_X,
    6: M.MAV_MISSION_INVALID_PARAM6_Y, 7: M.MAV_MISSION_INVALID_PARAM7,
}  # fmt: skip


def command_name(command: int) -> str:
    """``MAV_CMD_...`` name of a command number (or the number)."""
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


# ---------------------------------------------------------------------------------------------
# Items


@dataclass(frozen=True, slots=True)
class WireItem:
    """A mission item as MISSION_ITEM_INT carries it (x, y: degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = M.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_msg(cls, msg: Any) -> WireItem:
        """From a MISSION_ITEM_INT, or a legacy MISSION_ITEM (lat/lon in degrees)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            x, y = _deg_e7(x), _deg_e7(y)
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                   int(msg.autocontinue), float(msg.param1), float(msg.param2),
                   float(msg.param3), float(msg.param4), int(x), int(y), float(msg.z),
                   int(getattr(msg, "mission_type", 0)))  # fmt: skip

    def item_int(self, target: tuple[int, int], current: bool) -> Any:
        """MISSION_ITEM_INT to ``target`` (system, component)."""
        return M.MAVLink_mission_item_int_message(
            *target, self.seq, self.frame, self.command, int(current), self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z,
            self.mission_type,
        )  # fmt: skip

    def item_float(self, target: tuple[int, int], current: bool) -> Any:
        """Legacy MISSION_ITEM (lat/lon in degrees) to ``target``."""
        return M.MAVLink_mission_item_message(
            *target, self.seq, self.frame, self.command, int(current), self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x * 1e-7, self.y * 1e-7,
            self.z, self.mission_type,
        )  # fmt: skip

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def here(self) -> bool:
        """No position given (x = y = 0): where the vehicle is."""
        return self.x == 0 and self.y == 0


def _deg_e7(deg: float) -> int:
    if not math.isfinite(deg):
        return 0x7FFFFFFF  # refused by check_item as out of range
    return int(round(max(-(2**31), min(2**31 - 1, deg * 1e7))))


@dataclass(frozen=True, slots=True)
class Refusal:
    """Why an item or a mission is refused: a MAV_MISSION_RESULT and words."""

    result: int
    reason: str

    @property
    def result_name(self) -> str:
        entry = M.enums["MAV_MISSION_RESULT"].get(self.result)
        return entry.name if entry is not None else str(self.result)


def _bad(param: int, seq: int, command: int, text: str) -> Refusal:
    return Refusal(INVALID_PARAM[param], f"item {seq} ({command_name(command)}): {text}")


def check_item(
    item: WireItem, origin: Home | None = None, home_alt_m: float | None = None
) -> Refusal | None:
    """Why the executor cannot fly ``item`` (None if it can).

    ``origin`` (the NED origin) enables the distance check, ``home_alt_m`` (home altitude
    MSL, m) the altitude check of items given above mean sea level.
    """
    seq, cmd = item.seq, item.command
    if cmd not in SUPPORTED_COMMANDS:
        return Refusal(
            M.MAV_MISSION_UNSUPPORTED,
            f"item {seq}: command {command_name(cmd)} ({cmd}) not supported",
        )
    if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
        kind = item.param1
        if math.isfinite(kind) and int(kind) not in (0, 1):
            return _bad(1, seq, cmd, f"speed type {kind:g} not supported (0 air, 1 ground)")
        v = item.param2
        if math.isnan(v) or v in (-1.0, -2.0):
            return None
        if not math.isfinite(v) or v <= 0.0:
            return _bad(2, seq, cmd, f"speed {v:g} m/s not valid")
        if v > MAX_SPEED_M_S + 1e-6:
            limit = f"{MAX_SPEED_M_S:.1f} m/s ({MAX_SPEED_M_S * 3.6:.0f} km/h)"
            return _bad(2, seq, cmd, f"speed {v:g} m/s above the helicopter-mode limit {limit}")
        return None
    if cmd == M.MAV_CMD_NAV_DELAY:
        if not (math.isfinite(item.param1) and 0.0 <= item.param1 <= MAX_HOLD_S):
            return _bad(1, seq, cmd, f"delay {item.param1:g} s outside 0..{MAX_HOLD_S:g} s "
                                     "(time of day not supported)")  # fmt: skip
        return None
    if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return None
    if item.frame not in GLOBAL_FRAMES:
        return Refusal(M.MAV_MISSION_UNSUPPORTED_FRAME,
                       f"item {seq} ({command_name(cmd)}): frame {item.frame} not supported "
                       "(global frames 0, 3, 5, 6 only)")  # fmt: skip
    if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
        hold = item.param1
        if not math.isnan(hold) and not 0.0 <= hold <= MAX_HOLD_S:
            return _bad(1, seq, cmd, f"hold time {hold:g} s outside 0..{MAX_HOLD_S:g} s")
        if cmd == M.MAV_CMD_NAV_WAYPOINT:
            radius = item.param2
            if not math.isnan(radius) and not 0.0 <= radius <= 100.0:
                return _bad(2, seq, cmd, f"acceptance radius {radius:g} m outside 0..100 m")
            if math.isinf(item.param4):
                return _bad(4, seq, cmd, "yaw not finite")
        if item.here:
            return _bad(5, seq, cmd, "no position (latitude and longitude 0)")
    if not item.here:
        if not -90e7 <= item.x <= 90e7:
            return _bad(5, seq, cmd, f"latitude {item.lat_deg:g} out of range")
        if not -180e7 <= item.y <= 180e7:
            return _bad(6, seq, cmd, f"longitude {item.lon_deg:g} out of range")
        if origin is not None:
            n, e, _ = geodetic_to_ned(origin, item.lat_deg, item.lon_deg, origin.alt_m)
            dist = math.hypot(float(n), float(e))
            if dist > MAX_DISTANCE_M:
                return _bad(5, seq, cmd, f"{dist:.0f} m from home, limit {MAX_DISTANCE_M:g} m")
    if cmd == M.MAV_CMD_NAV_LAND or (cmd == M.MAV_CMD_NAV_TAKEOFF and math.isnan(item.z)):
        return None
    rel = item.z if item.frame in RELATIVE_FRAMES else (
        None if home_alt_m is None else item.z - home_alt_m)  # fmt: skip
    if not math.isfinite(item.z):
        return _bad(7, seq, cmd, f"altitude {item.z} not finite")
    if rel is not None and not MIN_ALT_M <= rel <= MAX_ALT_M:
        return _bad(7, seq, cmd, f"altitude {rel:g} m above home outside "
                                 f"{MIN_ALT_M:g}..{MAX_ALT_M:g} m")  # fmt: skip
    return None


# ---------------------------------------------------------------------------------------------
# Executor


class Phase(Enum):
    IDLE = "idle"  # not flying the mission (not started, paused, interrupted)
    TAKEOFF = "takeoff"  # the state machine climbs (TAKING_OFF)
    FLY = "fly"  # moving the hold point along the leg
    HOLD = "hold"  # at the item for its hold time
    WAIT = "wait"  # autocontinue 0: holding until the current item is set again
    LAND = "land"  # the state machine descends (LANDING)
    DONE = "done"


# Enum members as module constants: reading an attribute of an Enum class is slow (about 0.3 us
# on Python 3.11) and the executor runs at every control step.
_PH_IDLE, _PH_TAKEOFF, _PH_FLY, _PH_HOLD, _PH_WAIT, _PH_LAND, _PH_DONE = (
    Phase.IDLE, Phase.TAKEOFF, Phase.FLY, Phase.HOLD, Phase.WAIT, Phase.LAND, Phase.DONE)
_ST_DISARMED, _ST_ARMED, _ST_TAKING_OFF, _ST_MISSION, _ST_LANDING, _ST_LANDED = (
    FlightState.DISARMED, FlightState.ARMED, FlightState.TAKING_OFF, FlightState.MISSION,
    FlightState.LANDING, FlightState.LANDED)


@dataclass(slots=True)
class _Leg:
    seq: int
    start: np.ndarray
    end: np.ndarray
    radius: float
    hold_s: float
    yaw: float
    land_after: bool = False
    progress: float = 0.0  # m along the leg


class MissionExecutor:
    """Flies a mission through the state machine's mission mode (see the module docstring).

    Parameters
    ----------
    sm : FlightStateMachine
    origin : callable
        ``origin() -> Home | None``, the NED origin.
    on_reached : callable
        ``on_reached(seq)`` when an item is done (MISSION_ITEM_REACHED).
    on_current : callable
        ``on_current()`` when the current item changes (MISSION_CURRENT).
    on_text : callable
        ``on_text(text)``: a warning for the ground station (STATUSTEXT).
    """

    def __init__(
        self,
        sm: FlightStateMachine,
        origin: Callable[[], Home | None],
        on_reached: Callable[[int], None],
        on_current: Callable[[], None] = lambda: None,
        on_text: Callable[[str], None] = lambda text: None,
    ) -> None:
        self.sm = sm
        self._on_text = on_text
        self._origin = origin
        self._on_reached = on_reached
        self._on_current = on_current
        self.items: list[WireItem] = []
        self.current = 0
        self.phase = _PH_IDLE
        self.started = False
        self.finished = False
        self.reached: list[int] = []
        self.speed = DEFAULT_SPEED_M_S
        self._leg: _Leg | None = None
        self._hold_until = 0.0
        self._takeoff_seq: int | None = None
        self._land_seq: int | None = None
        self._t: float | None = None

    def change_speed(self, v: float, source: str) -> None:
        """DO_CHANGE_SPEED's param2 (m/s; -2 the default, -1 or NaN no change), from
        ``source`` (an item or the command): above ``FLOWN_SPEED_MAX_M_S`` it is flown at that,
        with a STATUSTEXT saying so."""
        if v == -2.0:
            self.speed = DEFAULT_SPEED_M_S
        elif math.isfinite(v) and v > 0.0:
            self.speed = min(FLOWN_SPEED_MAX_M_S, v)
            if v > FLOWN_SPEED_MAX_M_S:
                text = f"speed {v:g} m/s flown at {self.speed:g} m/s (law limit)"
                log.warning("%s: %s", source, text)
                self._on_text(text)

    def _param(self, name: str, default: float) -> float:
        """PX4's parameter ``name`` from the state machine's registry (``default`` without)."""
        try:
            return float(self.sm.params.get(name))
        except KeyError:
            return default

    # ------------------------------------------------------------------ from the protocol

    def load(self, items: list[WireItem]) -> None:
        """A new mission (or none): back to its first item; flown at once if in mission mode."""
        self.items = list(items)
        self.current = 0
        self.started = self.sm.mission and bool(items)
        self.finished = False
        self.speed = DEFAULT_SPEED_M_S
        self._leg = None
        self._takeoff_seq = self._land_seq = None
        if self.phase not in (_PH_TAKEOFF, _PH_LAND):
            self.phase = _PH_IDLE
        self._on_current()

    def set_current(self, seq: int) -> bool:
        """Go to item ``seq`` (from where the vehicle is); False if there is no such item."""
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        self.finished = False
        self._leg = None
        if self.phase in (_PH_FLY, _PH_HOLD, _PH_WAIT, _PH_DONE):
            self.phase = _PH_IDLE
        self._on_current()
        return True

    def prepare_start(self) -> None:
        """Called when mission mode is selected: a finished mission starts over."""
        if self.finished or self.current >= len(self.items):
            self.current = 0
            self.finished = False
            self.speed = DEFAULT_SPEED_M_S
        self.started = True
        self._on_current()

    @property
    def active(self) -> bool:
        """Mission mode selected and a mission being flown (not paused, not finished)."""
        return self.sm.mission and self.started and not self.finished

    # ------------------------------------------------------------------ every control step

    def update(self, status: Status) -> None:
        """Advance the mission at simulation time ``status.time_s``."""
        t = status.time_s
        t_prev, self._t = self._t, t
        sm = self.sm
        if self.phase is _PH_LAND and sm.state in (_ST_LANDED, _ST_DISARMED):
            if self._land_seq is not None:
                self._complete(self._land_seq, status, advance=False)
            self._finish("landed")
            return
        if not sm.mission:
            if self.phase not in (_PH_IDLE, _PH_DONE):
                log.info("mission paused at item %d (%s)", self.current, sm.state.value)
                self.phase = _PH_IDLE
                self._leg = None
            return
        if not self.items or status.pos_ned is None:
            return
        if sm.state is _ST_DISARMED:
            return  # mission mode selected; the take-off follows the arming
        if sm.state is _ST_ARMED:
            self._take_off(status)
            return
        if sm.state is _ST_TAKING_OFF:
            self.phase = _PH_TAKEOFF
            return
        if sm.state is _ST_LANDING:
            self.phase = _PH_LAND
            return
        if sm.state is not _ST_MISSION:
            return
        if self.phase is _PH_TAKEOFF:
            self.phase = _PH_IDLE
            if self._takeoff_seq is not None:
                seq, self._takeoff_seq = self._takeoff_seq, None
                self._complete(seq, status)
                if self.phase is not _PH_IDLE:
                    return
        if self.phase is _PH_IDLE or self._leg is None and self.phase is _PH_FLY:
            self._begin(status)
        dt = 0.0 if t_prev is None else min(0.1, max(0.0, t - t_prev))
        self._fly(status, t, dt)

    # ------------------------------------------------------------------ helpers

    def _ned(self, item: WireItem, fallback: np.ndarray) -> np.ndarray:
        """NED point of a positional item (``fallback`` for missing parts)."""
        origin = self._origin()
        home = self.sm.home_ned
        out = np.array(fallback, dtype=float)
        if not item.here and origin is not None:
            n, e, _ = geodetic_to_ned(origin, item.lat_deg, item.lon_deg, origin.alt_m)
            out[0], out[1] = float(n), float(e)
        if math.isfinite(item.z) and item.command != M.MAV_CMD_NAV_LAND:
            if item.frame in RELATIVE_FRAMES:
                out[2] = float(home[2]) - item.z
            elif origin is not None:
                out[2] = origin.alt_m - item.z
        return out

    def _take_off(self, status: Status) -> None:
        if self.current >= len(self.items):
            self.current = 0
        item = self.items[self.current]
        pos = np.array(status.pos_ned, dtype=float)
        min_alt = self.sm.params.get("MIS_TAKEOFF_ALT")
        ne = None
        if item.command == M.MAV_CMD_NAV_TAKEOFF:
            self._takeoff_seq = self.current
            target = self._ned(item, pos - np.array([0.0, 0.0, min_alt]))
            if not item.here:
                ne = (float(target[0]), float(target[1]))
        else:
            self._takeoff_seq = None
            target = pos - np.array([0.0, 0.0, min_alt])
            for it in self.items[self.current :]:
                if it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
                    target = self._ned(it, target)
                    break
            target[2] = min(target[2], pos[2] - min_alt)
        alt = self.sm.altitude(target)
        out = self.sm.mission_takeoff(status, alt, ne)
        if out.accepted:
            self.phase = _PH_TAKEOFF
            log.info("mission take-off to %.2f m", alt)
        else:
            log.warning("mission take-off refused: %s", out.reason)
            self.sm.hold(status)

    def _begin(self, status: Status) -> None:
        """Plan the current item from the hold point (DO items are done at once)."""
        sm = self.sm
        while True:
            if self.current >= len(self.items):
                self._land(status, None, None)
                return
            item = self.items[self.current]
            if item.command == M.MAV_CMD_DO_CHANGE_SPEED:
                self.change_speed(item.param2, f"mission item {self.current}")
                self._complete(self.current, status)
                if self.phase is not _PH_IDLE:
                    return
                continue
            break
        start = sm.point
        yaw = sm.yaw_setpoint
        radius, hold = self._param("NAV_ACC_RAD", DEFAULT_ACCEPTANCE_M), 0.0
        land_after = False
        cmd = item.command
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            end = np.array([sm.home_ned[0], sm.home_ned[1], start[2]])
            land_after = True
        elif cmd == M.MAV_CMD_NAV_DELAY:
            end, radius, hold = start.copy(), math.inf, float(item.param1)
        elif cmd == M.MAV_CMD_NAV_LAND:
            if item.here:
                self._land(status, self.current, None)
                return
            end = self._ned(item, start)
            end[2] = start[2]
            land_after = True
        else:
            end = self._ned(item, start)
            if cmd in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
                hold = 0.0 if math.isnan(item.param1) else max(0.0, item.param1)
            if cmd == M.MAV_CMD_NAV_WAYPOINT:
                if math.isfinite(item.param2) and item.param2 > 0.0:
                    radius = item.param2
                if math.isfinite(item.param4):
                    yaw = math.radians(item.param4)
        self._leg = _Leg(self.current, start, end, radius, hold, yaw, land_after)
        self.phase = _PH_FLY
        log.info("mission item %d (%s): leg of %.1f m at %.1f m/s", self.current,
                 command_name(cmd), float(np.linalg.norm(end - start)), self.speed)  # fmt: skip

    def _fly(self, status: Status, t: float, dt: float) -> None:
        leg = self._leg
        if leg is None:
            return
        pos = np.asarray(status.pos_ned, dtype=float)
        if self.phase is _PH_FLY:
            d = leg.end - leg.start
            length = float(np.linalg.norm(d))
            if length < 1e-6:
                point = leg.end.copy()
            else:
                u = d / length
                along = max(0.0, float(np.dot(pos - leg.start, u)))
                ahead = self.speed * LOOKAHEAD_S + LOOKAHEAD_M
                leg.progress = min(length, leg.progress + self.speed * dt, along + ahead)
                point = leg.start + u * leg.progress
            self.sm.set_mission_point(point, leg.yaw, self.speed)
            err = leg.end - pos
            vertical = self._param("NAV_MC_ALT_RAD", VERTICAL_ACCEPTANCE_M)
            if math.hypot(err[0], err[1]) <= leg.radius and abs(err[2]) <= vertical:
                log.info("mission item %d reached at %.2f m (radius %.2f m)", leg.seq,
                         math.hypot(err[0], err[1]), leg.radius)  # fmt: skip
                if leg.land_after:
                    self._land(status, leg.seq, (float(leg.end[0]), float(leg.end[1])))
                    return
                self._hold_until = t + leg.hold_s
                self.phase = _PH_HOLD
        if self.phase in (_PH_HOLD, _PH_WAIT):
            self.sm.set_mission_point(leg.end, leg.yaw, self.speed)
            if self.phase is _PH_HOLD and t >= self._hold_until:
                self._complete(leg.seq, status)

    def _complete(self, seq: int, status: Status, advance: bool = True) -> None:
        """Item ``seq`` done: MISSION_ITEM_REACHED, then the next item (or wait)."""
        self.reached.append(seq)
        self._on_reached(seq)
        if not advance:
            return
        item = self.items[seq] if seq < len(self.items) else None
        if item is not None and not item.autocontinue and item.command in NAV_COMMANDS:
            self.phase = _PH_WAIT
            log.info("mission item %d: autocontinue off, holding", seq)
            return
        self.current = seq + 1
        self._leg = None
        self.phase = _PH_IDLE
        if self.current < len(self.items):
            self._on_current()
        if self.sm.state is _ST_MISSION:
            self._begin(status)

    def _land(self, status: Status, seq: int | None, ne: tuple[float, float] | None) -> None:
        if ne is None:
            p = self.sm.point
            ne = (float(p[0]), float(p[1]))
        out = self.sm.mission_land(status, ne)
        if not out.accepted:
            log.warning("mission landing refused: %s", out.reason)
            return
        self._land_seq = seq
        self._leg = None
        self.phase = _PH_LAND
        log.info("mission: landing%s", "" if seq is None else f" (item {seq})")

    def _finish(self, why: str) -> None:
        self.phase = _PH_DONE
        self.finished = True
        self._land_seq = None
        self.current = max(0, len(self.items) - 1)
        log.info("mission finished: %s", why)
        self._on_current()

    # ------------------------------------------------------------------ reporting

    def mission_state(self) -> int:
        """MISSION_STATE of MISSION_CURRENT."""
        if not self.items:
            return M.MISSION_STATE_NO_MISSION
        if self.finished:
            return M.MISSION_STATE_COMPLETE
        if not self.started:
            return M.MISSION_STATE_NOT_STARTED
        return M.MISSION_STATE_ACTIVE if self.sm.mission else M.MISSION_STATE_PAUSED


# ---------------------------------------------------------------------------------------------
# Protocol


class MissionHost(Protocol):
    """What the mission manager uses of the autopilot."""

    sm: FlightStateMachine
    origin: Home | None
    home: Home | None

    def broadcast(self, msg: Any) -> None: ...

    def statustext(self, severity: int, text: str) -> None: ...

    def report_refusal(self, link: Any, category: str, text: str) -> None: ...


@dataclass
class _Upload:
    link: Any
    partner: tuple[int, int]
    count: int
    items: list[WireItem]
    last_rx: float
    last_request: float


class MissionManager:
    """The mission protocol of the autopilot (see the module docstring)."""

    def __init__(self, host: MissionHost) -> None:
        self.host = host
        self.items: list[WireItem] = []
        self.executor = MissionExecutor(
            host.sm,
            lambda: host.origin,
            self._reached,
            self._current_changed,
            lambda text: host.statustext(M.MAV_SEVERITY_WARNING, text),
        )
        self._upload: _Upload | None = None
        self._next_current = 0.0
        self.counts = {"uploads": 0, "refused": 0, "downloads": 0, "timeouts": 0}

    # ------------------------------------------------------------------ outgoing

    def mission_current(self) -> Any:
        """MISSION_CURRENT now."""
        ex = self.executor
        seq = min(ex.current, max(0, len(self.items) - 1))
        mode = 1 if self.host.sm.mission else 2
        return M.MAVLink_mission_current_message(seq, len(self.items), ex.mission_state(), mode)

    def _reached(self, seq: int) -> None:
        log.info("MISSION_ITEM_REACHED %d", seq)
        self.host.broadcast(M.MAVLink_mission_item_reached_message(seq))

    def _current_changed(self) -> None:
        self._next_current = 0.0  # send at the next step

    @staticmethod
    def _ack(link: Any, partner: tuple[int, int], result: int, mission_type: int = 0) -> None:
        link.send(M.MAVLink_mission_ack_message(*partner, result, mission_type))

    def _refuse(self, link: Any, partner: tuple[int, int], refusal: Refusal, mtype: int) -> None:
        self.counts["refused"] += 1
        self._ack(link, partner, refusal.result, mtype)
        self.host.report_refusal(link, "mission", f"Mission rejected: {refusal.reason}")

    # ------------------------------------------------------------------ the loop

    def step(self, now: float | None = None, stream_now: float | None = None) -> None:
        """Retries and time-outs of an upload (wall clock ``now``), MISSION_CURRENT at 1 Hz of
        the telemetry streams' clock ``stream_now`` (default: wall)."""
        if now is None:
            now = time.monotonic()
        if stream_now is None:
            stream_now = now
        if self._upload is None and stream_now < self._next_current:
            return  # nothing due (what _step would find)
        try:
            self._step(now, stream_now)
        except Exception:  # noqa: BLE001 - the mission must not take the autopilot down
            log.exception("mission protocol step failed")

    def _step(self, now: float, stream_now: float) -> None:
        up = self._upload
        if up is not None:
            if now - up.last_rx > TIMEOUT_S:
                self.counts["timeouts"] += 1
                log.warning("mission upload abandoned: no item %d for %.1f s",
                            len(up.items), now - up.last_rx)  # fmt: skip
                self._ack(up.link, up.partner, M.MAV_MISSION_OPERATION_CANCELLED)
                self._upload = None
            elif now - up.last_request > RETRY_S:
                self._request(up, now)
        if stream_now >= self._next_current:
            # on its own schedule (as StreamScheduler.due), so loop lag does not slow it
            self._next_current = max(self._next_current + CURRENT_PERIOD_S,
                                     stream_now + CURRENT_PERIOD_S / 2)
            self.host.broadcast(self.mission_current())

    def update(self, status: Status) -> None:
        """The executor's step (simulation time; call after the state machine's update)."""
        try:
            self.executor.update(status)
        except Exception:  # noqa: BLE001 - a mission bug must not stop the control loop
            log.exception("mission executor failed: hold")
            self.host.sm.hold(status)

    def _request(self, up: _Upload, now: float) -> None:
        up.last_request = now
        up.link.send(M.MAVLink_mission_request_int_message(*up.partner, len(up.items), 0))

    # ------------------------------------------------------------------ incoming

    def handle(self, link: Any, msg: Any, now: float | None = None) -> None:
        """One MISSION_* message addressed to us, from ``link``."""
        now = time.monotonic() if now is None else now
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if kind == "MISSION_COUNT":
            self._count(link, partner, msg.count, mtype, now)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(link, partner, msg, now)
        elif kind == "MISSION_REQUEST_LIST":
            self.counts["downloads"] += 1
            count = len(self.items) if mtype == M.MAV_MISSION_TYPE_MISSION else 0
            link.send(M.MAVLink_mission_count_message(*partner, count, mtype))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mtype != M.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.items):
                self._ack(link, partner, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
                return
            item = self.items[msg.seq]
            current = msg.seq == self.executor.current
            build = item.item_int if kind == "MISSION_REQUEST_INT" else item.item_float
            link.send(build(partner, current))
        elif kind == "MISSION_CLEAR_ALL":
            if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
                self._install([])
            self._ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)
        elif kind == "MISSION_SET_CURRENT":
            if not self.executor.set_current(int(msg.seq)):
                self.host.report_refusal(link, "mission", f"mission: no item {msg.seq}")
            link.send(self.mission_current())
        elif kind == "MISSION_ACK":
            up = self._upload
            if up is not None and up.partner == partner and msg.type != M.MAV_MISSION_ACCEPTED:
                log.warning("mission upload cancelled by the ground station (%d)", msg.type)
                self._upload = None

    def _count(self, link: Any, partner: tuple[int, int], count: int, mtype: int,
               now: float) -> None:  # fmt: skip
        up = self._upload
        if up is not None and up.partner != partner:
            self._refuse(
                link, partner, Refusal(M.MAV_MISSION_DENIED, "another upload is in progress"), mtype
            )
            return
        self._upload = None
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            if count == 0:
                self._ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)
            else:
                name = {1: "geofence", 2: "rally points"}.get(mtype, f"mission type {mtype}")
                self._refuse(link, partner, Refusal(M.MAV_MISSION_UNSUPPORTED,
                                                    f"{name} not supported"), mtype)  # fmt: skip
            return
        if count == 0:
            self._install([])
            self._ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)
            return
        if count > MAX_ITEMS:
            self._refuse(
                link,
                partner,
                Refusal(M.MAV_MISSION_NO_SPACE, f"{count} items, at most {MAX_ITEMS}"),
                mtype,
            )
            return
        self._upload = _Upload(link, partner, int(count), [], now, now)
        self._request(self._upload, now)

    def _item(self, link: Any, partner: tuple[int, int], msg: Any, now: float) -> None:
        up = self._upload
        if up is None or up.partner != partner:
            return  # no upload from this partner: a late duplicate
        item = WireItem.from_msg(msg)
        if item.mission_type != M.MAV_MISSION_TYPE_MISSION:
            self._upload = None
            self._refuse(
                link,
                partner,
                Refusal(M.MAV_MISSION_INVALID, "mission type changed during the upload"),
                item.mission_type,
            )
            return
        expected = len(up.items)
        if item.seq != expected:
            if item.seq > expected:
                self._request(up, now)  # one was lost: ask again
            return
        up.last_rx = now
        home_alt = self.host.home.alt_m if self.host.home is not None else None
        refusal = check_item(item, self.host.origin, home_alt)
        if refusal is not None:
            self._upload = None
            self._refuse(link, partner, refusal, item.mission_type)
            return
        up.items.append(item)
        if len(up.items) < up.count:
            self._request(up, now)
            return
        self._upload = None
        self._install(up.items)
        self.counts["uploads"] += 1
        log.info("mission of %d items accepted", len(up.items))
        self._ack(link, partner, M.MAV_MISSION_ACCEPTED)

    def _install(self, items: list[WireItem]) -> None:
        self.items = list(items)
        self.executor.load(self.items)
        if not items and self.host.sm.mission:
            log.info("mission cleared while flying it: hold")
            status = getattr(self.host, "status", None)
            if status is not None:
                self.host.sm.hold(status())

    # ------------------------------------------------------------------ commands

    def command(self, status: Status, msg: Any) -> CommandReply | None:
        """Mission commands (start, set current); None for any other command."""
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3]
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in p) or not (
                int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                and int(p[1]) == Px4MainMode.AUTO
                and int(p[2]) == Px4AutoMode.MISSION
            ):
                return None
            return self._start(status)
        if cmd == M.MAV_CMD_MISSION_START:
            first = p[0]
            if math.isfinite(first) and first > 0 and not self.executor.set_current(int(first)):
                return CommandReply(M.MAV_RESULT_DENIED, f"no mission item {int(first)}")
            return self._start(status)
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = p[0]
            if not math.isfinite(seq) or (seq == -1 and not self.items):
                return CommandReply(M.MAV_RESULT_DENIED, "no mission item")
            target = self.executor.current if seq == -1 else int(seq)
            if p[1] == 1.0:  # reset: start over
                target = 0
            if not self.executor.set_current(target):
                return CommandReply(M.MAV_RESULT_DENIED, f"no mission item {int(seq)}")
            return CommandReply(M.MAV_RESULT_ACCEPTED, after=[self.mission_current()])
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:  # (MAVSDK's set_current_speed)
            return self._change_speed(p[0], p[1])
        return None

    def _change_speed(self, speed_type: float, v: float) -> CommandReply:
        """DO_CHANGE_SPEED as a command: the horizontal speed of the mission being flown, by
        the rules of its item (``check_item``). PX4 changes the cruise speed of whichever mode
        cruises; here only a mission does, so anywhere else the command is DENIED."""
        if speed_type not in (0.0, 1.0):
            return CommandReply(M.MAV_RESULT_DENIED,
                                f"speed type {speed_type:g}: 0 (air) or 1 (ground) only")
        if not (math.isnan(v) or v in (-1.0, -2.0) or 0.0 < v <= MAX_SPEED_M_S):
            return CommandReply(M.MAV_RESULT_DENIED,
                                f"speed {v:g} m/s: -1, -2 or 0 < v <= {MAX_SPEED_M_S:.1f}")
        if not self.host.sm.mission or self.host.sm.state is not FlightState.MISSION:
            return CommandReply(M.MAV_RESULT_DENIED, "speed change: no mission being flown")
        self.executor.change_speed(v, "DO_CHANGE_SPEED")
        return CommandReply(M.MAV_RESULT_ACCEPTED, f"mission speed {self.executor.speed:g} m/s")

    def _start(self, status: Status) -> CommandReply:
        if not self.items:
            return CommandReply(M.MAV_RESULT_DENIED, "no mission uploaded")
        if self.host.origin is None or status.pos_ned is None:
            return CommandReply(M.MAV_RESULT_TEMPORARILY_REJECTED, "no position estimate yet")
        home_alt = self.host.home.alt_m if self.host.home is not None else None
        for item in self.items:
            refusal = check_item(item, self.host.origin, home_alt)
            if refusal is not None:
                return CommandReply(M.MAV_RESULT_DENIED, refusal.reason)
        out = self.host.sm.start_mission(status)
        if not out.accepted:
            return CommandReply(out.result, out.reason)
        self.executor.prepare_start()
        return CommandReply(M.MAV_RESULT_ACCEPTED, "mission started")
