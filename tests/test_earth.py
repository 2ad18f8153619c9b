"""WGS-84 constants, radii, gravity and geodetic <-> ECEF against pymap3d and identities."""

import numpy as np
import pymap3d
import pytest

from enrs.scenario import earth

RNG = np.random.default_rng(1)
LAT = np.radians(RNG.uniform(-89.9, 89.9, 200))
LON = np.radians(RNG.uniform(-180.0, 180.0, 200))
H = RNG.uniform(-1000.0, 100000.0, 200)  # ft


def test_constants_are_wgs84_in_feet():
    assert earth.A == pytest.approx(6378137.0 / 0.3048, rel=1e-15)
    assert earth.B * earth.M_PER_FT == pytest.approx(6356752.314245, abs=1e-6)
    assert earth.FT_PER_NMI == pytest.approx(6076.11549, rel=1e-9)


def test_geodetic_to_ecef_matches_pymap3d():
    r = earth.geodetic_to_ecef(LAT, LON, H)
    x, y, z = pymap3d.geodetic2ecef(np.degrees(LAT), np.degrees(LON), H * earth.M_PER_FT)
    np.testing.assert_allclose(r * earth.M_PER_FT, np.stack([x, y, z], -1), atol=1e-6)


def test_ecef_to_geodetic_round_trip_and_pymap3d():
    r = earth.geodetic_to_ecef(LAT, LON, H)
    lat, lon, h = earth.ecef_to_geodetic(r)
    np.testing.assert_allclose(lat, LAT, atol=1e-13)
    np.testing.assert_allclose(np.angle(np.exp(1j * (lon - LON))), 0.0, atol=1e-13)
    np.testing.assert_allclose(h, H, atol=1e-6)  # ft
    la, lo, hh = pymap3d.ecef2geodetic(*(r * earth.M_PER_FT).T)
    np.testing.assert_allclose(np.radians(la), lat, atol=1e-11)
    np.testing.assert_allclose(hh / earth.M_PER_FT, h, atol=1e-4)


def test_radii_are_curvatures_of_the_ellipse():
    # the meridian radius is d(arc)/d(lat): compare with a finite difference of the meridian arc
    lat = np.radians(33.0)
    d = 1e-6
    r1 = earth.geodetic_to_ecef(lat - d, 0.0, 0.0)
    r2 = earth.geodetic_to_ecef(lat + d, 0.0, 0.0)
    rn, re = earth.radii(lat)
    assert np.linalg.norm(r2 - r1) / (2 * d) == pytest.approx(rn, rel=1e-9)
    # prime vertical: parallel circle radius = R_E cos(lat)
    assert np.hypot(*earth.geodetic_to_ecef(lat, 0.0, 0.0)[:2]) == pytest.approx(re * np.cos(lat), rel=1e-14)


def test_normal_gravity_values_and_height_gradient():
    assert earth.normal_gravity(0.0, 0.0) * earth.M_PER_FT == pytest.approx(9.7803253359, rel=1e-12)
    assert earth.normal_gravity(np.pi / 2, 0.0) * earth.M_PER_FT == pytest.approx(9.8321849378, rel=1e-10)
    # free-air gradient about 3.086e-6 1/s^2 (0.3086 mGal/m)
    grad = (earth.normal_gravity(0.6, 100.0) - earth.normal_gravity(0.6, 0.0)) / 100.0
    assert grad == pytest.approx(-3.086e-6, rel=0.01)


def test_gravity_vector_is_along_the_normal():
    r = earth.geodetic_to_ecef(0.7, 0.3, 3000.0)
    g = earth.gravity_ecef(r)
    up = earth.C_ne(0.7, 0.3)[:, 2]
    np.testing.assert_allclose(g / np.linalg.norm(g), -up, atol=1e-15)
    # the second-order height correction agrees with the inverse-square law to first order in h/a
    h = 30000.0
    ratio = earth.normal_gravity(0.7, h) / earth.normal_gravity(0.7, 0.0)
    assert ratio == pytest.approx((earth.A / (earth.A + h)) ** 2, abs=2e-5)


def test_c_ne_orthonormal_and_matches_pymap3d_enu():
    C = earth.C_ne(LAT, LON)
    np.testing.assert_allclose(np.swapaxes(C, -1, -2) @ C, np.broadcast_to(np.eye(3), C.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(C), 1.0, atol=1e-14)
    v = RNG.normal(size=(200, 3))
    e, n, u = pymap3d.ecef2enuv(*v.T, np.degrees(LAT), np.degrees(LON))
    np.testing.assert_allclose(np.einsum("kji,kj->ki", C, v), np.stack([e, n, u], -1), atol=1e-12)


def test_earth_and_transport_rates():
    lat = 0.5
    np.testing.assert_allclose(np.linalg.norm(earth.earth_rate_enu(lat)), earth.OMEGA_E)
    C = earth.C_ne(lat, 1.0)
    np.testing.assert_allclose(C @ earth.earth_rate_enu(lat), [0, 0, earth.OMEGA_E], atol=1e-19)
    # eastward flight: transport rate = dlon/dt about the polar axis
    rn, re = earth.radii(lat)
    w = earth.transport_rate_enu(lat, 0.0, np.array([100.0, 0.0, 0.0]))
    dlon = 100.0 / (re * np.cos(lat))
    np.testing.assert_allclose(C @ w, [0, 0, dlon], rtol=1e-12, atol=1e-19)
