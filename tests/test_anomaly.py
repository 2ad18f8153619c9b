"""The velocity-aiding anomaly study: each hypothesis switch changes what it claims and nothing else."""

import numpy as np
import pytest

from enrs.models import dgps
from enrs.models.measurements import (
    FILTER_VELOCITY_FRAMES,
    DGPSDeltaRange,
    DGPSPseudorange,
    GPSPseudorange,
    RRSRangeRate,
)
from enrs.models.states import StateSet
from enrs.study import anomaly as A
from enrs.study.config import load_config
from enrs.study.problem import STATE_NOISE_FLOOR, build_problem
from tests.test_measurements import INS, SCEN, TRUTH, TRUTH_GPS, sample_states

NOISE = dgps.receiver_noise_states()
TRUTH_N = StateSet.concat("truth_n", [TRUTH, NOISE])
FILT = StateSet.concat("filt", [INS, dgps.clock_model().states])
RNG = np.random.default_rng(15)


def _x_noise(runs=3):
    x = sample_states(TRUTH, runs, RNG)
    return np.concatenate([x, 3.0 * RNG.standard_normal((runs, len(NOISE)))], axis=1)


def test_receiver_noise_model():
    m = dgps.receiver_noise_model(9.0)
    assert m.states.names == ("dgps_sv1_prn", "dgps_sv2_prn", "dgps_sv3_prn", "dgps_sv4_prn")
    assert np.allclose(np.diag(m.P0()), 9.0)
    # stationary: F P + P F^T + Q = 0
    assert np.allclose(m.F() @ m.P0() + m.P0() @ m.F().T + m.Qc(), 0.0)
    with pytest.raises(ValueError, match="variance_ft2"):
        dgps.receiver_noise_model(-1.0)


def test_shared_noise_changes_only_the_truth():
    """receiver_noise 'state': truth PR reads -n_k, truth DR -(n_k - n_{k-1})/T; the filter side the same."""
    x, xp = _x_noise(), _x_noise()
    base_pr = DGPSPseudorange(SCEN, TRUTH_N, FILT)
    pr = DGPSPseudorange(SCEN, TRUTH_N, FILT, receiver_noise="state")
    base_dr = DGPSDeltaRange(SCEN, TRUTH_N, FILT)
    dr = DGPSDeltaRange(SCEN, TRUTH_N, FILT, receiver_noise="state")
    xf = RNG.standard_normal((3, len(FILT))) * 1e-3
    k = 40
    kp = dr.previous_sample(k)
    T = float(SCEN.trajectory.t[k] - SCEN.trajectory.t[kp])
    for ch in dr.channels(k):
        n_now, n_prev = x[:, len(TRUTH) + ch], xp[:, len(TRUTH) + ch]
        assert np.allclose(pr.synthesize(k, ch, x), base_pr.synthesize(k, ch, x) - n_now, atol=1e-9)
        want = base_dr.synthesize(k, ch, x, xp) - (n_now - n_prev) / T
        assert np.allclose(dr.synthesize(k, ch, x, xp), want, atol=1e-9)
        for a, b in ((pr, base_pr), (dr, base_dr)):
            za, Ha = a.predict(k, ch, xf)
            zb, Hb = b.predict(k, ch, xf)
            assert np.array_equal(za, zb) and np.array_equal(Ha, Hb)
    with pytest.raises(ValueError, match="receiver_noise 'state' needs"):
        DGPSDeltaRange(SCEN, TRUTH_N, FILT, receiver_noise="state", delta_range_model="instantaneous")
    with pytest.raises(ValueError, match="receiver_noise must be"):
        DGPSPseudorange(SCEN, TRUTH_N, FILT, receiver_noise="shared")


def test_shared_noise_problem():
    """In the problem: 4 more truth states, the engine's noise at the floor, the filter and its R the same."""
    base = build_problem(load_config("22-DGPS-1").with_overrides(duration=60.0))
    hyp = build_problem(A.hypothesis_config("22-DGPS-1", "a_shared_noise", duration_s=60.0))
    assert hyp.truth.states.names == base.truth.states.names + NOISE.names
    assert hyp.filt.states.names == base.filt.states.names
    for sb, sh in zip(base.measurements, hyp.measurements, strict=True):
        assert sh.R_filter == sb.R_filter
        assert sh.R_truth == STATE_NOISE_FLOOR and sb.R_truth > 1.0e-3
    assert hyp.measurements[0].meas.noise_in_state and hyp.measurements[1].meas.noise_in_state


def test_time_tag_start_changes_only_the_prediction():
    x, xp = sample_states(TRUTH, 3, RNG), sample_states(TRUTH, 3, RNG)
    end = DGPSDeltaRange(SCEN, TRUTH, TRUTH)
    start = DGPSDeltaRange(SCEN, TRUTH, TRUTH, time_tag="start")
    k = 60
    kp = end.previous_sample(k)
    for ch in start.channels(k):
        assert np.array_equal(start.synthesize(k, ch, x, xp), end.synthesize(k, ch, x, xp))
        zs, Hs = start.predict(k, ch, x)
        ze, He = end.predict(kp, ch, x)  # the prediction of the interval's first epoch
        assert np.array_equal(zs, ze) and np.array_equal(Hs, He)
        assert not np.array_equal(Hs, end.predict(k, ch, x)[1])
    with pytest.raises(ValueError, match="time_tag"):
        DGPSDeltaRange(SCEN, TRUTH, TRUTH, time_tag="middle")


@pytest.mark.parametrize("frame", [f for f in FILTER_VELOCITY_FRAMES if f != "true"])
@pytest.mark.parametrize("cls", [RRSRangeRate, DGPSDeltaRange])
def test_filter_velocity_frame_changes_only_the_filter_velocity_map(cls, frame):
    x, xp = sample_states(TRUTH, 3, RNG), sample_states(TRUTH, 3, RNG)
    exact = cls(SCEN, TRUTH, TRUTH)
    wrong = cls(SCEN, TRUTH, TRUTH, filter_velocity_frame=frame)
    k = 50
    vel = [TRUTH.index(n) for n in ("dV_x", "dV_y", "dV_z")]
    for ch in exact.channels(k):
        assert np.array_equal(wrong.synthesize(k, ch, x, xp), exact.synthesize(k, ch, x, xp))
        x0 = np.zeros((1, len(TRUTH)))  # at the nominal, only the velocity map's columns can change
        _, He = exact.predict(k, ch, x0)
        _, Hw = wrong.predict(k, ch, x0)
        changed = np.flatnonzero(np.any(np.abs(Hw - He) > 1e-12 * np.abs(He).max(), axis=0))
        if frame == "no_wander":  # the wander angle of this straight flight is ~1e-4 rad: a small change
            assert set(changed) <= set(INS.indices(INS.names))
        else:
            assert set(vel) & set(changed) and set(changed) <= set(TRUTH.indices(INS.names))
            # a frame error is a rotation or reflection of the velocity part: the same length
            norm = np.linalg.norm
            assert np.allclose(norm(Hw[:, vel], axis=1), norm(He[:, vel], axis=1), rtol=1e-3)
    with pytest.raises(ValueError, match="rate measurements only"):
        GPSPseudorange(SCEN, TRUTH_GPS, TRUTH_GPS, filter_velocity_frame=frame)


def test_west_frame_flips_the_east_velocity():
    """Reading x as west: the filter's velocity map applied to an east-only velocity error changes sign."""
    exact = RRSRangeRate(SCEN, TRUTH, TRUTH)
    west = RRSRangeRate(SCEN, TRUTH, TRUTH, filter_velocity_frame="west")
    k, ch = 10, exact.channels(10)[0]
    ix, iy = TRUTH.index("dV_x"), TRUTH.index("dV_y")
    x0 = np.zeros((1, len(TRUTH)))
    He, Hw = exact.predict(k, ch, x0)[1], west.predict(k, ch, x0)[1]
    alpha = float(SCEN.trajectory.alpha[k])  # x = cos(alpha) E + sin(alpha) N: nearly east
    assert abs(alpha) < 1e-3
    assert Hw[0, ix] == pytest.approx(-He[0, ix], rel=5e-3)
    assert Hw[0, iy] == pytest.approx(He[0, iy], rel=5e-3, abs=1e-3 * abs(He[0, ix]))


def test_model_transforms_change_only_their_blocks():
    cfg = load_config("48-ENRS")
    full = A.hypothesis_config("48-ENRS", "d_full_ins")
    assert [b.block for b in full.filter] == ["INS41", "RRS26", "DGPS2"]
    assert full.truth == cfg.truth and full.measurements == cfg.measurements
    assert dict(full.Q_filter_add) == {}  # Table 5.9's entries are all INS20 states
    t93 = A.hypothesis_config("48-ENRS", "d_t93")
    assert [b.block for b in t93.truth] == ["INS93", "RRS26", "DGPS22"] and t93.filter == cfg.filter
    assert A.hypothesis_config("48-ENRS", "baseline") == cfg
    # a hypothesis on a measurement the configuration lacks leaves it unchanged
    assert A.hypothesis_config("22-DGPS-P", "b_start") == load_config("22-DGPS-P")
    with pytest.raises(ValueError, match="unknown hypothesis"):
        A.hypothesis_config("48-ENRS", "z")


def test_pattern_rule():
    thesis = {fam: pos for fam, (pos, _) in A.THESIS_RATIOS.items()}
    assert A.judge_pattern(thesis)
    assert not A.judge_pattern({"DGPS": 0.99, "CIRIS": 0.99, "ENRS": 0.99})  # our baseline: no anomaly
    assert not A.judge_pattern({**thesis, "CIRIS": 1.3})  # CIRIS hurt too
    assert not A.judge_pattern({**thesis, "DGPS": 1.2, "ENRS": 1.16})  # DGPS hurt more than ENRS
    assert not A.judge_pattern({"DGPS": 1.07, "ENRS": 1.3})  # a family missing
    assert "ENRS in [1.15, 1.60]" in A.pattern_rule()


def test_run_hypotheses_small(tmp_path):
    sig = A.run_hypotheses(["baseline", "b_start"], filters=A.PAIRS["DGPS"], duration_s=100.0,
                           directory=tmp_path)
    assert list(sig.index) == [("baseline", "22-DGPS-P"), ("baseline", "22-DGPS-1"),
                               ("b_start", "22-DGPS-P"), ("b_start", "22-DGPS-1")]
    assert (sig > 0).all().all()
    # the position-only filter does not see a delta-range switch: the same exact numbers
    assert np.array_equal(sig.loc[("baseline", "22-DGPS-P")], sig.loc[("b_start", "22-DGPS-P")])
    r = A.ratio_table(sig)
    assert list(r.columns) == ["DGPS_position", "DGPS_velocity"]
    table = A.pattern_table(r)
    assert list(table.index) == ["thesis", "baseline", "b_start"] and bool(table.loc["thesis", "reproduces"])
    assert len(list(tmp_path.glob("*.nc"))) == 3  # 22-DGPS-P once: the hash key is the same


# ---------------------------------------------------------------------------
# The delayed-state measurement (engine StateCopy) against batch least squares
# ---------------------------------------------------------------------------
def _linear_delayed_problem(copies=True, span=200.0, dt=2.0):
    """Markov + constant + clock; a position row and a delta row [p(t_k) - p(t_{k-1})] / T, every 10 s."""
    from enrs.engine import MeasurementSlot, Problem, StateCopy
    from enrs.models.base import CompositeModel
    from tests.test_smoother import Linear, Traj, _clock, _markov, _outputs

    base = CompositeModel("lin", (_markov(), _clock()))
    src = ("MK_m", "CLK_b")
    delayed = dgps.delayed_copy_model([s for s in base.states.states if s.name in src])
    model = CompositeModel("lin", (_markov(), _clock(), delayed))
    T = 10.0

    class Delta(Linear):
        needs_previous = True

        def __init__(self, states):
            super().__init__(states, states, {0: {"MK_m": 1.0, "CLK_b": 0.5}})  # asymmetric: order matters
            self.name = "delta"
            cur = self.Ht[0]
            self.H = cur / T
            for n in src:  # H_k x_k + J x_{k-1}: J on the delayed copies
                self.H[states.index("prev_" + n)] = -cur[states.index(n)] / T

        def synthesize(self, k, ch, x, x_prev=None):
            return (np.matmul(x[:, None, :], self.Ht[0][:, None])[:, 0, 0]
                    - np.matmul(x_prev[:, None, :], self.Ht[0][:, None])[:, 0, 0]) / T

        def predict(self, k, ch, x, x_prev=None):
            return np.matmul(x[:, None, :], self.H[:, None])[:, 0, 0], np.broadcast_to(self.H, x.shape)

    pos = Linear(model.states, model.states, {0: {"MK_m": 1.0, "CLK_b": 1.0}, 1: {"MK_c": 1.0}})
    slots = (MeasurementSlot(pos, 4.0, 4.0), MeasurementSlot(Delta(model.states), 0.05, 0.05))
    cp = (StateCopy(1, src, tuple("prev_" + n for n in src)),) if copies else ()
    return Problem("lin-delayed", Traj(span), model, model, slots, dt=dt, output_interval=10.0,
                   output_fn=_outputs, output_names=("sum", "clock"), copies=cp)


def _batch_filtered(prep, log, base_n):
    """E[x_j | measurements up to step j] and its sigma over the base states, stacked over the steps."""
    from enrs import engine

    n, N = prep.n_f, prep.n_steps
    b = base_n
    L = np.zeros(((N + 1) * b, (N + 1) * b))
    D = np.zeros_like(L)
    L[:b, :b] = np.eye(b)
    D[:b, :b] = prep.P0_filt[:b, :b]
    for j in range(1, N + 1):
        Phi, Q = engine.assemble_step(prep.filt_disc, j - 1, n)
        L[j * b:(j + 1) * b, :j * b] = Phi[:b, :b] @ L[(j - 1) * b:j * b, :j * b]
        L[j * b:(j + 1) * b, j * b:(j + 1) * b] = np.eye(b)
        D[j * b:(j + 1) * b, j * b:(j + 1) * b] = Q[:b, :b]
    S = L @ D @ L.T
    names = prep.problem.filt.states.names
    last = {}
    rows, Z, R, at = [], [], [], []
    for rec in log:
        g = np.zeros((N + 1) * b)
        j = rec["step"]
        h = rec["H"][0]
        g[j * b:(j + 1) * b] = h[:b]
        if rec["slot"] == 1:
            jp = last[1]
            for c in range(b, n):  # the delayed copies: the base state at the previous epoch
                g[jp * b + names.index(names[c][5:])] += h[c]
        rows.append(g)
        Z.append(rec["z"][0])
        R.append(prep.problem.measurements[rec["slot"]].R_filter)
        at.append(j)
        last[rec["slot"]] = j
        last.setdefault(1, j)  # the first delta epoch is skipped (no previous); it shares the position's step
    G, Z, R, at = np.array(rows), np.array(Z), np.array(R), np.array(at)
    means, sigmas = [], []
    for j in prep.out_steps:
        use = at <= j
        Gj = G[use]
        SG = S @ Gj.T
        W = np.linalg.solve(Gj @ SG + np.diag(R[use]), np.eye(int(use.sum())))
        m = SG @ W @ Z[use]
        c = S - SG @ W @ SG.T
        means.append(m[j * b:(j + 1) * b])
        sigmas.append(np.sqrt(np.clip(np.diag(c)[j * b:(j + 1) * b], 0, None)))
    return np.array(means), np.array(sigmas)


def test_delayed_state_update_equals_batch_least_squares():
    from enrs import engine
    from enrs.engine import prepare

    prep = prepare(_linear_delayed_problem())
    assert prep.copies and all(len(v) == 1 for v in prep.copies.values())
    log = []
    fwd = engine.simulate_block(prep, 3, [0], trace=log.append)
    assert {r["slot"] for r in log} == {0, 1}
    assert min(r["step"] for r in log if r["slot"] == 1) > min(r["step"] for r in log if r["slot"] == 0)
    mean, sigma = _batch_filtered(prep, log, 4)
    x_hat = (fwd["truth"] + fwd["error"])[0][:, :4]
    np.testing.assert_allclose(x_hat, mean, rtol=1e-7, atol=1e-7 * np.abs(mean).max())
    np.testing.assert_allclose(fwd["sigma_filter"][0][:, :4], sigma, rtol=1e-5, atol=1e-9)


def test_without_the_copy_the_delayed_state_filter_is_wrong():
    """The same measurement with no StateCopy reads stale (zero) delayed states: the batch test fails."""
    from enrs import engine
    from enrs.engine import prepare

    prep = prepare(_linear_delayed_problem(copies=False))
    log = []
    fwd = engine.simulate_block(prep, 3, [0], trace=log.append)
    mean, _ = _batch_filtered(prep, log, 4)
    x_hat = (fwd["truth"] + fwd["error"])[0][:, :4]
    assert np.abs(x_hat - mean).max() > 1e-3 * np.abs(mean).max()


def test_covariance_analysis_of_a_consistent_delayed_state_filter():
    """Truth model = filter model: the exact sigma_true equals the filter's own sigma, copies included."""
    from enrs.engine import run_monte_carlo

    p = _linear_delayed_problem(span=300.0)
    res = run_monte_carlo(p, runs=1, mode="covariance")
    np.testing.assert_allclose(res.sigma_true[:, :4], res.sigma_filter[:, :4], rtol=1e-7, atol=1e-9)
    mc = run_monte_carlo(p, runs=400, seed=11)
    st = np.sqrt((mc.arrays["error"] ** 2).mean(axis=0))[:, :4]  # zero mean
    assert np.abs(st[1:] / res.sigma_true[1:, :4] - 1).max() < 0.2  # 400 runs: ~3.5 % sigma per entry


def test_state_copy_validation():
    from enrs.engine import StateCopy

    with pytest.raises(ValueError, match="pair up"):
        StateCopy(0, ("a", "b"), ("c",))
    with pytest.raises(ValueError, match="overlaps"):
        StateCopy(0, ("a",), ("a",))
    p = _linear_delayed_problem()
    with pytest.raises(ValueError, match="no state"):
        type(p)(**{**p.__dict__, "copies": (StateCopy(1, ("MK_m",), ("nope",)),)})


# ---------------------------------------------------------------------------
# The study and its report (small: one minute of flight, two hypotheses)
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    return A.run_study(duration_s=60.0, hypotheses=["baseline", "a_shared_noise"],
                       directory=tmp_path_factory.mktemp("anomaly"))


def test_run_study_tables(small_study):
    r = small_study
    assert list(r.pattern.index) == ["thesis", "baseline", "a_shared_noise"]
    assert list(r.fix.index.get_level_values(0).unique()) == list(A.FIX_HYPOTHESES)
    assert len(r.fix) == 2 * 3 * 2
    # the fix changes only filters with a delta-range: CIRIS's two rows are the same
    c = r.fix.xs("CIRIS", level="family")
    assert np.array_equal(c.loc[("baseline", "instantaneous")], c.loc[("baseline", "delayed state")])
    d = r.fix.xs("DGPS", level="family")
    assert not np.array_equal(d.loc[("baseline", "instantaneous")], d.loc[("baseline", "delayed state")])
    assert set(r.fix_helps()) == set(A.PAIRS)
    # the delayed-state problem: 8 delayed copies (7 INS user states + the clock bias) in truth and filter
    cfg = A.hypothesis_config("22-DGPS-1", "baseline", duration_s=60.0, fixed=True)
    prob = build_problem(cfg)
    assert len(prob.filt.states) == 22 + 8 and prob.copies[0].after == 1
    assert all(n.startswith("prev_") for n in prob.copies[0].dst)


def test_report_texts_follow_the_result(small_study):
    from dataclasses import replace

    from enrs.report import anomaly as R
    from enrs.report.claims import VERDICTS

    verdict, text = R.c14_verdict(small_study)
    assert verdict == "not reproduced" and R.CHAPTER in text
    # a result in which a hypothesis reproduces the pattern gets "explained", naming it
    pat = small_study.pattern.copy()
    pat.loc["a_shared_noise", "reproduces"] = True
    verdict2, text2 = R.c14_verdict(replace(small_study, pattern=pat))
    assert verdict2 == "explained" and A.HYPOTHESES["a_shared_noise"].title in text2
    assert {verdict, verdict2} <= set(VERDICTS)
    f = R.finding_text(small_study)
    base = small_study.pattern.loc["baseline", "ENRS_position"]
    assert f.startswith("**The velocity-aiding anomaly does not follow")
    assert f"{base:.2f}" in f and R.CHAPTER in f
    explained = R.finding_text(replace(small_study, pattern=pat))
    assert explained.startswith("**The velocity-aiding anomaly, explained.**")
    rec = R.recommendation_621(small_study)
    assert rec.startswith("**6.2.1") and R.CHAPTER in rec and "delayed-state" in rec
    t = R.pattern_display(small_study)
    assert list(t.index) == ["thesis", "baseline", "a_shared_noise"]
    assert t.loc["thesis", "Reproduces"] == "yes"
    assert len(R.fix_display(small_study)) == 12 and len(R.hypotheses_table()) == len(A.HYPOTHESES)
    fig = R.ratio_figure(small_study)
    assert len(fig.axes[0].patches) == 3 * 2
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_sampling_ratios_small():
    d = A.sampling_ratios(2, duration_s=60.0, families=("DGPS",))
    assert d.shape == (2, 1) and list(d.index) == [1991, 1992] and (d > 0).all().all()
    again = A.sampling_ratios(1, duration_s=60.0, families=("DGPS",))
    assert again.iloc[0, 0] == d.iloc[0, 0]  # reproducible from its seeds
    common = A.sampling_ratios(1, duration_s=60.0, families=("DGPS",), common_seed=True)
    assert common.iloc[0, 0] != d.iloc[0, 0]
    t = A.sampling_table(d, {"DGPS": 1.0})
    assert list(t.columns) == ["thesis", "exact", "low", "high", "min", "max", "inside"]
    with pytest.raises(ValueError, match="n_seeds"):
        A.sampling_ratios(0)


def test_covariance_workers_give_the_same_numbers(tmp_path):
    one = A.run_hypotheses(["baseline"], filters=A.PAIRS["DGPS"], duration_s=60.0, directory=tmp_path / "1")
    two = A.run_hypotheses(["baseline"], filters=A.PAIRS["DGPS"], duration_s=60.0, directory=tmp_path / "2",
                           workers=2)
    assert one.index.equals(two.index) and np.array_equal(one.to_numpy(), two.to_numpy())


def test_delayed_state_prediction_is_the_difference_truth():
    """Filter = truth states + their delayed copies: the prediction at (x_k, copies = x_{k-1}) is the
    'difference' truth synthesis, and its H is the Jacobian over both blocks."""
    from enrs.models.measurements import delayed_state_sources

    src = delayed_state_sources(TRUTH)
    full = StateSet.concat("with_prev", [TRUTH, dgps.delayed_copy_model(
        [s for s in TRUTH.states if s.name in set(src)]).states])
    dr = DGPSDeltaRange(SCEN, full, full, filter_model="delayed_state")
    assert dr.needs_previous and len(src) == 7 + 1 + 4 * 5
    k = 60
    x, xp = sample_states(TRUTH, 3, RNG), sample_states(TRUTH, 3, RNG)
    X = np.concatenate([x, xp[:, TRUTH.indices(src)]], axis=1)
    Xp = np.concatenate([xp, np.zeros((3, len(src)))], axis=1)
    for ch in dr.channels(k):
        z, H = dr.predict(k, ch, X)
        assert np.allclose(z, dr.synthesize(k, ch, X, Xp), rtol=1e-12, atol=1e-12)
        step = 1e-4 * (np.abs(X).max(axis=0) + 1e-12)
        for j in np.flatnonzero(H[0]):
            Xa, Xb = X.copy(), X.copy()
            Xa[:, j] += step[j]
            Xb[:, j] -= step[j]
            fd = (dr.predict(k, ch, Xa)[0] - dr.predict(k, ch, Xb)[0]) / (2 * step[j])
            assert np.allclose(fd, H[:, j], rtol=1e-5, atol=1e-9 * np.abs(H).max())
        zs, cols, Hs = dr.predict_sparse(k, ch, X)
        assert np.array_equal(zs, z) and np.array_equal(Hs, H[:, cols])
        assert not np.any(np.delete(H, cols, axis=1))
    with pytest.raises(KeyError, match="prev_"):
        DGPSDeltaRange(SCEN, TRUTH, TRUTH, filter_model="delayed_state")
