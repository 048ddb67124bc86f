"""Trim: the inputs and attitude at which all accelerations vanish.

Hover and steady level flight (forward speed in the helicopter mode of the paper, up to 40 km/h at
a tilt of at most 30 deg). Unknowns: throttle, the three vane commands, roll and pitch; the
heading, the ground velocity and the wind are given. The residual is the full state derivative
except the position rates, and a trim is accepted only below ``tol`` (default 1e-9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from plant.frames import dcm, euler_to_quat
from plant.params import P_DMAX, P_WMAX, SaucerParams
from plant.state import N_STATE, make_state
from plant.vehicle import derivative


class TrimError(RuntimeError):
    """No trim within tolerance, or the trim leaves the actuators' range."""


@dataclass(frozen=True)
class Trim:
    """A trimmed flight condition.

    Attributes
    ----------
    x : (17,) trimmed state; u : (4,) inputs (throttle 0..1, vanes -1..1); wind_ned : (3,) m/s;
    roll, pitch, yaw : attitude (rad); residual : max |xdot| over all but the position rates.
    """

    x: np.ndarray
    u: np.ndarray
    wind_ned: np.ndarray
    roll: float
    pitch: float
    yaw: float
    residual: float

    @property
    def tilt_deg(self) -> float:
        """Angle between the thrust axis and the vertical (deg)."""
        return math.degrees(math.acos(math.cos(self.roll) * math.cos(self.pitch)))


def _state_of(z, yaw, vel_ned, pos_ned, p):
    throttle, cr, cp, cy, roll, pitch = z
    q = euler_to_quat(roll, pitch, yaw)
    r = dcm(q)
    vel_body = r.T @ np.asarray(vel_ned, dtype=float)
    dmax = p.vector[P_DMAX]
    x = make_state(pos_ned=pos_ned, vel_body=vel_body, quat=q,
                   omega_rotor=throttle * p.vector[P_WMAX],
                   vanes=(cr * dmax, cp * dmax, cy * dmax))
    return x, np.array([throttle, cr, cp, cy])


_RESIDUAL_ROWS = np.r_[3:6, 10:13]


def trim(params: SaucerParams, *, vel_ned=(0.0, 0.0, 0.0), yaw: float = 0.0,
         wind_ned=(0.0, 0.0, 0.0), altitude: float = 10.0, tol: float = 1e-9) -> Trim:
    """Trim the vehicle in steady flight at ``vel_ned`` (m/s) and heading ``yaw`` (rad).

    Parameters
    ----------
    params : vehicle parameters
    vel_ned : ground velocity (m/s); (0, 0, 0) is hover
    yaw : heading (rad)
    wind_ned : steady wind (m/s)
    altitude : height above the ground (m), clear of ground contact
    tol : largest accepted |xdot| (SI units) outside the position rates

    Raises
    ------
    TrimError
        If the solver does not reach ``tol`` or the trim needs an input out of its range.
    """
    wind = np.asarray(wind_ned, dtype=float)
    pos = (0.0, 0.0, -abs(altitude))
    pv = params.vector

    def resid(z):
        x, u = _state_of(z, yaw, vel_ned, pos, params)
        return derivative(x, u, wind, pv)[_RESIDUAL_ROWS]

    z0 = np.array([0.55, 0.0, 0.0, 0.0, 0.0, 0.0])
    best = None
    for guess_pitch in (0.0, -0.2, -0.4):
        z0[5] = guess_pitch
        sol = root(resid, z0, method="hybr", options={"xtol": 1e-15, "maxfev": 4000})
        # polish with Newton steps on a central-difference Jacobian
        z = sol.x.copy()
        for _ in range(8):
            f = resid(z)
            if np.max(np.abs(f)) < tol * 1e-3:
                break
            jac = np.empty((6, 6))
            for j in range(6):
                h = 1e-7
                dz = np.zeros(6)
                dz[j] = h
                jac[:, j] = (resid(z + dz) - resid(z - dz)) / (2 * h)
            z = z - np.linalg.solve(jac, f)
        res = float(np.max(np.abs(resid(z))))
        if best is None or res < best[1]:
            best = (z, res)
        if res < tol:
            break
    z, res = best
    x, u = _state_of(z, yaw, vel_ned, pos, params)
    full = float(np.max(np.abs(derivative(x, u, wind, pv)[3:N_STATE])))
    if full >= tol:
        raise TrimError(f"trim residual {full:.3e} above tolerance {tol:.1e} "
                        f"at vel_ned={tuple(vel_ned)}")
    if not 0.0 < u[0] < 1.0 or np.any(np.abs(u[1:]) >= 1.0):
        raise TrimError(f"trim needs inputs out of range: {u}")
    return Trim(x=x, u=u, wind_ned=wind, roll=float(z[4]), pitch=float(z[5]), yaw=yaw,
                residual=full)


def hover_trim(params: SaucerParams, **kw) -> Trim:
    """Hover trim (zero ground velocity); see :func:`trim`."""
    return trim(params, **kw)


def resting_state(params: SaucerParams, yaw: float = 0.0) -> np.ndarray:
    """State of the vehicle sitting level on the ground at home, rotor stopped, in equilibrium
    on its compliant feet."""
    pv = params.vector
    from plant.params import P_FOOT_Z, P_G, P_KG, P_MASS

    sink = pv[P_MASS] * pv[P_G] / (4.0 * pv[P_KG])
    return make_state(pos_ned=(0.0, 0.0, -pv[P_FOOT_Z] + sink),
                      quat=euler_to_quat(0.0, 0.0, yaw))
