"""Sensor models and the geodesy under them: noiseless truth, noise statistics, GNSS timing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ambiance import Atmosphere
from pygeomag import GeoMag

from plant.geodesy import (
    Home,
    geodetic_to_ned,
    isa,
    isa_troposphere,
    magnetic_field_ned,
    ned_to_geodetic,
    pressure_altitude,
)
from plant.sensors import SensorConfig, SensorSuite

HOME = Home(47.397742, 8.545594, 488.0)  # PX4's default SITL home (Zurich)
G = 9.80665
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
ZERO = np.zeros(3)
AT_REST = np.array([0.0, 0.0, -G])
IMU_DT = 0.004  # s, 250 Hz


def _noiseless(**overrides: float) -> SensorSuite:
    return SensorSuite(SensorConfig.noiseless(**overrides), HOME, seed=0)


def _wmm_gauss(home: Home, year: float) -> np.ndarray:
    r = GeoMag().calculate(glat=home.lat_deg, glon=home.lon_deg, alt=home.alt_m / 1e3, time=year)
    return np.array([r.x, r.y, r.z]) * 1e-5  # nT -> gauss


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def test_noiseless_imu_at_rest_level_reads_truth() -> None:
    reading = _noiseless().imu(0.0, LEVEL, ZERO, AT_REST, ZERO, ZERO)
    np.testing.assert_array_equal(reading.accel, AT_REST)
    np.testing.assert_array_equal(reading.gyro, ZERO)
    np.testing.assert_allclose(reading.mag, _wmm_gauss(HOME, 2026.9), rtol=1e-12)
    assert 0.4 < np.linalg.norm(reading.mag) < 0.55  # about 0.48 G in Zurich
    atm = Atmosphere(HOME.alt_m)
    assert reading.abs_pressure == pytest.approx(float(atm.pressure[0]) / 100.0, rel=1e-10)
    assert reading.temperature == pytest.approx(float(atm.temperature[0]) - 273.15, abs=1e-9)
    assert reading.pressure_alt == pytest.approx(HOME.alt_m, abs=1e-6)
    assert reading.diff_pressure == 0.0
    assert reading.time_s == 0.0


def test_barometer_follows_altitude() -> None:
    reading = _noiseless().imu(0.0, LEVEL, ZERO, AT_REST, np.array([5.0, 3.0, -120.0]), ZERO)
    p_pa, t_k, _ = isa(HOME.alt_m + 120.0)
    assert reading.abs_pressure == pytest.approx(p_pa / 100.0, rel=1e-10)
    assert reading.temperature == pytest.approx(t_k - 273.15, abs=1e-9)
    assert reading.pressure_alt == pytest.approx(HOME.alt_m + 120.0, abs=1e-6)


def test_magnetometer_rotates_with_attitude() -> None:
    bn, be, bd = magnetic_field_ned(HOME, 2026.9)
    suite = _noiseless()
    # yaw 90 deg: the nose points east, the right wing south
    mag = suite.imu(0.0, _yaw_quat(math.pi / 2), ZERO, AT_REST, ZERO, ZERO).mag
    np.testing.assert_allclose(mag, [be, -bn, bd], atol=1e-12)
    # roll 180 deg: the right wing points west, the belly up
    roll = np.array([0.0, 1.0, 0.0, 0.0])
    mag = suite.imu(0.0, roll, ZERO, AT_REST, ZERO, ZERO).mag
    np.testing.assert_allclose(mag, [bn, -be, -bd], atol=1e-12)
    # pitch +90 deg: the nose points up
    pitch = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])
    mag = suite.imu(0.0, pitch, ZERO, AT_REST, ZERO, ZERO).mag
    np.testing.assert_allclose(mag, [-bd, be, bn], atol=1e-12)


def test_rates_and_specific_force_pass_through() -> None:
    rates = np.array([0.1, -0.2, 0.3])
    force = np.array([1.0, 2.0, -11.0])
    reading = _noiseless().imu(0.0, _yaw_quat(1.0), rates, force, ZERO, ZERO)
    np.testing.assert_allclose(reading.gyro, rates, rtol=0, atol=1e-15)
    np.testing.assert_allclose(reading.accel, force, rtol=0, atol=1e-15)


def _run_imu(suite: SensorSuite, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    accel, gyro, mag, baro = [], [], [], []
    for k in range(n):
        r = suite.imu(k * IMU_DT, LEVEL, ZERO, AT_REST, ZERO, ZERO)
        accel.append(r.accel)
        gyro.append(r.gyro)
        mag.append(r.mag)
        baro.append(r.abs_pressure)
    return np.array(accel), np.array(gyro), np.array(mag), np.array(baro)


def test_white_noise_has_the_configured_std() -> None:
    config = SensorConfig(
        accel_bias_init_std=0.0, gyro_bias_init_std=0.0, accel_bias_rw=0.0, gyro_bias_rw=0.0
    )
    accel, gyro, mag, baro = _run_imu(SensorSuite(config, HOME, seed=3), 20_000)
    np.testing.assert_allclose(accel.std(axis=0), config.accel_noise_std, rtol=0.03)
    np.testing.assert_allclose(gyro.std(axis=0), config.gyro_noise_std, rtol=0.03)
    np.testing.assert_allclose(mag.std(axis=0), config.mag_noise_std, rtol=0.03)
    assert (baro * 100.0).std() == pytest.approx(config.baro_noise_std, rel=0.03)
    np.testing.assert_allclose(accel.mean(axis=0), AT_REST, atol=4 * 0.02 / math.sqrt(20_000))
    assert np.abs(gyro.mean(axis=0)).max() < 4 * 0.003 / math.sqrt(20_000)


def test_bias_random_walk_increments_have_the_configured_std() -> None:
    config = SensorConfig.noiseless(accel_bias_rw=0.01, gyro_bias_rw=0.001)
    accel, gyro, _, _ = _run_imu(SensorSuite(config, HOME, seed=4), 20_000)
    step = math.sqrt(IMU_DT)
    np.testing.assert_allclose(np.diff(accel, axis=0).std(axis=0), 0.01 * step, rtol=0.03)
    np.testing.assert_allclose(np.diff(gyro, axis=0).std(axis=0), 0.001 * step, rtol=0.03)


def test_turn_on_bias_is_drawn_from_the_seed() -> None:
    config = SensorConfig.noiseless(accel_bias_init_std=0.05)
    biases = np.array([SensorSuite(config, HOME, seed=s).accel_bias for s in range(400)])
    assert biases.std() == pytest.approx(0.05, rel=0.08)
    reading = SensorSuite(config, HOME, seed=9).imu(0.0, LEVEL, ZERO, AT_REST, ZERO, ZERO)
    np.testing.assert_allclose(reading.accel - AT_REST, SensorSuite(config, HOME, 9).accel_bias)


def test_same_seed_same_readings_different_seed_different() -> None:
    def run(seed: int, with_gps: bool) -> list:
        suite = SensorSuite(SensorConfig(), HOME, seed=seed)
        out = []
        for k in range(300):
            t = k * IMU_DT
            pos = np.array([0.1 * t, 0.0, -t])
            r = suite.imu(t, _yaw_quat(0.01 * k), ZERO, AT_REST, pos, ZERO)
            out.append(np.concatenate([r.accel, r.gyro, r.mag, [r.abs_pressure]]))
            if with_gps:
                fix = suite.gps(t, pos, ZERO)
                if fix is not None:
                    out.append(np.array([fix.lat_deg, fix.lon_deg, fix.alt_m, *fix.vel_ned]))
        return out

    a, b = run(7, True), run(7, True)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = run(8, True)
    assert not np.array_equal(a[10], c[10])
    # the GNSS draws from its own stream: calling it leaves the IMU noise unchanged
    imu_only = run(7, False)
    imu_with = [x for x in a if len(x) == 10]
    for x, y in zip(imu_only, imu_with, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    "ned",
    [[0.0, 0.0, 0.0], [1.0, 2.0, -3.0], [1500.0, -800.0, -120.0], [-3.0e4, 2.0e4, 50.0]],
)
def test_geodetic_round_trip_within_a_millimetre(ned: list[float]) -> None:
    lat, lon, alt = ned_to_geodetic(HOME, ned)
    np.testing.assert_allclose(geodetic_to_ned(HOME, lat, lon, alt), ned, rtol=0, atol=1e-3)
    lat2, lon2, _ = ned_to_geodetic(HOME, [111_000.0, 0.0, 0.0])
    assert lat2 == pytest.approx(HOME.lat_deg + 1.0, abs=0.01)  # 1 deg of latitude ~ 111 km
    assert lon2 == pytest.approx(HOME.lon_deg, abs=1e-9)


def test_geodetic_batch_equals_single() -> None:
    pts = np.array([[1.0, 2.0, -3.0], [1500.0, -800.0, -120.0]])
    lat, lon, alt = ned_to_geodetic(HOME, pts)
    for i, p in enumerate(pts):
        assert (lat[i], lon[i], alt[i]) == pytest.approx(ned_to_geodetic(HOME, p), abs=1e-12)
    np.testing.assert_allclose(geodetic_to_ned(HOME, lat, lon, alt), pts, atol=1e-3)


def test_gps_fix_round_trips_to_the_truth() -> None:
    suite = _noiseless(gps_delay_s=0.0)
    pos = np.array([123.4, -56.7, -89.0])
    fix = suite.gps(0.0, pos, np.array([1.0, 2.0, 3.0]))
    assert fix is not None
    np.testing.assert_allclose(
        geodetic_to_ned(HOME, fix.lat_deg, fix.lon_deg, fix.alt_m), pos, rtol=0, atol=1e-3
    )
    np.testing.assert_array_equal(fix.vel_ned, [1.0, 2.0, 3.0])
    assert (fix.fix_type, fix.satellites_visible) == (3, 10)
    assert fix.eph_m > 0.0 and fix.epv_m > 0.0


@pytest.mark.parametrize("call_dt", [IMU_DT, 1.0 / 300.0])
def test_gps_rate_and_delay_are_honoured(call_dt: float) -> None:
    suite = _noiseless()  # 10 Hz, 0.1 s delay
    speed = 2.0  # m/s north
    fixes = []
    for k in range(round(2.0 / call_dt) + 1):
        t = k * call_dt
        fix = suite.gps(t, np.array([speed * t, 0.0, 0.0]), np.array([t, 0.0, 0.0]))
        if fix is not None:
            fixes.append(fix)
    times = np.array([f.time_s for f in fixes])
    assert len(fixes) == 20  # 0.1, 0.2, ... 2.0 s; the fix due at 0 has no delayed truth
    np.testing.assert_allclose(np.diff(times), 0.1, atol=call_dt + 1e-9)
    for fix in fixes:
        north = geodetic_to_ned(HOME, fix.lat_deg, fix.lon_deg, fix.alt_m)[0]
        assert north == pytest.approx(speed * (fix.time_s - 0.1), abs=1e-3)
        assert fix.vel_ned[0] == pytest.approx(fix.time_s - 0.1, abs=1e-9)


def test_gps_noise_has_the_configured_std() -> None:
    config = SensorConfig(
        gps_pos_noise_h=0.4,
        gps_pos_noise_v=0.7,
        gps_vel_noise=0.1,
        gps_delay_s=0.0,
        gps_rate_hz=1000.0,
    )
    suite = SensorSuite(config, HOME, seed=5)
    fixes = [suite.gps(k * 1e-3, ZERO, ZERO) for k in range(3000)]
    lat = np.array([f.lat_deg for f in fixes])
    lon = np.array([f.lon_deg for f in fixes])
    alt = np.array([f.alt_m for f in fixes])
    ned = geodetic_to_ned(HOME, lat, lon, alt)
    np.testing.assert_allclose(ned.std(axis=0), [0.4, 0.4, 0.7], rtol=0.05)
    vel = np.array([f.vel_ned for f in fixes])
    np.testing.assert_allclose(vel.std(axis=0), 0.1, rtol=0.05)


def test_truth_sample() -> None:
    suite = _noiseless()
    pos = np.array([10.0, 20.0, -30.0])
    sample = suite.truth(
        1.5,
        _yaw_quat(0.3),
        np.array([0.1, 0.0, 0.0]),
        pos,
        np.array([3.0, 4.0, 0.0]),
        AT_REST,
        np.array([0.0, 4.0, 0.0]),
    )
    assert sample.airspeed == pytest.approx(3.0)
    assert (sample.lat_deg, sample.lon_deg, sample.alt_m) == pytest.approx(
        ned_to_geodetic(HOME, pos)
    )
    assert sample.alt_m == pytest.approx(HOME.alt_m + 30.0, abs=1e-3)
    np.testing.assert_allclose(sample.quat, _yaw_quat(0.3))
    np.testing.assert_array_equal(sample.accel_body, AT_REST)


def test_fast_troposphere_matches_ambiance() -> None:
    alts = np.linspace(-400.0, 11_000.0, 200)
    atm = Atmosphere(alts)
    fast = np.array([isa_troposphere(h) for h in alts])
    # 3e-7 apart below sea level, where ambiance starts from the tabulated -5 km base pressure
    np.testing.assert_allclose(fast[:, 0], atm.pressure, rtol=1e-6)
    above = alts >= 0.0
    np.testing.assert_allclose(fast[above, 0], atm.pressure[above], rtol=1e-10)
    np.testing.assert_allclose(fast[:, 1], atm.temperature, rtol=1e-12)
    np.testing.assert_allclose([pressure_altitude(p) for p in fast[:, 0]], alts, atol=1e-6)
    p, t, rho = isa(alts)
    np.testing.assert_allclose(p, atm.pressure, rtol=1e-12)
    np.testing.assert_allclose(rho, atm.density, rtol=1e-12)
    assert isa(0.0) == pytest.approx((101_325.0, 288.15, 1.225), rel=1e-6)
    assert isa_troposphere(15_000.0)[0] == pytest.approx(float(Atmosphere(15_000.0).pressure[0]))


def test_magnetic_field_is_cached_and_fresh() -> None:
    a = magnetic_field_ned(HOME, 2026.9)
    a[0] = 99.0
    np.testing.assert_allclose(magnetic_field_ned(HOME, 2026.9), _wmm_gauss(HOME, 2026.9))
    with pytest.raises(ValueError, match="decimal_year"):
        magnetic_field_ned(HOME, 2040.0)
    with pytest.raises(ValueError, match="decimal_year"):
        magnetic_field_ned(HOME, math.nan)


@pytest.mark.parametrize(
    ("config", "key"),
    [
        ({"gyro_noise": 0.01}, "gyro_noise"),
        ({"accel_noise_std": -0.1}, "accel_noise_std"),
        ({"mag_noise_std": math.nan}, "mag_noise_std"),
        ({"baro_noise_std": "1 Pa"}, "baro_noise_std"),
        ({"gps_rate_hz": 0.0}, "gps_rate_hz"),
        ({"gps_delay_s": True}, "gps_delay_s"),
        ({"gps_satellites": 9.5}, "gps_satellites"),
    ],
)
def test_bad_config_is_rejected_naming_the_key(config: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        SensorConfig.from_dict(config)


def test_config_from_dict_and_noiseless() -> None:
    config = SensorConfig.from_dict({"gps_rate_hz": 5, "gyro_noise_std": 0.01})
    assert config.gps_rate_hz == 5.0 and config.gyro_noise_std == 0.01
    quiet = SensorConfig.noiseless()
    assert quiet.accel_noise_std == quiet.gyro_bias_rw == quiet.gps_pos_noise_h == 0.0
    assert quiet.gps_rate_hz == 10.0 and quiet.gps_delay_s == 0.1
    suite = SensorSuite({"gps_rate_hz": 5.0}, HOME, seed=1)
    assert suite.config.gps_rate_hz == 5.0
    with pytest.raises(ValueError, match="gps_rat"):
        SensorSuite({"gps_rat": 5.0}, HOME, seed=1)


@pytest.mark.parametrize("index", [0, 2])
@pytest.mark.parametrize(
    "name", ["quat", "rates", "specific_force_body", "pos_ned", "vel_ned", "t"]
)
def test_imu_rejects_non_finite_inputs_naming_them(name: str, index: int) -> None:
    args = {
        "t": 0.0,
        "quat": LEVEL.copy(),
        "rates": ZERO.copy(),
        "specific_force_body": AT_REST.copy(),
        "pos_ned": ZERO.copy(),
        "vel_ned": ZERO.copy(),
    }
    if name == "t":
        args["t"] = math.nan
    else:
        args[name][index] = math.nan
    with pytest.raises(ValueError, match=f"{name} must"):
        _noiseless().imu(**args)


def test_gps_truth_and_home_reject_bad_inputs() -> None:
    suite = _noiseless()
    with pytest.raises(ValueError, match="pos_ned"):
        suite.gps(0.0, np.array([0.0, math.inf, 0.0]), ZERO)
    with pytest.raises(ValueError, match="vel_ned"):
        suite.gps(0.0, ZERO, np.array([math.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="wind_ned"):
        suite.truth(0.0, LEVEL, ZERO, ZERO, ZERO, AT_REST, np.array([math.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="rates"):
        suite.imu(0.0, LEVEL, np.zeros(2), AT_REST, ZERO, ZERO)
    with pytest.raises(ValueError, match="quat"):
        suite.imu(0.0, np.array([2.0, 0.0, 0.0, 0.0]), ZERO, AT_REST, ZERO, ZERO)
    with pytest.raises(ValueError, match="lat_deg"):
        Home(91.0, 8.0, 400.0)
    with pytest.raises(ValueError, match="alt_m"):
        Home(47.0, 8.0, math.nan)
    with pytest.raises(ValueError, match="ned"):
        ned_to_geodetic(HOME, [0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="lat_deg"):
        geodetic_to_ned(HOME, 95.0, 8.0, 400.0)


def test_time_must_not_go_backwards() -> None:
    suite = _noiseless()
    suite.imu(1.0, LEVEL, ZERO, AT_REST, ZERO, ZERO)
    with pytest.raises(ValueError, match="earlier"):
        suite.imu(0.5, LEVEL, ZERO, AT_REST, ZERO, ZERO)
    suite.gps(1.0, ZERO, ZERO)
    with pytest.raises(ValueError, match="earlier"):
        suite.gps(0.5, ZERO, ZERO)


def test_sample_equals_imu_truth_and_gps_from_the_state_parts() -> None:
    """The hot path (`sample`, from the plant state) and the checked per-sensor methods run
    the same models: the same seed and inputs give identical readings."""
    from plant.frames import dcm

    config = SensorConfig(gps_delay_s=0.05)
    hot, parts = SensorSuite(config, HOME, seed=5), SensorSuite(config, HOME, seed=5)
    rng = np.random.default_rng(2)
    x = np.zeros(17)
    x[6] = 1.0
    fixes = 0
    for k in range(400):
        t = k * IMU_DT
        x[0:6] += rng.normal(scale=0.05, size=6)
        x[6:10] += rng.normal(scale=0.01, size=4)
        x[6:10] /= np.linalg.norm(x[6:10])
        x[10:13] = rng.normal(scale=0.3, size=3)
        force = rng.normal(size=3) + AT_REST
        wind = rng.normal(size=3)
        imu, truth, fix = hot.sample(t, x, force, wind)
        vel = truth.vel_ned
        np.testing.assert_allclose(vel, dcm(x[6:10]) @ x[3:6], rtol=0, atol=1e-14)
        for a, b in ((imu, parts.imu(t, x[6:10], x[10:13], force, x[0:3], vel)),
                     (truth, parts.truth(t, x[6:10], x[10:13], x[0:3], vel, force, wind))):
            assert type(a) is type(b)
            for name in a.__slots__:
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        fix2 = parts.gps(t, x[0:3], vel)
        assert (fix is None) == (fix2 is None)
        if fix is not None:
            fixes += 1
            for name in fix.__slots__:
                np.testing.assert_array_equal(getattr(fix, name), getattr(fix2, name))
    assert fixes == 15  # 0.1 s .. 1.5 s (the fix due at 0 has no delayed truth yet)
    np.testing.assert_array_equal(hot.accel_bias, parts.accel_bias)
    np.testing.assert_array_equal(hot.gyro_bias, parts.gyro_bias)


def test_sample_rejects_bad_inputs_naming_them_and_changes_nothing() -> None:
    suite, twin = _noiseless(), _noiseless()
    x = np.zeros(17)
    x[6] = 1.0
    with pytest.raises(ValueError, match="x must have shape"):
        suite.sample(0.0, np.zeros(13), AT_REST, ZERO)
    with pytest.raises(ValueError, match="wind_ned must have shape"):
        suite.sample(0.0, x, AT_REST, np.zeros(2))
    bad = x.copy()
    bad[4] = math.nan
    with pytest.raises(ValueError, match="x must be finite"):
        suite.sample(0.0, bad, AT_REST, ZERO)
    with pytest.raises(ValueError, match="specific_force_body must be finite"):
        suite.sample(0.0, x, np.array([0.0, math.inf, 0.0]), ZERO)
    bad = x.copy()
    bad[6] = 2.0
    with pytest.raises(ValueError, match="quat"):
        suite.sample(0.0, bad, AT_REST, ZERO)
    # lists and non-contiguous arrays are converted
    wide = np.zeros((17, 2))
    wide[:, 0] = x
    a = suite.sample(0.0, wide[:, 0], list(AT_REST), [0.0, 0.0, 0.0])
    b = twin.sample(0.0, x, AT_REST, ZERO)
    assert a[0].time_s == b[0].time_s
    np.testing.assert_array_equal(a[0].accel, b[0].accel)
    np.testing.assert_array_equal(a[1].quat, b[1].quat)
    with pytest.raises(ValueError, match="earlier"):
        suite.sample(-1.0, x, AT_REST, ZERO)
    imu, truth, _ = suite.sample(1.0, x, AT_REST, ZERO, truth=False)
    assert truth is None and imu.time_s == 1.0


def test_batch_sensors_equal_each_vehicles_sensor_suite_bit_for_bit() -> None:
    """BatchSensors (the compiled per-vehicle path of the closed loop) gives, vehicle by
    vehicle, exactly what SensorSuite.sample gives for that vehicle's seed: IMU, truth and GNSS
    fixes, past the first IMU noise block (1024 samples) and many GNSS noise blocks."""
    from plant.sensors import GPS_ALT, GPS_LAT, GPS_LON, GPS_VN, BatchSensors

    config = SensorConfig(gps_delay_s=0.1)
    seeds = [0, 7, 123456]
    batch = BatchSensors(config, HOME, seeds)
    singles = [SensorSuite(config, HOME, seed=s) for s in seeds]
    rng = np.random.default_rng(4)
    n = len(seeds)
    x = np.zeros((n, 17))
    x[:, 6] = 1.0
    fixes = 0
    for k in range(1100):
        t = k * IMU_DT
        x[:, 0:6] += rng.normal(scale=0.05, size=(n, 6))
        x[:, 6:10] += rng.normal(scale=0.01, size=(n, 4))
        x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1)[:, None]
        x[:, 10:13] = rng.normal(scale=0.3, size=(n, 3))
        force = rng.normal(size=(n, 3)) + AT_REST
        wind = rng.normal(size=(n, 3))
        out, fix, has = batch.sample(t, x, force, wind)
        for i, s in enumerate(singles):
            imu, truth, gps = s.sample(t, x[i], force[i], wind[i])
            np.testing.assert_array_equal(out[i, 0:3], imu.accel)
            np.testing.assert_array_equal(out[i, 3:6], imu.gyro)
            np.testing.assert_array_equal(out[i, 6:9], imu.mag)
            assert out[i, 9] / 100.0 == imu.abs_pressure
            assert out[i, 11] == imu.pressure_alt
            assert out[i, 10] - 273.15 == imu.temperature
            np.testing.assert_array_equal(out[i, 12:16], truth.quat)
            np.testing.assert_array_equal(out[i, 22:25], truth.vel_ned)
            assert (out[i, 28], out[i, 29], out[i, 30], out[i, 31]) == (
                truth.lat_deg, truth.lon_deg, truth.alt_m, truth.airspeed)
            assert bool(has[i]) == (gps is not None)
            if gps is not None:
                fixes += 1
                assert (fix[i, GPS_LAT], fix[i, GPS_LON], fix[i, GPS_ALT]) == (
                    gps.lat_deg, gps.lon_deg, gps.alt_m)
                np.testing.assert_array_equal(fix[i, GPS_VN:GPS_VN + 3], gps.vel_ned)
    assert fixes == n * 43  # 0.1 s .. 4.3 s
    for i, s in enumerate(singles):
        np.testing.assert_array_equal(batch.accel_bias()[i], s.accel_bias)
        np.testing.assert_array_equal(batch.gyro_bias()[i], s.gyro_bias)
