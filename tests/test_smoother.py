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


@pytest.mark.parametrize("name", ["48-ENRS-P", "22-DGPS-1"])  # sparse pseudoranges; delta-ranges
def test_the_store_reads_the_internal_p_as_a_state_ordered_copy_would(name):
    """The hook on the update's fast path, gathering from the internal P, stores the gains a
    state-ordered copy of P gives (the trace path's ``P_prior``), to the bit."""
    from enrs.study.config import load_config
    from enrs.study.problem import build_problem

    prep = prepare(build_problem(load_config(name).with_overrides(duration=240.0)))
    fast = ForwardStore(prep, 2)
    engine.simulate_block(prep, 1991, [0, 1], hook=fast)
    ref = ForwardStore(prep, 2)

    def copy_of_p(info):  # the update's prior P as a new array in the state order
        slot = prep.problem.measurements[info["slot"]]
        H = info["H"]
        r = (np.asarray(info["z"], H.dtype) - np.asarray(info["z_hat"], H.dtype)).astype(H.dtype)
        ref.scalar_update(info["step"], H, r, slot.R_filter, info["P_prior"])

    engine.simulate_block(prep, 1991, [0, 1], trace=copy_of_p)
    assert len(fast.k) == len(ref.k) > 100
    assert fast.steps == ref.steps
    for field in ("nz", "h", "r", "s", "k"):
        for a, b in zip(getattr(fast, field), getattr(ref, field), strict=True):
            assert np.array_equal(a, b), field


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
