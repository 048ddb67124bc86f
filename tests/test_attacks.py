"""Attacks from outside the processes, on the real sockets on 127.0.0.1 (issue 12): a vehicle in
a real-time hover (hil-plant --realtime, hil-fc, a test station commanding it and hil-gcs
monitor logging its telemetry) takes floods on every port it listens on.

Pass, for each attack: no plant failsafe, the altitude within 0.2 m of its value before the
attack, and the monitor's log continuous (no gap between logged ATTITUDE messages over 0.1 s
beyond the time the attack took to send). One hovering vehicle serves the whole file. Each
test prints what it measured (``pytest -s``); docs/safety.md quotes the figures.
"""

from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from tests.hil_helpers import GroundClient, free_port, process

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

UDP = socket.SOCK_DGRAM
ROOT = Path(__file__).resolve().parent.parent
ALT = 3.0  # m, the take-off altitude asked for
pytestmark = pytest.mark.timeout(180)


class Hover:
    """The processes of a real-time hover and what the tests read of them."""

    def __init__(self, tmp: Path, gains: Path) -> None:
        self.tmp = tmp
        self.plant_port = free_port()
        self.station_port = free_port(UDP)
        self.monitor_port = free_port(UDP)
        self.plant_log, self.fc_log = tmp / "plant.log", tmp / "fc.log"
        self.tlog = tmp / "monitor" / "flight.tlog"
        self.env = {"SAUCER_GAINS": str(gains)}
        self.stack = ExitStack()
        self.client: GroundClient | None = None
        self.monitor: subprocess.Popen | None = None

    def start(self) -> None:
        self.client = GroundClient(self.station_port)
        self.stack.enter_context(process(
            ["hil-plant", "--link", f"tcpin:127.0.0.1:{self.plant_port}", "--realtime",
             "--scenario", str(ROOT / "tests" / "data" / "calm.toml"), "--duration", "300"],
            self.env, self.plant_log))  # fmt: skip
        self.monitor = subprocess.Popen(
            [sys.executable, "-m", "ground_station.cli", "monitor", "--connect",
             f"udpin:127.0.0.1:{self.monitor_port}", "--out", str(self.tlog.parent),
             "--no-viewer", "--quiet-link"],
            cwd=ROOT, env=dict(os.environ, MAVLINK20="1", RERUN_ANALYTICS="0"),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self.stack.callback(self._stop_monitor)
        self.fc = self.stack.enter_context(process(
            ["hil-fc", "--sim", f"tcp:127.0.0.1:{self.plant_port}", "--truth",
             "--gcs", f"udpout:127.0.0.1:{self.station_port}",
             "--gcs", f"udpout:127.0.0.1:{self.monitor_port}"],
            self.env, self.fc_log))  # fmt: skip
        self.client.arm_and_takeoff(ALT)
        end = time.monotonic() + 40
        while time.monotonic() < end:  # settled: in the air, the last second within 3 cm
            self.client.pump(0.25)
            recent = [a for t, a in self.client.alt if t > self.client.alt[-1][0] - 1.0]
            if len(recent) >= 8 and min(recent) > 1.0 and max(recent) - min(recent) < 0.03:
                break
        else:
            raise AssertionError(f"no steady hover: {self.client.alt[-10:]}")

    def _stop_monitor(self) -> None:
        # SIGKILL: what is measured is in its tlog already, and its orderly stop (closing the
        # .rrd) takes seconds that this file does not need to spend (tests/test_gcs.py's)
        if self.monitor is not None and self.monitor.poll() is None:
            self.monitor.kill()
            self.monitor.wait(5)

    @property
    def fc_ground_addr(self) -> tuple[str, int]:
        """Where hil-fc's ground link to the station sends from (the port an attacker aims
        at): of the addresses the station heard, the one that is a socket of our hil-fc (on a
        shared machine another test's flight controller may send to a port we reuse)."""
        inodes = set()
        for fd in Path(f"/proc/{self.fc.pid}/fd").iterdir():
            target = os.readlink(fd)
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        ports = set()
        for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                ports.add(int(cols[1].split(":")[1], 16))
        mine = [a for a in self.client.m.clients if a[1] in ports]
        assert len(mine) == 1, (self.client.m.clients, ports)
        return mine[0]

    def failsafes(self) -> int:
        return self.plant_log.read_text(errors="replace").count("failsafe engaged")

    def attack(self, send) -> dict:
        """Hover 0.3 s, run ``send()``, hover 1.5 s; what the vehicle and the station did
        (the stalls of issue 12 lasted 3.5 s and more, the vehicle falling meanwhile)."""
        failsafes = self.failsafes()
        self.client.pump(0.3)
        before = [a for _, a in self.client.alt[-5:]]
        t0 = time.time()
        send()
        t1 = time.time()
        n = len(self.client.alt)
        self.client.pump(1.5)
        after = [a for _, a in self.client.alt[n:]]
        ref = float(np.mean(before))
        return {"send_s": t1 - t0, "alt_dev_m": max(abs(a - ref) for a in after),
                "samples": len(after), "new_failsafes": self.failsafes() - failsafes,
                "gap_s": self.log_gap(t0 - 0.3, t1 + 1.2)}

    def log_gap(self, start: float, end: float) -> float:
        """The longest time between two ATTITUDE records the monitor logged in the window."""
        log = mavutil.mavlink_connection(str(self.tlog))
        stamps = []
        while True:
            m = log.recv_match(type="ATTITUDE")
            if m is None:
                break
            if start <= m._timestamp <= end:
                stamps.append(m._timestamp)
        log.close()
        assert len(stamps) > 10, f"the monitor logged {len(stamps)} ATTITUDE in the window"
        return float(np.max(np.diff(stamps)))


@pytest.fixture(scope="module")
def hover(tmp_path_factory, request):
    gains = os.environ.get("SAUCER_GAINS")
    if not (gains and Path(gains).is_file()):
        gains = request.getfixturevalue("paper_gains")[1]
    h = Hover(tmp_path_factory.mktemp("attacks"), Path(gains))
    try:
        h.start()
        yield h
    finally:
        h.stack.close()


def _check(name: str, r: dict, hover: Hover) -> None:
    print(f"{name}: sent in {r['send_s'] * 1e3:.1f} ms; altitude within "
          f"{r['alt_dev_m']:.3f} m ({r['samples']} samples); plant failsafes "
          f"{r['new_failsafes']}; longest gap in the station's log {r['gap_s'] * 1e3:.0f} ms")
    assert r["new_failsafes"] == 0, hover.plant_log.read_text()[-2000:]
    assert r["samples"] >= 10, "the station lost the vehicle's telemetry"
    assert r["alt_dev_m"] <= 0.2, r
    assert r["gap_s"] <= 0.1 + r["send_s"], r


def _udp_send(addr: tuple[str, int], chunks: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, UDP) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        for c in chunks:
            s.sendto(c, addr)


def test_a_16kb_datagram_of_0xfd_to_the_fc_ground_port(hover):
    r = hover.attack(lambda: _udp_send(hover.fc_ground_addr, [b"\xfd" * 16384]))
    _check("16 KB of 0xFD to hil-fc's ground port", r, hover)


def test_60kb_of_random_bytes_to_the_fc_ground_port(hover):
    data = random.Random(1).randbytes(60_000)
    r = hover.attack(lambda: _udp_send(hover.fc_ground_addr, [data]))
    _check("60 KB of random bytes to hil-fc's ground port", r, hover)


def test_1mb_of_random_bytes_to_the_plant_port(hover):
    data = random.Random(2).randbytes(1 << 20)
    sent = []

    def send() -> None:
        with socket.create_connection(("127.0.0.1", hover.plant_port), timeout=2) as s:
            try:
                s.sendall(data)
                sent.append(len(data))
            except OSError as exc:  # refused: the plant closed the connection
                sent.append(str(exc))

    r = hover.attack(send)
    _check("1 MB of random bytes to the plant's TCP port", r, hover)
    assert "refused client" in hover.plant_log.read_text(), "the stranger was not refused"
    print(f"  the stranger's sendall: {sent}")


def test_1mb_of_random_bytes_to_the_monitor_port(hover):
    rng = random.Random(3)
    chunks = [rng.randbytes(60_000) for _ in range(18)]  # 1.08 MB in UDP datagrams
    r = hover.attack(lambda: _udp_send(("127.0.0.1", hover.monitor_port), chunks))
    _check("1 MB of random bytes to the monitor's port", r, hover)
    assert hover.monitor.poll() is None


def test_a_strangers_heartbeat_does_not_take_the_telemetry(hover):
    """One heartbeat from another address to hil-fc's ground port: the station's telemetry
    goes on at its rate, the stranger gets none of it."""

    def attitude_rate(seconds: float) -> float:
        n = len(hover.client.attitude)
        hover.client.pump(seconds)
        return (len(hover.client.attitude) - n) / seconds

    hover.client.pump(0.5)  # what queued while nobody read
    before = attitude_rate(1.5)
    stranger = socket.socket(socket.AF_INET, UDP)
    stranger.bind(("127.0.0.1", 0))
    stranger.settimeout(0.05)
    enc = mavutil.mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    try:
        stranger.sendto(mavutil.mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(enc),
                        hover.fc_ground_addr)  # fmt: skip
        after = attitude_rate(1.5)
        got = 0
        try:
            while True:
                got += len(stranger.recv(65536))
        except TimeoutError:
            pass
    finally:
        stranger.close()
    print(f"stranger's heartbeat: station ATTITUDE {before:.1f} Hz before, {after:.1f} Hz "
          f"after; the stranger got {got} bytes")
    assert got == 0
    assert after > 0.8 * before and after > 20, (before, after)
