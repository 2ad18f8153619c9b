"""Bitwise determinism: a run's numbers do not depend on the batch it is simulated in (issue 11, item 1).

Before the fix, 22-DGPS-P with 4 runs gave latitude errors differing in the 8th digit between
``workers=4`` and ``workers=1``: the measurement Jacobians were 2-D matrix products over the
runs, whose BLAS rounding depends on the number of rows, and P was laid out with the run axis
innermost, so the per-run strides (and BLAS's code path) changed with the batch size; the
3e7-ft clock prior amplified the last-bit differences. Every comparison here is bitwise
(``np.array_equal``), on thesis configurations: 22-DGPS-P (pseudorange only) and 48-ENRS
(range, range-rate, pseudorange and the two-epoch delta-range).
"""

from __future__ import annotations

import numpy as np
import pytest

from enrs.engine import joseph_scalar_update, montecarlo, prepare, run_monte_carlo
from enrs.engine.kalman import _nees
from enrs.study.config import load_config
from enrs.study.problem import build_problem

pytestmark = pytest.mark.xdist_group("determinism")

SEED = 1991
RUNS = 5  # blocks of 3+2, 2+2+1, 2+1+1+1 runs over 2, 3, 4 workers (with blocks of one run allowed)
#: Thesis configurations, shortened (s): long enough for several epochs of every measurement.
CASES = {"22-DGPS-P": 300.0, "48-ENRS": 120.0}


def _assert_same(a: dict, b: dict, rows=slice(None), what: str = "") -> None:
    for key in a:
        assert np.array_equal(a[key][rows], b[key], equal_nan=True), f"{what}: {key} differs"


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    """(Prepared, reference result over RUNS runs in one block); prepared once per configuration."""
    name = request.param
    cfg = load_config(name).with_overrides(duration=CASES[name])
    prep = prepare(build_problem(cfg, check_psd=True))
    return prep, run_monte_carlo(prep, runs=RUNS, seed=SEED, workers=1)


def test_cases_exercise_every_measurement_kind(case):
    prep, ref = case
    names = [s.meas.name for s in prep.problem.measurements]
    updates = {n: 0 for n in names}
    for epochs in prep.schedule.values():
        for ep in epochs:
            updates[names[ep.slot]] += len(ep.channels)
    assert all(n >= 8 for n in updates.values()), updates
    if prep.problem.name == "48-ENRS":
        assert set(names) == {"rrs_range", "rrs_range_rate", "dgps_pseudorange", "dgps_delta_range"}
    # the recorded arrays are the real thing: finite, P checked, errors not all zero
    assert np.isfinite(ref.min_eig).all() and np.abs(ref.error[:, -1]).max() > 0


@pytest.mark.parametrize("workers", [2, 3, 4])
def test_any_number_of_workers_gives_the_same_bits(case, workers, monkeypatch):
    prep, ref = case
    # The engine keeps 8 runs a block before it splits over workers; split 5 runs anyway.
    monkeypatch.setattr(montecarlo, "_BLOCK_RUNS", (1, montecarlo._BLOCK_RUNS[1]))
    mc = run_monte_carlo(prep, runs=RUNS, seed=SEED, workers=workers)
    assert mc.info["workers"] == workers
    _assert_same(ref.arrays, mc.arrays, what=f"{prep.problem.name}, {workers} workers")


def test_a_run_alone_or_in_any_order_gives_the_same_bits(case):
    prep, ref = case
    for r in (0, RUNS - 1):
        alone = run_monte_carlo(prep, runs=1, seed=SEED, run_ids=[r])
        _assert_same(ref.arrays, alone.arrays, [r], f"{prep.problem.name}, run {r} alone")
    # each run at another position of a batch of another size (other memory offsets)
    order = [3, 0, 4, 1]
    mixed = run_monte_carlo(prep, runs=len(order), seed=SEED, run_ids=order)
    _assert_same(ref.arrays, mixed.arrays, order, f"{prep.problem.name}, runs {order}")


@pytest.mark.parametrize("workers", [1, 2])
def test_runs_of_several_root_seeds_in_one_monte_carlo_are_each_seeds_runs(case, workers, monkeypatch):
    """``run_seeds``: the runs of two Monte Carlos (root seeds SEED and SEED + 7) in one, interleaved
    and split over blocks, are those Monte Carlos' runs, bit for bit."""
    prep, ref = case
    monkeypatch.setattr(montecarlo, "_BLOCK_RUNS", (1, 3))  # blocks of at most 3: seeds mix in a block
    other = run_monte_carlo(prep, runs=2, seed=SEED + 7, workers=1)
    ids, roots = [0, 0, 4, 1, 2], [SEED + 7, SEED, SEED, SEED + 7, SEED]
    mixed = run_monte_carlo(prep, runs=len(ids), seed=SEED, workers=workers, run_ids=ids, run_seeds=roots)
    assert mixed.info["run_seeds"] == roots
    for k, (r, root) in enumerate(zip(ids, roots, strict=True)):
        want = ref.arrays if root == SEED else other.arrays
        for key in want:
            assert np.array_equal(mixed.arrays[key][k], want[key][r], equal_nan=True), (key, k)
    with pytest.raises(ValueError, match="run_seeds: 2 root seeds for 5 runs"):
        run_monte_carlo(prep, runs=5, seed=SEED, run_seeds=[1, 2])
    with pytest.raises(ValueError, match="run_seeds must be non-negative integers, got -3"):
        run_monte_carlo(prep, runs=2, seed=SEED, run_seeds=[1, -3])


def test_measurement_rows_do_not_depend_on_the_batch(case):
    """predict and synthesize of every measurement: row i of a batch == row i computed alone."""
    prep, _ = case
    rng = np.random.default_rng(0)
    n_t, n_f = prep.n_t, prep.n_f
    x_t = np.stack([prep.sqrtP0_truth @ rng.standard_normal(n_t) for _ in range(7)])
    x_f = x_t[:, prep.map] + rng.standard_normal((7, n_f)) * np.sqrt(np.diag(prep.P0_filt))
    j = prep.n_steps
    for slot in prep.problem.measurements:
        meas = slot.meas
        k = int(prep.k_grid[j - j % round(meas.interval_s / prep.problem.dt)])
        for ch in meas.channels(k):
            z, H = meas.predict(k, ch, x_f, x_f)
            zt = meas.synthesize(k, ch, x_t, 0.999 * x_t)
            for i in range(7):
                z1, H1 = meas.predict(k, ch, x_f[i:i + 1], x_f[i:i + 1])
                assert np.array_equal(z1[0], z[i]) and np.array_equal(H1[0], H[i]), (meas.name, ch, i)
                assert np.array_equal(meas.synthesize(k, ch, x_t[i:i + 1], 0.999 * x_t[i:i + 1])[0], zt[i])


def _spd_batch(rng, B, n, dtype=np.float64):
    A = rng.standard_normal((B, n, n))
    return (np.matmul(A, np.swapaxes(A, 1, 2)) + n * np.eye(n)).astype(dtype)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_joseph_update_is_per_run_even_when_the_zero_patterns_of_h_differ(dtype):
    rng = np.random.default_rng(3)
    B, n = 4, 13
    P = _spd_batch(rng, B, n, dtype)
    x = rng.standard_normal((B, n)).astype(dtype)
    H = np.zeros((B, n), dtype)
    H[:, [0, 2, 5, 6, 11]] = rng.standard_normal((B, 5))
    H[1, 5] = 0.0  # an exact zero in one run only: the batch's columns are not this run's
    r = rng.standard_normal(B).astype(dtype)
    xb, Pb = x.copy(), P.copy()
    sb = joseph_scalar_update(xb, Pb, H, r, 9.0)
    for b in range(B):
        x1, P1 = x[b:b + 1].copy(), P[b:b + 1].copy()
        s1 = joseph_scalar_update(x1, P1, H[b:b + 1].copy(), r[b:b + 1].copy(), 9.0)
        assert np.array_equal(x1[0], xb[b]) and np.array_equal(P1[0], Pb[b]) and s1[0] == sb[b], b


def test_nees_is_per_run_when_runs_differ_in_the_states_with_variance():
    rng = np.random.default_rng(5)
    B, n = 3, 6
    P = _spd_batch(rng, B, n)
    P[1, 4, :] = P[1, :, 4] = 0.0  # run 1 holds state 4 exactly (zero variance)
    P[2] = np.ones((n, n))  # run 2: singular correlation matrix
    e = rng.standard_normal((B, n))
    e[1, 4] = 0.0
    diag = np.diagonal(P, axis1=1, axis2=2)
    batch = _nees(P, diag, e)
    alone = [_nees(P[b:b + 1], diag[b:b + 1], e[b:b + 1])[0] for b in range(B)]
    assert np.array_equal(batch, np.array(alone), equal_nan=True)
    # run 0 keeps all six states (the batch must not drop state 4 for it), run 2 alone is NaN
    C = P[0] / np.sqrt(np.outer(diag[0], diag[0]))
    en = e[0] / np.sqrt(diag[0])
    assert batch[0] == pytest.approx(en @ np.linalg.solve(C, en), rel=1e-12)
    assert np.isnan(batch[2]) and np.isfinite(batch[:2]).all()
