"""The engine: consistency of a matched filter, agreement with filterpy, seeding, precision, events.

Small models built here satisfy the ErrorModel and Measurement contracts, so these tests do
not depend on the INS and aiding models.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from enrs import engine
from enrs.engine import (
    FilterHealthWarning,
    MeasurementSlot,
    Problem,
    TunedModel,
    filter_health,
    montecarlo,
    prepare,
    run_monte_carlo,
    stats,
)
from enrs.models.base import CompositeModel, ConstantModel
from enrs.models.states import State, StateSet


# ---------------------------------------------------------------------------
# Small models satisfying the contracts
# ---------------------------------------------------------------------------
class StubTrajectory:
    """Uniform time grid with the two members the engine uses (t, index_at)."""

    def __init__(self, span: float = 3600.0, dt: float = 1.0):
        self.name = "stub"
        self.dt = dt
        self.t = np.arange(0.0, span + dt / 2, dt)

    def index_at(self, t: float) -> int:
        return int(round((t - self.t[0]) / self.dt))


def state_set(label, names, unit="ft"):
    return StateSet(label, tuple(State(n, n, unit, f"test state {n}") for n in names))


def markov_block(label="MK", sigma=10.0, tau=100.0, sigma_c=5.0):
    """A first-order Markov state and a random constant."""
    F = np.diag([-1.0 / tau, 0.0])
    Q = np.diag([2.0 * sigma**2 / tau, 0.0])
    P0 = np.diag([sigma**2, sigma_c**2])
    return ConstantModel(state_set(label, [f"{label}_m", f"{label}_c"]), F, Q, P0)


def clock_block(p_bias=1e4, p_drift=1.0, q_bias=1e-2, q_drift=1e-4, label="CLK"):
    """Receiver clock: bias integrates drift, both driven by white noise (cf. eq. 3.19)."""
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    return ConstantModel(state_set(label, [f"{label}_b", f"{label}_d"]), F, np.diag([q_bias, q_drift]),
                         np.diag([p_bias, p_drift]))


class LinearMeasurement:
    """z = h_ch . x on named states, one row per channel."""

    def __init__(self, truth_states, filter_states, rows, interval_s=10.0, R=4.0, name="lin"):
        self.name, self.interval_s, self.R = name, interval_s, R
        self.rows = rows
        self.Ht = {ch: np.array([r.get(n, 0.0) for n in truth_states.names]) for ch, r in rows.items()}
        self.Hf = {ch: np.array([r.get(n, 0.0) for n in filter_states.names]) for ch, r in rows.items()}

    def channels(self, k):
        return tuple(self.rows)

    # Per-run products (the Measurement contract): x @ h over the runs is a BLAS gemv whose
    # rounding depends on the number of runs.
    def synthesize(self, k, ch, x, x_prev=None):
        return np.matmul(x[:, None, :], self.Ht[ch][:, None])[:, 0, 0]

    def predict(self, k, ch, x, x_prev=None):
        h = self.Hf[ch].astype(x.dtype)
        return np.matmul(x[:, None, :], h[:, None])[:, 0, 0], np.broadcast_to(self.Hf[ch], x.shape)


class RangeMeasurement:
    """Nonlinear: range from beacons to a position nominal + error (x, y error states)."""

    name = "range2d"
    interval_s = 6.0
    R = 1.0

    def __init__(self, truth_states, filter_states, beacons):
        self.b = np.asarray(beacons, float)
        self.it = truth_states.indices(["px", "py"])
        self.if_ = filter_states.indices(["px", "py"])
        self.nf = len(filter_states)

    def nominal(self, k):
        a = 2 * np.pi * k / 1800.0
        return np.array([3000.0 * np.cos(a), 3000.0 * np.sin(a)])

    def channels(self, k):
        return tuple(range(len(self.b)))

    def _h(self, k, ch, dp):
        p = self.nominal(k)
        return np.linalg.norm(p + dp - self.b[ch], axis=1) - np.linalg.norm(p - self.b[ch])

    def synthesize(self, k, ch, x, x_prev=None):
        return self._h(k, ch, x[:, self.it])

    def predict(self, k, ch, x, x_prev=None):
        dp = x[:, self.if_].astype(float)
        d = self.nominal(k) + dp - self.b[ch]
        H = np.zeros((x.shape[0], self.nf))
        H[:, self.if_] = d / np.linalg.norm(d, axis=1)[:, None]
        return self._h(k, ch, dp), H


def small_outputs(traj, k, states):
    """Two output quantities: MK_m + MK_c, and the clock bias scaled by a time-varying factor."""
    M = np.zeros((2, len(states)))
    M[0, states.indices(["MK_m", "MK_c"])] = 1.0
    M[1, states.index("CLK_b")] = 1.0 + 1e-3 * k
    return M


def small_problem(span=3600.0, dt=2.0, out=10.0, precision="float64", check_psd=True, R=4.0):
    """Markov + random constant + clock; three scalar linear measurements every 10 s."""
    truth = CompositeModel("small", (markov_block(), clock_block()))
    rows = {0: {"MK_m": 1.0, "CLK_b": 1.0}, 1: {"MK_c": 1.0, "CLK_b": 1.0}, 2: {"MK_m": 1.0, "MK_c": -1.0}}
    m = LinearMeasurement(truth.states, truth.states, rows, R=R)
    return Problem("small", StubTrajectory(span), truth, truth, (MeasurementSlot(m, R, R),), dt=dt,
                   output_interval=out, precision=precision, check_psd=check_psd, output_fn=small_outputs,
                   output_names=("sum", "clock"))


def _consistency(mc, n_runs, tol_frac=0.9):
    """sigma_filter inside the 99% interval of sigma_true at most times, NEES within bounds."""
    e = mc.error[:, 1:]
    s_true = stats.sigma_true(e)
    s_filt = stats.mean_sigma_filter(mc.sigma_filter[:, 1:])
    lo, hi = stats.sigma_true_ci(s_true, n_runs, level=0.99)
    inside = (s_filt >= lo) & (s_filt <= hi)
    assert inside.mean() > tol_frac, inside.mean(axis=0)
    # Temporal averages agree much more tightly than one time.
    ratio = s_true.mean(axis=0) / s_filt.mean(axis=0)
    assert np.all(np.abs(ratio - 1) < 0.1), ratio
    n = e.shape[2]
    nlo, nhi = stats.nees_bounds(n, n_runs, level=0.99)
    nees = np.mean(mc.nees[:, 1:], axis=0)
    assert np.mean((nees >= nlo) & (nees <= nhi)) > tol_frac
    assert abs(nees.mean() / n - 1) < 0.05


# ---------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------
def test_matched_linear_filter_is_consistent():
    mc = run_monte_carlo(small_problem(), runs=200, seed=11)
    _consistency(mc, 200)
    # Output quantities: error M x_hat - M x_true and sigma sqrt(M P M^T) agree as well.
    q_true = stats.sigma_true(mc.q_error[:, 1:]).mean(0)
    ratio = q_true / stats.mean_sigma_filter(mc.q_sigma_filter[:, 1:]).mean(0)
    assert np.all(np.abs(ratio - 1) < 0.1), ratio
    i = mc.state_names.index("MK_m"), mc.state_names.index("MK_c")
    np.testing.assert_allclose(mc.q_error[:, :, 0], mc.error[:, :, i[0]] + mc.error[:, :, i[1]], atol=1e-12)


def test_matched_nonlinear_range_filter_is_consistent():
    ss = state_set("POS", ["px", "py"])
    pos = ConstantModel(ss, np.zeros((2, 2)), np.diag([0.5, 0.5]), np.diag([2500.0, 2500.0]))
    truth = CompositeModel("rng", (pos, clock_block(p_bias=100.0, label="C")))
    meas = RangeMeasurement(truth.states, truth.states, [[0.0, 0.0], [8000.0, 0.0], [0.0, 9000.0]])
    p = Problem("rng", StubTrajectory(1800.0), truth, truth, (MeasurementSlot(meas, 1.0, 1.0),), dt=2.0,
                output_interval=6.0)
    mc = run_monte_carlo(p, runs=150, seed=5)
    e = mc.error[:, 5:]
    ratio = stats.sigma_true(e).mean(axis=0) / stats.mean_sigma_filter(mc.sigma_filter[:, 5:]).mean(axis=0)
    assert np.all(np.abs(ratio[:2] - 1) < 0.12), ratio


def test_matches_filterpy_kalman_filter_step_by_step():
    from filterpy.kalman import KalmanFilter

    p = small_problem(span=600.0)
    prep = prepare(p)
    log = []
    engine.simulate_block(prep, seed=3, runs=[0], trace=log.append)
    n = prep.n_f
    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.x = np.zeros((n, 1))
    kf.P = prep.P0_filt.copy()
    by_step = {}
    for rec in log:
        by_step.setdefault(rec["step"], []).append(rec)
    checked = 0
    for j in range(1, prep.n_steps + 1):
        kf.F, kf.Q = engine.assemble_step(prep.filt_disc, j - 1, n)
        kf.predict()
        for rec in by_step.get(j, []):
            np.testing.assert_allclose(kf.x[:, 0], rec["x_prior"][0], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(kf.P, rec["P_prior"][0], rtol=1e-9, atol=1e-9)
            kf.update(np.array([[rec["z"][0]]]), R=np.array([[p.measurements[0].R_filter]]),
                      H=rec["H"][0][None, :])
            np.testing.assert_allclose(kf.x[:, 0], rec["x_post"][0], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(kf.P, rec["P_post"][0], rtol=1e-8, atol=1e-9)
            checked += 1
    assert checked == 3 * 60


def test_results_do_not_depend_on_workers_or_batching(monkeypatch):
    p = small_problem(span=1200.0)
    prep = prepare(p)
    a = run_monte_carlo(prep, runs=6, seed=42, workers=1)
    monkeypatch.setattr(montecarlo, "_BLOCK_RUNS", (1, 64))  # 6 runs in 2 blocks, over 2 workers
    b = run_monte_carlo(prep, runs=6, seed=42, workers=2)
    assert b.info["workers"] == 2
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
    # Any single run reproduces alone, and run i uses SeedSequence(seed).spawn(N)[i].
    one = run_monte_carlo(prep, runs=1, seed=42, run_ids=[4])
    assert np.array_equal(one.error[0], a.error[4])
    child = np.random.SeedSequence(42).spawn(6)[4]
    assert engine.run_seed_sequence(42, 4).generate_state(4).tolist() == child.generate_state(4).tolist()
    c = run_monte_carlo(prep, runs=6, seed=43)
    assert not np.array_equal(c.error, a.error)


def test_covariance_stays_symmetric_psd_in_every_run():
    mc = run_monte_carlo(small_problem(span=1800.0), runs=20, seed=2)
    assert np.all(mc.asymmetry == 0.0)
    assert np.nanmin(mc.min_eig) > -1e-9
    assert np.all(np.isfinite(mc.nees))


def _precision_case(precision, scale):
    """Receiver clock of the thesis' size measured every 10 s (R = 9 ft^2), as in section 5.1.1.

    Truth: clock bias and drift with the initial variances of eq. 3.21 / 4.3 (times ``scale``)
    and no noise; filter: the same with the tuning Q of Table 5.12 (1e-2, 1e-6); a Markov
    state and a random constant ride on two of the three measurements.
    """
    clk = clock_block(p_bias=9.0e14 * scale, p_drift=9.0e10 * scale, q_bias=0.0, q_drift=0.0)
    mk = markov_block(sigma=3.0, tau=300.0, sigma_c=2.0)
    truth = CompositeModel("clk", (clk, mk))
    filt = CompositeModel("clkf", (TunedModel(clk, Q_override=(("CLK_b", 1e-2), ("CLK_d", 1e-6))), mk))
    rows = {0: {"CLK_b": 1.0, "MK_m": 1.0}, 1: {"CLK_b": 1.0, "MK_c": 1.0}, 2: {"CLK_b": 1.0}}
    m = LinearMeasurement(truth.states, filt.states, rows, R=9.0)
    p = Problem("clk", StubTrajectory(7200.0), truth, filt, (MeasurementSlot(m, 9.0, 9.0),), dt=10.0,
                output_interval=10.0, precision=precision)
    return run_monte_carlo(p, runs=20, seed=7)


def _ratio(mc, i):
    """Temporal average of sigma_true over that of sigma_filter (after the first 5 minutes)."""
    e = mc.error[:, 30:, i]
    return stats.sigma_true(e).mean() / stats.mean_sigma_filter(mc.sigma_filter[:, 30:, i]).mean()


def test_float32_diverges_and_reduced_clock_variance_cures_it():
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterHealthWarning)  # the healthy cases must not warn
        ref = _precision_case("float64", 1.0)
        cured = _precision_case("float32", 1e-4)
    with pytest.warns(FilterHealthWarning, match=r"^clk: NEES far above its chi-square band.* t = \d+ s"):
        bad = _precision_case("float32", 1.0)
    assert bad.info["health"]["nees_out_of_band"] and bad.info["health"]["nees_high_share"] > 0.5
    assert not ref.info["health"]["nees_out_of_band"] and not cured.info["health"]["nees_out_of_band"]
    bias, markov = 0, 2
    # The truth clock bias grows far beyond 1e6 ft over 2 h (section 5.1.1, Figure 5.1).
    assert np.median(np.abs(ref.truth[:, -1, bias])) > 1e8
    assert np.median(np.abs(cured.truth[:, -1, bias])) > 1e6
    assert 0.5 < _ratio(ref, bias) < 1.3 and abs(_ratio(ref, markov) - 1) < 0.2
    # Single precision with the full clock variances: errors exceed sigma_filter many times over,
    # and the corruption spreads to the other states through the shared measurements.
    assert _ratio(bad, bias) > 20.0
    assert _ratio(bad, markov) > 5.0
    # Clock variances reduced four orders of magnitude: float32 is usable again.
    assert _ratio(cured, bias) < 2.5
    assert abs(_ratio(cured, markov) - 1) < 0.2


def _health_arrays(nees, n, min_eig=None):
    runs, times = nees.shape
    return {"nees": nees, "sigma_filter": np.ones((runs, times, n)), "error": np.zeros((runs, times, n)),
            "min_eig": np.full((runs, times), np.nan) if min_eig is None else min_eig}


@pytest.mark.parametrize("n", [1, 4, 22, 97])
@pytest.mark.parametrize("runs", [1, 10])
def test_filter_health_never_trips_on_chi_square_nees_and_trips_orders_of_magnitude_away(n, runs):
    """The NEES rule of filter_health on NEES drawn from its chi-square law, 720 stored times."""
    rng = np.random.default_rng(n * 100 + runs)
    t = 10.0 * np.arange(720)
    nees = rng.chisquare(n, size=(runs, t.size))
    summary, msgs = filter_health(_health_arrays(nees, n), t, name="cfg")
    assert msgs == [] and not summary["nees_out_of_band"] and not summary["psd_checked"]
    assert 0.4 < summary["nees_ratio_median"] < 1.1
    # a filter diverging over the last quarter of the flight: errors 30 times its sigma
    late = nees.copy()
    late[:, 540:] *= 900.0
    summary, msgs = filter_health(_health_arrays(late, n), t, name="cfg")
    assert summary["nees_out_of_band"] and len(msgs) == 1
    assert msgs[0].startswith("cfg: NEES far above its chi-square band")
    assert 5400 <= float(re.search(r"from t = (\d+) s", msgs[0]).group(1)) < 6000, msgs[0]
    # and one 100 times too pessimistic everywhere (errors a tenth of its sigma... squared: 1e-3)
    _, msgs = filter_health(_health_arrays(nees * 1e-3, n), t, name="cfg")
    assert len(msgs) == 1 and "far below" in msgs[0]


def test_filter_health_tells_lost_definiteness_from_round_off_and_flags_nan():
    t = 10.0 * np.arange(50)
    nees = np.full((3, 50), 20.0)
    me = np.full((3, 50), -3e-15)  # round-off of a singular PSD matrix, 20 states in double
    summary, msgs = filter_health(_health_arrays(nees, 20, me), t, "float64", "cfg")
    assert msgs == [] and summary["psd_checked"] and not summary["psd_lost"]
    # in single precision the tolerance is 10 n eps32 = 2.4e-5: -1e-6 is still round-off
    me[1, 7] = -1e-6
    assert filter_health(_health_arrays(nees, 20, me), t, "float32", "cfg")[1] == []
    me[2, 30] = -0.5
    summary, msgs = filter_health(_health_arrays(nees, 20, me), t, "float32", "cfg")
    assert summary["psd_lost"] and summary["min_eig"] == -0.5 and summary["min_eig_time"] == 300.0
    assert msgs == ["cfg: filter covariance P lost positive definiteness: smallest eigenvalue of the "
                    "normalized P -0.5 at t = 300 s (run 2); 1 of 150 run-times below -2.4e-05 "
                    "(the round-off tolerance), the first at t = 300 s"]
    arrays = _health_arrays(nees, 20)
    arrays["sigma_filter"][0, 12:, 3] = np.nan
    summary, msgs = filter_health(arrays, t, name="cfg")
    assert summary["nonfinite_runs"] == 1 and msgs == [
        "cfg: filter estimate or covariance became NaN or infinite at t = 120 s in 1 of 3 runs"]


def test_consistent_filter_does_not_warn_and_reports_its_health():
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterHealthWarning)
        mc = run_monte_carlo(small_problem(span=1800.0), runs=10, seed=5)
    h = mc.info["health"]
    assert h["psd_checked"] and not h["psd_lost"] and h["min_eig"] > 0
    assert 0.5 < h["nees_ratio_median"] < 1.5 and h["warnings"] == []


def test_sv_change_event_redraws_truth_and_resets_filter():
    base = markov_block("SV", sigma=4.0, tau=1e9, sigma_c=3.0)
    blk = TunedModel(base, channel_fn=lambda ch: ["SV_m", "SV_c"] if ch == 1 else [], channel_kind="sv")
    truth = CompositeModel("ev", (blk, clock_block(p_bias=100.0)))
    rows = {0: {"SV_m": 1, "CLK_b": 1}, 1: {"SV_c": 1, "CLK_b": 1}}
    m = LinearMeasurement(truth.states, truth.states, rows, interval_s=10.0)
    events = ((205.0, 1), (300.0, 0), (405.0, 1))  # channel 0 owns no states: no reset
    p = Problem("ev", StubTrajectory(600.0), truth, truth, (MeasurementSlot(m, 4.0, 4.0),), dt=2.0,
                output_interval=2.0, events=events)
    prep = prepare(p)
    assert sorted(prep.resets) == [103, 203]  # first step at or after the event time
    mc = run_monte_carlo(prep, runs=4, seed=1)
    at = {float(t): i for i, t in enumerate(mc.times)}
    iv = [p.filt.states.index("SV_m"), p.filt.states.index("SV_c")]
    # Filter: estimate 0 and covariance of the channel's states back to P0 (no update until 210 s).
    assert np.allclose(mc.sigma_filter[:, at[206.0], iv], [4.0, 3.0], rtol=1e-12)
    assert np.allclose(mc.error[:, at[206.0], iv], -mc.truth[:, at[206.0], iv])
    assert np.all(mc.sigma_filter[:, at[204.0], iv] < 3.0)
    # Truth: the random constant of the channel is redrawn, and constant between events.
    assert np.all(mc.truth[:, at[206.0], iv[1]] != mc.truth[:, at[204.0], iv[1]])
    assert np.array_equal(mc.truth[:, at[300.0], iv[1]], mc.truth[:, at[220.0], iv[1]])
    clk = p.filt.states.index("CLK_b")
    assert np.all(mc.sigma_filter[:, at[206.0], clk] < 10.0)  # other states untouched


def test_delayed_measurement_skips_channels_without_a_previous_epoch():
    class Delayed(LinearMeasurement):
        needs_previous = True

        def synthesize(self, k, ch, x, x_prev=None):
            assert x_prev is not None
            return (x - x_prev) @ self.Ht[ch]

        def predict(self, k, ch, x, x_prev=None):
            assert x_prev is not None
            return (x - x_prev) @ self.Hf[ch], np.broadcast_to(self.Hf[ch], x.shape)

    base = markov_block("SV")
    blk = TunedModel(base, channel_fn=lambda ch: ["SV_m"] if ch == 1 else [])
    truth = CompositeModel("dl", (blk,))
    m = Delayed(truth.states, truth.states, {0: {"SV_m": 1.0}, 1: {"SV_m": 1.0}}, interval_s=10.0)
    p = Problem("dl", StubTrajectory(100.0), truth, truth, (MeasurementSlot(m, 1.0, 1.0),), dt=2.0,
                events=((45.0, 1),))
    log = []
    engine.simulate_block(prepare(p), 0, [0, 1], trace=log.append)
    done = [(r["step"], r["channel"]) for r in log]
    assert (5, 0) not in done and (5, 1) not in done  # first epoch: nothing to difference with
    assert (10, 0) in done and (10, 1) in done
    assert (25, 1) not in done and (25, 0) in done  # channel 1 was reset at 46 s
    assert (30, 1) in done


def test_tuned_model_replaces_adds_and_scales():
    base = clock_block()
    t = TunedModel(base, Q_override=(("CLK_b", 5.0),), Q_add=(("CLK_d", 1.0),), P0_scale=(("CLK_b", 1e-4),))
    assert t.Qc()[0, 0] == 5.0 and t.Qc()[1, 1] == pytest.approx(1.0 + 1e-4)
    assert t.P0()[0, 0] == pytest.approx(1.0) and t.P0()[1, 1] == 1.0
    assert np.array_equal(t.F(), base.F())
    with pytest.raises(ValueError, match="CLK_x"):
        TunedModel(base, Q_override=(("CLK_x", 1.0),))
    with pytest.raises(ValueError, match="PSD"):
        TunedModel(base, Q_override=(("CLK_b", -1.0),))


def test_bad_problem_inputs_raise_one_line_errors():
    p = small_problem(span=600.0)
    with pytest.raises(ValueError, match="runs"):
        run_monte_carlo(p, runs=0)
    with pytest.raises(ValueError, match="seed"):
        run_monte_carlo(p, runs=2, seed=-1)
    with pytest.raises(ValueError, match="output_interval"):
        Problem("x", p.traj, p.truth, p.filt, p.measurements, dt=2.0, output_interval=5.0)
    with pytest.raises(ValueError, match="precision"):
        Problem("x", p.traj, p.truth, p.filt, p.measurements, precision="float16")
    with pytest.raises(ValueError, match="duration"):
        prepare(Problem("x", p.traj, p.truth, p.filt, p.measurements, duration=1e6))
    with pytest.raises(ValueError, match="'covarience'"):
        run_monte_carlo(p, runs=2, mode="covarience")
    cov = run_monte_carlo(p, runs=2, mode="covariance")
    assert cov.sigma_true.shape[1] == len(p.filt.states) and np.isfinite(cov.sigma_true).all()
    other = CompositeModel("o", (markov_block("ZZ"),))
    with pytest.raises(KeyError, match="ZZ_m"):
        Problem("x", p.traj, p.truth, other)


def test_reduced_order_filter_uses_its_own_discretization():
    """A filter on a subset of the truth states: its Phi is the truth's restricted sub-block here."""
    full = CompositeModel("t", (markov_block(), clock_block()))
    filt = CompositeModel("f", (clock_block(),))
    m = LinearMeasurement(full.states, filt.states, {0: {"CLK_b": 1.0}}, R=4.0)
    p = Problem("r", StubTrajectory(600.0), full, filt, (MeasurementSlot(m, 4.0, 30.0),))
    prep = prepare(p)
    Phi_t, _ = engine.assemble_step(prep.truth_disc, 0, prep.n_t)
    Phi_f, _ = engine.assemble_step(prep.filt_disc, 0, prep.n_f)
    np.testing.assert_allclose(Phi_f, Phi_t[np.ix_(prep.map, prep.map)], rtol=1e-14)
    mc = run_monte_carlo(prep, runs=30, seed=0)
    assert mc.error.shape == (30, len(prep.out_steps), 2)


class TimeVaryingBlock:
    """A damped oscillator with a time-varying frequency and mixed units (|F| spans 1e-3..1e3)."""

    time_invariant = False

    def __init__(self):
        self.states = state_set("TV", ["TV_p", "TV_v", "TV_b", "TV_c"])

    def F(self, traj, k):
        w = 0.05 * (1.0 + 0.5 * np.sin(2 * np.pi * k / 900.0))
        # TV_c: a random constant (zero F row and no noise) driving the velocity, like an INS bias.
        return np.array([[0.0, 1.0, 0.0, 0.0], [-(w**2), -0.02, 300.0, 2e3 * w], [0.0, 0.0, -1.0 / 60.0, 0.0],
                         [0.0, 0.0, 0.0, 0.0]])

    def Qc(self, traj=None, k=0):
        return np.diag([0.0, 1e-4, 2.0 * 1e-8 / 60.0, 0.0])

    def P0(self):
        return np.diag([100.0, 1.0, 1e-8, 1e-10])


def test_time_varying_block_is_discretized_per_step_and_consistent():
    blk = TimeVaryingBlock()
    truth = CompositeModel("tv", (blk, clock_block(p_bias=100.0)))
    m = LinearMeasurement(truth.states, truth.states, {0: {"TV_p": 1.0, "CLK_b": 1.0}, 1: {"TV_p": 1.0}},
                          interval_s=6.0, R=1.0)
    p = Problem("tv", StubTrajectory(1800.0), truth, truth, (MeasurementSlot(m, 1.0, 1.0),), dt=2.0,
                output_interval=6.0)
    prep = prepare(p)
    b = prep.truth_disc[0]
    assert b.varying and b.phi.shape == (prep.n_steps, 4, 4)
    from scipy.linalg import expm

    for j in (0, 100, 450):
        # F held over the step at its trapezoidal mean over the samples spanned (enrs.engine.discretize).
        k = prep.k_grid[j]
        Fm = 0.25 * (blk.F(None, k) + 2 * blk.F(None, k + 1) + blk.F(None, k + 2))
        np.testing.assert_allclose(b.phi[j], expm(Fm * 2.0), rtol=1e-10, atol=1e-12)
        assert not np.allclose(b.phi[j], expm(blk.F(None, k) * 2.0), rtol=1e-10, atol=1e-12)
    mc = run_monte_carlo(prep, runs=120, seed=9)
    s_true = stats.sigma_true(mc.error[:, 10:]).mean(0)
    ratio = s_true / stats.mean_sigma_filter(mc.sigma_filter[:, 10:]).mean(0)
    assert np.all(np.abs(ratio - 1) < 0.12), ratio


def test_psd_sqrt_is_accurate_for_every_state_whatever_its_unit():
    rng = np.random.default_rng(0)
    scales = np.array([1e-10, 1e-8, 1e-3, 1.0, 30.0, 0.0])  # rad, rad/s, ..., ft, and a noise-free state
    A = rng.standard_normal((6, 6)) * scales[:, None]
    M = A @ A.T
    S = engine.psd_sqrt(M)
    rec = S @ S.T
    tol = 1e-12 * np.sqrt(np.outer(np.diag(M), np.diag(M)))
    assert np.all(np.abs(rec - M) <= tol + 1e-300)
    assert np.all(S[5] == 0.0)  # a state without noise receives none
    stack = engine.psd_sqrt(np.stack([M, 2 * M]))
    np.testing.assert_allclose(stack[1] @ stack[1].T, 2 * M, rtol=1e-10, atol=0)


def test_psd_sqrt_depends_on_the_matrix_alone_not_on_its_eigenbasis():
    """The draws of a seed must not depend on the eigenbasis LAPACK picks (signs, and any basis
    of a repeated eigenvalue: CPU-dependent). Permuting the states changes that pick as another
    machine's kernels do; the root must permute with them. Block-equal noise gives repeated
    eigenvalues, as identical Markov states do."""
    rng = np.random.default_rng(3)
    A = rng.standard_normal((4, 4))
    B = A @ A.T
    M = np.zeros((10, 10))
    M[:4, :4] = M[4:8, 4:8] = B * 1e-6  # two identical blocks: every eigenvalue repeated
    M[8:, 8:] = [[2.0, 1.0], [1.0, 2.0]]
    S = engine.psd_sqrt(M)
    np.testing.assert_allclose(S @ S.T, M, rtol=0, atol=1e-14)
    for _ in range(5):
        p = rng.permutation(10)
        Sp = engine.psd_sqrt(M[np.ix_(p, p)])
        np.testing.assert_allclose(Sp, S[np.ix_(p, p)], rtol=0, atol=1e-13 * np.abs(S).max())


def test_real_full_order_filter_is_consistent_with_its_truth():
    """63-state truth (INS41 + DGPS22) and the same filter, DGPS pseudoranges, 15 min of the fighter."""
    from enrs.study import config, problem

    cfg = config.parse_config({
        "name": "full-63", "truth": ["INS41", "DGPS22"],
        "filter": [{"block": "INS41", "tuning": "truth"}, {"block": "DGPS22", "tuning": "truth"}],
        "measurements": ["dgps_pr"], "profile": "fighter", "duration": 900.0,
    })
    prep = prepare(problem.build_problem(cfg, check_psd=True))
    n_runs = 20
    mc = run_monte_carlo(prep, runs=n_runs, seed=4)
    q_true = stats.sigma_true(mc.q_error[:, 6:]).mean(axis=0)
    q_filt = stats.mean_sigma_filter(mc.q_sigma_filter[:, 6:]).mean(axis=0)
    # Each quantity's sample sigma within the 99% chi-square band of 20 runs around the filter's.
    lo, hi = stats.sigma_true_ci(1.0, n_runs, level=0.99)
    ratio = q_true / q_filt
    assert np.all((ratio > 1 / hi) & (ratio < 1 / lo)), ratio
    assert abs(np.mean(ratio) - 1) < 0.1, ratio
    n = int(np.sum(np.all(mc.sigma_filter[:, 6:] > 0, axis=(0, 1))))  # NEES skips states held exactly
    nees = np.nanmean(mc.nees[:, 6:], axis=0)
    assert abs(nees.mean() / n - 1) < 0.1
    lo, hi = stats.nees_bounds(n, n_runs, level=0.99)
    assert np.mean((nees > lo) & (nees < hi)) > 0.8
    assert np.nanmin(mc.min_eig) > -1e-9 and np.all(mc.asymmetry == 0)


# ---------------------------------------------------------------------------
# The compiled scalar update (numba) against the numpy products
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def enrs48():
    """48-ENRS (RRS range/range-rate and GPS pseudoranges with the 3e5-ft clock prior), 10 minutes."""
    from enrs.study import config, problem

    cfg = config.load_config("48-ENRS").with_overrides(runs=3, duration=600.0)
    return cfg, prepare(problem.build_problem(cfg))


def _traced_priors(prep, limit=400):
    """(x, P, H, r, R) before each of the first ``limit`` scalar updates of a 3-run block, state order."""
    from enrs.engine.simulate import simulate_block

    out = []

    def trace(info):
        if len(out) < limit:
            R = prep.problem.measurements[info["slot"]].R_filter
            out.append((info["x_prior"], info["P_prior"], info["H"],
                        np.asarray(info["z"]) - np.asarray(info["z_hat"]), R))
            names.add(info["name"])

    names: set = set()
    simulate_block(prep, 7, range(3), trace=trace)
    assert names == {s.meas.name for s in prep.problem.measurements}, names  # every kind is checked
    return out


def test_compiled_scalar_update_equals_the_numpy_update_on_real_priors(enrs48):
    """400 real updates (every measurement kind, the clock's huge prior cut) both ways, to round-off."""
    from enrs.engine import kalman

    if kalman.compiled_kernel() is None:
        pytest.fail("numba is a dependency: the compiled kernel must build here")
    _, prep = enrs48
    n = prep.n_f
    perm = np.random.default_rng(3).permutation(n)  # an internal order, as the engine's plan uses
    iperm = np.argsort(perm)
    for x, P, H, r, R in _traced_priors(prep):
        cols = np.flatnonzero(np.any(H != 0, axis=0))
        Pi = np.ascontiguousarray(P[:, perm][:, :, perm])
        res = []
        for compiled in (False, True):
            upd = kalman.ScalarUpdater(x.shape[0], n, P.dtype, compiled=compiled)
            xc, Pc = x.copy(), Pi.copy()
            s = upd.update(xc, Pc, iperm[cols], np.take(H, cols, axis=1), r.copy(), R,
                           np.empty_like(Pc), iperm)
            res.append((xc, Pc, s))
        (xn, Pn, sn), (xk, Pk, sk) = res
        scale = np.sqrt(np.einsum("bii->bi", Pi))  # round-off of P_ij is relative to sigma_i sigma_j
        bound = 64 * np.finfo(float).eps * (scale[:, :, None] * scale[:, None, :])
        assert np.all(np.abs(Pk - Pn) <= bound)  # (exactly equal where a variance is zero)
        np.testing.assert_allclose(sk, sn, rtol=1e-13)
        dx = np.abs(xk - xn)
        assert np.all(dx <= 64 * np.finfo(float).eps * (np.abs(xn) + scale[:, iperm])), dx.max()


def test_compiled_and_numpy_engines_give_the_same_monte_carlo_to_round_off(monkeypatch):
    """A whole 3-run, 30-minute 46-CIRIS-1 Monte Carlo (RRS only, well conditioned) both ways.

    With the 3e5-ft clock prior of the GPS configurations a one-ulp change of P0 already moves
    early sigmas by 1e-5 (tests/test_reference_rows.py), so the tight whole-run check is made
    where round-off stays round-off; the update itself is checked on 48-ENRS's priors above.
    """
    from enrs.engine import kalman
    from enrs.study import config, problem

    cfg = config.load_config("46-CIRIS-1").with_overrides(runs=3, duration=1800.0)
    prep = prepare(problem.build_problem(cfg))
    calls = []
    compiled = kalman.ScalarUpdater._compiled
    monkeypatch.setattr(kalman.ScalarUpdater, "_compiled",
                        lambda self, *a: calls.append(1) or compiled(self, *a))
    out = {}
    for flag in (False, True):
        monkeypatch.setattr(kalman, "USE_COMPILED", flag)
        out[flag] = run_monte_carlo(prep, runs=cfg.runs, seed=cfg.seed)
        assert bool(calls) == flag  # the path under test really ran (and only in its turn)
    a, b = out[False], out[True]
    np.testing.assert_allclose(b.sigma_filter, a.sigma_filter, rtol=1e-9, atol=0)
    np.testing.assert_allclose(b.q_sigma_filter, a.q_sigma_filter, rtol=1e-9, atol=0)
    # estimation errors: round-off relative to the filter's own sigma
    assert np.max(np.abs(b.error - a.error) / np.where(a.sigma_filter > 0, a.sigma_filter, 1.0)) < 1e-9
    np.testing.assert_allclose(b.nees, a.nees, rtol=1e-8)


def test_scalar_updater_refuses_a_missing_compiled_kernel(monkeypatch):
    from enrs.engine import kalman

    monkeypatch.setitem(kalman._KERNEL, "kernel", None)
    monkeypatch.setitem(kalman._KERNEL, "error", "ImportError('numba')")
    with pytest.raises(RuntimeError, match="compiled kernel is unavailable"):
        kalman.ScalarUpdater(2, 4, np.float64, compiled=True)
    assert kalman.ScalarUpdater(2, 4, np.float64).kernel is None  # the default falls back to numpy


# ---------------------------------------------------------------------------
# The discretization disk cache, as the study layer switches it on
# ---------------------------------------------------------------------------
def test_study_layer_keeps_discretizations_on_disk_keyed_by_the_code_digest(tmp_path, monkeypatch):
    from enrs.engine import discretize
    from enrs.study import config, problem
    from enrs.study.version import MODEL_VERSION

    monkeypatch.setattr(discretize, "_DISK", {"dir": None, "salt": None, "chosen": False})
    monkeypatch.setenv("ENRS_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(problem, "_PRUNED", set())
    cfg = config.load_config("46-CIRIS-1").with_overrides(runs=2, duration=300.0)
    discretize.clear_cache()
    first = prepare(problem.build_problem(cfg))
    assert discretize.disk_cache() == (tmp_path / "discretization" / MODEL_VERSION, MODEL_VERSION)
    files = sorted((tmp_path / "discretization").rglob("*.npy"))
    assert files and not list((tmp_path / "discretization").rglob("*.tmp*"))  # written, atomically
    discretize.clear_cache()  # a fresh process: the memory cache empty, the disk cache filled
    again = prepare(problem.build_problem(cfg))
    for a, b in zip(first.truth_disc + first.filt_disc, again.truth_disc + again.filt_disc, strict=True):
        assert np.array_equal(a.phi, b.phi) and np.array_equal(a.q, b.q)
    assert any(isinstance(b.phi, np.memmap) or isinstance(b.phi.base, np.memmap)
               for b in again.truth_disc + again.filt_disc if b.varying)  # read back, not recomputed
    # another code digest is another key: nothing is reused across code versions
    key = (("model",), "fighter")
    before = discretize._disk_key(key)
    monkeypatch.setattr(problem, "MODEL_VERSION", "0" * 16)
    monkeypatch.setattr(discretize, "_DISK", {"dir": None, "salt": None, "chosen": False})
    problem.disk_cache_on()
    assert discretize._disk_key(key) != before


def _cached_in_a_process(kind, directory, barrier, log):
    import time

    from enrs.engine import discretize

    discretize.set_disk_cache(directory, "lock-test")

    def compute(*_prefix):
        with open(log, "a") as fh:
            fh.write("computed\n")
        time.sleep(0.5)  # long enough for the other process to arrive while this one computes
        return {"phi": np.arange(6.0).reshape(3, 2), "qd": np.ones((3, 2))}

    barrier.wait()
    if kind == "array":
        out = discretize.cached_array("stack", "k" * 32, compute, parts=("phi", "qd"))
    else:
        out = discretize.cached_prefix("disc", "p" * 32, 3, compute)
    assert np.array_equal(out["phi"], np.arange(6.0).reshape(3, 2))


@pytest.mark.parametrize("kind", ["array", "prefix"])
def test_two_processes_needing_one_stack_compute_it_once(tmp_path, kind):
    # the book's notebooks and sweep points run side by side and often need the same
    # discretization at the same moment: the second waits for the first and reads its files
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    barrier, log = ctx.Barrier(2), tmp_path / "log.txt"
    procs = [ctx.Process(target=_cached_in_a_process, args=(kind, tmp_path, barrier, log)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
    assert [p.exitcode for p in procs] == [0, 0]
    assert log.read_text().splitlines() == ["computed"]


def test_other_code_versions_discretizations_are_pruned_once_stale(tmp_path, monkeypatch):
    import os
    import time

    from enrs.engine import discretize
    from enrs.study import problem
    from enrs.study.version import MODEL_VERSION

    base = tmp_path / "discretization"
    for name, age in (("0" * 16, 2 * problem.STALE_VERSION_S), ("1" * 16, 10.0), (MODEL_VERSION, 1e6)):
        (base / name / "k").mkdir(parents=True)
        (base / name / "k" / "disc.phi.npy").write_bytes(b"x")
        os.utime(base / name, (time.time() - age,) * 2)
    monkeypatch.setattr(discretize, "_DISK", {"dir": None, "salt": None, "chosen": False})
    monkeypatch.setattr(problem, "_PRUNED", set())
    monkeypatch.setenv("ENRS_CACHE_DIR", str(tmp_path))
    problem.disk_cache_on()
    assert sorted(p.name for p in base.iterdir()) == sorted(["1" * 16, MODEL_VERSION])  # stale one gone


def test_a_callers_disk_cache_choice_is_kept_and_off_turns_it_off(tmp_path, monkeypatch):
    from enrs.engine import discretize
    from enrs.study import problem

    monkeypatch.setattr(discretize, "_DISK", {"dir": None, "salt": None, "chosen": False})
    discretize.set_disk_cache(None, None)  # the caller: off
    monkeypatch.setenv("ENRS_CACHE_DIR", str(tmp_path))
    problem.disk_cache_on()
    assert discretize.disk_cache() == (None, None)
    monkeypatch.setattr(discretize, "_DISK", {"dir": None, "salt": None, "chosen": False})
    monkeypatch.setenv("ENRS_CACHE_DIR", "off")
    problem.disk_cache_on()
    assert discretize.disk_cache() == (None, None)


@pytest.mark.parametrize(
    ("runs", "n_f", "workers", "sizes"),
    [
        (10, 48, 2, [10]),  # a 10-run set of 48 states: one block, no fork (per-step cost dominates)
        (25, 48, 2, [13, 12]),  # 25 runs: split over the two workers, 8 or more runs a block
        (10, 128, 2, [5, 5]),  # 128 states: P's 2.4-MB cap makes two blocks of 9 or fewer
        (16, 22, 1, [16]),
        (200, 22, 2, [50, 50, 50, 50]),  # at most 64 runs a block
        (3, 48, 4, [3]),
    ],
)
def test_run_blocks_keep_eight_runs_before_they_split_over_workers(runs, n_f, workers, sizes):
    blocks = montecarlo._blocks(list(range(runs)), n_f, workers)
    assert [len(b) for b in blocks] == sizes
    assert [r for b in blocks for r in b] == list(range(runs))
