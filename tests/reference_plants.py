"""Published plants with known state-feedback optima, for the synthesis tests and benchmark.

* ``sgc97``: the example of Scherer, Gahinet and Chilali, "Multiobjective output-feedback
  control via LMI optimization", IEEE TAC 42(7), 1997 (example 7), used here with state
  feedback: H-infinity channel w -> (x1, u), H2 channel w -> (x2, x3, u).
* ``he1``: COMPleib HE1 (Leibfritz 2004), longitudinal motion of a VTOL helicopter (Singh and
  Coelho 1984), with its B1, C1, D12 as both channels.
"""

from __future__ import annotations

import math

import numpy as np


def sgc97() -> dict[str, np.ndarray]:
    """SGC97 example: A, B2, the H-infinity channel (Bi, Ci, Di) and the H2 one (B2w, C2, D2)."""
    b1 = np.array([[1.0], [0.0], [1.0]])
    return {
        "A": np.array([[0.0, 10.0, 2.0], [-1.0, 1.0, 0.0], [0.0, 2.0, -5.0]]),
        "B2": np.array([[0.0], [1.0], [0.0]]),
        "Bi": b1,
        "Ci": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        "Di": np.array([[0.0], [1.0]]),
        "B2w": b1,
        "C2": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]),
        "D2": np.array([[0.0], [0.0], [1.0]]),
    }


def he1() -> dict[str, np.ndarray]:
    """COMPleib HE1 with z = C1 x + D12 u as the channel of both objectives."""
    r = 1.0 / math.sqrt(2.0)
    b1 = np.array([[4.678e-2, 0.0], [4.572e-2, 9.88e-3], [4.369e-2, 1.11e-3], [-2.179e-2, 0.0]])
    c1 = np.vstack([r * np.array([[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]), np.zeros((2, 4))])
    d12 = np.vstack([np.zeros((2, 2)), r * np.eye(2)])
    return {
        "A": np.array([[-0.0366, 0.0271, 0.0188, -0.4555], [0.0482, -1.01, 0.0024, -4.0208],
                       [0.1002, 0.3681, -0.707, 1.42], [0.0, 0.0, 1.0, 0.0]]),
        "B2": np.array([[0.4422, 0.1761], [3.5446, -7.5922], [-5.52, 4.49], [0.0, 0.0]]),
        "Bi": b1, "Ci": c1, "Di": d12, "B2w": b1, "C2": c1, "D2": d12,
    }


REFERENCE_PLANTS = {"SGC97": sgc97, "HE1": he1}
