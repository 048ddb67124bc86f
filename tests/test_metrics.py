"""controller.metrics: settling against the setpoint and against the final value, tracking
errors, position hold; checked on records whose answers are known in closed form."""

import math

import numpy as np
import pytest

from controller.metrics import attitude_summary, position_summary

DT = 0.004
GUST = 20.0


def _lean_record(final_pitch=8.0, tau=0.5, wander=0.0):
    """Hover, then from the gust the pitch setpoint slews to ``final_pitch`` at 15 deg/s and the
    pitch follows it with a first-order lag ``tau`` (plus a slow ``wander`` of the setpoint
    itself about its final value, which the attitude follows exactly)."""
    t = np.arange(0.0, 40.0, DT)
    after = np.clip(t - GUST, 0.0, None)
    sp = np.minimum(final_pitch, 15.0 * after) + wander * np.sin(0.5 * after) * (t >= GUST)
    pitch = sp.copy()
    for k in range(1, len(t)):  # first-order lag behind the setpoint
        pitch[k] = pitch[k - 1] + DT / tau * (sp[k - 1] - pitch[k - 1])
    zeros = np.zeros_like(t)
    setpoints = np.column_stack([zeros, sp, zeros])
    return t, zeros, pitch, zeros, setpoints


def _first_within(t, err, band):
    """Reference: the first time after the gust from which |err| stays within band."""
    out = np.flatnonzero((t >= GUST) & (np.abs(err) > band))
    return 0.0 if out.size == 0 else t[out[-1] + 1] - GUST


def test_a_hover_that_holds_its_new_lean_is_settled_on_both_references():
    t, roll, pitch, yaw, sp = _lean_record()
    s = attitude_summary(t, roll, pitch, yaw, gust_time=GUST, setpoint_deg=sp)
    assert s["settling_reference"] == "setpoint"
    assert s["settling_time_s"] == s["settling_time_to_setpoint_s"]
    assert s["settling_time_to_setpoint_s"] == pytest.approx(
        _first_within(t, pitch - sp[:, 1], 1.0), abs=1e-9)
    assert s["settling_time_to_final_s"] == pytest.approx(
        _first_within(t, pitch - 8.0, 1.0), abs=1e-9)
    # the lean is 8 deg off the pre-gust attitude: that is a deviation, not a failure to settle
    assert s["peak_pitch_dev_deg"] == pytest.approx(8.0, abs=1e-3)
    assert 0.0 < s["settling_time_to_setpoint_s"] <= s["settling_time_to_final_s"] < 2.0
    # a first-order lag behind a 15 deg/s ramp trails it by 15 tau = 7.5 deg at most
    assert s["peak_pitch_tracking_error_deg"] == pytest.approx(
        np.max(np.abs(pitch - sp[:, 1])[t >= GUST]), rel=1e-12)


def test_a_wandering_setpoint_followed_exactly_is_settled_to_it_but_not_to_a_final_value():
    t, roll, pitch, yaw, sp = _lean_record(wander=1.5, tau=DT)
    s = attitude_summary(t, roll, pitch, yaw, gust_time=GUST, setpoint_deg=sp)
    assert s["settling_time_to_setpoint_s"] is not None
    assert s["settling_time_to_setpoint_s"] < 1.0
    assert s["settling_time_to_final_s"] is None  # the attitude keeps moving 1.5 deg about it
    assert s["settling_time_s"] == s["settling_time_to_setpoint_s"]


def test_without_setpoints_the_final_value_is_the_reference():
    t, roll, pitch, yaw, _ = _lean_record()
    s = attitude_summary(t, roll, pitch, yaw, gust_time=GUST)
    assert s["settling_reference"] == "final value"
    assert s["settling_time_to_setpoint_s"] is None
    assert s["settling_time_s"] == s["settling_time_to_final_s"]
    assert s["peak_pitch_tracking_error_deg"] is None


def test_setpoints_on_their_own_clock_are_held_between_samples():
    t, roll, pitch, yaw, sp = _lean_record()
    every = 25  # a setpoint stream at 10 Hz against 250 Hz attitude
    ts, sps = t[::every] + 1e-6, sp[::every]
    s = attitude_summary(t, roll, pitch, yaw, gust_time=GUST, setpoint_deg=sps, setpoint_t=ts)
    k = np.searchsorted(ts, t, side="right") - 1
    held = np.where(k[:, None] >= 0, sps[np.maximum(k, 0)], np.nan)
    err = np.abs(pitch - held[:, 1])
    out = np.flatnonzero((t >= GUST) & ~(err <= 1.0))
    assert s["settling_time_to_setpoint_s"] == pytest.approx(t[out[-1] + 1] - GUST, abs=1e-9)
    # no setpoint after a time: not settled (unknown is outside the band)
    s = attitude_summary(t, roll, pitch, yaw, gust_time=GUST, setpoint_deg=sps[:10],
                         setpoint_t=ts[:10] + 100.0)
    assert s["settling_time_to_setpoint_s"] is None


def test_yaw_setpoint_error_is_wrapped():
    t = np.arange(0.0, 30.0, 0.01)
    yaw = np.full_like(t, 179.5)
    sp = np.column_stack([0 * t, 0 * t, np.full_like(t, -179.8)])
    s = attitude_summary(t, 0 * t, 0 * t, yaw, gust_time=GUST, setpoint_deg=sp)
    assert s["settling_time_to_setpoint_s"] == 0.0
    assert s["peak_yaw_tracking_error_deg"] == pytest.approx(0.7, abs=1e-9)


def test_bad_setpoints_are_refused_naming_the_shape():
    t = np.arange(0.0, 30.0, 0.1)
    with pytest.raises(ValueError, match="setpoint_deg must have shape"):
        attitude_summary(t, 0 * t, 0 * t, 0 * t, gust_time=GUST, setpoint_deg=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="setpoint_t must be increasing"):
        attitude_summary(t, 0 * t, 0 * t, 0 * t, gust_time=GUST, setpoint_deg=np.zeros((3, 3)),
                         setpoint_t=[0.0, 2.0, 1.0])


def test_position_return_time_and_error():
    t = np.arange(0.0, 40.0, DT)
    after = np.clip(t - GUST, 0.0, None)
    # pushed 1.5 m downwind, then back with a 3 s time constant
    north = 1.5 * (1.0 - np.exp(-after / 0.5)) * np.exp(-after / 3.0)
    pos = np.column_stack([north, 0 * t, np.full_like(t, -3.0)])
    s = position_summary(t, pos, [0.0, 0.0, -3.0], gust_time=GUST, band_m=0.3)
    assert s["max_position_error_m"] == pytest.approx(np.max(north), rel=1e-12)
    ref = np.flatnonzero((t >= GUST) & (north > 0.3))
    assert s["position_return_time_s"] == pytest.approx(t[ref[-1] + 1] - GUST, abs=1e-9)
    assert s["final_position_error_m"] == pytest.approx(north[-1], rel=1e-12)
    # held away from the point: never back; a landing after `until` is not scored
    s = position_summary(t, pos + [1.0, 0, 0], [0.0, 0.0, -3.0], gust_time=GUST)
    assert s["position_return_time_s"] is None
    landing = pos.copy()
    landing[t >= 35.0, 2] = 0.0
    s = position_summary(t, landing, [0.0, 0.0, -3.0], gust_time=GUST, until=35.0)
    assert math.isclose(s["final_position_error_m"], north[t < 35.0][-1])
    with pytest.raises(ValueError, match="pos_ned must have shape"):
        position_summary(t, pos[:, :2], [0, 0, 0], gust_time=GUST)
