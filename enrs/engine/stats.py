"""Monte Carlo statistics of the thesis: mean error (D.1), sigma_true (D.2), sigma_filter.

For N runs with errors e_j(t_i) = x_hat_j(t_i) - x_true_j(t_i) (eq. D.1, estimate minus
truth):

* mean error       M_e(t_i) = (1/N) sum_j e_j(t_i)                               (D.1)
* true sigma       sigma_true(t_i) = sqrt( (sum_j e_j^2 - N M_e^2) / (N - 1) )   (D.2, corrected)
* filter sigma     the filter's own sqrt(P_ii(t_i)), averaged over the runs.

Eq. (D.2) is printed as sqrt( (1/(N-1)) sum e^2 - (1/N) M_e^2 ); the unbiased sample
variance (Maybeck vol. 1, eq. 6-80) subtracts N/(N-1) M_e^2. The corrected form is used;
``printed=True`` gives the printed one (the configuration reading ``d2_form``,
docs/notes/readings.md). For covariance analysis, which gives the exact sigma and mean,
:func:`expected_sigma_true` is the root of the expected square of either estimator over N runs:
sigma for the unbiased form, sqrt(sigma^2 (1 + 1/(N-1) - 1/N^2) + mu^2 (N/(N-1) - 1/N)) for the
printed one.

The Chapter V tables give, for each output quantity, the *temporal average* of sigma_true
over the 2-hour profile ("the scalar temporal average is simply the average of the ensemble
average", section 5.2.1): :func:`temporal_average` over the stored times, all of them by
default; ``t_start`` averages from that time on (the reading ``average_window``).

Confidence intervals for sigma_true from N runs use (N-1) s^2 / sigma^2 ~ chi^2(N-1)
(Gaussian errors). For a filter whose model equals the truth, N times the run-averaged NEES
is chi^2(N n) at each time (Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "TABLE_KEYS",
    "mean_error",
    "sigma_true",
    "expected_sigma_true",
    "mean_sigma_filter",
    "temporal_average",
    "sigma_true_ci",
    "nees_bounds",
    "summarize",
    "table_row",
]


def _chi2():
    # scipy.stats costs about 1.2 s of import; every notebook kernel imports this module, few need it.
    from scipy.stats import chi2

    return chi2


#: Output quantity (enrs.models.errormap.OUTPUT_NAMES) -> key of the table row (units in the key).
TABLE_KEYS = {
    "latitude": "latitude_ft",
    "longitude": "longitude_ft",
    "altitude": "altitude_ft",
    "east_velocity": "east_vel_fps",
    "north_velocity": "north_vel_fps",
    "up_velocity": "up_vel_fps",
    "east_tilt": "east_tilt_arcsec",
    "north_tilt": "north_tilt_arcsec",
    "azimuth": "azimuth_arcsec",
}


def _runs(e: np.ndarray) -> int:
    n = np.asarray(e).shape[0]
    if n < 2:
        raise ValueError(f"sigma_true needs at least 2 runs, got {n}")
    return n


def mean_error(e: np.ndarray) -> np.ndarray:
    """Eq. D.1: the ensemble mean of the errors over the run axis (axis 0)."""
    return np.mean(np.asarray(e, float), axis=0)


def sigma_true(e: np.ndarray, printed: bool = False) -> np.ndarray:
    """Eq. D.2: the true standard deviation over the run axis (axis 0).

    Parameters
    ----------
    e : ndarray (N, ...)
        Errors x_hat - x_true of N runs.
    printed : bool
        Use the formula as printed in the thesis (subtracting M^2 / N) instead of the
        unbiased sample variance (subtracting N M^2 / (N - 1)).
    """
    e = np.asarray(e, float)
    N = _runs(e)
    M = e.mean(axis=0)
    s2 = (e**2).sum(axis=0) / (N - 1)
    s2 = s2 - (M**2 / N if printed else N * M**2 / (N - 1))
    return np.sqrt(np.clip(s2, 0.0, None))


def expected_sigma_true(sigma: np.ndarray, mean: np.ndarray | float = 0.0, n_runs: int = 10,
                        printed: bool = False) -> np.ndarray:
    """Root of the expected square of the eq. D.2 estimator over ``n_runs`` independent runs.

    For errors of exact standard deviation ``sigma`` and mean ``mean`` (covariance analysis),
    ``E[s^2] = sigma^2`` for the unbiased form, and for the printed form (subtracting M^2 / N)
    ``E[s^2] = sigma^2 (N/(N-1) - 1/N^2) + mean^2 (N/(N-1) - 1/N)``, since
    ``E[sum e^2] = N (sigma^2 + mean^2)`` and ``E[M^2] = sigma^2 / N + mean^2``.

    Parameters
    ----------
    sigma, mean : array_like
        Exact standard deviation and mean of the errors (broadcast together).
    n_runs : int
        N, the runs of the Monte Carlo whose estimator is meant (>= 2).
    printed : bool
        The printed form of eq. D.2 instead of the unbiased one.
    """
    if isinstance(n_runs, bool) or int(n_runs) != n_runs or n_runs < 2:
        raise ValueError(f"n_runs must be an integer >= 2, got {n_runs!r}")
    s, m = np.broadcast_arrays(np.asarray(sigma, float), np.asarray(mean, float))
    if not printed:
        return s.copy()
    N = float(n_runs)
    return np.sqrt(s**2 * (N / (N - 1) - 1 / N**2) + m**2 * (N / (N - 1) - 1 / N))


def mean_sigma_filter(sigma: np.ndarray) -> np.ndarray:
    """The filter's standard deviation averaged over the run axis (axis 0)."""
    return np.mean(np.asarray(sigma, float), axis=0)


def temporal_average(x: np.ndarray, times: np.ndarray | None = None, t_start: float | None = None,
                     axis: int = 0) -> np.ndarray:
    """Average over the stored times (uniform grid), optionally from ``t_start`` on.

    The tables average every stored time of the 2-hour profile, t = 0 included
    (see docs/notes/engine.md for the effect of dropping the initial transient).
    """
    x = np.asarray(x, float)
    if t_start is None:
        return x.mean(axis=axis)
    if times is None:
        raise ValueError("t_start needs the times")
    keep = np.asarray(times) >= t_start
    if not keep.any():
        raise ValueError(f"no stored time at or after t_start = {t_start!r}")
    return np.compress(keep, x, axis=axis).mean(axis=axis)


def sigma_true_ci(s: np.ndarray, n_runs: int, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Confidence interval of the true sigma given a sample sigma ``s`` from ``n_runs`` runs.

    (N-1) s^2 / sigma^2 ~ chi^2(N-1), so sigma is in
    [s sqrt((N-1)/chi2_{(1+level)/2}), s sqrt((N-1)/chi2_{(1-level)/2})].
    For a temporal average of sigma_true the same factors are a conservative interval
    (the time samples are correlated, not independent).
    """
    if n_runs < 2:
        raise ValueError(f"a confidence interval needs at least 2 runs, got {n_runs}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    dof = n_runs - 1
    chi2 = _chi2()
    lo = np.sqrt(dof / chi2.ppf(0.5 + level / 2, dof))
    hi = np.sqrt(dof / chi2.ppf(0.5 - level / 2, dof))
    s = np.asarray(s, float)
    return s * lo, s * hi


def nees_bounds(n_states: int, n_runs: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the run-averaged NEES of a consistent filter at one time."""
    dof = n_states * n_runs
    chi2 = _chi2()
    return (float(chi2.ppf(0.5 - level / 2, dof) / n_runs),
            float(chi2.ppf(0.5 + level / 2, dof) / n_runs))


def summarize(ds, t_start: float | None = None, printed: bool = False):
    """Per-time statistics and their temporal averages from a results Dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        As written by :func:`enrs.study.results.to_dataset` (dims run, time, state, quantity).
    t_start : float, optional
        Average only from this time on.
    printed : bool
        Use eq. D.2 as printed.

    Returns
    -------
    xarray.Dataset
        ``mean_error``, ``sigma_true``, ``sigma_filter`` over (time, state) and
        ``q_mean_error``, ``q_sigma_true``, ``q_sigma_filter`` over (time, quantity);
        ``*_avg`` their temporal averages; ``q_sigma_true_avg_lo/hi`` the 95% interval.
    """
    import xarray as xr

    N = ds.sizes["run"]
    times = ds["time"].values
    out = xr.Dataset(coords={k: ds[k] for k in ("time", "state", "quantity") if k in ds.coords})
    pairs = [("", "error", "sigma_filter", ("time", "state"))]
    if "q_error" in ds and ds.sizes.get("quantity", 0):
        pairs.append(("q_", "q_error", "q_sigma_filter", ("time", "quantity")))
    for prefix, ename, sname, dims in pairs:
        e = ds[ename].values
        out[prefix + "mean_error"] = (dims, mean_error(e))
        out[prefix + "sigma_true"] = (dims, sigma_true(e, printed=printed))
        out[prefix + "sigma_filter"] = (dims, mean_sigma_filter(ds[sname].values))
        for v in ("mean_error", "sigma_true", "sigma_filter"):
            out[prefix + v + "_avg"] = (dims[1:], temporal_average(out[prefix + v].values, times, t_start))
        lo, hi = sigma_true_ci(out[prefix + "sigma_true_avg"].values, N)
        out[prefix + "sigma_true_avg_lo"] = (dims[1:], lo)
        out[prefix + "sigma_true_avg_hi"] = (dims[1:], hi)
    if "nees" in ds:
        out["nees_mean"] = (("time",), np.nanmean(ds["nees"].values, axis=0))
    out.attrs.update(runs=N, t_start=-1.0 if t_start is None else float(t_start),
                     d2_formula="printed" if printed else "corrected")
    return out


def table_row(ds, t_start: float | None = None, printed: bool = False) -> dict[str, float]:
    """The Chapter V table row: temporal average of sigma_true of each output quantity.

    Parameters
    ----------
    ds : xarray.Dataset
        A Monte Carlo result (:func:`enrs.study.results.to_dataset`).
    t_start : float, optional
        Average from this time on (default every stored time, t = 0 included).
    printed : bool
        Eq. D.2 as printed instead of the unbiased form.

    Keys are :data:`TABLE_KEYS` values (latitude_ft, ..., azimuth_arcsec).
    """
    if "quantity" not in ds.coords or not ds.sizes.get("quantity", 0):
        raise ValueError("the result has no output quantities (no errormap for this model)")
    e = ds["q_error"].values
    s = temporal_average(sigma_true(e, printed=printed), ds["time"].values, t_start)
    names = [str(q) for q in ds["quantity"].values]
    return {TABLE_KEYS.get(n, n): float(v) for n, v in zip(names, s, strict=True)}
