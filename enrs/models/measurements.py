"""The five aiding measurements: RRS range and range-rate, GPS and DGPS pseudorange, DGPS delta-range.

Every measurement is a *difference* measurement (thesis sec. 3.3.2.3, eqs. 3.18, 3.33, 4.9,
4.20, 4.30): the quantity computed from the INS-indicated user position/velocity and the
nominal (surveyed or broadcast) site/SV position, minus the quantity the aiding sensor
measures (the true geometry plus the sensor's errors). The true range cancels; what is left
is a nonlinear function ``z = h_k(x)`` of the error states over the reference geometry at
trajectory sample ``k``:

* user: indicated = true + ``dr_U``, ``dv_U`` from the INS states (:mod:`enrs.models.errormap`);
* site/SV: nominal = true + ``dX_S`` (survey / ephemeris error states, ECEF);
* RRS range (eqs. 3.11-3.18)::

      h = |d + e| - |d| - c_a a - b_r,       d = X_U - X_T,  e = dr_U - dX_T

  with ``a`` the transponder atmospheric state and ``c_a`` its coefficient, option
  ``atmosphere`` of :class:`RRSRange`: ``"ft"`` (default, eq. 3.18 as printed, "- [1] dR_atm":
  the state is a range error in ft, ``c_a = 1``) or ``"fraction"`` (the state is a fraction of
  range, PPM in eq. 3.8, ``c_a = |d|``);
* GPS pseudorange (eqs. 3.26-3.33): ``h = |d + e| - |d| - (cl + trop + ion + sclk + uclk)``;
* DGPS pseudorange (eqs. 4.8-4.9): ``h = |d + e| - |d| - (trop + ion + uclk)``;
* RRS range-rate (eqs. 4.21-4.30) and DGPS delta-range (eqs. 4.10-4.20)::

      h = (d + e).(w + eps) / |d + e| - d.w / |d| - b

  with ``w = V_U - V_S`` (``V_S = 0`` for a transponder), ``eps = dv_U`` (the SV/site
  velocity error is zero, the position errors being biases) and ``b`` the interrogator
  velocity bias or the receiver clock drift. The atmospheric terms are neglected in both
  rate measurements, as the thesis does (sec. 4.5, 4.6).

``synthesize`` evaluates ``h`` at the truth states; ``predict`` evaluates it and its exact
Jacobian at the filter's estimate (EKF relinearization, eqs. 2.14-2.17), the filter's
missing states being zero. Both use the scenario's reference (true) geometry ``d, w``, as
MSOFE does; a filter that anchored on the INS-indicated position instead would differ only
at second order in (truth - estimate). The Jacobian of ``S/R`` with respect to position is
``(w + eps)/R - S (d + e)/R^3``; eqs. 4.19-4.20 and 4.29-4.30 print ``R^(-3/2)``, which is
wrong by dimension and corrected here.

Delta-range truth (option ``delta_range_model``; thesis 4.5 forms the delta-range as the
difference of consecutive pseudoranges over the interval T):

* ``"difference"`` (default): ``z_k = [g_k(x_k) - g_{k-1}(x_{k-1})] / T``, ``g`` the DGPS
  pseudorange difference function above (with trop, iono and clock bias) at the two epochs;
* ``"instantaneous"``: ``z_k = h_k(x_k)``, the range-rate difference at t_k;
* ``"mixed"``: the INS-computed *instantaneous* range-rate at t_k minus a delta-range
  measured over the interval, ``z_k = Rdot_INS(t_k) - [PR(t_k) - PR(t_{k-1})] / T``. The true
  range no longer cancels: ``z`` carries ``Rdot_t(t_k) - [R_t(t_k) - R_t(t_{k-1})] / T``
  (about ``Rddot T / 2``: ~0.5 ft/s median in straight flight, hundreds of ft/s in a fighter's
  turns), which the thesis' filter model
  (eq. 4.20) does not contain. This is what a filter built on eq. 4.19 would meet with real
  carrier-count delta-ranges; it is offered to study the velocity-aiding anomaly (5.4, 6.2.1).

Options of the velocity-aiding study (:mod:`enrs.study.anomaly`; each changes only truth or only
filter, tested in tests/test_anomaly.py):

* ``receiver_noise`` (DGPS pseudorange and delta-range, :data:`RECEIVER_NOISE`): ``"state"`` makes
  the truth read the receiver-noise states ``dgps_sv{i}_prn``, so a delta-range formed from
  consecutive pseudoranges carries ``-(n_k - n_{k-1}) / T``, correlated with both pseudoranges;
* ``time_tag`` (delta-range, :data:`DELTA_RANGE_TIME_TAGS`): ``"start"`` makes the filter predict
  with the geometry of the interval's first epoch;
* ``filter_velocity_frame`` (range-rate and delta-range, :data:`FILTER_VELOCITY_FRAMES`): a frame
  error in the filter's velocity-error map (wander angle omitted, axes read as NWU, a flipped
  vertical or east axis); the truth keeps the exact map;
* ``filter_drift_state`` (delta-range): the state the filter reads as the receiver clock drift (an
  index error: ``rrs_bv`` is state #22 of the 48-state ENRS filter, where the 22-state DGPS filter
  has ``dgps_clk_d``);
* ``filter_model`` (delta-range, :data:`FILTER_DELTA_RANGE_MODELS`): ``"delayed_state"`` predicts
  ``[g_k(x_k) - g_{k-1}(x_{k-1})] / T`` from the filter's pseudorange function at both epochs, the
  previous one on the delayed copies ``prev_*`` (:func:`delayed_state_sources`; the engine's
  ``StateCopy`` fills them), with H over both blocks (Brown and Hwang's delayed-state measurement);
  ``"stored_estimate"`` predicts the same difference from the current estimate and the estimate
  held in ``prev_*`` but gains with eq. 4.20's instantaneous H at t_k on the current states (one
  routine forming truth and prediction, the thesis' H in the gain). Its residual's map then differs
  from its gain's H, which the covariance analysis (one H for both) does not represent:
  :attr:`DGPSDeltaRange.covariance_exact` is False, and the study runs it by Monte Carlo only;
* ``range_noise`` (RRS range and range-rate, :data:`RECEIVER_NOISE` values): ``"state"`` makes the
  truth read the range-noise states ``rrs_T{i}_rn`` (:func:`enrs.models.rrs.range_noise_model`):
  the range carries ``-n_k`` and the range-rate, formed from consecutive ranges, ``-(n_k - n_{k-1})
  / T`` beside its eq.-4.30 geometry (variance 2 R / T^2 = 0.22 ft^2/s^2 at R = 4 ft^2, T = 6 s,
  correlated with both ranges); the filter unchanged.

All three truth models are in ft/s (the printed R = 0.16 ft^2/s^2 is velocity-like). The filter's prediction
is the thesis' instantaneous form ``h_k(x_hat_k)``, a function of the current state, unless ``filter_model``
says otherwise (``delayed_state``: the fix; ``stored_estimate``: hypothesis h of the anomaly study).

Scenario interface used (see :class:`ScenarioGeometry`): the trajectory (``scenario.traj``)
and, for SV measurements, ``scenario.sv_state(k, channel) -> (r_ecef, v_ecef)`` with the
elevation mask of the SV selection; for RRS measurements the six transponder ECEF positions
and their visibility (``scenario.transponder_visible``, (n, 6) bool).
"""

from __future__ import annotations

import math
import os
import weakref
from collections.abc import Sequence

import numpy as np

from enrs.models.errormap import USER_STATES, user_error_maps_many
from enrs.models.states import StateSet

__all__ = [
    "ScenarioGeometry",
    "RRSRange",
    "RRSRangeRate",
    "GPSPseudorange",
    "DGPSPseudorange",
    "DGPSDeltaRange",
    "MEASUREMENTS",
    "DELTA_RANGE_MODELS",
    "RECEIVER_NOISE",
    "DELTA_RANGE_TIME_TAGS",
    "FILTER_VELOCITY_FRAMES",
    "FILTER_DELTA_RANGE_MODELS",
    "delayed_state_sources",
    "RRS_ATMOSPHERE",
    "build_measurement",
]

#: Units of the transponder atmospheric state in the range measurement (option of RRSRange).
RRS_ATMOSPHERE = ("ft", "fraction")

#: Truth models of the delta-range (see the module docstring).
DELTA_RANGE_MODELS = ("difference", "instantaneous", "mixed")

#: Where the truth pseudorange/delta-range receiver noise comes from (option ``receiver_noise``):
#: ``"engine"`` (the thesis: the engine adds independent white noise of variance R to each) or
#: ``"state"`` (the truth states ``dgps_sv{i}_prn`` of :func:`enrs.models.dgps.receiver_noise_model`,
#: read by the pseudorange and, through it, by the delta-range formed from consecutive pseudoranges).
RECEIVER_NOISE = ("engine", "state")

#: Epoch at which the filter evaluates the delta-range it predicts (option ``time_tag``).
DELTA_RANGE_TIME_TAGS = ("end", "start")

#: The filter's model of the delta-range (option ``filter_model``): ``"instantaneous"`` (eq. 4.19,
#: the range-rate difference at t_k, a function of the current state) or ``"delayed_state"``
#: ([g_k(x_k) - g_{k-1}(x_{k-1})] / T, the filter's pseudorange function at both epochs, reading
#: the delayed copies ``prev_*`` of the states it needs; Brown and Hwang's delayed-state measurement).
#: ``"stored_estimate"``: the delayed-state prediction from the estimate stored in ``prev_*``, with
#: eq. 4.20's instantaneous H in the gain (the velocity-aiding study's hypothesis h).
FILTER_DELTA_RANGE_MODELS = ("instantaneous", "delayed_state", "stored_estimate")

#: How the filter maps the INS velocity error into ECEF in a rate measurement (option
#: ``filter_velocity_frame``; the truth always uses the exact map): ``"true"`` (the wander-azimuth
#: true frame, exact), ``"no_wander"`` (the true-frame components taken as ENU: the wander angle
#: omitted), ``"nwu"`` (the true-frame components taken as north, west, up), ``"down"`` (the vertical
#: component's sign flipped: z read as down) or ``"west"`` (x read as west: the east component's sign).
FILTER_VELOCITY_FRAMES = ("true", "no_wander", "nwu", "down", "west")


# ---------------------------------------------------------------------------
# Scenario access
# ---------------------------------------------------------------------------
def _first_attr(obj, names: Sequence[str]):
    for n in names:
        if obj is not None and hasattr(obj, n):
            return getattr(obj, n)
    return None


class ScenarioGeometry:
    """Read-only access to the geometry a measurement needs, with per-sample caching.

    Parameters
    ----------
    scenario : object
        An :class:`enrs.scenario.build.Scenario` or any object with: the trajectory as ``traj`` or
        ``trajectory``; for SV measurements ``sv_state(k, channel) -> (r_ecef, v_ecef)`` and,
        optionally, ``sv_visible(k, channel)`` (else an SV counts as visible above the
        selection's elevation mask ``selection.mask_deg``, or always when there is none); for
        RRS measurements the transponder ECEF positions (``transponder_positions``,
        ``transponder_ecef`` or ``transponders.r_ecef``, (6, 3) ft) and their visibility
        ``transponder_visible`` as an (n, 6) bool array or a function ``(k, i) -> bool``
        (absent: always visible).
    """

    _shared: weakref.WeakValueDictionary = weakref.WeakValueDictionary()

    def __init__(self, scenario):
        self.scenario = scenario
        traj = getattr(scenario, "traj", None)
        self.traj = traj if traj is not None else getattr(scenario, "trajectory", None)
        if self.traj is None:
            raise TypeError(f"scenario {type(scenario).__name__} has no trajectory (traj)")
        self.n_samples = len(self.traj.t)
        self._maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._sv: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        sel = getattr(scenario, "selection", None)
        mask = getattr(sel, "mask_deg", None)
        self._sin_mask = None if mask is None else math.sin(math.radians(float(mask)))

    @classmethod
    def of(cls, scenario) -> ScenarioGeometry:
        """The geometry of ``scenario``, shared by every measurement built on it (one cache)."""
        if isinstance(scenario, ScenarioGeometry):
            return scenario
        geo = cls._shared.get(id(scenario))
        if geo is None or geo.scenario is not scenario:
            geo = cls(scenario)
            cls._shared[id(scenario)] = geo
        return geo

    def check_k(self, k) -> int:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= int(k) < self.n_samples:
            raise IndexError(f"trajectory sample {k!r} outside 0..{self.n_samples - 1}")
        return int(k)

    def user(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """True user ECEF position (ft) and velocity (ft/s) at sample ``k``."""
        return np.asarray(self.traj.r_ecef[k], float), np.asarray(self.traj.v_ecef[k], float)

    def maps(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(Mp, Mv), each (3, 7) over :data:`enrs.models.errormap.USER_STATES`, cached per sample."""
        m = self._maps.get(k)
        if m is None:
            self.maps_many(np.array([k]))
            m = self._maps[k]
        return m

    def maps_many(self, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Mp, Mv) at the samples ``ks``, (K, 3, 7) each; computes the missing ones in one call.

        A sample's maps are bitwise the same whether computed alone or with others
        (:func:`enrs.models.errormap.user_error_maps_many` is elementwise over samples).
        """
        ks = [int(k) for k in ks]
        missing = sorted({k for k in ks if k not in self._maps})
        if missing:
            Mp, Mv = user_error_maps_many(self.traj, np.array(missing))
            for i, k in enumerate(missing):
                self._maps[k] = (Mp[i], Mv[i])
        if not ks:
            return np.zeros((0, 3, len(USER_STATES))), np.zeros((0, 3, len(USER_STATES)))
        return np.stack([self._maps[k][0] for k in ks]), np.stack([self._maps[k][1] for k in ks])

    # --- SVs ------------------------------------------------------------
    def sv(self, k: int, channel: int) -> tuple[np.ndarray, np.ndarray]:
        """ECEF position and velocity of the SV on ``channel`` at sample ``k``."""
        key = (k, channel)
        s = self._sv.get(key)
        if s is None:
            fn = getattr(self.scenario, "sv_state", None)
            if fn is None:
                raise TypeError("scenario has no sv_state(k, channel) for SV measurements")
            r, v = fn(k, channel)
            s = self._sv[key] = (np.asarray(r, float).reshape(3), np.asarray(v, float).reshape(3))
        return s

    def sv_many(self, ks: np.ndarray, channel: int) -> tuple[np.ndarray, np.ndarray]:
        """ECEF positions and velocities (K, 3) of the SV on ``channel`` at the samples ``ks``."""
        sel = getattr(self.scenario, "selection", None)
        r_sv, v_sv = getattr(sel, "r_sv", None), getattr(sel, "v_sv", None)
        if r_sv is not None and v_sv is not None and hasattr(self.scenario, "sv_state"):
            ks = np.asarray(ks, dtype=np.intp)
            return np.asarray(r_sv, float)[ks, channel], np.asarray(v_sv, float)[ks, channel]
        if len(ks) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        rv = [self.sv(int(k), channel) for k in ks]
        return np.stack([r for r, _ in rv]), np.stack([v for _, v in rv])

    def same_sv(self, k0: int, k1: int, channel: int) -> bool:
        """Whether ``channel`` tracks one SV over samples k0..k1 (True when unknown)."""
        slots = getattr(getattr(self.scenario, "selection", None), "slots", None)
        if slots is not None:
            seg = np.asarray(slots[k0 : k1 + 1, channel])
            return bool((seg == seg[0]).all())
        fn = getattr(self.scenario, "slot", None)
        return True if fn is None else fn(k0, channel) == fn(k1, channel)

    def sv_visible(self, k: int, channel: int) -> bool:
        """Whether the SV on ``channel`` is usable at sample ``k`` (above the elevation mask)."""
        fn = getattr(self.scenario, "sv_visible", None)
        if fn is not None:
            return bool(fn(k, channel))
        if self._sin_mask is None:
            return True
        r_u, _ = self.user(k)
        r_s, _ = self.sv(k, channel)
        los = r_s - r_u
        lat, lon = float(self.traj.lat[k]), float(self.traj.lon[k])
        up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
        return bool(los @ up > self._sin_mask * math.sqrt(los @ los))

    # --- transponders ----------------------------------------------------
    def sites(self) -> np.ndarray:
        """Transponder ECEF positions (n, 3), ft."""
        r = _first_attr(self.scenario, ("transponder_positions", "transponder_ecef"))
        if r is None:
            r = _first_attr(getattr(self.scenario, "transponders", None), ("r_ecef", "ecef"))
        if r is None:
            raise TypeError("scenario has no transponder ECEF positions for RRS measurements")
        return np.asarray(r, float).reshape(-1, 3)

    def site_visible(self, k: int, i: int) -> bool:
        """Whether transponder ``i`` sees the aircraft at sample ``k`` (horizon and range)."""
        vis = getattr(self.scenario, "transponder_visible", None)
        if vis is None:
            return True
        if callable(vis):
            return bool(vis(k, i))
        return bool(vis[k, i])


# ---------------------------------------------------------------------------
# State layouts
# ---------------------------------------------------------------------------
class _Layout:
    """Column indices of one state set for one measurement and channel count.

    ``pos[ch]``: 3 columns of the site/SV position error (or -1); ``terms[ch]``: list of
    (column, kind) of scalar error states entering with coefficient -1 (kind ``"unit"``)
    or -|d| (kind ``"range"``, the transponder atmosphere).
    """

    def __init__(self, states: StateSet, spec: _Spec, n_channels: int, strict: bool, who: str):
        missing_ins = [n for n in USER_STATES if n not in states]
        if missing_ins:
            raise KeyError(f"{who}: INS states {missing_ins} are not in state set {states.label}")
        self.n = len(states)
        self.ins = states.indices(USER_STATES)
        self.pos: list[np.ndarray] = []
        self.terms: list[list[tuple[int, str]]] = []
        needed = []
        for ch in range(n_channels):
            i = str(ch + 1)
            pos = [spec.pos.replace("{i}", i) + ax for ax in ("_x", "_y", "_z")] if spec.pos else []
            terms = [(t.replace("{i}", i), kind) for t, kind in spec.terms]
            needed += pos + [t for t, _ in terms]
            self.pos.append(np.array([states.index(n) if n in states else -1 for n in pos], dtype=int))
            self.terms.append([(states.index(n), kind) for n, kind in terms if n in states])
        if strict:
            missing = [n for n in dict.fromkeys(needed) if n not in states]
            if missing:
                raise KeyError(f"{who}: truth state set {states.label} lacks {missing}")

    def columns(self, ch: int) -> list[int]:
        """The columns h of channel ``ch`` reads, in the maps' order: INS user states, the site/SV
        position error, the scalar error terms (the same at every sample)."""
        return list(dict.fromkeys([int(c) for c in self.ins] + [int(c) for c in self.pos[ch] if c >= 0]
                                  + [c for c, _ in self.terms[ch]]))  # fmt: skip


class _Spec:
    """Names of the aiding states a measurement uses (``{i}`` = 1-based channel)."""

    def __init__(self, pos: str, terms: Sequence[tuple[str, str]]):
        self.pos = pos  # prefix of the x, y, z position-error states ("" = none)
        self.terms = tuple(terms)


def _as_runs(x, n: int, who: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != n:
        raise ValueError(f"{who}: state array has shape {x.shape}, expected (runs, {n})")
    return x


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-run dot product over the last axis: a stack of (1, 3) by (3, 1) products (one BLAS dot each)."""
    return np.matmul(a[..., None, :], b[..., :, None])[..., 0, 0]


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product over the last axis (length 3), elementwise (per run, fixed order)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


class _MapTable:
    """Linear maps of one (channel, layout) at a set of samples, stacked (see ``_build_maps``)."""

    __slots__ = ("cols", "d", "w", "R0", "rdot0", "A", "B", "c", "L", "J")

    def __init__(self, cols, d, w, R0, rdot0, A, B, c, L, J):
        self.cols, self.d, self.w, self.R0, self.rdot0 = cols, d, w, R0, rdot0
        self.A, self.B, self.c, self.L, self.J = A, B, c, L, J


#: Whether ``predict_sparse`` (the engine's path) evaluates h and H by the compiled kernel
#: (:func:`_eval_kernel`, numba); ``ENRS_COMPILED=0`` keeps the numpy products, as the engine's update.
USE_COMPILED = os.environ.get("ENRS_COMPILED", "1") != "0"
_EVAL: dict = {}


def _eval_kernel():
    """The numba form of :meth:`_Measurement._evaluate` (sparse, with H), compiled once; None without numba.

    ``cache=True``, fastmath off (IEEE arithmetic): a run's numbers do not depend on its batch.
    """
    if "kernel" not in _EVAL:
        try:
            import numba
        except ImportError:  # numba is a dependency, but the numpy path stays complete without it
            _EVAL["kernel"] = None
        else:
            try:
                _EVAL["kernel"] = numba.njit(cache=True, fastmath=False, nogil=True)(_evaluate_runs)
            except RuntimeError:  # no writable cache location
                _EVAL["kernel"] = numba.njit(cache=False, fastmath=False, nogil=True)(_evaluate_runs)
    return _EVAL["kernel"]


def warm_kernel() -> None:
    """Compile (or load) the evaluation kernel's one specialization now, before forking workers.

    Forked workers inherit the machine code instead of each loading it from numba's cache (or
    compiling it); called by :meth:`_Measurement.precompute` and before a study forks. The
    arguments have the types and layouts of the real call (its L, built by concatenating swapped
    axes, is in no contiguous order: layout 'A').
    """
    if USE_COMPILED and not _EVAL.get("warm") and _eval_kernel() is not None:
        i = np.zeros(2, dtype=np.intp)
        L = np.zeros((1, 2, 14))[:, :, ::2]  # neither C nor F ordered, as the real maps
        _eval_kernel()(np.zeros((1, 2)), i, L, np.ones((1, 3)), np.zeros((1, 3)),
                       np.ones(1), np.zeros(1), np.zeros((1, 6, 2)), np.zeros((1, 2)), 0, True,
                       np.empty(1), np.empty((1, 2)))
        _EVAL["warm"] = True


def _evaluate_runs(x, cols, Ls, ds, ws, R0s, rdot0s, Js, cs, row, rate, z, H):  # pragma: no cover - compiled
    """h (B,) and H over ``cols`` (B, m) at the states ``x`` (B, n), run by run, into ``z`` and ``H``.

    The formulas of :meth:`_Measurement._nonlinear` on ``lin = x[cols] L``, each run on its own
    numbers only (equal to the numpy path to round-off: BLAS may sum a product in another order).
    The maps are a :class:`_MapTable`'s arrays, read at sample ``row`` (no views made per call).
    """
    L, d, w, J, c = Ls[row], ds[row], ws[row], Js[row], cs[row]
    R0, rdot0 = R0s[row], rdot0s[row]
    m = cols.shape[0]
    lin = np.empty(7)
    g = np.empty(6)
    for b in range(x.shape[0]):
        for q in range(7):
            acc = 0.0
            for a in range(m):
                acc += x[b, cols[a]] * L[a, q]
            lin[q] = acc
        de0 = d[0] + lin[0]
        de1 = d[1] + lin[1]
        de2 = d[2] + lin[2]
        rho = math.sqrt(de0 * de0 + de1 * de1 + de2 * de2)
        if rate:
            we0 = w[0] + lin[3]
            we1 = w[1] + lin[4]
            we2 = w[2] + lin[5]
            S = de0 * we0 + de1 * we1 + de2 * we2
            Sr = S / rho
            z[b] = Sr - rdot0 - lin[6]
            g[3] = de0 / rho
            g[4] = de1 / rho
            g[5] = de2 / rho
            g[0] = (we0 - Sr * g[3]) / rho
            g[1] = (we1 - Sr * g[4]) / rho
            g[2] = (we2 - Sr * g[5]) / rho
            nr = 6
        else:
            # |d + e| - |d| without cancellation: e.(2 d + e) / (|d + e| + |d|)
            num = lin[0] * (de0 + d[0]) + lin[1] * (de1 + d[1]) + lin[2] * (de2 + d[2])
            z[b] = num / (rho + R0) - lin[6]
            g[0] = de0 / rho
            g[1] = de1 / rho
            g[2] = de2 / rho
            nr = 3
        for a in range(m):
            acc = g[0] * J[0, a]
            for r in range(1, nr):
                acc += g[r] * J[r, a]
            H[b, a] = acc - c[a]


# ---------------------------------------------------------------------------
# Measurements
# ---------------------------------------------------------------------------
class _Measurement:
    """Common machinery; subclasses set the class attributes and the spec."""

    name = ""
    interval_s = 0.0
    default_R = 0.0
    kind = ""  # "transponder" or "sv"
    n_channels = 0
    rate = False  # range-rate form (True) or range form
    needs_previous = False
    spec = _Spec("", ())

    def __init__(self, scenario, truth_states: StateSet, filter_states: StateSet, *, R: float | None = None,
                 filter_velocity_frame: str = "true"):
        if filter_velocity_frame not in FILTER_VELOCITY_FRAMES:
            raise ValueError(f"{self.name}: filter_velocity_frame must be one of {FILTER_VELOCITY_FRAMES}, "
                             f"got {filter_velocity_frame!r}")
        if filter_velocity_frame != "true" and not self.rate:
            raise ValueError(f"{self.name}: filter_velocity_frame {filter_velocity_frame!r} applies to rate "
                             "measurements only (range-rate, delta-range)")
        self.filter_velocity_frame = filter_velocity_frame
        self.geometry = ScenarioGeometry.of(scenario)
        self.scenario = self.geometry.scenario
        self.truth_states = truth_states
        self.filter_states = filter_states
        R = self.default_R if R is None else R
        if isinstance(R, bool) or not isinstance(R, (int, float)) or not (R > 0 and math.isfinite(R)):
            raise ValueError(f"{self.name}: R must be a positive number, got {R!r}")
        self.R = float(R)
        self._truth = _Layout(truth_states, self.spec, self.n_channels, True, self.name)
        self._filt = _Layout(filter_states, self.spec, self.n_channels, False, self.name)
        if self.kind == "transponder":
            sites = self.geometry.sites()
            if sites.shape[0] < self.n_channels:
                raise ValueError(
                    f"{self.name}: scenario has {sites.shape[0]} transponders, need {self.n_channels}"
                )
            self._sites = sites
        self._geo_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._lin_cache: dict[tuple[int, int], dict[int, tuple[_MapTable, int]]] = {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(R={self.R}, interval_s={self.interval_s})"

    # --- geometry -------------------------------------------------------
    def _check_channel(self, ch) -> int:
        if (
            isinstance(ch, bool)
            or not isinstance(ch, (int, np.integer))
            or not 0 <= int(ch) < self.n_channels
        ):
            raise ValueError(f"{self.name}: channel {ch!r} outside 0..{self.n_channels - 1}")
        return int(ch)

    def relative(self, k: int, ch: int) -> tuple[np.ndarray, np.ndarray]:
        """True user-minus-site position ``d`` and velocity ``w`` (ECEF) at sample ``k``."""
        key = (k, ch)
        g = self._geo_cache.get(key)
        if g is None:
            r_u, v_u = self.geometry.user(k)
            if self.kind == "transponder":
                r_s, v_s = self._sites[ch], np.zeros(3)
            else:
                r_s, v_s = self.geometry.sv(k, ch)
            g = self._geo_cache[key] = (r_u - r_s, v_u - v_s)
        return g

    def previous_sample(self, k: int) -> int:
        """Trajectory sample of the previous epoch (one interval before ``k``)."""
        traj = self.geometry.traj
        kp = int(traj.index_at(float(traj.t[k]) - self.interval_s))
        if kp < 0 or kp >= k:
            raise ValueError(f"{self.name}: no previous epoch before sample {k} (t = {traj.t[k]!r} s)")
        return kp

    def channels(self, k: int) -> list[int]:
        """Visible channel ids at trajectory sample ``k``."""
        k = self.geometry.check_k(k)
        vis = self.geometry.site_visible if self.kind == "transponder" else self.geometry.sv_visible
        return [ch for ch in range(self.n_channels) if vis(k, ch)]

    # --- the nonlinear function and its Jacobian ------------------------
    def _build_maps(self, ks: np.ndarray, ch: int, lay: _Layout) -> None:
        """The linear maps of (``ks``, ``ch``, ``lay``), stacked over the samples, into the cache.

        For each sample: ``cols``, the state columns involved (the same at every sample);
        ``A``: x[cols] -> e = dr_U - dX_site (3, m); ``B``: x[cols] -> eps = dv_U (3, m);
        ``c``: x[cols] -> the sum of the scalar error terms, so that
        h = f(d + A x, w + B x) - c x; and the stacked forms ``L`` = [A^T, B^T, c] (m, 7) and
        ``J`` = [A; B] (6, m) for per-run products. Everything is elementwise over the samples,
        so a sample's maps are bitwise the same whether built alone or with others.
        """
        ks = np.asarray(ks, dtype=np.intp)
        K = ks.size
        Mp, Mv = self.geometry.maps_many(ks)
        r_u = np.asarray(self.geometry.traj.r_ecef, float)[ks]
        v_u = np.asarray(self.geometry.traj.v_ecef, float)[ks]
        if self.kind == "transponder":
            d, w = r_u - self._sites[ch], v_u - np.zeros(3)
        else:
            r_s, v_s = self.geometry.sv_many(ks, ch)
            d, w = r_u - r_s, v_u - v_s
        R0 = np.sqrt(_dot3(d, d))
        rdot0 = _dot3(d, w) / R0
        pos = [int(c) for c in lay.pos[ch]]
        cols = lay.columns(ch)
        where = {c: i for i, c in enumerate(cols)}
        n = len(cols)
        A = np.zeros((K, 3, n))
        B = np.zeros((K, 3, n))
        c_vec = np.zeros((K, n))
        ins = [where[int(c)] for c in lay.ins]
        A[:, :, ins] = Mp
        B[:, :, ins] = Mv if lay is not self._filt else self._filter_velocity_map(ks, Mv)
        for axis, col in enumerate(pos):
            if col >= 0:
                A[:, axis, where[col]] -= 1.0
        for col, kind in lay.terms[ch]:
            c_vec[:, where[col]] += R0 if kind == "range" else 1.0
        L = np.concatenate([np.swapaxes(A, 1, 2), np.swapaxes(B, 1, 2), c_vec[:, :, None]], axis=2)
        J = np.ascontiguousarray(np.concatenate([A, B], axis=1))
        table = _MapTable(np.array(cols, dtype=np.intp), d, w, R0, rdot0, A, B, c_vec, L, J)
        cache = self._lin_cache.setdefault((ch, id(lay)), {})
        for i, k in enumerate(ks.tolist()):
            cache[k] = (table, i)

    def _filter_velocity_map(self, ks: np.ndarray, Mv: np.ndarray) -> np.ndarray:
        """The filter's velocity-error map (K, 3, 7): the exact ``Mv`` or a frame error of it.

        ``Mv`` gives the ECEF velocity error ``C_te v_t``. ``"no_wander"`` makes it ``C_ne v_t``
        (the wander angle omitted: true-frame components taken as east, north, up), ``"nwu"``
        ``C_ne [-v_y, v_x, v_z]`` (taken as north, west, up). Only the filter's H and prediction
        change; the truth uses the exact map.
        """
        if self.filter_velocity_frame == "true":
            return Mv
        from enrs.scenario.earth import C_ne

        traj = self.geometry.traj
        C_te = np.asarray(traj.C_te, float)[ks]
        C_n = C_ne(np.asarray(traj.lat, float)[ks], np.asarray(traj.lon, float)[ks])
        swap = {"nwu": [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],  # (N, W, U): E = -v_y, N = v_x
                "down": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],  # U = -v_z
                "west": [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}  # E = -v_x
        if self.filter_velocity_frame in swap:
            C_n = C_n @ np.array(swap[self.filter_velocity_frame])
        return C_n @ np.swapaxes(C_te, 1, 2) @ Mv

    def _linear_maps(self, k: int, ch: int, lay: _Layout) -> tuple[_MapTable, int]:
        """The cached maps of (``k``, ``ch``, ``lay``) as (table, row); built on first use."""
        cache = self._lin_cache.get((ch, id(lay)))
        m = None if cache is None else cache.get(k)
        if m is None:
            self._build_maps(np.array([k]), ch, lay)
            m = self._lin_cache[(ch, id(lay))][k]
        return m

    def precompute(self, ks, channels) -> None:
        """Build the linear maps of the (sample, channel) pairs a run will evaluate, in bulk.

        Optional part of the Measurement contract (the engine calls it once per
        configuration): the maps are the same for every run and for truth and filter, and
        the same numbers as built on first use, one sample at a time.

        Parameters
        ----------
        ks, channels : sequence of int
            Trajectory samples and channel ids, pairwise.
        """
        ks = np.asarray(ks, dtype=np.intp)
        channels = np.asarray(channels, dtype=np.intp)
        warm_kernel()
        for ch in np.unique(channels).tolist():
            for lay in (self._truth, self._filt):
                cache = self._lin_cache.get((ch, id(lay)), {})
                todo = np.unique(ks[channels == ch])
                todo = todo[[int(k) not in cache for k in todo]]
                if todo.size:
                    self._build_maps(todo, ch, lay)

    def _nonlinear(self, lin, d, w, R0, rdot0, rate, jacobian, J, c):
        """h and its Jacobian over ``cols`` from ``lin`` = x[cols] L, per run (shape (..., 7)).

        Every product is per run (a stack of vector-matrix products, or elementwise over the
        three ECEF axes), never a 2-D matrix product over the runs: BLAS rounds a 2-D product
        differently with the number of rows, and a run's numbers must not depend on its batch.
        """
        e = lin[..., 0:3]  # user position error minus site/SV position error, ECEF
        xc = lin[..., 6]  # the scalar error terms (sign +)
        de = d + e
        rho = np.sqrt(_dot(de, de))
        Hs = None
        if rate:
            we = w + lin[..., 3:6]
            S = _dot(de, we)
            z = S / rho - rdot0 - xc
            if jacobian:
                # d(S/R)/d(position) = (w + eps)/R - S (d + e)/R^3 (eqs. 4.19, 4.29 print R^(-3/2))
                g = np.empty(lin.shape[:-1] + (1, 6))
                np.divide(de, rho[..., None], out=g[..., 0, 3:6])
                np.subtract(we, (S / rho)[..., None] * g[..., 0, 3:6], out=g[..., 0, 0:3])
                g[..., 0, 0:3] /= rho[..., None]
                Hs = np.matmul(g, J)[..., 0, :] - c
        else:
            # |d + e| - |d| written without cancellation: e.(2 d + e) / (|d + e| + |d|)
            z = _dot(e, de + d) / (rho + R0) - xc
            if jacobian:
                Hs = np.matmul((de / rho[..., None])[..., None, :], J[..., 0:3, :])[..., 0, :] - c
        return z, Hs

    def _evaluate(
        self, k: int, ch: int, x: np.ndarray, lay: _Layout, jacobian: bool, rate: bool | None = None,
        sparse: bool = False,
    ):
        """h_k(x) (runs,) and, with ``jacobian``, H (runs, n) at the states ``x`` (runs, n).

        With ``sparse``, returns (z, cols, H[:, cols]) instead of (z, H).
        """
        rate = self.rate if rate is None else rate
        t, i = self._linear_maps(k, ch, lay)
        if sparse and jacobian and USE_COMPILED and x.flags.c_contiguous:
            kernel = _eval_kernel()
            if kernel is not None:  # one compiled call: lin, h and H per run, the formulas below
                z = np.empty(x.shape[0])
                Hs = np.empty((x.shape[0], t.cols.size))
                kernel(x, t.cols, t.L, t.d, t.w, t.R0, t.rdot0, t.J, t.c, i, rate, z, Hs)
                return z, t.cols, Hs
        # np.take, not x[:, cols]: fancy indexing lays the result out batch-innermost, so the
        # per-run strides (and BLAS's code path) would depend on the number of runs.
        lin = np.matmul(np.take(x, t.cols, axis=1)[:, None, :], t.L[i])[:, 0, :]
        z, Hs = self._nonlinear(lin, t.d[i], t.w[i], t.R0[i], t.rdot0[i], rate, jacobian, t.J[i], t.c[i])
        if not jacobian:
            return z, None
        if sparse:
            return z, t.cols, Hs
        H = np.zeros((x.shape[0], lay.n))
        H[:, t.cols] = Hs
        return z, H

    def _evaluate_many(self, ks: np.ndarray, ch: int, X: np.ndarray, lay: _Layout,
                       rate: bool | None = None, jacobian: bool = False):
        """h at (``ks[e]``, ``ch``) for the states ``X[0][X[1][e]]`` ((S, runs, n), (E,)): (E, runs).

        Pair e and run b get the numbers of ``_evaluate(ks[e], ch, X[e][b:b+1], ...)`` up to the
        BLAS kernel of the per-pair product: each (e, b) is its own vector-matrix product. With
        ``jacobian``, returns (h, H) with H (E, runs, n) over every column of ``lay`` (zero off the
        channel's columns), as ``_evaluate(..., jacobian=True)``.
        """
        rate = self.rate if rate is None else rate
        cache = self._lin_cache.get((ch, id(lay)), {})
        ks = np.asarray(ks, dtype=np.intp)
        if not all(int(k) in cache for k in ks):
            self.precompute(ks, np.full(ks.size, ch))
            cache = self._lin_cache[(ch, id(lay))]
        rows = [cache[int(k)] for k in ks]
        t0 = rows[0][0]
        names = ("L", "d", "w", "R0", "rdot0") + (("J", "c") if jacobian else ())
        if all(t is t0 for t, _ in rows):
            idx = np.array([i for _, i in rows], dtype=np.intp)
            maps = [getattr(t0, a)[idx] for a in names]
        else:
            maps = [np.stack([getattr(t, a)[i] for t, i in rows]) for a in names]
        L, d, w, R0, rdot0 = maps[:5]
        X, index = X
        xs = np.take(np.take(X, t0.cols, axis=2), index, axis=0)
        lin = np.matmul(xs[:, :, None, :], L[:, None, :, :])[:, :, 0, :]
        if not jacobian:
            z, _ = self._nonlinear(lin, d[:, None, :], w[:, None, :], R0[:, None], rdot0[:, None], rate,
                                   False, None, None)  # fmt: skip
            return z
        J, c = maps[5:]
        z, Hs = self._nonlinear(lin, d[:, None, :], w[:, None, :], R0[:, None], rdot0[:, None], rate, True,
                                J[:, None], c[:, None])  # fmt: skip
        H = np.zeros(Hs.shape[:2] + (lay.n,))
        H[:, :, t0.cols] = Hs
        return z, H

    @staticmethod
    def _term_sum(lay: _Layout, ch: int, x: np.ndarray, R0: float) -> np.ndarray:
        """Sum of the scalar error states entering with -1 (or -|d|): their total, sign +."""
        out = np.zeros(x.shape[0])
        for col, kind in lay.terms[ch]:
            out = out + (R0 if kind == "range" else 1.0) * x[:, col]
        return out

    # --- contract -------------------------------------------------------
    def synthesize(self, k: int, ch: int, x_truth, x_truth_prev=None) -> np.ndarray:
        """Noise-free measurement (runs,) from the true geometry and the truth error states."""
        k = self.geometry.check_k(k)
        ch = self._check_channel(ch)
        x = _as_runs(x_truth, self._truth.n, self.name)
        return self._evaluate(k, ch, x, self._truth, jacobian=False)[0]

    def predict(self, k: int, ch: int, x_filt, x_filt_prev=None) -> tuple[np.ndarray, np.ndarray]:
        """The EKF prediction (runs,) and Jacobian H (runs, n_f) at the filter's estimate."""
        k = self.geometry.check_k(k)
        ch = self._check_channel(ch)
        x = _as_runs(x_filt, self._filt.n, self.name)
        return self._evaluate(k, ch, x, self._filt, jacobian=True)

    def predict_sparse(self, k: int, ch: int, x_filt, x_filt_prev=None):
        """:meth:`predict` with H over its structural columns: (z_hat (runs,), cols (m,), H[:, cols]).

        Optional part of the Measurement contract: the engine's update then works on the few
        columns a measurement touches; ``cols`` depends on the channel only, never on the values.
        """
        k = self.geometry.check_k(k)
        ch = self._check_channel(ch)
        x = _as_runs(x_filt, self._filt.n, self.name)
        return self._evaluate(k, ch, x, self._filt, jacobian=True, sparse=True)

    def synthesize_many(self, ks, channels, X, index, X_prev=None, index_prev=None) -> np.ndarray:
        """:meth:`synthesize` for many (sample, channel) pairs at once: (E, runs).

        Optional part of the Measurement contract. Pair e is sample ``ks[e]``, channel
        ``channels[e]`` at the truth states ``X[index[e]]`` ((S, runs, n_truth); ``X_prev[index_prev[e]]``
        at the previous epoch, for delta-range). Every pair and run is its own product, so a
        run's numbers do not depend on the batch or on the other pairs.
        """
        ks = np.asarray(ks, dtype=np.intp)
        channels = np.asarray(channels, dtype=np.intp)
        index = np.asarray(index, dtype=np.intp)
        X = np.asarray(X, dtype=np.float64)
        out = np.empty((ks.size, X.shape[1]))
        for ch in np.unique(channels).tolist():
            e = np.flatnonzero(channels == ch)
            xp = None if X_prev is None else (np.asarray(X_prev, dtype=np.float64),
                                              np.asarray(index_prev, dtype=np.intp)[e])  # fmt: skip
            out[e] = self._synthesize_channel(ks[e], self._check_channel(ch), (X, index[e]), xp)
        return out

    def _synthesize_channel(self, ks, ch, X, X_prev):
        return self._evaluate_many(ks, ch, X, self._truth)

    def synthesize_columns(self, ch: int) -> tuple[np.ndarray, np.ndarray | None]:
        """The truth states :meth:`synthesize` reads on channel ``ch``: (now, at the previous epoch).

        Optional part of the Measurement contract (the covariance analysis differentiates the truth
        function on these columns only; its derivative in any other state is exactly zero). The
        same at every sample; the second is None for a measurement without ``needs_previous``.
        """
        cols = np.array(self._truth.columns(self._check_channel(ch)), dtype=np.intp)
        return cols, (np.zeros(0, dtype=np.intp) if self.needs_previous else None)

    def predict_many(self, ks, channels, X, index, X_prev=None, index_prev=None):
        """:meth:`predict` for many (sample, channel) pairs at once: (z_hat (E, runs), H (E, runs, n_f)).

        Optional part of the Measurement contract (the covariance analysis linearizes all the
        updates of a measurement at the nominal in one call). Pair e is sample ``ks[e]``, channel
        ``channels[e]`` at the filter states ``X[index[e]]`` ((S, runs, n_f); ``X_prev[index_prev[e]]``
        at the previous epoch). The formulas of :meth:`predict`, every pair and run its own
        products (the per-pair numbers of :meth:`predict`, up to the BLAS kernel of a product).
        """
        ks = np.asarray(ks, dtype=np.intp)
        channels = np.asarray(channels, dtype=np.intp)
        index = np.asarray(index, dtype=np.intp)
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 3 or X.shape[2] != self._filt.n:
            raise ValueError(f"{self.name}: state stack has shape {X.shape}, "
                             f"expected (S, runs, {self._filt.n})")
        if ks.size and (ks.min() < 0 or ks.max() >= self.geometry.n_samples):
            raise IndexError(f"trajectory samples outside 0..{self.geometry.n_samples - 1}")
        z = np.empty((ks.size, X.shape[1]))
        H = np.empty((ks.size, X.shape[1], X.shape[2]))
        for ch in np.unique(channels).tolist():
            e = np.flatnonzero(channels == ch)
            xp = None if X_prev is None else (np.asarray(X_prev, dtype=np.float64),
                                              np.asarray(index_prev, dtype=np.intp)[e])  # fmt: skip
            z[e], H[e] = self._predict_channel(ks[e], self._check_channel(ch), (X, index[e]), xp)
        return z, H

    def _predict_channel(self, ks, ch, X, X_prev):
        """z_hat (E, runs) and H (E, runs, n_f) of channel ``ch`` at the samples ``ks`` (:meth:`predict`)."""
        return self._evaluate_many(ks, ch, X, self._filt, jacobian=True)

    def function(self, k: int, ch: int, x, which: str = "filter") -> np.ndarray:
        """The nonlinear function h_k(x) over the ``"filter"`` or ``"truth"`` states (for tests)."""
        lay = self._filt if which == "filter" else self._truth
        return self._evaluate(self.geometry.check_k(k), self._check_channel(ch),
                              _as_runs(x, lay.n, self.name), lay, jacobian=False)[0]  # fmt: skip

    def channel_state_names(self, channel: int, which: str = "truth") -> list[str]:
        """The channel-specific aiding states of ``channel`` this measurement uses (truth or filter set).

        Common states (interrogator biases, receiver clock) are not included.
        """
        lay = self._truth if which == "truth" else self._filt
        states = self.truth_states if which == "truth" else self.filter_states
        ch = self._check_channel(channel)
        cols = [int(c) for c in lay.pos[ch] if c >= 0] + [c for c, _ in lay.terms[ch]]
        common = {t for t, _ in self.spec.terms if "{i}" not in t}
        return [states.names[c] for c in cols if states.names[c] not in common]


class RRSRange(_Measurement):
    """RRS range difference measurement (eqs. 3.11-3.18): R = 4 ft^2, every 6 s.

    ``h = |d + e| - |d| - c_a a_T - b_r``, ``d`` user minus transponder, ``e = dr_U - dX_T``.

    Parameters
    ----------
    atmosphere : {"ft", "fraction"}
        Unit of the atmospheric state ``a_T``: ``"ft"`` (eq. 3.18 as printed, a range error in
        ft, ``c_a = 1``: it contributes -1 to H) or ``"fraction"`` (a fraction of range,
        ``c_a = |d|``: it contributes ``-|d|`` to H).
    range_noise : {"engine", "state"}
        Truth only: ``"state"`` makes the truth also read the range-noise state ``rrs_T{i}_rn``
        (:func:`enrs.models.rrs.range_noise_model`; the engine's own noise should then be
        negligible, :attr:`noise_in_state`). The filter's layout skips the state (it has none).
    """

    name = "rrs_range"
    interval_s = 6.0
    default_R = 4.0
    kind = "transponder"
    n_channels = 6
    spec = _Spec("rrs_T{i}", (("rrs_br", "unit"), ("rrs_T{i}_atm", "unit")))

    def __init__(self, scenario, truth_states, filter_states, *, R=None, atmosphere="ft",
                 range_noise="engine"):
        if atmosphere not in RRS_ATMOSPHERE:
            raise ValueError(f"{self.name}: atmosphere must be one of {RRS_ATMOSPHERE}, got {atmosphere!r}")
        if range_noise not in RECEIVER_NOISE:
            raise ValueError(f"{self.name}: range_noise must be one of {RECEIVER_NOISE}, got {range_noise!r}")
        self.atmosphere = atmosphere
        self.range_noise = range_noise
        self.noise_in_state = range_noise == "state"
        if atmosphere == "fraction":  # the instance's spec: the atmosphere term scales with the range
            self.spec = _Spec("rrs_T{i}", (("rrs_br", "unit"), ("rrs_T{i}_atm", "range")))
        if self.noise_in_state:  # one more scalar term, read only where the state set has it (the truth)
            self.spec = _Spec(self.spec.pos, self.spec.terms + (("rrs_T{i}_rn", "unit"),))
        super().__init__(scenario, truth_states, filter_states, R=R)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(R={self.R}, interval_s={self.interval_s}, "
                f"atmosphere={self.atmosphere!r}, range_noise={self.range_noise!r})")


class RRSRangeRate(_Measurement):
    """RRS range-rate difference measurement (eqs. 4.21-4.30): R = 0.09 ft^2/s^2, every 6 s.

    ``h = (d + e).(w + eps)/|d + e| - d.w/|d| - b_v`` (atmosphere neglected, sec. 4.6).

    Parameters
    ----------
    range_noise : {"engine", "state"}
        Truth only: ``"state"`` forms the range-rate's noise from consecutive noisy ranges, as an
        interrogator that differences its ranges would: the truth adds ``-(n_k - n_{k-1}) / T``, the
        range-noise states ``rrs_T{i}_rn`` that :class:`RRSRange` (same option) also reads, to the
        eq.-4.30 geometry, which is kept (only the noise's origin changes; the thesis is silent on
        how the range-rate is formed). ``needs_previous`` is then True (the engine passes the truth
        at the previous epoch, 6 s before, and skips a transponder not seen then).
    """

    name = "rrs_range_rate"
    interval_s = 6.0
    default_R = 0.09
    kind = "transponder"
    n_channels = 6
    rate = True
    spec = _Spec("rrs_T{i}", (("rrs_bv", "unit"),))

    def __init__(self, scenario, truth_states, filter_states, *, R=None, filter_velocity_frame="true",
                 range_noise="engine"):
        if range_noise not in RECEIVER_NOISE:
            raise ValueError(f"{self.name}: range_noise must be one of {RECEIVER_NOISE}, got {range_noise!r}")
        super().__init__(scenario, truth_states, filter_states, R=R,
                         filter_velocity_frame=filter_velocity_frame)
        self.range_noise = range_noise
        self.noise_in_state = self.needs_previous = range_noise == "state"
        if self.noise_in_state:
            names = [f"rrs_T{i + 1}_rn" for i in range(self.n_channels)]
            missing = [n for n in names if n not in truth_states]
            if missing:
                raise KeyError(f"{self.name}: range_noise 'state' needs the truth states {missing}")
            self._noise_col = [truth_states.index(n) for n in names]

    def __repr__(self) -> str:
        return f"{type(self).__name__}(R={self.R}, range_noise={self.range_noise!r})"

    def _noise_term(self, ks, ch: int, n_now: np.ndarray, n_prev: np.ndarray) -> np.ndarray:
        """-(n_k - n_{k-1}) / T: the range-difference noise, for samples ``ks`` ((E,) or scalar)."""
        t = np.asarray(self.geometry.traj.t, float)
        ks = np.atleast_1d(np.asarray(ks, dtype=np.intp))
        T = t[ks] - t[[self.previous_sample(int(k)) for k in ks]]
        return -(n_now - n_prev) / T.reshape((-1,) + (1,) * (n_now.ndim - 1))

    def _synthesize_channel(self, ks, ch, X, X_prev):
        z = super()._synthesize_channel(ks, ch, X, X_prev)
        if not self.noise_in_state:
            return z
        if X_prev is None:
            raise ValueError(f"{self.name} (range_noise 'state') needs the truth at the previous epoch")
        col = self._noise_col[ch]
        n_now = np.take(X[0][..., col], X[1], axis=0)  # (E, runs)
        n_prev = np.take(X_prev[0][..., col], X_prev[1], axis=0)
        return z + self._noise_term(ks, ch, n_now, n_prev)

    def synthesize_columns(self, ch: int) -> tuple[np.ndarray, np.ndarray | None]:
        cols, _ = super().synthesize_columns(ch)
        if not self.noise_in_state:
            return cols, None
        noise = np.array([self._noise_col[ch]], dtype=np.intp)  # -(n_k - n_{k-1}) / T
        return np.union1d(cols, noise), noise

    def synthesize(self, k: int, ch: int, x_truth, x_truth_prev=None) -> np.ndarray:
        z = super().synthesize(k, ch, x_truth)
        if not self.noise_in_state:
            return z
        if x_truth_prev is None:
            raise ValueError(f"{self.name} (range_noise 'state') needs the truth at the previous epoch")
        col = self._noise_col[self._check_channel(ch)]
        x = _as_runs(x_truth, self._truth.n, self.name)
        xp = _as_runs(x_truth_prev, self._truth.n, self.name)
        return z + self._noise_term(k, ch, x[:, col], xp[:, col])


class GPSPseudorange(_Measurement):
    """GPS pseudorange difference measurement (eqs. 3.26-3.33): R = 9 ft^2, every 10 s.

    Pass ``R=2.0`` for Stacey's 128-state NRS (sec. 3.3.3.3).
    """

    name = "gps_pseudorange"
    interval_s = 10.0
    default_R = 9.0
    kind = "sv"
    n_channels = 4
    spec = _Spec(
        "gps_sv{i}",
        (("gps_sv{i}_cl", "unit"), ("gps_sv{i}_trop", "unit"), ("gps_sv{i}_ion", "unit"),
         ("gps_sv{i}_clk", "unit"), ("gps_clk_b", "unit")),
    )  # fmt: skip


class DGPSPseudorange(_Measurement):
    """DGPS pseudorange difference measurement (eqs. 4.8-4.9): R = 9 ft^2, every 10 s."""

    name = "dgps_pseudorange"
    interval_s = 10.0
    default_R = 9.0
    kind = "sv"
    n_channels = 4
    spec = _Spec(
        "dgps_sv{i}", (("dgps_sv{i}_trop", "unit"), ("dgps_sv{i}_ion", "unit"), ("dgps_clk_b", "unit"))
    )

    def __init__(self, scenario, truth_states, filter_states, *, R=None, receiver_noise="engine"):
        """``receiver_noise="state"``: the truth also reads the noise state ``dgps_sv{i}_prn``
        (:data:`RECEIVER_NOISE`); the engine's own noise should then be negligible
        (:attr:`noise_in_state`, which :func:`enrs.study.problem.build_problem` honours)."""
        if receiver_noise not in RECEIVER_NOISE:
            raise ValueError(f"{self.name}: receiver_noise must be one of {RECEIVER_NOISE}, "
                             f"got {receiver_noise!r}")
        self.receiver_noise = receiver_noise
        self.noise_in_state = receiver_noise == "state"
        if self.noise_in_state:  # the instance's spec: one more scalar term, read only where present
            self.spec = _Spec(self.spec.pos, self.spec.terms + (("dgps_sv{i}_prn", "unit"),))
        super().__init__(scenario, truth_states, filter_states, R=R)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(R={self.R}, receiver_noise={self.receiver_noise!r})"


class DGPSDeltaRange(_Measurement):
    """DGPS delta-range difference measurement (eqs. 4.10-4.20): R = 0.16 ft^2/s^2, every 10 s.

    Parameters
    ----------
    delta_range_model : {"difference", "instantaneous", "mixed"}
        Truth synthesis (module docstring). ``"difference"`` and ``"mixed"`` need the truth
        states at the previous epoch (``needs_previous`` is then True, and the engine skips a channel
        without a previous epoch or reset since it); :meth:`channels` then also drops a channel
        whose SV changed within the interval.
    receiver_noise : {"engine", "state"}
        Truth only: ``"state"`` forms the delta-range from pseudoranges that carry the receiver-noise
        states (needs ``"difference"``).
    time_tag : {"end", "start"}
        Filter only: the epoch whose geometry the prediction uses.
    filter_velocity_frame : str
        Filter only: a frame error of the velocity map (:data:`FILTER_VELOCITY_FRAMES`).
    filter_drift_state : str
        Filter only: the state read as the clock drift (default ``"dgps_clk_d"``).
    filter_model : {"instantaneous", "delayed_state", "stored_estimate"}
        Filter only: eq. 4.19 at t_k, or the delayed-state difference of the pseudorange function
        (needs the filter's ``prev_*`` copies; ``needs_previous`` is then True), or that difference
        predicted from the estimate held in ``prev_*`` with eq. 4.20's instantaneous H at t_k in
        the gain (also needs the copies; :attr:`covariance_exact` is then False).
    """

    name = "dgps_delta_range"
    interval_s = 10.0
    default_R = 0.16
    kind = "sv"
    n_channels = 4
    rate = True
    spec = _Spec("dgps_sv{i}", (("dgps_clk_d", "unit"),))

    def __init__(self, scenario, truth_states, filter_states, *, R=None, delta_range_model="difference",
                 receiver_noise="engine", time_tag="end", filter_velocity_frame="true",
                 filter_drift_state="dgps_clk_d", filter_model="instantaneous"):
        if delta_range_model not in DELTA_RANGE_MODELS:
            raise ValueError(
                f"delta_range_model must be one of {DELTA_RANGE_MODELS}, got {delta_range_model!r}"
            )
        if receiver_noise not in RECEIVER_NOISE:
            raise ValueError(f"{self.name}: receiver_noise must be one of {RECEIVER_NOISE}, "
                             f"got {receiver_noise!r}")
        if receiver_noise == "state" and delta_range_model != "difference":
            raise ValueError(f"{self.name}: receiver_noise 'state' needs delta_range_model 'difference' "
                             f"(the delta-range formed from the pseudoranges), got {delta_range_model!r}")
        if time_tag not in DELTA_RANGE_TIME_TAGS:
            raise ValueError(f"{self.name}: time_tag must be one of {DELTA_RANGE_TIME_TAGS}, "
                             f"got {time_tag!r}")
        super().__init__(scenario, truth_states, filter_states, R=R,
                         filter_velocity_frame=filter_velocity_frame)
        if filter_drift_state != "dgps_clk_d" and (not isinstance(filter_drift_state, str)
                                                    or filter_drift_state not in filter_states):
            raise ValueError(f"{self.name}: filter_drift_state {filter_drift_state!r} is not a filter state")
        self.filter_drift_state = filter_drift_state
        if filter_model not in FILTER_DELTA_RANGE_MODELS:
            raise ValueError(f"{self.name}: filter_model must be one of {FILTER_DELTA_RANGE_MODELS}, "
                             f"got {filter_model!r}")
        if filter_model != "instantaneous" and (time_tag != "end" or filter_velocity_frame != "true"
                                                or filter_drift_state != "dgps_clk_d"):
            raise ValueError(f"{self.name}: filter_model {filter_model!r} takes no filter-side error option")
        self.filter_model = filter_model
        if filter_drift_state != "dgps_clk_d":
            # the filter's model reads another state as the receiver clock drift (an index error)
            self._filt = _Layout(filter_states, _Spec(self.spec.pos, ((filter_drift_state, "unit"),)),
                                 self.n_channels, False, self.name)
        self.delta_range_model = delta_range_model
        self.receiver_noise = receiver_noise
        self.noise_in_state = receiver_noise == "state"
        self.time_tag = time_tag
        self.needs_previous = delta_range_model in ("difference", "mixed") or filter_model != "instantaneous"
        if filter_model != "instantaneous":
            # the filter's pseudorange function at both epochs; the previous one on the delayed copies
            self._pr_f = DGPSPseudorange(self.geometry, truth_states, filter_states,
                                         receiver_noise=receiver_noise)
            lay = self._pr_f._filt
            names = filter_states.names
            self._delayed = []
            for ch in range(self.n_channels):
                src = lay.columns(ch)
                missing = [names[c] for c in src if "prev_" + names[c] not in filter_states]
                if missing:
                    raise KeyError(f"{self.name}: delayed-state model needs the filter states "
                                   f"{['prev_' + n for n in missing]}")
                dst = [filter_states.index("prev_" + names[c]) for c in src]
                self._delayed.append((np.array(src, dtype=np.intp), np.array(dst, dtype=np.intp)))
        if delta_range_model in ("difference", "mixed"):
            # The truth pseudorange g_k (with troposphere, ionosphere and clock bias, eq. 4.8; with
            # receiver_noise "state" also the receiver noise, so the delta-range carries it too).
            self._pr = DGPSPseudorange(self.geometry, truth_states, truth_states,
                                       receiver_noise=receiver_noise)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(R={self.R}, delta_range_model={self.delta_range_model!r}, "
                f"receiver_noise={self.receiver_noise!r}, time_tag={self.time_tag!r}, "
                f"filter_velocity_frame={self.filter_velocity_frame!r})")

    @property
    def covariance_exact(self) -> bool:
        """Whether a covariance analysis (one H for the residual and the gain) represents this filter.

        False for ``filter_model="stored_estimate"``: its residual depends on the current and the
        stored estimate through the delayed-state map while its gain uses the instantaneous H.
        """
        return self.filter_model != "stored_estimate"

    def _delayed_cols(self, ch: int) -> np.ndarray:
        """The structural columns of the delayed-state H of channel ``ch`` (the same object each call)."""
        cache = self.__dict__.setdefault("_dcols", {})
        if ch not in cache:
            src, dst = self._delayed[ch]
            cache[ch] = np.array(sorted(set(src.tolist()) | set(dst.tolist())), dtype=np.intp)
        return cache[ch]

    def _filter_sample(self, k: int) -> int:
        """The sample whose geometry the filter's prediction uses (``time_tag``)."""
        return k if self.time_tag == "end" else self.previous_sample(k)

    def _predict_delayed(self, k: int, ch: int, x_filt, jacobian: bool = True):
        """[g_k(x_k) - g_{k-1}(x_{k-1})] / T and its H over x_k and the delayed copies (dense; None
        without ``jacobian``)."""
        k = self.geometry.check_k(k)
        ch = self._check_channel(ch)
        x = _as_runs(x_filt, self._filt.n, self.name)
        kp = self.previous_sample(k)
        T = float(self.geometry.traj.t[k] - self.geometry.traj.t[kp])
        src, dst = self._delayed[ch]
        xv = np.zeros_like(x)
        xv[:, src] = np.take(x, dst, axis=1)  # the previous epoch's states, in the current columns
        pr, lay = self._pr_f, self._pr_f._filt
        z1, H1 = pr._evaluate(k, ch, x, lay, jacobian=jacobian)
        z0, H0 = pr._evaluate(kp, ch, xv, lay, jacobian=jacobian)
        if not jacobian:
            return (z1 - z0) / T, None
        H = H1 / T
        H[:, dst] -= np.take(H0, src, axis=1) / T
        return (z1 - z0) / T, H

    def predict(self, k: int, ch: int, x_filt, x_filt_prev=None):
        if self.filter_model == "delayed_state":
            return self._predict_delayed(k, ch, x_filt)
        if self.filter_model == "stored_estimate":  # the stored-estimate difference, eq. 4.20's H
            return self._predict_delayed(k, ch, x_filt, jacobian=False)[0], super().predict(k, ch, x_filt)[1]
        if self.time_tag == "end":
            return super().predict(k, ch, x_filt, x_filt_prev)
        return super().predict(self._filter_sample(self.geometry.check_k(k)), ch, x_filt, x_filt_prev)

    def predict_sparse(self, k: int, ch: int, x_filt, x_filt_prev=None):
        if self.filter_model == "delayed_state":
            z, H = self._predict_delayed(k, ch, x_filt)
            cols = self._delayed_cols(self._check_channel(ch))
            return z, cols, np.take(H, cols, axis=1)
        if self.filter_model == "stored_estimate":
            _, cols, H = super().predict_sparse(k, ch, x_filt)
            return self._predict_delayed(k, ch, x_filt, jacobian=False)[0], cols, H
        if self.time_tag == "end":
            return super().predict_sparse(k, ch, x_filt, x_filt_prev)
        return super().predict_sparse(self._filter_sample(self.geometry.check_k(k)), ch, x_filt, x_filt_prev)

    def _predict_channel(self, ks, ch, X, X_prev):
        """:meth:`predict` over many samples of channel ``ch``: each filter model as :meth:`predict` does."""
        if self.filter_model == "instantaneous":
            if self.time_tag == "start":
                ks = np.array([self.previous_sample(int(k)) for k in ks], dtype=np.intp)
            return super()._predict_channel(ks, ch, X, X_prev)
        # [g_k(x_k) - g_{k-1}(x_{k-1})] / T, the previous epoch's states read from the delayed copies
        t = np.asarray(self.geometry.traj.t, float)
        kp = np.array([self.previous_sample(int(k)) for k in ks], dtype=np.intp)
        T = t[ks] - t[kp]
        src, dst = self._delayed[ch]
        Xs, index = X
        Xv = np.zeros_like(Xs)
        Xv[..., src] = np.take(Xs, dst, axis=-1)
        pr, lay = self._pr_f, self._pr_f._filt
        z1, H1 = pr._evaluate_many(ks, ch, (Xs, index), lay, jacobian=True)
        z0, H0 = pr._evaluate_many(kp, ch, (Xv, index), lay, jacobian=True)
        z = (z1 - z0) / T[:, None]
        if self.filter_model == "stored_estimate":  # the gain's H: eq. 4.20's, instantaneous at t_k
            return z, super()._predict_channel(ks, ch, X, X_prev)[1]
        H = H1 / T[:, None, None]
        H[..., dst] -= np.take(H0, src, axis=-1) / T[:, None, None]
        return z, H

    def synthesize_columns(self, ch: int) -> tuple[np.ndarray, np.ndarray | None]:
        if self.delta_range_model == "instantaneous":
            return super().synthesize_columns(ch)
        ch = self._check_channel(ch)
        g = np.array(self._pr._truth.columns(ch), dtype=np.intp)  # the pseudorange function g at both epochs
        if self.delta_range_model == "difference":
            return g, g
        # mixed: the INS range-rate at t_k (this measurement's truth layout) and g's error terms at both
        return np.union1d(np.array(self._truth.columns(ch), dtype=np.intp), g), g

    def channels(self, k: int) -> list[int]:
        """Visible channels; with a two-epoch truth model, only those on one SV over the interval."""
        chans = super().channels(k)
        if not (self.needs_previous or self.time_tag != "end") or k == 0:
            return chans
        kp = int(self.geometry.traj.index_at(float(self.geometry.traj.t[k]) - self.interval_s))
        return [ch for ch in chans if self.geometry.same_sv(kp, k, ch)]

    def precompute(self, ks, channels) -> None:
        """As :meth:`_Measurement.precompute`, with the truth pseudorange at both epochs."""
        super().precompute(ks, channels)
        if self.needs_previous:
            ks = np.asarray(ks, dtype=np.intp)
            prev = np.array([self.previous_sample(int(k)) if k > 0 else 0 for k in ks], dtype=np.intp)
            for pr in (getattr(self, "_pr", None), getattr(self, "_pr_f", None)):
                if pr is not None:
                    pr.precompute(np.concatenate([ks, prev]), np.concatenate([channels, channels]))

    def _synthesize_channel(self, ks, ch, X, X_prev):
        if self.delta_range_model == "instantaneous":
            return super()._synthesize_channel(ks, ch, X, X_prev)
        if X_prev is None:
            raise ValueError(
                f"{self.name} ({self.delta_range_model} model) needs the truth states at the previous epoch"
            )
        if self.delta_range_model == "mixed":
            return np.stack([self.synthesize(int(k), ch, X[0][X[1][e]], X_prev[0][X_prev[1][e]])
                             for e, k in enumerate(ks)])
        t = np.asarray(self.geometry.traj.t, float)
        kp = np.array([self.previous_sample(int(k)) for k in ks], dtype=np.intp)
        T = (t[ks] - t[kp])[:, None]
        g_now = self._pr._evaluate_many(ks, ch, X, self._pr._truth)
        g_prev = self._pr._evaluate_many(kp, ch, X_prev, self._pr._truth)
        return (g_now - g_prev) / T

    def synthesize(self, k: int, ch: int, x_truth, x_truth_prev=None) -> np.ndarray:
        if self.delta_range_model == "instantaneous":
            return super().synthesize(k, ch, x_truth)
        if x_truth_prev is None:
            raise ValueError(
                f"{self.name} ({self.delta_range_model} model) needs the truth states at the previous epoch"
            )
        k = self.geometry.check_k(k)
        ch = self._check_channel(ch)
        kp = self.previous_sample(k)
        n = self._truth.n
        x = _as_runs(x_truth, n, self.name)
        xp = _as_runs(x_truth_prev, n, self.name)
        T = float(self.geometry.traj.t[k] - self.geometry.traj.t[kp])
        # (g_k(x_k) - g_{k-1}(x_{k-1})) / T: the true ranges cancel except their change over
        # the interval, which the INS-computed ranges at both epochs carry as well.
        g_now = self._pr._evaluate(k, ch, x, self._pr._truth, jacobian=False)[0]
        g_prev = self._pr._evaluate(kp, ch, xp, self._pr._truth, jacobian=False)[0]
        if self.delta_range_model == "difference":
            return (g_now - g_prev) / T
        # mixed: Rdot_INS(t_k) - [PR_meas(t_k) - PR_meas(t_{k-1})] / T, PR_meas = R_t + trop + ion + clk_b
        d_now, w_now = self.relative(k, ch)
        d_prev, _ = self.relative(kp, ch)
        r_now, r_prev = float(np.sqrt(d_now @ d_now)), float(np.sqrt(d_prev @ d_prev))
        h_rate = self._evaluate(k, ch, x, self._truth, jacobian=False)[0]
        rate_ins = h_rate + float(d_now @ w_now) / r_now + self._term_sum(self._truth, ch, x, r_now)
        err_now = self._pr._term_sum(self._pr._truth, ch, x, r_now)
        err_prev = self._pr._term_sum(self._pr._truth, ch, xp, r_prev)
        return rate_ins - ((r_now - r_prev) + err_now - err_prev) / T


def delayed_state_sources(filter_states: StateSet, receiver_noise: str = "engine") -> list[str]:
    """The filter states the delayed-state delta-range reads at the previous epoch (any channel).

    Those of the DGPS pseudorange function (INS position/velocity states, receiver clock bias, the
    channels' troposphere, ionosphere and SV position errors, and with ``receiver_noise="state"``
    the receiver-noise states) that ``filter_states`` has; each needs a delayed copy ``prev_<name>``.
    """
    spec = DGPSPseudorange.spec
    terms = spec.terms + ((("dgps_sv{i}_prn", "unit"),) if receiver_noise == "state" else ())
    names = list(USER_STATES)
    for i in range(1, DGPSPseudorange.n_channels + 1):
        names += [spec.pos.replace("{i}", str(i)) + ax for ax in ("_x", "_y", "_z")]
        names += [t.replace("{i}", str(i)) for t, _ in terms]
    return [n for n in filter_states.names if n in set(names)]


#: Measurement classes by configuration name.
MEASUREMENTS = {
    cls.name: cls for cls in (RRSRange, RRSRangeRate, GPSPseudorange, DGPSPseudorange, DGPSDeltaRange)
}


def build_measurement(name: str, scenario, truth_states: StateSet, filter_states: StateSet, **options):
    """Build the measurement called ``name`` (a key of :data:`MEASUREMENTS`)."""
    try:
        cls = MEASUREMENTS[name]
    except KeyError:
        raise KeyError(f"unknown measurement {name!r}; expected one of {sorted(MEASUREMENTS)}") from None
    return cls(scenario, truth_states, filter_states, **options)
