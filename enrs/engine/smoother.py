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
the gain k (n_f), the nonzero entries of h, the residual and its variance of every scalar update,
and the full P(t_j+) at the stored (output) times only. The transition matrices are
``Prepared.filt_disc`` (shared by all runs). Nothing of size (steps x n x n) is kept: for
48-ENRS over 2 hours (3600 steps of 2 s, 721 stored times) P at the stored times is one fifth of
what P(t_j+) at every step would be, and the backward pass needs no P(t_j-) at all. Runs are
processed in blocks of at most ``block_runs`` (default: as many as fit in ``max_block_bytes``),
so the peak memory is set by the block, not by the number of runs (:func:`store_bytes_per_run`).

Determinism
-----------
As in the forward filter, every per-run quantity is computed per run (stacks of per-run matrix
products and elementwise operations): a run's smoothed numbers are bitwise the same alone, in
any block and with any number of workers.
"""

from __future__ import annotations

import os
import time as _time
import warnings
from collections.abc import Callable, Sequence

import numpy as np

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

#: Default memory budget of one block of runs (forward store plus backward state), bytes.
MAX_BLOCK_BYTES = 256 * 2**20


class ForwardStore:
    """What the backward pass needs from the forward filter of a block of runs (the ``hook``).

    Parameters
    ----------
    prep : Prepared
    B : int
        Number of runs in the block.

    Attributes
    ----------
    P_out : ndarray (B, n_out, n_f, n_f)
        P(t_j+) at the stored times (float64).
    steps : list of int
        Step j of each scalar update, in the forward order.
    nz, h, r, s, k : lists
        Per scalar update: the columns where some run's h is nonzero, h on them (B, m), the
        residual nu (B,), its variance s = h^T P h + R (B,), the gain k = P h / s (B, n_f).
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
        """After step ``j``'s propagation, resets and updates: keep P(t_j+) at a stored time."""
        i = self.prep.out_index.get(j)
        if i is not None:
            self.P_out[:, i] = P  # cast to float64

    def scalar_update(self, j: int, H: np.ndarray, r: np.ndarray, R: float, P: np.ndarray,
                      iperm: np.ndarray | None = None) -> None:
        """Before a scalar update at step ``j``: its row, residual, variance and gain (float64).

        ``P`` is the prior, in the state order, or in an internal order with ``iperm`` (state i
        at internal row ``iperm[i]``, :class:`~enrs.engine.kalman.PropagationPlan`).
        """
        H = np.asarray(H, dtype=np.float64)
        nonzero = H != 0
        nz = np.flatnonzero(np.any(nonzero, axis=0))
        if H.shape[0] > 1 and not nonzero[:, nz].all():
            # Runs disagree on H's zero pattern: each run's gain over its own columns, as alone
            # (the forward update does the same, enrs.engine.kalman.joseph_scalar_update).
            u = np.concatenate([_gain_numerator(P[b:b + 1], H[b:b + 1], iperm=iperm)
                                for b in range(H.shape[0])])
        else:
            u = _gain_numerator(P, H, nz, iperm)
        hn = np.take(H, nz, axis=1)
        s = np.matmul(np.take(u, nz, axis=1)[:, None, :], hn[:, :, None])[:, 0, 0] + float(R)
        self.steps.append(int(j))
        self.nz.append(nz)
        self.h.append(hn)
        self.r.append(np.asarray(r, dtype=np.float64).copy())
        self.s.append(s)
        self.k.append(u / s[:, None])

    @property
    def nbytes(self) -> int:
        """Bytes held by the store's arrays."""
        return int(self.P_out.nbytes + sum(a.nbytes for lst in (self.nz, self.h, self.r, self.s, self.k)
                                           for a in lst))


def _gain_numerator(P: np.ndarray, H: np.ndarray, nz: np.ndarray | None = None,
                    iperm: np.ndarray | None = None) -> np.ndarray:
    """u = P h per run over the nonzero columns ``nz`` of h (float64), as a stack of products.

    With ``iperm``, ``P`` is in an internal order (state i at row ``iperm[i]``): its columns
    ``iperm[nz]`` and then rows ``iperm`` are gathered, the same numbers as those columns of the
    state-ordered P, so u is the same to the bit.
    """
    if nz is None:
        nz = np.flatnonzero(np.any(H != 0, axis=0))
    if iperm is None:
        Pc = np.take(P, nz, axis=2)
    else:
        Pc = np.take(np.take(P, np.take(iperm, nz), axis=2), iperm, axis=1)
    return np.matmul(Pc.astype(np.float64), np.take(H, nz, axis=1)[:, :, None])[..., 0]


def store_bytes_per_run(prep: Prepared) -> int:
    """Memory of one run in the forward store and the backward state, bytes (an upper estimate).

    P at the stored times (n_out n_f^2), per scalar update the gain, h on its nonzero columns
    (at most n_f), residual and variance, plus the backward pass's Lambda, its scratch copy and
    one P_s (3 n_f^2), all float64.
    """
    n = prep.n_f
    per_update = 8 * (n + n + 2) + 64
    return int(8 * len(prep.out_steps) * n * n + prep.n_updates * per_update + 3 * 8 * n * n)


def _nees(P: np.ndarray, e: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per run over the states of positive variance, on the correlation matrix."""
    B = e.shape[0]
    diag = np.diagonal(P, axis1=1, axis2=2)
    positive = diag > 0
    keep = np.flatnonzero(np.all(positive, axis=0))
    if B > 1 and np.count_nonzero(positive) != B * keep.size:
        return np.concatenate([_nees(P[b:b + 1], e[b:b + 1]) for b in range(B)])
    d = np.sqrt(np.take(diag, keep, axis=1))
    C = np.take(np.take(P, keep, axis=1), keep, axis=2) / d[:, :, None] / d[:, None, :]
    en = np.take(e, keep, axis=1) / d
    try:
        sol = np.linalg.solve(C, en[:, :, None])
    except np.linalg.LinAlgError:
        if B == 1:
            return np.full(1, np.nan)
        return np.concatenate([_nees(P[b:b + 1], e[b:b + 1]) for b in range(B)])
    return np.matmul(en[:, None, :], sol)[:, 0, 0]


def _back_propagate(lam: np.ndarray, Lam: np.ndarray, work: np.ndarray, disc, j: int) -> None:
    """lambda <- Phi_j^T lambda, Lambda <- Phi_j^T Lambda Phi_j in place, block by block."""
    phis = []
    for b in disc:
        phi = np.asarray(b.at(j)[0], dtype=np.float64)
        phis.append(phi)
        if b.diag:
            d = np.diagonal(phi)
            lam[:, b.sl] *= d
            np.multiply(d[:, None], Lam[:, b.sl, :], out=work[:, b.sl, :])
        else:
            lam[:, b.sl] = np.matmul(phi.T, lam[:, b.sl, None])[..., 0]
            np.matmul(phi.T, Lam[:, b.sl, :], out=work[:, b.sl, :])
    for b, phi in zip(disc, phis, strict=True):
        if b.diag:
            np.multiply(work[:, :, b.sl], np.diagonal(phi)[None, :], out=Lam[:, :, b.sl])
        else:
            np.matmul(work[:, :, b.sl], phi, out=Lam[:, :, b.sl])
    np.add(Lam, np.swapaxes(Lam, 1, 2), out=work)
    np.multiply(work, 0.5, out=Lam)


def _back_update(lam: np.ndarray, Lam: np.ndarray, nz, hn, r, s, k) -> None:
    """Backward through one scalar update (adjoint form), in place: rank-1/rank-2 operations."""
    c = np.matmul(k[:, None, :], lam[:, :, None])[:, 0, 0] + r / s  # k^T lambda + nu / s
    lam[:, nz] -= hn * c[:, None]
    a = np.matmul(Lam, k[:, :, None])[..., 0]  # Lambda k
    beta = np.matmul(k[:, None, :], a[:, :, None])[:, 0, 0]  # k^T Lambda k
    w = a
    w[:, nz] -= (0.5 * (beta + 1.0 / s))[:, None] * hn
    # (I - k h^T)^T Lambda (I - k h^T) + h h^T / s = Lambda - h w^T - w h^T
    Lam[:, nz, :] -= hn[:, :, None] * w[:, None, :]
    Lam[:, :, nz] -= w[:, :, None] * hn[:, None, :]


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
    lam = np.zeros((B, n))
    Lam = np.zeros((B, n, n))
    work = np.empty_like(Lam)
    u = len(store.steps) - 1
    for j in range(prep.n_steps, -1, -1):
        i = prep.out_index.get(j)
        if i is not None:
            _record_smoothed(prep, store, forward, out, i, lam, Lam)
        if j == 0:
            break
        while u >= 0 and store.steps[u] == j:
            _back_update(lam, Lam, store.nz[u], store.h[u], store.r[u], store.s[u], store.k[u])
            u -= 1
        for rs in prep.resets.get(j, ()):
            if rs.filt_idx.size:  # a break in the dynamics of the reset states
                lam[:, rs.filt_idx] = 0.0
                Lam[:, rs.filt_idx, :] = 0.0
                Lam[:, :, rs.filt_idx] = 0.0
        _back_propagate(lam, Lam, work, prep.filt_disc, j - 1)
    if u >= 0:
        raise RuntimeError(f"smoother: {u + 1} scalar updates were not reached by the backward pass")
    return out


def _record_smoothed(prep, store, forward, out, i, lam, Lam) -> None:
    P = store.P_out[:, i]
    Pl = np.matmul(P, lam[:, :, None])[..., 0]
    e = forward["error"][:, i] - Pl
    Ps = P - np.matmul(np.matmul(P, Lam), P)
    Ps = 0.5 * (Ps + np.swapaxes(Ps, 1, 2))
    out["smoothed_error"][:, i] = e
    out["smoothed_sigma"][:, i] = np.sqrt(np.clip(np.diagonal(Ps, axis1=1, axis2=2), 0.0, None))
    out["smoothed_nees"][:, i] = _nees(Ps, e)
    if prep.M_f is not None:
        Mf = prep.M_f[i]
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
        Runs filtered and smoothed together; default as many as fit in ``max_block_bytes``
        (:func:`store_bytes_per_run`). Results do not depend on it.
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
    if block_runs is None:
        block_runs = max(1, min(len(ids), max_block_bytes // max(per_run, 1)))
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
