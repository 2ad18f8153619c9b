"""The book's covariance-analysis parts: exact table, error budgets, charts, exact verdicts, findings."""

import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from enrs import report  # noqa: E402
from enrs.engine import CovarianceResult, stats  # noqa: E402

NAMES = ["46-CIRIS-P", "22-DGPS-P"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Covariance analyses with budget of two small configurations (300 s), stored in a temp store."""
    d = tmp_path_factory.mktemp("cov")
    return d, report.thesis_covariance(NAMES, runs=2, duration_s=300.0, directory=d)


def test_exact_table_is_the_budget_total_and_is_stored_once(small):
    d, cov = small
    exact = report.exact_table(cov)
    assert list(exact.index) == ["22-DGPS-P", "46-CIRIS-P"]  # Table 5.8 order
    for name, res in cov.items():
        v = report.budget_values(res)
        parts = v.drop(columns="total").sum(axis=1)
        # the sources add up to the total, which is the exact table entry (temporal average of sigma_true)
        np.testing.assert_allclose(parts, v["total"], rtol=1e-9)
        np.testing.assert_allclose(v["total"], [exact.loc[name, q] for q in report.QUANTITIES], rtol=1e-12)
        np.testing.assert_allclose(exact.loc[name, list(report.QUANTITIES)],
                                   stats.temporal_average(res.q_sigma_true, res.times), rtol=1e-12)
        np.testing.assert_allclose(report.budget_fractions(res).sum(axis=1), 1.0, rtol=1e-9)
    files = sorted(p.name for p in d.iterdir())
    assert len(files) == 2 and all("-covariance-budget-" in f for f in files)
    again = report.thesis_covariance(NAMES, runs=2, duration_s=300.0, directory=d)  # loaded, not recomputed
    assert sorted(p.name for p in d.iterdir()) == files
    pd.testing.assert_frame_equal(report.exact_table(again), exact)


def test_worker_processes_give_the_same_numbers(small, tmp_path):
    _, cov = small
    par = report.thesis_covariance(NAMES, runs=2, duration_s=300.0, directory=tmp_path, workers=2)
    assert len(list(tmp_path.iterdir())) == 2
    for name in NAMES:
        for k, a in cov[name].arrays.items():
            np.testing.assert_array_equal(par[name].arrays[k], a, err_msg=f"{name} {k}")
    with pytest.raises(ValueError, match="workers.*0"):
        report.thesis_covariance(NAMES, runs=2, duration_s=300.0, directory=tmp_path, workers=0)


def test_dominant_source_and_the_cause_name_the_largest_part(small):
    _, cov = small
    d = report.dominant_table(cov)
    assert len(d) == 2 * 9
    for _, r in d.iterrows():
        v = report.budget_values(cov[r["filter"]]).loc[r["quantity"]].drop("total")
        assert r["source"] == v.idxmax() and r["value"] == pytest.approx(v.max())
        assert r["share"] == pytest.approx(v.max() / v.sum()) and r["share"] >= r["second_share"]
    res = cov["22-DGPS-P"]
    row = d[(d["filter"] == "22-DGPS-P") & (d["quantity"] == "east_vel_fps")].iloc[0]
    text = report.budget.budget_cause(res, "22-DGPS-P", "east_vel_fps", thesis=0.01)
    first = text.split(": ", 1)[1].split(", ")[0]
    assert first.startswith(f"{100 * row['share']:.0f} % {report.source_label(row['source'])}")
    assert "east velocity" in text and "the thesis' 0.01" in text
    shown = report.dominant_display(cov)
    assert shown.shape == (2, 3)
    line = str(shown.loc["22-DGPS-P", "Velocity"]).split("\\\n")[0]
    assert line == f"East velocity: {report.source_label(row['source'])}, {100 * row['share']:.0f} %"


def test_source_labels_and_stand_ins(small):
    _, cov = small
    assert report.source_label("P0 gyro drift") == "initial gyro drift"
    assert report.source_label("Q gravity") == "gravity noise"
    assert report.source_label("Q gyro noise") == "gyro noise"
    assert report.source_label("R rrs_range") == "RRS range noise"
    stand = report.budget.stand_in_sources(cov["46-CIRIS-P"])
    assert "P0 INS tilt" in stand and "Q gravity" in stand
    assert not any(s.startswith("R ") or "RRS" in s for s in stand)  # thesis values


def test_budget_chart_bars_are_the_shares(small):
    _, cov = small
    res = cov["46-CIRIS-P"]
    colours = report.budget_colours(cov)
    item = report.budget_figure_item(res, "46-CIRIS-P", "fig-budget-46-ciris-p", colours)
    fig = item["figure"]
    ax = fig.axes[0]
    shown = report.budget.top_sources(res)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[: len(shown)] == [report.source_label(s) for s in shown]
    widths = np.zeros(9)
    for bar in ax.patches:
        widths[8 - int(round(bar.get_y() + bar.get_height() / 2))] += bar.get_width()
    np.testing.assert_allclose(widths, 1.0, atol=1e-9)  # every bar spans exactly the whole entry
    f = report.budget_fractions(res)
    first = [p for p in ax.patches][:9]  # the first source's segments, latitude on top
    np.testing.assert_allclose([p.get_width() for p in first], f[shown[0]].to_numpy())
    assert all(colours[s] == matplotlib.colors.to_hex(c) for s, c in
               zip(shown, [ax.patches[9 * k].get_facecolor() for k in range(len(shown))], strict=True))
    assert item["alt"] and "covariance analysis" in item["caption"]
    plt.close(fig)


# --- exact values in the Chapter V tables ------------------------------------------------------------
def test_results_tables_carry_the_exact_value_and_the_far_mark():
    thesis = report.load_thesis_table().drop(index="CIRIS")[list(report.QUANTITIES)].astype(float)
    ours = thesis.loc[["22-DGPS-P", "22-DGPS-1"]].copy()
    ours["runs"] = 10
    exact = ours[list(report.QUANTITIES)].copy()
    exact.loc["22-DGPS-P", "latitude_ft"] *= 2.1   # thesis 2.1 times below the exact: far
    exact.loc["22-DGPS-P", "longitude_ft"] *= 1.9  # within the factor 2: not far
    exact.loc["22-DGPS-1", "altitude_ft"] /= 2.2   # thesis 2.2 times above: far
    t = report.results_table(ours, "5.6", names=["22-DGPS-P", "22-DGPS-1"], exact=exact)
    lat = str(t.loc["Latitude (ft)", "22-DGPS-P"]).split("\\\n")
    value = report.display.fmt_num(exact.loc["22-DGPS-P", "latitude_ft"])
    assert len(lat) == 4 and lat[3] == f"[*{value}*]{{.exact}}"
    marked = {(n, q): report.FAR_MARK in str(t.loc[report.QUANTITY_LABELS[q], n]).split("\\\n")[0]
              for n in ours.index for q in report.QUANTITIES}
    assert {k for k, v in marked.items() if v} == {("22-DGPS-P", "latitude_ft"), ("22-DGPS-1", "altitude_ft")}
    assert report.far_from_exact(1.0, 2.01) and not report.far_from_exact(1.0, 1.99)
    assert not report.far_from_exact(1.0, float("nan"))
    s = report.summary_table(ours, exact=exact)
    assert len(str(s.loc["22-DGPS-P", "Latitude (ft)"]).split("\\\n")) == 3
    assert report.FAR_MARK in str(s.loc["22-DGPS-1", "Altitude (ft)"])
    assert report.far_count(exact, list(ours.index)) == (2, 18)
    cap = report.results_caption("5.8", ours, None, exact=exact)
    assert "italics the exact value" in cap and "more than 2 times" in cap and "(2 of 18)" in cap
    assert "exact" not in report.results_caption("5.8", ours, None)  # without it, the old caption
    no_exact = report.results_table(ours, "5.6", names=["22-DGPS-P"])
    assert len(str(no_exact.loc["Latitude (ft)", "22-DGPS-P"]).split("\\\n")) == 3


# --- the exact curve on the appendix panels ------------------------------------------------------------
def test_appendix_panels_draw_the_exact_curve():
    from enrs.models import ln93

    states = list(ln93.INS20.names)
    q = list(stats.TABLE_KEYS)
    n = 6
    rng = np.random.default_rng(1)
    ds = xr.Dataset(
        {"error": (("run", "time", "state"), rng.standard_normal((3, n, len(states)))),
         "sigma_filter": (("run", "time", "state"), np.ones((3, n, len(states)))),
         "q_error": (("run", "time", "quantity"), rng.standard_normal((3, n, len(q)))),
         "q_sigma_filter": (("run", "time", "quantity"), np.ones((3, n, len(q))))},
        coords={"run": np.arange(3), "time": 10.0 * np.arange(n), "state": states, "quantity": q})
    sig = 7.0 + np.arange(n)[:, None] * np.ones((1, len(q)))
    arrays = {"mean_error": np.zeros((n, len(states))), "sigma_true": 3.0 * np.ones((n, len(states))),
              "sigma_filter": np.ones((n, len(states))), "q_mean_error": np.zeros((n, len(q))),
              "q_sigma_true": sig, "q_sigma_filter": np.ones((n, len(q)))}
    exact = CovarianceResult("test", 10.0 * np.arange(n), tuple(states), tuple(q), arrays, 1.0, 0)
    s = report.panel_series(ds, "q:latitude", exact)
    np.testing.assert_allclose(s["exact_sigma"], sig[:, 0])
    figs = report.appendix_figures(ds, letter="X", exact=exact)
    fig = figs[0][1]
    ax = fig.axes[0]
    assert len(ax.lines) == 7
    np.testing.assert_allclose(ax.lines[5].get_ydata(), sig[:, 0])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("covariance analysis" in lab for lab in labels)
    for _, f in figs:
        plt.close(f)
    assert len(report.appendix_figures(ds, letter="X")[0][1].axes[0].lines) == 5  # without it: as before
    plt.close("all")


# --- Chapter VI: exact verdicts, explanations, findings ------------------------------------------------
def _thesis_rows():
    t = report.load_thesis_table().drop(index="CIRIS")[list(report.QUANTITIES)].astype(float)
    return t


def test_verdict_follows_the_exact_value_across_the_threshold():
    ours = _thesis_rows()
    ciris = report.load_thesis_table().loc["CIRIS", list(report.QUANTITIES)].astype(float)
    pv = list(report.QUANTITY_GROUPS["position_velocity"])
    out = {}
    for factor in (3.05, 2.95):  # C07: the 69-state NRS at least 3 times better than CIRIS
        exact = ours.copy()
        exact.loc["69-NRS", pv] = ciris[pv] / factor
        v = report.claim_verdicts(ours, exact=exact)
        out[factor] = v.loc["C07"]
        assert v.loc["C07", "exact"] == pytest.approx(factor)
        assert v.loc["C07", "mc_verdict"] == report.claim_verdicts(ours).loc["C07", "verdict"]
    assert out[3.05]["verdict"] == "reproduced" and out[2.95]["verdict"] == "not reproduced"
    plain = report.claim_verdicts(ours)
    assert plain["exact"].isna().all() and (plain["verdict"] == plain["mc_verdict"]).all()


def test_explanation_names_the_deciding_entry_and_its_largest_source(small):
    _, cov = small
    exact = report.exact_table(cov)
    claim = {"check": "better_than", "filters": "22-DGPS-P", "reference": "CIRIS", "quantities": "velocity",
             "threshold": "1000"}
    b = report.binding_entry(claim, exact)
    ciris = report.load_thesis_table().loc["CIRIS"]
    vel = list(report.QUANTITY_GROUPS["velocity"])
    ratios = {q: float(ciris[q]) / float(exact.loc["22-DGPS-P", q]) for q in vel}
    assert b["quantity"] == min(ratios, key=ratios.get) and b["other"] == "CIRIS"
    text = report.claim_explanation(claim, exact, cov)
    d = report.dominant_table(cov)
    top = d[(d["filter"] == "22-DGPS-P") & (d["quantity"] == b["quantity"])].iloc[0]
    assert report.QUANTITY_NAMES[b["quantity"]].lower() in text
    assert f"{100 * top['share']:.0f} % {report.source_label(top['source'])}" in text
    claim["threshold"] = "1"  # holds: nothing to explain
    assert report.claim_explanation(claim, exact, cov) == ""
    # a miss on the Monte Carlo that the exact values do not share is called sampling noise
    ours = exact.copy()
    ours.loc["22-DGPS-P", vel] = 10 * float(ciris["east_vel_fps"])
    assert "sampling noise" in report.claim_explanation(claim, exact, cov, ours)


def test_findings_counts_agree_with_the_verdict_groups():
    ours = _thesis_rows()
    v = report.claim_verdicts(ours, seconds={"97-NRS": 1.0, "128-NRS": 3.0})
    judged = {"C02": "explained", "C04": "not tested", "C08": "not tested", "C17": "reproduced"}
    html = report.findings_html(v, judged, "10 runs", "the 2-hour flight", basis="the exact values")
    held, tested = map(int, re.search(r"<b>(\d+) of the (\d+) hold</b>", html).groups())
    heads = re.findall(r'<span class="verdict-[a-z-]+">([^<]+)</span> \((\d+)\)', html)
    groups = {m[0]: int(m[1]) for m in heads}
    assert held == groups["Reproduced"]  # the judgment claim C17 counts in both
    assert tested == 17 - groups["Not tested here"]
    n = report.findings_counts(v, judged)
    assert n["held"] == n["reproduced"] and n["tested"] == n["computed"] + n["judged"] == 15
    assert "judged on the exact values" in html


def test_far_entries_are_the_double_dagger_entries_with_their_largest_source(small):
    _, cov = small
    exact = report.exact_table(cov)
    thesis = report.load_thesis_table()
    for factor in (1.2, 2.0):
        f = report.budget.far_entries(cov, factor)
        want = {(n, q) for n in exact.index for q in report.QUANTITIES
                if report.far_from_exact(float(thesis.loc[n, q]), float(exact.loc[n, q]), factor)}
        assert set(zip(f["filter"], f["quantity"], strict=True)) == want
        d = report.dominant_table(cov).set_index(["filter", "quantity"])
        for _, r in f.iterrows():
            assert r["source"] == d.loc[(r["filter"], r["quantity"]), "source"]
            n, q = r["filter"], r["quantity"]
            assert r["ratio"] == pytest.approx(exact.loc[n, q] / thesis.loc[n, q])
    f = report.budget.far_entries(cov, 1.2)
    assert len(f) > 0  # the 300-s runs are far from the thesis' 2-hour values
    text = report.budget.far_summary(cov, 1.2)
    finding = report.budget.finding_text(cov, 1.2)
    assert finding.startswith("**Where our numbers are far")
    assert text in finding and "05c_error_budget" in finding
    assert text.startswith(f"{len(f)} of the 18 thesis values are more than 1.2 times")
    top = f["source"].value_counts().index[0]
    assert f"is {report.source_label(top)} in {f['source'].value_counts().iloc[0]}" in text
    shown = report.budget.far_entries_display(cov, 1.2)
    assert len(shown) == len(f) and list(shown.columns)[-2:] == ["Largest source", "Second"]


def test_claims_table_explains_exactly_the_claims_not_reproduced():
    ours = _thesis_rows()
    ours["seconds"] = 1.0
    exact = ours[list(report.QUANTITIES)].copy()
    pos = list(report.QUANTITY_GROUPS["position"])
    exact.loc["48-ENRS-P", pos] *= 1.3  # C12 (10x CIRIS) fails on the exact values only
    v = report.claim_verdicts(ours, exact=exact)
    judged = {"C02": "explained", "C04": "not tested", "C08": "not tested", "C17": "not reproduced"}
    t = report.claims_table(v, judged, exact, {}, ours, judged_why={"C17": "fails with C12"})
    why = t["Why not reproduced (error budget)"].astype(str)
    final = report.final_verdicts(v, judged)
    table_claims = v.index[v["check"].isin(["better_than", "alike", "best"])]
    for cid in table_claims:
        assert bool(why[cid]) == (final[cid] == "not reproduced"), cid
    assert why["C17"] == "fails with C12" and why["C02"] == ""
    ok = report.claims_table(v, {**judged, "C17": "reproduced"}, exact, {}, ours, judged_why={"C17": "fails"})
    assert ok.loc["C17", "Why not reproduced (error budget)"] == ""  # a reproduced judgment claim: no reason
    assert "48-ENRS-P in longitude" in why["C12"] or "48-ENRS-P in latitude" in why["C12"]
    assert "Monte Carlo: [reproduced]" in str(t.loc["C12", "Verdict"])
    assert "exact: [not reproduced]" in str(t.loc["C12", "Verdict"])
    text = report.exact_flips_text(v)
    assert text.startswith("On the exact values 1 of the 12 table claims change verdict: C12 (reproduced")
    assert "change verdict" not in report.exact_flips_text(report.claim_verdicts(ours, exact=ours))
    assert "Why not reproduced (error budget)" not in report.claims_table(v, judged).columns  # MC only


def test_a_study_can_explain_a_failing_table_claim_and_nothing_else():
    ours = _thesis_rows()
    ours["seconds"] = 1.0
    v = report.claim_verdicts(ours, exact=ours[list(report.QUANTITIES)])
    failing = v.index[v["verdict"] == "not reproduced"][0]
    holding = v.index[v["verdict"] == "reproduced"][0]
    out = report.with_study_verdict(v, failing, "explained")
    assert out.loc[failing, "verdict"] == "explained" and v.loc[failing, "verdict"] == "not reproduced"
    assert (out.drop(index=failing)["verdict"] == v.drop(index=failing)["verdict"]).all()
    assert report.with_study_verdict(v, failing, "not reproduced") is v  # a study's failure changes nothing
    with pytest.raises(ValueError, match=f"claim {holding}: a study cannot turn the table's 'reproduced'"):
        report.with_study_verdict(v, holding, "explained")
    with pytest.raises(ValueError, match=f"claim {failing}: a study cannot turn"):
        report.with_study_verdict(v, failing, "reproduced")
    with pytest.raises(ValueError, match="unknown claim 'C99'"):
        report.with_study_verdict(v, "C99", "explained")
    judged = {"C02": "explained", "C04": "not tested", "C08": "not tested", "C17": "not reproduced"}
    t = report.claims_table(out, judged, ours[list(report.QUANTITIES)], {}, ours,
                            study_why={failing: "see {doc}`the study </executed/08_anomaly>`"})
    why = t["Why not reproduced (error budget)"]
    assert str(why[failing]) == "see {doc}`the study </executed/08_anomaly>`"  # MyST kept, not escaped
    assert "explained" in str(t.loc[failing, "Verdict"])


def test_inline_html_renders_bold_and_doc_links_and_escapes_the_rest():
    from enrs.report.display import inline_html

    h = inline_html("**Found.** 3 < 4 & {doc}`Error budgets </executed/05c_error_budget>`; {doc}`x <y>`")
    assert h == ('<b>Found.</b> 3 &lt; 4 &amp; <a href="executed/05c_error_budget.html">Error budgets</a>; '
                 '<a href="y.html">x</a>')
    assert inline_html("a {doc}`t </p>`", root="../") == 'a <a href="../p.html">t</a>'
    assert inline_html("<script>") == "&lt;script&gt;"
