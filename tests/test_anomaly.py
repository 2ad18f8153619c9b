"""The velocity-aiding anomaly study: each hypothesis switch changes what it claims and nothing else."""

import numpy as np
import pytest

from enrs.models import dgps, rrs
from enrs.models.measurements import (
    FILTER_VELOCITY_FRAMES,
    DGPSDeltaRange,
    DGPSPseudorange,
    GPSPseudorange,
    RRSRange,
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
    assert t.loc["thesis", "Reproduces"] == "yes" and t.loc["thesis", "Signature"] == "yes"
    assert list(R.signature_display(small_study.signature).index) == ["thesis", "baseline", "a_shared_noise"]
    close = R.closest_text(small_study)
    assert close.startswith("**No hypothesis of the 1 tried") and "\n* **a_shared_noise**" in close
    assert close.count("* **a_shared_noise**") == 1  # listed once: the ENRS ranking skips the first list's
    assert "fails:" in close and "signature E =" in close
    # a hypothesis whose ratios pass both rules is said to reproduce them
    sig = small_study.signature.copy()
    sig.loc["a_shared_noise", "explained"] = 0.9
    pat2 = small_study.pattern.copy()
    for fam in A.PAIRS:
        pat2.loc["a_shared_noise", f"{fam}_position"] = A.THESIS_RATIOS[fam][0]
    close2 = R.closest_text(replace(small_study, signature=sig, pattern=pat2))
    assert close2.startswith("**a_shared_noise reproduces the thesis' pattern and its signature.**")
    assert "reproduces the thesis' pattern and signature" in close2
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
    two = A.sampling_ratios(2, duration_s=60.0, families=("DGPS",), workers=2)  # draws side by side
    assert np.array_equal(two.to_numpy(), d.to_numpy()) and two.index.equals(d.index)
    common = A.sampling_ratios(1, duration_s=60.0, families=("DGPS",), common_seed=True)
    assert common.iloc[0, 0] != d.iloc[0, 0]
    # each draw is the ratio of the two configurations' own Monte Carlos on its seeds, bit for bit
    from enrs.engine import prepare, run_monte_carlo, stats
    from enrs.study.problem import build_problem

    sig = {}
    for n, seed in (("22-DGPS-P", 1992), ("22-DGPS-1", 1992 + A.SEED_OFFSET)):
        cfg = A._base_config(n).with_overrides(duration=60.0)
        mc = run_monte_carlo(prepare(build_problem(cfg)), runs=cfg.runs, seed=seed)
        sig[n] = dict(zip(mc.output_names, stats.sigma_true(mc.arrays["q_error"]).mean(axis=0), strict=True))
    ratio = float(np.mean([sig["22-DGPS-1"][q] / sig["22-DGPS-P"][q] for q in A.HORIZONTAL]))
    assert d.loc[1992, "DGPS"] == ratio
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


# ---------------------------------------------------------------------------
# Hypotheses f, g, h: each switch changes what it claims and nothing else
# ---------------------------------------------------------------------------
RNOISE = rrs.range_noise_states()
TRUTH_RN = StateSet.concat("truth_rn", [TRUTH, RNOISE])


def test_range_noise_model():
    m = rrs.range_noise_model(4.0)
    assert m.states.names == tuple(f"rrs_T{i}_rn" for i in range(1, 7))
    assert np.allclose(np.diag(m.P0()), 4.0)
    assert np.allclose(m.F() @ m.P0() + m.P0() @ m.F().T + m.Qc(), 0.0)  # stationary
    with pytest.raises(ValueError, match="tau_s"):
        rrs.range_noise_model(4.0, tau_s=0.0)


def test_range_noise_changes_only_the_truth():
    """range_noise 'state': truth range reads -n_k, range-rate adds -(n_k - n_{k-1})/T; filter the same."""
    runs = 3
    x = np.concatenate([sample_states(TRUTH, runs, RNG), 2.0 * RNG.standard_normal((runs, 6))], axis=1)
    xp = np.concatenate([sample_states(TRUTH, runs, RNG), 2.0 * RNG.standard_normal((runs, 6))], axis=1)
    filt = StateSet.concat("filt_rrs", [INS, rrs.bias_model().states])
    xf = RNG.standard_normal((runs, len(filt))) * 1e-3
    base_r, r = RRSRange(SCEN, TRUTH_RN, filt), RRSRange(SCEN, TRUTH_RN, filt, range_noise="state")
    base_rr, rr = RRSRangeRate(SCEN, TRUTH_RN, filt), RRSRangeRate(SCEN, TRUTH_RN, filt, range_noise="state")
    assert rr.needs_previous and rr.noise_in_state and r.noise_in_state and not base_rr.needs_previous
    k = 40
    kp = rr.previous_sample(k)
    T = float(SCEN.trajectory.t[k] - SCEN.trajectory.t[kp])
    assert T == pytest.approx(6.0, abs=1.0)
    chans = rr.channels(k)
    assert chans
    for ch in chans:
        n_now, n_prev = x[:, len(TRUTH) + ch], xp[:, len(TRUTH) + ch]
        assert np.allclose(r.synthesize(k, ch, x), base_r.synthesize(k, ch, x) - n_now, atol=1e-9)
        want = base_rr.synthesize(k, ch, x) - (n_now - n_prev) / T
        assert np.allclose(rr.synthesize(k, ch, x, xp), want, atol=1e-9)
        # the batched path gives the same numbers as the per-sample one
        many = rr.synthesize_many([k], [ch], x[None], [0], xp[None], [0])
        assert np.allclose(many[0], want, atol=1e-9)
        for a, b in ((r, base_r), (rr, base_rr)):
            za, Ha = a.predict(k, ch, xf)
            zb, Hb = b.predict(k, ch, xf)
            assert np.array_equal(za, zb) and np.array_equal(Ha, Hb)
    with pytest.raises(ValueError, match="previous epoch"):
        rr.synthesize(k, chans[0], x)
    with pytest.raises(KeyError, match="rrs_T1_rn"):
        RRSRangeRate(SCEN, TRUTH, filt, range_noise="state")
    with pytest.raises(ValueError, match="range_noise must be"):
        RRSRange(SCEN, TRUTH_RN, filt, range_noise="shared")


def test_range_noise_problem():
    """g in the problem: 6 more truth states, the engine's RRS noise at the floor, the filter the same."""
    base = build_problem(load_config("46-CIRIS-1").with_overrides(duration=60.0))
    hyp = build_problem(A.hypothesis_config("46-CIRIS-1", "g_rr_from_ranges", duration_s=60.0))
    assert hyp.truth.states.names == base.truth.states.names + RNOISE.names
    assert hyp.filt.states.names == base.filt.states.names
    for sb, sh in zip(base.measurements, hyp.measurements, strict=True):
        assert sh.R_filter == sb.R_filter and sh.R_truth == STATE_NOISE_FLOOR and sb.R_truth > 1e-3
    # a configuration without the RRS is untouched
    assert A.hypothesis_config("22-DGPS-1", "g_rr_from_ranges") == load_config("22-DGPS-1")


@pytest.mark.parametrize("key, side, factor", [("f_filter_R_T2", "filter", 2), ("f_filter_R_T", "filter", 1),
                                                ("f_truth_R_T2", "truth", 2)])
def test_noise_slips_change_only_one_side(key, side, factor):
    base = build_problem(load_config("48-ENRS").with_overrides(duration=60.0))
    hyp = build_problem(A.hypothesis_config("48-ENRS", key, duration_s=60.0))
    assert hyp.truth.states.names == base.truth.states.names
    assert hyp.filt.states.names == base.filt.states.names
    T = {"dgps_delta_range": 10.0, "rrs_range_rate": 6.0}
    for sb, sh in zip(base.measurements, hyp.measurements, strict=True):
        name = sb.meas.name
        if name not in T:  # the position measurements keep both R
            assert (sh.R_truth, sh.R_filter) == (sb.R_truth, sb.R_filter)
        elif side == "filter":
            assert sh.R_truth == sb.R_truth and sh.R_filter == pytest.approx(sb.R_filter / T[name] ** factor)
        else:
            assert sh.R_filter == sb.R_filter and sh.R_truth == pytest.approx(sb.R_truth * T[name] ** factor)
    assert A.hypothesis_config("22-DGPS-P", key) == load_config("22-DGPS-P")  # no rate measurement


def test_stored_estimate_prediction_and_gain():
    """h: the prediction is the delayed-state difference from the stored copies, the H eq. 4.20's at t_k
    on the current states; the truth synthesis is the baseline's."""
    from enrs.models.measurements import delayed_state_sources

    src = delayed_state_sources(TRUTH)
    full = StateSet.concat("with_prev", [TRUTH, dgps.delayed_copy_model(
        [s for s in TRUTH.states if s.name in set(src)]).states])
    base = DGPSDeltaRange(SCEN, full, full)
    dl = DGPSDeltaRange(SCEN, full, full, filter_model="delayed_state")
    st = DGPSDeltaRange(SCEN, full, full, filter_model="stored_estimate")
    assert st.needs_previous and not st.covariance_exact and dl.covariance_exact and base.covariance_exact
    k = 60
    X = np.concatenate([sample_states(TRUTH, 3, RNG), sample_states(TRUTH, 3, RNG)[:, TRUTH.indices(src)]],
                       axis=1)
    Xp = np.concatenate([sample_states(TRUTH, 3, RNG), np.zeros((3, len(src)))], axis=1)
    for ch in st.channels(k):
        z, H = st.predict(k, ch, X)
        assert np.array_equal(z, dl.predict(k, ch, X)[0])
        assert np.array_equal(H, base.predict(k, ch, X)[1])
        assert not np.any(H[:, len(TRUTH):])  # the gain does not see the stored copies
        zs, cols, Hs = st.predict_sparse(k, ch, X)
        zb, cb, Hb = base.predict_sparse(k, ch, X)
        assert np.array_equal(zs, z) and np.array_equal(cols, cb) and np.array_equal(Hs, Hb)
        assert np.array_equal(st.synthesize(k, ch, X, Xp), base.synthesize(k, ch, X, Xp))
    with pytest.raises(ValueError, match="stored_estimate"):
        DGPSDeltaRange(SCEN, full, full, filter_model="stored_estimate", time_tag="start")


def test_stored_estimate_problem_and_refusal(tmp_path):
    cfg = A.hypothesis_config("22-DGPS-1", "h_stored_estimate", duration_s=60.0)
    prob = build_problem(cfg)
    fixed = build_problem(A.hypothesis_config("22-DGPS-1", "baseline", duration_s=60.0, fixed=True))
    # the same delayed copies as the fix, truth unchanged apart from them
    assert prob.filt.states.names == fixed.filt.states.names
    assert prob.truth.states.names == fixed.truth.states.names and len(prob.copies) == 1
    assert not A.HYPOTHESES["h_stored_estimate"].exact
    with pytest.raises(ValueError, match="Monte Carlo only"):
        A.run_hypotheses(["h_stored_estimate"], filters=A.PAIRS["DGPS"], duration_s=60.0, directory=tmp_path)


# ---------------------------------------------------------------------------
# The signature rule
# ---------------------------------------------------------------------------
def _sigma_from_ratios(ratios, key="x"):
    """A (hypothesis, filter) sigma frame with aided / position-only ratios ``ratios`` (family x quantity)."""
    import pandas as pd

    rows = {}
    for fam, (p, v) in A.PAIRS.items():
        rows[(key, p)] = pd.Series(1.0, index=list(A.QUANTITIES))
        rows[(key, v)] = ratios.loc[fam, list(A.QUANTITIES)].astype(float)
    return A._frame(rows)


def test_signature_rule():
    th = A.thesis_quantity_ratios()
    assert th.shape == (3, 9)
    assert th.loc["ENRS", "latitude"] == pytest.approx(1.19 / 0.90)
    assert th.loc["CIRIS", "up_velocity"] == pytest.approx(0.046 / 0.100)
    s_th = A.signature_vector(th)
    assert A.signature_scores(s_th, s_th)[:2] == (1.0, 1.0)
    assert A.signature_scores(np.zeros_like(s_th), s_th)[0] == 0.0
    assert A.signature_scores(-s_th, s_th)[0] == pytest.approx(-3.0)
    # half the thesis' effect explains 75 %: reproduces; a quarter explains 44 %: does not
    half, quarter = np.exp(0.5 * np.log(th)), np.exp(0.25 * np.log(th))
    import pandas as pd

    sigma = pd.concat([_sigma_from_ratios(th, "thesis_like"), _sigma_from_ratios(half, "half"),
                       _sigma_from_ratios(quarter, "quarter"), _sigma_from_ratios(th * 0 + 1.0, "none")])
    t = A.signature_table(sigma)
    assert list(t.index) == ["thesis", "thesis_like", "half", "quarter", "none"]
    assert t.loc["thesis_like", "explained"] == pytest.approx(1.0)
    assert t.loc["half", "explained"] == pytest.approx(0.75) and bool(t.loc["half", "reproduces"])
    assert t.loc["quarter", "explained"] == pytest.approx(1 - 0.75**2)
    assert not bool(t.loc["quarter", "reproduces"])
    assert not bool(t.loc["none", "reproduces"]) and t.loc["none", "explained"] == pytest.approx(0.0)
    # the position-only PATTERN can pass where the signature fails: ENRS/DGPS/CIRIS position as the
    # thesis', every other quantity unchanged
    pos_only = th * 0 + 1.0
    pos_only[["latitude", "longitude"]] = th[["latitude", "longitude"]]
    sp = _sigma_from_ratios(pos_only, "pos_only")
    r = A.ratio_table(sp).loc["pos_only"]
    assert A.judge_pattern({fam: r[f"{fam}_position"] for fam in A.PAIRS})
    assert not bool(A.signature_table(sp).loc["pos_only", "reproduces"])
    # a diverged filter never reproduces
    div = th.copy()
    div.loc["DGPS", "altitude"] = np.inf
    assert not bool(A.signature_table(_sigma_from_ratios(div, "div")).loc["div", "reproduces"])
    assert f"{A.SIGNATURE_MIN_EXPLAINED:g}" in A.signature_rule()


def test_bootstrap_sigma():
    from enrs.engine import stats

    rng = np.random.default_rng(3)
    e = rng.standard_normal((10, 50, 2)) * np.array([1.0, 3.0])
    b = A._bootstrap_sigma(e, 400, np.random.default_rng(1), chunk=150)
    assert b.shape == (400, 2)
    mid = stats.sigma_true(e).mean(axis=0)
    lo, hi = np.quantile(b, [0.025, 0.975], axis=0)
    assert np.all(lo < mid) and np.all(mid < hi) and np.all(hi / lo < 1.6)
    # all runs once (counts 1) is the estimate itself, up to the resampling correction N / (N - 1)
    class _Ones:
        def multinomial(self, n, p, size):
            return np.ones((size, n), int)
    assert np.allclose(A._bootstrap_sigma(e, 3, _Ones()), mid * np.sqrt(10 / 9))


def test_monte_carlo_table_small(tmp_path):
    mc, sig = A.monte_carlo_table(["baseline", "h_stored_estimate"], duration_s=60.0, runs=3,
                                  directory=tmp_path, n_boot=50)
    assert list(mc.index) == ["baseline", "h_stored_estimate"]
    for fam in A.PAIRS:
        assert np.all(mc[f"{fam}_position_low"] <= mc[f"{fam}_position_high"])
    # h changes only the filters with a delta-range: the CIRIS pair is the baseline's
    assert mc.loc["h_stored_estimate", "CIRIS_position"] == mc.loc["baseline", "CIRIS_position"]
    assert mc.loc["h_stored_estimate", "DGPS_up_velocity"] != mc.loc["baseline", "DGPS_up_velocity"]
    assert len(list(tmp_path.glob("*.nc"))) == 3 + 3 + 2  # the position-only files once
    # computed side by side, the table is the same to the bit (its bootstrap draws run in table order)
    mc2, sig2 = A.monte_carlo_table(["baseline", "h_stored_estimate"], duration_s=60.0, runs=3,
                                    directory=tmp_path / "two", n_boot=50, workers=2)
    assert mc2.equals(mc) and sig2.equals(sig)
    st = A.signature_table(sig)
    assert list(st.index) == ["thesis", "baseline", "h_stored_estimate"]
    from enrs.report import anomaly as R

    t = R.monte_carlo_display(mc, st)
    assert list(t.index) == ["thesis", "baseline", "h_stored_estimate"] and "Signature E" in t.columns
    # the star marks a thesis ratio outside the interval, and only then
    for h in mc.index:
        lo, hi = mc.loc[h, "ENRS_position_low"], mc.loc[h, "ENRS_position_high"]
        assert t.loc[h, "ENRS position"].endswith(" *") == (not lo <= A.THESIS_RATIOS["ENRS"][0] <= hi)
    # the Monte Carlo table's ratios give the same signature as its sigma frame
    assert np.allclose(A.signature_table(R._mc_sigma(mc))["explained"].astype(float),
                       st["explained"].astype(float))
