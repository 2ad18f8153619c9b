"""Covariance propagation without sampling: the free-inertial P(t) of a model along a trajectory.

The home of covariance analysis (Maybeck vol. 1 sec. 6.8): propagation of P through the same
Phi_k, Qd_k the Monte Carlo uses.
"""

from __future__ import annotations

import numpy as np

from enrs.engine.discretize import discretize_along, step_indices


def covariance_history(model, traj, dt_step: float = 10.0, every: int = 1):
    """Free-inertial covariance P(t) of ``model`` along ``traj`` (no measurements).

    Parameters
    ----------
    model : ErrorModel
    traj : Trajectory
    dt_step : float
        Propagation step, s (exact discretization per step, F held at the step start).
    every : int
        Keep every ``every``-th step.

    Returns
    -------
    t : ndarray (m,)
        Times, s since the start (t[0] = 0 holds P0).
    P : ndarray (m, n, n)
    """
    Phi, Qd = discretize_along(model, traj, dt_step)
    ks = step_indices(traj, dt_step)
    P = np.array(model.P0(), dtype=float)
    out, times = [P], [0.0]
    for j in range(len(Phi)):
        P = Phi[j] @ P @ Phi[j].T + Qd[j]
        if (j + 1) % every == 0:
            out.append(P)
            times.append(float(traj.t[ks[j]] - traj.t[0] + dt_step))
    return np.array(times), np.array(out)
