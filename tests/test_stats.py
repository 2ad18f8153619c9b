"""Statistics of eqs. D.1-D.2, temporal averages, confidence intervals and NEES bounds."""

from __future__ import annotations

import numpy as np
import pytest

from enrs.engine import stats


def test_mean_error_and_sigma_true_are_the_sample_moments():
    rng = np.random.default_rng(0)
    e = rng.normal(3.0, 2.0, size=(10, 50, 4))
    np.testing.assert_allclose(stats.mean_error(e), e.mean(axis=0))
    np.testing.assert_allclose(stats.sigma_true(e), e.std(axis=0, ddof=1), rtol=1e-12)
    # The printed eq. D.2 (subtracting M^2 / N) overstates sigma when the mean error is not zero.
    assert np.all(stats.sigma_true(e, printed=True) > stats.sigma_true(e))
    z = e - e.mean(axis=0)
    np.testing.assert_allclose(stats.sigma_true(z, printed=True), stats.sigma_true(z), rtol=1e-9)


def test_sigma_true_is_unbiased_in_variance():
    rng = np.random.default_rng(1)
    e = rng.normal(5.0, 1.5, size=(10, 20000))
    assert np.mean(stats.sigma_true(e) ** 2) == pytest.approx(1.5**2, rel=0.02)


def test_sigma_true_confidence_interval_has_its_coverage():
    rng = np.random.default_rng(2)
    N, trials, sigma = 10, 20000, 3.0
    s = rng.normal(0.0, sigma, size=(N, trials)).std(axis=0, ddof=1)
    lo, hi = stats.sigma_true_ci(s, N, level=0.95)
    cover = np.mean((lo <= sigma) & (sigma <= hi))
    assert cover == pytest.approx(0.95, abs=0.01)
    assert np.all(lo < s) and np.all(s < hi)
    with pytest.raises(ValueError, match="2 runs"):
        stats.sigma_true_ci(s, 1)
    with pytest.raises(ValueError, match="level"):
        stats.sigma_true_ci(s, 10, level=1.5)


def test_nees_bounds_cover_a_consistent_estimator():
    rng = np.random.default_rng(3)
    n, N = 6, 10
    nees = (rng.standard_normal((N, 4000, n)) ** 2).sum(axis=2).mean(axis=0)
    lo, hi = stats.nees_bounds(n, N, level=0.95)
    assert lo < n < hi
    assert np.mean((nees >= lo) & (nees <= hi)) == pytest.approx(0.95, abs=0.015)


def test_temporal_average_and_start_time():
    t = np.arange(0.0, 100.0, 10.0)
    x = np.vstack([t, 2 * t]).T
    np.testing.assert_allclose(stats.temporal_average(x), [45.0, 90.0])
    np.testing.assert_allclose(stats.temporal_average(x, t, t_start=50.0), [70.0, 140.0])
    with pytest.raises(ValueError, match="t_start"):
        stats.temporal_average(x, t, t_start=1e3)
    with pytest.raises(ValueError, match="at least 2 runs"):
        stats.sigma_true(np.zeros((1, 3)))


def _dataset(N=8, T=30):
    import xarray as xr

    rng = np.random.default_rng(4)
    names = list(stats.TABLE_KEYS)
    sig = np.linspace(1.0, 9.0, len(names))
    qe = rng.standard_normal((N, T, len(names))) * sig
    return xr.Dataset(
        {
            "error": (("run", "time", "state"), rng.standard_normal((N, T, 2))),
            "sigma_filter": (("run", "time", "state"), np.ones((N, T, 2))),
            "q_error": (("run", "time", "quantity"), qe),
            "q_sigma_filter": (("run", "time", "quantity"), np.broadcast_to(sig, (N, T, len(names)))),
            "nees": (("run", "time"), np.full((N, T), 2.0)),
        },
        coords={"run": np.arange(N), "time": np.arange(T) * 10.0, "state": ["a", "b"], "quantity": names},
    ), sig


def test_summarize_and_table_row():
    ds, sig = _dataset()
    s = stats.summarize(ds)
    np.testing.assert_allclose(s["q_sigma_filter_avg"].values, sig)
    assert np.all(s["q_sigma_true_avg_lo"] < s["q_sigma_true_avg"])
    assert np.all(s["q_sigma_true_avg"] < s["q_sigma_true_avg_hi"])
    row = stats.table_row(ds)
    assert list(row) == list(stats.TABLE_KEYS.values())
    np.testing.assert_allclose(list(row.values()), s["q_sigma_true_avg"].values)
    assert all(0.5 * a < b < 1.5 * a for a, b in zip(sig, row.values(), strict=True))


def test_table_row_options_change_only_their_reduction():
    """t_start drops the early stored times only; printed uses the printed D.2 at every time."""
    ds, _ = _dataset()
    t = ds["time"].values
    base = stats.table_row(ds)
    late = stats.table_row(ds, t_start=t[1])
    s = stats.sigma_true(ds["q_error"].values)
    np.testing.assert_allclose(list(late.values()), s[1:].mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(list(base.values()), s.mean(axis=0), rtol=1e-12)
    p = stats.table_row(ds, printed=True)
    sp = stats.sigma_true(ds["q_error"].values, printed=True)
    np.testing.assert_allclose(list(p.values()), sp.mean(axis=0), rtol=1e-12)
    assert all(a > b for a, b in zip(p.values(), base.values(), strict=True))


def test_expected_sigma_true_is_the_mean_square_of_each_estimator():
    """Covariance analysis' counterpart of eq. D.2: E[s^2] of the unbiased and printed forms."""
    rng = np.random.default_rng(5)
    N, trials, sigma, mu = 10, 200000, 2.0, 1.5
    e = rng.normal(mu, sigma, size=(N, trials))
    for printed in (False, True):
        ms = np.mean(stats.sigma_true(e, printed=printed) ** 2)
        expect = stats.expected_sigma_true(sigma, mu, N, printed=printed) ** 2
        assert ms == pytest.approx(float(expect), rel=0.01), printed
    # zero mean, N = 10: the printed form is sqrt(1 + 1/9 - 1/100) = 1.04934 times sigma
    assert float(stats.expected_sigma_true(1.0, 0.0, 10, printed=True)) == pytest.approx(1.049338, abs=1e-6)
    assert float(stats.expected_sigma_true(3.0, 7.0, 10)) == 3.0
    with pytest.raises(ValueError, match="n_runs"):
        stats.expected_sigma_true(1.0, 0.0, 1)
