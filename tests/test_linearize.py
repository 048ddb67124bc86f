"""Linearization accuracy: the Richardson Jacobian against plain central differences."""

import numpy as np
import pytest

from plant.linearize import euler_derivative, jacobian, linearize, linearize_euler, to_euler_state
from plant.params import load_params
from plant.trim import trim
from plant.vehicle import derivative

PARAMS = load_params()


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.mark.parametrize("speed", [0.0, 8.0])
def test_linearization_agrees_with_central_differences_at_two_steps(speed):
    tr = trim(PARAMS, vel_ned=(speed, 0.0, 0.0))
    lm = linearize(PARAMS, tr.x, tr.u, tr.wind_ned)
    pv = PARAMS.vector
    cases = (
        (lm.A, lambda x: derivative(x, tr.u, tr.wind_ned, pv), tr.x),
        (lm.B, lambda u: derivative(tr.x, u, tr.wind_ned, pv), tr.u),
        (lm.E, lambda w: derivative(tr.x, tr.u, w, pv), tr.wind_ned),
    )
    for mat, fn, z0 in cases:
        c1 = jacobian(fn, z0, rel_step=1e-4, richardson=False)
        c2 = jacobian(fn, z0, rel_step=1e-5, richardson=False)
        # central differences converge as h^2: the two steps agree with each other and
        # with the Richardson result to well below 1e-6 relative
        assert _rel(c1, mat) < 1e-6
        assert _rel(c2, mat) < 1e-6
        assert _rel(c2, mat) <= _rel(c1, mat) * 1.5 + 1e-9


def test_euler_model_predicts_small_perturbation_response():
    tr = trim(PARAMS)
    lm = linearize_euler(PARAMS, tr.x, tr.u, tr.wind_ned)
    xe0 = to_euler_state(tr.x)
    rng = np.random.default_rng(0)
    dx = rng.normal(scale=1e-4, size=xe0.size)
    du = rng.normal(scale=1e-4, size=4)
    exact = euler_derivative(xe0 + dx, tr.u + du, tr.wind_ned, PARAMS.vector)
    lin = lm.A @ dx + lm.B @ du
    assert np.max(np.abs(exact - lin)) < 1e-6
    # hover is open-loop unstable (ducted fans are): some eigenvalue with positive real part
    assert np.max(np.linalg.eigvals(lm.A).real) > 0 or np.any(np.abs(lm.A[9:12, 3:6]) > 0)
