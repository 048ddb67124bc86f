"""Fault injection on 127.0.0.1: the link shim, and every failsafe of docs/safety.md measured.

Each failsafe test prints its measured detection time (``pytest -s`` shows them); the figures
are quoted in docs/safety.md. Real-time tests are short flights of the "takeoff" scenario
before its gust (20 s).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from harness.shim import Impairment, Shim
from hil.autopilot.params import MAV_TYPES, decode_value, encode_value
from hil.fc_process import SIM_LOSS_S
from tests.hil_helpers import BIN, GroundClient, free_port, process

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink
AUTO_LOITER = (4 << 16) | (3 << 24)
AUTO_LAND = (4 << 16) | (6 << 24)
UDP = socket.SOCK_DGRAM


# --- the shim itself -------------------------------------------------------------------------


def _udp_echo_pair():
    rx = socket.socket(socket.AF_INET, UDP)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    tx = socket.socket(socket.AF_INET, UDP)
    tx.bind(("127.0.0.1", 0))
    tx.settimeout(0.5)
    return rx, tx


def test_shim_udp_drops_duplicates_reproducibly():
    def run(seed):
        rx, tx = _udp_echo_pair()
        with Shim("udp", rx.getsockname(), up=Impairment(drop=0.2, duplicate=0.1),
                  seed=seed) as shim:  # fmt: skip
            got = []

            def drain(timeout):
                rx.settimeout(timeout)
                try:
                    while True:
                        got.append(int.from_bytes(rx.recv(16), "big"))
                except (TimeoutError, BlockingIOError):
                    pass

            for i in range(500):
                tx.sendto(i.to_bytes(4, "big"), ("127.0.0.1", shim.port))
                time.sleep(0.0005)
                drain(0.0)
            drain(0.5)
            c = shim.counters()
        rx.close()
        tx.close()
        return got, c

    got1, c1 = run(7)
    got2, c2 = run(7)
    assert c1 == c2 and got1 == got2, "same seed, same fate"
    up = c1["up"]
    assert up["packets_in"] == 500
    assert 0.14 < up["dropped"] / 500 < 0.26, up
    assert up["duplicated"] > 20
    assert len(got1) == up["packets_out"] == 500 - up["dropped"] + up["duplicated"]


def test_shim_udp_jitter_delays_and_reorders_and_answers_back():
    rx, tx = _udp_echo_pair()
    with Shim("udp", rx.getsockname(), up=Impairment(delay_s=0.01, jitter_s=0.02),
              seed=3) as shim:  # fmt: skip
        sent, arrived = {}, {}

        def receive():
            for _ in range(100):
                i = int.from_bytes(rx.recv(16), "big")
                arrived[i] = time.monotonic()

        reader = threading.Thread(target=receive)
        reader.start()
        for i in range(100):
            sent[i] = time.monotonic()
            tx.sendto(i.to_bytes(4, "big"), ("127.0.0.1", shim.port))
            time.sleep(0.001)
        reader.join(5)
        order = sorted(arrived, key=arrived.get)
        delays = [arrived[i] - sent[i] for i in arrived]
        rx.sendto(b"pong", ("127.0.0.1", shim.upstream.getsockname()[1]))
        assert tx.recv(16) == b"pong"
    rx.close()
    tx.close()
    assert sorted(order) == list(range(100)) and order != list(range(100)), "reordered"
    assert 0.009 < min(delays) and max(delays) < 0.06, (min(delays), max(delays))


def test_shim_tcp_drops_whole_mavlink_frames():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [MAV.MAVLink_attitude_message(i, 0, 0, 0, 0, 0, 0).pack(mav) for i in range(300)]
    with Shim("tcp", srv.getsockname(), up=Impairment(drop=0.1), seed=5) as shim:
        c = socket.create_connection(("127.0.0.1", shim.port))
        s, _ = srv.accept()
        c.sendall(b"".join(frames))
        s.settimeout(0.5)
        data = b""
        try:
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    break
                data += chunk
        except TimeoutError:
            pass
        counters = shim.counters()["up"]
        c.close()
        s.close()
    srv.close()
    parser = MAV.MAVLink(None)
    msgs = parser.parse_buffer(data) or []
    assert all(m.get_type() == "ATTITUDE" for m in msgs), "whole frames only: nothing corrupt"
    assert len(msgs) == 300 - counters["dropped"] and 10 < counters["dropped"] < 55


def test_shim_command_line_forwards_and_reports(tmp_path):
    rx, tx = _udp_echo_pair()
    port = free_port(UDP)
    p = subprocess.Popen([sys.executable, "-m", "harness.shim", "udp", "--target",
                          f"127.0.0.1:{rx.getsockname()[1]}", "--listen", f"127.0.0.1:{port}",
                          "--drop", "0.5", "--seed", "1", "--duration", "3"],
                         stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert "shim udp" in p.stderr.readline()
        for i in range(40):
            tx.sendto(bytes([i]), ("127.0.0.1", port))
        got = 0
        try:
            while True:
                rx.recv(16)
                got += 1
        except TimeoutError:
            pass
        err = p.communicate(timeout=10)[1]
    finally:
        if p.poll() is None:
            p.kill()
        rx.close()
        tx.close()
    assert p.returncode == 0 and "'dropped'" in err
    assert 8 < got < 32


# --- helpers for the flights -----------------------------------------------------------------


class Station(GroundClient):
    """The test ground station, also keeping STATUSTEXT and SYS_STATUS with arrival times."""

    def __init__(self, port: int, sysid: int = 255, key: bytes | None = None) -> None:
        super().__init__(port)
        if sysid != 255 or key is not None:
            self.m.close()
            self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                                source_component=190)  # fmt: skip
        if key is not None:
            self.m.setup_signing(key, sign_outgoing=True)
        self.texts: list[tuple[float, str]] = []
        self.sys_status: list[tuple[float, int]] = []

    def _note(self, msg) -> None:
        super()._note(msg)
        t = msg.get_type()
        if t == "STATUSTEXT":
            self.texts.append((time.monotonic(), msg.text))
        elif t == "SYS_STATUS":
            self.sys_status.append((time.monotonic(), msg.onboard_control_sensors_health))

    def wait_text(self, fragment: str, timeout: float, since: float = 0.0) -> float | None:
        """Arrival time of the first STATUSTEXT containing ``fragment`` after ``since``."""
        def found():
            return next((t for t, s in self.texts if t >= since and fragment in s), None)

        t0 = time.monotonic()
        while found() is None and time.monotonic() - t0 < timeout:
            self.pump(0.05)
        return found()

    def wait_mode(self, custom_mode: int, timeout: float) -> bool:
        return self.pump(timeout, lambda m: m.get_type() == "HEARTBEAT"
                         and m.get_srcComponent() == 1 and m.custom_mode == custom_mode)

    def set_param(self, name: str, value: float, kind: str = "REAL32") -> None:
        """PARAM_SET in the parameter's type (``kind``: REAL32 or INT32, PX4's encoding)."""
        for _ in range(10):
            self.m.mav.param_set_send(1, 1, name.encode(), encode_value(kind, value),
                                      MAV_TYPES[kind])  # fmt: skip
            if self.pump(0.5, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name
                         and abs(decode_value(m.param_type, m.param_value) - value) < 1e-6):
                return
        raise AssertionError(f"{name} not set")

    def altitude(self) -> float:
        return self.alt[-1][1] if self.alt else 0.0


def _hover_until(st: Station, alt: float, timeout: float) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st.pump(0.2)
        if st.altitude() > alt:
            return
    raise AssertionError(f"never reached {alt} m (at {st.altitude()} m)")


def _calm_scenario(tmp_path: Path) -> str:
    """The "takeoff" scenario without its gust, so a real-time hover may last."""
    import re

    text = (Path(__file__).resolve().parents[1] / "plant/scenarios/takeoff.toml").read_text()
    text = re.sub(r"\[\[wind\]\][^\[]*", "", text).replace('name = "takeoff"', 'name = "calm"')
    path = tmp_path / "calm.toml"
    path.write_text(text)
    return str(path)


def _fc(sim: str, gcs: list[str], *extra: str) -> list[str]:
    args = ["hil-fc", "--sim", sim, "--truth", "--log-interval", "1"]
    for g in gcs:
        args += ["--gcs", g]
    return args + list(extra)


# --- FC killed in flight ---------------------------------------------------------------------


def test_fc_killed_plant_failsafe_then_new_fc_reconnects_and_arms_only_when_healthy(
        tmp_path, paper_gains):  # fmt: skip
    env = {"SAUCER_GAINS": str(paper_gains[1])}
    port, port2 = free_port(), free_port()
    g1, g2 = free_port(UDP), free_port(UDP)
    stats = tmp_path / "plant.json"
    st, st2 = Station(g1), Station(g2)
    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--scenario", "takeoff",
                  "--realtime", "--duration", "60", "--stats", str(stats)], env,
                 tmp_path / "plant.log") as plant, \
         process(_fc(f"tcp:127.0.0.1:{port}", [f"udpout:127.0.0.1:{g1}"]), env,
                 tmp_path / "fc1.log") as fc1, \
         process(_fc(f"tcp:127.0.0.1:{port2}", [f"udpout:127.0.0.1:{g2}"]), env,
                 tmp_path / "fc2.log"):  # fmt: skip
        # the second FC is up from the start, its simulator port still closed
        st.arm_and_takeoff(3.0)
        _hover_until(st, 2.5, 15)
        assert st2.pump(20, lambda m: m.get_type() == "HEARTBEAT"), "FC 2 silent"
        refused = st2.command(400, 1.0)
        fc1.kill()  # the flight controller dies in flight
        killed = time.time()
        fc1.wait(5)
        time.sleep(0.6)
        with Shim("tcp", ("127.0.0.1", port), listen=("127.0.0.1", port2)):
            opened = time.time()
            t0 = time.monotonic()
            while time.monotonic() - t0 < 5 and not any(
                    h & MAV.MAV_SYS_STATUS_PREARM_CHECK for _, h in st2.sys_status):
                st2.pump(0.1)  # fmt: skip
            ready_after = time.monotonic() - t0
            accepted = st2.command(400, 1.0)
            st2.command(400, 0.0)
            st2.pump(0.5)
            plant.send_signal(signal.SIGTERM)  # the plant writes its stats and stops
            assert plant.wait(30) == 0
    ev = json.loads(stats.read_text())["failsafe_events"]
    engaged = next(e for e in ev if e["event"] == "failsafe engaged")
    released = next(e for e in ev if e["event"] == "failsafe released")
    detect = engaged["wall_time"] - killed
    reconnect = released["wall_time"] - opened
    print(f"FC killed: plant failsafe after {detect:.3f} s; new FC commanding {reconnect:.3f} s "
          f"after its link opened; pre-arm healthy after {ready_after:.2f} s")
    assert detect < 0.5, detect
    assert 0 < reconnect < 2.0, reconnect
    assert refused is not None and refused.result == MAV.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("pre-arm" in s for _, s in st2.texts), st2.texts
    assert accepted is not None and accepted.result == MAV.MAV_RESULT_ACCEPTED


# --- plant silent or killed ------------------------------------------------------------------


def _health_at(st: Station, t: float, bit: int) -> bool | None:
    after = [h for ts, h in st.sys_status if ts >= t]
    return None if not after else bool(after[0] & bit)


def test_plant_silent_or_killed_fc_notices_stops_reports_and_recovers(tmp_path, paper_gains):
    env = {"SAUCER_GAINS": str(paper_gains[1])}
    port = free_port()
    g = free_port(UDP)
    st = Station(g)
    gyro = MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
    plant_args = ["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--scenario", "takeoff",
                  "--duration", "60"]
    with Shim("tcp", ("127.0.0.1", port)) as shim, \
         process(_fc(f"tcp:127.0.0.1:{shim.port}", [f"udpout:127.0.0.1:{g}"]), env,
                 tmp_path / "fc.log"):  # fmt: skip
        with process(plant_args, env, tmp_path / "plant.log") as plant:
            st.arm_and_takeoff(3.0)
            _hover_until(st, 2.0, 20)
            plant.send_signal(signal.SIGSTOP)  # silent: alive, but no sensors
            stopped = time.monotonic()
            seen = st.wait_text("simulator lost", 2.0, since=stopped)
            sent0 = shim.counters()["up"]["packets_in"]
            st.pump(1.0)
            sent1 = shim.counters()["up"]["packets_in"]
            unhealthy = _health_at(st, seen or stopped, gyro)
            plant.send_signal(signal.SIGCONT)
            resumed = time.monotonic()
            back = st.wait_text("simulator back", 3.0, since=resumed)
            st.pump(1.0)
            healthy = _health_at(st, (back or resumed) + 0.01, gyro)
            plant.kill()
            killed = time.monotonic()
            plant.wait(5)
            seen_kill = st.wait_text("simulator lost", 2.0, since=killed)
        # a new plant: the FC resets (new simulation) and is healthy again
        with process(plant_args, env, tmp_path / "plant2.log"):
            restarted = time.monotonic()
            again = st.wait_text("simulator back", 20.0, since=restarted)
            st.pump(1.0)
            healthy2 = _health_at(st, (again or restarted) + 0.01, gyro)
    assert seen is not None, st.texts
    detect, detect_kill = seen - stopped, (seen_kill or math.inf) - killed
    print(f"plant silent: FC reported it after {detect:.3f} s; killed: {detect_kill:.3f} s; "
          f"FC sent {sent1 - sent0} frames to the silent plant in 1 s; recovery reported "
          f"{(back or math.inf) - resumed:.3f} s after the plant resumed")
    # reported after PX4's sensor timeout (SIM_LOSS_S, 0.3 s, from the last sample, which can
    # precede the stop by a few periods on a loaded host; the health bits are cleared after
    # SIM_STALL_S); 80 ms more for the ground link, both sides' polling and the scheduling
    # stalls of a loaded 2-core CI machine (20 ms ones are seen here)
    assert SIM_LOSS_S - 0.05 < detect < SIM_LOSS_S + 0.08, detect
    assert SIM_LOSS_S - 0.05 < detect_kill < SIM_LOSS_S + 0.08, detect_kill
    assert sent1 - sent0 <= 2, "the FC kept commanding a silent plant (1 Hz heartbeat only)"
    assert unhealthy is False, "SYS_STATUS still reported the gyro healthy"
    assert back is not None and healthy is True
    assert again is not None and healthy2 is True
    assert any("simulation restarted" in s for _, s in st.texts)


# --- ground link lost ------------------------------------------------------------------------


def test_ground_link_lost_hold_then_land_regained_operator_takes_over(tmp_path, paper_gains):
    env = {"SAUCER_GAINS": str(paper_gains[1])}
    port = free_port()
    g = free_port(UDP)
    st = Station(g)
    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--scenario", "takeoff",
                  "--duration", "200"], env, tmp_path / "plant.log"), \
         Shim("udp", ("127.0.0.1", g)) as shim, \
         process(_fc(f"tcp:127.0.0.1:{port}", [f"udpout:127.0.0.1:{shim.port}"]), env,
                 tmp_path / "fc.log"):  # fmt: skip
        assert st.pump(20, lambda m: m.get_type() == "HEARTBEAT")
        st.set_param("COM_DL_LOSS_T", 5, "INT32")  # PX4's minimum
        st.set_param("COM_DLL_HOLD_T", 3.0)
        st.arm_and_takeoff(8.0)
        _hover_until(st, 7.5, 30)
        shim.set(down=Impairment(drop=1.0))  # nothing from the ground reaches the FC
        cut = time.monotonic()
        lost = st.wait_text("ground link lost", 8.0, since=cut)
        # (HEARTBEAT at 1 Hz of simulated time: the hold's 3 s hold two or more; a loaded host
        # runs the lockstep slower than real time)
        hold_mode = st.wait_mode(AUTO_LOITER, 4.0)
        landing = st.wait_text("link still lost, landing", 20.0, since=cut)
        land_mode = st.wait_mode(AUTO_LAND, 4.0)
        alt_at_landing = st.altitude()
        shim.set(down=Impairment())  # the link returns
        back = time.monotonic()
        regained = st.wait_text("ground link regained", 3.0, since=back)
        ack = st.command(MAV.MAV_CMD_NAV_LOITER_UNLIM)  # the operator takes over: hold
        holding = st.wait_mode(AUTO_LOITER, 4.0)
        alt_held = st.altitude()
        land = st.command(MAV.MAV_CMD_NAV_LAND, *([math.nan] * 7))
    assert lost is not None, st.texts
    print(f"ground link cut: failsafe hold after {lost - cut:.3f} s (COM_DL_LOSS_T 5 s), "
          f"landing {landing - cut:.3f} s after the cut (COM_DLL_HOLD_T 3 s of sim time), "
          f"regained reported {regained - back:.3f} s after the link returned")
    # silence counts from the last message heard, up to one 0.1 s heartbeat before the cut
    assert 4.85 <= lost - cut < 5.35, lost - cut
    assert hold_mode and landing is not None and land_mode
    assert regained is not None
    assert ack is not None and ack.result == MAV.MAV_RESULT_ACCEPTED and holding
    assert alt_held > 1.0 and alt_at_landing > 1.0, (alt_at_landing, alt_held)
    assert land is not None and land.result == MAV.MAV_RESULT_ACCEPTED


# --- lossy links in real time ----------------------------------------------------------------


def test_hover_holds_with_10pct_loss_jitter_on_ground_and_5pct_on_udp_sim_link(
        tmp_path, paper_gains):  # fmt: skip
    env = {"SAUCER_GAINS": str(paper_gains[1])}
    sim_port = free_port(UDP)
    g = free_port(UDP)
    st = Station(g)
    stats = tmp_path / "plant.json"
    ground = Impairment(drop=0.10, jitter_s=0.020)
    sim = Impairment(drop=0.05)
    with process(["hil-plant", "--link", f"udpin:127.0.0.1:{sim_port}", "--scenario",
                  _calm_scenario(tmp_path), "--realtime", "--duration", "30", "--stats",
                  str(stats)], env,
                 tmp_path / "plant.log") as plant, \
         Shim("udp", ("127.0.0.1", sim_port), up=sim, down=sim, seed=11) as sim_shim, \
         Shim("udp", ("127.0.0.1", g), up=ground, down=ground, seed=12) as gcs_shim, \
         process(_fc(f"udpout:127.0.0.1:{sim_shim.port}", [f"udpout:127.0.0.1:{gcs_shim.port}"]),
                 env, tmp_path / "fc.log"):  # fmt: skip
        assert st.pump(20, lambda m: m.get_type() == "HEARTBEAT")
        st.set_param("MIS_TAKEOFF_ALT", 3.0)  # confirmed: the link loses 10 %
        st.arm_and_takeoff(3.0)
        _hover_until(st, 2.7, 15)
        hover_from = st.attitude[-1][0] + 1.0
        st.pump(8.0)
        plant.send_signal(signal.SIGTERM)  # the plant writes its stats and stops
        assert plant.wait(30) == 0
        sim_c, gcs_c = sim_shim.counters(), gcs_shim.counters()
    a = st.attitude_array()
    hover = a[a[:, 0] > hover_from]
    worst = float(max(abs(hover[:, 1]).max(), abs(hover[:, 2]).max()))
    s = json.loads(stats.read_text())
    lost = {k: f"{c['dropped']}/{c['packets_in']}" for k, c in
            (("sim up", sim_c["up"]), ("sim down", sim_c["down"]), ("gcs up", gcs_c["up"]),
             ("gcs down", gcs_c["down"]))}  # fmt: skip
    print(f"lossy links: worst roll/pitch {worst:.2f} deg over {hover[-1, 0] - hover[0, 0]:.1f} s"
          f" of hover; dropped {lost}; failsafes {len(s['failsafe_events'])}")
    assert hover[-1, 0] - hover[0, 0] > 5.0, "hover too short to judge"
    assert worst < 5.0, worst
    assert not [e for e in s["failsafe_events"] if e["event"] == "failsafe engaged"]
    assert 0.03 < sim_c["down"]["dropped"] / sim_c["down"]["packets_in"] < 0.07


# --- data survives crashes -------------------------------------------------------------------


def test_station_sigkill_leaves_a_tlog_mavutil_reads_missing_under_a_second(tmp_path):
    port = free_port(UDP)
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.Popen([str(BIN / "hil-gcs"), "monitor", "--connect",
                             f"udpin:127.0.0.1:{port}", "--out", str(tmp_path), "--no-viewer"],
                            env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "flight.tlog").exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # the station is up once its log exists
        time.sleep(0.5)
        sent = []
        for i in range(300):
            sender.mav.attitude_send(i, 0.01, 0.02, 0.03, 0, 0, 0)
            if i % 10 == 0:
                sender.mav.heartbeat_send(2, 12, 0, 0, 0)
            sent.append(time.time())
            time.sleep(0.01)
        killed = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        sender.close()
        if proc.poll() is None:
            proc.kill()
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    got = []
    while True:
        m = log.recv_match(type="ATTITUDE")
        if m is None:
            break
        got.append((m._timestamp, m.time_boot_ms))
    assert [b for _, b in got] == list(range(len(got))), "a gap before the end"
    missing_s = killed - got[-1][0]
    print(f"SIGKILL: tlog kept {len(got)} of 300 messages, the last {missing_s:.3f} s lost")
    assert missing_s < 1.0, missing_s


_WRITER = """
import sys, time
from controller.design import write_json_atomic
doc = {"K": [[float(i)] * 9 for i in range(3)], "pad": ["x" * 1000] * 2000}
i = 0
while True:
    doc["i"] = i
    write_json_atomic(sys.argv[1], doc)
    print(i, flush=True)
    i += 1
"""


@pytest.mark.parametrize("kill_after", [0.05, 0.17, 0.43])
def test_atomic_json_killed_mid_write_leaves_no_half_file(tmp_path, kill_after):
    target = tmp_path / "saucer_gains.json"
    p = subprocess.Popen([sys.executable, "-c", _WRITER, str(target)],
                         stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert p.stdout.readline().strip() == "0"  # one complete write done
        time.sleep(kill_after)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    doc = json.loads(target.read_text())  # complete, whatever the moment of the kill
    assert len(doc["pad"]) == 2000 and doc["i"] >= 0
    leftovers = [q.name for q in tmp_path.iterdir() if q.name != target.name]
    assert all(n.startswith(".saucer_gains.json.") and n.endswith(".tmp") for n in leftovers)


def test_summary_and_gains_writers_are_atomic():
    """Every writer of a summary or gains file goes through write_json_atomic."""
    root = Path(__file__).resolve().parents[1]
    offenders = []
    for path in [*root.glob("hil/*.py"), *root.glob("controller/*.py"),
                 *root.glob("ground_station/*.py")]:  # fmt: skip
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if ("summary.json" in line or "gains" in line) and ".write_text(" in line:
                offenders.append(f"{path.relative_to(root)}:{n}: {line.strip()}")
    assert not offenders, offenders
