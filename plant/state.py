"""Layout of the plant state and input vectors.

State x (length 17, SI units):
  0:3   position NED about home (m)
  3:6   velocity in body FRD axes u, v, w (m/s)
  6:10  attitude quaternion (w, x, y, z), body to NED
  10:13 body rates p, q, r (rad/s)
  13    rotor speed (rad/s)
  14:17 vane positions roll, pitch, yaw (rad)
Input u (length 4), the MAVLink HIL_ACTUATOR_CONTROLS channel map:
  0 throttle 0..1; 1 roll vanes, 2 pitch vanes, 3 yaw vanes, each -1..1 of full deflection.
"""

from __future__ import annotations

import numpy as np

PN, PE, PD = 0, 1, 2
U, V, W = 3, 4, 5
QW, QX, QY, QZ = 6, 7, 8, 9
P, Q, R = 10, 11, 12
OMEGA = 13
D_ROLL, D_PITCH, D_YAW = 14, 15, 16
N_STATE = 17
N_INPUT = 4
N_WIND = 3

STATE_NAMES = ("pn", "pe", "pd", "u", "v", "w", "qw", "qx", "qy", "qz", "p", "q", "r",
               "omega_rotor", "delta_roll", "delta_pitch", "delta_yaw")
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "1", "1", "1", "1", "rad/s", "rad/s",
               "rad/s", "rad/s", "rad", "rad", "rad")
INPUT_NAMES = ("throttle", "roll_vane", "pitch_vane", "yaw_vane")
WIND_NAMES = ("wind_n", "wind_e", "wind_d")


def make_state(pos_ned=(0.0, 0.0, 0.0), vel_body=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
               rates=(0.0, 0.0, 0.0), omega_rotor: float = 0.0,
               vanes=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Build a state vector from its parts (the quaternion is normalised)."""
    x = np.zeros(N_STATE)
    x[0:3] = pos_ned
    x[3:6] = vel_body
    q = np.asarray(quat, dtype=float)
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = rates
    x[13] = omega_rotor
    x[14:17] = vanes
    return x
