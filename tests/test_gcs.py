"""Tests of the monitoring station (``hil-gcs``): tlog, monitor, replay, report, take-off.

Loopback only; every process is started and stopped here. Rerun's config and data folders are
redirected to a temporary folder with analytics disabled.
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

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from controller.metrics import attitude_summary  # noqa: E402
from ground_station import cli, takeoff  # noqa: E402
from ground_station.tlog import (  # noqa: E402
    TlogContents,
    TlogWriter,
    iter_records,
    load_series,
    read_messages,
)

ROOT = Path(__file__).resolve().parents[1]
ENTITIES = {"/attitude/roll/actual", "/attitude/pitch/actual", "/attitude/yaw/actual"}


@pytest.fixture(scope="session", autouse=True)
def rerun_sandbox(tmp_path_factory):
    """Rerun writes its config (analytics on by default) under XDG folders: point them to a
    temporary folder and disable analytics there (``rerun analytics disable``)."""
    base = tmp_path_factory.mktemp("rerun_home")
    saved = {k: os.environ.get(k) for k in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "DISPLAY")}
    os.environ["XDG_CONFIG_HOME"] = str(base / "config")
    os.environ["XDG_DATA_HOME"] = str(base / "data")
    os.environ.pop("DISPLAY", None)  # headless: the station must save, not spawn a viewer
    rerun = Path(sys.executable).with_name("rerun")
    subprocess.run([str(rerun), "analytics", "disable"], check=True, capture_output=True)
    cfg = json.loads((base / "config" / "rerun" / "analytics.json").read_text())
    assert cfg["analytics_enabled"] is False
    yield base
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def station_env() -> dict:
    env = dict(os.environ)
    env["MAVLINK20"] = "1"
    env["RERUN_ANALYTICS"] = "0"  # and XDG_* in a temporary folder (rerun_sandbox)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    return env


def start_monitor(port: int, out: Path, *extra: str) -> subprocess.Popen:
    """Start ``hil-gcs monitor`` and wait until it listens (its 'listening' line)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "ground_station.cli", "monitor", "--connect",
         f"udpin:127.0.0.1:{port}", "--out", str(out), "--no-viewer", "--quiet-link", *extra],
        cwd=ROOT, env=station_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    seen = []
    for _ in range(10):  # "web viewer on ..." may come first
        seen.append(proc.stderr.readline())
        if "listening" in seen[-1]:
            return proc
        if not seen[-1]:
            break
    proc.kill()
    proc.wait(timeout=10)
    raise AssertionError(f"monitor did not start: {''.join(seen)}")


def sample_messages(mav: mavlink2.MAVLink, i: int) -> list:
    """One cycle of the messages the FC streams, ``i`` the 10 ms tick."""
    ms = i * 10
    return [
        mavlink2.MAVLink_attitude_message(ms, 0.01 * math.sin(i / 10), 0.02, 0.3, 0, 0, 0),
        mavlink2.MAVLink_attitude_target_message(ms, 0, [1, 0, 0, 0], 0, 0, 0, 0.5),
        mavlink2.MAVLink_local_position_ned_message(ms, 0.01 * i, 0.0, -0.02 * i, 0, 0, 0),
        mavlink2.MAVLink_global_position_int_message(
            ms, 473977418, 85455939, 488000, 20 * i, 0, 0, 0, 0
        ),
        mavlink2.MAVLink_servo_output_raw_message(ms * 1000, 0, 1600, 1450, 1550, 1500, 0, 0, 0, 0),
        mavlink2.MAVLink_named_value_float_message(ms, b"wind_n", 2.0),
    ]


def packed(mav: mavlink2.MAVLink, msg) -> bytes:
    """Pack as ``mav.send`` would (sequence number advances)."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def rrd_entities(path: Path) -> set[str]:
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a killed station's .rrd has no footer: still readable
        return {chunk.entity_path for chunk in RrdReader(path).stream()}


# --- tlog ------------------------------------------------------------------------------------


def test_tlog_read_back_by_mavutil_message_for_message(tmp_path):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "a.tlog"
    sent = []
    t0 = 1_700_000_000_000_000
    with TlogWriter(path) as log:
        for i in range(50):
            msgs = [
                mavlink2.MAVLink_heartbeat_message(2, 12, 129, 3 << 16, 4, 3),
                *sample_messages(mav, i),
                mavlink2.MAVLink_statustext_message(6, b"tick %d" % i),
            ]
            for k, msg in enumerate(msgs):
                frame = packed(mav, msg)
                t_us = t0 + i * 10_000 + k
                log.write(frame, t_us)
                sent.append((t_us, frame))

    reader = mavutil.mavlink_connection(str(path))
    got = []
    while (msg := reader.recv_match()) is not None:
        got.append((msg._timestamp, bytes(msg.get_msgbuf()), msg.get_type()))
    assert len(got) == len(sent)
    for (t_us, frame), (ts, buf, kind) in zip(sent, got, strict=True):
        assert buf == frame, kind
        assert ts == pytest.approx(t_us / 1e6, abs=1e-6)
    assert [f for _, f in iter_records(path)] == [f for _, f in sent]
    # mavlogdump.py, the command-line reader, agrees on the count
    dump = subprocess.run(
        [str(Path(sys.executable).with_name("mavlogdump.py")), str(path)],
        capture_output=True, text=True, env=station_env(), check=True,
    )  # fmt: skip
    assert len(dump.stdout.strip().splitlines()) == len(sent)


def test_tlog_reader_tolerates_truncated_final_record(tmp_path):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "cut.tlog"
    with TlogWriter(path) as log:
        for i in range(10):
            log.write(packed(mav, sample_messages(mav, i)[0]))
    data = path.read_bytes()
    path.write_bytes(data[:-7])  # a crash in the middle of the last record
    contents = TlogContents()
    records = list(iter_records(path, contents))
    assert len(records) == 9
    assert contents.trailing_bytes > 0
    assert len(list(read_messages(path))) == 9
    reader = mavutil.mavlink_connection(str(path))
    assert sum(1 for _ in iter(reader.recv_match, None)) == 9


def test_tlog_writer_flushes_without_close(tmp_path):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    log = TlogWriter(tmp_path / "open.tlog", flush_interval=0.25, fsync_interval=0.5)
    log.write(packed(mav, sample_messages(mav, 0)[0]))
    time.sleep(0.3)
    log.poll()  # what the monitor's loop does when idle
    assert len(list(iter_records(tmp_path / "open.tlog"))) == 1
    log.close()


# --- monitor, SIGKILL, replay ----------------------------------------------------------------


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux /proc)."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def wait_gone(pid: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        try:
            if Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z"):
                return True  # exited, waiting for its parent (init) to reap it
        except (OSError, IndexError):
            return True
        time.sleep(0.05)
    return not Path(f"/proc/{pid}").exists()


def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    from ground_station.rerun_view import rerun_cli

    return subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True,
                          text=True, timeout=120, env=station_env())


def test_station_killed_with_sigkill_leaves_a_verified_rrd_and_the_tlog(tmp_path):
    """SIGKILL mid-stream: the .tlog keeps all but the last 0.5 s, and the .rrd (completed by
    the station's guard, ground_station.rrd_guard) passes ``rerun rrd verify``."""
    port = free_udp_port()
    proc = start_monitor(port, tmp_path)
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    sent_at = []
    try:
        guards = children(proc.pid)
        assert guards, "the monitor started no .rrd guard"
        for i in range(200):  # 2 s at 100 Hz
            sender.mav.attitude_send(i * 10, 0.01, 0.02, 0.03, 0, 0, 0)
            sent_at.append(time.monotonic())
            time.sleep(0.01)
        killed_at = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        sender.close()
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    got = [m.time_boot_ms // 10 for _, m in read_messages(tmp_path / "flight.tlog")]
    assert got == list(range(len(got))), "messages missing or out of order before the end"
    needed = sum(1 for t in sent_at if t < killed_at - 0.5)
    print(f"tlog kept {len(got)} of {len(sent_at)} messages, needed {needed}")
    assert len(got) >= needed, f"kept {len(got)} of {len(sent_at)}, needed {needed}"
    for pid in guards:
        assert wait_gone(pid, 60), "the .rrd guard did not finish"
    res = rrd_verify(tmp_path / "flight.rrd")
    assert res.returncode == 0, res.stdout + res.stderr
    assert ENTITIES <= rrd_entities(tmp_path / "flight.rrd")
    assert not list(tmp_path.glob(".flight.rrd.*")), "the guard left its work folder"


def test_stopped_station_rrd_verifies_and_its_guard_leaves_it_alone(tmp_path):
    port = free_udp_port()
    proc = start_monitor(port, tmp_path)
    guards = children(proc.pid)
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
    for i in range(50):
        sender.mav.attitude_send(i * 10, 0.01, 0.02, 0.03, 0, 0, 0)
        time.sleep(0.01)
    sender.close()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "rrd guard" not in err
    assert all(not Path(f"/proc/{pid}").exists() or wait_gone(pid, 5) for pid in guards)
    res = rrd_verify(tmp_path / "flight.rrd")
    assert res.returncode == 0, res.stdout + res.stderr


def test_monitor_serves_on_loopback_then_replay_produce_rrd_with_attitude(tmp_path):
    from ground_station.rerun_view import wait_for_port

    port, grpc_port, web_port = free_udp_port(), free_tcp_port(), free_tcp_port()
    proc = start_monitor(port, tmp_path, "--duration", "3", "--serve",
                         "--grpc-port", str(grpc_port), "--web-port", str(web_port))  # fmt: skip
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(100):
            for msg in sample_messages(mav, i):
                s.sendto(packed(mav, msg), ("127.0.0.1", port))
            if i == 50:  # garbage and a frame with a bad checksum: counted, not fatal
                s.sendto(b"\x00\xffnot mavlink at all", ("127.0.0.1", port))
                bad = bytearray(packed(mav, sample_messages(mav, i)[0]))
                bad[-1] ^= 0xFF
                s.sendto(bytes(bad), ("127.0.0.1", port))
            time.sleep(0.01)
    try:
        assert wait_for_port("127.0.0.1", grpc_port, timeout=15)
        assert wait_for_port("127.0.0.1", web_port, timeout=15)
        listening = Path("/proc/net/tcp").read_text()
        for p in (grpc_port, web_port):  # bound to 127.0.0.1 (0100007F), not 0.0.0.0
            assert f"0100007F:{p:04X}" in listening and f"00000000:{p:04X}" not in listening
        # after --duration the station keeps serving until told to stop
        line = proc.stderr.readline()
        assert "serving the recording" in line, line
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert not wait_for_port("127.0.0.1", grpc_port, timeout=0.5), "rerun server left running"
    assert "corrupt" in err and " 0 corrupt" not in err, err
    tlog, rrd = tmp_path / "flight.tlog", tmp_path / "flight.rrd"
    assert sum(1 for _ in read_messages(tlog)) == 600
    live = rrd_entities(rrd)
    assert ENTITIES <= live
    assert {"/world/saucer", "/actuators/roll_vane", "/wind/north", "/link/rate_hz"} <= live

    replayed = tmp_path / "replay.rrd"
    assert cli.main(["replay", str(tlog), "--all", "--rrd", str(replayed), "--no-viewer"]) == 0
    assert ENTITIES <= rrd_entities(replayed)
    assert live - {"/link/heartbeat_age_s"} <= rrd_entities(replayed)
    verify = subprocess.run(
        [str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd), str(replayed)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stderr


# --- report and attitude_summary -------------------------------------------------------------


def gust_response(t: np.ndarray, amplitude: float, tau: float, gust: float = 20.0) -> np.ndarray:
    return np.where(t >= gust, amplitude * np.exp(-(t - gust) / tau), 0.0)


def test_attitude_summary_on_known_signals():
    dt = 0.01
    t = np.arange(0.0, 40.0, dt)
    roll = gust_response(t, 6.0, 0.5)
    pitch = -gust_response(t, 3.0, 1.0)
    yaw = 179.5 + gust_response(t, 2.0, 0.5)  # crosses +180: deviations must wrap
    yaw = (yaw + 180.0) % 360.0 - 180.0
    act = np.zeros((t.size, 4))
    act[:, 0] = 0.5
    act[(t >= 21.0) & (t < 21.5), 1] = 1.0  # roll vane saturated 0.5 s
    act[(t >= 25.0) & (t < 25.2), 3] = -1.0  # yaw vane 0.2 s
    act[(t >= 20.0) & (t < 21.0), 2] = -0.7
    s = attitude_summary(t, roll, pitch, yaw, gust_time=20.0, actuators=act)
    assert s["peak_roll_dev_deg"] == pytest.approx(6.0)
    assert s["peak_pitch_dev_deg"] == pytest.approx(3.0)
    assert s["peak_yaw_dev_deg"] == pytest.approx(2.0, abs=1e-9)
    # slowest axis: pitch, 3 exp(-x/1) <= 1 for x >= ln 3 (first sample after)
    assert s["settling_time_s"] == pytest.approx(math.log(3.0), abs=dt + 1e-9)
    assert s["ss_error_roll_deg"] == pytest.approx(0.0, abs=1e-6)
    assert s["ss_error_yaw_deg"] == pytest.approx(0.0, abs=1e-6)
    assert s["peak_vane_deflection"] == pytest.approx(1.0)
    assert s["saturated"] is True
    assert s["longest_saturation_s"] == pytest.approx(0.5, abs=dt + 1e-9)
    assert s["pre_gust_mean_yaw_deg"] == pytest.approx(179.5)

    calm = attitude_summary(t, 0 * t, 0 * t, 0 * t, gust_time=20.0, actuators=0.5 * act)
    assert calm["settling_time_s"] == 0.0
    assert calm["saturated"] is False and calm["longest_saturation_s"] == 0.0
    assert calm["peak_vane_deflection"] == pytest.approx(0.5)

    offset = roll + np.where(t >= 34.0, 2.0, 0.0)  # a late step: settles when it steps
    stepped = attitude_summary(t, offset, 0 * t, 0 * t, gust_time=20.0)
    assert stepped["ss_error_roll_deg"] == pytest.approx(2.0)
    assert stepped["settling_time_s"] == pytest.approx(14.0)
    assert stepped["peak_vane_deflection"] is None and stepped["saturated"] is False
    spike = roll.copy()
    spike[-1] = 10.0  # still outside the band at the end: not settled
    assert attitude_summary(t, spike, 0 * t, 0 * t, gust_time=20.0)["settling_time_s"] is None
    with pytest.raises(ValueError):
        attitude_summary(t, roll[:-1], pitch, yaw, gust_time=20.0)


def write_gust_flight(path: Path) -> None:
    """A 30 s flight at 25 Hz with a gust at 20 s, as the FC would stream it."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    t = np.arange(0.0, 30.0, 0.04)
    roll = gust_response(t, 4.0, 0.6)
    pitch = gust_response(t, -2.0, 0.8)
    yaw = 10.0 + gust_response(t, 1.5, 0.4)
    t0 = 1_700_000_000_000_000
    with TlogWriter(path) as log:
        for k, tk in enumerate(t):
            ms = int(round(tk * 1000))
            vane = 1.0 if 20.0 <= tk < 20.3 else 0.2
            msgs = [
                mavlink2.MAVLink_attitude_message(
                    ms, math.radians(roll[k]), math.radians(pitch[k]), math.radians(yaw[k]),
                    0, 0, 0,
                ),
                mavlink2.MAVLink_servo_output_raw_message(
                    ms * 1000, 0, 1550, int(1500 + 500 * vane), 1500, 1500, 0, 0, 0, 0
                ),
                mavlink2.MAVLink_local_position_ned_message(ms, 0, 0, -min(tk, 3.0), 0, 0, 0),
                mavlink2.MAVLink_attitude_target_message(ms, 0, [1, 0, 0, 0], 0, 0, 0, 0.5),
            ]  # fmt: skip
            for j, msg in enumerate(msgs):
                log.write(packed(mav, msg), t0 + ms * 1000 + j)


def test_report_pngs_and_summary_equal_attitude_summary(tmp_path):
    tlog = tmp_path / "flight.tlog"
    write_gust_flight(tlog)
    out = tmp_path / "report"
    assert cli.main(["report", str(tlog), "--out", str(out), "--gust-time", "20"]) == 0
    for name in ("roll", "pitch", "yaw", "attitude", "altitude", "actuators"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    summary = json.loads((out / "summary.json").read_text())
    series = load_series(tlog)
    assert series.time_base == "boot" and series.t[0] == 0.0
    # settled against the commanded attitude (ATTITUDE_TARGET), and against the final value
    assert series.command_t.size > 0
    expected = attitude_summary(
        series.t, series.roll, series.pitch, series.yaw,
        gust_time=20.0, actuators=series.actuators,
        setpoint_deg=series.command, setpoint_t=series.command_t,
    )  # fmt: skip
    assert summary["attitude"] == expected
    assert expected["settling_reference"] == "setpoint"
    assert expected["settling_time_to_final_s"] == attitude_summary(
        series.t, series.roll, series.pitch, series.yaw, gust_time=20.0,
    )["settling_time_to_final_s"]
    assert expected["peak_roll_dev_deg"] == pytest.approx(4.0, abs=1e-4)
    assert expected["peak_yaw_dev_deg"] == pytest.approx(1.5, abs=1e-4)
    assert expected["saturated"] is True
    assert expected["longest_saturation_s"] == pytest.approx(0.3, abs=0.041)
    assert expected["peak_vane_deflection"] == pytest.approx(1.0)


def test_report_without_attitude_is_an_error(tmp_path):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    tlog = tmp_path / "hb.tlog"
    with TlogWriter(tlog) as log:
        log.write(packed(mav, mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
    assert cli.main(["report", str(tlog), "--out", str(tmp_path)]) == 3


# --- take-off and land through MAVSDK against a tiny fake autopilot --------------------------


class FakeAutopilot:
    """Just enough PX4 for MAVSDK: heartbeat, health, positions, home, params, ACKs.

    Commands in ``deny`` are answered DENIED; an accepted take-off makes it climb at 2 m/s.
    """

    SENSORS = 0x1 | 0x2 | 0x4 | 0x20  # gyro, accel, mag, GPS

    def __init__(self, port: int, deny: tuple[int, ...] = ()) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
        )
        self.deny = set(deny)
        self.commands: list[int] = []
        self.params: list[tuple[str, float]] = []
        self.armed = False
        self.climb_from: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.conn.close()

    def _altitude(self) -> float:
        if self.climb_from is None:
            return 0.0
        return min(3.0, 2.0 * (time.monotonic() - self.climb_from))

    def _stream(self, ms: int) -> None:
        mav = self.conn.mav
        base = 1 | (128 if self.armed else 0)
        mav.heartbeat_send(2, 12, base, 3 << 16, 3)  # quadrotor, PX4, custom mode
        s = self.SENSORS
        mav.sys_status_send(s, s, s, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
        alt = self._altitude()
        mav.global_position_int_send(
            ms, 473977418, 85455939, 488000 + int(alt * 1000), int(alt * 1000), 0, 0, 0, 0
        )
        mav.local_position_ned_send(ms, 0, 0, -alt, 0, 0, 0)
        mav.attitude_send(ms, 0, 0, 0, 0, 0, 0)
        mav.extended_sys_state_send(0, 2 if alt > 0.1 else 1)  # in air / on ground

    def _run(self) -> None:
        mav = self.conn.mav
        t0 = last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last >= 0.1:
                last = now
                self._stream(int((now - t0) * 1000))
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "COMMAND_LONG":
                self.commands.append(msg.command)
                if msg.command == 512 and int(msg.param1) == 242:  # REQUEST_MESSAGE HOME
                    mav.home_position_send(
                        473977418, 85455939, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                    )
                result = 2 if msg.command in self.deny else 0  # DENIED / ACCEPTED
                mav.command_ack_send(msg.command, result)
                if result == 0 and msg.command == 400:
                    self.armed = msg.param1 == 1
                if result == 0 and msg.command == 22:
                    self.climb_from = time.monotonic()
                if result == 0 and msg.command == 21:
                    self.climb_from, self.armed = None, False
            elif kind == "PARAM_SET":
                self.params.append((msg.param_id, msg.param_value))
                mav.param_value_send(msg.param_id.encode(), msg.param_value, 9, 1, 0)


def run_gcs(*args: str, timeout: float = 40.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ground_station.cli", *args],
        cwd=ROOT, env=station_env(), capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip


def test_takeoff_refused_arm_gives_reason_and_exit_code():
    port = free_udp_port()
    with FakeAutopilot(port, deny=(400,)) as ap:
        res = run_gcs("takeoff", "--alt", "3", "--connect", f"udpin://127.0.0.1:{port}",
                      "--timeout", "10")  # fmt: skip
    assert res.returncode == takeoff.EXIT_DENIED, res.stdout + res.stderr
    assert "arm: refused: the autopilot denied the command" in res.stdout
    assert ("MIS_TAKEOFF_ALT", 3.0) in ap.params
    assert 22 not in ap.commands  # no take-off after a refused arm


def test_takeoff_reaches_altitude_and_land():
    port = free_udp_port()
    url = f"udpin://127.0.0.1:{port}"
    with FakeAutopilot(port) as ap:
        res = run_gcs("takeoff", "--alt", "3", "--connect", url, "--timeout", "10")
        assert res.returncode == 0, res.stdout + res.stderr
        assert "take off: accepted" in res.stdout and "reached" in res.stdout
        assert "altitude" in res.stdout
        res = run_gcs("land", "--connect", url, "--timeout", "10")
        assert res.returncode == 0, res.stdout + res.stderr
        assert "landed and disarmed" in res.stdout
        assert 21 in ap.commands


def test_no_autopilot_and_result_words():
    res = run_gcs("takeoff", "--connect", f"udpin://127.0.0.1:{free_udp_port()}",
                  "--timeout", "1")  # fmt: skip
    assert res.returncode == takeoff.EXIT_NO_AUTOPILOT
    assert "no autopilot heard" in res.stdout
    assert takeoff.describe_result("TIMEOUT") == (
        "timed out: the autopilot did not answer",
        takeoff.EXIT_TIMEOUT,
    )
    assert takeoff.describe_result("COMMAND_DENIED")[1] == takeoff.EXIT_DENIED
    assert takeoff.describe_result("SOMETHING_NEW")[1] == takeoff.EXIT_FAILED
    takeoff_parser = cli.build_parser()._subparsers._group_actions[0].choices["takeoff"]
    help_text = takeoff_parser.format_help()
    assert "exit codes" in help_text and "refused a command" in help_text
