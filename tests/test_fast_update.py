"""The compiled fast paths (issue 12) against the numpy reference they replace, on thesis configurations.

Three kernels: the measurement evaluation of ``predict_sparse`` (h and H in one call per
channel), the NEES by Cholesky (with the asymmetry) and, through both, a whole Monte Carlo.
Each comparison is to round-off, and each is shown to catch a deliberately broken variant.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from enrs.engine import kalman, prepare, run_monte_carlo
from enrs.models import measurements
from enrs.study.config import load_config
from enrs.study.problem import build_problem

pytestmark = pytest.mark.xdist_group("fast_update")

#: Thesis configurations, shortened (s): every measurement kind, several epochs each.
CASES = {"48-ENRS": 300.0, "22-DGPS-1": 300.0}
#: The compiled NEES kernel, held before any test swaps it out.
NEES_KERNEL = kalman.nees_kernel()


@pytest.fixture(scope="module", params=list(CASES))
def prep(request):
    cfg = load_config(request.param).with_overrides(duration=CASES[request.param])
    return prepare(build_problem(cfg))


def _epochs(prep, slot, limit=60):
    return [(u.ep.k, ch) for j in sorted(prep.plan.updates) for u in prep.plan.updates[j]
            if u.ep.slot == slot for ch in u.channels][:limit]


def _predict_both(meas, k, ch, x, monkeypatch):
    monkeypatch.setattr(measurements, "USE_COMPILED", True)
    fast = meas.predict_sparse(k, ch, x, x)
    monkeypatch.setattr(measurements, "USE_COMPILED", False)
    ref = meas.predict_sparse(k, ch, x, x)
    return fast, ref


def _assert_predict_close(fast, ref):
    (z1, c1, H1), (z0, c0, H0) = fast, ref
    assert np.array_equal(c1, c0)
    # h is a difference of ~1e7-ft ranges (or their rates): round-off of the geometry's size
    np.testing.assert_allclose(z1, z0, rtol=0, atol=1e-9 * (1.0 + np.abs(z0).max()))
    np.testing.assert_allclose(H1, H0, rtol=0, atol=1e-13 * np.abs(H0).max())


def _compiled_calls(monkeypatch, perturb=None):
    """Count (and optionally corrupt) the compiled evaluation's calls."""
    kernel = measurements._eval_kernel()
    calls = []

    def counted(*a):
        calls.append(1)
        kernel(*a)
        if perturb is not None:
            perturb(a)

    monkeypatch.setitem(measurements._EVAL, "kernel", counted)
    return calls


def test_compiled_measurement_evaluation_equals_numpy_at_real_epochs(prep, monkeypatch):
    """h and H of every measurement at its real epochs, at filter states of realistic size."""
    calls = _compiled_calls(monkeypatch)
    rng = np.random.default_rng(12)
    for m, slot in enumerate(prep.problem.measurements):
        x = rng.standard_normal((4, prep.n_f)) * 30.0
        pairs = _epochs(prep, m)
        assert pairs, slot.meas.name
        for k, ch in pairs:
            _assert_predict_close(*_predict_both(slot.meas, k, ch, x, monkeypatch))
    assert len(calls) == sum(len(_epochs(prep, m)) for m in range(len(prep.problem.measurements)))


def test_measurement_comparison_catches_a_broken_jacobian(prep, monkeypatch):
    """A kernel whose H is off by 1e-9 relative fails the check above."""

    def perturb(a):
        a[-1][...] *= 1.0 + 1e-9

    _compiled_calls(monkeypatch, perturb)
    slot = prep.problem.measurements[0]
    k, ch = _epochs(prep, 0)[0]
    x = np.random.default_rng(1).standard_normal((3, prep.n_f)) * 30.0
    with pytest.raises(AssertionError):
        _assert_predict_close(*_predict_both(slot.meas, k, ch, x, monkeypatch))


def _random_P(rng, B, n):
    A = rng.standard_normal((B, n, n))
    scale = np.logspace(-4, 5, n)  # state variances over nine decades, as ft and rad mix
    P = (A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(n)) * np.sqrt(scale)[:, None] * np.sqrt(scale)[None, :]
    return 0.5 * (P + np.swapaxes(P, 1, 2)), rng.standard_normal((B, n)) * np.sqrt(scale)


def test_compiled_nees_equals_the_solve_per_run_and_shared():
    rng = np.random.default_rng(7)
    B, n = 6, 20
    P, e = _random_P(rng, B, n)
    P[1, 4, :] = P[1, :, 4] = 0.0  # a state the filter holds exactly, in one run only
    P[2] = np.outer(e[2], e[2])  # singular: Cholesky breaks down, the solve decides
    P[3, 0, 0] = np.nan  # a diverged run
    P[4, 2, 3] += 1e-3  # asymmetric by 1e-3
    for Pi in (P, P[:1].copy()):  # per run, and one P shared by every run
        fast, asym_fast = kalman.nees(Pi, e, compiled=True)
        ref, asym_ref = kalman.nees(Pi, e, compiled=False)
        assert np.array_equal(np.isnan(fast), np.isnan(ref))
        np.testing.assert_allclose(fast, ref, rtol=1e-11)
        assert np.array_equal(asym_fast, asym_ref, equal_nan=True)
    # every run as it would be alone (the per-run rule of tests/test_determinism.py)
    alone = [kalman.nees(P[b:b + 1], e[b:b + 1], compiled=True)[0][0] for b in range(B)]
    assert np.array_equal(kalman.nees(P, e, compiled=True)[0], np.array(alone), equal_nan=True)


def test_nees_comparison_catches_a_broken_kernel(monkeypatch):
    """A NEES over one state too few (the last one dropped) differs from the solve."""
    rng = np.random.default_rng(8)
    P, e = _random_P(rng, 3, 12)
    kern = kalman.nees_kernel()

    def broken(P_, e_, *rest):
        return kern(np.ascontiguousarray(P_[:, :-1, :-1]), np.ascontiguousarray(e_[:, :-1]), *rest)

    monkeypatch.setitem(kalman._KERNEL, "nees", broken)
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(kalman.nees(P, e, compiled=True)[0], kalman.nees(P, e, compiled=False)[0],
                                   rtol=1e-11)


def _monte_carlo(prep, fast: bool, monkeypatch):
    monkeypatch.setattr(measurements, "USE_COMPILED", fast)
    monkeypatch.setitem(kalman._KERNEL, "nees", NEES_KERNEL if fast else None)
    return run_monte_carlo(prep, runs=3, seed=1991)


def _assert_monte_carlo_close(a, b):
    np.testing.assert_allclose(b.sigma_filter, a.sigma_filter, rtol=1e-10, atol=0)
    np.testing.assert_allclose(b.q_sigma_filter, a.q_sigma_filter, rtol=1e-10, atol=0)
    sig = np.where(a.sigma_filter > 0, a.sigma_filter, 1.0)
    assert np.max(np.abs(b.error - a.error) / sig) < 1e-9
    np.testing.assert_allclose(b.nees, a.nees, rtol=1e-8)  # Cholesky vs LU: 1e-10 seen on 22-DGPS-1
    assert np.array_equal(b.truth, a.truth)


def test_fast_monte_carlo_equals_the_numpy_reference(prep, monkeypatch):
    """The whole Monte Carlo with the compiled evaluation and NEES, against numpy's (same update kernel)."""
    calls = _compiled_calls(monkeypatch)
    ref = _monte_carlo(prep, False, monkeypatch)
    assert not calls
    fast = _monte_carlo(prep, True, monkeypatch)
    assert calls  # the fast path really ran
    _assert_monte_carlo_close(ref, fast)


def test_monte_carlo_comparison_catches_h_evaluated_off_by_round_off_squared(prep, monkeypatch):
    """H off by 1e-8 relative, far below any modelling effect, already fails the comparison."""
    ref = _monte_carlo(prep, False, monkeypatch)

    def perturb(a):
        a[-1][...] *= 1.0 + 1e-8

    _compiled_calls(monkeypatch, perturb)
    broken = _monte_carlo(prep, True, monkeypatch)
    with pytest.raises(AssertionError):
        _assert_monte_carlo_close(ref, broken)


def test_enrs_compiled_0_turns_every_kernel_off():
    env = dict(os.environ, ENRS_COMPILED="0")
    code = ("from enrs.engine import kalman; from enrs.models import measurements; "
            "print(kalman.USE_COMPILED, measurements.USE_COMPILED)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
