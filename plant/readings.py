"""Sensor readings and truth samples exchanged between the plant and its users.

These are plain dataclasses in SI units (plus the units MAVLink carries where a field says so),
free of MAVLink: `hil` converts them to HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION at the wire.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, TypeVar

import numpy as np

_T = TypeVar("_T")


@dataclass(frozen=True, slots=True)
class ImuReading:
    """IMU sample in body FRD axes.

    accel: specific force (m/s^2), about (0, 0, -9.81) at rest level.
    gyro: angular rate (rad/s).
    mag: magnetic field (gauss).
    abs_pressure: static pressure (hPa); pressure_alt: barometric altitude (m, ISA);
    temperature: air temperature (degC); diff_pressure: (hPa), 0 for the saucer.
    time_s: simulation time of the sample (s).
    """

    time_s: float
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    abs_pressure: float
    diff_pressure: float
    pressure_alt: float
    temperature: float


@dataclass(frozen=True, slots=True)
class GpsReading:
    """GNSS fix as a receiver reports it (possibly delayed).

    lat_deg, lon_deg: WGS-84 degrees; alt_m: altitude above MSL (m);
    vel_ned: velocity (m/s) north, east, down; eph_m / epv_m: horizontal / vertical accuracy (m);
    fix_type: 3 for a 3D fix; satellites_visible: count; time_s: simulation time of the fix.
    """

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: np.ndarray
    eph_m: float
    epv_m: float
    fix_type: int
    satellites_visible: int


@dataclass(frozen=True, slots=True)
class TruthSample:
    """Ground truth of the vehicle for HIL_STATE_QUATERNION and logging.

    quat: body-to-NED attitude quaternion (w, x, y, z); rates: body rates (rad/s);
    lat_deg, lon_deg, alt_m: geodetic position; vel_ned (m/s); accel_body: specific force (m/s^2);
    airspeed: true airspeed (m/s); pos_ned: position about home (m).
    """

    time_s: float
    quat: np.ndarray
    rates: np.ndarray
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    lat_deg: float
    lon_deg: float
    alt_m: float
    accel_body: np.ndarray
    airspeed: float


def fast_constructor(cls: type[_T]) -> Callable[..., _T]:
    """A constructor of the frozen, slotted dataclass `cls` taking every field positionally
    (no defaults, no checks), for the 250 Hz sensor path. It fills the slots through their
    descriptors, about half the cost of the frozen ``__init__`` (``object.__setattr__`` per
    field); like that ``__init__`` it is generated code. The instance equals ``cls(*values)``.
    """
    names = [f.name for f in fields(cls)]
    scope: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    lines = [f"def make({', '.join(names)}):", "    obj = _new(_cls)"]
    for i, name in enumerate(names):
        scope[f"_set{i}"] = getattr(cls, name).__set__
        lines.append(f"    _set{i}(obj, {name})")
    lines.append("    return obj")
    exec("\n".join(lines), scope)  # noqa: S102 (source built above from field names only)
    make = scope["make"]
    make.__doc__ = f"{cls.__name__}({', '.join(names)}), built through its slots."
    return make
