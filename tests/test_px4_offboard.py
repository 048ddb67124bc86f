"""PX4's OFFBOARD mode: setpoint parsing and the mode's edge cases in this process, and end to
end with MAVSDK's Offboard plugin (velocity square, stop -> Hold) and a pymavlink station that
stops streaming (offboard-loss failsafe after COM_OF_LOSS_T) against real ``hil-plant``
(lockstep) + ``hil-fc`` processes on 127.0.0.1.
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
from hil.autopilot.offboard import Offboard, parse_setpoint
from hil.autopilot.params import default_registry
from hil.autopilot.telemetry import StreamScheduler
from hil.wire import mavlink2
from plant.geodesy import Home, geodetic_to_ned

M = mavlink2
NAN = math.nan
POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048  # position + yaw
VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 2048  # velocity + yaw


def local(mask, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, yaw=0.0, frame=None):
    frame = M.MAV_FRAME_LOCAL_NED if frame is None else frame
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0.0)  # fmt: skip


def flying(alt: float = 3.0):
    reg = default_registry()
    sm = FlightStateMachine(reg)
    sm.arm(Status(0.0, np.zeros(3), np.zeros(3)))
    sm.takeoff(Status(0.0, np.zeros(3), np.zeros(3)), alt)
    pos = np.array([0.0, 0.0, -alt])
    sm.update(Status(1.0, pos, np.zeros(3)))
    assert sm.state is FlightState.HOVER
    return sm, pos, Offboard(sm)


def set_mode_offboard(sm, off, pos, t):
    msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                         M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         hb.Px4MainMode.OFFBOARD, 0, 0, 0, 0, 0)  # fmt: skip
    ctx = CommandContext(sm, Status(t, pos, np.zeros(3)), StreamScheduler(), lambda _: None,
                         lambda la, lo: (la * 1e5, lo * 1e5), 488.0, offboard=off)  # fmt: skip
    return handle_command(ctx, msg)


def test_offboard_is_refused_without_recent_setpoints_and_on_the_ground():
    sm, pos, off = flying()
    assert set_mode_offboard(sm, off, pos, 1.5).result == M.MAV_RESULT_DENIED  # none yet
    off.receive(parse_setpoint(local(VEL_ONLY)), 1.5)
    late = 1.5 + sm.params.get("COM_OF_LOSS_T") + 0.1
    reply = set_mode_offboard(sm, off, pos, late)
    assert reply.result == M.MAV_RESULT_DENIED and "not available" in reply.reason  # stale
    assert not sm.offboard
    ground = FlightStateMachine(default_registry())
    ground.arm(Status(0.0, np.zeros(3), np.zeros(3)))
    g_off = Offboard(ground)
    g_off.receive(parse_setpoint(local(VEL_ONLY)), 0.0)
    assert set_mode_offboard(ground, g_off, np.zeros(3), 0.1).result == M.MAV_RESULT_DENIED
    off.receive(parse_setpoint(local(VEL_ONLY)), 2.0)
    assert set_mode_offboard(sm, off, pos, 2.1).result == M.MAV_RESULT_ACCEPTED
    assert sm.offboard
    assert hb.mode_of_state(sm.state, sm.mission, sm.rtl, sm.offboard) is hb.Px4Mode.OFFBOARD
    assert hb.decode_custom_mode(int(hb.Px4Mode.OFFBOARD)) == (6, 0)


def test_type_mask_selects_position_velocity_and_yaw_per_axis():
    sp = parse_setpoint(local(POS_ONLY, 1.0, 2.0, -3.0, 9.0, 9.0, 9.0, yaw=0.5))
    assert sp.pos == (1.0, 2.0, -3.0) and sp.vel == (None, None, None) and sp.yaw == 0.5
    sp = parse_setpoint(local(VEL_ONLY | 1024, 9.0, 9.0, 9.0, 1.0, -1.0, 0.5, yaw=NAN))
    assert sp.pos == (None, None, None) and sp.vel == (1.0, -1.0, 0.5) and sp.yaw is None
    # position north/east, velocity down; ignored fields may hold anything, NaN included
    mask = 4 | 8 | 16 | 64 | 128 | 256 | 1024 | 2048
    sp = parse_setpoint(local(mask, 1.0, 2.0, NAN, NAN, NAN, -0.5, yaw=NAN))
    assert sp.pos == (1.0, 2.0, None) and sp.vel == (None, None, -0.5)
    # acceleration, force and other frames: refused with a reason
    assert "acceleration" in parse_setpoint(local(1 | 2 | 4 | 8 | 16 | 32 | 2048))
    assert "acceleration" in parse_setpoint(local(POS_ONLY | 512))
    assert "frame" in parse_setpoint(local(POS_ONLY, frame=M.MAV_FRAME_BODY_NED))


def test_nan_in_a_used_field_is_refused_and_changes_nothing():
    sm, pos, off = flying()
    off.receive(parse_setpoint(local(POS_ONLY, 0.0, 0.0, -3.0)), 1.2)
    assert set_mode_offboard(sm, off, pos, 1.3).result == M.MAV_RESULT_ACCEPTED
    before = sm.point
    for bad in (local(POS_ONLY, NAN, 0.0, -3.0), local(VEL_ONLY, vx=math.inf),
                local(POS_ONLY, yaw=NAN), local(VEL_ONLY, vx=50.0)):  # fmt: skip
        assert isinstance(parse_setpoint(bad), str)
    assert np.array_equal(sm.point, before)


def test_velocity_integrates_into_the_hold_point_and_loss_holds():
    sm, pos, off = flying()
    off.receive(parse_setpoint(local(VEL_ONLY, vx=1.0, vy=-0.5, yaw=0.3)), 1.0)
    assert set_mode_offboard(sm, off, pos, 1.0).result == M.MAV_RESULT_ACCEPTED
    t = 1.0
    for _ in range(50):  # 0.5 s at 100 Hz, the setpoint resent each step
        t += 0.01
        off.receive(off.setpoint, t)
        assert off.update(Status(t, pos, np.zeros(3))) is None
    assert sm.point == pytest.approx([0.5, -0.25, -3.0]) and sm.yaw_setpoint == 0.3
    # position setpoint: the point jumps there
    off.receive(parse_setpoint(local(POS_ONLY, 4.0, 1.0, -5.0)), t)
    assert sm.point == pytest.approx([4.0, 1.0, -5.0])
    # silence: the failsafe fires once, after COM_OF_LOSS_T, and holds where the vehicle is
    last, fired = t, None
    here = np.array([3.0, 1.0, -4.5])
    while fired is None and t < last + 5.0:
        t += 0.01
        fired = off.update(Status(t, here, np.zeros(3)))
    assert fired is not None and "offboard lost" in fired
    assert t - last == pytest.approx(sm.params.get("COM_OF_LOSS_T"), abs=0.011)
    assert not sm.offboard and sm.state is FlightState.HOVER
    assert sm.point == pytest.approx(here)
    assert off.update(Status(t + 0.01, here, np.zeros(3))) is None  # once


@pytest.mark.parametrize("action, state", [(4, FlightState.LANDING), (3, FlightState.RTL)])
def test_loss_action_is_com_obl_rc_act(action, state):
    sm, pos, off = flying()
    sm.params.set("COM_OBL_RC_ACT", float(action))
    off.receive(parse_setpoint(local(VEL_ONLY)), 1.0)
    assert set_mode_offboard(sm, off, pos, 1.0).result == M.MAV_RESULT_ACCEPTED
    assert off.update(Status(2.5, pos, np.zeros(3))) is not None
    assert sm.state is state and not sm.offboard


def test_hold_and_other_modes_leave_offboard():
    sm, pos, off = flying()
    off.receive(parse_setpoint(local(VEL_ONLY, vx=1.0)), 1.0)
    assert set_mode_offboard(sm, off, pos, 1.0).result == M.MAV_RESULT_ACCEPTED
    here = np.array([0.7, 0.0, -3.0])
    assert sm.hold(Status(1.5, here, np.zeros(3))).accepted
    assert not sm.offboard and sm.point == pytest.approx(here)
    off.receive(off.setpoint, 1.6)
    off.update(Status(1.6, here, np.zeros(3)))
    assert sm.point == pytest.approx(here)  # setpoints no longer move it
    assert set_mode_offboard(sm, off, here, 1.6).result == M.MAV_RESULT_ACCEPTED
    sm.land(Status(1.7, here, np.zeros(3)))
    assert not sm.offboard and sm.state is FlightState.LANDING


def test_global_int_position_setpoint():
    msg = M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY, 100, -200, 4.0, 0, 0, 0, 0, 0, 0,
        0.0, 0.0)  # fmt: skip
    sp = parse_setpoint(msg, lambda la, lo: (la * 1e5, lo * 1e5), (0.5, 488.0))
    assert sp.pos == pytest.approx((1.0, -2.0, 0.5 - 4.0))
    msg.coordinate_frame = M.MAV_FRAME_GLOBAL_INT
    msg.alt = 492.0
    sp = parse_setpoint(msg, lambda la, lo: (la * 1e5, lo * 1e5), (0.5, 488.0))
    assert sp.pos[2] == pytest.approx(0.5 - 4.0)
    assert isinstance(parse_setpoint(msg, None, None), str)  # no reference yet


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def rig(tmp_path_factory, paper_gains):
    """Real hil-plant (calm, lockstep over TCP) + hil-fc with two ground links (MAVSDK, and a
    pymavlink station); yields (MAVSDK port, station port, logs)."""
    from tests.hil_helpers import calm_lockstep_rig

    _, gains_path = paper_gains
    with calm_lockstep_rig(tmp_path_factory.mktemp("offboard"), gains_path, 2) as (ground, logs):
        yield ground[0], ground[1], logs


SIDE_S, SPEED = 3.0, 1.0


async def _velocity_square(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    from tests.hil_helpers import connect_mavsdk, sim_time_s, wait_for

    out: dict = {}
    async with connect_mavsdk(port) as (system, tel):
        act, off = ActionAsync(system), OffboardAsync(system)
        home = await tel.home()
        origin = Home(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)

        async def ned():
            p = await tel.position()
            n, e, _ = geodetic_to_ned(origin, p.latitude_deg, p.longitude_deg, 0.0)
            return np.array([float(n), float(e), p.relative_altitude_m])

        async def still():
            v = await tel.velocity_ned()
            return math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.1

        await act.arm()
        await act.takeoff()

        async def hovering():
            return (await tel.flight_mode() == FlightMode.HOLD and (await ned())[2] > 2.3
                    and await still())  # fmt: skip

        await wait_for(hovering, 40.0, "hover after take-off")
        try:  # MAVSDK refuses by itself without a setpoint
            await off.start()
            out["start_without_setpoint"] = "accepted"
        except OffboardError as exc:
            out["start_without_setpoint"] = str(exc.result)
        start = await ned()
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await wait_for(lambda: _mode_is(tel, FlightMode.OFFBOARD), 5.0, "flight mode OFFBOARD")
        speeds = []
        for vn, ve in ((SPEED, 0.0), (0.0, SPEED), (-SPEED, 0.0), (0.0, -SPEED)):
            await off.set_velocity_ned(VelocityNedYaw(vn, ve, 0.0, 0.0))
            t0 = await sim_time_s(tel)  # lockstep runs as fast as it can: legs on sim time
            while await sim_time_s(tel) - t0 < SIDE_S:
                v = await tel.velocity_ned()
                speeds.append(math.hypot(v.north_m_s, v.east_m_s))
                await asyncio.sleep(0.01)
            out.setdefault("corners", []).append(await ned() - start)
        out["corner"] = await ned() - start
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await wait_for(still, 20.0, "at rest after the square")
        out["closure"] = await ned() - start
        out["max_speed"] = max(speeds)
        await off.stop()
        await wait_for(lambda: _mode_is(tel, FlightMode.HOLD), 5.0, "HOLD after offboard stop")
        here = await ned()
        await asyncio.sleep(2.0)
        out["hold_drift"] = float(np.linalg.norm(await ned() - here))
    return out


async def _mode_is(tel, mode) -> bool:
    return await tel.flight_mode() == mode


@pytest.mark.timeout(120)
def test_mavsdk_offboard_velocity_square_returns_to_its_start_then_holds(rig):
    port, _, logs = rig
    try:
        out = asyncio.run(asyncio.wait_for(_velocity_square(port), 110.0))
    except BaseException:
        print("\n".join(p.read_text()[-2500:] for p in logs))
        raise
    closure = float(np.linalg.norm(out["closure"]))
    print({k: v for k, v in out.items()}, f"closure error {closure:.3f} m")
    assert out["start_without_setpoint"] != "accepted"
    # the hold point returns to its start but for the legs' timing: each leg is timed on the
    # simulation clock read from ATTITUDE_QUATERNION (20 Hz), so each of the 4 switches is late
    # by up to one sample (0.05 s sim, 5 cm at 1 m/s) plus a datagram's trip (lockstep runs
    # faster than real time): <= ~0.3 m in all; then the vehicle settles on the point within the
    # hover's position error (< 0.2 m)
    assert closure < 0.5
    assert 0.6 < out["max_speed"] < 1.5  # it flew the square at about the commanded speed
    assert out["hold_drift"] < 0.2


@pytest.mark.timeout(90)
def test_offboard_loss_fires_the_failsafe_after_com_of_loss_t(rig):
    """A pymavlink station streams setpoints, switches to OFFBOARD, then stops streaming (its
    heartbeats go on, so the ground link stays up): after COM_OF_LOSS_T the failsafe holds."""
    from pymavlink import mavutil

    _, port, logs = rig
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250,
                                   source_component=190)  # fmt: skip
    try:
        _offboard_loss(m)
    except BaseException:
        print("\n".join(p.read_text()[-2500:] for p in logs))
        raise
    finally:
        m.close()


def _offboard_loss(m) -> None:
    state: dict = {"mode": None, "texts": [], "time_ms": 0, "alt": 0.0}

    def pump(seconds: float, until=lambda: False) -> bool:
        end = time.monotonic() + seconds
        next_hb = 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_hb:
                m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = time.monotonic() + 0.5
            msg = m.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_srcSystem() == 1:
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    state["mode"] = msg.custom_mode
                elif kind == "STATUSTEXT":
                    state["texts"].append((state["time_ms"], msg.text))
                elif kind == "GLOBAL_POSITION_INT":
                    state["time_ms"] = msg.time_boot_ms
                    state["alt"] = msg.relative_alt * 1e-3
            if until():
                return True
        return False

    def command(cmd, *p):
        m.mav.command_long_send(1, 1, cmd, 0, *p, *([0.0] * (7 - len(p))))

    assert pump(20.0, lambda: state["mode"] is not None), "no heartbeat"

    def hovering() -> bool:
        return state["mode"] == int(hb.Px4Mode.AUTO_LOITER) and state["alt"] > 2.3

    end = time.monotonic() + 40.0  # (arming waits for the estimator; the square test may
    while not hovering() and time.monotonic() < end:  # have left it flying)
        if state["alt"] < 0.5:
            command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
        pump(1.0, hovering)
    assert hovering(), state
    offboard = hb.custom_mode(hb.Px4MainMode.OFFBOARD)

    def setpoint():
        m.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0,
                                                 0.0, 0.0, 0.0, 0, 0, 0, 0.0, 0.0)  # fmt: skip

    for _ in range(5):
        setpoint()
        pump(0.05)
    # streaming at 20 Hz until the HEARTBEAT (1 Hz of simulated time, which a loaded machine
    # slows below real time) says OFFBOARD; the command again each second, as it is UDP
    end, next_command = time.monotonic() + 15.0, 0.0
    while state["mode"] != offboard and time.monotonic() < end:
        if time.monotonic() >= next_command:
            command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    hb.Px4MainMode.OFFBOARD)  # fmt: skip
            next_command = time.monotonic() + 1.0
        setpoint()
        pump(0.05)
    assert state["mode"] == offboard, state
    stopped_ms = state["time_ms"]
    assert pump(10.0, lambda: any("offboard lost" in t for _, t in state["texts"])), state["texts"]
    fired_ms, text = next((t, s) for t, s in state["texts"] if "offboard lost" in s)
    pump(3.0, lambda: state["mode"] != offboard)  # (HEARTBEAT at 1 Hz)
    print(f"failsafe '{text}' {fired_ms - stopped_ms} ms (sim, station's view) after the last "
          "setpoint")  # fmt: skip
    # the autopilot's own count of the silence (sim time): COM_OF_LOSS_T (1 s) to one control
    # step (4 ms) later; the station's view of sim time (the last GLOBAL_POSITION_INT's
    # time_boot_ms, 10 Hz) is too coarse in a lockstep run faster than real time to time it
    silence = float(text.split("offboard lost for ")[1].split(" s")[0])
    assert 1.0 <= silence <= 1.0 + 0.011
    assert fired_ms > stopped_ms
    assert state["mode"] == int(hb.Px4Mode.AUTO_LOITER)  # COM_OBL_RC_ACT 0: hold
    assert state["alt"] > 2.0


def test_offboard_and_position_mode_exclude_each_other():
    sm, pos, off = flying()
    sm.start_manual("posctl", Status(1.1, pos, np.zeros(3)))
    off.receive(parse_setpoint(local(VEL_ONLY)), 1.2)
    assert set_mode_offboard(sm, off, pos, 1.2).result == M.MAV_RESULT_ACCEPTED
    assert sm.offboard and sm.manual is None
    sm.start_manual("altctl", Status(1.3, pos, np.zeros(3)))
    assert not sm.offboard and sm.manual == "altctl"
