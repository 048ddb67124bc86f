"""A second, independent PX4-like autopilot for the station's tests (plain pymavlink, no hil code).

It flies a kinematic vertical point in its own thread with PX4's timing rather than hil-fc's, so
that a ground-station command that judges the vehicle's state too early cannot pass against both:

- HEARTBEAT at 1 Hz (PX4's rate; ``armed`` in MAVSDK is read only from it), SYS_STATUS at 1 Hz,
  EXTENDED_SYS_STATE at 1 Hz unless SET_MESSAGE_INTERVAL (511) asks otherwise,
  GLOBAL_POSITION_INT at 5 Hz, ATTITUDE at 10 Hz, HOME_POSITION at 0.5 Hz and on
  REQUEST_MESSAGE (512);
- take-off (22) climbs at ``climb_mps`` to ``MIS_TAKEOFF_ALT`` with landed state TAKING_OFF, then
  IN_AIR; land (21) descends at ``descent_mps`` (slower than hil-fc) with landed state LANDING;
  the land detector reports ON_GROUND ``land_detect_s`` after contact and the vehicle disarms
  ``disarm_after_s`` after that (PX4's COM_DISARM_LAND), by itself, as MAVSDK expects;
- every COMMAND_LONG is answered with a COMMAND_ACK from (1, 1); PARAM_SET of MIS_TAKEOFF_ALT is
  echoed as a REAL32 PARAM_VALUE (what /work/shared/design/MAVSDK-NOTES.md lists).

The thread records when each event happened (``events``: name -> ``time.monotonic()``), so a
test can tell whether a station reported a state before the vehicle reached it.
"""

from __future__ import annotations

import math
import os
import threading
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
SENSORS = 0x1 | 0x2 | 0x4 | 0x20  # gyro, accel, mag, GPS: MAVSDK's health_all_ok needs them
HOME = (473977418, 85455939, 488000)  # lat, lon (1e-7 deg), alt (mm AMSL)
PX4_AUTO, PX4_TAKEOFF, PX4_LOITER, PX4_LAND = 4, 2, 3, 6  # main mode AUTO, its sub modes
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = (M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_IN_AIR,
                                          M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_LANDING)


class Px4Like:
    """PX4-like autopilot on ``udpout:127.0.0.1:port`` (where the station listens).

    Parameters
    ----------
    port : int
        UDP port of the ground station (MAVSDK ``udpin://127.0.0.1:port``).
    climb_mps, descent_mps : float
        Take-off climb and landing descent rates (m/s).
    land_detect_s : float
        Time from contact to the land detector's ON_GROUND (s).
    disarm_after_s : float
        Time from ON_GROUND to the automatic disarm (s).
    deny : tuple of int
        Commands answered MAV_RESULT_DENIED.
    """

    def __init__(self, port: int, *, climb_mps: float = 1.2, descent_mps: float = 0.5,
                 land_detect_s: float = 1.0, disarm_after_s: float = 3.0,
                 deny: tuple[int, ...] = ()) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.climb_mps, self.descent_mps = climb_mps, descent_mps
        self.land_detect_s, self.disarm_after_s = land_detect_s, disarm_after_s
        self.deny = set(deny)
        self.takeoff_alt = 2.5
        self.alt = 0.0
        self.armed = False
        self.landed_state = ON_GROUND
        self.sub_mode = PX4_LOITER
        self.commands: list[int] = []
        self.events: dict[str, float] = {}
        self._contact_at: float | None = None
        self._armed_at: float | None = None
        self._intervals = {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
                           M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
                           M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
                           M.MAVLINK_MSG_ID_ATTITUDE: 0.1, M.MAVLINK_MSG_ID_HOME_POSITION: 2.0}
        self._next = dict.fromkeys(self._intervals, 0.0)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-like", daemon=True)
        self._t0 = time.monotonic()

    def __enter__(self) -> Px4Like:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.conn.close()

    def state(self) -> tuple[float, bool, int]:
        """(altitude m, armed, landed state) now."""
        with self._lock:
            return self.alt, self.armed, self.landed_state

    # ------------------------------------------------------------------------ flight

    def _event(self, name: str, now: float) -> None:
        self.events.setdefault(name, now)

    def _step(self, now: float, dt: float) -> None:
        if self.landed_state == TAKING_OFF:
            self.alt = min(self.takeoff_alt, self.alt + self.climb_mps * dt)
            if self.alt >= self.takeoff_alt:
                self.landed_state, self.sub_mode = IN_AIR, PX4_LOITER
                self._event("takeoff_altitude", now)
        elif self.landed_state == LANDING:
            self.alt = max(0.0, self.alt - self.descent_mps * dt)
            if self.alt == 0.0 and self._contact_at is None:
                self._contact_at = now
                self._event("contact", now)
            if self._contact_at is not None and now - self._contact_at >= self.land_detect_s:
                self.landed_state = ON_GROUND
                self._event("on_ground", now)
        elif self.landed_state == ON_GROUND and self.armed:
            since = self.events.get("on_ground") if "land" in self.events else self._armed_at
            limit = self.disarm_after_s if "land" in self.events else 10.0  # COM_DISARM_PRFLT
            if since is not None and now - since >= limit:
                self.armed = False
                self._event("disarmed", now)

    # ------------------------------------------------------------------------ link

    def _send_due(self, now: float) -> None:
        mav = self.conn.mav
        ms = int((now - self._t0) * 1000)
        for msg_id, interval in self._intervals.items():
            if interval <= 0 or now < self._next[msg_id]:
                continue
            self._next[msg_id] = now + interval
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                custom = (PX4_AUTO << 16) | (self.sub_mode << 24)
                status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
                mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, custom,
                                   status)
            elif msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
                mav.sys_status_send(SENSORS, SENSORS, SENSORS, 300, 16000, -1, -1, 0, 0, 0, 0,
                                    0, 0)
            elif msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, self.landed_state)
            elif msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                mm = int(round(self.alt * 1000))
                mav.global_position_int_send(ms, HOME[0], HOME[1], HOME[2] + mm, mm, 0, 0, 0,
                                             0)
            elif msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
                mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            elif msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
                self._home()

    def _home(self) -> None:
        self.conn.mav.home_position_send(HOME[0], HOME[1], HOME[2], 0, 0, 0, [1, 0, 0, 0], 0, 0,
                                         0)

    def _command(self, msg, now: float) -> None:
        cmd = msg.command
        self.commands.append(cmd)
        result = M.MAV_RESULT_ACCEPTED
        if cmd in self.deny:
            result = M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1 and not self.armed:
                self.armed, self._armed_at = True, now
                self.events.pop("land", None)
                self._event("armed", now)
            elif msg.param1 == 0:
                if self.landed_state != ON_GROUND:
                    result = M.MAV_RESULT_DENIED
                else:
                    self.armed = False
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or self.landed_state != ON_GROUND:
                result = M.MAV_RESULT_DENIED
            else:
                self.landed_state, self.sub_mode = TAKING_OFF, PX4_TAKEOFF
                self._event("takeoff", now)
        elif cmd == M.MAV_CMD_NAV_LAND:
            if self.landed_state in (IN_AIR, TAKING_OFF):
                self.landed_state, self.sub_mode = LANDING, PX4_LAND
                self._contact_at = None
                for name in ("contact", "on_ground", "disarmed"):
                    self.events.pop(name, None)
                self.events["land"] = now
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, us = int(msg.param1), msg.param2
            if us < -1 or not math.isfinite(us):
                result = M.MAV_RESULT_DENIED
            else:
                self._intervals[msg_id] = -1.0 if us == -1 else (us / 1e6 if us > 0 else 1.0)
                self._next.setdefault(msg_id, 0.0)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            if int(msg.param1) == M.MAVLINK_MSG_ID_HOME_POSITION:
                self._home()
            elif int(msg.param1) == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self.conn.mav.autopilot_version_send(
                    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                    0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        self.conn.mav.command_ack_send(cmd, result)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                self._step(now, now - last)
                last = now
                self._send_due(now)
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            if msg is None:
                continue
            kind = msg.get_type()
            with self._lock:
                if kind == "COMMAND_LONG" and msg.target_system in (0, 1):
                    self._command(msg, time.monotonic())
                elif kind == "PARAM_SET" and msg.param_id == "MIS_TAKEOFF_ALT":
                    self.takeoff_alt = float(msg.param_value)
                    self.conn.mav.param_value_send(b"MIS_TAKEOFF_ALT", self.takeoff_alt,
                                                   M.MAV_PARAM_TYPE_REAL32, 1, 0)
