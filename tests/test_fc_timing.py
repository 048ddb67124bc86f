"""hil-fc's timing: the simulator watchdog with PX4's timeouts and severities (issue 16 item 5),
and ``--land-at`` honoured at the control step (issue 16 item 7)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import hil.fc_process as fcp
from hil.fc_process import FlightController
from hil.wire import mavlink2
from tests.hil_helpers import free_port

M = mavlink2


class _Zero:
    def update(self, t_s, estimate, target):
        return (0.0, 0.0, 0.0, 0.0)


def _sensor(t_s: float) -> object:
    return M.MAVLink_hil_sensor_message(int(t_s * 1e6), 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.2, 0.0,
                                        0.4, 1000.0, 0.0, 100.0, 20.0, 0x1FFF, 0)


@pytest.fixture
def fc():
    """A flight controller whose simulator link leads nowhere (samples are handed to it) and
    whose STATUSTEXTs are recorded."""
    f = FlightController(_Zero(), sim_url=f"tcp:127.0.0.1:{free_port()}", gcs_urls=[])
    f.texts = []
    f.autopilot.statustext = lambda severity, text: f.texts.append((severity, text))
    yield f
    f.close()


def test_a_short_stall_is_a_warning_after_it_recovered_a_loss_is_critical(fc):
    t, now = 0.004, 1000.0
    fc.handle_sim([_sensor(t)], now)
    # silent 0.1 s (beyond SIM_STALL_S, short of PX4's 300 ms sensor timeout): health cleared,
    # nothing said yet
    fc.check_sim(now + 0.1)
    assert fc.counts["sim_stalls"] == 1 and fc.counts["sim_losses"] == 0
    assert not fc.autopilot.health.all_ok(now + 0.1)
    assert fc.texts == []
    # back after 0.15 s: a WARNING, with the stall's length
    fc.handle_sim([_sensor(t + 0.004)], now + 0.15)
    assert fc.texts == [(M.MAV_SEVERITY_WARNING, "simulator stalled 0.15 s: sensors back")]
    # another stall within STALL_TEXT_INTERVAL_S: counted, said with the next one
    fc.check_sim(now + 0.3)
    fc.handle_sim([_sensor(t + 0.008)], now + 0.35)
    assert len(fc.texts) == 1 and fc.counts["sim_stalls"] == 2
    fc._stall_text_at -= fcp.STALL_TEXT_INTERVAL_S  # the interval has passed
    fc.check_sim(now + 0.5)
    fc.handle_sim([_sensor(t + 0.012)], now + 0.6)
    assert fc.texts[-1] == (M.MAV_SEVERITY_WARNING,
                            "simulator stalled 0.25 s, 1 more before: sensors back")
    # silent beyond SIM_LOSS_S (PX4's sensor timeout): lost, CRITICAL once; back: NOTICE
    fc.check_sim(now + 0.7)
    fc.check_sim(now + 0.6 + fcp.SIM_LOSS_S + 0.01)
    fc.check_sim(now + 2.0)
    critical = [x for s, x in fc.texts if s == M.MAV_SEVERITY_CRITICAL]
    assert critical == ["simulator lost: no sensors for 0.31 s, not commanding"]
    fc.handle_sim([_sensor(t + 0.016)], now + 2.5)
    assert fc.texts[-1] == (M.MAV_SEVERITY_NOTICE, "simulator back after 1.90 s: sensors healthy")
    assert fc.counts["sim_losses"] == 1 and fc.counts["sim_stalls"] == 4


def test_watchdog_timeouts_are_px4s():
    # PX4's sensors module declares a sensor failed after SENSOR_TIMEOUT = 300 ms of silence
    assert fcp.SIM_LOSS_S == pytest.approx(0.3)
    assert fcp.SIM_STALL_S < fcp.SIM_LOSS_S


def test_land_at_is_honoured_at_the_control_step(fc):
    """--land-at T: the landing starts at the first control step at or after T (simulated
    time), and that step already flies it. (hil-demo's land command, a station process started
    at T that then connected and waited for telemetry, reached the FC at 36.1 s for 32.)"""
    from controller.modes import FlightState

    fc.land_at_s = 1.0
    ap, est = fc.autopilot, fc.fc  # the flight computer, on truth
    states = {}
    for k in range(1, 300):  # 250 Hz steps up to 1.196 s
        t = 0.004 * k
        now = 1000.0 + t
        est.update_truth(SimpleNamespace(time_s=t, pos_ned=np.zeros(3), vel_ned=np.zeros(3),
                                         quat=np.array([1.0, 0.0, 0.0, 0.0]),
                                         rates=np.zeros(3)))
        ap.health.gps(now, 3)
        fc.handle_sim([_sensor(t)], now)
        if k == 10:  # ready: arm and take off (as a ground station would)
            assert ap.sm.arm(ap.status(now)).accepted
            assert ap.sm.takeoff(ap.status(now), altitude_m=3.0).accepted
        states[round(t, 3)] = ap.sm.state
    assert states[0.996] is FlightState.TAKING_OFF
    assert states[1.0] is FlightState.LANDING  # at the step of t = 1.000 s exactly
    assert ap.sm.target().descent_rate_max > 0 and fc._landed_at


def test_the_sensor_values_are_the_wires():
    """hil-fc hands HIL_SENSOR's fields to the flight computer as hil.wire decodes them."""
    from controller import flight_computer as fcm
    from hil.wire import hil_sensor_to_imu

    m = M.MAVLink_hil_sensor_message(4000, 0.1, -0.2, -9.7, 0.01, -0.02, 0.03, 0.21, 0.02,
                                     0.43, 954.3, 0.0, 488.5, 11.5, 0x1FFF, 0)
    imu = hil_sensor_to_imu(m)
    v = np.array(fcp._imu_values(m))
    assert np.array_equal(v[fcm.IMU_GYRO:fcm.IMU_GYRO + 3], imu.gyro)
    assert np.array_equal(v[fcm.IMU_ACCEL:fcm.IMU_ACCEL + 3], imu.accel)
    assert np.array_equal(v[fcm.IMU_MAG:fcm.IMU_MAG + 3], imu.mag)
    assert (v[fcm.IMU_PRESSURE_ALT], v[fcm.IMU_ABS_PRESSURE], v[fcm.IMU_TEMPERATURE]) == (
        imu.pressure_alt, imu.abs_pressure, imu.temperature)
    assert m.time_usec * fcp.lr.USEC == imu.time_s
