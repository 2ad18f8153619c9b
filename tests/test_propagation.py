"""The propagation plan (composite transitions, dense-first state order) against the per-step form."""

from __future__ import annotations

import numpy as np
import pytest

from enrs.engine import prepare
from enrs.engine.kalman import _propagate_cov, _propagate_x
from enrs.study.config import load_config
from enrs.study.problem import build_problem


@pytest.fixture(scope="module", params=["48-ENRS", "128-NRS"])
def prep(request):
    return prepare(build_problem(load_config(request.param).with_overrides(duration=120.0)))


def _start(n, B=2, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((B, n, n))
    P = np.matmul(A, np.swapaxes(A, 1, 2)) / n + np.eye(n)
    return P, rng.standard_normal((B, n))


def _rel(a, b, P):
    d = np.sqrt(np.einsum("bii->bi", P))
    return float((np.abs(a - b) / (d[:, :, None] * d[:, None, :])).max())


def test_composite_propagation_is_the_per_step_propagation(prep):
    plan = prep.plan.prop
    P, x = _start(prep.n_f)
    Ps, xs = P.copy(), x.copy()
    Pp, xp = plan.to_internal(P), x.copy()
    W = np.empty((2, plan.g, prep.n_f))
    SS = np.empty((2, plan.g, plan.g))
    work = np.empty_like(Ps)
    j = 0
    assert np.array_equal(plan.to_states(Pp), P)
    for i, end in enumerate(plan.needed):
        while j < end:
            _propagate_cov(Ps, prep.filt_disc, j, work)
            xs = _propagate_x(xs, prep.filt_disc, j)
            j += 1
        plan.propagate(Pp, xp, i, W, SS)
        assert np.array_equal(Pp, np.swapaxes(Pp, 1, 2))  # exactly symmetric by construction
        assert _rel(plan.to_states(Pp), Ps, Ps) < 1e-12, end
        np.testing.assert_allclose(xp, xs, rtol=1e-11, atol=1e-12 * np.abs(xs).max())
    assert plan.g < prep.n_f and len(plan.needed) < prep.n_steps  # structure and composites are used


def test_a_missing_interval_is_caught(prep):
    """The comparison above can fail: the plan one interval short of the per-step propagation."""
    plan = prep.plan.prop
    i = len(plan.needed) // 2
    P, x = _start(prep.n_f)
    Ps, work = P.copy(), np.empty_like(P)
    for j in range(int(plan.needed[i])):
        _propagate_cov(Ps, prep.filt_disc, j, work)
    Pp = plan.to_internal(P)
    W, SS = np.empty((2, plan.g, prep.n_f)), np.empty((2, plan.g, plan.g))
    for k in range(i):  # intervals 0 .. i-1: interval i left out
        plan.propagate(Pp, x, k, W, SS)
    assert _rel(plan.to_states(Pp), Ps, Ps) > 1e-6


def test_composites_in_chunks_are_the_one_call_bitwise(prep, monkeypatch):
    """The plan's chunked composites (:func:`_composite_chunked`) equal one vectorized call, bitwise.

    On the filter's time-varying INS block (the only block with many distinct intervals), with a
    chunk that does not divide the interval count, so the last chunk is a short one.
    """
    from enrs.engine import kalman

    b = next(b for b in prep.filt_disc if b.varying and not b.diag)
    ends = prep.plan.prop.needed
    starts = np.concatenate([[0], ends[:-1]]).astype(np.intp)
    lengths = ends - starts
    assert len(starts) > 2 * 5 and lengths.max() > 1 and len(starts) % 5

    def phi_at(t):
        return b.phi[t].astype(np.float64, copy=False)

    def q_at(t):
        return b.q[t].astype(np.float64, copy=False)

    whole = kalman._composite(phi_at, q_at, starts, lengths, False, None)
    monkeypatch.setattr(kalman, "_COMPOSITE_CHUNK", 5)
    chunked = kalman._composite_chunked(phi_at, q_at, starts, lengths, None)
    assert np.array_equal(whole[0], chunked[0]) and np.array_equal(whole[1], chunked[1])
    # and the plan built in chunks is the plan built in one call
    plan5 = kalman.PropagationPlan(prep.filt_disc, prep.n_f, ends)
    monkeypatch.setattr(kalman, "_COMPOSITE_CHUNK", 10**9)
    plan1 = kalman.PropagationPlan(prep.filt_disc, prep.n_f, ends)
    for name in ("perm", "phi_S", "phi_D", "q_SS", "q_SD", "q_D", "q_DD", "outer"):
        assert np.array_equal(getattr(plan5, name), getattr(plan1, name)), name
