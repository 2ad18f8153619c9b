"""GPS constellation: the 24 SPS reference slots, circular orbits, visibility, 4-SV selection.

Orbits (SPS Performance Standard 2001, sec. 3.2 and Table 3-1; data/gps_constellation.csv):
circular, semi-major axis a = 26,559.7 km, inclination 55 deg, GM = 3.986005e14 m^3/s^2
(the GPS ICD value), WGS-84 Earth rate. Each slot keeps its right ascension of the
ascending node (no J2 nodal regression, about -0.04 deg/day, negligible over 2 h) and moves
at the mean motion n = sqrt(GM / a^3) (period 11 h 58 min). The argument of latitude is
``u(t) = u_0 + n (t_epoch + t)`` and the node's Earth-fixed longitude
``lambda(t) = RAAN - GHA_0 - Omega_e (t_epoch + t)``, with ``t_epoch`` the scenario start
relative to the SPS reference epoch (0000Z 1 July 1993, GHA_0 = 18h 36m 14.4s).

Scenario epoch: ``t_epoch = 0``, the reference epoch itself. The thesis gives no time of day;
taking the data's own epoch avoids choosing (and tuning) a favourable geometry. The visible
count and GDOP it gives along each profile are reported by ``SelectionHistory``.

Selection (thesis sec. 3.3.3: 4 SVs tracked; Stacey's receiver simulation "optimal" geometry):

* visible: elevation above ``MASK_DEG`` = 5 deg over the ellipsoid horizontal at the aircraft
  (the SPS PS coverage mask); Earth blockage only, no airframe masking;
* the tracked set is the best-GDOP set of 4 visible SVs (brute force over all 4-subsets);
* it is re-selected (a) at once at any sample where a tracked SV is below the mask, and
  (b) every ``EVAL_INTERVAL_S`` = 60 s when the best set's GDOP is lower than the current
  set's by more than ``GDOP_MARGIN`` = 10 % (hysteresis: no swaps for marginal gains);
* channel mapping: SVs continuing in the new set stay on their channel; new SVs fill the
  freed channels in slot order. Channel i holds the thesis' "SV i" error states, so every
  SV change is an event (time, channel, old slot, new slot) whose states must be re-initialised.
"""

from __future__ import annotations

import csv
import functools
import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from enrs.scenario import earth

__all__ = [
    "CONSTELLATION_CSV",
    "GM_GPS",
    "A_GPS",
    "INCLINATION",
    "GHA0",
    "MASK_DEG",
    "EVAL_INTERVAL_S",
    "GDOP_MARGIN",
    "N_CHANNELS",
    "Slot",
    "Constellation",
    "SVEvent",
    "SelectionHistory",
    "load_constellation",
    "elevation_azimuth",
    "gdop",
    "best_gdop_set",
    "select",
]

CONSTELLATION_CSV = Path(__file__).resolve().parents[2] / "data" / "gps_constellation.csv"
GM_GPS = 3.986005e14 * earth.FT_PER_M**3  #: ft^3/s^2 (GPS ICD-200 value)
A_GPS = 26559.7e3 * earth.FT_PER_M  #: ft
INCLINATION = np.radians(55.0)
GHA0 = np.radians((18.0 + 36.0 / 60.0 + 14.4 / 3600.0) * 15.0)  #: Greenwich hour angle at the SPS epoch
MASK_DEG = 5.0
EVAL_INTERVAL_S = 60.0
GDOP_MARGIN = 0.10
N_CHANNELS = 4


@dataclass(frozen=True)
class Slot:
    """One reference orbit slot."""

    name: str
    plane: str
    raan: float  # rad, at the SPS epoch
    arg_lat: float  # rad, at the SPS epoch


@dataclass(frozen=True)
class Constellation:
    """Circular-orbit constellation; times are scenario seconds (t = 0 at ``epoch_offset_s``)."""

    slots: tuple[Slot, ...]
    a: float = A_GPS
    inclination: float = INCLINATION
    gm: float = GM_GPS
    omega_e: float = earth.OMEGA_E
    gha0: float = GHA0
    epoch_offset_s: float = 0.0  #: scenario start relative to the SPS reference epoch, s

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.slots)

    @property
    def mean_motion(self) -> float:
        """n = sqrt(GM / a^3), rad/s."""
        return float(np.sqrt(self.gm / self.a**3))

    @property
    def period(self) -> float:
        """Orbital period, s."""
        return 2.0 * np.pi / self.mean_motion

    def index(self, name: str) -> int:
        """Index of slot ``name``; error naming it if unknown."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"unknown GPS slot {name!r}") from None

    def state(self, t, idx=None) -> tuple[np.ndarray, np.ndarray]:
        """ECEF position (ft) and Earth-relative velocity (ft/s) of slots at times ``t``.

        Parameters
        ----------
        t : array_like, shape (n,) or scalar
            Scenario time, s.
        idx : array_like of int, optional
            Slot indices, shape (m,) or broadcastable with ``t`` (e.g. (n, 4)); all slots if None.

        Returns
        -------
        r, v : ndarray (..., 3)
            Shape ``broadcast(t[..., None], idx).shape + (3,)``; ``t.shape + (24, 3)`` when
            ``idx`` is None. ``v`` is the ECEF (Earth-relative) velocity.
        """
        raan = np.array([s.raan for s in self.slots])
        u0 = np.array([s.arg_lat for s in self.slots])
        if idx is not None:
            idx = np.asarray(idx)
            raan, u0 = raan[idx], u0[idx]
        t = np.asarray(t, dtype=float)
        te = (t + self.epoch_offset_s)[..., None]
        n = self.mean_motion
        u = u0 + n * te
        lam = raan - self.gha0 - self.omega_e * te
        cu, su, cl, sl = np.cos(u), np.sin(u), np.cos(lam), np.sin(lam)
        ci, si = np.cos(self.inclination), np.sin(self.inclination)
        a = self.a
        r = a * np.stack([cu * cl - su * ci * sl, cu * sl + su * ci * cl, su * si * np.ones_like(cl)], -1)
        ld = -self.omega_e
        v = a * np.stack(
            [
                (-su * cl - cu * ci * sl) * n + (-cu * sl - su * ci * cl) * ld,
                (-su * sl + cu * ci * cl) * n + (cu * cl - su * ci * sl) * ld,
                cu * si * n * np.ones_like(cl),
            ],
            -1,
        )
        return r, v


@functools.lru_cache(maxsize=4)
def load_constellation(path: str | None = None, epoch_offset_s: float = 0.0) -> Constellation:
    """Read the slot table (default ``data/gps_constellation.csv``)."""
    p = Path(path) if path else CONSTELLATION_CSV
    with open(p) as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    slots = []
    for i, row in enumerate(rows):
        try:
            slots.append(Slot(row["slot"], row["plane"], np.radians(float(row["raan_deg"])),
                              np.radians(float(row["arg_lat_deg"]))))
        except (KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{p.name}: bad row {i + 1} {row!r}: {exc}") from None
    if len(slots) != 24 or len({s.name for s in slots}) != 24:
        raise ValueError(f"{p.name}: expected 24 uniquely named slots, got {len(slots)}")
    return Constellation(tuple(slots), epoch_offset_s=float(epoch_offset_s))


def elevation_azimuth(r_user, r_sv) -> tuple[np.ndarray, np.ndarray]:
    """Elevation and azimuth (rad, azimuth clockwise from north) of ``r_sv`` seen from ``r_user``.

    ``r_user`` (..., 3) and ``r_sv`` (..., m, 3) in ECEF ft; the horizontal is the ellipsoid
    tangent plane at the user.
    """
    r_user = np.asarray(r_user, dtype=float)
    lat, lon, _ = earth.ecef_to_geodetic(r_user)
    C = earth.C_ne(lat, lon)  # (..., 3, 3) ENU -> ECEF
    d = np.asarray(r_sv, dtype=float) - r_user[..., None, :]
    enu = np.einsum("...ji,...mj->...mi", C, d)
    el = np.arctan2(enu[..., 2], np.hypot(enu[..., 0], enu[..., 1]))
    return el, np.mod(np.arctan2(enu[..., 0], enu[..., 1]), 2 * np.pi)


def _gdop_of_los(los) -> np.ndarray:
    """GDOP of unit line-of-sight sets (..., 4, 3): sqrt(trace((G^T G)^-1)), G = [-los, 1]."""
    G = np.concatenate([-los, np.ones(los.shape[:-1] + (1,))], axis=-1)
    with np.errstate(all="ignore"):
        cov = np.linalg.inv(np.swapaxes(G, -1, -2) @ G)
    tr = np.trace(cov, axis1=-2, axis2=-1)
    return np.where(np.isfinite(tr) & (tr > 0), np.sqrt(np.abs(tr)), np.inf)


def gdop(r_user, r_svs) -> float:
    """Geometric dilution of precision of the SVs ``r_svs`` (m, 3) seen from ``r_user`` (3,)."""
    d = np.asarray(r_svs, dtype=float) - np.asarray(r_user, dtype=float)
    los = d / np.linalg.norm(d, axis=-1, keepdims=True)
    if los.shape[0] < 4:
        return float("inf")
    G = np.concatenate([-los, np.ones((los.shape[0], 1))], axis=1)
    try:
        return float(np.sqrt(np.trace(np.linalg.inv(G.T @ G))))
    except np.linalg.LinAlgError:
        return float("inf")


def best_gdop_set(r_user, r_sv_all, visible) -> tuple[tuple[int, ...], float]:
    """Best-GDOP 4-subset of the visible SVs: (sorted slot indices, GDOP)."""
    vis = np.flatnonzero(visible)
    if vis.size < N_CHANNELS:
        raise ValueError(f"only {vis.size} SVs visible; 4 are needed")
    d = r_sv_all[vis] - r_user
    los = d / np.linalg.norm(d, axis=-1, keepdims=True)
    combos = np.array(list(itertools.combinations(range(vis.size), N_CHANNELS)))
    g = _gdop_of_los(los[combos])
    j = int(np.argmin(g))
    return tuple(int(x) for x in vis[combos[j]]), float(g[j])


@dataclass(frozen=True)
class SVEvent:
    """A channel's SV change: at sample ``k`` (time ``t``) channel ``channel`` goes ``old`` -> ``new``.

    ``old`` is ``None`` for the initial assignment at t = 0. ``reason`` is ``"start"``,
    ``"set"`` (a tracked SV went below the mask) or ``"gdop"`` (geometry improvement).
    """

    t: float
    k: int
    channel: int
    old: str | None
    new: str
    reason: str


@dataclass(frozen=True, eq=False)
class SelectionHistory:
    """Tracked SVs per channel along a trajectory and the rule that chose them.

    ``slots`` (n, 4) int: slot index tracked by channel c at sample k. ``r_sv``, ``v_sv``
    (n, 4, 3): ECEF position (ft) and velocity (ft/s) of the tracked SVs. ``gdop`` (n,) of the
    tracked set, ``n_visible`` (n,) visible SV count. ``events`` includes the initial assignment.
    """

    constellation: Constellation
    t: np.ndarray
    slots: np.ndarray
    r_sv: np.ndarray
    v_sv: np.ndarray
    gdop: np.ndarray
    n_visible: np.ndarray
    events: tuple[SVEvent, ...]
    mask_deg: float
    eval_interval_s: float
    gdop_margin: float

    def __post_init__(self) -> None:
        for name in ("t", "slots", "r_sv", "v_sv", "gdop", "n_visible"):
            getattr(self, name).setflags(write=False)

    @property
    def changes(self) -> tuple[SVEvent, ...]:
        """SV-change events after the initial assignment."""
        return tuple(e for e in self.events if e.old is not None)

    def slot_name(self, k: int, channel: int) -> str:
        """Name of the slot tracked by ``channel`` at sample ``k``."""
        return self.constellation.names[int(self.slots[k, channel])]


def select(
    traj,
    constellation: Constellation | None = None,
    mask_deg: float = MASK_DEG,
    eval_interval_s: float = EVAL_INTERVAL_S,
    gdop_margin: float = GDOP_MARGIN,
) -> SelectionHistory:
    """Run the 4-channel selection rule (module docstring) along ``traj`` (a Trajectory)."""
    if not 0.0 <= mask_deg < 90.0:
        raise ValueError(f"mask_deg must be in [0, 90), got {mask_deg!r}")
    if not eval_interval_s > 0:
        raise ValueError(f"eval_interval_s must be positive, got {eval_interval_s!r}")
    if not gdop_margin >= 0:
        raise ValueError(f"gdop_margin must be non-negative, got {gdop_margin!r}")
    con = constellation or load_constellation()
    t = np.asarray(traj.t)
    r_user = np.asarray(traj.r_ecef)
    r_all, v_all = con.state(t)  # (n, 24, 3) each
    el, _ = elevation_azimuth(r_user, r_all)
    vis = el > np.radians(mask_deg)
    n = t.size
    every = max(1, int(round(eval_interval_s / traj.dt)))
    slots = np.empty((n, N_CHANNELS), dtype=int)
    events: list[SVEvent] = []
    names = con.names

    best, _ = best_gdop_set(r_user[0], r_all[0], vis[0])
    cur = list(best)
    for c, s in enumerate(cur):
        events.append(SVEvent(float(t[0]), 0, c, None, names[s], "start"))
    k = 0
    while k < n:
        # the rule acts only where a tracked SV sets or at a GDOP evaluation (k > 0, k % every
        # == 0): the samples before the next such one keep the current set
        j_eval = k if k > 0 and k % every == 0 else (k // every + 1) * every
        tracked = vis[k:min(j_eval, n), cur].all(axis=1)
        j = k + int(np.argmin(tracked)) if not tracked.all() else min(j_eval, n)
        slots[k:j] = cur
        if j >= n:
            break
        k = j
        reason = None
        if not vis[k, cur].all():
            reason = "set"
        elif k % every == 0 and k > 0:
            best, g_best = best_gdop_set(r_user[k], r_all[k], vis[k])
            g_cur = gdop(r_user[k], r_all[k, cur])
            if g_best < (1.0 - gdop_margin) * g_cur:
                reason = "gdop"
        if reason is not None:
            best, _ = best_gdop_set(r_user[k], r_all[k], vis[k])
            keep = [s if s in best else None for s in cur]
            new = iter(sorted(s for s in best if s not in cur))
            for c in range(N_CHANNELS):
                if keep[c] is None:
                    s_new = next(new)
                    events.append(SVEvent(float(t[k]), k, c, names[cur[c]], names[s_new], reason))
                    cur[c] = s_new
        slots[k] = cur
        k += 1
    idx = np.arange(n)[:, None]
    r_sv = r_all[idx, slots]
    v_sv = v_all[idx, slots]
    d = r_sv - r_user[:, None, :]
    los = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return SelectionHistory(
        constellation=con,
        t=t.copy(),
        slots=slots,
        r_sv=r_sv,
        v_sv=v_sv,
        gdop=_gdop_of_los(los),
        n_visible=vis.sum(axis=1),
        events=tuple(events),
        mask_deg=float(mask_deg),
        eval_interval_s=float(eval_interval_s),
        gdop_margin=float(gdop_margin),
    )
