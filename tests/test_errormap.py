"""INS error states -> ECEF errors and output quantities, checked against finite perturbations."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm

from enrs.models.errormap import (
    INS_STATES,
    OUTPUT_NAMES,
    USER_STATES,
    ecef_error_matrices,
    local_maps,
    output_matrix,
)
from enrs.models.states import State, StateSet
from enrs.scenario import earth, frames

LAT, LON, H, ALPHA = np.radians(32.85), np.radians(-106.1), 20000.0, 0.7
V_T = np.array([620.0, -410.0, 15.0])


def one_sample(lat=LAT, lon=LON, h=H, alpha=ALPHA, v_t=V_T):
    c_te = frames.C_te(lat, lon, alpha)
    v_enu = frames.C_nt(alpha).T @ v_t
    return SimpleNamespace(
        t=np.array([0.0]),
        lat=np.array([lat]),
        lon=np.array([lon]),
        h=np.array([h]),
        alpha=np.array([alpha]),
        v_t=v_t[None],
        v_enu=v_enu[None],
        r_ecef=earth.geodetic_to_ecef(lat, lon, h)[None],
        v_ecef=(c_te @ v_t)[None],
        C_te=c_te[None],
    )


def ins_set(extra=()):
    names = list(extra) + list(INS_STATES) + ["dh_L"]
    return StateSet("test", tuple(State(n, n, "", "") for n in names))


SCALE = {
    "dtheta_x": 1e-5, "dtheta_y": -2e-5, "dtheta_z": 3e-5, "phi_x": 4e-5, "phi_y": -3e-5, "phi_z": 8e-5,
    "dV_x": 1.5, "dV_y": -2.0, "dV_z": 0.5, "dh": 80.0,
}  # fmt: skip


def exact_perturbation(x: dict, lat=LAT, lon=LON, h=H, alpha=ALPHA, v_t=V_T):
    """Indicated position, wander angle and velocity from finite (not linearized) state values."""
    dth_t = np.array([x["dtheta_x"], x["dtheta_y"], x["dtheta_z"]])
    dth_n = frames.C_nt(alpha).T @ dth_t
    dlat = -dth_n[0]
    dlon = dth_n[1] / np.cos(lat)
    dalpha = dth_n[2] - dlon * np.sin(lat)
    lat_c, lon_c, alpha_c, h_c = lat + dlat, lon + dlon, alpha + dalpha, h + x["dh"]
    v_c = v_t + np.array([x["dV_x"], x["dV_y"], x["dV_z"]])
    return lat_c, lon_c, h_c, alpha_c, v_c


def test_dtheta_is_the_true_to_computer_rotation():
    # the (dlat, dlon, dalpha) implied by dtheta rebuild C_e^c = (I - [dtheta x]) C_e^t
    x = SCALE
    lat_c, lon_c, _, alpha_c, _ = exact_perturbation(x)
    C_et = frames.C_te(LAT, LON, ALPHA).T
    C_ec = frames.C_te(lat_c, lon_c, alpha_c).T
    dth = frames.vee(np.eye(3) - C_ec @ C_et.T)
    want = np.array([x["dtheta_x"], x["dtheta_y"], x["dtheta_z"]])
    np.testing.assert_allclose(dth, want, rtol=1e-4)


@pytest.mark.parametrize("alpha", [0.0, 0.7, -2.3])
def test_position_and_velocity_map_match_finite_perturbation(alpha):
    traj = one_sample(alpha=alpha)
    states = ins_set()
    Mp, Mv = ecef_error_matrices(traj, 0, states)
    errs = []
    for s in (1.0, 0.1):
        x = {n: s * v for n, v in SCALE.items()}
        vec = np.zeros(len(states))
        for n, v in x.items():
            vec[states.index(n)] = v
        lat_c, lon_c, h_c, alpha_c, v_c = exact_perturbation(x, alpha=alpha)
        dr = earth.geodetic_to_ecef(lat_c, lon_c, h_c) - earth.geodetic_to_ecef(LAT, LON, H)
        dv = frames.C_te(lat_c, lon_c, alpha_c) @ v_c - frames.C_te(LAT, LON, alpha) @ V_T
        errs.append((np.linalg.norm(dr - Mp @ vec) / np.linalg.norm(dr), np.linalg.norm(dv - Mv @ vec)))
        # first order: relative position error ~ |dtheta|, velocity residual ~ |dtheta| |dV|
        assert errs[-1][0] < 1e-4 * s
        assert errs[-1][1] < 1e-3 * s**2
    # residuals shrink quadratically (x0.1 in the state -> x0.01 in the absolute residual)
    assert errs[1][0] < 0.2 * errs[0][0] + 1e-12


def test_position_map_matches_table_b1_at_zero_wander():
    # alpha = 0: dp_x (east) = R dtheta_y, dp_y (north) = -R dtheta_x (Table B.1 rows 1-2)
    traj = one_sample(alpha=0.0)
    P, _, _ = local_maps(traj, 0)
    rn, re = earth.radii(LAT)
    c_en = earth.C_ne(LAT, LON).T
    p_enu = c_en @ P
    i = {n: j for j, n in enumerate(INS_STATES)}
    assert p_enu[0, i["dtheta_y"]] == pytest.approx(re + H)
    assert p_enu[1, i["dtheta_x"]] == pytest.approx(-(rn + H))
    assert p_enu[2, i["dh"]] == pytest.approx(1.0)


@pytest.mark.parametrize("alpha", [0.0, 1.1])
def test_table_b1_position_rates_give_the_velocity_error(alpha):
    # dtheta_x' = -C_RY dV_y, dtheta_y' = C_RX dV_x (Table B.1) through the latitude/longitude
    # rows must give the north/east velocity error C_t^n dV (to the neglected torsion, ~e^2)
    traj = one_sample(alpha=alpha)
    O = output_matrix(traj, 0, ins_set())
    states = ins_set()
    c_rx, c_ry, _ = frames.curvature_terms(LAT, H, alpha)
    dV = np.array([1.0, -0.6, 0.0])
    rate = np.zeros(len(states))
    rate[states.index("dtheta_x")] = -c_ry * dV[1]
    rate[states.index("dtheta_y")] = c_rx * dV[0]
    v_en = frames.C_nt(alpha).T @ dV
    np.testing.assert_allclose([O[1] @ rate, O[0] @ rate], v_en[:2], rtol=1e-2)


def test_output_rows_match_finite_perturbation():
    traj = one_sample()
    states = ins_set(extra=("rrs_br",))
    O = output_matrix(traj, 0, states)
    assert O.shape == (9, len(states))
    assert not O[:, states.index("rrs_br")].any()
    rn, re = earth.radii(LAT)
    roll, pitch, heading = 0.0, 0.0, np.radians(40.0)
    C_bn = frames.C_bn_from_euler(roll, pitch, heading)
    C_bt = frames.C_nt(ALPHA) @ C_bn
    for s in (1.0, 0.1):
        x = {n: s * v for n, v in SCALE.items()}
        vec = np.zeros(len(states))
        for n, v in x.items():
            vec[states.index(n)] = v
        lin = O @ vec
        lat_c, lon_c, h_c, alpha_c, v_c = exact_perturbation(x)
        phi = np.array([x["phi_x"], x["phi_y"], x["phi_z"]])
        C_bp = expm(-frames.skew(phi)) @ C_bt  # C_t^p = exp(-[phi x]) applied to the true attitude
        C_bn_ind = frames.C_nt(alpha_c).T @ C_bp  # platform read against the computer's geographic frame
        eps = frames.vee(np.eye(3) - C_bn_ind @ C_bn.T) * earth.ARCSEC_PER_RAD
        _, _, heading_ind = frames.euler_from_C_bn(C_bn_ind)
        exact = np.concatenate(
            [
                [(lat_c - LAT) * (rn + H), (lon_c - LON) * np.cos(LAT) * (re + H), h_c - H],
                frames.C_nt(alpha_c).T @ v_c - frames.C_nt(ALPHA).T @ V_T,
                eps,
            ]
        )
        scale = np.abs(exact) + 1e-9
        assert np.all(np.abs(lin - exact) / scale < 2e-3 * s), dict(
            zip(OUTPUT_NAMES, lin - exact, strict=True)
        )
        # the azimuth row is the heading error (exact in the level attitude used here)
        dpsi = (heading_ind - heading) * earth.ARCSEC_PER_RAD
        assert lin[8] == pytest.approx(dpsi, rel=2e-3 * s)


def test_azimuth_is_phi_z_minus_dtheta_z_plus_meridian_convergence():
    traj = one_sample()
    states = ins_set()
    O = output_matrix(traj, 0, states) / earth.ARCSEC_PER_RAD
    az = O[OUTPUT_NAMES.index("azimuth")]
    assert az[states.index("phi_z")] == pytest.approx(1.0)
    assert az[states.index("dtheta_z")] == pytest.approx(-1.0)
    # d(azimuth)/d(dtheta_N) = tan(lat), dtheta_N = sin(a) dtheta_x + cos(a) dtheta_y
    assert az[states.index("dtheta_x")] == pytest.approx(np.tan(LAT) * np.sin(ALPHA))
    assert az[states.index("dtheta_y")] == pytest.approx(np.tan(LAT) * np.cos(ALPHA))


def test_missing_ins_state_is_a_clear_error():
    traj = one_sample()
    states = StateSet("bad", tuple(State(n, n, "", "") for n in USER_STATES if n != "dh"))
    with pytest.raises(KeyError, match="dh"):
        ecef_error_matrices(traj, 0, states)
    with pytest.raises(KeyError, match="phi_x"):
        output_matrix(traj, 0, states)
    with pytest.raises(IndexError, match="sample 5"):
        local_maps(traj, 5)


def test_maps_on_the_fighter_profile():
    from enrs.scenario import profiles

    traj = profiles.build_profile("fighter", dt=1.0)
    states = ins_set()
    for k in np.linspace(0, len(traj.t) - 1, 7).astype(int):
        lat, lon, h, alpha, v_t = traj.lat[k], traj.lon[k], traj.h[k], traj.alpha[k], traj.v_t[k]
        np.testing.assert_allclose(traj.C_te[k], frames.C_te(lat, lon, alpha), atol=1e-12)
        Mp, Mv = ecef_error_matrices(traj, int(k), states)
        x = {n: 0.1 * v for n, v in SCALE.items()}
        vec = np.zeros(len(states))
        for n, v in x.items():
            vec[states.index(n)] = v
        lat_c, lon_c, h_c, alpha_c, v_c = exact_perturbation(x, lat, lon, h, alpha, v_t)
        dr = earth.geodetic_to_ecef(lat_c, lon_c, h_c) - earth.geodetic_to_ecef(lat, lon, h)
        dv = frames.C_te(lat_c, lon_c, alpha_c) @ v_c - frames.C_te(lat, lon, alpha) @ v_t
        assert np.linalg.norm(dr - Mp @ vec) < 1e-5 * np.linalg.norm(dr)
        assert np.linalg.norm(dv - Mv @ vec) < 1e-5
