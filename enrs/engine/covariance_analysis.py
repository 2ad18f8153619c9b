"""Covariance analysis: the exact sigma_true of a (reduced-order) filter without sampling.

MSOFE's covariance mode (Maybeck vol. 1, sec. 6.8, "performance analysis of suboptimal
filters"; Gelb, *Applied Optimal Estimation*, sec. 7.1-7.3; Brown and Hwang, sec. 6.6) on the
same :class:`~enrs.engine.prepare.Prepared` as the Monte Carlo: the joint covariance of the
truth state and the filter's estimation error is propagated through the same Phi_k and Qd_k
(truth: the S S^T whose square root S the Monte Carlo samples with; filter: its own Phi_k, Qd_k),
the same measurement schedule, the same SV-change resets and the same sequential scalar
updates, with the gains of the filter's own covariance P and the measurements linearized at
the nominal trajectory (all error states zero).

Joint vector
------------
``y = [x_t; e; d_1; ...; d_M]`` with

* ``x_t`` (n_t) the truth error state;
* ``e = x_hat - S x_t`` (n_f) the estimation error of the filter states (eq. D.1 sign), ``S``
  the truth-to-filter selection (``Prepared.map``);
* ``d_m = x_t - x_t(t_prev,m)`` (n_t) for each measurement slot ``m`` whose truth needs the
  previous epoch (``needs_previous``, the DGPS delta-range synthesized as the difference of two
  pseudoranges, thesis sec. 4.5): the delayed state, augmented exactly (Brown and Hwang, sec.
  9.2, "delayed-state" measurements).

The estimation error ``e`` and the change ``d`` are carried instead of ``x_hat`` and the stored
``x_t(t_prev)`` because the truth receiver-clock bias grows to ~1e9 ft (variance ~1e18 ft^2,
eq. 4.3 over two hours): recovering a variance of a few ft^2 as the difference of such numbers
would lose every digit, while ``e`` and ``d`` never hold the clock bias itself.

Propagation over one step (thesis eq. 2.18-2.19; x_hat^- = Phi_f x_hat^+)::

    x_t' = Phi_t x_t + w,                 E[w w^T] = Qd_t
    e'   = Phi_f e + D x_t - S w,         D = Phi_f S - S Phi_t   (zero when the filter's
                                                                   dynamics are the truth's)
    d'   = d + (Phi_t - I) x_t + w

so ``C' = T C T^T + Gamma Qd_t Gamma^T`` with ``Gamma = [I; -S; I; ...]``. Every Phi is block
diagonal (:class:`~enrs.models.base.CompositeModel`), so T C is formed block by block (diagonal
Markov/bias blocks elementwise) and D only where a filter block's dynamics differ from its
truth block's (the reduced INS).

Structure exploited: ``x_t`` enters the estimation errors only through D, through the
residuals (``a_t`` below), the delayed states and the outputs, and through the truth states
those depend on (Phi_t). The joint vector carries only that closure ``N`` of the truth states
(for the 48-state ENRS filter: the 21 INS bias states it omits and the 20 DGPS SV states; for a
full-order filter none, so C is just the error covariance), and each ``d_m`` only over the
states its measurement reads at the previous epoch. The other rows of C would be written and
never read; ``reduce=False`` carries them, with the same result (tested).

Scalar update (eqs. 2.14-2.16 with H at the nominal), for a measurement with truth
``z = h_t(x_t, x_t(t_prev)) + v``, ``E[v^2] = R_t``, and filter prediction ``z_hat = h_f(x_hat)``::

    r = z - z_hat ~= b + a^T y + v,   a = [H_t + H_p - S^T H_f ; -H_f ; -H_p (in d_m)],
    b = h_t(0, 0) - h_f(0)            (zero except for the "mixed" delta-range model)
    k = P h_f / (h_f^T P h_f + R_f),  P+ = (I - k h_f^T) P (I - k h_f^T)^T + R_f k k^T (Joseph)
    e+ = e + k r   =>   C+ = C + K u^T + u K^T + (a^T C a + R_t) K K^T,  u = C a, K = [0; k; 0]

``H_t``, ``H_p`` are the Jacobians of ``synthesize`` at zero with respect to the current and the
previous truth state: the engine knows the measurement only through its contract, so they are
taken by central differences (:class:`_Jacobian`; step 1e-4 of each state's initial truth
sigma: the functions are range and range-rate differences over ranges >= 1e4 ft, so truncation
and round-off are ~1e-12 relative). Every update is linearized once, before the propagation
(the nominal and the schedule do not depend on the covariances). Where truth and filter
evaluate one function (the differences agree with ``predict``'s exact H to 1e-6 relative, or
1e-8 of the measurement's sigma; ``info["jacobian_rel_diff"]`` is the largest sigma-weighted
discrepancy), ``predict``'s exact H is used for the shared states, so that ``a_t`` is exactly
zero there; the delta-range's two-epoch truth is never substituted.

The mean of ``y`` (zero unless ``b != 0``) is propagated by the same maps.

Speed (the default; ``batched=False`` keeps the per-step, per-update reference form, equal to
round-off, tested): T is split into its few dense rows (the INS cores, the D terms, the
delayed states) and its diagonal rows (Markov, bias and random-walk states), so ``T C T^T``
is one product over the dense rows plus elementwise scaling (:meth:`_Analysis.split_apply`);
the joint covariance goes from needed step to needed step (an event or an output) by the
interval's composite T, built for all intervals at once, and only the sources with process
noise carry a composite noise, each on the joint states its noise reaches; the filter's P goes
by the same composite restricted to e; the m scalar updates of a step are one rank-2m update
(:func:`_epoch_update`) except where a filter variance collapses (the receiver clock's first
epochs), where they stay sequential, and the filter's own m sequential updates are one compiled
call (:func:`_filter_updates`, the numpy loop's numbers; the loop with ``ENRS_COMPILED=0``); the
composite transition of a range of steps is assembled when needed (:meth:`_Analysis.transition`),
never the stack over every step; the composite noise adds the constant inputs as one
precomputed sum and the time-varying ones for a chunk of steps at once. The linearization is
batched per measurement slot where the measurement offers the optional methods: one
``predict_many`` call gives h_f and H_f of all its updates, and one ``synthesize_many`` call their
truth Jacobians, perturbing only the states ``synthesize_columns(ch)`` names (a derivative in any
other state is exactly zero); the per-update ``predict``/``synthesize`` form
(``_BATCHED_LINEARIZATION = False``) gives the same numbers bitwise (tests/test_covariance_fast.py).

SV-change resets (:class:`~enrs.engine.prepare._Reset`) do what :func:`~enrs.engine.simulate.simulate_block`
does: the channel's truth states are redrawn from their P0 (independent of everything), the
filter's estimates of them are zeroed and its P rows/columns reset to the filter's P0; in the
joint coordinates this is ``y <- A y + B z``, ``z ~ N(0, P0_reset)``.

Error budget (Maybeck vol. 1 sec. 6.8; Gelb sec. 7.3)
-----------------------------------------------------
With the gains fixed by the filter's own (deterministic) P, the joint system is linear in its
inputs: the initial truth covariance, the truth process noise and the truth measurement noise,
all mutually independent. Partitioning them into sources (:class:`Source`: a group of truth
states' P0 -- and their redraws at SV changes --, a group of truth states' Qc, a measurement's
R) and carrying one joint covariance per source through the same maps splits every variance
exactly: ``C = sum_s C_s``. The Qd of a group in a coupled block is the van Loan integral of
the block's Qc restricted to the group (Qd is linear in Qc), over the states the group's noise
reaches.

Result
------
:class:`CovarianceResult`; its arrays are over (time, state) and (time, quantity) -- the shape
of the Monte Carlo *statistics* (:func:`enrs.engine.stats.summarize`), not of its per-run arrays:
``mean_error``, ``sigma_true``, ``sigma_filter``, ``q_mean_error``, ``q_sigma_true``,
``q_sigma_filter`` and, with sources, ``var_budget`` (source, time, state) and ``q_var_budget``
(source, time, quantity), variances that add up to ``sigma_true**2``. The covariance analysis is
always done in float64 (a float32 configuration's filter arithmetic is not reproduced).
"""

from __future__ import annotations

import functools
import math
import os
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from enrs.engine.discretize import _step_means, step_indices, van_loan, van_loan_batch
from enrs.engine.prepare import Prepared, _blocks, prepare
from enrs.engine.problem import Problem
from enrs.engine.threads import blas_threads

__all__ = [
    "Source",
    "CovarianceResult",
    "run_covariance_analysis",
    "JACOBIAN_STEP",
]

#: Central-difference step of the truth Jacobian, relative to each state's current truth sigma.
JACOBIAN_STEP = 1e-4

_KINDS = ("P0", "Q", "R")
_CHUNK = 256  # steps per van Loan batch of the budget's time-varying blocks
_CHUNK_ELEMENTS = 5e4  # composite noise of this many entries at a time (in cache)
#: The compiled kernels work on each source's support in the joint stack (the error budget), not on
#: all of it: the same numbers to round-off (tested); False: on the whole stack, as the numpy forms.
_COMPACT_STACK = True
_COLLAPSE = 1e-4  # a filter variance falling below this fraction in one step: sequential updates
#: Linearize the updates of a measurement in one ``predict_many`` / ``synthesize_many`` call where the
#: measurement offers them; False: one ``predict`` and one ``synthesize`` per update, the reference
#: form tests/test_covariance_fast.py compares the batched one with.
_BATCHED_LINEARIZATION = True


@functools.cache
def _source_digest() -> str:
    """Digest of this module's source (in the budget's disk keys: a change here recomputes)."""
    import hashlib
    from pathlib import Path

    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


@dataclass(frozen=True)
class Source:
    """One error source of the budget.

    Parameters
    ----------
    name : str
        Label (a column of the budget table), e.g. ``"Q: gyro noise"``.
    kind : {"P0", "Q", "R"}
        ``"P0"``: the initial covariance of the truth states ``members`` (and their redraws at
        SV changes); ``"Q"``: the process noise Qc of the truth states ``members``; ``"R"``: the
        truth measurement noise of the measurements named ``members`` (``Measurement.name``).
    members : tuple of str
        Truth state names (P0, Q) or measurement names (R).
    """

    name: str
    kind: str
    members: tuple

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"source {self.name!r}: kind must be one of {_KINDS}, got {self.kind!r}")
        object.__setattr__(self, "members", tuple(str(m) for m in self.members))
        if not self.members:
            raise ValueError(f"source {self.name!r} has no members")


@dataclass
class CovarianceResult:
    """Exact statistics of one problem from covariance analysis.

    Arrays (``arrays``, also as attributes), time-major, float64:

    * ``mean_error`` (time, state): E[x_hat - x_true] of the filter states (eq. D.1); zero
      unless a measurement's truth and prediction differ at the nominal;
    * ``sigma_true`` (time, state): sqrt(E[(e - E e)^2]), the limit of eq. D.2 as N -> inf;
    * ``sigma_filter`` (time, state): sqrt(diag P) of the filter linearized at the nominal;
    * ``q_mean_error``, ``q_sigma_true``, ``q_sigma_filter`` (time, quantity): the same for the
      output quantities (``M_f x_hat - M_t x_true``; ft, ft/s, arcsec as ``output_fn`` gives);
    * with sources, ``var_budget`` (source, time, state) and ``q_var_budget`` (source, time,
      quantity): each source's part of ``sigma_true**2`` (they sum to it to round-off).

    ``times`` (s), ``state_names``, ``output_names``, ``source_names``, ``source_kinds``;
    ``seconds`` (wall time), ``n_updates`` (scalar updates processed), ``info`` (diagnostics:
    ``n_joint``, ``jacobian_rel_diff``, ``filter_precision``, ...).
    """

    problem_name: str
    times: np.ndarray
    state_names: tuple
    output_names: tuple
    arrays: dict
    seconds: float
    n_updates: int
    source_names: tuple = ()
    source_kinds: tuple = ()
    info: dict = field(default_factory=dict)

    def __getattr__(self, item):
        arrays = self.__dict__.get("arrays", {})
        if item in arrays:
            return arrays[item]
        raise AttributeError(item)

    def to_dataset(self):
        """The statistics as an xarray Dataset with the variable names of :func:`enrs.engine.stats.summarize`.

        Variables ``mean_error``, ``sigma_true``, ``sigma_filter`` (time, state), ``q_*`` (time,
        quantity), their temporal averages ``*_avg`` and ``q_sigma_true_avg_lo/hi`` (equal to
        ``q_sigma_true_avg``: no sampling, so no interval), plus ``var_budget`` (source, time,
        state) and ``q_var_budget`` (source, time, quantity) when the budget was computed.
        Attributes ``mode = "covariance"``, ``config_name``, ``runs = 0``, ``seconds``,
        ``n_updates`` and the diagnostics of ``info`` that are scalars.
        """
        import xarray as xr

        coords = {
            "time": ("time", np.asarray(self.times, float), {"units": "s"}),
            "state": np.asarray(self.state_names, dtype=object).astype(str),
            "quantity": np.asarray(self.output_names, dtype=object).astype(str),
        }
        a = self.arrays
        data = {}
        for prefix, dims in (("", ("time", "state")), ("q_", ("time", "quantity"))):
            for v in ("mean_error", "sigma_true", "sigma_filter"):
                data[prefix + v] = (dims, a[prefix + v])
                data[prefix + v + "_avg"] = (dims[1:], a[prefix + v].mean(axis=0))
            data[prefix + "sigma_true_avg_lo"] = (dims[1:], a[prefix + "sigma_true"].mean(axis=0))
            data[prefix + "sigma_true_avg_hi"] = (dims[1:], a[prefix + "sigma_true"].mean(axis=0))
        if "var_budget" in a:
            coords["source"] = np.asarray(self.source_names, dtype=object).astype(str)
            coords["source_kind"] = ("source", np.asarray(self.source_kinds, dtype=object).astype(str))
            data["var_budget"] = (("source", "time", "state"), a["var_budget"],
                                  {"definition": "part of sigma_true^2 due to each source"})
            data["q_var_budget"] = (("source", "time", "quantity"), a["q_var_budget"],
                                    {"definition": "part of q_sigma_true^2 due to each source"})
        attrs = {"mode": "covariance", "config_name": self.problem_name, "runs": 0,
                 "seconds": float(self.seconds), "n_updates": int(self.n_updates)}
        attrs.update({k: v for k, v in self.info.items()
                      if isinstance(v, (int, float, str)) and not isinstance(v, bool)})
        return xr.Dataset(data, coords=coords, attrs=attrs)

    @classmethod
    def from_dataset(cls, ds) -> CovarianceResult:
        """The result back from a Dataset of :meth:`to_dataset` (e.g. a file of the results store)."""
        names = ["mean_error", "sigma_true", "sigma_filter", "q_mean_error", "q_sigma_true", "q_sigma_filter"]
        arrays = {k: np.asarray(ds[k].values, float) for k in names}
        src, kinds = (), ()
        if "var_budget" in ds:
            arrays["var_budget"] = np.asarray(ds["var_budget"].values, float)
            arrays["q_var_budget"] = np.asarray(ds["q_var_budget"].values, float)
            src = tuple(str(v) for v in ds["source"].values)
            kinds = tuple(str(v) for v in ds["source_kind"].values)
        skip = {"mode", "config_name", "runs", "seconds", "n_updates"}
        return cls(problem_name=str(ds.attrs.get("config_name", "")),
                   times=np.asarray(ds["time"].values, float),
                   state_names=tuple(str(v) for v in ds["state"].values),
                   output_names=tuple(str(v) for v in ds["quantity"].values), arrays=arrays,
                   seconds=float(ds.attrs.get("seconds", np.nan)),
                   n_updates=int(ds.attrs.get("n_updates", 0)), source_names=src, source_kinds=kinds,
                   info={k: v for k, v in ds.attrs.items() if k not in skip})

    def table_row(self, t_start: float | None = None) -> dict[str, float]:
        """The Chapter V table row: temporal average of q_sigma_true, keyed as `stats.table_row`."""
        from enrs.engine.stats import TABLE_KEYS, temporal_average

        if not len(self.output_names):
            raise ValueError("the result has no output quantities (no errormap for this model)")
        s = temporal_average(self.arrays["q_sigma_true"], self.times, t_start)
        return {TABLE_KEYS.get(n, n): float(v) for n, v in zip(self.output_names, s, strict=True)}

    def budget_average(self, t_start: float | None = None, quantities: bool = True) -> np.ndarray:
        """Each source's additive share of the temporal average of sigma_true, (source, quantity or state).

        The tables average sigma_true over time (section 5.2.1). Since
        ``sigma(t) = sum_s var_s(t) / sigma(t)``, the share of source s,
        ``c_s = mean_t [var_s(t) / sigma(t)]`` (0 where sigma = 0), adds up exactly to the
        temporal average: ``sum_s c_s = mean_t sigma(t)``. Units of the quantity (ft, ft/s, arcsec).
        """
        if "var_budget" not in self.arrays:
            raise ValueError("no budget: run_covariance_analysis(..., sources=...) computes it")
        v = self.arrays["q_var_budget" if quantities else "var_budget"]
        total = v.sum(axis=0)
        sig = np.sqrt(np.clip(total, 0.0, None))
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(sig > 0, v / np.where(sig > 0, sig, 1.0), 0.0)
        times = np.asarray(self.times, float)
        keep = np.ones(len(times), bool) if t_start is None else times >= t_start
        if not keep.any():
            raise ValueError(f"no stored time at or after t_start = {t_start!r}")
        return share[:, keep].mean(axis=1)


# ---------------------------------------------------------------------------
# Preparation of the joint system
# ---------------------------------------------------------------------------
class _Getter:
    """Step -> the Q of one noise input: ``get(j)``; ``get.stack(ts)`` for many steps at once.

    ``many(ts)``: the stack of ``one(t)`` computed in one pass (the same numbers, each step its own
    product); ``const``: the same matrix at every step (``one(0)``).
    """

    __slots__ = ("one", "many", "const")

    def __init__(self, one: Callable[[int], np.ndarray], many: Callable | None = None, const: bool = False):
        self.one, self.many, self.const = one, many, const

    def __call__(self, j: int) -> np.ndarray:
        return self.one(j)

    def stack(self, ts: np.ndarray) -> np.ndarray:
        if self.many is not None:
            return self.many(np.asarray(ts, np.intp))
        return np.stack([self.one(int(t)) for t in ts])


def _diag_stack(d: np.ndarray) -> np.ndarray:
    """(K, r) diagonals -> (K, r, r) diagonal matrices (np.diag of each)."""
    out = np.zeros(d.shape + (d.shape[-1],))
    i = np.arange(d.shape[-1])
    out[:, i, i] = d
    return out


@dataclass
class _Noise:
    """One additive covariance input Gamma Q Gamma^T on joint indices ``ext``."""

    source: int
    ext: np.ndarray  # joint indices
    src: np.ndarray  # positions into the support of Q
    sign2: np.ndarray  # outer product of the signs
    get: _Getter  # step -> Q on the support (len(sup), len(sup))

    def __post_init__(self) -> None:
        self.ix = np.ix_(self.ext, self.ext)
        self.ix_src = np.ix_(self.src, self.src)


@dataclass
class _ResetMap:
    rows: np.ndarray  # joint indices that change
    A: np.ndarray  # (len(rows), n): new values of those rows as functions of y
    B: np.ndarray  # (len(rows), m): their dependence on the redraw z
    P0: np.ndarray  # (S, m, m): the redraw's covariance per source
    filt_idx: np.ndarray
    filt_P0: np.ndarray


@dataclass
class _Update:
    """One scalar update linearized at the nominal, in joint coordinates."""

    slot: int
    channel: int
    nz: np.ndarray  # joint indices where a != 0
    a: np.ndarray  # a there: r ~= b + a^T y + v
    hz: np.ndarray  # filter indices where H_f != 0
    h: np.ndarray  # H_f there
    b: float  # residual at the nominal (h_t(0) - h_f(0))


@dataclass
class _Batch:
    """The scalar updates of one step together: ``a_i`` as the columns of A on the joint support ``nz``."""

    nz: np.ndarray  # union of the updates' joint supports
    A: np.ndarray  # (len(nz), m): a_i on nz
    a_e: np.ndarray  # rows of A on the filter errors e ...
    e_idx: np.ndarray  # ... and their filter-state indices
    b: np.ndarray  # (m,) residuals at the nominal
    R_t: np.ndarray  # (m,) truth measurement noise variances
    source: np.ndarray  # (m,) the (compressed) source of each R_t
    hz: np.ndarray  # the filter's H of the updates on their nonzero columns: update i's columns ...
    h: np.ndarray  # ... hz[offs[i]:offs[i + 1]] and values h[offs[i]:offs[i + 1]]
    offs: np.ndarray  # (m + 1,)
    R_f: np.ndarray  # (m,) filter measurement noise variances


@dataclass
class _Linear:
    """All the scalar updates of a run linearized at the nominal, in the engine's order (row q: update q)."""

    step: np.ndarray  # (E,) step of the update
    slot: np.ndarray  # (E,) measurement slot
    channel: np.ndarray  # (E,) channel
    a_t: np.ndarray  # (E, n_t) the residual's dependence on x_t: H_t + H_p - S^T H_f
    Hp: np.ndarray | None  # (E, n_t) its dependence on x_t(prev) (zero rows but for the delayed slots)
    Hf: np.ndarray  # (E, n_f) the filter's H
    b: np.ndarray  # (E,) the residual at the nominal


class _Analysis:
    """The joint system of one Prepared problem (and optionally a source partition).

    Construction: linearize every update of the schedule at the nominal (:meth:`_linearize`),
    find the truth states the estimation error depends on (:meth:`_needed`), lay out the joint
    coordinates ``[x_t(N); e; d_1(U_1); ...]`` and build the block operations, noise inputs,
    resets and source partition on them.
    """

    def __init__(self, prep: Prepared, sources: Sequence[Source] | None, reduce: bool = True,
                 batched: bool = True):
        p = prep.problem
        self.prep = prep
        # False: the reference form of the linearization (one predict and one synthesize per update)
        self.batched_lin = batched and _BATCHED_LINEARIZATION
        n_t, n_f = prep.n_t, prep.n_f
        self.n_t, self.n_f = n_t, n_f
        self.map = np.asarray(prep.map, int)
        self.finv = np.full(n_t, -1, int)
        self.finv[self.map] = np.arange(n_f)
        self.P0t = prep.sqrtP0_truth @ prep.sqrtP0_truth.T
        self.delayed = [m for m, s in enumerate(p.measurements)
                        if bool(getattr(s.meas, "needs_previous", False))]
        self.tblocks = prep.truth_disc
        self.fblocks = [(b.sl, np.asarray(b.phi, np.float64), np.asarray(b.q, np.float64), b.varying, b.diag)
                        for b in prep.filt_disc]
        self._pair_blocks()
        raw = self._linearize()
        # Coordinates: the kept truth states N, the filter errors, the delayed states on U_m.
        N, U = self._needed(raw) if reduce else (np.arange(n_t), {m: np.arange(n_t) for m in self.delayed})
        self.N = N
        self.tpos = np.full(n_t, -1, int)
        self.tpos[N] = np.arange(len(N))
        self.n_x = len(N)
        self.e_sl = slice(self.n_x, self.n_x + n_f)
        self.d_sup, self.d_pos, self.d_off = {}, {}, {}
        off = self.n_x + n_f
        for m in self.delayed:
            self.d_sup[m] = U[m]
            pos = np.full(n_t, -1, int)
            pos[U[m]] = np.arange(len(U[m]))
            self.d_pos[m] = pos
            self.d_off[m] = off
            off += len(U[m])
        self.n = off
        self.stack_sup = None  # the joint stack's supports (:meth:`_stack_supports`; None: all of it)
        self._reduce_blocks()
        self._place(raw)
        self._resolve_sources(sources)
        self._build_noise()
        self._build_resets()
        self._compress()
        self.batches = self._batches()
        del self._rows  # the dense rows of the updates are needed only to form the batches

    def _batches(self) -> dict:
        """The updates of each step as one block (joint support, a's as columns, b, R_t, sources).

        The a's of a step are consecutive rows of the dense ``self._rows`` (the engine's order):
        their union support and the columns are taken from there at once.
        """
        slots = self.prep.problem.measurements
        R_t = np.array([float(s.R_truth) for s in slots])
        R_f = np.array([float(s.R_filter) for s in slots])
        r_of = np.asarray(self.r_of, int)
        e_lo, e_hi = self.e_sl.start, self.e_sl.stop
        hz, h, cut = self._hrows
        out = {}
        for j, (p0, p1) in self._spans.items():
            rows = self._rows[p0:p1]
            nz = np.flatnonzero(np.any(rows != 0, axis=0))
            ein = (nz >= e_lo) & (nz < e_hi)
            sl = self._slot_of[p0:p1]
            c0, c1 = cut[p0], cut[p1]
            out[j] = _Batch(nz, np.ascontiguousarray(rows[:, nz].T), np.flatnonzero(ein), nz[ein] - self.n_x,
                            self._b[p0:p1].copy(), R_t[sl], r_of[sl], hz[c0:c1], h[c0:c1],
                            cut[p0:p1 + 1] - c0, R_f[sl])
        return out

    # --- linearization at the nominal --------------------------------------
    def _linearize(self) -> _Linear:
        """Every scalar update the engine will process, linearized at the nominal (error states 0).

        Mirrors the skipping of :func:`~enrs.engine.simulate.simulate_block` (a delayed
        measurement needs its channel at the previous epoch, not reset since), which depends only
        on the schedule and the resets. Returns the updates in the engine's order over the full
        truth coordinates (:class:`_Linear`): ``a_t = H_t + H_p - S^T H_f`` the residual's
        dependence on x_t, ``H_p`` (delayed slots) on x_t(prev). Where truth and filter evaluate
        one function (the central differences of ``synthesize`` agree with ``predict``'s exact H
        to 1e-6, see :class:`_Jacobian`), ``predict``'s H is used for the shared states, so that
        a_t is exactly zero there.

        Fast path (``batched``): per measurement slot, the truth Jacobians of all its updates in
        one ``synthesize_many`` (perturbing only the states ``synthesize_columns`` names, where
        the measurement offers it) and the filter's h and H in one ``predict_many``; otherwise,
        and in the reference form, one ``synthesize`` and one ``predict`` per update.
        """
        prep = self.prep
        p = prep.problem
        n_t, n_f = self.n_t, self.n_f
        slots = p.measurements
        needs_prev = [m in self.delayed for m in range(len(slots))]
        jac = [_Jacobian(n_t, needs_prev[m]) for m in range(len(slots))]
        sig = np.sqrt(np.clip(np.diag(self.P0t), 0.0, None))
        w = np.where(sig > 0, sig, 1.0)[self.map]
        b_tol = [1e-9 * math.sqrt(float(s.R_truth)) for s in slots]
        has_prev = [False] * len(slots)
        prev_chans: list[set] = [set() for _ in slots]
        stale: list[set] = [set() for _ in slots]
        self.jac_diff = 0.0
        self.n_exact = 0
        pairs = []  # (step, slot, sample, channel, has_prev), in the engine's order
        for j in range(1, prep.n_steps + 1):
            for rs in prep.resets.get(j, ()):
                for m in range(len(slots)):
                    stale[m].add(rs.channel)
            epochs = prep.schedule.get(j)
            if not epochs:
                continue
            for ep in epochs:
                m = ep.slot
                for ch in ep.channels:
                    if needs_prev[m] and (not has_prev[m] or ch not in prev_chans[m] or ch in stale[m]):
                        continue  # as simulate_block: a delayed measurement needs this channel before
                    pairs.append((j, m, ep.k, ch, has_prev[m]))
            for ep in epochs:
                has_prev[ep.slot] = True
                prev_chans[ep.slot] = set(ep.channels)
                stale[ep.slot] = set()
        E = len(pairs)
        cols = np.array(pairs, np.intp).reshape(E, 5)
        step, slot_of, ks_all, chs_all = cols[:, 0], cols[:, 1], cols[:, 2], cols[:, 3]
        with_prev = cols[:, 4].astype(bool) | np.asarray(needs_prev, bool)[slot_of]  # predict gets x_prev
        a_t_all = np.zeros((E, n_t))
        Hp_all = np.zeros((E, n_t)) if self.delayed else None
        Hf_all = np.zeros((E, n_f))
        b_all = np.zeros(E)
        for m, s in enumerate(slots):
            idx = np.flatnonzero(slot_of == m)
            if not len(idx):
                continue
            ks, chs = ks_all[idx], chs_all[idx]
            sp = sig if needs_prev[m] else None
            # the truth Jacobians at zero (central differences of synthesize)
            if self.batched_lin and hasattr(s.meas, "synthesize_many"):
                z0, Ht, Hp = jac[m].many(s.meas, ks, chs, sig, sp)
            else:
                res = [jac[m](s.meas, int(k), int(ch), sig, sp) for k, ch in zip(ks, chs, strict=True)]
                z0 = np.array([r[0] for r in res], np.float64)
                Ht = np.stack([r[1] for r in res]).astype(np.float64)
                Hp = None if not needs_prev[m] else np.stack([r[2] for r in res]).astype(np.float64)
            # the filter's prediction and H at the nominal
            zh, Hf = self._predict_nominal(s.meas, ks, chs, with_prev[idx])
            # A residual at the nominal below 1e-9 of the noise sigma is round-off (the
            # range-rate's S/|d| - d.w/|d| at zero is ~1e-13 ft/s), not a bias.
            b = z0 - zh
            b[np.abs(b) <= b_tol[m]] = 0.0
            if not needs_prev[m]:
                hm = Ht[:, self.map]
                err = np.abs(hm - Hf) * w
                scale = np.sqrt(np.sum((Hf * w) ** 2, axis=1))
                same = np.all((np.abs(hm - Hf) <= 1e-6 * np.abs(Hf)) | (err <= 1e-8 * scale[:, None]), axis=1)
                pos = scale > 0
                if pos.any():
                    self.jac_diff = max(self.jac_diff, float(np.max(err.max(axis=1)[pos] / scale[pos])))
                ex = np.flatnonzero(same & pos)
                Ht[ex[:, None], self.map[None, :]] = Hf[ex]
                self.n_exact += len(ex)
            a_t = Ht if Hp is None else Ht + Hp
            a_t[:, self.map] -= Hf
            a_t_all[idx] = a_t
            if Hp is not None:
                Hp_all[idx] = Hp
            Hf_all[idx] = Hf
            b_all[idx] = b
        return _Linear(step, slot_of, chs_all, a_t_all, Hp_all, Hf_all, b_all)

    def _predict_nominal(self, meas, ks: np.ndarray, chs: np.ndarray, with_prev: np.ndarray) -> tuple:
        """The filter's z_hat (E,) and H (E, n_f) at x_hat = 0 for the pairs (``ks``, ``chs``).

        ``predict`` gets the previous epoch's (zero) state where ``with_prev`` (a delayed
        measurement, or one with an earlier epoch), as the per-update form passes it. One
        ``predict_many`` call per kind where the measurement offers it (the fast path).
        """
        n_f = self.n_f
        zh = np.empty(len(ks))
        Hf = np.empty((len(ks), n_f))
        if self.batched_lin and hasattr(meas, "predict_many"):
            X = np.zeros((1, 1, n_f))
            for prev in (False, True):
                sel = np.flatnonzero(with_prev == prev)
                if not len(sel):
                    continue
                zero = np.zeros(len(sel), np.intp)
                z, H = meas.predict_many(ks[sel], chs[sel], X, zero, *((X, zero) if prev else (None, None)))
                zh[sel] = np.asarray(z, np.float64)[:, 0]
                Hf[sel] = np.asarray(H, np.float64)[:, 0, :]
            return zh, Hf
        zf = np.zeros((1, n_f))
        for r, (k, ch) in enumerate(zip(ks.tolist(), chs.tolist(), strict=True)):
            z, H = meas.predict(k, ch, zf, zf if with_prev[r] else None)
            zh[r] = float(np.asarray(z, np.float64).reshape(-1)[0])
            Hf[r] = np.asarray(H, np.float64).reshape(-1)
        return zh, Hf

    def _needed(self, raw: _Linear) -> tuple[np.ndarray, dict]:
        """The truth states the estimation errors and outputs depend on, closed under Phi_t.

        x_t enters e only through D = Phi_f S - S Phi_t (filter dynamics differing from the
        truth's), through the residuals (a_t), through the delayed states (H_p, on U_m) and the
        outputs (M_t - M_f S), and through the truth states these depend on (Phi_t). Any other
        truth state's rows of the joint covariance are written but never read: leaving them out
        changes nothing (``reduce=False`` keeps them, for the tests).
        """
        prep = self.prep
        n_t = self.n_t
        need = np.any(raw.a_t != 0, axis=0)
        U = {m: np.any(raw.Hp[raw.slot == m] != 0, axis=0) for m in self.delayed}
        for m in self.delayed:
            need |= U[m]
        for _rows, tsl, D, fi, tb in self.dterms:
            cols = np.zeros(tsl.stop - tsl.start, bool)
            if D is not None:
                cols |= D.any(axis=0)
            else:
                if prep.n_steps:
                    cols |= self._dstructure(fi, tb)[1]
            need[tsl] |= cols
        if prep.M_f is not None:
            for i in range(len(prep.out_steps)):
                L = np.array(prep.M_t[i], float, copy=True)
                L[:, self.map] -= prep.M_f[i]
                need |= L.any(axis=0)
        for lst in prep.resets.values():  # a filter reset without its truth (or the reverse) reads x_t
            for rs in lst:
                ti = set(int(t) for t in rs.truth_idx)
                fi = set(int(i) for i in rs.filt_idx)
                for i in range(self.n_f):
                    if (i in fi) != (int(self.map[i]) in ti):
                        need[self.map[i]] = True
        adj = np.zeros((n_t, n_t), bool)
        for b in self.tblocks:
            adj[b.sl, b.sl] = np.any(b.phi != 0, axis=0) if b.varying else (b.phi != 0)
        for lst in prep.copies.values():  # a copied truth state depends on its source
            for cp in lst:
                adj[cp.truth_dst, cp.truth_src] = True
        while True:  # state c is needed if a needed state r depends on it (Phi_t[r, c] != 0)
            new = need | np.any(adj[need], axis=0)
            if (new == need).all():
                break
            need = new
        return np.flatnonzero(need), {m: np.flatnonzero(U[m]) for m in self.delayed}

    def _place(self, raw: _Linear) -> None:
        """The linearized updates in joint coordinates, in the engine's order.

        Keeps for :meth:`_batches` the dense joint rows ``a`` of every update (``_rows``), the
        span of each step's updates in them (``_spans``), their slots and residuals b; and for
        :meth:`step_updates` the nonzeros of every a and H_f.
        """
        E = len(raw.step)
        outside = np.ones(self.n_t, bool)
        outside[self.N] = False
        if np.any(raw.a_t[:, outside] != 0):  # cannot happen: N holds every a_t's support
            raise RuntimeError("covariance analysis: a residual depends on a dropped truth state")
        A = np.zeros((E, self.n))
        A[:, :self.n_x] = raw.a_t[:, self.N]
        A[:, self.e_sl] = -raw.Hf
        for m in self.delayed:
            U = self.d_sup[m]
            sel = np.flatnonzero(raw.slot == m)
            A[sel[:, None], self.d_off[m] + np.arange(len(U))[None, :]] = -raw.Hp[sel[:, None], U[None, :]]
        A += 0.0  # -0.0 (of -H_f at a zero) as +0.0, as a zero-filled row would hold it
        self._arows = _row_nonzeros(A)
        self._hrows = _row_nonzeros(raw.Hf)
        steps, first, count = np.unique(raw.step, return_index=True, return_counts=True)
        self._spans = {j: (p0, p0 + c) for j, p0, c in zip(steps.tolist(), first.tolist(), count.tolist(),
                                                            strict=True)}  # fmt: skip
        self._meta = raw.slot.tolist(), raw.channel.tolist(), raw.b.tolist()
        self._rows, self._slot_of, self._b = A, raw.slot, raw.b
        self._updates = None

    def step_updates(self, j: int) -> list[_Update]:
        """The updates of step ``j`` one by one (the sequential forms: the reference run, and the
        steps where a filter variance collapses)."""
        p0, p1 = self._spans.get(j, (0, 0))
        (ac, av, acut), (hc, hv, hcut) = self._arows, self._hrows
        slot, chan, b = self._meta
        return [_Update(slot[q], chan[q], ac[acut[q]:acut[q + 1]], av[acut[q]:acut[q + 1]],
                        hc[hcut[q]:hcut[q + 1]], hv[hcut[q]:hcut[q + 1]], b[q]) for q in range(p0, p1)]

    @property
    def updates(self) -> dict[int, list[_Update]]:
        """``{step: [_Update, ...]}`` in the engine's order, built on first use (the batched run
        reads :attr:`batches` instead)."""
        if self._updates is None:
            self._updates = {j: self.step_updates(j) for j in self._spans}
        return self._updates

    # --- structure --------------------------------------------------------
    def _pair_blocks(self) -> None:
        """D = Phi_f S - S Phi_t per filter block, against the truth block holding its states."""
        self.dterms = []  # (filter rows, truth slice, constant D or None, filter block, truth block)
        for fi, (fsl, _phi, _q, fvar, _diag) in enumerate(self.fblocks):
            tix = self.map[fsl]
            tb = None
            for ti, b in enumerate(self.tblocks):
                if b.sl.start <= tix.min() and tix.max() < b.sl.stop:
                    tb = ti
                    break
            if tb is None:
                tb = -1  # spans several truth blocks: D over all truth columns, dense
            b = self.tblocks[tb] if tb >= 0 else None
            varying = fvar or (b.varying if b is not None else any(bb.varying for bb in self.tblocks))
            rows = np.arange(fsl.start, fsl.stop)
            tsl = b.sl if b is not None else slice(0, self.n_t)
            if not varying:
                D, _ = self._dmatrix(fi, tb, 0)
                if D.any():
                    self.dterms.append((rows, tsl, D, fi, tb))
            else:
                self.dterms.append((rows, tsl, None, fi, tb))

    def _dstructure(self, fi: int, tb: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows and columns where a time-varying D is non-zero at some step (in chunks of steps:
        the full stack of a 72-state block would be 150 MB, and is zero for a full-order filter)."""
        key = (fi, tb)
        memo = self.__dict__.setdefault("_dstruct", {})
        if key not in memo:
            rows = cols = None
            for a in range(0, self.prep.n_steps, _CHUNK):
                nzm = self._dmatrix(fi, tb, slice(a, min(a + _CHUNK, self.prep.n_steps)))[0] != 0
                r, c = nzm.any(axis=(0, 2)), nzm.any(axis=(0, 1))
                rows, cols = (r, c) if rows is None else (rows | r, cols | c)
            memo[key] = rows, cols
        return memo[key]

    def _dmatrix(self, fi: int, tb: int, j: int) -> tuple[np.ndarray, slice]:
        fsl, fphi, _q, fvar, fdiag = self.fblocks[fi]
        phi_f = fphi[j] if fvar else fphi  # j may be slice(None): every step's D at once
        if fdiag:
            phi_f = np.diagonal(phi_f, axis1=-2, axis2=-1)[..., :, None] * np.eye(phi_f.shape[-1])
        tix = self.map[fsl]
        if tb >= 0:
            b = self.tblocks[tb]
            phi_t, _ = b.at(j)
            tsl = b.sl
            loc = tix - tsl.start
        else:
            lead = np.broadcast_shapes(*[b.at(j)[0].shape[:-2] for b in self.tblocks])
            phi_t = np.zeros(lead + (self.n_t, self.n_t))
            for b in self.tblocks:
                ph, _ = b.at(j)
                phi_t[..., b.sl, b.sl] = ph
            tsl = slice(0, self.n_t)
            loc = tix
        lead = np.broadcast_shapes(phi_f.shape[:-2], phi_t.shape[:-2])
        D = np.zeros(lead + (len(tix), tsl.stop - tsl.start))
        D[..., :, loc] = phi_f
        D -= phi_t[..., loc, :]
        return D, tsl

    def _reduce_blocks(self) -> None:
        """Truth blocks restricted to the kept states (exact: Phi_t[N, not N] = 0 by the closure)."""
        self.tred = []  # (reduced slice, kept local indices, phi (const or stack), varying, diag, block)
        for b in self.tblocks:
            kb = self.N[(self.N >= b.sl.start) & (self.N < b.sl.stop)]
            if not len(kb):
                continue
            loc = kb - b.sl.start
            rs = slice(int(self.tpos[kb[0]]), int(self.tpos[kb[-1]]) + 1)
            full = len(kb) == b.sl.stop - b.sl.start
            phi = b.phi if full else (b.phi[:, loc[:, None], loc[None, :]] if b.varying
                                      else b.phi[np.ix_(loc, loc)])
            self.tred.append((rs, loc, phi, b.varying, b.diag, b))
        self.dred = []  # D terms with columns restricted to the kept states
        for rows_e, tsl, D, fi, tb in self.dterms:
            kc = self.N[(self.N >= tsl.start) & (self.N < tsl.stop)]
            loc = kc - tsl.start
            rsl = slice(int(self.tpos[kc[0]]), int(self.tpos[kc[-1]]) + 1) if len(kc) else None
            if rsl is None:
                continue
            self.dred.append((rows_e + self.n_x, rsl, None if D is None else D[:, loc], loc, fi, tb))

    def _ext(self, sup: np.ndarray, with_d: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint indices, support positions and sign products of Gamma for truth indices ``sup``.

        Gamma maps a truth noise (or initial error) w on ``sup`` to the joint vector:
        +w on the kept x_t, -w on the filter errors of the filter states, +w on each d_m.
        """
        sup = np.asarray(sup, int)
        pos = np.arange(len(sup))
        keep = self.tpos[sup] >= 0
        inf = self.finv[sup] >= 0
        ext = [self.tpos[sup[keep]], self.n_x + self.finv[sup[inf]]]
        src = [pos[keep], pos[inf]]
        sgn = [np.ones(int(keep.sum())), -np.ones(int(inf.sum()))]
        if with_d:
            for m in self.delayed:
                dp = self.d_pos[m][sup]
                inu = dp >= 0
                ext.append(self.d_off[m] + dp[inu])
                src.append(pos[inu])
                sgn.append(np.ones(int(inu.sum())))
        s = np.concatenate(sgn)
        return np.concatenate(ext), np.concatenate(src), np.outer(s, s)

    # --- sources ----------------------------------------------------------
    def _resolve_sources(self, sources: Sequence[Source] | None) -> None:
        """Map every truth state's P0 and Q, and every measurement's R, to its source (validated)."""
        p = self.prep.problem
        names = p.truth.states.names
        if sources is None:
            self.total = True
            self.sources = (Source("total", "P0", ("*",)),)
            self.S = 1
            self.p0_of = np.zeros(self.n_t, int)
            self.q_of = np.zeros(self.n_t, int)
            self.r_of = [0] * len(p.measurements)
            self.p0_source = [0]
            return
        self.total = False
        sources = tuple(sources)
        labels = [s.name for s in sources]
        if len(set(labels)) != len(labels):
            raise ValueError("source names must be unique")
        self.sources = sources
        self.S = len(sources)
        index = {n: i for i, n in enumerate(names)}
        p0_of = np.full(self.n_t, -1, int)
        q_of = np.full(self.n_t, -1, int)
        meas_names = [s.meas.name for s in p.measurements]
        if len(set(meas_names)) != len(meas_names):
            raise ValueError(f"two measurement slots share a name: {meas_names}")
        r_of = [-1] * len(meas_names)
        for si, s in enumerate(sources):
            if s.kind == "R":
                for mname in s.members:
                    if mname not in meas_names:
                        continue  # a grouping may name measurements this problem lacks
                    m = meas_names.index(mname)
                    if r_of[m] >= 0:
                        raise ValueError(f"measurement {mname!r} is in two R sources")
                    r_of[m] = si
                continue
            target = p0_of if s.kind == "P0" else q_of
            for st in s.members:
                i = index.get(st)
                if i is None:
                    continue  # a grouping may name states this truth model lacks
                if target[i] >= 0:
                    raise ValueError(f"truth state {st!r} is in two {s.kind} sources "
                                     f"({sources[target[i]].name!r}, {s.name!r})")
                target[i] = si
        P0d = np.diag(self.P0t)
        miss = [names[i] for i in range(self.n_t) if P0d[i] > 0 and p0_of[i] < 0]
        if miss:
            raise ValueError(f"truth states with P0 > 0 in no P0 source: {miss}")
        miss = [m for m, r in zip(meas_names, r_of, strict=True) if r < 0]
        if miss:
            raise ValueError(f"measurements in no R source: {miss}")
        # P0 must not correlate states of different sources (the split would not be exact).
        off = (p0_of[:, None] != p0_of[None, :]) & (self.P0t != 0)
        if off.any():
            i, j = np.argwhere(off)[0]
            raise ValueError(f"truth P0 correlates {names[i]!r} and {names[j]!r} of different sources")
        self.p0_of, self.q_of, self.r_of = p0_of, q_of, r_of
        self.p0_source = sorted({int(v) for v in p0_of if v >= 0})

    # --- process noise ------------------------------------------------------
    def _build_noise(self) -> None:
        prep = self.prep
        p = prep.problem
        self.noise: list[_Noise] = []
        truth_blocks = [blk for _sl, blk in _blocks(p.truth)]
        for bi, b in enumerate(self.tblocks):
            nb = b.sl.stop - b.sl.start
            gidx = np.arange(b.sl.start, b.sl.stop)
            if self.total:
                # Total: S S^T of the Monte Carlo's square root, on the rows that receive noise.
                if b.varying:
                    rows = np.flatnonzero(np.any(b.q != 0, axis=(0, 2)))
                else:
                    rows = np.flatnonzero(np.any(b.q != 0, axis=1))
                if not len(rows):
                    continue
                self._add_noise(0, gidx[rows], self._sqrt_getter(b, rows))
                continue
            # Budget: the block's Qc split over the Q sources of its states.
            block = truth_blocks[bi]
            Fs, Qs = self._structure(block, b)
            names = p.truth.states.names
            loc_of = self.q_of[gidx]
            noisy = np.flatnonzero(np.diag(Qs))
            orphan = [names[gidx[i]] for i in noisy if loc_of[i] < 0]
            if orphan:
                raise ValueError(f"truth states with Qc > 0 in no Q source: {orphan}")
            off = (loc_of[:, None] != loc_of[None, :]) & Qs
            if off.any():
                i, j = np.argwhere(off)[0]
                raise ValueError(f"truth Qc correlates {names[gidx[i]]!r} and {names[gidx[j]]!r} of "
                                 "different sources")
            groups = []
            for s in sorted({int(v) for v in loc_of[noisy]}):
                g = noisy[loc_of[noisy] == s]
                if b.diag:
                    self._add_noise(s, gidx[g], self._sqrt_getter(b, g))
                else:
                    groups.append((s, g, _reach(Fs, g)))
            if groups:  # one pass over the block's step means for all its groups
                for (s, _g, sup), get in zip(groups, self._group_qd(block, b, groups, nb), strict=True):
                    self._add_noise(s, gidx[sup], get)

    def _steps(self):
        """Trajectory samples of the problem's steps on the discretization grid, and the stride."""
        prep = self.prep
        traj = prep.problem.traj
        dt = float(prep.problem.dt)
        ks_all = step_indices(traj, dt)
        first = int(np.searchsorted(ks_all, int(prep.k_grid[0])))
        stride = int(round(dt / float(getattr(traj, "dt", traj.t[1] - traj.t[0]))))
        return ks_all[first:first + prep.n_steps], stride

    def _disk_key(self, block, *extra) -> str | None:
        """The on-disk cache key of a time-varying block's budget arrays over this problem's steps.

        As the discretization's (:mod:`enrs.engine.discretize`): the block's own cache key, the
        trajectory's digest, the steps, and this module's source; None (no caching) for a block
        without a cache key. The same INS block of many configurations (the thesis program's
        41-state truth, the readings and hypotheses of the studies) is then split once.
        """
        from enrs.engine.discretize import _disk_key, _traj_digest

        if not hasattr(block, "cache_key"):
            return None
        traj = self.prep.problem.traj
        ks, stride = self._steps()
        if not len(ks):
            return None
        key = (block.cache_key(), "budget", _source_digest(), getattr(traj, "name", ""), len(traj.t),
               int(ks[0]), len(ks), stride, float(self.prep.problem.dt), _traj_digest(traj), *extra)
        return _disk_key(key)

    def _structure(self, block, b) -> tuple[np.ndarray, np.ndarray]:
        """Where F and Qc of a block are non-zero over the problem's steps (as held by prepare)."""
        from enrs.engine.discretize import cached_array

        traj = self.prep.problem.traj
        k0 = int(self.prep.k_grid[0])
        if not b.varying:
            return (np.asarray(block.F(traj, k0)) != 0), (np.asarray(block.Qc(traj, k0)) != 0)
        ks, stride = self._steps()
        nb = b.sl.stop - b.sl.start

        def compute():
            Fs = np.zeros((nb, nb), bool)
            Qs = np.zeros((nb, nb), bool)
            for c in range(0, len(ks), _CHUNK):
                Fm, Qm = _step_means(block, traj, ks[c:c + _CHUNK], stride)
                Fs |= np.any(Fm != 0, axis=0)
                Qs |= np.any(np.asarray(Qm) != 0, axis=0)
            return {"F": Fs, "Q": Qs}

        out = cached_array("structure", self._disk_key(block), compute, parts=("F", "Q"))
        return np.asarray(out["F"]), np.asarray(out["Q"])

    def _add_noise(self, s: int, sup: np.ndarray, get) -> None:
        ext, src, sign2 = self._ext(sup)
        if len(ext):
            self.noise.append(_Noise(s, ext, src, sign2, get))

    @staticmethod
    def _sqrt_getter(b, rows: np.ndarray) -> _Getter:
        if b.diag:
            if b.varying:
                return _Getter(lambda j: np.diag(np.diagonal(b.q[j])[rows] ** 2),
                               lambda ts: _diag_stack(np.diagonal(b.q[ts], axis1=1, axis2=2)[:, rows] ** 2))
            q = np.diag(np.diagonal(b.q)[rows] ** 2)
            return _Getter(lambda j: q, const=True)
        if b.varying:
            def get(j):
                s = b.q[j][rows]
                return s @ s.T

            def many(ts):
                s = b.q[ts][:, rows]
                return np.matmul(s, np.swapaxes(s, 1, 2))
            return _Getter(get, many)
        s = b.q[rows]
        q = s @ s.T
        return _Getter(lambda j: q, const=True)

    def _group_qd(self, block, b, groups: list, nb: int) -> list:
        """Step -> Qd of the block's Qc restricted to local states ``g``, on the states ``sup`` it reaches.

        ``groups``: (source, g, sup) of the block; returns one getter per group (the block's step
        means are formed once per chunk of steps for all of them).

        Qd = int_0^dt Phi(s) Qc Phi(s)^T ds (van Loan 1978) is linear in Qc, so the groups' Qd add
        up to the block's. The noise of g reaches only ``sup``, the states connected to g through
        F: the other rows of Phi(s)[:, g] are zero, so van Loan on that sub-system is exact. F and
        Qc are held over a step as :func:`enrs.engine.prepare.prepare` holds them (constant, or
        the trapezoidal step mean of :func:`enrs.engine.discretize.discretize_along`).
        """
        traj = self.prep.problem.traj
        dt = float(self.prep.problem.dt)
        k0 = int(self.prep.k_grid[0])
        masks = []
        for _s, g, sup in groups:
            mask = np.zeros(nb, bool)
            mask[g] = True
            masks.append(np.outer(mask, mask)[np.ix_(sup, sup)])
        if not b.varying:
            F0 = np.asarray(block.F(traj, k0), float)
            Q0 = np.asarray(block.Qc(traj, k0), float)
            out = []
            for (_s, _g, sup), mask2 in zip(groups, masks, strict=True):
                _, qd = van_loan(F0[np.ix_(sup, sup)], Q0[np.ix_(sup, sup)] * mask2, dt)
                out.append(_Getter(lambda j, q=qd: q, const=True))
            return out
        from enrs.engine.discretize import cached_array

        ks, stride = self._steps()

        def compute():
            chunks: list[list] = [[] for _ in groups]
            for c in range(0, len(ks), _CHUNK):
                Fm, Qm = _step_means(block, traj, ks[c:c + _CHUNK], stride)
                Qm = np.asarray(Qm)
                for q, ((_s, _g, sup), mask2) in enumerate(zip(groups, masks, strict=True)):
                    F = np.ascontiguousarray(Fm[:, sup[:, None], sup[None, :]])
                    Qg = np.ascontiguousarray(Qm[:, sup[:, None], sup[None, :]] * mask2)
                    chunks[q].append(van_loan_batch(F, Qg, dt)[1])
            return {f"g{q}": np.concatenate(ch) for q, ch in enumerate(chunks)}

        layout = tuple((tuple(map(int, g)), tuple(map(int, sup))) for _s, g, sup in groups)
        parts = tuple(f"g{q}" for q in range(len(groups)))
        out = cached_array("groups", self._disk_key(block, layout), compute, parts=parts)
        stacks = [out[name] for name in parts]
        return [_Getter(lambda j, st=st: st[j], lambda ts, st=st: st[ts]) for st in stacks]

    # --- resets ------------------------------------------------------------
    def _build_resets(self) -> None:
        """SV-change resets as y <- A y + B z, z ~ N(0, P0 of the channel's truth states).

        As :func:`~enrs.engine.simulate.simulate_block`: the truth states of the channel are
        redrawn (x_t' = z), the filter's estimates of them zeroed (x_hat' = 0, so e' = -z), and the
        delayed states follow the truth (d' = d + z - x_t); the filter's P rows and columns return
        to its P0.
        """
        self.resets: dict[int, list[_ResetMap]] = {}
        n_x = self.n_x
        for j, lst in self.prep.resets.items():
            for rs in lst:
                Ti = np.asarray(rs.truth_idx, int)
                Fi = set(int(i) for i in rs.filt_idx)
                pos = {int(t): q for q, t in enumerate(Ti)}
                rows: dict[int, tuple[list, list]] = {}
                for t in Ti:  # x_t' = z
                    if self.tpos[t] >= 0:
                        rows[int(self.tpos[t])] = ([], [(pos[int(t)], 1.0)])
                for i in range(self.n_f):  # e' = x_hat' - x_t'[map], x_hat = e + x_t[map]
                    t = int(self.map[i])
                    reset_f, reset_t = i in Fi, t in pos
                    if not (reset_f or reset_t):
                        continue
                    ei = n_x + i
                    a_terms = [] if reset_f else [(ei, 1.0), (int(self.tpos[t]), 1.0)]
                    if reset_t:
                        b_terms = [(pos[t], -1.0)]
                    else:
                        a_terms = a_terms + [(int(self.tpos[t]), -1.0)]
                        b_terms = []
                    rows[ei] = (a_terms, b_terms)
                for m in self.delayed:  # d' = d + x_t' - x_t (on U_m)
                    for t in Ti:
                        if self.d_pos[m][int(t)] < 0:
                            continue
                        di = self.d_off[m] + int(self.d_pos[m][int(t)])
                        rows[di] = ([(di, 1.0), (int(self.tpos[t]), -1.0)], [(pos[int(t)], 1.0)])
                idx = np.array(sorted(rows), int)
                A = np.zeros((len(idx), self.n))
                B = np.zeros((len(idx), len(Ti)))
                for r, i in enumerate(idx):
                    for c, v in rows[int(i)][0]:
                        A[r, c] += v
                    for c, v in rows[int(i)][1]:
                        B[r, c] += v
                P0r = rs.truth_sqrtP0 @ rs.truth_sqrtP0.T
                P0s = np.zeros((self.S, len(Ti), len(Ti)))
                if self.total:
                    P0s[0] = P0r
                else:
                    grp = self.p0_of[Ti]
                    for s in set(int(v) for v in grp if v >= 0):
                        mk = grp == s
                        P0s[s] = P0r * np.outer(mk, mk)
                fidx = np.asarray(rs.filt_idx, int)
                self.resets.setdefault(j, []).append(
                    _ResetMap(idx, A, B, P0s, fidx, np.asarray(rs.filt_P0, np.float64)))

    def _compress(self) -> None:
        """Propagate only the sources with an input (P0, Qd, R or a redraw); the others stay zero.

        The sources with process noise come first (``noisy``, a leading slice of the stack): only
        they need the composite noise between the needed steps; the others go by the composite
        transition alone.
        """
        noisy = {nz.source for nz in self.noise}
        live = set(self.p0_source) | noisy | set(self.r_of)
        for lst in self.resets.values():
            for rm in lst:
                live |= {s for s in range(self.S) if rm.P0[s].any()}
        self.active = np.array(sorted(live & noisy) + sorted(live - noisy), int)
        self.noisy = slice(0, len(noisy))
        pos = {int(s): i for i, s in enumerate(self.active)}
        self.p0_source = [pos[s] for s in self.p0_source]
        self.p0_of = np.array([pos.get(int(v), -1) for v in self.p0_of])
        for nz in self.noise:
            nz.source = pos[nz.source]
        self.r_of = [pos[r] for r in self.r_of]
        for lst in self.resets.values():
            for rm in lst:
                rm.P0 = rm.P0[self.active]
        self.S = len(self.active)

    # --- the run -----------------------------------------------------------
    def initial(self) -> np.ndarray:
        """C(t0): x_t ~ N(0, P0_t), x_hat = 0 so e = -S x_t, d = 0."""
        C = np.zeros((self.S, self.n, self.n))
        ext, src, sign2 = self._ext(np.arange(self.n_t), with_d=False)
        for s in self.p0_source:
            mk = self.p0_of == s
            P0 = self.P0t * np.outer(mk, mk)
            C[s][np.ix_(ext, ext)] += sign2 * P0[np.ix_(src, src)]
        return C

    def step_ops(self, j: int) -> list:
        """The joint transition T of step j as block operations (out rows, in rows, matrix, mode).

        Modes: ``"set"``/``"add"`` W[out] (+)= M X[in]; ``"set_diag"``/``"add_diag"`` the same with
        a diagonal M given as a vector; ``"copy"`` W[out] = X[in]. The operations of
        time-invariant blocks are built once; those of time-varying blocks (the INS) every step.
        """
        if getattr(self, "_ops", None) is None:
            self._ops = self._block_ops(0, varying=False)
        return self._ops + self._block_ops(j, varying=True)

    def _compile_ops(self) -> None:
        """The operations of :meth:`_block_ops` restricted to their structural nonzeros, once.

        A block's Phi has dense rows only where states couple (the INS core); its Markov, bias
        and random-walk rows are diagonal (as :class:`~enrs.engine.kalman.PropagationPlan`
        exploits). A "set" becomes a "set_diag" over the block plus a "set" of the dense rows
        over the columns they read; an "add" (D, the delayed states) keeps only its nonzero rows
        and columns. The structure is the union over every step, and the time-varying matrices
        are stacked once, so a step only indexes them. The products then skip exact zeros: the
        same numbers to round-off.
        """
        const = []
        for op in self._block_ops(0, varying=False):
            const.extend(_sparsify(*op, stack=False))
        var = []
        if self.prep.n_steps:
            for op in self._block_ops(slice(None), varying=True, skip_zero=False):  # stacks over the steps
                var.extend(_sparsify(*op, stack=True))
        self._cops = const, var

    def _block_ops(self, j: int, varying: bool, skip_zero: bool = True) -> list:
        n_x = self.n_x
        ops = []
        for rs, _loc, phi, bvar, bdiag, _b in self.tred:  # x_t' = Phi_t x_t
            if bvar != varying:
                continue
            ph = phi[j] if bvar else phi
            ops.append((rs, rs, np.diagonal(ph, axis1=-2, axis2=-1) if bdiag else ph,
                        "set_diag" if bdiag else "set"))
        for fsl, fphi, _q, fvar, fdiag in self.fblocks:  # e' = Phi_f e (+ D x_t below)
            if fvar != varying:
                continue
            phi = fphi[j] if fvar else fphi
            es = slice(n_x + fsl.start, n_x + fsl.stop)
            ops.append((es, es, np.diagonal(phi, axis1=-2, axis2=-1) if fdiag else phi,
                        "set_diag" if fdiag else "set"))
        for m in self.delayed:  # d' = d + (Phi_t - I)[U, :] x_t
            o, U, pos = self.d_off[m], self.d_sup[m], self.d_pos[m]
            if not varying and len(U):
                ops.append((slice(o, o + len(U)), slice(o, o + len(U)), None, "copy"))
            for rs, loc, phi, bvar, bdiag, b in self.tred:
                if bvar != varying:
                    continue
                Ub = U[(U >= b.sl.start) & (U < b.sl.stop)]
                if not len(Ub):
                    continue
                ph = phi[j] if bvar else phi  # on the kept states of the block
                dsb = slice(o + int(pos[Ub[0]]), o + int(pos[Ub[-1]]) + 1)
                rows_in = np.searchsorted(loc, Ub - b.sl.start)  # U is inside N
                if bdiag:
                    ops.append((dsb, self.tpos[Ub], np.diagonal(ph, axis1=-2, axis2=-1)[..., rows_in] - 1.0,
                                "add_diag"))
                else:
                    M = ph[..., rows_in, :].copy()
                    M[..., np.arange(len(rows_in)), rows_in] -= 1.0
                    ops.append((dsb, rs, M, "add"))
        # D terms last: they add to rows the "set" operations above have written
        for rows_e, rsl, D, loc, fi, tb in self.dred:
            if (D is None) != varying:
                continue
            if D is None and isinstance(j, slice):  # every step: only the rows and columns ever non-zero
                r, c = self._dstructure(fi, tb)
                r, c = np.flatnonzero(r), np.flatnonzero(c[loc])
                if not len(r) or not len(c):
                    continue
                cols = loc[c]
                D = np.concatenate([self._dmatrix(fi, tb, slice(a, min(a + _CHUNK, self.prep.n_steps)))[0]
                                    [:, r[:, None], cols[None, :]]
                                    for a in range(0, self.prep.n_steps, _CHUNK)])
                ops.append((_compact(rows_e[r]), _compact(_as_index(rsl)[c]), D, "add"))
                continue
            if D is None:
                D = self._dmatrix(fi, tb, j)[0][..., loc]
                if skip_zero and not D.any():
                    continue
            ops.append((rows_e, rsl, D, "add"))
        return ops

    @staticmethod
    def rows(X: np.ndarray, ops: list) -> np.ndarray:
        """T X for X (S, n, m): the block operations of :meth:`step_ops` applied to the rows."""
        W = np.empty_like(X)
        for out, inp, M, mode in ops:
            if mode == "set":
                W[:, out] = np.matmul(M, X[:, inp])
            elif mode == "set_diag":
                W[:, out] = M[..., None] * X[:, inp]
            elif mode == "add":
                W[:, out] += np.matmul(M, X[:, inp])
            elif mode == "add_diag":
                W[:, out] += M[..., None] * X[:, inp]
            else:
                W[:, out] = X[:, inp]
        return W

    def _compile_transition(self) -> None:
        """T_j in the split form: its dense rows ``sd`` over the columns ``cd`` they read, and its diagonal.

        Every other row of T is diagonal at every step (the truth's and the filter's Markov,
        bias and random-walk states; T's structure is the union over the steps of the block
        operations' nonzeros, all of one sign, so nothing cancels in finding it); the matrices of a
        range of steps by :meth:`transition`.
        """
        if getattr(self, "_cops", None) is None:
            self._compile_ops()
        const, var = self._cops
        n = self.n
        eye = np.eye(n)[None]
        struct = [(o, i, None if M is None else (M != 0).astype(float), md) for o, i, M, md in const]
        struct += [(o, i, np.any(M != 0, axis=0).astype(float), md) for o, i, M, md in var]
        Z = self.rows(eye, struct)[0] != 0
        self._Z = Z
        off = Z & ~np.eye(n, dtype=bool)
        sd = np.flatnonzero(off.any(axis=1))
        cd = np.union1d(np.flatnonzero(Z[sd].any(axis=0)), sd)  # with sd: E below has every dense row
        self.sd, self.cd = sd, cd
        self.cd_in_sd = np.searchsorted(cd, sd)
        self._noise_supports(Z)
        # Assembled from the operations (W[out] = / += M X[in], so T[out, in] = / += M): the dense
        # rows into T_S over the columns cd, the diagonal rows' entry into phi. The time-invariant
        # operations once, into a template; the others for a range of steps at a time
        # (:meth:`transition`), so that the stack over every step (~100 MB for the 48-state
        # filter over two hours) is never held.
        prow = np.full(n, -1, int)
        prow[sd] = np.arange(len(sd))
        pcol = np.full(n, -1, int)
        pcol[cd] = np.arange(len(cd))
        self._tops = {}
        for key, ops in (("const", const), ("var", var)):
            lst = []
            for o, i, M, md in ops:
                oi, ii = _as_index(o), _as_index(i)
                rs = prow[oi] >= 0  # this operation's dense rows
                diag = []  # a diagonal row's only entry: its own column
                if md in ("set", "add"):
                    for q in np.flatnonzero(~rs):
                        c = np.flatnonzero(ii == oi[q])
                        if len(c):
                            diag.append((int(oi[q]), int(q), int(c[0])))
                lst.append((oi, ii, rs, prow[oi[rs]], oi[~rs], pcol, M, md, diag))
            self._tops[key] = lst
        TS0 = np.zeros((1, len(sd), len(cd)))
        ph0 = np.ones((1, n))
        self._apply_ops(TS0, ph0, self._tops["const"], None)
        self._T0 = TS0, ph0
        self._compiled = True

    @staticmethod
    def _apply_ops(TS: np.ndarray, ph: np.ndarray, ops: list, steps: slice | None) -> None:
        """The operations ``ops`` written into T_S and phi (steps on the leading axis), in order;
        ``steps``: the steps of a stack's rows (None: time-invariant matrices)."""
        for _oi, ii, rs, r_s, r_d, pcol, M, md, diag in ops:
            if steps is not None and M is not None:
                M = M[steps]
            if md in ("set", "set_diag", "copy"):
                TS[:, r_s, :] = 0.0
                ph[:, r_d] = 0.0
            if md in ("set", "add"):
                if rs.any():
                    TS[:, r_s[:, None], pcol[ii][None, :]] += M[..., rs, :]
                for row, q, c in diag:
                    ph[:, row] += M[..., q, c]
            else:
                v = np.ones(len(rs)) if md == "copy" else M
                if rs.any():
                    TS[:, r_s, pcol[ii[rs]]] += v[..., rs]
                ph[:, r_d] += v[..., ~rs]

    def transition(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """T_j of the steps a <= j < b in the split form: (T_S (b - a, g, c), phi (b - a, n)), phi 1 on
        the dense rows."""
        if not getattr(self, "_compiled", False):
            self._compile_transition()
        TS0, ph0 = self._T0
        TS = np.repeat(TS0, b - a, axis=0)
        ph = np.repeat(ph0, b - a, axis=0)
        self._apply_ops(TS, ph, self._tops["var"], slice(a, b))
        ph[:, self.sd] = 1.0
        return TS, ph

    def _stack_supports(self, C0: np.ndarray) -> tuple | None:
        """Per source, the joint states its part of the stack can ever be non-zero on: (indices, offsets).

        The states of its initial covariance ``C0[s]``, of its noise inputs and of its redraws at
        the resets, and the filter errors e (every update writes rows and columns e), closed under
        every map the run applies: T (``Z``, the union of the steps' structures), the resets' A and
        the delayed-state copies (dst <- src). Outside that set C[s] stays exactly zero, so the
        compiled kernels work on it alone. None where every support is the whole vector (one
        source: the plain analysis) or the filter errors are all of it (a full-order filter).
        """
        n, S = self.n, C0.shape[0]
        if S < 2 or self.n_f == n:
            return None
        adj = self._Z.copy()
        starts = [np.any(C0[s] != 0, axis=0) for s in range(S)]
        for nz in self.noise:
            starts[nz.source][nz.ext] = True
        for lst in self.resets.values():
            for rm in lst:
                adj[rm.rows] |= rm.A != 0
                for s in range(S):
                    if rm.P0[s].any():
                        starts[s][rm.rows] = True
        for lst in self.prep.copies.values():
            for cp in lst:
                td = self.tpos[cp.truth_dst]
                keep = td >= 0
                src = np.concatenate([self.tpos[cp.truth_src][keep], self.n_x + np.asarray(cp.filt_src, int)])
                dst = np.concatenate([td[keep], self.n_x + np.asarray(cp.filt_dst, int)])
                adj[dst, src] = True
        sups = []
        for s in range(S):
            starts[s][self.e_sl] = True
            sups.append(_reach(adj, np.flatnonzero(starts[s])))
        if all(len(R) == n for R in sups):
            return None
        off = np.zeros(S + 1, dtype=np.intp)
        off[1:] = np.cumsum([len(R) for R in sups])
        return np.concatenate(sups).astype(np.intp), off

    def _noise_supports(self, Z: np.ndarray) -> None:
        """Per noisy source, the joint states its noise reaches through T (``Z[r, c]``: r reads c).

        The composite noise of source s is zero outside them, so it is built on them alone:
        ``(T Q T^T)[R, R] = T[R, R] Q[R, R] T[R, R]^T`` when Q vanishes outside the closed set R.
        """
        self.nsup = []  # (R, local dense rows, local columns, rows of T_S, columns of T_S, noise entries)
        for src in range(self.noisy.stop):
            mine = [nz for nz in self.noise if nz.source == src]
            R = _reach(Z, np.unique(np.concatenate([nz.ext for nz in mine])))
            sdR = self.sd[np.isin(self.sd, R)]
            cdR = self.cd[np.isin(self.cd, R)]
            ents = [(np.searchsorted(R, nz.ext), nz) for nz in mine]
            # local rows (written only) as a slice where contiguous, columns where they are all of R:
            # views, not gathers, in split_apply, with the products' operands laid out as before
            self.nsup.append((R, _compact(np.searchsorted(R, sdR)), _whole(np.searchsorted(R, cdR), len(R)),
                              np.searchsorted(self.sd, sdR), np.searchsorted(self.cd, cdR), ents))
        # The filter's own P goes by T on e: T[e, e] = Phi_f (e reads no truth or delayed state
        # but through D, which P does not see; nothing feeds e from outside e), with its Qd_f.
        n_x, e = self.n_x, np.arange(self.n_x, self.n_x + self.n_f)
        ents = []
        for fsl, _phi, fq, fvar, fdiag in self.fblocks:
            loc = np.arange(fsl.start, fsl.stop)
            if fdiag:
                qd = np.diagonal(fq, axis1=-2, axis2=-1)
                qconst = None if fvar else np.diag(qd)
                get = (_Getter(lambda j, qd=qd: np.diag(qd[j]), lambda ts, qd=qd: _diag_stack(qd[ts])) if fvar
                       else _Getter(lambda j, q=qconst: q, const=True))
            else:
                get = (_Getter(lambda j, fq=fq: fq[j], lambda ts, fq=fq: fq[ts]) if fvar
                       else _Getter(lambda j, q=fq: q, const=True))
            ents.append((loc, _Noise(-1, n_x + loc, np.arange(len(loc)), np.ones((len(loc), len(loc))), get)))
        sdE, cdE = self.sd[np.isin(self.sd, e)], self.cd[np.isin(self.cd, e)]
        self.fsup = (e, _compact(sdE - n_x), _whole(cdE - n_x, self.n_f), np.searchsorted(self.sd, sdE),
                     np.searchsorted(self.cd, cdE),
                     ents)
        # Per support: its inputs as blocks (a slice where the input's states are contiguous, a
        # view), the constant ones on scattered states summed once. The inputs of one support sit
        # on disjoint entries (different truth blocks, or different sources), so adding their sum
        # is adding each: every entry of Q receives one term.
        self._nplan = []
        for sup in self.nsup + [self.fsup]:
            R, ents = sup[0], sup[5]
            scattered = np.zeros((len(R), len(R)))
            seen = np.zeros((len(R), len(R)), bool)
            blocks, var = [], []
            for loc, nz in ents:
                ix = np.ix_(loc, loc)
                if seen[ix].any():
                    raise RuntimeError("covariance analysis: two noise inputs of one source overlap")
                seen[ix] = True
                sl = _compact(loc)
                key = (sl, sl) if isinstance(sl, slice) else ix
                if not nz.get.const:
                    var.append((key, nz))
                elif isinstance(sl, slice):
                    blocks.append((key, nz.sign2 * nz.get(0)[nz.ix_src]))
                else:
                    scattered[ix] = nz.sign2 * nz.get(0)[nz.ix_src]
            self._nplan.append((scattered if scattered.any() else None, blocks, var))

    def split_apply(self, X: np.ndarray, TS: np.ndarray, ph: np.ndarray, sd=None, cd=None, sup=None) -> None:
        """X <- T X T^T in place, T split into ``TS`` (..., g, c) and ``ph`` (..., n); X (..., n, n).

        With the dense rows S, the diagonal rows D (diagonal phi): ``X'[D, D] = phi phi^T * X``
        (elementwise), ``W = T[S, c] X[c, :]`` (the only product), ``X'[S, S] = W[:, c] T[S, c]^T``
        (symmetrized), ``X'[S, D] = W[:, D] phi_D`` and ``X'[D, S]`` its transpose: exactly
        symmetric, as :class:`~enrs.engine.kalman.PropagationPlan` propagates the filter. The
        leading axes broadcast (intervals, sources). ``sd``, ``cd``: the dense rows and their
        columns in X's coordinates (default the joint ones). By the compiled kernel
        (:func:`_split_apply`, the same numbers) where it applies, else by the numpy form below.
        ``sup``: the supports of the matrices of X (:meth:`_stack_supports`), which the kernel
        works on alone (the numpy form works on all of X: the same numbers to round-off).
        """
        sd = self.sd if sd is None else sd
        cd = self.cd if cd is None else cd
        if _split_compiled(X, TS, ph, sd, cd, sup):
            return
        W = np.matmul(TS, X[..., cd, :])  # (..., g, n), before X changes
        X *= ph[..., :, None]
        X *= ph[..., None, :]
        SS = np.matmul(W[..., cd], np.swapaxes(TS, -1, -2))
        W *= ph[..., None, :]
        W[..., sd] = 0.5 * (SS + np.swapaxes(SS, -1, -2))
        X[..., sd, :] = W
        X[..., :, sd] = np.swapaxes(W, -1, -2)

    def composite(self, starts: np.ndarray, lengths: np.ndarray) -> tuple:
        """The joint transition and noise over intervals of steps [s, s + L): (T_S, phi, Q) per interval.

        ``T_c = T_{s+L-1} ... T_s`` keeps the split form (a diagonal row of every factor is one of
        the product; the dense rows read the same columns), built by ``T_S <- T_S(t) E``, E the
        composite's rows ``cd`` over its columns ``cd``; ``Q_c <- T_t Q_c T_t^T + Gamma Qd_t
        Gamma^T`` per source, from zero. Vectorized over the intervals, as
        :func:`enrs.engine.kalman._composite` composes the filter's blocks.
        """
        K = len(starts)
        a = int(starts[0])
        T_S, phi = self.transition(a, int(starts[-1] + lengths[-1]))  # the intervals are consecutive
        TS = T_S[starts - a]
        ph = phi[starts - a]
        Qs = [np.zeros((K, len(sup[0]), len(sup[0]))) for sup in self.nsup + [self.fsup]]
        self._add_noise_local(Qs, np.arange(K), starts)
        cs = self.cd_in_sd
        cdiag = np.setdiff1d(np.arange(len(self.cd)), cs)
        cdc = self.cd[cdiag]
        for r in range(1, int(lengths.max(initial=1))):
            m = np.flatnonzero(lengths > r)
            every = len(m) == K  # every interval still going: work on the stacks in place, no gathers
            t = starts[m] + r
            Tt, pt = T_S[t - a], phi[t - a]
            # T_t E: the columns of T_t on the composite's dense rows times them, plus its other
            # columns times the composite's diagonal there
            E = np.zeros((len(m), len(self.cd), len(self.cd)))
            E[:, cs, :] = TS if every else TS[m]
            E[:, cdiag, cdiag] = (ph if every else ph[m])[:, cdc]
            Tn = np.matmul(Tt, E)
            if every:
                TS = Tn
                ph *= pt
            else:
                TS[m] = Tn
                ph[m] *= pt
            for Q, (R, sdl, cdl, rs, cs_, _e) in zip(Qs, self.nsup + [self.fsup], strict=True):
                Tq, pq = Tt[:, rs[:, None], cs_[None, :]], pt[:, R]
                if every:
                    self.split_apply(Q, Tq, pq, sdl, cdl)
                else:
                    Qm = Q[m]
                    self.split_apply(Qm, Tq, pq, sdl, cdl)
                    Q[m] = Qm
            self._add_noise_local(Qs, m, t)
        return TS, ph, Qs

    def _add_noise_local(self, Qs: list, m: np.ndarray, ts: np.ndarray) -> None:
        """Qs[s][m[k]] += Gamma Qd(ts[k]) Gamma^T on each noisy source's support.

        Each input on its block (the constant ones precomputed, the time-varying ones for all
        steps ``ts`` at once, :class:`_Getter`); ``m`` is every interval or a sorted subset.
        """
        for Q, (scattered, blocks, var) in zip(Qs, self._nplan, strict=True):
            every = len(m) == Q.shape[0]
            T = Q if every else Q[m]
            if scattered is not None:
                T += scattered
            for (r, c), v in blocks:
                T[:, r, c] += v
            for (r, c), nz in var:
                q = nz.get.stack(ts)
                if not _noise_compiled(T, r, nz, q):
                    T[:, r, c] += nz.sign2 * q[:, nz.src[:, None], nz.src[None, :]]
            if not every:
                Q[m] = T

    def propagate(self, C: np.ndarray, j: int, mean: np.ndarray | None) -> tuple:
        """C <- T C T^T + Gamma Qd Gamma^T (and the mean <- T mean) over step j."""
        ops = self.step_ops(j)
        W = self.rows(C, ops)
        W = self.rows(np.swapaxes(W, 1, 2), ops)  # (T (T C)^T) = (T C T^T)^T
        C = np.add(W, np.swapaxes(W, 1, 2), out=C)  # symmetric part, in place of the old C
        C *= 0.5
        for nz in self.noise:
            q = nz.get(j)
            C[nz.source][nz.ix] += nz.sign2 * q[nz.ix_src]
        if mean is not None:
            mean = self.rows(mean[None, :, None], ops)[0, :, 0]
        return C, mean

    def propagate_filter(self, P: np.ndarray, j: int) -> np.ndarray:
        """The filter's own P <- Phi_f P Phi_f^T + Qd_f (as enrs.engine.kalman)."""
        def rows(X):
            W = np.empty_like(X)
            for fsl, fphi, _q, fvar, fdiag in self.fblocks:
                phi = fphi[j] if fvar else fphi
                if fdiag:
                    W[fsl] = np.diagonal(phi)[:, None] * X[fsl]
                else:
                    W[fsl] = phi @ X[fsl]
            return W

        P = rows(rows(P).T).T
        P = 0.5 * (P + P.T)
        for fsl, _phi, fq, fvar, fdiag in self.fblocks:
            q = fq[j] if fvar else fq
            if fdiag:
                idx = np.arange(fsl.start, fsl.stop)
                P[idx, idx] += np.diagonal(q)
            else:
                P[fsl, fsl] += q
        return P

    def copy(self, C: np.ndarray, mean: np.ndarray | None, P: np.ndarray, cp) -> tuple:
        """Apply a delayed-state copy (:class:`~enrs.engine.prepare._Copy`): y[dst] <- y[src].

        In joint coordinates the truth copy is x_t[dst] = x_t[src] and the filter's
        x_hat[dst] = x_hat[src], so e[dst] = e[src]: rows and then columns of C copied (the
        delayed states of a delayed truth measurement, d, are not affected).
        """
        ts = self.tpos[cp.truth_src]
        td = self.tpos[cp.truth_dst]
        keep = td >= 0
        if np.any(ts[keep] < 0):  # cannot happen: the closure keeps the source of a kept copy
            raise RuntimeError("covariance analysis: a copy's truth source was dropped")
        src = np.concatenate([ts[keep], self.n_x + cp.filt_src])
        dst = np.concatenate([td[keep], self.n_x + cp.filt_dst])
        C[:, dst, :] = C[:, src, :]
        C[:, :, dst] = C[:, :, src]
        if mean is not None:
            mean[dst] = mean[src]
        cp.apply_filter(np.zeros((1, self.n_f)), P)
        return C, mean, P

    def reset(self, C: np.ndarray, mean: np.ndarray | None, P: np.ndarray, rm: _ResetMap) -> tuple:
        """Apply one SV-change reset to the joint covariance, the mean and the filter's P."""
        R = rm.rows
        Y = C.copy()
        Y[:, R, :] = np.matmul(rm.A, C)
        C2 = Y.copy()
        C2[:, :, R] = np.matmul(Y, rm.A.T)
        C2[:, R[:, None], R[None, :]] += np.matmul(np.matmul(rm.B, rm.P0), rm.B.T)
        C2 = 0.5 * (C2 + np.swapaxes(C2, 1, 2))
        if mean is not None:
            mean = mean.copy()
            mean[R] = rm.A @ mean
        if rm.filt_idx.size:
            P = P.copy()
            P[rm.filt_idx, :] = 0.0
            P[:, rm.filt_idx] = 0.0
            P[np.ix_(rm.filt_idx, rm.filt_idx)] = rm.filt_P0
        return C2, mean, P


def _row_nonzeros(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nonzeros of ``A`` (E, n) row by row: columns, values, and row i's range cut[i]:cut[i + 1]."""
    r, c = np.nonzero(A)  # row by row, columns ascending: flatnonzero of each row
    cut = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=A.shape[0]))]).astype(np.intp)
    return c, A[r, c], cut


def _whole(idx: np.ndarray, n: int):
    """``slice(None)`` where ``idx`` is 0..n-1 (X[..., idx, :] is then X itself), else ``idx``."""
    return slice(None) if len(idx) == n and np.array_equal(idx, np.arange(n)) else idx


def _as_index(sel) -> np.ndarray:
    if isinstance(sel, slice):
        return np.arange(sel.start, sel.stop)
    return np.asarray(sel, int)


def _compact(idx: np.ndarray):
    """A slice where the indices are contiguous (a view, not a gather), else the indices."""
    if len(idx) and idx[-1] - idx[0] + 1 == len(idx) and np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


def _sparsify(out, inp, M, mode, stack: bool) -> list:
    """One block operation of :meth:`_Analysis._block_ops` on its structural nonzeros.

    ``M``: the operation's matrix, a stack over the steps if ``stack``. Returns operations
    ``(out, inp, M, mode)`` of the same kind (the structure is the union over the steps).
    """
    if mode not in ("set", "add"):
        return [(out, inp, M, mode)]
    Z = (M != 0).any(axis=0) if stack else M != 0
    oi, ii = _as_index(out), _as_index(inp)

    def sub(r, c):
        return np.ascontiguousarray(M[..., r[:, None], c[None, :]])

    if mode == "add":
        r, c = np.flatnonzero(Z.any(axis=1)), np.flatnonzero(Z.any(axis=0))
        if not len(r):
            return []
        return [(_compact(oi[r]), _compact(ii[c]), sub(r, c), "add")]
    offd = Z & ~np.eye(Z.shape[0], dtype=bool)
    r = np.flatnonzero(offd.any(axis=1))
    c = np.flatnonzero(Z[r].any(axis=0))
    if len(r) == Z.shape[0] and len(c) == Z.shape[1]:
        return [(out, inp, M, "set")]
    ops = [(out, inp, np.diagonal(M, axis1=-2, axis2=-1).copy(), "set_diag")]
    if len(r):  # the dense rows after the diagonal ones: they overwrite them
        ops.append((_compact(oi[r]), _compact(ii[c]), sub(r, c), "set"))
    return ops


def _reach(adj: np.ndarray, start: np.ndarray) -> np.ndarray:
    """States reachable from ``start`` when state c feeds state r wherever adj[r, c]."""
    seen = np.zeros(adj.shape[0], bool)
    seen[np.asarray(start, int)] = True
    while True:
        new = seen | np.any(adj[:, seen], axis=1)
        if (new == seen).all():
            return np.flatnonzero(seen)
        seen = new


class _Jacobian:
    """h_t(0), dh_t/dx_t and dh_t/dx_t(prev) at zero by central differences of ``synthesize``.

    The step of state i is :data:`JACOBIAN_STEP` times its initial truth sigma (1 where that is 0).
    One call of ``synthesize`` evaluates every perturbation as a batch of "runs" (rows): +h_i,
    -h_i for each state, then the nominal (and the same for the previous epoch's state).
    The measurements are range and range-rate differences over ranges >= 1e4 ft, so the
    truncation error is ~(h |dr| / R)^2 ~ 1e-12 relative and the round-off ~1e-12.
    """

    def __init__(self, n: int, delayed: bool):
        self.n = n
        self.delayed = delayed
        rows = 2 * n + 1 if not delayed else 4 * n + 1
        self.X = np.zeros((rows, n))
        self.Xp = np.zeros((rows, n)) if delayed else None
        self.i = np.arange(n)

    def __call__(self, meas, k: int, ch: int, sig_now: np.ndarray, sig_prev: np.ndarray | None):
        n, i = self.n, self.i
        h = JACOBIAN_STEP * np.where(sig_now > 0, sig_now, 1.0)
        self.X[i, i] = h
        self.X[n + i, i] = -h
        if not self.delayed:
            z = np.asarray(meas.synthesize(k, ch, self.X, None), np.float64)
            return z[2 * n], (z[:n] - z[n:2 * n]) / (2.0 * h), None
        hp = JACOBIAN_STEP * np.where(sig_prev > 0, sig_prev, 1.0)
        self.Xp[2 * n + 1 + i, i] = hp
        self.Xp[3 * n + 1 + i, i] = -hp
        z = np.asarray(meas.synthesize(k, ch, self.X, self.Xp), np.float64)
        Ht = (z[:n] - z[n:2 * n]) / (2.0 * h)
        Hp = (z[2 * n + 1:3 * n + 1] - z[3 * n + 1:]) / (2.0 * hp)
        return z[2 * n], Ht, Hp

    def many(self, meas, ks: Sequence[int], chs: Sequence[int], sig_now: np.ndarray,
             sig_prev: np.ndarray | None, chunk: int = 512):
        """:meth:`__call__` for many (sample, channel) pairs via ``synthesize_many``: (E,), (E, n), (E, n).

        Where the measurement names the truth states it reads (``synthesize_columns(ch)``), only
        those are perturbed: the difference in any other state is exactly zero (the function does
        not see it), and the perturbed rows are the same numbers, each its own product.
        """
        n = self.n
        ks, chs = np.asarray(ks, np.intp), np.asarray(chs, np.intp)
        h = JACOBIAN_STEP * np.where(sig_now > 0, sig_now, 1.0)
        hp = None if not self.delayed else JACOBIAN_STEP * np.where(sig_prev > 0, sig_prev, 1.0)
        cols_of = getattr(meas, "synthesize_columns", None)
        z0 = np.empty(len(ks))
        Ht = np.zeros((len(ks), n))
        Hp = np.zeros((len(ks), n)) if self.delayed else None
        groups = [(np.arange(len(ks)), np.arange(n), np.arange(n) if self.delayed else None)]
        if cols_of is not None:
            groups = []
            for ch in np.unique(chs).tolist():
                cn, cp = cols_of(int(ch))
                cn = np.asarray(cn, np.intp)
                cp = np.zeros(0, np.intp) if cp is None else np.asarray(cp, np.intp)
                groups.append((np.flatnonzero(chs == ch), cn, cp if self.delayed else None))
        for sel, cn, cp in groups:
            X, Xp = self._perturbations(cn, h, cp, hp)
            c, q = len(cn), 0 if cp is None else len(cp)
            for a in range(0, len(sel), chunk):
                e = sel[a:a + chunk]
                zero = np.zeros(len(e), np.intp)
                z = meas.synthesize_many(ks[e], chs[e], X[None], zero, None if Xp is None else Xp[None],
                                         None if Xp is None else zero)  # fmt: skip
                z0[e] = z[:, 2 * c]
                Ht[e[:, None], cn[None, :]] = (z[:, :c] - z[:, c:2 * c]) / (2.0 * h[cn])
                if Xp is not None:
                    zp = z[:, 2 * c + 1:]
                    Hp[e[:, None], cp[None, :]] = (zp[:, :q] - zp[:, q:]) / (2.0 * hp[cp])
        return z0, Ht, Hp

    def _perturbations(self, cn: np.ndarray, h: np.ndarray, cp: np.ndarray | None, hp: np.ndarray | None):
        """The rows of :meth:`__call__` restricted to the states ``cn`` (now) and ``cp`` (previous epoch):
        +h, -h on each state of ``cn``, the nominal, then +hp, -hp on each state of ``cp``."""
        c = len(cn)
        q = 0 if cp is None else len(cp)
        rows = 2 * c + 1 + 2 * q
        X = np.zeros((rows, self.n))
        X[np.arange(c), cn] = h[cn]
        X[c + np.arange(c), cn] = -h[cn]
        if cp is None:
            return X, None
        Xp = np.zeros((rows, self.n))
        Xp[2 * c + 1 + np.arange(q), cp] = hp[cp]
        Xp[2 * c + 1 + q + np.arange(q), cp] = -hp[cp]
        return X, Xp


def run_covariance_analysis(problem: Problem | Prepared, sources: Sequence[Source] | None = None,
                            progress: Callable[[int], None] | None = None,
                            reduce: bool = True, batched: bool = True) -> CovarianceResult:
    """Covariance analysis of ``problem``: exact sigma_true, sigma_filter and mean at every stored time.

    Parameters
    ----------
    problem : Problem or Prepared
        The same object :func:`enrs.engine.run_monte_carlo` takes (a Prepared is reused as is).
    sources : sequence of Source, optional
        A partition of the error sources for the budget: every truth state with P0 > 0 in one P0
        source, every truth state with Qc > 0 in one Q source, every measurement in one R
        source (ValueError naming what is missing or doubled). The result then also holds
        ``var_budget`` and ``q_var_budget``; the totals are their sums.
    progress : callable(steps_done) or None
        Called every 25 steps.
    reduce : bool
        Carry only the truth states the estimation errors depend on, and each delayed state only
        over the states its measurement's previous epoch reads (the same numbers, faster).
        False carries all of them (for tests).
    batched : bool
        Apply the scalar updates of each step to the joint covariance as one low-rank update
        (:func:`_epoch_update`; the same numbers to round-off, faster). False applies them one
        at a time (the reference form, for tests).

    Returns
    -------
    CovarianceResult
    """
    with blas_threads(1):
        return _run(problem, sources, progress, reduce, batched)


def _epoch_update(an: _Analysis, C: np.ndarray, mean, P: np.ndarray, j: int) -> tuple:
    """All m scalar updates of step ``j`` at once: C (in place), the mean and the filter's P.

    The filter's own Joseph updates stay sequential (they give the gains k_i). With
    ``K_i = [0; k_i; 0]``, update i maps ``y <- y + K_i (b_i + a_i^T y + v_i)``; in sequence
    ``y+ = y + F (A^T y + b + v)``, ``F = K G``, ``G = (I - L)^-1`` with the strictly lower
    ``L_il = a_i^T K_l`` (l < i): the residual of update i sees the corrections of the earlier
    ones. Hence ``C+ = C + F U^T + U F^T + F (A^T U + R_t) F^T``, ``U = C A``, applied as the
    symmetric rank-2m update ``C + F V^T + V F^T``, ``V = U + F M / 2`` -- the sequential
    rank-2 updates' numbers to round-off, with one product per step instead of four passes
    over the stack per update.
    """
    e_sl = an.e_sl
    bt = an.batches[j]
    m = len(bt.b)
    kk = np.empty((an.n_f, m))
    before = np.diagonal(P).copy()
    kernel = _filter_kernel()
    if kernel is not None:  # one compiled call for the m updates, the formulas of the loop below
        kernel(P, bt.hz, bt.h, bt.offs, bt.R_f, kk)
    else:
        for i in range(m):  # eqs. 2.14-2.16, as enrs.engine.kalman (the rank-2 Joseph form)
            hz, h = bt.hz[bt.offs[i]:bt.offs[i + 1]], bt.h[bt.offs[i]:bt.offs[i + 1]]
            u_f = P[:, hz] @ h
            s_f = float(u_f[hz] @ h) + bt.R_f[i]
            k = u_f / s_f
            P -= np.multiply.outer(k, u_f)
            P += np.multiply.outer(k * s_f - u_f, k)
            kk[:, i] = k
    if m > 1 and np.any(np.diagonal(P) < _COLLAPSE * before):
        # A variance collapsing by orders of magnitude (the receiver clock's 9e14 ft^2 P0 at the
        # first epochs, eq. 4.3): one rank-2m sum of terms that large would lose digits the
        # sequential rank-2 updates keep, each cancelling against what the previous one left.
        return P, _sequential_update(an, C, mean, an.step_updates(j), kk, bt)
    if m > 1:
        F = kk @ _sequence_gain(bt.A[bt.a_e].T @ kk[bt.e_idx])  # L[i, l] = a_i^T K_l, l < i
    else:
        F = kk
    stack = _stack_kernel()
    if stack is not None and C.flags.c_contiguous:  # _stack_numpy's formulas, one compiled pass per source
        if an.stack_sup is not None:  # each source on its support
            stack, sup = _stack_sup_kernel(), an.stack_sup
        else:
            sup = ()
        stack(C, bt.nz, bt.A, np.ascontiguousarray(bt.A.T), np.ascontiguousarray(F), bt.source, bt.R_t,
              e_sl.start, an.n == an.n_f, *sup)
    else:
        _stack_numpy(an, C, bt, F, m)
    if mean is None and np.any(bt.b != 0.0):
        mean = np.zeros(an.n)
    if mean is not None:
        mean[e_sl] += F @ (bt.b + bt.A.T @ mean[bt.nz])
    return P, mean


def _stack_numpy(an: _Analysis, C: np.ndarray, bt: _Batch, F: np.ndarray, m: int) -> None:
    """The rank-2m update of the joint stack of :func:`_epoch_update` (C in place), in numpy."""
    e_sl = an.e_sl
    U = np.matmul(C[:, :, bt.nz], bt.A)  # (S, n, m)
    M = np.matmul(bt.A.T, U[:, bt.nz, :])  # (S, m, m): A^T C A
    ii = np.arange(m)
    M[bt.source, ii, ii] += bt.R_t  # each R_t only in its own source
    V = U
    V[:, e_sl, :] += 0.5 * np.matmul(F, M)
    if an.n == an.n_f:  # e is the whole joint vector (a full-order filter): one product, one pass
        S_ = C.shape[0]
        FV = np.empty((S_, an.n, 2 * m))
        FV[:, :, :m] = F
        FV[:, :, m:] = V
        VF = np.empty((S_, an.n, 2 * m))
        VF[:, :, :m] = V
        VF[:, :, m:] = F
        C += np.matmul(FV, np.swapaxes(VF, 1, 2))
    else:
        C[:, e_sl, :] += np.matmul(F, np.swapaxes(V, 1, 2))
        C[:, :, e_sl] += np.matmul(V, F.T)


#: Whether the filter's sequential updates of a step run as one compiled call (:func:`_filter_kernel`);
#: ``ENRS_COMPILED=0`` keeps the numpy loop, as the engine's update does.
USE_COMPILED = os.environ.get("ENRS_COMPILED", "1") != "0"
_KERNEL: dict = {}


def _compiled(key: str, fn):
    """``fn`` compiled by numba once (kept as ``_KERNEL[key]``); None without numba or with
    ``ENRS_COMPILED=0`` (``cache=True``, IEEE arithmetic, as the engine's update kernel)."""
    if not USE_COMPILED:
        return None
    if key not in _KERNEL:
        from enrs.engine.kalman import _jit  # the engine's one numba build (cache, IEEE; None without numba)

        _KERNEL[key] = _jit(fn)
    return _KERNEL[key]


def _filter_kernel():
    """The numba form of the filter's updates in :func:`_epoch_update` (:func:`_compiled`)."""
    return _compiled("kernel", _filter_updates)


def warm_compiled() -> None:
    """Compile (or load from numba's cache) the analysis' kernels now, if they are in use.

    Called before forking workers, so that they inherit the machine code. The arguments have the
    types of the real calls (:func:`_epoch_update`'s ``hz`` is a strided view: layout 'A').
    """
    kernel = _filter_kernel()
    if kernel is not None:
        kernel(np.eye(1), np.zeros(4, dtype=np.intp)[::2], np.ones(1), np.array([0, 1], dtype=np.intp),
               np.ones(1), np.empty((1, 1)))
    if _split_kernel() is not None:
        for sup in (None, (np.arange(2), np.array([0, 2]))):
            _split_compiled(np.eye(2)[None].copy(), np.ones((1, 1)), np.ones(2), np.array([0]),
                            np.array([0, 1]), sup)
    noise = _noise_kernel()
    if noise is not None:
        noise(np.zeros((1, 2, 2)), np.arange(2), np.arange(2), np.ones((2, 2)), np.ones((1, 2, 2)))
    stack = _stack_kernel()
    if stack is not None:
        one = np.ones((1, 1))
        for kernel, sup in ((stack, ()), (_stack_sup_kernel(), (np.arange(2), np.array([0, 2])))):
            kernel(np.eye(2)[None].copy(), np.array([0], dtype=np.intp), one, one, one,
                   np.zeros(1, dtype=np.int64), np.ones(1), 1, False, *sup)


def _filter_updates(P, hz, h, offs, R, kk):  # pragma: no cover - compiled
    """The m scalar Joseph updates of one step on the filter's P (in place), gains into ``kk`` (n_f, m).

    Update i has H on the columns ``hz[offs[i]:offs[i + 1]]`` (values ``h`` there), noise R[i]
    (eqs. 2.14-2.16 in the rank-2 form of enrs.engine.kalman): u = P h, s = h^T u + R, k = u / s,
    P <- (P - k u^T) + (k s - u) k^T. The numpy loop of :func:`_epoch_update` operation by
    operation, so that the numbers are the loop's: its two products by BLAS (np.dot is gemv and
    ddot here as there, on P[:, cols] in the F order numpy's fancy index gives it), the rest
    elementwise in the same order (no FMA contraction without fastmath). A summation in another
    order would not do: the receiver clock's collapse at the first epochs amplifies round-off in
    P to ~1e-7 relative (128-NRS).
    """
    n = P.shape[0]
    for i in range(offs.shape[0] - 1):
        a, b = offs[i], offs[i + 1]
        cols = hz[a:b]
        hv = np.ascontiguousarray(h[a:b])
        Pt = np.empty((b - a, n))  # P[:, cols] laid out as numpy's fancy index lays it (F order)
        for q in range(b - a):
            for r in range(n):
                Pt[q, r] = P[r, cols[q]]
        u = np.dot(Pt.T, hv)
        ug = np.empty(b - a)
        for q in range(b - a):
            ug[q] = u[cols[q]]
        s = np.dot(ug, hv) + R[i]
        k = u / s
        t = k * s - u
        for r in range(n):
            for c in range(n):
                P[r, c] -= k[r] * u[c]
        for r in range(n):
            for c in range(n):
                P[r, c] += t[r] * k[c]
        kk[:, i] = k


def _split_kernel():
    """The numba form of :meth:`_Analysis.split_apply` (:func:`_compiled`)."""
    return _compiled("split", _split_apply)


def _stack_kernel():
    """The numba form of :func:`_stack_numpy` (:func:`_compiled`)."""
    return _compiled("stack", _joint_update)


def _noise_kernel():
    """:func:`_noise_add`, compiled (:func:`_compiled`)."""
    return _compiled("noise", _noise_add)


def _noise_compiled(T: np.ndarray, r, nz: _Noise, q: np.ndarray) -> bool:
    """``T[:, r, r] += sign2 * q[:, src, src]`` by :func:`_noise_add` where it applies; False: did nothing."""
    kernel = _noise_kernel()
    if kernel is None or T.dtype != np.float64 or not T.flags.c_contiguous or T.ndim != 3 or q.ndim != 3:
        return False
    rows = np.arange(T.shape[1])[r] if isinstance(r, slice) else np.asarray(r).ravel()
    kernel(T, np.ascontiguousarray(rows, dtype=np.intp), np.ascontiguousarray(nz.src, dtype=np.intp),
           np.ascontiguousarray(nz.sign2, dtype=np.float64), np.ascontiguousarray(q, dtype=np.float64))
    return True


def _noise_add(T, rows, src, sign2, q):  # pragma: no cover - compiled
    """T[k, rows[i], rows[j]] += sign2[i, j] q[k, src[i], src[j]] for every k (in place).

    The numpy form's two roundings per entry (the product, then the sum) without its gathered
    temporaries: its numbers bit for bit (the rows of one input are distinct).
    """
    L = rows.shape[0]
    for k in range(T.shape[0]):
        for i in range(L):
            ri, si = rows[i], src[i]
            for j in range(L):
                T[k, ri, rows[j]] += sign2[i, j] * q[k, si, src[j]]


def _split_sup_kernel():
    """:func:`_split_apply_sup`, compiled (:func:`_compiled`)."""
    return _compiled("split_sup", _split_apply_sup)


def _stack_sup_kernel():
    """:func:`_joint_update_sup`, compiled (:func:`_compiled`)."""
    return _compiled("stack_sup", _joint_update_sup)


def _joint_update(C, nz, A, AT, F, source, R_t, e_lo, full):  # pragma: no cover - compiled
    """C[s] += F V^T + V F^T per source s (in place), V = U + F M / 2, U = C[s] A, M = A^T U + R_t.

    :func:`_stack_numpy` operation by operation (its four products by BLAS on the same layouts, the
    rest elementwise in its order): its numbers bit for bit. ``A`` (nnz, m) holds the updates' a_i
    on the joint columns ``nz`` (``AT`` its C-ordered transpose), ``F`` (n_f, m) their gains on the
    filter errors (rows ``e_lo:e_lo + n_f``), R_t[i] enters the stack of ``source[i]``; ``full``:
    e is the whole joint vector (one product with [F V] and [V F], as there).
    """
    S, n = C.shape[0], C.shape[1]
    nnz, m = A.shape[0], A.shape[1]
    nf = F.shape[0]
    Cg = np.empty((n, nnz))
    Ug = np.empty((nnz, m))
    FT = np.ascontiguousarray(F.T)
    for s in range(S):
        Cs = C[s]
        for r in range(n):  # C[s][:, nz]
            for q in range(nnz):
                Cg[r, q] = Cs[r, nz[q]]
        U = np.dot(Cg, A)
        for q in range(nnz):
            for j in range(m):
                Ug[q, j] = U[nz[q], j]
        M = np.dot(AT, Ug)
        for i in range(m):
            if source[i] == s:
                M[i, i] += R_t[i]
        FM = np.dot(F, M)
        for r in range(nf):
            for j in range(m):
                U[e_lo + r, j] += 0.5 * FM[r, j]
        if full:
            FV = np.empty((n, 2 * m))
            VF = np.empty((n, 2 * m))
            for r in range(n):
                for j in range(m):
                    FV[r, j] = F[r, j]
                    FV[r, m + j] = U[r, j]
                    VF[r, j] = U[r, j]
                    VF[r, m + j] = F[r, j]
            D = np.dot(FV, np.ascontiguousarray(VF.T))
            for r in range(n):
                for col in range(n):
                    Cs[r, col] += D[r, col]
        else:
            t1 = np.dot(F, np.ascontiguousarray(U.T))
            for r in range(nf):
                for col in range(n):
                    Cs[e_lo + r, col] += t1[r, col]
            t2 = np.dot(U, FT)
            for r in range(n):
                for k in range(nf):
                    Cs[r, e_lo + k] += t2[r, k]


def _joint_update_sup(C, nz, A, AT, F, source, R_t, e_lo, full, sup, off):  # pragma: no cover - compiled
    """:func:`_joint_update` on each source's support: C[s] is zero outside the rows and columns
    ``sup[off[s]:off[s + 1]]``, which hold e; the products run there alone, the same numbers to
    round-off. Only for a reduced-order filter (``full`` is
    False: :meth:`_Analysis._stack_supports` finds nothing to leave out of a full-order one).
    """
    if full:
        raise ValueError("the support kernel is for a reduced-order filter's stack")
    S, n = C.shape[0], C.shape[1]
    m = A.shape[1]
    nf = F.shape[0]
    FT = np.ascontiguousarray(F.T)
    loc = np.full(n, -1, np.intp)
    for s in range(S):
        R = sup[off[s]:off[s + 1]]  # the support's local positions and the columns of nz in it
        ns = R.shape[0]
        for k in range(ns):
            loc[R[k]] = k
        le = loc[e_lo]
        ks = np.nonzero(loc[nz] >= 0)[0]
        nks = ks.shape[0]
        Cg = np.empty((ns, nks))
        As = np.empty((nks, m))
        AsT = np.empty((m, nks))
        for k in range(nks):
            for j in range(m):
                As[k, j] = A[ks[k], j]
                AsT[j, k] = AT[j, ks[k]]
        Ug = np.empty((nks, m))
        Cs = C[s]
        if nks > 0:
            for r in range(ns):  # C[s][:, nz]
                for k in range(nks):
                    Cg[r, k] = Cs[R[r], nz[ks[k]]]
            U = np.dot(Cg, As)
            for k in range(nks):
                for j in range(m):
                    Ug[k, j] = U[loc[nz[ks[k]]], j]
            M = np.dot(AsT, Ug)
        else:
            U = np.zeros((ns, m))
            M = np.zeros((m, m))
        for i in range(m):
            if source[i] == s:
                M[i, i] += R_t[i]
        FM = np.dot(F, M)
        for r in range(nf):
            for j in range(m):
                U[le + r, j] += 0.5 * FM[r, j]
        t1 = np.dot(F, np.ascontiguousarray(U.T))
        for r in range(nf):
            for col in range(ns):
                Cs[e_lo + r, R[col]] += t1[r, col]
        t2 = np.dot(U, FT)
        for r in range(ns):
            for k in range(nf):
                Cs[R[r], e_lo + k] += t2[r, k]
        for k in range(ns):
            loc[R[k]] = -1


def _split_compiled(X: np.ndarray, TS: np.ndarray, ph: np.ndarray, sd: np.ndarray, cd: np.ndarray,
                    sup: tuple | None = None) -> bool:
    """Run :meth:`_Analysis.split_apply` by the compiled kernel where it applies; False: it did nothing.

    It applies to a C-ordered float64 X of one or more leading axes, flattened to one (the sources,
    or the intervals of a composite), with one split transition for all of them or one each. The
    arguments are passed in one layout ('C', intp indices), so that numba compiles one specialization.
    ``sup``: (indices, offsets) of each matrix's support (:meth:`_Analysis._stack_supports`); None:
    all of X.
    """
    kernel = _split_kernel() if sup is None else _split_sup_kernel()
    n = X.shape[-1]
    if kernel is None or X.dtype != np.float64 or not X.flags.c_contiguous or X.ndim < 2:
        return False
    sd, cd = (np.arange(n)[ix] if isinstance(ix, slice) else ix for ix in (sd, cd))
    if len(sd) == 0 or len(cd) == 0:
        return False
    X3 = X.reshape((-1, n, n))  # a view: X is C-ordered
    TS3 = np.ascontiguousarray(TS, dtype=np.float64).reshape((-1,) + TS.shape[-2:])
    ph2 = np.ascontiguousarray(ph, dtype=np.float64).reshape((-1, n))
    if TS3.shape[0] not in (1, X3.shape[0]) or ph2.shape[0] != TS3.shape[0]:
        return False
    args = (X3, TS3, ph2, np.ascontiguousarray(sd, dtype=np.intp), np.ascontiguousarray(cd, dtype=np.intp))
    if sup is not None:
        if len(sup[1]) != X3.shape[0] + 1:
            return False
        args += tuple(sup)
    kernel(*args)
    return True


def _split_apply(X, TS, ph, sd, cd):  # pragma: no cover - compiled
    """X[b] <- T X[b] T^T in place for each b, T split into ``TS[t]`` and ``ph[t]`` (t = b, or 0 for all).

    The operations of :meth:`_Analysis.split_apply`'s numpy form, fused into one pass over each X[b]
    with its two products by BLAS as there (``W = T_S X[cd, :]``, ``SS = W[:, cd] T_S^T``): its
    numbers bit for bit (the elementwise products in the same order, no FMA contraction without
    fastmath), without its six passes over the stack and its temporaries.
    """
    B, n = X.shape[0], X.shape[1]
    g, c = TS.shape[1], TS.shape[2]
    dense = np.zeros(n, np.bool_)
    for i in range(g):
        dense[sd[i]] = True
    G = np.empty((c, n))
    W = np.empty((g, n))
    Wc = np.empty((g, c))
    for b in range(B):
        t = b if TS.shape[0] > 1 else 0
        Xb = X[b]
        T = TS[t]
        p = ph[t]
        for q in range(c):  # X[cd, :], before X changes
            r = cd[q]
            for col in range(n):
                G[q, col] = Xb[r, col]
        np.dot(T, G, W)
        for i in range(g):
            for q in range(c):
                Wc[i, q] = W[i, cd[q]]
        SS = np.dot(Wc, np.ascontiguousarray(T.T))
        for r in range(n):  # the diagonal rows: X[D, D] * phi phi^T
            if dense[r]:
                continue
            pr = p[r]
            for col in range(n):
                if not dense[col]:
                    Xb[r, col] = Xb[r, col] * pr * p[col]
        for i in range(g):  # the dense rows and columns: W phi_D, and the symmetrized T_S X T_S^T
            r = sd[i]
            for col in range(n):
                if not dense[col]:
                    v = W[i, col] * p[col]
                    Xb[r, col] = v
                    Xb[col, r] = v
            for k in range(g):
                Xb[r, sd[k]] = 0.5 * (SS[i, k] + SS[k, i])


def _split_apply_sup(X, TS, ph, sd, cd, sup, off):  # pragma: no cover - compiled
    """:func:`_split_apply` on each matrix's support, the same numbers to round-off.

    X[b] is zero outside the rows and columns ``sup[off[b]:off[b + 1]]``, a set T maps into itself
    (:meth:`_Analysis._stack_supports`): the products run on those rows and columns alone (the
    error budget's sources reach 48-67 of the 135 joint states of 48-ENRS). A kernel of its own,
    so that the whole-stack one keeps its direct indexing (the plain analysis: 7-25 % slower
    through the support's indices).
    """
    B, n = X.shape[0], X.shape[1]
    g = TS.shape[1]
    loc = np.full(n, -1, np.intp)
    dense = np.zeros(n, np.bool_)
    for i in range(g):
        dense[sd[i]] = True
    for b in range(B):
        R = sup[off[b]:off[b + 1]]  # the support's local positions, its dense rows and columns
        ns = R.shape[0]
        for k in range(ns):
            loc[R[k]] = k
        gi = np.nonzero(loc[sd] >= 0)[0]
        qi = np.nonzero(loc[cd] >= 0)[0]
        gs, cs = gi.shape[0], qi.shape[0]
        T = np.empty((gs, cs))
        G = np.empty((cs, ns))
        W = np.zeros((gs, ns))
        SS = np.zeros((gs, gs))
        t = b if TS.shape[0] > 1 else 0
        Xb = X[b]
        p = ph[t]
        if gs > 0 and cs > 0:
            for i in range(gs):  # T_S on the support's dense rows and columns
                for q in range(cs):
                    T[i, q] = TS[t, gi[i], qi[q]]
            for q in range(cs):  # X[cd, :] there, before X changes
                r = cd[qi[q]]
                for k in range(ns):
                    G[q, k] = Xb[r, R[k]]
            np.dot(T, G, W)
            Wc = np.empty((gs, cs))
            for i in range(gs):
                for q in range(cs):
                    Wc[i, q] = W[i, loc[cd[qi[q]]]]
            SS = np.dot(Wc, np.ascontiguousarray(T.T))
        for k in range(ns):  # the diagonal rows: X[D, D] * phi phi^T
            r = R[k]
            if dense[r]:
                continue
            pr = p[r]
            for kk in range(ns):
                col = R[kk]
                if not dense[col]:
                    Xb[r, col] = Xb[r, col] * pr * p[col]
        for i in range(gs):  # the dense rows and columns: W phi_D, and the symmetrized T_S X T_S^T
            r = sd[gi[i]]
            for kk in range(ns):
                col = R[kk]
                if not dense[col]:
                    v = W[i, kk] * p[col]
                    Xb[r, col] = v
                    Xb[col, r] = v
            for k in range(gs):
                Xb[r, sd[gi[k]]] = 0.5 * (SS[i, k] + SS[k, i])
        for k in range(ns):
            loc[R[k]] = -1


def _sequence_gain(L: np.ndarray) -> np.ndarray:
    """G = (I - L)^-1 for L the strictly lower triangle of ``L`` (the rest is not read), by forward
    substitution (G = I + L G)."""
    m = L.shape[0]
    G = np.eye(m)
    for i in range(1, m):
        G[i, :i] = L[i, :i] @ G[:i, :i]
    return G


def _sequential_update(an: _Analysis, C: np.ndarray, mean, ups: list, kk: np.ndarray, bt: _Batch):
    """The updates of one step one at a time, with the gains ``kk`` (C in place; returns the mean)."""
    for i, up in enumerate(ups):
        k = kk[:, i]
        mean = _stack_update(an, C, mean, up, k, bt.source[i], bt.R_t[i])
    return mean


def _stack_update(an: _Analysis, C: np.ndarray, mean, up, k: np.ndarray, source: int, R: float):
    """One scalar update with gain ``k`` on the source stack ``C`` (Joseph form, in place) and on
    the mean; the measurement noise ``R`` enters the stack's entry ``source``. Returns the mean."""
    e_sl = an.e_sl
    u = np.matmul(C[:, :, up.nz], up.a)  # (S, n)
    g = u[:, up.nz] @ up.a  # (S,)
    g[source] += R
    u[:, e_sl] += (0.5 * g)[:, None] * k[None, :]
    C[:, e_sl, :] += k[None, :, None] * u[:, None, :]
    C[:, :, e_sl] += u[:, :, None] * k[None, None, :]
    if up.b != 0.0 and mean is None:
        mean = np.zeros(an.n)
    if mean is not None:
        mean[e_sl] += k * (up.b + float(up.a @ mean[up.nz]))
    return mean


def _end_of_step(an: _Analysis, prep: Prepared, j: int, C, mean, P, record, stack: bool = True) -> tuple:
    """After step ``j``'s updates (both loops): at a measurement epoch symmetrize and restart the
    delayed truth states from zero, apply the delayed-state copies, record an output step.

    ``stack=False`` (the interval loop) symmetrizes the filter's P only, not the joint stack C:
    there :meth:`_Analysis.split_apply` rebuilds C's dense rows symmetric at every interval and
    its other entries keep their (round-off) asymmetry without growth. The pass over the whole
    (source, n, n) stack at each of the ~1,600 epochs cost a fifth of a budget run (128-NRS,
    2 h: 16.6-17.3 against 13.5-13.7 CPU-s, side by side at load 7.7) and changed sigma_true by
    at most 1e-13 of itself and a budget entry by 1.2e-14 of the total variance (128-NRS,
    48-ENRS, 22-DGPS-1, 89-ENRS over 2 h).
    """
    epochs = prep.schedule.get(j)
    if epochs:
        P = 0.5 * (P + P.T)
        if stack:
            C = np.add(C, np.swapaxes(C, 1, 2), out=C)  # in place (numpy buffers the overlapping operand)
            C *= 0.5
        for ep in epochs:  # x_t(prev) <- x_t: the delayed states restart from zero
            if ep.slot in an.d_off:
                ds = slice(an.d_off[ep.slot], an.d_off[ep.slot] + len(an.d_sup[ep.slot]))
                C[:, ds, :] = 0.0
                C[:, :, ds] = 0.0
                if mean is not None:
                    mean[ds] = 0.0
    for cp in prep.copies.get(j, ()):  # delayed-state copies after the epoch's updates
        C, mean, P = an.copy(C, mean, P, cp)
    k = prep.out_index.get(j)
    if k is not None:
        record(k, C, mean, P)
    return C, mean, P


def _run_intervals(an: _Analysis, prep: Prepared, C, mean, P, record, progress) -> tuple:
    """The run from needed step to needed step: composite transitions between them.

    Only the steps with an event (reset, update, epoch, copy) or an output are looked at; the
    joint covariance goes there by the composite transition and noise of the interval
    (:meth:`_Analysis.composite`, built for a chunk of intervals at a time), the filter's P by
    the same composite restricted to e (``T[e, e] = Phi_f``) with its own Qd_f: the
    composite-transition idea of :class:`~enrs.engine.kalman.PropagationPlan`, on the joint
    split form, so that the filter's plan (costly for the 72-state INS) is not built here.
    """
    n_steps = prep.n_steps
    keys = set(an.resets) | set(an.batches) | set(prep.schedule) | set(prep.copies) | set(prep.out_index)
    ends = np.array(sorted({j for j in keys if 1 <= j <= n_steps} | {n_steps}), np.intp)
    if n_steps == 0:
        return 0, C, mean, P
    starts = np.concatenate([[0], ends[:-1]]).astype(np.intp)
    lengths = ends - starts
    if not getattr(an, "_compiled", False):
        an._compile_transition()
    an.stack_sup = an._stack_supports(C) if _COMPACT_STACK else None
    chunk = max(1, int(_CHUNK_ELEMENTS // max(sum(len(sup[0]) ** 2 for sup in an.nsup), an.n)))
    n_upd = 0
    tick = 0
    _e, sdl, cdl, rs, cs, _ents = an.fsup
    ix = [np.ix_(sup[0], sup[0]) for sup in an.nsup]
    for i0 in range(0, len(ends), chunk):
        i1 = min(i0 + chunk, len(ends))
        TSc, phc, Qc = an.composite(starts[i0:i1], lengths[i0:i1])
        TSf, phf = TSc[:, rs[:, None], cs[None, :]], phc[:, an.e_sl]  # the filter's part: T[e, e]
        for i in range(i0, i1):
            j = int(ends[i])
            an.split_apply(C, TSc[i - i0], phc[i - i0], sup=an.stack_sup)
            for src, Qs in enumerate(Qc[:-1]):
                C[src][ix[src]] += Qs[i - i0]
            an.split_apply(P, TSf[i - i0], phf[i - i0], sdl, cdl)
            P += Qc[-1][i - i0]
            if mean is not None:
                ms = TSc[i - i0] @ mean[an.cd]
                mean = mean * phc[i - i0]
                mean[an.sd] = ms
            for rm in an.resets.get(j, ()):
                C, mean, P = an.reset(C, mean, P, rm)
            if j in an.batches:
                P, mean = _epoch_update(an, C, mean, P, j)
                n_upd += len(an.batches[j].b)
            C, mean, P = _end_of_step(an, prep, j, C, mean, P, record, stack=False)
            tick += int(lengths[i])
            if progress is not None and (tick >= 25 or j == n_steps):
                progress(tick)
                tick = 0
    return n_upd, C, mean, P


def _run(problem, sources, progress, reduce, batched=True) -> CovarianceResult:
    t_start = _time.perf_counter()
    prep = problem if isinstance(problem, Prepared) else prepare(problem)
    t_prep = _time.perf_counter() - t_start
    p = prep.problem
    an = _Analysis(prep, sources, reduce, batched)
    t_setup = _time.perf_counter() - t_start - t_prep
    n_f, S = an.n_f, an.S
    e_sl = an.e_sl
    n_out = len(prep.out_steps)
    nq = 0 if prep.M_f is None else prep.M_f.shape[1]
    var = np.zeros((S, n_out, n_f))
    qvar = np.zeros((S, n_out, nq))
    mean_e = np.zeros((n_out, n_f))
    mean_q = np.zeros((n_out, nq))
    sig_f = np.zeros((n_out, n_f))
    qsig_f = np.zeros((n_out, nq))
    # Output maps over [x_t(N); e]: q = M_f x_hat - M_t x_t = M_f e - (M_t - M_f S) x_t.
    qmaps = []
    if nq:
        for i in range(n_out):
            Mf, Mt = prep.M_f[i], prep.M_t[i]
            L = np.array(Mt, float, copy=True)
            L[:, an.map] -= Mf
            Q = np.concatenate([-L[:, an.N], Mf], axis=1)
            nz = np.flatnonzero(np.any(Q != 0, axis=0))
            qmaps.append((Q[:, nz], nz))

    C = an.initial()
    mean = None  # the mean of y stays exactly zero until a residual at the nominal is not (b != 0)
    P = np.asarray(prep.P0_filt, np.float64).copy()

    def record(i, C, mean, P):
        var[:, i] = np.diagonal(C[:, e_sl, e_sl], axis1=1, axis2=2)
        if mean is not None:
            mean_e[i] = mean[e_sl]
        sig_f[i] = np.sqrt(np.clip(np.diag(P), 0.0, None))
        if nq:
            Q, nz = qmaps[i]
            qvar[:, i] = np.sum(np.matmul(Q, C[:, nz[:, None], nz[None, :]]) * Q, axis=-1)
            if mean is not None:
                mean_q[i] = Q @ mean[nz]
            Mf = prep.M_f[i]
            qsig_f[i] = np.sqrt(np.clip(np.sum((Mf @ P) * Mf, axis=1), 0.0, None))

    slots = p.measurements
    R_t = [float(s.R_truth) for s in slots]
    R_f = [float(s.R_filter) for s in slots]
    n_upd = 0
    record(0, C, mean, P)
    tick = 0
    if batched:
        n_upd, C, mean, P = _run_intervals(an, prep, C, mean, P, record, progress)
    for j in range(1, prep.n_steps + 1) if not batched else ():
        C, mean = an.propagate(C, j - 1, mean)
        P = an.propagate_filter(P, j - 1)
        for rm in an.resets.get(j, ()):
            C, mean, P = an.reset(C, mean, P, rm)
        for up in an.step_updates(j):
            m = up.slot
            # filter gain and Joseph update (eqs. 2.14-2.16, as enrs.engine.kalman), rank 2
            u_f = P[:, up.hz] @ up.h
            s_f = float(u_f[up.hz] @ up.h) + R_f[m]
            k = u_f / s_f
            P += np.stack([-k, k * s_f - u_f], axis=1) @ np.stack([u_f, k])
            # joint covariance: C + K u^T + u K^T + (a^T C a + R_t) K K^T, u = C a, K = [0; k; 0],
            # as the symmetric rank-2 update C + K v^T + v K^T with v = u + (g/2) K
            mean = _stack_update(an, C, mean, up, k, an.r_of[m], R_t[m])
            n_upd += 1
        C, mean, P = _end_of_step(an, prep, j, C, mean, P, record)
        tick += 1
        if progress is not None and (tick == 25 or j == prep.n_steps):
            progress(tick)
            tick = 0
    tot = var.sum(axis=0)
    qtot = qvar.sum(axis=0)
    if sources is not None:  # back to the sources' order; inert sources: exactly zero parts
        full = np.zeros((len(an.sources),) + var.shape[1:])
        full[an.active] = var
        var = full
        full = np.zeros((len(an.sources),) + qvar.shape[1:])
        full[an.active] = qvar
        qvar = full
    arrays = {
        "mean_error": mean_e, "sigma_true": np.sqrt(np.clip(tot, 0.0, None)), "sigma_filter": sig_f,
        "q_mean_error": mean_q, "q_sigma_true": np.sqrt(np.clip(qtot, 0.0, None)), "q_sigma_filter": qsig_f,
    }
    budget = sources is not None
    if budget:
        arrays["var_budget"] = var
        arrays["q_var_budget"] = qvar
    return CovarianceResult(
        problem_name=p.name, times=prep.out_times.copy(), state_names=tuple(p.filt.states.names),
        output_names=tuple(prep.output_names), arrays=arrays, seconds=_time.perf_counter() - t_start,
        n_updates=n_upd,
        source_names=tuple(s.name for s in an.sources) if budget else (),
        source_kinds=tuple(s.kind for s in an.sources) if budget else (),
        info={"prepare_seconds": t_prep, "setup_seconds": t_setup, "n_joint": an.n, "n_truth": an.n_t,
              "n_truth_kept": an.n_x, "n_filter": n_f, "n_sources": S if budget else 0,
              "jacobian_rel_diff": an.jac_diff, "n_exact_jacobians": an.n_exact, "dt": float(p.dt),
              "filter_precision": p.precision, "precision": "float64",
              "min_variance": float(min(tot.min(initial=0.0), qtot.min(initial=0.0)))},
    )
