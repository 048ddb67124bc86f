"""Wind models: the velocity of the air in NED (m/s) as a function of time and position.

Contract (RotorPy style): a wind is anything with

- ``velocity(t, pos_ned) -> ndarray (3,)``: air velocity north, east, down (m/s) at time
  ``t`` (s) and position ``pos_ned`` (m, about home);
- ``velocity_batch(t, pos_ned) -> ndarray (N, 3)``: the same for N positions ``(N, 3)`` at
  one time.

Every model here is uniform in space (``uniform = True``) and also offers
``velocity_tuple(t) -> (float, float, float)``: the same velocity as three floats, without
arrays, for the simulator's 1 kHz physics step (`velocity` is built on it). A `Composite` is
uniform when all its parts are.

`NoWind`, `SteadyWind` and `StepGust` are pure functions of (t, position). `DrydenWind` is
stateful: it runs discretised shaping filters forward in time and must be queried at
non-decreasing ``t``; its output is a pure function of the seed and of ``t`` (not of how
the queries are spaced). `wind_from_config` builds any of them from a scenario-file table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

__all__ = [
    "Composite",
    "DrydenWind",
    "NoWind",
    "SteadyWind",
    "StepGust",
    "Wind",
    "dryden_low_altitude",
    "wind_from_config",
]

_FT = 0.3048  # m per foot
_NOISE_BLOCK = 4096  # white-noise samples drawn per refill (fixed: keeps draws chunk-invariant)


@runtime_checkable
class Wind(Protocol):
    """What a wind model provides (see the module docstring)."""

    def velocity(self, t: float, pos_ned: np.ndarray) -> np.ndarray:
        """Air velocity NED (m/s) at time `t` (s) and position `pos_ned` (m)."""
        ...

    def velocity_batch(self, t: float, pos_ned: np.ndarray) -> np.ndarray:
        """Air velocity NED (m/s), shape (N, 3), at time `t` (s) for positions (N, 3) (m)."""
        ...


def _vec3(name: str, value: Any) -> np.ndarray:
    """A read-only copy of a finite 3-vector (the models keep float copies of it too)."""
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got {arr}")
    arr.flags.writeable = False
    return arr


def _floats3(arr: np.ndarray) -> tuple[float, float, float]:
    a, b, c = arr.tolist()
    return a, b, c


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def _check_t(t: float) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t must be finite, got {t}")
    return t


def _n_points(pos_ned: np.ndarray) -> int:
    pts = np.asarray(pos_ned)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pos_ned must have shape (N, 3), got {pts.shape}")
    return pts.shape[0]


class _UniformWind:
    """A wind the same everywhere in space: subclasses define `velocity_tuple(t)`."""

    uniform = True

    def velocity_tuple(self, t: float) -> tuple[float, float, float]:
        """Air velocity NED (m/s) at time `t` (s) as three floats (`t` is not checked)."""
        raise NotImplementedError

    def velocity(self, t: float, pos_ned: np.ndarray | None = None) -> np.ndarray:
        """Air velocity NED (m/s) at time `t` (s); uniform, so `pos_ned` (m) is not used."""
        return np.array(self.velocity_tuple(_check_t(t)))

    def velocity_batch(self, t: float, pos_ned: np.ndarray) -> np.ndarray:
        """Air velocity NED (m/s), shape (N, 3), at time `t` (s) for positions (N, 3) (m)."""
        return np.tile(np.array(self.velocity_tuple(_check_t(t))), (_n_points(pos_ned), 1))


class NoWind(_UniformWind):
    """Still air: zero velocity everywhere, always."""

    def velocity_tuple(self, t: float) -> tuple[float, float, float]:
        """Zero air velocity (m/s) at any time `t` (s)."""
        return 0.0, 0.0, 0.0

    def __repr__(self) -> str:
        return "NoWind()"


class SteadyWind(_UniformWind):
    """A constant, uniform wind.

    Parameters
    ----------
    vel_ned : array_like, shape (3,)
        Air velocity north, east, down (m/s); (3, 0, 0) blows toward the north.
    """

    def __init__(self, vel_ned: Sequence[float] | np.ndarray) -> None:
        self.vel_ned = _vec3("vel_ned", vel_ned)
        self._vel = _floats3(self.vel_ned)

    def velocity_tuple(self, t: float) -> tuple[float, float, float]:
        """The constant air velocity NED (m/s) at any time `t` (s), as three floats."""
        return self._vel

    def __repr__(self) -> str:
        return f"SteadyWind({self.vel_ned.tolist()})"


class StepGust(_UniformWind):
    """A uniform step gust: the air velocity jumps from `base` to `vel_ned` at `t_start`.

    The paper's disturbance case is a horizontal step gust at 20 s. The gust holds for
    ``t_start <= t < t_start + duration`` (forever if `duration` is None), then the wind
    returns to `base`.

    Parameters
    ----------
    t_start : float
        Onset of the gust (s).
    vel_ned : array_like, shape (3,)
        Air velocity during the gust, north, east, down (m/s).
    duration : float, optional
        Length of the gust (s), positive; None for a gust that never ends.
    base : array_like, shape (3,), optional
        Air velocity outside the gust (m/s); zero by default.
    """

    def __init__(
        self,
        t_start: float,
        vel_ned: Sequence[float] | np.ndarray,
        duration: float | None = None,
        base: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        self.t_start = _real("t_start", t_start)
        self.vel_ned = _vec3("vel_ned", vel_ned)
        if duration is not None:
            duration = _real("duration", duration)
            if duration <= 0.0:
                raise ValueError(f"duration must be positive, got {duration}")
        self.duration = duration
        self.base = _vec3("base", (0.0, 0.0, 0.0) if base is None else base)
        self._t_end = math.inf if duration is None else self.t_start + duration
        self._gust = _floats3(self.vel_ned)
        self._base = _floats3(self.base)

    def velocity_tuple(self, t: float) -> tuple[float, float, float]:
        """Air velocity NED (m/s) at time `t` (s) as three floats (`t` is not checked)."""
        return self._gust if self.t_start <= t < self._t_end else self._base

    def __repr__(self) -> str:
        return (
            f"StepGust(t_start={self.t_start}, vel_ned={self.vel_ned.tolist()}, "
            f"duration={self.duration}, base={self.base.tolist()})"
        )


class Composite:
    """The sum of several winds (e.g. a steady wind plus Dryden turbulence plus a gust).

    Parameters
    ----------
    *winds : Wind
        The winds to add; none gives still air.
    """

    def __init__(self, *winds: Wind) -> None:
        for i, wind in enumerate(winds):
            if not isinstance(wind, Wind):
                raise ValueError(f"winds[{i}] is not a wind (needs velocity, velocity_batch)")
        self.winds = tuple(winds)
        #: True when every part is uniform in space: then `velocity_tuple` is available
        self.uniform = all(getattr(w, "uniform", False) is True for w in self.winds)
        self._parts = tuple(w.velocity_tuple for w in self.winds) if self.uniform else ()

    def velocity_tuple(self, t: float) -> tuple[float, float, float]:
        """Sum of the winds' air velocities NED (m/s) at `t` (s) as three floats.

        Only for a composite of uniform winds (``uniform`` True); `t` as the parts check it.

        Raises
        ------
        ValueError
            If a part is not uniform in space (use `velocity` with a position).
        """
        if not self.uniform:
            raise ValueError("Composite.velocity_tuple needs winds that are uniform in space")
        n = e = d = 0.0
        for part in self._parts:
            a, b, c = part(t)
            n += a
            e += b
            d += c
        return n, e, d

    def velocity(self, t: float, pos_ned: np.ndarray) -> np.ndarray:
        """Sum of the winds' air velocities NED (m/s) at `t` (s) and `pos_ned` (m)."""
        if self.uniform:
            return np.array(self.velocity_tuple(_check_t(t)))
        out = np.zeros(3)
        for wind in self.winds:
            out += wind.velocity(t, pos_ned)
        return out

    def velocity_batch(self, t: float, pos_ned: np.ndarray) -> np.ndarray:
        """Sum of the winds' air velocities NED (m/s), (N, 3), at `t` (s) for (N, 3) (m)."""
        out = np.zeros((_n_points(pos_ned), 3))
        for wind in self.winds:
            out += wind.velocity_batch(t, pos_ned)
        return out

    def __repr__(self) -> str:
        return f"Composite({', '.join(repr(w) for w in self.winds)})"


def dryden_low_altitude(
    w20: float, altitude_m: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Dryden turbulence intensities and scale lengths, MIL-F-8785C low-altitude model.

    With h in feet (clipped below at 10 ft, as the MATLAB Aerospace Blockset does):
    sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h) ** 0.4,
    L_w = h, L_u = L_v = h / (0.177 + 0.000823 h) ** 1.2.

    Parameters
    ----------
    w20 : float
        Wind speed at 20 ft (6.1 m) above ground (m/s), non-negative. 15 knots (7.7 m/s) is
        the standard's "light", 30 knots "moderate", 45 knots "severe".
    altitude_m : float
        Height above ground (m), at most 1000 ft (304.8 m).

    Returns
    -------
    sigma : tuple of 3 floats
        RMS intensities (sigma_u, sigma_v, sigma_w) (m/s).
    length : tuple of 3 floats
        Scale lengths (L_u, L_v, L_w) (m).

    Raises
    ------
    ValueError
        If `w20` is negative or `altitude_m` is outside [0, 304.8] m.
    """
    w20 = _real("w20", w20)
    altitude_m = _real("altitude_m", altitude_m)
    if w20 < 0.0:
        raise ValueError(f"w20 must be non-negative, got {w20}")
    if not 0.0 <= altitude_m <= 1000.0 * _FT + 1e-9:
        raise ValueError(
            f"altitude_m must be in [0, 304.8] m for the low-altitude model, got {altitude_m}; "
            "give sigma and length directly above it"
        )
    h_ft = max(altitude_m / _FT, 10.0)
    k = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * w20
    sigma_uv = sigma_w / k**0.4
    length_uv = h_ft / k**1.2 * _FT
    return (sigma_uv, sigma_uv, sigma_w), (length_uv, length_uv, h_ft * _FT)


def _shaping_filter(order: int, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unscaled continuous shaping filter (A, B, C) with time constant `tau` = L / V (s).

    order 1: 1 / (1 + tau s) (longitudinal); order 2: (1 + sqrt(3) tau s) / (1 + tau s)^2
    (lateral and vertical).
    """
    if order == 1:
        return np.array([[-1.0 / tau]]), np.array([[1.0]]), np.array([[1.0 / tau]])
    a = np.array([[0.0, 1.0], [-1.0 / tau**2, -2.0 / tau]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[1.0 / tau**2, math.sqrt(3.0) / tau]])
    return a, b, c


class DrydenWind:
    """Dryden turbulence (MIL-F-8785C), spatially uniform, from seeded white noise.

    The longitudinal component has the spectrum sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w/V)^2)
    (autocorrelation sigma_u^2 exp(-V tau / L_u)); the lateral and vertical ones
    sigma^2 (L / (pi V)) (1 + 3 (L w/V)^2) / (1 + (L w/V)^2)^2 (autocorrelation
    sigma^2 (1 - V tau / (2 L)) exp(-V tau / L)). Each shaping filter is discretised exactly
    (zero-order hold of the state transition, discrete noise covariance from the stationary
    covariance), so the variance is the same at every step `dt`. The filters start in their
    stationary distribution (no transient), and between steps the output is interpolated
    linearly.

    The longitudinal axis points along `heading_deg` (the direction the mean wind blows
    toward); the vertical component is positive down. The field is uniform in space: every
    position sees the same gust (the vehicle is small against the scale lengths).

    Stateful: query at non-decreasing `t`; each query advances the filters by as many steps
    of `dt` as needed. The sequence is a pure function of (`seed`, `t`): the same seed gives
    the same values however the queries are spaced. `reset` rewinds to t = 0.

    Parameters
    ----------
    seed : int
        Seed of the numpy Generator driving the filters.
    w20 : float, optional
        Wind speed at 20 ft (m/s); with `altitude_m` gives sigma and L through
        `dryden_low_altitude`. Either `w20` or both `sigma` and `length` must be given.
    altitude_m : float
        Height above ground for the low-altitude model (m), default 10.
    sigma : array_like of 3 floats, optional
        RMS intensities (sigma_u, sigma_v, sigma_w) (m/s), overriding `w20`.
    length : array_like of 3 floats, optional
        Scale lengths (L_u, L_v, L_w) (m), positive, overriding `w20`.
    airspeed : float, optional
        Speed V at which the frozen turbulence field sweeps past the vehicle (m/s); for a
        hovering vehicle the mean wind speed. Defaults to `w20`.
    heading_deg : float
        Direction of the longitudinal axis, clockwise from north (deg).
    dt : float
        Internal filter step (s), default 0.001 (the 1 kHz physics step).

    Raises
    ------
    ValueError
        On a missing or invalid parameter; the message names it.
    """

    uniform = True

    def __init__(
        self,
        seed: int,
        w20: float | None = None,
        altitude_m: float = 10.0,
        sigma: Sequence[float] | None = None,
        length: Sequence[float] | None = None,
        airspeed: float | None = None,
        heading_deg: float = 0.0,
        dt: float = 0.001,
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)
        self.dt = _real("dt", dt)
        if self.dt <= 0.0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if (sigma is None) != (length is None):
            raise ValueError("sigma and length must be given together")
        if sigma is None:
            if w20 is None:
                raise ValueError("w20 (or sigma and length) must be given")
            sigma, length = dryden_low_altitude(w20, altitude_m)
        self.sigma = _vec3("sigma", sigma)
        self.length = _vec3("length", length)
        if (self.sigma < 0.0).any():
            raise ValueError(f"sigma must be non-negative, got {self.sigma}")
        if (self.length <= 0.0).any():
            raise ValueError(f"length must be positive, got {self.length}")
        if airspeed is None:
            airspeed = w20
        if airspeed is None:
            raise ValueError("airspeed must be given when w20 is not")
        self.airspeed = _real("airspeed", airspeed)
        self.heading_deg = _real("heading_deg", heading_deg)
        if self.airspeed <= 0.0 and (self.sigma > 0.0).any():
            raise ValueError(f"airspeed must be positive for turbulence, got {self.airspeed}")
        psi = math.radians(self.heading_deg)
        self._cos, self._sin = math.cos(psi), math.sin(psi)
        self._build_filters()
        self.reset()

    def _build_filters(self) -> None:
        """Block-diagonal discrete filter x+ = Ad x + G n, y = C x, n ~ N(0, I5)."""
        ad = np.zeros((5, 5))
        g = np.zeros((5, 5))
        c = np.zeros((3, 5))
        p0 = np.zeros((5, 5))
        blocks = ((0, 1, slice(0, 1)), (1, 2, slice(1, 3)), (2, 2, slice(3, 5)))
        for axis, order, sl in blocks:
            if self.sigma[axis] == 0.0:
                continue
            a, b, cc = _shaping_filter(order, self.length[axis] / self.airspeed)
            p = solve_continuous_lyapunov(a, -b @ b.T)
            scale = self.sigma[axis] ** 2 / float((cc @ p @ cc.T)[0, 0])
            p = p * scale  # stationary covariance giving output variance sigma^2
            phi = expm(a * self.dt)
            q = p - phi @ p @ phi.T
            q = 0.5 * (q + q.T)
            w, v = np.linalg.eigh(q)
            ad[sl, sl] = phi
            g[sl, sl] = v * np.sqrt(np.clip(w, 0.0, None))
            c[axis, sl] = cc
            wp, vp = np.linalg.eigh(0.5 * (p + p.T))
            p0[sl, sl] = vp * np.sqrt(np.clip(wp, 0.0, None))
        self._ad = ad.tolist()
        self._g = g.tolist()
        self._c = (c[0, 0], c[1, 1], c[1, 2], c[2, 3], c[2, 4])
        self._p0 = p0

    def reset(self) -> None:
        """Rewind to t = 0 with the seed's initial state (stationary draw)."""
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.empty((0, 5))
        self._noise_i = 0
        x0 = self._p0 @ self._rng.standard_normal(5)
        self._x = x0.tolist()
        self._k = 0  # index of the step whose output is _y0
        self._y0 = self._output(self._x)
        self._x1 = self._step(self._x)
        self._y1 = self._output(self._x1)

    def _output(self, x: list[float]) -> tuple[float, float, float]:
        cu, cv1, cv2, cw1, cw2 = self._c
        u = cu * x[0]
        v = cv1 * x[1] + cv2 * x[2]
        w = cw1 * x[3] + cw2 * x[4]
        return (u * self._cos - v * self._sin, u * self._sin + v * self._cos, w)

    def _step(self, x: list[float]) -> list[float]:
        if self._noise_i >= len(self._noise):
            self._noise = self._rng.standard_normal((_NOISE_BLOCK, 5)).tolist()
            self._noise_i = 0
        n = self._noise[self._noise_i]
        self._noise_i += 1
        ad, g = self._ad, self._g
        x0 = ad[0][0] * x[0] + g[0][0] * n[0]
        x1 = ad[1][1] * x[1] + ad[1][2] * x[2] + g[1][1] * n[1] + g[1][2] * n[2]
        x2 = ad[2][1] * x[1] + ad[2][2] * x[2] + g[2][1] * n[1] + g[2][2] * n[2]
        x3 = ad[3][3] * x[3] + ad[3][4] * x[4] + g[3][3] * n[3] + g[3][4] * n[4]
        x4 = ad[4][3] * x[3] + ad[4][4] * x[4] + g[4][3] * n[3] + g[4][4] * n[4]
        return [x0, x1, x2, x3, x4]

    def _advance_to(self, t: float) -> float:
        """Advance so that step k <= t/dt < k+1; return the fraction t/dt - k."""
        s = t / self.dt
        k = math.floor(s + 1e-9)
        if k < self._k:
            raise ValueError(
                f"t = {t} s is earlier than the turbulence state ({self._k * self.dt} s): "
                "DrydenWind must be queried at non-decreasing t (or reset)"
            )
        while self._k < k:
            self._x = self._x1
            self._y0 = self._y1
            self._x1 = self._step(self._x)
            self._y1 = self._output(self._x1)
            self._k += 1
        return min(max(s - k, 0.0), 1.0)

    def velocity_tuple(self, t: float) -> tuple[float, float, float]:
        """Turbulent air velocity NED (m/s) at time `t` (s) as three floats.

        Raises
        ------
        ValueError
            If `t` is not finite, negative, or earlier than the previous query.
        """
        if not 0.0 <= t < math.inf:
            t = _check_t(t)
            raise ValueError(f"t must be non-negative, got {t}")
        f = self._advance_to(t)
        (a0, a1, a2), (b0, b1, b2) = self._y0, self._y1
        return a0 + f * (b0 - a0), a1 + f * (b1 - a1), a2 + f * (b2 - a2)

    def velocity(self, t: float, pos_ned: np.ndarray | None = None) -> np.ndarray:
        """Turbulent air velocity NED (m/s) at time `t` (s), non-decreasing between calls."""
        return np.array(self.velocity_tuple(_check_t(t)))

    def velocity_batch(self, t: float, pos_ned: np.ndarray) -> np.ndarray:
        """Turbulent air velocity NED (m/s), (N, 3), at time `t` (s); uniform over (N, 3) (m)."""
        return np.tile(self.velocity(t), (_n_points(pos_ned), 1))

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Velocities NED (m/s), shape (M, 3), at the non-decreasing times `t` (s), shape (M,)."""
        return np.array([self.velocity(ti) for ti in np.asarray(t, dtype=np.float64).ravel()])

    def __repr__(self) -> str:
        return (
            f"DrydenWind(seed={self.seed}, sigma={self.sigma.tolist()}, "
            f"length={self.length.tolist()}, airspeed={self.airspeed}, "
            f"heading_deg={self.heading_deg}, dt={self.dt})"
        )


_KEYS: dict[str, set[str]] = {
    "none": set(),
    "steady": {"north", "east", "down"},
    "step": {"t", "north", "east", "down", "duration", "base"},
    "dryden": {"seed", "w20", "altitude_m", "sigma", "length", "airspeed", "heading_deg", "dt"},
    "composite": {"winds"},
}


def wind_from_config(config: Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> Wind:
    """Build a wind from a scenario-file table.

    Tables (TOML inline tables shown; SI units, time in s, velocities in m/s NED)::

        {type = "none"}
        {type = "steady", north = 2.0, east = 0.0, down = 0.0}
        {type = "step", t = 20.0, north = 3.0, east = 0.0, down = 0.0,
         duration = 5.0, base = [0.0, 0.0, 0.0]}            # duration and base optional
        {type = "dryden", seed = 1, w20 = 5.0, altitude_m = 10.0, heading_deg = 0.0, dt = 0.001}
        {type = "dryden", seed = 1, sigma = [1, 1, 0.5], length = [60, 60, 10], airspeed = 5}
        {type = "composite", winds = [ {...}, {...} ]}

    A list of tables is a composite too. Missing velocity components are zero.

    Parameters
    ----------
    config : mapping or sequence of mappings
        The table(s).

    Returns
    -------
    Wind
        The wind model.

    Raises
    ------
    ValueError
        On an unknown type, an unknown key or a bad value; the message names the key.
    """
    if isinstance(config, Sequence) and not isinstance(config, (str, bytes)):
        return Composite(*(wind_from_config(c) for c in config))
    if not isinstance(config, Mapping):
        raise ValueError(f"wind config must be a table, got {config!r}")
    if "type" not in config:
        raise ValueError("wind config needs the key 'type'")
    kind = config["type"]
    if kind not in _KEYS:
        raise ValueError(f"wind key 'type' has unknown value {kind!r}; known: {sorted(_KEYS)}")
    params = {k: v for k, v in config.items() if k != "type"}
    for key in params:
        if key not in _KEYS[kind]:
            raise ValueError(
                f"unknown key {key!r} for wind type {kind!r}; allowed: {sorted(_KEYS[kind])}"
            )

    def vel() -> list[float]:
        return [_real(k, params.get(k, 0.0)) for k in ("north", "east", "down")]

    try:
        if kind == "none":
            return NoWind()
        if kind == "steady":
            return SteadyWind(vel())
        if kind == "step":
            if "t" not in params:
                raise ValueError("wind key 't' (gust onset, s) is required for type 'step'")
            return StepGust(
                _real("t", params["t"]),
                vel(),
                duration=params.get("duration"),
                base=params.get("base"),
            )
        if kind == "dryden":
            if "seed" not in params:
                raise ValueError("wind key 'seed' is required for type 'dryden'")
            return DrydenWind(
                seed=params["seed"],
                w20=params.get("w20"),
                altitude_m=params.get("altitude_m", 10.0),
                sigma=params.get("sigma"),
                length=params.get("length"),
                airspeed=params.get("airspeed"),
                heading_deg=params.get("heading_deg", 0.0),
                dt=params.get("dt", 0.001),
            )
        winds = params.get("winds", [])
        if isinstance(winds, (str, bytes, Mapping)) or not isinstance(winds, Sequence):
            raise ValueError(f"wind key 'winds' must be a list of tables, got {winds!r}")
        return Composite(*(wind_from_config(c) for c in winds))
    except ValueError as exc:
        raise ValueError(f"wind type {kind!r}: {exc}") from exc
