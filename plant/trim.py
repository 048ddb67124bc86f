"""Trim: the inputs and attitude at which all accelerations vanish.

Hover and steady level flight (forward speed in the helicopter mode of the paper, up to 40 km/h at
a tilt of at most 30 deg). Unknowns: throttle, the three vane commands, roll and pitch; the
heading, the ground velocity and the wind are given. The residual is the full state derivative
except the position rates, and a trim is accepted only below ``tol`` (default 1e-9).

The six residuals (the body accelerations u', v', w', p', q', r' of plant.vehicle's compiled
`evaluate`) are one compiled call (`_residual`), equal bit for bit to the same residual formed
in Python; scipy's hybrid Powell method solves them from level attitude and then two nose-down
pitch guesses, and Newton steps on a central-difference Jacobian polish the root.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import root

from plant.frames import euler_to_quat, quat_to_dcm
from plant.params import P_DMAX, P_WMAX, SaucerParams
from plant.state import N_STATE, make_state
from plant.vehicle import N_DIAG, evaluate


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


_RESIDUAL_ROWS = (3, 4, 5, 10, 11, 12)
#: Pitch guesses (rad) of the solve, in order: level, then nose down (forward flight).
_PITCH_GUESSES = (0.0, -0.2, -0.4)
_JAC_STEP = 1e-7  # polishing Newton steps: central-difference step of the unknowns


@njit(cache=True, error_model="numpy", inline="always")
def euler_quat(roll, pitch, yaw):
    """Quaternion (w, x, y, z) of ZYX Euler angles (rad), compiled: plant.frames.euler_to_quat
    term for term (the same rounding), for the compiled trim and linearization."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@njit(cache=True, error_model="numpy")
def _state_into(z, yaw, vel_ned, pos_ned, p, x):
    """``x`` (17,) = the state of the unknowns ``z`` = (throttle, roll, pitch and yaw vane
    commands, roll, pitch): the attitude (roll, pitch, yaw), the body velocity of the ground
    velocity ``vel_ned``, the rotor at throttle x omega_max, the vanes at their commands."""
    qw, qx, qy, qz = euler_quat(z[4], z[5], yaw)
    nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    r = quat_to_dcm(qw, qx, qy, qz)
    for i in range(3):
        x[i] = pos_ned[i]
        # body velocity: R^T vel_ned
        x[3 + i] = r[i] * vel_ned[0] + r[3 + i] * vel_ned[1] + r[6 + i] * vel_ned[2]
    x[6], x[7], x[8], x[9] = qw / nq, qx / nq, qy / nq, qz / nq
    x[10], x[11], x[12] = 0.0, 0.0, 0.0
    x[13] = z[0] * p[P_WMAX]
    for i in range(3):
        x[14 + i] = z[1 + i] * p[P_DMAX]


@njit(cache=True, error_model="numpy")
def _residual(z, yaw, vel_ned, wind, pos_ned, p, x, u, xdot, diag, f):
    """``f`` (6,) = the body accelerations (`_RESIDUAL_ROWS`) at the unknowns ``z``; the
    others are scratch. Returns max |f|."""
    _state_into(z, yaw, vel_ned, pos_ned, p, x)
    for i in range(4):
        u[i] = z[i]
    evaluate(x, u, wind, p, xdot, diag)
    worst = 0.0
    for i in range(6):
        f[i] = xdot[_RESIDUAL_ROWS[i]]
        worst = max(worst, abs(f[i]))
    return worst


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
    wind = np.asarray(wind_ned, dtype=float).copy()
    vel = np.asarray(vel_ned, dtype=float).copy()
    pos = np.array([0.0, 0.0, -abs(altitude)])
    pv = params.vector
    yaw_f = float(yaw)
    x, u, xdot, diag, f = (np.empty(N_STATE), np.empty(4), np.empty(N_STATE),
                           np.empty(N_DIAG), np.empty(6))

    def resid(z):
        _residual(np.asarray(z, dtype=float), yaw_f, vel, wind, pos, pv, x, u, xdot, diag, f)
        return f.copy()

    z0 = np.array([0.55, 0.0, 0.0, 0.0, 0.0, 0.0])
    best = None
    for guess_pitch in _PITCH_GUESSES:
        z0[5] = guess_pitch
        sol = root(resid, z0, method="hybr", options={"xtol": 1e-15, "maxfev": 4000})
        # polish with Newton steps on a central-difference Jacobian
        z = sol.x.copy()
        for _ in range(8):
            fz = resid(z)
            if np.max(np.abs(fz)) < tol * 1e-3:
                break
            jac = np.empty((6, 6))
            for j in range(6):
                dz = np.zeros(6)
                dz[j] = _JAC_STEP
                jac[:, j] = (resid(z + dz) - resid(z - dz)) / (2 * _JAC_STEP)
            z = z - np.linalg.solve(jac, fz)
        res = float(np.max(np.abs(resid(z))))
        if best is None or res < best[1]:
            best = (z, res)
        if res < tol:
            break
    z = best[0]
    x = np.empty(N_STATE)
    _state_into(z, float(yaw), vel, pos, pv, x)
    u = z[:4].copy()
    xdot = np.empty(N_STATE)
    evaluate(x, u, wind, pv, xdot, np.empty(N_DIAG))
    full = float(np.max(np.abs(xdot[3:N_STATE])))
    if not full < tol:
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
