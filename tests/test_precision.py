"""Section 5.1.1: single precision loses the large receiver clock bias; the reduced variance cures it.

One small study (full-order 63-state DGPS filter, 3 runs, first 30 minutes) in the four
combinations float32/float64 x clock variance scale 1/1e-4, shared by the tests.
"""

import numpy as np
import pytest

from enrs.study import precision

pytestmark = pytest.mark.xdist_group("precision")


@pytest.fixture(scope="module")
def study():
    from enrs.engine import FilterHealthWarning

    # Of the four combinations only float32 with the full clock variance diverges, and says so.
    with pytest.warns(FilterHealthWarning, match="^63-DGPS: NEES far above its chi-square band") as record:
        ds = precision.precision_study(precision.FULL_ORDER_DGPS, runs=3, duration=1800.0, seed=7)
    assert len(record) == 1
    return ds


def _late(ds, var, prec, scale):
    t = ds["time"].values
    return float(ds[var].sel(precision=prec, scale=scale).values[t >= 900.0].mean())


def test_full_order_config_is_the_truth_model():
    cfg = precision.full_order_dgps_config()
    assert [b.block for b in cfg.filter] == [b.block for b in cfg.truth] == ["INS41", "DGPS22"]
    assert precision.clock_bias_state(cfg) == "dgps_clk_b"
    assert all(m.R_filter is None for m in cfg.measurements)  # full order: truth R (sec. 5.6)


def test_float32_full_clock_variance_loses_the_clock_and_the_navigation(study):
    f64 = _late(study, "clock_sigma_true", "float64", 1.0)
    f32 = _late(study, "clock_sigma_true", "float32", 1.0)
    assert f32 > 10 * f64
    # the filter does not know: its sigma stays that of the double-precision filter (divergence)
    assert _late(study, "clock_sigma_filter", "float32", 1.0) < 1.5 * _late(study, "clock_sigma_filter",
                                                                             "float64", 1.0)
    assert _late(study, "clock_nees", "float32", 1.0) > 50 * _late(study, "clock_nees", "float64", 1.0)
    # and the clock error leaks into the position: altitude sigma_true several times larger
    alt = study["table"].sel(quantity="altitude")
    assert float(alt.sel(precision="float32", scale=1.0)) > 3 * float(alt.sel(precision="float64", scale=1.0))


def test_reduced_clock_variance_cures_single_precision(study):
    f64 = _late(study, "clock_sigma_true", "float64", 1e-4)
    f32 = _late(study, "clock_sigma_true", "float32", 1e-4)
    assert f32 < 2.0 * f64
    t64 = study["table"].sel(precision="float64", scale=1e-4).values
    t32 = study["table"].sel(precision="float32", scale=1e-4).values
    assert np.all(t32 < 1.5 * t64)


def test_error_dynamics_do_not_depend_on_the_clock_magnitude_in_double(study):
    # linear filter: the estimation error is independent of the true state, so scaling the clock's
    # initial variance changes nothing but round-off in float64
    # (after the first pseudorange update; before it the error is minus the initial truth draw)
    a = study["clock_sigma_true"].sel(precision="float64", time=slice(20.0, None))
    # (float64 round-off at a 1e9 ft bias is still ~1e-5 ft per operation: allow 1e-3 ft)
    np.testing.assert_allclose(a.sel(scale=1e-4), a.sel(scale=1.0), rtol=1e-3, atol=1e-3)
    q = study["table"].sel(precision="float64", quantity=["latitude", "longitude", "altitude",
                                                             "east_velocity", "north_velocity"])
    np.testing.assert_allclose(q.sel(scale=1e-4), q.sel(scale=1.0), rtol=1e-3)
    # while the true bias is exactly 100 times smaller (sqrt of 1e-4), same draws
    tr = study["clock_truth"]
    np.testing.assert_allclose(tr.sel(scale=1e-4), 1e-2 * tr.sel(scale=1.0), rtol=1e-9)


def test_single_precision_loss_is_of_the_order_of_float32_spacing(study):
    # the float32 error with the full variance is round-off: of the order of the float32
    # spacing at the clock-bias magnitude, not of the filter's sigma
    t = study["time"].values
    late = t >= 900.0
    mag = np.sqrt(np.mean(study["clock_truth"].sel(scale=1.0).values[:, late] ** 2, axis=0))
    ulp = precision.float32_spacing(mag).mean()
    f32 = _late(study, "clock_sigma_true", "float32", 1.0)
    assert 0.1 * ulp < f32 < 30 * ulp


def test_study_table_has_a_row_per_combination(study):
    tab = precision.study_table(study)
    assert len(tab) == 4
    assert set(tab.index.get_level_values(0)) == {"float32", "float64"}


def test_float32_spacing():
    assert precision.float32_spacing(1.5e9) == 128.0
    assert precision.float32_spacing(1.0) == pytest.approx(2.0**-23)


@pytest.mark.parametrize(
    "kw, match",
    [({"runs": 1}, "runs"), ({"precisions": ("float16",)}, "float16"), ({"scales": (0.0,)}, "scale")],
)
def test_bad_arguments_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        precision.precision_study("22-DGPS-P", **{"runs": 2, **kw})


def test_config_without_clock_is_refused():
    with pytest.raises(ValueError, match="46-CIRIS-P"):
        precision.precision_study("46-CIRIS-P", runs=2, duration=60.0)


# ---------------------------------------------------------------------------
# The engine tells a diverging filter (issue 11, item 5)
# ---------------------------------------------------------------------------
def _nrs97(precision_name: str, check_psd: bool):
    """97-NRS (full order) with the full clock variances (scale 1), the first 10 minutes."""
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config("97-NRS").with_overrides(duration=600.0, precision=precision_name,
                                               clock_variance_scale=1.0)
    return cfg, build_problem(cfg, check_psd=check_psd)


def test_float32_97_nrs_with_full_clock_variance_warns_of_divergence():
    import dataclasses

    from enrs.engine import FilterHealthWarning, prepare, run_monte_carlo

    _, prob = _nrs97("float32", check_psd=True)
    prep = prepare(prob)
    with pytest.warns(FilterHealthWarning) as record:
        mc = run_monte_carlo(prep, runs=3, seed=1991)
    msgs = sorted(str(w.message) for w in record)
    assert len(msgs) == 2 and all(m.startswith("97-NRS: ") for m in msgs)
    assert "NEES far above its chi-square band" in msgs[0] and "lost positive definiteness" in msgs[1]
    h = mc.info["health"]
    # P's normalized smallest eigenvalue goes to about -1.4e3 at the first pseudorange updates
    assert h["psd_lost"] and h["min_eig"] < -100.0 and h["min_eig_time"] <= 60.0
    assert f"{h['min_eig']:.3g} at t = {h['min_eig_time']:g} s" in msgs[1]
    assert h["nees_out_of_band"] and h["nees_ratio_max"] > 100 and h["nees_high_share"] >= 0.1
    # without the eigenvalue check the NEES still tells; min_eig is then not computed at all
    with pytest.warns(FilterHealthWarning, match="NEES far above") as record:
        mc = run_monte_carlo(prepare(dataclasses.replace(prob, check_psd=False)), runs=3, seed=1991)
    assert len(record) == 1 and np.isnan(mc.min_eig).all() and not mc.info["health"]["psd_checked"]


def test_float64_97_nrs_does_not_warn_and_carries_min_eig_into_the_results():
    import warnings

    from enrs.engine import FilterHealthWarning, run_monte_carlo
    from enrs.study.results import to_dataset

    cfg, prob = _nrs97("float64", check_psd=True)
    assert prob.check_psd
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterHealthWarning)
        mc = run_monte_carlo(prob, runs=10, seed=1991)
    h = mc.info["health"]
    assert h["warnings"] == [] and not h["psd_lost"] and 0.5 < h["nees_ratio_median"] < 2.0
    ds = to_dataset(mc, cfg)
    assert np.isfinite(ds["min_eig"].values).all() and np.array_equal(ds["min_eig"].values, mc.min_eig)
    assert ds["min_eig"].values.min() > -h["psd_tolerance"]


def test_a_cached_diverged_result_warns_again_when_loaded(tmp_path):
    """The store re-issues the health warnings: a cache hit must not hide a diverged filter."""
    from enrs.engine import FilterHealthWarning
    from enrs.study import results

    cfg, prob = _nrs97("float32", check_psd=True)
    cfg = cfg.with_overrides(runs=3)
    with pytest.warns(FilterHealthWarning):
        _, cached = results.load_or_run(cfg, directory=tmp_path, problem=prob, check_psd=True)
    assert not cached
    with pytest.warns(FilterHealthWarning) as record:
        _, cached = results.load_or_run(cfg, directory=tmp_path, check_psd=True)
    assert cached
    msgs = sorted(str(w.message) for w in record)
    assert len(msgs) == 2 and "NEES far above" in msgs[0] and "lost positive definiteness" in msgs[1]
