"""Linearization and trim: the compiled Jacobians against finite differences of the plant's
derivative formed in Python, the Richardson step against plain central differences, the trim's
compiled residual against the same residual formed in Python, and the trim against scipy's
root finder on that Python residual."""

import numpy as np
import pytest
from scipy.optimize import root

from plant.frames import dcm, euler_rates, euler_to_quat
from plant.linearize import euler_derivative, jacobian, linearize, linearize_euler, to_euler_state
from plant.params import load_params
from plant.state import N_STATE, make_state
from plant.trim import _RESIDUAL_ROWS, _residual, euler_quat, trim
from plant.vehicle import N_DIAG, derivative

PARAMS = load_params()
VERTEX = PARAMS.perturbed(inertia=1.2, mass=1.1, vane_effectiveness=1.15)


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def _python_euler_derivative(xe, u, wind, pv):
    """The Euler-coordinate derivative written in Python from the plant's derivative and
    plant.frames (eq. 8): the reference for the compiled one."""
    x = np.concatenate([xe[0:6], euler_to_quat(*xe[6:9]), xe[9:]])
    xd = derivative(x, u, wind, pv)
    return np.concatenate([xd[0:6], euler_rates(xe[6:9], xe[9:12]), xd[10:N_STATE]])


CONDITIONS = [
    (PARAMS, {}),
    (PARAMS, {"vel_ned": (8.0, 0.0, 0.0)}),
    (PARAMS, {"vel_ned": (2.0, -3.0, 0.5), "yaw": 0.7, "wind_ned": (1.0, 2.0, 0.0)}),
    (VERTEX, {"altitude": 3.0}),
]


@pytest.mark.parametrize("params,kw", CONDITIONS)
def test_compiled_jacobians_equal_python_finite_differences(params, kw):
    """One compiled call against `jacobian` (Python, a call per evaluation) on the derivative
    built in Python: the same steps, so equal to rounding (held to 1e-9 relative)."""
    tr = trim(params, **kw)
    pv = params.vector
    lm = linearize_euler(params, tr.x, tr.u, tr.wind_ned)
    xe0 = to_euler_state(tr.x)
    ref = (jacobian(lambda z: _python_euler_derivative(z, tr.u, tr.wind_ned, pv), xe0),
           jacobian(lambda u: _python_euler_derivative(xe0, u, tr.wind_ned, pv), tr.u),
           jacobian(lambda w: _python_euler_derivative(xe0, tr.u, w, pv), tr.wind_ned))
    for mat, want in zip((lm.A, lm.B, lm.E), ref, strict=True):
        assert mat.shape == want.shape
        assert _rel(mat, want) < 1e-9
    lq = linearize(params, tr.x, tr.u, tr.wind_ned)
    ref_q = (jacobian(lambda x: derivative(x, tr.u, tr.wind_ned, pv), tr.x),
             jacobian(lambda u: derivative(tr.x, u, tr.wind_ned, pv), tr.u),
             jacobian(lambda w: derivative(tr.x, tr.u, w, pv), tr.wind_ned))
    for mat, want in zip((lq.A, lq.B, lq.E), ref_q, strict=True):
        assert mat.shape == want.shape
        assert _rel(mat, want) < 1e-9
    rng = np.random.default_rng(3)
    for _ in range(5):
        xe = xe0 + rng.normal(scale=0.1, size=xe0.size)
        u = tr.u + rng.normal(scale=0.05, size=4)
        w = tr.wind_ned + rng.normal(scale=1.0, size=3)
        assert np.allclose(euler_derivative(xe, u, w, pv), _python_euler_derivative(xe, u, w, pv),
                           rtol=1e-12, atol=1e-12)


def test_compiled_euler_quaternion_is_plant_frames_one():
    rng = np.random.default_rng(5)
    for e in rng.uniform(-3.0, 3.0, size=(50, 3)):
        assert np.array_equal(np.array(euler_quat(*e)), euler_to_quat(*e))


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
    exact = _python_euler_derivative(xe0 + dx, tr.u + du, tr.wind_ned, PARAMS.vector)
    lin = lm.A @ dx + lm.B @ du
    assert np.max(np.abs(exact - lin)) < 1e-6
    # hover is open-loop unstable (ducted fans are): some eigenvalue with positive real part
    assert np.max(np.linalg.eigvals(lm.A).real) > 0 or np.any(np.abs(lm.A[9:12, 3:6]) > 0)


def _python_residual(params, z, vel_ned=(0.0, 0.0, 0.0), yaw=0.0, wind_ned=(0.0, 0.0, 0.0),
                     altitude=10.0):
    """The trim's residual written in Python: the state of the unknowns z (throttle, vane
    commands, roll, pitch) by plant.state.make_state, its body accelerations."""
    q = euler_to_quat(z[4], z[5], yaw)
    x = make_state(pos_ned=(0.0, 0.0, -altitude), vel_body=dcm(q).T @ np.asarray(vel_ned),
                   quat=q, omega_rotor=z[0] * params["rotor.omega_max"],
                   vanes=np.asarray(z[1:4]) * params["vanes.max_deflection"])
    return derivative(x, z[:4], np.asarray(wind_ned, float), params.vector)[list(_RESIDUAL_ROWS)]


def test_compiled_trim_residual_equals_python_one_bit_for_bit():
    """So that the trim is the one scipy finds on the Python residual, to the last bit (the
    estimator's reference runs start from a trim)."""
    rng = np.random.default_rng(6)
    scratch = (np.empty(N_STATE), np.empty(4), np.empty(N_STATE), np.empty(N_DIAG))
    f = np.empty(6)
    for k in range(300):
        z = np.r_[rng.uniform(0.3, 0.8), rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.6, 0.6, 2)]
        kw = {"vel_ned": tuple(rng.normal(size=3) * 4), "yaw": rng.uniform(-3, 3),
              "wind_ned": tuple(rng.normal(size=3))} if k % 2 else {}
        params = VERTEX if k % 3 == 0 else PARAMS
        _residual(z, float(kw.get("yaw", 0.0)), np.array(kw.get("vel_ned", (0.0, 0.0, 0.0))),
                  np.array(kw.get("wind_ned", (0.0, 0.0, 0.0))), np.array([0.0, 0.0, -10.0]),
                  params.vector, *scratch, f)
        assert np.array_equal(f, _python_residual(params, z, **kw))


def _scipy_trim(params, vel_ned=(0.0, 0.0, 0.0), yaw=0.0, wind_ned=(0.0, 0.0, 0.0),
                altitude=10.0):
    """The trim's unknowns by scipy's hybrid Powell method on the residual written in Python
    (the body accelerations of the plant's derivative)."""

    def resid(z):
        return _python_residual(params, z, vel_ned, yaw, wind_ned, altitude)

    for pitch in (0.0, -0.2, -0.4):
        sol = root(resid, np.array([0.55, 0.0, 0.0, 0.0, 0.0, pitch]), method="hybr",
                   options={"xtol": 1e-15, "maxfev": 4000})
        if np.max(np.abs(resid(sol.x))) < 1e-9:
            return sol.x
    raise AssertionError("scipy found no trim")


@pytest.mark.parametrize("params,kw", CONDITIONS + [
    (VERTEX, {"vel_ned": (11.11, 0.0, 0.0)}),  # 40 km/h
    (PARAMS.perturbed(inertia=0.8, mass=0.9, vane_effectiveness=0.85),
     {"vel_ned": (-4.0, 3.0, 0.0), "yaw": 0.3}),
])
def test_trim_equals_scipy_root_on_the_same_residual(params, kw):
    tr = trim(params, **kw)
    z = _scipy_trim(params, **kw)
    assert tr.residual < 1e-9
    assert np.allclose(tr.u, z[:4], rtol=0, atol=1e-10)
    assert np.allclose([tr.roll, tr.pitch], z[4:], rtol=0, atol=1e-10)
    assert 0.0 < tr.u[0] < 1.0 and np.all(np.abs(tr.u[1:]) < 1.0)
