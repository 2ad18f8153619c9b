"""The fixed-interval smoother (enrs.engine.smoother): exact on linear problems, consistent, never worse.

* On a linear Gaussian problem the smoothed estimate and covariance at every stored time equal
  the batch minimum-variance (least-squares) solution of the whole stacked problem, computed
  here independently from Phi, Qd, P0, the measurement rows and the measurements, with and
  without SV-change resets, and equal the textbook RTS recursion (which needs P(t_j-)^-1).
* A full-order smoother's true sigma (eq. D.2 over the runs) matches its own sigma, and its
  NEES is chi-square.
* The smoothed sigma is at most the filtered sigma at every time, in every run and state, and
  equals it at the final time; the forward filter is untouched by the hook; the numbers do not
  depend on the blocking of the runs or the number of workers.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from test_engine import LinearMeasurement as Linear  # z = h_ch . x, per-run products

from enrs import engine
from enrs.engine import MeasurementSlot, Problem, TunedModel, prepare, stats
from enrs.engine.smoother import (
    SMOOTHED_KEYS,
    ForwardStore,
    backward_pass,
    run_smoothed_monte_carlo,
    store_bytes_per_run,
)
from enrs.models.base import CompositeModel, ConstantModel
from enrs.models.states import State, StateSet


# ---------------------------------------------------------------------------
# A small linear problem (models and a measurement satisfying the contracts)
# ---------------------------------------------------------------------------
class Traj:
    def __init__(self, span=600.0, dt=1.0):
        self.name, self.dt = "stub", dt
        self.t = np.arange(0.0, span + dt / 2, dt)

    def index_at(self, t):
        return int(round((t - self.t[0]) / self.dt))


def _states(label, names):
    return StateSet(label, tuple(State(n, n, "ft", f"test state {n}") for n in names))


def _markov(label="MK", sigma=10.0, tau=100.0, sigma_c=5.0):
    """A first-order Markov state and a random constant."""
    return ConstantModel(_states(label, [f"{label}_m", f"{label}_c"]), np.diag([-1.0 / tau, 0.0]),
                         np.diag([2.0 * sigma**2 / tau, 0.0]), np.diag([sigma**2, sigma_c**2]))


def _clock(label="CLK"):
    """Bias integrating a drift, both driven by white noise (cf. eq. 3.19)."""
    return ConstantModel(_states(label, [f"{label}_b", f"{label}_d"]), np.array([[0.0, 1.0], [0.0, 0.0]]),
                         np.diag([1e-2, 1e-4]), np.diag([1e4, 1.0]))


def _outputs(traj, k, states):
    M = np.zeros((2, len(states)))
    M[0, states.indices(["MK_m", "MK_c"])] = 1.0
    M[1, states.index("CLK_b")] = 1.0 + 1e-3 * k
    return M


def linear_problem(span=600.0, dt=2.0, out=10.0, events=(), reset_block=False, runs_name="lin"):
    """Markov + constant + clock, three scalar rows every 10 s; optional SV-like resets of MK."""
    mk = _markov()
    if reset_block:
        mk = TunedModel(mk, channel_fn=lambda ch: ["MK_m", "MK_c"] if ch == 1 else [], channel_kind="sv")
    truth = CompositeModel(runs_name, (mk, _clock()))
    rows = {0: {"MK_m": 1.0, "CLK_b": 1.0}, 1: {"MK_c": 1.0, "CLK_b": 1.0}, 2: {"MK_m": 1.0, "MK_c": -1.0}}
    m = Linear(truth.states, truth.states, rows)
    return Problem(runs_name, Traj(span), truth, truth, (MeasurementSlot(m, 4.0, 4.0),), dt=dt,
                   output_interval=out, events=events, output_fn=_outputs, output_names=("sum", "clock"))


def _forward_and_smooth(prep, seed, runs, trace=None):
    store = ForwardStore(prep, len(runs))
    fwd = engine.simulate_block(prep, seed, runs, trace=trace, hook=store)
    return fwd, backward_pass(prep, store, fwd)


def _effective_steps(prep):
    """Phi_j, Qd_j of every step with the resets folded in (rows R of Phi zeroed, Qd_RR = P0_RR)."""
    n = prep.n_f
    out = []
    for j in range(1, prep.n_steps + 1):
        Phi, Q = engine.assemble_step(prep.filt_disc, j - 1, n)
        for rs in prep.resets.get(j, ()):
            idx = rs.filt_idx
            Phi[idx, :] = 0.0
            Q[idx, :] = 0.0
            Q[:, idx] = 0.0
            Q[np.ix_(idx, idx)] = rs.filt_P0
        out.append((Phi, Q))
    return out


def _batch_solution(prep, log):
    """Minimum-variance estimate and covariance of x(t_0..t_N) given every measurement (one run).

    The trajectory is X = L [x_0; w_1; ...; w_N] with x_j = Phi_j x_{j-1} + w_j (L block lower
    triangular), so its prior covariance is L blkdiag(P0, Qd_1, ...) L^T; the measurements are
    Z = G X + V. The conditional mean and covariance of X given Z (Gaussian; the batch weighted
    least-squares solution with the prior as a pseudo-measurement) need no inverse of the
    (singular) Qd.
    """
    n, N = prep.n_f, prep.n_steps
    steps = _effective_steps(prep)
    L = np.zeros(((N + 1) * n, (N + 1) * n))
    L[:n, :n] = np.eye(n)
    for j in range(1, N + 1):
        Phi = steps[j - 1][0]
        L[j * n:(j + 1) * n, :j * n] = Phi @ L[(j - 1) * n:j * n, :j * n]
        L[j * n:(j + 1) * n, j * n:(j + 1) * n] = np.eye(n)
    D = np.zeros_like(L)
    D[:n, :n] = prep.P0_filt
    for j in range(1, N + 1):
        D[j * n:(j + 1) * n, j * n:(j + 1) * n] = steps[j - 1][1]
    S = L @ D @ L.T
    G = np.zeros((len(log), (N + 1) * n))
    Z = np.zeros(len(log))
    for u, rec in enumerate(log):
        G[u, rec["step"] * n:(rec["step"] + 1) * n] = rec["H"][0]
        Z[u] = rec["z"][0]
    R = prep.problem.measurements[0].R_filter
    SG = S @ G.T
    W = np.linalg.solve(G @ SG + R * np.eye(len(Z)), np.eye(len(Z)))
    mean = SG @ W @ Z
    cov = S - SG @ W @ SG.T
    return mean.reshape(N + 1, n), np.sqrt(np.clip(np.diagonal(cov), 0, None)).reshape(N + 1, n)


@pytest.mark.parametrize("with_resets", [False, True])
def test_linear_smoother_equals_the_batch_least_squares_solution(with_resets):
    events = ((205.0, 1), (405.0, 1)) if with_resets else ()
    p = linear_problem(span=600.0, events=events, reset_block=with_resets)
    prep = prepare(p)
    assert bool(prep.resets) == with_resets
    log = []
    fwd, sm = _forward_and_smooth(prep, 7, [0], trace=log.append)
    mean, sigma = _batch_solution(prep, log)
    x_s = fwd["truth"][0] + sm["smoothed_error"][0]  # the smoothed estimate itself
    steps = prep.out_steps
    np.testing.assert_allclose(x_s, mean[steps], rtol=1e-7, atol=1e-7 * np.abs(mean).max())
    # (the batch covariance S - S G^T W G S cancels a 1e4 ft^2 clock prior: about 1e-9 of it is lost)
    np.testing.assert_allclose(sm["smoothed_sigma"][0], sigma[steps], rtol=1e-5, atol=1e-9)
    # and it is not the filter: the smoothed estimate differs from the forward one before the end
    assert np.abs(sm["smoothed_error"][0, :-1] - fwd["error"][0, :-1]).max() > 1e-3


def _textbook_rts(prep, log):
    """Kalman filter + the RTS recursion A_j = P(j+) Phi_j^T P(j+1-)^-1 (Rauch, Tung, Striebel 1965)."""
    n, N = prep.n_f, prep.n_steps
    steps = _effective_steps(prep)
    by_step = {}
    for rec in log:
        by_step.setdefault(rec["step"], []).append(rec)
    R = prep.problem.measurements[0].R_filter
    x = np.zeros(n)
    P = prep.P0_filt.copy()
    xp, Pp, xm, Pm = [x.copy()], [P.copy()], [None], [None]
    for j in range(1, N + 1):
        Phi, Q = steps[j - 1]
        x, P = Phi @ x, Phi @ P @ Phi.T + Q
        xm.append(x.copy())
        Pm.append(P.copy())
        for rec in by_step.get(j, []):
            h = rec["H"][0]
            s = h @ P @ h + R
            k = P @ h / s
            x = x + k * (rec["z"][0] - h @ x)
            P = (np.eye(n) - np.outer(k, h)) @ P
        xp.append(x.copy())
        Pp.append(0.5 * (P + P.T))
    xs, Ps = [None] * (N + 1), [None] * (N + 1)
    xs[N], Ps[N] = xp[N], Pp[N]
    for j in range(N - 1, -1, -1):
        A = Pp[j] @ steps[j][0].T @ np.linalg.inv(Pm[j + 1])
        xs[j] = xp[j] + A @ (xs[j + 1] - xm[j + 1])
        Ps[j] = Pp[j] + A @ (Ps[j + 1] - Pm[j + 1]) @ A.T
    return np.array(xs), np.sqrt(np.array([np.diagonal(M) for M in Ps]))


def test_adjoint_form_equals_the_textbook_rts_recursion():
    prep = prepare(linear_problem(span=400.0))
    log = []
    fwd, sm = _forward_and_smooth(prep, 3, [0], trace=log.append)
    xs, sig = _textbook_rts(prep, log)
    steps = prep.out_steps
    np.testing.assert_allclose(fwd["truth"][0] + sm["smoothed_error"][0], xs[steps], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(sm["smoothed_sigma"][0], sig[steps], rtol=1e-6, atol=1e-9)


def test_full_order_smoother_sigma_true_matches_its_own_sigma():
    runs = 200
    mc = run_smoothed_monte_carlo(linear_problem(span=1200.0), runs=runs, seed=11)
    e = mc.smoothed_error[:, 1:]
    s_true = stats.sigma_true(e)
    s_own = stats.mean_sigma_filter(mc.smoothed_sigma[:, 1:])
    lo, hi = stats.sigma_true_ci(s_true, runs, level=0.99)
    inside = (s_own >= lo) & (s_own <= hi)
    assert inside.mean() > 0.9, inside.mean(axis=0)
    ratio = s_true.mean(axis=0) / s_own.mean(axis=0)
    assert np.all(np.abs(ratio - 1) < 0.1), ratio
    q_ratio = stats.sigma_true(mc.smoothed_q_error[:, 1:]).mean(0) / mc.smoothed_q_sigma[:, 1:].mean((0, 1))
    assert np.all(np.abs(q_ratio - 1) < 0.1), q_ratio
    n = e.shape[2]
    nees = mc.smoothed_nees[:, 1:].mean(axis=0)
    assert abs(nees.mean() / n - 1) < 0.05
    # The smoother is better than the filter in this problem (not merely equal).
    assert np.all(s_own.mean(0) < 0.9 * stats.mean_sigma_filter(mc.sigma_filter[:, 1:]).mean(0))


def _assert_never_worse(mc):
    fs, ss = mc.sigma_filter, mc.smoothed_sigma
    assert np.all(ss <= fs * (1 + 1e-9) + 1e-12)
    np.testing.assert_allclose(ss[:, -1], fs[:, -1], rtol=1e-9, atol=1e-12)  # final time: the filter
    np.testing.assert_allclose(mc.smoothed_error[:, -1], mc.error[:, -1], rtol=1e-9, atol=1e-9)
    assert np.all(mc.smoothed_q_sigma <= mc.q_sigma_filter * (1 + 1e-9) + 1e-12)


def test_smoothed_sigma_never_exceeds_the_filtered_sigma():
    mc = run_smoothed_monte_carlo(linear_problem(span=600.0, events=((205.0, 1),), reset_block=True),
                                  runs=5, seed=2)
    _assert_never_worse(mc)


def test_smoother_on_a_thesis_configuration_is_never_worse_and_leaves_the_filter_alone():
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    cfg = load_config("48-ENRS-P").with_overrides(duration=300.0)
    prep = prepare(build_problem(cfg))
    plain = engine.run_monte_carlo(prep, runs=2, seed=1991)
    mc = run_smoothed_monte_carlo(prep, runs=2, seed=1991)
    for k in plain.arrays:  # the hook does not change the forward filter by one bit
        assert np.array_equal(plain.arrays[k], mc.arrays[k], equal_nan=True), k
    _assert_never_worse(mc)
    assert np.all(np.isfinite(mc.smoothed_error)) and np.all(np.isfinite(mc.smoothed_nees))
    # position, early in the flight, is much better smoothed than filtered
    i = int(np.searchsorted(mc.times, 60.0))
    assert np.all(mc.smoothed_q_sigma[:, i, :3] < 0.8 * mc.q_sigma_filter[:, i, :3])


def _full_h(store, u, perm):
    """The update's H row in the state order (the store keeps the internal order)."""
    H = np.zeros((store.B, len(perm)))
    H[:, perm[store.nz[u]]] = store.h[u]
    return H


@pytest.mark.parametrize("name", ["48-ENRS-P", "22-DGPS-1"])  # sparse pseudoranges; delta-ranges
def test_the_store_keeps_the_gain_the_forward_update_applied(name):
    """The store of the update's fast path holds, to the bit, the rows, residuals, variances and
    gains of the traced (generic) path; each gain is the one the update applied
    (x+ = x- + k r, to the bit) and equals P(-) h / (h^T P(-) h + R) to round-off."""
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    prep = prepare(build_problem(load_config(name).with_overrides(duration=240.0)))
    perm, iperm = prep.plan.prop.perm, prep.plan.prop.iperm
    fast = ForwardStore(prep, 2)
    engine.simulate_block(prep, 1991, [0, 1], hook=fast)
    ref = ForwardStore(prep, 2)
    infos = []
    engine.simulate_block(prep, 1991, [0, 1], trace=infos.append, hook=ref)
    assert len(fast.k) == len(ref.k) == len(infos) > 100
    assert fast.steps == ref.steps == [info["step"] for info in infos]
    for u, info in enumerate(infos):
        assert np.array_equal(_full_h(fast, u, perm), _full_h(ref, u, perm))
        assert np.array_equal(_full_h(ref, u, perm), info["H"])
        for field in ("r", "s", "k"):
            assert np.array_equal(getattr(fast, field)[u], getattr(ref, field)[u]), field
        k, r = np.take(ref.k[u], iperm, axis=1), ref.r[u]
        assert np.array_equal(info["x_post"], info["x_prior"] + k * r[:, None])
        slot = prep.problem.measurements[info["slot"]]
        Ph = np.einsum("bji,bj->bi", info["P_prior"], info["H"])  # (h^T P)^T, as the update forms it
        s = np.einsum("bi,bi->b", info["H"], Ph) + slot.R_filter
        np.testing.assert_allclose(ref.s[u], s, rtol=1e-11)
        # within a dot product's round-off, |P| |h| eps (the clock's 1e11 ft^2 cancels in P h)
        bound = 1e-12 * np.einsum("bji,bj->bi", np.abs(info["P_prior"]), np.abs(info["H"])) / s[:, None]
        assert np.all(np.abs(k - Ph / s[:, None]) <= bound + 1e-300)


def test_the_compiled_backward_update_equals_the_numpy_form():
    """The backward pass' compiled update against :func:`_back_update` on a thesis problem's
    store: the same formula, equal to round-off (the sums run in another order than BLAS's)."""
    from enrs.engine import smoother
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    assert smoother.back_update_kernel() is not None
    prep = prepare(build_problem(load_config("48-ENRS-P").with_overrides(duration=240.0)))
    store = ForwardStore(prep, 2)
    fwd = engine.simulate_block(prep, 1991, [0, 1], hook=store)
    compiled = backward_pass(prep, store, fwd)
    try:
        smoother._KERNELS["back"] = None
        reference = backward_pass(prep, store, fwd)
    finally:
        smoother._KERNELS.pop("back")
    # The output quantities and the NEES everywhere. The states where the filter's own sigma is
    # below 1e4 (ft, ft/s, rad): where it is larger (the receiver clock's first seconds, 3e7 ft),
    # P_s = P - P Lambda P cancels catastrophically in either form.
    for key in ("smoothed_q_error", "smoothed_q_sigma", "smoothed_nees"):
        a, b = compiled[key], reference[key]
        scale = np.abs(b).max(axis=(0, 1), keepdims=True) if b.ndim == 3 else np.abs(b).max()
        assert np.all(np.abs(a - b) <= 1e-9 * scale), key
    tame = fwd["sigma_filter"] < 1e4
    assert tame.mean() > 0.99
    for key in ("smoothed_error", "smoothed_sigma"):
        a, b = compiled[key], reference[key]
        scale = np.abs(b).max(axis=(0, 1), keepdims=True)
        assert np.all((np.abs(a - b) <= 1e-9 * scale) | ~tame), key
    assert not all(np.array_equal(compiled[k], reference[k]) for k in SMOOTHED_KEYS)  # two paths ran


def test_blocks_and_workers_do_not_change_the_numbers():
    prep = prepare(linear_problem(span=400.0, events=((205.0, 1),), reset_block=True))
    a = run_smoothed_monte_carlo(prep, runs=5, seed=4)
    b = run_smoothed_monte_carlo(prep, runs=5, seed=4, block_runs=2, workers=2)
    one = run_smoothed_monte_carlo(prep, runs=1, seed=4, run_ids=[3])
    assert a.info["smoother"]["block_runs"] == 5 and b.info["smoother"]["block_runs"] == 2
    for k in SMOOTHED_KEYS:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
        assert np.array_equal(a.arrays[k][3:4], one.arrays[k], equal_nan=True), k


def test_memory_is_bounded_by_the_block_not_the_runs():
    prep = prepare(linear_problem(span=600.0))
    per_run = store_bytes_per_run(prep)
    # once untraced first: a process's first run loads the compiled kernels and lazy imports,
    # whose allocations would count as the block's (this test first in a worker failed so)
    run_smoothed_monte_carlo(prep, runs=1, seed=1)
    peaks = {}
    for block in (1, 8):
        tracemalloc.start()
        run_smoothed_monte_carlo(prep, runs=8, seed=1, block_runs=block)
        peaks[block] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    # the store itself is what the estimate says, and blocking of 1 holds one run's worth
    mc = run_smoothed_monte_carlo(prep, runs=8, seed=1, block_runs=1)
    assert 0.5 * per_run < mc.info["smoother"]["peak_store_bytes"] <= per_run
    assert peaks[1] < peaks[8]


def test_the_backward_step_is_the_composite_transition_and_keeps_lambda_exactly_symmetric():
    """``_back_propagate`` over a forward interval equals Phi_c^T Lambda Phi_c with Phi_c the product
    of the interval's step transitions (dense, assembled here), and a symmetric Lambda stays
    exactly symmetric through it and through the compiled backward update."""
    from enrs.engine import smoother
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    prep = prepare(build_problem(load_config("48-ENRS-P").with_overrides(duration=240.0)))
    prop = prep.plan.prop
    perm, n = prop.perm, prep.n_f
    assert 0 < prop.g < prop.c < n  # dense rows, diagonal rows feeding them, and the rest
    rng = np.random.default_rng(5)
    X = rng.standard_normal((2, n, n))
    Lam0 = X @ np.swapaxes(X, 1, 2)
    lam0 = rng.standard_normal((2, n))
    lengths = np.diff(np.concatenate([[0], prop.needed]))
    i = int(np.flatnonzero(lengths > 1)[0])  # an interval of several steps
    start = int(prop.needed[i] - lengths[i])
    Phi = np.eye(n)
    for t in range(start, int(prop.needed[i])):
        Phi = engine.assemble_step(prep.filt_disc, t, n)[0] @ Phi
    Phi = Phi[np.ix_(perm, perm)]
    lam, Lam = lam0.copy(), Lam0.copy()
    smoother._back_propagate(lam, Lam, prop, i)
    want = np.swapaxes(Phi, 0, 1)[None] @ Lam0 @ Phi[None]
    assert np.abs(Lam - want).max() <= 1e-12 * np.abs(want).max()
    assert np.abs(lam - lam0 @ Phi).max() <= 1e-12 * np.abs(lam0 @ Phi).max()
    assert np.array_equal(Lam, np.swapaxes(Lam, 1, 2))
    store = ForwardStore(prep, 2)
    engine.simulate_block(prep, 1991, [0, 1], hook=store)
    u = int(np.argmax([len(nz) for nz in store.nz]))  # the update with the most columns
    assert len(store.nz[u]) > 1
    smoother.back_update_kernel()(lam, Lam, store.nz[u], store.h[u], store.r[u], store.s[u], store.k[u],
                                  np.empty(n), np.zeros(n, dtype=np.bool_))
    assert np.array_equal(Lam, np.swapaxes(Lam, 1, 2))
    ref_lam, ref_Lam = lam0.copy(), Lam0.copy()
    smoother._back_update(ref_lam, ref_Lam, store.nz[u], store.h[u], store.r[u], store.s[u], store.k[u])
    assert np.array_equal(ref_Lam, np.swapaxes(ref_Lam, 1, 2))


def test_a_thesis_configurations_smoothed_runs_do_not_depend_on_the_block_or_the_workers():
    """The promise of the module docstring on 48-ENRS-P (its structured backward step, the
    compiled update, the internal order): run 2 alone, in a block of three, and on two workers."""
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    prep = prepare(build_problem(load_config("48-ENRS-P").with_overrides(duration=300.0)))
    a = run_smoothed_monte_carlo(prep, runs=3, seed=1991)
    b = run_smoothed_monte_carlo(prep, runs=3, seed=1991, block_runs=2, workers=2)
    one = run_smoothed_monte_carlo(prep, runs=1, seed=1991, run_ids=[2])
    assert a.info["smoother"]["block_runs"] == 3
    for k in SMOOTHED_KEYS:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
        assert np.array_equal(a.arrays[k][2:3], one.arrays[k], equal_nan=True), k
