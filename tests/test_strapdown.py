"""Nonlinear strapdown INS against the linear general-error model F11 (Table B.1, corrected).

a. linear propagation of states 1-13 (+ constant sensor biases) vs. the nonlinear INS over
   2 h of fighter-like maneuvering and over the scenario's whole 2-hour fighter profile;
b. (in test_ln93_core.py) Schuler / Earth-rate / Foucault eigenvalues;
c. every entry of F11 vs. a finite-difference linearization of the nonlinear error dynamics
   on turning, climbing and diving flight, and each printed misprint is detected;
d. the compiled strapdown integration (which a. uses) against the numpy reference loop.
"""

import numpy as np
import pytest
from scipy.linalg import expm

from enrs.engine.threads import blas_threads
from enrs.models import ln93_core as lc
from enrs.models import strapdown as sd
from enrs.models.ln93_core import GENERAL_STATES as S
from enrs.scenario import earth, frames

VC = lc.load_vertical_channel()
PHI = S.indices(["phi_x", "phi_y", "phi_z"])
DV = S.indices(["dV_x", "dV_y", "dV_z"])

# initial errors (about 10 ft, 10-40 arcsec, 0.1 ft/s, 10 ft; the lagged altitude in its steady state)
# and LN-93-class biases
X_INIT = dict(dtheta_x=1e-6, dtheta_y=-2e-6, dtheta_z=3e-6, phi_x=5e-5, phi_y=-4e-5, phi_z=2e-4,
              dV_x=0.1, dV_y=-0.05, dV_z=0.02, dh=10.0, dh_L=10.0)
GYRO = np.array([4.8e-8, -3.0e-8, 6.0e-8])  # ~0.01 deg/h
ACCEL = np.array([1.6e-3, -1.0e-3, 2.0e-3])  # ~50 micro-g


def _x0():
    x = np.zeros(len(S))
    for k, v in X_INIT.items():
        x[S.index(k)] = v
    return x


def _start(lat_deg, lon_deg, h, v_enu, rph, alpha=0.0):
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    Cne = earth.C_ne(lat, lon)
    Cbn = frames.C_bn_from_euler(*rph)
    return sd.pack_state(earth.geodetic_to_ecef(lat, lon, h), Cne @ np.asarray(v_enu, float), Cne @ Cbn,
                         alpha, h)


def _fighter_like():
    """2 h of turns (up to 0.05 rad/s, 3 g), climbs/dives (+-80 ft/s) and Mach 0.7-1.7 speed changes."""

    def turn(t):
        p = t % 1500.0
        if not 300 < p < 500:
            return 0.0
        return 0.05 * np.sin(np.pi * (p - 300) / 200) ** 2 * np.sign(np.sin(t / 1500))

    return sd.maneuver_sensors(turn, lambda t: 5.0 * np.sin(2 * np.pi * t / 900),
                               lambda t: 80.0 * np.sin(2 * np.pi * t / 1100))


def _linear(tr, x0, gyro, accel, n=None):
    """x_dot = F11 x + [-C_bt b_g; C_bt b_a] (biases measured-minus-true), Phi = expm per sample."""
    n = len(tr.t) if n is None else n
    F = lc.F11_series(tr, VC, np.arange(n))
    m = len(S)
    Fa = np.zeros((n - 1, m + 6, m + 6))
    Fa[:, :m, :m] = 0.5 * (F[:-1] + F[1:])
    Cbt = 0.5 * (tr.C_bt[: n - 1] + tr.C_bt[1:n])
    Fa[:, np.array(PHI)[:, None], np.arange(13, 16)] = -Cbt  # drifts opposite to a measured-rate error
    Fa[:, np.array(DV)[:, None], np.arange(16, 19)] = Cbt
    # one call on the stack: the same per-matrix expm, without 7200 Python-level calls; one BLAS
    # thread (19 x 19 matrices: threading them made this 2-20 s instead of 0.3 s on 2 shared cores)
    with blas_threads(1):
        Phi = expm(Fa * np.diff(tr.t[:n])[:, None, None])
    xa = np.concatenate([x0, gyro, accel])
    out = np.empty((n, m))
    out[0] = x0
    for k in range(n - 1):
        xa = Phi[k] @ xa
        out[k + 1] = xa[:m]
    return out


def _run(X0, x0, sensors, dt, T, out_dt=1.0, symmetric=True):
    runs = [X0, sd.perturb(X0, x0)] + ([sd.perturb(X0, -x0)] if symmetric else [])
    s = np.array([0.0, 1.0, -1.0][: len(runs)])
    err = sd.SensorErrors(s[:, None] * GYRO, s[:, None] * ACCEL, np.zeros(len(runs)))
    t, X, (fb, wb) = sd.integrate(np.array(runs), dt, int(round(T / dt)), sensors, err, VC,
                                  out_every=int(round(out_dt / dt)))
    ep = sd.error_states(X[:, 1], X[:, 0])
    es = 0.5 * (ep - sd.error_states(X[:, 2], X[:, 0])) if symmetric else ep
    return t, X, fb, wb, ep, es


def _rel(nl, lin):
    peak = np.max(np.abs(lin), axis=0)
    return np.max(np.abs(nl - lin), axis=0) / peak


def test_perturb_inverts_error_states():
    X0 = _start(40.0, -100.0, 3.0e4, [500, -300, 40], (0.4, 0.1, 2.0), alpha=1.1)
    x = _x0() * 30
    x[S.index("dh_L")], x[S.index("dS3")], x[S.index("dS4")] = 3.0, 1e-4, 0.02
    np.testing.assert_allclose(sd.error_states(sd.perturb(X0, x), X0), x, rtol=1e-9, atol=1e-10)


# relative agreement of the compiled integration with the numpy reference, of each state's peak
COMPILED_RTOL = 1e-12
# S3, S4 integrate h - h_L, a difference of two altitudes computed from ~2e7 ft ECEF positions:
# their round-off floor is ~1e-9 of their peak (a 1-ulp change of the initial position moves S4
# by 7.5e-9 of its peak over 600 s; the two paths differ by 1e-9 over these spans)
COMPILED_RTOL_LOOP = 1e-8


@pytest.mark.parametrize("source", ["recorded", "maneuver"])
@pytest.mark.parametrize("baro_loop", [True, False])
def test_compiled_integration_matches_the_numpy_reference(source, baro_loop):
    """The numba RK4 loop (the slow tests' path) against the numpy loop, over a short span.

    Three runs with opposite sensor and baro errors, a start inside the profile (or at a turn),
    states kept every 7th step: catches a kernel whose equations, stage times or sensors differ.
    """
    pytest.importorskip("numba")
    if source == "recorded":
        tr = _profile()
        k0 = 20000  # 2000 s in: flying, not on the runway
        X0 = sd.pack_state(tr.r_ecef[k0], tr.v_ecef[k0], tr.C_te[k0] @ tr.C_bt[k0], tr.alpha[k0], tr.h[k0])
        sensors, dt, t0 = sd.recorded_sensors(tr.t, tr.f_b, tr.w_ib_b), tr.dt, float(tr.t[k0])
    else:
        X0 = _start(32.85, -106.1, 2.0e4, [300.0, 700.0, 0.0], (0.0, 0.0, np.arctan2(300, 700)))
        sensors, dt, t0 = _fighter_like(), 1.0, 300.0  # the first turn starts at 300 s
    nsteps = 120 if baro_loop else 40
    s = np.array([0.0, 1.0, -3.0])
    runs = np.array([X0, sd.perturb(X0, _x0()), sd.perturb(X0, -3 * _x0())])
    err = sd.SensorErrors(s[:, None] * GYRO, s[:, None] * ACCEL, np.array([0.0, 30.0, -20.0]))
    vc = VC if baro_loop else None
    ref = sd.integrate(runs, dt, nsteps, sensors, err, vc, out_every=7, t0=t0, compiled=False)
    new = sd.integrate(runs, dt, nsteps, sensors, err, vc, out_every=7, t0=t0, compiled=True)
    np.testing.assert_array_equal(new[0], ref[0])
    peak = np.abs(ref[1]).max(axis=(0, 1))
    tol = np.full(sd.NSTATE, COMPILED_RTOL)
    tol[[sd._S3, sd._S4]] = COMPILED_RTOL_LOOP
    worst = np.abs(new[1] - ref[1]).max(axis=(0, 1))
    assert np.all(worst <= tol * peak), worst / np.where(peak > 0, peak, 1.0)
    for a, b in zip(new[2], ref[2], strict=True):  # f_b, w_b at the kept samples
        assert np.abs(a - b).max() <= COMPILED_RTOL * np.abs(b).max()
    if not baro_loop:  # the loop states stay at their initial values
        assert np.all(new[1][:, :, sd._HL:] == runs[None, :, sd._HL:])
    with pytest.raises(ValueError, match="compiled integration needs"):
        sd.integrate(runs, dt, 1, lambda t, X: sensors(t, X), err, vc, compiled=True)


def test_linear_matches_nonlinear_over_2h_fighter_like_maneuvers():
    X0 = _start(32.85, -106.1, 2.0e4, [300.0, 700.0, 0.0], (0.0, 0.0, np.arctan2(300, 700)))
    t, X, fb, wb, ep, es = _run(X0, _x0(), _fighter_like(), dt=1.0, T=7200.0)
    tr = sd.trajectory_terms(t, X[:, 0], fb, wb)
    lin = _linear(tr, _x0(), GYRO, ACCEL)
    rel_s, rel_p = _rel(es, lin), _rel(ep, lin)
    for name, a, b, pk in zip(S.names, rel_s, rel_p, np.abs(lin).max(0), strict=True):
        print(f"{name:9s} peak {pk:9.3e}  |nl-lin|/peak: symmetric {a:.1e}, single run {b:.1e}")
    main = S.indices(["dtheta_x", "dtheta_y", "dtheta_z", "phi_x", "phi_y", "phi_z", "dV_x", "dV_y", "dV_z",
                      "dh", "dh_L"])
    aux = S.indices(["dS3", "dS4"])
    # the model terms Table B.1 neglects (ellipsoid terms of d rho, gravity vs latitude) are < 0.5 %
    assert np.all(rel_s[main] < 0.01), rel_s
    assert np.all(rel_s[aux] < 0.05), rel_s
    # a single run with these small errors (2nd-order terms included) is still within 2 %
    assert np.all(rel_p[main] < 0.02), rel_p
    # and the maneuvers did exercise the model (Mach 0.7-1.7, 3 g turns, +-80 ft/s vertical)
    assert np.ptp(np.linalg.norm(tr.v_t, axis=1)) > 800 and np.abs(tr.v_t[:, 2]).max() > 60


# ---------------------------------------------------------------------------------------------
# c. F11 vs the finite-difference linearization of the nonlinear error dynamics
SCALE = np.array([1e-4] * 3 + [1e-4] * 3 + [0.1] * 3 + [10.0, 10.0, 1e-3, 0.1])


def _atol():
    """Per-entry absolute tolerance: finite-difference noise and what Table B.1 leaves out."""
    a = np.full((13, 13), 1e-6)
    a[:6, :3] = 1e-6  # ellipsoidal variation of C_RX, C_RY with position (~e^2 rho ~ 4e-7)
    a[:6, 3:] = 1e-9  # torsion term of d rho (< 2e-10 1/ft x dV)
    a[6:8, :3] = 1e-3  # V x (ellipsoidal d rho): ~ V e^2 rho ~ 4e-4
    a[6:9, 3:6] = 1e-4
    a[6:9, 6:9] = 5e-7  # torsion x V
    a[8, 0:2] = 0.3  # normal gravity vs latitude, d(gamma)/d(lat) <= 0.17 ft/s^2/rad (not in B.1)
    a[8, 2] = 2e-3
    a[9:, :3] = 5e-3  # ECEF -> geodetic round-off (~1e-8 ft) at 1e-4 rad perturbations
    a[[9, 10, 12], 3:] = 1e-5  # the same round-off at 0.1 ft/s, 10 ft perturbations
    a[11, 3:] = 1e-9  # dS3_dot = k3 e is exact (k3 = 1e-6 must be resolved)
    return a


CASES = [
    # lat, lon, h, v_enu, (roll, pitch, heading), alpha, turn rate, accel, climb rate
    (50.0, -106.0, 2.0e4, [600, 700, -200], (0.5, -0.1, 0.7), -0.5, 0.08, 10.0, -200.0),
    (-20.0, 30.0, 3.5e4, [-900, 300, 250], (-0.7, 0.2, 4.0), 2.0, -0.06, -8.0, 250.0),
    (70.0, 10.0, 1.0e4, [1200, -800, 0], (0.2, 0.0, 2.2), 0.3, 0.1, 0.0, 0.0),
]


def _jacobian_case(case):
    lat, lon, h, v, rph, alpha, rate, acc, climb = case
    X0 = _start(lat, lon, h, v, rph, alpha=alpha)
    X0[sd._HL] -= 5.0  # lagged altitude behind, as in a climb
    fb, wb = sd.maneuver_sensors(lambda t: rate, lambda t: acc, lambda t: climb)(0.0, X0)
    tr = sd.trajectory_terms(np.zeros(1), X0[None], fb[None], wb[None])
    J = np.empty((13, 13))
    for j in range(13):
        e = np.zeros(13)
        e[j] = SCALE[j]
        J[:, j] = (sd.error_rate(X0, e, fb, wb, VC) - sd.error_rate(X0, -e, fb, wb, VC)) / (2 * SCALE[j])
    return J, tr


@pytest.fixture(scope="module")
def jacobians():
    return [_jacobian_case(c) for c in CASES]


def _violation(F, J):
    return np.abs(J - F) / (_atol() + 5e-3 * np.abs(F))


def test_F11_matches_nonlinear_linearization(jacobians):
    for J, tr in jacobians:
        F = lc.F11(tr, 0, VC)
        v = _violation(F, J)
        i, j = np.unravel_index(np.argmax(v), v.shape)
        print(f"worst entry ({i + 1},{j + 1}): F={F[i, j]:.4e} J={J[i, j]:.4e} "
              f"ratio to tolerance {v[i, j]:.2f}")
        assert v.max() < 1.0, f"F11({i + 1},{j + 1}) = {F[i, j]:.6e}, nonlinear {J[i, j]:.6e}"


def _printed_value(tr, r, c):
    """The five misprinted entries of Table B.1 evaluated as printed."""
    w = tr.w_it_t[0]
    Om, V = tr.Omega_t[0], tr.v_t[0]
    return {
        (4, 5): w[0],
        (5, 1): Om[0],
        (5, 4): -w[0],
        (7, 3): 2 * V[2] * Om[1],
        (9, 3): -2 * V[1] * Om[1] - 2 * V[2] * Om[0],
    }[(r, c)]


@pytest.mark.parametrize("entry", [(4, 5), (5, 1), (5, 4), (7, 3), (9, 3)])
def test_each_printed_misprint_fails_the_linearization(jacobians, entry):
    worst = 0.0
    for J, tr in jacobians:
        F = lc.F11(tr, 0, VC)
        F[entry[0] - 1, entry[1] - 1] = _printed_value(tr, *entry)
        worst = max(worst, _violation(F, J)[entry[0] - 1, entry[1] - 1])
    assert worst > 3.0, f"printed {entry} indistinguishable from the corrected entry ({worst:.2f})"


# ---------------------------------------------------------------------------------------------
# the scenario's fighter profile (another module): consistency and linear vs nonlinear
def _profile():
    from enrs.scenario.profiles import build_profile

    return build_profile("fighter", dt=0.1)


def test_fighter_profile_window_consistency_and_linear_model():
    tr = _profile()
    T = 600.0
    X0 = sd.pack_state(tr.r_ecef[0], tr.v_ecef[0], tr.C_te[0] @ tr.C_bt[0], tr.alpha[0], tr.h[0])
    sensors = sd.recorded_sensors(tr.t, tr.f_b, tr.w_ib_b)
    t, X, fb, wb, ep, _ = _run(X0, _x0(), sensors, dt=tr.dt, T=T, out_dt=1.0, symmetric=False)
    ks = np.rint(t / tr.dt).astype(int)
    # consistency: error-free strapdown of the profile's own f_b, w_ib_b vs. its trajectory
    Xp = sd.pack_state(tr.r_ecef[ks], tr.v_ecef[ks], tr.C_te[ks] @ tr.C_bt[ks], tr.alpha[ks], tr.h[ks])
    c = sd.error_states(X[:, 0], Xp)
    horiz = np.hypot(c[:, 0], c[:, 1]) * earth.A
    print(f"profile consistency over {T:.0f} s: horizontal {horiz.max():.2f} ft, vertical "
          f"{np.abs(c[:, 9]).max():.2f} ft, velocity {np.abs(c[:, 6:9]).max():.4f} ft/s, "
          f"tilt/azimuth {np.abs(c[:, 3:6]).max() * earth.ARCSEC_PER_RAD:.2f} arcsec")
    # linear model driven by the profile's own trajectory fields
    sub = tr.subsample(1.0)
    lin = _linear(sub, _x0(), GYRO, ACCEL, n=len(t))
    rel = _rel(ep, lin)
    for name, a in zip(S.names, rel, strict=True):
        print(f"fighter profile {name:9s} |nl-lin|/peak {a:.1e}")
    # the profile (0.1 s samples, cubic-interpolated for RK4) reproduces itself:
    # measured 0.10 ft, 0.02 ft, 0.0022 ft/s, 1.1 arcsec over the first 600 s
    assert horiz.max() < 2.0 and np.abs(c[:, 9]).max() < 1.0
    assert np.abs(c[:, 6:9]).max() < 0.02 and np.abs(c[:, 3:6]).max() * earth.ARCSEC_PER_RAD < 10.0
    assert np.all(rel < 0.01), rel


def test_baro_error_column_matches_nonlinear_baro_loop():
    """Table B.2 column 23 (baro_coupling) against the mechanized loop, dh_B = b0 exp(-t/600 s)."""
    X0 = _start(32.85, -106.1, 2.0e4, [300.0, 700.0, 0.0], (0.0, 0.0, np.arctan2(300, 700)))
    b0 = 50.0
    err = sd.SensorErrors(np.zeros((3, 3)), np.zeros((3, 3)), np.array([0.0, b0, -b0]))
    t, X, (fb, wb) = sd.integrate(np.repeat(X0[None], 3, 0), 0.5, 3600, _fighter_like(), err, VC, out_every=2)
    es = 0.5 * (sd.error_states(X[:, 1], X[:, 0]) - sd.error_states(X[:, 2], X[:, 0]))
    tr = sd.trajectory_terms(t, X[:, 0], fb, wb)
    F = lc.F11_series(tr, VC)
    col = np.zeros(len(S))
    for name, v in lc.baro_coupling(VC).items():
        col[S.index(name)] = v
    xa = np.zeros(len(S) + 1)
    xa[-1] = b0
    lin = [xa[:-1]]
    Fa = np.zeros((len(t) - 1, len(S) + 1, len(S) + 1))
    Fa[:, :-1, :-1] = 0.5 * (F[:-1] + F[1:])
    Fa[:, :-1, -1] = col
    Fa[:, -1, -1] = -1.0 / VC.tau_baro_rate_s
    with blas_threads(1):  # one call on the stack (1-s samples: Fa is per second), small matrices
        Phis = expm(Fa)
    for Phi in Phis:
        xa = Phi @ xa
        lin.append(xa[:-1])
    lin = np.array(lin)
    v = S.indices(["dV_z", "dh", "dh_L", "dS3", "dS4"])
    rel = _rel(es[:, v], lin[:, v])
    print("baro column: |nl-lin|/peak (dV_z, dh, dh_L, dS3, dS4)", rel)
    assert np.abs(lin[:, S.index("dh")]).max() > 0.5 * b0  # the altitude follows the baro error
    assert np.all(rel < 0.01), rel


def test_linear_matches_nonlinear_over_the_whole_2h_fighter_profile():
    """Issue 4 (5a) on the scenario's own 2-hour fighter profile: perturbed minus reference.

    Two (three, with the mirrored run) nonlinear strapdown integrations of the profile's sensor
    outputs, one with the injected initial and sensor errors, are differenced and compared
    with the linear propagation of states 1-13 driven by the profile's own trajectory fields.
    Differencing two nonlinear runs (not the run against the profile) cancels the integrator's
    own error; the mirrored run cancels the second-order terms.
    """
    tr = _profile()
    T = float(tr.t[-1] - tr.t[0])
    assert T == pytest.approx(7200.0)
    X0 = sd.pack_state(tr.r_ecef[0], tr.v_ecef[0], tr.C_te[0] @ tr.C_bt[0], tr.alpha[0], tr.h[0])
    sensors = sd.recorded_sensors(tr.t, tr.f_b, tr.w_ib_b)
    t, X, fb, wb, ep, es = _run(X0, _x0(), sensors, dt=tr.dt, T=T, out_dt=1.0, symmetric=True)
    lin = _linear(tr.subsample(1.0), _x0(), GYRO, ACCEL, n=len(t))
    rel = _rel(es, lin)
    for name, a in zip(S.names, rel, strict=True):
        print(f"2-h fighter profile {name:9s} |nl-lin|/peak {a:.1e}")
    general = S.indices([n for n in S.names if n not in ("dS3", "dS4")])
    assert np.all(rel[general] < 0.01), rel
    assert np.all(rel < 0.05), rel
