"""Flight profiles: segment tables (data/profiles/*.yaml) -> :class:`Trajectory`.

The thesis flew its filters along PROFGEN trajectories that are lost; here a
profile is a table of manoeuvre segments turned into a smooth, dynamically
consistent 6-DOF trajectory.

Method
------
1. Each segment commands three smooth channels over its local time: ground speed
   ``V``, flight-path angle ``gamma`` and heading rate ``psi_dot``. Changes use
   the septic smoothstep ``S(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7``, whose first
   three derivatives vanish at both ends, so speed, flight-path angle and heading
   rate are C3 across every transition: specific force and body rates are C2 (a
   quintic, C2, blend was tried first; its jumps in angular acceleration-rate
   made a sampled strapdown integration converge only at second order). Every
   segment starts and ends with
   ``gamma = 0``, ``psi_dot = 0`` and ``V_dot = 0``.
2. The ENU velocity is ``v_n = V [cos g sin psi, cos g cos psi, sin g]``.
   Latitude, longitude, height, the wander angle alpha and the heading psi are
   integrated on the WGS-84 ellipsoid with scipy's DOP853 (8th order,
   rtol 1e-12) between every breakpoint; the dense outputs are joined into one
   interpolant, which gives the state at any time.
3. The specific force follows from the navigation equation in ENU
   (Titterton & Weston eq. 3.71, with the same normal gravity as
   :mod:`enrs.scenario.earth`):
   ``f_n = dv_n/dt + (2 w_ie_n + w_en_n) x v_n - g_n`` with ``dv_n/dt``
   differentiated analytically from the channels.
4. Attitude is coordinated flight: zero sideslip and zero angle of attack (the
   body x axis lies along the velocity, so pitch = gamma and heading = psi), and
   the roll is the one that puts the specific force in the body x-z plane:
   ``roll = atan2(f . y1, -f . z1)`` with (x_b, y1, z1) the axes after heading and
   pitch. The lateral specific force ``f_b[1]`` is therefore zero to rounding.
5. Body rates ``w_ib_b = w_nb_b + C_bn^T (w_ie_n + w_en_n)`` with ``w_nb_b`` from
   the 3-2-1 Euler-rate relation; pitch and heading rates are analytic, the roll
   rate is a fourth-order central difference (step 2 ms) of the roll function
   evaluated off the sample grid.

The profile is therefore exact kinematics at every sample instant: integrating
``(f_b, w_ib_b)`` with the navigation equations reproduces the trajectory to
the accuracy of the integrator used (see tests/test_profiles.py).

Profile tables
--------------
A YAML document with ``name``, ``description``, ``duration_s`` (the segments must end
exactly there: finish with ``until_s``), ``start`` (``lat_deg``, ``lon_deg``, ``h_ft``,
``heading_deg``, ``speed_kt``) and ``segments``, a list of mappings with a ``type``, an
optional ``label`` and the keys of :data:`SEGMENT_KEYS`:

``park`` (at rest; ``duration_s`` or ``until_s``), ``takeoff_roll`` / ``landing_roll``
(on the field; speed blended to ``speed_kt``, default 0 for landing, over ``duration_s``),
``level`` / ``accelerate`` (``duration_s`` or ``until_s``; optional/required ``speed_kt``),
``climb`` / ``pullup`` / ``descent`` / ``dive`` (to ``to_altitude_ft`` at flight-path angle
``gamma_deg``, optional ``speed_kt`` reached at the end; ``entry_g`` / ``exit_g`` are the peak
changes of normal load factor while gamma ramps in and out, default 0.5 g; the hold time is
solved so the segment ends level exactly at the altitude), ``turn`` (level, constant speed,
one of ``bank_deg`` / ``load_factor`` / ``turn_rate_dps`` and one of ``heading_change_deg``
(signed, + right) / ``heading_deg`` / ``toward: [lat, lon]`` / ``duration_s`` (needs
``direction``); ``roll_time_s`` default 4 s), ``s_turns`` (``count`` reversals of
``heading_change_deg`` about the entry heading, ending on it) and ``fly_to`` (level on the
current heading until abeam ``to: [lat, lon]``, less ``stop_short_nmi``). Any other type or
key, a non-positive duration or a manoeuvre that cannot be flown raises ``ValueError``
naming the segment and the value.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import yaml

# scipy.integrate and scipy.optimize (0.3 s to import) are imported where a profile is built:
# a process that loads its scenarios from the cache never needs them.
from enrs.scenario import earth, frames

__all__ = [
    "Trajectory",
    "Segment",
    "ProfileSpec",
    "SEGMENT_KEYS",
    "PROFILE_DIR",
    "PROFILE_NAMES",
    "profile_names",
    "load_profile_spec",
    "parse_profile_spec",
    "generate",
    "build_profile",
    "smoothstep",
]

PROFILE_DIR = Path(__file__).resolve().parents[2] / "data" / "profiles"
#: The thesis' three profiles; any other table in PROFILE_DIR loads too (:func:`profile_names`).
PROFILE_NAMES = ("fighter", "straight", "racetrack")

_G_CMD = earth.G0  # gravity used to turn bank/load-factor commands into turn rates (commands only)
_MIN_NORMAL_G = 0.2  # below this normal load factor the coordinated roll is ill-defined
_ROLL_FD_STEP = 2e-3  # s, step of the roll-rate finite difference
_PEAK_SLOPE = 35.0 / 16.0  # max of dS/du (at u = 1/2)
_DEFAULT_PITCH_G = 0.5  # default peak normal-g change of a pitch transition (gentle, transport-like)
_DEFAULT_ROLL_TIME = 4.0  # s, default roll-in / roll-out time of a turn

# --- segment table schema -------------------------------------------------------
_COMMON = {"type", "label"}
#: allowed keys per segment type (besides "type" and "label"); the first tuple is required
SEGMENT_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "park": ((), ("duration_s", "until_s")),
    "takeoff_roll": (("speed_kt", "duration_s"), ()),
    "landing_roll": (("duration_s",), ("speed_kt",)),
    "level": ((), ("duration_s", "until_s", "speed_kt")),
    "accelerate": (("speed_kt",), ("duration_s", "until_s")),
    "climb": (("to_altitude_ft", "gamma_deg"), ("speed_kt", "entry_g", "exit_g")),
    "descent": (("to_altitude_ft", "gamma_deg"), ("speed_kt", "entry_g", "exit_g")),
    "dive": (("to_altitude_ft", "gamma_deg"), ("speed_kt", "entry_g", "exit_g")),
    "pullup": (("to_altitude_ft", "gamma_deg"), ("speed_kt", "entry_g", "exit_g")),
    "turn": (
        (),
        (
            "bank_deg",
            "load_factor",
            "turn_rate_dps",
            "heading_change_deg",
            "heading_deg",
            "toward",
            "duration_s",
            "direction",
            "roll_time_s",
        ),
    ),
    "s_turns": (("heading_change_deg", "count"), ("bank_deg", "load_factor", "turn_rate_dps", "roll_time_s")),
    "fly_to": (("to",), ("stop_short_nmi",)),
}
_TURN_RATE_KEYS = ("bank_deg", "load_factor", "turn_rate_dps")
_TURN_AMOUNT_KEYS = ("heading_change_deg", "heading_deg", "toward", "duration_s")


def smoothstep(u):
    """Septic smoothstep S(u) (C3 at both ends) and its derivative dS/du; u clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u**4 * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u))), 140.0 * u**3 * (1.0 - u) ** 3


# ================================================================================
# Trajectory contract
# ================================================================================
@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled 6-DOF trajectory (contract in docs/architecture.md); arrays over samples k.

    Units: ft, s, rad. ``v_t`` is V and ``f_t`` is A of the error model (true
    frame), ``f_b`` = A^B, ``C_bt`` = C_s^t (body -> true), ``C_te`` true -> ECEF.
    ``load_factor`` is the normal load factor ``-f_b[2] / g`` (1 in level flight).
    All arrays are read-only (trajectories are cached and shared).
    """

    name: str
    dt: float
    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    alpha: np.ndarray
    v_enu: np.ndarray
    v_t: np.ndarray
    r_ecef: np.ndarray
    v_ecef: np.ndarray
    C_te: np.ndarray
    C_bt: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    heading: np.ndarray
    f_t: np.ndarray
    f_b: np.ndarray
    w_ib_b: np.ndarray
    rho_t: np.ndarray
    Omega_t: np.ndarray
    w_it_t: np.ndarray
    C_RX: np.ndarray
    C_RY: np.ndarray
    g: np.ndarray
    load_factor: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name in ("name", "dt"):
                continue
            a = np.ascontiguousarray(getattr(self, f.name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, f.name, a)

    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def duration(self) -> float:
        """Last sample time minus first, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def C_bn(self) -> np.ndarray:
        """Body -> ENU DCM (n, 3, 3) (derived from ``C_bt`` and ``alpha``)."""
        return np.swapaxes(frames.C_nt(self.alpha), -1, -2) @ self.C_bt

    def index_at(self, t: float) -> int:
        """Index of the sample nearest to time ``t`` (s); error if ``t`` is outside the span."""
        k = int(round((float(t) - float(self.t[0])) / self.dt))
        if not 0 <= k < len(self):
            raise IndexError(f"time {t!r} s is outside trajectory {self.name!r} "
                             f"[{self.t[0]}, {self.t[-1]}] s")
        return k

    def subsample(self, dt: float) -> Trajectory:
        """Every m-th sample, ``dt = m * self.dt`` (m a positive integer)."""
        m = float(dt) / self.dt
        if not dt > 0 or abs(m - round(m)) > 1e-9 or round(m) < 1:
            raise ValueError(f"subsample step {dt!r} s is not a positive multiple of {self.dt} s")
        m = int(round(m))
        kw = {f.name: getattr(self, f.name)[::m] for f in fields(self) if f.name not in ("name", "dt")}
        return Trajectory(name=self.name, dt=self.dt * m, **kw)


# ================================================================================
# Segment table
# ================================================================================
@dataclass(frozen=True)
class Segment:
    """One row of a profile table (validated). Unused keys are None."""

    type: str
    label: str = ""
    duration_s: float | None = None
    until_s: float | None = None
    speed_kt: float | None = None
    to_altitude_ft: float | None = None
    gamma_deg: float | None = None
    entry_g: float | None = None
    exit_g: float | None = None
    bank_deg: float | None = None
    load_factor: float | None = None
    turn_rate_dps: float | None = None
    heading_change_deg: float | None = None
    heading_deg: float | None = None
    toward: tuple[float, float] | None = None
    to: tuple[float, float] | None = None
    direction: str | None = None
    roll_time_s: float | None = None
    count: int | None = None
    stop_short_nmi: float | None = None


@dataclass(frozen=True)
class ProfileSpec:
    """A validated profile table: start state, total duration, segments."""

    name: str
    description: str
    lat_deg: float
    lon_deg: float
    h_ft: float
    heading_deg: float
    speed_kt: float
    duration_s: float
    segments: tuple[Segment, ...]


def _num(where: str, key: str, value, positive: bool = False, nonneg: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {key} must be a number, got {value!r}") from None
    if not np.isfinite(x):
        raise ValueError(f"{where}: {key} must be finite, got {value!r}")
    if positive and not x > 0:
        raise ValueError(f"{where}: {key} must be positive, got {value!r}")
    if nonneg and x < 0:
        raise ValueError(f"{where}: {key} must be non-negative, got {value!r}")
    return x


def _latitude(where: str, key: str, value) -> float:
    # the wander-azimuth frame is singular at a pole (tan(lat)); a latitude past it is a typo
    x = _num(where, key, value)
    if not -90.0 < x < 90.0:
        raise ValueError(f"{where}: {key} must be a latitude in (-90, 90) deg, got {value!r}")
    return x


def _longitude(where: str, key: str, value) -> float:
    x = _num(where, key, value)
    if not -360.0 <= x <= 360.0:
        raise ValueError(f"{where}: {key} must be a longitude in [-360, 360] deg, got {value!r}")
    return x


def _parse_segment(i: int, row) -> Segment:
    if not isinstance(row, dict):
        raise ValueError(f"segment {i}: expected a mapping, got {row!r}")
    kind = row.get("type")
    if kind not in SEGMENT_KEYS:
        raise ValueError(f"segment {i}: unknown segment type {kind!r} (known: {', '.join(SEGMENT_KEYS)})")
    where = f"segment {i} ({kind})"
    required, optional = SEGMENT_KEYS[kind]
    allowed = set(required) | set(optional) | _COMMON
    for key in row:
        if key not in allowed:
            raise ValueError(f"{where}: unknown key {key!r}")
    for key in required:
        if key not in row:
            raise ValueError(f"{where}: missing required key {key!r}")
    kw: dict = {"type": kind, "label": str(row.get("label", ""))}
    for key in ("duration_s", "roll_time_s", "load_factor", "entry_g", "exit_g"):
        if key in row:
            kw[key] = _num(where, key, row[key], positive=True)
    for key in ("until_s", "speed_kt", "to_altitude_ft", "stop_short_nmi"):
        if key in row:
            kw[key] = _num(where, key, row[key], nonneg=key != "to_altitude_ft")
    for key in ("gamma_deg", "bank_deg", "turn_rate_dps", "heading_change_deg", "heading_deg"):
        if key in row:
            kw[key] = _num(where, key, row[key])
    for key in ("toward", "to"):
        if key in row:
            v = row[key]
            if not isinstance(v, list | tuple) or len(v) != 2:
                raise ValueError(f"{where}: {key} must be [lat_deg, lon_deg], got {v!r}")
            kw[key] = (_latitude(where, f"{key}[0]", v[0]), _longitude(where, f"{key}[1]", v[1]))
    if "direction" in row:
        if row["direction"] not in ("left", "right"):
            raise ValueError(f"{where}: direction must be 'left' or 'right', got {row['direction']!r}")
        kw["direction"] = row["direction"]
    if "count" in row:
        c = row["count"]
        if not isinstance(c, int) or isinstance(c, bool) or c < 1:
            raise ValueError(f"{where}: count must be a positive integer, got {c!r}")
        kw["count"] = c
    seg = Segment(**kw)
    # cross-key rules
    if kind in ("park", "level", "accelerate") and (seg.duration_s is None) == (seg.until_s is None):
        raise ValueError(f"{where}: give exactly one of duration_s or until_s")
    if kind in ("turn", "s_turns"):
        rate = [k for k in _TURN_RATE_KEYS if getattr(seg, k) is not None]
        if len(rate) != 1:
            raise ValueError(f"{where}: give exactly one of {', '.join(_TURN_RATE_KEYS)}, "
                             f"got {rate or 'none'}")
        if seg.bank_deg is not None and not 0 < abs(seg.bank_deg) < 85:
            raise ValueError(f"{where}: bank_deg must be in (0, 85) deg in magnitude, got {seg.bank_deg!r}")
        if seg.load_factor is not None and not 1.0 < seg.load_factor <= 9.0:
            raise ValueError(f"{where}: load_factor must be in (1, 9], got {seg.load_factor!r}")
    if kind == "turn":
        amount = [k for k in _TURN_AMOUNT_KEYS if getattr(seg, k) is not None]
        if len(amount) != 1:
            raise ValueError(f"{where}: give exactly one of {', '.join(_TURN_AMOUNT_KEYS)}, "
                             f"got {amount or 'none'}")
        if seg.duration_s is not None and seg.direction is None:
            raise ValueError(f"{where}: a turn given by duration_s needs a direction")
    if kind in ("climb", "pullup") and not seg.gamma_deg > 0:
        raise ValueError(f"{where}: gamma_deg must be positive for a {kind}, got {seg.gamma_deg!r}")
    if kind in ("descent", "dive") and not seg.gamma_deg < 0:
        raise ValueError(f"{where}: gamma_deg must be negative for a {kind}, got {seg.gamma_deg!r}")
    if seg.gamma_deg is not None and abs(seg.gamma_deg) >= 80:
        raise ValueError(f"{where}: |gamma_deg| must be below 80 deg, got {seg.gamma_deg!r}")
    return seg


def parse_profile_spec(doc: dict, name: str = "") -> ProfileSpec:
    """Validate a profile table (the YAML document as a dict)."""
    if not isinstance(doc, dict):
        raise ValueError(f"profile {name!r}: expected a mapping at the top level, got {type(doc).__name__}")
    known = {"name", "description", "start", "duration_s", "segments"}
    for key in doc:
        if key not in known:
            raise ValueError(f"profile {name!r}: unknown top-level key {key!r}")
    name = str(doc.get("name", name))
    start = doc.get("start")
    if not isinstance(start, dict):
        raise ValueError(f"profile {name!r}: missing 'start' mapping")
    skeys = ("lat_deg", "lon_deg", "h_ft", "heading_deg", "speed_kt")
    for key in start:
        if key not in skeys:
            raise ValueError(f"profile {name!r}: unknown start key {key!r}")
    for key in skeys:
        if key not in start:
            raise ValueError(f"profile {name!r}: start is missing {key!r}")
    where = f"profile {name!r} start"
    rows = doc.get("segments")
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"profile {name!r}: 'segments' must be a non-empty list")
    return ProfileSpec(
        name=name,
        description=str(doc.get("description", "")).strip(),
        lat_deg=_latitude(where, "lat_deg", start["lat_deg"]),
        lon_deg=_longitude(where, "lon_deg", start["lon_deg"]),
        h_ft=_num(where, "h_ft", start["h_ft"]),
        heading_deg=_num(where, "heading_deg", start["heading_deg"]),
        speed_kt=_num(where, "speed_kt", start["speed_kt"], nonneg=True),
        duration_s=_num(f"profile {name!r}", "duration_s", doc.get("duration_s"), positive=True),
        segments=_parse_segments(name, rows),
    )


def _parse_segments(name: str, rows) -> tuple[Segment, ...]:
    try:
        return tuple(_parse_segment(i, r) for i, r in enumerate(rows))
    except ValueError as exc:  # name the profile: the segment alone does not say which file
        raise ValueError(f"profile {name!r}: {exc}") from None


def profile_names() -> list[str]:
    """Names of the profiles in :data:`PROFILE_DIR` (every ``<name>.yaml``), sorted."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def load_profile_spec(name_or_path: str | Path) -> ProfileSpec:
    """Read and validate ``data/profiles/<name>.yaml`` (or a path to a YAML file).

    Raises
    ------
    ValueError
        One line: an unknown name (with the known ones), or the file and the line of a YAML
        syntax error, or the bad key or value of the table.
    """
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        name = str(name_or_path)
        plain = "/" not in name and "\\" not in name and not name.startswith(".")
        if not plain or not (PROFILE_DIR / f"{name}.yaml").is_file():
            raise ValueError(f"unknown profile {name!r} (known: {', '.join(profile_names()) or 'none'})")
        p = PROFILE_DIR / f"{name}.yaml"
    try:
        with open(p, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        first = str(exc).splitlines()[0] if str(exc) else "YAML error"
        raise ValueError(f"profile file {str(p)!r}: malformed YAML{at} ({first})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"profile file {str(p)!r} cannot be read ({exc})") from None
    return parse_profile_spec(doc, name=p.stem)


# ================================================================================
# Channel commands of one segment (local time tau in [0, T])
# ================================================================================
@dataclass(frozen=True)
class _Piece:
    """Commands of one segment: speed blend, gamma ramp-hold-ramp, heading-rate ramp-hold-ramp."""

    label: str
    t0: float
    T: float
    V0: float
    V1: float
    gamma_c: float = 0.0  # held flight-path angle (rad)
    T_g_in: float = 0.0  # gamma ramp-in / ramp-out durations (s)
    T_g_out: float = 0.0
    omega: float = 0.0  # held heading rate (rad/s)
    T_r: float = 0.0  # heading-rate ramp duration (s)

    def speed(self, tau):
        s, ds = smoothstep(tau / self.T)
        dv = self.V1 - self.V0
        return self.V0 + dv * s, dv * ds / self.T

    def gamma(self, tau):
        if self.gamma_c == 0.0:
            z = np.zeros_like(tau)
            return z, z
        s1, d1 = smoothstep(tau / self.T_g_in)
        s2, d2 = smoothstep((tau - (self.T - self.T_g_out)) / self.T_g_out)
        return self.gamma_c * (s1 - s2), self.gamma_c * (d1 / self.T_g_in - d2 / self.T_g_out)

    def turn_rate(self, tau):
        if self.omega == 0.0:
            return np.zeros_like(tau)
        s1, _ = smoothstep(tau / self.T_r)
        s2, _ = smoothstep((tau - (self.T - self.T_r)) / self.T_r)
        return self.omega * (s1 - s2)

    def scalar_commands(self, tau: float) -> tuple[float, float, float]:
        """V, gamma, psi_dot at one local time (pure-Python fast path for the ODE right-hand side)."""
        V = self.V0 + (self.V1 - self.V0) * _s_scalar(tau / self.T)
        g = 0.0
        if self.gamma_c:
            g = self.gamma_c * (
                _s_scalar(tau / self.T_g_in) - _s_scalar((tau - (self.T - self.T_g_out)) / self.T_g_out)
            )
        w = 0.0
        if self.omega:
            w = self.omega * (_s_scalar(tau / self.T_r) - _s_scalar((tau - (self.T - self.T_r)) / self.T_r))
        return V, g, w

    def breakpoints(self) -> list[float]:
        b = [0.0, self.T]
        if self.gamma_c:
            b += [self.T_g_in, self.T - self.T_g_out]
        if self.omega:
            b += [self.T_r, self.T - self.T_r]
        return sorted({x for x in b if 0.0 <= x <= self.T})

    def climb_height(self) -> float:
        """Height gained over the segment, ft (Gauss-Legendre per smooth sub-interval)."""
        x, w = np.polynomial.legendre.leggauss(48)
        bp = self.breakpoints()
        total = 0.0
        for a, b in zip(bp[:-1], bp[1:], strict=True):
            tau = 0.5 * (b - a) * x + 0.5 * (a + b)
            v, _ = self.speed(tau)
            g, _ = self.gamma(tau)
            total += 0.5 * (b - a) * float(np.sum(w * v * np.sin(g)))
        return total


@dataclass
class _State:
    t: float
    lat: float
    lon: float
    h: float
    alpha: float
    psi: float
    V: float


def _s_scalar(u: float) -> float:
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u**4 * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u)))


def _rhs_factory(piece: _Piece):
    a, e2 = earth.A, earth.E2

    def rhs(t, y):
        lat, _lon, h, _alpha, psi = y
        V, g, w = piece.scalar_commands(t - piece.t0)
        sl, cl = math.sin(lat), math.cos(lat)
        wq = 1.0 - e2 * sl * sl
        re = a / math.sqrt(wq)
        rn = re * (1.0 - e2) / wq
        cg = math.cos(g)
        dlon = V * cg * math.sin(psi) / ((re + h) * cl)
        return [V * cg * math.cos(psi) / (rn + h), dlon, V * math.sin(g), -dlon * sl, w]

    return rhs


def _enu_offset(state: _State, lat_deg: float, lon_deg: float) -> np.ndarray:
    """ENU vector (ft) from the current position to a point at the same height."""
    r0 = earth.geodetic_to_ecef(state.lat, state.lon, state.h)
    r1 = earth.geodetic_to_ecef(np.radians(lat_deg), np.radians(lon_deg), state.h)
    return earth.C_ne(state.lat, state.lon).T @ (r1 - r0)


def _wrap_pi(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


class _Builder:
    """Turns segments into pieces, integrating the path as it goes (some segments need the state)."""

    def __init__(self, spec: ProfileSpec):
        self.spec = spec
        self.state = _State(
            0.0,
            np.radians(spec.lat_deg),
            np.radians(spec.lon_deg),
            spec.h_ft,
            0.0,
            np.radians(spec.heading_deg),
            spec.speed_kt * earth.FTPS_PER_KT,
        )
        self.field_h = spec.h_ft
        self.pieces: list[_Piece] = []
        self.ts: list[float] = [0.0]
        self.interpolants: list = []

    # --- integration --------------------------------------------------------
    def _append(self, piece: _Piece) -> None:
        if not piece.T > 0:
            raise ValueError(f"{piece.label}: non-positive duration {piece.T!r} s")
        s = self.state
        from scipy.integrate import solve_ivp

        y = np.array([s.lat, s.lon, s.h, s.alpha, s.psi])
        rhs = _rhs_factory(piece)
        bp = piece.breakpoints()
        for a, b in zip(bp[:-1], bp[1:], strict=True):
            if b - a < 1e-9:
                continue
            sol = solve_ivp(
                rhs,
                (piece.t0 + a, piece.t0 + b),
                y,
                method="DOP853",
                rtol=1e-12,
                atol=[1e-14, 1e-14, 1e-7, 1e-14, 1e-13],
                dense_output=True,
            )
            if not sol.success:  # pragma: no cover - smooth right-hand side
                raise RuntimeError(f"{piece.label}: integration failed: {sol.message}")
            self.interpolants.extend(sol.sol.interpolants)
            self.ts.extend(sol.sol.ts[1:])
            y = sol.y[:, -1]
        self.pieces.append(piece)
        V1, _ = piece.speed(np.array(piece.T))
        self.state = _State(piece.t0 + piece.T, y[0], y[1], y[2], y[3], y[4], float(V1))

    # --- segment handlers -----------------------------------------------------
    def _duration(self, seg: Segment, where: str) -> float:
        if seg.until_s is not None:
            T = seg.until_s - self.state.t
            if not T > 0:
                raise ValueError(f"{where}: until_s {seg.until_s!r} s is not after the segment start "
                                 f"{self.state.t:.1f} s")
            return T
        return seg.duration_s

    def add(self, i: int, seg: Segment) -> None:
        where = f"segment {i} ({seg.type}{': ' + seg.label if seg.label else ''})"
        s = self.state
        kt = earth.FTPS_PER_KT
        if seg.type == "park":
            if s.V > 0:
                raise ValueError(f"{where}: the aircraft must be at rest to park (speed {s.V / kt:.1f} kt)")
            self._append(_Piece(where, s.t, self._duration(seg, where), 0.0, 0.0))
        elif seg.type in ("takeoff_roll", "landing_roll"):
            if abs(s.h - self.field_h) > 1.0:
                raise ValueError(f"{where}: must start on the field ({s.h:.0f} ft vs {self.field_h:.0f} ft)")
            v1 = (seg.speed_kt or 0.0) * kt
            self._append(_Piece(where, s.t, seg.duration_s, s.V, v1))
        elif seg.type in ("level", "accelerate"):
            v1 = s.V if seg.speed_kt is None else seg.speed_kt * kt
            self._append(_Piece(where, s.t, self._duration(seg, where), s.V, v1))
        elif seg.type in ("climb", "descent", "dive", "pullup"):
            self._altitude_change(where, seg)
        elif seg.type == "turn":
            self._turn(where, seg)
        elif seg.type == "s_turns":
            half = 0.5 * seg.heading_change_deg
            changes = [half] + [(-1) ** (j + 1) * seg.heading_change_deg for j in range(seg.count)]
            changes.append(-np.sign(changes[-1]) * half)
            for j, dpsi in enumerate(changes):
                sub = replace(seg, type="turn", heading_change_deg=float(dpsi), count=None)
                self._turn(f"{where} turn {j}", sub)
        elif seg.type == "fly_to":
            if s.V <= 0:
                raise ValueError(f"{where}: the aircraft is at rest")
            d = _enu_offset(s, *seg.to)
            along = d[0] * np.sin(s.psi) + d[1] * np.cos(s.psi)
            cross = -d[0] * np.cos(s.psi) + d[1] * np.sin(s.psi)
            if along <= 0 or abs(cross) > 0.1 * abs(along) + 3000.0:
                raise ValueError(f"{where}: point {seg.to!r} is not ahead on the current heading "
                                 f"(along {along:.0f} ft, cross {cross:.0f} ft); turn toward it first")
            T = (along - (seg.stop_short_nmi or 0.0) * earth.FT_PER_NMI) / s.V
            if not T > 0:
                raise ValueError(f"{where}: stop_short_nmi {seg.stop_short_nmi!r} exceeds the distance")
            self._append(_Piece(where, s.t, T, s.V, s.V))
        else:  # pragma: no cover - guarded by the parser
            raise ValueError(f"{where}: unknown segment type {seg.type!r}")

    def _altitude_change(self, where: str, seg: Segment) -> None:
        s = self.state
        if s.V <= 0:
            raise ValueError(f"{where}: the aircraft is at rest")
        dh = seg.to_altitude_ft - s.h
        gc = np.radians(seg.gamma_deg)
        if dh * gc <= 0:
            raise ValueError(f"{where}: to_altitude_ft {seg.to_altitude_ft!r} is not in the direction of "
                             f"gamma_deg {seg.gamma_deg!r} (now at {s.h:.0f} ft)")
        v1 = s.V if seg.speed_kt is None else seg.speed_kt * earth.FTPS_PER_KT
        if v1 <= 0:
            raise ValueError(f"{where}: speed_kt must be positive in flight")
        # Ramp time from the peak normal-load-factor change: the peak d(gamma)/dt of the blend
        # is S'(1/2) |gamma_c| / T_ramp and the normal acceleration change is V d(gamma)/dt.
        t_in = _PEAK_SLOPE * abs(gc) * s.V / (_G_CMD * (seg.entry_g or _DEFAULT_PITCH_G))
        t_out = _PEAK_SLOPE * abs(gc) * v1 / (_G_CMD * (seg.exit_g or _DEFAULT_PITCH_G))

        def piece(hold: float) -> _Piece:
            return _Piece(where, s.t, t_in + hold + t_out, s.V, v1, gc, t_in, t_out)

        def miss(hold: float) -> float:
            return piece(hold).climb_height() - dh

        if miss(0.0) * np.sign(dh) > 0:
            raise ValueError(f"{where}: altitude change {dh:.0f} ft is too small for gamma_deg "
                             f"{seg.gamma_deg!r} with its transitions; use a smaller |gamma_deg|")
        from scipy.optimize import brentq

        hi = 2.0 * abs(dh) / (min(s.V, v1) * abs(np.sin(gc))) + 10.0
        hold = brentq(miss, 0.0, hi, xtol=1e-10, rtol=1e-14)
        self._append(piece(hold))

    def _turn(self, where: str, seg: Segment) -> None:
        s = self.state
        if s.V <= 0:
            raise ValueError(f"{where}: the aircraft is at rest")
        if seg.turn_rate_dps is not None:
            rate = abs(np.radians(seg.turn_rate_dps))
        else:
            if seg.bank_deg is not None:
                bank = np.radians(abs(seg.bank_deg))
            else:  # level coordinated turn: n = 1 / cos(bank)
                bank = np.arccos(1.0 / seg.load_factor)
            rate = _G_CMD * np.tan(bank) / s.V
        t_r = seg.roll_time_s or _DEFAULT_ROLL_TIME
        if seg.duration_s is not None:
            sign = 1.0 if seg.direction == "right" else -1.0
            T = seg.duration_s
            if T < 2 * t_r:
                raise ValueError(f"{where}: duration_s {T!r} is shorter than two roll times ({2 * t_r} s)")
            self._append(_Piece(where, s.t, T, s.V, s.V, omega=sign * rate, T_r=t_r))
            return
        if seg.heading_change_deg is not None:
            dpsi = np.radians(seg.heading_change_deg)
        else:
            d = None if seg.toward is None else _enu_offset(s, *seg.toward)
            target = np.radians(seg.heading_deg) if d is None else np.arctan2(d[0], d[1])
            dpsi = 0.0
            # Toward a point: the turn itself moves the aircraft, so iterate on the bearing from
            # the predicted end of the turn (flat-Earth prediction over the turn, a few nmi).
            direction = seg.direction
            for _ in range(1 if d is None else 12):
                dpsi = _wrap_pi(target - s.psi)
                if direction == "right" and dpsi < 0:
                    dpsi += 2 * np.pi
                elif direction == "left" and dpsi > 0:
                    dpsi -= 2 * np.pi
                direction = "right" if dpsi >= 0 else "left"  # fixed after the first pass
                if d is not None:
                    moved = self._turn_offset(s, dpsi, rate, t_r)
                    target = np.arctan2(d[0] - moved[0], d[1] - moved[1])
        if abs(dpsi) < 1e-9:
            return  # already on the heading: nothing to fly
        self._append(self._turn_piece(where, s, dpsi, rate, t_r))

    @staticmethod
    def _turn_piece(where: str, s: _State, dpsi: float, rate: float, t_r: float) -> _Piece:
        # heading change = rate (T - t_r) for the ramp-hold-ramp heading rate (integral of S is 1/2)
        if abs(dpsi) < rate * t_r:  # a small change: gentler turn over two roll times
            rate = abs(dpsi) / t_r
        T = abs(dpsi) / rate + t_r
        return _Piece(where, s.t, T, s.V, s.V, omega=float(np.sign(dpsi)) * rate, T_r=t_r)

    def _turn_offset(self, s: _State, dpsi: float, rate: float, t_r: float) -> np.ndarray:
        """Flat-Earth (east, north) displacement over a turn, ft."""
        if abs(dpsi) < 1e-9:
            return np.zeros(2)
        p = self._turn_piece("", s, dpsi, rate, t_r)
        tau = np.linspace(0.0, p.T, 2001)
        w = p.turn_rate(tau)
        psi = s.psi + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(tau))])
        ds = s.V * np.diff(tau)
        e = np.sum(ds * 0.5 * (np.sin(psi[1:]) + np.sin(psi[:-1])))
        n = np.sum(ds * 0.5 * (np.cos(psi[1:]) + np.cos(psi[:-1])))
        return np.array([e, n])


# ================================================================================
# Evaluation along the joined path
# ================================================================================
class _Path:
    def __init__(self, pieces: list[_Piece], ode):
        """``ode``: scipy's OdeSolution over the pieces (lat, lon, h, alpha, psi)."""
        self.pieces = pieces
        self.t0s = np.array([p.t0 for p in pieces])
        self.ode = ode

    def channels(self, t):
        idx = np.clip(np.searchsorted(self.t0s, t, side="right") - 1, 0, len(self.pieces) - 1)
        V, Vd, g, gd, w = (np.empty_like(t) for _ in range(5))
        for j in np.unique(idx):
            m = idx == j
            p = self.pieces[j]
            tau = t[m] - p.t0
            V[m], Vd[m] = p.speed(tau)
            g[m], gd[m] = p.gamma(tau)
            w[m] = p.turn_rate(tau)
        return V, Vd, g, gd, w

    def kinematics(self, t):
        """Everything but the roll rate at times ``t`` (1-D)."""
        y = self.ode(t)
        lat, lon, h, alpha, psi = y
        V, Vd, g, gd, w = self.channels(t)
        cg, sg, cp, sp = np.cos(g), np.sin(g), np.cos(psi), np.sin(psi)
        x_b = np.stack([cg * sp, cg * cp, sg], -1)
        v_n = V[:, None] * x_b
        a_n = (
            Vd[:, None] * x_b
            + (V * gd)[:, None] * np.stack([-sg * sp, -sg * cp, cg], -1)
            + (V * cg * w)[:, None] * np.stack([cp, -sp, np.zeros_like(sp)], -1)
        )
        w_ie = earth.earth_rate_enu(lat)
        w_en = earth.transport_rate_enu(lat, h, v_n)
        f_n = a_n + np.cross(2.0 * w_ie + w_en, v_n) - earth.gravity_enu(lat, h)
        y1 = np.stack([cp, -sp, np.zeros_like(sp)], -1)
        z1 = np.cross(x_b, y1)
        fy, fz = np.sum(f_n * y1, -1), np.sum(f_n * z1, -1)
        roll = np.arctan2(fy, -fz)
        return dict(lat=lat, lon=lon, h=h, alpha=alpha, psi=psi, gamma=g, gamma_dot=gd, psi_dot=w,
                    v_n=v_n, f_n=f_n, w_ie=w_ie, w_en=w_en, roll=roll, f_perp=np.hypot(fy, fz))

    def roll_only(self, t):
        return self.kinematics(t)["roll"]


def generate(spec: ProfileSpec, dt: float = 0.1) -> Trajectory:
    """Build the trajectory of a validated profile table, sampled every ``dt`` seconds."""
    if not dt > 0:
        raise ValueError(f"sample step dt must be positive, got {dt!r}")
    n_steps = spec.duration_s / dt
    if abs(n_steps - round(n_steps)) > 1e-6:
        raise ValueError(f"profile duration {spec.duration_s} s is not a multiple of dt = {dt!r} s")
    b = _Builder(spec)
    for i, seg in enumerate(spec.segments):
        b.add(i, seg)
    t_end = b.state.t
    if abs(t_end - spec.duration_s) > 1e-6:
        raise ValueError(f"profile {spec.name!r}: segments end at {t_end:.3f} s, not at duration_s "
                         f"{spec.duration_s} s (end the table with until_s: {spec.duration_s:g})")
    from scipy.integrate import OdeSolution

    path = _Path(b.pieces, OdeSolution(np.array(b.ts), b.interpolants))

    t = np.arange(int(round(n_steps)) + 1) * dt
    kin = path.kinematics(t)
    if np.any(kin["f_perp"] < _MIN_NORMAL_G * earth.G0):
        k = int(np.argmin(kin["f_perp"]))
        raise ValueError(f"profile {spec.name!r}: normal load factor {kin['f_perp'][k] / earth.G0:.2f} g at "
                         f"t = {t[k]:.1f} s is below {_MIN_NORMAL_G} g (coordinated roll undefined); "
                         "use gentler push-overs (larger entry_g/exit_g ramps)")
    # roll rate: 4th-order central difference of the roll function off the grid
    d = _ROLL_FD_STEP
    r = [np.unwrap(np.stack([kin["roll"], path.roll_only(t + m * d)]), axis=0)[1] for m in (-2, -1, 1, 2)]
    roll_dot = (r[0] - 8.0 * r[1] + 8.0 * r[2] - r[3]) / (12.0 * d)

    roll, pitch, psi = kin["roll"], kin["gamma"], kin["psi"]
    pitch_dot, psi_dot = kin["gamma_dot"], kin["psi_dot"]
    cf, sf, ct, st = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    # 3-2-1 Euler-rate relation (Titterton & Weston eq. 3.52, inverted)
    w_nb_b = np.stack(
        [roll_dot - psi_dot * st, pitch_dot * cf + psi_dot * ct * sf, -pitch_dot * sf + psi_dot * ct * cf], -1
    )
    C_bn = frames.C_bn_from_euler(roll, pitch, psi)
    C_nb = np.swapaxes(C_bn, -1, -2)
    w_in_b = np.einsum("kij,kj->ki", C_nb, kin["w_ie"] + kin["w_en"])
    f_b = np.einsum("kij,kj->ki", C_nb, kin["f_n"])
    lat, lon, h, alpha = kin["lat"], kin["lon"], kin["h"], kin["alpha"]
    C_nt = frames.C_nt(alpha)
    rho_t, Om_t, w_it_t = frames.true_frame_rates(lat, h, alpha, kin["v_n"])
    c_rx, c_ry, _ = frames.curvature_terms(lat, h, alpha)
    g = earth.normal_gravity(lat, h)
    return Trajectory(
        name=spec.name,
        dt=float(dt),
        t=t,
        lat=lat,
        lon=lon,
        h=h,
        alpha=alpha,
        v_enu=kin["v_n"],
        v_t=np.einsum("kij,kj->ki", C_nt, kin["v_n"]),
        r_ecef=earth.geodetic_to_ecef(lat, lon, h),
        v_ecef=np.einsum("kij,kj->ki", earth.C_ne(lat, lon), kin["v_n"]),
        C_te=frames.C_te(lat, lon, alpha),
        C_bt=C_nt @ C_bn,
        roll=roll,
        pitch=pitch,
        heading=np.mod(psi, 2.0 * np.pi),
        f_t=np.einsum("kij,kj->ki", C_nt, kin["f_n"]),
        f_b=f_b,
        w_ib_b=w_nb_b + w_in_b,
        rho_t=rho_t,
        Omega_t=Om_t,
        w_it_t=w_it_t,
        C_RX=c_rx,
        C_RY=c_ry,
        g=g,
        load_factor=-f_b[:, 2] / g,
    )


def build_profile(name: str, dt: float = 0.1) -> Trajectory:
    """The named profile (``data/profiles/<name>.yaml``) sampled every ``dt`` s (cached on name, dt)."""
    return _build_profile_cached(str(name), float(dt))


@functools.lru_cache(maxsize=16)
def _build_profile_cached(name: str, dt: float) -> Trajectory:
    return generate(load_profile_spec(name), dt)
