"""Missions: item checks, the MAVLink mission protocol over UDP with pymavlink, the executor on a
kinematic vehicle, and end to end on 127.0.0.1 (real hil-plant + hil-fc in lockstep) through
MAVSDK's mission plugin and through ``hil-gcs mission FILE.plan``."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import re
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from controller.modes import FlightState, FlightStateMachine, Status
from hil.autopilot import heartbeat as hb
from hil.autopilot import mission as mi
from hil.autopilot.autopilot import Autopilot, Estimate
from hil.autopilot.mission import MissionExecutor, WireItem, check_item
from hil.autopilot.params import default_registry
from hil.wire import FIELDS_ALL, mavlink2
from plant.geodesy import Home, geodetic_to_ned, ned_to_geodetic

M = mavlink2
DATA = Path(__file__).parent / "data"
HOME = Home(47.397742, 8.545594, 488.0)
NAN = math.nan


def wp(seq, n, e, alt, hold=0.0, radius=1.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
       cmd=M.MAV_CMD_NAV_WAYPOINT, origin=HOME) -> WireItem:  # fmt: skip
    lat, lon, _ = ned_to_geodetic(origin, np.array([n, e, 0.0]))
    return WireItem(seq, frame, cmd, 0, 1, hold, radius, 0.0, NAN,
                    int(round(lat * 1e7)), int(round(lon * 1e7)), alt)  # fmt: skip


def speed(seq, v) -> WireItem:
    return WireItem(seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1.0, v, -1.0, 0,
                    0, 0, 0.0)  # fmt: skip


def simple(seq, cmd, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=0.0) -> WireItem:
    return WireItem(seq, frame, cmd, 0, 1, 0.0, 0.0, 0.0, NAN, 0, 0, z)


# ----------------------------------------------------------------------------- item checks


def test_check_item_results():
    assert check_item(wp(0, 10, 0, 5)) is None
    assert check_item(speed(1, 11.0)) is None
    assert check_item(speed(1, -1.0)) is None  # keep the speed
    too_fast = check_item(speed(3, 12.0))
    assert too_fast.result == M.MAV_MISSION_INVALID_PARAM2
    assert "item 3" in too_fast.reason and "40 km/h" in too_fast.reason
    servo = check_item(simple(2, M.MAV_CMD_DO_SET_SERVO))
    assert servo.result == M.MAV_MISSION_UNSUPPORTED and "DO_SET_SERVO" in servo.reason
    local = check_item(wp(0, 1, 1, 5, frame=M.MAV_FRAME_LOCAL_NED))
    assert local.result == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert check_item(wp(0, 1, 1, 500)).result == M.MAV_MISSION_INVALID_PARAM7
    assert check_item(wp(0, 1, 1, 5, hold=-1)).result == M.MAV_MISSION_INVALID_PARAM1
    assert check_item(wp(0, 1, 1, 5, radius=-2)).result == M.MAV_MISSION_INVALID_PARAM2
    far = check_item(wp(0, 3000, 0, 5), origin=HOME)
    assert far.result == M.MAV_MISSION_INVALID_PARAM5_X and "3000 m" in far.reason
    amsl = wp(0, 5, 5, HOME.alt_m + 5, frame=M.MAV_FRAME_GLOBAL_INT)
    assert check_item(amsl, HOME, HOME.alt_m) is None
    assert check_item(amsl, HOME, HOME.alt_m + 10).result == M.MAV_MISSION_INVALID_PARAM7
    assert check_item(simple(0, M.MAV_CMD_NAV_LAND)) is None  # land here
    assert check_item(simple(0, M.MAV_CMD_NAV_TAKEOFF, z=4.0)) is None
    assert check_item(simple(0, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=2)) is None


def test_long_statustext_is_chunked():
    msgs = mi.statustexts(4, "x" * 120)
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and len({m.id for m in msgs}) == 1
    assert hb.heartbeat(FlightState.DISARMED, mission=True).custom_mode == 4 << 16 | 4 << 24


# ----------------------------------------------------------------------------- executor


class Kinematic:
    """A vehicle that flies to the hold point: first order (1/s) capped at the target's speed
    horizontally and at its rate limits vertically; stops on the ground."""

    def __init__(self) -> None:
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)

    def step(self, target, dt: float) -> None:
        if target is None:
            self.vel[:] = 0.0
            return
        err = target.pos_ned - self.pos
        v = 0.8 * err
        h = math.hypot(v[0], v[1])
        if h > target.max_speed:
            v[:2] *= target.max_speed / h
        v[2] = min(target.descent_rate_max, max(-target.climb_rate_max, v[2]))
        self.vel = v
        self.pos = self.pos + v * dt
        if self.pos[2] > 0.0:
            self.pos[2], self.vel[2] = 0.0, 0.0


def fly_kinematic(items, until, t_end=300.0, pause_at=None, dt=0.02):
    sm = FlightStateMachine(default_registry())
    reached: list[tuple[int, float, np.ndarray]] = []
    ex = MissionExecutor(sm, lambda: HOME, lambda s: reached.append((s, t, veh.pos.copy())))
    veh = Kinematic()
    ex.load(items)
    t = 0.0

    def status() -> Status:
        return Status(t, veh.pos.copy(), veh.vel.copy())

    assert sm.arm(status()).accepted
    assert sm.start_mission(status()).accepted
    ex.prepare_start()
    paused = None
    while t < t_end and not until(sm, ex):
        st = status()
        sm.update(st)
        ex.update(st)
        veh.step(sm.target(), dt)
        t += dt
        if pause_at is not None and paused is None and len(reached) >= pause_at:
            paused = t
            assert sm.hold(status()).accepted and sm.state is FlightState.HOVER
        if paused is not None and t > paused + 3.0 and not sm.mission and not ex.finished:
            assert sm.start_mission(status()).accepted
            ex.prepare_start()
    return sm, ex, reached, t


SQUARE = [(10, 0), (10, 10), (0, 10), (0, 0)]


def square_items(alt=4.0, v=3.0):
    items = []
    for k, (n, e) in enumerate(SQUARE):
        items.append(wp(2 * k, n, e, alt, hold=1.0, radius=1.0))
        items.append(speed(2 * k + 1, v))
    return items


def test_executor_takes_off_flies_the_square_and_lands():
    items = square_items()
    sm, ex, reached, t = fly_kinematic(items, lambda sm, ex: sm.state is FlightState.DISARMED)
    assert [r[0] for r in reached] == list(range(len(items)))
    for k, (n, e) in enumerate(SQUARE):
        _, _, pos = reached[2 * k]
        assert math.hypot(pos[0] - n, pos[1] - e) <= 1.0, (k, pos)
        assert abs(-pos[2] - 4.0) <= mi.VERTICAL_ACCEPTANCE_M
    assert ex.finished and ex.mission_state() == M.MISSION_STATE_COMPLETE
    # the legs are flown at the commanded speed: 10 m at <= 3 m/s plus the 1 s holds
    times = [r[1] for r in reached[::2]]
    assert all(dt_leg > 10.0 / 3.0 for dt_leg in np.diff(times))
    kinds = [h.new for h in sm.history]
    assert kinds[:3] == [FlightState.ARMED, FlightState.TAKING_OFF, FlightState.MISSION]
    assert kinds[-2:] == [FlightState.LANDED, FlightState.DISARMED]


def test_executor_pause_and_resume_and_explicit_items():
    items = [
        simple(0, M.MAV_CMD_NAV_TAKEOFF, z=3.0),
        wp(1, 8, 0, 3.0, radius=0.5),
        wp(2, 8, 8, 3.0, cmd=M.MAV_CMD_NAV_LOITER_TIME, hold=2.0),
        speed(3, 1.5),
        simple(4, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]
    sm, ex, reached, t = fly_kinematic(items, lambda sm, ex: ex.finished, pause_at=2)
    assert [r[0] for r in reached] == [0, 1, 2, 3, 4]
    assert sm.state in (FlightState.LANDED, FlightState.DISARMED)
    assert math.hypot(*reached[-1][2][:2]) < 1.6  # landed at home
    assert any(h.reason == "hold command" for h in sm.history)
    assert sum(h.reason == "mission start" for h in sm.history) == 1  # resumed once


def test_mission_mode_before_arming_takes_off_once_armed():
    """QGroundControl's order: mission mode first (disarmed), then arm: the vehicle takes off."""
    sm = FlightStateMachine(default_registry())
    ex = MissionExecutor(sm, lambda: HOME, lambda seq: None)
    ex.load(square_items())
    st = Status(0.0, np.zeros(3), np.zeros(3))
    assert sm.start_mission(st).accepted and sm.mission
    ex.prepare_start()
    assert hb.mode_of_state(sm.state, sm.mission) is hb.Px4Mode.AUTO_MISSION
    ex.update(st)
    assert sm.state is FlightState.DISARMED  # waits for the arming
    assert sm.arm(st).accepted and sm.mission
    ex.update(Status(0.1, np.zeros(3), np.zeros(3)))
    assert sm.state is FlightState.TAKING_OFF and sm.target().pos_ned[2] == pytest.approx(-4.0)
    assert hb.mode_of_state(sm.state, sm.mission) is hb.Px4Mode.AUTO_MISSION
    sm.hold(st)  # Hold leaves mission mode, and the climb stops where it is
    assert not sm.mission and sm.state is FlightState.HOVER


# ----------------------------------------------------------------------------- protocol over UDP


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def served_autopilot(port: int):
    """An in-process Autopilot on the ground at HOME, served by a thread, sending to ``port``."""
    ap = Autopilot([f"udpout:127.0.0.1:{port}"])
    ap.set_origin(HOME)
    est = Estimate(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3))
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            now = time.monotonic()
            ap.health.imu(now, FIELDS_ALL)
            ap.health.gps(now, 3)
            ap.update_vehicle(0.0, est, True)
            ap.step(now)
            time.sleep(0.002)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        yield ap
    finally:
        stop.set()
        th.join(2)
        ap.close()


@pytest.fixture
def fc():
    """An in-process Autopilot and a pymavlink ground station (255/190)."""
    from pymavlink import mavutil

    port = udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                     source_component=190)  # fmt: skip
    with served_autopilot(port) as ap:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        yield ap, gcs
    gcs.close()


def recv(gcs, kinds, timeout=3.0, pred=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = gcs.recv_match(type=kinds, blocking=True, timeout=0.1)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {kinds}")


def key(item: WireItem) -> tuple:
    return (item.seq, item.frame, item.command, item.autocontinue, item.param1, item.param2,
            item.param3, item.x, item.y, item.z)  # fmt: skip


def upload(gcs, items, answer=lambda seq: True):
    """The ground station's side of an upload; returns (MISSION_ACK, requests seen)."""
    gcs.mav.mission_count_send(1, 1, len(items), 0)
    requests = []
    while True:
        m = recv(gcs, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=8.0)
        if m.get_type() == "MISSION_ACK":
            return m, requests
        assert m.get_type() == "MISSION_REQUEST_INT"  # never the legacy MISSION_REQUEST
        requests.append(m.seq)
        if answer(m.seq):
            gcs.mav.send(items[m.seq].item_int((1, 1), m.seq == 0))


def test_upload_download_round_trip_with_pymavlink(fc):
    ap, gcs = fc
    items = square_items()
    ack, requests = upload(gcs, items)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert requests == list(range(len(items)))
    assert [key(i) for i in ap.mission.items] == [key(i) for i in items]
    cur = recv(gcs, "MISSION_CURRENT", pred=lambda m: m.total == len(items))
    assert cur.seq == 0 and cur.mission_state == M.MISSION_STATE_NOT_STARTED
    # download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT -> MISSION_ITEM_INT
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert recv(gcs, "MISSION_COUNT").count == len(items)
    back = []
    for seq in range(len(items)):
        gcs.mav.mission_request_int_send(1, 1, seq, 0)
        back.append(recv(gcs, "MISSION_ITEM_INT", pred=lambda m, s=seq: m.seq == s))
    gcs.mav.mission_ack_send(1, 1, 0, 0)
    got = [WireItem.from_msg(m) for m in back]
    assert [g.command for g in got] == [i.command for i in items]
    assert [(g.x, g.y, g.z, g.frame) for g in got] == [(i.x, i.y, i.z, i.frame) for i in items]
    assert back[0].current == 1 and back[1].current == 0
    # legacy MISSION_REQUEST answered with a float MISSION_ITEM (degrees)
    gcs.mav.mission_request_send(1, 1, 2, 0)
    legacy = recv(gcs, "MISSION_ITEM")
    assert legacy.x == pytest.approx(items[2].x * 1e-7, abs=1e-6)
    # set current, then clear
    gcs.mav.mission_set_current_send(1, 1, 4)
    assert recv(gcs, "MISSION_CURRENT", pred=lambda m: m.seq == 4).total == len(items)
    gcs.mav.mission_clear_all_send(1, 1, 0)
    assert recv(gcs, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert recv(gcs, "MISSION_COUNT").count == 0
    # fence and rally: none here (QGroundControl asks for them)
    gcs.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_FENCE)
    assert recv(gcs, "MISSION_COUNT").mission_type == M.MAV_MISSION_TYPE_FENCE


def test_refusals_keep_the_old_mission(fc):
    ap, gcs = fc
    good = square_items()
    assert upload(gcs, good)[0].type == M.MAV_MISSION_ACCEPTED
    fast = [wp(0, 5, 0, 4), speed(1, 15.0), wp(2, 5, 5, 4)]
    ack, requests = upload(gcs, fast)
    assert ack.type == M.MAV_MISSION_INVALID_PARAM2 and requests == [0, 1]
    text = recv(gcs, "STATUSTEXT")
    assert "item 1" in text.text and "Mission rejected" in text.text
    servo = [wp(0, 5, 0, 4), simple(1, M.MAV_CMD_DO_SET_SERVO)]
    assert upload(gcs, servo)[0].type == M.MAV_MISSION_UNSUPPORTED
    terrain = [wp(0, 5, 0, 4, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)]
    assert upload(gcs, terrain)[0].type == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert [key(i) for i in ap.mission.items] == [
        key(i) for i in good
    ]  # a refused upload leaves the mission as it was
    gcs.mav.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_FENCE)
    assert recv(gcs, "MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED
    gcs.mav.mission_count_send(1, 1, mi.MAX_ITEMS + 1, 0)
    assert recv(gcs, "MISSION_ACK").type == M.MAV_MISSION_NO_SPACE


def test_upload_retries_then_times_out(fc, monkeypatch):
    ap, gcs = fc
    monkeypatch.setattr(mi, "TIMEOUT_S", 1.2)
    items = [wp(0, 5, 0, 4), wp(1, 5, 5, 4)]
    dropped = []

    def drop_first_answer(seq):
        if seq == 1 and not dropped:
            dropped.append(time.monotonic())
            return False
        return True

    ack, requests = upload(gcs, items, drop_first_answer)
    assert ack.type == M.MAV_MISSION_ACCEPTED and requests == [0, 1, 1]  # item 1 re-requested
    ack, requests = upload(gcs, items, lambda seq: seq == 0)  # the ground station goes silent
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED and len(requests) >= 2


def test_mission_commands_over_udp(fc):
    ap, gcs = fc

    def command(cmd, *p):
        p = (list(p) + [0.0] * 7)[:7]
        gcs.mav.command_long_send(1, 1, cmd, 0, *p)
        return recv(gcs, "COMMAND_ACK", pred=lambda m: m.command == cmd).result

    assert command(M.MAV_CMD_DO_SET_MODE, 129, 4, 4) == M.MAV_RESULT_DENIED  # no mission yet
    assert upload(gcs, square_items())[0].type == M.MAV_MISSION_ACCEPTED
    assert command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2) == M.MAV_RESULT_ACCEPTED
    assert ap.mission.executor.current == 2
    assert command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 99) == M.MAV_RESULT_DENIED
    assert command(M.MAV_CMD_DO_SET_MODE, 129, 4, 4) == M.MAV_RESULT_ACCEPTED  # QGC: mode first
    hbm = recv(gcs, "HEARTBEAT", pred=lambda m: m.custom_mode == int(hb.Px4Mode.AUTO_MISSION))
    assert not hbm.base_mode & 128  # still disarmed: the take-off follows the arming
    assert command(M.MAV_CMD_DO_SET_MODE, 129, 4, 3) == M.MAV_RESULT_ACCEPTED  # hold
    recv(gcs, "HEARTBEAT", pred=lambda m: m.custom_mode == int(hb.Px4Mode.AUTO_LOITER))
    assert command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    assert ap.sm.mission


# ----------------------------------------------------------------------------- end to end


class Observer(threading.Thread):
    """A second ground link (pymavlink, listen only): MISSION_ITEM_REACHED with the position the
    vehicle reported last (GLOBAL_POSITION_INT), and the whole track."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        super().__init__(daemon=True)
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254,
                                            source_component=190)  # fmt: skip
        self.stop = threading.Event()
        self.track: list[tuple[float, float, float]] = []  # lat, lon deg, alt above home m
        self.reached: list[tuple[int, tuple[float, float, float] | None]] = []
        self.modes: set[int] = set()

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.m.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT":
                self.track.append((msg.lat * 1e-7, msg.lon * 1e-7, msg.relative_alt * 1e-3))
            elif kind == "MISSION_ITEM_REACHED":
                self.reached.append((msg.seq, self.track[-1] if self.track else None))
            elif kind == "HEARTBEAT" and msg.get_srcSystem() == 1:
                self.modes.add(msg.custom_mode)
        self.m.close()

    def distance(self, fix, lat: float, lon: float) -> float:
        n, e, _ = geodetic_to_ned(Home(lat, lon, 0.0), fix[0], fix[1], 0.0)
        return math.hypot(float(n), float(e))

    def closest(self, lat: float, lon: float, alt: float) -> float:
        return min(math.hypot(self.distance(f, lat, lon), f[2] - alt) for f in self.track)


@pytest.fixture
def hil_rig(tmp_path, paper_gains):
    """Real hil-plant (calm scenario, lockstep over TCP) + hil-fc with two ground links: one for
    the client under test, one for the observer. Yields (client port, observer, logs)."""
    from tests.hil_helpers import free_port, process

    _, gains_path = paper_gains
    port = free_port()
    client_port, obs_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    env = {"SAUCER_GAINS": str(gains_path)}
    observer = Observer(obs_port)
    observer.start()
    logs = (tmp_path / "plant.log", tmp_path / "fc.log")
    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--scenario",
                  str(DATA / "calm.toml"), "--duration", "400"], env, logs[0]), \
         process(["hil-fc", "--sim", f"tcp:127.0.0.1:{port}", "--truth",
                  "--gcs", f"udpout:127.0.0.1:{client_port}",
                  "--gcs", f"udpout:127.0.0.1:{obs_port}"], env, logs[1]) as fc:  # fmt: skip
        try:
            yield client_port, observer, logs
        finally:
            observer.stop.set()
            observer.join(3)
            assert fc.poll() is None, logs[1].read_text()[-3000:]


def _tail(logs) -> str:
    return "\n".join(p.read_text()[-2500:] for p in logs)


async def _fly_with_mavsdk(port: int, legs_m: list[tuple[float, float]], alt: float) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    from tests.test_mavsdk import wait_for

    out: dict = {"progress": []}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None, "no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)

        async def healthy():
            return await tel.health_all_ok()

        await wait_for(healthy, 30.0, "health_all_ok")
        home = await tel.home()
        origin = Home(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
        items = []
        for n, e in legs_m:
            lat, lon, _ = ned_to_geodetic(origin, np.array([n, e, 0.0]))
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon,
                                     relative_altitude_m=alt, speed_m_s=3.0,
                                     is_fly_through=False, loiter_time_s=0.5,
                                     acceptance_radius_m=1.0))  # fmt: skip
        out["waypoints"] = [(i.latitude_deg, i.longitude_deg) for i in items]
        await mis.upload_mission(MissionPlan(items))
        await act.arm()
        t0 = time.monotonic()
        await mis.start_mission()

        async def mode_is(mode):
            return await tel.flight_mode() == mode

        await wait_for(lambda: mode_is(FlightMode.MISSION), 5.0, "flight mode MISSION")

        async def past_first_waypoint():
            return (await mis.mission_progress()).current >= 2

        await wait_for(past_first_waypoint, 60.0, "the first waypoint")
        await mis.pause_mission()  # Hold: the vehicle stops where it is
        await wait_for(lambda: mode_is(FlightMode.HOLD), 5.0, "flight mode HOLD")
        paused = (await mis.mission_progress()).current
        await asyncio.sleep(2.0)
        out["paused"] = (paused, (await mis.mission_progress()).current)
        await mis.start_mission()  # resume

        async def finished():
            progress = await mis.mission_progress()
            if not out["progress"] or out["progress"][-1] != (progress.current, progress.total):
                out["progress"].append((progress.current, progress.total))
            return await mis.is_mission_finished()

        await wait_for(finished, 150.0, "mission finished", period=0.2)
        out["mission_s"] = time.monotonic() - t0

        async def disarmed():
            return not await tel.armed() and not await tel.in_air()

        await wait_for(disarmed, 60.0, "landed and disarmed")
        out["final_alt"] = (await tel.position()).relative_altitude_m
    return out


ALT = 4.0


@pytest.mark.timeout(170)
def test_mavsdk_mission_plugin_flies_four_waypoints_in_lockstep(hil_rig):
    port, obs, logs = hil_rig
    legs = [(8.0, 0.0), (8.0, 8.0), (0.0, 8.0), (0.0, 0.0)]
    try:
        out = asyncio.run(asyncio.wait_for(_fly_with_mavsdk(port, legs, ALT), 160.0))
    except BaseException:
        print(_tail(logs))
        raise
    time.sleep(0.3)
    print({k: out[k] for k in ("mission_s", "final_alt", "paused")},
          "progress", out["progress"][-3:])  # fmt: skip
    # MAVSDK sends each MissionItem as NAV_WAYPOINT, DO_CHANGE_SPEED and NAV_DELAY (its loiter
    # time): 12 items, all reached in order
    assert [s for s, _ in obs.reached] == list(range(12)), obs.reached
    for k, (lat, lon) in enumerate(out["waypoints"]):
        seq, fix = obs.reached[3 * k]
        d = obs.distance(fix, lat, lon)
        print(
            f"waypoint {k + 1}: {d:.2f} m from it at MISSION_ITEM_REACHED, "
            f"closest {obs.closest(lat, lon, ALT):.2f} m, alt {fix[2]:.2f} m"
        )
        assert d <= 1.0 + 0.3, (k, d)  # 1 m acceptance, + 10 Hz telemetry sampling
        assert obs.closest(lat, lon, ALT) <= 1.0
        assert abs(fix[2] - ALT) < 0.8
    assert out["paused"][0] == out["paused"][1] < 12  # no progress while paused
    assert int(hb.Px4Mode.AUTO_MISSION) in obs.modes
    assert abs(out["final_alt"]) < 0.3
    assert out["progress"][-1][0] == out["progress"][-1][1] == 4


@pytest.mark.timeout(170)
def test_hil_gcs_mission_flies_the_square_plan(hil_rig):
    import subprocess

    from tests.hil_helpers import BIN

    port, obs, logs = hil_rig
    r = subprocess.run([str(BIN / "hil-gcs"), "mission", str(DATA / "square.plan"), "--connect",
                        f"udpin://127.0.0.1:{port}", "--mission-timeout", "150"],
                       capture_output=True, text=True, timeout=165)  # fmt: skip
    print(r.stdout[-3000:], r.stderr[-2000:])
    if r.returncode != 0:
        print(_tail(logs))
    assert r.returncode == 0
    assert "landed and disarmed" in r.stdout
    plan = json.loads((DATA / "square.plan").read_text())["mission"]["items"]
    assert [s for s, _ in obs.reached] == list(range(len(plan)))
    for item in plan:
        if item["command"] == M.MAV_CMD_NAV_WAYPOINT:
            lat, lon, alt = item["params"][4:7]
            assert obs.closest(lat, lon, alt) <= item["params"][1]
            assert f"reached: waypoint {lat:.7f}" in r.stdout
    rtl = obs.reached[-1][1]
    assert obs.distance(rtl, *plan[0]["params"][4:6]) < 1.5 and rtl[2] < 0.5  # landed at home


@pytest.mark.timeout(60)
def test_hil_gcs_reports_the_flight_controllers_refusal():
    """A plan that passes the ground station's checks but not the FC's: the upload is refused
    with MISSION_ACK INVALID_PARAM2 and the FC's reason is printed."""
    from ground_station import mission as gm
    from ground_station.takeoff import EXIT_DENIED, Progress

    port = udp_port()
    first = dataclasses.replace(wp(0, 5, 0, 4), current=1)  # MAVSDK wants one current item
    plan = gm.Plan([first, speed(1, 3.0), wp(2, 5, 5, 4)], HOME, DATA / "x.plan")
    monkey = pytest.MonkeyPatch()
    monkey.setattr(mi, "MAX_SPEED_M_S", 2.0)  # the FC is stricter than the ground station
    lines: list[str] = []
    try:
        with served_autopilot(port) as ap:
            url = f"udpin://127.0.0.1:{port}"
            run = gm.fly_plan_async(plan, url=url, timeout=20.0, say=Progress(lines.append))
            code = asyncio.run(run)
            assert not ap.mission.items
    finally:
        monkey.undo()
    print("\n".join(lines))
    assert code == EXIT_DENIED
    assert any("upload refused" in s and "item 1 (DO_CHANGE_SPEED)" in s for s in lines), lines


def test_hil_gcs_mission_refuses_bad_plans(tmp_path):
    import subprocess

    from ground_station.mission import PlanError, load_plan
    from tests.hil_helpers import BIN

    plan = json.loads((DATA / "square.plan").read_text())
    plan["mission"]["items"][1]["params"][1] = 15.0  # 54 km/h
    bad = tmp_path / "fast.plan"
    bad.write_text(json.dumps(plan))
    r = subprocess.run([str(BIN / "hil-gcs"), "mission", str(bad), "--check"],
                       capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 7
    assert "item 2 (DO_CHANGE_SPEED)" in r.stderr and "40 km/h" in r.stderr, r.stderr
    cases = [
        ({"type": "ComplexItem", "complexItemType": "survey"}, "item 2: survey items are not"),
        ({"command": 183, "frame": 2, "params": [1, 1500, 0, 0, 0, 0, 0]},
         "item 2: command DO_SET_SERVO (183) not supported (MAV_MISSION_UNSUPPORTED)"),
        ({"command": 16, "frame": 3, "params": [0, 1, 0, None, 47.39, 8.54]},
         "item 2 (NAV_WAYPOINT): params"),
        ({"command": 16, "frame": 1, "params": [0, 1, 0, 0, 1, 1, 5]},
         "frame 1 not supported (global frames 0, 3, 5, 6 only) (MAV_MISSION_UNSUPPORTED_FRAME)"),
    ]  # fmt: skip
    for item, words in cases:
        plan["mission"]["items"][1] = item
        bad.write_text(json.dumps(plan))
        with pytest.raises(PlanError, match=re.escape(words)):
            load_plan(bad)
    with pytest.raises(PlanError, match="no such file"):
        load_plan(tmp_path / "none.plan")
    bad.write_text("{")
    with pytest.raises(PlanError, match="not a JSON file"):
        load_plan(bad)


def test_speeds_above_what_the_law_follows_are_flown_at_its_limit():
    sm = FlightStateMachine(default_registry())
    texts: list[str] = []
    ex = MissionExecutor(sm, lambda: HOME, lambda seq: None, on_text=texts.append)
    ex.load([speed(0, 6.0), wp(1, 20, 0, 4)])
    st = Status(0.0, np.array([0.0, 0.0, -4.0]), np.zeros(3))
    sm.arm(Status(0.0, np.zeros(3), np.zeros(3)))
    sm.takeoff(st, 4.0)
    sm.update(st)
    assert sm.state is FlightState.HOVER
    assert sm.start_mission(st).accepted and sm.state is FlightState.MISSION
    ex.prepare_start()
    ex.update(st)
    assert ex.speed == mi.FLOWN_SPEED_MAX_M_S == 3.0 and "6 m/s flown at 3 m/s" in texts[0]
    assert sm.target().max_speed == 3.0
    for k in range(1, 11):  # 1 s: the hold point runs at 3 m/s
        ex.update(Status(0.1 * k, st.pos_ned, np.zeros(3)))
    assert sm.target().pos_ned[0] == pytest.approx(3.0)
