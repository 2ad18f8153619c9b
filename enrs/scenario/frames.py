"""Frames, direction-cosine matrices and the wander-azimuth ("true") frame terms.

Notation (as in docs/architecture.md): ``C_ab`` = C_a^b maps vector components from
frame a to frame b, ``v_b = C_ab v_a`` (``C_te`` true->ECEF, ``C_bt`` body->true).
Frames (docs/architecture.md):

* e: WGS-84 ECEF.  n: local geodetic East-North-Up.
* t: the Litton local-level wander-azimuth frame of the error model (the thesis'
  "true" frame). z_t is up along the ellipsoid normal; x_t, y_t are level and
  rotated from (E, N) about up by the wander angle alpha:
  ``x_t = cos(a) E + sin(a) N``, ``y_t = -sin(a) E + cos(a) N``, so
  ``C_nt = C_n^t = R3(alpha)`` (the passive rotation [[c, s, 0], [-s, c, 0], [0, 0, 1]]).
  The frame has no vertical transport rate, rho_z = 0, so
  ``d(alpha)/dt = -omega_en_z = -v_E tan(lat) / (R_E + h) = -dlon/dt sin(lat)``,
  alpha(0) = 0.
* b: body/sensor frame, x forward (nose), y right wing, z down. Euler angles of
  ``C_bn``: heading psi (clockwise from north), pitch theta (nose up),
  roll phi (right wing down), the aerospace 3-2-1 sequence about NED axes.

Trajectory-dependent terms of Table B.1 (thesis Appendix B):

* ``rho_t`` transport rate of t relative to e, in t: ``C_nt omega_en_n`` with its
  z component zero by construction of alpha.
* ``Omega_t`` Earth rate in t, ``w_it_t = rho_t + Omega_t``.
* ``C_RX, C_RY`` curvature terms. With 1/(R_E+h) =: k_E, 1/(R_N+h) =: k_N, the exact
  transport rate of the wander frame is
  ``rho_x = tau V_x - C_RY V_y``, ``rho_y = C_RX V_x - tau V_y`` with
  ``C_RX = cos^2(a) k_E + sin^2(a) k_N``, ``C_RY = sin^2(a) k_E + cos^2(a) k_N`` and the
  torsion ``tau = sin(a) cos(a) (k_E - k_N)`` (|tau| <= e^2/R ~ 1e-9 1/ft). Table B.1
  uses ``rho_x = -C_RY V_y``, ``rho_y = C_RX V_x`` (torsion neglected); ``rho_t`` here
  is exact. ``torsion`` is exported for users who want the neglected term.
"""

from __future__ import annotations

import numpy as np

from enrs.scenario import earth

__all__ = [
    "skew",
    "vee",
    "rot_z",
    "C_nt",
    "C_te",
    "C_bn_from_euler",
    "euler_from_C_bn",
    "curvature_terms",
    "wander_rate",
    "true_frame_rates",
    "NED_FROM_ENU",
]

#: Constant permutation mapping ENU components to NED components (its own inverse).
NED_FROM_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def skew(w):
    """Cross-product matrix (..., 3, 3) with ``skew(w) @ x = w x x``."""
    w = np.asarray(w, dtype=float)
    z = np.zeros_like(w[..., 0])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], axis=-1),
            np.stack([w[..., 2], z, -w[..., 0]], axis=-1),
            np.stack([-w[..., 1], w[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def vee(S):
    """Vector (..., 3) of the antisymmetric part of ``S`` (inverse of :func:`skew`)."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


def rot_z(angle):
    """Passive rotation about z: ``[[c, s, 0], [-s, c, 0], [0, 0, 1]]`` (..., 3, 3)."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], -2)


def C_nt(alpha):
    """ENU-to-true DCM ``R3(alpha)`` (``v_t = C_nt v_n``)."""
    return rot_z(alpha)


def C_te(lat, lon, alpha):
    """True-to-ECEF DCM (..., 3, 3): ``C_ne(lat, lon) @ C_nt(alpha)^T``."""
    return earth.C_ne(lat, lon) @ np.swapaxes(C_nt(alpha), -1, -2)


def C_bn_from_euler(roll, pitch, heading):
    """Body-to-ENU DCM (..., 3, 3) from roll, pitch, heading (rad; 3-2-1 about NED).

    Columns are the body x (nose), y (right wing), z (down) axes in ENU.
    """
    roll, pitch, heading = (np.asarray(a, dtype=float) for a in (roll, pitch, heading))
    cf, sf = np.cos(roll), np.sin(roll)
    ct, st = np.cos(pitch), np.sin(pitch)
    cp, sp = np.cos(heading), np.sin(heading)
    # body-to-NED (Titterton & Weston eq. 3.47)
    c_ned = np.stack(
        [
            np.stack([ct * cp, -cf * sp + sf * st * cp, sf * sp + cf * st * cp], -1),
            np.stack([ct * sp, cf * cp + sf * st * sp, -sf * cp + cf * st * sp], -1),
            np.stack([-st, sf * ct, cf * ct], -1),
        ],
        -2,
    )
    return NED_FROM_ENU @ c_ned  # NED_FROM_ENU is also ENU_FROM_NED


def euler_from_C_bn(C_bn):
    """Roll, pitch, heading (rad) of a body-to-ENU DCM; heading in [0, 2 pi)."""
    c = NED_FROM_ENU @ np.asarray(C_bn, dtype=float)
    roll = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    pitch = -np.arcsin(np.clip(c[..., 2, 0], -1.0, 1.0))
    heading = np.mod(np.arctan2(c[..., 1, 0], c[..., 0, 0]), 2.0 * np.pi)
    return roll, pitch, heading


def wander_rate(lat, h, v_enu):
    """d(alpha)/dt = -v_E tan(lat) / (R_E + h), rad/s (keeps rho_z = 0)."""
    return -earth.transport_rate_enu(lat, h, v_enu)[..., 2]


def curvature_terms(lat, h, alpha):
    """``C_RX``, ``C_RY`` and the torsion term ``tau`` (1/ft) of the wander frame.

    See the module docstring: ``rho_x = tau V_x - C_RY V_y``, ``rho_y = C_RX V_x - tau V_y``.
    """
    rn, re = earth.radii(lat)
    ke, kn = 1.0 / (re + h), 1.0 / (rn + h)
    c2, s2 = np.cos(alpha) ** 2, np.sin(alpha) ** 2
    return c2 * ke + s2 * kn, s2 * ke + c2 * kn, np.sin(alpha) * np.cos(alpha) * (ke - kn)


def true_frame_rates(lat, h, alpha, v_enu):
    """Transport rate ``rho_t``, Earth rate ``Omega_t`` and ``w_it_t`` in the true frame (rad/s).

    ``rho_t`` is exact (``C_nt omega_en_n`` with the z component, zero by the
    choice of alpha, set to exactly zero).
    """
    ctn = C_nt(alpha)
    rho = np.einsum("...ij,...j->...i", ctn, earth.transport_rate_enu(lat, h, v_enu))
    rho[..., 2] = 0.0
    om = np.einsum("...ij,...j->...i", ctn, earth.earth_rate_enu(lat))
    return rho, om, rho + om
