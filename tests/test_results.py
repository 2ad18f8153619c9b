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
