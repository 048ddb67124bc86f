"""PX4's Return (AUTO.RTL, NAV_RETURN_TO_LAUNCH) and Go-to (DO_REPOSITION): the state
machine's edge cases in this process, and end to end with MAVSDK's Action and Param plugins
against real ``hil-plant`` (lockstep) + ``hil-fc`` processes on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from controller.modes import FlightState, FlightStateMachine, Status
from hil.autopilot import heartbeat as hb
from hil.autopilot.commands import CommandContext, handle_command
from hil.autopilot.params import default_registry
from hil.autopilot.telemetry import StreamScheduler
from hil.wire import mavlink2
from plant.geodesy import Home, geodetic_to_ned, ned_to_geodetic

M = mavlink2
HOME_ALT = 488.0
NAN = math.nan


# ----------------------------------------------------------------------------- state machine


def flying(alt: float = 3.0, rtl_alt: float = 5.0):
    """A state machine hovering at ``alt`` over home, and its position."""
    reg = default_registry()
    reg.set("RTL_RETURN_ALT", rtl_alt)
    sm = FlightStateMachine(reg)
    sm.arm(Status(0.0, np.zeros(3), np.zeros(3)))
    sm.takeoff(Status(0.0, np.zeros(3), np.zeros(3)), alt)
    pos = np.array([0.0, 0.0, -alt])
    sm.update(Status(1.0, pos, np.zeros(3)))
    assert sm.state is FlightState.HOVER
    return sm, pos


def context(sm: FlightStateMachine, pos: np.ndarray, t: float = 2.0) -> CommandContext:
    """Commands' context; lat/lon are read as metres north/east x 1e-5 deg."""
    return CommandContext(sm, Status(t, pos, np.zeros(3)), StreamScheduler(), lambda _: None,
                          lambda lat, lon: (lat * 1e5, lon * 1e5), HOME_ALT)  # fmt: skip


def reposition_long(p4=NAN, lat=NAN, lon=NAN, alt=NAN):
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, p4, lat,
                                          lon, alt)  # fmt: skip


def reposition_int(p4=NAN, x=0x7FFFFFFF, y=0x7FFFFFFF, z=NAN, frame=M.MAV_FRAME_GLOBAL):
    return M.MAVLink_command_int_message(1, 1, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0,
                                         p4, x, y, z)  # fmt: skip


def test_reposition_nan_fields_keep_the_setpoint():
    sm, pos = flying(3.0)
    yaw0 = sm.yaw_setpoint
    # altitude only (COMMAND_LONG, degrees): north/east and yaw kept
    assert handle_command(context(sm, pos), reposition_long(alt=HOME_ALT + 4.0)).result == 0
    assert sm.point == pytest.approx([0.0, 0.0, -4.0]) and sm.yaw_setpoint == yaw0
    # position only (COMMAND_INT, degE7): altitude kept; yaw given in rad
    reply = handle_command(context(sm, pos), reposition_int(p4=1.0, x=500, y=-200))
    assert reply.result == M.MAV_RESULT_ACCEPTED, reply.reason
    assert sm.point == pytest.approx([5.0, -2.0, -4.0]) and sm.yaw_setpoint == 1.0
    # a lat without a lon is no point: kept (PX4 needs both)
    assert handle_command(context(sm, pos), reposition_long(lat=1e-5)).result == 0
    assert sm.point == pytest.approx([5.0, -2.0, -4.0])
    assert sm.state is FlightState.HOVER
    assert hb.mode_of_state(sm.state, sm.mission, sm.rtl) is hb.Px4Mode.AUTO_LOITER


def test_reposition_is_denied_on_the_ground_and_out_of_range():
    reg = default_registry()
    sm = FlightStateMachine(reg)
    ground = np.zeros(3)
    for _ in range(2):  # disarmed, then armed on the ground
        reply = handle_command(context(sm, ground), reposition_long(0.0, 1e-5, 0.0, HOME_ALT + 3))
        assert reply.result == M.MAV_RESULT_DENIED and "not flying" in reply.reason
        sm.arm(Status(0.0, ground, np.zeros(3)))
    sm, pos = flying(3.0)
    before = sm.point
    for msg in (reposition_long(alt=HOME_ALT + 0.2),  # would land
                reposition_long(alt=HOME_ALT + 5000.0),
                reposition_long(lat=0.05, lon=0.05)):  # 7 km away  # fmt: skip
        assert handle_command(context(sm, pos), msg).result == M.MAV_RESULT_DENIED
        assert np.array_equal(sm.point, before)


def test_reposition_while_landing_or_returning_holds_there():
    sm, pos = flying(3.0)
    sm.land(Status(2.0, pos, np.zeros(3)))
    low = np.array([1.0, 0.0, -1.5])
    assert handle_command(context(sm, low), reposition_long()).result == 0
    assert sm.state is FlightState.HOVER and sm.point == pytest.approx(low)  # where it is
    sm.return_to_launch(Status(3.0, low, np.zeros(3)))
    assert sm.state is FlightState.RTL and sm.rtl
    assert handle_command(context(sm, low), reposition_long(alt=HOME_ALT + 2.0)).result == 0
    assert sm.state is FlightState.HOVER and not sm.rtl


def fly_rtl(sm: FlightStateMachine, pos: np.ndarray, t_end: float = 120.0) -> list:
    """Follow the hold point kinematically (3 m/s horizontally, the target's vertical rates)
    until disarmed; returns [(t, state, pos)]."""
    dt, t, track = 0.02, 2.0, []
    while sm.state is not FlightState.DISARMED and t < t_end:
        target = sm.target()
        if target is not None:
            d = target.pos_ned - pos
            horiz = d[:2]
            n = float(np.hypot(*horiz))
            step = min(n, target.max_speed * dt)
            if n > 0:
                pos[:2] += horiz / n * step
            vz = np.clip(d[2], -target.climb_rate_max * dt, target.descent_rate_max * dt)
            pos[2] = min(pos[2] + vz, 0.0)  # the ground
        t += dt
        sm.update(Status(t, pos.copy(), np.zeros(3)))
        track.append((t, sm.state, pos.copy(), sm.rtl))
    return track


@pytest.mark.parametrize("alt, rtl_alt", [(3.0, 5.0), (7.0, 5.0)])
def test_rtl_climbs_to_rtl_return_alt_unless_higher_returns_and_lands(alt, rtl_alt):
    sm, pos = flying(alt, rtl_alt)
    pos = np.array([6.0, -8.0, -alt])
    sm.reposition(Status(1.5, pos, np.zeros(3)), (6.0, -8.0))
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0,
                                         0, 0)  # fmt: skip
    assert handle_command(context(sm, pos), msg).result == M.MAV_RESULT_ACCEPTED
    assert sm.state is FlightState.RTL
    assert hb.mode_of_state(sm.state, sm.mission, sm.rtl) is hb.Px4Mode.AUTO_RTL
    track = fly_rtl(sm, pos)
    assert sm.state is FlightState.DISARMED
    returning = [p for _, s, p, _ in track if s is FlightState.RTL]
    top = max(-p[2] for p in returning)
    assert top == pytest.approx(max(alt, rtl_alt), abs=0.01)  # climbs, or keeps a higher alt
    # the climb is over the start point, the way home at the return altitude
    leaving = [p for p in returning if math.hypot(p[0] - 6.0, p[1] + 8.0) > 0.01]
    assert all(-p[2] >= max(alt, rtl_alt) - 0.16 for p in leaving)
    landing = [(p, rtl) for _, s, p, rtl in track if s is FlightState.LANDING]
    assert landing and all(rtl for _, rtl in landing)  # AUTO.RTL until touchdown
    assert math.hypot(*track[-1][2][:2]) < 0.01 and abs(track[-1][2][2]) < 0.01
    states = [tr.new for tr in sm.history][-4:]
    assert states == [FlightState.RTL, FlightState.LANDING, FlightState.LANDED,
                      FlightState.DISARMED]  # fmt: skip


def test_rtl_by_set_mode_and_refusals():
    reg = default_registry()
    sm = FlightStateMachine(reg)
    ground = np.zeros(3)
    rtl_mode = M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hb.Px4MainMode.AUTO,
        hb.Px4AutoMode.RTL, 0, 0, 0, 0)  # fmt: skip
    assert handle_command(context(sm, ground), rtl_mode).result == M.MAV_RESULT_DENIED
    sm.arm(Status(0.0, ground, np.zeros(3)))
    assert handle_command(context(sm, ground), rtl_mode).result == M.MAV_RESULT_DENIED
    sm, pos = flying(3.0)
    assert handle_command(context(sm, pos), rtl_mode).result == M.MAV_RESULT_ACCEPTED
    assert sm.state is FlightState.RTL
    assert sm.point == pytest.approx([0.0, 0.0, -5.0])
    assert handle_command(context(sm, pos), rtl_mode).reason == "already returning"
    assert sm.hold(Status(3.0, pos, np.zeros(3))).accepted and sm.state is FlightState.HOVER


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def rig(tmp_path_factory, paper_gains):
    """Real hil-plant (calm, lockstep over TCP) + hil-fc; yields (MAVSDK port, logs)."""
    from tests.hil_helpers import calm_lockstep_rig

    _, gains_path = paper_gains
    with calm_lockstep_rig(tmp_path_factory.mktemp("px4modes"), gains_path, 1) as (ground, logs):
        yield ground[0], logs


async def _goto_and_return(port: int, north: float, rtl_alt: float) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    from tests.hil_helpers import connect_mavsdk, wait_for

    out: dict = {}
    async with connect_mavsdk(port) as (system, tel):
        act, par = ActionAsync(system), ParamAsync(system)
        home = await tel.home()
        origin = Home(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)

        async def ned():
            p = await tel.position()
            n, e, _ = geodetic_to_ned(origin, p.latitude_deg, p.longitude_deg, 0.0)
            return float(n), float(e), p.relative_altitude_m

        await par.set_param_float("RTL_RETURN_ALT", rtl_alt)
        assert await par.get_param_float("RTL_RETURN_ALT") == rtl_alt
        await act.arm()
        await act.takeoff()

        async def hovering():
            return await tel.flight_mode() == FlightMode.HOLD and (await ned())[2] > 2.3

        await wait_for(hovering, 40.0, "hover after take-off")
        lat, lon, _ = ned_to_geodetic(origin, np.array([north, 0.0, 0.0]))
        alt_amsl = origin.alt_m + 3.0
        t0 = time.monotonic()
        await act.goto_location(lat, lon, alt_amsl, NAN)

        async def arrived():
            n, e, alt = await ned()
            v = await tel.velocity_ned()
            return (math.hypot(n - north, e, alt - 3.0) < 0.3
                    and math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.1)  # fmt: skip

        await wait_for(arrived, 40.0, "goto position reached")
        out["goto_s"] = time.monotonic() - t0
        errors = []
        for _ in range(10):  # it stays there
            n, e, alt = await ned()
            errors.append(math.hypot(n - north, e, alt - 3.0))
            await asyncio.sleep(0.1)
        out["goto_error"] = max(errors)
        out["mode_after_goto"] = await tel.flight_mode()

        t0 = time.monotonic()
        await act.return_to_launch()
        modes, top, track = set(), 0.0, []

        async def disarmed():
            modes.add(await tel.flight_mode())
            n, e, alt = await ned()
            track.append((n, e, alt))
            return not await tel.armed() and not await tel.in_air()

        await wait_for(disarmed, 80.0, "landed and disarmed after return", period=0.05)
        out["rtl_s"] = time.monotonic() - t0
        out["modes"] = modes
        top = max(a for _, _, a in track)
        out["rtl_top"] = top
        # horizontal distance from home while it returned at altitude, and where it landed
        out["on_way_min_alt"] = min(a for n, e, a in track if 2.0 < math.hypot(n, e) < north - 0.5)
        n, e, alt = await ned()
        out["landed_error"] = math.hypot(n, e)
        out["landed_alt"] = alt
    return out


@pytest.mark.timeout(120)
def test_mavsdk_goto_location_then_return_to_launch(rig):
    port, logs = rig
    try:
        out = asyncio.run(asyncio.wait_for(_goto_and_return(port, 5.0, 5.0), 110.0))
    except BaseException:
        print("\n".join(p.read_text()[-2500:] for p in logs))
        raise
    print(out)
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    assert out["goto_error"] < 0.5
    assert out["mode_after_goto"] == FlightMode.HOLD
    assert FlightMode.RETURN_TO_LAUNCH in out["modes"]
    assert out["rtl_top"] == pytest.approx(5.0, abs=0.4)  # climbed to RTL_RETURN_ALT
    assert out["on_way_min_alt"] > 4.5  # and flew home at it
    assert out["landed_error"] < 0.5 and abs(out["landed_alt"]) < 0.3
