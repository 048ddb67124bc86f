"""State estimator: convergence at rest and in hover, tilted attitude, gyro bias, GNSS delay and
glitches, rejection of bad readings, health and reproducibility."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from controller.estimator import REJECT_REASONS, Estimator, EstimatorConfig
from plant.frames import dcm, euler_to_quat, quat_to_euler
from plant.geodesy import Home
from plant.params import load_params
from plant.readings import GpsReading, ImuReading
from plant.sensors import SensorConfig, SensorSuite
from plant.signals import Estimate
from plant.sim import Simulator
from plant.trim import resting_state, trim
from tests import estimator_reference

G = 9.80665
IMU_DT = 0.004  # s, 250 Hz
PARAMS = load_params()
HOME = Home(*PARAMS.home)


def _attitude_error_deg(q_est: np.ndarray, q_true: np.ndarray) -> float:
    """Angle of the rotation between two attitudes (deg)."""
    w = min(1.0, abs(float(np.dot(q_est, q_true))))
    return math.degrees(2.0 * math.acos(w))


def _heading_error_deg(q_est: np.ndarray, q_true: np.ndarray) -> float:
    d = quat_to_euler(q_est)[2] - quat_to_euler(q_true)[2]
    return abs(math.degrees((d + math.pi) % (2.0 * math.pi) - math.pi))


@dataclasses.dataclass
class Log:
    """Errors of the estimate against truth, one row per IMU sample."""

    t: np.ndarray
    att: np.ndarray  # deg
    heading: np.ndarray  # deg
    pos: np.ndarray  # (n, 3) m
    vel: np.ndarray  # (n, 3) m/s
    healthy: np.ndarray

    def after(self, t0: float, t1: float = math.inf) -> Log:
        m = (self.t >= t0) & (self.t < t1)
        return Log(self.t[m], self.att[m], self.heading[m], self.pos[m], self.vel[m],
                   self.healthy[m])


def _fly_sim(sim: Simulator, u_of_t, seconds: float, sensors: SensorSuite,
             est: Estimator) -> Log:
    """Step a Simulator (4 x 1 ms per IMU sample) and feed its sensors to the estimator."""
    rows = []
    for t, x, vel, imu, fix in estimator_reference.flown(sim, sensors, seconds, u_of_t):
        e = est.update_imu(imu)
        if fix is not None:
            est.update_gps(fix)
        rows.append((t, _attitude_error_deg(e.quat, x[6:10]), _heading_error_deg(e.quat, x[6:10]),
                     *(e.pos_ned - x[0:3]), *(e.vel_ned - vel), est.healthy))
    return _log(rows)


def _fly_static(quat: np.ndarray, seconds: float, sensors: SensorSuite, est: Estimator,
                t0: float = 0.0, pos0=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
                gps: bool = True) -> Log:
    """Constant attitude and velocity (no acceleration) as truth, without the plant."""
    quat = np.asarray(quat, dtype=float)
    force = dcm(quat).T @ np.array([0.0, 0.0, -G])
    vel = np.asarray(vel, dtype=float)
    rows = []
    for k in range(int(round(seconds / IMU_DT))):
        t = t0 + k * IMU_DT
        pos = np.asarray(pos0, dtype=float) + vel * t
        imu = sensors.imu(t, quat, np.zeros(3), force, pos, vel)
        fix = sensors.gps(t, pos, vel)
        e = est.update_imu(imu)
        if gps and fix is not None:
            est.update_gps(fix)
        rows.append((t, _attitude_error_deg(e.quat, quat), _heading_error_deg(e.quat, quat),
                     *(e.pos_ned - pos), *(e.vel_ned - vel), est.healthy))
    return _log(rows)


def _log(rows: list[tuple]) -> Log:
    a = np.array(rows, dtype=float)
    return Log(a[:, 0], a[:, 1], a[:, 2], a[:, 3:6], a[:, 6:9], a[:, 9] > 0.5)


def _converged_estimator(seed: int = 3, seconds: float = 6.0) -> tuple[Estimator, SensorSuite,
                                                                       float]:
    sensors = SensorSuite(SensorConfig(), HOME, seed=seed)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    _fly_static(np.array([1.0, 0.0, 0.0, 0.0]), seconds, sensors, est)
    assert est.healthy
    return est, sensors, seconds


# ----------------------------------------------------------------------------- convergence


def test_at_rest_on_the_ground_converges_within_a_few_seconds() -> None:
    x0 = resting_state(PARAMS, yaw=math.radians(30.0))
    sim = Simulator(PARAMS, x0)
    sensors = SensorSuite(SensorConfig(), HOME, seed=11)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    log = _fly_sim(sim, lambda t: np.zeros(4), 8.0, sensors, est)
    late = log.after(4.0)
    assert late.att.max() < 1.0
    assert late.heading.max() < 3.0
    assert np.hypot(late.pos[:, 0], late.pos[:, 1]).max() < 1.0
    assert np.abs(late.pos[:, 2]).max() < 0.5
    assert late.healthy.all()
    assert not log.healthy[0]
    assert est.health()["stationary"]
    assert sum(est.rejected.values()) == 0


def _fc_on_the_ground(fix_alt_error_m: float) -> np.ndarray:
    """hil-fc's estimator (the flight computer: started at the first 3-D fix, its origin)
    sitting level on the ground at home for 6 s, every fix's altitude off by
    ``fix_alt_error_m``; the estimated down position at each IMU sample (m)."""
    from controller.flight_computer import FlightComputer
    from plant.geodesy import geodetic_to_ned

    sensors = SensorSuite(SensorConfig(), HOME, seed=5)
    fc = FlightComputer(None)
    level, zero = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
    origin: list[Home] = []
    pd = []
    for k in range(int(round(6.0 / IMU_DT))):
        t = k * IMU_DT
        fc.step(sensors.imu(t, level, zero, np.array([0.0, 0.0, -G]), zero, zero), None)
        fix = sensors.gps(t, zero, zero)
        if fix is not None:
            fix = dataclasses.replace(fix, alt_m=fix.alt_m + fix_alt_error_m)
            if not origin:
                origin.append(Home(fix.lat_deg, fix.lon_deg, fix.alt_m))
            fc.update_gps(fix, geodetic_to_ned(origin[0], fix.lat_deg, fix.lon_deg, fix.alt_m))
        e = fc.estimate()
        pd.append(math.nan if e is None else float(e.pos_ned[2]))
    return np.array(pd)


def test_height_is_zero_where_the_vehicle_starts_whatever_the_first_fix_altitude() -> None:
    """PX4's EKF2 with the barometer as height reference: down = 0 where the vehicle starts (the
    barometer at initialisation); the origin's altitude (the first fix's, with its vertical
    noise) serves the geodetic conversions only. With the barometric zero at the first fix's
    altitude (before), the 2 m error of the fix was a 2 m error of the vehicle's height."""
    low, high = _fc_on_the_ground(-2.0), _fc_on_the_ground(2.0)
    late = slice(int(3.0 / IMU_DT), None)
    for pd in (low, high):
        assert np.all(np.abs(pd[late]) < 0.3)  # the baro's noise, not the fix's error
    assert np.max(np.abs(low[late] - high[late])) < 0.01
    # a given zero: down is -(pressure altitude - baro_zero_m), as for a start in the air
    sensors = SensorSuite(SensorConfig(), HOME, seed=5)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m - 10.0)
    log = _fly_static(np.array([1.0, 0.0, 0.0, 0.0]), 3.0, sensors, est)
    assert np.abs(log.after(2.0).pos[:, 2] + 10.0).max() < 0.5  # 10 m above its zero
    with pytest.raises(ValueError, match="baro_zero_m"):
        Estimator(HOME, baro_zero_m=math.nan)


def test_hover_trim_open_loop_then_vane_excitation_errors_bounded() -> None:
    tr = trim(PARAMS, altitude=10.0)
    t_excite = 10.0

    def u(t: float) -> np.ndarray:
        v = tr.u.copy()
        if t >= t_excite:  # small vane sines: the open-loop vehicle rocks and yaws
            s = t - t_excite
            v[1] += 0.05 * math.sin(2 * math.pi * 0.5 * s)
            v[2] += 0.05 * math.sin(2 * math.pi * 0.3 * s + 1.0)
            v[3] += 0.05 * math.sin(2 * math.pi * 0.2 * s)
        return v

    sim = Simulator(PARAMS, tr.x)
    sensors = SensorSuite(SensorConfig(), HOME, seed=4)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    log = _fly_sim(sim, u, 16.0, sensors, est)
    hover = log.after(3.0, t_excite)
    assert hover.att.max() < 1.0
    assert np.abs(hover.vel).max() < 0.3
    assert np.abs(hover.pos).max() < 1.0
    excited = log.after(t_excite)
    assert excited.att.max() < 1.5
    assert np.abs(excited.vel).max() < 0.3
    assert np.abs(excited.pos).max() < 1.0
    assert excited.healthy.all()
    # the excitation really moved the vehicle: heading changed by tens of degrees
    assert abs(math.degrees(quat_to_euler(sim.x[6:10])[2])) > 20.0


def test_tilted_static_attitude_is_recovered() -> None:
    q = euler_to_quat(math.radians(20.0), math.radians(-5.0), math.radians(90.0))
    sensors = SensorSuite(SensorConfig(), HOME, seed=5)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    log = _fly_static(q, 6.0, sensors, est)
    late = log.after(3.0)
    assert late.att.max() < 1.0
    assert late.heading.max() < 3.0
    roll, pitch, yaw = np.degrees(quat_to_euler(est.estimate.quat))
    assert roll == pytest.approx(20.0, abs=1.0)
    assert pitch == pytest.approx(-5.0, abs=1.0)
    assert yaw == pytest.approx(90.0, abs=3.0)


def test_attitude_jump_unconverges_then_filter_recovers() -> None:
    """Truth jumps (the gyro never sees it): the complementary filter itself must pull the
    estimate to the new attitude; health drops while it is far off."""
    sensors = SensorSuite(SensorConfig(), HOME, seed=6)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    _fly_static(np.array([1.0, 0.0, 0.0, 0.0]), 3.0, sensors, est)
    assert est.healthy
    q = euler_to_quat(math.radians(20.0), 0.0, math.radians(90.0))
    log = _fly_static(q, 15.0, sensors, est, t0=3.0)
    assert log.att[0] > 19.0
    assert not log.healthy[int(0.5 / IMU_DT): int(5.0 / IMU_DT)].any()  # flagged within 0.5 s
    late = log.after(16.0)
    assert late.att.max() < 1.0
    assert late.heading.max() < 3.0
    assert late.healthy.all()


def test_gyro_bias_is_estimated() -> None:
    config = SensorConfig(gyro_bias_init_std=0.01, gyro_bias_rw=0.0)
    sensors = SensorSuite(config, HOME, seed=7)
    true_bias = sensors.gyro_bias
    assert np.abs(true_bias).max() > 0.005  # a bias worth estimating (0.3 deg/s)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    q = euler_to_quat(0.0, 0.0, math.radians(-45.0))
    log = _fly_static(q, 15.0, sensors, est)
    np.testing.assert_allclose(est.gyro_bias, true_bias, atol=1e-3)  # 5 % of the largest
    assert np.abs(est.estimate.rates).max() < 0.015  # gyro - bias: noise only (3 sigma 0.009)
    assert log.after(10.0).att.max() < 1.0


# ----------------------------------------------------------------------------- GNSS


@pytest.mark.parametrize("compensated", [True, False])
def test_gps_delay_is_compensated(compensated: bool) -> None:
    """At 5 m/s a 0.1 s old fix is 0.5 m behind: fusing it as current biases the position."""
    sensors = SensorSuite(SensorConfig(), HOME, seed=8)
    delay = 0.1 if compensated else 0.0
    est = Estimator(HOME, EstimatorConfig(gps_delay_s=delay), HOME.alt_m)
    vel = (4.0, 3.0, 0.0)
    log = _fly_static(np.array([1.0, 0.0, 0.0, 0.0]), 12.0, sensors, est, vel=vel)
    late = log.after(6.0)
    along = late.pos[:, 0:2] @ np.array([0.8, 0.6])  # error along the track (m)
    if compensated:
        assert abs(along.mean()) < 0.1
        assert np.abs(late.vel).max() < 0.15
    else:
        assert along.mean() < -0.25


def test_gps_glitch_is_rejected_then_reset_after_persisting() -> None:
    est, sensors, t0 = _converged_estimator(seed=9)
    cfg = est.config
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    force = np.array([0.0, 0.0, -G])
    pos_before = est.estimate.pos_ned.copy()
    fused = []
    n = int(round((cfg.gps_reset_s + 1.0) / IMU_DT))
    for k in range(n):
        t = t0 + k * IMU_DT
        est.update_imu(sensors.imu(t, quat, np.zeros(3), force, np.zeros(3), np.zeros(3)))
        fix = sensors.gps(t, np.array([50.0, 0.0, 0.0]), np.zeros(3))  # receiver jumps 50 m
        if fix is not None:
            fused.append(est.update_gps(fix))
        if k == int(round(1.0 / IMU_DT)):
            assert np.abs(est.estimate.pos_ned - pos_before).max() < 0.5  # not dragged
            assert not est.health()["innovations_ok"]
            assert not est.healthy
    assert est.rejected["gps_pos_innovation"] >= 10
    assert est.gps_resets == 1
    assert fused[-1]
    assert est.estimate.pos_ned[0] == pytest.approx(50.0, abs=1.0)


# ----------------------------------------------------------------------------- bad input


def test_non_finite_readings_are_rejected_and_counted() -> None:
    est, sensors, t0 = _converged_estimator(seed=10)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    force = np.array([0.0, 0.0, -G])
    zero = np.zeros(3)
    good = sensors.imu(t0, quat, zero, force, zero, zero)
    before = est.update_imu(good)

    bad_gyro = dataclasses.replace(good, time_s=t0 + IMU_DT, gyro=np.array([0.0, np.nan, 0.0]))
    assert est.update_imu(bad_gyro) is before  # whole sample rejected, state untouched
    bad_accel = dataclasses.replace(good, time_s=t0 + IMU_DT, accel=np.array([np.inf, 0, -G]))
    assert est.update_imu(bad_accel) is before
    bad_time = dataclasses.replace(good, time_s=math.nan)
    assert est.update_imu(bad_time) is before
    stale = dataclasses.replace(good, time_s=t0)
    assert est.update_imu(stale) is before
    malformed = dataclasses.replace(good, time_s=t0 + IMU_DT, gyro=np.zeros(2))
    assert est.update_imu(malformed) is before

    bad_mag_baro = dataclasses.replace(good, time_s=t0 + IMU_DT,
                                       mag=np.array([np.nan, 0.2, 0.4]), pressure_alt=math.inf)
    e = est.update_imu(bad_mag_baro)  # gyro and accel still used
    assert e.t == pytest.approx(t0 + IMU_DT)
    bad_fix = GpsReading(t0 + IMU_DT, math.nan, HOME.lon_deg, HOME.alt_m, np.zeros(3), 0.5, 0.8,
                         3, 10)
    assert not est.update_gps(bad_fix)
    no_fix = dataclasses.replace(bad_fix, lat_deg=HOME.lat_deg, fix_type=1)
    assert not est.update_gps(no_fix)
    bad_vel = dataclasses.replace(bad_fix, lat_deg=HOME.lat_deg, vel_ned=np.array([0, np.inf, 0]))
    assert not est.update_gps(bad_vel)

    counts = est.rejected
    assert set(counts) == set(REJECT_REASONS)
    assert counts["gyro_nonfinite"] == 2  # NaN and malformed
    assert counts["accel_nonfinite"] == 1
    assert counts["imu_time"] == 2
    assert counts["mag_nonfinite"] == 1
    assert counts["baro_nonfinite"] == 1
    assert counts["gps_nonfinite"] == 2
    assert counts["gps_no_fix"] == 1

    log = _fly_static(quat, 2.0, sensors, est, t0=t0 + 2 * IMU_DT)
    for arr in (est.estimate.pos_ned, est.estimate.vel_ned, est.estimate.quat,
                est.estimate.rates, est.gyro_bias):
        assert np.isfinite(arr).all()
    assert log.att.max() < 1.0
    assert np.abs(log.pos).max() < 1.0
    assert est.healthy


def test_mag_disturbance_skipped_and_rejections_do_not_tilt() -> None:
    est, sensors, t0 = _converged_estimator(seed=12)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    force = np.array([0.0, 0.0, -G])
    zero = np.zeros(3)
    for k in range(250):
        r = sensors.imu(t0 + k * IMU_DT, quat, zero, force, zero, zero)
        est.update_imu(dataclasses.replace(r, mag=r.mag * 3.0))  # a magnet near the sensor
    assert est.rejected["mag_magnitude"] == 250
    assert _attitude_error_deg(est.estimate.quat, quat) < 1.0
    assert not est.health()["mag_ok"]


# ----------------------------------------------------------------------------- health


def test_not_healthy_before_first_fix_healthy_after_convergence() -> None:
    sensors = SensorSuite(SensorConfig(), HOME, seed=13)
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    assert not est.healthy
    level = np.array([1.0, 0.0, 0.0, 0.0])
    _fly_static(level, 5.0, sensors, est, gps=False)
    h = est.health()
    assert h["attitude_converged"] and h["baro_ok"] and h["mag_ok"] and h["gyro_ok"]
    assert not h["gps_fix"] and not h["gps_ok"]
    assert not est.healthy
    log = _fly_static(level, 1.0, sensors, est, t0=5.0)
    assert log.healthy[-1]
    assert est.health()["gps_fix"]
    # timeouts: a stalled IMU or GNSS is noticed when the caller gives the time
    t_last = est.health()["time_s"]
    assert est.health(now_s=t_last + 0.01)["healthy"]
    stalled = est.health(now_s=t_last + 1.0)
    assert not stalled["gyro_ok"] and not stalled["gps_ok"] and not stalled["healthy"]
    est.reset()
    assert not est.healthy
    assert sum(est.rejected.values()) == 0
    assert est.estimate.t == 0.0


def test_reproducible_with_a_seed() -> None:
    def run(seed: int) -> list[Estimate]:
        sensors = SensorSuite(SensorConfig(), HOME, seed=seed)
        est = Estimator(HOME, baro_zero_m=HOME.alt_m)
        out = []
        q = euler_to_quat(0.1, -0.05, 1.0)
        force = dcm(q).T @ np.array([0.0, 0.0, -G])
        for k in range(500):
            t = k * IMU_DT
            out.append(est.update_imu(sensors.imu(t, q, np.zeros(3), force, np.zeros(3),
                                                  np.zeros(3))))
            fix = sensors.gps(t, np.zeros(3), np.zeros(3))
            if fix is not None:
                est.update_gps(fix)
        return out

    a, b, c = run(21), run(21), run(22)
    for ea, eb in zip(a, b, strict=True):
        for name in ("pos_ned", "vel_ned", "quat", "rates"):
            np.testing.assert_array_equal(getattr(ea, name), getattr(eb, name))
    assert not np.array_equal(a[-1].quat, c[-1].quat)


# ----------------------------------------------------------------------------- API


def test_estimate_type_and_config_validation() -> None:
    est = Estimator(HOME, baro_zero_m=HOME.alt_m)
    e = est.update_imu(ImuReading(0.0, np.array([0.0, 0.0, -G]), np.zeros(3),
                                  est.mag_ned_expected, 954.0, 0.0, HOME.alt_m, 15.0))
    assert isinstance(e, Estimate)
    np.testing.assert_allclose(e.quat, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert e.pos_ned.shape == e.vel_ned.shape == e.rates.shape == (3,)
    with pytest.raises(ValueError, match="gps_delay_s"):
        EstimatorConfig(gps_delay_s=1.0, history_s=0.5)
    with pytest.raises(ValueError, match="kp_acc"):
        EstimatorConfig(kp_acc=math.nan)
    with pytest.raises(ValueError, match="unknown"):
        EstimatorConfig.from_dict({"kp_accel": 1.0})
    with pytest.raises(ValueError):
        Estimator((47.0, 8.0, 400.0))  # type: ignore[arg-type]


def test_health_and_counters_are_python_scalars() -> None:
    """The compiled state is read back as Python bool, int and float, never numpy scalars."""
    est, _, _ = _converged_estimator(seed=16, seconds=3.0)
    h = est.health()
    for key, value in h.items():
        if key == "rejected":
            assert all(type(n) is int for n in value.values())
        elif key.endswith("_resets"):
            assert type(value) is int, key
        elif key in ("time_s", "pos_std_m") or key.endswith(("_deg", "_ratio")):
            assert type(value) is float, key
        else:
            assert type(value) is bool, key
    assert type(est.healthy) is bool
    assert type(est.gps_resets) is int and type(est.baro_resets) is int
    for arr in (est.gyro_bias, est.accel_bias_ned, est.position_std, est.velocity_std):
        assert arr.dtype == np.float64 and arr.shape == (3,)


def test_baro_step_is_rejected_then_accepted_when_it_persists() -> None:
    est, sensors, t0 = _converged_estimator(seed=15)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    force = np.array([0.0, 0.0, -G])
    zero = np.zeros(3)
    n = int(round((est.config.baro_reset_s + 0.5) / IMU_DT))
    for k in range(n):
        r = sensors.imu(t0 + k * IMU_DT, quat, zero, force, zero, zero)
        est.update_imu(dataclasses.replace(r, pressure_alt=r.pressure_alt + 20.0))
        if k == int(round(0.5 / IMU_DT)):
            assert abs(est.estimate.pos_ned[2]) < 0.3  # the step is not followed ...
            assert not est.health()["innovations_ok"]
    assert est.rejected["baro_innovation"] >= int(est.config.baro_reset_s / IMU_DT)
    assert est.baro_resets == 1  # ... until it has persisted for baro_reset_s
    assert est.estimate.pos_ned[2] == pytest.approx(-20.0, abs=0.5)
    assert est.health()["innovations_ok"]


# ----------------------------------------------------------------------------- reference


def _first_difference(a: np.ndarray, b: np.ndarray) -> str:
    if a.shape != b.shape or a.dtype != b.dtype:
        return f"shape {a.shape} {a.dtype} != {b.shape} {b.dtype}"
    equal = a == b
    if a.dtype.kind == "f":
        equal |= np.isnan(a) & np.isnan(b)
    bad = np.argwhere(~equal)
    i = tuple(int(k) for k in bad[0])
    return f"{len(bad)} values differ, first at {i}: {a[i]!r} != {b[i]!r}"


def test_reference_runs_are_reproduced_exactly() -> None:
    """Every output of the reference runs (tests/estimator_reference.py: rest, flight, GNSS
    jump, barometer step, bad readings of every kind, time going backwards, magnetometer
    disturbance, IMU gaps, alignment, hil-fc's interface) is bit for bit what the pure-Python
    estimator gave when tests/data/estimator_reference.npz was written."""
    ref = np.load(estimator_reference.PATH)
    new = estimator_reference.generate()
    assert sorted(new) == sorted(ref.files)
    for key in ref.files:
        if key == "log":
            continue
        a, b = new[key], ref[key]
        same = (a.dtype == b.dtype and a.shape == b.shape
                and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
        assert same, f"{key}: {_first_difference(a, b)}"
    log_new, log_ref = json.loads(str(new["log"])), json.loads(str(ref["log"]))
    assert list(log_new) == list(log_ref)
    for run, entries in log_ref.items():
        assert len(log_new[run]) == len(entries), run
        for got, want in zip(log_new[run], entries, strict=True):
            assert got == want, f"{run}: {got} != {want}"
