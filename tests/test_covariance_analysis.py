"""Covariance analysis and the error budget against the Monte Carlo (issue 13, items 1-3).

* A hand-built linear problem that exercises every path of the engine (reduced-order filter
  with its own dynamics, a time-varying block, a delayed measurement, an SV-change reset, a
  measurement biased at the nominal, mistuned Q and R): covariance analysis equals the limit of
  a 2,000-run Monte Carlo within the chi-square band, and a deliberately wrong analysis does not.
* Real configurations (one with DGPS delta-range across an SV change, one with range and DGPS
  pseudorange): the Monte Carlo sigma_true of every output quantity is inside its 95 %
  chi-square interval around the covariance-analysis value at most stored times.
* A full-order filter (truth = filter, no tuning): sigma_true = sigma_filter.
* The error budget: the parts add up to the total, each part is what doubling its source adds,
  and the thesis grouping covers every truth state of every configuration.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as st

from enrs.engine import (
    FilterHealthWarning,
    MeasurementSlot,
    Problem,
    TunedModel,
    prepare,
    run_monte_carlo,
    stats,
)
from enrs.engine.covariance_analysis import Source, _Jacobian, run_covariance_analysis
from enrs.models.base import CompositeModel, ConstantModel
from enrs.models.states import State, StateSet


# ---------------------------------------------------------------------------
# A linear problem with every feature (contracts as in tests/test_engine.py)
# ---------------------------------------------------------------------------
class StubTrajectory:
    def __init__(self, span: float, dt: float = 1.0):
        self.name = "stub-ca"
        self.dt = dt
        self.t = np.arange(0.0, span + dt / 2, dt)

    def index_at(self, t: float) -> int:
        return int(round((t - self.t[0]) / self.dt))


def _states(label, names):
    return StateSet(label, tuple(State(n, n, "ft", f"test state {n}") for n in names))


def _markov(label, sigma, tau, sigma_c):
    """A first-order Markov state (sigma ft, tau s) and a random constant (sigma_c ft)."""
    F = np.diag([-1.0 / tau, 0.0])
    return ConstantModel(_states(label, [f"{label}_m", f"{label}_c"]), F, np.diag([2 * sigma**2 / tau, 0.0]),
                         np.diag([sigma**2, sigma_c**2]))


def _clock(p_bias=400.0, p_drift=1.0, q_bias=1e-2, q_drift=1e-4):
    """Receiver clock: bias integrates drift (cf. eq. 4.1-4.3)."""
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    return ConstantModel(_states("CLK", ["CLK_b", "CLK_d"]), F, np.diag([q_bias, q_drift]),
                         np.diag([p_bias, p_drift]))


class Oscillator:
    """Time-varying damped oscillator driven by a Markov and a random-constant input (like an INS)."""

    time_invariant = False

    def __init__(self, damping=0.02):
        self.damping = damping
        self.states = _states("TV", ["TV_p", "TV_v", "TV_b", "TV_c"])

    def cache_key(self):
        return ("Oscillator", self.damping)

    def F(self, traj, k):
        w = 0.05 * (1.0 + 0.5 * np.sin(2 * np.pi * k / 300.0))
        return np.array([[0.0, 1.0, 0.0, 0.0], [-(w**2), -self.damping, 3.0, 2.0 * w],
                         [0.0, 0.0, -1.0 / 60.0, 0.0], [0.0, 0.0, 0.0, 0.0]])

    def Qc(self, traj=None, k=0):
        return np.diag([0.0, 1e-3, 2.0 * 1e-2 / 60.0, 0.0])

    def P0(self):
        return np.diag([100.0, 1.0, 1e-2, 1e-2])


class Linear:
    """z = h_ch . x (+ bias_ch at the truth only), one row per channel."""

    def __init__(self, truth_states, filter_states, rows, interval_s=6.0, name="lin", bias=None):
        self.name, self.interval_s = name, interval_s
        self.rows = rows
        self.bias = bias or {}
        self.Ht = {c: np.array([r.get(n, 0.0) for n in truth_states.names]) for c, r in rows.items()}
        self.Hf = {c: np.array([r.get(n, 0.0) for n in filter_states.names]) for c, r in rows.items()}

    def channels(self, k):
        return tuple(self.rows)

    def synthesize(self, k, ch, x, x_prev=None):
        return x @ self.Ht[ch] + self.bias.get(ch, 0.0)

    def predict(self, k, ch, x, x_prev=None):
        return x @ self.Hf[ch], np.broadcast_to(self.Hf[ch], x.shape)


class Delayed(Linear):
    """Truth: the change of h . x over the interval per second (a delta-range); filter: a rate row."""

    needs_previous = True

    def __init__(self, truth_states, filter_states, rows, frows, interval_s=10.0):
        super().__init__(truth_states, filter_states, rows, interval_s, name="delta")
        self.Hf = {c: np.array([r.get(n, 0.0) for n in filter_states.names]) for c, r in frows.items()}

    def synthesize(self, k, ch, x, x_prev=None):
        assert x_prev is not None
        return (x - x_prev) @ self.Ht[ch] / self.interval_s


def _outputs(traj, k, states):
    M = np.zeros((3, len(states)))
    M[0, states.index("TV_p")] = 1.0
    M[0, states.index("MK_m")] = 1.0
    M[1, states.index("CLK_b")] = 1.0 + 1e-3 * k
    M[2, states.index("SV_c")] = 2.0
    return M


def _sv_channel(channel):
    """The SV block's states of channel 1 (the channel that changes SV at 150 s)."""
    return ["SV_m", "SV_c"] if channel == 1 else []


def linear_problem(span=400.0, R_scale=1.0, doubled=None):
    """Truth 12 states; filter 11 (no MK_c, its own oscillator damping and Markov time, tuned Q, R).

    ``doubled``: ("P0" | "Q", state) or ("R", measurement name) whose truth value is doubled.
    """
    truth_blocks = [Oscillator(0.02), _markov("MK", 3.0, 120.0, 2.0), _clock(),
                    TunedModel(_markov("SV", 2.0, 1e9, 1.5), channel_fn=_sv_channel, channel_kind="sv")]
    if doubled is not None and doubled[0] in ("P0", "Q"):
        kind, name = doubled
        for i, b in enumerate(truth_blocks):
            if name in b.states:
                q = b.Qc(None, 0)[b.states.index(name), b.states.index(name)]
                kw = {"P0_scale": ((name, 2.0),)} if kind == "P0" else {"Q_override": ((name, 2.0 * q),)}
                if isinstance(b, TunedModel):
                    kw.update(channel_fn=b.channel_fn, channel_kind=b.channel_kind)
                    b = b.base
                truth_blocks[i] = TunedModel(b, **kw)
    truth = CompositeModel("lin truth", tuple(truth_blocks))
    mk_f = ConstantModel(_states("MKF", ["MK_m"]), np.diag([-1.0 / 90.0]), np.diag([2 * 9.0 / 90.0]),
                         np.diag([9.0]))
    filt = CompositeModel("lin filter", (
        TunedModel(Oscillator(0.03), Q_override=(("TV_v", 3e-3),)), mk_f,
        TunedModel(_clock(), Q_override=(("CLK_b", 5e-2),)),
        TunedModel(_markov("SV", 2.0, 1e9, 1.5), channel_fn=_sv_channel, channel_kind="sv"),
    ))
    rows = {0: {"TV_p": 1.0, "CLK_b": 1.0}, 1: {"SV_m": 1.0, "SV_c": 1.0, "CLK_b": 1.0},
            2: {"MK_m": 1.0, "MK_c": 1.0, "TV_v": 5.0}}
    rng = Linear(truth.states, filt.states, rows, bias={2: 0.8}, name="rng")
    dr = Delayed(truth.states, filt.states, {0: {"TV_p": 1.0, "CLK_b": 1.0}, 1: {"SV_m": 1.0, "CLK_b": 1.0}},
                 {0: {"TV_v": 1.0, "CLK_d": 1.0}, 1: {"CLK_d": 1.0}})
    R = {"rng": 4.0, "delta": 0.2}
    if doubled is not None and doubled[0] == "R":
        R[doubled[1]] *= 2.0
    slots = (MeasurementSlot(rng, R["rng"] * R_scale, 9.0), MeasurementSlot(dr, R["delta"], 0.1))
    return Problem("lin", StubTrajectory(span + 10.0), truth, filt, slots, dt=2.0, output_interval=4.0,
                   duration=span, events=((150.0, 1, "sv"),), output_fn=_outputs,
                   output_names=("p_sum", "clock", "sv_c"))


def _inside(s_mc, s_ca, n_runs, level=0.95):
    """Sample sigmas inside the chi-square interval of n_runs around the exact sigma."""
    dof = n_runs - 1
    lo = np.sqrt(st.chi2.ppf(0.5 - level / 2, dof) / dof)
    hi = np.sqrt(st.chi2.ppf(0.5 + level / 2, dof) / dof)
    return (s_mc >= lo * s_ca) & (s_mc <= hi * s_ca)


# ---------------------------------------------------------------------------
# 1. Linear cross-check: the Monte Carlo limit
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def linear_case():
    prep = prepare(linear_problem())
    N = 2000
    mc = run_monte_carlo(prep, runs=N, seed=13)
    ca = run_covariance_analysis(prep)
    return prep, mc, ca, N


def test_linear_problem_covariance_equals_monte_carlo_limit(linear_case):
    prep, mc, ca, N = linear_case
    assert prep.resets and any(getattr(s.meas, "needs_previous", False) for s in prep.problem.measurements)
    s_mc = stats.sigma_true(mc.error)[1:]
    s_ca = ca.sigma_true[1:]
    live = s_ca > 0
    inside = _inside(s_mc, s_ca, N)[live]
    assert inside.mean() >= 0.85, inside.mean()  # seeds 1, 2, 5, 13: 0.94, 0.89, 0.96 (N = 8000), 0.99
    ratio = s_mc.mean(axis=0)[live.all(0)] / s_ca.mean(axis=0)[live.all(0)]
    assert np.all(np.abs(ratio - 1) < 0.04), ratio  # temporal averages: within 2.5 % over those seeds
    q_in = _inside(stats.sigma_true(mc.q_error)[1:], ca.q_sigma_true[1:], N)
    assert q_in.mean() >= 0.85, q_in.mean(axis=0)
    # The filter is mistuned and of reduced order: sigma_true is not sigma_filter, so the check has teeth.
    assert np.max(np.abs(ca.sigma_filter[1:][live] / s_ca[live] - 1)) > 0.3
    # Linear measurements: the filter's P is the same in every run and equals the analysis' P.
    np.testing.assert_allclose(ca.sigma_filter, mc.sigma_filter[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ca.q_sigma_filter, mc.q_sigma_filter[0], rtol=1e-9, atol=1e-12)


def test_linear_problem_mean_from_the_biased_measurement(linear_case):
    prep, mc, ca, N = linear_case
    m_mc = stats.mean_error(mc.error)
    se = ca.sigma_true / np.sqrt(N)
    live = se > 0
    z = (m_mc[live] - ca.mean_error[live]) / se[live]
    assert np.mean(np.abs(z) < 3.0) > 0.95, np.abs(z).max()  # correlated over time: 0.976 to 1.0 by seed
    assert np.max(np.abs(ca.mean_error[live]) / se[live]) > 10  # the bias of 0.8 ft is visible
    zq = (stats.mean_error(mc.q_error) - ca.q_mean_error)[1:] / (ca.q_sigma_true[1:] / np.sqrt(N))
    assert np.mean(np.abs(zq) < 3.0) > 0.95


def test_a_wrong_analysis_fails_the_same_check(linear_case):
    prep, mc, ca, N = linear_case
    wrong = run_covariance_analysis(linear_problem(R_scale=3.0))  # truth range noise 3x too large
    s_mc = stats.sigma_true(mc.error)[1:]
    live = wrong.sigma_true[1:] > 0
    assert _inside(s_mc, wrong.sigma_true[1:], N)[live].mean() < 0.6


def test_result_dataset_has_the_monte_carlo_summary_schema(linear_case, tmp_path):
    """The store and the book read the covariance statistics under the Monte Carlo summary's names."""
    import xarray as xr

    from enrs.study import results

    prep, mc, ca, N = linear_case
    summary = stats.summarize(results.to_dataset(mc))
    ds = ca.to_dataset()
    missing = set(summary.data_vars) - set(ds.data_vars) - {"nees_mean"}
    assert not missing, missing
    for v in summary.data_vars:
        if v in ds:
            assert ds[v].dims == summary[v].dims, v
    assert ds.attrs["mode"] == "covariance" and ds.attrs["runs"] == 0
    path = tmp_path / "ca.nc"
    ds.to_netcdf(path)
    with xr.open_dataset(path) as back:
        np.testing.assert_array_equal(back["q_sigma_true"].values, ca.q_sigma_true)
    row = ca.table_row()
    assert list(row) == ["p_sum", "clock", "sv_c"]  # names without a TABLE_KEYS entry pass through


def test_matched_linear_filter_sigma_true_is_sigma_filter():
    p = linear_problem()
    truth = p.truth
    rows = {0: {"TV_p": 1.0, "CLK_b": 1.0}, 1: {"SV_m": 1.0, "SV_c": 1.0, "CLK_b": 1.0},
            2: {"MK_m": 1.0, "MK_c": 1.0}}
    m = Linear(truth.states, truth.states, rows)
    full = Problem("full", p.traj, truth, truth, (MeasurementSlot(m, 4.0, 4.0),), dt=2.0, output_interval=4.0,
                   duration=400.0, events=p.events, output_fn=_outputs, output_names=p.output_names)
    ca = run_covariance_analysis(full)
    np.testing.assert_allclose(ca.sigma_true, ca.sigma_filter, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ca.q_sigma_true, ca.q_sigma_filter, rtol=1e-10, atol=1e-12)
    assert np.all(ca.mean_error == 0)


def test_delayed_block_restricted_to_its_support_changes_nothing():
    prep = prepare(linear_problem(span=200.0))
    a = run_covariance_analysis(prep)
    b = run_covariance_analysis(prep, reduce=False)
    assert a.info["n_joint"] < b.info["n_joint"]
    for k in ("sigma_true", "q_sigma_true", "mean_error", "sigma_filter"):
        np.testing.assert_allclose(a.arrays[k], b.arrays[k], rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------------------
# 2. Real configurations
# ---------------------------------------------------------------------------
def _config_problem(name, duration):
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    return build_problem(load_config(name).with_overrides(duration=duration))


@pytest.mark.parametrize("name, duration, resets", [
    # DGPS PR + delta-range (two-epoch truth, delayed state) across the SV change at 2280 s
    ("22-DGPS-1", 2400.0, True),
    # RRS range + DGPS PR with the 48-state reduced filter
    ("48-ENRS-P", 600.0, False),
])
def test_real_configuration_monte_carlo_inside_chi_square_band(name, duration, resets):
    prep = prepare(_config_problem(name, duration))
    assert bool(prep.resets) == resets
    ca = run_covariance_analysis(prep)
    N = 20
    mc = run_monte_carlo(prep, runs=N, seed=1991)
    inside = _inside(stats.sigma_true(mc.q_error), ca.q_sigma_true, N)
    # Measured (seeds 1991 and 7): 22-DGPS-1 0.93, 0.96; 48-ENRS-P 0.98, 0.96 of (time, quantity).
    assert inside.mean() >= 0.85, inside.mean(axis=0)
    assert np.all(inside.mean(axis=0) >= 0.6), inside.mean(axis=0)
    # The filter's own sigma at the nominal is the Monte Carlo's (relinearized at x_hat) to 1e-3.
    np.testing.assert_allclose(ca.q_sigma_filter, stats.mean_sigma_filter(mc.q_sigma_filter), rtol=1e-3)
    # Truth Jacobians by central differences = predict's exact H (sigma-weighted) where both are one function.
    assert ca.info["jacobian_rel_diff"] < 1e-6
    assert np.all(np.abs(ca.q_mean_error) < 1e-6 * ca.q_sigma_true.max(axis=0))  # difference models: no bias


def test_mixed_delta_range_bias_is_the_monte_carlo_mean():
    """The "mixed" delta-range truth carries Rdot - dR/T of the true geometry: a deterministic residual."""
    from enrs.study import config, problem

    cfg = config.parse_config({
        "name": "mixed", "truth": ["INS41", "DGPS22"],
        "filter": [{"block": "INS20", "tuning": "truth"}, {"block": "DGPS2", "tuning": "filter"}],
        "measurements": [{"name": "dgps_pr", "R_filter": 30.0},
                         {"name": "delta_range", "options": {"delta_range_model": "mixed"}}],
        "profile": "fighter", "duration": 900.0,
    })
    prep = prepare(problem.build_problem(cfg))
    ca = run_covariance_analysis(prep)
    N = 40
    with pytest.warns(FilterHealthWarning, match="NEES far above"):  # the filter ignores a known bias
        mc = run_monte_carlo(prep, runs=N, seed=5)
    assert np.all(np.abs(ca.q_mean_error / ca.q_sigma_true)[1:].max(axis=0) > 10)  # a bias of many sigma
    z = (stats.mean_error(mc.q_error) - ca.q_mean_error)[1:] / (ca.q_sigma_true[1:] / np.sqrt(N))
    assert np.mean(np.abs(z) < 3) > 0.95, np.mean(np.abs(z) < 3, axis=0)  # measured 0.99


def test_full_order_real_filter_sigma_true_equals_sigma_filter():
    """INS41 + DGPS22 truth and the same filter, DGPS pseudoranges, 10 min of the fighter."""
    from enrs.study import config, problem

    cfg = config.parse_config({
        "name": "full-63", "truth": ["INS41", "DGPS22"],
        "filter": [{"block": "INS41", "tuning": "truth"}, {"block": "DGPS22", "tuning": "truth"}],
        "measurements": ["dgps_pr"], "profile": "fighter", "duration": 600.0,
    })
    ca = run_covariance_analysis(problem.build_problem(cfg))
    live = ca.sigma_filter > 0
    dev = np.abs(ca.sigma_true[live] / ca.sigma_filter[live] - 1)
    # Round-off only: the clock drift's sigma collapses from 3e5 to 0.24 ft/s in two epochs (eq. 4.3),
    # which costs ~1e-4 relative in both P and the joint covariance; later the two agree to 1e-5.
    assert dev.max() < 1e-3
    late = ca.times >= 100.0
    np.testing.assert_allclose(ca.sigma_true[late], ca.sigma_filter[late], rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(ca.q_sigma_true[late], ca.q_sigma_filter[late], rtol=1e-5)
    assert np.all(ca.sigma_true[~live] == 0)


def test_truth_jacobian_by_central_differences_matches_predict():
    prep = prepare(_config_problem("48-ENRS", 120.0))
    sig = np.sqrt(np.diag(prep.sqrtP0_truth @ prep.sqrtP0_truth.T))
    jac = _Jacobian(prep.n_t, False)
    checked = set()
    for j in sorted(prep.schedule):
        for ep in prep.schedule[j]:
            slot = prep.problem.measurements[ep.slot]
            if getattr(slot.meas, "needs_previous", False):
                continue
            for ch in ep.channels:
                z0, Ht, _ = jac(slot.meas, ep.k, ch, sig, None)
                zh, Hf = slot.meas.predict(ep.k, ch, np.zeros((1, prep.n_f)))
                Hf = Hf[0]
                w = sig[prep.map]
                err = np.max(np.abs(Ht[prep.map] - Hf) * w) / np.sqrt(np.sum((Hf * w) ** 2))
                assert err < 1e-7, (slot.meas.name, ch, err)
                assert abs(z0 - zh[0]) < 1e-9
                # filter states the measurement does not read get an exactly zero truth column
                assert np.all(Ht[prep.map[Hf == 0]] == 0)
                checked.add(slot.meas.name)
    assert checked == {"rrs_range", "rrs_range_rate", "dgps_pseudorange"}


# ---------------------------------------------------------------------------
# 3. Error budget
# ---------------------------------------------------------------------------
LINEAR_SOURCES = (
    Source("P0 oscillator", "P0", ("TV_p", "TV_v", "TV_b", "TV_c")),
    Source("P0 markov", "P0", ("MK_m", "MK_c")),
    Source("P0 clock", "P0", ("CLK_b", "CLK_d")),
    Source("P0 sv", "P0", ("SV_m", "SV_c")),
    Source("Q oscillator velocity", "Q", ("TV_v",)),
    Source("Q oscillator input", "Q", ("TV_b",)),
    Source("Q markov", "Q", ("MK_m",)),
    Source("Q clock", "Q", ("CLK_b", "CLK_d")),
    Source("Q sv", "Q", ("SV_m", "SV_c")),
    Source("Q none", "Q", ("TV_p", "TV_c", "MK_c")),  # states without process noise: an inert source
    Source("R range", "R", ("rng",)),
    Source("R delta", "R", ("delta",)),
)


@pytest.fixture(scope="module")
def linear_budget():
    prep = prepare(linear_problem())
    return prep, run_covariance_analysis(prep), run_covariance_analysis(prep, sources=LINEAR_SOURCES)


def test_budget_parts_add_up_to_the_total(linear_budget):
    prep, total, b = linear_budget
    assert b.var_budget.shape == (len(LINEAR_SOURCES), len(b.times), prep.n_f)
    np.testing.assert_allclose(b.var_budget.sum(axis=0), total.sigma_true**2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b.q_var_budget.sum(axis=0), total.q_sigma_true**2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b.sigma_filter, total.sigma_filter, rtol=0, atol=0)
    assert b.var_budget.min() > -1e-9 * total.sigma_true.max() ** 2  # each part a variance
    assert np.all(b.var_budget[b.source_names.index("Q none")] == 0)
    assert np.all(b.var_budget[b.source_names.index("Q sv")][1:].max(axis=0) > 0)  # 8e-9 ft^2/s: small, not 0
    # additive shares of the temporal average (the tables' statistic)
    np.testing.assert_allclose(b.budget_average().sum(axis=0), total.q_sigma_true.mean(axis=0), rtol=1e-10)


def _alone(sources, kind, name):
    """The partition with state ``name`` taken out of its ``kind`` source into a source of its own."""
    out = []
    for s in sources:
        if s.kind == kind and name in s.members:
            rest = tuple(m for m in s.members if m != name)
            out.append(Source(f"{kind} {name} alone", kind, (name,)))
            if rest:
                out.append(Source(s.name, kind, rest))
        else:
            out.append(s)
    return tuple(out)


@pytest.mark.parametrize("doubled", [
    ("P0", "TV_c"),  # a random constant of the time-varying block
    ("P0", "SV_c"),  # includes its redraw at the SV change
    ("Q", "TV_b"),  # Markov noise entering a coupled time-varying block (van Loan on the reached states)
    ("Q", "CLK_d"),  # noise of a coupled time-invariant block
    ("R", "rng"),
])
def test_budget_part_is_what_doubling_its_source_adds(linear_budget, doubled):
    """Fixed gains: sigma_true^2 is linear in each source, so doubling it adds exactly its part."""
    prep, total, _ = linear_budget
    kind, name = doubled
    sources = LINEAR_SOURCES if kind == "R" else _alone(LINEAR_SOURCES, kind, name)
    b = run_covariance_analysis(prep, sources=sources)
    label = "R range" if kind == "R" else f"{kind} {name} alone"
    part = b.var_budget[b.source_names.index(label)]
    twice = run_covariance_analysis(linear_problem(doubled=doubled))
    np.testing.assert_allclose(twice.sigma_filter, total.sigma_filter, rtol=1e-12)  # the filter is unchanged
    assert np.max(part) > 1e-4 * np.max(total.sigma_true**2)  # a part that matters
    np.testing.assert_allclose(twice.sigma_true**2 - total.sigma_true**2, part, rtol=1e-7,
                               atol=1e-11 * np.max(total.sigma_true**2))
    q_part = b.q_var_budget[b.source_names.index(label)]
    np.testing.assert_allclose(twice.q_sigma_true**2 - total.q_sigma_true**2, q_part,
                               rtol=1e-7, atol=1e-11 * np.max(total.q_sigma_true**2))


def test_budget_sources_must_partition_the_inputs():
    prep = prepare(linear_problem(span=40.0))
    with pytest.raises(ValueError, match="in no P0 source"):
        run_covariance_analysis(prep, sources=LINEAR_SOURCES[1:])
    with pytest.raises(ValueError, match="in no Q source"):
        run_covariance_analysis(prep, sources=[s for s in LINEAR_SOURCES if s.name != "Q markov"])
    with pytest.raises(ValueError, match="in two"):
        run_covariance_analysis(prep, sources=LINEAR_SOURCES + (Source("again", "R", ("rng",)),))
    with pytest.raises(ValueError, match="measurements in no R source"):
        run_covariance_analysis(prep, sources=[s for s in LINEAR_SOURCES if s.name != "R delta"])
    with pytest.raises(ValueError, match="kind"):
        Source("x", "W", ("TV_p",))


def test_every_model_state_has_one_error_source_family():
    from enrs.study import budget
    from enrs.study.config import MODEL_BLOCKS, BlockSpec
    from enrs.study.problem import _make_block

    seen = set()
    for block in MODEL_BLOCKS:
        model, _ = _make_block(BlockSpec(block, "truth"))
        for n in model.states.names:
            fams = [f for f, rx in budget._COMPILED if rx.fullmatch(n)]
            assert len(fams) == 1, (n, fams)
            seen.add(budget.family(n))
    assert budget.family("phi_x", "Q") == "gyro noise" and budget.family("dV_z", "Q") == "accelerometer noise"
    assert budget.family("dg_x", "Q") == "gravity"
    assert seen == {f for f, _ in budget.FAMILIES}  # no family is dead
    with pytest.raises(KeyError, match="no error-source family"):
        budget.family("warp_drift")


def test_real_budget_adds_up_and_its_table_matches_the_table_row():
    from dataclasses import replace

    from enrs.engine import stats as engine_stats
    from enrs.study import budget
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config("48-ENRS-P").with_overrides(duration=240.0)
    for scale, rtol in ((1.0, 5e-3), (1e-8, 1e-9)):
        prep = prepare(build_problem(replace(cfg, clock_variance_scale=scale)))
        total = run_covariance_analysis(prep)
        b = budget.error_budget(prep)
        rel = np.abs(b.q_var_budget.sum(axis=0) / total.q_sigma_true**2 - 1)
        # Round-off of the 9e14 ft^2 receiver-clock P0 (eq. 4.3) collapsing at the first epoch, not a
        # modelling error: it scales with the clock variance (sec. 5.1.1's conditioning problem).
        assert rel.max() < rtol, (scale, rel.max())
    df = budget.budget_table(b)
    assert list(df.index) == list(engine_stats.TABLE_KEYS.values())
    row = budget.covariance_table_row(b)
    assert set(row) == set(engine_stats.TABLE_KEYS.values())
    np.testing.assert_allclose(df["total"].values, [row[k] for k in df.index], rtol=1e-12)
    np.testing.assert_allclose(df.drop(columns="total").sum(axis=1).values, df["total"].values, rtol=1e-12)
    frac = budget.budget_table(b, fraction=True)
    np.testing.assert_allclose(frac.drop(columns="total").sum(axis=1).values, 1.0, rtol=1e-12)
    assert "R rrs_range" in df.columns and "Q gyro noise" in df.columns and "P0 gyro drift" in df.columns
    js = budget.budget_json(b, top=3)
    assert set(js) == set(row) and all(len(v["sources"]) == 3 for v in js.values())
    ds = budget.covariance_dataset(b, cfg)
    assert ds.attrs["mode"] == "covariance" and ds.attrs["config_key"] == cfg.key()
    assert ds["q_var_budget"].dims == ("source", "time", "quantity")
    np.testing.assert_allclose(ds["q_sigma_true_avg"].values, [row[k] for k in df.index], rtol=1e-12)
    # what the store gives back serves the CLI the same way
    assert budget.covariance_table_row(ds) == row
    assert budget.budget_json(ds, top=3) == js


def _rel_dev(fast, ref) -> float:
    """Largest |fast - ref| over the outputs relative to ref (the budget: to the total variance)."""
    dev = 0.0
    for k in ("sigma_true", "q_sigma_true", "sigma_filter", "q_sigma_filter"):
        a, b = fast.arrays[k], ref.arrays[k]
        dev = max(dev, float(np.max(np.abs(a - b) / np.where(b > 0, b, 1.0))))
    for k, tot in (("var_budget", "sigma_true"), ("q_var_budget", "q_sigma_true")):
        if k in ref.arrays:
            scale = np.where(ref.arrays[tot] > 0, ref.arrays[tot] ** 2, 1.0)[None]
            dev = max(dev, float(np.max(np.abs(fast.arrays[k] - ref.arrays[k]) / scale)))
    return dev


@pytest.fixture(scope="module")
def fast_vs_reference():
    """22-DGPS-1 (delta-range: delayed states; the SV change at 2280 s), a 48-ENRS-P and an
    89-ENRS budget, each by the fast path and by the sequential per-step reference (``batched=False``).

    The receiver-clock P0 is scaled by 1e-8: at the thesis' 9e14 ft^2 (eq. 4.3) its collapse at
    the first epochs costs either form ~1e-4 relative (see the full-order test above), which
    would hide a 1e-10 comparison; the structure exercised is the same.
    """
    from dataclasses import replace

    from enrs.study import budget
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    out = {}
    cases = (("22-DGPS-1", 2400.0, False), ("48-ENRS-P", 240.0, True), ("89-ENRS", 300.0, True))
    for name, duration, with_budget in cases:
        cfg = replace(load_config(name).with_overrides(duration=duration), clock_variance_scale=1e-8)
        prep = prepare(build_problem(cfg))
        src = budget.thesis_sources(prep.problem) if with_budget else None
        out[name] = (prep, src, run_covariance_analysis(prep, sources=src, batched=False))
    return out


def test_fast_path_equals_the_sequential_reference(fast_vs_reference):
    prep, src, ref = fast_vs_reference["22-DGPS-1"]
    assert prep.resets and any(getattr(s.meas, "needs_previous", False) for s in prep.problem.measurements)
    fast = run_covariance_analysis(prep)
    assert fast.n_updates == ref.n_updates
    # Measured 9e-13 (22-DGPS-1) and 5e-13 (48-ENRS-P budget): round-off of the reordered sums.
    assert _rel_dev(fast, ref) < 1e-10
    for name in ("48-ENRS-P", "89-ENRS"):  # reduced order (joint x_t kept), full order (e alone)
        prep, src, ref = fast_vs_reference[name]
        fast = run_covariance_analysis(prep, sources=src)
        assert fast.source_names == ref.source_names
        assert _rel_dev(fast, ref) < 1e-10, name


@pytest.mark.parametrize("broken", ["no_sequence_coupling", "noise_of_first_step_only"])
def test_a_broken_fast_path_fails_the_reference_check(fast_vs_reference, monkeypatch, broken):
    from enrs.engine import covariance_analysis as ca

    if broken == "no_sequence_coupling":  # the updates of a step as if each saw none of the others
        monkeypatch.setattr(ca, "_sequence_gain", lambda L: np.eye(L.shape[0]))
    else:  # the composite noise of an interval from its first step alone
        orig = ca._Analysis._add_noise_local

        def first_step_only(self, Qs, m, ts):  # the first call of a chunk holds every first step
            if id(Qs) in seen:
                return None
            seen.add(id(Qs))
            return orig(self, Qs, m, ts)

        seen: set = set()
        monkeypatch.setattr(ca._Analysis, "_add_noise_local", first_step_only)
    prep, src, ref = fast_vs_reference["22-DGPS-1"]
    assert _rel_dev(run_covariance_analysis(prep), ref) > 1e-6


def test_the_budget_split_of_a_shared_block_is_cached_and_changes_no_number(tmp_path):
    """The budget's per-source Qd of a time-varying block (the 41-state INS truth) is kept on
    disk: a second configuration with the same block reads it, and every number is the one the
    uncached split gives, bit for bit."""
    from enrs.engine import discretize as D
    from enrs.study import budget
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    saved = D.disk_cache()
    cfgs = [load_config(n).with_overrides(duration=120.0) for n in ("48-ENRS-P", "22-DGPS-P")]
    preps = [prepare(build_problem(c)) for c in cfgs]  # the study layer's disk cache (if on)
    try:
        D.set_disk_cache(None, None)
        plain = [budget.error_budget(p) for p in preps]
        D.set_disk_cache(tmp_path, "test")
        cached = [budget.error_budget(p) for p in preps]
        groups = sorted(tmp_path.glob("*/groups.done"))
        assert len(groups) == 1, groups  # the second configuration read the first one's split
        again = budget.error_budget(preps[1])  # from the files (memory-mapped)
    finally:
        D.set_disk_cache(*saved)
    for p_, c_ in zip(plain + [plain[1]], cached + [again], strict=True):
        for k, a in p_.arrays.items():
            assert np.array_equal(a, c_.arrays[k], equal_nan=True), k
