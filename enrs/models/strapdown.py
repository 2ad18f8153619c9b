"""Nonlinear strapdown navigation used to verify the linear LN-93 error model (Table B.1).

Mechanization (ECEF, exact; Titterton & Weston 2004, sec. 3.5.3), with WGS-84 normal
gravity (gravitation plus centrifugal, :func:`enrs.scenario.earth.normal_gravity`, along the
ellipsoid normal)::

    r_dot = v + c_h u,     v_dot = C_be f_b + g(r) - 2 Omega x v + c_v u,
    C_be_dot = C_be [w_ib_b x] - [Omega x] C_be,
    alpha_dot = -v_E tan(lat) / (R_E + h)        (wander angle, keeps rho_z = 0)

``u`` is the up normal at the computed position. ``c_h`` and ``c_v`` are Litton's
baro-inertial vertical channel corrections in the form whose error equations are Table
B.1 rows 9-13 (see :mod:`enrs.models.ln93_core`): with the baro altimeter reading the
1 s lagged altitude plus its error, ``h_B = h_L,true + dh_B``, and its rate
``r_B = (h_true - h_L,true)/tau_L + d(dh_B)/dt``, the loop error is
``e = h_L - S4 - h_B`` and::

    c_h = -k1 e - S4,   c_v = -k2 e - S3,   h_L_dot = (h - h_L) / tau_L,
    S3_dot = k3 e,      S4_dot = k4 (h - h_L - tau_L r_B) + (k4 - 1) S4.

An ECEF solution is the same nonlinear solution a wander-azimuth computer produces
(same kinematics, exact), so its errors are those Table B.1 describes. The computer
frame c is the wander frame at the computed latitude, longitude and wander angle; the
platform frame p is the frame the computed attitude refers to: ``C_b^p`` = the
numbers ``C_te(computed)^T C_be(computed)``. The error states are (ln93_core):
``C_t^c = I - [dtheta x]``, ``C_t^p = I - [phi x]``, ``dV = V_c(c components) - V(t)``.

Runs are batched: run 0 is the error-free truth (or the reference solution of a
recorded trajectory); the baro reference of every run is taken from run 0. State
vector of one run: r (3, ft), v (3, ft/s), q_be (4, scalar first), alpha, h_L, S3, S4.
Sensor errors are defined measured-minus-true in body axes (``b_g``, ``b_a``).

:func:`integrate` runs a numba form of its RK4 loop for the two sensor sources of this module
(:func:`recorded_sensors`, :func:`maneuver_sensors`): the same equations and operation order
on floats, equal to the numpy loop to round-off and over 100 times faster (a 2-hour profile
at 0.1 s, three runs: about 0.4 s instead of 70 s). The numpy loop stays the reference (``compiled=False``,
or ``ENRS_COMPILED=0``) and runs any other sensor callable.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from enrs.scenario import earth, frames

__all__ = [
    "NSTATE",
    "SensorErrors",
    "quat_to_dcm",
    "dcm_to_quat",
    "pack_state",
    "derivative",
    "integrate",
    "error_states",
    "perturb",
    "error_rate",
    "TrajectoryTerms",
    "trajectory_terms",
    "maneuver_sensors",
    "recorded_sensors",
]

NSTATE = 14
_R, _V, _Q, _AL, _HL, _S3, _S4 = slice(0, 3), slice(3, 6), slice(6, 10), 10, 11, 12, 13


@dataclass(frozen=True)
class SensorErrors:
    """Constant sensor errors and baro error per run (measured minus true).

    Parameters
    ----------
    gyro_bias : ndarray (m, 3)
        Gyro bias, body axes, rad/s.
    accel_bias : ndarray (m, 3)
        Accelerometer bias, body axes, ft/s^2.
    baro0 : ndarray (m,)
        Initial baro error dh_B(0), ft; it decays as exp(-t / tau_baro_rate_s), i.e. the
        deterministic part of the first-order Markov baro model that Table B.2 (13,23) assumes.
    """

    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    baro0: np.ndarray

    @staticmethod
    def zeros(m: int) -> SensorErrors:
        """No errors for ``m`` runs."""
        if m < 1:
            raise ValueError(f"number of runs must be positive, got {m!r}")
        return SensorErrors(np.zeros((m, 3)), np.zeros((m, 3)), np.zeros(m))


# --- small rotation helpers -------------------------------------------------------
def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """DCM (..., 3, 3) of quaternion(s) ``q`` (..., 4), scalar first, normalised first."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    a, b, c, d = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)], -1),
            np.stack([2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)], -1),
            np.stack([2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d], -1),
        ],
        -2,
    )


def dcm_to_quat(C: np.ndarray) -> np.ndarray:
    """Quaternion (..., 4), scalar first, non-negative scalar part, of DCM(s) ``C``."""
    C = np.asarray(C, dtype=float)
    tr = np.trace(C, axis1=-2, axis2=-1)
    # Shepperd: choose the largest of 4 candidates for numerical robustness
    cand = np.stack([tr, C[..., 0, 0], C[..., 1, 1], C[..., 2, 2]], -1)
    i = np.argmax(cand, axis=-1)
    q = np.empty(C.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(1.0 + 2.0 * np.take_along_axis(cand, i[..., None], -1)[..., 0] - tr, 1e-300))
    # scalar-largest
    q0 = np.stack([s, (C[..., 2, 1] - C[..., 1, 2]) / s, (C[..., 0, 2] - C[..., 2, 0]) / s,
                   (C[..., 1, 0] - C[..., 0, 1]) / s], -1)
    q1 = np.stack([(C[..., 2, 1] - C[..., 1, 2]) / s, s, (C[..., 0, 1] + C[..., 1, 0]) / s,
                   (C[..., 0, 2] + C[..., 2, 0]) / s], -1)
    q2 = np.stack([(C[..., 0, 2] - C[..., 2, 0]) / s, (C[..., 0, 1] + C[..., 1, 0]) / s, s,
                   (C[..., 1, 2] + C[..., 2, 1]) / s], -1)
    q3 = np.stack([(C[..., 1, 0] - C[..., 0, 1]) / s, (C[..., 0, 2] + C[..., 2, 0]) / s,
                   (C[..., 1, 2] + C[..., 2, 1]) / s, s], -1)
    q = np.choose(i[..., None], [q0, q1, q2, q3]) * 0.5
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def _rotvec_dcm(x: np.ndarray) -> np.ndarray:
    """exp([x x]) (Rodrigues), (..., 3, 3)."""
    x = np.asarray(x, dtype=float)
    th = np.linalg.norm(x, axis=-1)[..., None, None]
    K = frames.skew(x)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(th > 1e-8, np.sin(th) / np.where(th > 0, th, 1), 1 - th**2 / 6)
        b = np.where(th > 1e-8, (1 - np.cos(th)) / np.where(th > 0, th, 1) ** 2, 0.5 - th**2 / 24)
    return np.eye(3) + a * K + b * (K @ K)


def _small_angle(M: np.ndarray) -> np.ndarray:
    """Rotation vector x with M = exp(-[x x]) (the 'vector angle from' convention), (..., 3)."""
    # log map: angle from the trace, axis from the antisymmetric part
    v = frames.vee(M)
    s = np.linalg.norm(v, axis=-1)
    c = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    th = np.arctan2(s, c)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(s > 1e-12, th / np.where(s > 0, s, 1), 1.0)
    return -v * f[..., None]


def pack_state(r, v, C_be, alpha, h_L, S3=0.0, S4=0.0) -> np.ndarray:
    """One or more run states (..., NSTATE) from position, velocity, attitude and loop states."""
    r = np.asarray(r, float)
    out = np.zeros(r.shape[:-1] + (NSTATE,))
    out[..., _R] = r
    out[..., _V] = v
    out[..., _Q] = dcm_to_quat(C_be)
    out[..., _AL] = alpha
    out[..., _HL] = h_L
    out[..., _S3] = S3
    out[..., _S4] = S4
    return out


# --- dynamics ---------------------------------------------------------------------
def _geodetic_fast(x, y, z):
    """Geodetic lat, lon, h of ECEF components (Bowring, two passes: < 1e-14 rad below 100 km)."""
    p = np.sqrt(x * x + y * y)
    lon = np.arctan2(y, x)
    ep2 = earth.E2 / (1.0 - earth.E2)
    beta = np.arctan2(z, (1.0 - earth.FLATTENING) * p)
    for _ in range(2):
        sb, cb = np.sin(beta), np.cos(beta)
        lat = np.arctan2(z + ep2 * earth.B * sb**3, p - earth.E2 * earth.A * cb**3)
        beta = np.arctan2((1.0 - earth.FLATTENING) * np.sin(lat), np.cos(lat))
    sl, cl = np.sin(lat), np.cos(lat)
    n = earth.A / np.sqrt(1.0 - earth.E2 * sl * sl)
    h = p * cl + z * sl - earth.A * earth.A / n
    return lat, lon, h, sl, cl, n


def derivative(X, f_b, w_b, errors: SensorErrors, vc, t: float) -> np.ndarray:
    """Time derivative of the batched run states ``X`` (m, NSTATE).

    Parameters
    ----------
    X : ndarray (m, NSTATE)
        Run states; run 0 is the truth / reference (it supplies the baro reference).
    f_b, w_b : ndarray (3,)
        True specific force (ft/s^2) and body rate (rad/s) in body axes at time ``t``.
    errors : SensorErrors
        Per-run gyro and accelerometer biases and baro error.
    vc : VerticalChannel or None
        Baro loop gains; ``None`` gives a free (unaided) vertical channel.
    t : float
        Time, s (for the baro error's decay).
    """
    # written on component columns: this is the inner loop of every verification run
    lat, lon, h, sl, cl, n = _geodetic_fast(X[:, 0], X[:, 1], X[:, 2])
    co, so = np.cos(lon), np.sin(lon)
    ux, uy, uz = cl * co, cl * so, sl
    vx, vy, vz = X[:, 3], X[:, 4], X[:, 5]
    a, b, c, d = X[:, 6], X[:, 7], X[:, 8], X[:, 9]
    fb = f_b[None, :] + errors.accel_bias
    wb = w_b[None, :] + errors.gyro_bias
    f1, f2, f3 = fb[:, 0], fb[:, 1], fb[:, 2]
    aa, bb, cc, dd = a * a, b * b, c * c, d * d
    bc, bd, cd, ab, ac, ad = b * c, b * d, c * d, a * b, a * c, a * d
    fex = (aa + bb - cc - dd) * f1 + 2 * (bc - ad) * f2 + 2 * (bd + ac) * f3
    fey = 2 * (bc + ad) * f1 + (aa - bb + cc - dd) * f2 + 2 * (cd - ab) * f3
    fez = 2 * (bd - ac) * f1 + 2 * (cd + ab) * f2 + (aa - bb - cc + dd) * f3
    qn = aa + bb + cc + dd  # quat_to_dcm normalises; scale the rotated vector the same way
    g = earth.normal_gravity(lat, h)
    om = earth.OMEGA_E
    dX = np.empty_like(X)
    dX[:, 0], dX[:, 1], dX[:, 2] = vx, vy, vz
    dX[:, 3] = fex / qn - g * ux + 2 * om * vy
    dX[:, 4] = fey / qn - g * uy - 2 * om * vx
    dX[:, 5] = fez / qn - g * uz
    # q_dot = 1/2 q (x) [0, w_b] - 1/2 [0, Omega] (x) q
    wx, wy, wz = wb[:, 0], wb[:, 1], wb[:, 2]
    dX[:, 6] = 0.5 * (-b * wx - c * wy - d * wz + d * om)
    dX[:, 7] = 0.5 * (a * wx + c * wz - d * wy + c * om)
    dX[:, 8] = 0.5 * (a * wy - b * wz + d * wx - b * om)
    dX[:, 9] = 0.5 * (a * wz + b * wy - c * wx - a * om)
    v_e = -so * vx + co * vy
    dX[:, _AL] = -v_e * sl / (cl * (n + h))
    if vc is None:
        dX[:, _HL:] = 0.0
        return dX
    hL, S3, S4 = X[:, _HL], X[:, _S3], X[:, _S4]
    tau = vc.tau_lag_s
    decay = np.exp(-t / vc.tau_baro_rate_s)
    h_B = hL[0] + errors.baro0 * decay
    r_B = (h[0] - hL[0]) / tau - errors.baro0 * decay / vc.tau_baro_rate_s
    e = hL - S4 - h_B
    ch = -vc.k1 * e - S4
    cv = -vc.k2 * e - S3
    dX[:, 0] += ch * ux
    dX[:, 1] += ch * uy
    dX[:, 2] += ch * uz
    dX[:, 3] += cv * ux
    dX[:, 4] += cv * uy
    dX[:, 5] += cv * uz
    dX[:, _HL] = (h - hL) / tau
    dX[:, _S3] = vc.k3 * e
    dX[:, _S4] = vc.k4 * (h - hL - tau * r_B) + (vc.k4 - 1.0) * S4
    return dX


SensorFn = Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]]


def integrate(X0, dt: float, nsteps: int, sensors: SensorFn, errors: SensorErrors, vc=None,
              out_every: int = 1, t0: float = 0.0, compiled: bool | None = None):
    """RK4 integration of the batched runs.

    Parameters
    ----------
    X0 : ndarray (m, NSTATE)
        Initial run states (run 0 = truth / reference).
    dt : float
        Step, s.
    nsteps : int
        Number of steps.
    sensors : callable ``(t, X_truth) -> (f_b, w_b)``
        True sensor outputs at time ``t``; ``X_truth`` is run 0's state at that RK stage
        (closed-loop maneuver generation uses it, recorded sensors ignore it).
    errors : SensorErrors
    vc : VerticalChannel or None
    out_every : int
        Keep every ``out_every``-th state.
    t0 : float
    compiled : bool or None
        Run the numba form of this loop (:func:`_rk4_kernel`: the same equations, stage
        times and operation order, equal to round-off). It needs ``sensors`` from
        :func:`recorded_sensors` or :func:`maneuver_sensors` and numba. ``None`` (default)
        uses it when available unless ``ENRS_COMPILED=0``; ``True`` raises if it is not
        available; ``False`` runs the numpy reference loop below.

    Returns
    -------
    t_out : ndarray (n_out,)
    X_out : ndarray (n_out, m, NSTATE)
    S_out : tuple of ndarray (n_out, 3)
        True f_b and w_b at the kept samples.
    """
    if not dt > 0:
        raise ValueError(f"integration step must be positive, got {dt!r}")
    if nsteps < 0 or out_every < 1:
        raise ValueError(f"bad nsteps={nsteps!r} or out_every={out_every!r}")
    X = np.array(X0, dtype=float)
    if X.ndim != 2 or X.shape[1] != NSTATE:
        raise ValueError(f"X0 must have shape (m, {NSTATE}), got {X.shape}")
    known = isinstance(sensors, (_RecordedSensors, _ManeuverSensors))
    if compiled is None:
        compiled = USE_COMPILED and known and _rk4_kernel() is not None
    elif compiled and not (known and _rk4_kernel() is not None):
        raise ValueError("compiled integration needs numba and sensors from recorded_sensors or "
                         "maneuver_sensors")
    if compiled:
        return _integrate_compiled(X, float(dt), int(nsteps), sensors, errors, vc, int(out_every),
                                   float(t0))
    ts, xs, fs, ws = [], [], [], []
    t = t0
    for k in range(nsteps + 1):
        if k % out_every == 0:
            fb, wb = sensors(t, X[0])
            ts.append(t)
            xs.append(X.copy())
            fs.append(np.asarray(fb, float))
            ws.append(np.asarray(wb, float))
        if k == nsteps:
            break
        fb, wb = sensors(t, X[0])
        k1 = derivative(X, fb, wb, errors, vc, t)
        X2 = X + 0.5 * dt * k1
        fb, wb = sensors(t + 0.5 * dt, X2[0])
        k2 = derivative(X2, fb, wb, errors, vc, t + 0.5 * dt)
        X3 = X + 0.5 * dt * k2
        fb, wb = sensors(t + 0.5 * dt, X3[0])
        k3 = derivative(X3, fb, wb, errors, vc, t + 0.5 * dt)
        X4 = X + dt * k3
        fb, wb = sensors(t + dt, X4[0])
        k4 = derivative(X4, fb, wb, errors, vc, t + dt)
        X = X + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        X[:, _Q] /= np.linalg.norm(X[:, _Q], axis=-1, keepdims=True)
        t = t0 + (k + 1) * dt
    return np.array(ts), np.array(xs), (np.array(fs), np.array(ws))


# --- compiled integration ---------------------------------------------------------
# The RK4 loop above spends ~99 % of its time in numpy call overhead on (m, 14) arrays
# (72 000 steps for a 2-h profile at 0.1 s). Below is the same loop written on floats for
# numba: the same equations, stage times and operation order as derivative(), integrate()
# and the two sensor sources (whose numpy forms stay the reference; tests/test_strapdown.py
# checks both paths agree to round-off).

#: Whether :func:`integrate` uses the compiled loop by default (``ENRS_COMPILED=0`` turns it off).
USE_COMPILED = os.environ.get("ENRS_COMPILED", "1") != "0"
_KERNEL: dict = {}
_MODE_RECORDED, _MODE_MANEUVER = 0, 1
# constants of _geodetic_fast and earth.normal_gravity, frozen into the kernel
_A, _B, _E2, _F, _OM = earth.A, earth.B, earth.E2, earth.FLATTENING, earth.OMEGA_E
_EP2 = earth.E2 / (1.0 - earth.E2)
_GAMMA_E, _K_SOM, _M_GEOD = earth.GAMMA_E, earth._K_SOMIGLIANA, earth._M_GEOD
# vertical-channel parameters in the kernel's array: tau_lag_s, tau_baro_rate_s, k1, k2, k3, k4
_VC_FIELDS = ("tau_lag_s", "tau_baro_rate_s", "k1", "k2", "k3", "k4")
_TAU, _TAU_B, _K1, _K2, _K3, _K4 = range(len(_VC_FIELDS))


def _k_geodetic(x, y, z):  # pragma: no cover - compiled
    """:func:`_geodetic_fast` of one position."""
    p = math.sqrt(x * x + y * y)
    lon = math.atan2(y, x)
    beta = math.atan2(z, (1.0 - _F) * p)
    lat = beta
    for _ in range(2):
        sb, cb = math.sin(beta), math.cos(beta)
        lat = math.atan2(z + _EP2 * _B * sb**3, p - _E2 * _A * cb**3)
        beta = math.atan2((1.0 - _F) * math.sin(lat), math.cos(lat))
    sl, cl = math.sin(lat), math.cos(lat)
    n = _A / math.sqrt(1.0 - _E2 * sl * sl)
    h = p * cl + z * sl - _A * _A / n
    return lat, lon, h, sl, cl, n


def _k_gravity(lat, h):  # pragma: no cover - compiled
    """:func:`enrs.scenario.earth.normal_gravity` of one point."""
    s2 = math.sin(lat) ** 2
    g = _GAMMA_E * (1.0 + _K_SOM * s2) / math.sqrt(1.0 - _E2 * s2)
    return g * (1.0 - 2.0 / _A * (1.0 + _F + _M_GEOD - 2.0 * _F * s2) * h + 3.0 * h**2 / _A**2)


def _k_derivative(X, f_b, w_b, gb, ab, baro0, vcp, has_vc, t, dX):  # pragma: no cover - compiled
    """:func:`derivative` into ``dX``; ``vcp`` holds the ``_VC_FIELDS``, ``has_vc`` False = vc None."""
    om = _OM
    h0 = 0.0
    hL0 = X[0, _HL]
    for i in range(X.shape[0]):
        lat, lon, h, sl, cl, n = _k_geodetic(X[i, 0], X[i, 1], X[i, 2])
        if i == 0:
            h0 = h  # run 0 comes first: its altitude is the baro reference of every run
        co, so = math.cos(lon), math.sin(lon)
        ux, uy, uz = cl * co, cl * so, sl
        vx, vy, vz = X[i, 3], X[i, 4], X[i, 5]
        a, b, c, d = X[i, 6], X[i, 7], X[i, 8], X[i, 9]
        f1, f2, f3 = f_b[0] + ab[i, 0], f_b[1] + ab[i, 1], f_b[2] + ab[i, 2]
        aa, bb, cc, dd = a * a, b * b, c * c, d * d
        bc, bd, cd, ab_, ac, ad = b * c, b * d, c * d, a * b, a * c, a * d
        fex = (aa + bb - cc - dd) * f1 + 2 * (bc - ad) * f2 + 2 * (bd + ac) * f3
        fey = 2 * (bc + ad) * f1 + (aa - bb + cc - dd) * f2 + 2 * (cd - ab_) * f3
        fez = 2 * (bd - ac) * f1 + 2 * (cd + ab_) * f2 + (aa - bb - cc + dd) * f3
        qn = aa + bb + cc + dd
        g = _k_gravity(lat, h)
        dX[i, 0], dX[i, 1], dX[i, 2] = vx, vy, vz
        dX[i, 3] = fex / qn - g * ux + 2 * om * vy
        dX[i, 4] = fey / qn - g * uy - 2 * om * vx
        dX[i, 5] = fez / qn - g * uz
        wx, wy, wz = w_b[0] + gb[i, 0], w_b[1] + gb[i, 1], w_b[2] + gb[i, 2]
        dX[i, 6] = 0.5 * (-b * wx - c * wy - d * wz + d * om)
        dX[i, 7] = 0.5 * (a * wx + c * wz - d * wy + c * om)
        dX[i, 8] = 0.5 * (a * wy - b * wz + d * wx - b * om)
        dX[i, 9] = 0.5 * (a * wz + b * wy - c * wx - a * om)
        v_e = -so * vx + co * vy
        dX[i, _AL] = -v_e * sl / (cl * (n + h))
        if not has_vc:
            dX[i, _HL] = dX[i, _S3] = dX[i, _S4] = 0.0
            continue
        hL, S3, S4 = X[i, _HL], X[i, _S3], X[i, _S4]
        tau = vcp[_TAU]
        decay = math.exp(-t / vcp[_TAU_B])
        h_B = hL0 + baro0[i] * decay
        r_B = (h0 - hL0) / tau - baro0[i] * decay / vcp[_TAU_B]
        e = hL - S4 - h_B
        ch = -vcp[_K1] * e - S4
        cv = -vcp[_K2] * e - S3
        dX[i, 0] += ch * ux
        dX[i, 1] += ch * uy
        dX[i, 2] += ch * uz
        dX[i, 3] += cv * ux
        dX[i, 4] += cv * uy
        dX[i, 5] += cv * uz
        dX[i, _HL] = (h - hL) / tau
        dX[i, _S3] = vcp[_K3] * e
        dX[i, _S4] = vcp[_K4] * (h - hL - tau * r_B) + (vcp[_K4] - 1.0) * S4


def _k_recorded(t, S, t_first, dt, f_b, w_b):  # pragma: no cover - compiled
    """:class:`_RecordedSensors` at ``t`` into ``f_b``, ``w_b``."""
    x = (t - t_first) / dt
    k = min(max(int(math.floor(x)), 1), S.shape[0] - 3)
    u = x - k
    w0 = -u * (u - 1) * (u - 2) / 6
    w1 = (u + 1) * (u - 1) * (u - 2) / 2
    w2 = -(u + 1) * u * (u - 2) / 2
    w3 = (u + 1) * u * (u - 1) / 6
    for j in range(3):
        f_b[j] = w0 * S[k - 1, j] + w1 * S[k, j] + w2 * S[k + 1, j] + w3 * S[k + 2, j]
        w_b[j] = w0 * S[k - 1, j + 3] + w1 * S[k, j + 3] + w2 * S[k + 1, j + 3] + w3 * S[k + 2, j + 3]


def _k_maneuver(X, rate, accel, climb, tau_att, tau_climb, f_b, w_b):  # pragma: no cover - compiled
    """:class:`_ManeuverSensors` at truth state ``X`` (NSTATE,) and the commands at that time.

    Matrices are tuples of rows (numba compiles a nested ``np.array`` literal slowly).
    """
    lat, lon, h, sl, cl, n = _k_geodetic(X[0], X[1], X[2])
    co, so = math.cos(lon), math.sin(lon)
    Cne = ((-so, -sl * co, cl * co), (co, -sl * so, cl * so), (0.0, cl, sl))
    ve = Cne[0][0] * X[3] + Cne[1][0] * X[4] + Cne[2][0] * X[5]
    vn = Cne[0][1] * X[3] + Cne[1][1] * X[4] + Cne[2][1] * X[5]
    vu = Cne[0][2] * X[3] + Cne[1][2] * X[4] + Cne[2][2] * X[5]
    rn = n * (1.0 - _E2) / (1.0 - _E2 * sl * sl)
    g = _k_gravity(lat, h)
    w_en = (-vn / (rn + h), ve / (n + h), ve * sl / cl / (n + h))
    w_ie = (0.0, _OM * cl, _OM * sl)
    vh = math.hypot(ve, vn)
    acc = accel / max(vh, 1e-9)
    vz_dot = (climb - vu) / tau_climb
    w = (w_en[0] + 2.0 * w_ie[0], w_en[1] + 2.0 * w_ie[1], w_en[2] + 2.0 * w_ie[2])
    f_n = (-rate * vn + acc * ve + (w[1] * vu - w[2] * vn),
           rate * ve + acc * vn + (w[2] * ve - w[0] * vu),
           vz_dot + (w[0] * vn - w[1] * ve + g))
    # quat_to_dcm (normalised first), then C_b^n = C_ne^T C_be
    qn = math.sqrt(X[6] * X[6] + X[7] * X[7] + X[8] * X[8] + X[9] * X[9])
    a, b, c, d = X[6] / qn, X[7] / qn, X[8] / qn, X[9] / qn
    Cbe = ((a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)),
           (2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)),
           (2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d))
    Cbn = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Cbn[i, j] = Cne[0][i] * Cbe[0][j] + Cne[1][i] * Cbe[1][j] + Cne[2][i] * Cbe[2][j]
    # commanded attitude, _euler_dcm_bn
    roll, pitch, heading = math.atan2(rate * vh, g), math.atan2(vu, max(vh, 1e-9)), math.atan2(ve, vn)
    cf, sf, ct, st = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(heading), math.sin(heading)
    cmd = ((ct * sp, cf * cp + sf * st * sp, -sf * cp + cf * st * sp),
           (ct * cp, -cf * sp + sf * st * cp, sf * sp + cf * st * cp),
           (st, -(sf * ct), -(cf * ct)))
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = cmd[0][i] * Cbn[0, j] + cmd[1][i] * Cbn[1, j] + cmd[2][i] * Cbn[2, j]
    delta = (0.5 * (M[2, 1] - M[1, 2]), 0.5 * (M[0, 2] - M[2, 0]), 0.5 * (M[1, 0] - M[0, 1]))
    w_t = (w_ie[0] + w_en[0] + 0.0, w_ie[1] + w_en[1] + 0.0, w_ie[2] + w_en[2] + rate)
    for j in range(3):
        w_b[j] = (Cbn[0, j] * w_t[0] + Cbn[1, j] * w_t[1] + Cbn[2, j] * w_t[2]) - delta[j] / tau_att
        f_b[j] = Cbn[0, j] * f_n[0] + Cbn[1, j] * f_n[1] + Cbn[2, j] * f_n[2]


def _k_sensors(mode, t, X, S, t_first, dt_rec, cmds, taus, k, stage, f_b, w_b):  # pragma: no cover
    """The true sensor outputs of stage ``stage`` (0: t, 1: t + dt/2, 2: t + dt) of step ``k``."""
    if mode == _MODE_RECORDED:
        _k_recorded(t, S, t_first, dt_rec, f_b, w_b)
    else:
        _k_maneuver(X, cmds[k, stage, 0], cmds[k, stage, 1], cmds[k, stage, 2], taus[0], taus[1], f_b, w_b)


def _k_rk4(X, dt, times, gb, ab, baro0, vcp, has_vc, out_every, mode, S, t_first, dt_rec, cmds, taus,
           X_out, f_out, w_out):  # pragma: no cover - compiled
    """The RK4 loop of :func:`integrate` on ``X`` (m, NSTATE) in place; ``times`` (nsteps + 1, 3).

    The four stages run in one inner loop (one call site each of the derivative and the
    sensors: the compiled code is a quarter the size and compiles in a quarter the time).
    """
    m, ns = X.shape
    nsteps = times.shape[0] - 1
    K = np.empty((4, m, ns))
    Xs = np.empty((m, ns))
    f_b, w_b = np.empty(3), np.empty(3)
    # stage s starts from X + step[s] * K[s - 1] at time column when[s] (X itself for s = 0)
    step = (0.0, 0.5 * dt, 0.5 * dt, dt)
    when = (0, 1, 1, 2)
    sixth = dt / 6.0
    j = 0
    for k in range(nsteps + 1):
        # (element loops, not slice assignments: numba's slice setitem costs seconds to compile)
        for s in range(4):
            for i in range(m):
                for c in range(ns):
                    Xs[i, c] = X[i, c] if s == 0 else X[i, c] + step[s] * K[s - 1, i, c]
            ts = times[k, when[s]]
            _k_sensors(mode, ts, Xs[0], S, t_first, dt_rec, cmds, taus, k, when[s], f_b, w_b)
            if s == 0 and k % out_every == 0:  # the sensors at t_k are those of the first stage
                for i in range(m):
                    for c in range(ns):
                        X_out[j, i, c] = X[i, c]
                for c in range(3):
                    f_out[j, c], w_out[j, c] = f_b[c], w_b[c]
                j += 1
            if k == nsteps:
                break
            _k_derivative(Xs, f_b, w_b, gb, ab, baro0, vcp, has_vc, ts, K[s])
        if k == nsteps:
            break
        for i in range(m):
            for c in range(ns):
                X[i, c] = X[i, c] + sixth * (K[0, i, c] + 2.0 * K[1, i, c] + 2.0 * K[2, i, c] + K[3, i, c])
            qn = math.sqrt(X[i, 6] * X[i, 6] + X[i, 7] * X[i, 7] + X[i, 8] * X[i, 8] + X[i, 9] * X[i, 9])
            for c in range(6, 10):
                X[i, c] /= qn


_KERNEL_PARTS = ("_k_geodetic", "_k_gravity", "_k_derivative", "_k_recorded", "_k_maneuver", "_k_sensors",
                 "_k_rk4")


def _rk4_kernel():
    """The numba-compiled :func:`_k_rk4` (built once), or None without numba.

    ``cache=True`` (compiled once per machine), fastmath off (IEEE arithmetic, as numpy). The
    ``_k_*`` functions call each other by their module names, so each is rebound to its
    compiled form here, callees first, before the loop is first called and compiled.
    """
    if "rk4" not in _KERNEL:
        try:
            import numba
        except ImportError:  # numba is a dependency, but the numpy loop stays complete without it
            _KERNEL["rk4"] = None
            return None
        g = globals()
        for name in _KERNEL_PARTS:
            try:
                g[name] = numba.njit(cache=True, fastmath=False, nogil=True)(g[name])
            except RuntimeError:  # no writable cache location
                g[name] = numba.njit(cache=False, fastmath=False, nogil=True)(g[name])
        _KERNEL["rk4"] = g["_k_rk4"]
    return _KERNEL["rk4"]


def _integrate_compiled(X, dt, nsteps, sensors, errors: SensorErrors, vc, out_every, t0):
    """:func:`integrate` by :func:`_rk4_kernel` (arguments already checked)."""
    m = X.shape[0]
    # the stage times exactly as the numpy loop forms them: t_k, t_k + dt/2, t_k + dt
    tk = t0 + np.arange(nsteps + 1) * dt
    tk[0] = t0
    times = np.ascontiguousarray(np.stack([tk, tk + 0.5 * dt, tk + dt], -1))
    if isinstance(sensors, _ManeuverSensors):
        mode, S, t_first, dt_rec = _MODE_MANEUVER, np.zeros((4, 6)), 0.0, 1.0
        # the commands depend on time only: evaluated here, at the stage times, in Python
        cmds = np.array([[sensors.commands(float(t)) for t in row] for row in times])
        taus = np.array([sensors.tau_att, sensors.tau_climb])
    else:
        mode, S, t_first, dt_rec = _MODE_RECORDED, sensors.S, sensors.t_first, sensors.dt
        cmds, taus = np.zeros((1, 3, 3)), np.zeros(2)
    vcp = np.zeros(len(_VC_FIELDS)) if vc is None else np.array([float(getattr(vc, f)) for f in _VC_FIELDS])
    n_out = nsteps // out_every + 1
    X_out, f_out, w_out = np.empty((n_out, m, NSTATE)), np.empty((n_out, 3)), np.empty((n_out, 3))

    def runs(a, shape):  # a fresh writable C array: one compiled specialization
        return np.array(np.broadcast_to(np.asarray(a, float), shape), dtype=float, order="C")

    _rk4_kernel()(np.ascontiguousarray(X), dt, times, runs(errors.gyro_bias, (m, 3)),
                  runs(errors.accel_bias, (m, 3)), runs(errors.baro0, (m,)), vcp, vc is not None, out_every,
                  mode, np.array(S, dtype=float, order="C"), float(t_first), float(dt_rec), cmds, taus,
                  X_out, f_out, w_out)
    return tk[::out_every].copy(), X_out, (f_out, w_out)


# --- error states -----------------------------------------------------------------
def _nav(X):
    lat, lon, h = earth.ecef_to_geodetic(X[..., _R])
    Cte = frames.C_te(lat, lon, X[..., _AL])
    Cbe = quat_to_dcm(X[..., _Q])
    return lat, lon, h, Cte, Cbe


def error_states(Xc: np.ndarray, Xt: np.ndarray) -> np.ndarray:
    """The 13 general error states (ln93_core.GENERAL_STATES order) of computed vs true states.

    ``dtheta``: ``C_t^c = exp(-[dtheta x])``; ``phi``: ``C_t^p = exp(-[phi x])`` with
    ``C_t^p = C_b^p C_t^b``; ``dV = C_te,c^T v_c - C_te^T v``; ``dh``, ``dh_L``, ``dS3``,
    ``dS4`` differences. Shapes broadcast: (..., NSTATE) -> (..., 13).
    """
    _, _, hc, Ctec, Cbec = _nav(Xc)
    _, _, ht, Ctet, Cbet = _nav(Xt)
    Ctet_T = np.swapaxes(Ctet, -1, -2)
    Ctec_T = np.swapaxes(Ctec, -1, -2)
    dtheta = _small_angle(Ctec_T @ Ctet)
    Cbp = Ctec_T @ Cbec
    Cbt = Ctet_T @ Cbet
    phi = _small_angle(Cbp @ np.swapaxes(Cbt, -1, -2))
    dV = (np.einsum("...ij,...j->...i", Ctec_T, Xc[..., _V])
          - np.einsum("...ij,...j->...i", Ctet_T, Xt[..., _V]))
    rest = np.stack([hc - ht, Xc[..., _HL] - Xt[..., _HL], Xc[..., _S3] - Xt[..., _S3],
                     Xc[..., _S4] - Xt[..., _S4]], -1)
    return np.concatenate([dtheta, phi, dV, rest], -1)


def perturb(Xt: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Computed state whose :func:`error_states` against ``Xt`` is ``x`` (..., 13) (exact inverse)."""
    x = np.asarray(x, dtype=float)
    _, _, ht, Ctet, Cbet = _nav(Xt)
    Ctec = Ctet @ _rotvec_dcm(x[..., 0:3])  # C_c^t = exp(+[dtheta x])
    up = Ctec[..., :, 2]
    lat = np.arcsin(np.clip(up[..., 2], -1, 1))
    lon = np.arctan2(up[..., 1], up[..., 0])
    Cne = earth.C_ne(lat, lon)
    xt_n = np.einsum("...ji,...j->...i", Cne, Ctec[..., :, 0])
    alpha = np.arctan2(xt_n[..., 1], xt_n[..., 0])
    h = ht + x[..., 9]
    r = earth.geodetic_to_ecef(lat, lon, h)
    Vt = np.einsum("...ji,...j->...i", Ctet, Xt[..., _V])
    v = np.einsum("...ij,...j->...i", Ctec, Vt + x[..., 6:9])
    Cbt = np.swapaxes(Ctet, -1, -2) @ Cbet
    Cbp = _rotvec_dcm(-x[..., 3:6]) @ Cbt
    Xc = pack_state(r, v, Ctec @ Cbp, alpha, Xt[..., _HL] + x[..., 10], Xt[..., _S3] + x[..., 11],
                    Xt[..., _S4] + x[..., 12])
    return Xc


def error_rate(Xt, x, f_b, w_b, vc, eps: float = 0.02) -> np.ndarray:
    """Nonlinear error-state rate d/dt error_states(Xc, Xt) at ``Xc = perturb(Xt, x)``.

    Central difference over +-``eps`` seconds along the exact derivatives of both states
    (error-free sensors, no baro error). Used to check F11 column by column.
    """
    Xt = np.asarray(Xt, float)[None, :]
    Xc = perturb(Xt[0], x)[None, :]
    X = np.concatenate([Xt, Xc])
    err = SensorErrors.zeros(2)
    d = derivative(X, np.asarray(f_b, float), np.asarray(w_b, float), err, vc, 0.0)
    Xp, Xm = X + eps * d, X - eps * d
    return (error_states(Xp[1], Xp[0]) - error_states(Xm[1], Xm[0])) / (2 * eps)


# --- trajectory terms of a run ----------------------------------------------------
@dataclass(frozen=True)
class TrajectoryTerms:
    """The Table B.1 trajectory terms of integrated truth states (Trajectory field names)."""

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    alpha: np.ndarray
    r_ecef: np.ndarray
    v_ecef: np.ndarray
    v_t: np.ndarray
    C_te: np.ndarray
    C_bt: np.ndarray
    f_b: np.ndarray
    w_ib_b: np.ndarray
    f_t: np.ndarray
    rho_t: np.ndarray
    Omega_t: np.ndarray
    w_it_t: np.ndarray
    C_RX: np.ndarray
    C_RY: np.ndarray
    g: np.ndarray


def trajectory_terms(t, X, f_b, w_b) -> TrajectoryTerms:
    """Trajectory fields (docs/architecture.md names) of truth states ``X`` (n, NSTATE)."""
    lat, lon, h, Cte, Cbe = _nav(X)
    alpha = X[:, _AL]
    CteT = np.swapaxes(Cte, -1, -2)
    Cbt = CteT @ Cbe
    v_t = np.einsum("nij,nj->ni", CteT, X[:, _V])
    v_enu = np.einsum("nji,nj->ni", earth.C_ne(lat, lon), X[:, _V])
    rho, Om, w_it = frames.true_frame_rates(lat, h, alpha, v_enu)
    crx, cry, _ = frames.curvature_terms(lat, h, alpha)
    f_t = np.einsum("nij,nj->ni", Cbt, f_b)
    return TrajectoryTerms(np.asarray(t), lat, lon, h, alpha, X[:, _R].copy(), X[:, _V].copy(), v_t, Cte,
                           Cbt, np.asarray(f_b), np.asarray(w_b), f_t, rho, Om, w_it, crx, cry,
                           earth.normal_gravity(lat, h))


# --- sensor sources ---------------------------------------------------------------
def _euler_dcm_bn(roll, pitch, heading):
    """Body-to-ENU DCM as nested floats (same convention as frames.C_bn_from_euler)."""
    cf, sf, ct, st = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(heading), math.sin(heading)
    ned = (
        (ct * cp, -cf * sp + sf * st * cp, sf * sp + cf * st * cp),
        (ct * sp, cf * cp + sf * st * sp, -sf * cp + cf * st * sp),
        (-st, sf * ct, cf * ct),
    )
    return np.array([ned[1], ned[0], [-x for x in ned[2]]])


def maneuver_sensors(turn_rate: Callable[[float], float], accel: Callable[[float], float],
                     climb_rate: Callable[[float], float], tau_att: float = 2.0, tau_climb: float = 10.0):
    """Closed-loop true sensor outputs of a coordinated-turn / climb / speed-change maneuver.

    At each call the truth state (run 0) is given; the commanded local-level acceleration
    ``turn_rate(t) up x V + accel(t) V_hat + (climb_rate(t) - V_up)/tau_climb up`` is converted
    to specific force with the same gravity and Coriolis terms as :func:`derivative`, and the
    body rate is the local-level rate plus the yaw rate plus a first-order pull
    (``tau_att``) toward the coordinated-turn attitude (nose along the velocity, bank
    ``atan(turn_rate V / g)``). The truth is then an exact solution of the strapdown
    equations for these sensors (consistent by construction).

    Returns
    -------
    callable ``(t, X_truth) -> (f_b, w_b)``
        The commands depend on ``t`` only, which lets :func:`integrate` tabulate them at its
        stage times and run its compiled loop.
    """
    return _ManeuverSensors(turn_rate, accel, climb_rate, float(tau_att), float(tau_climb))


class _ManeuverSensors:
    """The sensor source of :func:`maneuver_sensors` (``__call__`` is the numpy reference)."""

    def __init__(self, turn_rate, accel, climb_rate, tau_att: float, tau_climb: float):
        self.turn_rate, self.accel, self.climb_rate = turn_rate, accel, climb_rate
        self.tau_att, self.tau_climb = tau_att, tau_climb

    def commands(self, t: float) -> tuple[float, float, float]:
        """Turn rate (rad/s), speed-change acceleration (ft/s^2) and climb rate (ft/s) at ``t``."""
        return float(self.turn_rate(t)), float(self.accel(t)), float(self.climb_rate(t))

    def __call__(self, t: float, X: np.ndarray):
        lat, lon, h, sl, cl, n = (float(q) for q in _geodetic_fast(X[0], X[1], X[2]))
        co, so = math.cos(lon), math.sin(lon)
        Cne = np.array([[-so, -sl * co, cl * co], [co, -sl * so, cl * so], [0.0, cl, sl]])
        Vn = Cne.T @ X[_V]
        ve, vn, vu = Vn
        rn = n * (1.0 - earth.E2) / (1.0 - earth.E2 * sl * sl)
        g = float(earth.normal_gravity(lat, h))
        w_en = np.array([-vn / (rn + h), ve / (n + h), ve * sl / cl / (n + h)])
        w_ie = np.array([0.0, earth.OMEGA_E * cl, earth.OMEGA_E * sl])
        rate, accel, climb = self.commands(t)
        vh = math.hypot(ve, vn)
        acc = accel / max(vh, 1e-9)
        vz_dot = (climb - vu) / self.tau_climb
        vdot = np.array([-rate * vn + acc * ve, rate * ve + acc * vn, vz_dot])
        w = w_en + 2.0 * w_ie
        f_n = vdot + np.array([w[1] * vu - w[2] * vn, w[2] * ve - w[0] * vu, w[0] * vn - w[1] * ve + g])
        Cbn = Cne.T @ quat_to_dcm(X[_Q])
        cmd = _euler_dcm_bn(math.atan2(rate * vh, g), math.atan2(vu, max(vh, 1e-9)), math.atan2(ve, vn))
        M = cmd.T @ Cbn  # = I + [delta x], delta = rotation of the body from the commanded attitude
        delta = 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
        w_b = Cbn.T @ (w_ie + w_en + np.array([0.0, 0.0, rate])) - delta / self.tau_att
        return Cbn.T @ f_n, w_b


def recorded_sensors(t_grid: np.ndarray, f_b: np.ndarray, w_b: np.ndarray):
    """Sensor source interpolating recorded samples (a profile's ``f_b``, ``w_ib_b``).

    Cubic (4-point Lagrange) interpolation on the uniform grid ``t_grid``: its O(dt^4)
    error keeps the RK4 step of a 0.1 s profile from adding attitude errors of order
    (dt^2 / 8) * angular acceleration that linear interpolation would (about 200 arcsec
    per 1 rad/s roll-in).

    Returns
    -------
    callable ``(t, X_truth) -> (f_b, w_b)``
        ``X_truth`` is ignored.
    """
    t_grid = np.asarray(t_grid, float)
    S = np.concatenate([np.asarray(f_b, float), np.asarray(w_b, float)], axis=1)
    n = len(t_grid)
    if n < 4:
        raise ValueError(f"need at least 4 recorded sensor samples, got {n}")
    dt = (t_grid[-1] - t_grid[0]) / (n - 1)
    if not np.allclose(np.diff(t_grid), dt, rtol=1e-9, atol=1e-9):
        raise ValueError("recorded sensor samples must be uniformly spaced")
    return _RecordedSensors(float(t_grid[0]), float(dt), S)


class _RecordedSensors:
    """The sensor source of :func:`recorded_sensors` (``__call__`` is the numpy reference).

    ``S`` (n, 6) holds f_b (ft/s^2) then w_ib_b (rad/s) on the grid ``t_first + k dt``.
    """

    def __init__(self, t_first: float, dt: float, S: np.ndarray):
        self.t_first, self.dt, self.S = t_first, dt, np.ascontiguousarray(S)

    def __call__(self, t: float, X: np.ndarray):
        x = (t - self.t_first) / self.dt
        k = min(max(int(math.floor(x)), 1), len(self.S) - 3)
        u = x - k
        w = np.array([-u * (u - 1) * (u - 2) / 6, (u + 1) * (u - 1) * (u - 2) / 2,
                      -(u + 1) * u * (u - 2) / 2, (u + 1) * u * (u - 1) / 6])
        v = w @ self.S[k - 1: k + 3]
        return v[:3], v[3:]
