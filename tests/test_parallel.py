"""The engine's one pool (enrs.engine.parallel.fork_imap) and the side-by-side thesis program.

Promises tested: results by job index whatever the number of workers, closures inherited by
fork, a worker's warnings raised again in the caller, a failure raised after the running jobs
end (their files kept), and ``load_or_run_many`` giving the bits of ``load_or_run`` alone on
thesis configurations.
"""

from __future__ import annotations

import os
import time
import warnings

import numpy as np
import pytest

from enrs.engine.parallel import check_workers, fork_imap, side_by_side
from enrs.study import config, results

pytestmark = pytest.mark.xdist_group("parallel")


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_results_arrive_by_job_index_for_any_number_of_workers(workers):
    table = np.arange(12.0) ** 2  # a closure's data, inherited by fork (nothing of it is pickled)

    def job(i, scale):
        return float(table[i] * scale), os.getpid()

    got = dict(fork_imap(job, [(i, 0.5) for i in range(12)], workers))
    assert sorted(got) == list(range(12))
    assert [got[i][0] for i in range(12)] == [float(v * 0.5) for v in table]
    pids = {pid for _, pid in got.values()}
    if workers == 1:
        assert pids == {os.getpid()}  # no fork at all
    else:
        assert os.getpid() not in pids and 1 <= len(pids) <= workers


class ModelWarning(UserWarning):
    """A warning class of a module (a worker's warning is pickled back by its class)."""


def test_a_workers_warnings_are_raised_again_in_the_caller():
    def job(i):
        if i == 2:
            warnings.warn(f"job {i} looked odd", ModelWarning, stacklevel=1)
        return i

    with pytest.warns(ModelWarning, match="job 2 looked odd"):
        assert sorted(i for i, _ in fork_imap(job, [(i,) for i in range(4)], 2)) == [0, 1, 2, 3]


def test_a_failure_is_raised_after_the_running_jobs_and_keeps_their_files(tmp_path):
    def job(i):
        if i == 0:
            raise ValueError("bad parameter 'q' in job 0")
        time.sleep(0.4)
        (tmp_path / f"{i}.done").write_text("ok")
        return i

    with pytest.raises(ValueError, match="bad parameter 'q' in job 0"):
        for _ in fork_imap(job, [(i,) for i in range(10)], 2):
            pass
    done = sorted(int(p.stem) for p in tmp_path.glob("*.done"))
    assert 1 in done  # it was running beside job 0: it ended and its file stays
    assert done == [1], done  # the jobs waiting when job 0 failed never started


def test_bad_workers_is_one_clear_error():
    with pytest.raises(ValueError, match="workers must be a positive integer, got 0"):
        list(fork_imap(abs, [(1,)], 0))


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_side_by_side_gives_each_item_one_worker_or_all_of_them(workers):
    def run(item, w):
        return item * 10, w, os.getpid()

    got = side_by_side(run, [3, 1, 2, 5], workers, cost=float)
    assert [r[0] for r in got] == [30, 10, 20, 50]  # in the order of the items, whatever ran first
    if workers == 1:
        assert {(w, pid) for _, w, pid in got} == {(1, os.getpid())}
    else:  # forked, one worker process each
        assert all(w == 1 and pid != os.getpid() for _, w, pid in got)
    (alone,) = side_by_side(run, [7], workers)  # a single item gets every worker, here
    assert alone == (70, workers, os.getpid())
    assert side_by_side(run, [], workers) == []


@pytest.mark.parametrize("workers", [1, 2])
def test_side_by_side_calls_before_fork_once_and_only_when_it_forks(workers):
    calls = []

    def run(item, w):
        return item, len(calls)  # what a forked worker inherited

    got = side_by_side(run, [1, 2, 3], workers, before_fork=lambda: calls.append(os.getpid()))
    assert calls == ([os.getpid()] if workers > 1 else [])
    assert [r[0] for r in got] == [1, 2, 3] and {r[1] for r in got} == {len(calls)}
    calls.clear()
    side_by_side(run, [1], workers, before_fork=lambda: calls.append(os.getpid()))  # runs here
    assert calls == []


def test_side_by_side_starts_the_costliest_first(tmp_path):
    # b and c start together; c runs longest, so d (handed out when b ends) ends before c and
    # a starts 0.2 s after d: no two jobs are handed out at the same moment (no start-order race)
    busy = {"a": 0.1, "b": 0.2, "c": 0.6, "d": 0.2}

    def run(item, w):
        (tmp_path / f"{item}").write_text(str(time.monotonic()))
        time.sleep(busy[item])
        return item

    cost = {"a": 1, "b": 4, "c": 3, "d": 2}.get
    assert side_by_side(run, ["a", "b", "c", "d"], 2, cost=cost) == list("abcd")
    started = sorted("abcd", key=lambda k: float((tmp_path / k).read_text()))
    assert set(started[:2]) == {"b", "c"} and started[3] == "a", started


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None, float("nan"), float("inf")])
def test_bad_workers_is_one_line_naming_the_value(bad):
    with pytest.raises(ValueError, match=f"workers must be a positive integer, got {bad!r}"):
        check_workers(bad)
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        side_by_side(lambda i, w: i, [1, 2], bad)
    from enrs import engine

    for run in (engine.run_monte_carlo, engine.run_smoothed_monte_carlo):  # checked before any work
        with pytest.raises(ValueError, match="workers must be a positive integer"):
            run(None, runs=2, workers=bad)


def test_integral_workers_of_any_type_are_accepted():
    assert check_workers(np.int64(2)) == 2 and check_workers(3.0) == 3


def test_load_or_run_many_equals_load_or_run_alone_bitwise(tmp_path):
    """Three thesis configurations (pseudorange only, ranges and rates, straight profile) side by side."""
    names = ["22-DGPS-P", "46-CIRIS-1", "22-DGPS-2"]
    cfgs = [config.load_config(n).with_overrides(runs=2, duration=300.0) for n in names]
    many = results.load_or_run_many(cfgs, workers=2, directory=tmp_path / "many")
    assert [cached for _, cached in many] == [False] * 3
    for cfg, (ds, _) in zip(cfgs, many, strict=True):
        alone, _ = results.load_or_run(cfg, directory=tmp_path / "alone")
        assert ds.attrs["config_key"] == cfg.key()
        for var in ("error", "sigma_filter", "nees"):
            assert np.array_equal(ds[var].values, alone[var].values, equal_nan=True), (cfg.name, var)
        assert results.result_path(cfg, tmp_path / "many").is_file()
    again = results.load_or_run_many(cfgs, workers=2, directory=tmp_path / "many")
    assert [cached for _, cached in again] == [True] * 3
