"""Small numerical helpers shared by the components."""

import math

from numba import njit

# Velocity scale (m/s) below which |v| is rounded off in quadratic-drag terms v|v|: keeps the
# model infinitely differentiable (exact linearization at hover) and changes forces only at
# airspeeds below about 1 cm/s.
V_ROUND = 0.01


@njit(cache=True, error_model="numpy", inline="always")
def smooth_abs(v):
    """|v| rounded off below V_ROUND (m/s): sqrt(v^2 + V_ROUND^2)."""
    return math.sqrt(v * v + V_ROUND * V_ROUND)
