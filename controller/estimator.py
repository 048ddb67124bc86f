"""State estimator of the flight controller: attitude, gyro bias, position and velocity.

Pure Python on plain floats (no MAVLink, no scipy): `Estimator.update_imu` runs at 250 Hz
inside a loop that must go many times faster than real time, so its hot path allocates only the
small arrays of the `Estimate` it returns.

Attitude
    A Mahony complementary filter (explicit complementary filter on SO(3)) on the gyroscope,
    with two correction terms and an integral (gyro bias) term:

    * the accelerometer corrects roll and pitch (the measured specific-force direction against
      the estimated "up" direction), only while ``| |accel| - g |`` is within
      ``accel_gate * g``, so that manoeuvres do not tilt the estimate;
    * the magnetometer corrects heading only: the measured field is rotated to NED and its
      horizontal direction compared with the World Magnetic Model field expected at home
      (`plant.geodesy.magnetic_field_ned`), so the heading is true heading, declination included,
      and a magnetic disturbance cannot tilt roll or pitch.

    Two gain sets: while the vehicle is stationary (gyro and accelerometer steady about their
    1 s means) the accelerometer reads gravity alone and high gains (``kp_acc_static``
    ...) converge the attitude and learn the gyro bias within seconds; otherwise low
    gains (``kp_acc`` ...) trust the gyro, so that the horizontal accelerations of flight
    (which an accelerometer cannot tell from tilt) move the estimate little. The bias is not
    integrated while a residual is large (over 3 deg tilt, 5 deg heading).

    The first usable sample aligns the attitude directly (accelerometer down, magnetometer
    north: TRIAD); for ``startup_s`` after alignment the proportional gains are multiplied by
    ``startup_gain`` and no bias is integrated. Rates are ``gyro - bias``.

Position and velocity
    Three independent 3-state Kalman filters, one per NED axis, on ``[position, velocity,
    accelerometer bias]``. They predict with the accelerometer rotated to NED plus gravity and
    are corrected by the barometer (down position ``-(pressure_alt - home.alt_m)``, every IMU
    sample) and by GNSS (north/east position, and velocity on all three axes). GNSS altitude is
    not fused: the barometer holds the vertical. No barometer offset is estimated:
    ``pressure_alt`` at home is taken to be ``home.alt_m``.

    GNSS delay: a fix describes the vehicle ``gps_delay_s`` before its time stamp. The filter
    keeps a short history (``history_s``) of its position and velocity, forms the innovation
    against the state interpolated at the delayed time (plus every correction applied since, so
    a correction is never counted twice) and applies the correction to the current state with
    the current gain. The measurement noise is not inflated.

Robustness
    Every reading is checked before it touches the state: a non-finite or malformed value,
    a time stamp going backwards, a GNSS fix of poor quality and an innovation beyond
    ``innovation_gate`` standard deviations are rejected and counted by reason in
    `Estimator.rejected`. A non-finite gyroscope or accelerometer rejects the whole IMU sample
    (it cannot be propagated); a bad magnetometer or barometer value only skips that sensor.
    GNSS rejected for ``gps_reset_s`` in a row (e.g. after a jump) resets the horizontal position
    and velocity to GNSS; the barometer rejected for ``baro_reset_s`` in a row resets the down
    position to it. Test ratios are ``y^2 / (gate^2 S)`` (1 at the gate).

Examples
--------
>>> import numpy as np
>>> from plant.geodesy import Home, magnetic_field_ned
>>> from plant.readings import ImuReading
>>> home = Home(47.397742, 8.545594, 488.0)
>>> est = Estimator(home)
>>> mag = magnetic_field_ned(home, 2026.9)
>>> reading = ImuReading(0.0, np.array([0.0, 0.0, -9.80665]), np.zeros(3), mag,
...                      954.6, 0.0, 488.0, 11.8)
>>> e = est.update_imu(reading)
>>> bool(np.allclose(e.quat, [1.0, 0.0, 0.0, 0.0], atol=1e-9))
True
>>> est.healthy  # no GNSS fix yet, attitude not yet settled
False
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.law import Estimate
from plant.geodesy import Home, geodetic_to_ned, magnetic_field_ned
from plant.readings import GpsReading, ImuReading

__all__ = ["EstimatorConfig", "Estimator", "REJECT_REASONS"]

#: Reasons under which `Estimator.rejected` counts rejected readings (or parts of readings).
REJECT_REASONS = (
    "imu_time",  # IMU time stamp not finite, or not after the previous sample
    "gyro_nonfinite",  # gyro NaN/Inf or malformed: whole IMU sample rejected
    "gyro_range",  # |gyro| above gyro_max: whole IMU sample rejected
    "accel_nonfinite",  # accel NaN/Inf or malformed: whole IMU sample rejected
    "accel_range",  # |accel| above accel_max: whole IMU sample rejected
    "mag_nonfinite",  # magnetometer NaN/Inf or malformed: magnetometer skipped
    "mag_magnitude",  # field strength far from the WMM value: magnetometer skipped
    "baro_nonfinite",  # pressure_alt NaN/Inf: barometer skipped
    "baro_innovation",  # barometer beyond the innovation gate
    "gps_nonfinite",  # a GNSS field NaN/Inf or malformed, or out of range
    "gps_time",  # GNSS time stamp not after the previous fix
    "gps_no_fix",  # fix_type below 3
    "gps_quality",  # too few satellites or eph/epv too large
    "gps_pos_innovation",  # GNSS horizontal position beyond the innovation gate
    "gps_vel_innovation",  # GNSS velocity beyond the innovation gate
)

_TWO_PI = 2.0 * math.pi
_BIAS_TILT2 = math.sin(math.radians(3.0)) ** 2  # bias learnt only below 3 deg tilt residual
_BIAS_HEADING = math.radians(5.0)  # and 5 deg heading residual


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Tuning, sensor noise and health thresholds of the estimator.

    Attributes
    ----------
    gravity : float
        Gravity magnitude (m/s^2).
    decimal_year : float
        Date of the World Magnetic Model field expected at home (decimal year, 2025-2030).
    kp_acc : float
        Proportional gain of the accelerometer (roll/pitch) correction while moving
        (rad/s per unit error).
    ki_acc : float
        Integral (gyro bias) gain of the accelerometer correction while moving
        (rad/s^2 per unit error).
    kp_mag : float
        Proportional gain of the magnetometer (heading) correction while moving
        (rad/s per rad).
    ki_mag : float
        Integral (gyro bias) gain of the magnetometer correction while moving (rad/s^2 per rad).
    kp_acc_static, ki_acc_static, kp_mag_static, ki_mag_static : float
        The same four gains while the vehicle is stationary: the accelerometer then reads
        gravity only, so high gains converge the attitude and learn the gyro bias in seconds
        (the magnetometer's are lower: its heading noise is larger).
    static_gyro_dev : float
        Stationary while the RMS deviation of the gyro from its 1 s mean stays below this
        (rad/s) ...
    static_accel_dev : float
        ... and that of the accelerometer below this (m/s^2).
    startup_s : float
        Time after alignment during which the proportional gains are raised (s).
    startup_gain : float
        Factor on the proportional gains during `startup_s` (1).
    accel_gate : float
        The accelerometer corrects the attitude only while ``| |accel| - g | < accel_gate g``
        (fraction of g).
    mag_gate : float
        The magnetometer is used only while its field strength is within this fraction of the
        expected one (fraction).
    bias_max : float
        Bound on each gyro bias component (rad/s).
    gyro_max : float
        Largest credible gyro component (rad/s); beyond it the IMU sample is rejected.
    accel_max : float
        Largest credible accelerometer component (m/s^2); beyond it the sample is rejected.
    max_dt : float
        Longest IMU interval integrated in one step (s); longer gaps are clipped to it.
    accel_noise : float
        Accelerometer noise in NED for the position filter, attitude error included
        (m/s^2, standard deviation per sample).
    accel_bias_rw : float
        Random walk of the NED accelerometer bias states (m/s^2 per sqrt(s)).
    accel_bias_init : float
        Initial standard deviation of the accelerometer bias states (m/s^2).
    baro_std : float
        Barometric altitude noise (m, standard deviation per sample).
    gps_pos_std_min : float
        Floor on the GNSS horizontal position noise; the receiver's eph is used above it (m).
    gps_vel_std : float
        GNSS velocity noise per axis (m/s).
    gps_delay_s : float
        Latency of a GNSS fix: it describes the vehicle this long before its time stamp (s).
    history_s : float
        Length of the state history kept for delayed fusion (s); must exceed `gps_delay_s`.
    innovation_gate : float
        Innovation gate (standard deviations); a measurement beyond it is rejected.
    gps_reset_s : float
        GNSS rejected by the innovation gate this long in a row resets the horizontal state to
        GNSS (s).
    baro_reset_s : float
        Barometer rejected by the innovation gate this long in a row resets the down position
        to it (s).
    gps_min_satellites : int
        Fewest satellites for a usable fix.
    gps_max_eph : float
        Largest reported horizontal accuracy for a usable fix (m).
    gps_max_epv : float
        Largest reported vertical accuracy for a usable fix (m).
    imu_timeout_s, mag_timeout_s, baro_timeout_s, gps_timeout_s : float
        A sensor not seen (valid) for longer than this is reported unhealthy (s).
    converge_min_s : float
        Shortest time after alignment before the attitude may be declared converged (s).
    tilt_converged_deg : float
        Largest filtered accelerometer tilt residual for convergence (deg).
    heading_converged_deg : float
        Largest filtered magnetometer heading residual for convergence (deg).
    residual_tau_s : float
        Time constant of the residual filters used by the health checks (s).
    pos_converged_m : float
        Largest horizontal position standard deviation for a healthy estimate (m).
    """

    gravity: float = 9.80665
    decimal_year: float = 2026.9
    kp_acc: float = 0.2
    ki_acc: float = 0.01
    kp_mag: float = 0.2
    ki_mag: float = 0.01
    kp_acc_static: float = 2.0
    ki_acc_static: float = 1.0
    kp_mag_static: float = 1.0
    ki_mag_static: float = 0.25
    static_gyro_dev: float = 0.01
    static_accel_dev: float = 0.1
    startup_s: float = 1.5
    startup_gain: float = 4.0
    accel_gate: float = 0.15
    mag_gate: float = 0.3
    bias_max: float = 0.1
    gyro_max: float = 35.0
    accel_max: float = 160.0
    max_dt: float = 0.05
    accel_noise: float = 0.35
    accel_bias_rw: float = 0.01
    accel_bias_init: float = 0.2
    baro_std: float = 0.15
    gps_pos_std_min: float = 0.3
    gps_vel_std: float = 0.1
    gps_delay_s: float = 0.1
    history_s: float = 0.5
    innovation_gate: float = 5.0
    gps_reset_s: float = 5.0
    baro_reset_s: float = 2.0
    gps_min_satellites: int = 6
    gps_max_eph: float = 5.0
    gps_max_epv: float = 10.0
    imu_timeout_s: float = 0.05
    mag_timeout_s: float = 0.5
    baro_timeout_s: float = 0.5
    gps_timeout_s: float = 0.5
    converge_min_s: float = 2.0
    tilt_converged_deg: float = 1.0
    heading_converged_deg: float = 3.0
    residual_tau_s: float = 0.5
    pos_converged_m: float = 2.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            name, value = field.name, getattr(self, field.name)
            if field.type in (int, "int"):
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"estimator config {name!r} must be an integer: {value!r}")
                if value < 0:
                    raise ValueError(f"estimator config {name!r} must be >= 0: {value!r}")
                object.__setattr__(self, name, int(value))
                continue
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise ValueError(f"estimator config {name!r} must be a number: {value!r}")
            value = float(value)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"estimator config {name!r} must be finite and >= 0: {value}")
            object.__setattr__(self, name, value)
        for name in ("gravity", "max_dt", "baro_std", "gps_vel_std", "gps_pos_std_min",
                     "innovation_gate", "residual_tau_s", "startup_gain"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"estimator config {name!r} must be > 0")
        if self.history_s <= self.gps_delay_s:
            raise ValueError(
                f"history_s ({self.history_s} s) must exceed gps_delay_s ({self.gps_delay_s} s)"
            )

    @classmethod
    def from_dict(cls, config: dict[str, Any]) -> EstimatorConfig:
        """Build a configuration from a table; missing fields keep their defaults.

        Parameters
        ----------
        config : mapping
            Field names (see the class attributes, with their units) to values.

        Returns
        -------
        EstimatorConfig

        Raises
        ------
        ValueError
            On an unknown key or a bad value; the message names the key.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        for key in config:
            if key not in known:
                raise ValueError(f"unknown estimator config key {key!r}; known: {sorted(known)}")
        return cls(**dict(config))


def _xyz(value: Any) -> tuple[float, float, float] | None:
    """Three finite floats from a shape-(3,) vector, or None (malformed or not finite)."""
    try:
        if isinstance(value, np.ndarray):
            x, y, z = value.tolist()
        else:
            x, y, z = value
        x, y, z = float(x), float(y), float(z)
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return None
    return x, y, z


def _finite(value: Any) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


def _dcm_to_quat(
    r00: float, r01: float, r02: float,
    r10: float, r11: float, r12: float,
    r20: float, r21: float, r22: float,
) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a body-to-NED rotation matrix (Shepperd's method)."""
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


def _kf_update(x: list[float], p: list[float], j: int, y: float, r: float,
               gate: float) -> tuple[float, float, float]:
    """Scalar update of one axis on state component `j` (0 position, 1 velocity).

    Parameters
    ----------
    x, p : list of float
        State ``[pos, vel, accel bias]`` and upper-triangle covariance
        ``[P00, P01, P02, P11, P12, P22]``, changed in place if accepted.
    j : int
        Measured component, 0 or 1.
    y : float
        Innovation (m or m/s).
    r : float
        Measurement variance (m^2 or (m/s)^2).
    gate : float
        Innovation gate (standard deviations).

    Returns
    -------
    test_ratio : float
        ``y^2 / (gate^2 S)``; above 1 the measurement was rejected and nothing changed.
    dpos, dvel : float
        Correction applied to the position (m) and velocity (m/s).
    """
    p00, p01, p02, p11, p12, p22 = p
    if j == 0:
        c0, c1, c2 = p00, p01, p02
    else:
        c0, c1, c2 = p01, p11, p12
    s = (c0 if j == 0 else c1) + r
    ratio = y * y / (gate * gate * s)
    if ratio > 1.0:
        return ratio, 0.0, 0.0
    k0, k1, k2 = c0 / s, c1 / s, c2 / s
    dp, dv = k0 * y, k1 * y
    x[0] += dp
    x[1] += dv
    x[2] += k2 * y
    p[0] = p00 - k0 * c0
    p[1] = p01 - k0 * c1
    p[2] = p02 - k0 * c2
    p[3] = p11 - k1 * c1
    p[4] = p12 - k1 * c2
    p[5] = p22 - k2 * c2
    return ratio, dp, dv


class Estimator:
    """Attitude, gyro bias, position and velocity from IMU, magnetometer, barometer and GNSS.

    Parameters
    ----------
    home : Home
        Origin of the NED frame (the estimate's ``pos_ned`` is about it); sets the expected
        magnetic field and the barometric zero (``home.alt_m``).
    config : EstimatorConfig, optional
        Tuning and thresholds; defaults suit the project's default `plant.sensors.SensorConfig`.

    Raises
    ------
    ValueError
        If `home` is not a `Home`, `config` not an `EstimatorConfig`, or the date is outside the
        World Magnetic Model's life span.

    Notes
    -----
    Feed `update_imu` every IMU sample (250 Hz) and `update_gps` every fix, in time order;
    either may come first at a shared time stamp. Read `healthy` before arming.
    """

    def __init__(self, home: Home, config: EstimatorConfig | None = None) -> None:
        if not isinstance(home, Home):
            raise ValueError(f"home must be a Home, got {home!r}")
        if config is None:
            config = EstimatorConfig()
        if not isinstance(config, EstimatorConfig):
            raise ValueError(f"config must be an EstimatorConfig, got {config!r}")
        self.home = home
        self.config = config
        mag = magnetic_field_ned(home, config.decimal_year)
        self.mag_ned_expected: np.ndarray = mag
        """Expected Earth field at home, NED (gauss)."""
        self.declination_rad: float = math.atan2(float(mag[1]), float(mag[0]))
        """Magnetic declination at home (rad, east positive)."""
        self._mag_norm = float(np.linalg.norm(mag))
        # history for IMU rates up to 1 kHz; a lookup walks back only as far as the delay
        self._n_hist = max(4, int(math.ceil(config.history_s * 1000.0)) + 2)
        c = config
        # constants of the hot path, read as plain attributes
        self._g = c.gravity
        self._gains = (c.kp_acc, c.ki_acc, c.kp_mag, c.ki_mag)
        self._gains_static = (c.kp_acc_static, c.ki_acc_static, c.kp_mag_static, c.ki_mag_static)
        self._static_g2 = c.static_gyro_dev ** 2
        self._static_a2 = c.static_accel_dev ** 2
        self._startup_s, self._startup_gain = c.startup_s, c.startup_gain
        self._accel_gate = c.accel_gate * c.gravity
        self._mag2_lo = (max(0.0, 1.0 - c.mag_gate) * self._mag_norm) ** 2
        self._mag2_hi = ((1.0 + c.mag_gate) * self._mag_norm) ** 2
        self._gyro_max, self._accel_max = c.gyro_max, c.accel_max
        self._bias_max, self._max_dt, self._res_tau = c.bias_max, c.max_dt, c.residual_tau_s
        self._accel_noise, self._bias_rw2 = c.accel_noise, c.accel_bias_rw ** 2
        self._converge_min_s = c.converge_min_s
        self._tilt_ok = math.sin(math.radians(c.tilt_converged_deg))
        self._head_ok = math.radians(c.heading_converged_deg)
        self._tilt_lost = math.sin(math.radians(max(10.0, 4.0 * c.tilt_converged_deg)))
        self._head_lost = math.radians(max(20.0, 4.0 * c.heading_converged_deg))
        self._home_alt = home.alt_m
        self._baro_var = c.baro_std ** 2
        self._baro_reset_s = c.baro_reset_s
        self._gate2 = c.innovation_gate ** 2
        self.reset()

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Forget everything: attitude, biases, position, history, health and counters."""
        c = self.config
        self._aligned = False
        self._q = [1.0, 0.0, 0.0, 0.0]
        self._bias = [0.0, 0.0, 0.0]
        self._t: float | None = None  # time of the last accepted IMU sample (s)
        self._t_seen = -math.inf  # latest finite IMU time stamp, accepted or not (s)
        self._t_align = math.nan
        self._t_gyro = self._t_mag = self._t_baro = -math.inf
        self._t_gps = -math.inf  # last usable fix (passed the quality checks)
        self._t_gps_last_stamp = -math.inf
        self._gps_reject_since: float | None = None
        self._baro_reject_since: float | None = None
        self._tilt_res = 1.0  # filtered accel residual (rad), starts unconverged
        self._head_res = 1.0  # filtered mag residual (rad)
        self._converged = False
        self._static = False
        self._imu_lp = [0.0] * 6  # 1 s means of gyro (rad/s) and accel (m/s^2)
        self._dev_g = self._dev_a = 0.0  # their mean square deviations
        var_big = 1.0e4  # m^2, (m/s)^2 before the first measurement
        vb = c.accel_bias_init ** 2
        # per NED axis: state [pos, vel, accel bias], covariance upper triangle
        self._xn, self._xe, self._xd = ([0.0, 0.0, 0.0] for _ in range(3))
        self._pn, self._pe, self._pd = ([var_big, 0.0, 0.0, var_big, 0.0, vb] for _ in range(3))
        self._x = [self._xn, self._xe, self._xd]
        self._p = [self._pn, self._pe, self._pd]
        self._have_gps = False
        self._have_baro = False
        self._corr = [0.0] * 6  # cumulative corrections to pn, pe, pd, vn, ve, vd
        self._hist: list[tuple[float, ...] | None] = [None] * self._n_hist
        self._hist_i = 0
        self._baro_ratio = 0.0
        self._gps_pos_ratio = 0.0
        self._gps_vel_ratio = 0.0
        self.gps_resets = 0
        """Horizontal resets to GNSS after persistent rejection (count)."""
        self.baro_resets = 0
        """Down-position resets to the barometer after persistent rejection (count)."""
        self._rejected = dict.fromkeys(REJECT_REASONS, 0)
        self._estimate = Estimate(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
                                  np.zeros(3))

    def _reject(self, reason: str) -> None:
        self._rejected[reason] += 1

    @property
    def rejected(self) -> dict[str, int]:
        """Rejected readings (or sensor parts of readings) by reason (see `REJECT_REASONS`)."""
        return dict(self._rejected)

    @property
    def estimate(self) -> Estimate:
        """The latest estimate (as returned by `update_imu`)."""
        return self._estimate

    @property
    def gyro_bias(self) -> np.ndarray:
        """Estimated gyroscope bias, body FRD (rad/s)."""
        return np.array(self._bias)

    @property
    def accel_bias_ned(self) -> np.ndarray:
        """Estimated accelerometer bias resolved in NED (m/s^2)."""
        return np.array([x[2] for x in self._x])

    @property
    def position_std(self) -> np.ndarray:
        """Standard deviation of the position estimate, NED (m)."""
        return np.sqrt([p[0] for p in self._p])

    @property
    def velocity_std(self) -> np.ndarray:
        """Standard deviation of the velocity estimate, NED (m/s)."""
        return np.sqrt([p[3] for p in self._p])

    # ------------------------------------------------------------------ IMU (hot path)
    def _align(self, ax: float, ay: float, az: float,
               mag: tuple[float, float, float] | None) -> None:
        """Attitude from one sample: accelerometer gives down, magnetometer gives north."""
        na = math.sqrt(ax * ax + ay * ay + az * az)
        dx, dy, dz = -ax / na, -ay / na, -az / na  # NED down in body axes
        ex = ey = ez = 0.0
        decl = self.declination_rad
        if mag is not None:
            mx, my, mz = mag
            ex, ey, ez = dy * mz - dz * my, dz * mx - dx * mz, dx * my - dy * mx  # down x mag
        ne = math.sqrt(ex * ex + ey * ey + ez * ez)
        if ne < 1e-6:  # no usable magnetometer: heading from body x (or y if x points down)
            rx, ry, rz = (1.0, 0.0, 0.0) if abs(dx) < 0.9 else (0.0, 1.0, 0.0)
            ex, ey, ez = dy * rz - dz * ry, dz * rx - dx * rz, dx * ry - dy * rx
            ne = math.sqrt(ex * ex + ey * ey + ez * ez)
            decl = 0.0
        ex, ey, ez = ex / ne, ey / ne, ez / ne  # magnetic east in body axes
        nx, ny, nz = ey * dz - ez * dy, ez * dx - ex * dz, ex * dy - ey * dx  # east x down
        cd, sd = math.cos(decl), math.sin(decl)
        tnx, tny, tnz = cd * nx - sd * ex, cd * ny - sd * ey, cd * nz - sd * ez  # true north
        tex, tey, tez = sd * nx + cd * ex, sd * ny + cd * ey, sd * nz + cd * ez  # true east
        self._q = list(_dcm_to_quat(tnx, tny, tnz, tex, tey, tez, dx, dy, dz))
        self._aligned = True
        self._t_align = self._t if self._t is not None else 0.0
        self._imu_lp = [0.0, 0.0, 0.0, ax, ay, az]
        self._dev_g = self._dev_a = 0.0

    def _parse_imu(
        self, reading: ImuReading
    ) -> tuple[float, float, float, float, float, float, float,
               tuple[float, float, float] | None, float | None] | None:
        """Slow path of `update_imu` for a reading with a bad field: find and count it.

        Returns None when the whole sample is rejected, else the usable fields with the
        magnetometer and/or barometer replaced by None when they are bad.
        """
        t = _finite(getattr(reading, "time_s", None))
        if t is None:
            self._reject("imu_time")
            return None
        gyro = _xyz(getattr(reading, "gyro", None))
        if gyro is None:
            self._reject("gyro_nonfinite")
            return None
        accel = _xyz(getattr(reading, "accel", None))
        if accel is None:
            self._reject("accel_nonfinite")
            return None
        mag = _xyz(getattr(reading, "mag", None))
        if mag is None:
            self._reject("mag_nonfinite")
        baro = _finite(getattr(reading, "pressure_alt", None))
        if baro is None:
            self._reject("baro_nonfinite")
        return (t, *gyro, *accel, mag, baro)

    def update_imu(self, reading: ImuReading) -> Estimate:
        """Fuse one IMU sample (gyro, accelerometer, magnetometer, barometer).

        Parameters
        ----------
        reading : ImuReading
            Sample in body FRD: accel specific force (m/s^2), gyro (rad/s), mag (gauss),
            pressure_alt (m, ISA); time_s (s), increasing.

        Returns
        -------
        Estimate
            Time (s), position about home NED (m), velocity NED (m/s), attitude quaternion
            (w, x, y, z) body to NED and body rates ``gyro - bias`` (rad/s). When the sample is
            rejected, the previous estimate, unchanged.
        """
        # Hot path, 250 Hz: plain floats and locals; no min/max/abs calls.
        # One finiteness test over every field (NaN or Inf anywhere makes the sum non-finite);
        # only a failing reading goes through the slow path that names the bad field.
        use_mag = use_baro = True
        try:
            t = reading.time_s
            gx, gy, gz = reading.gyro.tolist()
            ax, ay, az = reading.accel.tolist()
            mx, my, mz = reading.mag.tolist()
            baro = reading.pressure_alt
            s = t + gx + gy + gz + ax + ay + az + mx + my + mz + baro
            clean = s - s == 0.0
        except (AttributeError, TypeError, ValueError):
            clean = False
        if not clean:
            parsed = self._parse_imu(reading)
            if parsed is None:
                return self._estimate
            t, gx, gy, gz, ax, ay, az, mag, baro = parsed
            if mag is None:
                use_mag = False
            else:
                mx, my, mz = mag
            use_baro = baro is not None
        t_prev = self._t
        if t_prev is not None and not t > t_prev:
            self._reject("imu_time")
            return self._estimate
        if t > self._t_seen:
            self._t_seen = t
        gm, am = self._gyro_max, self._accel_max
        if not (-gm <= gx <= gm and -gm <= gy <= gm and -gm <= gz <= gm):
            self._reject("gyro_range")
            return self._estimate
        if not (-am <= ax <= am and -am <= ay <= am and -am <= az <= am):
            self._reject("accel_range")
            return self._estimate
        if use_mag:
            m2 = mx * mx + my * my + mz * mz
            if not self._mag2_lo <= m2 <= self._mag2_hi:
                self._reject("mag_magnitude")
                use_mag = False

        self._t = t
        self._t_gyro = t
        if use_mag:
            self._t_mag = t
        g = self._g
        na = math.sqrt(ax * ax + ay * ay + az * az)
        dt = 0.0
        if not self._aligned:
            if na > 0.5 * g:  # else free fall or garbage: down is unknown, wait
                self._align(ax, ay, az, (mx, my, mz) if use_mag else None)
        elif t_prev is not None:
            dt = t - t_prev
            if dt > self._max_dt:
                dt = self._max_dt

        qw, qx, qy, qz = self._q
        bx, by, bz = self._bias
        wx, wy, wz = gx - bx, gy - by, gz - bz
        # rotation matrix body -> NED
        ww, xx, yy, zz = qw * qw, qx * qx, qy * qy, qz * qz
        r00, r01, r02 = ww + xx - yy - zz, 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)
        r10, r11, r12 = 2.0 * (qx * qy + qw * qz), ww - xx + yy - zz, 2.0 * (qy * qz - qw * qx)
        r20, r21, r22 = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), ww - xx - yy + zz

        if dt > 0.0:
            # stationarity: mean square deviation of gyro and accel from their 1 s means
            beta = dt / (1.0 + dt)
            l0, l1, l2, l3, l4, l5 = self._imu_lp
            d0, d1, d2 = gx - l0, gy - l1, gz - l2
            d3, d4, d5 = ax - l3, ay - l4, az - l5
            self._imu_lp = [l0 + beta * d0, l1 + beta * d1, l2 + beta * d2,
                            l3 + beta * d3, l4 + beta * d4, l5 + beta * d5]
            self._dev_g += beta * (d0 * d0 + d1 * d1 + d2 * d2 - self._dev_g)
            self._dev_a += beta * (d3 * d3 + d4 * d4 + d5 * d5 - self._dev_a)
            static = self._dev_g < self._static_g2 and self._dev_a < self._static_a2
            self._static = static
            kp_acc, ki_acc, kp_mag, ki_mag = self._gains_static if static else self._gains
            startup = t - self._t_align < self._startup_s
            if startup:
                kp_acc *= self._startup_gain
                kp_mag *= self._startup_gain
            alpha = dt / (self._res_tau + dt)
            cx = cy = cz = 0.0  # correction rate (rad/s)
            ix = iy = iz = 0.0  # bias integrand (rad/s^2)
            gate = self._accel_gate
            if -gate < na - g < gate:
                # measured up direction x estimated up direction (-R^T e_down)
                inv = 1.0 / na
                ux, uy, uz = ax * inv, ay * inv, az * inv
                ex = uz * r21 - uy * r22
                ey = ux * r22 - uz * r20
                ez = uy * r20 - ux * r21
                cx, cy, cz = kp_acc * ex, kp_acc * ey, kp_acc * ez
                e2 = ex * ex + ey * ey + ez * ez
                if e2 < _BIAS_TILT2:  # a large error is no bias: leave it to kp
                    ix, iy, iz = ki_acc * ex, ki_acc * ey, ki_acc * ez
                self._tilt_res += alpha * (math.sqrt(e2) - self._tilt_res)
            if use_mag:
                hn = r00 * mx + r01 * my + r02 * mz
                he = r10 * mx + r11 * my + r12 * mz
                if hn * hn + he * he > 1e-6:
                    err = self.declination_rad - math.atan2(he, hn)
                    if err > math.pi:
                        err -= _TWO_PI
                    elif err < -math.pi:
                        err += _TWO_PI
                    k = kp_mag * err
                    cx += k * r20
                    cy += k * r21
                    cz += k * r22
                    if -_BIAS_HEADING < err < _BIAS_HEADING:
                        k = ki_mag * err
                        ix += k * r20
                        iy += k * r21
                        iz += k * r22
                    self._head_res += alpha * ((err if err > 0.0 else -err) - self._head_res)
            if not startup:  # let the proportional terms settle before integrating a bias
                bm = self._bias_max
                bx -= ix * dt
                by -= iy * dt
                bz -= iz * dt
                if not (-bm <= bx <= bm and -bm <= by <= bm and -bm <= bz <= bm):
                    bx = bm if bx > bm else (-bm if bx < -bm else bx)
                    by = bm if by > bm else (-bm if by < -bm else by)
                    bz = bm if bz > bm else (-bm if bz < -bm else bz)
                self._bias = [bx, by, bz]
            # integrate q <- q (x) exp((w + correction) dt / 2)
            ox, oy, oz = wx + cx, wy + cy, wz + cz
            ang2 = (ox * ox + oy * oy + oz * oz) * dt * dt
            if ang2 > 1e-18:
                ang = math.sqrt(ang2)
                s = math.sin(0.5 * ang) * dt / ang
                dw, dx, dy, dz = math.cos(0.5 * ang), ox * s, oy * s, oz * s
                qw, qx, qy, qz = (
                    qw * dw - qx * dx - qy * dy - qz * dz,
                    qw * dx + qx * dw + qy * dz - qz * dy,
                    qw * dy - qx * dz + qy * dw + qz * dx,
                    qw * dz + qx * dy - qy * dx + qz * dw,
                )
                n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                if qw < 0.0:
                    n = -n
                qw, qx, qy, qz = qw * n, qx * n, qy * n, qz * n
                self._q = [qw, qx, qy, qz]

            # position / velocity: accelerometer rotated to NED plus gravity, per axis
            qv = self._accel_noise * dt
            qv *= qv
            qb = self._bias_rw2 * dt
            h, k, hq = dt, -0.5 * dt * dt, 0.5 * dt * qv
            hhq = 0.5 * h * hq
            for x, p, acc in (
                (self._xn, self._pn, r00 * ax + r01 * ay + r02 * az),
                (self._xe, self._pe, r10 * ax + r11 * ay + r12 * az),
                (self._xd, self._pd, r20 * ax + r21 * ay + r22 * az + g),
            ):
                x0, x1, x2 = x
                acc -= x2
                x[0], x[1] = x0 + (x1 + 0.5 * acc * h) * h, x1 + acc * h
                p00, p01, p02, p11, p12, p22 = p
                u1 = p01 + h * p11 + k * p12
                u2 = p02 + h * p12 + k * p22
                w1 = p11 - h * p12
                w2 = p12 - h * p22
                # F P F^T + qv G G^T, F = [[1, h, k], [0, 1, -h], [0, 0, 1]], G = (h/2, 1, 0)
                p[:] = (p00 + h * p01 + k * p02 + h * u1 + k * u2 + hhq,
                        p01 - h * p02 + h * w1 + k * w2 + hq, u2, w1 - h * w2 + qv, w2, p22 + qb)

        if self._aligned:
            if not self._converged:
                if (t - self._t_align >= self._converge_min_s
                        and self._tilt_res < self._tilt_ok
                        and self._head_res < self._head_ok):
                    self._converged = True
            elif self._tilt_res > self._tilt_lost or self._head_res > self._head_lost:
                self._converged = False

        xn, xe, xd = self._xn, self._xe, self._xd
        corr = self._corr
        if use_baro:
            self._t_baro = t
            down = self._home_alt - baro
            if self._have_baro:
                pd = self._pd
                p00, p01, p02 = pd[0], pd[1], pd[2]
                s = p00 + self._baro_var
                y = down - xd[0]
                ratio = y * y / (s * self._gate2)  # squared test ratio
                # filtered over ~0.1 s, one outlier counting at most 2
                self._baro_ratio += 0.05 * ((ratio if ratio < 2.0 else 2.0) - self._baro_ratio)
                if ratio > 1.0:
                    self._reject("baro_innovation")
                    since = self._baro_reject_since
                    if since is None:
                        self._baro_reject_since = t
                    elif t - since >= self._baro_reset_s:  # a step that persists: accept it
                        corr[2] += down - xd[0]
                        self._init_baro(down, keep_velocity=True)
                        self.baro_resets += 1
                else:
                    self._baro_reject_since = None
                    k0, k1, k2 = p00 / s, p01 / s, p02 / s
                    dp, dv = k0 * y, k1 * y
                    xd[0] += dp
                    xd[1] += dv
                    xd[2] += k2 * y
                    corr[2] += dp
                    corr[5] += dv
                    pd[0] = p00 - k0 * p00
                    pd[1] = p01 - k0 * p01
                    pd[2] = p02 - k0 * p02
                    pd[3] -= k1 * p01
                    pd[4] -= k1 * p02
                    pd[5] -= k2 * p02
            else:
                self._init_baro(down)

        i = self._hist_i
        self._hist[i] = (
            t, xn[0] - corr[0], xe[0] - corr[1], xd[0] - corr[2],
            xn[1] - corr[3], xe[1] - corr[4], xd[1] - corr[5],
        )
        i += 1
        self._hist_i = 0 if i == self._n_hist else i
        est = Estimate(
            t,
            np.array((xn[0], xe[0], xd[0])),
            np.array((xn[1], xe[1], xd[1])),
            np.array((qw, qx, qy, qz)),
            np.array((wx, wy, wz)),
        )
        self._estimate = est
        return est

    def _init_baro(self, down: float, keep_velocity: bool = False) -> None:
        """Set the down position to a barometer sample (m) and its variance to the baro's.

        The first sample also zeroes the vertical velocity; a reset after a persistent
        barometer step (`keep_velocity`) keeps it.
        """
        xd, pd = self._xd, self._pd
        xd[0] = down
        pd[0], pd[1], pd[2] = self._baro_var, 0.0, 0.0
        if not keep_velocity:
            xd[1] = 0.0
            pd[3], pd[4] = (pd[3] if pd[3] < 1.0 else 1.0), 0.0
        self._have_baro = True
        self._baro_reject_since = None
        self._baro_ratio = 0.0

    # ------------------------------------------------------------------ GNSS
    def _delayed_state(self, t_meas: float) -> list[float] | None:
        """Position and velocity NED at `t_meas` (s), corrected as the current state is."""
        n = self._n_hist
        i = (self._hist_i - 1) % n
        newer = None
        for _ in range(n):
            h = self._hist[i]
            if h is None:
                break
            if h[0] <= t_meas:
                if newer is None or h[0] == t_meas:
                    vals = list(h[1:])
                else:
                    f = (t_meas - h[0]) / (newer[0] - h[0])
                    vals = [a + f * (b - a) for a, b in zip(h[1:], newer[1:], strict=True)]
                return [v + cv for v, cv in zip(vals, self._corr, strict=True)]
            newer = h
            i = (i - 1) % n
        if newer is None:
            return None  # no IMU sample yet
        return [v + cv for v, cv in zip(newer[1:], self._corr, strict=True)]  # oldest kept

    def update_gps(self, reading: GpsReading) -> bool:
        """Fuse one GNSS fix: horizontal position and NED velocity.

        Parameters
        ----------
        reading : GpsReading
            Fix (lat/lon deg, alt m, vel_ned m/s, eph/epv m, fix_type, satellites) stamped
            with the time it is output (s); it describes the vehicle ``gps_delay_s`` earlier.

        Returns
        -------
        bool
            True when at least part of the fix (position or velocity) was fused; False when it
            was rejected (the reason is counted in `rejected`).
        """
        c = self.config
        t = _finite(reading.time_s)
        lat, lon, alt = _finite(reading.lat_deg), _finite(reading.lon_deg), _finite(reading.alt_m)
        vel = _xyz(reading.vel_ned)
        eph, epv = _finite(reading.eph_m), _finite(reading.epv_m)
        if None in (t, lat, lon, alt, vel, eph, epv):
            self._reject("gps_nonfinite")
            return False
        if not t > self._t_gps_last_stamp:
            self._reject("gps_time")
            return False
        try:
            fix = int(reading.fix_type)
            sats = int(reading.satellites_visible)
        except (TypeError, ValueError):
            self._reject("gps_nonfinite")
            return False
        if fix < 3:
            self._reject("gps_no_fix")
            return False
        if sats < c.gps_min_satellites or eph > c.gps_max_eph or epv > c.gps_max_epv:
            self._reject("gps_quality")
            return False
        try:
            pos = geodetic_to_ned(self.home, lat, lon, alt)
        except ValueError:
            self._reject("gps_nonfinite")
            return False
        self._t_gps_last_stamp = t
        self._t_gps = t
        pn, pe = float(pos[0]), float(pos[1])
        vn, ve, vd = vel
        delayed = self._delayed_state(t - c.gps_delay_s)
        r_pos = max(eph, c.gps_pos_std_min) ** 2
        r_vel = c.gps_vel_std ** 2
        if not self._have_gps or delayed is None:
            self._reset_horizontal(pn, pe, vn, ve, delayed, r_pos, r_vel)
            self._have_gps = True
            return True
        gate = c.innovation_gate
        gate2 = gate * gate
        xs, ps, corr = self._x, self._p, self._corr
        # test ratios y^2 / (gate^2 S); position: both horizontal axes pass or neither is fused
        y_n, y_e = pn - delayed[0], pe - delayed[1]
        pos_ratio = max(y_n * y_n / (gate2 * (ps[0][0] + r_pos)),
                        y_e * y_e / (gate2 * (ps[1][0] + r_pos)))
        v_in = (vn - delayed[3], ve - delayed[4], vd - delayed[5])
        vel_ratio = max(v_in[i] ** 2 / (gate2 * (ps[i][3] + r_vel)) for i in range(3))
        self._gps_pos_ratio, self._gps_vel_ratio = pos_ratio, vel_ratio
        fused = False
        if pos_ratio <= 1.0:
            for i, y in ((0, y_n), (1, y_e)):
                _, dp, dv = _kf_update(xs[i], ps[i], 0, y, r_pos, gate)
                corr[i] += dp
                corr[3 + i] += dv
                v_in = tuple(v - dv if k == i else v for k, v in enumerate(v_in))
            fused = True
        else:
            self._reject("gps_pos_innovation")
        if vel_ratio <= 1.0:
            for i in range(3):
                _, dp, dv = _kf_update(xs[i], ps[i], 1, v_in[i], r_vel, math.inf)
                corr[i] += dp
                corr[3 + i] += dv
            fused = True
        else:
            self._reject("gps_vel_innovation")
        if fused and pos_ratio <= 1.0:
            self._gps_reject_since = None
        else:
            if self._gps_reject_since is None:
                self._gps_reject_since = t
            elif t - self._gps_reject_since >= c.gps_reset_s:
                self._reset_horizontal(pn, pe, vn, ve, delayed, r_pos, r_vel)
                self.gps_resets += 1
                self._gps_reject_since = None
                return True
        return fused

    def _reset_horizontal(self, pn: float, pe: float, vn: float, ve: float,
                          delayed: list[float] | None, r_pos: float, r_vel: float) -> None:
        """Set the horizontal position and velocity to a fix, carried forward over the delay."""
        xs, ps = self._x, self._p
        for i, (p_fix, v_fix) in enumerate(((pn, vn), (pe, ve))):
            x = xs[i]
            dp = dv = 0.0
            if delayed is not None:
                dp, dv = x[0] - delayed[i], x[1] - delayed[3 + i]
            new_p, new_v = p_fix + dp, v_fix + dv
            self._corr[i] += new_p - x[0]
            self._corr[3 + i] += new_v - x[1]
            x[0], x[1] = new_p, new_v
            p = ps[i]
            p[0], p[1], p[2], p[3], p[4] = r_pos, 0.0, 0.0, r_vel, 0.0
        self._gps_pos_ratio = self._gps_vel_ratio = 0.0

    # ------------------------------------------------------------------ health
    def health(self, now_s: float | None = None) -> dict[str, Any]:
        """Health of the estimate, as the flight controller checks it before arming.

        Parameters
        ----------
        now_s : float, optional
            Current time (s, simulation time) for the sensor timeouts; by default the latest
            IMU time stamp seen (so a stalled IMU is only detected when a time is given).

        Returns
        -------
        dict
            Booleans ``aligned``, ``attitude_converged``, ``gyro_ok``, ``accel_ok``, ``mag_ok``,
            ``baro_ok``, ``gps_fix`` (a fix was ever fused), ``gps_ok`` (a usable fix within
            the timeout), ``position_ok`` (horizontal standard deviation small),
            ``innovations_ok`` (barometer and latest GNSS innovations inside the gate, GNSS not
            rejected in a row) and ``healthy`` (all of them); numbers ``time_s``,
            ``tilt_residual_deg``, ``heading_residual_deg``, ``baro_test_ratio``,
            ``gps_pos_test_ratio``, ``gps_vel_test_ratio`` (1 = at the gate),
            ``pos_std_m`` (horizontal), ``gps_resets``, ``baro_resets``; ``stationary`` (the
            high static gains are in use); and ``rejected`` (counts by reason).
        """
        checks, pos_std = self._checks(now_s)
        out: dict[str, Any] = dict(checks)
        out["healthy"] = all(checks.values())
        out.update(
            stationary=self._static,
            time_s=self._t if self._t is not None else math.nan,
            tilt_residual_deg=math.degrees(self._tilt_res),
            heading_residual_deg=math.degrees(self._head_res),
            baro_test_ratio=self._baro_ratio,
            gps_pos_test_ratio=self._gps_pos_ratio,
            gps_vel_test_ratio=self._gps_vel_ratio,
            pos_std_m=pos_std,
            gps_resets=self.gps_resets,
            baro_resets=self.baro_resets,
            rejected=self.rejected,
        )
        return out

    def _checks(self, now_s: float | None) -> tuple[dict[str, bool], float]:
        """The boolean checks of `health` and the horizontal position standard deviation."""
        c = self.config
        now = self._t_seen if now_s is None else float(now_s)
        if not math.isfinite(now):
            now = -math.inf
        pos_std = math.sqrt(max(self._p[0][0], self._p[1][0]))
        checks = {
            "aligned": self._aligned,
            "attitude_converged": self._converged,
            "gyro_ok": now - self._t_gyro <= c.imu_timeout_s,
            "accel_ok": now - self._t_gyro <= c.imu_timeout_s,  # accepted together
            "mag_ok": now - self._t_mag <= c.mag_timeout_s,
            "baro_ok": now - self._t_baro <= c.baro_timeout_s,
            "gps_fix": self._have_gps,
            "gps_ok": self._have_gps and now - self._t_gps <= c.gps_timeout_s,
            "position_ok": self._have_gps and pos_std <= c.pos_converged_m,
            "innovations_ok": (
                self._baro_ratio < 1.0
                and self._gps_pos_ratio <= 1.0
                and self._gps_vel_ratio <= 1.0
                and self._gps_reject_since is None
                and self._baro_reject_since is None
            ),
        }
        return checks, pos_std

    @property
    def healthy(self) -> bool:
        """True when every check of `health` passes (at the latest IMU time)."""
        return all(self._checks(None)[0].values())


class FlightControllerEstimator:
    """The :class:`Estimator` behind the duck-typed interface of ``hil-fc``
    (hil/fc_process.py): ``update_imu(ImuReading)``, ``update_gps(GpsReading, pos_ned)``,
    ``estimate() -> Estimate | None``, ``healthy() -> bool``, ``reset()``.

    The estimator's home is the first 3D fix (the flight controller's origin too), so nothing
    is estimated, and arming is refused, before the first fix.
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self._config = config
        self._est: Estimator | None = None
        self._last: Estimate | None = None

    def update_imu(self, reading: ImuReading) -> None:
        if self._est is not None:
            self._last = self._est.update_imu(reading)

    def update_gps(self, reading: GpsReading, pos_ned=None) -> None:
        if self._est is None:
            if reading.fix_type < 3:
                return
            self._est = Estimator(Home(reading.lat_deg, reading.lon_deg, reading.alt_m),
                                  self._config)
        self._est.update_gps(reading)

    def estimate(self) -> Estimate | None:
        return self._last if self._est is not None else None

    def healthy(self) -> bool:
        return self._est is not None and self._last is not None and bool(self._est.healthy)

    def reset(self) -> None:
        self._est = None
        self._last = None


def make_estimator() -> FlightControllerEstimator:
    """Factory for ``hil-fc --estimator controller.estimator:make_estimator`` (the default)."""
    return FlightControllerEstimator()
