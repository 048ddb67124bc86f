"""The fast local geodetic conversion against pymap3d."""

import numpy as np
import pytest

from plant.geodesy import Home, LocalGeodetic, geodetic_to_ned, ned_to_geodetic


@pytest.mark.parametrize("home", [Home(47.397742, 8.545594, 488.0), Home(-33.9, 151.2, 5.0),
                                  Home(70.0, -20.0, 1500.0)])
def test_fast_conversion_matches_pymap3d(home):
    lg = LocalGeodetic(home)
    rng = np.random.default_rng(0)
    for r, tol in ((1000.0, 1e-4), (10_000.0, 0.1)):
        for _ in range(20):
            ned = rng.uniform(-r, r, 3) * np.array([1, 1, 0.1])
            lat, lon, alt = ned_to_geodetic(home, ned)
            f = lg.to_geodetic(ned)
            # compare in metres: 1 deg of latitude is about 111 km
            err = np.array([(f[0] - lat) * 111e3, (f[1] - lon) * 111e3 * np.cos(
                np.radians(lat)), f[2] - alt])
            assert np.max(np.abs(err)) < tol
            back = lg.to_ned(lat, lon, alt)
            assert np.max(np.abs(back - geodetic_to_ned(home, lat, lon, alt))) < tol


def test_geodetic_is_the_quadratic_near_home_and_pymap3d_beyond():
    home = Home(47.397742, 8.545594, 488.0)
    lg = LocalGeodetic(home)
    for ned in ((300.0, -200.0, -50.0), (900.0, 100.0, -10.0)):
        assert lg.geodetic(*ned) == lg.geodetic_of(*ned)
        exact = ned_to_geodetic(home, np.array(ned))
        assert abs(lg.geodetic(*ned)[0] - exact[0]) * 111e3 < 1e-4
    far = (5000.0, 3000.0, -100.0)
    assert lg.geodetic(*far) == tuple(float(v) for v in ned_to_geodetic(home, np.array(far)))
