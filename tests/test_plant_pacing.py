"""hil-plant's clocks: lockstep races only while the vehicle is armed; real time paces."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from hil.link import Link
from hil.plant_process import PlantServer
from hil.realtime import apply_priority
from hil.wire import HIL_ACTUATOR_CONTROLS, ActuatorCommand, hil_actuator_controls_fields
from plant.params import load_params
from plant.scenario import load_scenario

pytestmark = pytest.mark.timeout(60)


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Responder(threading.Thread):
    """A minimal lockstep flight controller: answers every HIL_SENSOR at once."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.link = Link(f"tcp:127.0.0.1:{port}", name="fc")
        self.armed = False
        self.stop = False

    def run(self) -> None:
        while not self.stop:
            for m in self.link.poll(0.01):
                if m.get_type() == "HIL_SENSOR":
                    cmd = ActuatorCommand(0.0, 0.0, 0.0, 0.0, self.armed, m.time_usec)
                    self.link.send_fields(HIL_ACTUATOR_CONTROLS,
                                          hil_actuator_controls_fields(cmd))


def test_lockstep_paces_to_the_wall_clock_until_armed_then_races():
    port = _port()
    link = Link(f"tcpin:127.0.0.1:{port}", source_system=1, source_component=51)
    server = PlantServer(link, load_scenario("takeoff"), load_params())
    fc = Responder(port)
    fc.start()
    plant = threading.Thread(target=server.run, daemon=True)
    plant.start()
    try:
        def sim_rate(wall_s: float) -> float:
            time.sleep(0.2)  # let the pacing settle after a change
            t0, s0 = time.monotonic(), server.sim.t
            time.sleep(wall_s)
            return (server.sim.t - s0) / (time.monotonic() - t0)

        assert sim_rate(1.0) == pytest.approx(1.0, abs=0.05)  # disarmed: real time
        fc.armed = True
        assert sim_rate(1.0) > 2.0  # armed: as fast as both sides go (threads share a GIL)
        assert server.stats.lockstep_steps > 0
        fc.armed = False
        assert sim_rate(1.0) == pytest.approx(1.0, abs=0.05)  # landed and disarmed
        # every lockstep period's wall time is kept: together they are the lockstep's time
        st = server.stats
        cyc = st.summary(link)["lockstep_cycle_us"]
        assert cyc["window_steps"] == len(st.cycle_us) == st.lockstep_steps
        assert sum(st.cycle_us) * 1e-6 == pytest.approx(st.lockstep_wall_s, rel=1e-9)
        assert 0 < cyc["p50"] <= cyc["p99"] <= cyc["max"] and 0 <= cyc["over_1ms_share"] <= 1
    finally:
        server.stop()
        fc.stop = True
        plant.join(5)
        fc.join(5)
        link.close()
        fc.link.close()


def test_rt_priority_is_checked_and_none_leaves_scheduling_alone():
    assert apply_priority(None, "test") == "normal scheduling"
    for bad in (0, 100, -5):
        with pytest.raises(ValueError, match="1..99"):
            apply_priority(bad, "test")


def test_wake_margin_learns_how_late_this_machine_wakes():
    from hil.plant_process import MAX_SPIN_S, SPIN_S, WakeMargin

    m = WakeMargin(window=100)
    assert m.margin_s == SPIN_S
    for k in range(100):  # wake-ups 0..0.99 ms late: the margin covers the 99.5th percentile
        m.note(k * 1e-5)
    assert m.margin_s == pytest.approx(0.99e-3 + SPIN_S)
    for _ in range(100):  # a quiet machine: back near the floor
        m.note(1e-6)
    assert m.margin_s == pytest.approx(SPIN_S + 1e-6)
    for _ in range(100):  # never more than the cap, whatever the machine does
        m.note(0.05)
    assert m.margin_s == MAX_SPIN_S
