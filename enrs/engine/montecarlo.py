"""The Monte Carlo driver: N runs, seeded per run, over worker processes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time as _time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
    ``min_eig`` (run, time, NaN unless ``check_psd``); ``asymmetry``.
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


_SHARED: dict[str, Any] = {}


def _worker(seed: int, runs: list[int]) -> dict[str, np.ndarray]:
    prep = _SHARED["prep"]
    counter = _SHARED.get("counter")

    def bump(n):
        if counter is not None:
            with counter.get_lock():
                counter.value += n

    return simulate_block(prep, seed, runs, progress=bump)


def run_monte_carlo(problem: Problem | Prepared, runs: int, seed: int = 0, workers: int = 1,
                    progress: bool = False, mode: str = "monte_carlo",
                    run_ids: Sequence[int] | None = None) -> MonteCarloResult:
    """N Monte Carlo runs of ``problem``.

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
    mode : {"monte_carlo"}
        "covariance" (covariance analysis) is a reserved extension point.
    run_ids : sequence of int, optional
        Simulate these run indices only (reproduce one run alone).
    """
    if mode != "monte_carlo":
        raise NotImplementedError(f"mode {mode!r} is not implemented (reserved: 'covariance')")
    if int(runs) != runs or runs < 1:
        raise ValueError(f"runs must be a positive integer, got {runs!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    with blas_threads(1):
        return _run_monte_carlo(problem, runs, seed, workers, progress, run_ids)


def _run_monte_carlo(problem, runs, seed, workers, progress, run_ids) -> MonteCarloResult:
    t_start = _time.perf_counter()
    prep = problem if isinstance(problem, Prepared) else prepare(problem)
    t_prep = _time.perf_counter() - t_start
    ids = list(range(int(runs))) if run_ids is None else [int(r) for r in run_ids]
    workers = max(1, min(int(workers), len(ids)))
    total = prep.n_steps * len(ids)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=prep.problem.name, unit="run-step", leave=False)
    if workers == 1:
        out = simulate_block(prep, seed, ids, progress=(bar.update if bar is not None else None))
        blocks = [out]
    else:
        ctx = mp.get_context("fork")
        counter = ctx.Value("q", 0)
        _SHARED["prep"] = prep
        _SHARED["counter"] = counter
        parts = [list(a) for a in np.array_split(np.asarray(ids), workers) if len(a)]
        try:
            with ProcessPoolExecutor(max_workers=len(parts), mp_context=ctx) as ex:
                futs = [ex.submit(_worker, int(seed), part) for part in parts]
                done_shown = 0
                while not all(f.done() for f in futs):
                    _time.sleep(0.2)
                    if bar is not None:
                        v = counter.value
                        bar.update(v - done_shown)
                        done_shown = v
                blocks = [f.result() for f in futs]
        finally:
            _SHARED.clear()
    if bar is not None:
        bar.close()
    arrays = {k: np.concatenate([b[k] for b in blocks], axis=0) for k in blocks[0]}
    p = prep.problem
    return MonteCarloResult(
        problem_name=p.name, seed=int(seed), runs=len(ids), times=prep.out_times.copy(),
        state_names=tuple(p.filt.states.names), output_names=tuple(prep.output_names), arrays=arrays,
        seconds=_time.perf_counter() - t_start, n_updates=prep.n_updates,
        info={"prepare_seconds": t_prep, "workers": workers, "run_ids": ids, "precision": p.precision,
              "dt": p.dt, "n_truth": prep.n_t, "n_filter": prep.n_f,
              "pid": os.getpid()},
    )
