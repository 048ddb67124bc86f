"""Wind models: contract, step gust, Dryden statistics and determinism, scenario factory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.wind import (
    Composite,
    DrydenWind,
    NoWind,
    SteadyWind,
    StepGust,
    Wind,
    dryden_low_altitude,
    wind_from_config,
)

ORIGIN = np.zeros(3)
SIGMA = (1.0, 2.0, 0.5)  # m/s
LENGTH = 5.0  # m
AIRSPEED = 5.0  # m/s, so L / V = 1 s


def _autocorrelation(x: np.ndarray, lag: int) -> float:
    z = x - x.mean()
    return float(np.dot(z[:-lag], z[lag:]) / np.dot(z, z))


def _dryden(seed: int = 3, dt: float = 0.01) -> DrydenWind:
    return DrydenWind(
        seed=seed, sigma=SIGMA, length=(LENGTH,) * 3, airspeed=AIRSPEED, heading_deg=0.0, dt=dt
    )


def test_every_model_meets_the_contract_and_batch_equals_single() -> None:
    winds = [
        NoWind(),
        SteadyWind([1.0, -2.0, 0.5]),
        StepGust(1.0, [3.0, 0.0, 0.0]),
        _dryden(),
        Composite(SteadyWind([1.0, 0.0, 0.0]), _dryden(seed=4)),
    ]
    twins = [
        NoWind(),
        SteadyWind([1.0, -2.0, 0.5]),
        StepGust(1.0, [3.0, 0.0, 0.0]),
        _dryden(),
        Composite(SteadyWind([1.0, 0.0, 0.0]), _dryden(seed=4)),
    ]
    pts = np.array([[0.0, 0.0, 0.0], [10.0, -5.0, -3.0], [100.0, 2.0, -50.0]])
    for wind, twin in zip(winds, twins, strict=True):
        assert isinstance(wind, Wind)
        for t in (0.0, 0.5, 2.0, 7.3):
            batch = wind.velocity_batch(t, pts)
            assert batch.shape == (3, 3)
            single = twin.velocity(t, pts[1])
            assert single.shape == (3,)
            np.testing.assert_array_equal(batch, np.tile(single, (3, 1)))


def test_no_wind_and_steady_wind() -> None:
    np.testing.assert_array_equal(NoWind().velocity(5.0, ORIGIN), np.zeros(3))
    np.testing.assert_array_equal(SteadyWind([2.0, 1.0, 0.0]).velocity(9.0, ORIGIN), [2, 1, 0])
    with pytest.raises(ValueError, match="vel_ned"):
        SteadyWind([1.0, math.nan, 0.0])


def test_step_gust_is_zero_before_onset_and_exact_after() -> None:
    gust = StepGust(20.0, [3.0, -1.0, 0.0])
    for t in (0.0, 10.0, 19.999999):
        np.testing.assert_array_equal(gust.velocity(t, ORIGIN), np.zeros(3))
    for t in (20.0, 20.001, 100.0):
        np.testing.assert_array_equal(gust.velocity(t, ORIGIN), [3.0, -1.0, 0.0])


def test_step_gust_with_duration_ends_and_returns_to_base() -> None:
    gust = StepGust(20.0, [3.0, 0.0, 0.0], duration=5.0, base=[1.0, 0.0, 0.0])
    np.testing.assert_array_equal(gust.velocity(19.0, ORIGIN), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(gust.velocity(24.9, ORIGIN), [3.0, 0.0, 0.0])
    np.testing.assert_array_equal(gust.velocity(25.0, ORIGIN), [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="duration"):
        StepGust(20.0, [3.0, 0.0, 0.0], duration=-1.0)


def test_composite_is_the_sum() -> None:
    wind = Composite(SteadyWind([1.0, 2.0, 0.0]), StepGust(1.0, [0.5, 0.0, 0.0]))
    np.testing.assert_array_equal(wind.velocity(0.0, ORIGIN), [1.0, 2.0, 0.0])
    np.testing.assert_array_equal(wind.velocity(2.0, ORIGIN), [1.5, 2.0, 0.0])
    np.testing.assert_array_equal(Composite().velocity(2.0, ORIGIN), np.zeros(3))


def test_dryden_variance_and_autocorrelation_match_theory() -> None:
    dt = 0.01
    wind = _dryden(seed=3, dt=dt)
    y = wind.sample(np.arange(0.0, 2000.0, dt))
    np.testing.assert_allclose(y.var(axis=0), np.square(SIGMA), rtol=0.10)
    lag = round(LENGTH / AIRSPEED / dt)  # lag L / V
    # longitudinal: exp(-V tau / L); lateral and vertical: (1 - V tau / (2 L)) exp(-V tau / L)
    expected = (math.exp(-1.0), 0.5 * math.exp(-1.0), 0.5 * math.exp(-1.0))
    for axis in range(3):
        assert _autocorrelation(y[:, axis], lag) == pytest.approx(expected[axis], abs=0.04)
    assert np.abs(y.mean(axis=0)).max() < 0.15 * max(SIGMA)


def test_dryden_variance_does_not_depend_on_the_step() -> None:
    for dt in (0.02, 0.1, 0.25):
        y = _dryden(seed=5, dt=dt).sample(np.arange(0.0, 2000.0, dt))
        np.testing.assert_allclose(y.var(axis=0), np.square(SIGMA), rtol=0.12)


def test_dryden_same_seed_same_sequence_whatever_the_query_spacing() -> None:
    t = np.arange(0.0, 20.0, 0.004)
    a = _dryden(seed=11, dt=0.001).sample(t)
    b = _dryden(seed=11, dt=0.001).sample(t)
    np.testing.assert_array_equal(a, b)
    dense = _dryden(seed=11, dt=0.001)
    every = dense.sample(np.arange(0.0, 20.0, 0.001))  # queried 4 times as often
    np.testing.assert_allclose(every[::4], a, rtol=0, atol=1e-9)
    other = _dryden(seed=12, dt=0.001).sample(t)
    assert np.abs(other - a).max() > 0.1


def test_dryden_interpolates_between_steps_and_rejects_going_back() -> None:
    wind = _dryden(seed=2, dt=0.01)
    y0 = wind.velocity(0.0, ORIGIN)
    y_half = wind.velocity(0.005, ORIGIN)
    y1 = wind.velocity(0.01, ORIGIN)
    np.testing.assert_allclose(y_half, 0.5 * (y0 + y1), rtol=0, atol=1e-12)
    wind.velocity(1.0, ORIGIN)
    with pytest.raises(ValueError, match="non-decreasing"):
        wind.velocity(0.5, ORIGIN)
    wind.reset()
    np.testing.assert_array_equal(wind.velocity(0.0, ORIGIN), y0)


def test_dryden_low_altitude_intensities_and_scales() -> None:
    ft = 0.3048
    sigma, length = dryden_low_altitude(10.0, 1000.0 * ft)
    np.testing.assert_allclose(sigma, (1.0, 1.0, 1.0), rtol=1e-12)  # sigma_u = sigma_w at 1000 ft
    np.testing.assert_allclose(length, (1000.0 * ft,) * 3, rtol=1e-12)
    h = 50.0 / ft
    k = 0.177 + 0.000823 * h
    sigma, length = dryden_low_altitude(8.0, 50.0)
    np.testing.assert_allclose(sigma, (0.8 / k**0.4, 0.8 / k**0.4, 0.8), rtol=1e-12)
    np.testing.assert_allclose(length, (h / k**1.2 * ft, h / k**1.2 * ft, 50.0), rtol=1e-12)
    assert dryden_low_altitude(8.0, 1.0) == dryden_low_altitude(8.0, 10.0 * ft)  # 10 ft floor
    with pytest.raises(ValueError, match="altitude_m"):
        dryden_low_altitude(8.0, 500.0)
    wind = DrydenWind(seed=1, w20=5.0, altitude_m=10.0)
    assert wind.airspeed == 5.0
    assert wind.sigma[2] == pytest.approx(0.5)


def test_dryden_heading_turns_the_longitudinal_axis() -> None:
    north = DrydenWind(seed=7, sigma=(1.0, 0.0, 0.0), length=(5.0,) * 3, airspeed=5.0)
    east = DrydenWind(
        seed=7, sigma=(1.0, 0.0, 0.0), length=(5.0,) * 3, airspeed=5.0, heading_deg=90.0
    )
    t = np.arange(0.0, 2.0, 0.01)
    a, b = north.sample(t), east.sample(t)
    np.testing.assert_allclose(b[:, 1], a[:, 0], atol=1e-12)
    np.testing.assert_allclose(b[:, 0], 0.0, atol=1e-12)


def test_dryden_rejects_bad_parameters_naming_them() -> None:
    with pytest.raises(ValueError, match="w20"):
        DrydenWind(seed=1)
    with pytest.raises(ValueError, match="length"):
        DrydenWind(seed=1, sigma=(1.0, 1.0, 1.0), length=(0.0, 1.0, 1.0), airspeed=3.0)
    with pytest.raises(ValueError, match="seed"):
        DrydenWind(seed=-1, w20=3.0)
    with pytest.raises(ValueError, match="dt"):
        DrydenWind(seed=1, w20=3.0, dt=0.0)


def test_wind_from_config_builds_each_type() -> None:
    assert isinstance(wind_from_config({"type": "none"}), NoWind)
    steady = wind_from_config({"type": "steady", "north": 2.0, "east": 1.0})
    np.testing.assert_array_equal(steady.velocity(0.0, ORIGIN), [2.0, 1.0, 0.0])
    step = wind_from_config({"type": "step", "t": 20.0, "north": 3.0, "east": 0.0, "down": 0.0})
    np.testing.assert_array_equal(step.velocity(19.0, ORIGIN), np.zeros(3))
    np.testing.assert_array_equal(step.velocity(20.0, ORIGIN), [3.0, 0.0, 0.0])
    dryden = wind_from_config({"type": "dryden", "seed": 1, "w20": 5.0})
    t = np.arange(0.0, 1.0, 0.01)
    np.testing.assert_array_equal(dryden.sample(t), DrydenWind(seed=1, w20=5.0).sample(t))
    both = wind_from_config(
        {"type": "composite", "winds": [{"type": "steady", "north": 1.0}, {"type": "none"}]}
    )
    np.testing.assert_array_equal(both.velocity(0.0, ORIGIN), [1.0, 0.0, 0.0])
    listed = wind_from_config([{"type": "steady", "east": 1.0}, {"type": "steady", "east": 2.0}])
    np.testing.assert_array_equal(listed.velocity(0.0, ORIGIN), [0.0, 3.0, 0.0])


@pytest.mark.parametrize(
    ("config", "key"),
    [
        ({"type": "hurricane"}, "type"),
        ({"north": 1.0}, "type"),
        ({"type": "steady", "nort": 1.0}, "nort"),
        ({"type": "steady", "north": "fast"}, "north"),
        ({"type": "step", "north": 1.0}, "'t'"),
        ({"type": "step", "t": 1.0, "duration": 0.0}, "duration"),
        ({"type": "dryden", "w20": 5.0}, "seed"),
        ({"type": "dryden", "seed": 1, "w20": 5.0, "gustiness": 2}, "gustiness"),
        ({"type": "dryden", "seed": 1, "w20": 5.0, "altitude_m": 900.0}, "altitude_m"),
    ],
)
def test_wind_from_config_rejects_bad_tables_naming_the_key(config: dict, key: str) -> None:
    with pytest.raises(ValueError, match=key):
        wind_from_config(config)


def test_velocity_tuple_is_velocity_and_the_simulator_reads_it_bit_for_bit() -> None:
    from plant.params import load_params
    from plant.sim import Simulator
    from plant.trim import trim

    def make():
        return Composite(SteadyWind([0.5, -0.2, 0.1]), StepGust(0.05, [2.0, 1.0, 0.0]),
                         _dryden(seed=8, dt=0.0025))

    a, b = make(), make()
    assert a.uniform and not Composite(SteadyWind([1, 0, 0]), _Positional()).uniform
    for k in range(400):
        t = k * 1e-3
        assert a.velocity_tuple(t) == tuple(b.velocity(t, ORIGIN).tolist())
    with pytest.raises(ValueError, match="uniform"):
        Composite(_Positional()).velocity_tuple(0.0)
    # the simulator's one-call path (velocity_tuple) against the per-step path (velocity)
    params = load_params()
    tr = trim(params)
    fast = Simulator(params, tr.x, wind=make())
    slow = Simulator(params, tr.x, wind=_Positional(make()))
    for k in range(30):
        u = tr.u + 0.05 * math.sin(k)
        fast.step(u, 4)
        slow.step(u, 4)
        assert np.array_equal(fast.x, slow.x) and np.array_equal(fast.wind_ned, slow.wind_ned)
        np.testing.assert_array_equal(fast.specific_force(), slow.specific_force())
    assert fast.t == slow.t


class _Positional:
    """A wind read only through velocity(t, pos) (not marked uniform)."""

    def __init__(self, inner=None) -> None:
        self.inner = inner

    def velocity(self, t, pos_ned):
        return self.inner.velocity(t, pos_ned) if self.inner else np.zeros(3)

    def velocity_batch(self, t, pos_ned):
        return np.tile(self.velocity(t, pos_ned), (len(pos_ned), 1))


def _batch_winds() -> list:
    """One of every kind BatchWind takes, bare and in (nested) composites, -0.0 included."""
    return [
        NoWind(),
        SteadyWind([1.0, 2.0, -0.0]),
        StepGust(0.2, [-0.0, 1.0, 2.0], duration=0.3, base=[0.5, 0.0, 0.0]),
        _dryden(seed=5, dt=0.0025),
        Composite(),
        Composite(SteadyWind([0.5, 0.0, 0.0]),
                  Composite(NoWind(), DrydenWind(seed=2, w20=4.0, heading_deg=40.0, dt=0.01)),
                  StepGust(0.05, [2.0, 1.0, 0.0])),
        Composite(StepGust(0.3, [3.0, -1.0, 0.0]), DrydenWind(seed=9, w20=7.0, dt=0.001)),
    ]


def test_batched_wind_gives_every_scalar_wind_bit_for_bit() -> None:
    from plant.wind import BatchWind

    scalar = _batch_winds()
    batch = BatchWind(_batch_winds(), 1e-3)
    m = 9000  # past two refills of DrydenWind's noise block (4096 steps at dt = 1 ms)
    got = np.concatenate([batch.block(1000), batch.block(1), batch.block(m - 1001)])
    ref = np.array([[w.velocity_tuple(k * 1e-3) for w in scalar] for k in range(m)])
    assert got.shape == (m, len(scalar), 3) and batch.t == m * 1e-3
    assert got.tobytes() == ref.tobytes()  # bit for bit, signed zeros included
    # the noise is drawn in blocks of other sizes when there are many vehicles: same stream
    small = BatchWind([DrydenWind(seed=9, w20=7.0, dt=0.001)], 1e-3)
    small._rows = 100
    small.noise = np.zeros((1, 100, 5))
    small.noise_i[:] = 100
    alone = DrydenWind(seed=9, w20=7.0, dt=0.001)
    ref = np.array([alone.velocity_tuple(k * 1e-3) for k in range(m)])
    assert small.block(m)[:, 0].tobytes() == ref.tobytes()


def test_batched_wind_refuses_what_it_cannot_reproduce() -> None:
    from plant.wind import BatchWind

    with pytest.raises(ValueError, match=r"winds\[1\].*more than one DrydenWind"):
        BatchWind([NoWind(), Composite(_dryden(seed=1), _dryden(seed=2))], 1e-3)
    with pytest.raises(ValueError, match=r"winds\[0\]: BatchWind takes"):
        BatchWind([Composite(SteadyWind([1.0, 0.0, 0.0]), _Positional())], 1e-3)
    with pytest.raises(ValueError, match="dt"):
        BatchWind([NoWind()], 0.0)
