"""Geodesy and environment about the home point: NED <-> WGS-84, Earth's field, ISA atmosphere.

Field libraries do the work: `pymap3d` for the geodetic conversions, `pygeomag` (World Magnetic
Model 2025) for the magnetic field, `ambiance` (ICAO 1993 standard atmosphere) for the
atmosphere. `isa_troposphere` and `pressure_altitude` are closed-form troposphere formulas for
the sensor hot path; a test holds them equal to `ambiance`.

Altitudes are WGS-84 ellipsoidal heights, taken as altitude above mean sea level too (the geoid
undulation, tens of metres, is ignored: it shifts every altitude by the same constant).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from ambiance import Atmosphere
from numba import njit
from pygeomag import GeoMag

__all__ = [
    "Home",
    "geodetic_to_ned",
    "isa",
    "isa_troposphere",
    "magnetic_field_ned",
    "ned_to_geodetic",
    "pressure_altitude",
]

_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")
_NT_TO_GAUSS = 1e-5

# ICAO standard atmosphere (1993), the constants `ambiance` uses.
_G0 = 9.80665  # standard gravity, m/s^2
_R_AIR = 287.05287  # specific gas constant of dry air, J/(kg K)
_P0 = 101_325.0  # sea-level pressure, Pa
_T0 = 288.15  # sea-level temperature, K
_LAPSE = 0.0065  # troposphere lapse rate, K/m (of geopotential height)
_R_EARTH = 6_356_766.0  # nominal Earth radius for geopotential height, m
_H_TROPOPAUSE = 11_000.0  # geopotential height of the tropopause, m
_H_MIN = -5_000.0  # lowest geopotential height of the ICAO tables, m
_EXPONENT = _G0 / (_R_AIR * _LAPSE)  # g M / (R* L), about 5.2559


def _finite_float(name: str, value: float) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


@dataclass(frozen=True, slots=True)
class Home:
    """Origin of the NED frame.

    Parameters
    ----------
    lat_deg : float
        Geodetic latitude (deg, WGS-84), in [-90, 90].
    lon_deg : float
        Longitude (deg), in [-180, 180].
    alt_m : float
        Altitude (m, WGS-84 ellipsoid, taken as MSL), in [-1000, 80000].

    Raises
    ------
    ValueError
        If a field is not finite or out of range; the message names the field.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("lat_deg", -90.0, 90.0),
            ("lon_deg", -180.0, 180.0),
            ("alt_m", -1_000.0, 80_000.0),
        ):
            value = _finite_float(name, getattr(self, name))
            if not lo <= value <= hi:
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
            object.__setattr__(self, name, value)


def _as_points(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape[-1:] != (3,) or arr.ndim > 2:
        raise ValueError(f"{name} must have shape (3,) or (N, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def ned_to_geodetic(
    home: Home, ned: np.ndarray
) -> tuple[float | np.ndarray, float | np.ndarray, float | np.ndarray]:
    """Convert NED coordinates about `home` to geodetic coordinates (WGS-84, via pymap3d).

    Parameters
    ----------
    home : Home
        Origin of the NED frame.
    ned : array_like, shape (3,) or (N, 3)
        North, east, down (m).

    Returns
    -------
    lat_deg, lon_deg, alt_m : float or ndarray of shape (N,)
        Latitude (deg), longitude (deg), altitude (m).

    Raises
    ------
    ValueError
        If `ned` has the wrong shape or is not finite.

    Examples
    --------
    >>> lat, lon, alt = ned_to_geodetic(Home(47.0, 8.0, 400.0), [0.0, 0.0, -10.0])
    >>> round(alt, 6)
    410.0
    """
    pts = _as_points("ned", ned)
    lat, lon, alt = pymap3d.ned2geodetic(
        pts[..., 0], pts[..., 1], pts[..., 2], home.lat_deg, home.lon_deg, home.alt_m, ell=_WGS84
    )
    if pts.ndim == 1:
        return float(lat), float(lon), float(alt)
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def geodetic_to_ned(
    home: Home,
    lat_deg: float | np.ndarray,
    lon_deg: float | np.ndarray,
    alt_m: float | np.ndarray,
) -> np.ndarray:
    """Convert geodetic coordinates (WGS-84) to NED about `home` (via pymap3d).

    Parameters
    ----------
    home : Home
        Origin of the NED frame.
    lat_deg, lon_deg : float or array_like of shape (N,)
        Latitude and longitude (deg).
    alt_m : float or array_like of shape (N,)
        Altitude (m).

    Returns
    -------
    ndarray, shape (3,) or (N, 3)
        North, east, down (m).

    Raises
    ------
    ValueError
        If an input is not finite or a latitude is outside [-90, 90]; the message names it.
    """
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    alt = np.asarray(alt_m, dtype=np.float64)
    for name, arr in (("lat_deg", lat), ("lon_deg", lon), ("alt_m", alt)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr}")
    if (np.abs(lat) > 90.0).any():
        raise ValueError(f"lat_deg must be in [-90, 90], got {lat}")
    n, e, d = pymap3d.geodetic2ned(
        lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_m, ell=_WGS84
    )
    return np.stack([np.asarray(n), np.asarray(e), np.asarray(d)], axis=-1).astype(np.float64)


@functools.lru_cache(maxsize=64)
def _wmm_field_nt(
    lat_deg: float, lon_deg: float, alt_km: float, decimal_year: float
) -> tuple[float, float, float]:
    try:
        result = GeoMag().calculate(glat=lat_deg, glon=lon_deg, alt=alt_km, time=decimal_year)
    except ValueError as exc:  # pygeomag: date outside the model's 5-year life span
        raise ValueError(f"decimal_year {decimal_year} is not usable with WMM: {exc}") from exc
    return float(result.x), float(result.y), float(result.z)


def magnetic_field_ned(home: Home, decimal_year: float) -> np.ndarray:
    """Earth's magnetic field at `home` from the World Magnetic Model 2025 (pygeomag).

    Computed once per (home, decimal_year) and cached; the field changes by well under a
    milligauss over the few kilometres a flight covers, so one value serves the whole run.

    Parameters
    ----------
    home : Home
        Place of the field (latitude, longitude, altitude).
    decimal_year : float
        Date as a decimal year, within the model's life span 2025.0 - 2030.0.

    Returns
    -------
    ndarray, shape (3,)
        Field north, east, down (gauss; 1 G = 1e5 nT). A fresh copy.

    Raises
    ------
    ValueError
        If `decimal_year` is not finite or outside the WMM-2025 life span.

    Examples
    --------
    >>> b = magnetic_field_ned(Home(47.0, 8.0, 400.0), 2026.9)
    >>> bool(0.4 < float(np.linalg.norm(b)) < 0.5)
    True
    """
    year = _finite_float("decimal_year", decimal_year)
    field_nt = _wmm_field_nt(home.lat_deg, home.lon_deg, home.alt_m / 1000.0, year)
    return np.array(field_nt, dtype=np.float64) * _NT_TO_GAUSS


def isa(
    alt_m: float | np.ndarray,
) -> tuple[float | np.ndarray, float | np.ndarray, float | np.ndarray]:
    """ICAO standard atmosphere at a geometric altitude (via `ambiance`).

    Parameters
    ----------
    alt_m : float or array_like
        Geometric altitude above mean sea level (m), in [-5004, 81020].

    Returns
    -------
    pressure_pa : float or ndarray
        Static pressure (Pa).
    temperature_k : float or ndarray
        Temperature (K).
    density : float or ndarray
        Air density (kg/m^3).

    Raises
    ------
    ValueError
        If `alt_m` is not finite or outside the table.
    """
    h = np.asarray(alt_m, dtype=np.float64)
    if not np.isfinite(h).all():
        raise ValueError(f"alt_m must be finite, got {h}")
    try:
        atm = Atmosphere(h.reshape(-1))
    except ValueError as exc:
        raise ValueError(f"alt_m out of the ICAO atmosphere range: {exc}") from exc
    p, t, rho = (
        atm.pressure.reshape(h.shape),
        atm.temperature.reshape(h.shape),
        atm.density.reshape(h.shape),
    )
    if h.ndim == 0:
        return float(p), float(t), float(rho)
    return p, t, rho


@njit(cache=True, error_model="numpy")
def troposphere_nb(alt_m):
    """Compiled core of `isa_troposphere`: (pressure Pa, temperature K, True), or
    (nan, nan, False) outside the troposphere (-5 km to 11 km of geopotential height)."""
    geopotential = _R_EARTH * alt_m / (_R_EARTH + alt_m)
    if not _H_MIN <= geopotential <= _H_TROPOPAUSE:
        return math.nan, math.nan, False
    temperature = _T0 - _LAPSE * geopotential
    return _P0 * (temperature / _T0) ** _EXPONENT, temperature, True


@njit(cache=True, error_model="numpy")
def pressure_altitude_nb(pressure_pa):
    """Compiled core of `pressure_altitude` (`pressure_pa` positive, not checked)."""
    geopotential = _T0 / _LAPSE * (1.0 - (pressure_pa / _P0) ** (1.0 / _EXPONENT))
    return _R_EARTH * geopotential / (_R_EARTH - geopotential)


def isa_troposphere(alt_m: float) -> tuple[float, float]:
    """Closed-form ICAO troposphere, fast enough for a 250 Hz barometer.

    p = p0 (1 - L H / T0) ** (g0 M / (R* L)), T = T0 - L H, with H the geopotential height
    of `alt_m`. Above the tropopause (11 km) or below -5 km it falls back to `isa`.

    Parameters
    ----------
    alt_m : float
        Geometric altitude above mean sea level (m).

    Returns
    -------
    pressure_pa : float
        Static pressure (Pa).
    temperature_k : float
        Temperature (K).
    """
    pressure, temperature, inside = troposphere_nb(_finite_float("alt_m", alt_m))
    if not inside:
        p, t, _ = isa(alt_m)
        return float(p), float(t)
    return pressure, temperature


def pressure_altitude(pressure_pa: float) -> float:
    """Geometric altitude (m) at which the ICAO troposphere has `pressure_pa` (Pa).

    The inverse of `isa_troposphere` below the tropopause (about 226 hPa and above).

    Parameters
    ----------
    pressure_pa : float
        Static pressure (Pa), positive.

    Returns
    -------
    float
        Pressure altitude (m).

    Raises
    ------
    ValueError
        If `pressure_pa` is not positive.
    """
    if not pressure_pa > 0.0:
        raise ValueError(f"pressure_pa must be positive, got {pressure_pa}")
    return pressure_altitude_nb(float(pressure_pa))


@njit(cache=True, error_model="numpy", inline="always")
def local_geodetic_nb(coef, n, e, d):
    """Compiled core of :meth:`LocalGeodetic.geodetic_of`: ``coef`` is its (3, 10) table."""
    nn, ee, dd, ne, nd, ed = n * n, e * e, d * d, n * e, n * d, e * d
    out = [0.0, 0.0, 0.0]
    for k in range(3):
        c = coef[k]
        out[k] = (c[0] + (c[1] * n + c[2] * e + c[3] * d)
                  + (c[4] * nn + c[5] * ee + c[6] * dd + c[7] * ne + c[8] * nd + c[9] * ed))
    return out[0], out[1], out[2]


EXACT_BEYOND_M = 1000.0  # LocalGeodetic.geodetic: pymap3d itself farther than this from home


@functools.lru_cache(maxsize=16)
def local_geodetic(home: Home) -> LocalGeodetic:
    """The :class:`LocalGeodetic` of ``home``, built once (it costs ~40 pymap3d calls)."""
    return LocalGeodetic(home)


class LocalGeodetic:
    """Fast NED <-> geodetic conversion about a home point for the 250 Hz hot paths.

    pymap3d (the field library) defines the mapping; this class expands it to second order
    about ``home`` once, by central differences of pymap3d itself, and evaluates the quadratic.
    The remainder is third order in the distance: below 0.1 mm within 1 km of home, below
    10 cm within 10 km (``tests/test_geodesy_fast.py`` checks it against pymap3d). Use
    :func:`ned_to_geodetic` / :func:`geodetic_to_ned` where exactness far away matters (GPS).
    """

    def __init__(self, home: Home, scale_m: float = 100.0) -> None:
        self.home = home
        h0 = np.array([home.lat_deg, home.lon_deg, home.alt_m])

        def fwd(x):
            return np.array(pymap3d.ned2geodetic(x[0], x[1], x[2], *h0, ell=_WGS84), float)

        def inv(g):
            return np.array(pymap3d.geodetic2ned(g[0], g[1], g[2], *h0, ell=_WGS84), float)

        self._fj, self._fh = _quadratic(fwd, np.zeros(3), np.full(3, scale_m))
        dg = np.array([scale_m / 111_000.0, scale_m / 111_000.0, scale_m])
        self._ij, self._ih = _quadratic(inv, h0, dg)
        self._h0 = h0
        self.coef = _coefficients(h0, self._fj, self._fh)
        self.inverse_coef = _coefficients(np.zeros(3), self._ij, self._ih)  # of (g - home)

    def to_geodetic(self, ned) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of a NED point (m), shape (3,)."""
        x = np.asarray(ned, float)
        if x.shape != (3,):
            raise ValueError(f"ned must have shape (3,), got {x.shape}")
        n, e, d = x.tolist()
        return self.geodetic_of(n, e, d)

    def geodetic_of(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of the NED point (`n`, `e`, `d`) (m) given as floats
        (not checked); compiled (:func:`local_geodetic_nb` on ``self.coef``)."""
        return local_geodetic_nb(self.coef, float(n), float(e), float(d))

    def geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m) of the NED point (m): the quadratic within
        ``EXACT_BEYOND_M`` of home (error below 0.1 mm there), pymap3d itself beyond. For
        the streams that run at the sensor or telemetry rate (GPS fixes, GLOBAL_POSITION_INT),
        where pymap3d's 0.2 ms a point is a tenth of a lockstep cycle."""
        if n * n + e * e + d * d <= EXACT_BEYOND_M * EXACT_BEYOND_M:
            return local_geodetic_nb(self.coef, float(n), float(e), float(d))
        lat, lon, alt = ned_to_geodetic(self.home, np.array((n, e, d), dtype=float))
        return float(lat), float(lon), float(alt)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """NED point (m) of a geodetic position; compiled (:func:`local_geodetic_nb` on
        ``self.inverse_coef``, the same quadratic form as the forward map)."""
        h = self.home
        return np.array(local_geodetic_nb(self.inverse_coef, float(lat_deg) - h.lat_deg,
                                          float(lon_deg) - h.lon_deg, float(alt_m) - h.alt_m))


def _coefficients(f0: np.ndarray, jac: np.ndarray, hes: np.ndarray) -> np.ndarray:
    """(3, 10) table of :func:`local_geodetic_nb`: per output k, f0, the Jacobian row, then the
    quadratic form's coefficients of nn, ee, dd, ne, nd, ed (0.5 H_ii and H_ij of the
    symmetrized Hessian)."""
    fh = 0.5 * (hes + hes.transpose(0, 2, 1))
    return np.array([
        (f0[k], *jac[k], 0.5 * fh[k, 0, 0], 0.5 * fh[k, 1, 1], 0.5 * fh[k, 2, 2],
         fh[k, 0, 1], fh[k, 0, 2], fh[k, 1, 2]) for k in range(3)])


def _quadratic(f, x0: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian and Hessians (k, i, j) of ``f`` at ``x0`` by central differences."""
    n = x0.size
    f0 = f(x0)
    jac = np.zeros((f0.size, n))
    hes = np.zeros((f0.size, n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h[i]
        fp, fm = f(x0 + e), f(x0 - e)
        jac[:, i] = (fp - fm) / (2 * h[i])
        hes[:, i, i] = (fp - 2 * f0 + fm) / h[i] ** 2
        for j in range(i + 1, n):
            g = np.zeros(n)
            g[j] = h[j]
            v = (f(x0 + e + g) - f(x0 + e - g) - f(x0 - e + g) + f(x0 - e - g)) / (
                4 * h[i] * h[j])
            hes[:, i, j] = hes[:, j, i] = v
    return jac, hes
