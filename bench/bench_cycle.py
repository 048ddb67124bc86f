"""One lockstep cycle of hil-plant and hil-fc, both in this process, part by part.

The two processes' code, without the two processes: a ``PlantServer`` and a ``FlightController``
joined by a TCP pair on 127.0.0.1 and stepped in turn, each part timed with ``perf_counter``.
What it prints is the cost of the code alone (the ceiling of ``bench_hil``'s lockstep speed,
which adds two wake-ups and whatever else the machine runs per cycle); use it to see which part
to work on. The FC flies the ``paper`` scenario with ``--truth`` (HIL_STATE_QUATERNION as the
estimate) and no ground link, or with ``--estimator`` its default filter, or with ``--gcs`` a
ground link's telemetry (which the two processes overlap with the plant's part). It also
times a bare TCP round trip between two processes, blocking and busy-polling: the wake-up cost
each lockstep cycle pays twice.

Run: ``python bench/bench_cycle.py`` (``--small`` for a quick check).
"""

from __future__ import annotations

import os
import socket
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ["MAVLINK20"] = "1"
from _common import cli, gains_file, machine  # noqa: E402

from tests.hil_helpers import free_port  # noqa: E402

PARTS = ("plant.send_sensors", "fc.poll", "fc.handle_sim", "fc.check_sim", "fc.autopilot.step",
         "plant.poll", "plant.take", "plant.advance")


def cycle(cycles: int, estimator: bool = False, gcs: bool = False) -> dict:
    """Time ``cycles`` lockstep cycles after 500 of warm-up; microseconds per cycle per part."""
    from controller.loader import make_law
    from hil.fc_process import FlightController, load_factory
    from hil.link import Link
    from hil.plant_process import PlantServer
    from plant.params import load_params
    from plant.scenario import load_scenario

    with tempfile.TemporaryDirectory() as d:
        gains = str(gains_file(Path(d)))
        port = free_port()
        plant_link = Link(f"tcpin:127.0.0.1:{port}", source_system=1, source_component=51,
                          name="sim-link")
        plant = PlantServer(plant_link, load_scenario("paper"), load_params())
        est = load_factory("controller.estimator:make_estimator")() if estimator else None
        fc = FlightController(make_law(gains), sim_url=f"tcp:127.0.0.1:{port}",
                              gcs_urls=[f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"]
                              if gcs else [], estimator=est)
        try:
            return _fly(plant, fc, cycles)
        finally:
            fc.close()
            plant_link.close()


def _fly(plant, fc, cycles: int) -> dict:
    for _ in range(500):
        plant.link.poll(0.01)
        fc.sim.poll(0.01)
        if plant.link.connected and fc.sim.connected:
            break
    plant._got_lockstep = True
    spent: Counter = Counter()
    armed = False
    perf = time.perf_counter
    t_start = perf()
    for i in range(500 + cycles):
        if i == 500:
            spent.clear()
            t_start = perf()
        t0 = perf()
        plant.send_sensors()
        t1 = perf()
        msgs = fc.sim.poll(0.05)
        t2 = perf()
        now = time.monotonic()
        fc.handle_sim(msgs, now)
        t3 = perf()
        fc.check_sim(now)
        t4 = perf()
        fc.autopilot.step(now)
        t5 = perf()
        ap = fc.autopilot
        if not armed and i % 20 == 0 and ap.ready(now):
            status = ap.status(now)
            ap.sm.arm(status)
            ap.sm.takeoff(status, 3.0)
            armed = True
        t5b = perf()  # the test's own arming is not counted
        got = plant.link.poll(0.05)
        t6 = perf()
        plant._take(got)
        t7 = perf()
        plant.advance()
        t8 = perf()
        for name, dt in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5b,
                                    t7 - t6, t8 - t7), strict=True):
            spent[name] += dt
        spent["_arming"] += t5b - t5
    wall = perf() - t_start - spent.pop("_arming")
    per = {name: 1e6 * spent[name] / cycles for name in PARTS}
    return {"cycles": cycles, "us_per_cycle": 1e6 * wall / cycles,
            "real_time_factor": cycles / 250.0 / wall, "parts_us": per,
            "flew": bool(armed and -plant.sim.x[2] > 0.5)}


_ECHO = """
import select, socket, sys
c = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
spin = sys.argv[2] == "spin"
c.setblocking(not spin)
while True:
    while True:
        try:
            d = c.recv(4096)
            break
        except BlockingIOError:
            pass
    if not d:
        break
    c.send(b"y" * 80)
"""


def ping_pong(round_trips: int, spin: bool) -> float:
    """Microseconds per round trip of 200 bytes out, 80 back, between this process and a child
    on 127.0.0.1: both sides waiting in a blocking ``recv``/``select`` (``spin`` False) or
    busy-polling (True). The floor under a lockstep cycle that ``bench_hil`` measures. Measure
    on an otherwise idle machine: what it shows is the cost of waking an idle (virtual) CPU,
    which a busy machine hides."""
    import select
    import subprocess

    with socket.socket() as ls:
        ls.bind(("127.0.0.1", 0))
        ls.listen(1)
        child = subprocess.Popen([sys.executable, "-c", _ECHO, str(ls.getsockname()[1]),
                                  "spin" if spin else "block"], stdin=subprocess.DEVNULL)
        try:
            a, _ = ls.accept()
            with a:
                a.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                a.setblocking(False)
                t0 = time.perf_counter()
                for _ in range(round_trips):
                    a.send(b"x" * 200)
                    while True:
                        if not spin:
                            select.select([a], [], [], 1.0)
                        try:
                            a.recv(4096)
                            break
                        except BlockingIOError:
                            pass
                dt = time.perf_counter() - t0
        finally:
            child.wait(5)
    return 1e6 * dt / round_trips


def run(small: bool = False) -> dict:
    # a small run still flies: on the estimator, arming waits for its alignment and the take-off
    # for the spool-up and the throttle ramp (about 4.5 s of simulated time before 0.5 m)
    n = 1500 if small else 5000
    trips = 2000 if small else 20000
    return {"machine": machine(), "truth": cycle(n), "estimator": cycle(n, estimator=True),
            "truth_gcs": cycle(n, gcs=True),
            "tcp_round_trip_us": {"select": ping_pong(trips, spin=False),
                                  "busy_poll": ping_pong(trips, spin=True)}}


def report(r: dict) -> None:
    """Print the figures."""
    m = r["machine"]
    print(f"One lockstep cycle, both sides in one process, on {m['cpu']} ({m['cores']} cores)")
    for label, key in (("--truth", "truth"), ("estimator", "estimator"),
                       ("--truth + a ground link", "truth_gcs")):
        c = r[key]
        print(f"  {label}: {c['us_per_cycle']:.0f} us a cycle = x{c['real_time_factor']:.1f} "
              "real time at 250 Hz, both sides in turn (target >= 20)")
        for name, us in sorted(c["parts_us"].items(), key=lambda kv: -kv[1]):
            print(f"      {name:20s} {us:7.1f} us")
    rt = r["tcp_round_trip_us"]
    print(f"  bare TCP round trip between two processes: {rt['select']:.1f} us waiting in "
          f"select, {rt['busy_poll']:.1f} us busy-polling (two wake-ups a lockstep cycle)")


def main() -> None:
    cli(__doc__.splitlines()[0], run, report)


if __name__ == "__main__":
    main()
