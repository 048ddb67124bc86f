"""HEARTBEAT and PX4 flight modes.

The autopilot reports itself as PX4 (MAV_AUTOPILOT_PX4) so that MAVSDK and QGroundControl use
their PX4 code paths, with PX4's custom-mode layout ``main << 16 | sub << 24`` and base_mode
bit 1 (custom mode enabled) and bit 128 (armed).

Vehicle type: MAV_TYPE_QUADROTOR. The saucer is a single ducted fan with control vanes, which
no MAV_TYPE describes; what matters is that every client treats it as a hovering multicopter.
QUADROTOR is the type PX4 multicopters report and the one every ground station knows
(QGroundControl's multirotor UI and PX4 plugin, MAVSDK's MULTICOPTER, MAVProxy, Mission
Planner). The VTOL types would switch on transition UI and logic that a saucer does not have,
and MAV_TYPE_GENERIC_MULTIROTOR (43) is too recent for many released tools.
"""

from __future__ import annotations

from enum import IntEnum

from controller.modes import FlightState
from hil.wire import mavlink2

__all__ = ["MAV_TYPE", "Px4Mode", "base_mode", "custom_mode", "decode_custom_mode", "heartbeat"]

MAV_TYPE = mavlink2.MAV_TYPE_QUADROTOR


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class Px4Mode(IntEnum):
    """The PX4 modes this autopilot flies, as (main, sub) packed in custom_mode."""

    AUTO_TAKEOFF = Px4MainMode.AUTO << 16 | Px4AutoMode.TAKEOFF << 24
    AUTO_LOITER = Px4MainMode.AUTO << 16 | Px4AutoMode.LOITER << 24
    AUTO_MISSION = Px4MainMode.AUTO << 16 | Px4AutoMode.MISSION << 24
    AUTO_RTL = Px4MainMode.AUTO << 16 | Px4AutoMode.RTL << 24
    AUTO_LAND = Px4MainMode.AUTO << 16 | Px4AutoMode.LAND << 24
    OFFBOARD = Px4MainMode.OFFBOARD << 16


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode of a main mode and (AUTO) sub mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def decode_custom_mode(mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (mode >> 16) & 0xFF, (mode >> 24) & 0xFF


def mode_of_state(
    state: FlightState, mission: bool = False, rtl: bool = False, offboard: bool = False
) -> Px4Mode:
    """The PX4 mode a ground station sees in each flight state (Hold when idle); Mission
    whenever mission mode is selected (its take-off and landing included), Return whenever
    return mode is (its landing included), Offboard while offboard is."""
    if offboard:
        return Px4Mode.OFFBOARD
    if mission or state is FlightState.MISSION:
        return Px4Mode.AUTO_MISSION
    if rtl or state is FlightState.RTL:
        return Px4Mode.AUTO_RTL
    if state is FlightState.TAKING_OFF:
        return Px4Mode.AUTO_TAKEOFF
    if state in (FlightState.LANDING, FlightState.LANDED):
        return Px4Mode.AUTO_LAND
    return Px4Mode.AUTO_LOITER


def base_mode(armed: bool) -> int:
    """base_mode flags as PX4 sets them in its AUTO modes."""
    flags = (
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
        | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
    )
    if armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def system_status(state: FlightState, ready: bool, failsafe: str | None) -> int:
    """MAV_STATE of the vehicle."""
    if failsafe:
        return mavlink2.MAV_STATE_CRITICAL
    if state.in_air or state is FlightState.ARMED or state is FlightState.LANDED:
        return mavlink2.MAV_STATE_ACTIVE
    return mavlink2.MAV_STATE_STANDBY if ready else mavlink2.MAV_STATE_UNINIT


def heartbeat(
    state: FlightState,
    ready: bool = True,
    failsafe: str | None = None,
    mission: bool = False,
    rtl: bool = False,
    offboard: bool = False,
) -> mavlink2.MAVLink_heartbeat_message:
    """HEARTBEAT of the autopilot in ``state`` (``mission``, ``rtl``: mission or return mode
    selected)."""
    return mavlink2.MAVLink_heartbeat_message(
        MAV_TYPE,
        mavlink2.MAV_AUTOPILOT_PX4,
        base_mode(state is not FlightState.DISARMED),
        int(mode_of_state(state, mission, rtl, offboard)),
        system_status(state, ready, failsafe),
        3,
    )
