"""Profiles: dynamic consistency (navigation equations reproduce the path), coordinated flight,
contract fields, the three thesis profiles and table validation."""

import numpy as np
import pytest

from enrs.scenario import earth, frames, profiles

HOLLOMAN = (32.85250, -106.10639, 4093.0)

# A short table with every kind of manoeuvre (take-off to landing in about 8.5 minutes).
MANOEUVRES = {
    "name": "manoeuvres",
    "duration_s": 540,
    "start": {"lat_deg": HOLLOMAN[0], "lon_deg": HOLLOMAN[1], "h_ft": HOLLOMAN[2], "heading_deg": 340,
              "speed_kt": 0},
    "segments": [
        {"type": "park", "duration_s": 5},
        {"type": "takeoff_roll", "speed_kt": 160, "duration_s": 30},
        {"type": "climb", "to_altitude_ft": 12000, "gamma_deg": 15, "speed_kt": 400},
        {"type": "turn", "load_factor": 5, "heading_change_deg": 200, "roll_time_s": 4},
        {"type": "s_turns", "bank_deg": 70, "heading_change_deg": 90, "count": 2, "roll_time_s": 4},
        {"type": "dive", "to_altitude_ft": 8000, "gamma_deg": -20, "entry_g": 0.6, "exit_g": 4},
        {"type": "pullup", "to_altitude_ft": 13000, "gamma_deg": 20, "entry_g": 3, "exit_g": 0.6},
        {"type": "turn", "bank_deg": 45, "toward": [32.85, -106.2]},
        {"type": "accelerate", "speed_kt": 500, "duration_s": 20},
        {"type": "descent", "to_altitude_ft": 4093, "gamma_deg": -8, "speed_kt": 160},
        {"type": "landing_roll", "duration_s": 25},
        {"type": "park", "until_s": 540},
    ],
}


@pytest.fixture(scope="module")
def fine():
    """The manoeuvre table at 25 Hz (fine enough that the sampled RK4 of the test is not the limit)."""
    return profiles.generate(profiles.parse_profile_spec(MANOEUVRES), dt=0.04)


@pytest.fixture(scope="module")
def thesis_profiles():
    return {n: profiles.build_profile(n) for n in profiles.PROFILE_NAMES}


def _integrate_nav_ecef(tr, k0, k1):
    """RK4 (step 2 dt, samples as stage points) of r' = v, v' = C_be f_b + g(r) - 2 W x v.

    Returns the max position and velocity error vs the trajectory over samples k0..k1.
    """
    W = np.array([0.0, 0.0, earth.OMEGA_E])
    f_e = np.einsum("kij,kj->ki", tr.C_te @ tr.C_bt, tr.f_b)

    def acc(k, r, v):
        return f_e[k] + earth.gravity_ecef(r) - 2.0 * np.cross(W, v)

    r, v, h = tr.r_ecef[k0].copy(), tr.v_ecef[k0].copy(), 2.0 * tr.dt
    er = ev = 0.0
    for k in range(k0, k1 - 1, 2):
        a1 = acc(k, r, v)
        a2 = acc(k + 1, r + 0.5 * h * v, v + 0.5 * h * a1)
        a3 = acc(k + 1, r + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2)
        a4 = acc(k + 2, r + h * (v + 0.5 * h * a2), v + h * a3)
        r = r + h / 6 * (v + 2 * (v + 0.5 * h * a1) + 2 * (v + 0.5 * h * a2) + (v + h * a3))
        v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        er = max(er, np.linalg.norm(r - tr.r_ecef[k + 2]))
        ev = max(ev, np.linalg.norm(v - tr.v_ecef[k + 2]))
    return er, ev


def _integrate_attitude(tr, k0, k1):
    """RK4 of C_bn' = C_bn [w_nb_b x] with w_nb_b = w_ib_b - C_nb (w_ie + w_en); max angle error (rad)."""
    C_ref = tr.C_bn
    w_in = earth.earth_rate_enu(tr.lat) + earth.transport_rate_enu(tr.lat, tr.h, tr.v_enu)
    w = tr.w_ib_b - np.einsum("kji,kj->ki", C_ref, w_in)
    C, h, err = C_ref[k0].copy(), 2.0 * tr.dt, 0.0
    for k in range(k0, k1 - 1, 2):
        k1_ = C @ frames.skew(w[k])
        k2_ = (C + 0.5 * h * k1_) @ frames.skew(w[k + 1])
        k3_ = (C + 0.5 * h * k2_) @ frames.skew(w[k + 1])
        k4_ = (C + h * k3_) @ frames.skew(w[k + 2])
        C = C + h / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_)
        err = max(err, np.linalg.norm(frames.vee(C.T @ C_ref[k + 2])))
    return err


def test_navigation_equations_reproduce_position_and_velocity(fine):
    # 540 s from brake release to stop, through 5 g, 70 deg bank, a 5 g pull-out and a zoom
    er, ev = _integrate_nav_ecef(fine, 0, len(fine) - 1)
    # measured 4.6e-3 ft and 1.8e-5 ft/s at dt = 0.04 s (5e-4 ft, 2e-6 ft/s at 0.02 s)
    assert er < 0.02  # ft
    assert ev < 1e-4  # ft/s


def test_body_rates_reproduce_attitude(fine):
    # measured 1.5e-6 rad at dt = 0.04 s (8e-8 rad at 0.02 s)
    assert _integrate_attitude(fine, 0, len(fine) - 1) < 5e-6  # rad


def test_consistency_converges_with_the_sample_rate():
    """The residual of a sampled RK4 falls by > 8x when dt halves (smooth, consistent inputs)."""
    spec = profiles.parse_profile_spec({**MANOEUVRES, "duration_s": 200,
                                        "segments": MANOEUVRES["segments"][:4] + [{"type": "level",
                                                                                    "until_s": 200}]})
    e = [_integrate_attitude(profiles.generate(spec, dt), 0, int(200 / dt)) for dt in (0.1, 0.05)]
    assert e[0] / e[1] > 8.0


def test_coordinated_flight_no_lateral_specific_force(fine, thesis_profiles):
    for tr in (fine, *thesis_profiles.values()):
        assert np.abs(tr.f_b[:, 1]).max() < 1e-10
        np.testing.assert_allclose(tr.pitch, np.arcsin(tr.v_enu[:, 2] / np.maximum(
            np.linalg.norm(tr.v_enu, axis=1), 1e-300)), atol=1e-12)


def test_contract_fields_consistent(fine):
    tr = fine
    np.testing.assert_allclose(tr.r_ecef, earth.geodetic_to_ecef(tr.lat, tr.lon, tr.h))
    np.testing.assert_allclose(tr.v_ecef, np.einsum("kij,kj->ki", tr.C_te, tr.v_t), atol=1e-9)
    np.testing.assert_allclose(tr.f_t, np.einsum("kij,kj->ki", tr.C_bt, tr.f_b), atol=1e-11)
    np.testing.assert_allclose(tr.w_it_t, tr.rho_t + tr.Omega_t)
    assert np.all(tr.rho_t[:, 2] == 0.0)
    C_bn = frames.C_bn_from_euler(tr.roll, tr.pitch, tr.heading)
    np.testing.assert_allclose(tr.C_bt, frames.C_nt(tr.alpha) @ C_bn, atol=1e-14)
    # velocity is the derivative of position; alpha' = -lon' sin(lat) (central differences)
    r = tr.r_ecef
    dr = (r[:-4] - 8 * r[1:-3] + 8 * r[3:-1] - r[4:]) / (12 * tr.dt)  # 4th-order central difference
    np.testing.assert_allclose(dr, tr.v_ecef[2:-2], atol=1e-4)
    da = (tr.alpha[2:] - tr.alpha[:-2]) / (2 * tr.dt)
    dlon = (tr.lon[2:] - tr.lon[:-2]) / (2 * tr.dt)
    np.testing.assert_allclose(da, -dlon * np.sin(tr.lat[1:-1]), atol=1e-11)
    np.testing.assert_allclose(tr.g, earth.normal_gravity(tr.lat, tr.h))
    np.testing.assert_allclose(tr.load_factor, -tr.f_b[:, 2] / tr.g)
    # rest: on the runway before brake release the specific force is gravity reaction only
    assert np.allclose(tr.f_b[0], [0, 0, -tr.g[0]], atol=1e-9)
    with pytest.raises(ValueError, match="writeable|read-only"):
        tr.h[0] = 0.0


def test_thesis_profiles_durations_and_envelopes(thesis_profiles):
    for name, tr in thesis_profiles.items():
        assert tr.t[0] == 0.0 and tr.t[-1] == 7200.0 and tr.dt == 0.1 and len(tr) == 72001, name
    f = thesis_profiles["fighter"]
    assert 5.5 < f.load_factor.max() < 6.5  # several 4-6 g turns
    assert np.sum(np.diff((f.load_factor > 3.8).astype(int)) == 1) >= 6  # at least six >= 4 g events
    assert 29000 < f.h.max() <= 30000.5
    # from and back to Holloman, at rest at both ends
    r0 = earth.geodetic_to_ecef(np.radians(HOLLOMAN[0]), np.radians(HOLLOMAN[1]), HOLLOMAN[2])
    assert np.linalg.norm(f.r_ecef[0] - r0) < 1.0
    assert np.linalg.norm(f.r_ecef[-1] - r0) < 3 * earth.FT_PER_NMI
    assert np.linalg.norm(f.v_enu[0]) == 0.0 and np.linalg.norm(f.v_enu[-1]) == 0.0
    s = thesis_profiles["straight"]
    assert np.ptp(s.heading) < 1e-9 and np.ptp(s.h) < 1e-6 and np.ptp(s.load_factor) < 1e-3
    r = thesis_profiles["racetrack"]
    assert np.ptp(r.h) < 1e-6 and abs(np.degrees(r.roll)).max() == pytest.approx(30.0, abs=0.5)


def test_wander_angle_starts_at_zero(thesis_profiles):
    for tr in thesis_profiles.values():
        assert tr.alpha[0] == 0.0


def test_build_is_cached_and_subsample_index_at():
    a = profiles.build_profile("straight")
    assert profiles.build_profile("straight") is a and profiles.build_profile("straight", 0.1) is a
    s = a.subsample(1.0)
    assert s.dt == pytest.approx(1.0) and len(s) == 7201
    np.testing.assert_array_equal(s.h, a.h[::10])
    assert a.index_at(12.34) == 123
    with pytest.raises(IndexError, match="7300"):
        a.index_at(7300)
    with pytest.raises(ValueError, match="0.15"):
        a.subsample(0.15)


@pytest.mark.parametrize(
    "segment, match",
    [
        ({"type": "barrel_roll", "duration_s": 10}, "barrel_roll"),
        ({"type": "level", "duration_s": -5}, "-5"),
        ({"type": "level", "duration_s": 5, "speed": 3}, "'speed'"),
        ({"type": "turn", "bank_deg": 30}, "heading_change_deg"),
        ({"type": "turn", "bank_deg": 95, "heading_change_deg": 10}, "95"),
        ({"type": "climb", "to_altitude_ft": 9000, "gamma_deg": -3}, "-3"),
        ({"type": "s_turns", "bank_deg": 30, "heading_change_deg": 40, "count": 0}, "count"),
    ],
)
def test_malformed_table_names_the_bad_value(segment, match):
    doc = {**MANOEUVRES, "segments": [segment]}
    with pytest.raises(ValueError, match=match):
        profiles.parse_profile_spec(doc)


def test_unknown_profile_and_bad_duration():
    with pytest.raises(ValueError, match="nosuch"):
        profiles.build_profile("nosuch")
    doc = {**MANOEUVRES, "segments": [{"type": "park", "duration_s": 5}]}
    with pytest.raises(ValueError, match="5.000 s"):
        profiles.generate(profiles.parse_profile_spec(doc))
    doc = {**MANOEUVRES, "start": {**MANOEUVRES["start"], "speed_kt": 300, "h_ft": 9000},
           "segments": [{"type": "dive", "to_altitude_ft": 8000, "gamma_deg": -30, "entry_g": 3}]}
    with pytest.raises(ValueError, match="load factor|too small"):
        profiles.generate(profiles.parse_profile_spec(doc))
