"""End to end on 127.0.0.1: a kinematic fake plant (lockstep, this process) <-> ``hil-fc`` (a
subprocess) <-> MAVSDK 4 (native binding) as ground station.

The plant and the control law here are test doubles: the plant is a vertical point mass with
throttle 0.5 = hover, the law a rate-limited altitude loop (``PlaceholderLaw``), loaded by
hil-fc through ``--law tests.test_mavsdk:PlaceholderLaw``. Neither is the project's real one.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hil.autopilot.params import MAV_TYPES, decode_value, encode_value
from hil.link import Link
from hil.wire import (
    gps_to_hil_gps,
    hil_actuator_controls_to_command,
    imu_to_hil_sensor,
    is_lockstep,
    mavlink2,
    truth_to_hil_state,
)
from plant.geodesy import Home, ned_to_geodetic
from plant.readings import GpsReading, ImuReading, TruthSample
from tests.hil_helpers import connect_mavsdk, free_port, wait_for

ROOT = Path(__file__).resolve().parents[1]
G = 9.80665
HOME = Home(47.397742, 8.545594, 488.0)
DT = 0.004


class PlaceholderLaw:
    """Test double of the control law: vertical rate-limited P-P loop, vanes at zero.

    Throttle 0.5 hovers the fake plant below; not a model of the saucer."""

    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def update(self, t_s, estimate, target):
        dz = float(target.pos_ned[2] - estimate.pos_ned[2])  # > 0: go down
        vz_cmd = max(-target.climb_rate_max, min(target.descent_rate_max, 1.5 * dz))
        acc_down = 4.0 * (vz_cmd - float(estimate.vel_ned[2]))
        return 0.5 * (1.0 - acc_down / G), 0.0, 0.0, 0.0


class FakePlant(threading.Thread):
    """Vertical point mass, lockstep over a tcpin: Link, pacing sim time to ``speed`` x wall."""

    def __init__(self, port: int, speed: float = 1.0, nan_at_step: int | None = None) -> None:
        super().__init__(daemon=True)
        self.nan_at_step = nan_at_step
        self.nan_answered = False
        self.link = Link(f"tcpin:127.0.0.1:{port}", name="fake plant", source_system=1,
                         source_component=51)  # fmt: skip
        self.speed = speed
        self.stop = threading.Event()
        self.t = 0.0
        self.z = 0.0  # down, m
        self.vz = 0.0
        self.replies = 0
        self.lockstep_flags = 0
        self.armed_seen = False
        self.max_alt = 0.0

    def readings(self) -> tuple[ImuReading, GpsReading, TruthSample]:
        acc_down = self._acc_down
        h = -self.z
        p = 1013.25 * (1.0 - 2.25577e-5 * h) ** 5.25588
        imu = ImuReading(self.t, np.array([0.0, 0.0, acc_down - G]), np.zeros(3),
                         np.array([0.21, 0.0, 0.42]), p, 0.0, h, 15.0)  # fmt: skip
        lat, lon, alt = ned_to_geodetic(HOME, np.array([0.0, 0.0, self.z]))
        vel = np.array([0.0, 0.0, self.vz])
        gps = GpsReading(self.t, lat, lon, alt, vel, 0.5, 0.8, 3, 12)
        truth = TruthSample(self.t, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                            np.array([0.0, 0.0, self.z]), vel, lat, lon, alt,
                            np.array([0.0, 0.0, acc_down - G]), 0.0)  # fmt: skip
        return imu, gps, truth

    _acc_down = 0.0

    def run(self) -> None:
        throttle, armed = 0.0, False
        wall0 = time.monotonic()
        step = 0
        while not self.stop.is_set():
            imu, gps, truth = self.readings()
            self.link.send(truth_to_hil_state(truth))
            if step % 25 == 0:
                self.link.send(gps_to_hil_gps(gps))
            sensor = imu_to_hil_sensor(imu)
            if step == self.nan_at_step:
                sensor.xacc = math.nan  # the FC must refuse it, yet answer to keep lockstep
            self.link.send(sensor)
            deadline = time.monotonic() + (0.25 if self.replies else 0.02)
            while time.monotonic() < deadline and not self.stop.is_set():
                got = [m for m in self.link.poll(0.01) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
                match = [m for m in got if m.time_usec == sensor.time_usec]
                if match:
                    if not self.replies:  # pace from the first reply on (PX4 boots first)
                        wall0 = time.monotonic() - self.t / self.speed
                    self.nan_answered |= step == self.nan_at_step
                    cmd = hil_actuator_controls_to_command(match[-1])
                    self.lockstep_flags |= int(is_lockstep(match[-1]))
                    throttle, armed = cmd.throttle, cmd.armed
                    self.armed_seen |= armed
                    self.replies += 1
                    break
            # integrate one sensor period
            self._acc_down = G * (1.0 - 2.0 * throttle) if armed else 0.0
            on_ground = self.z >= 0.0
            if on_ground and self._acc_down > 0.0:
                self._acc_down = 0.0
            self.vz += self._acc_down * DT
            self.z += self.vz * DT
            if self.z > 0.0:
                self.z, self.vz = 0.0, 0.0
            self.max_alt = max(self.max_alt, -self.z)
            self.t += DT
            step += 1
            lag = wall0 + self.t / self.speed - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        self.link.close()


@pytest.fixture
def rig():
    """Fake plant + hil-fc subprocess; yields (plant, gcs_port)."""
    sim_port = free_port(socket.SOCK_STREAM)
    gcs_port = free_port(socket.SOCK_DGRAM)
    plant = FakePlant(sim_port)
    plant.start()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.fc_process", "--sim", f"tcp:127.0.0.1:{sim_port}",
         "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--truth",
         "--law", "tests.test_mavsdk:PlaceholderLaw", "--log-interval", "5"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        yield plant, gcs_port, proc
    finally:
        out = stop_fc(proc) if proc.returncode is None else ""
        plant.stop.set()
        plant.join(5)
        print(out[-6000:])


def stop_fc(proc: subprocess.Popen) -> str:
    """SIGTERM hil-fc (it logs its counters on the way out) and return its output."""
    proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


async def fly(gcs_port: int, plant: FakePlant) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.telemetry import FlightMode

    report: dict = {}
    async with connect_mavsdk(gcs_port, found_s=10.0, healthy_s=15.0) as (system, tel):
        report["vehicle_type"] = await system.vehicle_type()
        report["autopilot_type"] = await system.autopilot_type()
        act = ActionAsync(system)
        health = await tel.health()
        report["health"] = health

        await act.set_takeoff_altitude(3.0)
        report["takeoff_alt"] = await act.get_takeoff_altitude()
        with pytest.raises(ActionError):
            await act.set_takeoff_altitude(500.0)  # outside MIS_TAKEOFF_ALT's range
        assert await act.get_takeoff_altitude() == pytest.approx(3.0)

        await act.arm()

        async def armed():
            return await tel.armed()

        await wait_for(armed, 5.0, "armed")
        t0 = time.monotonic()
        await act.takeoff()

        async def high():
            pos = await tel.position()
            return pos.relative_altitude_m > 2.8 and pos

        pos = await wait_for(high, 20.0, "take-off altitude")
        report["takeoff_s"] = time.monotonic() - t0
        report["position"] = pos
        report["in_air"] = await tel.in_air()

        async def hold_mode():
            mode = await tel.flight_mode()
            report["mode"] = mode
            return mode == FlightMode.HOLD

        try:
            await wait_for(hold_mode, 5.0, "hold after take-off")
        except AssertionError:
            raise AssertionError(f"flight mode {report['mode']!r}") from None
        report["euler"] = await tel.attitude_euler()
        report["quat"] = await tel.attitude_quaternion()
        report["home"] = await tel.home()
        report["pv_ned"] = await tel.position_velocity_ned()

        await act.land()
        t0 = time.monotonic()

        async def disarmed():
            return not await tel.armed() and not await tel.in_air()

        await wait_for(disarmed, 30.0, "landed and disarmed")
        report["land_s"] = time.monotonic() - t0
        report["final_alt"] = (await tel.position()).relative_altitude_m
    return report


@pytest.mark.timeout(90)
def test_mavsdk_takeoff_hover_land(rig):
    plant, gcs_port, proc = rig
    report = asyncio.run(asyncio.wait_for(fly(gcs_port, plant), 80.0))
    print({k: str(v) for k, v in report.items()})
    from mavsdk import Autopilot, Vehicle

    assert report["autopilot_type"] == Autopilot.PX4
    assert report["vehicle_type"] == Vehicle.MULTICOPTER
    assert report["takeoff_alt"] == pytest.approx(3.0)
    assert report["in_air"]
    assert report["position"].relative_altitude_m == pytest.approx(plant.max_alt, abs=0.6)
    assert math.isfinite(report["position"].latitude_deg)
    assert report["position"].latitude_deg == pytest.approx(HOME.lat_deg, abs=1e-5)
    assert abs(report["euler"].roll_deg) < 1.0 and abs(report["euler"].pitch_deg) < 1.0
    assert report["quat"].w == pytest.approx(1.0, abs=1e-3)
    assert report["home"].latitude_deg == pytest.approx(HOME.lat_deg, abs=1e-5)
    assert abs(report["final_alt"]) < 0.3
    assert 2.8 < plant.max_alt < 3.6
    assert plant.armed_seen and plant.lockstep_flags == 1
    assert plant.replies > 1000
    assert proc.poll() is None, "hil-fc died"


class Gcs:
    """A minimal pymavlink ground station on a udpin: Link (what hil-fc's --gcs sends to)."""

    def __init__(self, port: int) -> None:
        self.link = Link(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                         name="test gcs")  # fmt: skip
        self.last: dict[str, object] = {}
        self.texts: list[str] = []
        self.heartbeats = True
        self._next_hb = 0.0

    def pump(self, duration: float = 0.05) -> None:
        end = time.monotonic() + duration
        while True:
            for m in self.link.poll(0.01):
                self.last[m.get_type()] = m
                if m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)
            now = time.monotonic()
            if self.heartbeats and now >= self._next_hb and self.link.peer is not None:
                self._next_hb = now + 0.5
                self.link.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
            if now >= end:
                return

    def until(self, pred, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump()
            value = pred(self)
            if value:
                return value
        raise AssertionError(f"timed out waiting for {what}; texts {self.texts}")

    def landed_state(self) -> int | None:
        m = self.last.get("EXTENDED_SYS_STATE")
        return None if m is None else m.landed_state

    def armed(self) -> bool:
        m = self.last.get("HEARTBEAT")
        return m is not None and bool(m.base_mode & 128)

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [math.nan] * (7 - len(params))
        self.last.pop("COMMAND_ACK", None)
        self.link.send(mavlink2.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        ack = self.until(lambda g: g.last.get("COMMAND_ACK"), 3.0, f"ACK of {cmd}")
        assert ack.command == cmd
        return ack.result

    def set_param(self, name: str, value: float, kind: str = "REAL32") -> float:
        """PARAM_SET in the parameter's type (``kind``: REAL32 or INT32, PX4's encoding)."""
        self.last.pop("PARAM_VALUE", None)
        self.link.send(mavlink2.MAVLink_param_set_message(
            1, 1, name.encode(), encode_value(kind, value), MAV_TYPES[kind]))  # fmt: skip
        pv = self.until(lambda g: g.last.get("PARAM_VALUE"), 3.0, f"PARAM_VALUE {name}")
        return decode_value(pv.param_type, pv.param_value)


@pytest.mark.timeout(60)
def test_ground_link_loss_holds_then_lands_and_disarms(rig):
    plant, gcs_port, proc = rig
    gcs = Gcs(gcs_port)
    try:
        gcs.until(lambda g: g.link.peer is not None and g.last.get("HEARTBEAT"), 10.0, "FC")
        assert gcs.set_param("COM_DL_LOSS_T", 5, "INT32") == 5  # PX4's minimum (INT32)
        assert gcs.set_param("COM_DLL_HOLD_T", 1.0) == 1.0
        assert gcs.set_param("MIS_TAKEOFF_ALT", 2.0) == 2.0

        def prearm_ok(g):
            ss = g.last.get("SYS_STATUS")
            return ss is not None and ss.onboard_control_sensors_health & 0x10000000

        # hil-fc heartbeats while its kernels load (hil/startup.py): ready comes later
        gcs.until(prearm_ok, 30.0, "pre-arm checks")
        assert gcs.command(400, 1) == 0
        assert gcs.command(22) == 0  # all NaN: MIS_TAKEOFF_ALT
        gcs.until(lambda g: g.landed_state() == 2, 15.0, "in air (hover)")
        assert 1.8 < plant.max_alt < 2.4
        gcs.heartbeats = False  # the ground station goes silent
        t0 = time.monotonic()
        gcs.until(lambda g: any("link lost" in t for t in g.texts), 8.0, "link-loss failsafe")
        gcs.until(lambda g: g.landed_state() == 4, 5.0, "landing after the hold")
        assert time.monotonic() - t0 > 5.5  # 5 s of silence, then 1 s of hold
        gcs.until(lambda g: g.landed_state() == 1 and not g.armed(), 20.0, "landed, disarmed")
        assert -plant.z < 0.05
    finally:
        gcs.link.close()
    assert proc.poll() is None


@pytest.mark.timeout(60)
def test_fc_reconnects_to_a_restarted_plant_and_answers_refused_samples(rig):
    plant, gcs_port, proc = rig
    end = time.monotonic() + 30  # hil-fc connects once its kernels are in (hil/startup.py)
    while plant.replies < 50 and time.monotonic() < end:
        time.sleep(0.05)
    assert plant.replies >= 50, "no lockstep replies"
    port = plant.link._conn.listen.getsockname()[1]
    plant.stop.set()
    plant.join(5)
    time.sleep(0.3)
    second = FakePlant(port, nan_at_step=100)
    second.start()
    try:
        end = time.monotonic() + 10
        while second.replies < 150 and time.monotonic() < end:
            time.sleep(0.05)
        assert second.replies >= 150, "hil-fc did not come back to the restarted plant"
        assert second.nan_answered  # refused HIL_SENSOR still answered (previous command)
        assert second.lockstep_flags == 1
        assert proc.poll() is None
        out = stop_fc(proc)
    finally:
        second.stop.set()
        second.join(5)
    assert proc.returncode == 0
    assert "new simulation" in out  # sim time went back to 0: reset as after a reboot
    assert "drop_invalid=1" in out and "disconnects=" in out
    assert "EOF on TCP socket" not in out
