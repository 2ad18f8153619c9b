"""Map the INS error states to ECEF position/velocity errors and to the output quantities.

Definitions (LN-93 error model, Table A.1; frames in docs/architecture.md)
--------------------------------------------------------------------------
* ``dtheta`` (states ``dtheta_x, dtheta_y, dtheta_z``): the small rotation from the true
  frame t (wander-azimuth frame at the true position, true wander angle alpha) to the
  computer frame c (the same frame at the INS-indicated position with the computed wander
  angle): ``C_e^c = (I - [dtheta x]) C_e^t``. Resolved in ENU its horizontal part is the
  position error, ``dtheta_n = (-dlat, dlon cos(lat), dlon sin(lat) + dalpha)``.
* ``phi`` (``phi_x, phi_y, phi_z``): the small rotation from t to the platform (computed
  attitude) frame p, ``C_t^p = I - [phi x]``.
* ``dV`` (``dV_x, dV_y, dV_z``): indicated minus true velocity, component by component,
  the indicated velocity being resolved in the computer frame and the true one in the
  true frame (``V_c^c = V^t + dV``); ``dh``: indicated minus true ellipsoidal height.

To first order in the errors these give (exact WGS-84 radii ``R_N`` meridian, ``R_E``
prime vertical, from :mod:`enrs.scenario.earth`):

* ECEF position error of the indicated position,
  ``dr_e = C_n^e [(R_E+h) dtheta_N, -(R_N+h) dtheta_E, dh]``
  (at alpha = 0 and a sphere: ``dp_x = R dtheta_y``, ``dp_y = -R dtheta_x``, consistent with
  Table B.1 rows 1-2, ``dtheta_x' = -C_RY dV_y``, ``dtheta_y' = C_RX dV_x``);
* ECEF velocity error, ``dv_e = C_t^e (dV + dtheta x V)``, because the indicated ECEF
  velocity is ``C_c^e V_c^c = C_t^e (I + [dtheta x]) (V + dV)``.

Both are tested against finite perturbations of the geodetic position and wander angle
(``tests/test_errormap.py``).
"""

from __future__ import annotations

import numpy as np

from enrs.models.states import StateSet
from enrs.scenario import earth
from enrs.scenario.frames import skew

__all__ = [
    "INS_STATES",
    "POSITION_STATES",
    "VELOCITY_STATES",
    "USER_STATES",
    "OUTPUT_NAMES",
    "OUTPUT_UNITS",
    "local_maps",
    "local_maps_many",
    "user_error_maps",
    "user_error_maps_many",
    "ecef_error_matrices",
    "output_matrix",
    "output_matrices",
]

#: The INS error states the maps use (names of the LN-93 registry, Table A.1 #1-10).
INS_STATES = (
    "dtheta_x", "dtheta_y", "dtheta_z", "phi_x", "phi_y", "phi_z", "dV_x", "dV_y", "dV_z", "dh",
)  # fmt: skip
#: States the ECEF position error depends on.
POSITION_STATES = ("dtheta_x", "dtheta_y", "dh")
#: States the ECEF velocity error depends on.
VELOCITY_STATES = ("dtheta_x", "dtheta_y", "dtheta_z", "dV_x", "dV_y", "dV_z")
#: Union of the two, the columns of :func:`user_error_maps`.
USER_STATES = VELOCITY_STATES + ("dh",)

#: Output quantities of :func:`output_matrix`, in row order.
OUTPUT_NAMES = (
    "latitude", "longitude", "altitude",
    "east_velocity", "north_velocity", "up_velocity",
    "east_tilt", "north_tilt", "azimuth",
)  # fmt: skip
#: Their units.
OUTPUT_UNITS = ("ft", "ft", "ft", "ft/s", "ft/s", "ft/s", "arcsec", "arcsec", "arcsec")

_I = {n: i for i, n in enumerate(INS_STATES)}


def _samples(traj, ks) -> np.ndarray:
    n = len(traj.t)
    ks = np.asarray(ks)
    if ks.dtype == bool or not np.issubdtype(ks.dtype, np.integer) or ks.ndim != 1:
        raise IndexError(f"trajectory samples {ks!r} are not a 1-D array of integers")
    if ks.size and not (-n <= ks.min() and ks.max() < n):
        raise IndexError(f"trajectory sample outside 0..{n - 1}")
    return ks.astype(np.intp)


def _check_k(traj, k) -> int:
    n = len(traj.t)
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not -n <= int(k) < n:
        raise IndexError(f"trajectory sample {k!r} outside 0..{n - 1}")
    return int(k)


def _mul3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Stacked (K, 3, 3) @ (K, 3, m) as three elementwise products summed in a fixed order.

    Elementwise, so sample k's numbers never depend on how many samples are computed together
    (a stacked BLAS product may take another code path with the stack's layout).
    """
    return (A[:, :, 0, None] * B[:, None, 0, :] + A[:, :, 1, None] * B[:, None, 1, :]
            + A[:, :, 2, None] * B[:, None, 2, :])


def local_maps_many(traj, ks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`local_maps` at every sample of ``ks``: P (K, 3, 10), V (K, 3, 10), O (K, 9, 10).

    Every sample's maps are computed elementwise over the stack, so they are bitwise those of
    :func:`local_maps` at that sample alone.
    """
    ks = _samples(traj, ks)
    K = ks.size
    lat = np.asarray(traj.lat, float)[ks]
    h = np.asarray(traj.h, float)[ks]
    alpha = np.asarray(traj.alpha, float)[ks]
    v_t = np.asarray(traj.v_t, float)[ks]
    c_te = np.asarray(traj.C_te, float)[ks]
    rn, re = earth.radii(lat)
    ca, sa = np.cos(alpha), np.sin(alpha)
    zero, one = np.zeros(K), np.ones(K)
    # C_t^n = C_nt(alpha)^T (true -> ENU); C_n^e = C_t^e C_n^t (ENU -> ECEF)
    c_tn = np.stack([np.stack([ca, -sa, zero], -1), np.stack([sa, ca, zero], -1),
                     np.stack([zero, zero, one], -1)], -2)  # fmt: skip
    c_ne = _mul3(c_te, np.swapaxes(c_tn, 1, 2))
    dth = [_I["dtheta_x"], _I["dtheta_y"], _I["dtheta_z"]]
    dv = [_I["dV_x"], _I["dV_y"], _I["dV_z"]]
    phi = [_I["phi_x"], _I["phi_y"], _I["phi_z"]]

    # dtheta resolved in ENU: rows E, N, U of C_t^n acting on (dtheta_x, dtheta_y, dtheta_z)
    th_n = np.zeros((K, 3, 10))
    th_n[:, :, dth] = c_tn
    # ENU position error [(R_E+h) dtheta_N, -(R_N+h) dtheta_E, dh]
    p_n = np.zeros((K, 3, 10))
    p_n[:, 0] = (re + h)[:, None] * th_n[:, 1]
    p_n[:, 1] = -(rn + h)[:, None] * th_n[:, 0]
    p_n[:, 2, _I["dh"]] = 1.0
    P = _mul3(c_ne, p_n)

    # ECEF velocity error C_t^e (dV + dtheta x V) = C_t^e (dV - [V x] dtheta)
    v_loc = np.zeros((K, 3, 10))
    v_loc[:, :, dv] = np.eye(3)
    v_loc[:, :, dth] = -skew(v_t)
    V = _mul3(c_te, v_loc)

    # wander-angle error: dtheta_U = dlon sin(lat) + dalpha and dlon cos(lat) = dtheta_N
    dalpha = th_n[:, 2] - np.tan(lat)[:, None] * th_n[:, 1]
    O = np.zeros((K, 9, 10))
    O[:, 0] = p_n[:, 1]  # latitude error (R_N+h) dlat
    O[:, 1] = p_n[:, 0]  # longitude error (R_E+h) cos(lat) dlon
    O[:, 2] = p_n[:, 2]  # altitude error
    # indicated ENU velocity C_t^n(alpha + dalpha) (V + dV): error C_t^n (dV + dalpha e_z x V)
    ez_x_v = np.stack([-v_t[:, 1], v_t[:, 0], zero], -1)
    v_n = np.zeros((K, 3, 10))
    v_n[:, :, dv] = c_tn
    v_n += _mul3(c_tn, ez_x_v[:, :, None])[:, :, 0, None] * dalpha[:, None, :]
    O[:, 3:6] = v_n
    # attitude error: C_b^n(indicated) = (I - [eps x]) C_b^n, eps = C_t^n phi - dalpha e_up
    eps = np.zeros((K, 3, 10))
    eps[:, :, phi] = c_tn
    eps[:, 2] -= dalpha
    O[:, 6:9] = eps * earth.ARCSEC_PER_RAD
    return P, V, O


def local_maps(traj, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three maps at trajectory sample ``k``, over the ten states :data:`INS_STATES`.

    Returns
    -------
    P : ndarray (3, 10)
        INS error states -> ECEF position error of the indicated position (ft).
    V : ndarray (3, 10)
        INS error states -> ECEF velocity error of the indicated velocity (ft/s).
    O : ndarray (9, 10)
        INS error states -> the output quantities :data:`OUTPUT_NAMES` (see :func:`output_matrix`).
    """
    P, V, O = local_maps_many(traj, np.array([_check_k(traj, k)]))
    return P[0], V[0], O[0]


def user_error_maps_many(traj, ks) -> tuple[np.ndarray, np.ndarray]:
    """:func:`user_error_maps` at every sample of ``ks``: (K, 3, 7) each."""
    P, V, _ = local_maps_many(traj, ks)
    src = [_I[n] for n in USER_STATES]
    return P[:, :, src], V[:, :, src]


def user_error_maps(traj, k: int) -> tuple[np.ndarray, np.ndarray]:
    """ECEF position and velocity error maps (3, 7) over the seven :data:`USER_STATES`."""
    P, V, _ = local_maps(traj, k)
    src = [_I[n] for n in USER_STATES]
    return P[:, src], V[:, src]


def _columns(states: StateSet, needed: tuple[str, ...], what: str) -> np.ndarray:
    missing = [n for n in needed if n not in states]
    if missing:
        raise KeyError(f"{what} needs INS states {missing}, which are not in state set {states.label}")
    return states.indices(needed)


def ecef_error_matrices(traj, k: int, states: StateSet) -> tuple[np.ndarray, np.ndarray]:
    """ECEF position and velocity error of the indicated user state as linear maps over ``states``.

    Parameters
    ----------
    traj : Trajectory
    k : int
        Trajectory sample.
    states : StateSet
        Any state set containing :data:`POSITION_STATES` and :data:`VELOCITY_STATES`.

    Returns
    -------
    Mp, Mv : ndarray (3, n)
        ``dr_e = Mp @ x`` (ft) and ``dv_e = Mv @ x`` (ft/s).
    """
    P, V = user_error_maps(traj, k)
    cols = _columns(states, USER_STATES, "ecef_error_matrices")
    Mp = np.zeros((3, len(states)))
    Mv = np.zeros((3, len(states)))
    Mp[:, cols] = P
    Mv[:, cols] = V
    return Mp, Mv


def output_matrices(traj, ks, states: StateSet) -> np.ndarray:
    """:func:`output_matrix` at every sample of ``ks``: (K, 9, n), bitwise the same per sample."""
    _, _, O = local_maps_many(traj, ks)
    cols = _columns(states, INS_STATES, "output_matrix")
    out = np.zeros((O.shape[0], 9, len(states)))
    out[:, :, cols] = O
    return out


def output_matrix(traj, k: int, states: StateSet) -> np.ndarray:
    """The nine output quantities as linear functions of the error vector over ``states``.

    Each row is "indicated minus true" of a quantity the reference system reports, to first
    order in the INS error states (``dalpha = dtheta_U - tan(lat) dtheta_N`` is the wander-angle
    error, ``dtheta_E, dtheta_N, dtheta_U`` the ENU components of ``dtheta``):

    0. ``latitude`` (ft): ``(R_N + h) dlat = -(R_N + h) dtheta_E``;
    1. ``longitude`` (ft): ``(R_E + h) cos(lat) dlon = (R_E + h) dtheta_N``;
    2. ``altitude`` (ft): ``dh``;
    3-5. ``east_velocity``, ``north_velocity``, ``up_velocity`` (ft/s): error of the indicated
       ENU velocity ``C_t^n(alpha + dalpha) (V + dV)``, i.e. ``C_t^n (dV + dalpha e_z x V)``;
    6-7. ``east_tilt``, ``north_tilt`` (arcsec): the platform attitude error ``phi`` resolved in
       ENU, east and north components;
    8. ``azimuth`` (arcsec): the heading error (indicated minus true heading, clockwise from
       north), ``phi_z - dalpha = phi_z - dtheta_z + tan(lat) dtheta_N``.

    Rows 6-8 are the small rotation ``eps`` with ``C_b^n(indicated) = (I - [eps x]) C_b^n(true)``,
    the indicated attitude being the platform attitude read against the computer's own
    geographic frame. ``eps_U`` is the rotation about the local vertical: with zero tilt errors
    it is exactly the heading error (with tilts, pitch adds tilt x tan(pitch) cross terms). Note
    ``psi = phi - dtheta`` (attitude relative to the computer frame) differs from row 8 by the
    meridian convergence ``dlon sin(lat)`` between the indicated and the true position.

    Parameters
    ----------
    traj : Trajectory
    k : int
    states : StateSet
        Must contain the ten :data:`INS_STATES`; other states get zero columns.

    Returns
    -------
    ndarray (9, n)
    """
    return output_matrices(traj, np.array([_check_k(traj, k)]), states)[0]


#: The stacked form, found by duck typing (``output_fn.stacked(traj, ks, states) -> (K, q, n)``):
#: :func:`enrs.engine.prepare` builds all the output matrices of a run in one call.
output_matrix.stacked = output_matrices
