"""A clean flight (issue 14): spool-up and yaw feed-forward at take-off, touchdown detection and
throttle cut at landing, position hold with integral action through the 3 m/s gust, and the
attitude settling to its setpoint on the estimator. The offline loop flies take-off and landing
through hil-fc's own state machine and law adapter (sim/offline.py), so these figures are
hil-fc's logic."""

import math

import numpy as np
import pytest

from controller.design import make_law
from controller.flight_computer import N_IMU, FlightComputer
from controller.land_detector import (
    GROUND_CONTACT,
    LANDED,
    LNDMC_TRIG_TIME,
    LNDMC_Z_VEL_MAX,
    MAYBE_LANDED,
    LandDetector,
)
from controller.spoolup import COM_SPOOLUP_TIME_S, IDLE_THROTTLE_FRACTION, MPC_TKO_RAMP_T_S
from plant.params import load_params
from plant.scenario import load_scenario
from plant.signals import Estimate, Target, TruthSample
from plant.state import make_state
from plant.trim import resting_state
from sim.offline import TAKEOFF_AT_S, fly

PARAMS = load_params()
GUST = 20.0


@pytest.fixture(scope="module")
def doc(paper_gains):
    return paper_gains[0]


@pytest.fixture(scope="module")
def takeoff(doc):
    return fly(load_scenario("takeoff"), PARAMS, make_law(doc, "h2hinf"))


@pytest.fixture(scope="module")
def paper(doc):
    return fly(load_scenario("paper"), PARAMS, make_law(doc, "h2hinf"))


def test_takeoff_spools_up_then_ramps_and_keeps_the_yaw_vanes_unsaturated(takeoff):
    t, thr = takeoff.column("t"), takeoff.column("throttle")
    yaw, yaw_vane = takeoff.column("yaw_deg"), takeoff.column("yaw_vane")
    alt = -takeoff.column("pd")
    idle = IDLE_THROTTLE_FRACTION * 0.5649
    # spool-up: from rest to idle throttle over COM_SPOOLUP_TIME, the vehicle still on its feet
    spool = (t > TAKEOFF_AT_S) & (t < TAKEOFF_AT_S + COM_SPOOLUP_TIME_S)
    assert np.all(thr[spool] <= idle * (t[spool] - TAKEOFF_AT_S) / COM_SPOOLUP_TIME_S + 0.01)
    assert np.all(alt[spool] < alt[0] + 0.01)
    # then the ceiling ramps to full over MPC_TKO_RAMP_T: the rotor reaches hover slowly
    ramp = (t >= TAKEOFF_AT_S + COM_SPOOLUP_TIME_S) & (t < TAKEOFF_AT_S + COM_SPOOLUP_TIME_S
                                                      + MPC_TKO_RAMP_T_S)
    tau = t[ramp] - TAKEOFF_AT_S - COM_SPOOLUP_TIME_S
    assert np.all(thr[ramp] <= idle + (1.0 - idle) * tau / MPC_TKO_RAMP_T_S + 0.01)
    climb = t < 15.0
    assert np.max(np.abs(yaw_vane[climb])) < 0.999  # the yaw vanes never saturate
    assert np.max(np.abs(yaw[climb] - yaw[0])) <= 1.0  # yaw transient at most 1 deg
    assert np.max(alt[(t > 10.0) & (t < 20.0)]) == pytest.approx(3.0 + alt[0], abs=0.3)


def test_landing_detects_touchdown_cuts_the_throttle_and_keeps_the_vanes_unsaturated(takeoff):
    t, thr, alt = takeoff.column("t"), takeoff.column("throttle"), -takeoff.column("pd")
    land_at = load_scenario("takeoff").land_at
    rest = alt[0]
    contact = np.flatnonzero((t > land_at) & (alt < rest + 0.01))[0]  # feet carry the weight
    cut = np.flatnonzero((t > t[contact]) & (thr == 0.0))[0]
    assert t[cut] - t[contact] <= 0.5
    assert np.all(thr[cut:] == 0.0)  # it stays cut: landed, then disarmed
    vanes = np.column_stack([takeoff.column(c) for c in ("roll_vane", "pitch_vane",
                                                         "yaw_vane")])
    assert np.max(np.abs(vanes[t > land_at])) < 0.999
    assert alt[-1] < rest + 0.01


def test_position_hold_returns_within_0_3_m_within_10_s_of_the_gust(paper):
    s = paper.summary
    assert s["position_band_m"] == 0.3
    assert s["position_return_time_s"] is not None and s["position_return_time_s"] <= 10.0
    assert s["max_position_error_m"] > 0.3  # the gust did push it away
    # and on truth the attitude settles to its setpoint, holding the new lean into the wind
    assert s["settling_time_to_setpoint_s"] is not None and s["settling_time_to_setpoint_s"] <= 3
    assert s["settling_time_to_final_s"] is not None
    assert s["final_pitch_deg"] > 5.0


def test_on_the_estimator_the_attitude_settles_to_its_setpoint_within_3_s(doc):
    sc = load_scenario("paper").with_(estimator="sensors")
    s = fly(sc, PARAMS, make_law(doc, "h2hinf")).summary
    assert s["settling_reference"] == "setpoint"
    assert s["settling_time_to_setpoint_s"] is not None
    assert s["settling_time_to_setpoint_s"] <= 3.0
    assert s["position_return_time_s"] is not None and s["position_return_time_s"] <= 10.0


def _on_truth(doc, state: np.ndarray) -> FlightComputer:
    """The flight computer of the gains document flying on a fixed truth (a plant state)."""
    fc = FlightComputer(make_law(doc, "h2hinf"), source="truth")
    e = Estimate.from_state(0.0, state)
    fc.update_truth(TruthSample(0.0, e.quat, e.rates, e.pos_ned, e.vel_ned, 0.0, 0.0, 0.0,
                                np.zeros(3), 0.0))
    return fc


def _steps(fc: FlightComputer, target: Target, n: int):
    for k in range(n):
        fc.step(np.concatenate([[0.004 * k], np.zeros(N_IMU)]), target)
        yield fc.command()


def test_horizontal_integral_is_bounded_by_the_tilt_limit(doc):
    """Held 20 m from its target in still air (a position it cannot reach, estimate frozen), the
    velocity integral grows only until its own acceleration is the tilt limit's, g tan 25 deg."""
    fc = _on_truth(doc, make_state(pos_ned=(0.0, 0.0, -3.0)))
    for _ in _steps(fc, Target(np.array([20.0, 0.0, -3.0])), 250 * 60):
        pass
    g = fc.law.gains
    integral_accel = g.vel_i * fc._st[3]  # the law's state row: the velocity integral (north)
    assert 0.0 < integral_accel <= 9.80665 * math.tan(g.max_tilt) + 1e-9


def test_a_hover_start_has_no_spool_up_and_no_yaw_feed_forward(doc):
    fc = _on_truth(doc, make_state(pos_ned=(0.0, 0.0, -3.0)))
    for c in _steps(fc, Target(np.array([0.0, 0.0, -3.0])), 50):
        assert c.throttle == pytest.approx(doc["trim"]["u"][0], rel=1e-3)
        assert c.yaw == pytest.approx(doc["trim"]["u"][3], abs=1e-6)


def test_spool_up_yaw_feed_forward_opposes_the_spin_up_reaction(doc):
    """On the ground at the start of the take-off ramp the throttle rises: the law's rotor model
    predicts a spin-up, whose reaction (+z on the body) the yaw vanes are set against."""
    fc = _on_truth(doc, resting_state(PARAMS))
    tgt = Target(np.array([0.0, 0.0, -3.0]))
    yaws = [c.yaw for c in _steps(fc, tgt, int(250 * COM_SPOOLUP_TIME_S) + 100)]
    assert min(yaws) < doc["trim"]["u"][3] - 0.05


def test_land_detector_stages_as_px4():
    """Ground contact needs a commanded descent, low height, no vertical motion and low thrust
    for a third of LNDMC_TRIG_TIME; maybe landed adds a throttle cut and no rotation; landed
    follows; any criterion failing drops the stage at once."""
    det = LandDetector(0.56)
    dt = 0.004
    ground, still, calm = np.array([0.0, 0.0, -0.25]), np.zeros(3), np.zeros(3)
    third = LNDMC_TRIG_TIME / 3.0

    def run(seconds, t0, pos=ground, vel=still, rates=calm, thr=0.5, descending=True):
        t = t0
        for _ in range(int(round(seconds / dt))):
            det.update(t, pos, vel, rates, thr, descending)
            t += dt
        return t

    t = run(2.0, 0.0, descending=False)  # hovering low: no descent commanded, no contact
    assert det.stage == 0
    t = run(2.0, t, pos=np.array([0.0, 0.0, -2.0]))  # descending but high: no contact
    assert det.stage == 0
    t = run(2.0, t, vel=np.array([0.0, 0.0, 2 * LNDMC_Z_VEL_MAX]))  # still sinking
    assert det.stage == 0
    t = run(third - 3 * dt, t)
    assert det.stage == 0
    t = run(6 * dt, t)
    assert det.stage == GROUND_CONTACT
    t = run(1.0, t)  # throttle not cut: no further
    assert det.stage == GROUND_CONTACT
    t = run(third + 3 * dt, t, thr=0.0)
    assert det.stage == MAYBE_LANDED
    t = run(dt, t, thr=0.0, rates=np.array([1.0, 0.0, 0.0]))  # rocking: back at once
    assert det.stage == GROUND_CONTACT
    t = run(2 * third + 6 * dt, t, thr=0.0)
    assert det.stage == LANDED
    # the thresholds widen once maybe landed: a vertical speed of 1.5 x LNDMC_Z_VEL_MAX holds
    t = run(0.2, t, thr=0.0, vel=np.array([0.0, 0.0, 1.5 * LNDMC_Z_VEL_MAX]))
    assert det.stage == LANDED
    run(dt, t, thr=0.0, vel=np.array([0.0, 0.0, 3.0 * LNDMC_Z_VEL_MAX]))
    assert det.stage == 0
    with pytest.raises(ValueError, match="hover throttle"):
        LandDetector(1.5)
