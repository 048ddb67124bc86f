"""Pure conversions between the plant's readings (SI units) and MAVLink messages (PX4 units).

Plant -> FC: :func:`imu_to_hil_sensor`, :func:`gps_to_hil_gps`, :func:`truth_to_hil_state`;
FC side: :func:`hil_sensor_to_imu`, :func:`hil_gps_to_gps`, :func:`hil_state_to_truth`.
FC -> plant: :func:`command_to_hil_actuator_controls` and :func:`hil_actuator_controls_to_command`.

Actuator channels of HIL_ACTUATOR_CONTROLS: ``controls[c.index]`` is channel ``c`` of
:data:`plant.signals.ACTUATORS` (the saucer: throttle 0..1, roll, pitch and yaw vanes -1..1 of
full deflection; configure a real PX4's outputs the same way); the controls beyond the table
are sent 0 and ignored. ``mode`` bit 128 (MAV_MODE_FLAG_SAFETY_ARMED) = armed; ``flags`` bit 0
(value 1) = lockstep.

What the messages do to a value (float32 fields, integer fields and their rounding and
clipping, microseconds of time) is :mod:`plant.link_resolution`, which these functions call
and the offline closed loop reproduces (``tests/test_codec.py`` holds them equal).

:func:`validate` checks a decoded message before anyone uses it: NaN, Inf or out-of-range values
give a reason string (the message is then dropped, never applied).
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

import numpy as np
import pymap3d

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from hil.codec import codec_for  # noqa: E402
from plant import link_resolution as lr  # noqa: E402
from plant.readings import GpsReading, ImuReading, TruthSample, fast_constructor  # noqa: E402
from plant.signals import ACTUATORS, N_ACTUATORS, ActuatorCommand  # noqa: E402

if TYPE_CHECKING:  # plant.geodesy imports numba: kept off the import path of hil.link, so
    # that hil-plant and hil-fc open their links before loading it (hil/startup.py)
    from plant.geodesy import Home, LocalGeodetic

_make_truth = fast_constructor(TruthSample)
_make_imu = fast_constructor(ImuReading)

__all__ = [
    "ActuatorCommand",
    "HIL_ACTUATOR_CONTROLS",
    "HIL_GPS",
    "HIL_SENSOR",
    "HIL_STATE_QUATERNION",
    "FIELDS_ACCEL",
    "FIELDS_ALL",
    "FIELDS_BARO",
    "FIELDS_GYRO",
    "FIELDS_MAG",
    "command_to_hil_actuator_controls",
    "gps_to_hil_gps",
    "hil_actuator_controls_fields",
    "hil_actuator_controls_to_command",
    "hil_gps_fields",
    "hil_gps_to_gps",
    "hil_sensor_fields",
    "hil_sensor_to_imu",
    "hil_state_fields",
    "hil_state_to_truth",
    "imu_to_hil_sensor",
    "mavlink2",
    "truth_to_hil_state",
    "validate",
    "validate_command",
]

G0 = lr.G0  # standard gravity (m/s^2), for the mG fields of HIL_STATE_QUATERNION

FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_BARO = 0b1101000000000  # abs_pressure, pressure_alt, temperature (not diff_pressure)
FIELDS_ALL = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO

ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED  # 128
LOCKSTEP_FLAG = mavlink2.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP  # 1

UINT16_MAX = 65535
_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")

# Plausibility bounds of the simulator link (well beyond any flight of the saucer).
MAX_ACCEL = 500.0  # m/s^2 (about 50 g)
MAX_GYRO = 100.0  # rad/s
MAX_MAG = 10.0  # gauss (Earth: about 0.25..0.65)
PRESSURE_RANGE_HPA = (10.0, 1200.0)
PRESSURE_ALT_RANGE = (-1_000.0, 30_000.0)  # m
TEMPERATURE_RANGE = (-90.0, 150.0)  # degC
ALT_RANGE_MM = (-1_000_000, 50_000_000)  # -1 km .. 50 km
LAT_RANGE_E7 = (-900_000_000, 900_000_000)  # degE7
LON_RANGE_E7 = (-1_800_000_000, 1_800_000_000)  # degE7
QUAT_NORM_TOL = 0.1


_make_command = fast_constructor(ActuatorCommand)
_usec = lr.usec
_clip_int = lr.round_clip


def _deg_e7(deg: float) -> int:
    return round(deg * 1e7)


def _floats(v) -> list[float]:
    """A vector (numpy array or sequence) as Python floats (fast arithmetic, packable)."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


# Each message is built in one place, as its fields in the order of pymavlink's constructor:
# ``*_fields`` give them to the hot path (``Link.send_fields(HIL_SENSOR, ...)``, no message
# object), the ``*_to_*`` functions wrap the same tuple in pymavlink's message object.
HIL_SENSOR = codec_for(mavlink2.MAVLINK_MSG_ID_HIL_SENSOR)
HIL_GPS = codec_for(mavlink2.MAVLINK_MSG_ID_HIL_GPS)
HIL_STATE_QUATERNION = codec_for(mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
HIL_ACTUATOR_CONTROLS = codec_for(mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS)


def hil_sensor_fields(
    imu: ImuReading, *, mag: bool = True, baro: bool = True, sensor_id: int = 0
) -> tuple:
    """The fields of HIL_SENSOR (see :func:`imu_to_hil_sensor`)."""
    fields = FIELDS_ACCEL | FIELDS_GYRO | (FIELDS_MAG if mag else 0) | (FIELDS_BARO if baro else 0)
    ax, ay, az = _floats(imu.accel)
    gx, gy, gz = _floats(imu.gyro)
    mx, my, mz = _floats(imu.mag)
    return (_usec(imu.time_s), ax, ay, az, gx, gy, gz, mx, my, mz,
            float(imu.abs_pressure), float(imu.diff_pressure), float(imu.pressure_alt),
            float(imu.temperature), fields, sensor_id)  # fmt: skip


def imu_to_hil_sensor(
    imu: ImuReading, *, mag: bool = True, baro: bool = True, sensor_id: int = 0
) -> mavlink2.MAVLink_hil_sensor_message:
    """HIL_SENSOR from an IMU reading; accel and gyro are always fresh, mag and baro when asked.

    ``time_usec`` is the simulation time; pressures in hPa, mag in gauss, as PX4 reads them.
    """
    return HIL_SENSOR.cls(*hil_sensor_fields(imu, mag=mag, baro=baro, sensor_id=sensor_id))


def hil_sensor_to_imu(msg: mavlink2.MAVLink_hil_sensor_message) -> ImuReading:
    """ImuReading (SI, hPa, gauss, body FRD) from a validated HIL_SENSOR."""
    return _make_imu(
        msg.time_usec * lr.USEC,  # time_s
        np.array((msg.xacc, msg.yacc, msg.zacc)),  # accel
        np.array((msg.xgyro, msg.ygyro, msg.zgyro)),  # gyro
        np.array((msg.xmag, msg.ymag, msg.zmag)),  # mag
        float(msg.abs_pressure),
        float(msg.diff_pressure),
        float(msg.pressure_alt),
        float(msg.temperature),
    )


def hil_gps_fields(gps: GpsReading, *, gps_id: int = 0) -> tuple:
    """The fields of HIL_GPS (see :func:`gps_to_hil_gps`)."""
    vn, ve, vd = _floats(gps.vel_ned)
    speed = math.hypot(vn, ve)
    cog = UINT16_MAX
    if speed >= 0.1:
        cog = _clip_int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0, 0, 35999)
    lat, lon, alt, vn_cm, ve_cm, vd_cm, eph, epv = lr.gps_ints(
        float(gps.lat_deg), float(gps.lon_deg), float(gps.alt_m), vn, ve, vd,
        float(gps.eph_m), float(gps.epv_m))
    return (
        _usec(gps.time_s),
        int(gps.fix_type),
        lat, lon, alt, eph, epv,
        _clip_int(speed * 100.0, 0, UINT16_MAX - 1),
        vn_cm, ve_cm, vd_cm,
        cog,
        _clip_int(gps.satellites_visible, 0, 255),
        gps_id,
        0,  # yaw: not given
    )


def gps_to_hil_gps(gps: GpsReading, *, gps_id: int = 0) -> mavlink2.MAVLink_hil_gps_message:
    """HIL_GPS (degE7, mm MSL, cm/s, eph/epv as cm of accuracy, cog cdeg) from a GNSS fix.

    ``cog`` is UINT16_MAX (unknown) below 0.1 m/s of ground speed.
    """
    return HIL_GPS.cls(*hil_gps_fields(gps, gps_id=gps_id))


def hil_gps_to_gps(msg: mavlink2.MAVLink_hil_gps_message) -> GpsReading:
    """GpsReading (deg, m MSL, m/s NED, accuracies in m) from a validated HIL_GPS."""
    lat, lon, alt, vn, ve, vd, eph, epv = lr.gps_values(
        msg.lat, msg.lon, msg.alt, msg.vn, msg.ve, msg.vd, msg.eph, msg.epv)
    return GpsReading(
        time_s=msg.time_usec * lr.USEC,
        lat_deg=lat,
        lon_deg=lon,
        alt_m=alt,
        vel_ned=np.array((vn, ve, vd)),
        eph_m=eph,
        epv_m=epv,
        fix_type=int(msg.fix_type),
        satellites_visible=int(msg.satellites_visible),
    )


_MG = 1000.0 / G0  # mG per m/s^2


def hil_state_fields(truth: TruthSample) -> tuple:
    """The fields of HIL_STATE_QUATERNION (see :func:`truth_to_hil_state`)."""
    vx, vy, vz = _floats(truth.vel_ned)
    ax, ay, az = _floats(truth.accel_body)
    p, q, r = _floats(truth.rates)
    airspeed = _clip_int(truth.airspeed * 100.0, 0, UINT16_MAX)
    return (
        _usec(truth.time_s),
        _floats(truth.quat),
        p, q, r,
        _deg_e7(truth.lat_deg), _deg_e7(truth.lon_deg), round(truth.alt_m * 1000.0),
        _clip_int(vx * 100.0, -32768, 32767),
        _clip_int(vy * 100.0, -32768, 32767),
        _clip_int(vz * 100.0, -32768, 32767),
        airspeed, airspeed,
        _clip_int(ax * _MG, -32768, 32767),
        _clip_int(ay * _MG, -32768, 32767),
        _clip_int(az * _MG, -32768, 32767),
    )  # fmt: skip


def truth_to_hil_state(truth: TruthSample) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION (ground truth: quaternion, rad/s, degE7, mm, cm/s, mG)."""
    return HIL_STATE_QUATERNION.cls(*hil_state_fields(truth))


_last_local: list = [None, None]  # (origin, its LocalGeodetic): the hot path's one origin


def _local(origin: Home) -> LocalGeodetic:
    # plant.geodesy.local_geodetic's cache hashes the Home at each call; the hot path has one
    # origin object, so it is compared by identity first
    if _last_local[0] is not origin:
        from plant.geodesy import local_geodetic

        _last_local[:] = [origin, local_geodetic(origin)]
    return _last_local[1]


def hil_state_to_truth(
    msg: mavlink2.MAVLink_hil_state_quaternion_message, origin: Home
) -> TruthSample:
    """TruthSample from a validated HIL_STATE_QUATERNION; ``pos_ned`` is about ``origin``.

    Quantized as the wire carries it: about 1 cm in position, 1 cm/s in velocity.
    """
    lat, lon, alt = msg.lat * lr.DEG_E7, msg.lon * lr.DEG_E7, msg.alt * lr.MM
    w, x, y, z = msg.attitude_quaternion
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    pos = _local(origin).to_ned(lat, lon, alt)  # pymap3d to second order (hot path)
    a = lr.MG
    return _make_truth(
        msg.time_usec * lr.USEC,  # time_s
        np.array((w / norm, x / norm, y / norm, z / norm)),  # quat
        np.array((float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed))),  # rates
        pos,  # pos_ned
        np.array((msg.vx * lr.CM, msg.vy * lr.CM, msg.vz * lr.CM)),  # vel_ned
        lat, lon, alt,  # lat_deg, lon_deg, alt_m
        np.array((msg.xacc * a, msg.yacc * a, msg.zacc * a)),  # accel_body
        msg.true_airspeed * lr.CM,  # airspeed
    )


def _channel_problem(values, where: str) -> str | None:
    """Reason why channel values (ACTUATORS order) are not a valid command, or None."""
    for c, value in zip(ACTUATORS, values):  # noqa: B905 (controls: 16, the table fewer)
        if not math.isfinite(value):
            return f"{where(c)} not finite ({value})"
        if not c.lo <= value <= c.hi:
            return f"{where(c)} {value} outside [{c.lo:g}, {c.hi:g}]"
    return None


def _name(c) -> str:
    return c.name


def _control(c) -> str:
    return f"controls[{c.index}] {c.name}"


def validate_command(cmd: ActuatorCommand) -> str | None:
    """Reason why ``cmd`` is not a valid saucer command (a channel of
    :data:`plant.signals.ACTUATORS` not finite or outside its range), or None if it is."""
    reason = _channel_problem(cmd.values(), _name)
    if reason is None and cmd.time_usec < 0:
        return f"time_usec {cmd.time_usec} negative"
    return reason


_NO_CONTROLS = [0.0] * (16 - N_ACTUATORS)


def hil_actuator_controls_fields(cmd: ActuatorCommand, *, lockstep: bool = True) -> tuple:
    """The fields of HIL_ACTUATOR_CONTROLS (see :func:`command_to_hil_actuator_controls`).

    Raises
    ------
    ValueError
        If the command is not finite or out of range (see :func:`validate_command`).
    """
    reason = validate_command(cmd)
    if reason is not None:
        raise ValueError(f"invalid actuator command: {reason}")
    controls = [float(v) for v in cmd.values()]
    return (int(cmd.time_usec), controls + _NO_CONTROLS, ARMED_FLAG if cmd.armed else 0,
            LOCKSTEP_FLAG if lockstep else 0)


def command_to_hil_actuator_controls(
    cmd: ActuatorCommand, *, lockstep: bool = True
) -> mavlink2.MAVLink_hil_actuator_controls_message:
    """HIL_ACTUATOR_CONTROLS in the channel map of :data:`plant.signals.ACTUATORS`, with the
    armed and lockstep bits.

    Raises
    ------
    ValueError
        If the command is not finite or out of range (see :func:`validate_command`).
    """
    return HIL_ACTUATOR_CONTROLS.cls(*hil_actuator_controls_fields(cmd, lockstep=lockstep))


def hil_actuator_controls_to_command(
    msg: mavlink2.MAVLink_hil_actuator_controls_message,
) -> ActuatorCommand:
    """ActuatorCommand from a validated HIL_ACTUATOR_CONTROLS (the channels of
    :data:`plant.signals.ACTUATORS`; the controls beyond them ignored)."""
    return _make_command(*msg.controls[:N_ACTUATORS], bool(msg.mode & ARMED_FLAG),
                         int(msg.time_usec))


def is_lockstep(msg: mavlink2.MAVLink_hil_actuator_controls_message) -> bool:
    """True if the sender asks for lockstep (flags bit 0)."""
    return bool(msg.flags & LOCKSTEP_FLAG)


# ---------------------------------------------------------------------------------------------
# Validation


def _check_finite_range(msg: object, names: tuple[str, ...], limit: float) -> str | None:
    for name in names:
        value = getattr(msg, name)
        if not math.isfinite(value):
            return f"{name} not finite ({value})"
        if abs(value) > limit:
            return f"{name} {value} beyond +-{limit}"
    return None


def _check_between(name: str, value: float, bounds: tuple[float, float]) -> str | None:
    if not math.isfinite(value):
        return f"{name} not finite ({value})"
    if not bounds[0] <= value <= bounds[1]:
        return f"{name} {value} outside [{bounds[0]}, {bounds[1]}]"
    return None


def _check_latlon(msg: object) -> str | None:
    if not LAT_RANGE_E7[0] <= msg.lat <= LAT_RANGE_E7[1]:
        return f"lat {msg.lat} degE7 out of range"
    if not LON_RANGE_E7[0] <= msg.lon <= LON_RANGE_E7[1]:
        return f"lon {msg.lon} degE7 out of range"
    if not ALT_RANGE_MM[0] <= msg.alt <= ALT_RANGE_MM[1]:
        return f"alt {msg.alt} mm out of range"
    return None


def _validate_hil_sensor(msg: mavlink2.MAVLink_hil_sensor_message) -> str | None:
    # one fast test (a chained comparison is False for NaN, so it also tests finiteness);
    # only when it fails, the reasoned checks below say why
    a, g, m = MAX_ACCEL, MAX_GYRO, MAX_MAG
    fields = msg.fields_updated
    if (-a <= msg.xacc <= a and -a <= msg.yacc <= a and -a <= msg.zacc <= a
            and -g <= msg.xgyro <= g and -g <= msg.ygyro <= g and -g <= msg.zgyro <= g
            and (not fields & FIELDS_MAG
                 or (-m <= msg.xmag <= m and -m <= msg.ymag <= m and -m <= msg.zmag <= m))
            and (not fields & FIELDS_BARO
                 or (PRESSURE_RANGE_HPA[0] <= msg.abs_pressure <= PRESSURE_RANGE_HPA[1]
                     and PRESSURE_ALT_RANGE[0] <= msg.pressure_alt <= PRESSURE_ALT_RANGE[1]
                     and TEMPERATURE_RANGE[0] <= msg.temperature <= TEMPERATURE_RANGE[1]))
            and math.isfinite(msg.diff_pressure)):
        return None
    return _reason_hil_sensor(msg)


def _reason_hil_sensor(msg: mavlink2.MAVLink_hil_sensor_message) -> str | None:
    reason = (
        _check_finite_range(msg, ("xacc", "yacc", "zacc"), MAX_ACCEL)
        or _check_finite_range(msg, ("xgyro", "ygyro", "zgyro"), MAX_GYRO)
    )
    if reason:
        return reason
    if msg.fields_updated & FIELDS_MAG:
        reason = _check_finite_range(msg, ("xmag", "ymag", "zmag"), MAX_MAG)
        if reason:
            return reason
    if msg.fields_updated & FIELDS_BARO:
        reason = (
            _check_between("abs_pressure", msg.abs_pressure, PRESSURE_RANGE_HPA)
            or _check_between("pressure_alt", msg.pressure_alt, PRESSURE_ALT_RANGE)
            or _check_between("temperature", msg.temperature, TEMPERATURE_RANGE)
        )
        if reason:
            return reason
    if not math.isfinite(msg.diff_pressure):
        return f"diff_pressure not finite ({msg.diff_pressure})"
    return None


def _validate_hil_gps(msg: mavlink2.MAVLink_hil_gps_message) -> str | None:
    if msg.fix_type > 8:
        return f"fix_type {msg.fix_type} unknown"
    if msg.fix_type >= 2:
        return _check_latlon(msg)
    return None


def _validate_hil_state(msg: mavlink2.MAVLink_hil_state_quaternion_message) -> str | None:
    w, x, y, z = msg.attitude_quaternion
    g = MAX_GYRO
    if (math.isfinite(w + x + y + z)
            and abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) <= QUAT_NORM_TOL
            and -g <= msg.rollspeed <= g and -g <= msg.pitchspeed <= g
            and -g <= msg.yawspeed <= g
            and LAT_RANGE_E7[0] <= msg.lat <= LAT_RANGE_E7[1]
            and LON_RANGE_E7[0] <= msg.lon <= LON_RANGE_E7[1]
            and ALT_RANGE_MM[0] <= msg.alt <= ALT_RANGE_MM[1]):
        return None
    return _reason_hil_state(msg)


def _reason_hil_state(msg: mavlink2.MAVLink_hil_state_quaternion_message) -> str | None:
    q = msg.attitude_quaternion
    if not all(math.isfinite(v) for v in q):
        return f"attitude_quaternion not finite ({list(q)})"
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        return f"attitude_quaternion norm {norm:.3f} is not 1"
    return _check_finite_range(msg, ("rollspeed", "pitchspeed", "yawspeed"), MAX_GYRO) or (
        _check_latlon(msg)
    )


def _validate_hil_actuator_controls(
    msg: mavlink2.MAVLink_hil_actuator_controls_message,
) -> str | None:
    return _channel_problem(msg.controls, _control)


def _validate_no_inf(msg: object) -> str | None:
    # NaN is MAVLink's "unset" in many messages (COMMAND_LONG params, ...): left to the receiver.
    for name in msg.get_fieldnames():
        value = getattr(msg, name)
        if isinstance(value, float) and math.isinf(value):
            return f"{name} infinite"
        if isinstance(value, list) and any(isinstance(v, float) and math.isinf(v) for v in value):
            return f"{name} infinite"
    return None


_VALIDATORS = {
    "HIL_SENSOR": _validate_hil_sensor,
    "HIL_GPS": _validate_hil_gps,
    "HIL_STATE_QUATERNION": _validate_hil_state,
    "HIL_ACTUATOR_CONTROLS": _validate_hil_actuator_controls,
}


def validate(msg: object) -> str | None:
    """Reason why a decoded message must not be used, or None if it may.

    Simulator messages are checked field by field (finite, within physical bounds); any other
    message is refused only for an infinite float (NaN means "unset" in MAVLink, so the handler
    of that message decides).
    """
    check = _VALIDATORS.get(msg.get_type(), _validate_no_inf)
    return check(msg)
