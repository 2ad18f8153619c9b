"""Tests of the LN-93 error-state model (enrs.models.ln93): registry, F/Q terms, parameters,
discretization along a trajectory and the 93- vs 41-state order reduction."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.linalg import expm

from enrs.engine.covariance import covariance_history
from enrs.engine.discretize import discretize_along, step_indices, van_loan
from enrs.engine.threads import blas_threads
from enrs.models import ln93 as L
from enrs.models import ln93_core as core
from enrs.scenario import earth, frames

# ---------------------------------------------------------------------------
# A synthetic fighter-like trajectory with the contract's field names
# ---------------------------------------------------------------------------


def synthetic_trajectory(T=600.0, dt=1.0, lat0=32.85, lon0=-106.1, h0=15000.0, V=700.0, seed=0,
                         still=False, name="synthetic"):
    """Turns, climbs and dives (or a parked vehicle with ``still``); kinematics consistent to O(dt^2)."""
    t = np.arange(0.0, T + dt / 2, dt)
    n = len(t)
    rng = np.random.default_rng(seed)
    if still:
        psi_dot = np.zeros(n)
        gam = np.zeros(n)
        speed = np.zeros(n)
    else:
        ph = rng.uniform(0, 2 * np.pi, 3)
        psi_dot = 0.05 * np.sin(2 * np.pi * t / 300.0 + ph[0]) * (np.sin(2 * np.pi * t / 1100.0 + ph[1]) > 0)
        gam = 0.08 * np.sin(2 * np.pi * t / 420.0 + ph[2])
        speed = V + 50.0 * np.sin(2 * np.pi * t / 900.0)
    psi = 0.3 + np.cumsum(psi_dot) * dt
    v_enu = np.stack([speed * np.sin(psi) * np.cos(gam), speed * np.cos(psi) * np.cos(gam),
                      speed * np.sin(gam)], -1)
    lat = np.empty(n)
    lon = np.empty(n)
    h = np.empty(n)
    alpha = np.empty(n)
    lat[0], lon[0], h[0], alpha[0] = np.radians(lat0), np.radians(lon0), h0, 0.0
    for i in range(n - 1):
        rn, re = earth.radii(lat[i])
        dlat = v_enu[i, 1] / (rn + h[i])
        dlon = v_enu[i, 0] / ((re + h[i]) * np.cos(lat[i]))
        lat[i + 1] = lat[i] + dlat * dt
        lon[i + 1] = lon[i] + dlon * dt
        h[i + 1] = h[i] + v_enu[i, 2] * dt
        alpha[i + 1] = alpha[i] - dlon * np.sin(lat[i]) * dt
    g = earth.normal_gravity(lat, h)
    roll = np.arctan2(speed * psi_dot, g)
    C_bn = frames.C_bn_from_euler(roll, gam, psi)
    C_nt = frames.C_nt(alpha)
    C_bt = C_nt @ C_bn
    rho, Om, w_it = frames.true_frame_rates(lat, h, alpha, v_enu)
    C_RX, C_RY, _ = frames.curvature_terms(lat, h, alpha)
    rho_n = earth.transport_rate_enu(lat, h, v_enu)
    om_n = earth.earth_rate_enu(lat)
    a_n = np.gradient(v_enu, dt, axis=0)
    g_n = np.zeros_like(v_enu)
    g_n[:, 2] = -g
    f_n = a_n + np.cross(2 * om_n + rho_n, v_enu) - g_n
    f_t = np.einsum("kij,kj->ki", C_nt, f_n)
    f_b = np.einsum("kji,kj->ki", C_bt, f_t)
    dC = np.gradient(C_bt, dt, axis=0)
    W = np.swapaxes(C_bt, 1, 2) @ dC
    w_tb_b = 0.5 * np.stack([W[:, 2, 1] - W[:, 1, 2], W[:, 0, 2] - W[:, 2, 0], W[:, 1, 0] - W[:, 0, 1]], -1)
    w_ib_b = np.einsum("kji,kj->ki", C_bt, w_it) + w_tb_b
    v_t = np.einsum("kij,kj->ki", C_nt, v_enu)
    return SimpleNamespace(name=name, t=t, dt=dt, lat=lat, lon=lon, h=h, alpha=alpha, v_enu=v_enu, v_t=v_t,
                           C_bt=C_bt, f_t=f_t, f_b=f_b, w_ib_b=w_ib_b, rho_t=rho, Omega_t=Om, w_it_t=w_it,
                           C_RX=C_RX, C_RY=C_RY, g=g)


@pytest.fixture(scope="module")
def traj():
    return synthetic_trajectory()


@pytest.fixture(scope="module")
def params():
    return L.load_parameters()


# ---------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------


def test_registry_counts_and_partitions():
    assert len(L.INS93) == 93 and len(L.INS72) == 72 and len(L.INS41) == 41 and len(L.INS20) == 20
    assert len(L.MASTER) == 95
    sizes = [sum(L.partition(s.name) == p for s in L.INS93) for p in range(1, 7)]
    assert sizes == [13, 16, 18, 22, 6, 18]  # eq. 3.1 / sec. 3.2
    for s in L.MASTER:
        assert s.name.isascii() and s.name.isidentifier()
    # state numbers follow Tables A.1-A.4
    names = ("dtheta_x", "dh_B", "b_x", "grad_bx", "sigma_3", "grad_xq", "F_zyz")
    assert [L.thesis_number(n) for n in names] == [1, 23, 30, 48, 69, 70, 93]
    assert L.thesis_number("sigma_1") is None


def test_subsets_by_name():
    m = L.MASTER.map_to(L.INS41)
    assert list(np.array(L.MASTER.names)[m]) == list(L.INS41.names)
    assert L.INS41.names[:20] == L.INS20.names
    assert L.INS41.map_to(L.INS20).tolist() == list(range(20))
    # Table A.7 #14-20 and A.8 #21-41 (sec. 3.4): repeatability kept, correlated gyro drift dropped
    assert L.INS41.names[13:20] == ("grad_xc", "grad_yc", "grad_zc", "dg_x", "dg_y", "dg_z", "dh_B")
    assert {"b_x", "b_y", "b_z"} <= set(L.INS41.names)
    assert not {"b_xc", "b_yc", "b_zc"} & set(L.INS41.names)
    assert L.INS41.names[-6:] == ("mu_1", "mu_2", "mu_3", "sigma_1", "sigma_2", "sigma_3")
    # the 72-state INS is the first 72 Litton states with the single baro state
    assert L.INS72.names == L.INS93.names[:72] and "dh_B" in L.INS72
    # the 93 Litton states have no sigma_1/sigma_2; every model is a subset of the master
    assert "sigma_1" not in L.INS93
    for s in (L.INS93, L.INS72, L.INS41, L.INS20):
        L.MASTER.map_to(s)


def test_compliance_names_match_table_b6():
    for t in L.F_TERMS:
        if t.table == "B.6":
            i, j, k = t.col[2:]
            assert f"A_{j}^B" in t.latex and rf"\omega_{{ib_{k}}}" in t.latex
            assert t.latex.startswith(f"C_{{{'xyz'.index(t.row[-1]) + 1}{'xyz'.index(i) + 1}}}")


# ---------------------------------------------------------------------------
# Tables generated from the term lists
# ---------------------------------------------------------------------------


def test_tables_counts_and_unique_elements():
    expect = {"B.2": 43, "B.3": 54, "B.4": 72, "B.5": 18, "B.6": 54, "B.7": 10, "B.8": 6}
    for tab, n in expect.items():
        df = L.dynamics_table(tab)
        assert len(df) == n, tab
        assert df["element"].is_unique, tab
    assert (L.dynamics_table("B.4")["status"] == "added").sum() == 6  # sigma_1, sigma_2 x 3 rows
    assert len(L.noise_table("B.9")) == 6 and len(L.noise_table("B.10")) == 10
    keys = [(t.row, t.col) for t in L.F_TERMS]
    assert len(keys) == len(set(keys))
    # every corrected entry says what was printed
    for t in L.F_TERMS + L.Q_TERMS:
        if t.status in ("corrected", "interpreted"):
            assert t.printed and t.note


# ---------------------------------------------------------------------------
# F: sparsity, F11 block, subsets, physics of the sensor terms
# ---------------------------------------------------------------------------


def test_F_sparsity_equals_tables(traj, params):
    model = L.LN93Model(L.MASTER, params)
    ks = np.array([37, 211, 433])
    F = model.F_history(traj, ks)
    gen = L.MASTER.indices(L.GENERAL_NAMES)
    pattern = np.zeros(F.shape[1:], dtype=bool)
    for t in L.F_TERMS:
        pattern[L.MASTER.index(t.row), L.MASTER.index(t.col)] = True
    pattern[np.ix_(gen, gen)] = False
    nonzero = np.any(F != 0, axis=0)
    nonzero[np.ix_(gen, gen)] = False
    assert np.array_equal(nonzero, pattern)
    # F11 block is ln93_core.F11 (Table B.1); partitions 3, 4, 6 have no dynamics (eq. 3.2)
    for m, k in enumerate(ks):
        np.testing.assert_array_equal(F[m][np.ix_(gen, gen)], core.F11(traj, int(k), model.vc))
    for name in L.MASTER.names:
        if L.partition(name) in (3, 4, 6):
            assert not F[:, L.MASTER.index(name), :].any()
    # single-sample F equals the vectorized history
    np.testing.assert_array_equal(model.F(traj, 211), F[1])


def test_reduced_models_keep_exact_subblock(traj, params):
    full = L.LN93Model(L.MASTER, params)
    ks = np.array([5, 300])
    Ff = full.F_history(traj, ks)
    for sub in (L.INS93, L.INS72, L.INS41, L.INS20):
        m = L.LN93Model(sub, params, full.vc)
        idx = L.MASTER.map_to(sub)
        np.testing.assert_array_equal(m.F_history(traj, ks), Ff[:, idx[:, None], idx[None, :]])
        np.testing.assert_array_equal(m.Qc(), full.Qc()[np.ix_(idx, idx)])
        np.testing.assert_array_equal(m.P0(), full.P0()[np.ix_(idx, idx)])
        assert m.time_invariant is False


def _axis_error(axis, about, angle, vec, sign):
    """Error of a sensor whose axis e_i is rotated by ``angle`` about e_j: angle * vec . (e_j x e_i)."""
    e = np.eye(3)
    return sign * angle * vec @ np.cross(e[about], e[axis])


def test_sensor_terms_match_error_model(traj, params):
    """The velocity/tilt rows of F times random sensor errors equal C_bt times the body-frame sensor
    error computed independently from each state's definition (Tables A.2-A.4)."""
    model = L.LN93Model(L.MASTER, params)
    rng = np.random.default_rng(3)
    x = rng.normal(size=len(L.MASTER))
    gen = L.MASTER.indices(L.GENERAL_NAMES)
    x[gen] = 0.0
    v = dict(zip(L.MASTER.names, x, strict=True))
    for k in (50, 250, 480):
        F = model.F(traj, k)
        dx = F @ x
        C, A, w, t = traj.C_bt[k], traj.f_b[k], traj.w_ib_b[k], traj.t[k] - traj.t[0]
        # accelerometers: bias, scale factor, asymmetry, second order, misalignment (right-hand rotation)
        acc = np.zeros(3)
        for i, a in enumerate("xyz"):
            acc[i] = (v[f"grad_b{a}"] + v[f"grad_{a}c"] + v[f"grad_{a}q"] + v[f"grad_{a}t"] * t
                      + v[f"SA_{a}"] * A[i] + v[f"SQA_{a}"] * abs(A[i]) + v[f"f_{a}{a}"] * A[i] ** 2)
            for j, b in enumerate("xyz"):
                if j != i:
                    acc[i] += v[f"f_{a}{b}"] * A[i] * A[j]
        for name, i, j in (("mu_1", 0, 2), ("mu_2", 1, 2), ("mu_3", 2, 1), ("sigma_3", 2, 0),
                           ("sigma_1", 0, 1), ("sigma_2", 1, 0)):
            acc[i] += _axis_error(i, j, v[name], A, +1.0)
        dg = np.array([v["dg_x"], v["dg_y"], v["dg_z"]])
        idx_v = L.MASTER.indices(["dV_x", "dV_y", "dV_z"])
        baro = np.array([0.0, 0.0, core.baro_coupling(model.vc)["dV_z"] * v["dh_B"]])
        np.testing.assert_allclose(dx[idx_v], C @ acc + dg + baro, rtol=1e-12, atol=1e-12)
        # gyros: bias, scale factor, asymmetry (half), non-linearity, misalignment (printed sign
        # convention: minus the right-hand rotation), compliance F_ijk A_j w_k
        gyr = np.zeros(3)
        for i, a in enumerate("xyz"):
            gyr[i] = (v[f"b_{a}"] + v[f"b_{a}c"] + v[f"b_{a}q"] + v[f"b_{a}t"] * t + v[f"Sg_{a}"] * w[i]
                      + 0.5 * v[f"SQb_{a}"] * abs(w[i]) + v[f"D_{a * 3}"] * w[i] ** 2)
        for name, i, j in (("chi_1", 0, 1), ("chi_2", 1, 0), ("chi_3", 2, 0), ("nu_1", 0, 2), ("nu_2", 1, 2),
                           ("nu_3", 2, 1)):
            gyr[i] += _axis_error(i, j, v[name], w, -1.0)
        for c in L._COMPLIANCE:
            i, j, kk = ("xyz".index(ch) for ch in c)
            gyr[i] += v[f"F_{c}"] * A[j] * w[kk]
        idx_p = L.MASTER.indices(["phi_x", "phi_y", "phi_z"])
        np.testing.assert_allclose(dx[idx_p], C @ gyr, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------
# Q, P0 and parameters
# ---------------------------------------------------------------------------


def test_Q_per_tables_b9_b10(params):
    m = L.LN93Model(L.MASTER, params)
    Q = m.Qc()
    i = L.MASTER.index
    assert Q[i("phi_y"), i("phi_y")] == pytest.approx((0.002 * math.pi / 180 / 60) ** 2)
    for n in L.MARKOV_NAMES[:10]:
        assert Q[i(n), i(n)] == pytest.approx(2 * params.beta[n] * params.sigma[n] ** 2)
    for n in L.MARKOV_NAMES[10:]:  # thermal transients: no driving noise (no Q55 in Appendix B)
        assert Q[i(n), i(n)] == 0.0
    nz = {(r, c) for r, c in zip(*np.nonzero(Q), strict=True)}
    assert nz == {(i(t.row), i(t.col)) for t in L.Q_TERMS}
    assert np.allclose(np.diag(m.P0()), [params.initial_sigma(s) ** 2 for s in L.MASTER.names])


def test_parameter_values_converted(params):
    assert params.initial_sigma("b_x") == pytest.approx(0.005 * math.pi / 180 / 3600)
    assert params.initial_sigma("grad_bx") == pytest.approx(25e-6 * earth.G0)
    assert params.initial_sigma("phi_z") == pytest.approx(60 / earth.ARCSEC_PER_RAD)
    assert params.beta["dh_B"] == pytest.approx(1 / 600)


def test_baro_time_constant_consistent_with_vertical_channel(params):
    vc = core.load_vertical_channel()
    # Table B.2 (13,23) = k4/600 is k4 * beta of the baro Markov state
    assert params.beta["dh_B"] == pytest.approx(1.0 / vc.tau_baro_rate_s)


def _write(tmp_path, body):
    header = "name,quantity,value,unit,source\n"
    src = L.DEFAULT_PARAMETERS.read_text().splitlines()
    rows = [ln for ln in src if ln and not ln.startswith("#")][1:]
    p = tmp_path / "p.csv"
    p.write_text(header + "\n".join(body(rows)) + "\n")
    return p


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda rows: rows + ["bogus_state,sigma0,1,rad,x"], "bogus_state"),
        (lambda rows: [r.replace("b_x,sigma0,0.005", "b_x,sigma0,-0.005") for r in rows], "-0.005"),
        (lambda rows: [r.replace("b_x,sigma0,0.005,deg/hr", "b_x,sigma0,0.005,arcsec") for r in rows], "b_x"),
        (lambda rows: [r for r in rows if not r.startswith("SA_y,")], "SA_y"),
        (lambda rows: [r.replace("dh_B,tau,600", "dh_B,tau,0") for r in rows], "dh_B"),
        (lambda rows: rows + [rows[-1]], "duplicate"),
        (lambda rows: [r.replace("dh,sigma0,10,ft", "dh,sigma0,ten,ft") for r in rows], "ten"),
        (lambda rows: [r.replace("eta_bx,white,0.002,deg/sqrt(hr)", "eta_bx,white,0.002,furlong")
                       for r in rows], "furlong"),
    ],
)
def test_parameter_file_validation(tmp_path, mutate, match):
    with pytest.raises(ValueError, match=match):
        L.load_parameters(_write(tmp_path, mutate))


def test_initial_sigmas_share_the_discretization_and_the_dynamics_change_it(traj, params, tmp_path):
    """with_sigma0 (a sensitivity case's initial sigmas) changes P0 only: F and Qc are the
    original's to the bit, and so is the key its discretization is cached under, so the case
    reuses the original's Phi and Qd instead of computing them again (as does a TunedModel
    scaling P0 only). A parameter F reads (a Markov time constant) or a Qc tuning changes the key."""
    from enrs.engine import discretize as D

    base = L.LN93Model(L.INS41, params)
    names = [n for n in L.INS41.names if n in params.sigma0]
    case = L.LN93Model(L.INS41, params.with_sigma0({n: 3.0 * params.sigma0[n] for n in names}), base.vc)
    assert case.params.digest != params.digest and not np.array_equal(case.P0(), base.P0())
    ks = np.arange(0, len(traj.t), 97)
    assert np.array_equal(case.F_history(traj, ks), base.F_history(traj, ks))
    assert np.array_equal(case.Qc(), base.Qc())
    assert case.cache_key() == base.cache_key()
    # a block tuned in P0 only (or not at all) is the base's F and Qc: the same key; a Qc tuning is not
    from enrs.engine import TunedModel

    in_p0 = TunedModel(case, P0_scale=(("dh", 4.0),))
    assert in_p0.cache_key() == base.cache_key() and np.array_equal(in_p0.Qc(), base.Qc())
    assert TunedModel(base, Q_add=(("dh_B", 1e-12),)).cache_key() != base.cache_key()
    D.clear_cache()
    first = discretize_along(base, traj, 2.0, steps=64)
    for other in (case, in_p0):
        assert discretize_along(other, traj, 2.0, steps=64)[0] is first[0]  # the cached stack, not a new one
    slower = L.load_parameters(_write(tmp_path, lambda rows: [r.replace("dg_x,tau,200", "dg_x,tau,400")
                                                               for r in rows]))
    changed = L.LN93Model(L.INS41, slower, base.vc)
    assert not np.array_equal(changed.F_history(traj, ks), base.F_history(traj, ks))
    assert changed.cache_key() != base.cache_key()


def test_unknown_state_in_model_rejected(params):
    from enrs.models.states import State, StateSet

    bad = StateSet("bad", (State("not_a_state", "x", "-", "x"),))
    with pytest.raises(KeyError, match="not_a_state"):
        L.LN93Model(bad, params)


# ---------------------------------------------------------------------------
# Discretization along the trajectory
# ---------------------------------------------------------------------------


def test_discretize_along_matches_van_loan(traj, params):
    with blas_threads(1):  # small matrices: far faster on one thread of a shared machine
        _check_discretize_along(traj, params)


def test_discretize_along_computes_a_prefix_and_extends_it_to_the_bit(traj, params, tmp_path, monkeypatch):
    """A span of 100 steps computes the two leading chunks only; a later call for every step computes
    the rest, in memory and on disk, and both equal the whole computed at once, bit for bit."""
    from enrs.engine import discretize as D

    m = L.LN93Model(L.INS41, params)
    whole = discretize_along(m, traj, 2.0, cache=False, chunk=64)
    K = len(step_indices(traj, 2.0))
    computed = []
    real_chunk = D._chunk

    def counting(*args):
        computed.append(args[-1])
        return real_chunk(*args)

    monkeypatch.setattr(D, "_chunk", counting)
    monkeypatch.setattr(D, "_DISK", dict(D._DISK))  # this process's choice comes back afterwards
    for disk in (None, tmp_path / "disc"):
        D.clear_cache()
        D.set_disk_cache(disk, "test-salt")
        try:
            computed.clear()
            Phi, Qd = discretize_along(m, traj, 2.0, chunk=64, steps=100)
            assert len(Phi) == 128 and computed == [0, 64], computed  # whole chunks, no more
            assert np.array_equal(Phi, whole[0][:128]) and np.array_equal(Qd, whole[1][:128])
            assert discretize_along(m, traj, 2.0, chunk=64, steps=128)[0] is Phi  # held: nothing computed
            computed.clear()
            Phi2, Qd2 = discretize_along(m, traj, 2.0, chunk=64)
            assert computed == list(range(128, K, 64)), computed  # only what the prefix lacked
            assert np.array_equal(Phi2, whole[0]) and np.array_equal(Qd2, whole[1])
            if disk is not None:  # a new process finds the whole stack on disk and computes nothing
                D.clear_cache()
                computed.clear()
                Phi3, _ = discretize_along(m, traj, 2.0, chunk=64, steps=10)
                assert computed == [] and len(Phi3) == K and np.array_equal(Phi3, whole[0])
        finally:
            D.clear_cache()
    with pytest.raises(ValueError, match="steps must be a non-negative integer"):
        discretize_along(m, traj, 2.0, steps=-1)


def test_discretization_and_its_square_root_over_two_workers_give_the_same_bits(traj, params, monkeypatch):
    from enrs.engine import discretize as D
    from enrs.engine.problem import psd_sqrt

    monkeypatch.setattr(D, "_spare_cores", lambda w: w)  # fork even on a busy machine
    m = L.LN93Model(L.INS41, params)
    one = discretize_along(m, traj, 2.0, cache=False, chunk=64)
    two = discretize_along(m, traj, 2.0, cache=False, chunk=64, workers=2)
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])
    D.clear_cache()
    Phi, Qd = discretize_along(m, traj, 2.0, chunk=64)
    S = D.sqrt_along(Qd, 3, 50, workers=2)
    assert np.array_equal(S, psd_sqrt(Qd[3:53]))
    D.clear_cache()


def _check_discretize_along(traj, params):
    m = L.LN93Model(L.INS93, params)
    Phi, Qd = discretize_along(m, traj, 10.0, cache=False, hold="start")
    ks = step_indices(traj, 10.0)
    assert Phi.shape == (len(ks), 93, 93)
    # atol 1e-11: on an AMD EPYC (AVX2) the reference's 186x186 exponential differs by 1.1-3.9e-12
    # on one small element, by OpenBLAS kernel; the start-hold Phi differs from the mean one by 1e5
    for j in (0, 17, len(ks) - 1):
        P_ref, _ = van_loan(m.F(traj, int(ks[j])), m.Qc(), 10.0)
        np.testing.assert_allclose(Phi[j], P_ref, rtol=1e-9, atol=1e-11)
    # hold="mean": F is the trapezoidal mean over the step's samples
    Phi_m, _ = discretize_along(m, traj, 10.0, cache=False)
    w = np.r_[0.5, np.ones(9), 0.5] / 10.0
    Fm = np.einsum("s,sij->ij", w, m.F_history(traj, ks[17] + np.arange(11)))
    np.testing.assert_allclose(Phi_m[17], van_loan(Fm, m.Qc(), 10.0)[0], rtol=1e-9, atol=1e-11)
    # Qd against direct quadrature of int Phi(s) Qc Phi(s)^T ds (the full 186x186 van Loan
    # exponential loses ~1e-5 relative accuracy on some elements here; the structured one does not)
    s = np.linspace(0.0, 10.0, 201)
    E = expm(m.F(traj, int(ks[17]))[None] * s[:, None, None])
    Q_ref = simpson(E @ m.Qc() @ np.swapaxes(E, 1, 2), x=s, axis=0)
    d = np.diag(Q_ref)
    # 1e-6 of each element's scale, beside an absolute floor for the elements that are zero by
    # structure: there the quadrature's round-off (1.5e-18 on an AMD EPYC, by OpenBLAS kernel)
    # is the whole difference, and a relative test of it would test the rounding
    err = np.abs(Qd[17] - Q_ref)
    scale = np.sqrt(np.outer(d, d))
    assert np.all(err <= 1e-6 * scale + 1e-14 * d.max()), (err / scale).max()
    # cached and read-only
    a = discretize_along(m, traj, 10.0)
    assert discretize_along(m, traj, 10.0)[0] is a[0] and not a[0].flags.writeable
    with pytest.raises(ValueError, match="3.3"):
        step_indices(traj, 3.3)


def _propagate(Phi, Qd, P0, every=1):
    P = P0.copy()
    out = [P]
    for j in range(len(Phi)):
        P = Phi[j] @ P @ Phi[j].T + Qd[j]
        if (j + 1) % every == 0:
            out.append(P)
    return np.array(out)


def test_markov_stationary_variance_independent_of_step(params):
    """From P0 = 0, a Markov state reaches sigma^2 whatever the step; the coupled block agrees too
    (a parked vehicle: F constant, so the discretization is exact for any step)."""
    tr = synthetic_trajectory(T=2400.0, dt=1.0, still=True, name="parked")
    m = L.LN93Model(L.INS20, params)
    P0 = np.zeros((20, 20))
    res = {}
    for dt in (1.0, 10.0):
        Phi, Qd = discretize_along(m, tr, dt, cache=False)
        res[dt] = _propagate(Phi, Qd, P0, every=int(600 / dt))  # every 600 s
    for n in ("grad_xc", "dg_z", "dh_B"):
        i = L.INS20.index(n)
        for dt in (1.0, 10.0):  # 2400 s >= 4 tau: within 1 - exp(-8) of sigma^2
            assert res[dt][-1][i, i] == pytest.approx(params.sigma[n] ** 2, rel=1e-3)
        np.testing.assert_allclose(res[1.0][:, i, i], res[10.0][:, i, i], rtol=1e-9)
    sel = L.INS20.indices(["dtheta_x", "phi_x", "dV_x", "dh", "phi_z"])
    np.testing.assert_allclose(res[1.0][:, sel, sel], res[10.0][:, sel, sel], rtol=1e-6)


def test_manoeuvring_covariance_independent_of_step(traj, params):
    """With F averaged over each step, 10 s steps reproduce 1 s steps through the manoeuvres."""
    m = L.LN93Model(L.INS41, params)
    res = {}
    for dt in (1.0, 10.0):
        Phi, Qd = discretize_along(m, traj, dt, cache=False)
        res[dt] = _propagate(Phi, Qd, m.P0(), every=int(100 / dt))
    sel = L.INS41.indices(["dtheta_x", "dtheta_y", "phi_x", "phi_y", "phi_z", "dV_x", "dV_y", "dh"])
    s1 = np.sqrt(np.diagonal(res[1.0], axis1=1, axis2=2)[:, sel])
    s10 = np.sqrt(np.diagonal(res[10.0], axis1=1, axis2=2)[:, sel])
    np.testing.assert_allclose(s10, s1, rtol=0.01)


# ---------------------------------------------------------------------------
# Order reduction: 93-state truth vs 41-state truth (thesis sec. 3.4, 6.1.1.1)
# ---------------------------------------------------------------------------


def test_41_state_covariance_bounded_by_93(params):
    """Dropped states are independent error sources feeding the general states one way, so on the
    general block P_93 - P_41 is positive semidefinite. Prints the relative sigma differences."""
    tr = synthetic_trajectory(T=1800.0, dt=1.0, seed=1)
    m93 = L.LN93Model(L.INS93, params)
    m41 = L.LN93Model(L.INS41, params, m93.vc)
    out = {}
    for m in (m93, m41):
        Phi, Qd = discretize_along(m, tr, 10.0, cache=False)
        out[m.states.label] = _propagate(Phi, Qd, m.P0(), every=18)
    g93 = L.INS93.indices(L.GENERAL_NAMES)
    g41 = L.INS41.indices(L.GENERAL_NAMES)
    for P93, P41 in zip(out["INS93"], out["INS41"], strict=True):
        D = P93[np.ix_(g93, g93)] - P41[np.ix_(g41, g41)]
        scale = np.sqrt(np.outer(np.diag(P93)[g93], np.diag(P93)[g93])) + 1e-300
        assert np.linalg.eigvalsh(D / scale).min() > -1e-8
    s93 = np.sqrt(np.diagonal(out["INS93"][-1])[g93])
    s41 = np.sqrt(np.diagonal(out["INS41"][-1])[g41])
    rel = dict(zip(L.GENERAL_NAMES[:9], (1 - s41[:9] / s93[:9]).round(4), strict=True))
    print("\n1 - sigma41/sigma93 at 30 min (synthetic profile):", rel)


def test_discretize_composite_equals_blocks(traj, params):
    """A block-diagonal composite (INS + a constant aiding block) discretizes block by block."""
    from enrs.models.base import CompositeModel, ConstantModel
    from enrs.models.states import State, StateSet

    ins = L.LN93Model(L.INS20, params)
    clk = StateSet("clk", (State("clk_b", "b", "ft", "bias"), State("clk_d", "d", "ft/s", "drift")))
    aid = ConstantModel(clk, np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([0.0, 1e-4]), np.diag([1e4, 1.0]))
    comp = CompositeModel("ins+clk", (ins, aid))
    Phi, Qd = discretize_along(comp, traj, 10.0, cache=False)
    Pi, Qi = discretize_along(ins, traj, 10.0, cache=False)
    sl_i, sl_a = comp.block_slices()
    np.testing.assert_allclose(Phi[:, sl_i, sl_i], Pi, rtol=1e-8, atol=1e-10)  # other expm grouping
    expect = np.broadcast_to([[1.0, 10.0], [0.0, 1.0]], (len(Phi), 2, 2))
    np.testing.assert_allclose(Phi[:, sl_a, sl_a], expect)
    np.testing.assert_allclose(Qd[:, sl_a, sl_a][0], 1e-4 * np.array([[1000 / 3, 50.0], [50.0, 10.0]]))
    assert not Phi[:, sl_i, sl_a].any() and not Qd[:, sl_a, sl_i].any()


def test_93_vs_41_on_fighter_profile(params):
    """Same comparison on the scenario's 2 h fighter profile (covariance, 20 s steps); prints the numbers
    reported in docs/notes/ins.md (there at 10 s steps)."""
    from enrs.scenario import profiles

    tr = profiles.build_profile("fighter", dt=1.0)
    res = {}
    for S in (L.INS93, L.INS41):
        m = L.LN93Model(S, params)
        t, P = covariance_history(m, tr, 20.0, every=30)
        res[S.label] = P
        cep = L.horizontal_cep_ft(P, S) / earth.FT_PER_NMI
        print(f"\n{S.label}: horizontal CEP {cep[len(cep) // 2]:.3f} nmi at 1 h, {cep[-1]:.3f} nmi at 2 h")
    g93 = L.INS93.indices(L.GENERAL_NAMES)
    g41 = L.INS41.indices(L.GENERAL_NAMES)
    for P93, P41 in zip(res["INS93"], res["INS41"], strict=True):
        D = P93[np.ix_(g93, g93)] - P41[np.ix_(g41, g41)]
        d = np.diag(P93)[g93]
        assert np.linalg.eigvalsh(D / (np.sqrt(np.outer(d, d)) + 1e-300)).min() > -1e-8
    s93 = np.sqrt(np.diag(res["INS93"][-1])[g93][:9])
    s41 = np.sqrt(np.diag(res["INS41"][-1])[g41][:9])
    rel = dict(zip(L.GENERAL_NAMES[:9], (1 - s41 / s93).round(3), strict=True))
    print("1 - sigma41/sigma93 at 2 h:", rel)
