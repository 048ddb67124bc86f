"""Physics of the plant against independent expectations."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from plant.frames import dcm, euler_rates, euler_to_quat, quat_to_euler
from plant.params import P_JR, P_RHO, P_TAU_M, load_params
from plant.sim import BatchSimulator, Simulator
from plant.state import make_state
from plant.trim import resting_state, trim
from plant.vehicle import derivative, diagnostics

PARAMS = load_params()


def _no_aero_params():
    """The vehicle in vacuum: the packed parameters with zero air density, so rotor, vanes and
    duct make no force (every aerodynamic load is proportional to rho). Ground far away."""
    v = PARAMS.vector.copy()
    v[P_RHO] = 0.0
    return SimpleNamespace(vector=v, inertia=PARAMS.inertia, values=PARAMS.values,
                           __getitem__=None)


def test_free_fall_accelerates_at_g():
    x0 = make_state(pos_ned=(0, 0, -100.0))
    sim = Simulator(PARAMS, x0)
    sim.step([0, 0, 0, 0], n=1000)  # 1 s, rotor stopped
    # drag on a 10 kg saucer after 1 s (10 m/s) is small but not zero: compare with vacuum
    vac = Simulator(_no_aero_params(), x0)
    vac.step([0, 0, 0, 0], n=1000)
    g = PARAMS["environment.gravity"]
    assert vac.x[2] == pytest.approx(-100.0 + 0.5 * g, abs=1e-9)
    assert vac.x[5] == pytest.approx(g, abs=1e-9)
    assert vac.x[3] == 0.0 and vac.x[4] == 0.0
    assert sim.x[5] < vac.x[5]  # drag slows the real one
    # the accelerometer reads zero specific force in vacuum free fall
    assert np.allclose(vac.specific_force(), 0.0, atol=1e-12)


def test_torque_free_spin_conserves_momentum_and_energy():
    p = _no_aero_params()
    x0 = make_state(pos_ned=(0, 0, -1000.0), quat=euler_to_quat(0.3, -0.2, 1.0),
                    rates=(0.7, -0.4, 1.1))
    sim = Simulator(p, x0)
    inertia = p.inertia

    def invariants(x):
        w = x[10:13]
        h_body = inertia @ w  # rotor stopped: no relative momentum
        return dcm(x[6:10]) @ h_body, 0.5 * w @ inertia @ w

    h0, e0 = invariants(sim.x)
    for _ in range(10):
        sim.step([0, 0, 0, 0], n=1000)
    h1, e1 = invariants(sim.x)
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-9
    assert abs(e1 - e0) / e0 < 1e-9


def test_spinning_rotor_momentum_is_conserved_with_gyroscopic_coupling():
    """With the rotor held at constant speed in vacuum, the total angular momentum
    I w + J_r w_r s is conserved in inertial space: the gyroscopic moment is internal."""
    p = _no_aero_params()
    p.vector[P_TAU_M] = 1e9  # a motor so slow that the rotor speed stays put
    omega = 200.0
    x0 = make_state(pos_ned=(0, 0, -1000.0), rates=(0.3, -0.2, 0.1), omega_rotor=omega)
    sim = Simulator(p, x0)
    jr = p.vector[P_JR]

    def h_inertial(x):
        return dcm(x[6:10]) @ (p.inertia @ x[10:13] + np.array([0, 0, -jr * x[13]]))

    h0 = h_inertial(sim.x)
    sim.step([omega / PARAMS["rotor.omega_max"], 0, 0, 0], n=5000)
    assert abs(sim.x[13] - omega) < 1e-9
    assert np.linalg.norm(h_inertial(sim.x) - h0) < 1e-9 * np.linalg.norm(h0)
    # and the coupling is really there: the body's own momentum I w is not conserved
    hb0 = dcm(x0[6:10]) @ (p.inertia @ x0[10:13])
    hb1 = dcm(sim.x[6:10]) @ (p.inertia @ sim.x[10:13])
    assert np.linalg.norm(hb1 - hb0) > 1e-2


@pytest.mark.parametrize("seed", range(5))
def test_gravity_in_body_axes_matches_ned_formula(seed):
    rng = np.random.default_rng(seed)
    roll, pitch, yaw = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
    p = _no_aero_params()
    x = make_state(pos_ned=(0, 0, -1000.0), quat=euler_to_quat(roll, pitch, yaw))
    xd = derivative(x, np.zeros(4), np.zeros(3), p.vector)
    g = PARAMS["environment.gravity"]
    expected = g * np.array([-math.sin(pitch), math.sin(roll) * math.cos(pitch),
                             math.cos(roll) * math.cos(pitch)])
    assert np.allclose(xd[3:6], expected, atol=1e-12)


def test_euler_rates_eq8_match_quaternion_path():
    rng = np.random.default_rng(4)
    for _ in range(20):
        e = np.array([rng.uniform(-1, 1), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)])
        w = rng.normal(size=3)
        x = make_state(pos_ned=(0, 0, -1000.0), quat=euler_to_quat(*e), rates=w)
        qdot = derivative(x, np.zeros(4), np.zeros(3), PARAMS.vector)[6:10]
        h = 1e-6
        e_plus = quat_to_euler(x[6:10] + h * qdot)
        e_minus = quat_to_euler(x[6:10] - h * qdot)
        numeric = (e_plus - e_minus) / (2 * h)
        assert np.allclose(numeric, euler_rates(e, w), atol=1e-7)


def test_hover_trim_holds_position_open_loop():
    tr = trim(PARAMS)
    assert tr.residual < 1e-9
    assert 0.3 < tr.u[0] < 0.8  # plausible hover throttle
    rpm = tr.x[13] * 60 / (2 * math.pi)
    assert 1500 < rpm < 4000
    sim = Simulator(PARAMS, tr.x)
    sim.step(tr.u, n=10_000)
    assert np.linalg.norm(sim.x[0:3] - tr.x[0:3]) < 1e-3


@pytest.mark.parametrize("speed_kmh", [10.0, 25.0, 40.0])
def test_forward_flight_trim(speed_kmh):
    v = speed_kmh / 3.6
    tr = trim(PARAMS, vel_ned=(v, 0.0, 0.0))
    assert tr.residual < 1e-9
    assert tr.tilt_deg <= 30.0
    assert tr.pitch < 0  # nose down into the flight direction
    xd = derivative(tr.x, tr.u, tr.wind_ned, PARAMS.vector)
    assert np.allclose(xd[0:3], [v, 0, 0], atol=1e-9)


def test_thrust_balances_weight_in_hover_and_rotor_carries_half():
    tr = trim(PARAMS)
    d = diagnostics(tr.x, tr.u, tr.wind_ned, PARAMS.vector)
    from plant.components.rotor import rotor_flow

    s, thrust, _torque, thrust_rotor = rotor_flow(tr.x[13], 0.0, PARAMS.vector)
    assert thrust == pytest.approx(d[4])
    # sigma = 1: the rotor carries half of the ducted fan's thrust (momentum theory)
    assert thrust_rotor == pytest.approx(0.5 * thrust, rel=1e-9)
    # eq. 17 with the duct (sigma = 1): T = rho A v_i^2
    assert thrust == pytest.approx(PARAMS.rho * math.pi * 0.45 ** 2 * s ** 2, rel=1e-9)


def test_climb_reduces_thrust_and_descent_increases_it():
    from plant.components.rotor import rotor_flow

    _, t0, _, _ = rotor_flow(225.0, 0.0, PARAMS.vector)
    _, t_up, _, _ = rotor_flow(225.0, 2.0, PARAMS.vector)
    _, t_dn, _, _ = rotor_flow(225.0, -2.0, PARAMS.vector)
    assert t_up < t0 < t_dn


@pytest.mark.parametrize("pitch_75", [0.0, 0.1, 0.2, 0.35])
def test_stopped_rotor_in_through_flow_turns_only_as_a_windmill(pitch_75):
    """Rotor stopped, vanes neutral, 8 m/s of air through the duct (the vehicle climbing
    through a sinking air mass): the yaw torque on the body is the stalled flat blades' windmill
    torque, zero for flat blades and small, not the small-angle blade element's -kb s^2
    (-6.9 N m here) that does not depend on the pitch. It joins the spinning rotor's smoothly."""
    from plant.components.rotor import rotor_flow
    from plant.params import P_A0, P_CHORD, P_NB, P_R, P_STATOR, P_THETA

    v = PARAMS.vector.copy()
    v[P_THETA] = pitch_75
    p = SimpleNamespace(vector=v)
    x = make_state(pos_ned=(0.0, 0.0, -50.0))
    wind = np.array([0.0, 0.0, 8.0])  # sinking air: it flows down through the duct
    xd = derivative(x, np.zeros(4), wind, p.vector)
    yaw_moment = (PARAMS.inertia @ xd[10:13])[2]
    rho, nb, c, r = v[P_RHO], v[P_NB], v[P_CHORD], v[P_R]
    s = rotor_flow(0.0, 8.0, v)[0]
    assert s == pytest.approx(8.0)
    # flat plate at 90 deg - pitch to the flow: normal force 2 cos^2(pitch), its in-plane share
    # sin(pitch), over blades of chord c from the hub to R: it drives the rotor as a windmill
    flat_plate = -0.5 * nb * rho * c * r * r * s * s * math.cos(pitch_75) ** 2 \
        * math.sin(pitch_75)
    assert yaw_moment == pytest.approx((1.0 - v[P_STATOR]) * flat_plate, abs=1e-9)
    small_angle_artefact = 0.25 * nb * rho * v[P_A0] * c * r * r * s * s
    assert small_angle_artefact == pytest.approx(6.9, abs=0.05)
    assert abs(rotor_flow(0.0, 8.0, v)[2]) < 0.15 * small_angle_artefact
    if pitch_75 == 0.0:
        assert yaw_moment == 0.0
    # smooth: a slowly turning rotor has nearly the stopped rotor's torque
    for omega in (1e-6, 1e-3, 0.1):
        assert rotor_flow(omega, 8.0, v)[2] == pytest.approx(rotor_flow(0.0, 8.0, v)[2],
                                                             abs=0.02 * (1 + omega))


def test_motor_shaft_torque_never_exceeds_its_limit():
    """The motor delivers J_r d(omega)/dt + the rotor's aerodynamic load, at most
    max_motor_torque (6.5 N m), through a full-throttle spin-up from rest, a cut to idle and a
    climb; and a throttle the torque cannot hold settles where the load is the limit."""
    from plant.components.rotor import motor_lag, motor_shaft_torque, rotor_flow
    from plant.params import P_TMAX, P_WMAX

    v = PARAMS.vector
    tmax = v[P_TMAX]
    assert tmax == PARAMS["rotor.max_motor_torque"] == 6.5
    dt = 1e-3
    omega, peak, low = 0.0, 0.0, 0.0
    for k in range(6000):
        throttle = 1.0 if k < 3000 else 0.0
        q = rotor_flow(omega, 3.0, v)[2]
        od = motor_lag(omega, throttle, q, v)
        shaft = motor_shaft_torque(od, q, v)
        peak, low = max(peak, shaft), min(low, shaft)
        omega += od * dt
        if k == 2999:
            q_full = rotor_flow(omega, 3.0, v)[2]
            omega_full = omega
    assert peak == pytest.approx(tmax, rel=1e-12)  # the spin-up is torque limited ...
    assert low >= -tmax - 1e-12
    # ... and full throttle (400 rad/s) is out of reach: the speed settles where the load
    # takes all the motor's torque
    assert omega_full < 0.8 * v[P_WMAX]
    assert q_full == pytest.approx(tmax, rel=0.01)
    # in hover the motor carries the load only
    tr = trim(PARAMS)
    q = rotor_flow(tr.x[13], 0.0, v)[2]
    assert motor_lag(tr.x[13], tr.u[0], q, v) == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < q < tmax


def test_vane_deflection_gives_moment_of_its_own_axis_and_stalls():
    tr = trim(PARAMS)
    base = derivative(tr.x, tr.u, tr.wind_ned, PARAMS.vector)
    for axis, idx in (("roll", 10), ("pitch", 11), ("yaw", 12)):
        x = tr.x.copy()
        x[14 + ("roll", "pitch", "yaw").index(axis)] += 0.1
        d = derivative(x, tr.u, tr.wind_ned, PARAMS.vector) - base
        assert d[idx] > 0, axis
    from plant.components.vanes import vane_coefficients

    cls = [vane_coefficients(a, PARAMS.vector)[0] for a in np.linspace(0, 0.8, 81)]
    peak = int(np.argmax(cls))
    assert 0.2 < np.linspace(0, 0.8, 81)[peak] < 0.4  # lift peaks near the stall angle
    assert cls[-1] < cls[peak]


def test_servo_rate_and_position_limits():
    tr = trim(PARAMS)
    sim = Simulator(PARAMS, tr.x)
    u = tr.u.copy()
    u[1] = 5.0  # far beyond full deflection: clipped to the stop
    sim.step(u, n=20)  # 20 ms
    dmax = PARAMS["vanes.max_deflection"]
    rate = PARAMS["vanes.servo_rate_limit"]
    assert sim.x[14] == pytest.approx(rate * 0.020, rel=1e-6)  # rate limited
    sim.step(u, n=2000)
    assert sim.x[14] == pytest.approx(dmax, rel=1e-6)  # settles on the stop, never past it


def test_sits_on_ground_and_lands_again():
    x = resting_state(PARAMS)
    sim = Simulator(PARAMS, x)
    sim.step([0, 0, 0, 0], n=2000)
    assert np.allclose(sim.x[0:3], x[0:3], atol=1e-6)
    assert np.allclose(sim.specific_force(), [0, 0, -PARAMS["environment.gravity"]], atol=1e-6)
    # drop from 0.5 m: it bounces at most a little and comes to rest on its feet
    x2 = x.copy()
    x2[2] -= 0.5
    sim = Simulator(PARAMS, x2)
    sim.step([0, 0, 0, 0], n=5000)
    assert abs(sim.x[2] - x[2]) < 1e-3
    assert np.linalg.norm(sim.x[3:6]) < 1e-3


def test_batched_equals_single_bit_for_bit():
    tr = trim(PARAMS)
    rng = np.random.default_rng(1)
    n = 8
    x0 = np.repeat(tr.x[None, :], n, axis=0)
    x0[:, 10:13] += rng.normal(scale=0.2, size=(n, 3))
    params = [PARAMS.perturbed(inertia=f) for f in rng.uniform(0.8, 1.2, n)]
    u = tr.u + rng.normal(scale=0.05, size=(n, 4))
    wind = rng.normal(size=(n, 3))
    batch = BatchSimulator(params, x0)
    for _ in range(50):
        batch.step(u, wind, n=4)
    for i in range(n):
        sim = Simulator(params[i], x0[i])

        class W:
            def velocity(self, t, pos, i=i):
                return wind[i]

        sim.wind = W()
        sim.step(u[i], n=200)
        assert np.array_equal(sim.x, batch.x[i])


def test_batched_with_a_wind_per_step_equals_single_bit_for_bit():
    """BatchSimulator.step_winds fed by BatchWind against Simulator reading each wind object
    (its one-call uniform path), over changing inputs, turbulence and a gust, perturbed plants,
    and vehicles on the ground (contact) among vehicles in the air."""
    from plant.wind import BatchWind, Composite, DrydenWind, StepGust

    tr = trim(PARAMS)
    rng = np.random.default_rng(7)
    n = 7
    x0 = np.repeat(tr.x[None, :], n, axis=0)
    x0[:, 10:13] += rng.normal(scale=0.3, size=(n, 3))
    x0[:3] = resting_state(PARAMS)  # three on their feet: the ground contact acts
    params = [PARAMS.perturbed(inertia=a, mass=b, vane_effectiveness=c)
              for a, b, c in rng.uniform(0.8, 1.2, (n, 3))]

    def winds():
        return [Composite(StepGust(0.05 + 0.01 * i, [2.0, -1.0 * i, 0.3]),
                          DrydenWind(seed=i, w20=3.0 + i, heading_deg=50.0 * i))
                for i in range(n)]

    batch = BatchSimulator(params, x0)
    bw = BatchWind(winds(), batch.dt)
    sims = [Simulator(p, x, wind=w) for p, x, w in zip(params, x0, winds(), strict=True)]
    for _ in range(60):
        u = tr.u + rng.normal(scale=0.1, size=(n, 4))
        batch.step_winds(u, bw.block(4))
        for i, sim in enumerate(sims):
            sim.step(u[i], 4)
            assert np.array_equal(sim.x, batch.x[i]), i
        assert all(s.t == batch.t for s in sims)
    assert np.abs(batch.x[3:, 0:3] - x0[3:, 0:3]).max() > 1e-3  # the wind moved them
    u[2, 1] = np.nan
    x = batch.x.copy()
    with pytest.raises(ValueError, match="not finite"):
        batch.step_winds(u, bw.block(4))
    assert np.array_equal(batch.x, x)


def test_bad_inputs_are_rejected():
    tr = trim(PARAMS)
    sim = Simulator(PARAMS, tr.x)
    with pytest.raises(ValueError, match="not finite"):
        sim.step([np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="4 channels"):
        sim.step([0.5, 0, 0])


def test_step_input_forms_and_a_rejected_input_changes_nothing():
    tr = trim(PARAMS)
    a, b = Simulator(PARAMS, tr.x), Simulator(PARAMS, tr.x)
    a.step(tr.u, 4)
    b.step(list(tr.u), 4)  # any array_like of 4 channels, converted
    assert np.array_equal(a.x, b.x)
    x, t = a.x.copy(), a.t
    with pytest.raises(ValueError, match="not finite"):
        a.step(np.array([tr.u[0], np.inf, 0.0, 0.0]), 4)
    assert np.array_equal(a.x, x) and a.t == t
    a.step(tr.u, 0)
    assert np.array_equal(a.x, x) and a.t == t


def _textbook_rk4(x, u, wind, p, dt):
    """Classical RK4 written out in NumPy around `derivative`, the quaternion renormalised:
    the reference the compiled stage loop must equal bit for bit (same operations, same
    order)."""
    k1 = derivative(x, u, wind, p)
    k2 = derivative(x + 0.5 * dt * k1, u, wind, p)
    k3 = derivative(x + 0.5 * dt * k2, u, wind, p)
    k4 = derivative(x + dt * k3, u, wind, p)
    x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    nq = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    x[6:10] = x[6:10] / nq
    return x


def test_compiled_rk4_equals_the_textbook_rk4_bit_for_bit_and_keeps_first_stage_diagnostics():
    from plant.vehicle import N_DIAG, new_work, rk4_inplace

    tr = trim(PARAMS)
    rng = np.random.default_rng(3)
    p = PARAMS.perturbed(inertia=1.1, mass=0.95).vector
    for x0 in (tr.x, resting_state(PARAMS)):  # in the air, and on its feet (contact)
        x = x0.copy()
        x[10:13] += rng.normal(scale=0.3, size=3)
        x[14:17] = [0.3, -0.5, 0.7]  # vanes past the stall angle
        u = np.array([0.9, 1.0, -1.0, 0.2])
        wind = np.array([2.0, -1.0, 0.5])
        ref = x.copy()
        work = new_work()
        for _ in range(20):
            before = x.copy()
            rk4_inplace(x, u, wind, p, 1e-3, 1, work)
            ref = _textbook_rk4(ref, u, wind, p, 1e-3)
            assert np.array_equal(x, ref)
            assert np.array_equal(work[5, :N_DIAG], diagnostics(before, u, wind, p))
