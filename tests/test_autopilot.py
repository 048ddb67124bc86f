"""Autopilot: state machine (pure), parameters, commands over a real UDP link, wire units."""

from __future__ import annotations

import math
import socket
import time
from types import SimpleNamespace

import numpy as np
import pytest

from controller.modes import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    FlightState,
    FlightStateMachine,
    Status,
)
from hil.autopilot import heartbeat as hb
from hil.autopilot import telemetry as tm
from hil.autopilot.autopilot import Autopilot, Estimate
from hil.autopilot.params import ParamProtocol, Tunable, default_registry
from hil.fc_process import LawGuard
from hil.link import Link
from hil.wire import (
    FIELDS_ALL,
    ActuatorCommand,
    command_to_hil_actuator_controls,
    gps_to_hil_gps,
    hil_actuator_controls_to_command,
    hil_gps_to_gps,
    hil_sensor_to_imu,
    hil_state_to_truth,
    imu_to_hil_sensor,
    mavlink2,
    truth_to_hil_state,
    validate,
)
from plant.geodesy import Home
from plant.readings import GpsReading, ImuReading, TruthSample

pytestmark = pytest.mark.timeout(30)
M = mavlink2


def at(t: float, alt: float = 0.0, vz: float = 0.0, **kw) -> Status:
    return Status(t, np.array([0.0, 0.0, -alt]), np.array([0.0, 0.0, vz]), **kw)


@pytest.fixture
def sm() -> FlightStateMachine:
    return FlightStateMachine(default_registry())


# ----------------------------------------------------------------------------- state machine


def test_full_flight_with_auto_disarm(sm):
    assert sm.state is FlightState.DISARMED and not sm.armed
    assert sm.arm(at(0.0)).result == ACCEPTED
    assert sm.state is FlightState.ARMED
    assert sm.takeoff(at(1.0)).result == ACCEPTED
    assert sm.state is FlightState.TAKING_OFF
    assert sm.landed_state == M.MAV_LANDED_STATE_TAKEOFF
    tgt = sm.target()
    assert tgt.pos_ned[2] == pytest.approx(-2.5)  # MIS_TAKEOFF_ALT default
    assert tgt.climb_rate_max == pytest.approx(1.5)
    sm.update(at(2.0, alt=1.0, vz=-1.5))
    assert sm.state is FlightState.TAKING_OFF
    sm.update(at(3.0, alt=2.45))
    assert sm.state is FlightState.HOVER
    assert sm.landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert sm.land(at(4.0, alt=2.5)).result == ACCEPTED
    assert sm.state is FlightState.LANDING
    assert sm.target().pos_ned[2] > 0.0  # aims under the ground: the descent ends on contact
    assert sm.target().descent_rate_max == pytest.approx(0.7)
    sm.update(at(6.0, alt=0.3, vz=0.6))  # still descending fast
    assert sm.state is FlightState.LANDING
    sm.update(at(7.0, alt=0.02, vz=0.0))
    sm.update(at(7.5, alt=0.02, vz=0.0))
    assert sm.state is FlightState.LANDING  # debounced
    sm.update(at(8.1, alt=0.02, vz=0.0))
    assert sm.state is FlightState.LANDED and sm.armed
    assert sm.target() is None
    sm.update(at(9.0))
    assert sm.state is FlightState.LANDED
    sm.update(at(10.2))  # COM_DISARM_LAND = 2 s after touchdown
    assert sm.state is FlightState.DISARMED
    assert [t.new for t in sm.history] == [
        FlightState.ARMED, FlightState.TAKING_OFF, FlightState.HOVER, FlightState.LANDING,
        FlightState.LANDED, FlightState.DISARMED,
    ]  # fmt: skip


def test_target_is_rebuilt_when_what_it_holds_changes(sm):
    """target() hands out the same Target while nothing changes (hil-fc asks at every step),
    and a new one after a parameter write, a new hold point or a state change."""
    sm.arm(at(0.0))
    sm.takeoff(at(0.1), altitude_m=3.0)
    sm.update(at(1.0, alt=3.0))
    assert sm.state is FlightState.HOVER
    first = sm.target()
    assert sm.target() is first
    assert first.climb_rate_max == pytest.approx(3.0)
    assert sm.params.set("MPC_Z_VEL_MAX_UP", 2.0) is None
    changed = sm.target()
    assert changed.climb_rate_max == pytest.approx(2.0)
    assert changed.pos_ned[2] == pytest.approx(-3.0)
    sm.land(at(2.0, alt=3.0))
    landing = sm.target()
    assert landing.descent_rate_max == pytest.approx(0.7) and landing.pos_ned[2] > 0.0
    assert sm.target() is landing
    sm.hold(at(2.5, alt=2.0))  # LANDING -> HOVER at a new hold point
    assert sm.target().pos_ned[2] == pytest.approx(-2.0)
    assert sm.target().descent_rate_max == pytest.approx(1.5)


def test_stream_scheduler_matches_each_streams_own_schedule():
    """due() with its one next-due time gives what checking every stream at every call gives."""
    import random

    def reference_due(intervals, nexts, now):
        out = []
        for msg_id, interval in intervals.items():
            nxt = nexts.get(msg_id, now)
            if now >= nxt:
                out.append(msg_id)
                nexts[msg_id] = max(nxt + interval, now - interval / 2 + interval)
        return out

    rng = random.Random(3)
    sched = tm.StreamScheduler()
    intervals = dict(sched.intervals)
    nexts: dict[int, float] = {}
    ids = list(tm.DEFAULT_RATES_HZ)
    now = 100.0
    for _ in range(20000):
        now += rng.choice([0.0, 0.0002, 0.001, 0.004, 0.02, 0.3])
        if rng.random() < 0.002:
            msg_id, value = rng.choice(ids[1:]), rng.choice([-1.0, 0.0, 1e3, 2e5, 1e6])
            assert sched.set_interval(msg_id, value) is None
            if value < 0:
                intervals.pop(msg_id, None)
            elif value == 0:
                intervals[msg_id] = 1.0 / tm.DEFAULT_RATES_HZ[msg_id]
            else:
                intervals[msg_id] = max(value * 1e-6, 1.0 / tm.MAX_RATE_HZ)
            nexts.pop(msg_id, None)
        assert sched.due(now) == reference_due(intervals, nexts, now)


def test_refusals_get_the_right_result(sm):
    assert sm.arm(at(0.0, ready=False)).result == TEMPORARILY_REJECTED
    assert sm.takeoff(at(0.0)).result == DENIED  # not armed
    assert sm.land(at(0.0)).result == DENIED  # not flying
    assert sm.disarm(at(0.0)).result == ACCEPTED  # already disarmed: idempotent
    assert sm.arm(at(0.0)).result == ACCEPTED
    assert sm.arm(at(0.1)).result == ACCEPTED  # already armed: idempotent (MAVSDK retries)
    assert sm.takeoff(at(0.2), altitude_m=math.nan).result == DENIED
    assert sm.takeoff(at(0.2), altitude_m=0.1).result == DENIED
    assert sm.takeoff(at(0.2, ready=False)).result == TEMPORARILY_REJECTED
    assert sm.state is FlightState.ARMED
    assert sm.takeoff(at(0.3), altitude_m=4.0).result == ACCEPTED
    assert sm.disarm(at(0.4, alt=1.0)).result == DENIED  # in the air
    sm.update(at(2.0, alt=4.0))
    assert sm.state is FlightState.HOVER
    assert sm.takeoff(at(2.1, alt=4.0)).result == DENIED  # already flying
    assert sm.land(at(2.2, alt=4.0)).result == ACCEPTED
    assert sm.land(at(2.3, alt=4.0)).result == ACCEPTED  # retry of the same
    assert sm.takeoff(at(2.4, alt=4.0)).result == DENIED
    assert sm.disarm(at(2.5, alt=3.0), force=True).result == ACCEPTED  # flight termination
    assert sm.state is FlightState.DISARMED


def test_hold_stops_take_off_and_landing(sm):
    sm.arm(at(0.0))
    sm.takeoff(at(0.1))
    assert sm.hold(at(0.5, alt=1.2)).result == ACCEPTED
    assert sm.state is FlightState.HOVER
    assert sm.target().pos_ned[2] == pytest.approx(-1.2)
    sm.land(at(1.0, alt=1.2))
    sm.hold(at(1.5, alt=0.8))
    assert sm.state is FlightState.HOVER


def test_preflight_auto_disarm(sm):
    sm.arm(at(0.0))
    sm.update(at(9.9))
    assert sm.state is FlightState.ARMED
    sm.update(at(10.1))  # COM_DISARM_PRFLT = 10 s
    assert sm.state is FlightState.DISARMED


def test_land_on_the_ground_disarms(sm):
    sm.arm(at(0.0))
    assert sm.land(at(1.0)).result == ACCEPTED
    assert sm.state is FlightState.LANDED
    sm.update(at(3.1))
    assert sm.state is FlightState.DISARMED


def test_lost_ground_link_holds_then_lands(sm):
    sm.arm(at(0.0, gcs_silence_s=0.1))
    sm.takeoff(at(0.1, gcs_silence_s=0.1))
    sm.update(at(1.0, alt=1.5, gcs_silence_s=9.0))
    assert sm.state is FlightState.TAKING_OFF
    sm.update(at(2.0, alt=2.0, gcs_silence_s=10.0))  # COM_DL_LOSS_T = 10 s
    assert sm.state is FlightState.HOVER and sm.failsafe == "link lost"
    assert sm.target().pos_ned[2] == pytest.approx(-2.0)  # holds where it was
    sm.update(at(6.9, alt=2.0, gcs_silence_s=14.9))
    assert sm.state is FlightState.HOVER
    sm.update(at(7.1, alt=2.0, gcs_silence_s=15.1))  # COM_DLL_HOLD_T = 5 s later: land
    assert sm.state is FlightState.LANDING


def test_ground_link_back_during_hold_keeps_holding(sm):
    sm.arm(at(0.0, gcs_silence_s=0.1))
    sm.takeoff(at(0.1))
    sm.update(at(2.0, alt=2.5, gcs_silence_s=11.0))
    assert sm.failsafe == "link lost"
    sm.update(at(3.0, alt=2.5, gcs_silence_s=0.2))
    assert sm.failsafe is None
    sm.update(at(20.0, alt=2.5, gcs_silence_s=0.2))
    assert sm.state is FlightState.HOVER


def test_no_ground_station_ever_means_no_link_failsafe(sm):
    sm.arm(at(0.0))
    sm.takeoff(at(0.1))
    sm.update(at(100.0, alt=2.5, gcs_silence_s=None))
    assert sm.state is FlightState.HOVER and sm.failsafe is None


def test_estimator_failure_in_air_lands(sm):
    sm.arm(at(0.0))
    sm.takeoff(at(0.1))
    sm.update(at(1.0, alt=1.0, ready=False))
    assert sm.state is FlightState.LANDING and sm.failsafe == "estimator"


def test_modes_and_heartbeat():
    assert hb.custom_mode(4, 3) == int(hb.Px4Mode.AUTO_LOITER)
    assert hb.decode_custom_mode(int(hb.Px4Mode.AUTO_LAND)) == (4, 6)
    msg = hb.heartbeat(FlightState.HOVER)
    assert msg.autopilot == M.MAV_AUTOPILOT_PX4 and msg.type == M.MAV_TYPE_QUADROTOR
    assert msg.base_mode & 128 and msg.base_mode & 1
    assert not hb.heartbeat(FlightState.DISARMED).base_mode & 128
    assert hb.heartbeat(FlightState.TAKING_OFF).custom_mode == int(hb.Px4Mode.AUTO_TAKEOFF)


# ----------------------------------------------------------------------------- parameters


def test_param_set_in_and_out_of_range():
    reg = default_registry()
    changes = []
    gain = Tunable("SAU_KP_ROLL", 2.0, 0.0, 10.0, "roll gain")
    reg.register(gain, lambda n, v: changes.append(v))
    proto = ParamProtocol(reg)

    def param_set(name, value, ptype=M.MAV_PARAM_TYPE_REAL32):
        return proto.handle(M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))

    out, why = param_set("MIS_TAKEOFF_ALT", 5.0)
    assert [m.get_type() for m in out] == ["PARAM_VALUE"] and why is None
    assert out[0].param_id == "MIS_TAKEOFF_ALT" and out[0].param_value == 5.0
    assert out[0].param_type == M.MAV_PARAM_TYPE_REAL32
    assert reg.get("MIS_TAKEOFF_ALT") == 5.0

    out, why = param_set("MIS_TAKEOFF_ALT", 500.0)  # out of range: refused, old value echoed
    assert [m.get_type() for m in out] == ["PARAM_VALUE"]
    assert out[0].param_value == 5.0 and reg.get("MIS_TAKEOFF_ALT") == 5.0
    assert "outside" in why

    out, why = param_set("MPC_LAND_SPEED", math.nan)
    assert out[0].param_value == 0.7 and "finite" in why

    out, why = param_set("MPC_LAND_SPEED", 1.0, ptype=M.MAV_PARAM_TYPE_INT32)
    assert out[0].param_value == 0.7 and "REAL32" in why

    out, why = param_set("NO_SUCH_PARAM", 1.0)
    assert out == [] and "unknown" in why

    assert param_set("SAU_KP_ROLL", 3.5)[0][0].param_value == 3.5 and changes == [3.5]
    assert param_set("SAU_KP_ROLL", -1.0)[0][0].param_value == 3.5 and changes == [3.5]

    listing, _ = proto.handle(M.MAVLink_param_request_list_message(1, 1))
    assert [m.param_index for m in listing] == list(range(len(reg)))
    assert all(m.param_count == len(reg) for m in listing)
    read, _ = proto.handle(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert read[0].param_id == reg.names()[0]
    read, _ = proto.handle(M.MAVLink_param_request_read_message(1, 1, b"MPC_LAND_SPEED", -1))
    assert read[0].param_value == 0.7
    with pytest.raises(ValueError):
        Tunable("A_NAME_THAT_IS_TOO_LONG", 1.0, 0.0, 2.0)


# ----------------------------------------------------------------------------- over a link


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def station():
    """An Autopilot with one GCS link and a pymavlink-speaking ground station Link on it."""
    port = free_udp_port()
    gcs = Link(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, name="gcs")
    ap = Autopilot([f"udpout:127.0.0.1:{port}"])
    ap.set_origin(Home(47.0, 8.0, 400.0))
    est = Estimate(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    feed_sensors(ap)
    ap.update_vehicle(0.0, est, True)
    yield ap, gcs
    ap.close()
    gcs.close()


def feed_sensors(ap: Autopilot) -> None:
    """Mark every sensor fresh now, as a simulator streaming HIL_SENSOR and HIL_GPS does."""
    now = time.monotonic()
    ap.health.imu(now, FIELDS_ALL)
    ap.health.gps(now, 3)


def exchange(ap: Autopilot, gcs: Link, msg, want: str, timeout: float = 2.0) -> list:
    """Send ``msg`` from the GCS once the autopilot's address is known; return replies.

    The sensors are kept fresh throughout, so that the answers do not depend on how long a
    loaded machine takes to get here (sensor health times out after 0.5 s of wall time)."""
    end = time.monotonic() + timeout
    sent = False
    got = []
    while time.monotonic() < end:
        feed_sensors(ap)
        ap.step()
        for m in gcs.poll(0.01):
            got.append(m)
        if not sent and gcs.peer is not None:
            gcs.send(msg)
            sent = True
        if sent and any(m.get_type() == want for m in got):
            feed_sensors(ap)  # the step before may have been long (a cold numba cache)
            ap.step()
            got += gcs.poll(0.05)
            return got
    raise AssertionError(f"no {want}; got {[m.get_type() for m in got]}")


def command(cmd: int, *params: float) -> object:
    p = list(params) + [0.0] * (7 - len(params))
    return M.MAVLink_command_long_message(1, 1, cmd, 0, *p)


def ack_of(got: list, cmd: int) -> int:
    acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == cmd]
    assert acks, f"no ACK for {cmd}"
    return acks[-1].result


def test_streams_and_health_bits(station):
    ap, gcs = station
    got = exchange(ap, gcs, M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), "SYS_STATUS")
    kinds = {m.get_type() for m in got}
    assert {"HEARTBEAT", "SYS_STATUS"} <= kinds
    ss = [m for m in got if m.get_type() == "SYS_STATUS"][-1]
    for bit in (0x1, 0x2, 0x4, 0x8, 0x20, 0x10000000):
        assert ss.onboard_control_sensors_present & bit
        assert ss.onboard_control_sensors_health & bit
    hbm = [m for m in got if m.get_type() == "HEARTBEAT"][0]
    assert hbm.get_srcSystem() == 1 and hbm.get_srcComponent() == 1
    # stale sensors are reported unhealthy, and then arming is refused
    ss = tm.sys_status(ap.health.healthy_bits(time.monotonic() + 5.0), False)
    assert not ss.onboard_control_sensors_health & 0x1
    assert not ss.onboard_control_sensors_health & 0x10000000


def test_gps_is_reported_unhealthy_while_the_estimator_is_not_ready():
    """MAVSDK's local/global position health comes from the GPS bit: with fresh sensors but an
    estimator that is not ready (arming refused), the bit must be clear, as PX4 clears it
    until its EKF uses the GPS."""
    fresh = 0x1 | 0x2 | 0x4 | 0x8 | 0x20
    waiting = tm.sys_status(fresh, False)
    assert waiting.onboard_control_sensors_present & 0x20
    assert not waiting.onboard_control_sensors_health & 0x20
    assert waiting.onboard_control_sensors_health & 0x7 == 0x7  # the IMU itself is fine
    assert tm.sys_status(fresh, True).onboard_control_sensors_health & 0x20


def test_commands_over_udp(station):
    ap, gcs = station
    got = exchange(ap, gcs, command(M.MAV_CMD_REQUEST_MESSAGE, 242), "HOME_POSITION")
    assert ack_of(got, M.MAV_CMD_REQUEST_MESSAGE) == ACCEPTED
    home = [m for m in got if m.get_type() == "HOME_POSITION"][-1]
    assert home.latitude == 470000000
    got = exchange(ap, gcs, command(M.MAV_CMD_REQUEST_MESSAGE, 148), "AUTOPILOT_VERSION")
    assert [m for m in got if m.get_type() == "AUTOPILOT_VERSION"][0].capabilities & 8192
    got = exchange(ap, gcs, command(M.MAV_CMD_REQUEST_MESSAGE, 9999), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_UNSUPPORTED
    got = exchange(ap, gcs, command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 100000), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_SET_MESSAGE_INTERVAL) == ACCEPTED
    assert ap.links[0].streams.interval_us(245) == 100000
    got = exchange(ap, gcs, command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 245, -1), "COMMAND_ACK")
    assert ap.links[0].streams.interval_us(245) == -1
    got = exchange(ap, gcs, command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_SET_MESSAGE_INTERVAL) == DENIED
    got = exchange(ap, gcs, command(31337), "COMMAND_ACK")
    assert ack_of(got, 31337) == M.MAV_RESULT_UNSUPPORTED
    # take-off before arming: DENIED, with a STATUSTEXT saying why
    nan = math.nan
    got = exchange(ap, gcs, command(M.MAV_CMD_NAV_TAKEOFF, *[nan] * 7), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_NAV_TAKEOFF) == DENIED
    assert any(m.get_type() == "STATUSTEXT" and b"armed" in m.text.encode() for m in got)
    got = exchange(ap, gcs, command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_COMPONENT_ARM_DISARM) == ACCEPTED
    # take-off as COMMAND_INT, 4 m above home
    cmd_int = M.MAVLink_command_int_message(
        1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, 0, 0,
        0, 0, 0, nan, 0, 0, 4.0,
    )  # fmt: skip
    got = exchange(ap, gcs, cmd_int, "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    assert ap.sm.state is FlightState.TAKING_OFF
    assert ap.sm.target().pos_ned[2] == pytest.approx(-4.0)
    ptarget = ap.build(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)
    assert ptarget.z == pytest.approx(-4.0) and ptarget.coordinate_frame == 1
    ap.attitude_setpoint = (0.1, 0.0, 0.0)
    assert ap.build(M.MAVLINK_MSG_ID_ATTITUDE_TARGET).q[1] == pytest.approx(0.05, abs=1e-3)
    # PX4 mode change to AUTO_LOITER (hold), as MAVSDK's hold() sends
    got = exchange(ap, gcs, command(M.MAV_CMD_DO_SET_MODE, 129, 4, 3), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_DO_SET_MODE) == ACCEPTED
    assert ap.sm.state is FlightState.HOVER
    got = exchange(ap, gcs, command(M.MAV_CMD_DO_SET_MODE, 129, 6), "COMMAND_ACK")  # OFFBOARD
    assert ack_of(got, M.MAV_CMD_DO_SET_MODE) == DENIED
    # a command for another system is not ours to answer
    ap.counts["not_for_us"] = 0
    gcs.send(M.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        ap.step()
        time.sleep(0.01)
    assert ap.counts["not_for_us"] == 1


def test_param_set_over_udp_echoes_real32(station):
    ap, gcs = station
    msg = M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 7.0, M.MAV_PARAM_TYPE_REAL32)
    got = exchange(ap, gcs, msg, "PARAM_VALUE")
    pv = [m for m in got if m.get_type() == "PARAM_VALUE"][-1]
    assert (pv.param_id, pv.param_value, pv.param_type) == ("MIS_TAKEOFF_ALT", 7.0, 9)


# ----------------------------------------------------------------------------- wire


def test_wire_round_trips_in_px4_units():
    imu = ImuReading(1.234, np.array([0.1, -0.2, -9.81]), np.array([0.01, 0.02, -0.03]),
                     np.array([0.21, 0.01, 0.42]), 1013.25, 0.0, 12.0, 15.0)  # fmt: skip
    msg = imu_to_hil_sensor(imu)
    assert msg.time_usec == 1_234_000 and msg.fields_updated == 0b1101111111111
    assert msg.abs_pressure == pytest.approx(1013.25)
    back = hil_sensor_to_imu(msg)
    assert np.allclose(back.accel, imu.accel, atol=1e-6) and back.time_s == pytest.approx(1.234)
    assert imu_to_hil_sensor(imu, mag=False).fields_updated & 0b111000000 == 0

    gps = GpsReading(2.0, 47.3977419, 8.5455938, 488.123, np.array([1.0, 1.0, -0.5]), 0.8, 1.2,
                     3, 12)  # fmt: skip
    g = gps_to_hil_gps(gps)
    assert (g.lat, g.lon, g.alt) == (473977419, 85455938, 488123)
    assert (g.eph, g.epv, g.vn, g.ve, g.vd) == (80, 120, 100, 100, -50)
    assert g.vel == 141 and g.cog == 4500 and g.satellites_visible == 12
    assert hil_gps_to_gps(g).alt_m == pytest.approx(488.123)

    home = Home(47.3977419, 8.5455938, 488.0)
    truth = TruthSample(3.0, np.array([0.9238795, 0.0, 0.0, 0.3826834]), np.array([0.1, 0, 0]),
                        np.array([0.0, 0.0, -2.0]), np.array([0.5, 0.0, -1.0]), 47.3977419,
                        8.5455938, 490.0, np.array([0.0, 0.0, -9.80665]), 0.0)  # fmt: skip
    s = truth_to_hil_state(truth)
    assert s.zacc == -1000 and s.vz == -100 and s.alt == 490000
    t2 = hil_state_to_truth(s, home)
    assert t2.pos_ned[2] == pytest.approx(-2.0, abs=0.01)
    assert np.allclose(t2.quat, truth.quat, atol=1e-6)

    cmd = ActuatorCommand(0.55, -0.2, 0.3, 1.0, True, 5_000)
    hac = command_to_hil_actuator_controls(cmd)
    assert hac.mode == 128 and hac.flags == 1 and list(hac.controls[:4]) == pytest.approx(
        [0.55, -0.2, 0.3, 1.0]
    )
    back = hil_actuator_controls_to_command(hac)
    assert back.armed and back.time_usec == 5_000
    assert (back.throttle, back.roll, back.pitch, back.yaw) == pytest.approx((0.55, -0.2, 0.3, 1.0))
    with pytest.raises(ValueError):
        command_to_hil_actuator_controls(ActuatorCommand(1.5, 0, 0, 0, True, 0))
    assert command_to_hil_actuator_controls(cmd, lockstep=False).flags == 0


def test_validator_rejects_with_a_reason():
    imu = ImuReading(0.0, np.array([0.0, 0.0, -9.81]), np.zeros(3), np.array([0.2, 0, 0.4]),
                     1013.0, 0.0, 0.0, 15.0)  # fmt: skip
    ok = imu_to_hil_sensor(imu)
    assert validate(ok) is None
    bad = imu_to_hil_sensor(ImuReading(0.0, np.array([0.0, math.inf, -9.81]), np.zeros(3),
                                       np.array([0.2, 0, 0.4]), 1013.0, 0.0, 0.0, 15.0))
    assert "yacc" in validate(bad)
    bad = imu_to_hil_sensor(ImuReading(0.0, np.array([0.0, 0.0, -9.81]), np.zeros(3),
                                       np.array([0.2, 0, 0.4]), 5000.0, 0.0, 0.0, 15.0))
    assert "abs_pressure" in validate(bad)
    q = M.MAVLink_hil_state_quaternion_message(0, [0, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                               0, 0, 0, 0)  # fmt: skip
    assert "norm" in validate(q)
    hac = M.MAVLink_hil_actuator_controls_message(0, [math.nan] + [0.0] * 15, 128, 1)
    assert "controls[0]" in validate(hac)
    hac = M.MAVLink_hil_actuator_controls_message(0, [0.5, 1.5] + [0.0] * 14, 128, 1)
    assert "controls[1]" in validate(hac)
    gps = M.MAVLink_hil_gps_message(0, 3, 950_000_000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert "lat" in validate(gps)
    # NaN means "unset" in COMMAND_LONG (MAVSDK's take-off): not refused by the link
    assert validate(command(22, *[math.nan] * 7)) is None
    assert validate(command(22, math.inf)) is not None


def test_law_guard_clips_and_survives():
    """hil-fc's guard in front of the actuators (hil.fc_process.LawGuard) on a plug-in law:
    clipped to the channel ranges, a non-finite output or an exception replaced by the last
    good output, all counted."""

    class Law:
        def __init__(self):
            self.out = (0.5, 0.0, 0.0, 0.0)

        def update(self, t, e, tgt):
            if self.out is None:
                raise RuntimeError("boom")
            return self.out

    law = Law()
    guard = LawGuard()
    est = Estimate(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    assert guard.run(law, 0.0, est, None) == (0.5, 0.0, 0.0, 0.0)
    law.out = (1.7, -3.0, 0.2, 0.0)
    assert guard.run(law, 0.0, est, None) == (1.0, -1.0, 0.2, 0.0)
    law.out = (math.nan, 0.0, 0.0, 0.0)
    assert guard.run(law, 0.0, est, None) == (1.0, -1.0, 0.2, 0.0)  # last good output
    law.out = None
    assert guard.run(law, 0.0, est, None) == (1.0, -1.0, 0.2, 0.0)
    law.out = (0.5, 0.0)  # malformed
    assert guard.run(law, 0.0, est, None) == (1.0, -1.0, 0.2, 0.0)
    assert guard.counts == {"steps": 4, "saturated": 1, "non_finite": 2, "errors": 1}


def test_the_compiled_law_flies_inside_the_flight_computer():
    """controller.law.FlightControlLaw is flown by the flight computer (one compiled step),
    on the state machine's Target (plant.signals.Target)."""
    from controller import law as claw
    from controller.flight_computer import FlightComputer
    from controller.modes import Target

    pid = claw.PidAttitude(np.full(3, 1.0), np.full(3, 0.1), np.full(3, 0.2), np.zeros(3))
    fc = FlightComputer(claw.FlightControlLaw(pid, hover_throttle=0.5), source="truth")
    target = Target(np.array([0.0, 0.0, -3.0]), 0.0, 1.5, 0.7)
    t = 0.0
    while t < claw.COM_SPOOLUP_TIME_S + 3.0:  # past the rotor's spool-up and take-off ramp
        fc.update_truth(SimpleNamespace(time_s=t, pos_ned=np.zeros(3), vel_ned=np.zeros(3),
                                        quat=np.array([1.0, 0, 0, 0]), rates=np.zeros(3)))
        out = fc.step(np.concatenate([[t], np.zeros(12)]), target)
        t += 0.004
    cmd = fc.command()
    assert cmd.throttle > 0.5 and out[0] == cmd.throttle  # below the target: above hover
    assert fc.attitude_setpoint() is not None and len(fc.attitude_setpoint()) == 3


def test_random_commands_and_params_always_answered_never_raise(station):
    import random

    ap, _ = station
    rng = random.Random(7)
    gl = ap.links[0]
    sent: list = []
    gl.link.send = lambda m: sent.append(m) or True  # capture instead of the socket
    weird = [math.nan, math.inf, -math.inf, 0.0, 1.0, -1.0, 1e30, 21196.0, 129.0, 4.0, 3.0]
    cmds = [400, 22, 21, 17, 176, 511, 510, 512, 520, 410, 20, 0, 65535]
    for _ in range(2000):
        params = [rng.choice(weird) if rng.random() < 0.7 else rng.uniform(-1e4, 1e4)
                  for _ in range(7)]  # fmt: skip
        if rng.random() < 0.5:
            msg = M.MAVLink_command_long_message(1, 1, rng.choice(cmds), 0, *params)
        else:
            msg = M.MAVLink_command_int_message(
                1, 1, rng.choice([0, 1, 3, 5, 6, 11]), rng.choice(cmds), 0, 0, *params[:4],
                rng.randint(-2**31, 2**31 - 1), rng.randint(-2**31, 2**31 - 1), params[6],
            )  # fmt: skip
        n = len(sent)
        ap._handle(gl, msg, time.monotonic())
        acks = [m for m in sent[n:] if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == msg.command
        ap.update_vehicle(0.0, ap.estimate, True)
        ap.update_state_machine()
    for _ in range(500):
        name = rng.choice([b"MIS_TAKEOFF_ALT", b"COM_DL_LOSS_T", b"\xff\xfe", b"", b"X" * 16])
        value = rng.choice(weird)
        ptype = rng.choice([9, 6, 1, 0, 255])
        ap._handle(gl, M.MAVLink_param_set_message(1, 1, name, value, ptype), time.monotonic())
        ap._handle(gl, M.MAVLink_param_request_read_message(1, 1, name, rng.randint(-5, 50)),
                   time.monotonic())  # fmt: skip
    for name in ap.params.names():
        spec = ap.params.spec(name)
        assert spec.minimum <= ap.params.get(name) <= spec.maximum
    for m in sent:  # everything produced can be encoded
        m.pack(M.MAVLink(None, 1, 1))


def test_streams_run_on_simulated_time_when_it_races_and_on_wall_time_when_it_stalls(station):
    """Lockstep faster than real time: a ground station still gets ATTITUDE at 50 Hz of flight
    (PX4's streams run on the simulator's clock); with the simulator stalled, at 50 Hz of wall
    time, and the heartbeat keeps coming."""
    ap, gcs = station
    exchange(ap, gcs, M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), "HEARTBEAT")
    gcs.poll(0.05)
    est = ap.estimate

    def drain(kind: str) -> int:
        time.sleep(0.02)
        return sum(m.get_type() == kind for m in gcs.poll(0.02))

    # 10 s of flight, one 4 ms sample per step as hil-fc steps, as fast as this loop goes
    t0, sim0, n = time.monotonic(), ap.sim_time_s, 0
    for k in range(1, 2501):
        ap.update_vehicle(sim0 + 0.004 * k, est, True)
        ap.step()
        if k % 50 == 0:
            n += sum(m.get_type() == "ATTITUDE" for m in gcs.poll(0.0))
    ap.step()
    n += drain("ATTITUDE")
    wall = time.monotonic() - t0
    assert wall < 5.0  # faster than real time, else this checks nothing
    assert 0.9 * 500 <= n <= 1.05 * 500 + 50 * wall, (n, wall)
    # simulator stalled: the streams pause for the stall's detection (StreamClock.stall_s, none
    # skipped), then run on wall time; counted from there on
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.3:
        ap.step()
        gcs.poll(0.0)
        time.sleep(0.001)
    t0, n, n_hb = time.monotonic(), 0, 0
    while time.monotonic() - t0 < 2.05:
        ap.step()
        for m in gcs.poll(0.0):
            n += m.get_type() == "ATTITUDE"
            n_hb += m.get_type() == "HEARTBEAT"
        time.sleep(0.001)
    assert 0.85 * 100 <= n <= 1.05 * 100, n
    assert 2 <= n_hb <= 3


def test_validators_fast_test_agrees_with_the_reasoned_one():
    """The simulator messages' validators answer from one fast test and only ask the reasoned
    checks when it fails: the two must agree on what is accepted."""
    import random

    from hil import wire

    rng = random.Random(7)
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 1.0, -1.0]

    def value(typical: float) -> float:
        r = rng.random()
        if r < 0.15:
            return rng.choice(specials)
        if r < 0.3:
            return typical * rng.uniform(-100, 100)
        return typical * rng.uniform(-1, 1)

    for _ in range(3000):
        s = M.MAVLink_hil_sensor_message(
            1, value(20), value(20), value(20), value(5), value(5), value(5), value(0.5),
            value(0.5), value(0.5), 1013 + value(300), value(1), value(3000), value(40),
            rng.choice([0, FIELDS_ALL, 0x3F, 0x1FF]), 0)  # fmt: skip
        assert (wire._validate_hil_sensor(s) is None) == (wire._reason_hil_sensor(s) is None)
        q = [value(1) for _ in range(4)] if rng.random() < 0.5 else [1.0, 0.0, 0.0, 0.0]
        h = M.MAVLink_hil_state_quaternion_message(
            1, q, value(5), value(5), value(5), rng.randint(-10**9, 10**9),
            rng.randint(-2 * 10**9, 2 * 10**9), rng.randint(-2 * 10**6, 6 * 10**7),
            0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
        assert (wire._validate_hil_state(h) is None) == (wire._reason_hil_state(h) is None)


# ----------------------------------------------------------------------------- PX4's rules


def test_takeoff_altitude_clamped_as_px4_does(station):
    """NAV_TAKEOFF's param7 is MSL; PX4's navigator raises it to MIS_TAKEOFF_ALT above the
    vehicle and says so (CRITICAL when a lower altitude was asked for, INFO when none was):
    MAVProxy's ``takeoff 4`` with home at 400 m climbs 2.5 m, as with PX4."""
    ap, gcs = station
    got = exchange(ap, gcs, command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), "COMMAND_ACK")
    assert ack_of(got, M.MAV_CMD_COMPONENT_ARM_DISARM) == ACCEPTED
    nan = math.nan
    got = exchange(ap, gcs, command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, 0, 0, 4.0),
                   "STATUSTEXT")  # fmt: skip
    assert ack_of(got, M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    texts = [m for m in got if m.get_type() == "STATUSTEXT"]
    assert texts[-1].text == "Using minimum takeoff altitude: 2.50 m"
    assert texts[-1].severity == M.MAV_SEVERITY_CRITICAL
    assert ap.sm.target().pos_ned[2] == pytest.approx(-2.5)
    got = exchange(ap, gcs, command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, 0, 0, 410.0),
                   "COMMAND_ACK")  # fmt: skip
    assert ack_of(got, M.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    assert ap.sm.target().pos_ned[2] == pytest.approx(-10.0)  # above the minimum: as asked
    assert not any(m.get_type() == "STATUSTEXT" and "minimum" in m.text for m in got)
    ap.params.set("MIS_TAKEOFF_ALT", 4.0)
    got = exchange(ap, gcs, command(M.MAV_CMD_NAV_TAKEOFF, *[nan] * 7), "STATUSTEXT")
    texts = [m for m in got if m.get_type() == "STATUSTEXT" and "minimum" in m.text]
    assert texts[-1].text == "Using minimum takeoff altitude: 4.00 m"
    assert texts[-1].severity == M.MAV_SEVERITY_INFO
    assert ap.sm.target().pos_ned[2] == pytest.approx(-4.0)


def test_home_position_from_the_first_position():
    """Home is the first valid position (the origin), before the estimator is up: a request
    is refused only while there is none."""
    from hil.autopilot.commands import CommandContext, handle_command

    ap = Autopilot([f"udpout:127.0.0.1:{free_udp_port()}"])
    try:
        def request_home():
            ctx = CommandContext(ap.sm, ap.status(), ap.links[0].streams, ap.build, ap._to_ned,
                                 None)  # fmt: skip
            return handle_command(ctx, command(M.MAV_CMD_REQUEST_MESSAGE, 242))

        assert request_home().result == TEMPORARILY_REJECTED
        ap.set_origin(Home(47.0, 8.0, 400.0))
        reply = request_home()
        assert reply.result == ACCEPTED
        assert reply.after[0].latitude == 470000000 and reply.after[0].altitude == 400000
    finally:
        ap.close()


def test_long_statustext_is_chunked_as_px4_does():
    text = "x" * 45 + " the fifty-first character and more, to a third chunk" + "y" * 20
    chunks = tm.statustexts(M.MAV_SEVERITY_WARNING, text)
    assert len(chunks) == 3 and len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert "".join(c.text for c in chunks) == text
    exact = tm.statustexts(M.MAV_SEVERITY_INFO, "z" * 100)
    assert [len(c.text) for c in exact] == [50, 50, 0]  # an empty chunk ends it
    assert tm.statustexts(M.MAV_SEVERITY_INFO, "short")[0].id == 0
    for c in chunks + exact:
        c.pack(M.MAVLink(None, 1, 1))


def test_do_change_speed_sets_the_speed_of_the_mission_being_flown(station):
    """DO_CHANGE_SPEED (178) as a command, as MAVSDK's set_current_speed sends it: the speed
    of the mission in flight, by its item's rules; DENIED where nothing cruises."""
    ap, _ = station
    change = M.MAV_CMD_DO_CHANGE_SPEED

    def send(*params):
        return ap.mission.command(ap.status(), command(change, *params)) or pytest.fail("none")

    assert send(1, 2.0).result == DENIED  # on the ground: no mission flown
    ap.sm.arm(at(0.0))
    ap.sm.takeoff(at(0.1), 3.0)
    ap.sm.update(at(2.0, alt=3.0))
    assert ap.sm.start_mission(at(2.1, alt=3.0)).accepted
    assert ap.sm.state is FlightState.MISSION
    assert send(1, 2.0).result == ACCEPTED and ap.mission.executor.speed == 2.0
    assert send(0, -1.0).result == ACCEPTED and ap.mission.executor.speed == 2.0  # no change
    assert send(1, 10.0).result == ACCEPTED and ap.mission.executor.speed == 3.0  # law limit
    assert send(1, -2.0).result == ACCEPTED and ap.mission.executor.speed == 2.5  # default
    assert send(2, 1.0).result == DENIED  # climb speed: not a horizontal speed
    assert send(1, -5.0).result == DENIED and send(1, 50.0).result == DENIED
    assert ap.mission.executor.speed == 2.5
