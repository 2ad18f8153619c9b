"""Book helpers: thesis program, comparison tables, tuning tables, claim verdicts, appendix figures."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from enrs import report  # noqa: E402
from enrs.engine import stats  # noqa: E402


# --- confidence interval (report uses enrs.engine.stats.sigma_true_ci) -----------------------------------
def test_comparison_interval_is_the_stats_interval_and_covers_at_its_level():
    rng = np.random.default_rng(7)
    runs, trials = 10, 4000
    s = rng.standard_normal((trials, runs)).std(axis=1, ddof=1)
    lo, hi = stats.sigma_true_ci(s, runs)
    assert abs(np.mean((lo <= 1.0) & (1.0 <= hi)) - 0.95) < 0.015
    thesis = report.load_thesis_table()
    ours = thesis.loc[["89-ENRS"], list(report.QUANTITIES)].astype(float)
    t = report.comparison_table(ours, {"89-ENRS": 10})
    lo, hi = stats.sigma_true_ci(t["ours"].to_numpy(), 10)
    np.testing.assert_allclose(t["ci_low"], lo)
    np.testing.assert_allclose(t["ci_high"], hi)
    assert not hasattr(report, "sigma_interval")  # the duplicate is gone


def test_comparison_table_ratio_and_names():
    thesis = report.load_thesis_table()
    ours = thesis.loc[["89-ENRS"], list(report.QUANTITIES)] * 2.0
    t = report.comparison_table(ours, {"89-ENRS": 10})
    assert len(t) == 9
    np.testing.assert_allclose(t["ratio"], 2.0)
    assert not t["thesis_in_ci"].any()  # twice the thesis is outside a 10-run interval
    assert report.comparison_table(ours / 2.0, {"89-ENRS": 10})["thesis_in_ci"].all()
    with pytest.raises(ValueError, match="'99-XYZ'"):
        report.comparison_table(
            pd.DataFrame(ours.values, index=["99-XYZ"], columns=ours.columns), {"99-XYZ": 10}
        )


def test_panel_draws_five_traces():
    fig, ax = plt.subplots()
    t = np.linspace(0, 7200, 11)
    report.plot_panel(ax, t, np.zeros(11), np.ones(11), 2 * np.ones(11), "ft")
    assert len(ax.lines) == 5
    np.testing.assert_allclose(ax.lines[-1].get_ydata(), -2.0)
    plt.close(fig)


# --- thesis program -----------------------------------------------------------------------------
def test_thesis_configs_keep_thesis_counts_and_resize():
    full = report.thesis_configs()
    assert tuple(full) == report.THESIS_FILTERS
    assert full["48-ENRS"].runs == 25 and full["97-NRS"].runs == 10
    assert all(c.duration is None for c in full.values())
    small = report.thesis_configs(["48-ENRS"], runs=3, duration_s=120.0)
    assert small["48-ENRS"].runs == 3 and small["48-ENRS"].duration == 120.0
    assert small["48-ENRS"].key() != full["48-ENRS"].key()  # a resized run never reuses the file
    with pytest.raises(ValueError, match="'99-XYZ'"):
        report.thesis_configs(["99-XYZ"])
    with pytest.raises(ValueError, match="1"):
        report.thesis_configs(["48-ENRS"], runs=1)


def test_table_rows_follow_first_table():
    assert report.table_filters("5.1") == ("128-NRS",)
    assert report.table_filters("5.8") == report.THESIS_FILTERS
    assert "22-DGPS-1" in report.table_filters("5.6") and "46-CIRIS-P" not in report.table_filters("5.6")
    with pytest.raises(ValueError, match="'5.9'"):
        report.table_filters("5.9")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("results")
    ds = report.thesis_program(["46-CIRIS-P", "22-DGPS-P"], runs=2, duration_s=300.0, directory=d)
    return d, ds


def test_our_table_is_table_row_of_each_result_and_cached(tiny):
    d, ds = tiny
    t = report.our_table(ds)
    assert list(t.index) == ["22-DGPS-P", "46-CIRIS-P"]  # Table 5.8 order
    assert list(t.columns[:9]) == list(report.QUANTITIES)
    for name in t.index:
        row = stats.table_row(ds[name])
        np.testing.assert_allclose([t.loc[name, q] for q in report.QUANTITIES],
                                   [row[q] for q in report.QUANTITIES])
        assert t.loc[name, "runs"] == 2
    assert (t[list(report.QUANTITIES)].to_numpy() > 0).all()
    # the second call loads the files: identical numbers
    t2 = report.our_table(names=["46-CIRIS-P", "22-DGPS-P"], runs=2, duration_s=300.0, directory=d)
    pd.testing.assert_frame_equal(t[list(report.QUANTITIES)], t2[list(report.QUANTITIES)])


def test_wide_comparison_rows(tiny):
    _, ds = tiny
    ours = report.our_table(ds)
    w = report.wide_comparison(ours, "5.7")
    assert w.index[0] == ("CIRIS", "specification")
    assert set(w.index.get_level_values(0)) == {"CIRIS", "22-DGPS-P", "46-CIRIS-P"}
    r = w.loc[("46-CIRIS-P", "ratio")]
    np.testing.assert_allclose(r, w.loc[("46-CIRIS-P", "ours")] / w.loc[("46-CIRIS-P", "thesis")])
    assert (w.loc[("22-DGPS-P", "ci_low")] < w.loc[("22-DGPS-P", "ours")]).all()
    assert (w.loc[("22-DGPS-P", "ci_high")] > w.loc[("22-DGPS-P", "ours")]).all()
    with pytest.raises(ValueError, match="5.1"):
        report.wide_comparison(ours, "5.1")  # none of Table 5.1's filters was run
    html = report.style_comparison(w).to_html()
    assert "Latitude (ft)" in html


# --- tuning tables (Tables 5.9-5.13) from the configuration files and the model data -------------
def test_ins_tuning_table_is_the_config_values():
    t = report.ins_tuning_table()
    from enrs.study.config import load_config

    for name in ("48-ENRS", "22-DGPS-1", "46-CIRIS-2"):
        qa = dict(load_config(name).Q_filter_add)
        assert set(qa) == set(t["state"])
        for _, row in t.iterrows():
            assert row["Q_filter"] == qa[row["state"]]
    assert list(t["number"]) == sorted(t["number"])  # Table 5.9 numbering of the 20-state INS
    assert (t["thesis_Q_filter"] > 0).all()


def test_aiding_tuning_tables_match_models():
    from enrs.models import dgps, gps, rrs

    for mod, key in ((rrs, "5.10"), (gps, "5.11"), (dgps, "5.12")):
        t = report.aiding_tuning_table(key)
        ref = mod.tuning_table()
        np.testing.assert_allclose(t["Q_filter"], ref["Q_filter"])
        np.testing.assert_allclose(t["Q_truth"], ref["Q_truth"])
        assert "thesis_Q_filter" in t.columns
    with pytest.raises(ValueError, match="'5.99'"):
        report.aiding_tuning_table("5.99")


def test_r_tuning_table_from_configs():
    t = report.r_tuning_table().set_index("filter")
    from enrs.study.config import load_config

    for name in t.index:
        ms = {m.name: m for m in load_config(name).measurements}
        pr = ms.get("gps_pr") or ms.get("dgps_pr")
        expected = pr.R_filter if pr.R_filter is not None else (pr.R_truth if pr.R_truth is not None else 9.0)
        assert t.loc[name, "R_filter"] == expected
        assert t.loc[name, "R_truth"] == (pr.R_truth if pr.R_truth is not None else 9.0)
    assert {"69-NRS", "48-ENRS", "22-DGPS-1"} <= set(t.index)


# --- Chapter VI verdicts ---------------------------------------------------------------------
def _table(**rows):
    return pd.DataFrame({k: dict(zip(report.QUANTITIES, v, strict=False)) for k, v in rows.items()}).T


def test_accuracy_factor_and_alike_and_best():
    t = _table(A=[1.0] * 9, B=[2.0] * 5 + [4.0] * 4, C=[1.1] * 9)
    pos = report.QUANTITY_GROUPS["position"]
    assert report.accuracy_factor(t, ["A"], ["B"], pos) == pytest.approx(2.0)
    assert report.accuracy_factor(t, ["A", "C"], ["B"], report.QUANTITIES) == pytest.approx(2.0 / 1.1)
    assert report.accuracy_factor(t, ["B"], ["A"], pos) == pytest.approx(0.5)  # B is worse
    assert report.max_relative_difference(t, "C", "A", pos) == pytest.approx(0.1)
    assert report.best_margin(t, "A", pos) == pytest.approx(1.1)
    assert report.best_margin(t, "C", pos) == pytest.approx(1.0 / 1.1)
    with pytest.raises(ValueError, match="'Z'"):
        report.accuracy_factor(t, ["Z"], ["A"], pos)


def test_claims_file_and_verdicts_follow_the_numbers():
    claims = report.load_claims()
    assert set(claims["check"]) <= set(report.CHECKS)
    assert all(s.startswith("6.1") for s in claims["section"])
    thesis = report.load_thesis_table().drop(index="CIRIS")[list(report.QUANTITIES)].astype(float)
    v = report.claim_verdicts(thesis)
    # on the thesis' own numbers our value equals the thesis value
    comp = v["check"].isin(["better_than", "alike", "best"])
    np.testing.assert_allclose(v.loc[comp, "ours"], v.loc[comp, "thesis"])
    assert (v.loc[v["check"] == "judgment", "verdict"] == "").all()
    # make the 48-ENRS with velocity aiding better than without: claim C14 flips
    better = thesis.copy()
    better.loc["48-ENRS", list(report.QUANTITY_GROUPS["position"])] = 0.5
    assert report.claim_verdicts(better).loc["C14", "verdict"] == "not reproduced"
    assert v.loc["C14", "verdict"] == "reproduced"
    # speed claims use the wall times
    sec = {"97-NRS": 1.0, "128-NRS": 3.0}
    assert report.claim_verdicts(thesis, seconds=sec).loc["C03", "verdict"] == "reproduced"
    assert report.claim_verdicts(thesis, seconds={"97-NRS": 2.0, "128-NRS": 3.0}).loc["C03", "verdict"] == (
        "not reproduced")


def test_bad_claim_check_is_rejected():
    with pytest.raises(ValueError, match="'bigger'"):
        report.evaluate_claim({"check": "bigger"}, pd.DataFrame())


# --- appendix figures ------------------------------------------------------------------------
def _fake(states, runs=3, n=6):
    rng = np.random.default_rng(0)
    q = [k for k in stats.TABLE_KEYS]
    return xr.Dataset(
        {
            "error": (("run", "time", "state"), rng.standard_normal((runs, n, len(states)))),
            "sigma_filter": (("run", "time", "state"), np.ones((runs, n, len(states)))),
            "q_error": (("run", "time", "quantity"), rng.standard_normal((runs, n, len(q)))),
            "q_sigma_filter": (("run", "time", "quantity"), np.ones((runs, n, len(q)))),
        },
        coords={"run": np.arange(runs), "time": 10.0 * np.arange(n), "state": states, "quantity": q},
        attrs={"config_name": "test"},
    )


def test_appendix_figures_follow_the_states():
    from enrs.models import dgps, gps, ln93, rrs

    ins = list(ln93.INS20.names)
    cases = {
        "nrs": (ins + list(rrs.states().names) + list(gps.states().names), [3, 3, 3, 3, 3, 3, 3, 3, 3]),
        "enrs89": (ins + list(rrs.states().names) + list(dgps.states().names), [3, 3, 3, 3, 3, 3, 2, 2, 3]),
        "dgps22": (ins + ["dgps_clk_b", "dgps_clk_d"], [3, 3, 3, 3, 2]),
        "ciris": (ins + list(rrs.states().names), [3, 3, 3, 3, 3, 3]),
    }
    for name, (states, panels) in cases.items():
        ds = _fake(states)
        plan = report.figure_plan(ds)
        assert [len(p) for _, p in plan] == panels, name
        figs = report.appendix_figures(ds, letter="X")
        assert len(figs) == len(panels)
        assert figs[0][0].startswith("Figure X.2.")
        for (_, fig), k in zip(figs, panels, strict=True):
            axes = [a for a in fig.axes if a.lines]
            assert len(axes) == k and all(len(a.lines) == 5 for a in axes)
            plt.close(fig)
    # the traces are D.1 / D.2 / filter sigma of the state
    ds = _fake(cases["ciris"][0])
    s = report.panel_series(ds, "rrs_T1_atm")
    e = ds["error"].sel(state="rrs_T1_atm").values
    np.testing.assert_allclose(s["mean"], 1e6 * e.mean(axis=0))  # displayed in PPM
    np.testing.assert_allclose(s["sigma_true"], 1e6 * e.std(axis=0, ddof=1))
    with pytest.raises(ValueError, match="'gps_clk_b'"):
        report.panel_series(ds, "gps_clk_b")


def test_panel_scale_follows_the_settled_errors_not_the_initial_uncertainty():
    fig, ax = plt.subplots()
    t = np.arange(0.0, 3600.0, 10.0)
    sigma = np.where(t < 60, 100.0, 2.0)  # 100 ft at the start, 2 ft once the filter has settled
    report.plot_panel(ax, t, np.zeros_like(t), sigma, sigma, "ft")
    lo, hi = ax.get_ylim()
    assert hi == pytest.approx(2.5) and lo == pytest.approx(-2.5)
    fig2, ax2 = plt.subplots()
    report.plot_panel(ax2, t, np.zeros_like(t), sigma, sigma, "ft", settle_s=0.0)
    assert ax2.get_ylim()[1] > 50.0  # everything, when asked
    plt.close(fig)
    plt.close(fig2)


# --- reader-ready display (enrs.report.display) and the book's table layouts -----------------------
def test_numbers_for_readers():
    from enrs.report.display import fmt_ci, fmt_num, fmt_unit

    assert fmt_num(14.0) == "14.0" and fmt_num(0.015) == "0.0150" and fmt_num(2.4666) == "2.47"
    assert fmt_num(14.0, keep_zeros=False) == "14"
    assert fmt_num(1e-8) == "1.00\u00a0\u00d7\u00a010\u207b\u2078"  # no-break spaces: never split
    assert fmt_num(234666.1039) == "2.35\u00a0\u00d7\u00a010\u2075"
    assert fmt_num(-0.5) == "\u22120.500"  # a true minus sign: never a Markdown list marker
    assert fmt_num(9235) == "9,235" and fmt_num(25) == "25"
    assert fmt_num(9.996) == "10.0"  # rounding carries into the exponent
    assert fmt_num(99999.0) == "1.00\u00a0\u00d7\u00a010\u2075"
    assert fmt_num(float("nan")) == "" and fmt_num(None) == "" and fmt_num(0.0) == "0"
    assert fmt_ci(1.17, 83.5) == "1.17\u201383.5" and fmt_ci(1.0, float("nan")) == ""
    assert fmt_unit("ft/s^2") == "ft/s\u00b2" and fmt_unit("rad^2/sec") == "rad\u00b2/s"
    assert fmt_unit("deg/sqrt(hr)") == "deg/\u221ahr" and fmt_unit("1") == ""


def test_markdown_escaping_keeps_text_as_text():
    from enrs.report.display import md_escape

    assert md_escape("dtheta_x") == "dtheta\\_x"
    assert md_escape("$x$ | *y*") == "\\$x\\$ \\| \\*y\\*"
    assert md_escape("-") == "\\-" and md_escape("1. item") == "1\\. item"  # not a list
    assert md_escape("2.00\u00a0\u00d7\u00a010\u207b\u2076") == "2.00\u00a0\u00d7\u00a010\u207b\u2076"


def test_myst_table_is_a_captioned_labelled_list_table():
    from enrs.report.display import MyST, myst_table

    df = pd.DataFrame({"runs": [10, 25], "sigma (ft)": [1.5, float("nan")], "name": ["a_b", MyST("$x$")]},
                      index=pd.Index(["48-ENRS-P", "48-ENRS"], name="Filter"))
    text = myst_table(df, "table-5-4", "A caption with {numref}`table-5-8`.", classes=["enrs-wide"])
    lines = text.splitlines()
    assert lines[0] == ":::{list-table} A caption with {numref}`table-5-8`."  # colon fence: roles allowed
    assert ":name: table-5-4" in lines and ":header-rows: 1" in lines and ":stub-columns: 1" in lines
    assert ":class: enrs-table enrs-wide" in lines and lines[-1] == ":::"
    body = "\n".join(lines)
    assert "* - Filter\n  - runs\n  - sigma (ft)\n  - name" in body
    assert "* - 48-ENRS-P\n  - 10\n  - 1.50\n  - a\\_b" in body  # integers stay integers, text escaped
    assert "  - $x$" in body  # MyST cells as they are
    with pytest.raises(ValueError, match="label"):
        myst_table(df, "Table 5.4", "x")
    with pytest.raises(ValueError, match="flat"):
        myst_table(pd.DataFrame([[1]], columns=pd.MultiIndex.from_tuples([("a", "b")])), "t", "x")


def test_figure_directive_needs_alt_text():
    from enrs.report.display import figure_directive

    text = figure_directive("fig-d-8", "User clock bias and drift.", "Two panels of clock errors.")
    assert text.splitlines()[:3] == [":::{glue:figure} fig-d-8", ":name: fig-d-8",
                                     ":alt: Two panels of clock errors."]
    with pytest.raises(ValueError, match="alt"):
        figure_directive("fig-d-8", "caption", "  ")


def test_results_tables_show_thesis_ours_and_interval(tiny):
    _, ds = tiny
    ours = report.our_table(ds)
    assert report.new_filters("5.7") == ("46-CIRIS-P", "46-CIRIS-1", "46-CIRIS-2")
    t = report.results_table(ours, "5.6", names=["22-DGPS-P"])
    assert list(t.columns) == ["CIRIS specification", "22-DGPS-P"]
    assert list(t.index) == [report.QUANTITY_LABELS[q] for q in report.QUANTITIES]
    cell = str(t.loc["Latitude (ft)", "22-DGPS-P"])
    thesis_line, ours_line, ci_line = cell.split("\\\n")
    assert thesis_line.startswith("[1.95") and "{.thesis" in thesis_line  # as printed
    assert ours_line.endswith("]{.ours}") and ci_line.endswith("]{.ci}") and "\u2013" in ci_line
    outside = report.comparison_table(ours.loc[["22-DGPS-P"], list(report.QUANTITIES)], {"22-DGPS-P": 2})
    marked = [report.OUTSIDE_MARK in str(t.loc[report.QUANTITY_LABELS[q], "22-DGPS-P"])
              for q in outside["quantity"]]
    assert marked == list(~outside["thesis_in_ci"])  # the mark is exactly where the thesis is outside our CI
    s = report.summary_table(ours)
    assert list(s.index) == ["CIRIS spec.", "22-DGPS-P", "46-CIRIS-P"] and s.shape[1] == 9
    caption = report.results_caption("5.8", ours, 300.0)
    assert "2 runs over the first 300 s of the flight" in caption and "of 18 entries" in caption
    with pytest.raises(ValueError, match="5.1"):
        report.results_table(ours, "5.1")


def test_claim_evidence_and_verdict_spans():
    claims = report.load_claims()
    assert report.claim_evidence("C06", claims.loc["C06"]) == ("executed/05_results", "table-5-3",
                                                                "Table 5.3")
    assert report.claim_evidence("C14", claims.loc["C14"])[1] == "table-5-8"
    assert report.claim_evidence("C10", claims.loc["C10"])[1] == "table-5-8"  # best of all filters
    assert report.claim_evidence("C08", claims.loc["C08"]) is None
    link = report.evidence_link(report.claim_evidence("C02", claims.loc["C02"]))
    assert link.startswith("{doc}`Appendix C")
    assert report.verdict_text("not reproduced") == "[not reproduced]{.verdict-not-reproduced}"
    with pytest.raises(ValueError, match="maybe"):
        report.verdict_text("maybe")


def test_consistency_table_leaves_out_the_start_up_transient():
    from enrs.models import ln93

    ds = _fake(list(ln93.INS20.names), n=60)  # 10 minutes at 10 s
    e = ds["error"].values
    e[:, :5, :] *= 1e6  # a huge start (the receiver clock's millions of feet)
    ds["error"] = (("run", "time", "state"), e)
    panels = ["dh_L", "dS3", "dh_B"]  # state panels (the quantity panels were not made huge)
    settled = report.consistency_table(ds, panels)
    everything = report.consistency_table(ds, panels, settle_s=0.0)
    assert (settled["sigma_true"] < 10).all() and (everything["sigma_true"] > 1e3).all()
