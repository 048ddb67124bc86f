"""Seeded noise on the ground truth fed to the control law: the campaign's stand-in for the
sensors and the estimator.

A Monte Carlo campaign flies hundreds of vehicles at once; running the full sensor suite and
estimator (plant/sensors.py, controller/estimator.py) per vehicle would cost more than the
physics. Instead each flight's law sees the truth plus white Gaussian errors per control step:

- position NED + ``pos_m`` * n (m), velocity NED + ``vel_mps`` * n (m/s),
- attitude rotated in body axes by a small angle ``att_deg`` * n (deg, about each axis),
- body rates + ``rate_dps`` * n (deg/s),

with n ~ N(0, 1) independent per component and sample. Each flight draws from its own numpy
Generator seeded by its seed, in fixed blocks of :data:`NOISE_BLOCK` rows of 12, so the values
depend only on the seed and the sample index: one vehicle alone (``hil-sim`` with
``estimator = "truth_noise"``) and the same vehicle in a batch of N get bit-identical errors.
One compiled loop applies them per vehicle with IEEE arithmetic only (+, -, *, /, sqrt), so
the batch size cannot change the rounding.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

NOISE_BLOCK = 1024  # rows of 12 normals drawn per refill (fixed: keeps draws call-invariant)
N_COLS = 12  # position 3, velocity 3, attitude 3, rates 3

__all__ = ["NOISE_BLOCK", "TruthNoise", "apply_vehicle"]


@njit(cache=True, error_model="numpy")
def apply_vehicle(pos, vel, quat, rates, nz, s_pos, s_vel, h_att, s_rate, p, v, q, w):
    """One vehicle's noisy truth: ``pos``, ``vel``, ``rates`` (3,), ``quat`` (4,) plus the
    errors of the normals ``nz`` (12,) at the levels ``s_pos`` (m), ``s_vel`` (m/s), ``h_att``
    (half the attitude error, rad) and ``s_rate`` (rad/s), into ``p``, ``v``, ``q``, ``w``.
    The one implementation behind :meth:`TruthNoise.apply` and the closed loop (sim/loop.py).
    """
    for a in range(3):
        p[a] = pos[a] + s_pos * nz[a]
        v[a] = vel[a] + s_vel * nz[3 + a]
        w[a] = rates[a] + s_rate * nz[9 + a]
    hx = h_att * nz[6]
    hy = h_att * nz[7]
    hz = h_att * nz[8]
    qw, qx, qy, qz = quat[0], quat[1], quat[2], quat[3]
    # q * (1, h): a small rotation in body axes, then renormalised
    a_ = qw - qx * hx - qy * hy - qz * hz
    b_ = qw * hx + qx + qy * hz - qz * hy
    c_ = qw * hy - qx * hz + qy + qz * hx
    d_ = qw * hz + qx * hy - qy * hx + qz
    norm = np.sqrt(a_ * a_ + b_ * b_ + c_ * c_ + d_ * d_)
    q[0] = a_ / norm
    q[1] = b_ / norm
    q[2] = c_ / norm
    q[3] = d_ / norm


@njit(cache=True, error_model="numpy")
def _apply(pos, vel, quat, rates, nz, s_pos, s_vel, h_att, s_rate, p, v, q, w):
    for i in range(pos.shape[0]):
        apply_vehicle(pos[i], vel[i], quat[i], rates[i], nz[i], s_pos, s_vel, h_att, s_rate,
                      p[i], v[i], q[i], w[i])


class TruthNoise:
    """Seeded white errors on (position, velocity, attitude, rates) of N vehicles.

    Parameters
    ----------
    seeds : one non-negative integer seed per vehicle
    pos_m : position error standard deviation (m)
    vel_mps : velocity error standard deviation (m/s)
    att_deg : attitude error standard deviation about each body axis (deg)
    rate_dps : body-rate error standard deviation (deg/s)

    Raises
    ------
    ValueError
        On a negative or non-finite level or a bad seed.
    """

    def __init__(self, seeds: Sequence[int], pos_m: float = 0.0, vel_mps: float = 0.0,
                 att_deg: float = 0.0, rate_dps: float = 0.0) -> None:
        levels = {"pos_m": pos_m, "vel_mps": vel_mps, "att_deg": att_deg, "rate_dps": rate_dps}
        for name, v in levels.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v < 0:
                raise ValueError(f"truth noise level '{name}' must be finite and >= 0, got {v!r}")
        seeds = [int(s) for s in seeds]
        if not seeds or any(s < 0 for s in seeds):
            raise ValueError(f"truth noise needs non-negative seeds, got {seeds!r}")
        self.pos_m = float(pos_m)
        self.vel_mps = float(vel_mps)
        self.half_att_rad = 0.5 * math.radians(float(att_deg))
        self.rate_rad = math.radians(float(rate_dps))
        self._rngs = [np.random.default_rng(s) for s in seeds]
        self._block = np.empty((len(seeds), 0, N_COLS))
        self._i = 0

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return len(self._rngs)

    def _next(self) -> np.ndarray:
        if self._i >= self._block.shape[1]:
            self._block = np.stack([r.standard_normal((NOISE_BLOCK, N_COLS))
                                    for r in self._rngs])
            self._i = 0
        row = self._block[:, self._i, :]
        self._i += 1
        return row

    @property
    def levels(self) -> np.ndarray:
        """(pos m, vel m/s, half attitude rad, rate rad/s): the arguments of
        :func:`apply_vehicle`."""
        return np.array([self.pos_m, self.vel_mps, self.half_att_rad, self.rate_rad])

    def rows(self, m: int) -> np.ndarray:
        """The normals of the next ``m`` samples, (N, m, 12): what ``m`` calls of
        :meth:`apply` would use."""
        out = np.empty((self.n, m, N_COLS))
        for j in range(m):
            out[:, j] = self._next()
        return out

    def apply(self, pos: np.ndarray, vel: np.ndarray, quat: np.ndarray, rates: np.ndarray,
              repeat: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The next sample: noisy copies of ``pos`` (M, 3) m, ``vel`` (M, 3) m/s NED,
        ``quat`` (M, 4) body to NED (w first) and ``rates`` (M, 3) rad/s, with M = ``repeat``
        x N: the N vehicles' errors repeated (the same flights flown by several controllers
        see the same errors)."""
        nz = self._next()
        if repeat != 1:
            nz = np.tile(nz, (repeat, 1))
        n = pos.shape[0]
        if nz.shape[0] != n:
            raise ValueError(f"{n} vehicles given, the noise has {nz.shape[0]}")
        p, v, w, q = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
        _apply(pos, vel, quat, rates, nz, self.pos_m, self.vel_mps, self.half_att_rad,
               self.rate_rad, p, v, q, w)
        return p, v, q, w
