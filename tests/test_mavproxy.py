"""MAVProxy (1.8, from the package index) as the ground station of the real ``hil-fc`` and
``hil-plant`` in real time, headless and driven through its command line as a user types:
connect, ``param fetch`` (the full list, INT32 parameters decoded as PX4's), ``param set`` of a
REAL32 and of an INT32 parameter (and a refused one), ``wp load`` (a mission upload), ``arm
throttle``, ``mode takeoff`` (PX4's AUTO.TAKEOFF), ``takeoff 4`` (PX4's minimum take-off
altitude) and landings with ``long MAV_CMD_DO_SET_MODE 1 4 6`` (PX4's AUTO.LAND).

``mode takeoff`` (and ``mode land``) cannot reach a PX4 vehicle from MAVProxy 1.8.75:
mavproxy_mode.cmd_mode looks the name up in pymavlink's ``px4_map`` (mavutil.mode_mapping for
MAV_AUTOPILOT_PX4), whose values are (base_mode, main mode, sub mode) tuples, and hands the
tuple to ``master.set_mode``; set_mode_px4 unpacks a tuple only for a mode given by name, so
the tuple itself goes into COMMAND_LONG's float param1 and packing the message raises
(``struct.error: required argument is not a float``): nothing is sent. The test types ``mode
takeoff``, and if MAVProxy still cannot send it, types what it would have sent: ``long
MAV_CMD_DO_SET_MODE 1 4 2`` (custom mode flag, PX4_CUSTOM_MAIN_MODE_AUTO 4,
PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF 2, PX4's px4_custom_mode.h); once a MAVProxy sends it, the
test takes that path instead.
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


def _mode_takeoff(mp: MavProxy) -> str:
    """Type ``mode takeoff``; when MAVProxy cannot send it (see the module docstring), send the
    DO_SET_MODE it stands for. Returns which path flew."""
    mark = mp.send("mode takeoff")
    got = mp.wait(r"DO_SET_MODE: (\w+)|(required argument is not a float|struct\.error)", 10,
                  mark)  # fmt: skip
    if got.group(1) is not None:
        assert got.group(1) == "ACCEPTED", got.group(0)
        return "mode takeoff"
    mark = mp.send("long MAV_CMD_DO_SET_MODE 1 4 2")
    mp.wait(r"DO_SET_MODE: ACCEPTED", 10, mark)
    return "long MAV_CMD_DO_SET_MODE 1 4 2"


def _land(mp: MavProxy) -> None:
    """PX4's AUTO.LAND through DO_SET_MODE, then the auto-disarm."""
    mark = mp.send("long MAV_CMD_DO_SET_MODE 1 4 6")
    mp.wait(r"DO_SET_MODE: ACCEPTED", 10, mark)
    mp.wait(r"Mode LAND", 10, mark)
    mp.wait(r"DISARMED", 60, mark)


@pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None,
                    reason="MAVProxy not installed (pip install MAVProxy; in the dev extras)")
def test_mavproxy_connects_fetches_sets_uploads_takes_off_and_lands(tmp_path, paper_gains):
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
            # an INT32 as MAVProxy decodes PX4's (its bytes in the float field): 10, an int
            mark = mp.send("param show COM_DL_LOSS_T")
            assert mp.wait(r"COM_DL_LOSS_T\s+(\S+)", 10, mark).group(1) == "10"
            # param set: a REAL32 and an INT32 (MAVProxy sends the type PARAM_VALUE gave),
            # then an INT32 out of PX4's range, refused with the reason and the value kept
            mark = mp.send("param set MIS_TAKEOFF_ALT 3.0")
            mark = mp.send("param set COM_DL_LOSS_T 20")
            mark2 = mp.send("param set COM_OBL_RC_ACT 9")
            mp.wait(r"COM_OBL_RC_ACT: 9 outside \[0, 5\]", 10, mark2)
            time.sleep(1.5)  # MAVProxy's set retries come 1 s apart; the good ones need one
            mark = mp.send("param show COM_*_T")
            assert mp.wait(r"COM_DL_LOSS_T\s+(\S+)", 10, mark).group(1) == "20"
            mark = mp.send("param show MIS_TAKEOFF_ALT")
            assert float(mp.wait(r"MIS_TAKEOFF_ALT\s+([\d.]+)", 10, mark).group(1)) == 3.0
            # a mission upload
            mark = mp.send(f"wp load {waypoint_file(tmp_path / 'square.txt')}")
            mp.wait(r"Sent all 3 waypoints|Loaded 3 waypoints in", 30, mark)
            mp.wait(r"Got MISSION_ACK: \S+: ACCEPTED", 10, mark)
            mark = mp.send("wp list")
            mp.wait(r"Requesting 3 waypoints", 15, mark)
            # PX4's AUTO.TAKEOFF by mode: MIS_TAKEOFF_ALT (3 m, as just set) above the vehicle
            mark = mp.send("arm throttle")
            mp.wait(r"COMPONENT_ARM_DISARM: ACCEPTED", 20, mark)
            path = _mode_takeoff(mp)
            mp.wait(r"Mode TAKEOFF", 10, mark)
            mp.wait(r"take-off altitude reached", 30, mark)
            _land(mp)
            # take-off as MAVProxy sends it (param7 = 4 m, MSL for PX4): PX4's minimum
            mark = mp.send("arm throttle")
            mp.wait(r"COMPONENT_ARM_DISARM: ACCEPTED", 20, mark)
            mark = mp.send("takeoff 4")
            mp.wait(r"NAV_TAKEOFF: ACCEPTED", 10, mark)
            mp.wait(r"Using minimum takeoff altitude: 3\.00 m", 10, mark)
            mp.wait(r"take-off altitude reached", 30, mark)
            _land(mp)
        finally:
            mp.close()
    print(f"AUTO.TAKEOFF flown through MAVProxy's {path!r}")
    log = fc_log.read_text()
    assert "param MIS_TAKEOFF_ALT: 2.5 -> 3" in log and "param COM_DL_LOSS_T: 10 -> 20" in log
    assert "COM_OBL_RC_ACT -> 9" not in log
    assert log.count("take-off to 3.00 m") == 2, log
