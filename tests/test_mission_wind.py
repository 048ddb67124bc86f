"""A MAVSDK mission in a steady 3 m/s wind (issue 16's acceptance): tests/test_mission.py's
four-waypoint plan with MAVSDK's Mission plugin, against real ``hil-plant`` (lockstep, wind
blowing toward the north-east at 3 m/s) + ``hil-fc`` on its own estimator (no ``--truth``):
every item reached in order within its acceptance radius, landed and disarmed.
"""

from __future__ import annotations

import asyncio
import math
import socket
import time

import pytest

from hil.autopilot import heartbeat as hb
from tests.test_mission import ALT, Observer, _fly_with_mavsdk, _tail

WIND_N, WIND_E = 3.0 / math.sqrt(2.0), 3.0 / math.sqrt(2.0)  # 3 m/s toward the north-east
SCENARIO = f"""# written by tests/test_mission_wind.py
[scenario]
name = "wind3"
description = "On the ground, steady 3 m/s wind toward the north-east, noisy sensors"
duration = 300.0

[initial]
state = "ground"
altitude = 3.0
yaw_deg = 0.0

[[wind]]
type = "steady"
north = {WIND_N!r}
east = {WIND_E!r}
down = 0.0

[sensors]
noise = true
seed = 2

[control]
mode = "fly"
"""


@pytest.fixture
def windy_rig(tmp_path, paper_gains):
    from tests.hil_helpers import free_port, process

    scenario = tmp_path / "wind3.toml"
    scenario.write_text(SCENARIO)
    _, gains_path = paper_gains
    port = free_port()
    client_port, obs_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    env = {"SAUCER_GAINS": str(gains_path)}
    observer = Observer(obs_port)
    observer.start()
    logs = (tmp_path / "plant.log", tmp_path / "fc.log")
    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--scenario",
                  str(scenario), "--duration", "400"], env, logs[0]), \
         process(["hil-fc", "--sim", f"tcp:127.0.0.1:{port}",
                  "--gcs", f"udpout:127.0.0.1:{client_port}",
                  "--gcs", f"udpout:127.0.0.1:{obs_port}"], env, logs[1]) as fc:  # fmt: skip
        try:
            yield client_port, observer, logs
        finally:
            observer.stop.set()
            observer.join(3)
            assert fc.poll() is None, logs[1].read_text()[-3000:]


@pytest.mark.timeout(200)
def test_mavsdk_mission_finishes_in_a_steady_3_m_s_wind_on_the_estimator(windy_rig):
    port, obs, logs = windy_rig
    legs = [(8.0, 0.0), (8.0, 8.0), (0.0, 8.0), (0.0, 0.0)]
    t0 = time.monotonic()
    try:
        out = asyncio.run(asyncio.wait_for(_fly_with_mavsdk(port, legs, ALT), 190.0))
    except BaseException:
        print(_tail(logs))
        raise
    time.sleep(0.3)
    print({k: out[k] for k in ("mission_s", "final_alt", "paused")},
          f"wall {time.monotonic() - t0:.1f} s")  # fmt: skip
    assert [s for s, _ in obs.reached] == list(range(12)), obs.reached
    for k, (lat, lon) in enumerate(out["waypoints"]):
        _, fix = obs.reached[3 * k]
        d = obs.distance(fix, lat, lon)
        closest = obs.closest(lat, lon, ALT)
        print(f"waypoint {k + 1}: {d:.2f} m from it at MISSION_ITEM_REACHED, closest "
              f"{closest:.2f} m, alt {fix[2]:.2f} m")  # fmt: skip
        assert d <= 1.0 + 0.3, (k, d)  # 1 m acceptance, + 10 Hz telemetry sampling
        assert closest <= 1.0
        assert abs(fix[2] - ALT) < 0.8
    assert int(hb.Px4Mode.AUTO_MISSION) in obs.modes
    assert abs(out["final_alt"]) < 0.3  # landed (and _fly_with_mavsdk saw it disarm)
    assert out["progress"][-1][0] == out["progress"][-1][1] == 4
