"""Beyond the thesis (enrs.study.beyond): the 6.2.2 and 6.2.4 configurations, their rules, smoothing."""

from __future__ import annotations

import nbformat
import numpy as np
import pandas as pd
import pytest

from enrs import engine
from enrs.engine import stats
from enrs.models import ln93
from enrs.study import beyond, results
from enrs.study.config import CONFIG_DIR, list_configs, load_config
from enrs.study.problem import build_problem
from enrs.study.sweep import load_sweep, points

pytestmark = pytest.mark.xdist_group("beyond")

SIZES = {"INS95": 95, "INS93": 93, "INS41": 41, "INS20": 20, "RRS26": 26, "RRS2": 2, "DGPS22": 22, "DGPS2": 2}


def test_every_configuration_of_the_part_is_listed_and_named_by_its_filter_size():
    names = set(list_configs())
    assert set(beyond.BEYOND_CONFIGS) <= names
    for name in beyond.BEYOND_CONFIGS:
        cfg = load_config(name)
        assert sum(SIZES[b.block] for b in cfg.filter) == int(name.split("-")[0]), name
        build_problem(cfg.with_overrides(duration=20.0))  # filter states are truth states by name


@pytest.mark.parametrize("base, t93", list(beyond.T93_FILTERS.items()))
def test_93_state_configurations_change_only_the_truth_ins(base, t93):
    a, b = load_config(base), load_config(t93)
    assert a.filter == b.filter and a.measurements == b.measurements and a.Q_filter_add == b.Q_filter_add
    assert (a.runs, a.seed, a.dt, a.clock_variance_scale, a.profile) == (b.runs, b.seed, b.dt,
                                                                         b.clock_variance_scale, b.profile)
    assert [x.block for x in a.truth][1:] == [x.block for x in b.truth][1:]
    assert a.truth[0].block == "INS41"
    # the 93-state INS; with the two Table A.8 misalignments only for the 41-state INS filter
    assert b.truth[0].block == ("INS95" if any(x.block == "INS41" for x in a.filter) else "INS93")


def test_ins95_is_the_93_state_ins_with_two_identically_zero_states():
    from enrs.scenario.profiles import build_profile

    traj = build_profile("fighter", dt=2.0)
    m95, m93 = ln93.LN93Model(ln93.MASTER), ln93.LN93Model(ln93.INS93)
    assert len(m95.states) == 95 and m95.states.names[:93] == m93.states.names
    ks = np.arange(0, len(traj.t), 500)
    F95, F93 = m95.F_history(traj, ks), m93.F_history(traj, ks)
    np.testing.assert_array_equal(F95[:, :93, :93], F93)
    np.testing.assert_array_equal(F95[:, 93:, :], 0.0)  # sigma_1, sigma_2 are random constants
    assert np.any(F95[:, :93, 93:] != 0)  # ... that would drive the velocity errors if they were not 0
    np.testing.assert_array_equal(m95.P0()[93:], 0.0)
    np.testing.assert_array_equal(m95.Qc()[93:], 0.0)
    np.testing.assert_array_equal(m95.P0()[:93, :93], m93.P0())
    # and through the engine: the truth of the two states stays exactly 0 while the filter runs
    # (the filter's INS41 gives them Table A.8's prior under the baseline reading, so its estimate
    # of them may move: a mismodeling of the filter, not of the truth)
    cfg = load_config("89-ENRS-T93").with_overrides(duration=120.0)
    mc = engine.run_monte_carlo(build_problem(cfg), runs=2, seed=3)
    idx = [mc.state_names.index("sigma_1"), mc.state_names.index("sigma_2")]
    assert np.all(mc.truth[:, :, idx] == 0.0)
    assert np.abs(mc.truth[:, -1]).max() > 0


def test_range_variance_changes_the_filter_range_r_only():
    cfg = beyond.with_range_variance("24-ENRS-P", 160.0)
    base = load_config("24-ENRS-P")
    m = {x.name: x for x in cfg.measurements}
    m0 = {x.name: x for x in base.measurements}
    assert m["range"].R_filter == 160.0 and m["range"].R_truth == m0["range"].R_truth
    assert m["dgps_pr"] == m0["dgps_pr"] and cfg.filter == base.filter
    assert beyond.with_range_variance("24-ENRS-P", None) == "24-ENRS-P"
    assert beyond.range_variance(cfg) == 160.0 and beyond.range_variance("89-ENRS") is None
    slot = [s for s in build_problem(cfg.with_overrides(duration=20.0)).measurements
            if s.meas.name == "rrs_range"][0]
    assert slot.R_filter == 160.0 and slot.R_truth == 4.0
    with pytest.raises(ValueError, match="no range measurement"):
        beyond.with_range_variance("22-DGPS-P", 10.0)
    with pytest.raises(ValueError, match="positive"):
        beyond.with_range_variance("24-ENRS-P", -1.0)


def test_range_sweep_is_a_valid_sweep_of_the_experiment_notebook():
    spec = load_sweep(CONFIG_DIR.parent / "sweeps" / "range_r_tuning.yaml")
    nb = nbformat.read(spec.notebook, 4)
    params = next(c.source for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    for p in points(spec):
        for key in p:
            assert f"\n{key} = " in "\n" + params, key
        assert p["config"] in beyond.REDUCED_RRS_FILTERS
    # the configurations' R is a grid point (the chosen one)
    grid = dict(spec.grid)["range_variance_ft2"]
    for name in beyond.REDUCED_RRS_FILTERS:
        assert beyond.range_variance(name) in grid


def _sweep_rows(filter_pos):
    """A synthetic collected sweep: sigma_true 2 ft everywhere, filter position sigma per R."""
    rows = []
    for R, f in filter_pos.items():
        row = {"config": "45-ENRS-P", "R_ft2": float(R)}
        for q in beyond.POSITION + beyond.VELOCITY + beyond.ATTITUDE:
            row[f"true:{q}"] = 2.0
            row[f"filter:{q}"] = f if q in beyond.POSITION else 0.1
        rows.append(row)
    return pd.DataFrame(rows).set_index(["config", "R_ft2"])


def test_range_rule_picks_the_smallest_r_whose_position_sigma_covers_the_truth():
    rows = _sweep_rows({4: 1.0, 64: 1.9, 160: 2.1, 640: 3.0})
    assert beyond.choose_range_variance(rows, "45-ENRS-P") == 160.0
    assert beyond.choose_range_variance(_sweep_rows({4: 2.5, 64: 3.0}), "45-ENRS-P") == 4.0
    assert beyond.choose_range_variance(_sweep_rows({4: 1.0, 64: 1.5}), "45-ENRS-P") == 64.0  # none: largest


def _rows(r24, r45_va):
    keys = beyond.POSITION + beyond.VELOCITY + beyond.ATTITUDE
    base = pd.Series(1.0, index=list(keys))
    t = pd.DataFrame({"48-ENRS-P": base, "24-ENRS-P": base * r24, "45-ENRS-P": base.copy()}).T
    t.loc["45-ENRS-P", list(beyond.VELOCITY + beyond.ATTITUDE)] = r45_va
    return t


def test_reduced_rrs_claims_follow_the_rules():
    c = beyond.reduced_rrs_claims(_rows(1.2, 0.9)).set_index(["claim", "filter"])["verdict"]
    assert c[("minimal degradation", "24-ENRS-P")] == "holds"
    assert c[("better attitude and velocity", "45-ENRS-P")] == "holds"
    c = beyond.reduced_rrs_claims(_rows(1.4, 1.05)).set_index(["claim", "filter"])["verdict"]
    assert c[("minimal degradation", "24-ENRS-P")] == "fails"
    assert c[("better attitude and velocity", "45-ENRS-P")] == "fails"


def test_added_noise_factor_scales_every_table_5_9_entry():
    cfg = load_config("22-DGPS-P-T93")
    x = beyond.with_added_noise_factor(cfg, 100.0)
    assert dict(x.Q_filter_add) == {n: 100.0 * v for n, v in cfg.Q_filter_add}
    assert beyond.with_added_noise_factor(cfg, 1.0) is cfg and x.key() != cfg.key()
    with pytest.raises(ValueError, match="no added noise"):
        beyond.with_added_noise_factor(load_config("89-ENRS"), 10.0)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """22-DGPS-P and its 93-state-truth twin, 2 runs of 300 s, smoothed, in a temporary store."""
    d = tmp_path_factory.mktemp("results")
    return d, beyond.run_program(["22-DGPS-P", "22-DGPS-P-T93"], runs=3, duration_s=300.0, directory=d)


def test_smoothed_store_round_trips_and_its_forward_part_is_the_plain_monte_carlo(small):
    d, ds = small
    cfg = beyond.resized(["22-DGPS-P"], 3, 300.0)["22-DGPS-P"]
    again, cached = beyond.load_or_run_smoothed(cfg, directory=d)
    assert cached
    assert np.array_equal(again["smoothed_q_error"].values, ds["22-DGPS-P"]["smoothed_q_error"].values)
    plain, _ = results.load_or_run(cfg, directory=d)
    for v in ("error", "sigma_filter", "q_error", "q_sigma_filter", "nees"):
        assert np.array_equal(plain[v].values, again[v].values), v
    s = beyond.as_smoothed(again)
    row = stats.table_row(s)
    assert row == pytest.approx(beyond.sigma_true_row(again, smoothed=True).to_dict(), rel=1e-12)
    assert s.attrs["estimate"] == "smoothed"
    assert np.all(s["sigma_filter"].values <= again["sigma_filter"].values * (1 + 1e-9) + 1e-12)
    with pytest.raises(ValueError, match="no smoothed statistics"):
        beyond.as_smoothed(plain)
    cli = beyond.smoothed_run(cfg, cache=False)  # what `enrs run --smooth` prints
    assert stats.table_row(cli) == pytest.approx(row, rel=1e-12)


def test_smoothed_program_side_by_side_gives_the_bits_of_one_worker(small, tmp_path):
    """The two configurations computed in two forked workers: the numbers of the serial run."""
    d, ds = small
    two = beyond.run_program(["22-DGPS-P", "22-DGPS-P-T93"], runs=3, duration_s=300.0, workers=2,
                             directory=tmp_path)
    for name in ("22-DGPS-P", "22-DGPS-P-T93"):
        cfg = beyond.resized([name], 3, 300.0)[name]
        assert beyond.smoothed_result_path(cfg, tmp_path).is_file()  # written by its worker
        for v in ("smoothed_q_error", "smoothed_q_sigma", "q_error", "nees"):
            assert np.array_equal(two[name][v].values, ds[name][v].values, equal_nan=True), (name, v)


def test_smoother_memory_is_measured_on_the_stored_run_and_read_back(small, tmp_path, monkeypatch):
    """The measured smoothed run is the program's stored result (bitwise), measured once.

    A store without the measurement (the program ran first) is measured and rewritten; the
    program then loads that file; a second measurement reads the stored numbers without a run.
    """
    d, ds = small
    cfg = beyond.resized(["22-DGPS-P"], 3, 300.0)["22-DGPS-P"]
    store = tmp_path / "store"
    store.mkdir()
    path = beyond.smoothed_result_path(cfg, store)
    path.write_bytes(beyond.smoothed_result_path(cfg, d).read_bytes())  # the program's file, unmeasured
    mem = beyond.smoother_memory("22-DGPS-P", runs=3, duration_s=300.0, directory=store)
    assert not mem["stored"] and mem["peak_bytes"] > mem["store_bytes"] > 0 and mem["seconds"] > 0
    assert (mem["n_filter"], mem["steps"], mem["runs"]) == (22, 150, 3)
    measured, cached = beyond.load_or_run_smoothed(cfg, directory=store)
    assert cached and measured.attrs["memory_peak_traced_bytes"] == mem["peak_bytes"]
    for v in ("smoothed_q_error", "smoothed_q_sigma", "smoothed_nees", "error", "nees"):
        assert np.array_equal(measured[v].values, ds["22-DGPS-P"][v].values, equal_nan=True), v

    def no_run(*a, **k):
        raise AssertionError("the stored measurement was computed again")

    monkeypatch.setattr(engine, "run_smoothed_monte_carlo", no_run)
    again = beyond.smoother_memory("22-DGPS-P", runs=3, duration_s=300.0, directory=store)
    assert again["stored"] and {k: v for k, v in again.items() if k != "stored"} == \
        {k: v for k, v in mem.items() if k != "stored"}
    assert beyond.smoothed_result_path(beyond.resized(["48-ENRS"], 25, None)["48-ENRS"]) == \
        beyond.smoothed_result_path(beyond.resized(["48-ENRS"], None, None)["48-ENRS"])  # the book's run


def test_truth_comparison_and_smoothing_tables(small):
    _, ds = small
    t = beyond.truth_comparison({"22-DGPS-P": ds["22-DGPS-P"]}, {"22-DGPS-P": ds["22-DGPS-P-T93"]})
    assert len(t) == 9 and np.isfinite(t.to_numpy(dtype=float)).all()
    r = t.loc[("22-DGPS-P", "latitude_ft")]
    assert r["change"] == pytest.approx(r["sigma_true_93"] / r["sigma_true_41"] - 1)
    assert r["covers_93"] == (r["ratio_93"] >= beyond.COVERS)
    s = beyond.smoothing_table(ds)
    assert len(s) == 18 and (s["gain"] > 0).all()
    assert s.loc[("22-DGPS-P", "east_vel_fps"), "gain"] == pytest.approx(
        s.loc[("22-DGPS-P", "east_vel_fps"), "smoothed"] / s.loc[("22-DGPS-P", "east_vel_fps"), "filtered"])
    q = beyond.seventy_state_question(ds, reference="22-DGPS-P", candidates=("22-DGPS-P-T93",))
    assert bool(q.loc["22-DGPS-P-T93", "matches"]) == (q.loc["22-DGPS-P-T93", "worst"] <= 1 + beyond.ALIKE)


def test_retune_reports_the_smallest_covering_factor(small):
    d, ds = small
    out = beyond.retune_added_noise("22-DGPS-P", factors=(1.0, 1000.0), runs=3, duration_s=300.0, directory=d,
                                    reference=ds["22-DGPS-P"])
    assert list(out["ratios"].index) == [1.0, 1000.0]
    # factor 1 is the T93 configuration itself
    pd.testing.assert_series_equal(out["ratios"].loc[1.0], beyond.consistency_ratio(ds["22-DGPS-P-T93"]),
                                   check_names=False)
    worst = out["ratios"][out["required"]].min(axis=1)
    expected = next((f for f in (1.0, 1000.0) if worst[f] >= beyond.COVERS), None)
    assert out["factor"] == expected and out["best"] == worst.idxmax()


def test_retune_takes_the_smoothed_runs_forward_part_for_factor_one(small, tmp_path):
    d, ds = small
    kw = dict(factors=(1.0, 1000.0), runs=3, duration_s=300.0, reference=ds["22-DGPS-P"])
    out = beyond.retune_added_noise("22-DGPS-P", directory=d, **kw)
    fresh = tmp_path / "store"
    given = beyond.retune_added_noise("22-DGPS-P", directory=fresh, reference93=ds["22-DGPS-P-T93"], **kw)
    pd.testing.assert_frame_equal(given["ratios"], out["ratios"])
    # factor 1 was not run again: only the factor-1000 Monte Carlo is in the fresh store
    assert len(list(fresh.glob("22-DGPS-P-T93-*.nc"))) == 1
    with pytest.raises(ValueError, match="reference93 is not the result of 22-DGPS-P-T93"):
        beyond.retune_added_noise("22-DGPS-P", directory=fresh, reference93=ds["22-DGPS-P"], **kw)


def test_claims_across_the_sweep_read_each_point_against_the_baseline():
    keys = beyond.POSITION + beyond.VELOCITY + beyond.ATTITUDE
    base = pd.Series(1.0, index=list(keys))
    rows = []
    for R, f in ((4.0, 1.5), (640.0, 1.2)):
        row = {"config": "45-ENRS-P", "R_ft2": R}
        for q in keys:
            row[f"true:{q}"] = f if q in beyond.POSITION else 0.9
            row[f"filter:{q}"] = 2.0 if R > 100 else 0.5
        rows.append(row)
    t = beyond.claims_across_sweep(pd.DataFrame(rows).set_index(["config", "R_ft2"]), base)
    assert t.loc[("45-ENRS-P", 4.0), "minimal degradation"] == "fails"
    assert t.loc[("45-ENRS-P", 640.0), "minimal degradation"] == "holds"
    assert t.loc[("45-ENRS-P", 640.0), "better attitude and velocity"] == "holds"
    assert t.loc[("45-ENRS-P", 640.0), "degradation"] == pytest.approx(1.2)
    assert list(t["position covered"]) == [False, True]


def test_report_tables_are_flat_labelled_and_render_as_myst(small):
    from enrs.report import beyond as rb
    from enrs.report import display

    _, ds = small
    comparison = beyond.truth_comparison({"22-DGPS-P": ds["22-DGPS-P"]}, {"22-DGPS-P": ds["22-DGPS-P-T93"]})
    tables = [rb.truth_table(comparison), rb.coverage_table(comparison),
              rb.smoothing_wide(beyond.smoothing_table(ds), "gain")]
    for t in tables:
        assert not isinstance(t.index, pd.MultiIndex) and "Latitude (ft)" in t.columns
        assert all("(" in c and ")" in c for c in t.columns)  # every quantity header carries its unit
        display.myst_table(t, "table-x", "caption")
    cell = tables[0].loc["22-DGPS-P", "Latitude (ft)"]
    r = comparison.loc[("22-DGPS-P", "latitude_ft")]
    assert cell.startswith(display.fmt_num(r["sigma_true_93"])) and "%" in cell
    items = rb.smoothed_figures(ds["22-DGPS-P"], "22-DGPS-P")
    groups = ("position", "velocity", "attitude")
    assert [i["label"] for i in items] == [f"fig-beyond-22-dgps-p-{g}" for g in groups]
    for i in items:
        display.figure_directive(i["label"], i["caption"], i["alt"])
        assert len(i["figure"].axes) == 3
