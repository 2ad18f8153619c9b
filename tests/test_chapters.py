"""enrs.report.chapters: the helpers of the narrative chapters (filter map, R rule, demo, Jacobian checks)."""

from __future__ import annotations

import numpy as np
import pytest

from enrs.models import dgps, gps
from enrs.report import chapters
from enrs.study.config import list_configs, load_config


def test_filter_map_counts_are_the_sums_of_the_built_blocks():
    assert sorted(chapters.filter_map().index) == sorted(chapters.THESIS_ORDER)  # the thesis' twelve
    df = chapters.filter_map(list_configs())
    assert sorted(df.index) == list_configs()
    for name, row in df.iterrows():
        cfg = load_config(name)
        assert row["n truth"] == sum(len(chapters.block_states(b.block)) for b in cfg.truth)
        assert row["n filter"] == sum(len(chapters.block_states(b.block)) for b in cfg.filter)
        # The thesis names each filter by its state count (48-ENRS, 22-DGPS-1, ...).
        assert row["n filter"] == int(name.split("-")[0])
        assert row["n filter"] <= row["n truth"]


def test_config_states_filter_is_subset_of_truth_by_name():
    truth, filt = chapters.config_states("48-ENRS")
    assert set(filt.names) <= set(truth.names)
    assert len(truth) == 89 and len(filt) == 48


def test_unknown_block_is_a_clear_error():
    with pytest.raises(ValueError, match="INS42"):
        chapters.block_states("INS42")


def test_prior_variance_markov_is_q_tau_over_two():
    m = gps.model()
    e = gps.parameters().entry("gps_sv1_ion")
    assert chapters.prior_variance(m, "gps_sv1_ion", "stationary") == pytest.approx(e.q_truth * e.tau_s / 2)
    assert chapters.prior_variance(m, "gps_sv1_ion", "P0") == pytest.approx(e.p0)
    bias = chapters.prior_variance(m, "gps_sv1_clk", "stationary")
    assert bias == chapters.prior_variance(m, "gps_sv1_clk")
    with pytest.raises(ValueError, match="bogus"):
        chapters.prior_variance(m, "gps_sv1_ion", "bogus")


def test_r_starting_guess_adds_weighted_variances():
    m = dgps.model()
    coef = {"dgps_sv1_trop": -1.0, "dgps_sv1_ion": -1.0, "dgps_sv1_x": 0.6, "dgps_sv1_y": 0.8}
    df = chapters.r_starting_guess(m, coef, 9.0)
    expect = 9.0 + sum(c**2 * m.P0()[m.states.index(n), m.states.index(n)] for n, c in coef.items())
    assert df.loc["total", "contribution"] == pytest.approx(expect)
    with pytest.raises(ValueError, match="-1"):
        chapters.r_starting_guess(m, coef, -1)


def test_reduction_demo_matched_vs_reduced():
    out = chapters.reduction_demo(runs=40, seed=3, span=1800.0)
    labels = [k for k in out if k != "times"]
    full, naive, rule = (out[k] for k in labels)
    ratio = lambda c: c["avg_sigma_true"] / c["avg_sigma_filter"]  # noqa: E731
    assert 0.75 < ratio(full) < 1.3  # the matched full-order filter is consistent
    assert ratio(naive) > 2.0  # dropping a measured error state without tuning: overconfident
    assert ratio(rule) < ratio(naive)  # the sec. 2.4 rule moves the right way
    assert rule["R_filter"] == pytest.approx(9.0 + 25.0)


class _Quadratic:
    """A stand-in measurement: h(x) = a.x + 0.5 x^T B x with an exact gradient."""

    def __init__(self, n=5, seed=0):
        rng = np.random.default_rng(seed)
        self.a = rng.standard_normal(n)
        B = rng.standard_normal((n, n))
        self.B = B + B.T
        self.name = "quad"
        from enrs.models.states import State, StateSet

        self.filter_states = StateSet("Q", tuple(State(f"s{i}", "", "", "") for i in range(n)))

    def function(self, k, ch, x, which="filter"):
        x = np.atleast_2d(x)
        return x @ self.a + 0.5 * np.einsum("ri,ij,rj->r", x, self.B, x)

    def predict(self, k, ch, x, x_prev=None):
        x = np.atleast_2d(x)
        return self.function(k, ch, x), self.a + x @ self.B


def test_jacobian_check_and_h_row_on_exact_gradient():
    q = _Quadratic()
    x = np.linspace(-1, 1, 5)
    res = chapters.jacobian_check(q, 0, 0, x)
    assert res["max_rel_error"] < 1e-8
    row = chapters.h_row(q, 0, 0)
    np.testing.assert_allclose(row.values, q.a)


def test_rate_gradient_corrected_matches_finite_difference_printed_does_not():
    d = np.array([3.0e7, -4.0e7, 5.0e7])
    w = np.array([1200.0, 300.0, -2500.0])
    rate = lambda dd: (dd @ w) / np.linalg.norm(dd)  # noqa: E731
    h = 1.0
    fd = np.array([(rate(d + h * e) - rate(d - h * e)) / (2 * h) for e in np.eye(3)])
    good = chapters.rate_position_gradient(d, w)
    bad = chapters.rate_position_gradient(d, w, printed=True)
    np.testing.assert_allclose(good, fd, rtol=1e-6)
    assert np.abs(bad - fd).max() > 1e3 * np.abs(fd).max()
