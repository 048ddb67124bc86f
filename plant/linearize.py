"""Linearization about a trim: A, B and the wind-input matrix E.

The model is smooth (plant/numerics.py), so the Jacobians are computed by central differences
with one Richardson extrapolation (error O(h^4)), per column with a step scaled to the variable.
All the columns of A, B and E are formed in one compiled call (`_jacobian_kernel`, on
plant.vehicle's compiled `evaluate`): the same steps and arithmetic as :func:`jacobian` applied
to :func:`euler_derivative`, without a Python call per evaluation. Two coordinate choices:

* ``linearize(...)``: the plant's own 17 states (quaternion attitude);
* ``linearize_euler(...)``: 16 states with roll, pitch, yaw (eq. 8) instead of the quaternion,
  the coordinates the controller is designed in. State order: pn pe pd u v w phi theta psi p q r
  omega delta_roll delta_pitch delta_yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from plant.frames import euler_to_quat, quat_to_euler
from plant.params import SaucerParams
from plant.state import INPUT_NAMES, N_INPUT, N_STATE, N_WIND, STATE_NAMES, WIND_NAMES
from plant.trim import Trim, euler_quat
from plant.vehicle import N_DIAG, evaluate

EULER_STATE_NAMES = ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r",
                     "omega_rotor", "delta_roll", "delta_pitch", "delta_yaw")


@dataclass(frozen=True)
class LinearModel:
    """xdot = A dx + B du + E dwind about ``x0, u0, wind0``."""

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    wind0: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...] = INPUT_NAMES
    wind_names: tuple[str, ...] = WIND_NAMES


def jacobian(f, z0: np.ndarray, rel_step: float = 1e-3, richardson: bool = True) -> np.ndarray:
    """Jacobian of ``f`` at ``z0`` by central differences (with one Richardson step)."""
    z0 = np.asarray(z0, dtype=float)
    f0 = np.asarray(f(z0))
    jac = np.empty((f0.size, z0.size))
    for j in range(z0.size):
        h = rel_step * max(1.0, abs(z0[j]))

        def d(hh, j=j):
            e = np.zeros_like(z0)
            e[j] = hh
            return (np.asarray(f(z0 + e)) - np.asarray(f(z0 - e))) / (2.0 * hh)

        jac[:, j] = (4.0 * d(h / 2) - d(h)) / 3.0 if richardson else d(h)
    return jac


N_EULER = N_STATE - 1


@njit(cache=True, error_model="numpy")
def _rhs(z, n, p, x, xdot, diag, out):
    """``out`` = the state derivative at ``z`` = (state, u (4), wind (3)): the plant's 17
    quaternion states (``n`` = 17) or the 16 Euler-coordinate states (``n`` = 16, eq. 8 for the
    attitude); ``x``, ``xdot``, ``diag`` are scratch."""
    if n == N_STATE:
        for i in range(N_STATE):
            x[i] = z[i]
    else:
        for i in range(6):
            x[i] = z[i]
        x[6], x[7], x[8], x[9] = euler_quat(z[6], z[7], z[8])
        for i in range(10, N_STATE):
            x[i] = z[i - 1]
    evaluate(x, z[n:n + 4], z[n + 4:n + 7], p, xdot, diag)
    if n == N_STATE:
        for i in range(N_STATE):
            out[i] = xdot[i]
        return
    for i in range(6):
        out[i] = xdot[i]
    # plant.frames.euler_rates (eq. 8), term for term
    phi, theta = z[6], z[7]
    pr, qr, rr = z[9], z[10], z[11]
    out[6] = (pr + qr * math.sin(phi) * math.tan(theta)
              + rr * math.cos(phi) * math.tan(theta))
    out[7] = qr * math.cos(phi) - rr * math.sin(phi)
    out[8] = (qr * math.sin(phi) + rr * math.cos(phi)) / math.cos(theta)
    for i in range(10, N_STATE):
        out[i - 1] = xdot[i]


@njit(cache=True, error_model="numpy")
def _jacobian_kernel(z0, n, p, rel_step, richardson, jac):
    """``jac`` (n, n + 7) = d(state derivative)/d(state, u, wind) at ``z0`` (see `_rhs`), column
    by column as :func:`jacobian` forms it: central differences with the step
    ``rel_step * max(1, |z0_j|)``, and with ``richardson`` one Richardson extrapolation."""
    m = z0.size
    z = z0.copy()
    x = np.empty(N_STATE)
    xdot = np.empty(N_STATE)
    diag = np.empty(N_DIAG)
    fp = np.empty(n)
    fm = np.empty(n)
    d_full = np.empty(n)
    for j in range(m):
        h = rel_step * max(1.0, abs(z0[j]))
        for k in range(2 if richardson else 1):
            hh = h if k == 0 else h / 2
            z[j] = z0[j] + hh
            _rhs(z, n, p, x, xdot, diag, fp)
            z[j] = z0[j] - hh
            _rhs(z, n, p, x, xdot, diag, fm)
            z[j] = z0[j]
            for i in range(n):
                d = (fp[i] - fm[i]) / (2.0 * hh)
                if k == 0:
                    d_full[i] = d
                else:
                    jac[i, j] = (4.0 * d - d_full[i]) / 3.0
        if not richardson:
            for i in range(n):
                jac[i, j] = d_full[i]


def _jacobians(n: int, z_state, u0, w0, pv, rel_step: float, richardson: bool = True
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E) of the ``n``-state model at (z_state, u0, w0), one compiled call."""
    z0 = np.concatenate([np.asarray(z_state, float), np.asarray(u0, float),
                         np.asarray(w0, float)])
    jac = np.empty((n, n + N_INPUT + N_WIND))
    _jacobian_kernel(z0, n, pv, float(rel_step), bool(richardson), jac)
    return (jac[:, :n].copy(), jac[:, n:n + N_INPUT].copy(), jac[:, n + N_INPUT:].copy())


def linearize(params: SaucerParams, x0, u0, wind0=(0.0, 0.0, 0.0),
              rel_step: float = 1e-3) -> LinearModel:
    """Jacobians of the full 17-state model (quaternion coordinates).

    Parameters
    ----------
    params : vehicle parameters
    x0 : (17,) state; u0 : (4,) inputs; wind0 : (3,) wind (m/s NED)
    rel_step : central-difference step relative to max(1, |variable|)

    Returns
    -------
    LinearModel
        A (17, 17) in 1/s and the state's units, B (17, 4) per input unit, E (17, 3) per m/s.
    """
    x0 = np.asarray(x0, float)
    u0 = np.asarray(u0, float)
    w0 = np.asarray(wind0, float)
    a, b, e = _jacobians(N_STATE, x0, u0, w0, params.vector, rel_step)
    return LinearModel(a, b, e, x0, u0, w0, STATE_NAMES)


def to_euler_state(x: np.ndarray) -> np.ndarray:
    """17-state (quaternion) to 16-state (Euler) coordinates."""
    return np.concatenate([x[0:6], quat_to_euler(x[6:10]), x[10:N_STATE]])


def from_euler_state(xe: np.ndarray) -> np.ndarray:
    """16-state (Euler) to 17-state (quaternion) coordinates."""
    return np.concatenate([xe[0:6], euler_to_quat(*xe[6:9]), xe[9:]])


def euler_derivative(xe, u, wind, pv) -> np.ndarray:
    """Derivative of the 16 Euler-coordinate states: the plant's derivative with eq. 8."""
    z = np.concatenate([np.asarray(xe, float), np.asarray(u, float), np.asarray(wind, float)])
    out = np.empty(N_EULER)
    _rhs(z, N_EULER, pv, np.empty(N_STATE), np.empty(N_STATE), np.empty(N_DIAG), out)
    return out


def linearize_euler(params: SaucerParams, x0, u0, wind0=(0.0, 0.0, 0.0),
                    rel_step: float = 1e-3) -> LinearModel:
    """Jacobians in Euler coordinates (16 states); ``x0`` is a 17-state vector.

    Parameters
    ----------
    params : vehicle parameters
    x0 : (17,) state (quaternion attitude, converted); u0 : (4,) inputs; wind0 : (3,) m/s NED
    rel_step : central-difference step relative to max(1, |variable|)

    Returns
    -------
    LinearModel
        A (16, 16), B (16, 4), E (16, 3) in the order of `EULER_STATE_NAMES`.
    """
    xe0 = to_euler_state(np.asarray(x0, float))
    u0 = np.asarray(u0, float)
    w0 = np.asarray(wind0, float)
    a, b, e = _jacobians(N_EULER, xe0, u0, w0, params.vector, rel_step)
    return LinearModel(a, b, e, np.asarray(x0, float), u0, w0, EULER_STATE_NAMES)


def linearize_trim(params: SaucerParams, tr: Trim, euler: bool = True) -> LinearModel:
    """Linear model about a :class:`Trim` (Euler coordinates by default)."""
    fn = linearize_euler if euler else linearize
    return fn(params, tr.x, tr.u, tr.wind_ned)


__all__ = ["LinearModel", "jacobian", "linearize", "linearize_euler", "linearize_trim",
           "to_euler_state", "from_euler_state", "euler_derivative", "EULER_STATE_NAMES",
           "N_INPUT"]
