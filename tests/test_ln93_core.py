"""F11 (Table B.1, corrected): structure, vector form, Schuler/Foucault and the baro loop."""

import numpy as np
import pytest

from enrs.models import ln93_core as lc
from enrs.models.ln93_core import GENERAL_STATES as S
from enrs.scenario import earth, frames

VC = lc.load_vertical_channel()
TH = S.indices(["dtheta_x", "dtheta_y", "dtheta_z"])
PHI = S.indices(["phi_x", "phi_y", "phi_z"])
DV = S.indices(["dV_x", "dV_y", "dV_z"])

# Positions printed in thesis Table B.1 (a fact of the printed table, not a model output).
PRINTED = {
    (1, 3), (1, 8), (2, 3), (2, 7), (3, 1), (3, 2), (4, 2), (4, 3), (4, 5), (4, 6), (4, 8), (5, 1),
    (5, 3), (5, 4), (5, 6), (5, 7), (6, 1), (6, 2), (6, 4), (6, 5), (7, 1), (7, 2), (7, 3), (7, 5),
    (7, 6), (7, 7), (7, 8), (7, 9), (8, 1), (8, 2), (8, 3), (8, 4), (8, 6), (8, 7), (8, 8), (8, 9),
    (9, 1), (9, 2), (9, 3), (9, 4), (9, 5), (9, 7), (9, 8), (9, 10), (9, 11), (9, 12), (9, 13),
    (10, 9), (10, 11), (10, 13), (11, 10), (11, 11), (12, 11), (12, 13), (13, 10), (13, 11), (13, 13),
}


def _random_terms(rng):
    lat, alpha, h = rng.uniform(-1.2, 1.2), rng.uniform(-np.pi, np.pi), rng.uniform(0, 4e4)
    v_enu = rng.normal(0, 600, 3)
    rho, Om, _ = frames.true_frame_rates(lat, h, alpha, v_enu)
    V = frames.C_nt(alpha) @ v_enu
    crx, cry, _ = frames.curvature_terms(lat, h, alpha)
    A = rng.normal(0, 20, 3) + [0, 0, 32.2]
    return rho, Om, V, A, crx, cry, float(earth.normal_gravity(lat, h))


def test_terms_cover_printed_positions_once():
    pos = [(r, c) for r, c, *_ in lc.F11_TERMS]
    assert len(pos) == len(set(pos))
    assert set(pos) == PRINTED
    for r, c, used, printed, note in lc.F11_TERMS:
        assert used and printed and note
        if used.replace(" ", "") != printed.replace(" ", ""):
            assert note.startswith(("corrected", "as printed")), (r, c, used, printed)


def test_matrix_nonzeros_are_exactly_the_terms():
    rng = np.random.default_rng(1)
    F = lc.F11_at(*_random_terms(rng), VC)
    nz = {(i + 1, j + 1) for i, j in zip(*np.nonzero(F), strict=True)}
    assert nz == PRINTED


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_blocks_equal_vector_form_of_error_equations(seed):
    """Independent vector form of the Pinson/Britting phi-angle equations (rho_z = 0)."""
    rho, Om, V, A, crx, cry, g = _random_terms(np.random.default_rng(seed))
    F = lc.F11_at(rho, Om, V, A, crx, cry, g, VC)
    sk = frames.skew
    # d(drho)/d(dV): drho = (-C_RY dV_y, C_RX dV_x, 0)
    Drho = np.array([[0, -cry, 0], [crx, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(F[np.ix_(TH, TH)], -sk(rho), atol=1e-20)
    np.testing.assert_allclose(F[np.ix_(TH, DV)], Drho, atol=1e-20)
    np.testing.assert_allclose(F[np.ix_(PHI, PHI)], -sk(rho + Om), atol=1e-20)
    np.testing.assert_allclose(F[np.ix_(PHI, TH)], sk(Om), atol=1e-20)
    np.testing.assert_allclose(F[np.ix_(PHI, DV)], Drho, atol=1e-20)
    # dV_dot = A x phi - (2 Om + rho) x dV - (2 Om x dtheta + drho) x V
    np.testing.assert_allclose(F[np.ix_(DV, PHI)], sk(A), rtol=1e-14)
    np.testing.assert_allclose(F[np.ix_(DV, TH)], 2 * sk(V) @ sk(Om), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(F[np.ix_(DV, DV)], -sk(2 * Om + rho) + sk(V) @ Drho, rtol=1e-12, atol=1e-18)
    assert F[S.index("dV_z"), S.index("dh")] == pytest.approx(2 * g / earth.A)


def _stationary_F(lat, vc=VC):
    h = 0.0
    rho, Om, _ = frames.true_frame_rates(lat, h, 0.3, np.zeros(3))
    crx, cry, _ = frames.curvature_terms(lat, h, 0.3)
    g = float(earth.normal_gravity(lat, h))
    return lc.F11_at(rho, Om, np.zeros(3), [0, 0, g], crx, cry, g, vc), g, crx, cry


@pytest.mark.parametrize("lat_deg", [0.0, 32.85, 60.0])
def test_schuler_earth_rate_and_foucault_frequencies(lat_deg):
    lat = np.radians(lat_deg)
    F, g, crx, cry = _stationary_F(lat)
    hor = S.indices(["dtheta_x", "dtheta_y", "dtheta_z", "phi_x", "phi_y", "phi_z", "dV_x", "dV_y"])
    w = np.sort(np.abs(np.linalg.eigvals(F[np.ix_(hor, hor)]).imag))
    ws = np.sqrt(g * np.sqrt(crx * cry))  # Schuler, geometric-mean radius
    wf = earth.OMEGA_E * np.sin(lat)
    # Foucault-modulated Schuler pair: sqrt(ws^2 + wf^2) -/+ wf (Britting 1971, sec. 11.4)
    wm = np.hypot(ws, wf)
    expected = np.sort([0, 0, earth.OMEGA_E, earth.OMEGA_E, wm - wf, wm - wf, wm + wf, wm + wf])
    # the ellipsoid splits the two Schuler pendulums by g |C_RX - C_RY| / (2 ws) (< 0.4 %)
    split = 0.5 * g * abs(crx - cry) / ws
    np.testing.assert_allclose(w, expected, atol=split + 2e-8)
    assert 2 * np.pi / ws / 60 == pytest.approx(84.4, abs=0.3)
    # no growing mode in the stationary horizontal channel
    assert np.max(np.linalg.eigvals(F[np.ix_(hor, hor)]).real) < 1e-9


def _loop_eigs(vc):
    F, *_ = _stationary_F(np.radians(32.85), vc)
    v = S.indices(["dV_z", "dh", "dh_L", "dS3", "dS4"])
    return np.linalg.eigvals(F[np.ix_(v, v)])


def test_vertical_loop_stable_with_order_100s_time_constants():
    lam = _loop_eigs(VC)
    assert np.all(lam.real < 0)
    slow = sorted(-1.0 / lam.real)[-1]
    print("vertical loop eigenvalues", np.sort_complex(lam), "slowest time constant", slow)
    assert 50.0 < slow < 300.0
    # three slow poles (the baro loop), two fast ones (lag and baro-rate filter, ~1 s)
    assert np.sum(np.abs(lam) < 0.05) == 3 and np.sum(np.abs(lam) > 0.5) == 2


def test_vertical_loop_reduces_to_third_order_loop():
    """k4 = 0, tau_L -> 0: s^3 + k1 s^2 + (k2 - 2g/a) s + k3 (MagNav's triple pole at -0.01)."""
    vc = lc.VerticalChannel(VC.k1, VC.k2, VC.k3, 0.0, tau_lag_s=1e-4)
    lam = _loop_eigs(vc)
    slow = np.sort_complex(lam[np.abs(lam) < 0.1])
    g = float(earth.normal_gravity(np.radians(32.85), 0.0))
    ref = np.sort_complex(np.roots([1, VC.k1, VC.k2 - 2 * g / earth.A, VC.k3]))
    np.testing.assert_allclose(slow, ref, atol=1e-5)


def test_unaided_vertical_channel_diverges():
    vc = lc.VerticalChannel(1e-12, 1e-12, 1e-12, 0.0)
    lam = _loop_eigs(vc)
    tau = 1.0 / lam.real.max()
    assert 500 < tau < 650  # sqrt(a / 2g) ~ 570 s (Widnall & Sinha's ~10 min)


def test_baro_column_is_minus_the_loop_error_column():
    """e = dh_L - dS4 - dh_B: the baro column of rows 9, 10, 12 is minus the dh_L column."""
    F, *_ = _stationary_F(0.5)
    col = lc.baro_coupling(VC)
    for name in ("dV_z", "dh", "dS3"):
        assert col[name] == pytest.approx(-F[S.index(name), S.index("dh_L")])
    assert col["dS4"] == pytest.approx(VC.k4 / 600.0)


def test_F11_reads_trajectory_fields():
    rho, Om, V, A, crx, cry, g = _random_terms(np.random.default_rng(5))

    class T:
        pass

    tr = T()
    tr.t = np.arange(2.0)
    tr.rho_t, tr.Omega_t, tr.v_t, tr.f_t = (np.array([x, x]) for x in (rho, Om, V, A))
    tr.C_RX, tr.C_RY, tr.g = np.array([crx] * 2), np.array([cry] * 2), np.array([g] * 2)
    np.testing.assert_array_equal(lc.F11(tr, 1, VC), lc.F11_at(rho, Om, V, A, crx, cry, g, VC))
    np.testing.assert_array_equal(lc.F11_series(tr, VC)[0], lc.F11(tr, 0, VC))
    with pytest.raises(IndexError, match="k=5"):
        lc.F11(tr, 5, VC)


def test_loader_rejects_bad_files(tmp_path):
    good = (lc._DATA).read_text()
    p = tmp_path / "vc.yaml"
    p.write_text(good.replace("value: 3.0e-2", "value: -3.0e-2"))
    with pytest.raises(ValueError, match="k1"):
        lc.load_vertical_channel(p)
    p.write_text(good + "\nk9:\n  value: 1\n  source: x\n")
    with pytest.raises(ValueError, match="k9"):
        lc.load_vertical_channel(p)
    p.write_text(good.replace("value: 0.1", "value: abc"))
    with pytest.raises(ValueError, match="k4"):
        lc.load_vertical_channel(p)
    with pytest.raises(FileNotFoundError, match="nope"):
        lc.load_vertical_channel(tmp_path / "nope.yaml")
    assert dict(VC.sources)["k1"].startswith("MagNav")
