"""The five aiding measurements: Jacobians vs finite differences, sign conventions, options."""

from types import SimpleNamespace

import numpy as np
import pytest

from enrs.models import dgps, gps, rrs
from enrs.models.measurements import (
    DELTA_RANGE_MODELS,
    MEASUREMENTS,
    DGPSDeltaRange,
    DGPSPseudorange,
    GPSPseudorange,
    RRSRange,
    RRSRangeRate,
    build_measurement,
)
from enrs.models.states import State, StateSet
from enrs.scenario import earth, frames

INS_NAMES = ("dtheta_x", "dtheta_y", "dtheta_z", "phi_x", "phi_y", "phi_z", "dV_x", "dV_y", "dV_z", "dh",
             "dh_L", "dS3", "dS4")  # fmt: skip
INS = StateSet("INS13", tuple(State(n, n, "", "") for n in INS_NAMES))
INS_SIGMA = dict(dtheta_x=2e-5, dtheta_y=2e-5, dtheta_z=3e-5, phi_x=3e-5, phi_y=3e-5, phi_z=1e-4,
                 dV_x=2.0, dV_y=2.0, dV_z=0.5, dh=100.0, dh_L=100.0, dS3=1e-3, dS4=1e-2)  # fmt: skip
LAT0, LON0, H0 = np.radians(32.8525), np.radians(-106.10639), 20000.0


def synthetic_scenario(duration=120.0, dt=1.0, speed=800.0, course_deg=50.0, far_site=False):
    """Straight, level flight; 4 SVs moving on straight lines; 6 transponders around the path."""
    t = np.arange(0.0, duration + dt / 2, dt)
    n = len(t)
    lat, lon, alpha = np.empty(n), np.empty(n), np.empty(n)
    c = np.radians(course_deg)
    v_enu = np.tile([speed * np.sin(c), speed * np.cos(c), 0.0], (n, 1))
    lat[0], lon[0], alpha[0] = LAT0, LON0, 0.0
    h = np.full(n, H0)
    for k in range(1, n):
        rn, re = earth.radii(lat[k - 1])
        lat[k] = lat[k - 1] + dt * v_enu[k - 1, 1] / (rn + H0)
        lon[k] = lon[k - 1] + dt * v_enu[k - 1, 0] / ((re + H0) * np.cos(lat[k - 1]))
        alpha[k] = alpha[k - 1] + dt * frames.wander_rate(lat[k - 1], H0, v_enu[k - 1])
    C_te = frames.C_te(lat, lon, alpha)
    v_t = np.einsum("kij,kj->ki", frames.C_nt(alpha), v_enu)
    traj = SimpleNamespace(
        name="straight", t=t, dt=dt, lat=lat, lon=lon, h=h, alpha=alpha, v_enu=v_enu, v_t=v_t,
        r_ecef=earth.geodetic_to_ecef(lat, lon, h), v_ecef=np.einsum("kij,kj->ki", C_te, v_t), C_te=C_te,
        index_at=lambda tt: int(np.clip(np.rint((tt - t[0]) / dt), 0, n - 1)),
    )  # fmt: skip
    # SVs: 20,200 km above points around the site, moving ~3.9 km/s (ft units)
    r_sv, v_sv = [], []
    for az, el in ((0.3, 1.2), (2.0, 0.6), (3.5, 0.9), (5.0, 0.4)):
        up = np.array([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
        C_ne = earth.C_ne(LAT0, LON0)
        r = traj.r_ecef[0] + 20200e3 * earth.FT_PER_M * (C_ne @ up) * 1.1
        v = np.cross([0, 0, 1.0], r)
        r_sv.append(r)
        v_sv.append(3.9e3 * earth.FT_PER_M * v / np.linalg.norm(v))
    r_sv, v_sv = np.array(r_sv), np.array(v_sv)
    sites = []
    for dn, de in ((30e3, -20e3), (60e3, 40e3), (-10e3, 80e3), (90e3, 90e3), (10e3, 10e3), (-40e3, -30e3)):
        rn, re = earth.radii(LAT0)
        sites.append(earth.geodetic_to_ecef(LAT0 + dn / rn, LON0 + de / (re * np.cos(LAT0)), 4000.0))
    sites = np.array(sites)
    if far_site:
        sites[5] = earth.geodetic_to_ecef(LAT0 + 0.2, LON0, 4000.0)

    def transponder_visible(k, i):
        return bool(np.linalg.norm(traj.r_ecef[k] - sites[i]) < 200e3)

    return SimpleNamespace(
        trajectory=traj,
        sv_state=lambda k, ch: (r_sv[ch] + v_sv[ch] * t[k], v_sv[ch]),
        sv_visible=lambda k, ch: not (ch == 3 and k > n // 2),
        transponder_ecef=sites,
        transponder_visible=transponder_visible,
    )


SCEN = synthetic_scenario()
TRUTH = StateSet.concat("truth", [INS, rrs.states(), dgps.states()])
TRUTH_GPS = StateSet.concat("truth_gps", [INS, rrs.states(), gps.states()])


def sample_states(states: StateSet, runs: int, rng, clock_cap=1e3) -> np.ndarray:
    """Random states with realistic magnitudes (sqrt(P0) of the aiding models, clock capped)."""
    sig = np.empty(len(states))
    p0 = {}
    for m in (rrs, gps, dgps):
        p0.update(dict(zip(m.states().names, np.diag(m.model().P0()), strict=True)))
    for i, n in enumerate(states.names):
        sig[i] = INS_SIGMA[n] if n in INS_SIGMA else min(np.sqrt(p0[n]), clock_cap)
    return rng.standard_normal((runs, len(states))) * sig


CASES = [
    (RRSRange, TRUTH, {}),
    (RRSRangeRate, TRUTH, {}),
    (GPSPseudorange, TRUTH_GPS, {}),
    (DGPSPseudorange, TRUTH, {}),
    (DGPSDeltaRange, TRUTH, {"delta_range_model": "instantaneous"}),
]


@pytest.mark.parametrize("cls, truth, opts", CASES, ids=[c[0].name for c in CASES])
def test_jacobian_matches_central_differences(cls, truth, opts):
    rng = np.random.default_rng(1)
    meas = cls(SCEN, truth, truth, **opts)
    x = sample_states(truth, 3, rng)
    for k in (0, 37, 110):
        for ch in meas.channels(k):
            z, H = meas.predict(k, ch, x)
            assert z.shape == (3,) and H.shape == (3, len(truth))
            sig = np.abs(x).max(axis=0) + 1e-12
            step = 1e-4 * sig
            fd = np.empty_like(H)
            for j in range(len(truth)):
                xp, xm = x.copy(), x.copy()
                xp[:, j] += step[j]
                xm[:, j] -= step[j]
                fd[:, j] = (meas.function(k, ch, xp) - meas.function(k, ch, xm)) / (2 * step[j])
            # compare each column's effect at the state's own scale: |dH| sigma_j against the
            # measurement's overall sensitivity sum_j |H_j| sigma_j
            scale = np.abs(H * sig).sum(axis=1, keepdims=True)
            err = np.abs((fd - H) * sig) / scale
            assert err.max() < 1e-7, (cls.name, k, ch, truth.names[int(err.max(axis=0).argmax())])


@pytest.mark.parametrize("cls, truth, opts", CASES, ids=[c[0].name for c in CASES])
def test_prediction_is_the_synthesis_function(cls, truth, opts):
    # the filter evaluates the same h as the truth (at its own estimate); a filter set that is a
    # subset sees the missing states as zero
    rng = np.random.default_rng(2)
    clock = [n for n in truth.names if n.endswith(("clk_b", "clk_d", "_br", "_bv"))]
    filt = truth.subset(list(INS_NAMES) + clock, "filter")
    meas = cls(SCEN, truth, filt, **opts)
    x = sample_states(truth, 4, rng)
    xt = np.zeros_like(x)
    idx = truth.map_to(filt)
    xt[:, idx] = x[:, idx]
    for ch in meas.channels(20):
        z_hat, H = meas.predict(20, ch, x[:, idx])
        np.testing.assert_allclose(z_hat, meas.synthesize(20, ch, xt), rtol=1e-12, atol=1e-9)
        assert H.shape == (4, len(filt))


def test_range_sign_convention():
    # z = (INS-computed) - (measured): an INS altitude error of +10 ft under a transponder
    # below increases the computed range by 10 ft x the up component of the line of sight
    meas = RRSRange(SCEN, TRUTH, TRUTH)
    x = np.zeros((1, len(TRUTH)))
    x[0, TRUTH.index("dh")] = 10.0
    k, ch = 0, 4
    d, _ = meas.relative(k, ch)
    up = earth.C_ne(SCEN.trajectory.lat[k], SCEN.trajectory.lon[k])[:, 2]
    exact = np.linalg.norm(d + 10.0 * up) - np.linalg.norm(d)
    assert meas.synthesize(k, ch, x)[0] == pytest.approx(exact, rel=1e-9)
    assert exact == pytest.approx(10.0 * d @ up / np.linalg.norm(d), rel=1e-3)  # first order
    # equipment bias and survey error enter with the thesis' signs (eq. 3.18)
    x[:] = 0
    x[0, TRUTH.index("rrs_br")] = 2.0
    assert meas.synthesize(k, ch, x)[0] == pytest.approx(-2.0)
    x[:] = 0
    u = d / np.linalg.norm(d)
    for ax, c in zip("xyz", u, strict=True):
        x[0, TRUTH.index(f"rrs_T5_{ax}")] = 3.0 * c
    assert meas.synthesize(k, ch, x)[0] == pytest.approx(-3.0, rel=1e-6)


def test_transponder_atmosphere_enters_with_coefficient_one_by_default():
    """eq. 3.18 as printed: '- [1] dR_atm', the state a range error in ft."""
    meas = RRSRange(SCEN, TRUTH, TRUTH)
    assert meas.atmosphere == "ft"
    x = np.zeros((1, len(TRUTH)))
    x[0, TRUTH.index("rrs_T2_atm")] = 0.7
    assert meas.synthesize(0, 1, x)[0] == pytest.approx(-0.7, rel=1e-12)
    _, H = meas.predict(0, 1, x)
    assert H[0, TRUTH.index("rrs_T2_atm")] == -1.0
    assert H[0, TRUTH.index("rrs_T1_atm")] == 0.0
    with pytest.raises(ValueError, match="atmosphere must be one of"):
        RRSRange(SCEN, TRUTH, TRUTH, atmosphere="ppm")


def test_atmosphere_option_changes_only_the_atmosphere_coefficient():
    ft = RRSRange(SCEN, TRUTH, TRUTH)
    fr = RRSRange(SCEN, TRUTH, TRUTH, atmosphere="fraction")
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4, len(TRUTH))) * 3.0
    k = 0
    for ch in ft.channels(k) or [1]:
        d, _ = ft.relative(k, ch)
        _, H1 = ft.predict(k, ch, x)
        _, H2 = fr.predict(k, ch, x)
        atm = TRUTH.index(f"rrs_T{ch + 1}_atm")
        diff = np.flatnonzero(np.any(H1 != H2, axis=0))
        assert list(diff) == [atm]
        np.testing.assert_allclose(H2[:, atm], -np.linalg.norm(d))
        z1, z2 = ft.synthesize(k, ch, x), fr.synthesize(k, ch, x)
        np.testing.assert_allclose(z2 - z1, -(np.linalg.norm(d) - 1.0) * x[:, atm], rtol=1e-9)


def test_transponder_atmosphere_as_a_fraction_scales_with_range():
    meas = RRSRange(SCEN, TRUTH, TRUTH, atmosphere="fraction")
    x = np.zeros((1, len(TRUTH)))
    x[0, TRUTH.index("rrs_T2_atm")] = 1e-5  # 10 PPM, one sigma
    d, _ = meas.relative(0, 1)
    assert meas.synthesize(0, 1, x)[0] == pytest.approx(-1e-5 * np.linalg.norm(d))
    _, H = meas.predict(0, 1, x)
    assert H[0, TRUTH.index("rrs_T2_atm")] == pytest.approx(-np.linalg.norm(d))
    assert H[0, TRUTH.index("rrs_T1_atm")] == 0.0
    # the range-rate measurement ignores the atmosphere (sec. 4.6)
    rr = RRSRangeRate(SCEN, TRUTH, TRUTH)
    assert rr.synthesize(0, 1, x)[0] == pytest.approx(0.0, abs=1e-9)


def test_pseudorange_error_terms_enter_with_minus_one():
    for cls, truth, names in (
        (
            GPSPseudorange,
            TRUTH_GPS,
            ("gps_sv2_cl", "gps_sv2_trop", "gps_sv2_ion", "gps_sv2_clk", "gps_clk_b"),
        ),
        (DGPSPseudorange, TRUTH, ("dgps_sv2_trop", "dgps_sv2_ion", "dgps_clk_b")),
    ):
        meas = cls(SCEN, truth, truth)
        _, H = meas.predict(5, 1, np.zeros((1, len(truth))))
        for n in names:
            assert H[0, truth.index(n)] == -1.0
        used = {truth.names[j] for j in np.flatnonzero(H[0])}
        assert not {n for n in used if n.startswith(("gps_sv1", "dgps_sv1", "rrs_"))}


def test_delta_range_models():
    rng = np.random.default_rng(3)
    T = DGPSDeltaRange.interval_s
    k, kp = 60, 50
    x = sample_states(TRUTH, 2, rng)
    inst = DGPSDeltaRange(SCEN, TRUTH, TRUTH, delta_range_model="instantaneous")
    diff = DGPSDeltaRange(SCEN, TRUTH, TRUTH)
    mixed = DGPSDeltaRange(SCEN, TRUTH, TRUTH, delta_range_model="mixed")
    assert diff.delta_range_model == "difference" and diff.needs_previous and not inst.needs_previous
    assert diff.previous_sample(k) == kp
    # clock only, bias integrating its drift over the interval: all models give -drift
    xc = np.zeros((2, len(TRUTH)))
    xc[:, TRUTH.index("dgps_clk_d")] = [3.0, -1.0]
    xc_prev = xc.copy()
    xc[:, TRUTH.index("dgps_clk_b")] = xc_prev[:, TRUTH.index("dgps_clk_d")] * T
    for m in (inst, diff):
        np.testing.assert_allclose(m.synthesize(k, 0, xc, xc_prev), [-3.0, 1.0], atol=1e-9)
    # a troposphere change over the interval shows in the difference model only
    xt, xt_prev = np.zeros((1, len(TRUTH))), np.zeros((1, len(TRUTH)))
    xt[0, TRUTH.index("dgps_sv1_trop")] = 0.5
    assert diff.synthesize(k, 0, xt, xt_prev)[0] == pytest.approx(-0.5 / T)
    assert inst.synthesize(k, 0, xt, xt_prev)[0] == pytest.approx(0.0, abs=1e-9)
    # zero errors: the difference model cancels the true range exactly; the mixed model keeps
    # Rdot(t_k) - [R(t_k) - R(t_k-1)]/T, about Rddot T / 2
    z0 = np.zeros((1, len(TRUTH)))
    assert diff.synthesize(k, 0, z0, z0)[0] == 0.0
    d1, w1 = mixed.relative(k, 0)
    d0, _ = mixed.relative(kp, 0)
    geo = d1 @ w1 / np.linalg.norm(d1) - (np.linalg.norm(d1) - np.linalg.norm(d0)) / T
    assert mixed.synthesize(k, 0, z0, z0)[0] == pytest.approx(geo, rel=1e-6)
    assert abs(geo) > 1e-3
    # the filter's prediction is the thesis' instantaneous form in every model
    for m in (inst, diff, mixed):
        np.testing.assert_allclose(m.predict(k, 0, x)[0], inst.synthesize(k, 0, x))
    with pytest.raises(ValueError, match="previous epoch"):
        diff.synthesize(k, 0, x)
    with pytest.raises(ValueError, match="delta_range_model"):
        DGPSDeltaRange(SCEN, TRUTH, TRUTH, delta_range_model="average")
    assert set(DELTA_RANGE_MODELS) == {"difference", "instantaneous", "mixed"}


def test_delta_range_difference_tracks_instantaneous_for_smooth_errors():
    # INS velocity error constant, position error growing consistently: the interval average
    # of d/dt(range error) approaches its value at t_k as the interval shrinks
    diff = DGPSDeltaRange(SCEN, TRUTH, TRUTH)
    inst = DGPSDeltaRange(SCEN, TRUTH, TRUTH, delta_range_model="instantaneous")
    k = 60
    x = np.zeros((1, len(TRUTH)))
    x[0, TRUTH.index("dV_x")] = 1.0
    x[0, TRUTH.index("dh")] = 30.0
    xp = x.copy()
    # consistent position error one interval earlier: dh(t-T) = dh - dV_z T (dV_z = 0 here), and
    # the horizontal error angle dtheta_y(t - T) = dtheta_y - C_RX dV_x T (Table B.1 row 2)
    c_rx, _, _ = frames.curvature_terms(SCEN.trajectory.lat[k], H0, SCEN.trajectory.alpha[k])
    xp[0, TRUTH.index("dtheta_y")] -= c_rx * 1.0 * diff.interval_s
    zi, zd = inst.synthesize(k, 0, x)[0], diff.synthesize(k, 0, x, xp)[0]
    assert abs(zi) > 0.1
    assert zd == pytest.approx(zi, abs=0.02 * abs(zi))


def test_visibility_and_channels():
    scen = synthetic_scenario(far_site=True)
    meas = RRSRange(scen, TRUTH, TRUTH)
    assert 5 not in meas.channels(0) and 4 in meas.channels(0)
    sv = DGPSPseudorange(scen, TRUTH, TRUTH)
    n = len(scen.trajectory.t)
    assert sv.channels(0) == [0, 1, 2, 3]
    assert sv.channels(n - 1) == [0, 1, 2]
    with pytest.raises(IndexError, match="sample"):
        sv.channels(n)
    with pytest.raises(ValueError, match="channel 4"):
        sv.synthesize(0, 4, np.zeros(len(TRUTH)))


def test_construction_errors_and_options():
    assert GPSPseudorange(SCEN, TRUTH_GPS, TRUTH_GPS).R == 9.0
    assert GPSPseudorange(SCEN, TRUTH_GPS, TRUTH_GPS, R=2.0).R == 2.0  # Stacey's 128-state NRS
    expected = {"rrs_range": (4.0, 6.0), "rrs_range_rate": (0.09, 6.0), "gps_pseudorange": (9.0, 10.0),
                "dgps_pseudorange": (9.0, 10.0), "dgps_delta_range": (0.16, 10.0)}  # fmt: skip
    for name, (R, dt) in expected.items():
        m = build_measurement(name, SCEN, TRUTH_GPS if name.startswith("gps_") else TRUTH, TRUTH)
        assert (m.R, m.interval_s, m.name) == (R, dt, name)
    assert set(MEASUREMENTS) == set(expected)
    with pytest.raises(KeyError, match="gps_range"):
        build_measurement("gps_range", SCEN, TRUTH, TRUTH)
    with pytest.raises(KeyError, match="gps_sv1_cl"):
        GPSPseudorange(SCEN, TRUTH, TRUTH)  # DGPS truth lacks the GPS states
    with pytest.raises(KeyError, match="dh"):
        RRSRange(SCEN, TRUTH.subset([n for n in TRUTH.names if n != "dh"], "no_dh"), TRUTH)
    with pytest.raises(ValueError, match="R must be"):
        RRSRange(SCEN, TRUTH, TRUTH, R=-1.0)
    with pytest.raises(TypeError):
        RRSRange(SCEN, TRUTH, TRUTH, delta_range_model="difference")
    with pytest.raises(ValueError, match="shape"):
        RRSRange(SCEN, TRUTH, TRUTH).synthesize(0, 0, np.zeros((2, 3)))


def test_measurement_channel_states_are_the_model_channel_states():
    for cls, truth, model in ((RRSRange, TRUTH, rrs), (DGPSPseudorange, TRUTH, dgps),
                              (GPSPseudorange, TRUTH_GPS, gps)):  # fmt: skip
        meas = cls(SCEN, truth, truth)
        for ch in range(meas.n_channels):
            assert set(meas.channel_state_names(ch)) == set(model.channel_state_names(ch))


def test_vectorized_over_runs_and_float32_estimates():
    rng = np.random.default_rng(4)
    meas = DGPSDeltaRange(SCEN, TRUTH, TRUTH, delta_range_model="instantaneous")
    x = sample_states(TRUTH, 50, rng)
    z, H = meas.predict(30, 2, x)
    assert z.shape == (50,) and H.shape == (50, len(TRUTH))
    for r in (0, 17, 49):
        z1, H1 = meas.predict(30, 2, x[r])
        np.testing.assert_allclose(z1[0], z[r])
        np.testing.assert_allclose(H1[0], H[r])
    z32, _ = meas.predict(30, 2, x.astype(np.float32))
    assert z32.dtype == np.float64
    np.testing.assert_allclose(z32, z, rtol=1e-4, atol=1e-4)


def test_real_fighter_scenario():
    from enrs.scenario.build import build_scenario

    scen = build_scenario("fighter", dt=1.0)
    traj = scen.traj
    n = len(traj.t)
    rng = np.random.default_rng(5)
    x = sample_states(TRUTH, 2, rng)
    sig = np.abs(x).max(axis=0) + 1e-12
    for cls, opts in ((RRSRange, {}), (RRSRangeRate, {}), (DGPSPseudorange, {}),
                      (DGPSDeltaRange, {"delta_range_model": "instantaneous"})):  # fmt: skip
        meas = cls(scen, TRUTH, TRUTH, **opts)
        for k in np.linspace(0, n - 1, 4).astype(int):
            chans = meas.channels(int(k))
            if cls.kind == "transponder":
                assert tuple(chans) == scen.visible_transponders(int(k))
            else:
                assert chans == [0, 1, 2, 3]  # the selection tracks four SVs above the mask
            for ch in chans[:2]:
                z, H = meas.predict(int(k), ch, x)
                dx = np.eye(len(TRUTH)) * (1e-4 * sig)
                fd = np.stack([(meas.function(int(k), ch, x + dx[j]) - meas.function(int(k), ch, x - dx[j]))
                               / (2 * dx[j, j]) for j in range(len(TRUTH))], axis=1)  # fmt: skip
                scale = np.abs(H * sig).sum(axis=1, keepdims=True)
                assert (np.abs(fd - H) * sig / scale).max() < 1e-7


def test_delta_range_skips_a_channel_whose_sv_changed_within_the_interval():
    scen = synthetic_scenario()
    scen.slot = lambda k, ch: "B" if (ch == 2 and k >= 50) else "A"
    diff = DGPSDeltaRange(scen, TRUTH, TRUTH)
    inst = DGPSDeltaRange(scen, TRUTH, TRUTH, delta_range_model="instantaneous")
    assert 2 not in diff.channels(55) and 2 in diff.channels(60) and 2 in diff.channels(49)
    assert 2 in inst.channels(55)
    try:
        from enrs.scenario.build import build_scenario

        real = build_scenario("fighter", dt=1.0)
    except Exception:  # pragma: no cover - depends on the scenario engineer's work
        return
    m = DGPSDeltaRange(real, TRUTH, TRUTH)
    for ev in real.sv_events[:5]:
        assert ev.channel not in m.channels(int(ev.k))
        assert ev.channel in m.channels(int(ev.k) + 10)
