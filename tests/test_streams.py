"""Telemetry streams at their rates: measured on the real ``hil-plant`` + ``hil-fc`` processes,
in real time (wall clock) and in lockstep (simulated time), against docs/architecture.md; the
stream clock and SET/GET_MESSAGE_INTERVAL.

One vehicle per mode, shared by the module's tests (start-up and take-off cost seconds).
"""

from __future__ import annotations

import re
import select
import socket
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from hil.autopilot import telemetry as tm
from hil.wire import mavlink2
from tests.hil_helpers import GroundClient, free_port, process

pytestmark = pytest.mark.timeout(120)
M = mavlink2
ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 0.02
WINDOW_S = 10.0
IN_AIR_ONLY = ("ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED")  # the law's setpoints
# messages that carry the simulated time they were built at (ms or us)
TIME_FIELD = {"ATTITUDE": "time_boot_ms", "ATTITUDE_QUATERNION": "time_boot_ms",
              "ATTITUDE_TARGET": "time_boot_ms", "GLOBAL_POSITION_INT": "time_boot_ms",
              "LOCAL_POSITION_NED": "time_boot_ms", "POSITION_TARGET_LOCAL_NED": "time_boot_ms",
              "SERVO_OUTPUT_RAW": "time_usec", "HOME_POSITION": "time_usec"}  # fmt: skip


def documented_rates() -> dict[str, float]:
    """The ground-station streams and their rates (Hz) as docs/architecture.md lists them."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    para = text.split("Flight controller → ground station", 1)[1].split("plus COMMAND_ACK")[0]
    rates = {name: float(hz) for name, hz in re.findall(r"([A-Z][A-Z_]+)\s+([\d.]+)\s+Hz", para)}
    assert len(rates) >= 10, para
    return rates


# ----------------------------------------------------------------------------- the vehicle


@contextmanager
def vehicle(tmp_path: Path, gains_path: Path, realtime: bool, fc_args: tuple = ()):
    """hil-plant (paper scenario) and hil-fc on 127.0.0.1, a pymavlink station on the FC's
    ground link; armed and hovering at 3 m when this yields the station."""
    gport, sport = free_port(kind=socket.SOCK_DGRAM), free_port()
    env = {"SAUCER_GAINS": str(gains_path)}
    client = GroundClient(gport)
    client.m.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    mode = "realtime" if realtime else "lockstep"
    plant = ["hil-plant", "--link", f"tcpin:127.0.0.1:{sport}", "--scenario", "paper",
             "--duration", "3000", *(["--realtime"] if realtime else [])]  # fmt: skip
    fc = ["hil-fc", "--sim", f"tcp:127.0.0.1:{sport}", "--gcs", f"udpout:127.0.0.1:{gport}",
          "--truth", *fc_args]  # fmt: skip
    with process(plant, env, tmp_path / f"plant-{mode}.log"), \
         process(fc, env, tmp_path / f"fc-{mode}.log") as fc_proc:  # fmt: skip
        client.fc_log = tmp_path / f"fc-{mode}.log"
        client.fc_proc = fc_proc
        client.arm_and_takeoff(3.0)
        assert client.pump(60, lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                           and m.landed_state == M.MAV_LANDED_STATE_IN_AIR), "never hovered"
        try:
            yield client
        finally:
            client.m.close()


def capture(client: GroundClient, wall_s: float | None = None, sim_s: float | None = None):
    """Read every datagram for ``wall_s`` of wall time or until ``sim_s`` of simulated time
    went by (ATTITUDE's time stamps), sending the station's heartbeats; the socket is drained
    before anything is decoded, so that a Python decoder makes no stream fall behind. Returns
    [(arrival s, sim s, message)], the simulated time of a message without a stamp of its own
    being the last ATTITUDE's before it."""
    sock = client.m.port
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    raw: list[tuple[float, bytes]] = []
    out: list[tuple[float, float | None, object]] = []
    sim = sim0 = None
    deadline = time.monotonic() + (wall_s if wall_s is not None else 60.0)
    while time.monotonic() < deadline:
        client.heartbeat()
        readable, _, _ = select.select([sock], [], [], 0.02)
        while readable:
            try:
                raw.append((time.monotonic(), sock.recv(65536)))
            except (BlockingIOError, InterruptedError):
                break
            readable, _, _ = select.select([sock], [], [], 0.0)
        if sim_s is None and raw:
            continue
        for arrival, data in raw:
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "ATTITUDE":
                    sim = msg.time_boot_ms * 1e-3
                    sim0 = sim if sim0 is None else sim0
                out.append((arrival, sim, msg))
        raw.clear()
        if sim_s is not None and sim is not None and sim - sim0 >= sim_s:
            break
    for arrival, data in raw:
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "ATTITUDE":
                sim = msg.time_boot_ms * 1e-3
            out.append((arrival, sim, msg))
    return out


def measured_rates(records, clock: str) -> dict[str, float]:
    """Rate (Hz) of each message type over its own first and last arrival: (n - 1) / span,
    on the wall clock (``"wall"``) or in simulated time (``"sim"``: the message's own stamp
    where it has one)."""
    times: dict[str, list[float]] = {}
    for arrival, sim, msg in records:
        kind = msg.get_type()
        if clock == "wall":
            t = arrival
        else:
            field = TIME_FIELD.get(kind)
            if field is not None:
                t = getattr(msg, field) * (1e-3 if field == "time_boot_ms" else 1e-6)
            elif sim is None:
                continue
            else:
                t = sim
        times.setdefault(kind, []).append(t)
    return {k: (len(v) - 1) / (v[-1] - v[0]) for k, v in times.items() if len(v) > 2
            and v[-1] > v[0]}  # fmt: skip


def check_rates(rates: dict[str, float], expected: dict[str, float]) -> None:
    off = {k: (rates.get(k), hz) for k, hz in expected.items()
           if k not in rates or abs(rates[k] / hz - 1.0) > TOLERANCE}  # fmt: skip
    assert not off, f"stream (measured Hz, documented Hz) beyond {TOLERANCE:.0%}: {off}"


@pytest.fixture(scope="module")
def realtime_vehicle(tmp_path_factory, paper_gains):
    with vehicle(tmp_path_factory.mktemp("rt"), paper_gains[1], realtime=True) as client:
        yield client


# ----------------------------------------------------------------------------- tests


def test_documented_rates_are_the_defaults():
    names = {getattr(M, f"MAVLINK_MSG_ID_{k}"): hz for k, hz in documented_rates().items()}
    assert names == tm.DEFAULT_RATES_HZ


def test_every_stream_at_its_documented_rate_in_real_time(realtime_vehicle):
    records = capture(realtime_vehicle, wall_s=WINDOW_S)
    rates = measured_rates(records, "wall")
    print("real time, Hz:", {k: round(v, 3) for k, v in sorted(rates.items())})
    check_rates(rates, documented_rates())


def test_every_stream_at_its_rate_in_simulated_time_in_lockstep(tmp_path, paper_gains):
    """Lockstep runs as fast as the two processes allow (faster or slower than real time
    depending on the host): the rates hold in simulated time."""
    with vehicle(tmp_path, paper_gains[1], realtime=False) as client:
        records = capture(client, sim_s=WINDOW_S)
    sims = [s for _, s, m in records if m.get_type() == "ATTITUDE"]
    wall = records[-1][0] - records[0][0]
    rates = measured_rates(records, "sim")
    print(f"lockstep x{(sims[-1] - sims[0]) / wall:.1f}, Hz of simulated time:",
          {k: round(v, 3) for k, v in sorted(rates.items())})
    check_rates(rates, documented_rates())


def interval_command(client: GroundClient, cmd: int, msg_id: int, interval_us: float = 0.0):
    """(COMMAND_ACK result, MESSAGE_INTERVAL.interval_us or None) of one request."""
    got: list = []

    def done(m) -> bool:
        if m.get_type() == "MESSAGE_INTERVAL" and m.message_id == msg_id:
            got.append(m.interval_us)
        return m.get_type() == "COMMAND_ACK" and m.command == cmd and (
            cmd != M.MAV_CMD_GET_MESSAGE_INTERVAL or got)

    ack = None
    for _ in range(10):
        client.m.mav.command_long_send(1, 1, cmd, 0, msg_id, interval_us, 0, 0, 0, 0, 0)
        if client.pump(1.0, done):
            ack = client.acks[-1]
            break
    assert ack is not None, "no COMMAND_ACK"
    client.pump(0.1, lambda m: done(m) and False)
    return ack.result, (got[-1] if got else None)


def test_set_and_get_message_interval_are_exact(realtime_vehicle):
    c = realtime_vehicle
    att, set_, get = (M.MAVLINK_MSG_ID_ATTITUDE, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                      M.MAV_CMD_GET_MESSAGE_INTERVAL)  # fmt: skip
    assert interval_command(c, get, att) == (M.MAV_RESULT_ACCEPTED, 20000)
    assert interval_command(c, set_, att, 40000)[0] == M.MAV_RESULT_ACCEPTED
    assert interval_command(c, get, att) == (M.MAV_RESULT_ACCEPTED, 40000)
    rates = measured_rates(capture(c, wall_s=4.0), "wall")
    assert rates["ATTITUDE"] == pytest.approx(25.0, rel=TOLERANCE), rates["ATTITUDE"]
    # faster than the autopilot streams: taken at 250 Hz, and MESSAGE_INTERVAL says so
    assert interval_command(c, set_, att, 100)[0] == M.MAV_RESULT_ACCEPTED
    assert interval_command(c, get, att) == (M.MAV_RESULT_ACCEPTED, 4000)
    assert interval_command(c, set_, att, -1)[0] == M.MAV_RESULT_ACCEPTED
    assert interval_command(c, get, att) == (M.MAV_RESULT_ACCEPTED, -1)
    assert not any(m.get_type() == "ATTITUDE" for _, _, m in capture(c, wall_s=0.5)[10:])
    assert interval_command(c, set_, att, 0)[0] == M.MAV_RESULT_ACCEPTED
    assert interval_command(c, get, att) == (M.MAV_RESULT_ACCEPTED, 20000)
    # a message it does not stream: 0, "not available", as PX4 answers
    assert interval_command(c, get, M.MAVLINK_MSG_ID_HIGHRES_IMU) == (M.MAV_RESULT_ACCEPTED, 0)


# ----------------------------------------------------------------------------- the clock


def test_stream_clock_follows_simulated_time_at_any_speed():
    """Simulated time in 4 ms steps, the clock read every 1 ms of wall time: it advances with
    simulated time whether the simulation runs at x0.5, x1 or x20 (the old clock added the
    larger of the two increments at every read: 1.4x at x1)."""
    for speed in (0.5, 1.0, 20.0):
        clock = tm.StreamClock(100.0, 0.0)
        wall, sim = 100.0, 0.0
        start = clock.read(wall, sim)
        while sim < 10.0:
            wall += 0.001
            if wall - 100.0 >= sim / speed + 0.004 / speed:
                sim += 0.004
            clock.read(wall, sim)
        assert clock.read(wall, sim) - start == pytest.approx(sim, abs=0.005), speed


def test_stream_clock_runs_on_wall_time_while_the_simulation_stalls():
    clock = tm.StreamClock(0.0, 0.0, stall_s=0.25)
    wall = sim = 0.0
    for _ in range(250):  # 1 s of real-time simulation
        wall += 0.004
        sim += 0.004
        clock.read(wall, sim)
    before = clock.read(wall, sim)
    assert before == pytest.approx(1.0)
    for _ in range(3000):  # 3 s stalled
        wall += 0.001
        assert clock.read(wall, sim) >= before
    assert clock.stalled
    # wall time from the stall's detection, 0.25 s after the simulation's last step
    assert clock.read(wall, sim) == pytest.approx(3.75, abs=0.002)
    # the simulation moves again: from where the clock is, the stall counted once
    wall += 0.004
    sim += 3.004  # a real-time simulator that went on meanwhile
    assert clock.read(wall, sim) == pytest.approx(3.754, abs=0.002)
    assert not clock.stalled
    wall += 0.004
    sim += 0.004
    assert clock.read(wall, sim) == pytest.approx(3.758, abs=0.002)
    # a new simulation (time goes back): the clock does not
    wall += 0.004
    assert clock.read(wall, 0.0) == pytest.approx(3.758, abs=0.002)
    wall += 0.004
    assert clock.read(wall, 0.004) == pytest.approx(3.762, abs=0.002)
