"""Duct and fuselage aerodynamic drag (eq. 20-21) and the duct's momentum drag (eq. 22).

Both take the vehicle's velocity through the air in body axes (m/s). Drag acts at a centre of
pressure on the body axis, ``drag_center_z`` from the c.g. (negative: above), so it makes the
moments of eq. 21 as r x F. The momentum drag turns the crossflow entering the duct along the
axis: D = -k_md * rho A v_i * v_air_horizontal (eq. 22 with the induced velocity v_i = s - V_c, as
in the paper), applied at the duct lip ``momentum_drag_center_z``.
"""

from numba import njit

from plant.numerics import smooth_abs
from plant.params import (
    P_AREA,
    P_CDX,
    P_CDY,
    P_CDZ,
    P_KMD,
    P_RHO,
    P_SX,
    P_SY,
    P_SZ,
    P_ZCP,
    P_ZMD,
)


@njit(cache=True, error_model="numpy", inline="always")
def duct_drag(vx, vy, vz, p):
    """Quadratic drag of the duct body (N, N m) for air-relative velocity (vx, vy, vz)."""
    h = -0.5 * p[P_RHO]
    fx = h * p[P_CDX] * p[P_SX] * vx * smooth_abs(vx)
    fy = h * p[P_CDY] * p[P_SY] * vy * smooth_abs(vy)
    fz = h * p[P_CDZ] * p[P_SZ] * vz * smooth_abs(vz)
    z = p[P_ZCP]
    return fx, fy, fz, -z * fy, z * fx, 0.0


@njit(cache=True, error_model="numpy", inline="always")
def momentum_drag(vx, vy, v_induced, p):
    """Momentum (ram) drag of the induced flow rho A v_i turning the crossflow (N, N m)."""
    flow = p[P_RHO] * p[P_AREA] * max(v_induced, 0.0)
    k = -p[P_KMD] * flow
    fx = k * vx
    fy = k * vy
    z = p[P_ZMD]
    return fx, fy, 0.0, -z * fy, z * fx, 0.0
