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

import numpy as np

from enrs.engine.prepare import _BlockDisc


def _propagate_cov(P: np.ndarray, disc: list[_BlockDisc], j: int, work: np.ndarray) -> None:
    """P <- Phi P Phi^T + Qd in place, block by block (Phi block diagonal)."""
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


def _propagate_x(x: np.ndarray, disc: list[_BlockDisc], j: int) -> np.ndarray:
    out = np.empty_like(x)
    for b in disc:
        phi, _ = b.at(j)
        if b.diag:
            out[:, b.sl] = x[:, b.sl] * np.diagonal(phi)
        else:
            out[:, b.sl] = np.matmul(phi, x[:, b.sl, None])[..., 0]
    return out


def _truth_step(x: np.ndarray, disc: list[_BlockDisc], j: int, normals: np.ndarray) -> np.ndarray:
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
    d = np.sqrt(np.take(diag, keep, axis=1))
    C = np.take(np.take(P, keep, axis=1), keep, axis=2) / d[:, :, None] / d[:, None, :]
    en = np.take(e, keep, axis=1) / d
    try:
        sol = np.linalg.solve(C, en[:, :, None])
    except np.linalg.LinAlgError:
        if B == 1:
            return np.full(1, np.nan)
        return np.concatenate([_nees(P[b:b + 1], diag[b:b + 1], e[b:b + 1]) for b in range(B)])
    return np.matmul(en[:, None, :], sol)[:, 0, 0]
