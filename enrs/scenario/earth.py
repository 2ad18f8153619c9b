"""WGS-84 Earth model in the thesis' units (feet, seconds, radians).

Conventions
-----------
* Geodetic latitude ``lat`` and longitude ``lon`` in radians (east positive),
  ellipsoidal height ``h`` in feet above the WGS-84 ellipsoid.
* ECEF (e): x through (0 N, 0 E), z through the north pole, feet.
* Radii of curvature: ``R_N`` the meridian radius M(lat) and ``R_E`` the prime
  vertical (transverse) radius N(lat) (Britting 1971; Titterton & Weston 2004,
  sec. 3.7). The transport rate uses ``R_N + h`` for the north velocity and
  ``R_E + h`` for the east velocity.
* Normal gravity (gravitation plus centrifugal) is the Somigliana closed form on
  the ellipsoid with the second-order free-air height correction of NIMA
  TR8350.2, 3rd ed. (2000), eqs. 4-1 and 4-3. Its direction is taken along the
  ellipsoid normal (down); the deflection of normal gravity off the normal at
  altitude (< 1e-6 g below 40,000 ft) is neglected. Every producer and consumer of
  specific force in this package uses :func:`gravity_enu` / :func:`gravity_ecef`,
  so this approximation is common to the trajectory and the navigation equations.

All constants are exact WGS-84 defining values converted with 1 ft = 0.3048 m.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "M_PER_FT",
    "FT_PER_M",
    "FT_PER_NMI",
    "FTPS_PER_KT",
    "ARCSEC_PER_RAD",
    "A",
    "FLATTENING",
    "B",
    "E2",
    "OMEGA_E",
    "GM",
    "GAMMA_E",
    "G0",
    "radii",
    "normal_gravity",
    "geodetic_to_ecef",
    "ecef_to_geodetic",
    "C_ne",
    "gravity_enu",
    "gravity_ecef",
    "earth_rate_enu",
    "transport_rate_enu",
]

# --- unit conversions (exact) ---------------------------------------------
M_PER_FT = 0.3048
FT_PER_M = 1.0 / M_PER_FT
FT_PER_NMI = 1852.0 / M_PER_FT  # international nautical mile
FTPS_PER_KT = FT_PER_NMI / 3600.0
ARCSEC_PER_RAD = 180.0 * 3600.0 / np.pi

# --- WGS-84 defining and derived constants (NIMA TR8350.2, Tables 3.1-3.3) --
A = 6378137.0 * FT_PER_M  #: semi-major axis, ft
FLATTENING = 1.0 / 298.257223563
B = A * (1.0 - FLATTENING)  #: semi-minor axis, ft
E2 = FLATTENING * (2.0 - FLATTENING)  #: first eccentricity squared
OMEGA_E = 7.292115e-5  #: Earth rotation rate, rad/s (WGS-84)
GM = 3.986004418e14 * FT_PER_M**3  #: Earth gravitational constant, ft^3/s^2 (WGS-84)
GAMMA_E = 9.7803253359 * FT_PER_M  #: normal gravity at the equator, ft/s^2
_GAMMA_P = 9.8321849378 * FT_PER_M  #: normal gravity at the poles, ft/s^2
_K_SOMIGLIANA = B * _GAMMA_P / (A * GAMMA_E) - 1.0
_M_GEOD = OMEGA_E**2 * A**2 * B / GM  #: m = omega^2 a^2 b / GM
G0 = 9.80665 * FT_PER_M  #: standard gravity (for g-unit conversions only), ft/s^2


def radii(lat):
    """Meridian and prime-vertical radii of curvature (ft).

    Parameters
    ----------
    lat : array_like
        Geodetic latitude, rad.

    Returns
    -------
    R_N, R_E : ndarray
        Meridian radius M = a (1 - e^2) / W^3 and prime-vertical radius
        N = a / W, W = sqrt(1 - e^2 sin^2 lat).
    """
    s2 = np.sin(lat) ** 2
    w = np.sqrt(1.0 - E2 * s2)
    return A * (1.0 - E2) / w**3, A / w


def normal_gravity(lat, h):
    """Magnitude of WGS-84 normal gravity (ft/s^2) at geodetic ``lat`` and height ``h`` (ft).

    Somigliana's formula on the ellipsoid (TR8350.2 eq. 4-1) times the
    second-order height correction (eq. 4-3):
    ``g_h = g [1 - 2/a (1 + f + m - 2 f sin^2 lat) h + 3 h^2 / a^2]``.
    """
    s2 = np.sin(lat) ** 2
    g = GAMMA_E * (1.0 + _K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    h = np.asarray(h, dtype=float)
    return g * (1.0 - 2.0 / A * (1.0 + FLATTENING + _M_GEOD - 2.0 * FLATTENING * s2) * h + 3.0 * h**2 / A**2)


def geodetic_to_ecef(lat, lon, h):
    """ECEF position (ft), shape (..., 3), of geodetic ``lat``, ``lon`` (rad), ``h`` (ft)."""
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    h = np.asarray(h, dtype=float)
    _, n = radii(lat)
    cl = np.cos(lat)
    return np.stack(
        [(n + h) * cl * np.cos(lon), (n + h) * cl * np.sin(lon), (n * (1.0 - E2) + h) * np.sin(lat)], axis=-1
    )


def ecef_to_geodetic(r):
    """Geodetic latitude, longitude (rad) and ellipsoidal height (ft) of ECEF ``r`` (..., 3) in ft.

    Bowring's iteration on the parametric latitude; it converges to machine
    precision in three to four passes for any point outside a 50 km sphere at
    the centre; five passes are made unconditionally (vectorised, branch-free).
    """
    r = np.asarray(r, dtype=float)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    ep2 = E2 / (1.0 - E2)
    beta = np.arctan2(z, (1.0 - FLATTENING) * p)
    for _ in range(5):
        lat = np.arctan2(z + ep2 * B * np.sin(beta) ** 3, p - E2 * A * np.cos(beta) ** 3)
        beta = np.arctan2((1.0 - FLATTENING) * np.sin(lat), np.cos(lat))
    _, n = radii(lat)
    # height along the normal; the two forms are combined to stay accurate at any latitude
    h = p * np.cos(lat) + z * np.sin(lat) - A * A / n
    return lat, lon, h


def C_ne(lat, lon):
    """ENU-to-ECEF direction-cosine matrix (..., 3, 3): columns are E, N, U in ECEF."""
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    zero = np.zeros_like(sl * so)
    east = np.stack([-so + zero, co + zero, zero], axis=-1)
    north = np.stack([-sl * co, -sl * so, cl + zero], axis=-1)
    up = np.stack([cl * co, cl * so, sl + zero], axis=-1)
    return np.stack([east, north, up], axis=-1)


def gravity_enu(lat, h):
    """Normal-gravity vector (..., 3) in ENU, ft/s^2: ``[0, 0, -normal_gravity(lat, h)]``."""
    g = np.asarray(normal_gravity(lat, h), dtype=float)
    z = np.zeros_like(g)
    return np.stack([z, z, -g], axis=-1)


def gravity_ecef(r):
    """Normal-gravity vector in ECEF (ft/s^2) at ECEF position ``r`` (..., 3), ft."""
    lat, lon, h = ecef_to_geodetic(r)
    return np.einsum("...ij,...j->...i", C_ne(lat, lon), gravity_enu(lat, h))


def earth_rate_enu(lat):
    """Earth rate omega_ie in ENU (..., 3), rad/s: ``Omega [0, cos lat, sin lat]``."""
    lat = np.asarray(lat, dtype=float)
    return np.stack([np.zeros_like(lat), OMEGA_E * np.cos(lat), OMEGA_E * np.sin(lat)], axis=-1)


def transport_rate_enu(lat, h, v_enu):
    """Transport rate omega_en of the geodetic ENU frame (..., 3), rad/s.

    ``[-v_N/(R_N+h), v_E/(R_E+h), v_E tan(lat)/(R_E+h)]`` (exact for the ellipsoid).
    """
    v_enu = np.asarray(v_enu, dtype=float)
    rn, re = radii(lat)
    ve, vn = v_enu[..., 0], v_enu[..., 1]
    return np.stack([-vn / (rn + h), ve / (re + h), ve * np.tan(lat) / (re + h)], axis=-1)
