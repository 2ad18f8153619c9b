"""Frames: DCMs, Euler angles, the wander-azimuth true frame and its rates."""

import numpy as np
import pytest

from enrs.scenario import earth, frames

RNG = np.random.default_rng(2)


def test_skew_vee():
    w, x = RNG.normal(size=(2, 10, 3))
    np.testing.assert_allclose(frames.skew(w) @ x[..., None], np.cross(w, x)[..., None], atol=1e-14)
    np.testing.assert_allclose(frames.vee(frames.skew(w)), w)


def test_c_nt_convention():
    a = 0.3
    C = frames.C_nt(a)
    # x_t = cos(a) E + sin(a) N: its ENU components are the first row of C_nt
    np.testing.assert_allclose(C[0], [np.cos(a), np.sin(a), 0.0])
    np.testing.assert_allclose(C[1], [-np.sin(a), np.cos(a), 0.0])
    np.testing.assert_allclose(C @ [np.cos(a), np.sin(a), 0.0], [1.0, 0.0, 0.0], atol=1e-15)


def test_c_te_orthonormal_z_is_ellipsoid_normal():
    lat, lon, a = RNG.uniform(-1.5, 1.5, 50), RNG.uniform(-3, 3, 50), RNG.uniform(-3, 3, 50)
    C = frames.C_te(lat, lon, a)
    np.testing.assert_allclose(np.swapaxes(C, -1, -2) @ C, np.broadcast_to(np.eye(3), C.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(C), 1.0)
    # z axis = outward normal: the gradient of the ellipsoid function x^2/a^2 + y^2/a^2 + z^2/b^2
    r = earth.geodetic_to_ecef(lat, lon, 0.0)
    grad = r / np.array([earth.A**2, earth.A**2, earth.B**2])
    np.testing.assert_allclose(C[..., :, 2], grad / np.linalg.norm(grad, axis=-1, keepdims=True), atol=1e-14)


def test_euler_round_trip_and_axes():
    roll, pitch, heading = RNG.uniform(-3, 3, 100), RNG.uniform(-1.5, 1.5, 100), RNG.uniform(0, 6.28, 100)
    C = frames.C_bn_from_euler(roll, pitch, heading)
    r2, p2, h2 = frames.euler_from_C_bn(C)
    np.testing.assert_allclose(frames.C_bn_from_euler(r2, p2, h2), C, atol=1e-13)
    # heading 90 deg (east), level: nose east, right wing south, z down
    C = frames.C_bn_from_euler(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(C, [[1, 0, 0], [0, -1, 0], [0, 0, -1]], atol=1e-15)
    # pitch up 30 deg heading north: nose has +up component
    C = frames.C_bn_from_euler(0.0, np.radians(30), 0.0)
    np.testing.assert_allclose(C[:, 0], [0, np.cos(np.radians(30)), 0.5], atol=1e-15)
    # right wing down: body y has a negative up component
    assert frames.C_bn_from_euler(0.2, 0.0, 0.0)[2, 1] < 0


def test_true_frame_rates_and_curvature():
    lat, h, a = 0.57, 20000.0, 0.8
    v_n = np.array([500.0, -300.0, 20.0])
    rho, om, wit = frames.true_frame_rates(lat, h, a, v_n)
    assert rho[2] == 0.0
    np.testing.assert_allclose(wit, rho + om)
    # rho_t is the ENU transport rate plus the wander rate about up, rotated into t
    w_en = earth.transport_rate_enu(lat, h, v_n)
    w_et_n = w_en + np.array([0, 0, frames.wander_rate(lat, h, v_n)])
    np.testing.assert_allclose(rho, frames.C_nt(a) @ w_et_n, atol=1e-20)
    np.testing.assert_allclose(om, frames.C_nt(a) @ earth.earth_rate_enu(lat))
    # curvature terms: exact rho from C_RX, C_RY and the torsion term
    v_t = frames.C_nt(a) @ v_n
    crx, cry, tau = frames.curvature_terms(lat, h, a)
    np.testing.assert_allclose(rho[0], tau * v_t[0] - cry * v_t[1], rtol=1e-12)
    np.testing.assert_allclose(rho[1], crx * v_t[0] - tau * v_t[1], rtol=1e-12)
    rn, re = earth.radii(lat)
    assert abs(tau) < earth.E2 / rn
    # alpha = 0: C_RX = 1/(R_E+h) (east), C_RY = 1/(R_N+h) (north)
    crx0, cry0, tau0 = frames.curvature_terms(lat, h, 0.0)
    assert crx0 == pytest.approx(1 / (re + h)) and cry0 == pytest.approx(1 / (rn + h)) and tau0 == 0.0


def test_ecef_velocity_via_true_frame():
    lat, lon, a = 0.6, -1.85, 0.4
    v_n = np.array([100.0, 200.0, -5.0])
    v_t = frames.C_nt(a) @ v_n
    np.testing.assert_allclose(frames.C_te(lat, lon, a) @ v_t, earth.C_ne(lat, lon) @ v_n, atol=1e-12)
