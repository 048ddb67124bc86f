"""Start-up like PX4 (issue 14 item 1): with an empty numba cache, ``hil-plant`` and ``hil-fc``
open their links and heartbeat within 2 s of their start, ``hil-fc`` reports itself not ready
while its kernels compile (SYS_STATUS health clear, arming TEMPORARILY_REJECTED with a
"Preflight Fail: ..." STATUSTEXT), both print one line saying they compile for a first run,
MAVSDK finds the autopilot and can arm it once it is ready.

One cold start (10-30 s of compiling on 2 cores) is shared by every assertion.
"""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil.wire import mavlink2
from tests.hil_helpers import first_from_plant, free_port

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
HEARTBEAT_BUDGET_S = 2.0  # PX4 SITL heartbeats within about 2 s of its start
M = mavlink2


def _parser() -> M.MAVLink:
    p = M.MAVLink(None)
    p.robust_parsing = True
    return p


class GroundWatcher(threading.Thread):
    """A raw UDP ground station on one of hil-fc's ground links: notes every message with its
    time (s after ``t0``) and sends an arm command every 0.5 s while hil-fc refuses it."""

    def __init__(self, t0: float) -> None:
        super().__init__(daemon=True)
        self.t0 = t0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.msgs: list[tuple[float, object]] = []
        self.stop = threading.Event()
        self.arm_until_refused = True
        self._mav = M.MAVLink(self, srcSystem=255, srcComponent=190)
        self._peer: tuple[str, int] | None = None
        self.sources: set[tuple[str, int]] = set()  # hil-fc's addresses it heard from

    def write(self, buf: bytes) -> None:  # the MAVLink object's file
        if self._peer is not None:
            self.sock.sendto(buf, self._peer)

    def run(self) -> None:
        parser = _parser()
        next_arm = 0.0
        while not self.stop.is_set():
            try:
                data, self._peer = self.sock.recvfrom(65536)
            except TimeoutError:
                data = b""
            now = time.monotonic()
            for m in (parser.parse_buffer(data) or []) if data else []:
                self.msgs.append((now - self.t0, m))
                self.sources.add(self._peer)
                if m.get_type() == "COMMAND_ACK" and m.command == 400:
                    self.arm_until_refused = False  # one refusal seen: MAVSDK arms later
            if self._peer is not None and self.arm_until_refused and now >= next_arm:
                next_arm = now + 0.5
                self._mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        self.sock.close()

    def of(self, kind: str) -> list[tuple[float, object]]:
        return [(t, m) for t, m in list(self.msgs) if m.get_type() == kind]


async def _mavsdk_session(port: int, report: dict) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        t = time.monotonic()
        system = await sdk.first_autopilot(timeout_s=15.0)
        report["first_autopilot_s"] = time.monotonic() - t
        report["found"] = system is not None
        if system is None:
            return
        tel, act = TelemetryAsync(system), ActionAsync(system)
        report["health_early"] = await tel.health_all_ok()
        end = time.monotonic() + 240.0  # a cold compile: 40 s on a quiet 2-core host, more
        # than 150 s with the host shared with a test suite
        report["refusals"] = []
        while time.monotonic() < end:
            try:
                await act.arm()
            except ActionError as exc:
                report["refusals"].append(str(exc))
                await asyncio.sleep(0.5)
                continue
            report["armed_after_s"] = time.monotonic() - t
            report["health_armed"] = await tel.health_all_ok()
            await act.disarm()
            return


def _floor_s() -> float:
    """Wall time, on this machine now, of a bare interpreter importing what any process must
    to speak MAVLink here (numpy, pymavlink, hil.link): the part of a start no design of ours
    can remove. On a quiet 2-core machine about 0.5 s."""
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import hil.link"], check=True, cwd=ROOT,
                   env=dict(os.environ, MAVLINK20="1"))
    return time.monotonic() - t0


@pytest.mark.timeout(330)
def test_cold_start_heartbeats_at_once_refuses_arming_until_ready(tmp_path, paper_gains):
    _, gains = paper_gains
    floor = _floor_s()
    # 2 s as PX4; on a host so loaded that the bare imports alone take longer, a start that
    # waits for nothing but them (a cold compile is 10-60 s)
    budget = max(HEARTBEAT_BUDGET_S, 3.0 * floor)
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = dict(os.environ, MAVLINK20="1", NUMBA_CACHE_DIR=str(cache), SAUCER_GAINS=str(gains),
               PYTHONPATH=str(ROOT))
    sim_port = free_port()
    sdk_port = free_port(socket.SOCK_DGRAM)
    plant_log, fc_log = tmp_path / "plant.log", tmp_path / "fc.log"
    t0 = time.monotonic()
    watcher = GroundWatcher(t0)
    watcher.start()
    with open(plant_log, "w") as pl, open(fc_log, "w") as fl:
        plant = subprocess.Popen(
            [str(BIN / "hil-plant"), "--link", f"tcpin:127.0.0.1:{sim_port}"], env=env,
            stdout=pl, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path)
        t_fc0 = time.monotonic()
        fc = subprocess.Popen(
            [str(BIN / "hil-fc"), "--sim", f"tcp:127.0.0.1:{sim_port}",
             "--gcs", f"udpout:127.0.0.1:{watcher.port}", "--gcs", f"udpout:127.0.0.1:{sdk_port}"],
            env=env, stdout=fl, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path)
        report: dict = {}
        try:
            plant_hb = first_from_plant(sim_port, "HEARTBEAT", 20.0, since=t0)
            asyncio.run(_mavsdk_session(sdk_port, report))
        finally:
            watcher.stop.set()
            for p in (fc, plant):
                p.terminate()
            for p in (fc, plant):
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
            watcher.join(5)
    plant_out, fc_out = plant_log.read_text(), fc_log.read_text()
    print(f"plant heartbeat {plant_hb} s; budget {budget:.2f} s (bare imports {floor:.2f} s, "
          f"load {os.getloadavg()[0]:.1f}); report {report}")
    print(plant_out[-3000:], fc_out[-3000:], sep="\n---\n")

    # links up and heartbeats out within 2 s of each process's start, on a cold cache
    assert plant_hb is not None and plant_hb <= budget, (plant_hb, floor)
    heartbeats = watcher.of("HEARTBEAT")
    assert heartbeats, "hil-fc sent no HEARTBEAT"
    t_first = heartbeats[0][0] - (t_fc0 - t0)
    print(f"hil-fc heartbeat {t_first:.2f} s after its start")
    assert t_first <= budget, (t_first, floor)
    # the one line each prints while compiling for a first run
    for name, out in (("hil-plant", plant_out), ("hil-fc", fc_out)):
        lines = [x for x in out.splitlines() if "compiling the numba kernels" in x]
        assert len(lines) == 1 and lines[0].startswith(f"{name}: first run"), out[-2000:]

    # booting as PX4 does: MAV_STATE_BOOT, no sensor healthy, arming refused with the reason
    first_hb = heartbeats[0][1]
    assert first_hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert first_hb.system_status == M.MAV_STATE_BOOT
    assert not first_hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    status = watcher.of("SYS_STATUS")
    assert status and status[0][1].onboard_control_sensors_health == 0
    assert status[0][1].onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    acks = [m for _, m in watcher.of("COMMAND_ACK") if m.command == 400]
    assert acks and acks[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    # the autopilot took the ground link over as it was: one address, booting or flying
    assert len(watcher.sources) == 1, watcher.sources
    texts = [m.text for _, m in watcher.of("STATUSTEXT")]
    assert any(t.startswith("Preflight Fail: booting, kernels compiling") for t in texts), texts

    # MAVSDK: finds the autopilot at once, health not OK and arming refused, later accepted
    assert report.get("found"), report
    assert report["first_autopilot_s"] < 15.0
    assert report["health_early"] is False
    assert report["refusals"], "arming was never refused while booting"
    assert "armed_after_s" in report, report
    assert report["health_armed"] is True
    assert "kernels in after" in fc_out and "kernels in after" in plant_out


def test_default_ground_links_are_the_autopilots():
    import hil.fc_process as fcp
    from hil.autopilot.autopilot import DEFAULT_GCS_URLS

    assert fcp.DEFAULT_GCS_URLS == DEFAULT_GCS_URLS


def test_kernel_cache_stamp_follows_the_cache_folder(tmp_path, monkeypatch):
    from hil import startup

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "c"))
    assert not startup.is_warm("hil-fc")
    assert startup.announce_compile("hil-fc")
    startup.mark_warm("hil-fc")
    assert startup.is_warm("hil-fc") and not startup.is_warm("hil-plant")
    assert not startup.announce_compile("hil-fc")
