"""Independent jobs over forked worker processes: the one pool of the engine and the study.

:func:`fork_imap` runs ``fn(*job)`` for every job in ``workers`` forked processes and yields
``(index of the job, result)`` as the jobs finish. The workers inherit ``fn`` and the jobs by
fork (nothing but the results is pickled, so ``fn`` may be a closure over a prepared problem),
and take the next job as they become free, in the order given: put the longest first.

Two promises the callers build on:

* A job's result depends on the job only, never on the worker that ran it or on the others,
  so a caller that assembles results by index gets the same numbers for any ``workers``.
* The warnings a job raises in its worker are raised again in the calling process when its
  result arrives (a worker's warnings would otherwise be lost), and the first job that fails
  raises its exception in the caller after the jobs already running have finished: whatever
  they wrote (an atomic result file) stays, and no job still waiting is started (a job is
  handed to a worker only when the worker is free).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import numbers
import pickle
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

__all__ = ["fork_imap", "side_by_side", "check_workers"]

#: What the forked workers inherit: the function and its jobs (set for one pool at a time).
_SHARED: dict[str, Any] = {}


def _run_job(i: int) -> tuple[Any, list[tuple[type, str]]]:
    fn, jobs = _SHARED["fn"], _SHARED["jobs"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # the caller's filters decide when they are raised again
        out = fn(*jobs[i])
    return out, [(_picklable(w.category), str(w.message)) for w in caught]


def _picklable(category: type) -> type:
    """A warning class the caller can receive: a class defined inside a function becomes UserWarning."""
    try:
        pickle.dumps(category)
    except (pickle.PicklingError, AttributeError, TypeError):
        return UserWarning
    return category


def check_workers(workers) -> int:
    """``workers`` as an int, or a one-line ValueError naming it (a bool, a fraction, NaN, < 1)."""
    if isinstance(workers, bool) or not isinstance(workers, numbers.Real) or not math.isfinite(workers) \
            or workers < 1 or int(workers) != workers:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    return int(workers)


def side_by_side(run: Callable[[Any, int], Any], items: Sequence, workers: int,
                 cost: Callable[[Any], float] | None = None,
                 before_fork: Callable[[], None] | None = None) -> list:
    """``run(item, w)`` for every item: several items side by side, one to a worker process.

    A study's unit of work (a thesis Monte Carlo of 10 runs, a covariance analysis) costs
    mostly per step, so one unit split over two workers buys little wall time for twice the
    CPU; units side by side keep every worker busy instead. With one item or one worker the
    items run here, one after the other, each given all the workers (``w = workers``);
    otherwise each runs in a forked worker with ``w = 1`` (:func:`fork_imap`), the costliest
    first so that the last to start is a short one.

    Parameters
    ----------
    run : callable
        ``run(item, w)``: the work of one item with ``w`` worker processes of its own. Its result
        must pickle. Whatever it computes must not depend on ``w`` (the callers' promise).
    items : sequence
    workers : int
    cost : callable, optional
        ``cost(item)``, a number ordering the items (largest first); default their order.
    before_fork : callable, optional
        Called once, here, just before the workers are forked (never when the items run here):
        what every worker would otherwise load for itself, loaded once and inherited.

    Returns
    -------
    list
        ``run``'s results, in the order of ``items``.
    """
    workers = check_workers(workers)
    items = list(items)
    if workers == 1 or len(items) <= 1:
        return [run(item, workers) for item in items]
    if before_fork is not None:
        before_fork()
    order = list(range(len(items)))
    if cost is not None:
        order.sort(key=lambda i: -cost(items[i]))  # stable: equal costs keep their order
    out: list = [None] * len(items)
    for j, res in fork_imap(lambda i: run(items[i], 1), [(i,) for i in order], workers):
        out[order[j]] = res
    return out


def fork_imap(fn: Callable[..., Any], jobs: Sequence[tuple], workers: int,
              poll: Callable[[], None] | None = None, poll_s: float = 0.2) -> Iterator[tuple[int, Any]]:
    """``fn(*job)`` for every job, in ``workers`` forked processes; yields ``(i, result)`` as each ends.

    Parameters
    ----------
    fn : callable
        Called as ``fn(*jobs[i])`` in a worker; inherited by fork, so it need not pickle.
        Its result must pickle.
    jobs : sequence of tuple
        Arguments of each call, handed to the free workers in this order.
    workers : int
        Worker processes (>= 1); 1 runs the jobs here, in order, without forking.
    poll : callable, optional
        Called every ``poll_s`` seconds while jobs run (a progress bar's update).
    poll_s : float
        Polling interval (s).

    Yields
    ------
    (int, object)
        The index of a finished job and its result, in the order they finish.

    Raises
    ------
    Exception
        The first failed job's exception, once the jobs already running have ended.
    """
    workers = check_workers(workers)
    jobs = list(jobs)
    if workers == 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            yield i, fn(*job)
            if poll is not None:
                poll()
        return
    if _SHARED:
        raise RuntimeError("fork_imap cannot be nested: a pool is already running in this process")
    ctx = mp.get_context("fork")
    workers = min(int(workers), len(jobs))
    _SHARED.update(fn=fn, jobs=jobs)
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
            # At most one job per worker in flight: a job is handed out only when a worker is
            # free, so after a failure no further job starts (the executor's own queue would
            # have started some).
            futs = {ex.submit(_run_job, i): i for i in range(workers)}
            following = iter(range(workers, len(jobs)))
            while futs:
                done, _ = wait(futs, timeout=poll_s, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=futs.get):
                    i = futs.pop(f)
                    if f.exception() is not None:
                        raise f.exception()  # leaving the block waits for the running jobs
                    out, caught = f.result()
                    nxt = next(following, None)
                    if nxt is not None:
                        futs[ex.submit(_run_job, nxt)] = nxt
                    for category, message in caught:
                        warnings.warn(message, category, stacklevel=2)
                    yield i, out
                if poll is not None:
                    poll()
    finally:
        _SHARED.clear()
