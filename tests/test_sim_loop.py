"""The closed loop (sim/loop.py): one flight alone and the same flight in a batch are bit for
bit equal on every source (estimator, truth, truth-noise); the events schedule
(sim/events.py); the estimator as the default everywhere."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.design import make_law
from plant.geodesy import Home
from plant.params import load_params
from plant.scenario import load_scenario, parse_scenario
from plant.sensors import SensorConfig
from plant.wind import wind_from_config
from sim.events import TAKEOFF_AT_S, Event, Schedule
from sim.loop import BatchClosedLoop, ClosedLoop
from sim.offline import fly, initial_state

PARAMS = load_params()
NOISE = {"pos_m": 0.02, "vel_mps": 0.02, "att_deg": 0.05, "rate_dps": 0.2}


@pytest.fixture(scope="module")
def laws(paper_gains):
    doc, _ = paper_gains
    return make_law(doc, "h2hinf"), make_law(doc, "pid")


@pytest.mark.parametrize("estimate", ["estimator", "truth", "truth-noise"])
def test_one_flight_alone_equals_the_same_flight_in_a_batch_bit_for_bit(laws, estimate):
    """Three vehicles (other plants, winds, seeds, a second design) flown in one parallel batch
    over several blocks; the middle one is also flown alone (serially): every record column
    and the final state are identical."""
    sc = load_scenario("paper")
    x0 = initial_state(sc, PARAMS)
    plants = [PARAMS.perturbed(inertia=1.2), PARAMS.perturbed(mass=1.05),
              PARAMS.perturbed(inertia=0.9)]
    winds = [[{"type": "step", "t": 0.5, "north": 2.0}],
             [{"type": "step", "t": 0.3, "east": 3.0},
              {"type": "dryden", "seed": 4, "w20": 3.0, "altitude_m": 3.0}],
             [{"type": "steady", "north": 1.0}]]
    home = Home(*PARAMS.home)
    kw = {"estimate": estimate, "noise_levels": NOISE, "sensor_config": SensorConfig(),
          "home": home, "origin": "home"}
    batch = BatchClosedLoop(plants, np.tile(x0, (3, 1)), [wind_from_config(w) for w in winds],
                            [laws[0], laws[0], laws[1]], x0[0:3], 0.0, "fly", 1.5,
                            noise_seeds=[3, 11, 5], sensor_seeds=[3, 11, 5], threads=2, **kw)
    batch.run(block=100)
    alone = ClosedLoop(plants[1], x0, wind_from_config(winds[1]), laws[0], x0[0:3], 0.0, "fly",
                       1.5, noise_seed=11, sensor_seed=11, **kw)
    alone.run()
    assert batch.n_rows[1] == alone.n_rows[0] == 375
    np.testing.assert_array_equal(batch.record(1), alone.record(0))
    np.testing.assert_array_equal(batch.x[1], alone.x[0])
    assert not np.array_equal(batch.record(0), batch.record(1))  # the others are other flights
    assert alone.estimate == estimate


def test_campaign_designs_share_each_samples_wind_and_noise(laws):
    """Vehicles i and i + n of a 2n batch with n winds fly the same wind and noise: with the
    same law they are the same flight."""
    sc = load_scenario("paper")
    x0 = initial_state(sc, PARAMS)
    winds = [wind_from_config([{"type": "step", "t": 0.2, "north": v}]) for v in (1.0, 3.0)]
    loop = BatchClosedLoop([PARAMS] * 4, np.tile(x0, (4, 1)), winds, [laws[0]] * 4, x0[0:3],
                           0.0, "fly", 0.6, estimate="estimator", sensor_seeds=[1, 2],
                           sensor_config=SensorConfig(), origin="home")
    loop.run()
    np.testing.assert_array_equal(loop.record(0), loop.record(2))
    np.testing.assert_array_equal(loop.record(1), loop.record(3))
    assert not np.array_equal(loop.record(0), loop.record(1))


def test_schedule_from_the_scenarios():
    takeoff = Schedule.from_scenario(load_scenario("takeoff"))
    assert [(e.kind, e.t) for e in takeoff] == [("arm", 0.0), ("takeoff", TAKEOFF_AT_S),
                                                ("wind", 20.0), ("land", 32.0)]
    assert takeoff.first("wind").applied is False  # the gust is in the wind model
    assert takeoff.first("takeoff").data == {"altitude_m": 3.0}
    assert [e.kind for e in takeoff.due(0.996, 1.0)] == []
    assert [e.kind for e in takeoff.due(1.0, 1.004)] == ["takeoff"]
    assert takeoff.next_time(1.0, applied_only=True) == 32.0
    paper = Schedule.from_scenario(load_scenario("paper"))
    assert [e.kind for e in paper] == ["wind"] and paper.next_time(0.0, True) == math.inf
    faults = paper.with_events([Event(5.0, "fault", {"what": "gps off"})])
    assert [e.kind for e in faults] == ["fault", "wind"]
    with pytest.raises(ValueError, match="unknown event kind"):
        Event(1.0, "explode")
    with pytest.raises(ValueError, match="finite time"):
        Event(math.nan, "land")


def test_events_of_each_control_step_seen_once():
    sched = Schedule([Event(0.0, "arm"), Event(1.0, "takeoff"), Event(2.5, "land")])
    seen = [e.kind for k in range(1000) for e in sched.due(k / 250, (k + 1) / 250)]
    assert seen == ["arm", "takeoff", "land"]


def test_estimator_is_the_default_and_the_flight_says_so(laws):
    doc = {"scenario": {"name": "short", "duration": 2.0},
           "initial": {"state": "hover", "altitude": 3.0}}
    sc = parse_scenario(doc)
    assert sc.estimator == "sensors"
    rec = fly(sc, PARAMS, laws[0])
    assert rec.summary["estimate"] == "estimator"
    assert not rec.summary["diverged"]
    assert abs(rec.column("pd")[-1] + 3.0) < 0.05  # held its hover on the estimator
    assert fly(sc, PARAMS, laws[0], estimate="truth").summary["estimate"] == "truth"
    for spelling in ("estimator", "sensors"):
        d = {**doc, "control": {"estimator": spelling}}
        assert parse_scenario(d).estimator == "sensors"


def test_ground_start_on_the_estimator_takes_off_and_lands(laws):
    sc = load_scenario("takeoff").with_(duration=20.0, land_at=10.0, wind=[])
    rec = fly(sc, PARAMS, laws[0], estimate="estimator")
    assert rec.summary["estimate"] == "estimator"
    alt = -rec.column("pd")
    t = rec.column("t")
    at_rest = alt[0]
    # armed when the estimator passes the pre-arm checks (about 2.2 s), the take-off queued
    # behind the arming as hil-fc queues it: up at 3 m well before the landing
    assert alt[(t > 8.0) & (t < 10.0)].min() > at_rest + 2.5
    assert abs(alt[-1] - at_rest) < 0.05  # back on the ground
    assert rec.column("throttle")[-1] == 0.0  # touchdown: rotor off
