"""What the simulator link does to a value: the resolution of HIL_SENSOR, HIL_GPS,
HIL_STATE_QUATERNION and HIL_ACTUATOR_CONTROLS, written once, free of MAVLink.

``hil.wire`` encodes and decodes the messages with these functions (``tests/test_codec.py``
holds the wire's encode + decode equal to them over random values), and the closed loop
(``sim/``) runs its readings through the same functions, so that a flight offline sees the
numbers ``hil-fc`` sees from ``hil-plant`` (issue 13, HIL = offline).

What the link does, field by field (MAVLink common.xml):

* time: every message carries ``time_usec``, an integer of microseconds; the receiver's time
  is ``time_usec * 1e-6`` s (:func:`usec`, :func:`seconds`, :func:`wire_time`).
* HIL_SENSOR: accel (m/s^2), gyro (rad/s), mag (gauss), abs_pressure (hPa), diff_pressure,
  pressure_alt (m) and temperature (degC) are float32 (:func:`f32`, :func:`f32_into`).
* HIL_GPS: lat, lon int32 in 1e-7 deg; alt int32 in mm; vn, ve, vd int16 in cm/s (clipped to
  +-32767); eph, epv uint16 in cm (clipped to 0..65535): :func:`gps_ints` (what the plant
  sends), :func:`gps_values` (what the flight controller reads), :func:`gps_resolution` (both).
  The flight controller turns the fix to NED about its origin (the first 3-D fix) with
  :func:`geodetic_to_ned` (WGS-84, exact: the formulas of pymap3d's ``geodetic2ned``).
* HIL_STATE_QUATERNION (ground truth): quaternion and rates float32 (the quaternion
  renormalized by the reader), lat/lon 1e-7 deg, alt mm, velocity cm/s, accel mG:
  :func:`state_resolution`.
* HIL_ACTUATOR_CONTROLS: the controls are float32 (:func:`f32`).

Rounding to an integer is Python's ``round`` (half to even), which numba reproduces; a float32
field is ``np.float64(np.float32(x))`` (numba keeps ``float(np.float32(x))`` a float32, so its
products would be float32's).

Every function here is plain Python on floats, ints and float64 vectors, in the subset numba
compiles, and this module imports no numba (``hil.wire`` is on the import path of the links,
which open before numba loads). Compiled code takes the compiled versions from :data:`nb`,
built at the first access (``from plant.link_resolution import nb``; ``nb.gps_resolution``
inside an ``@njit`` function), ``inline="always"``.
"""

from __future__ import annotations

import math
from types import FunctionType, ModuleType

import numpy as np

__all__ = [
    "CM",
    "DEG_E7",
    "G0",
    "MG",
    "MM",
    "USEC",
    "command_resolution_into",
    "f32",
    "f32_into",
    "geodetic_to_ned",
    "gps_ints",
    "gps_resolution",
    "gps_values",
    "round_clip",
    "seconds",
    "state_resolution",
    "usec",
    "wire_time",
]

USEC = 1e-6  # s per time_usec count
DEG_E7 = 1e-7  # deg per lat/lon count
MM = 1e-3  # m per alt count
CM = 0.01  # m (or m/s) per eph/epv (vel) count
G0 = 9.80665  # standard gravity (m/s^2): HIL_STATE_QUATERNION's accel is in mG
MG = G0 / 1000.0  # m/s^2 per mG count
INT16 = (-32768, 32767)
UINT16_MAX = 65535

# WGS-84 (pymap3d.Ellipsoid.from_name("wgs84"): the same two numbers)
_A = 6378137.0
_B = 6356752.31424518


def f32(x: float) -> float:
    """``x`` rounded to float32 (nearest, ties to even) and back, as a float32 field carries
    it."""
    return np.float64(np.float32(x))


def f32_into(src: np.ndarray, dst: np.ndarray) -> None:
    """``dst[i] = f32(src[i])`` for every element of ``src`` (HIL_SENSOR: every field of an
    IMU vector is float32 on the wire, whatever its layout); ``dst`` may be ``src``."""
    for i in range(src.shape[0]):
        dst[i] = np.float64(np.float32(src[i]))


def command_resolution_into(u: np.ndarray, dst: np.ndarray) -> None:
    """HIL_ACTUATOR_CONTROLS: a command vector (the channels of plant.signals.ACTUATORS) as
    the plant applies it (float32 controls)."""
    f32_into(u, dst)


def usec(t_s: float) -> int:
    """``time_usec`` (integer us) of a time ``t_s`` (s)."""
    return round(t_s * 1e6)


def seconds(time_usec: int) -> float:
    """The receiver's time (s) of ``time_usec`` (us)."""
    return time_usec * USEC


def wire_time(t_s: float) -> float:
    """A time (s) as the receiver reads it: ``seconds(usec(t_s))``."""
    return round(t_s * 1e6) * USEC


def round_clip(value: float, lo: int, hi: int) -> int:
    """``round(value)`` (half to even) clipped to ``[lo, hi]``: an integer field's count."""
    v = round(value)
    return lo if v < lo else hi if v > hi else v


def gps_ints(lat_deg: float, lon_deg: float, alt_m: float, vn: float, ve: float, vd: float,
             eph_m: float, epv_m: float) -> tuple[int, int, int, int, int, int, int, int]:
    """HIL_GPS's integer fields of a fix.

    Parameters
    ----------
    lat_deg, lon_deg : float
        WGS-84 (deg).
    alt_m : float
        Altitude MSL (m).
    vn, ve, vd : float
        Velocity NED (m/s).
    eph_m, epv_m : float
        Horizontal and vertical accuracy (m).

    Returns
    -------
    tuple of int
        lat, lon (1e-7 deg), alt (mm), vn, ve, vd (cm/s, within int16), eph, epv (cm, within
        uint16).
    """
    return (round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000.0),
            round_clip(vn * 100.0, INT16[0], INT16[1]), round_clip(ve * 100.0, INT16[0], INT16[1]),
            round_clip(vd * 100.0, INT16[0], INT16[1]), round_clip(eph_m * 100.0, 0, UINT16_MAX),
            round_clip(epv_m * 100.0, 0, UINT16_MAX))  # fmt: skip


def gps_values(lat: int, lon: int, alt: int, vn: int, ve: int, vd: int, eph: int, epv: int
               ) -> tuple[float, float, float, float, float, float, float, float]:
    """A fix as the flight controller reads HIL_GPS's integer fields: lat, lon (deg), alt (m),
    vn, ve, vd (m/s), eph, epv (m)."""
    return (lat * DEG_E7, lon * DEG_E7, alt * MM, vn * CM, ve * CM, vd * CM, eph * CM,
            epv * CM)


def gps_resolution(lat_deg: float, lon_deg: float, alt_m: float, vn: float, ve: float,
                   vd: float, eph_m: float, epv_m: float
                   ) -> tuple[float, float, float, float, float, float, float, float]:
    """A fix (units of :func:`gps_ints`) as it arrives over HIL_GPS:
    ``gps_values(*gps_ints(...))``."""
    a, b, c, d, e, f, g, h = gps_ints(lat_deg, lon_deg, alt_m, vn, ve, vd, eph_m, epv_m)
    return gps_values(a, b, c, d, e, f, g, h)


def _ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    n = _A * _A / math.hypot(_A * math.cos(lat), _B * math.sin(lat))
    return ((n + alt_m) * math.cos(lat) * math.cos(lon), (n + alt_m) * math.cos(lat)
            * math.sin(lon), (n * (_B / _A) ** 2 + alt_m) * math.sin(lat))


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float,
                    lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """NED (m) of a WGS-84 point about the origin (``lat0_deg``, ``lon0_deg``, ``alt0_m``):
    pymap3d's ``geodetic2ned`` (geodetic -> ECEF -> local), exact at any distance, as the
    flight controller turns a GPS fix into the position its estimator takes.

    Parameters
    ----------
    lat_deg, lon_deg, alt_m : float
        The point (deg, deg, m).
    lat0_deg, lon0_deg, alt0_m : float
        The origin (deg, deg, m).

    Returns
    -------
    tuple of float
        North, east, down (m).
    """
    x1, y1, z1 = _ecef(lat_deg, lon_deg, alt_m)
    x0, y0, z0 = _ecef(lat0_deg, lon0_deg, alt0_m)
    u, v, w = x1 - x0, y1 - y0, z1 - z0
    lat0 = math.radians(lat0_deg)
    lon0 = math.radians(lon0_deg)
    t = math.cos(lon0) * u + math.sin(lon0) * v
    east = -math.sin(lon0) * u + math.cos(lon0) * v
    up = math.cos(lat0) * t + math.sin(lat0) * w
    north = -math.sin(lat0) * t + math.cos(lat0) * w
    return north, east, -up


def state_resolution(quat: np.ndarray, rates: np.ndarray, lat_deg: float, lon_deg: float,
                     alt_m: float, vel_ned: np.ndarray, accel_body: np.ndarray,
                     out: np.ndarray) -> None:
    """HIL_STATE_QUATERNION (ground truth) as the flight controller reads it, into ``out``
    (16,): quat (w, x, y, z) float32 then renormalized, rates (rad/s) float32, lat, lon (deg,
    1e-7 resolution), alt (m, mm), vel_ned (m/s, cm/s within int16), accel_body (m/s^2, mG
    within int16)."""
    w, x, y, z = (np.float64(np.float32(quat[0])), np.float64(np.float32(quat[1])),
                  np.float64(np.float32(quat[2])), np.float64(np.float32(quat[3])))
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    out[0] = w / norm
    out[1] = x / norm
    out[2] = y / norm
    out[3] = z / norm
    for i in range(3):
        out[4 + i] = np.float64(np.float32(rates[i]))
    out[7] = round(lat_deg * 1e7) * DEG_E7
    out[8] = round(lon_deg * 1e7) * DEG_E7
    out[9] = round(alt_m * 1000.0) * MM
    for i in range(3):
        out[10 + i] = round_clip(vel_ned[i] * 100.0, INT16[0], INT16[1]) * CM
    for i in range(3):
        out[13 + i] = round_clip(accel_body[i] * (1000.0 / G0), INT16[0], INT16[1]) * MG


_COMPILED = ("f32", "f32_into", "command_resolution_into", "usec", "seconds", "wire_time",
             "round_clip", "gps_ints", "gps_values", "gps_resolution", "_ecef",
             "geodetic_to_ned", "state_resolution")


def _compiled() -> ModuleType:
    """The functions of this module compiled by numba (``njit``, ``inline="always"``), as the
    attributes of a module (numba resolves a module's attributes in compiled code): callable
    from other compiled code and from Python. Built at the first access of :data:`nb`."""
    from numba import njit

    mod = ModuleType(f"{__name__}.nb", _compiled.__doc__)
    g = globals()
    # compiled in dependency order, each seeing the compiled versions of the ones before
    scope = dict(g)
    for name in _COMPILED:
        fn = g[name]
        clone = FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__)
        clone.__doc__ = fn.__doc__
        scope[name] = njit(cache=True, inline="always", error_model="numpy")(clone)
        setattr(mod, name.lstrip("_"), scope[name])
    return mod


def __getattr__(name: str):  # ``nb``: numba only when compiled code asks for it
    if name == "nb":
        compiled = _compiled()
        globals()["nb"] = compiled
        return compiled
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
