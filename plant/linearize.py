"""Linearization about a trim: A, B and the wind-input matrix E.

The model is smooth (plant/numerics.py), so the Jacobians are computed by central differences
with one Richardson extrapolation (error O(h^4)), per column with a step scaled to the variable.
Two coordinate choices:

* ``linearize(...)``: the plant's own 17 states (quaternion attitude);
* ``linearize_euler(...)``: 16 states with roll, pitch, yaw (eq. 8) instead of the quaternion,
  the coordinates the controller is designed in. State order: pn pe pd u v w phi theta psi p q r
  omega delta_roll delta_pitch delta_yaw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant.frames import euler_rates, euler_to_quat, quat_to_euler
from plant.params import SaucerParams
from plant.state import INPUT_NAMES, N_INPUT, N_STATE, STATE_NAMES, WIND_NAMES
from plant.trim import Trim
from plant.vehicle import derivative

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


def linearize(params: SaucerParams, x0, u0, wind0=(0.0, 0.0, 0.0),
              rel_step: float = 1e-3) -> LinearModel:
    """Jacobians of the full 17-state model (quaternion coordinates)."""
    x0 = np.asarray(x0, float)
    u0 = np.asarray(u0, float)
    w0 = np.asarray(wind0, float)
    pv = params.vector
    a = jacobian(lambda x: derivative(x, u0, w0, pv), x0, rel_step)
    b = jacobian(lambda u: derivative(x0, u, w0, pv), u0, rel_step)
    e = jacobian(lambda w: derivative(x0, u0, w, pv), w0, rel_step)
    return LinearModel(a, b, e, x0, u0, w0, STATE_NAMES)


def to_euler_state(x: np.ndarray) -> np.ndarray:
    """17-state (quaternion) to 16-state (Euler) coordinates."""
    return np.concatenate([x[0:6], quat_to_euler(x[6:10]), x[10:N_STATE]])


def from_euler_state(xe: np.ndarray) -> np.ndarray:
    """16-state (Euler) to 17-state (quaternion) coordinates."""
    return np.concatenate([xe[0:6], euler_to_quat(*xe[6:9]), xe[9:]])


def euler_derivative(xe, u, wind, pv) -> np.ndarray:
    """Derivative of the 16 Euler-coordinate states: the plant's derivative with eq. 8."""
    xd = derivative(from_euler_state(xe), u, wind, pv)
    return np.concatenate([xd[0:6], euler_rates(xe[6:9], xe[9:12]), xd[10:N_STATE]])


def linearize_euler(params: SaucerParams, x0, u0, wind0=(0.0, 0.0, 0.0),
                    rel_step: float = 1e-3) -> LinearModel:
    """Jacobians in Euler coordinates (16 states); ``x0`` is a 17-state vector."""
    xe0 = to_euler_state(np.asarray(x0, float))
    u0 = np.asarray(u0, float)
    w0 = np.asarray(wind0, float)
    pv = params.vector
    a = jacobian(lambda z: euler_derivative(z, u0, w0, pv), xe0, rel_step)
    b = jacobian(lambda u: euler_derivative(xe0, u, w0, pv), u0, rel_step)
    e = jacobian(lambda w: euler_derivative(xe0, u0, w, pv), w0, rel_step)
    return LinearModel(a, b, e, np.asarray(x0, float), u0, w0, EULER_STATE_NAMES)


def linearize_trim(params: SaucerParams, tr: Trim, euler: bool = True) -> LinearModel:
    """Linear model about a :class:`Trim` (Euler coordinates by default)."""
    fn = linearize_euler if euler else linearize
    return fn(params, tr.x, tr.u, tr.wind_ned)


__all__ = ["LinearModel", "jacobian", "linearize", "linearize_euler", "linearize_trim",
           "to_euler_state", "from_euler_state", "euler_derivative", "EULER_STATE_NAMES",
           "N_INPUT"]
