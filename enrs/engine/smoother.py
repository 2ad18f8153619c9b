"""Fixed-interval smoothing of the Monte Carlo runs: the Rauch-Tung-Striebel smoother, in adjoint form.

The ENRS is a post-processing reference: every measurement of the flight is available when the
reference trajectory is computed, so the estimate at time t_j may use the measurements after t_j
too. The fixed-interval smoother of Rauch, Tung and Striebel (1965) gives that estimate from the
forward (Kalman) filter's estimates and covariances and the model's transition matrices; this
module runs it backward over each Monte Carlo run of :func:`enrs.engine.simulate.simulate_block`
and records the smoothed error statistics the way the Monte Carlo records the filter's.

The recursion
-------------
The RTS recursion (Maybeck vol. 2, eqs. 8-11 to 8-14; Brown and Hwang sec. 6.2) is

    A_j      = P(t_j+) Phi_j^T P(t_j+1-)^-1
    x_s(t_j) = x(t_j+) + A_j [x_s(t_j+1) - x(t_j+1-)]
    P_s(t_j) = P(t_j+) + A_j [P_s(t_j+1) - P(t_j+1-)] A_j^T

It inverts the filter's prior covariance P(t_j+1-) at every step, and that matrix is singular
here whenever a filter state has no variance at all: the two level accelerometer misalignments
sigma_1, sigma_2 of the 41-state INS (initial sigma 0, no noise: docs/notes/ins.md), or a state of
a reduced model held exactly. The same smoothed estimate and covariance follow, without any
inverse, from the adjoint (modified Bryson-Frazier) form of the recursion (Bierman 1977, *Factorization
Methods for Discrete Sequential Estimation*, ch. X; Maybeck vol. 2 sec. 8.4): with the adjoint
lambda and its covariance Lambda, zero at the final time, going backward

* through a scalar update with row h, residual nu = z - z_hat, residual variance
  s = h^T P(-) h + R and gain k = P(-) h / s (eqs. 2.14-2.16):
  ``lambda <- lambda - h (k^T lambda + nu / s)`` and
  ``Lambda <- (I - k h^T)^T Lambda (I - k h^T) + h h^T / s``;
* through a propagation step: ``lambda <- Phi_j^T lambda``, ``Lambda <- Phi_j^T Lambda Phi_j``;

and at a stored time, after that time's updates,

    x_s(t_j) = x(t_j+) - P(t_j+) lambda(t_j)
    P_s(t_j) = P(t_j+) - P(t_j+) Lambda(t_j) P(t_j+)

(``tests/test_smoother.py`` checks it against the textbook RTS recursion above and against the
batch minimum-variance solution of the stacked linear problem). In this error-state, open-loop
filter the dynamics are linear; the measurement rows h are the EKF's, linearized at the forward
filter's estimate before each scalar update (eq. 2.17), so this is the extended RTS smoother
about the forward trajectory.

Resets (SV changes)
-------------------
A reset at step j redraws the truth of the reset states and sets the filter's estimate of them
to 0 and their rows and columns of P to their initial covariance (``Prepared.resets``). For the
smoother this is a break in the dynamics: over that step the reset states follow
x_R(t_j) = w_R with w_R ~ N(0, P0_R) independent of the past, i.e. Phi_j with the rows R zeroed.
Backward, the adjoint of the reset states is cut before the propagation step
(lambda_R = 0, Lambda_R. = Lambda_.R = 0), so no measurement after the change reaches the
reset states before it, and nothing about the new satellite flows back to the old one.

What is stored, and memory
--------------------------
The forward pass (:class:`ForwardStore`, the ``hook`` of ``simulate_block``) keeps, per run:
the gain k (n_f) the filter applied, the nonzero entries of h, the residual and its variance of
every scalar update, and the full P(t_j+) at the stored (output) times only. The transitions are
the forward propagation's own composites between the steps where the filter is looked at
(:class:`~enrs.engine.kalman.PropagationPlan`, shared by all runs). Nothing of size
(steps x n x n) is kept: for 48-ENRS over 2 hours (3600 steps of 2 s, 721 stored times) P at the
stored times is one fifth of what P(t_j+) at every step would be, and the backward pass needs no
P(t_j-) at all. Runs are processed in blocks of at most ``block_runs`` (default: the fewest
blocks of even size that fit in ``max_block_bytes``), so the peak memory is set by the block,
not by the number of runs (:func:`store_bytes_per_run`).

Speed
-----
Everything runs in the forward propagation's internal state order (dense rows first): the
store takes the update's gain and P as the forward pass holds them (no reordered copies), and the
backward step ``Phi_c^T Lambda Phi_c`` over an interval uses the composite's structure (a few
dense rows, the rest diagonal: :func:`_back_propagate`), so its products cover g rows instead of
the whole INS block. The scalar updates go backward through a compiled kernel
(:func:`_back_update_kernel`, numba; the numpy form :func:`_back_update` with
``ENRS_COMPILED=0``). Both keep Lambda exactly symmetric, so no symmetrization per step is
needed. 25 runs of 48-ENRS over 2 h went from 20 s to 5.3 s (the forward Monte Carlo: 2.05 s),
10 runs of 128-NRS from 23 s to 10.5 s (2-core machine, 2026-12-25; ``benchmarks/bench_engine.py
--only --smoother``); the smoothed numbers moved by round-off only
(tests/test_smoother.py), except where P(t_j+) holds a variance ~1e11 or more (the receiver
clock's first seconds, sigma 3e7 ft), where ``P - P Lambda P`` cancels catastrophically in any
form.

Determinism
-----------
As in the forward filter, every per-run quantity is computed per run (stacks of per-run matrix
products and elementwise operations): a run's smoothed numbers are bitwise the same alone, in
any block and with any number of workers.
"""

from __future__ import annotations

import math
import os
import time as _time
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from enrs.engine.kalman import nees
from enrs.engine.montecarlo import FilterHealthWarning, MonteCarloResult, filter_health, fork_map
from enrs.engine.parallel import check_workers
from enrs.engine.prepare import Prepared, prepare
from enrs.engine.problem import Problem
from enrs.engine.simulate import simulate_block
from enrs.engine.threads import blas_threads

__all__ = [
    "SMOOTHED_KEYS",
    "ForwardStore",
    "store_bytes_per_run",
    "backward_pass",
    "smooth_block",
    "run_smoothed_monte_carlo",
]

#: Smoothed arrays (run, time, ...) added to a Monte Carlo's arrays, and the forward array each
#: one parallels: the smoothed error x_s - x_true (eq. D.1 sign), the smoother's own sigma
#: sqrt(diag P_s), the output quantities' error and sigma sqrt(diag M P_s M^T), and the NEES.
SMOOTHED_KEYS = {
    "smoothed_error": "error",
    "smoothed_sigma": "sigma_filter",
    "smoothed_q_error": "q_error",
    "smoothed_q_sigma": "q_sigma_filter",
    "smoothed_nees": "nees",
}

#: Default memory budget of one block of runs (forward store plus backward state), bytes: the
#: thesis' 25 runs of 48-ENRS in one block (0.7 GB), 128-NRS's 10 runs in two. A block's Python
#: work is per step and per scalar update whatever its size, so fewer blocks are faster (25 runs of
#: 48-ENRS over 2 h: 7.6 s in three blocks of 256 MiB, 5.7 s in one; 2-core machine, 2026-12-25).
MAX_BLOCK_BYTES = 2**30


class ForwardStore:
    """What the backward pass needs from the forward filter of a block of runs (the ``hook``).

    Parameters
    ----------
    prep : Prepared
    B : int
        Number of runs in the block.

    Everything is kept in the forward propagation's internal state order
    (:class:`~enrs.engine.kalman.PropagationPlan`, ``prep.plan.prop``: internal position a holds
    state ``perm[a]``), the order the backward pass works in.

    Attributes
    ----------
    P_out : ndarray (B, n_out, n_f, n_f)
        P(t_j+) at the stored times (float64, internal order).
    steps : list of int
        Step j of each scalar update, in the forward order.
    nz, h, r, s, k : lists
        Per scalar update: the internal positions of the columns where h may be nonzero, h on
        them (B, m), the residual nu (B,), its variance s = h^T P h + R (B,) and the gain
        k = P h / s (B, n_f, internal order) that the update applied.
    """

    def __init__(self, prep: Prepared, B: int):
        self.prep = prep
        self.B = int(B)
        n = prep.n_f
        self.P_out = np.empty((self.B, len(prep.out_steps), n, n))
        self.steps: list[int] = []
        self.nz: list[np.ndarray] = []
        self.h: list[np.ndarray] = []
        self.r: list[np.ndarray] = []
        self.s: list[np.ndarray] = []
        self.k: list[np.ndarray] = []

    # --- the hook protocol of simulate_block ---------------------------------
    def step(self, j: int, x_hat: np.ndarray, P: np.ndarray) -> None:
        """After step ``j``'s propagation, resets and updates: keep P(t_j+) (internal order) at a
        stored time."""
        i = self.prep.out_index.get(j)
        if i is not None:
            self.P_out[:, i] = P  # cast to float64

    def scalar_update(self, j: int, pos: np.ndarray, h: np.ndarray, r: np.ndarray, s: np.ndarray,
                      k: np.ndarray) -> None:
        """After a scalar update at step ``j``: its row, residual, variance and gain (kept as float64).

        ``pos`` are the internal positions of the columns of ``h`` (B, m); ``k`` (B, n_f, internal
        order) is the gain the forward update applied: the filter's own, not a recomputation
        from P, so the smoother undoes exactly the updates the filter made.
        """
        self.steps.append(int(j))
        self.nz.append(np.asarray(pos, dtype=np.intp))
        self.h.append(np.array(h, dtype=np.float64))
        self.r.append(np.array(r, dtype=np.float64))
        self.s.append(np.array(s, dtype=np.float64))
        self.k.append(np.array(k, dtype=np.float64))  # a copy: k is the updater's buffer

    @property
    def nbytes(self) -> int:
        """Bytes held by the store's arrays."""
        return int(self.P_out.nbytes + sum(a.nbytes for lst in (self.nz, self.h, self.r, self.s, self.k)
                                           for a in lst))


def store_bytes_per_run(prep: Prepared) -> int:
    """Memory of one run in the forward store and the backward state, bytes (an upper estimate).

    P at the stored times (n_out n_f^2), per scalar update the gain, h on its nonzero columns
    (at most n_f), residual and variance, plus the backward pass's Lambda, its scratch copy and
    one P_s (3 n_f^2), all float64.
    """
    n = prep.n_f
    per_update = 8 * (n + n + 2) + 64
    return int(8 * len(prep.out_steps) * n * n + prep.n_updates * per_update + 3 * 8 * n * n)


def _back_propagate(lam: np.ndarray, Lam: np.ndarray, prop, i: int) -> None:
    """lambda <- Phi_c^T lambda, Lambda <- Phi_c^T Lambda Phi_c in place over interval ``i``.

    ``Phi_c`` is the composite transition of the forward propagation's interval ``i``
    (:class:`~enrs.engine.kalman.PropagationPlan`), in its internal order: the ``g`` dense rows
    S read the first ``c`` columns (``phi_S``, g x c), every other row is diagonal (``phi_D``).
    So ``Phi_c^T`` has dense rows only on the first c states: with d the diagonal of Phi_c off
    S (zero on S), the rows :c of the result are ``A^T (Lambda Phi_c)[S, :] + d (Lambda Phi_c)[:c, :]``
    (``A = phi_S``; products of g rows), the block beyond c is ``Lambda (.) d d^T`` elementwise,
    and the rest follows by symmetry. Lambda stays exactly symmetric (the assembly mirrors
    one triangle; the updates keep it so, :func:`_back_update_kernel`).
    """
    g, c = prop.g, prop.c
    A = np.asarray(prop.phi_S[i], dtype=np.float64)  # (g, c)
    d = np.zeros(prop.n)
    d[g:] = prop.phi_D[i]
    lS = lam[:, :g].copy()
    lam *= d
    if g:
        # A^T lambda_S as a stack of per-run products: a 2-D product over the runs would round
        # each run's row by the number of rows (the block), and a run must not depend on it
        lam[:, :c] += np.matmul(lS[:, None, :], A)[:, 0, :]
    T = Lam[:, :c, :] * d  # the rows :c of Lambda Phi_c ...
    if g:
        T[:, :, :c] += np.matmul(Lam[:, :c, :g], A)
    M = T[:, :g].copy()  # ... of which the rows S, (Lambda Phi_c)[S, :]
    T *= d[:c, None]
    if g:
        T += np.matmul(A.T, M)  # the rows :c of Phi_c^T Lambda Phi_c
    Lam[:, c:, c:] *= np.asarray(prop.outer[prop.idx_D[i]][c:, c:], dtype=np.float64)  # d_i d_j, symmetric
    Lam[:, :c, c:] = T[:, :, c:]
    Lam[:, c:, :c] = np.swapaxes(T[:, :, c:], 1, 2)
    np.add(T[:, :, :c], np.swapaxes(T[:, :, :c], 1, 2), out=Lam[:, :c, :c])
    Lam[:, :c, :c] *= 0.5


def _back_update(lam: np.ndarray, Lam: np.ndarray, nz, hn, r, s, k) -> None:
    """Backward through one scalar update (adjoint form), in place: rank-1/rank-2 operations.

    The numpy form (the reference, and the path with ``ENRS_COMPILED=0``); the backward pass
    uses :func:`_back_update_kernel`, the same formula run by run in loops.
    """
    c = np.matmul(k[:, None, :], lam[:, :, None])[:, 0, 0] + r / s  # k^T lambda + nu / s
    lam[:, nz] -= hn * c[:, None]
    a = np.matmul(Lam, k[:, :, None])[..., 0]  # Lambda k
    beta = np.matmul(k[:, None, :], a[:, :, None])[:, 0, 0]  # k^T Lambda k
    w = a
    w[:, nz] -= (0.5 * (beta + 1.0 / s))[:, None] * hn
    # (I - k h^T)^T Lambda (I - k h^T) + h h^T / s = Lambda - h w^T - w h^T, with the entries of
    # both rows and columns nz as one sum h_p w_q + w_p h_q, so that Lambda stays exactly symmetric
    X = hn[:, :, None] * w[:, None, :]  # h_p w_j
    Y = np.take(X, nz, axis=2)
    X[:, :, nz] = 0.0
    Lam[:, nz, :] -= X
    Lam[:, :, nz] -= np.swapaxes(X, 1, 2)
    Lam[:, nz[:, None], nz[None, :]] -= Y + np.swapaxes(Y, 1, 2)


def _back_update_kernel(lam, Lam, nz, hn, r, s, k, a, mark):  # pragma: no cover - compiled
    """:func:`_back_update` run by run, in loops (compiled by :func:`back_update_kernel`).

    Each run on its own numbers, in a fixed order (a run's result does not depend on the block);
    ``a`` (n,) float and ``mark`` (n,) bool (all False) are scratch. The sums run over the state
    index in order; as in the numpy form, an entry in both a row and a column ``nz`` takes
    ``h_p w_q + w_p h_q`` at once, so a symmetric Lambda stays exactly symmetric.
    """
    B = lam.shape[0]
    n = lam.shape[1]
    m = nz.shape[0]
    for b in range(B):
        kb = k[b]
        lb = lam[b]
        Lb = Lam[b]
        c = 0.0
        for i in range(n):  # k^T lambda + nu / s
            c += kb[i] * lb[i]
        c += r[b] / s[b]
        for q in range(m):
            lb[nz[q]] -= hn[b, q] * c
        # a = Lambda k by the rows of Lambda: Lambda is exactly symmetric, so a[i] sums
        # Lambda[i, j] k[j] over j in order as row i's dot product would (the same numbers), while
        # the inner loop runs along memory over independent a[i] (vectorized, no reassociation)
        for i in range(n):
            a[i] = 0.0
        for j in range(n):
            row = Lb[j]
            kj = kb[j]
            for i in range(n):
                a[i] += row[i] * kj
        beta = 0.0
        for i in range(n):  # k^T Lambda k
            beta += kb[i] * a[i]
        g = 0.5 * (beta + 1.0 / s[b])
        for q in range(m):  # w = a - g h (in a)
            a[nz[q]] -= g * hn[b, q]
        for q in range(m):
            mark[nz[q]] = True
        for q in range(m):  # Lambda - h w^T - w h^T: the rows nz off the columns nz ...
            hq = hn[b, q]
            row = Lb[nz[q]]
            for j in range(n):
                if not mark[j]:
                    row[j] -= hq * a[j]
        for i in range(n):  # ... the columns nz off the rows nz ...
            if not mark[i]:
                row = Lb[i]
                ai = a[i]
                for q in range(m):
                    row[nz[q]] -= ai * hn[b, q]
        for q in range(m):  # ... and their crossings as one symmetric sum
            row = Lb[nz[q]]
            hq = hn[b, q]
            aq = a[nz[q]]
            for q2 in range(m):
                row[nz[q2]] -= hq * a[nz[q2]] + aq * hn[b, q2]
        for q in range(m):
            mark[nz[q]] = False


_KERNELS: dict = {}


def back_update_kernel():
    """The compiled :func:`_back_update_kernel` (numba, cached, IEEE arithmetic), or None.

    None without numba or with ``ENRS_COMPILED=0`` (:data:`enrs.engine.kalman.USE_COMPILED`):
    the backward pass then runs :func:`_back_update`.
    """
    if "back" not in _KERNELS:
        from enrs.engine.kalman import USE_COMPILED, _jit

        _KERNELS["back"] = _jit(_back_update_kernel) if USE_COMPILED else None
    return _KERNELS["back"]


def warm_compiled() -> None:
    """Compile (or load from numba's cache) the backward update now, before workers fork."""
    kernel = back_update_kernel()
    if kernel is not None:
        kernel(np.zeros((1, 2)), np.zeros((1, 2, 2)), np.array([0], dtype=np.intp), np.ones((1, 1)),
               np.ones(1), np.ones(1), np.ones((1, 2)), np.empty(2), np.zeros(2, dtype=np.bool_))


def backward_pass(prep: Prepared, store: ForwardStore,
                  forward: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The backward (smoothing) pass over one block of runs.

    Parameters
    ----------
    prep : Prepared
    store : ForwardStore
        Filled by the forward pass of the same runs (``simulate_block(..., hook=store)``).
    forward : dict
        The forward pass's recorded arrays (``error``, ``q_error``, ...).

    Returns
    -------
    dict
        :data:`SMOOTHED_KEYS`: ``smoothed_error`` (B, n_out, n_f), ft/ft/s/rad as the states;
        ``smoothed_sigma`` (B, n_out, n_f); ``smoothed_q_error``, ``smoothed_q_sigma``
        (B, n_out, n_q) in the output quantities' units (ft, ft/s, arcsec); ``smoothed_nees``
        (B, n_out).
    """
    B, n = store.B, prep.n_f
    n_out = len(prep.out_steps)
    nq = 0 if prep.M_f is None else prep.M_f.shape[1]
    out = {
        "smoothed_error": np.empty((B, n_out, n)),
        "smoothed_sigma": np.empty((B, n_out, n)),
        "smoothed_q_error": np.empty((B, n_out, nq)),
        "smoothed_q_sigma": np.empty((B, n_out, nq)),
        "smoothed_nees": np.empty((B, n_out)),
    }
    prop = prep.plan.prop
    perm, iperm = prop.perm, prop.iperm
    # outputs and resets in the internal order of the store (state i at position iperm[i])
    M = None if prep.M_f is None else np.ascontiguousarray(np.take(prep.M_f, perm, axis=2), dtype=np.float64)
    err = np.take(forward["error"], perm, axis=2)
    cuts = {j: [np.take(iperm, rs.filt_idx) for rs in lst if rs.filt_idx.size]
            for j, lst in prep.resets.items()}
    lam = np.zeros((B, n))
    Lam = np.zeros((B, n, n))
    kernel = back_update_kernel()
    scratch = np.empty(n)
    mark = np.zeros(n, dtype=np.bool_)
    u = len(store.steps) - 1
    for ii in range(len(prop.needed) - 1, -1, -1):  # the forward pass's intervals, backward
        j = int(prop.needed[ii])
        i = prep.out_index.get(j)
        if i is not None:
            _record_smoothed(store, err, forward, M, out, i, lam, Lam, iperm)
        while u >= 0 and store.steps[u] == j:
            if kernel is not None:
                kernel(lam, Lam, store.nz[u], store.h[u], store.r[u], store.s[u], store.k[u], scratch, mark)
            else:
                _back_update(lam, Lam, store.nz[u], store.h[u], store.r[u], store.s[u], store.k[u])
            u -= 1
        for q in cuts.get(j, ()):  # a break in the dynamics of the reset states
            lam[:, q] = 0.0
            Lam[:, q, :] = 0.0
            Lam[:, :, q] = 0.0
        _back_propagate(lam, Lam, prop, ii)
    i = prep.out_index.get(0)
    if i is not None:
        _record_smoothed(store, err, forward, M, out, i, lam, Lam, iperm)
    if u >= 0:
        raise RuntimeError(f"smoother: {u + 1} scalar updates were not reached by the backward pass")
    return out


def _record_smoothed(store, err, forward, M, out, i, lam, Lam, iperm) -> None:
    """The smoothed statistics at stored time ``i`` from lambda, Lambda (internal order)."""
    P = store.P_out[:, i]
    Pl = np.matmul(P, lam[:, :, None])[..., 0]
    e = err[:, i] - Pl
    Ps = P - np.matmul(np.matmul(P, Lam), P)
    Ps = 0.5 * (Ps + np.swapaxes(Ps, 1, 2))
    out["smoothed_error"][:, i] = np.take(e, iperm, axis=1)
    out["smoothed_sigma"][:, i] = np.take(np.sqrt(np.clip(np.diagonal(Ps, axis1=1, axis2=2), 0.0, None)),
                                          iperm, axis=1)
    out["smoothed_nees"][:, i] = nees(Ps, e)[0]  # the forward NEES's definition and kernel
    if M is not None:
        Mf = M[i]
        out["smoothed_q_error"][:, i] = forward["q_error"][:, i] - np.matmul(Mf, Pl[:, :, None])[..., 0]
        MPM = np.matmul(np.matmul(Mf, Ps), Mf.T)
        out["smoothed_q_sigma"][:, i] = np.sqrt(np.clip(np.diagonal(MPM, axis1=1, axis2=2), 0.0, None))


def smooth_block(prep: Prepared, seed: int, runs: Sequence[int], block_runs: int | None = None,
                 progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Forward filter and backward smoother of the runs ``runs``, in blocks of ``block_runs``.

    Returns the forward pass's arrays (as :func:`enrs.engine.simulate.simulate_block`) plus the
    :data:`SMOOTHED_KEYS` arrays, run-major, in the order of ``runs``. The ``peak_store_bytes``
    entry (shape (1,)) is the largest forward store of a block.
    """
    if prep.copies:  # the backward pass knows no copy step (a delayed-state problem)
        raise ValueError(f"{prep.problem.name}: the smoother does not support delayed-state copies")
    runs = [int(r) for r in runs]
    size = len(runs) if block_runs is None else max(1, int(block_runs))
    parts = []
    peak = 0
    for a in range(0, len(runs), size):
        ids = runs[a:a + size]
        store = ForwardStore(prep, len(ids))
        fwd = simulate_block(prep, seed, ids, progress=progress, hook=store)
        fwd.update(backward_pass(prep, store, fwd))
        peak = max(peak, store.nbytes)
        del store
        parts.append(fwd)
    arrays = {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}
    arrays["peak_store_bytes"] = np.array([peak], dtype=np.int64)
    return arrays


def run_smoothed_monte_carlo(problem: Problem | Prepared, runs: int, seed: int = 0, workers: int = 1,
                             block_runs: int | None = None, max_block_bytes: int = MAX_BLOCK_BYTES,
                             progress: bool = False,
                             run_ids: Sequence[int] | None = None) -> MonteCarloResult:
    """N Monte Carlo runs of ``problem``, each filtered forward and smoothed backward.

    Parameters
    ----------
    problem : Problem or Prepared
    runs : int
        Number of runs N (> 0); run ids 0..N-1 unless ``run_ids`` is given. Run i is the same
        run (same seeds, bitwise the same forward numbers) as in
        :func:`enrs.engine.run_monte_carlo`.
    seed : int
        Root seed (>= 0).
    workers : int
        Worker processes (fork). Results do not depend on it.
    block_runs : int, optional
        Runs filtered and smoothed together; default the fewest blocks of even size that fit in
        ``max_block_bytes`` (:func:`store_bytes_per_run`). Results do not depend on it.
    max_block_bytes : int
        Memory budget of one block (bytes) when ``block_runs`` is None.
    progress : bool
        tqdm bar over the forward run-steps.
    run_ids : sequence of int, optional

    Returns
    -------
    MonteCarloResult
        The forward arrays of :func:`enrs.engine.run_monte_carlo` plus :data:`SMOOTHED_KEYS`;
        ``info["smoother"]`` holds ``block_runs``, ``bytes_per_run`` (estimate) and
        ``peak_store_bytes`` (the largest forward store actually held); ``info["health"]`` is
        the forward filter's :func:`enrs.engine.filter_health`.
    """
    if int(runs) != runs or runs < 1:
        raise ValueError(f"runs must be a positive integer, got {runs!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    workers = check_workers(workers)
    if block_runs is not None and (int(block_runs) != block_runs or block_runs < 1):
        raise ValueError(f"block_runs must be a positive integer or None, got {block_runs!r}")
    with blas_threads(1):
        return _run(problem, int(runs), int(seed), int(workers), block_runs, int(max_block_bytes), progress,
                    run_ids)


def _run(problem, runs, seed, workers, block_runs, max_block_bytes, progress, run_ids) -> MonteCarloResult:
    t_start = _time.perf_counter()
    prep = problem if isinstance(problem, Prepared) else prepare(problem)
    t_prep = _time.perf_counter() - t_start
    ids = list(range(runs)) if run_ids is None else [int(r) for r in run_ids]
    per_run = store_bytes_per_run(prep)
    if block_runs is None:  # as few blocks as fit, of even sizes (each block pays the per-step work once)
        fit = max(1, min(len(ids), max_block_bytes // max(per_run, 1)))
        n_blocks = math.ceil(len(ids) / fit)
        block_runs = math.ceil(len(ids) / n_blocks)
    workers = max(1, min(workers, len(ids)))
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=prep.n_steps * len(ids), desc=f"{prep.problem.name} (smoothed)", unit="run-step",
                   leave=False)
    if workers == 1:
        tick = bar.update if bar is not None else None
        blocks = [smooth_block(prep, seed, ids, block_runs, progress=tick)]
    else:
        parts = [list(a) for a in np.array_split(np.asarray(ids), workers) if len(a)]
        jobs = [(seed, part, block_runs) for part in parts]
        blocks = [None] * len(jobs)
        for i, out in fork_map(prep, smooth_block, jobs, len(parts), bar):
            blocks[i] = out  # concatenated in run order below
    if bar is not None:
        bar.close()
    peak = int(max(int(b.pop("peak_store_bytes")[0]) for b in blocks))
    arrays = {k: np.concatenate([b[k] for b in blocks], axis=0) for k in blocks[0]}
    p = prep.problem
    health, messages = filter_health(arrays, prep.out_times, p.precision, p.name)
    for msg in messages:
        warnings.warn(msg, FilterHealthWarning, stacklevel=3)
    return MonteCarloResult(
        problem_name=p.name, seed=seed, runs=len(ids), times=prep.out_times.copy(),
        state_names=tuple(p.filt.states.names), output_names=tuple(prep.output_names), arrays=arrays,
        seconds=_time.perf_counter() - t_start, n_updates=prep.n_updates,
        info={"prepare_seconds": t_prep, "workers": workers, "run_ids": ids, "precision": p.precision,
              "dt": p.dt, "n_truth": prep.n_t, "n_filter": prep.n_f, "pid": os.getpid(), "health": health,
              "smoother": {"block_runs": int(block_runs), "bytes_per_run": per_run,
                           "peak_store_bytes": peak}},
    )
