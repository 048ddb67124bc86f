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
Only elementwise IEEE arithmetic (+, -, *, /, sqrt) is used, so the batch size cannot change
the rounding.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

NOISE_BLOCK = 1024  # rows of 12 normals drawn per refill (fixed: keeps draws call-invariant)
N_COLS = 12  # position 3, velocity 3, attitude 3, rates 3

__all__ = ["NOISE_BLOCK", "TruthNoise"]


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

    def apply(self, pos: np.ndarray, vel: np.ndarray, quat: np.ndarray,
              rates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The next sample: noisy copies of ``pos`` (N, 3) m, ``vel`` (N, 3) m/s NED,
        ``quat`` (N, 4) body to NED (w first) and ``rates`` (N, 3) rad/s."""
        nz = self._next()
        p = pos + self.pos_m * nz[:, 0:3]
        v = vel + self.vel_mps * nz[:, 3:6]
        w = rates + self.rate_rad * nz[:, 9:12]
        hx = self.half_att_rad * nz[:, 6]
        hy = self.half_att_rad * nz[:, 7]
        hz = self.half_att_rad * nz[:, 8]
        qw, qx, qy, qz = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
        # q * (1, h): a small rotation in body axes, then renormalised
        a = qw - qx * hx - qy * hy - qz * hz
        b = qw * hx + qx + qy * hz - qz * hy
        c = qw * hy - qx * hz + qy + qz * hx
        d = qw * hz + qx * hy - qy * hx + qz
        norm = np.sqrt(a * a + b * b + c * c + d * d)
        q = np.stack([a / norm, b / norm, c / norm, d / norm], axis=1)
        return p, v, q, w
