"""A serial far end that stops reading (issue 16, item 4): hil-plant on one end of a socat pty
pair keeps its real-time loop, fails safe, logs the lost link, and stops on SIGTERM with its
``--stats`` written. The far end here is this test: it arms the vehicle with actuator
commands, then stops reading the sensors while it goes on commanding (so the failsafe can only
come from the stall, not from silence)."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from tests.hil_helpers import have_socat, process

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

pytestmark = [
    pytest.mark.timeout(120),
    pytest.mark.skipif(not have_socat(), reason="socat is not installed (make sysdeps)"),
]

ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


def _command(enc: mavlink2.MAVLink, t_usec: int) -> bytes:
    controls = [0.0] * 16  # throttle idle: the vehicle stays on the ground, armed
    return mavlink2.MAVLink_hil_actuator_controls_message(t_usec, controls, ARMED, 0).pack(enc)


def _logged(path, text: str) -> bool:
    return path.exists() and text in path.read_text(errors="replace")


def test_a_far_end_that_stops_reading_is_a_lost_link_and_sigterm_still_stops_the_plant(
    tmp_path,
):
    a, b = tmp_path / "ttyPLANT", tmp_path / "ttyFC"
    stats, log = tmp_path / "stats.json", tmp_path / "plant.log"
    with process(["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"]):
        for _ in range(50):
            if a.exists() and b.exists():
                break
            time.sleep(0.1)
        with process(["hil-plant", "--link", str(a), "--realtime", "--stats", str(stats)],
                     log=log) as plant:  # fmt: skip
            fd = os.open(b, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
            rx = mavlink2.MAVLink(None)
            rx.robust_parsing = True
            try:
                sensors, end = 0, time.monotonic() + 60  # a cold start compiles the kernels
                while time.monotonic() < end and sensors < 250:  # ~1 s armed, reading
                    try:
                        for m in rx.parse_buffer(os.read(fd, 65536)) or []:
                            sensors += m.get_type() == "HIL_SENSOR"
                    except BlockingIOError:
                        pass
                    if sensors:
                        os.write(fd, _command(enc, int(time.monotonic() * 1e6)))
                    time.sleep(0.004)
                assert sensors >= 250, log.read_text()
                # stop reading; go on commanding at 100 Hz until the plant fails safe
                stopped = time.monotonic()
                end = stopped + 30
                while time.monotonic() < end and not _logged(log, "failsafe engaged"):
                    try:
                        os.write(fd, _command(enc, int(time.monotonic() * 1e6)))
                    except BlockingIOError:
                        pass
                    time.sleep(0.01)
                print(f"far end stopped reading: plant failsafe seen after "
                      f"{time.monotonic() - stopped:.2f} s")
                text = log.read_text()
                assert "the far end stopped reading" in text, text
                assert "failsafe engaged" in text, text
                assert plant.poll() is None  # still running its loop
                plant.send_signal(signal.SIGTERM)
                t_term = time.monotonic()
                assert plant.wait(10) == 0, log.read_text()
                print(f"SIGTERM: the plant exited after {time.monotonic() - t_term:.2f} s")
            finally:
                os.close(fd)
    st = json.loads(stats.read_text())
    reasons = [e["reason"] for e in st["failsafe_events"] if e["event"] == "failsafe engaged"]
    assert any("stopped reading" in r for r in reasons), st["failsafe_events"]
    assert st["link"]["tx_stalls"] >= 1 and st["link"]["tx_dropped"] >= 1, st["link"]
