"""The compiled NEES kernel: against numpy's solve, and bit for bit against the kernel it replaced.

The replaced kernel (``np.linalg.cholesky`` on a full correlation matrix allocated per run) is kept
here as source, compiled by numba in the test, as the reference: the current one calls the same
LAPACK dpotrf directly on the lower triangle of one work array, which must give the same factor,
hence the same NEES, to the last bit, on covariances of a real Monte Carlo.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from enrs import engine
from enrs.engine import kalman, simulate
from enrs.study import config, problem

numba = pytest.importorskip("numba")

#: The NEES kernel before the direct dpotrf (enrs/engine/kalman.py, verbatim apart from the name).
OLD_SOURCE = textwrap.dedent('''
def old_nees_kernel(P, e, out, asym, d, y, keep):
    B = e.shape[0]
    n = P.shape[1]
    shared = P.shape[0] == 1
    failed = 0
    ok = True
    m = 0
    L = np.empty((0, 0))
    for b in range(B):
        if b == 0 or not shared:
            Pb = P[0] if shared else P[b]
            a = 0.0
            for i in range(n):
                for j in range(i + 1):  # with the diagonal: a NaN there makes numpy's max NaN too
                    t = abs(Pb[i, j] - Pb[j, i])
                    if t > a or t != t:  # a NaN stays (as numpy's max)
                        a = t
            asym[0 if shared else b] = a
            m = 0
            for i in range(n):
                if Pb[i, i] > 0:
                    keep[m] = i
                    d[m] = math.sqrt(Pb[i, i])
                    m += 1
            C = np.empty((m, m))
            for i in range(m):
                Pi = Pb[keep[i]]
                di = d[i]
                for j in range(m):
                    C[i, j] = Pi[keep[j]] / di / d[j]
            ok = a == 0.0  # potrf reads one triangle: an asymmetric P (never recorded) goes to the solve
            if ok:
                try:
                    L = np.linalg.cholesky(C)  # LAPACK's potrf (a hand-written loop was slower)
                except Exception:  # not positive definite (or not finite)
                    ok = False
        if not ok:
            out[b] = np.inf
            failed += 1
            continue
        acc = 0.0
        for i in range(m):  # L v = e / d; NEES = |v|^2
            t = e[b, keep[i]] / d[i]
            Li = L[i]
            for k in range(i):
                t -= Li[k] * y[k]
            y[i] = t / Li[i]
            acc += y[i] * y[i]
        out[b] = acc
    return failed
''')


def _compile(source: str, name: str):
    ns = {"np": np, "math": math}
    exec(compile(source, f"<{name}>", "exec"), ns)
    return numba.njit(cache=False, fastmath=False, nogil=True)(ns[name])


@pytest.fixture(scope="module")
def old_kernel():
    return _compile(OLD_SOURCE, "old_nees_kernel")


def _call(kern, P, e, work: bool = True):
    """(out, asym, #failed) of a raw kernel call, as :func:`enrs.engine.kalman.nees` makes it."""
    B, n = e.shape
    out, asym = np.empty(B), np.empty(P.shape[0])
    args = [P, e, out, asym, np.empty(n), np.empty(n), np.empty(n, dtype=np.intp)]
    if work:
        args.append(np.full(n * n, np.nan))  # the upper triangle must never be read
    failed = kern(*args)
    return out, asym, failed


def _spd(rng, B, n, zero=()):
    """B random SPD matrices, variances spread over 6 decades, exactly symmetric; ``zero``: states held."""
    A = rng.standard_normal((B, n, n))
    P = A @ np.swapaxes(A, 1, 2) + n * np.eye(n)
    s = 10.0 ** rng.uniform(-3, 3, (B, n))
    P = P * s[:, :, None] * s[:, None, :]
    P = np.triu(P) + np.swapaxes(np.triu(P, 1), 1, 2)
    for z in zero:
        P[:, z, :] = 0.0
        P[:, :, z] = 0.0
    return np.ascontiguousarray(P)


def _reference(P, e):
    """numpy's :func:`enrs.engine.kalman._nees`, run by run on its own P (shared or not)."""
    B = e.shape[0]
    out = np.empty(B)
    for b in range(B):
        Pb = P[b if P.shape[0] == B else 0][None]
        out[b] = kalman._nees(Pb, np.diagonal(Pb, axis1=1, axis2=2), e[b:b + 1])[0]
    return out


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("zero", [(), (0, 7, 19)])
def test_kernel_equals_the_numpy_solve(shared, zero):
    rng = np.random.default_rng(48 + len(zero) + shared)
    B, n = 4, 24
    P = _spd(rng, 1 if shared else B, n, zero)
    e = rng.standard_normal((B, n)) * np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    ref = _reference(P, e)
    assert np.all(np.isfinite(ref)) and np.all(ref > 0)
    out, asym, failed = _call(kalman.nees_kernel(), P, e)
    assert failed == 0 and np.all(asym == 0.0)
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=0)
    got, asym2 = kalman.nees(P, e, compiled=True)
    assert np.array_equal(got, out) and np.all(asym2 == 0.0)


def test_kernel_per_run_zero_variance_states():
    """Runs that disagree on the states held: each over its own, as numpy's path does."""
    rng = np.random.default_rng(5)
    P = np.concatenate([_spd(rng, 1, 16), _spd(rng, 1, 16, (3,)), _spd(rng, 1, 16, (0, 15))])
    e = rng.standard_normal((3, 16))
    np.testing.assert_allclose(kalman.nees(P, e, compiled=True)[0], _reference(P, e), rtol=1e-12, atol=0)


def test_not_positive_definite_goes_to_the_solve():
    rng = np.random.default_rng(6)
    P = _spd(rng, 3, 10)
    P[1, 3, 6] = P[1, 6, 3] = 1.5 * math.sqrt(P[1, 3, 3] * P[1, 6, 6])  # a correlation of 1.5
    assert np.all(np.diagonal(P[1]) > 0)
    e = rng.standard_normal((3, 10))
    out, asym, failed = _call(kalman.nees_kernel(), P, e)
    assert failed == 1 and np.isinf(out[1]) and np.all(np.isfinite(out[[0, 2]]))
    got = kalman.nees(P, e, compiled=True)[0]
    assert got[1] == _reference(P[1:2], e[1:2])[0]
    np.testing.assert_allclose(got, _reference(P, e), rtol=1e-12, atol=0)


@pytest.mark.parametrize("bad", ["asymmetric", "nan", "inf"])
def test_asymmetric_or_not_finite_is_marked(old_kernel, bad):
    rng = np.random.default_rng(7)
    P = _spd(rng, 2, 8)
    e = rng.standard_normal((2, 8))
    if bad == "asymmetric":
        P[0, 5, 2] *= 1.0 + 1e-15
    else:
        P[0, 5, 2] = P[0, 2, 5] = np.nan if bad == "nan" else np.inf
    out, asym, failed = _call(kalman.nees_kernel(), P, e)
    assert failed == 1 and np.isinf(out[0]) and np.isfinite(out[1])
    o_out, o_asym, _ = _call(old_kernel, P, e, work=False)
    assert np.array_equal(out, o_out) and np.array_equal(asym, o_asym, equal_nan=True)
    assert (asym[0] > 0) if bad == "asymmetric" else np.isnan(asym[0])


@pytest.mark.parametrize("zero", [(), (2, 30)])
def test_bitwise_old_kernel_random(old_kernel, zero):
    rng = np.random.default_rng(91)
    for B, n in [(5, 128), (3, 48), (1, 1)]:
        P = _spd(rng, B, n, [z for z in zero if z < n])
        e = rng.standard_normal((B, n))
        new, old = _call(kalman.nees_kernel(), P, e), _call(old_kernel, P, e, work=False)
        assert new[2] == old[2] == 0
        assert np.array_equal(new[0], old[0]) and np.array_equal(new[1], old[1])


# ---------------------------------------------------------------------------
# Covariances of a real Monte Carlo: 48-ENRS-P, 2 runs, 10 min
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def captured(old_kernel):
    """The Monte Carlo's NEES with the old kernel and the new, and every (P, e) handed to nees."""
    cfg = config.load_config("48-ENRS-P").with_overrides(runs=2, duration=600.0)
    prep = engine.prepare(problem.build_problem(cfg))
    mp = pytest.MonkeyPatch()
    calls = []

    def capture(P, e, compiled=None):
        calls.append((P.copy(), e.copy()))
        return kalman.nees(P, e, compiled)

    try:
        mp.setattr(simulate, "nees", capture)
        new = engine.run_monte_carlo(prep, runs=2, seed=cfg.seed)
        mp.undo()
        mp.setitem(kalman._KERNEL, "nees", lambda P, e, out, asym, d, y, keep, W: old_kernel(
            P, e, out, asym, d, y, keep))
        old = engine.run_monte_carlo(prep, runs=2, seed=cfg.seed)
    finally:
        mp.undo()
    return new, old, calls


def test_bitwise_old_kernel_on_monte_carlo_covariances(captured, old_kernel):
    _, _, calls = captured
    assert len(calls) > 20
    # both paths of the kernel: a shared P and per-run P's, every state and some held (zero variance)
    assert {P.shape for P, _ in calls} == {(1, 48, 48), (2, 48, 48)}
    kept = {int(np.count_nonzero(v > 0)) for P, _ in calls for v in np.diagonal(P, axis1=1, axis2=2)}
    assert 48 in kept and min(kept) < 48
    for P, e in calls:
        new, old = _call(kalman.nees_kernel(), P, e), _call(old_kernel, P, e, work=False)
        assert new[2] == old[2]
        assert np.array_equal(new[0], old[0]) and np.array_equal(new[1], old[1])


def test_bitwise_monte_carlo_nees(captured):
    new, old, _ = captured
    assert new.nees.shape == old.nees.shape and new.nees.size > 20 and np.all(np.isfinite(old.nees))
    assert np.array_equal(new.nees, old.nees)
    assert np.array_equal(new.asymmetry, old.asymmetry)


def test_bitwise_comparison_catches_reciprocal_scaling(captured):
    """Multiplying by 1/d instead of dividing (round-off apart) already fails the bitwise comparison."""
    _, _, calls = captured
    recip = _compile(OLD_SOURCE.replace("Pi[keep[j]] / di / d[j]", "Pi[keep[j]] * (1.0 / di) * (1.0 / d[j])"),
                     "old_nees_kernel")
    differ = 0
    for P, e in calls:
        new, alt = _call(kalman.nees_kernel(), P, e), _call(recip, P, e, work=False)
        np.testing.assert_allclose(alt[0], new[0], rtol=1e-9)
        differ += int(not np.array_equal(new[0], alt[0]))
    assert differ > 0
