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

Scalar update (eqs. 2.14-2.16 with H at the nominal), for a measurement with truth
``z = h_t(x_t, x_t(t_prev)) + v``, ``E[v^2] = R_t``, and filter prediction ``z_hat = h_f(x_hat)``::

    r = z - z_hat ~= b + a^T y + v,   a = [H_t + H_p - S^T H_f ; -H_f ; -H_p (in d_m)],
    b = h_t(0, 0) - h_f(0)            (zero except for the "mixed" delta-range model)
    k = P h_f / (h_f^T P h_f + R_f),  P+ = (I - k h_f^T) P (I - k h_f^T)^T + R_f k k^T (Joseph)
    e+ = e + k r   =>   C+ = C + K u^T + u K^T + (a^T C a + R_t) K K^T,  u = C a, K = [0; k; 0]

``H_t``, ``H_p`` are the Jacobians of ``synthesize`` at zero with respect to the current and the
previous truth state: the engine knows the measurement only through its contract, so they are
taken by central differences (step 1e-4 of each state's current truth sigma: the functions are
range or range-rate differences over ranges >= 1e4 ft, so the truncation error is ~1e-9
relative and round-off ~1e-12; where truth and filter use the same function the result is
checked against ``predict``'s exact H, see ``info["jacobian_rel_diff"]``).

The mean of ``y`` (zero unless ``b != 0``) is propagated by the same maps.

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

import math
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
        attrs.update({k: v for k, v in self.info.items() if isinstance(v, (int, float, str))})
        return xr.Dataset(data, coords=coords, attrs=attrs)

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
@dataclass
class _Noise:
    """One additive covariance input Gamma Q Gamma^T on joint indices ``ext``."""

    source: int
    ext: np.ndarray  # joint indices
    src: np.ndarray  # positions into the support of Q
    sign2: np.ndarray  # outer product of the signs
    get: Callable[[int], np.ndarray]  # step -> Q on the support (len(sup), len(sup))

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


class _Analysis:
    """The joint system of one Prepared problem (and optionally a source partition)."""

    def __init__(self, prep: Prepared, sources: Sequence[Source] | None, reduce_delayed: bool = True):
        p = prep.problem
        self.prep = prep
        n_t, n_f = prep.n_t, prep.n_f
        self.n_t, self.n_f = n_t, n_f
        self.map = np.asarray(prep.map, int)
        self.finv = np.full(n_t, -1, int)
        self.finv[self.map] = np.arange(n_f)
        self.P0t = prep.sqrtP0_truth @ prep.sqrtP0_truth.T
        self.delayed = [m for m, s in enumerate(p.measurements)
                        if bool(getattr(s.meas, "needs_previous", False))]
        # Delayed states: d_m over the truth states the previous-epoch Jacobian touches (U_m).
        self.d_sup: dict[int, np.ndarray] = {}
        self.d_pos: dict[int, np.ndarray] = {}
        self.d_off: dict[int, int] = {}
        off = n_t + n_f
        for m in self.delayed:
            U = self._probe_previous(m) if reduce_delayed else np.arange(n_t)
            self.d_sup[m] = U
            pos = np.full(n_t, -1, int)
            pos[U] = np.arange(len(U))
            self.d_pos[m] = pos
            self.d_off[m] = off
            off += len(U)
        self.d_out = {m: np.flatnonzero(self.d_pos[m] < 0) for m in self.delayed}
        self.n = off
        self.e_sl = slice(n_t, n_t + n_f)
        # Truth blocks: (slice, phi, sqrt Qd, varying, diag); filter blocks in float64.
        self.tblocks = prep.truth_disc
        self.fblocks = [(b.sl, np.asarray(b.phi, np.float64), np.asarray(b.q, np.float64), b.varying, b.diag)
                        for b in prep.filt_disc]
        self._pair_blocks()
        self._resolve_sources(sources)
        self._build_noise()
        self._build_resets()
        self._compress()

    # --- structure --------------------------------------------------------
    def _probe_previous(self, m: int) -> np.ndarray:
        """Truth states on which slot m's synthesized measurement depends through the previous epoch.

        The union over every scheduled epoch and channel of the non-zero columns of the
        previous-epoch Jacobian (at unit-sigma steps); the run checks every Jacobian against it.
        """
        prep = self.prep
        meas = prep.problem.measurements[m].meas
        sig = np.sqrt(np.clip(np.diag(self.P0t), 0.0, None))
        jac = _Jacobian(self.n_t, True)
        used = np.zeros(self.n_t, bool)
        first = True
        for j in sorted(prep.schedule):
            for ep in prep.schedule[j]:
                if ep.slot != m:
                    continue
                if first:  # the first epoch has no previous one (never processed)
                    first = False
                    continue
                for ch in ep.channels:
                    _, _, Hp = jac(meas, ep.k, ch, sig, sig)
                    used |= Hp != 0
        return np.flatnonzero(used)

    def _pair_blocks(self) -> None:
        """D = Phi_f S - S Phi_t per filter block, against the truth block holding its states."""
        self.dterms = []  # (e rows (global), truth slice, constant D or None, filter block, truth block)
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
            rows = np.arange(fsl.start, fsl.stop) + self.n_t
            if not varying:
                D, tsl = self._dmatrix(fi, tb, 0)
                if not D.any():
                    continue
                self.dterms.append((rows, tsl, D, fi, tb))
            else:
                tsl = self.tblocks[tb].sl if tb >= 0 else slice(0, self.n_t)
                self.dterms.append((rows, tsl, None, fi, tb))

    def _dmatrix(self, fi: int, tb: int, j: int) -> tuple[np.ndarray, slice]:
        fsl, fphi, _q, fvar, fdiag = self.fblocks[fi]
        phi_f = fphi[j] if fvar else fphi
        if fdiag:
            phi_f = np.diag(np.diagonal(phi_f))
        tix = self.map[fsl]
        if tb >= 0:
            b = self.tblocks[tb]
            phi_t, _ = b.at(j)
            tsl = b.sl
            loc = tix - tsl.start
        else:
            phi_t = np.zeros((self.n_t, self.n_t))
            for b in self.tblocks:
                ph, _ = b.at(j)
                phi_t[b.sl, b.sl] = ph
            tsl = slice(0, self.n_t)
            loc = tix
        D = np.zeros((len(tix), tsl.stop - tsl.start))
        D[:, loc] = phi_f
        D -= phi_t[loc, :]
        return D, tsl

    def _ext(self, sup: np.ndarray, with_d: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint indices, support positions and sign products of Gamma for truth indices ``sup``."""
        sup = np.asarray(sup, int)
        pos = np.arange(len(sup))
        inf = self.finv[sup] >= 0
        ext = [sup, self.n_t + self.finv[sup[inf]]]
        src = [pos, pos[inf]]
        sgn = [np.ones(len(sup)), -np.ones(int(inf.sum()))]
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
        p = self.prep.problem
        names = p.truth.states.names
        if sources is None:
            self.total = True
            self.sources = (Source("total", "P0", ("*",)),)
            self.S = 1
            self.p0_groups = [np.arange(self.n_t)]
            self.q_groups = [np.arange(self.n_t)]
            self.p0_of = np.zeros(self.n_t, int)
            self.q_of = np.zeros(self.n_t, int)
            self.r_of = [0] * len(p.measurements)
            self.q_source = [0]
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
        self.q_source = sorted({int(v) for v in q_of if v >= 0})
        self.p0_groups = [np.flatnonzero(p0_of == s) for s in range(self.S)]
        self.q_groups = [np.flatnonzero(q_of == s) for s in range(self.S)]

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
            for s in sorted({int(v) for v in loc_of[noisy]}):
                g = noisy[loc_of[noisy] == s]
                if b.diag:
                    self._add_noise(s, gidx[g], self._sqrt_getter(b, g))
                else:
                    sup = _reach(Fs, g)
                    self._add_noise(s, gidx[sup], self._group_qd(block, b, g, sup, nb))

    def _steps(self):
        """Trajectory samples of the problem's steps on the discretization grid, and the stride."""
        prep = self.prep
        traj = prep.problem.traj
        dt = float(prep.problem.dt)
        ks_all = step_indices(traj, dt)
        first = int(np.searchsorted(ks_all, int(prep.k_grid[0])))
        stride = int(round(dt / float(getattr(traj, "dt", traj.t[1] - traj.t[0]))))
        return ks_all[first:first + prep.n_steps], stride

    def _structure(self, block, b) -> tuple[np.ndarray, np.ndarray]:
        """Where F and Qc of a block are non-zero over the problem's steps (as held by prepare)."""
        traj = self.prep.problem.traj
        k0 = int(self.prep.k_grid[0])
        if not b.varying:
            return (np.asarray(block.F(traj, k0)) != 0), (np.asarray(block.Qc(traj, k0)) != 0)
        ks, stride = self._steps()
        nb = b.sl.stop - b.sl.start
        Fs = np.zeros((nb, nb), bool)
        Qs = np.zeros((nb, nb), bool)
        for c in range(0, len(ks), _CHUNK):
            Fm, Qm = _step_means(block, traj, ks[c:c + _CHUNK], stride)
            Fs |= np.any(Fm != 0, axis=0)
            Qs |= np.any(np.asarray(Qm) != 0, axis=0)
        return Fs, Qs

    def _add_noise(self, s: int, sup: np.ndarray, get) -> None:
        ext, src, sign2 = self._ext(sup)
        self.noise.append(_Noise(s, ext, src, sign2, get))

    @staticmethod
    def _sqrt_getter(b, rows: np.ndarray):
        if b.diag:
            if b.varying:
                return lambda j: np.diag(np.diagonal(b.q[j])[rows] ** 2)
            q = np.diag(np.diagonal(b.q)[rows] ** 2)
            return lambda j: q
        if b.varying:
            def get(j):
                s = b.q[j][rows]
                return s @ s.T
            return get
        s = b.q[rows]
        q = s @ s.T
        return lambda j: q

    def _group_qd(self, block, b, g: np.ndarray, sup: np.ndarray, nb: int):
        """Step -> Qd of the block's Qc restricted to local states ``g``, on the states ``sup`` it reaches.

        Qd = int_0^dt Phi(s) Qc Phi(s)^T ds (van Loan 1978) is linear in Qc, so the groups' Qd add
        up to the block's. The noise of g reaches only ``sup``, the states connected to g through
        F: the other rows of Phi(s)[:, g] are zero, so van Loan on that sub-system is exact. F and
        Qc are held over a step as :func:`enrs.engine.prepare.prepare` holds them (constant, or
        the trapezoidal step mean of :func:`enrs.engine.discretize.discretize_along`).
        """
        traj = self.prep.problem.traj
        dt = float(self.prep.problem.dt)
        k0 = int(self.prep.k_grid[0])
        mask = np.zeros(nb, bool)
        mask[g] = True
        mask2 = np.outer(mask, mask)[np.ix_(sup, sup)]
        if not b.varying:
            F0 = np.asarray(block.F(traj, k0), float)[np.ix_(sup, sup)]
            Qc = np.asarray(block.Qc(traj, k0), float)[np.ix_(sup, sup)] * mask2
            _, qd = van_loan(F0, Qc, dt)
            return lambda j, q=qd: q
        ks, stride = self._steps()
        chunks = []
        for c in range(0, len(ks), _CHUNK):
            Fm, Qm = _step_means(block, traj, ks[c:c + _CHUNK], stride)
            Fm = np.ascontiguousarray(Fm[:, sup[:, None], sup[None, :]])
            Qm = np.ascontiguousarray(np.asarray(Qm)[:, sup[:, None], sup[None, :]] * mask2)
            chunks.append(van_loan_batch(Fm, Qm, dt)[1])
        stack = np.concatenate(chunks)
        return lambda j: stack[j]

    # --- resets ------------------------------------------------------------
    def _build_resets(self) -> None:
        self.resets: dict[int, list[_ResetMap]] = {}
        n, n_t = self.n, self.n_t
        for j, lst in self.prep.resets.items():
            for rs in lst:
                Ti = np.asarray(rs.truth_idx, int)
                Fi = set(int(i) for i in rs.filt_idx)
                pos = {int(t): q for q, t in enumerate(Ti)}
                rows: dict[int, tuple[list, list]] = {}

                def row(idx, a_terms, b_terms, rows=rows):
                    rows[idx] = (a_terms, b_terms)

                for t in Ti:  # x_t' = z
                    row(int(t), [], [(pos[int(t)], 1.0)])
                for i in range(self.n_f):  # e' = x_hat' - x_t'[map]
                    t = int(self.map[i])
                    ei = n_t + i
                    reset_f, reset_t = i in Fi, t in pos
                    if not (reset_f or reset_t):
                        continue
                    # x_hat = e + x_t[map]; x_hat' = 0 if reset_f else x_hat
                    a_terms = [] if reset_f else [(ei, 1.0), (t, 1.0)]
                    if reset_t:
                        b_terms = [(pos[t], -1.0)]
                    else:
                        a_terms = a_terms + [(t, -1.0)]
                        b_terms = []
                    row(ei, a_terms, b_terms)
                for m in self.delayed:  # d' = d + x_t' - x_t (on U_m)
                    for t in Ti:
                        if self.d_pos[m][int(t)] < 0:
                            continue
                        di = self.d_off[m] + int(self.d_pos[m][int(t)])
                        row(di, [(di, 1.0), (int(t), -1.0)], [(pos[int(t)], 1.0)])
                idx = np.array(sorted(rows), int)
                A = np.zeros((len(idx), n))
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
        """Propagate only the sources with an input (P0, Qd, R or a redraw); the others stay zero."""
        live = set(self.p0_source) | {nz.source for nz in self.noise} | set(self.r_of)
        for lst in self.resets.values():
            for rm in lst:
                live |= {s for s in range(self.S) if rm.P0[s].any()}
        self.active = np.array(sorted(live), int)
        if len(self.active) == self.S:
            return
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
            self._ops = [op for op in self._block_ops(0, varying=False)]
        return self._ops + self._block_ops(j, varying=True)

    def _block_ops(self, j: int, varying: bool) -> list:
        n_t = self.n_t
        ops = []
        for b in self.tblocks:
            if b.varying != varying:
                continue
            phi, _ = b.at(j)
            ops.append((b.sl, b.sl, np.diagonal(phi) if b.diag else phi, "set_diag" if b.diag else "set"))
        for fsl, fphi, _q, fvar, fdiag in self.fblocks:
            if fvar != varying:
                continue
            phi = fphi[j] if fvar else fphi
            rs = slice(n_t + fsl.start, n_t + fsl.stop)
            ops.append((rs, rs, np.diagonal(phi) if fdiag else phi, "set_diag" if fdiag else "set"))
        for m in self.delayed:  # d' = d + (Phi_t - I)[U, :] x_t
            o, U, pos = self.d_off[m], self.d_sup[m], self.d_pos[m]
            if not varying and len(U):
                ops.append((slice(o, o + len(U)), slice(o, o + len(U)), None, "copy"))
            for b in self.tblocks:
                if b.varying != varying:
                    continue
                Ub = U[(U >= b.sl.start) & (U < b.sl.stop)]
                if not len(Ub):
                    continue
                phi, _ = b.at(j)
                dsb = slice(o + int(pos[Ub[0]]), o + int(pos[Ub[-1]]) + 1)
                loc = Ub - b.sl.start
                if b.diag:
                    ops.append((dsb, Ub, np.diagonal(phi)[loc] - 1.0, "add_diag"))
                else:
                    M = phi[loc, :].copy()
                    M[np.arange(len(loc)), loc] -= 1.0
                    ops.append((dsb, b.sl, M, "add"))
        # D terms last: they add to rows the "set" operations above have written
        for rows_e, tsl, D, fi, tb in self.dterms:
            if (D is None) != varying:
                continue
            if D is None:
                D, _ = self._dmatrix(fi, tb, j)
                if not D.any():
                    continue
            ops.append((rows_e, tsl, D, "add"))
        return ops

    @staticmethod
    def rows(X: np.ndarray, ops: list) -> np.ndarray:
        """T X for X (S, n, m): the block operations of :meth:`step_ops` applied to the rows."""
        W = np.empty_like(X)
        for out, inp, M, mode in ops:
            if mode == "set":
                W[:, out] = np.matmul(M, X[:, inp])
            elif mode == "set_diag":
                W[:, out] = M[:, None] * X[:, inp]
            elif mode == "add":
                W[:, out] += np.matmul(M, X[:, inp])
            elif mode == "add_diag":
                W[:, out] += M[:, None] * X[:, inp]
            else:
                W[:, out] = X[:, inp]
        return W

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

    def reset(self, C: np.ndarray, mean: np.ndarray, P: np.ndarray, rm: _ResetMap) -> tuple:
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

    The step of state i is :data:`JACOBIAN_STEP` times its current truth sigma (1 where that is
    0: such a state carries no covariance, so its column does not matter). One call of
    ``synthesize`` evaluates every perturbation as a batch of "runs" (rows): +h_i, -h_i for each
    state, then the nominal.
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


def run_covariance_analysis(problem: Problem | Prepared, sources: Sequence[Source] | None = None,
                            progress: Callable[[int], None] | None = None,
                            reduce_delayed: bool = True) -> CovarianceResult:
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
    reduce_delayed : bool
        Carry the delayed state d_m only over the truth states its measurement's previous-epoch
        Jacobian touches (probed over the schedule, checked at every update). False carries all
        n_t (same result, slower; for tests).

    Returns
    -------
    CovarianceResult
    """
    with blas_threads(1):
        return _run(problem, sources, progress, reduce_delayed)


def _run(problem, sources, progress, reduce_delayed) -> CovarianceResult:
    t_start = _time.perf_counter()
    prep = problem if isinstance(problem, Prepared) else prepare(problem)
    t_prep = _time.perf_counter() - t_start
    p = prep.problem
    an = _Analysis(prep, sources, reduce_delayed)
    n_t, n_f, S = an.n_t, an.n_f, an.S
    e_sl = an.e_sl
    n_out = len(prep.out_steps)
    nq = 0 if prep.M_f is None else prep.M_f.shape[1]
    var = np.zeros((S, n_out, n_f))
    qvar = np.zeros((S, n_out, nq))
    mean_e = np.zeros((n_out, n_f))
    mean_q = np.zeros((n_out, nq))
    sig_f = np.zeros((n_out, n_f))
    qsig_f = np.zeros((n_out, nq))
    # Output maps over [x_t; e]: q = M_f x_hat - M_t x_t = M_f e - (M_t - M_f S) x_t.
    qmaps = []
    if nq:
        for i in range(n_out):
            Mf, Mt = prep.M_f[i], prep.M_t[i]
            L = np.array(Mt, float, copy=True)
            L[:, an.map] -= Mf
            Q = np.concatenate([-L, Mf], axis=1)
            nz = np.flatnonzero(np.any(Q != 0, axis=0))
            qmaps.append((Q[:, nz], nz))

    C = an.initial()
    mean = None  # the mean of y stays exactly zero until a residual at the nominal is not (b != 0)
    P = np.asarray(prep.P0_filt, np.float64).copy()

    def record(i):
        Cee = C[:, e_sl, e_sl]
        var[:, i] = np.diagonal(Cee, axis1=1, axis2=2)
        if mean is not None:
            mean_e[i] = mean[e_sl]
        sig_f[i] = np.sqrt(np.clip(np.diag(P), 0.0, None))
        if nq:
            Q, nz = qmaps[i]
            Csub = C[:, nz[:, None], nz[None, :]]
            qvar[:, i] = np.einsum("qa,sab,qb->sq", Q, Csub, Q)
            if mean is not None:
                mean_q[i] = Q @ mean[nz]
            Mf = prep.M_f[i]
            qsig_f[i] = np.sqrt(np.clip(np.einsum("qa,ab,qb->q", Mf, P, Mf), 0.0, None))

    meas_slots = p.measurements
    R_t = [float(s.R_truth) for s in meas_slots]
    R_f = [float(s.R_filter) for s in meas_slots]
    needs_prev = [m in an.d_off for m in range(len(meas_slots))]
    has_prev = [False] * len(meas_slots)
    prev_chans: list[set] = [set() for _ in meas_slots]
    stale: list[set] = [set() for _ in meas_slots]
    jac = [_Jacobian(n_t, needs_prev[m]) for m in range(len(meas_slots))]
    # A residual at the nominal below 1e-9 of the measurement noise sigma is round-off (the
    # range-rate's S/|d| - d.w/|d| at zero is ~1e-13 ft/s), not a bias: the mean stays zero.
    b_tol = [1e-9 * math.sqrt(r) for r in R_t]
    jac_diff = 0.0
    n_upd = 0
    record(0)
    tick = 0
    for j in range(1, prep.n_steps + 1):
        C, mean = an.propagate(C, j - 1, mean)
        P = an.propagate_filter(P, j - 1)
        for rm in an.resets.get(j, ()):
            C, mean, P = an.reset(C, mean, P, rm)
        for rs in prep.resets.get(j, ()):
            for m in range(len(meas_slots)):
                stale[m].add(rs.channel)
        epochs = prep.schedule.get(j)
        if epochs:
            for ep in epochs:
                m = ep.slot
                meas = meas_slots[m].meas
                for ch in ep.channels:
                    if needs_prev[m] and (not has_prev[m] or ch not in prev_chans[m] or ch in stale[m]):
                        continue  # as simulate_block: a delayed measurement needs this channel before
                    diag = np.einsum("sii->i", C)  # total variances (summed over the sources)
                    dtt = np.clip(diag[:n_t], 0.0, None)
                    if needs_prev[m]:
                        o, U = an.d_off[m], an.d_sup[m]
                        # variance of x_t(prev) = x_t - d on U (elsewhere x_t's scales the step)
                        dpp = dtt.copy()
                        dpp[U] += diag[o:o + len(U)] - 2.0 * np.einsum("sii->i", C[:, U, o:o + len(U)])
                        z0, Ht, Hp = jac[m](meas, ep.k, ch, np.sqrt(dtt), np.sqrt(np.maximum(dpp, dtt)))
                        if np.any(Hp[an.d_out[m]] != 0):
                            raise RuntimeError(f"{meas.name}: the previous-epoch Jacobian left the probed "
                                               "support (a state outside the delayed block)")
                        xf_prev = np.zeros((1, n_f))
                    else:
                        z0, Ht, Hp = jac[m](meas, ep.k, ch, np.sqrt(dtt), None)
                        xf_prev = np.zeros((1, n_f)) if has_prev[m] else None
                    zh, Hf = meas.predict(ep.k, ch, np.zeros((1, n_f)), xf_prev)
                    Hf = np.asarray(Hf, np.float64).reshape(-1)
                    b = float(z0 - float(np.asarray(zh, np.float64).reshape(-1)[0]))
                    if abs(b) <= b_tol[m]:
                        b = 0.0
                    if not needs_prev[m] and n_upd % 16 == 0:
                        # central differences vs predict's exact H, weighted by the truth sigmas:
                        # the error of each column's contribution to the measurement's sigma
                        w = np.sqrt(dtt[an.map])
                        scale = float(np.sqrt(np.sum((Hf * w) ** 2)))
                        if scale > 0:
                            jac_diff = max(jac_diff, float(np.max(np.abs(Ht[an.map] - Hf) * w)) / scale)
                    # a over the joint coordinates [x_t; e; d_m]
                    a = np.zeros(an.n)
                    a[:n_t] = Ht if Hp is None else Ht + Hp
                    a[an.map] -= Hf
                    a[e_sl] = -Hf
                    if Hp is not None:
                        a[an.d_off[m]:an.d_off[m] + len(an.d_sup[m])] = -Hp[an.d_sup[m]]
                    nz = np.flatnonzero(a)
                    an_nz = a[nz]
                    # filter gain and Joseph update (eqs. 2.14-2.16, as enrs.engine.kalman)
                    fz = np.flatnonzero(Hf)
                    u_f = P[:, fz] @ Hf[fz]
                    s_f = float(u_f[fz] @ Hf[fz]) + R_f[m]
                    k = u_f / s_f
                    P = P - np.outer(k, u_f) + np.outer(k * s_f - u_f, k)
                    # joint covariance: C+ = C + K u^T + u K^T + (a^T C a + R_t) K K^T
                    # as a symmetric rank-2 update: C + K v^T + v K^T, v = u + (g/2) K
                    if S == 1:
                        C0 = C[0]
                        u = C0[:, nz] @ an_nz
                        g = float(u[nz] @ an_nz) + R_t[m]
                        u[e_sl] += (0.5 * g) * k
                        C0[e_sl] += np.outer(k, u)
                        C0[:, e_sl] += np.outer(u, k)
                    else:
                        u = np.matmul(C[:, :, nz], an_nz)  # (S, n)
                        g = u[:, nz] @ an_nz  # (S,)
                        g[an.r_of[m]] += R_t[m]
                        u[:, e_sl] += (0.5 * g)[:, None] * k[None, :]
                        C[:, e_sl, :] += k[None, :, None] * u[:, None, :]
                        C[:, :, e_sl] += u[:, :, None] * k[None, None, :]
                    if b != 0.0 and mean is None:
                        mean = np.zeros(an.n)
                    if mean is not None:
                        mean[e_sl] += k * (b + float(an_nz @ mean[nz]))
                    n_upd += 1
            P = 0.5 * (P + P.T)
            C = 0.5 * (C + np.swapaxes(C, 1, 2))
            for ep in epochs:
                m = ep.slot
                if needs_prev[m]:
                    ds = slice(an.d_off[m], an.d_off[m] + len(an.d_sup[m]))
                    C[:, ds, :] = 0.0
                    C[:, :, ds] = 0.0
                    if mean is not None:
                        mean[ds] = 0.0
                has_prev[m] = True
                prev_chans[m] = set(ep.channels)
                stale[m] = set()
        i = prep.out_index.get(j)
        if i is not None:
            record(i)
        tick += 1
        if progress is not None and (tick == 25 or j == prep.n_steps):
            progress(tick)
            tick = 0
    tot = var.sum(axis=0)
    qtot = qvar.sum(axis=0)
    if sources is not None and S < len(an.sources):  # inert sources: exactly zero parts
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
        info={"prepare_seconds": t_prep, "n_joint": an.n, "n_truth": n_t, "n_filter": n_f,
              "n_sources": S if budget else 0, "jacobian_rel_diff": jac_diff, "dt": float(p.dt),
              "filter_precision": p.precision, "precision": "float64",
              "min_variance": float(min(tot.min(initial=0.0), qtot.min(initial=0.0)))},
    )

