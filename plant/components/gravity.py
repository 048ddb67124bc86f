"""Gravity in body axes (NED form of the paper's eq. 10-11)."""

from numba import njit

from plant.params import P_G, P_MASS


@njit(cache=True, error_model="numpy", inline="always")
def gravity_force(r20, r21, r22, p):
    """Weight in body FRD axes (N): m g times the third row of R (body->NED).

    Equal to m g (-sin theta, sin phi cos theta, cos phi cos theta); no moment about the c.g.
    """
    mg = p[P_MASS] * p[P_G]
    return mg * r20, mg * r21, mg * r22
