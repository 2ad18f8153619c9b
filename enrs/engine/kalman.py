"""Batched filter arithmetic: propagation of x and P block by block, scalar Joseph updates, NEES.

Every function works on a leading batch axis of runs (x (B, n), P (B, n, n), C-contiguous) and
computes each run's numbers exactly as it would for that run alone: products are stacks of
per-run matrix products (``np.matmul`` loops over the stack and calls BLAS once per matrix, with
strides that do not depend on B), never one 2-D product over the runs, whose BLAS rounding
depends on the number of rows; gathers use ``np.take`` (``P[:, :, idx]`` lays its result out
with the batch axis innermost, which changes the per-run strides and BLAS's code path with B);
what a batch-wide choice would decide (the nonzero columns of H, the states in the NEES) falls
back to one run at a time when the runs disagree.
"""

from __future__ import annotations

import math
import os

import numpy as np


def _propagate_cov(P: np.ndarray, disc: list, j: int, work: np.ndarray) -> None:
    """P <- Phi P Phi^T + Qd in place, block by block (Phi block diagonal), for step ``j``.

    The per-step form; the engine propagates by :class:`PropagationPlan`, which this checks
    (tests/test_propagation.py).
    """
    for b in disc:
        phi, _ = b.at(j)
        if b.diag:
            np.multiply(np.diagonal(phi)[:, None], P[:, b.sl, :], out=work[:, b.sl, :])
        else:
            np.matmul(phi, P[:, b.sl, :], out=work[:, b.sl, :])
    for b in disc:
        phi, qd = b.at(j)
        if b.diag:
            np.multiply(work[:, :, b.sl], np.diagonal(phi)[None, :], out=P[:, :, b.sl])
            idx = np.arange(b.sl.start, b.sl.stop)
            P[:, idx, idx] += np.diagonal(qd)
        else:
            np.matmul(work[:, :, b.sl], phi.T, out=P[:, :, b.sl])
            P[:, b.sl, b.sl] += qd
    # (Phi P) Phi^T is not bitwise symmetric; keep P exactly symmetric.
    np.add(P, np.swapaxes(P, 1, 2), out=work)
    np.multiply(work, 0.5, out=P)


def _propagate_x(x: np.ndarray, disc: list, j: int) -> np.ndarray:
    """Phi x for step ``j`` (the per-step form, as :func:`_propagate_cov`)."""
    out = np.empty_like(x)
    for b in disc:
        phi, _ = b.at(j)
        if b.diag:
            out[:, b.sl] = x[:, b.sl] * np.diagonal(phi)
        else:
            out[:, b.sl] = np.matmul(phi, x[:, b.sl, None])[..., 0]
    return out


def _truth_step(x: np.ndarray, disc: list, j: int, normals: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    for b in disc:
        phi, s = b.at(j)
        if b.diag:
            out[:, b.sl] = x[:, b.sl] * np.diagonal(phi) + normals[:, b.sl] * np.diagonal(s)
        else:
            out[:, b.sl] = (np.matmul(phi, x[:, b.sl, None]) + np.matmul(s, normals[:, b.sl, None]))[..., 0]
    return out


def joseph_scalar_update(x: np.ndarray, P: np.ndarray, H: np.ndarray, r: np.ndarray, R: float,
                         work: np.ndarray | None = None) -> np.ndarray:
    """Sequential scalar EKF update (eqs 2.14-2.16) in Joseph form, in place, for a batch.

    With u = P h, s = h^T u + R, k = u / s, the Joseph form
    P+ = (I - k h^T) P (I - k h^T)^T + R k k^T is A + (R k - A h) k^T with
    A = (I - k h^T) P = P - k u^T. Since A h = u - k (h^T u) = u - k (s - R),
    P+ = P - k u^T + (k s - u) k^T: the Joseph form for the computed gain k (first-order
    insensitive to its error), done as one rank-2 product per run, O(n^2). The caller
    symmetrizes P after the epoch.

    Parameters
    ----------
    x : ndarray (B, n)
    P : ndarray (B, n, n)
    H : ndarray (B, n)
        Measurement row at the current estimate.
    r : ndarray (B,)
        Residual z - z_hat.
    R : float
        Filter's measurement noise variance.
    work : ndarray (B, n, n), optional
        Scratch space.

    Returns
    -------
    s : ndarray (B,)
        Residual variance h^T P h + R (for diagnostics).
    """
    dtype = P.dtype
    if work is None:
        work = np.empty_like(P, order="C")
    nonzero = H != 0
    nz = np.flatnonzero(np.any(nonzero, axis=0))  # H rows are sparse: a few position/aiding states
    if x.shape[0] > 1 and not nonzero[:, nz].all():
        # The runs' H have different zero patterns (an exact zero in some runs): the product
        # over the batch's columns would not be what a run alone computes over its own.
        return np.concatenate([joseph_scalar_update(x[b:b + 1], P[b:b + 1], H[b:b + 1], r[b:b + 1], R,
                                                    work[b:b + 1]) for b in range(x.shape[0])])
    Hn = np.take(H, nz, axis=1)[:, :, None]
    u = np.matmul(np.take(P, nz, axis=2), Hn)[..., 0]  # P h (P symmetric)
    s = np.matmul(np.take(u, nz, axis=1)[:, None, :], Hn)[:, 0, 0] + dtype.type(R)
    k = u / s[:, None]
    x += k * r[:, None]
    left = np.stack([-k, k * s[:, None] - u], axis=2)  # (B, n, 2)
    right = np.stack([u, k], axis=1)  # (B, 2, n)
    np.matmul(left, right, out=work)
    P += work
    return s



def _nees(P: np.ndarray, diag: np.ndarray, e: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per run, over the states with positive variance, on the correlation matrix.

    States the filter holds exactly (zero variance, e.g. P0 = 0 and no noise) are left out;
    normalizing by the standard deviations keeps the solve well conditioned across units.
    A run whose correlation matrix is singular gets NaN (the others keep their value).
    """
    B = e.shape[0]
    positive = diag > 0
    keep = np.flatnonzero(np.all(positive, axis=0))
    if B > 1 and np.count_nonzero(positive) != B * keep.size:
        # Runs disagree on which states have variance: each run over its own states, as alone.
        return np.concatenate([_nees(P[b:b + 1], diag[b:b + 1], e[b:b + 1]) for b in range(B)])
    if keep.size == P.shape[-1]:  # every state: no gathers
        d = np.sqrt(diag)
        C = P / d[:, :, None]
        en = e / d
    else:
        d = np.sqrt(np.take(diag, keep, axis=1))
        C = np.take(np.take(P, keep, axis=1), keep, axis=2) / d[:, :, None]
        en = np.take(e, keep, axis=1) / d
    C /= d[:, None, :]
    try:
        sol = np.linalg.solve(C, en[:, :, None])
    except np.linalg.LinAlgError:
        if B == 1:
            return np.full(1, np.nan)
        return np.concatenate([_nees(P[b:b + 1], diag[b:b + 1], e[b:b + 1]) for b in range(B)])
    return np.matmul(en[:, None, :], sol)[:, 0, 0]


def nees(P: np.ndarray, e: np.ndarray, compiled: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """NEES e^T P^-1 e (as :func:`_nees`) and the asymmetry max |P - P^T| per run.

    ``P`` (B, n, n) float64, or (1, n, n) shared by every run; ``e`` (B, n). The compiled kernel
    (:func:`_nees_kernel`) factors each run's correlation matrix by Cholesky (a shared P once)
    and falls back to :func:`_nees`'s solve, run by run, where the factorization breaks down
    (a matrix that is not positive definite to working precision). ``compiled``: None is
    :data:`USE_COMPILED`.
    """
    B = e.shape[0]
    kern = nees_kernel() if (USE_COMPILED if compiled is None else compiled) else None
    if kern is None or not (P.flags.c_contiguous and e.flags.c_contiguous and P.dtype == np.float64):
        diag = np.diagonal(P, axis1=1, axis2=2)
        asym = np.abs(P - np.swapaxes(P, 1, 2)).max(axis=(1, 2))
        Pb = np.broadcast_to(P, (B,) + P.shape[1:]) if P.shape[0] != B else P
        return _nees(Pb, np.broadcast_to(diag, e.shape), e), np.broadcast_to(asym, (B,)).copy()
    out = np.empty(B)
    asym = np.empty(P.shape[0])
    n = P.shape[1]
    failed = kern(P, e, out, asym, np.empty(n), np.empty(n), np.empty(n, dtype=np.intp), np.empty(n * n))
    if failed:
        for b in np.flatnonzero(np.isinf(out)).tolist():  # not positive definite: the solve, as alone
            pb = b if P.shape[0] == B else 0
            out[b] = _nees(P[pb:pb + 1], np.diagonal(P[pb:pb + 1], axis1=1, axis2=2), e[b:b + 1])[0]
    return out, np.broadcast_to(asym, (B,)).copy()


def _nees_kernel(P, e, out, asym, d, y, keep, W):  # pragma: no cover - compiled
    """:func:`_nees` by Cholesky, run by run (a shared P (1, n, n) factored once); returns #breakdowns.

    Over each run's m states with positive variance, C = (P_ij / d_i) / d_j = L L^T (LAPACK's
    dpotrf, the one numba's ``np.linalg.cholesky`` calls, on the same numbers: the same factor
    bit for bit) and NEES = |L^-1 (e / d)|^2. A run whose C is not positive definite to working
    precision, or whose P is not exactly symmetric (max |P - P^T| > 0 or NaN, as for a P that is
    not finite; the engine records P symmetric) is marked +inf for the caller's solve.

    ``W`` (>= m*m): C's lower triangle, C-ordered (m, m), factored in place. As a Fortran array
    it is C^T = C, whose upper triangle dpotrf reads and overwrites with U = L^T, i.e. L in
    C order (numba's cholesky passes 'U' on a C-ordered copy for the same reason); the upper
    triangle in C order is never written nor read. The asymmetry test runs in the same pass.
    Measured and left (benchmarks/bench_nees.py): dpotrf on the other triangle ('L', about 1.3x
    faster on 128 states) rounds differently (NEES up to 8e-11 relative on 128-NRS); x * (1/d_i)
    * (1/d_j) is not x / d_i / d_j; vectorized divisions (error_model="numpy") gained nothing here.
    """
    B = e.shape[0]
    n = P.shape[1]
    shared = P.shape[0] == 1
    failed = 0
    ok = True
    m = 0
    for b in range(B):
        if b == 0 or not shared:
            Pb = P[0] if shared else P[b]
            m = 0
            for i in range(n):
                if Pb[i, i] > 0:
                    keep[m] = i
                    d[m] = math.sqrt(Pb[i, i])
                    m += 1
            # Exactly symmetric iff every P_ij - P_ji (diagonal included: inf - inf, NaN) is 0.
            sym = True
            if m == n:  # every state: no gathers, C's rows built with the test
                for i in range(n):
                    Pi = Pb[i]
                    di = d[i]
                    r = i * n
                    for j in range(i + 1):
                        x = Pi[j]
                        sym &= x - Pb[j, i] == 0.0
                        W[r + j] = x / di / d[j]
            else:
                for i in range(n):
                    Pi = Pb[i]
                    for j in range(i + 1):
                        sym &= Pi[j] - Pb[j, i] == 0.0
                if sym:
                    for i in range(m):
                        Pi = Pb[keep[i]]
                        di = d[i]
                        r = i * m
                        for j in range(i + 1):
                            W[r + j] = Pi[keep[j]] / di / d[j]
            a = 0.0
            if not sym:  # the value of max |P - P^T| (a NaN stays, as numpy's max)
                for i in range(n):
                    for j in range(i + 1):
                        t = abs(Pb[i, j] - Pb[j, i])
                        if t > a or t != t:
                            a = t
            asym[0 if shared else b] = a
            # dpotrf reads one triangle: an asymmetric P (never recorded) goes to the solve
            ok = sym and _POTRF(100, 85, m, W.ctypes, m) == 0  # 'd', 'U'; info > 0: not PD
        if not ok:
            out[b] = np.inf
            failed += 1
            continue
        acc = 0.0
        for i in range(m):  # L v = e / d; NEES = |v|^2
            t = e[b, keep[i]] / d[i]
            r = i * m
            for k in range(i):
                t -= W[r + k] * y[k]
            y[i] = t / W[r + i]
            acc += y[i] * y[i]
        out[b] = acc
    return failed


#: numba's wrapper of LAPACK's xpotrf (scipy's cython_lapack), typed on first use by :func:`nees_kernel`:
#: (kind, uplo, n, a, lda) -> info. A named external symbol, so the kernel stays cacheable (a ctypes
#: function pointer would bake this process's address into the machine code and disable the cache).
_POTRF = None


def nees_kernel():
    """The numba kernel of :func:`nees` (compiled on first use), or None without numba."""
    global _POTRF
    if "nees" not in _KERNEL:
        try:
            import scipy.linalg.cython_lapack  # noqa: F401 - numba_xxpotrf resolves dpotrf there
            from numba import types
        except ImportError:
            _KERNEL["nees"] = None
            return None
        _POTRF = types.ExternalFunction("numba_xxpotrf", types.intc(
            types.char, types.char, types.intp, types.CPointer(types.float64), types.intp))
        _KERNEL["nees"] = _jit(_nees_kernel)
    return _KERNEL["nees"]


def _jit(fn):
    """``fn`` compiled by numba as the update kernel is (cache, IEEE arithmetic), or None without numba."""
    try:
        import numba
    except ImportError:
        return None
    try:
        return numba.njit(cache=True, fastmath=False, nogil=True)(fn)
    except RuntimeError:  # "no locator available": nowhere to write the cache
        return numba.njit(cache=False, fastmath=False, nogil=True)(fn)


# ---------------------------------------------------------------------------
# Propagation between the steps where the filter is looked at
# ---------------------------------------------------------------------------
def _composite(phi_at, q_at, starts: np.ndarray, lengths: np.ndarray, diag: bool, g: int | None = None):
    """Phi_c = Phi_{s+L-1} ... Phi_s and Qd_c = sum Phi.. Qd Phi..^T over each interval (s, L).

    ``phi_at(t)``, ``q_at(t)``: the step matrices (or diagonals) at the steps ``t`` (array). An
    interval of one step gets the step's own matrices, bitwise; longer ones the recursion
    Phi_c <- Phi_t Phi_c, Qd_c <- Phi_t Qd_c Phi_t^T + Qd_t, vectorized over the intervals.
    ``g``: only the first g rows of Phi have off-diagonal entries, at every step (so in every
    composite); the other rows' products are then their exact elementwise scalings, and only
    the g dense rows take matrix products (g/nb of the work).
    """
    Phi = np.array(phi_at(starts))
    Q = np.array(q_at(starts))
    nb = Phi.shape[-1]
    for r in range(1, int(lengths.max(initial=1))):
        m = np.flatnonzero(lengths > r)
        t = starts[m] + r
        ph, qd = phi_at(t), q_at(t)
        if diag:
            Phi[m] = ph * Phi[m]
            Q[m] = ph * Q[m] * ph + qd
        elif g is None or g == nb:
            Phi[m] = np.matmul(ph, Phi[m])
            Qm = np.matmul(np.matmul(ph, Q[m]), np.swapaxes(ph, 1, 2)) + qd
            Q[m] = 0.5 * (Qm + np.swapaxes(Qm, 1, 2))
        else:
            phS = ph[:, :g, :]
            phD = np.diagonal(ph, axis1=1, axis2=2)[:, g:]
            every = m.size == len(Phi)  # all intervals still open: work in place, no gathers
            Pm = Phi if every else Phi[m]
            Pm[:, :g, :] = np.matmul(phS, Pm)  # the product reads Pm before the rows are replaced
            Pm[:, g:, :] *= phD[:, :, None]
            A = Q if every else Q[m]  # Phi_t Q_c by rows, then (Phi_t Q_c) Phi_t^T by columns
            A[:, :g, :] = np.matmul(phS, A)
            A[:, g:, :] *= phD[:, :, None]
            Qm = np.empty_like(A)
            Qm[:, :, :g] = np.matmul(A, np.swapaxes(phS, 1, 2))
            np.multiply(A[:, :, g:], phD[:, None, :], out=Qm[:, :, g:])
            Qm += qd
            np.add(Qm, np.swapaxes(Qm, 1, 2), out=A)
            A *= 0.5
            if not every:
                Phi[m] = Pm
                Q[m] = A
    return Phi, Q


#: Intervals per call of :func:`_composite` in :func:`_composite_chunked`: a chunk's (C, nb, nb)
#: temporaries stay in the cache (128-NRS, 1,682 intervals of its 72-state block: 0.38-0.53 s in one
#: call, 0.23-0.29 s in chunks of 16; 2-core machine, 2026-12-23).
_COMPOSITE_CHUNK = 16


def _composite_chunked(phi_at, q_at, starts: np.ndarray, lengths: np.ndarray, g: int | None):
    """:func:`_composite` of a dense block, :data:`_COMPOSITE_CHUNK` intervals at a time.

    Each interval's products are its own (a stacked matmul multiplies each matrix alone), so the
    chunks give the one call's numbers bitwise.
    """
    U = len(starts)
    if U <= _COMPOSITE_CHUNK:
        return _composite(phi_at, q_at, starts, lengths, False, g)
    Phi = Q = None
    for a in range(0, U, _COMPOSITE_CHUNK):
        sl = slice(a, a + _COMPOSITE_CHUNK)
        ph, q = _composite(phi_at, q_at, starts[sl], lengths[sl], False, g)
        if Phi is None:
            Phi = np.empty((U,) + ph.shape[1:], dtype=ph.dtype)
            Q = np.empty((U,) + q.shape[1:], dtype=q.dtype)
        Phi[sl], Q[sl] = ph, q
    return Phi, Q


class _Composite:
    """One block's composite Phi and Qd over the intervals: entry ``idx[i]`` is interval i's.

    A diagonal block keeps vectors ``phi``, ``q`` (U, nb); the others matrices (U, nb, nb).
    """

    def __init__(self, b, starts: np.ndarray, lengths: np.ndarray):
        nb = b.sl.stop - b.sl.start
        self.diag = bool(b.diag)
        if b.varying:
            st, ln, self.idx = starts, lengths, np.arange(len(starts))

            def phi_at(t):
                return b.phi[t].astype(np.float64, copy=False)  # the gather already copies

            def q_at(t):
                return b.q[t].astype(np.float64, copy=False)
        else:  # one composite per distinct interval length
            ln, self.idx = np.unique(lengths, return_inverse=True)
            self.idx = self.idx.reshape(-1)
            st = np.zeros(ln.size, dtype=np.intp)
            phi0, q0 = b.phi.astype(np.float64), b.q.astype(np.float64)

            def phi_at(t):
                return np.broadcast_to(phi0, (len(t), nb, nb))

            def q_at(t):
                return np.broadcast_to(q0, (len(t), nb, nb))
        # composites in double (one-step intervals stay bitwise the step's), used in the filter's precision
        if self.diag:
            self.phi, self.q = _composite(lambda t: np.diagonal(phi_at(t), axis1=1, axis2=2),
                                          lambda t: np.diagonal(q_at(t), axis1=1, axis2=2), st, ln, True)
        else:
            # rows with an off-diagonal entry at some step (counted per row: no mask gather)
            dense = (np.count_nonzero(b.phi.reshape(-1, nb, nb), axis=(0, 2))
                     > np.count_nonzero(np.diagonal(b.phi, axis1=-2, axis2=-1).reshape(-1, nb), axis=0))
            g = int(dense.sum())
            lead = bool(dense[:g].all())  # the structure the dense-row products need (the INS core first)
            self.phi, self.q = _composite_chunked(phi_at, q_at, st, ln, g if lead else None)
        self.phi = self.phi.astype(b.phi.dtype, copy=False)
        self.q = self.q.astype(b.phi.dtype, copy=False)
        if self.diag:
            self.rows = self.feeds = self.qcoupled = np.zeros(nb, dtype=bool)
        else:
            # the nonzero pattern over all intervals first (nb x nb), then its off-diagonal part
            off = ~np.eye(nb, dtype=bool)
            nz_phi = np.any(self.phi != 0, axis=0)
            self.rows = (nz_phi & off).any(axis=1)
            self.feeds = nz_phi[self.rows].any(axis=0) & ~self.rows
            self.qcoupled = (np.any(self.q != 0, axis=0) & off).any(axis=1)

    def diagonals(self) -> tuple[np.ndarray, np.ndarray]:
        """The diagonals of Phi and Qd (U, nb)."""
        if self.diag:
            return self.phi, self.q
        return np.diagonal(self.phi, axis1=1, axis2=2), np.diagonal(self.q, axis1=1, axis2=2)


class PropagationPlan:
    """How the filter goes from one *needed* step to the next: composite Phi and Qd per interval.

    The filter's estimate and covariance are looked at only at the steps with a measurement
    epoch, an output or an event reset (``needed``); between two of them the step transitions
    are multiplied out once per configuration (they depend on no run), so a run does one
    propagation per interval instead of one per step.

    Phi is block diagonal, and within the INS block only the leading core rows couple states:
    every other row of Phi (the Markov, bias and random-walk states) is diagonal. The covariance
    is therefore kept in a permuted state order (:attr:`perm`): the ``g`` *dense* rows first
    (S), then the diagonal rows (D), those feeding a dense row first (D1), then the rest (D2).
    With ``c = |S| + |D1|`` and phi the diagonal of Phi on D,

    * ``W = Phi[S, :c] P[:c, :]`` (g, n), the only matrix products;
    * ``P[S, S] = W[:, :c] Phi[S, :c]^T`` (symmetrized, g x g), ``P[S, D] = W[:, D] phi``,
      ``P[D, S] = P[S, D]^T``;
    * ``P[D, D] *= phi phi^T`` elementwise (one stored outer product per distinct phi);
    * plus the composite Qd: dense on S and S x D, diagonal on D but for a leading block of
      correlated noises (``qdd`` states).

    The result is exactly symmetric, and for the 128-state filter the matrix products cover 14
    of 128 rows. A composite keeps the structure (a product of such matrices has diagonal rows
    where its factors do).

    Attributes
    ----------
    needed : ndarray of int
        The needed steps, increasing (interval i ends at ``needed[i]``).
    perm, iperm : ndarray of int
        Internal state order (``P_int = P[perm][:, perm]``) and its inverse.
    g, c : int
        Dense rows, and dense rows plus the diagonal rows that feed them.
    flops : ndarray (n_intervals,)
        Floating-point operations of one run's P propagation over each interval (products:
        2 per multiply-add; elementwise: one per entry).
    """

    def __init__(self, disc, n: int, needed: np.ndarray):
        self.n = n
        self.needed = np.asarray(needed, dtype=np.intp)
        ends = self.needed
        starts = np.concatenate([[0], ends[:-1]]).astype(np.intp)
        lengths = ends - starts
        N = len(ends)
        self.interval = {int(j): i for i, j in enumerate(ends)}
        comps = [(b, _Composite(b, starts, lengths)) for b in disc]
        dtype = disc[0].phi.dtype if disc else np.float64
        # dense rows (off-diagonal entries at some interval), the columns they read, correlated noise
        dense = np.zeros(n, dtype=bool)
        feeds = np.zeros(n, dtype=bool)
        qcoupled = np.zeros(n, dtype=bool)
        for b, cp in comps:
            dense[b.sl], feeds[b.sl], qcoupled[b.sl] = cp.rows, cp.feeds, cp.qcoupled & ~cp.rows
        # D1 (feeding S) right after S; within D1 and D2 the states with correlated noise first,
        # so that Qd's off-diagonal part on D is one leading square block
        rest = ~dense & ~feeds
        S = np.flatnonzero(dense)
        D1 = np.concatenate([np.flatnonzero(feeds & qcoupled), np.flatnonzero(feeds & ~qcoupled)])
        D2 = np.concatenate([np.flatnonzero(rest & qcoupled), np.flatnonzero(rest & ~qcoupled)])
        self.perm = np.concatenate([S, D1, D2]).astype(np.intp)
        self.iperm = np.argsort(self.perm).astype(np.intp)
        g, c = len(S), len(S) + len(D1)
        self.g, self.c = g, c
        qc_pos = self.iperm[np.flatnonzero(qcoupled)] - g
        self.qdd = int(qc_pos.max()) + 1 if qc_pos.size else 0
        # the dense rows' Phi over the permuted columns :c, the diagonal of Phi on D, and Qd, per interval
        self.phi_S = np.zeros((N, g, c), dtype=dtype)
        phi_D = np.empty((N, n - g), dtype=np.float64)
        self.q_SS = np.zeros((N, g, g), dtype=dtype)
        q_SD = np.zeros((N, g, n - g), dtype=dtype)
        self.q_D = np.zeros((N, n - g), dtype=dtype)
        self.q_DD = np.zeros((N, self.qdd, self.qdd), dtype=dtype)
        for b, cp in comps:
            pos = self.iperm[np.arange(b.sl.start, b.sl.stop)]
            rs = pos < g  # the block's dense rows, at internal rows pos[rs]
            ds = ~rs
            pd = pos[ds] - g  # the block's diagonal rows, at internal D positions pd
            dphi, dq = cp.diagonals()
            phi_D[:, pd] = dphi[:, ds][cp.idx]
            self.q_D[:, pd] = dq[:, ds][cp.idx]
            if cp.diag:
                continue
            keep = pos < c
            if rs.any():
                self.phi_S[:, pos[rs][:, None], pos[keep][None, :]] = cp.phi[:, rs][:, :, keep][cp.idx]
                self.q_SS[:, pos[rs][:, None], pos[rs][None, :]] = cp.q[:, rs][:, :, rs][cp.idx]
                q_SD[:, pos[rs][:, None], pd[None, :]] = cp.q[:, rs][:, :, ds][cp.idx]
            inq = pd < self.qdd
            if inq.any():
                sel = np.flatnonzero(ds)[inq]
                self.q_DD[:, pd[inq][:, None], pd[inq][None, :]] = cp.q[:, sel][:, :, sel][cp.idx]
        # Qd on D: the leading qdd x qdd block dense (van Loan also leaves round-off-sized terms
        # between uncoupled noisy states), the diagonal elsewhere
        self.q_D[:, :self.qdd] = 0.0
        # Q[S, D] is nonzero only on the first qd columns of D (noisy states that feed the core)
        nzc = np.flatnonzero((q_SD != 0).any(axis=(0, 1)))
        self.qd = int(nzc[-1]) + 1 if nzc.size else 0
        self.q_SD = np.ascontiguousarray(q_SD[:, :, :self.qd])
        uniq, self.idx_D = np.unique(phi_D, axis=0, return_inverse=True)
        self.idx_D = self.idx_D.reshape(-1)
        self.phi_D = uniq.astype(dtype)[self.idx_D] if N else np.zeros((0, n - g), dtype)
        # phi_i phi_j == phi_j phi_i bitwise; over the whole matrix (the S rows and columns are
        # rebuilt after the product), so that P[D, D] is scaled by one contiguous pass
        full = np.ones((uniq.shape[0], n), dtype=np.float64)
        full[:, g:] = uniq
        self.outer = np.einsum("ui,uj->uij", full, full).astype(dtype)
        self.flops = np.full(N, 2.0 * g * c * n + 2.0 * g * c * g + g * (n - g) + (n - g) ** 2)
        #: id(cols) -> (cols, internal positions): the columns a measurement reports, mapped once
        self.positions: dict[int, tuple] = {}

    def to_internal(self, P: np.ndarray) -> np.ndarray:
        """P (B, n, n) in the state order -> the internal order (a new C-ordered array)."""
        return np.take(np.take(P, self.perm, axis=1), self.perm, axis=2)

    def to_states(self, P: np.ndarray) -> np.ndarray:
        """The internal P back in the state order (a new array)."""
        return np.take(np.take(P, self.iperm, axis=1), self.iperm, axis=2)

    def propagate(self, P: np.ndarray, x: np.ndarray, i: int, W: np.ndarray, SS: np.ndarray) -> None:
        """x <- Phi_c x (state order) and P <- Phi_c P Phi_c^T + Qd_c (internal order) over interval ``i``.

        In place; P stays exactly symmetric. ``W`` (B, g, n) and ``SS`` (B, g, g) are scratch.
        Stacks of per-run products and elementwise operations only (see the module docstring).
        """
        g, c = self.g, self.c
        phS, phD = self.phi_S[i], self.phi_D[i]
        xp = np.take(x, self.perm, axis=1)
        xn = np.empty_like(xp)
        if g:
            np.matmul(phS, P[:, :c, :], out=W)  # before P changes
        np.multiply(P, self.outer[self.idx_D[i]], out=P)  # P[D, D] *= phi phi^T
        if g:
            np.matmul(W[:, :, :c], phS.T, out=SS)
            S2 = SS + np.swapaxes(SS, 1, 2)
            S2 *= 0.5
            S2 += self.q_SS[i]
            P[:, :g, :g] = S2
            np.multiply(W[:, :, g:], phD, out=P[:, :g, g:])
            if self.qd:
                P[:, :g, g:g + self.qd] += self.q_SD[i]
            np.copyto(P[:, g:, :g], np.swapaxes(P[:, :g, g:], 1, 2))
            xn[:, :g] = np.matmul(phS, xp[:, :c, None])[..., 0]
        if self.qdd:
            P[:, g:g + self.qdd, g:g + self.qdd] += self.q_DD[i]
        _diagonal_view(P, g + self.qdd, self.n)[...] += self.q_D[i, self.qdd:]
        np.multiply(xp[:, g:], phD, out=xn[:, g:])
        x[...] = np.take(xn, self.iperm, axis=1)


def _diagonal_view(P: np.ndarray, a: int, b: int) -> np.ndarray:
    """A writable (B, b - a) view of the diagonal entries a..b-1 of every P[r] (P C-contiguous).

    A basic slice of the flat rows (as_strided would cost more than the addition it serves).
    """
    if not P.flags.c_contiguous:  # a reshape would copy
        sub = P[:, a:b, a:b]
        return np.lib.stride_tricks.as_strided(sub, shape=(P.shape[0], b - a),
                                               strides=(P.strides[0], P.strides[1] + P.strides[2]))
    n1 = P.shape[1] + 1
    return P.reshape(P.shape[0], -1)[:, a * n1:b * n1:n1]


def symmetrize(P: np.ndarray, work: np.ndarray) -> None:
    """P <- (P + P^T) / 2 in place (P keeps its C layout): a rank-2 update is not bitwise symmetric."""
    np.copyto(work, np.swapaxes(P, 1, 2))
    np.add(P, work, out=P)
    np.multiply(P, 0.5, out=P)


# ---------------------------------------------------------------------------
# Scalar updates on the columns a measurement touches
# ---------------------------------------------------------------------------
class ScalarUpdater:
    """Sequential scalar Joseph updates (:func:`joseph_scalar_update`) with H given on its columns.

    ``update(x, P, cols, h, r, R)`` takes H as its values ``h`` (B, m) on the state columns
    ``cols`` (the structural nonzeros a measurement reports, the same in every run), so no scan
    of a full H row and no batch-wide choice of columns is needed; buffers for the rank-2
    factors are allocated once per block. Each update is applied to P at once. Deferring a
    step's updates (P_0 + sum of rank-2 factors, one pass over P per step) was tried: no faster
    at 25 runs of 48 states, and 100 times the round-off where a huge prior (the 3e5-ft clock
    bias sigma) is cut at the first epoch.

    Parameters
    ----------
    B, n : int
        Runs in the block and filter states.
    dtype : numpy dtype
        The filter's precision.
    compiled : bool or None
        Use the compiled kernel (:func:`compiled_kernel`, numba) rather than the numpy
        products: the same formula per run, summed in the same order, equal to round-off
        (a product's FMA use may differ). None: :data:`USE_COMPILED` (the compiled kernel
        when numba imports).
    """

    def __init__(self, B: int, n: int, dtype, compiled: bool | None = None):
        self.rows = np.empty((B, 3, n), dtype=dtype)  # u, k, u - k s: the rank-2 factors, row-major
        self.want = USE_COMPILED if compiled is None else bool(compiled)
        self.strict = compiled is True  # asked for explicitly: no silent fallback to numpy
        self._kernel = None  # numba is imported at the first update, not for a problem without any
        if self.strict:
            self.kernel  # noqa: B018 - fail now, not at the first update
        self.s = np.empty(B, dtype=dtype)
        self.ident: dict[int, np.ndarray] = {}

    @property
    def kernel(self):
        """The compiled kernel when in use (None: the numpy products)."""
        if self.want and self._kernel is None:
            self._kernel = compiled_kernel()
            if self._kernel is None:
                if self.strict:
                    raise RuntimeError("compiled=True but the compiled kernel is unavailable: "
                                       f"{_KERNEL['error']}")
                self.want = False  # the default without numba: the numpy path
        return self._kernel

    def update(self, x: np.ndarray, P: np.ndarray, cols: np.ndarray, h: np.ndarray, r: np.ndarray,
               R: float, work: np.ndarray, iperm: np.ndarray | None = None) -> np.ndarray:
        """One scalar update in place (x, P); H nonzero on ``cols`` only, h = H[:, cols]; returns s.

        With ``iperm``, P is in a permuted order (``cols`` its positions; see :func:`_joseph_cols`).
        """
        if self.kernel is not None and P.flags.c_contiguous and x.flags.c_contiguous:
            return self._compiled(x, P, cols, h, r, R, iperm)
        return _joseph_cols(x, P, cols, h, r, R, work, self.rows, iperm)

    def update_fast(self, x: np.ndarray, P: np.ndarray, cols: np.ndarray, h: np.ndarray, r: np.ndarray,
                    R: float, work: np.ndarray, iperm: np.ndarray) -> None:
        """:meth:`update` (same numbers) straight into the kernel when the arrays already have its types.

        For the engine's inner loop: ``cols``, ``iperm`` intp; ``h``, ``r`` C-contiguous in P's
        dtype. Anything else goes through :meth:`update`. Returns nothing.
        """
        k = self._kernel
        if (k is not None and h.dtype == P.dtype and r.dtype == P.dtype and P.flags.c_contiguous
                and x.flags.c_contiguous and h.flags.c_contiguous and r.flags.c_contiguous):
            k(x, P, cols, h, r, P.dtype.type(R), iperm, self.rows, self.s)
        else:
            self.update(x, P, cols, h, r, R, work, iperm)

    def update_runs(self, x: np.ndarray, P: np.ndarray, groups, r: np.ndarray, R: float,
                    work: np.ndarray, iperm: np.ndarray | None = None) -> np.ndarray:
        """:meth:`update` run by run: ``groups`` of (run slice, cols, h), for H patterns that differ."""
        s = np.empty(x.shape[0], dtype=P.dtype)
        for sl, cols, h in groups:
            s[sl] = _joseph_cols(x[sl], P[sl], cols, h, r[sl], R, work[sl], self.rows[sl], iperm)
        return s

    def _compiled(self, x, P, cols, h, r, R, iperm):
        dt = P.dtype
        B, n = x.shape[0], P.shape[1]
        if iperm is None:
            iperm = self.ident.get(n)
            if iperm is None:
                iperm = self.ident[n] = np.arange(n, dtype=np.intp)
        s = self.s[:B]
        self.kernel(x, P, np.asarray(cols, dtype=np.intp), np.ascontiguousarray(h, dtype=dt),
                    np.ascontiguousarray(r, dtype=dt), dt.type(R), np.asarray(iperm, dtype=np.intp),
                    self.rows, s)
        return s.copy()


#: Whether :class:`ScalarUpdater` uses the compiled kernel by default (``ENRS_COMPILED=0`` turns it off).
USE_COMPILED = os.environ.get("ENRS_COMPILED", "1") != "0"
_KERNEL: dict = {}


def compiled_kernel():
    """The numba kernel of :func:`_joseph_cols` (compiled on first use per dtype), or None.

    Built with ``cache=True`` and fastmath off (IEEE arithmetic, no reassociation, so a run's
    numbers are reproducible and independent of its batch). numba caches the machine code in
    ``enrs/engine/__pycache__`` beside this file, or, when that is read-only, in its user-wide
    cache directory (``NUMBA_CACHE_DIR`` overrides both); when no cache location is writable the
    kernel is compiled in memory each process. Without numba, None (the numpy path).
    """
    if "kernel" in _KERNEL:
        return _KERNEL["kernel"]
    try:
        import numba  # noqa: F401 - only to record why the numpy path is in use
    except ImportError as exc:  # numba is a dependency, but the numpy path stays complete without it
        _KERNEL.update(kernel=None, error=repr(exc))
        return None
    kernel = _jit(_joseph_kernel)
    _KERNEL.update(kernel=kernel, error=None)
    return kernel


def warm_compiled(dtype, update: bool = True) -> None:
    """Compile (or load from numba's cache) the kernels for ``dtype`` now, if they are in use.

    Called before forking workers, so that they inherit the machine code instead of each
    loading or compiling it. ``update``: the scalar update's too (not only the NEES's).
    """
    if not USE_COMPILED:
        return
    if nees_kernel() is not None:
        nees(np.eye(2)[None].copy(), np.ones((1, 2)), compiled=True)
    if not update or compiled_kernel() is None:  # a problem without updates never loads the update's
        return
    dt = np.dtype(dtype)
    P = np.eye(2, dtype=dt)[None].copy()
    ScalarUpdater(1, 2, dt, compiled=True).update(np.zeros((1, 2), dt), P, np.array([0]), np.ones((1, 1), dt),
                                                  np.ones(1, dt), 1.0, np.empty_like(P))


def _joseph_kernel(x, P, cols, h, r, R, iperm, rows, s_out):  # pragma: no cover - compiled
    """:func:`_joseph_cols` run by run, in loops (compiled by :func:`compiled_kernel`).

    The sums run in the order of the numpy products (over ``cols`` for u and s, the two terms
    of the rank-2 product in turn), each run on its own numbers only.
    """
    B = P.shape[0]
    n = P.shape[1]
    m = cols.shape[0]
    for b in range(B):
        u = rows[b, 0]
        k = rows[b, 1]
        w = rows[b, 2]
        Pb = P[b]
        for j in range(n):
            u[j] = 0.0
        for c in range(m):  # u = h^T P[cols, :] (= (P h)^T, P symmetric)
            hc = h[b, c]
            row = Pb[cols[c]]
            for j in range(n):
                u[j] += hc * row[j]
        acc = u[cols[0]] * h[b, 0]
        for c in range(1, m):
            acc += u[cols[c]] * h[b, c]
        s = acc + R
        s_out[b] = s
        for j in range(n):
            k[j] = u[j] / s
        rb = r[b]
        for i in range(n):
            x[b, i] += k[iperm[i]] * rb
        for j in range(n):
            w[j] = u[j] - k[j] * s
        for i in range(n):  # P -= k u^T + (u - k s) k^T
            ki = k[i]
            wi = w[i]
            row = Pb[i]
            for j in range(n):
                row[j] -= ki * u[j] + wi * k[j]


def _joseph_cols(x, P, cols, h, r, R, work, rows, iperm=None):
    """The update of :func:`joseph_scalar_update` over the columns ``cols`` (per-run products).

    ``P`` may be in a permuted order: ``cols`` are then its (permuted) positions, and ``iperm``
    maps the gain back to the state order of ``x``. Written as P+ = P - [k, u - k s] [u; k]^T
    with u, k and u - k s computed straight into the rows of one buffer (B, 3, n).
    """
    u = rows[:, 0:1, :]
    k = rows[:, 1, :]
    np.matmul(h[:, None, :], np.take(P, cols, axis=1), out=u)  # h^T P = (P h)^T, P symmetric
    s = np.matmul(np.take(u, cols, axis=2), h[:, :, None])[:, 0, 0] + P.dtype.type(R)
    np.divide(u[:, 0, :], s[:, None], out=k)
    x += (k if iperm is None else np.take(k, iperm, axis=1)) * r[:, None]
    np.multiply(k, s[:, None], out=rows[:, 2])
    np.subtract(u[:, 0, :], rows[:, 2], out=rows[:, 2])
    np.matmul(np.swapaxes(rows[:, 1:3], 1, 2), rows[:, 0:2], out=work)
    P -= work
    return s
