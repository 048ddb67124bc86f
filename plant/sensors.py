"""Sensor models: IMU (accelerometer, gyroscope, magnetometer, barometer), GNSS and truth.

`SensorSuite` turns truth quantities into the readings a PX4-class flight controller gets
(`plant.readings`). Noise is white Gaussian per sample; the accelerometer and gyroscope biases
start at a random turn-on value and then random-walk. Everything is drawn from numpy
Generators seeded by `seed` (one stream for the IMU, one for the GNSS, so the GNSS call pattern
does not change the IMU noise): the same seed and the same calls give identical readings.

`SensorSuite.imu` is the 250 Hz hot path: no scipy, no pymap3d, the magnetic field is computed
once at construction and the barometer uses the closed-form ICAO troposphere.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from plant.frames import quat_to_dcm
from plant.geodesy import (
    Home,
    LocalGeodetic,
    isa_troposphere,
    magnetic_field_ned,
    ned_to_geodetic,
    pressure_altitude,
)
from plant.readings import GpsReading, ImuReading, TruthSample

__all__ = ["SensorConfig", "SensorSuite"]

_NOISE_BLOCK = 1024  # IMU noise rows drawn per refill (fixed: same draws whatever the calls)
_IMU_NOISE_COLS = 16  # accel 3, gyro 3, mag 3, baro 1, accel bias walk 3, gyro bias walk 3
_T_EPS = 1e-9  # s, tolerance on scheduled times
_NOISE_FIELDS = (
    "accel_noise_std",
    "gyro_noise_std",
    "accel_bias_init_std",
    "gyro_bias_init_std",
    "accel_bias_rw",
    "gyro_bias_rw",
    "mag_noise_std",
    "baro_noise_std",
    "gps_pos_noise_h",
    "gps_pos_noise_v",
    "gps_vel_noise",
)


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Noise and timing of the sensors. Defaults are those of a PX4-class autopilot IMU
    (MPU-6000 / ICM-20689 class at 250 Hz), an MS5611-class barometer and a u-blox M8-class
    GNSS receiver.

    Attributes
    ----------
    accel_noise_std : float
        Accelerometer white noise per sample (m/s^2).
    gyro_noise_std : float
        Gyroscope white noise per sample (rad/s).
    accel_bias_init_std : float
        Accelerometer turn-on bias per axis, residual after calibration (m/s^2).
    gyro_bias_init_std : float
        Gyroscope turn-on bias per axis, residual after calibration (rad/s).
    accel_bias_rw : float
        Accelerometer bias random walk (m/s^2 per sqrt(s)).
    gyro_bias_rw : float
        Gyroscope bias random walk (rad/s per sqrt(s)).
    mag_noise_std : float
        Magnetometer white noise per sample (gauss).
    baro_noise_std : float
        Barometer white noise per sample (Pa); 1 Pa is about 8 cm near sea level.
    gps_rate_hz : float
        GNSS fix rate (Hz), positive.
    gps_delay_s : float
        Latency of a fix: it reports the truth of `gps_delay_s` earlier (s).
    gps_pos_noise_h : float
        GNSS horizontal position noise per axis (m).
    gps_pos_noise_v : float
        GNSS vertical position noise (m).
    gps_vel_noise : float
        GNSS velocity noise per axis (m/s).
    gps_eph_m, gps_epv_m : float
        Horizontal and vertical accuracy the receiver reports (m).
    gps_satellites : int
        Satellites visible the receiver reports.
    """

    accel_noise_std: float = 0.02
    gyro_noise_std: float = 0.003
    accel_bias_init_std: float = 0.02
    gyro_bias_init_std: float = 0.001
    accel_bias_rw: float = 0.003
    gyro_bias_rw: float = 4e-5
    mag_noise_std: float = 0.003
    baro_noise_std: float = 1.0
    gps_rate_hz: float = 10.0
    gps_delay_s: float = 0.1
    gps_pos_noise_h: float = 0.3
    gps_pos_noise_v: float = 0.5
    gps_vel_noise: float = 0.05
    gps_eph_m: float = 0.5
    gps_epv_m: float = 0.8
    gps_satellites: int = 10

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            name, value = field.name, getattr(self, field.name)
            if field.type in (int, "int"):
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"sensor config key {name!r} must be an integer: {value!r}")
                if value < 0:
                    raise ValueError(f"sensor config key {name!r} must be >= 0: {value!r}")
                object.__setattr__(self, name, int(value))
                continue
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise ValueError(f"sensor config key {name!r} must be a number: {value!r}")
            value = float(value)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"sensor config key {name!r} must be finite and >= 0: {value}")
            object.__setattr__(self, name, value)
        if self.gps_rate_hz <= 0.0:
            raise ValueError(f"sensor config key 'gps_rate_hz' must be > 0: {self.gps_rate_hz}")

    @classmethod
    def from_dict(cls, config: Mapping[str, Any]) -> SensorConfig:
        """Build a configuration from a table (e.g. a scenario file's ``[sensors]``).

        Parameters
        ----------
        config : mapping
            Field names (see the class attributes, with their units) to values; missing
            fields keep their defaults.

        Returns
        -------
        SensorConfig

        Raises
        ------
        ValueError
            On an unknown key or a bad value; the message names the key.
        """
        if not isinstance(config, Mapping):
            raise ValueError(f"sensor config must be a table, got {config!r}")
        known = {f.name for f in dataclasses.fields(cls)}
        for key in config:
            if key not in known:
                raise ValueError(f"unknown sensor config key {key!r}; known: {sorted(known)}")
        return cls(**dict(config))

    @classmethod
    def noiseless(cls, **overrides: Any) -> SensorConfig:
        """A configuration with every noise and bias zero (rates and delays kept).

        Parameters
        ----------
        **overrides
            Fields to set as well (units as in the class attributes).

        Returns
        -------
        SensorConfig
        """
        zero: dict[str, Any] = dict.fromkeys(_NOISE_FIELDS, 0.0)
        zero.update(overrides)
        return cls.from_dict(zero)


def _vec(name: str, value: Any, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _floats(name: str, value: Any, n: int) -> list[float]:
    """`value` as n Python floats (shape checked; finiteness is checked by the caller)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr.tolist()


def _raise_non_finite(**arrays: Any) -> None:
    """Slow path: name the first non-finite input."""
    for name, value in arrays.items():
        arr = np.asarray(value, dtype=np.float64)
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr}")
    raise ValueError("sensor model produced a non-finite value from finite inputs")


def _unit_quat(value: Any) -> tuple[float, float, float, float]:
    w, x, y, z = _floats("quat", value, 4)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not abs(norm - 1.0) <= 1e-3:  # also catches NaN and inf
        raise ValueError(f"quat must be a finite unit quaternion (w, x, y, z), norm {norm}")
    return w / norm, x / norm, y / norm, z / norm


def _time(t: Any) -> float:
    try:
        out = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"t must be a number, got {t!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"t must be finite, got {out}")
    return out


class SensorSuite:
    """The vehicle's sensors, seeded and reproducible.

    Parameters
    ----------
    config : SensorConfig or mapping
        Noise and timing (a mapping goes through `SensorConfig.from_dict`).
    home : Home
        Origin of the NED frame; sets the magnetic field and the altitude of pos_ned = 0.
    seed : int
        Seed of the noise generators.
    decimal_year : float
        Date for the World Magnetic Model (decimal year), default 2026.9.

    Raises
    ------
    ValueError
        On a bad config, home, seed or date.
    """

    def __init__(
        self, config: SensorConfig, home: Home, seed: int, decimal_year: float = 2026.9
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if isinstance(config, Mapping):
            config = SensorConfig.from_dict(config)
        if not isinstance(config, SensorConfig):
            raise ValueError(f"config must be a SensorConfig or a table, got {config!r}")
        if not isinstance(home, Home):
            raise ValueError(f"home must be a Home, got {home!r}")
        self.config = config
        self.home = home
        self.seed = int(seed)
        self.decimal_year = decimal_year
        self.mag_ned = magnetic_field_ned(home, decimal_year)  # gauss
        self._local = LocalGeodetic(home)  # fast path for truth at 250 Hz
        self._mag_ned = tuple(self.mag_ned.tolist())
        imu_seq, gps_seq = np.random.SeedSequence(self.seed).spawn(2)
        self._imu_rng = np.random.default_rng(imu_seq)
        self._gps_rng = np.random.default_rng(gps_seq)
        c = config
        self._accel_bias = (c.accel_bias_init_std * self._imu_rng.standard_normal(3)).tolist()
        self._gyro_bias = (c.gyro_bias_init_std * self._imu_rng.standard_normal(3)).tolist()
        self._noise: list[list[float]] = []
        self._noise_i = 0
        self._imu_last_t: float | None = None
        self._gps_buf: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._gps_period = 1.0 / c.gps_rate_hz
        self._gps_next = -math.inf
        self._gps_last_t = -math.inf

    def _noise_row(self) -> list[float]:
        if self._noise_i >= len(self._noise):
            block = self._imu_rng.standard_normal((_NOISE_BLOCK, _IMU_NOISE_COLS))
            self._noise = block.tolist()
            self._noise_i = 0
        row = self._noise[self._noise_i]
        self._noise_i += 1
        return row

    def imu(
        self,
        t: float,
        quat: np.ndarray,
        rates: np.ndarray,
        specific_force_body: np.ndarray,
        pos_ned: np.ndarray,
        vel_ned: np.ndarray,
    ) -> ImuReading:
        """One IMU sample: accelerometer, gyroscope, magnetometer and barometer.

        Parameters
        ----------
        t : float
            Simulation time (s), non-decreasing between calls (it sets the bias walk step).
        quat : array_like, shape (4,)
            Attitude, unit quaternion (w, x, y, z) body FRD to NED.
        rates : array_like, shape (3,)
            Body rates p, q, r (rad/s).
        specific_force_body : array_like, shape (3,)
            Specific force (non-gravitational acceleration) in body FRD (m/s^2);
            (0, 0, -9.80665) at rest level.
        pos_ned : array_like, shape (3,)
            Position about home (m); altitude is ``home.alt_m - pos_ned[2]``.
        vel_ned : array_like, shape (3,)
            Velocity NED (m/s); checked, not used (no airspeed sensor on the saucer).

        Returns
        -------
        ImuReading
            accel (m/s^2), gyro (rad/s), mag (gauss) in body FRD; abs_pressure (hPa),
            pressure_alt (m), temperature (degC), diff_pressure 0 (hPa).

        Raises
        ------
        ValueError
            If an input has the wrong shape or is not finite (the message names it), the
            quaternion is not of unit norm, or `t` goes backwards.
        """
        # Hot path (250 Hz): plain floats, one finiteness check on the results.
        t = _time(t)
        qw, qx, qy, qz = _unit_quat(quat)
        p, q, r = _floats("rates", rates, 3)
        fx, fy, fz = _floats("specific_force_body", specific_force_body, 3)
        pos = _floats("pos_ned", pos_ned, 3)
        vel = _floats("vel_ned", vel_ned, 3)
        last = self._imu_last_t
        if last is not None and t < last:
            raise ValueError(f"t = {t} s is earlier than the previous IMU sample ({last} s)")
        dt = 0.0 if last is None else t - last
        self._imu_last_t = t
        c = self.config
        n = self._noise_row()
        ab, gb = self._accel_bias, self._gyro_bias
        if dt > 0.0:
            ka = c.accel_bias_rw * math.sqrt(dt)
            kg = c.gyro_bias_rw * math.sqrt(dt)
            ab[0] += ka * n[10]
            ab[1] += ka * n[11]
            ab[2] += ka * n[12]
            gb[0] += kg * n[13]
            gb[1] += kg * n[14]
            gb[2] += kg * n[15]
        sa, sg, sm = c.accel_noise_std, c.gyro_noise_std, c.mag_noise_std
        accel = (fx + ab[0] + sa * n[0], fy + ab[1] + sa * n[1], fz + ab[2] + sa * n[2])
        gyro = (p + gb[0] + sg * n[3], q + gb[1] + sg * n[4], r + gb[2] + sg * n[5])
        m = quat_to_dcm(qw, qx, qy, qz)
        bn, be, bd = self._mag_ned
        mag = (
            m[0] * bn + m[3] * be + m[6] * bd + sm * n[6],
            m[1] * bn + m[4] * be + m[7] * bd + sm * n[7],
            m[2] * bn + m[5] * be + m[8] * bd + sm * n[8],
        )
        altitude = self.home.alt_m - pos[2]
        if not math.isfinite(altitude):
            _raise_non_finite(pos_ned=pos_ned)
        pressure, temperature = isa_troposphere(altitude)
        pressure += c.baro_noise_std * n[9]
        if not math.isfinite(sum(accel) + sum(gyro) + sum(mag) + pressure + sum(pos) + sum(vel)):
            _raise_non_finite(
                rates=rates,
                specific_force_body=specific_force_body,
                pos_ned=pos_ned,
                vel_ned=vel_ned,
            )
        return ImuReading(
            time_s=t,
            accel=np.array(accel),
            gyro=np.array(gyro),
            mag=np.array(mag),
            abs_pressure=pressure / 100.0,
            diff_pressure=0.0,
            pressure_alt=pressure_altitude(pressure),
            temperature=temperature - 273.15,
        )

    @property
    def accel_bias(self) -> np.ndarray:
        """Current accelerometer bias in body FRD (m/s^2), a copy."""
        return np.array(self._accel_bias)

    @property
    def gyro_bias(self) -> np.ndarray:
        """Current gyroscope bias in body FRD (rad/s), a copy."""
        return np.array(self._gyro_bias)

    def _delayed_truth(self, t_meas: float) -> tuple[np.ndarray, np.ndarray] | None:
        buf = self._gps_buf
        while len(buf) >= 2 and buf[1][0] <= t_meas:
            buf.popleft()
        t0, p0, v0 = buf[0]
        if t_meas < t0 - _T_EPS:
            return None  # not yet `gps_delay_s` of history
        if len(buf) == 1 or t_meas <= t0:
            return p0, v0
        t1, p1, v1 = buf[1]
        f = (t_meas - t0) / (t1 - t0)
        return p0 + f * (p1 - p0), v0 + f * (v1 - v0)

    def gps(self, t: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> GpsReading | None:
        """Feed the GNSS receiver the truth at `t`; return a fix when one is due.

        Call it at least at the fix rate (typically at every IMU sample). Fixes come at
        multiples of ``1 / gps_rate_hz`` and report the truth ``gps_delay_s`` earlier,
        interpolated linearly in a buffer of past samples, plus noise. A fix that would
        need truth from before the first call is skipped (None).

        Parameters
        ----------
        t : float
            Simulation time (s), non-decreasing between calls.
        pos_ned : array_like, shape (3,)
            Position about home (m).
        vel_ned : array_like, shape (3,)
            Velocity NED (m/s).

        Returns
        -------
        GpsReading or None
            The fix (time_s is `t`, the time it is output; lat/lon in deg, alt in m, vel_ned
            in m/s, eph/epv in m, fix_type 3), or None when no fix is due.

        Raises
        ------
        ValueError
            If an input has the wrong shape or is not finite, or `t` goes backwards.
        """
        t = _time(t)
        pos = _vec("pos_ned", pos_ned, 3).copy()
        vel = _vec("vel_ned", vel_ned, 3).copy()
        if t < self._gps_last_t:
            raise ValueError(f"t = {t} s is earlier than the previous GNSS sample")
        self._gps_last_t = t
        self._gps_buf.append((t, pos, vel))
        if t < self._gps_next - _T_EPS:
            return None
        period = self._gps_period
        self._gps_next = (math.floor(t / period + _T_EPS) + 1) * period
        c = self.config
        delayed = self._delayed_truth(t - c.gps_delay_s)
        if delayed is None:
            return None
        pos_d, vel_d = delayed
        n = self._gps_rng.standard_normal(6)
        noise_pos = n[0:3] * (c.gps_pos_noise_h, c.gps_pos_noise_h, c.gps_pos_noise_v)
        lat, lon, alt = ned_to_geodetic(self.home, pos_d + noise_pos)
        return GpsReading(
            time_s=t,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            vel_ned=vel_d + c.gps_vel_noise * n[3:6],
            eph_m=c.gps_eph_m,
            epv_m=c.gps_epv_m,
            fix_type=3,
            satellites_visible=c.gps_satellites,
        )

    def truth(
        self,
        t: float,
        quat: np.ndarray,
        rates: np.ndarray,
        pos_ned: np.ndarray,
        vel_ned: np.ndarray,
        specific_force_body: np.ndarray,
        wind_ned: np.ndarray,
    ) -> TruthSample:
        """Ground truth for HIL_STATE_QUATERNION and logs (no noise).

        Parameters
        ----------
        t : float
            Simulation time (s).
        quat : array_like, shape (4,)
            Attitude, unit quaternion (w, x, y, z) body to NED.
        rates : array_like, shape (3,)
            Body rates (rad/s).
        pos_ned : array_like, shape (3,)
            Position about home (m).
        vel_ned : array_like, shape (3,)
            Velocity NED (m/s).
        specific_force_body : array_like, shape (3,)
            Specific force in body FRD (m/s^2).
        wind_ned : array_like, shape (3,)
            Air velocity NED (m/s); airspeed is ``|vel_ned - wind_ned|``.

        Returns
        -------
        TruthSample
            With geodetic position (deg, deg, m) from :class:`plant.geodesy.LocalGeodetic` (pymap3d
            to second order about home) and true airspeed (m/s).

        Raises
        ------
        ValueError
            If an input has the wrong shape or is not finite; the message names it.
        """
        t = _time(t)
        q = np.array(_unit_quat(quat))
        rates = _vec("rates", rates, 3).copy()
        pos = _vec("pos_ned", pos_ned, 3).copy()
        vel = _vec("vel_ned", vel_ned, 3).copy()
        force = _vec("specific_force_body", specific_force_body, 3).copy()
        wind = _vec("wind_ned", wind_ned, 3)
        lat, lon, alt = self._local.to_geodetic(pos)
        return TruthSample(
            time_s=t,
            quat=q,
            rates=rates,
            pos_ned=pos,
            vel_ned=vel,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            accel_body=force,
            airspeed=float(np.linalg.norm(vel - wind)),
        )
