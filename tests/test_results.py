"""Results: Dataset schema, atomic netCDF, cache keys, load-not-recompute."""

from __future__ import annotations

import os

import numpy as np
import pytest
from test_engine import small_problem

from enrs.engine import run_monte_carlo, stats
from enrs.study import config, results


@pytest.fixture(scope="module")
def mc():
    return run_monte_carlo(small_problem(span=600.0), runs=4, seed=3)


def test_dataset_schema(mc):
    cfg = config.load_config("22-DGPS-P").with_overrides(runs=4, seed=3)
    ds = results.to_dataset(mc, cfg)
    assert ds["error"].dims == ("run", "time", "state")
    assert ds["sigma_filter"].dims == ("run", "time", "state")
    assert ds["q_error"].dims == ("run", "time", "quantity")
    assert ds.sizes["run"] == 4 and list(ds["state"].values) == list(mc.state_names)
    assert "D.1" in ds["error"].attrs["definition"]
    assert config.parse_config(__import__("yaml").safe_load(ds.attrs["config"])) == cfg
    assert ds.attrs["seed"] == 3 and ds.attrs["model_version"] == config.MODEL_VERSION
    assert ds.attrs["config_key"] == cfg.key()
    np.testing.assert_array_equal(ds["error"].values, mc.error)


def test_write_atomic_round_trip_and_no_leftovers(mc, tmp_path):
    ds = results.to_dataset(mc)
    path = results.write_atomic(ds, tmp_path / "sub" / "r.nc")
    back = results.load_result(path)
    np.testing.assert_array_equal(back["error"].values, ds["error"].values)
    np.testing.assert_array_equal(back["state"].values, ds["state"].values)
    assert os.listdir(path.parent) == ["r.nc"]

    class Boom(Exception):
        pass

    class Bad:
        def to_netcdf(self, p):
            open(p, "w").write("half")
            raise Boom

    with pytest.raises(Boom):
        results.write_atomic(Bad(), tmp_path / "sub" / "r.nc")
    assert os.listdir(path.parent) == ["r.nc"]  # the old file survives, no temporary is left
    assert results.load_result(path).sizes["run"] == 4


def test_load_or_run_loads_a_finished_configuration(tmp_path):
    cfg = config.load_config("22-DGPS-P").with_overrides(runs=3, seed=5)
    prob = small_problem(span=300.0)
    ds1, cached1 = results.load_or_run(cfg, directory=tmp_path, problem=prob)
    assert not cached1 and results.result_path(cfg, tmp_path).is_file()
    assert results.result_path(cfg, tmp_path).name == f"22-DGPS-P-{cfg.key()}.nc"

    class NoBuild:  # a second call must not simulate again
        def __getattr__(self, item):
            raise AssertionError("recomputed")

    ds2, cached2 = results.load_or_run(cfg, directory=tmp_path, problem=NoBuild())
    assert cached2
    np.testing.assert_array_equal(ds1["error"].values, ds2["error"].values)
    other = cfg.with_overrides(seed=6)
    assert results.result_path(other, tmp_path) != results.result_path(cfg, tmp_path)
    s = stats.summarize(ds2)
    assert s["sigma_true"].dims == ("time", "state")


_WARM_CHECK = r"""
import sys
from enrs import engine
from enrs.engine import covariance_analysis as ca, kalman, smoother
from enrs.models import measurements
from enrs.study import budget, config, problem, results

cfgs = [config.load_config(name).with_overrides(runs=2, duration=60.0) for name in sys.argv[1:]]
preps = [engine.prepare(problem.build_problem(cfg)) for cfg in cfgs]
results.warm_workers(cfgs)
results.warm_workers(cfgs, covariance=True)
results.warm_workers(cfgs, smoothed=True)
kernels = {"update": kalman._KERNEL["kernel"], "nees": kalman._KERNEL["nees"],
           "evaluate": measurements._EVAL["kernel"], "covariance": ca._KERNEL["kernel"],
           "split": ca._KERNEL["split"], "stack": ca._KERNEL["stack"], "noise": ca._KERNEL["noise"],
           "split_sup": ca._KERNEL["split_sup"], "stack_sup": ca._KERNEL["stack_sup"],
           "smoother": smoother._KERNELS["back"]}
before = {k: list(d.signatures) for k, d in kernels.items()}
for cfg, prep in zip(cfgs, preps):
    engine.run_monte_carlo(prep, runs=2, seed=cfg.seed)
    ca.run_covariance_analysis(prep)
    budget.error_budget(prep)  # the support kernels
    if not prep.copies:  # the smoother refuses delayed-state copies
        engine.run_smoothed_monte_carlo(prep, runs=2, seed=cfg.seed)
after = {k: list(d.signatures) for k, d in kernels.items()}
print(all(before.values()), before == after, {k: len(v) for k, v in after.items()})
"""


def test_warm_workers_loads_every_kernel_specialization_a_monte_carlo_and_an_analysis_use():
    """After warm_workers, a forked worker's real work compiles or loads no further specialization.

    In a fresh interpreter (this process may hold the kernels already): each kernel has the
    specializations the real calls need, with their types and array layouts, before those calls
    (the measurement kernel's warm call once had a C-ordered L where the real maps are strided,
    so every worker loaded a second specialization).
    """
    import subprocess
    import sys

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _WARM_CHECK, "48-ENRS-P", "22-DGPS-1"], capture_output=True,
                         text=True, env=env, timeout=300, check=True).stdout.strip().splitlines()[-1]
    assert out.startswith("True True"), out


def test_warm_workers_builds_the_missing_scenarios_side_by_side(tmp_path, monkeypatch):
    """Two missing scenarios are built by two workers into the cache before any job; one is left
    to the job that needs it (nothing gained by building it ahead); the cache off builds nothing.

    The workers write the files even when the forking process holds a scenario in memory (they
    inherit that copy, which :func:`build_scenario` would return without touching the disk).
    """
    from enrs.scenario import build

    monkeypatch.setenv("ENRS_CACHE_DIR", "off")
    build.build_scenario("straight")  # held in this process's memory only: the workers fill the disk anyway
    monkeypatch.setenv("ENRS_CACHE_DIR", str(tmp_path))
    straight, racetrack = (config.load_config(n) for n in ("22-DGPS-2", "46-CIRIS-2"))
    assert (straight.profile, racetrack.profile) == ("straight", "racetrack")
    results.warm_workers([straight], workers=2)
    assert not build.on_disk("straight")
    results.warm_workers([straight, racetrack, straight], workers=2)
    assert build.on_disk("straight") and build.on_disk("racetrack")
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "scenarios").glob("*.pickle")) == \
        ["racetrack", "straight"]
    monkeypatch.setenv("ENRS_CACHE_DIR", "off")
    assert not build.on_disk("straight")
