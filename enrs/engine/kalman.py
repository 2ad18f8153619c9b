"""Batched filter arithmetic: propagation of x and P block by block, scalar Joseph updates, NEES.

Every function works on a leading batch axis of runs (x (B, n), P (B, n, n)).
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
    nz = np.flatnonzero(np.any(H != 0, axis=0))  # H rows are sparse: a few position/aiding states
    Hn = H[:, nz, None]
    u = np.matmul(P[:, :, nz], Hn)[..., 0]  # P h (P symmetric)
    s = np.matmul(u[:, None, nz], Hn)[:, 0, 0] + dtype.type(R)
    k = u / s[:, None]
    x += k * r[:, None]
    if work is None:
        work = np.empty_like(P)
    left = np.stack([-k, k * s[:, None] - u], axis=2)  # (B, n, 2)
    right = np.stack([u, k], axis=1)  # (B, 2, n)
    np.matmul(left, right, out=work)
    P += work
    return s



def _nees(P: np.ndarray, diag: np.ndarray, e: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per run, over the states with positive variance, on the correlation matrix.

    States the filter holds exactly (zero variance, e.g. P0 = 0 and no noise) are left out;
    normalizing by the standard deviations keeps the solve well conditioned across units.
    """
    keep = np.all(diag > 0, axis=0)
    d = np.sqrt(diag[:, keep])
    C = P[:, keep][:, :, keep] / d[:, :, None] / d[:, None, :]
    en = e[:, keep] / d
    try:
        sol = np.linalg.solve(C, en[:, :, None])[..., 0]
    except np.linalg.LinAlgError:
        return np.full(e.shape[0], np.nan)
    return np.einsum("bi,bi->b", en, sol)
