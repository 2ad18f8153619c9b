"""The fast covariance analysis against its reference forms, on thesis configurations.

* ``predict_many`` gives, pair by pair, the numbers of ``predict`` (every filter model and
  filter-side option of the velocity-aiding study), and ``synthesize_columns`` names every truth
  state the central-difference Jacobian of ``synthesize`` sees.
* The batched linearization (one ``predict_many`` and one ``synthesize_many`` per measurement)
  equals the per-update one (``_BATCHED_LINEARIZATION = False``: one ``predict`` and one
  ``synthesize`` per update), update by update, and so does the whole analysis.
* The compiled filter updates of a step equal the numpy loop (``ENRS_COMPILED=0``) to round-off,
  and the compiled split transition and stack update (:func:`~enrs.engine.covariance_analysis._split_apply`,
  :func:`~enrs.engine.covariance_analysis._joint_update`) their numpy forms bit for bit, in the
  plain analysis and in the budget's stack of sources.
* Deliberately broken variants (a truth column left out, the time tag ignored, a stale gain, a
  split transition that leaves the diagonal rows unscaled, a stack update without the truth
  measurement noise) fail these checks.
"""

from __future__ import annotations

import numpy as np
import pytest

from enrs.engine import covariance_analysis as ca
from enrs.engine import prepare
from enrs.engine.covariance_analysis import _Analysis, _Jacobian, run_covariance_analysis

SPAN = 600.0  # s of the thesis' 2-hour profile: ~100 epochs of every measurement

#: (configuration, hypothesis of enrs.study.anomaly, delayed-state fix): every measurement option
#: that changes what predict or synthesize compute.
CASES = [
    ("48-ENRS", "baseline", False),  # range, range-rate, DGPS PR, delta-range (two-epoch truth)
    ("48-ENRS", "b_start", False),  # delta-range predicted at the interval's start
    ("48-ENRS", "b_mixed", False),  # mixed truth: INS rate minus measured average
    ("48-ENRS", "c_nwu", False),  # filter velocity frame of both rate measurements
    ("48-ENRS", "e_drift_index", False),  # the drift read from another filter state
    ("48-ENRS", "g_rr_from_ranges", False),  # range noise as truth states (range-rate needs_previous)
    ("48-ENRS", "h_stored_estimate", False),  # stored-estimate prediction, eq. 4.20's H
    ("48-ENRS", "baseline", True),  # the delayed-state delta-range (filter prev_* copies)
    ("22-DGPS-1", "a_shared_noise", True),  # receiver noise as truth states, with the fix
]


def _prep(name: str, hypothesis: str, fixed: bool, span: float = SPAN):
    from enrs.study.anomaly import hypothesis_config
    from enrs.study.problem import build_problem

    return prepare(build_problem(hypothesis_config(name, hypothesis, duration_s=span, fixed=fixed)))


@pytest.fixture(scope="module")
def preps():
    return {case: _prep(*case) for case in CASES}


def _pairs(prep, slot):
    """(sample, channel) of every epoch of ``slot`` after the first minute (delayed models need one)."""
    out = [(ep.k, ch) for j in sorted(prep.schedule) for ep in prep.schedule[j] if ep.slot == slot
           for ch in ep.channels]
    k0 = prep.problem.traj.index_at(60.0)
    return [(k, ch) for k, ch in out if k >= k0]


def _case_id(case) -> str:
    return f"{case[0]}-{case[1]}" + ("-fix" if case[2] else "")


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_predict_many_is_predict_pair_by_pair(preps, case):
    prep = preps[case]
    n_f = prep.n_f
    zf = np.zeros((1, n_f))
    for m, s in enumerate(prep.problem.measurements):
        meas = s.meas
        prev = bool(getattr(meas, "needs_previous", False))
        pairs = _pairs(prep, m)
        ks = np.array([k for k, _ in pairs])
        chs = np.array([c for _, c in pairs])
        X = np.zeros((1, 1, n_f))
        idx = np.zeros(len(ks), np.intp)
        z, H = meas.predict_many(ks, chs, X, idx, *((X, idx) if prev else (None, None)))
        assert z.shape == (len(ks), 1) and H.shape == (len(ks), 1, n_f)
        for e, (k, ch) in enumerate(pairs):
            z1, H1 = meas.predict(int(k), int(ch), zf, zf if prev else None)
            assert np.array_equal(z1, z[e]) and np.array_equal(H1, H[e]), (meas.name, k, ch)


def test_predict_many_is_per_run_and_rejects_a_wrong_stack(preps):
    """Away from the nominal too: runs and pairs of a stack each get predict's numbers."""
    prep = preps[("48-ENRS", "baseline", True)]
    rng = np.random.default_rng(3)
    X = rng.normal(size=(2, 3, prep.n_f)) * np.sqrt(np.diag(prep.P0_filt))
    for m, s in enumerate(prep.problem.measurements):
        pairs = _pairs(prep, m)[:40]
        ks, chs = np.array([k for k, _ in pairs]), np.array([c for _, c in pairs])
        idx = np.arange(len(ks)) % 2
        z, H = s.meas.predict_many(ks, chs, X, idx)
        for e, (k, ch) in enumerate(pairs):
            z1, H1 = s.meas.predict(int(k), int(ch), X[idx[e]])
            np.testing.assert_allclose(z[e], z1, rtol=1e-13, atol=1e-12)
            np.testing.assert_allclose(H[e], H1, rtol=1e-13, atol=1e-15)
    with pytest.raises(ValueError, match="state stack"):
        s.meas.predict_many(ks, chs, X[:, :, :-1], idx)


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_synthesize_columns_hold_the_truth_jacobian(preps, case):
    """Outside synthesize_columns the full central differences are exactly zero, and the Jacobians
    perturbing only those columns are the full ones, bitwise."""
    prep = preps[case]
    sig = np.sqrt(np.clip(np.diag(prep.sqrtP0_truth @ prep.sqrtP0_truth.T), 0.0, None))
    for m, s in enumerate(prep.problem.measurements):
        delayed = bool(getattr(s.meas, "needs_previous", False))
        jac = _Jacobian(prep.n_t, delayed)
        pairs = _pairs(prep, m)[::7]
        ks, chs = [k for k, _ in pairs], [c for _, c in pairs]
        z0, Ht, Hp = jac.many(s.meas, ks, chs, sig, sig if delayed else None)
        for e, (k, ch) in enumerate(pairs):
            r0, rt, rp = jac(s.meas, int(k), int(ch), sig, sig if delayed else None)
            cn, cp = s.meas.synthesize_columns(int(ch))
            out = np.ones(prep.n_t, bool)
            out[cn] = False
            assert not rt[out].any(), (s.meas.name, k, ch)
            assert z0[e] == r0 and np.array_equal(Ht[e], rt), (s.meas.name, k, ch)
            assert (cp is None) == (not delayed)
            if delayed:
                out = np.ones(prep.n_t, bool)
                out[cp] = False
                assert not rp[out].any(), (s.meas.name, k, ch)
                assert np.array_equal(Hp[e], rp), (s.meas.name, k, ch)


def _updates_equal(fast: _Analysis, ref: _Analysis) -> None:
    assert fast.updates.keys() == ref.updates.keys()
    for j, ups in ref.updates.items():
        assert len(fast.updates[j]) == len(ups)
        for a, b in zip(fast.updates[j], ups, strict=True):
            assert (a.slot, a.channel, a.b) == (b.slot, b.channel, b.b), j
            assert np.array_equal(a.nz, b.nz) and np.array_equal(a.a, b.a), j
            assert np.array_equal(a.hz, b.hz) and np.array_equal(a.h, b.h), j
    assert fast.jac_diff == ref.jac_diff and fast.n_exact == ref.n_exact


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_batched_linearization_equals_the_per_update_one(preps, case, monkeypatch):
    prep = preps[case]
    fast = _Analysis(prep, None)
    monkeypatch.setattr(ca, "_BATCHED_LINEARIZATION", False)
    ref = _Analysis(prep, None)
    assert fast.batched_lin and not ref.batched_lin
    _updates_equal(fast, ref)
    assert np.array_equal(fast.N, ref.N)


def _rel_dev(a, b) -> float:
    dev = 0.0
    for k in ("sigma_true", "q_sigma_true", "sigma_filter", "q_sigma_filter", "mean_error", "q_mean_error"):
        x, y = a.arrays[k], b.arrays[k]
        scale = np.abs(y) if "mean" not in k else np.maximum(np.abs(y), a.arrays[k.replace("mean_error",
                                                                                          "sigma_true")])
        dev = max(dev, float(np.max(np.abs(x - y) / np.where(scale > 0, scale, 1.0))))
    return dev


@pytest.fixture(scope="module")
def thesis_runs():
    """48-ENRS (four measurements, reduced filter, the receiver clock's full 9e14 ft^2 P0) and
    22-DGPS-1 across its SV change at 2280 s: the fast analysis, its per-update-linearization
    reference and its numpy-filter-update reference."""
    out = {}
    for name, span in (("48-ENRS", SPAN), ("22-DGPS-1", 2400.0)):
        prep = _prep(name, "baseline", False, span)
        out[name] = prep, run_covariance_analysis(prep)
    return out


@pytest.mark.parametrize("name", ["48-ENRS", "22-DGPS-1"])
def test_fast_analysis_equals_the_per_update_linearization(thesis_runs, name, monkeypatch):
    prep, fast = thesis_runs[name]
    monkeypatch.setattr(ca, "_BATCHED_LINEARIZATION", False)
    ref = run_covariance_analysis(prep)
    assert fast.n_updates == ref.n_updates > 0
    assert _rel_dev(fast, ref) == 0.0  # the same linearization, bitwise, hence the same run


@pytest.mark.parametrize("name", ["48-ENRS", "22-DGPS-1"])
def test_compiled_filter_updates_equal_the_numpy_loop(thesis_runs, name, monkeypatch):
    prep, fast = thesis_runs[name]
    if ca._filter_kernel() is None:
        pytest.skip("no compiled filter kernel (numba missing or ENRS_COMPILED=0)")
    monkeypatch.setattr(ca, "USE_COMPILED", False)
    ref = run_covariance_analysis(prep)
    # Measured 0 (bitwise): the kernel forms P h and h^T u by the same BLAS calls on the same layouts
    # and the rest elementwise in the loop's order. A different summation order would show here: the
    # clock variance's collapse at the first epochs amplifies round-off (7e-8 in 128-NRS).
    assert _rel_dev(fast, ref) < 1e-12


@pytest.fixture(scope="module")
def whole_budgets(thesis_runs):
    """The error budgets of :func:`thesis_runs` with the compiled kernels on the whole joint stack."""
    from enrs.study.budget import error_budget

    saved = ca._COMPACT_STACK
    ca._COMPACT_STACK = False
    try:
        return {name: error_budget(prep) for name, (prep, _) in thesis_runs.items()}
    finally:
        ca._COMPACT_STACK = saved


@pytest.mark.parametrize("name", ["48-ENRS", "22-DGPS-1"])
def test_compiled_split_transition_and_stack_update_equal_their_numpy_forms_bitwise(
        thesis_runs, whole_budgets, name, monkeypatch):
    """The joint covariance, the filter's P and the composites' noise stacks through the compiled
    split transition (their time-varying noise inputs added by the compiled scatter), and the joint
    stack through the compiled rank-2m update of each step: the
    numpy forms' numbers exactly (the same BLAS products on the same layouts, the elementwise
    operations in their order), plain and (48-ENRS, 27 sources) with the budget's sources on the
    whole stack (the kernels' work on each source's support alone: the next test)."""
    from enrs.study.budget import error_budget

    prep, fast = thesis_runs[name]
    if ca._split_kernel() is None or ca._stack_kernel() is None:
        pytest.skip("no compiled kernels (numba missing or ENRS_COMPILED=0)")
    with_budget = name == "48-ENRS"
    monkeypatch.setattr(ca, "_COMPACT_STACK", False)
    budget = whole_budgets[name]
    with monkeypatch.context() as mp:
        mp.setattr(ca, "_split_kernel", lambda: None)
        mp.setattr(ca, "_stack_kernel", lambda: None)
        mp.setattr(ca, "_noise_kernel", lambda: None)
        ref = run_covariance_analysis(prep)
        ref_budget = error_budget(prep) if with_budget else None
    assert _rel_dev(fast, ref) == 0.0
    if with_budget:
        assert len(budget.source_names) > 10
        for k in ("var_budget", "q_var_budget", "sigma_true", "sigma_filter"):
            assert np.array_equal(budget.arrays[k], ref_budget.arrays[k]), k


def _clock_sources(budget) -> np.ndarray:
    """The budget's sources that carry the receiver clock's 9e14 ft^2 P0 (eq. 4.3)."""
    return np.array(["receiver clock" in name and kind == "P0"
                     for name, kind in zip(budget.source_names, budget.source_kinds, strict=True)])


@pytest.mark.parametrize("name", ["48-ENRS", "22-DGPS-1"])
def test_the_budget_on_each_sources_support_is_the_budget_on_the_whole_stack(thesis_runs, whole_budgets,
                                                                              name):
    """The compiled kernels on each source's support (:meth:`_Analysis._stack_supports`) against the
    whole stack: every source's share of every variance to 1e-12 of the total, but for the receiver
    clock's P0, whose collapse at the first epochs amplifies round-off (measured 2e-5 of the total
    variance, 1e-5 of sigma_true; the plain analysis and the budget differ by 1.4e-3 there)."""
    from enrs.study.budget import error_budget

    prep, _ = thesis_runs[name]
    if ca._split_kernel() is None or ca._stack_kernel() is None:
        pytest.skip("no compiled kernels (numba missing or ENRS_COMPILED=0)")
    assert ca._COMPACT_STACK
    compact = error_budget(prep)
    whole = whole_budgets[name]
    clock = _clock_sources(whole)
    assert clock.sum() == 1 and len(clock) > 10
    for key in ("var_budget", "q_var_budget"):
        x, y = compact.arrays[key], whole.arrays[key]
        tot = y.sum(axis=0)
        rel = np.abs(x - y) / np.where(tot > 0, tot, 1.0)[None]
        assert rel[~clock].max() < 1e-12, key
        assert rel[clock].max() < 1e-4, key
    assert np.array_equal(compact.arrays["sigma_filter"], whole.arrays["sigma_filter"])
    st, sw = compact.arrays["sigma_true"], whole.arrays["sigma_true"]
    assert np.max(np.abs(st - sw) / np.where(sw > 0, sw, 1.0)) < 1e-4


@pytest.mark.parametrize("name", ["48-ENRS", "22-DGPS-1"])
def test_each_sources_stack_stays_zero_outside_its_support(thesis_runs, name, monkeypatch):
    """The supports the kernels work on are closed: on the whole stack (numpy forms), every source's
    covariance is exactly zero outside its support at every needed step (22-DGPS-1: across its SV
    change's reset) and not zero on most of it."""
    from enrs.study.budget import error_budget

    prep, _ = thesis_runs[name]
    monkeypatch.setattr(ca, "_COMPACT_STACK", False)
    monkeypatch.setattr(ca, "_split_kernel", lambda: None)
    monkeypatch.setattr(ca, "_stack_kernel", lambda: None)
    seen = {"steps": 0, "filled": []}
    orig = ca._end_of_step

    def checked(an, prep_, j, C, mean, P, record, stack=True):
        if "sup" not in seen:
            seen["sup"] = an._stack_supports(an.initial())
        idx, off = seen["sup"]
        for s in range(C.shape[0]):
            inside = np.zeros(an.n, bool)
            inside[idx[off[s]:off[s + 1]]] = True
            assert not C[s][~inside].any() and not C[s][:, ~inside].any(), (j, s)
            seen["filled"].append(np.count_nonzero(np.diagonal(C[s])[inside]) / inside.sum())
        seen["steps"] += 1
        return orig(an, prep_, j, C, mean, P, record, stack)

    monkeypatch.setattr(ca, "_end_of_step", checked)
    error_budget(prep)
    idx, off = seen["sup"]
    assert seen["steps"] > 100
    assert len(off) > 10 and np.diff(off).max() < 0.6 * (idx.max() + 1)  # the supports are small ...
    assert np.median(seen["filled"]) > 0.8  # ... and not larger than what the sources fill


def _broken_columns(monkeypatch):
    """The pseudorange's truth columns without their last one (the receiver clock bias)."""
    from enrs.models.measurements import DGPSPseudorange, _Measurement

    def fewer(self, ch):
        cols, prev = _Measurement.synthesize_columns(self, ch)
        return cols[:-1], prev

    monkeypatch.setattr(DGPSPseudorange, "synthesize_columns", fewer)


def _broken_time_tag(monkeypatch):
    """The batched delta-range prediction ignores ``time_tag="start"``."""
    from enrs.models.measurements import DGPSDeltaRange, _Measurement

    monkeypatch.setattr(DGPSDeltaRange, "_predict_channel", _Measurement._predict_channel)


def _broken_gain(monkeypatch):
    """The compiled filter updates forget to update P between the updates of a step."""
    orig = ca._filter_kernel()
    if orig is None:
        pytest.skip("no compiled filter kernel")

    def stale(P, hz, h, offs, R, kk):
        P0 = P.copy()
        k = np.empty((kk.shape[0], 1))  # C-ordered as the real call's: no second compiled specialization
        for i in range(len(offs) - 1):
            Q = P0.copy()
            orig(Q, hz[offs[i]:offs[i + 1]], h[offs[i]:offs[i + 1]], offs[i:i + 2] - offs[i], R[i:i + 1], k)
            kk[:, i] = k[:, 0]
            P[:] = Q
    monkeypatch.setattr(ca, "_filter_kernel", lambda: stale)


def _broken_split(monkeypatch):
    """The compiled split transition without the diagonal rows' scaling (phi = 1 there)."""
    orig = ca._split_compiled
    if ca._split_kernel() is None:
        pytest.skip("no compiled split kernel")

    def unscaled(X, TS, ph, sd, cd, sup=None):
        return orig(X, TS, np.ones_like(ph), sd, cd, sup)
    monkeypatch.setattr(ca, "_split_compiled", unscaled)


def _broken_stack(monkeypatch):
    """The compiled stack update without the truth's measurement noise R_t."""
    orig = ca._stack_kernel()
    if orig is None:
        pytest.skip("no compiled stack kernel")

    def noiseless(C, nz, A, AT, F, source, R_t, e_lo, full):
        orig(C, nz, A, AT, F, source, np.zeros_like(R_t), e_lo, full)
    monkeypatch.setattr(ca, "_stack_kernel", lambda: noiseless)


_BROKEN_KERNELS = {"stale_gain": _broken_gain, "split_unscaled": _broken_split,
                   "stack_without_R": _broken_stack}


@pytest.mark.parametrize("broken", ["truth_column", "time_tag", *_BROKEN_KERNELS])
def test_a_broken_fast_path_fails_these_checks(preps, thesis_runs, monkeypatch, broken):
    if broken in _BROKEN_KERNELS:
        prep, fast = thesis_runs["48-ENRS"]
        with monkeypatch.context() as mp:
            _BROKEN_KERNELS[broken](mp)
            bad = run_covariance_analysis(prep)
        assert _rel_dev(bad, fast) > 1e-3
        return
    case = ("48-ENRS", "baseline" if broken == "truth_column" else "b_start", False)
    prep = preps[case]
    ref = _Analysis(prep, None, batched=False)
    with monkeypatch.context() as mp:
        (_broken_columns if broken == "truth_column" else _broken_time_tag)(mp)
        bad = _Analysis(prep, None)
    with pytest.raises(AssertionError):
        _updates_equal(bad, ref)
