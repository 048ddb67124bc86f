"""``hil-gcs takeoff`` and ``land`` judge the vehicle only on telemetry that came after the command.

Each is run as a subprocess against two autopilots with different timing: tests/px4_like.py
(PX4's rates: heartbeat and landed state at 1 Hz, a slow descent, a disarm seconds after
touchdown) and ``hil-fc`` flying the kinematic plant of tests/test_mavsdk.py. The station's
output lines are time-stamped as they arrive here, and each report is checked against the
autopilot's own record of when the state it names was reached.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.px4_like import IN_AIR, ON_GROUND, TAKING_OFF, Px4Like

ROOT = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Station:
    """``hil-gcs ARGS`` as a subprocess; ``lines`` holds (time.monotonic(), line) as read."""

    def __init__(self, *args: str) -> None:
        env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen([sys.executable, "-m", "ground_station.cli", *args],
                                     cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[tuple[float, str]] = []
        self.started = time.monotonic()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def wait(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(5)
            raise AssertionError("station did not finish:\n" + self.text()) from None
        self._reader.join(5)
        return rc

    def at(self, text: str) -> float:
        """When the first line containing ``text`` arrived."""
        for t, line in self.lines:
            if text in line:
                return t
        raise AssertionError(f"no line with {text!r}:\n{self.text()}")

    def text(self) -> str:
        return "\n".join(f"{t - self.started:6.2f} {line}" for t, line in self.lines)


def takeoff_then_land(port: int, state, events, alt: float = 2.0, slack_s: float = 0.0):
    """Take off with ``hil-gcs takeoff``, then land with ``hil-gcs land``; check each report
    against the autopilot's ``state()`` (altitude, armed, landed state) and ``events()``
    (``disarmed``: when it disarmed; reported ``slack_s`` before it at most)."""
    url = f"udpin://127.0.0.1:{port}"
    up = Station("takeoff", "--alt", str(alt), "--connect", url, "--timeout", "30")
    assert up.wait(60) == 0, up.text()
    reached = up.at("reached")
    height, armed, landed = state()
    assert armed and landed in (IN_AIR, TAKING_OFF) and height >= alt - max(0.2, 0.05 * alt), (
        f"reported reached with the vehicle at {height:.2f} m, armed {armed}, landed state "
        f"{landed}:\n{up.text()}")
    assert events().get("takeoff_altitude", reached) <= reached + 1.0

    down = Station("land", "--connect", url, "--timeout", "60")
    t_done = None
    while down.proc.poll() is None and t_done is None:
        for t, line in list(down.lines):
            if "landed and disarmed" in line:
                t_done = t
                snapshot = state()
        time.sleep(0.01)
    assert down.wait(60) == 0, down.text()
    t_done = down.at("landed and disarmed")
    ev = events()
    assert "disarmed" in ev, (
        f"'landed and disarmed' reported while the vehicle was at {snapshot[0]:.2f} m, armed "
        f"{snapshot[1]}, landed state {snapshot[2]}:\n{down.text()}")
    assert ev["disarmed"] <= t_done + slack_s, (
        f"reported {ev['disarmed'] - t_done:.1f} s before the disarm:\n{down.text()}")
    height, armed, landed = state()
    assert height < 0.1 and not armed and landed == ON_GROUND
    return up, down


@pytest.mark.timeout(120)
def test_takeoff_and_land_against_a_px4_like_autopilot():
    port = free_udp_port()
    with Px4Like(port, climb_mps=1.5, descent_mps=0.6, land_detect_s=0.5,
                 disarm_after_s=2.0) as ap:
        up, down = takeoff_then_land(port, ap.state, lambda: dict(ap.events))
        print(up.text(), down.text(), sep="\n")
        print({k: round(v - ap.events["land"], 2) for k, v in ap.events.items()
               if v >= ap.events["land"]})
        assert ap.commands.count(21) == 1


class FcWatch(threading.Thread):
    """hil-fc's heartbeats and landed state as a plain pymavlink station on another of its
    ground ports sees them; ``events["disarmed"]``: the first disarmed heartbeat after an
    armed one."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254,
                                               source_component=191)
        self.armed: bool | None = None
        self.landed: int | None = None
        self.events: dict[str, float] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.conn.recv_match(type=["HEARTBEAT", "EXTENDED_SYS_STATE"], blocking=True,
                                       timeout=0.05)
            if msg is None:
                continue
            if msg.get_type() == "EXTENDED_SYS_STATE":
                self.landed = msg.landed_state
            elif msg.get_srcComponent() == 1:
                armed = bool(msg.base_mode & 128)
                if self.armed and not armed:
                    self.events.setdefault("disarmed", time.monotonic())
                self.armed = armed


@pytest.mark.timeout(120)
def test_takeoff_and_land_against_hil_fc():
    from tests.test_mavsdk import FakePlant, free_port, stop_fc

    sim_port = free_port(socket.SOCK_STREAM)
    gcs_port, watch_port = free_udp_port(), free_udp_port()
    plant = FakePlant(sim_port)
    plant.start()
    watch = FcWatch(watch_port)
    watch.start()
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    fc = subprocess.Popen(
        [sys.executable, "-m", "hil.fc_process", "--sim", f"tcp:127.0.0.1:{sim_port}",
         "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--gcs", f"udpout:127.0.0.1:{watch_port}",
         "--truth", "--law", "tests.test_mavsdk:PlaceholderLaw"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 90  # a cold start compiles numba kernels
        while watch.armed is None and time.monotonic() < deadline and fc.poll() is None:
            time.sleep(0.1)
        assert watch.armed is not None, "no heartbeat from hil-fc"
        # heartbeats reach both stations together: the station may print before this thread
        # has noted the same heartbeat, hence the slack (the race it guards against is seconds)
        up, down = takeoff_then_land(
            gcs_port, lambda: (-plant.z, bool(watch.armed), watch.landed),
            lambda: dict(watch.events), slack_s=0.3)
        print(up.text(), down.text(), sep="\n")
    finally:
        out = stop_fc(fc)
        plant.stop.set()
        watch.stop.set()
        plant.join(5)
        watch.join(5)
        print(out[-3000:])
    assert plant.armed_seen
