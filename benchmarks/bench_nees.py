"""NEES kernel benchmark: the compiled kernel against the one it replaced, and dpotrf's floor.

Usage::

    .venv/bin/python benchmarks/bench_nees.py          # kernels on (5, 128, 128) and (10, 48, 48)
    .venv/bin/python benchmarks/bench_nees.py --mc     # also a 128-NRS Monte Carlo, 10 runs, 2 h

The replaced kernel (``np.linalg.cholesky`` on a full correlation matrix allocated per run) is
the reference copy in tests/test_nees.py, compiled here. Both kernels are timed in this process,
alternately, best of several repetitions; the load average is printed beside them (absolute
times on a shared machine are only as good as its idleness). The floor is LAPACK's dpotrf
alone, called from numba on ready correlation matrices (less the copy that restores them), and
from Python through scipy (as five ``scipy.linalg.lapack.dpotrf`` calls).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time
from pathlib import Path

import numpy as np

from enrs.engine import kalman

ROOT = Path(__file__).resolve().parents[1]


def _old_kernel():
    spec = importlib.util.spec_from_file_location("_test_nees", ROOT / "tests" / "test_nees.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._compile(mod.OLD_SOURCE, "old_nees_kernel")


def _spd(rng, B, n):
    A = rng.standard_normal((B, n, n))
    P = A @ np.swapaxes(A, 1, 2) + n * np.eye(n)
    s = 10.0 ** rng.uniform(-3, 3, (B, n))
    P = P * s[:, :, None] * s[:, None, :]
    return np.ascontiguousarray(np.triu(P) + np.swapaxes(np.triu(P, 1), 1, 2))  # exactly symmetric


def _best(fns: dict, reps: int, inner: int) -> dict:
    best = dict.fromkeys(fns, np.inf)
    for _ in range(reps):
        for name, fn in fns.items():  # alternating
            t = time.perf_counter()
            for _ in range(inner):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t) / inner)
    return best


def kernels(reps: int = 15) -> None:
    import numba
    from scipy.linalg.lapack import dpotrf

    old = _old_kernel()
    new = kalman.nees_kernel()
    potrf = kalman._POTRF

    @numba.njit(cache=False)
    def floor(C, W, factor):  # restore each C (its lower triangle is what dpotrf reads), factor it
        B, n = C.shape[0], C.shape[1]
        for b in range(B):
            W[:] = C[b].ravel()
            if factor:
                potrf(100, 85, n, W.ctypes, n)

    rng = np.random.default_rng(128)
    for B, n in [(5, 128), (10, 48)]:
        _shape(old, new, floor, dpotrf, _spd(rng, B, n), rng.standard_normal((B, n)), reps)


def _shape(old, new, floor, dpotrf, P, e, reps: int) -> None:
    B, n = e.shape
    d = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    C = np.ascontiguousarray(P / d[:, :, None] / d[:, None, :])
    W = np.empty(n * n)
    a = (P, e, np.empty(B), np.empty(B), np.empty(n), np.empty(n), np.empty(n, dtype=np.intp))
    r_old, r_new = np.empty(B), np.empty(B)
    old(P, e, r_old, *a[3:])
    new(P, e, r_new, *a[3:], W)
    assert np.array_equal(r_old, r_new) and np.all(np.isfinite(r_new))
    floor(C, W, True)
    inner = max(20, int(1e5 / (B * n * n) * 20))
    t = _best({"old": lambda: old(*a), "new": lambda: new(*a, np.empty(n * n)),  # as nees() calls it
               "copy+potrf": lambda: floor(C, W, True), "copy": lambda: floor(C, W, False),
               "scipy dpotrf": lambda: [dpotrf(C[b]) for b in range(B)]}, reps, inner)
    ms = {k: v * 1e3 for k, v in t.items()}
    print(f"({B}, {n}, {n}): old {ms['old']:.3f} ms, new {ms['new']:.3f} ms, "
          f"old/new {t['old'] / t['new']:.2f}; "
          f"dpotrf floor (numba) {ms['copy+potrf'] - ms['copy']:.3f} ms, through scipy "
          f"{ms['scipy dpotrf']:.3f} ms; NEES bitwise equal; load {os.getloadavg()[0]:.2f}")


def monte_carlo(reps: int = 2) -> None:
    from enrs import engine
    from enrs.study import config, problem

    old = _old_kernel()
    new = kalman.nees_kernel()
    cfg = config.load_config("128-NRS")
    prep = engine.prepare(problem.build_problem(cfg))
    kernels_ = {"old": lambda P, e, out, asym, d, y, keep, W: old(P, e, out, asym, d, y, keep), "new": new}
    best, res = dict.fromkeys(kernels_, np.inf), {}
    try:
        for _ in range(reps):
            for name, k in kernels_.items():
                kalman._KERNEL["nees"] = k
                t = time.perf_counter()
                res[name] = engine.run_monte_carlo(prep, runs=10, seed=cfg.seed)
                best[name] = min(best[name], time.perf_counter() - t)
    finally:
        kalman._KERNEL["nees"] = new
    same = np.array_equal(res["old"].nees, res["new"].nees)
    span = res["new"].times[-1]
    print(f"128-NRS Monte Carlo, 10 runs, {span:g} s: old {best['old']:.2f} s, new {best['new']:.2f} s, "
          f"old/new {best['old'] / best['new']:.3f}; nees bitwise equal: {same}; "
          f"load {os.getloadavg()[0]:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mc", action="store_true", help="also time a 128-NRS Monte Carlo (about 30 s)")
    args = ap.parse_args()
    kernels()
    if args.mc:
        monte_carlo()


if __name__ == "__main__":
    main()
