"""MAVProxy (1.8, from the package index) as the ground station of the real ``hil-fc`` and
``hil-plant`` in real time, headless and driven through its command line as a user types:
connect, ``param fetch`` (the full list), ``wp load`` (a mission upload), ``arm throttle``,
``takeoff 4`` (PX4's minimum take-off altitude) and a landing with
``long MAV_CMD_DO_SET_MODE 1 4 6`` (MAVProxy's ``mode land`` does not know PX4's modes).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hil.autopilot.params import default_registry
from tests.hil_helpers import free_port, process

pytestmark = pytest.mark.timeout(180)
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
HOME = (47.397742, 8.545594)  # plant/params/saucer.toml


class MavProxy:
    """mavproxy.py on a pipe: commands in, its console out (kept, with arrival times)."""

    def __init__(self, port: int, state_dir: Path) -> None:
        exe = str(MAVPROXY) if MAVPROXY.exists() else shutil.which("mavproxy.py")
        self.p = subprocess.Popen(
            [exe, f"--master=udpin:127.0.0.1:{port}", "--no-state",
             f"--state-basedir={state_dir}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            bufsize=1, env=dict(os.environ, MAVLINK20="1"), cwd=state_dir,
            start_new_session=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self._lock:
                self.lines.append(line.rstrip())

    def send(self, command: str) -> int:
        """Type ``command``; returns the index of the next line of output."""
        with self._lock:
            mark = len(self.lines)
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()
        return mark

    def wait(self, pattern: str, timeout: float, since: int = 0) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                lines = self.lines[since:]
            for line in lines:
                m = re.search(pattern, line)
                if m:
                    return m
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} from MAVProxy; last lines: {self.lines[-25:]}")

    def close(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(3)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(3)


def waypoint_file(path: Path) -> Path:
    """A QGC WPL 110 mission of three waypoints 5 m above home (frame 3), 8 m apart."""
    lat, lon = HOME
    d = 8.0 / 111_320.0  # deg of latitude in 8 m
    rows = ["QGC WPL 110"]
    for seq, (dn, de) in enumerate([(0.0, 0.0), (d, 0.0), (d, d * 1.48)]):
        rows.append(f"{seq}\t{int(seq == 0)}\t3\t16\t0\t0\t0\tnan\t{lat + dn:.7f}\t"
                    f"{lon + de:.7f}\t5.0\t1")  # fmt: skip
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                    reason="MAVProxy not installed (pip install MAVProxy; in the dev extras)")
def test_mavproxy_connects_fetches_uploads_takes_off_and_lands(tmp_path, paper_gains):
    gport, sport = free_port(kind=socket.SOCK_DGRAM), free_port()
    env = {"SAUCER_GAINS": str(paper_gains[1])}
    fc_log = tmp_path / "fc.log"
    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{sport}", "--scenario", "paper",
                  "--duration", "3000", "--realtime"], env, tmp_path / "plant.log"), \
         process(["hil-fc", "--sim", f"tcp:127.0.0.1:{sport}", "--gcs",
                  f"udpout:127.0.0.1:{gport}", "--truth"], env, fc_log):  # fmt: skip
        mp = MavProxy(gport, tmp_path)
        try:
            mp.wait(r"Detected vehicle 1:1", 60)
            mp.wait(r"GPS lock", 30)
            # the full list (MAVProxy tries MAVLink FTP first, then PARAM_REQUEST_LIST)
            mark = mp.send("param fetch")
            n = int(mp.wait(r"Received (\d+) parameters", 60, mark).group(1))
            assert n >= len(default_registry())
            mark = mp.send("param show MIS_TAKEOFF_ALT")
            assert float(mp.wait(r"MIS_TAKEOFF_ALT\s+([\d.]+)", 10, mark).group(1)) == 2.5
            # a mission upload
            mark = mp.send(f"wp load {waypoint_file(tmp_path / 'square.txt')}")
            mp.wait(r"Sent all 3 waypoints|Loaded 3 waypoints in", 30, mark)
            mp.wait(r"Got MISSION_ACK: \S+: ACCEPTED", 10, mark)
            mark = mp.send("wp list")
            mp.wait(r"Requesting 3 waypoints", 15, mark)
            # take-off as MAVProxy sends it (param7 = 4 m, MSL for PX4): PX4's minimum
            mark = mp.send("arm throttle")
            mp.wait(r"COMPONENT_ARM_DISARM: ACCEPTED", 20, mark)
            mark = mp.send("takeoff 4")
            mp.wait(r"NAV_TAKEOFF: ACCEPTED", 10, mark)
            mp.wait(r"Using minimum takeoff altitude: 2\.50 m", 10, mark)
            mp.wait(r"take-off altitude reached", 30, mark)
            # land: PX4's AUTO.LAND through DO_SET_MODE, then the auto-disarm
            mark = mp.send("long MAV_CMD_DO_SET_MODE 1 4 6")
            mp.wait(r"DO_SET_MODE: ACCEPTED", 10, mark)
            mp.wait(r"Mode LAND", 10, mark)
            mp.wait(r"DISARMED", 60, mark)
        finally:
            mp.close()
    log = fc_log.read_text()
    assert "take-off to 2.50 m" in log
