"""RRS, GPS and DGPS error models: registries, dynamics, discretization, reduced forms, channels."""

import numpy as np
import pytest

from enrs.engine.discretize import discretize, van_loan
from enrs.models import aiding, dgps, gps, rrs
from enrs.models.base import CompositeModel, ErrorModel
from enrs.models.states import StateSet

MODELS = {"rrs": (rrs, 26, 6, 4), "gps": (gps, 30, 4, 7), "dgps": (dgps, 22, 4, 5)}


@pytest.mark.parametrize("key", list(MODELS))
def test_registry_counts_prefixes_and_tables(key):
    mod, n, n_ch, per = MODELS[key]
    s = mod.states()
    assert len(s) == n == 2 + n_ch * per
    assert all(name.startswith(f"{key}_") for name in s.names)
    table = mod.table()
    assert list(table["number"]) == list(range(1, n + 1))
    assert table["symbol"].str.len().min() > 0 and table["source"].str.contains("Table A").all()
    assert isinstance(mod.model(), ErrorModel)


def test_names_unique_across_models_and_composable():
    full = StateSet.concat("all", [rrs.states(), gps.states(), dgps.states()])
    assert len(full) == 26 + 30 + 22
    comp = CompositeModel("aiding", (rrs.model(), gps.model(), dgps.model()))
    assert comp.F().shape == (78, 78)


@pytest.mark.parametrize("key", list(MODELS))
def test_channel_state_names_are_exactly_the_channel_states(key):
    mod, n, n_ch, per = MODELS[key]
    s = mod.states()
    seen = []
    for ch in range(n_ch):
        names = mod.channel_state_names(ch)
        assert len(names) == per
        tag = f"T{ch + 1}_" if key == "rrs" else f"sv{ch + 1}_"
        assert names == [m for m in s.names if tag in m]  # all of them, in state order
        assert mod.model().channel_state_names(ch) == names
        seen += names
    common = [m for m in s.names if m not in seen]
    assert len(set(seen)) == len(seen) == n_ch * per
    assert common == list(mod.BIAS_STATE_NAMES if key == "rrs" else mod.CLOCK_STATE_NAMES)
    # reduced forms own no channel states: an SV change leaves them alone
    reduced = mod.bias_model() if key == "rrs" else mod.clock_model()
    assert all(reduced.channel_state_names(ch) == [] for ch in range(n_ch))
    assert mod.model().channel_kind == ("transponder" if key == "rrs" else "sv")
    for bad in (-1, n_ch):
        with pytest.raises(ValueError, match=f"channel {bad}"):
            mod.channel_state_names(bad)


@pytest.mark.parametrize("key", list(MODELS))
def test_reduced_forms_are_subsets_by_name(key):
    mod = MODELS[key][0]
    full = mod.model()
    red = mod.bias_model() if key == "rrs" else mod.clock_model()
    assert len(red.states) == 2
    idx = full.states.map_to(red.states)
    for a, b in ((full.F(), red.F()), (full.Qc(), red.Qc()), (full.P0(), red.P0())):
        np.testing.assert_array_equal(a[np.ix_(idx, idx)], b)
    # nothing dropped couples into what is kept (block structure)
    keep = np.zeros(len(full.states), bool)
    keep[idx] = True
    assert not full.F()[np.ix_(keep, ~keep)].any()


def test_clock_bias_integrates_drift_and_discretizes_exactly():
    for mod in (gps, dgps):
        m = mod.clock_model(tuning="filter")
        F, Q = m.F(), m.Qc()
        np.testing.assert_array_equal(F, [[0.0, 1.0], [0.0, 0.0]])  # eqs. 3.19, 4.1
        qb, qd = np.diag(Q)
        for dt in (0.5, 10.0):
            Phi, Qd = discretize(F, Q, dt)
            np.testing.assert_allclose(Phi, [[1.0, dt], [0.0, 1.0]], atol=1e-12)
            exact = np.array([[qb * dt + qd * dt**3 / 3, qd * dt**2 / 2], [qd * dt**2 / 2, qd * dt]])
            np.testing.assert_allclose(Qd, exact, rtol=1e-9)


@pytest.mark.parametrize("key", list(MODELS))
def test_markov_states_keep_their_variance_independent_of_step(key):
    # Q = 2 sigma^2 / tau: the discrete variance recursion P = Phi^2 P + Qd converges to
    # q tau / 2 whatever the step (exact discretization of eqs. 3.6, 3.22, 4.4)
    mod = MODELS[key][0]
    m = mod.model()
    F, Q = m.F(), m.Qc()
    markov = [i for i in range(len(m.states)) if F[i, i] < 0]
    assert markov
    for dt in (1.0, 6.0, 60.0):
        Phi, Qd = discretize(F, Q, dt)
        Phi2, Qd2 = van_loan(F, Q, dt)
        np.testing.assert_allclose(Phi, Phi2, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(np.diag(Qd), np.diag(Qd2), rtol=1e-7, atol=1e-20)
        for i in markov:
            tau = -1.0 / F[i, i]
            stationary = Qd[i, i] / (1.0 - Phi[i, i] ** 2)
            assert stationary == pytest.approx(Q[i, i] * tau / 2, rel=1e-9)


def test_transponder_atmosphere_is_the_printed_range_error_state():
    """Baseline: eq. 3.18 as printed (a range error in ft), the numbers of eqs. 3.8, 3.10, Table 5.10."""
    p = rrs.parameters().entry("rrs_T1_atm")
    assert p.state.unit == "ft" and p.kind == "markov" and p.tau_s == 300.0
    # eq. 3.8: P0 = 100 (PPM)^2 = 1e-10; eq. 3.10: Q = 2 sigma^2 / 300 s with sigma^2 = 1e-10; stationary = P0
    assert p.p0 == pytest.approx(100 * (1e-6) ** 2)
    assert p.q_truth == pytest.approx(2 * 1e-10 / 300.0)
    assert p.q_truth * p.tau_s / 2 == pytest.approx(p.p0)
    assert p.q_filter == 6.66e-6  # Table 5.10 filter value, as printed
    for i in range(1, 7):
        e = rrs.parameters().entry(f"rrs_T{i}_atm")
        assert (e.p0, e.q_truth, e.q_filter) == (p.p0, p.q_truth, p.q_filter)


def test_truth_values_from_the_text():
    g, d = gps.parameters(), dgps.parameters()
    assert g.entry("gps_clk_b").p0 == 9.0e14 and g.entry("gps_clk_d").p0 == 9.0e10  # eq. 3.21
    assert d.entry("dgps_clk_b").p0 == 9.0e14 and d.entry("dgps_clk_d").p0 == 9.0e10  # eq. 4.3
    assert [g.entry(f"gps_sv1_{s}").tau_s for s in ("cl", "trop", "ion")] == [1.0, 500.0, 1500.0]
    # code loop: Q tau / 2 = P0 (eq. 3.23, 3.25)
    cl = g.entry("gps_sv3_cl")
    assert cl.q_truth * cl.tau_s / 2 == pytest.approx(cl.p0)
    assert d.entry("dgps_sv4_x").p0 == 0.35  # eq. 4.5
    # truth: receiver clocks, survey and ephemeris errors carry no process noise (Tables 5.10-5.12)
    for m in (rrs.model(), gps.model(), dgps.model()):
        F, Q = m.F(), m.Qc()
        nonzero = {m.states.names[i] for i in np.flatnonzero(np.diag(Q))}
        assert all(F[m.states.index(n), m.states.index(n)] < 0 for n in nonzero)


def test_filter_tuning_and_overrides():
    f = gps.model(tuning="filter")
    q = dict(zip(f.states.names, np.diag(f.Qc()), strict=True))
    assert q["gps_clk_b"] == 1e-2 and q["gps_clk_d"] == 1e-6 and q["gps_sv2_x"] == 1e-2  # Table 5.11
    t = rrs.tuning_table()
    assert len(t) == 6 and t.iloc[5]["numbers"] == "6,10,14,18,22,26"  # Table 5.10 row layout
    assert len(gps.tuning_table()) == 9 and len(dgps.tuning_table()) == 7
    m = dgps.clock_model(tuning="filter", q_overrides={"dgps_clk_b": 0.5}, p0_overrides={"dgps_clk_d": 9e6})
    assert m.Qc()[0, 0] == 0.5 and m.P0()[1, 1] == 9e6
    with pytest.raises(KeyError, match="dgps_sv1_trop"):
        dgps.clock_model(q_overrides={"dgps_sv1_trop": 1.0})
    with pytest.raises(ValueError, match="must be finite"):
        dgps.clock_model(q_overrides={"dgps_clk_b": -1.0})
    with pytest.raises(ValueError, match="tuning"):
        gps.model(tuning="tuned")
    with pytest.raises(ValueError, match="drops gps_clk_d"):
        gps.model(names=["gps_clk_b"])
    sub = gps.model(names=["gps_clk_b", "gps_clk_d", "gps_sv1_trop"])
    assert sub.states.label == "GPS3" and sub.channel_state_names(0) == ["gps_sv1_trop"]


def test_malformed_data_file_is_rejected(tmp_path):
    src = aiding.PARAMETERS_CSV.read_text().splitlines()
    header = next(i for i, ln in enumerate(src) if ln.startswith("model,"))
    bad_kind = tmp_path / "kind.csv"
    bad_kind.write_text("\n".join(src[: header + 2] + [src[header + 1].replace(",bias,", ",biass,")]))
    with pytest.raises(ValueError, match="biass"):
        aiding.load_aiding_parameters("rrs", "X", 6, path=str(bad_kind))
    short = tmp_path / "short.csv"
    short.write_text("\n".join(src[: header + 1] + ["rrs,common,rrs_br,x,ft"]))
    with pytest.raises(ValueError, match="malformed row"):
        aiding.load_aiding_parameters("rrs", "X", 6, path=str(short))
    num = tmp_path / "num.csv"
    num.write_text("\n".join(src[: header + 1] + [src[header + 1].replace(",1.0,0.0,", ",one,0.0,")]))
    with pytest.raises(ValueError, match="not a number"):
        aiding.load_aiding_parameters("rrs", "X", 6, path=str(num))
    with pytest.raises(KeyError, match="galileo"):
        aiding.load_aiding_parameters("galileo", "X", 4)
    with pytest.raises(ValueError, match="n_channels"):
        aiding.load_aiding_parameters("rrs", "X", -1)
