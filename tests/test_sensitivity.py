"""Readings (issue 14): the baseline is the printed thesis; each option changes only what it claims."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from enrs.engine import stats
from enrs.study import sensitivity as S
from enrs.study.config import READINGS, list_configs, load_config, parse_config
from enrs.study.problem import build_problem

pytestmark = pytest.mark.xdist_group("sensitivity")


@pytest.fixture(scope="module")
def problems():
    """Built problems, cached per (config name, case)."""
    cache = {}

    def get(name, case=S.BASELINE):
        if (name, case) not in cache:
            cfg, _ = S.case_config(name, case)
            cache[(name, case)] = build_problem(cfg)
        return cache[(name, case)]

    return get


def _diag(m, names):
    st = m.states
    return np.array([np.diag(m.Qc(None, 0))[st.index(n)] for n in names])


# ---------------------------------------------------------------------------
# The baseline is the thesis as printed
# ---------------------------------------------------------------------------
def test_baseline_files_set_no_reading_and_every_reading_has_its_baseline_first():
    for n in list_configs():
        assert load_config(n).readings == (), n
    for r in READINGS.values():
        assert r.value_names[0] == r.baseline and r.alternatives and r.scope in ("model", "statistics")
        assert r.reason and r.where and r.applies_to


def test_baseline_models_carry_the_printed_values(problems):
    p = problems("46-CIRIS-P")
    atm = [f"rrs_T{i}_atm" for i in range(1, 7)]
    # Table 5.10: truth 6.66e-13, filter 6.66e-6 (as printed); eqs. 3.8, 3.10: P0 1e-10
    np.testing.assert_allclose(_diag(p.filt, atm), 6.66e-6, rtol=0)
    np.testing.assert_allclose(_diag(p.truth, atm), 2e-10 / 300, rtol=1e-12)
    i = p.filt.states.index("rrs_T3_atm")
    assert p.filt.P0()[i, i] == pytest.approx(1e-10, rel=1e-12)
    np.testing.assert_allclose(_diag(p.filt, ["rrs_br", "rrs_bv", "rrs_T1_x"]), [1e-5, 1e-8, 2e-3])
    # eq. 3.18: the range measurement enters the atmospheric state with coefficient 1
    rng = p.measurements[0].meas
    assert rng.atmosphere == "ft"
    k = next(k for k in range(0, len(p.traj.t), 30) if rng.channels(k))
    ch = rng.channels(k)[0]
    _, H = rng.predict(k, ch, np.zeros((1, len(p.filt.states))))
    assert H[0, p.filt.states.index(f"rrs_T{ch + 1}_atm")] == -1.0
    # Table A.8: six physical accelerometer misalignments in the 41-state INS (5 arcsec stand-in)
    five = (5.0 / 206264.80624709636) ** 2
    for n in ("sigma_1", "sigma_2", "sigma_3", "mu_1"):
        j = p.truth.states.index(n)
        assert p.truth.P0()[j, j] == pytest.approx(five, rel=1e-9), n


def test_baseline_128_nrs_settings(problems):
    p = problems("128-NRS")
    pr = [s for s in p.measurements if s.meas.name == "gps_pseudorange"][0]
    assert (pr.R_truth, pr.R_filter) == (2.0, 2.0)  # sec. 3.3.3.3: Stacey's 2 ft^2
    np.testing.assert_allclose(_diag(p.filt, ["gps_clk_b", "gps_clk_d", "gps_sv1_clk", "gps_sv2_x"]),
                               [1e-2, 1e-6, 1e-8, 1e-2])  # Table 5.11
    j = p.truth.states.index("chi_1")
    assert p.truth.P0()[j, j] > 0  # the public 5 arcsec stand-in


# ---------------------------------------------------------------------------
# Each option changes what it claims and nothing else
# ---------------------------------------------------------------------------
def _compare(a, b, k_list=(0, 600)):
    """Which parts of two problems differ: dict of part -> list of (state) names or True."""
    out = {}
    for which in ("truth", "filt"):
        ma, mb = getattr(a, which), getattr(b, which)
        assert ma.states.names == mb.states.names
        names = ma.states.names
        for part, fa, fb in (("P0", ma.P0(), mb.P0()), ("Qc", ma.Qc(a.traj, 0), mb.Qc(b.traj, 0))):
            diff = np.argwhere(np.asarray(fa) != np.asarray(fb))
            if len(diff):
                assert np.all(diff[:, 0] == diff[:, 1]), f"{which} {part} off the diagonal"
                out[f"{which} {part}"] = sorted({names[i] for i, _ in diff})
        for k in k_list:
            if not np.array_equal(ma.F(a.traj, k), mb.F(b.traj, k)):
                out[f"{which} F"] = True
    for sa, sb in zip(a.measurements, b.measurements, strict=True):
        if (sa.R_truth, sa.R_filter) != (sb.R_truth, sb.R_filter):
            out[f"R {sa.meas.name}"] = ((sa.R_truth, sa.R_filter), (sb.R_truth, sb.R_filter))
        if repr(sa.meas) != repr(sb.meas):
            out[f"meas {sa.meas.name}"] = (repr(sa.meas), repr(sb.meas))
    return out


def test_rrs_atmosphere_changes_only_the_atmosphere_coefficient_and_its_filter_q(problems):
    atm = [f"rrs_T{i}_atm" for i in range(1, 7)]
    base, frac = problems("48-ENRS"), problems("48-ENRS", "rrs_atmosphere=fraction")
    d = _compare(base, frac)
    assert set(d) == {"filt Qc", "meas rrs_range"}, d
    assert d["filt Qc"] == sorted(atm)
    np.testing.assert_allclose(_diag(frac.filt, atm), _diag(frac.truth, atm), rtol=0)  # truth value
    # the printed-Q variant: only the coefficient
    d2 = _compare(base, problems("48-ENRS", "rrs_atmosphere=fraction_printed_q"))
    assert set(d2) == {"meas rrs_range"}, d2
    # H differs in the atmosphere column of the channel only, by -|d| + 1
    rb, rf = base.measurements[0].meas, frac.measurements[0].meas
    k = next(k for k in range(0, len(base.traj.t), 30) if rb.channels(k))
    ch = rb.channels(k)[0]
    x = np.zeros((1, len(base.filt.states)))
    _, Hb = rb.predict(k, ch, x)
    _, Hf = rf.predict(k, ch, x)
    col = base.filt.states.index(f"rrs_T{ch + 1}_atm")
    assert list(np.flatnonzero(Hb[0] != Hf[0])) == [col]
    dd, _ = rb.relative(k, ch)
    assert Hf[0, col] == pytest.approx(-np.linalg.norm(dd))
    # the range-rate measurement is untouched (the atmosphere is neglected there, sec. 4.6)
    assert repr(base.measurements[1].meas) == repr(frac.measurements[1].meas)


def test_accel_misalignment_reading_changes_only_two_initial_variances(problems):
    base, lit = problems("97-NRS"), problems("97-NRS", "ins41_accel_misalignment=litton_frame")
    d = _compare(base, lit)
    assert d == {"truth P0": ["sigma_1", "sigma_2"], "filt P0": ["sigma_1", "sigma_2"]}, d
    for m in (lit.truth, lit.filt):
        for n in ("sigma_1", "sigma_2"):
            assert m.P0()[m.states.index(n), m.states.index(n)] == 0.0


def test_gyro_misalignment_reading_zeroes_only_the_gyro_misalignments(problems):
    base, neg = problems("128-NRS"), problems("128-NRS", "ins_gyro_misalignment=negligible")
    d = _compare(base, neg)
    mis = sorted(f"{a}_{i}" for a in ("chi", "nu") for i in (1, 2, 3))
    assert d == {"truth P0": mis, "filt P0": mis}, d  # INS72 has no compliance states


def test_nrs_bias_q_reading_sets_the_named_filter_states(problems):
    base, tun = problems("97-NRS"), problems("97-NRS", "nrs_bias_q=sec_5_2_1")
    d = _compare(base, tun)
    assert set(d) == {"filt Qc"}
    expect = ["rrs_br"] + [f"rrs_T{i}_{a}" for i in range(1, 7) for a in "xyz"]
    expect += [f"gps_sv{i}_{s}" for i in range(1, 5) for s in ("clk", "x", "y", "z")]
    assert d["filt Qc"] == sorted(expect)
    np.testing.assert_allclose(_diag(tun.filt, expect), 1e-3)


def test_pr_variance_reading_changes_only_the_128_pseudorange_r(problems):
    d = _compare(problems("128-NRS"), problems("128-NRS", "nrs128_pr_variance=sec_5_6"))
    assert d == {"R gps_pseudorange": ((2.0, 2.0), (9.0, 9.0))}, d


def _cov_result(times, sig, mean):
    from enrs.engine import CovarianceResult

    q = tuple(stats.TABLE_KEYS)
    z = np.zeros((len(times), 1))
    arrays = {"mean_error": z, "sigma_true": z, "sigma_filter": z, "q_mean_error": mean, "q_sigma_true": sig,
              "q_sigma_filter": sig}
    return CovarianceResult("x", np.asarray(times, float), ("a",), q, arrays, 0.0, 0)


def test_statistics_readings_change_only_the_reduction():
    cfg = load_config("22-DGPS-P")
    t = np.arange(0.0, 100.0, 10.0)
    rng = np.random.default_rng(0)
    sig = rng.uniform(1, 5, size=(len(t), 9))
    mean = rng.normal(size=(len(t), 9))
    res = _cov_result(t, sig, mean)
    base = np.array(list(S.table_row(res, cfg).values()))
    np.testing.assert_allclose(base, sig.mean(axis=0), rtol=1e-14)
    late = load_config("22-DGPS-P").with_reading("average_window", "no_prior")
    np.testing.assert_allclose(list(S.table_row(res, late).values()), sig[1:].mean(axis=0), rtol=1e-14)
    pr = cfg.with_reading("d2_form", "printed")
    expect = stats.expected_sigma_true(sig, mean, cfg.runs, printed=True).mean(axis=0)
    np.testing.assert_allclose(list(S.table_row(res, pr).values()), expect, rtol=1e-14)
    # neither enters the results-store key; the problem is the same
    assert late.key() == pr.key() == cfg.key()
    assert late.statistics() == {"t_start": cfg.output_interval, "printed": False}


# ---------------------------------------------------------------------------
# The configuration layer
# ---------------------------------------------------------------------------
def test_readings_in_files_are_validated_and_canonical():
    d = yaml.safe_load(load_config("46-CIRIS-P").to_yaml())
    d["readings"] = {"rrs_atmosphere": "fraction"}
    c = parse_config(d, "x.yaml")
    assert c.reading("rrs_atmosphere") == "fraction" and c.key() != load_config("46-CIRIS-P").key()
    assert parse_config(yaml.safe_load(c.to_yaml())) == c
    d["readings"] = {"rrs_atmosphere": "range_ft", "d2_form": "unbiased"}  # baseline values written out
    c0 = parse_config(d, "x.yaml")
    assert c0.readings == () and c0.key() == load_config("46-CIRIS-P").key()
    for bad, match in (({"colour": "red"}, "unknown reading 'colour'"),
                       ({"rrs_atmosphere": "ppm"}, "unknown value 'ppm'"),
                       ({"nrs128_pr_variance": "sec_5_6"}, "does not act on this configuration"),
                       ("fraction", "readings must be a mapping")):
        d["readings"] = bad
        with pytest.raises(ValueError, match=match) as info:
            parse_config(d, "x.yaml")
        assert "\n" not in str(info.value)


def test_cases_act_where_the_readings_apply():
    assert S.parse_case("baseline") == () and S.parse_case(S.OLD) == S.OLD_BASELINE
    with pytest.raises(ValueError, match="unknown value"):
        S.parse_case("d2_form=biased")
    cfg, hit = S.case_config("22-DGPS-P", "rrs_atmosphere=fraction")
    assert not hit and cfg == load_config("22-DGPS-P")
    cfg, hit = S.case_config("22-DGPS-P", S.OLD)
    assert hit and cfg.readings == (("ins41_accel_misalignment", "litton_frame"),)
    got = {(n, c) for n, c in S.cases()}
    assert ("128-NRS", "nrs128_pr_variance=sec_5_6") in got
    assert ("97-NRS", "nrs128_pr_variance=sec_5_6") not in got
    assert ("128-NRS", "ins41_accel_misalignment=litton_frame") not in got
    assert {n for n, c in got if c == "nrs_bias_q=sec_5_2_1"} == {"128-NRS", "97-NRS"}
    assert len({n for n, c in got if c == "rrs_atmosphere=fraction"}) == 9  # every filter with RRS range
    assert len({n for n, c in got if c == "d2_form=printed"}) == 12


def test_the_sweep_file_holds_every_reading_once():
    from enrs.study import sweep

    spec = sweep.load_sweep(S.__file__.replace("enrs/study/sensitivity.py", "sweeps/sensitivities.yaml"))
    grid = dict(spec.grid)
    assert set(grid["reading"]) == {S.BASELINE, S.OLD, *S.all_cases()}
    assert tuple(grid["config"]) == S.THESIS_FILTERS
    assert dict(spec.fixed)["mode"] == "covariance"


# ---------------------------------------------------------------------------
# Tables, effects and verdicts
# ---------------------------------------------------------------------------
def _tables():
    import pandas as pd

    q = list(S.QUANTITY_KEYS)
    base = pd.DataFrame(np.ones((2, 9)), index=["A", "B"], columns=q)
    base["affected"] = False
    case = base.copy()
    case.loc["A", q] = 1.5
    case["affected"] = [True, False]
    return {S.BASELINE: base, "r=v": case}


def test_effect_table_is_the_change_against_the_baseline():
    e = S.effect_table(_tables())
    assert list(e.index) == [("r=v", "A")]
    np.testing.assert_allclose(e.to_numpy(), 50.0)
    e = S.effect_table(_tables(), relative=False, affected_only=False)
    np.testing.assert_allclose(e.loc[("r=v", "A")].to_numpy(), 0.5)
    np.testing.assert_allclose(e.loc[("r=v", "B")].to_numpy(), 0.0)


def test_verdict_changes_reports_only_flips():
    import pandas as pd

    def verdicts(t):
        v = float(t.loc["A", "latitude_ft"])
        return pd.DataFrame({"section": ["6.1", "6.2"], "claim": ["a", "b"], "ours": [v, 0.0],
                             "verdict": ["reproduced" if v < 1.2 else "not reproduced", ""]},
                            index=pd.Index(["c1", "c2"], name="claim_id"))

    flips, table = S.verdict_changes(_tables(), verdicts)
    assert list(flips["claim_id"]) == ["c1"] and flips.iloc[0]["verdict"] == "not reproduced"
    assert flips.iloc[0]["case_value"] == 1.5
    assert list(table.columns) == ["section", S.BASELINE, "r=v"]


def test_ins_agreement_is_exact_by_linearity():
    """The 93-state variance by parts equals a direct propagation at other misalignment/compliance values."""
    from enrs.scenario.profiles import build_profile
    from enrs.study import inscompare as ic

    traj = build_profile("fighter", 1.0)
    a = S.ins_agreement(traj=traj, dt_step=10.0, duration=600.0, t_from=300.0)
    km, kc = 0.3, 0.7
    base = ic.free_model(93, "none", "baseline")
    P = np.array(base.P0(), dtype=float)
    for n in ic.negligible_states(base.states):
        i = base.states.index(n)
        P[i, i] *= (kc if n.startswith("F_") else km) ** 2
    _, s, _ = ic.exact_sigma(ic.StartModel(base.base, P), traj, dt_step=10.0, duration=600.0)
    np.testing.assert_allclose(a.rest + km**2 * a.mis + kc**2 * a.comp, s**2, rtol=1e-9, atol=1e-12)
    assert a.m0 == pytest.approx(5.0) and a.c0 == pytest.approx(1.0)
    # the 41-state model is unaffected: the disagreement grows with the dropped sources
    d0, d1 = a.deviation(0.0, 0.0)[0], a.deviation(1.0, 1.0)[0]
    assert d1 > a.deviation(0.5, 0.5)[0] > d0
    lim = 0.5 * (d0 + d1)
    k = a.limit((1.0, 1.0), lim)
    assert 0 < k < 1 and a.deviation(k, k)[0] == pytest.approx(lim, abs=1e-6)
    assert np.isnan(a.limit((1.0, 1.0), 0.5 * d0))


def test_sweep_points_resolve_and_a_covariance_point_runs(tmp_path, monkeypatch):
    from enrs.study import experiment, results, sweep

    spec = sweep.load_sweep(S.__file__.replace("enrs/study/sensitivity.py", "sweeps/sensitivities.yaml"))
    for p in sweep.points(spec):
        cfg = experiment.experiment_config(p["config"], p["runs"], p["seed"], p["duration_s"],
                                           p["pr_variance_ft2"], reading=p["reading"])
        assert cfg.name == p["config"] and cfg.runs == load_config(p["config"]).runs
    monkeypatch.setattr(results, "RESULTS_DIR", tmp_path)
    pts = {}
    for case in (S.BASELINE, "d2_form=printed", "rrs_atmosphere=fraction"):
        pts[case] = experiment.run_point("22-DGPS-P", runs=None, duration_s=60.0, mode="covariance",
                                         reading=case)
    b, d, r = pts[S.BASELINE], pts["d2_form=printed"], pts["rrs_atmosphere=fraction"]
    assert (b.attrs["affected"], d.attrs["affected"], r.attrs["affected"]) == (0, 1, 0)
    assert int(d["affected"]) == 1 and int(r["affected"]) == 0
    assert d.attrs["readings"] == "d2_form=printed" and b.attrs["mode"] == "covariance"
    np.testing.assert_allclose(b["ci_low"], b["sigma_true"])
    np.testing.assert_allclose(r["sigma_true"], b["sigma_true"])  # no RRS: the baseline's numbers
    ratio = d["sigma_true"].values / b["sigma_true"].values  # zero-mean errors, N = 10
    np.testing.assert_allclose(ratio, float(stats.expected_sigma_true(1.0, 0.0, 10, printed=True)), rtol=1e-9)
    assert len(list(tmp_path.glob("22-DGPS-P-covariance-*.nc"))) == 1  # statistics readings share it


def test_report_cells_of_the_readings_section():
    from enrs.report import readings as RR

    assert RR.fmt_pct(4.94) == "+4.9" and RR.fmt_pct(-12.34) == "**\u221212.3**"
    assert RR.fmt_pct(-0.01) == "0.0"
    assert RR.fmt_pct(float("nan")) == ""
    e = S.effect_table(_tables())
    e.index = e.index.set_levels(["d2_form=printed"], level="case")
    d = RR.effect_display(e, "d2_form")
    assert list(d.index) == ["A"] and d.iloc[0, 0] == "**+50.0**"
    r = RR.readings_display()
    assert len(r) == len(READINGS) and all("`" in str(v) for v in r["baseline"])


def test_case_tables_side_by_side_equal_one_worker_and_share_one_analysis(tmp_path):
    """Two readings over two thesis configurations (300 s): the same numbers for 1 and 2 workers,
    stored or not; a statistics reading reuses the baseline's stored analysis."""
    cases = [S.BASELINE, "rrs_atmosphere=fraction", "average_window=no_prior"]
    names = ["22-DGPS-P", "46-CIRIS-P"]
    one = S.case_tables(cases, names, duration_s=300.0, directory=tmp_path / "one")
    two = S.case_tables(cases, names, duration_s=300.0, directory=tmp_path / "two", workers=2)
    free = S.case_tables(cases, names, duration_s=300.0, store=False, workers=2)
    for case in cases:
        for got in (two[case], free[case]):
            assert got.index.tolist() == names and got.equals(one[case]), case
    assert one["rrs_atmosphere=fraction"]["affected"].tolist() == [False, True]
    # 22-DGPS-P and 46-CIRIS-P, plus 46-CIRIS-P with the fractional atmosphere: three analyses,
    # the statistics reading and the unaffected filter adding none
    assert len(list((tmp_path / "two").glob("*-covariance-*.nc"))) == 3
    assert not one[S.BASELINE].equals(one["average_window=no_prior"])
