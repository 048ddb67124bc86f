"""Gyroscopic moments of the spinning rotor (eq. 23-25).

The rotor's angular momentum relative to the body is h = J_r omega_r s with the spin axis
s = (0, 0, -1) in FRD. In the body's moment balance (the vehicle inertia includes the rotor):

    I dOmega/dt + Omega x (I Omega) = M_ext - Omega x h - J_r (d omega_r/dt) s

so the gyroscopic moment is -Omega x h - J_r domega_r s = (J_r w_r q, -J_r w_r p, J_r dw_r):
the paper's eq. 25 with the signs of a rotor spinning about -z.
"""

from numba import njit

from plant.params import P_JR


@njit(cache=True, error_model="numpy", inline="always")
def gyroscopic_moment(pr, qr, omega_r, omega_r_dot, p):
    """Gyroscopic and spin-up reaction moments (N m) for body rates p, q (rad/s)."""
    jr = p[P_JR]
    return jr * omega_r * qr, -jr * omega_r * pr, jr * omega_r_dot
