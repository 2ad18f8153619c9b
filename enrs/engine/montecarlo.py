"""The Monte Carlo driver: N runs, seeded per run, over worker processes; the filter's health.

At the end of a Monte Carlo :func:`filter_health` checks what the user cannot see in a table
of sigmas: whether P stayed positive semi-definite (when ``Problem.check_psd`` records its
smallest normalized eigenvalue) and whether the NEES stayed in its chi-square band within
orders of magnitude. The summary goes into ``MonteCarloResult.info["health"]``; a failed
check also raises a :class:`FilterHealthWarning` naming the configuration, the time and the
number.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time as _time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from enrs.engine.kalman import warm_compiled
from enrs.engine.parallel import check_workers, fork_imap
from enrs.engine.prepare import Prepared, prepare
from enrs.engine.problem import Problem
from enrs.engine.simulate import simulate_block
from enrs.engine.threads import blas_threads


@dataclass
class MonteCarloResult:
    """The recorded arrays of N runs plus what produced them.

    Arrays (run-major): ``error`` = x_hat - x_true (eq. D.1 sign), ``truth``,
    ``sigma_filter`` (run, time, state) over the filter states; ``q_error``,
    ``q_sigma_filter`` (run, time, quantity); ``nees`` (run, time);
    ``min_eig`` (run, time, NaN unless ``check_psd``); ``asymmetry``. ``info["health"]`` is the
    :func:`filter_health` summary (definiteness of P, NEES band).
    """

    problem_name: str
    seed: int
    runs: int
    times: np.ndarray
    state_names: tuple
    output_names: tuple
    arrays: dict
    seconds: float
    n_updates: int
    info: dict = field(default_factory=dict)

    def __getattr__(self, item):
        arrays = self.__dict__.get("arrays", {})
        if item in arrays:
            return arrays[item]
        raise AttributeError(item)


class FilterHealthWarning(RuntimeWarning):
    """P lost definiteness or the NEES left its chi-square band by orders of magnitude."""


#: NEES / n beyond this factor, or below its inverse, is "orders of magnitude" outside the band.
NEES_FACTOR = 100.0
#: The high side trips when the run median of NEES / n exceeds NEES_FACTOR at this share of times.
NEES_HIGH_SHARE = 0.1
#: A normalized eigenvalue below -PSD_ULPS * n * eps (eps of the filter's precision) is not round-off.
PSD_ULPS = 10.0


def filter_health(arrays: dict, times: np.ndarray, precision: str = "float64",
                  name: str = "") -> tuple[dict, list[str]]:
    """Definiteness of P and the NEES band over a Monte Carlo: a summary and warning messages.

    Rules (each chosen so that a consistent filter never trips it, whatever the run count):

    * NEES. With n(r, t) the states of positive filter variance (the NEES's degrees of freedom,
      see :func:`enrs.engine.kalman._nees`) and m(t) the median over runs of NEES / n at stored
      time t, the NEES is far above its band when m(t) > ``NEES_FACTOR`` (100) at
      ``NEES_HIGH_SHARE`` (10 %) or more of the stored times, and far below it when the median
      of m(t) over times is < 1 / ``NEES_FACTOR``. For a consistent filter NEES ~ chi2(n), so
      NEES / n > 100 has probability below 1e-20 for every n >= 1, even in one run at one time;
      the median of m(t) over times is about 1 (0.45 for n = 1 and a single run), far above
      0.01. A share of times rather than one median over everything catches a filter that
      diverges in the second half of the flight. The twelve thesis configurations in double
      precision stay below m(t) = 3.1 over two hours (4 runs each).
    * Definiteness (only when ``min_eig`` was recorded, ``Problem.check_psd``): P lost
      definiteness when the smallest eigenvalue of the correlation-normalized P is below
      ``-PSD_ULPS * n_f * eps`` (eps the machine epsilon of the filter's precision): a PSD
      matrix whose entries carry relative round-off eps has normalized eigenvalues no lower than
      about -n_f eps, so anything lower is lost definiteness, not round-off (the twelve
      configurations in double precision stay above -5e-15).

    Parameters
    ----------
    arrays : dict
        ``nees`` (run, time), ``error`` and ``sigma_filter`` (run, time, state), ``min_eig``
        (run, time; NaN when not recorded), as in :class:`MonteCarloResult`.
    times : ndarray (time,)
        Stored times, s.
    precision : {"float64", "float32"}
        The filter's arithmetic (sets the round-off tolerance of the eigenvalue check).
    name : str
        Configuration name for the messages.

    Returns
    -------
    summary : dict
        ``nees_ratio_median`` (median over times of m(t)), ``nees_ratio_max`` (max of m(t)) and
        its time ``nees_ratio_max_time`` (s), ``nees_high_share`` (share of times with
        m(t) > NEES_FACTOR), ``nees_out_of_band`` (bool); ``psd_checked`` (bool), ``min_eig``
        (smallest recorded normalized eigenvalue, NaN unless checked), ``min_eig_time`` (s),
        ``psd_tolerance`` (the positive tolerance), ``psd_lost`` (bool); ``nonfinite_runs``
        (runs whose estimate or P became NaN or infinite, which also warns); ``warnings`` (the
        messages).
    messages : list of str
        One line each; empty for a healthy filter.
    """
    times = np.asarray(times, dtype=float)
    nees = np.asarray(arrays["nees"], dtype=float)
    dof = np.count_nonzero(np.asarray(arrays["sigma_filter"]) > 0, axis=2)
    who = f"{name}: " if name else ""
    messages: list[str] = []
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(dof > 0, nees / np.maximum(dof, 1), np.nan)
    ok = np.any(np.isfinite(ratio), axis=0)
    m = np.full(times.shape, np.nan)
    med_nees = np.full(times.shape, np.nan)
    if ok.any():
        m[ok] = np.nanmedian(ratio[:, ok], axis=0)
        med_nees[ok] = np.nanmedian(np.where(np.isfinite(ratio[:, ok]), nees[:, ok], np.nan), axis=0)
    summary: dict[str, Any] = {"nees_ratio_median": np.nan, "nees_ratio_max": np.nan,
                               "nees_ratio_max_time": np.nan, "nees_high_share": 0.0,
                               "nees_out_of_band": False}
    if ok.any():
        high = m[ok] > NEES_FACTOR
        i_max = int(np.flatnonzero(ok)[np.argmax(m[ok])])
        summary.update(nees_ratio_median=float(np.median(m[ok])), nees_ratio_max=float(m[i_max]),
                       nees_ratio_max_time=float(times[i_max]), nees_high_share=float(high.mean()))
        n_at = int(np.median(dof[:, i_max]))
        if high.mean() >= NEES_HIGH_SHARE:
            first = float(times[ok][high][0])
            messages.append(
                f"{who}NEES far above its chi-square band: median over runs {med_nees[i_max]:.3g} at "
                f"t = {times[i_max]:g} s for n = {n_at} states (band about n), above {NEES_FACTOR:g} n at "
                f"{high.mean():.0%} of the stored times from t = {first:g} s: the errors are far larger "
                "than the filter's P claims")
        elif summary["nees_ratio_median"] < 1.0 / NEES_FACTOR:
            messages.append(
                f"{who}NEES far below its chi-square band: median over runs and times "
                f"{summary['nees_ratio_median']:.3g} n over t = {times[ok][0]:g}-{times[ok][-1]:g} s "
                f"(below n/{NEES_FACTOR:g}): the filter's P is far larger than its errors")
        summary["nees_out_of_band"] = bool(messages)
    bad_runs = ~(np.isfinite(arrays["sigma_filter"]).all(axis=2) & np.isfinite(arrays["error"]).all(axis=2))
    summary["nonfinite_runs"] = int(bad_runs.any(axis=1).sum())
    if bad_runs.any():
        first = float(times[np.flatnonzero(bad_runs.any(axis=0))[0]])
        messages.append(f"{who}filter estimate or covariance became NaN or infinite at t = {first:g} s in "
                        f"{summary['nonfinite_runs']} of {bad_runs.shape[0]} runs")
    me = np.asarray(arrays["min_eig"], dtype=float)
    n_f = np.asarray(arrays["sigma_filter"]).shape[2]
    tol = PSD_ULPS * n_f * float(np.finfo(np.float32 if precision == "float32" else np.float64).eps)
    checked = bool(np.isfinite(me).any())
    summary.update(psd_checked=checked, min_eig=np.nan, min_eig_time=np.nan, psd_tolerance=tol,
                   psd_lost=False)
    if checked:
        r, i = np.unravel_index(int(np.nanargmin(me)), me.shape)
        worst = float(me[r, i])
        summary.update(min_eig=worst, min_eig_time=float(times[i]), psd_lost=worst < -tol)
        if worst < -tol:
            with np.errstate(invalid="ignore"):
                bad = me < -tol
            first = float(times[np.flatnonzero(bad.any(axis=0))[0]])
            messages.append(
                f"{who}filter covariance P lost positive definiteness: smallest eigenvalue of the "
                f"normalized P {worst:.3g} at t = {times[i]:g} s (run {r}); {int(bad.sum())} of "
                f"{bad.size} run-times below -{tol:.2g} (the round-off tolerance), the first at "
                f"t = {first:g} s")
    summary["warnings"] = list(messages)
    return summary, messages


#: A block's covariance stack (with its scratch copy: 16 n^2 bytes a run) should stay near a
#: core's L2 cache (2 MB here): every scalar update sweeps it. With the compiled update (which
#: needs no scratch) 2.4 MB pays: 48-ENRS at 64 runs a block 13 % faster per run than at 27;
#: 128-NRS is as fast at 8 or 16 runs and 4 times slower at 32 (P 4 MB), measured at load 4-6.
_BLOCK_BYTES = 2_400_000
_BLOCK_RUNS = (8, 64)


def _blocks(ids: list[int], n_f: int, workers: int) -> list[list[int]]:
    """The runs in blocks: at most ``_BLOCK_RUNS[1]`` and about ``_BLOCK_BYTES`` of P each.

    The runs are split over the workers only while every block keeps ``_BLOCK_RUNS[0]`` runs:
    a block's cost is mostly per step, not per run (48-ENRS, 2 h: 0.6 s for one run, 1.2 s for
    ten), so two blocks of five cost twice the CPU of one block of ten for a few percent of wall
    time. A run's numbers do not depend on its block.
    """
    size = int(np.clip(_BLOCK_BYTES // (16 * max(n_f, 1) ** 2), *_BLOCK_RUNS))
    n_blocks = max(min(workers, len(ids) // _BLOCK_RUNS[0]), -(-len(ids) // size), 1)
    return [list(a) for a in np.array_split(np.asarray(ids, dtype=int), n_blocks) if len(a)]


def fork_map(prep: Prepared, block_fn: Callable, jobs: Sequence[tuple], workers: int, bar=None):
    """``block_fn(prep, *job, progress=...)`` for every job, in ``workers`` forked processes.

    The workers inherit ``prep`` (and the compiled scalar update, warmed here once) by fork
    (:func:`enrs.engine.parallel.fork_imap`); their run-step counts feed ``bar`` (tqdm,
    optional). Yields ``(index of the job, result)`` as jobs finish, so a caller can gather one
    block at a time. Shared by the Monte Carlo and the smoother (:mod:`enrs.engine.smoother`).
    """
    warm_compiled(prep.fdtype, update=bool(prep.n_updates))  # the workers inherit the compiled kernels
    counter = mp.get_context("fork").Value("q", 0)
    shown = [0]

    def bump(n):
        with counter.get_lock():
            counter.value += n

    def run(*job):
        return block_fn(prep, *job, progress=bump)

    def poll():
        if bar is not None:
            v = counter.value
            bar.update(v - shown[0])
            shown[0] = v

    yield from fork_imap(run, jobs, workers, poll=poll)


def run_monte_carlo(problem: Problem | Prepared, runs: int, seed: int = 0, workers: int = 1,
                    progress: bool = False, mode: str = "monte_carlo",
                    run_ids: Sequence[int] | None = None, run_seeds: Sequence[int] | None = None):
    """N Monte Carlo runs of ``problem``, or its covariance analysis.

    Parameters
    ----------
    problem : Problem or Prepared
    runs : int
        Number of runs N (> 0); run ids are 0..N-1 unless ``run_ids`` is given.
    seed : int
        Root seed (>= 0).
    workers : int
        Worker processes (fork). Results do not depend on it.
    progress : bool
        Show a tqdm bar over run-steps.
    mode : {"monte_carlo", "covariance"}
        ``"covariance"`` returns the exact statistics of the same problem without sampling
        (:func:`enrs.engine.covariance_analysis.run_covariance_analysis`, a
        :class:`~enrs.engine.covariance_analysis.CovarianceResult`); ``runs``, ``seed``,
        ``workers`` and ``run_ids`` do not apply to it.
    run_ids : sequence of int, optional
        Simulate these run indices only (reproduce one run alone).
    run_seeds : sequence of int, optional
        A root seed per run (one per run id, in place of ``seed``): run k is run ``run_ids[k]``
        of the Monte Carlo of root seed ``run_seeds[k]``, bit for bit. The draws of several Monte
        Carlos of one problem then run as one (a block's cost is mostly per step: six 10-run
        draws of 22-DGPS-1 over 2 h took 0.5 of their time as one 60-run Monte Carlo).

    Warns
    -----
    FilterHealthWarning
        When P lost definiteness (``check_psd``) or the NEES left its chi-square band by orders
        of magnitude (rules in :func:`filter_health`); the summary is in ``info["health"]``.
    """
    if mode == "covariance":
        from enrs.engine.covariance_analysis import run_covariance_analysis

        return run_covariance_analysis(problem)
    if mode != "monte_carlo":
        raise ValueError(f"mode must be 'monte_carlo' or 'covariance', got {mode!r}")
    if int(runs) != runs or runs < 1:
        raise ValueError(f"runs must be a positive integer, got {runs!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if run_seeds is not None:
        n_ids = int(runs) if run_ids is None else len(run_ids)
        if len(run_seeds) != n_ids:
            raise ValueError(f"run_seeds: {len(run_seeds)} root seeds for {n_ids} runs")
        bad = [s for s in run_seeds if int(s) != s or s < 0]
        if bad:
            raise ValueError(f"run_seeds must be non-negative integers, got {bad[0]!r}")
    workers = check_workers(workers)
    with blas_threads(1):
        return _run_monte_carlo(problem, runs, seed, workers, progress, run_ids, run_seeds)


def _run_monte_carlo(problem, runs, seed, workers, progress, run_ids, run_seeds=None) -> MonteCarloResult:
    t_start = _time.perf_counter()
    prep = problem if isinstance(problem, Prepared) else prepare(problem, workers=workers)
    _ = prep.plan  # built once here, inherited by the forked workers
    t_prep = _time.perf_counter() - t_start
    ids = list(range(int(runs))) if run_ids is None else [int(r) for r in run_ids]
    workers = max(1, min(int(workers), len(ids)))
    total = prep.n_steps * len(ids)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=prep.problem.name, unit="run-step", leave=False)
    blocks = _blocks(ids, prep.n_f, workers)
    starts = np.cumsum([0] + [len(b) for b in blocks])
    # each block's root seed, or its runs' roots
    roots = ([int(seed)] * len(blocks) if run_seeds is None else
             [[int(s) for s in run_seeds[lo:lo + len(b)]] for lo, b in zip(starts, blocks, strict=False)])
    arrays: dict[str, np.ndarray] = {}

    def store(lo: int, out: dict) -> None:
        for k, a in out.items():
            if k not in arrays:
                arrays[k] = np.empty((len(ids),) + a.shape[1:], dtype=a.dtype)
            arrays[k][lo:lo + len(a)] = a

    workers = min(workers, len(blocks))  # 10 runs of a small filter are one block: no fork
    if workers == 1:
        tick = bar.update if bar is not None else None
        for lo, root, block in zip(starts, roots, blocks, strict=False):
            store(int(lo), simulate_block(prep, root, block, progress=tick))
    else:
        jobs = list(zip(roots, blocks, strict=True))
        for i, out in fork_map(prep, simulate_block, jobs, workers, bar):
            store(int(starts[i]), out)  # gathered as they finish: one block in flight each
    if bar is not None:
        bar.close()
    p = prep.problem
    health, messages = filter_health(arrays, prep.out_times, p.precision, p.name)
    for msg in messages:
        warnings.warn(msg, FilterHealthWarning, stacklevel=3)  # points at the caller of run_monte_carlo
    return MonteCarloResult(
        problem_name=p.name, seed=int(seed), runs=len(ids), times=prep.out_times.copy(),
        state_names=tuple(p.filt.states.names), output_names=tuple(prep.output_names), arrays=arrays,
        seconds=_time.perf_counter() - t_start, n_updates=prep.n_updates,
        info={"prepare_seconds": t_prep, "workers": workers, "run_ids": ids,
              "run_seeds": None if run_seeds is None else [int(s) for s in run_seeds],
              "precision": p.precision,
              "dt": p.dt, "n_truth": prep.n_t, "n_filter": prep.n_f,
              "pid": os.getpid(), "health": health},
    )
